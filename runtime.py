"""Process set-up shared by the entry points (train.py, baselines.py, experts.py): below all of
them, so imports run one way."""
import os
import signal
import sys

from config import flag

_stop_asked = False  # set by the handler; also when the KeyboardInterrupt it raised was lost


TCMALLOC = "libtcmalloc_minimal.so.4"  # gperftools' malloc (Debian: libtcmalloc-minimal4)


def tcmalloc_path():
    """Where this machine keeps TCMALLOC: an environment's own lib/ (conda), else a name that
    the dynamic linker finds (ldconfig's cache); None where it has none."""
    import ctypes.util
    own = os.path.join(sys.prefix, "lib", TCMALLOC)
    return own if os.path.exists(own) else ctypes.util.find_library("tcmalloc_minimal")


def preload_tcmalloc(script):
    """Run this command again, in this process (exec: the same pid, so `kill PID` still stops
    it), with gperftools' tcmalloc as its malloc; a script's first call, before torch loads.
    glibc's malloc gives every freed block above 32 MiB back to the kernel, and a pixel update's
    activations are such blocks: each update faults them in again, 0.7-0.9 million page faults
    and 2-3 s of kernel time an update, which tcmalloc, keeping freed pages for reuse, does not
    pay (x0.71-0.72 of the update's time at no more peak memory: NOTES.md section 8, session
    42). Nothing happens off Linux, where LD_PRELOAD already names tcmalloc, or with
    FENET_MALLOC=system (glibc's malloc); where tcmalloc is not installed, one line says so."""
    if (sys.platform != "linux" or os.environ.get("FENET_MALLOC") == "system"
            or "tcmalloc" in os.environ.get("LD_PRELOAD", "")):
        return
    path = tcmalloc_path()
    if path is None:
        print(f"{script}: tcmalloc not found, so glibc's malloc (CPU pixel updates up to 1.4x "
              "slower): apt-get install libtcmalloc-minimal4, or FENET_MALLOC=system to hide "
              "this line", file=sys.stderr)
        return
    env = dict(os.environ, LD_PRELOAD=":".join(filter(None, (path, os.environ.get("LD_PRELOAD")))))
    # tcmalloc reports each block above 1 GiB on stderr; a pixel replay buffer's array is no news
    env.setdefault("TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD", str(1 << 40))
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(sys.executable, sys.orig_argv, env)


def malloc():
    """The malloc this process runs: "tcmalloc" where it is loaded, else "glibc" (Linux) or
    "the system's"."""
    if not os.path.exists("/proc/self/maps"):
        return "the system's"
    with open("/proc/self/maps") as f:
        return "tcmalloc" if "tcmalloc" in f.read() else "glibc"


def release_free_memory():
    """Hand back to the kernel the free pages tcmalloc keeps for reuse (gperftools'
    MallocExtension_ReleaseFreeMemory); True if it did, False under another malloc. bench.py
    calls it between its workloads, each of which a run holds alone: without it, the pages
    cached by one (a FENet pixel update) sit beside the next one's blocks of other sizes (the
    world-model update), a peak that no run reaches (NOTES.md section 8, session 42)."""
    import ctypes
    try:
        release = ctypes.CDLL(None).MallocExtension_ReleaseFreeMemory  # the process's symbols
    except AttributeError:
        return False
    release()
    return True


def stop_on_sigterm():
    """`kill PID` (SIGTERM) stops a run like Ctrl-C: checkpoint first. Background jobs of a
    non-interactive shell ignore SIGINT, so SIGTERM is how they are stopped cleanly. Either
    signal also leaves a mark that `check_stop` reads: torch.compile swallows a
    KeyboardInterrupt raised while it compiles (seen: a SIGTERM 8 s into compiling PlaNet's
    rollout was lost, the run planned on), so loops call check_stop to honour it."""
    def handler(signum, frame):
        global _stop_asked
        _stop_asked = True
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


def check_stop():
    """Raise KeyboardInterrupt if SIGTERM or Ctrl-C came (its own KeyboardInterrupt may have been
    swallowed on the way). Cheap: call it once per step."""
    if _stop_asked:
        raise KeyboardInterrupt


def machine(device="cpu"):
    """What a run's times hang on, as its timed metrics rows name it, so that progress.py can
    estimate a run by times logged on the same kind of machine first: a GPU's name; or the CPU's
    model, the instruction set torch's kernels use on it (AVX2, AVX512, ...) and its core count
    (two AMD EPYCs of this project's sessions differ in the second, and only the one with
    AVX-512 plans in bfloat16: NOTES.md section 8). "unknown" where it cannot tell."""
    import torch
    try:
        if device == "auto":  # as train.resolve_device reads --device auto
            device = "cuda" if torch.cuda.is_available() else "cpu"
        device = torch.device(device)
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
