"""Process set-up shared by the entry points (train.py, baselines.py, experts.py, plot.py, ...):
below all of them, so imports run one way."""
import contextlib
import errno
import os
import signal
import tempfile
from pathlib import Path

from config import flag


def counted(n, noun):
    """'1 episode', '3 episodes': n and its noun, plural unless n is 1, for the entry points'
    messages."""
    return f"{n} {noun}{'s' * (n != 1)}"


_stop_asked = False  # set by the handler; also when the KeyboardInterrupt it raised was lost
_deferring = 0  # open stop_deferred blocks: the handler only sets _stop_asked


def malloc():
    """The malloc this process runs, as bench.py's first line names it: "tcmalloc" or
    "jemalloc" where one is loaded (LD_PRELOAD: README, "Does it imitate?", its pixel runs),
    else "glibc" on Linux, "the system's" elsewhere."""
    if not os.path.exists("/proc/self/maps"):
        return "the system's"
    with open("/proc/self/maps") as f:
        maps = f.read()
    return next((name for name in ("tcmalloc", "jemalloc") if name in maps), "glibc")


def stop_on_sigterm():
    """`kill PID` (SIGTERM) stops a run like Ctrl-C: checkpoint first. Background jobs of a
    non-interactive shell ignore SIGINT, so SIGTERM is how they are stopped cleanly. Either
    signal also leaves a mark that `check_stop` reads: torch.compile swallows a
    KeyboardInterrupt raised while it compiles (seen: a SIGTERM 8 s into compiling PlaNet's
    rollout was lost, the run planned on), so loops call check_stop to honour it."""
    def handler(signum, frame):
        global _stop_asked
        _stop_asked = True
        if not _deferring:
            raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, handler)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:  # not where ignored
        signal.signal(signal.SIGINT, handler)


def refuse_below_one(parser, args, names, hint=""):
    """parser.error, naming the flag, for the first of args' `names` (dests) given below 1;
    absent ones (another subcommand's) and None (left out) pass. hint: appended to the fix."""
    for name in names:
        value = getattr(args, name, None)
        if value is not None and value < 1:
            parser.error(f"{flag(name)} {value}: give 1 or more{hint}")


def refuse_bad_seed(parser, seed, most=2**32 - 1, why="the environments' seeds are below 2^32"):
    """parser.error for a --seed the environments cannot take: numpy and dm_control seed with
    [0, 2^32); `most` is less where the command seeds seed + i too; `why` ends the message."""
    if not 0 <= seed <= most:
        parser.error(f"--seed {seed}: give 0 to {most} ({why})")


def refuse_unwritable(parser, flag, path, folder=False):
    """parser.error, before any work, where no file could be written at `path` (or, folder=True,
    in the folder `path`): its nearest existing folder is a file, or takes no new file (a
    read-only disk). Makes nothing: the command makes the folders it writes into."""
    where = Path(path) if folder else Path(path).parent
    existing = next(p for p in (where, *where.parents) if p.exists())  # "." or "/" at the last
    try:
        if not existing.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
        tempfile.TemporaryFile(dir=existing).close()
    except OSError as e:
        parser.error(f"{flag} {path}: cannot write there ({e.strerror or e}); give a writable "
                     f"{'folder' if folder else 'path'}")


@contextlib.contextmanager
def stop_deferred():
    """Ctrl-C or SIGTERM inside the block only leaves its mark, and the next check_stop after
    it raises: what the block does (draw a batch, step every optimiser and the target network,
    count the step) is done whole or not at all, never half when the checkpoint is saved."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1


def check_stop():
    """Raise KeyboardInterrupt if SIGTERM or Ctrl-C came (its own KeyboardInterrupt may have been
    swallowed on the way), outside stop_deferred blocks. Cheap: call it once per step."""
    if _stop_asked and not _deferring:
        raise KeyboardInterrupt


def resolve_device(name):
    """--device as torch takes it: "auto" is cuda where torch sees a GPU, else cpu; cuda where
    torch sees none is a ValueError naming the fix."""
    import torch
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is visible to torch (torch "
                         f"{torch.__version__}); use --device cpu or install a CUDA build")
    return name


def machine(device="cpu"):
    """What a run's times hang on, as its timed metrics rows name it, so that progress.py can
    estimate a run by times logged on the same kind of machine first: a GPU's name; or the CPU's
    model, the instruction set torch's kernels use on it (AVX2, AVX512, ...) and its core count
    (two AMD EPYCs of this project's sessions differ in the second, and only the one with
    AVX-512 plans in bfloat16: NOTES.md section 8). "unknown" where it cannot tell."""
    import torch
    try:
        device = torch.device(resolve_device(device))
        if device.type == "cuda":
            return torch.cuda.get_device_name(device)
        model = "cpu"
        if os.path.exists("/proc/cpuinfo"):
            with open("/proc/cpuinfo") as f:
                model = next((line.split(":", 1)[1].strip() for line in f
                              if line.startswith("model name")), model)
        return f"{model}, {torch.backends.cpu.get_cpu_capability()}, {os.cpu_count()} cores"
    except Exception:  # noqa: BLE001 - a label for estimates, never a reason to stop a run
        return "unknown"
