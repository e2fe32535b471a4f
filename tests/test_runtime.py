"""runtime.py: the allocator's name, stopping on SIGTERM or Ctrl-C, counts below one refused by
flag, and the machine a run's times are logged against."""
import argparse
import io
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

import runtime

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("preload", ["", "libtcmalloc_minimal.so.4", "libjemalloc.so.2"])
def test_malloc_names_the_allocator_the_process_runs(preload):
    import ctypes.util
    import os
    name = {"": "glibc", "libtcmalloc_minimal.so.4": "tcmalloc",
            "libjemalloc.so.2": "jemalloc"}[preload]
    if preload and not ctypes.util.find_library(preload[3:].split(".so")[0]):
        pytest.skip(f"{preload} is not installed")
    out = subprocess.run([sys.executable, "-c", "import runtime; print(runtime.malloc())"],
                         cwd=ROOT, env=dict(os.environ, LD_PRELOAD=preload),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == name


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGINT"])
def test_a_stop_whose_interrupt_was_swallowed_is_honoured_at_the_next_check(sig):
    # torch.compile swallows a KeyboardInterrupt raised while it compiles: the signal's mark
    # stays, and the next runtime.check_stop (each env step, each update) raises it again
    code = (f"import os, signal, runtime\n"
            f"signal.signal(signal.SIGINT, signal.default_int_handler)\n"  # a background job's
            f"runtime.stop_on_sigterm()\n"
            f"runtime.check_stop()\n"  # no signal yet: no stop
            f"try:\n"
            f"    os.kill(os.getpid(), signal.{sig})\n"
            f"    for _ in range(10 ** 6): pass\n"  # the handler runs here
            f"except KeyboardInterrupt:\n"
            f"    print('swallowed')\n"
            f"try:\n"
            f"    runtime.check_stop()\n"
            f"except KeyboardInterrupt:\n"
            f"    print('stopped')\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["swallowed", "stopped"]


def fake_files(monkeypatch, files):
    """runtime's open() reads `files` {path: text} instead of the disk."""
    monkeypatch.setattr(runtime, "open", lambda path: io.StringIO(files[path]), raising=False)


def test_malloc_reads_the_maps_of_the_process_and_says_where_it_cannot(monkeypatch):
    maps = {"/proc/self/maps": "7f00 r-xp /usr/lib/libjemalloc.so.2\n"
                               "7f20 r-xp /usr/lib/libtcmalloc.so\n"}
    fake_files(monkeypatch, maps)
    assert runtime.malloc() == "tcmalloc"  # the first of the two names that is loaded
    maps["/proc/self/maps"] = "7f00 r-xp /usr/lib/libjemalloc.so.2\n"
    assert runtime.malloc() == "jemalloc"
    maps["/proc/self/maps"] = "7f00 /usr/lib/libc.so.6\n"
    assert runtime.malloc() == "glibc"
    monkeypatch.setattr(runtime.os.path, "exists", lambda path: path != "/proc/self/maps")
    assert runtime.malloc() == "the system's"


def test_sigterm_and_ctrl_c_become_a_stop_except_an_ignored_sigint(monkeypatch):
    import signal
    installed = {}  # what stop_on_sigterm hands signal.signal; nothing of the process changes
    monkeypatch.setattr(runtime.signal, "signal", lambda sig, fn: installed.setdefault(sig, fn))
    monkeypatch.setattr(runtime.signal, "getsignal",
                        lambda sig: {signal.SIGINT: signal.default_int_handler}[sig])
    runtime.stop_on_sigterm()
    assert set(installed) == {signal.SIGTERM, signal.SIGINT}
    assert installed[signal.SIGTERM] is installed[signal.SIGINT]
    monkeypatch.setattr(runtime, "_stop_asked", False)
    runtime.check_stop()  # nothing asked yet
    with pytest.raises(KeyboardInterrupt):
        installed[signal.SIGTERM](signal.SIGTERM, None)
    assert runtime._stop_asked is True
    with pytest.raises(KeyboardInterrupt):  # the mark stays for the next check
        runtime.check_stop()
    installed.clear()
    monkeypatch.setattr(runtime.signal, "getsignal",
                        lambda sig: {signal.SIGINT: signal.SIG_IGN}[sig])  # a background job
    runtime.stop_on_sigterm()
    assert set(installed) == {signal.SIGTERM}  # its ignored SIGINT stays ignored


def test_a_stop_inside_a_deferred_block_waits_for_its_end(stop_handler):
    done = []
    with runtime.stop_deferred():
        with runtime.stop_deferred():  # nested: the outer block's end decides
            stop_handler()  # no KeyboardInterrupt here
            runtime.check_stop()  # nor here
        runtime.check_stop()
        done.append("the rest of the block")
    assert done and runtime._stop_asked is True
    with pytest.raises(KeyboardInterrupt):  # the first check after it
        runtime.check_stop()
    with pytest.raises(KeyboardInterrupt):  # outside a block the handler raises at once
        stop_handler()
    with pytest.raises(ValueError), runtime.stop_deferred():  # an error leaves the block too
        raise ValueError
    with pytest.raises(KeyboardInterrupt):
        stop_handler()


def test_the_first_count_below_one_is_refused_naming_its_flag(capsys):
    parser = argparse.ArgumentParser()
    ok = argparse.Namespace(episodes=1, threads=None)  # None: left out; absent: not this command
    runtime.refuse_below_one(parser, ok, ("episodes", "threads", "candidates"))
    with pytest.raises(SystemExit):
        runtime.refuse_below_one(parser, argparse.Namespace(episodes=0), ("episodes",))
    assert capsys.readouterr().err.endswith("error: --episodes 0: give 1 or more\n")
    for args, message in ((argparse.Namespace(episodes=0, top_k=-1), "--episodes 0: give 1 or "
                           "more, or leave it out"),
                          (argparse.Namespace(episodes=2, top_k=-1), "--top-k -1: give 1 or "
                           "more, or leave it out")):
        with pytest.raises(SystemExit) as e:
            runtime.refuse_below_one(parser, args, ("episodes", "top_k"), ", or leave it out")
        assert e.value.code == 2 and capsys.readouterr().err.endswith(f"error: {message}\n")


def test_a_seed_is_refused_outside_0_to_its_most(capsys):
    parser = argparse.ArgumentParser()
    for seed, most in ((0, 2**32 - 1), (2**32 - 1, 2**32 - 1), (5, 5)):
        runtime.refuse_bad_seed(parser, seed, most)  # the bounds themselves pass
    for seed, most in ((-1, 2**32 - 1), (2**32, 2**32 - 1), (6, 5)):
        with pytest.raises(SystemExit) as e:
            runtime.refuse_bad_seed(parser, seed, most)
        assert e.value.code == 2 and capsys.readouterr().err.endswith(
            f"error: --seed {seed}: give 0 to {most} (the environments' seeds are below 2^32)\n")


def test_resolve_device_picks_cuda_only_where_torch_sees_one(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert runtime.resolve_device("auto") == "cpu" and runtime.resolve_device("cpu") == "cpu"
    with pytest.raises(ValueError, match=r"^--device cuda: no CUDA device is visible to torch "
                       r"\(torch .*\); use --device cpu or install a CUDA build$"):
        runtime.resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert runtime.resolve_device("auto") == "cuda" and runtime.resolve_device("cuda") == "cuda"
    assert runtime.resolve_device("cpu") == "cpu"


def test_an_output_path_under_a_file_is_a_one_line_error_and_nothing_is_made(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    runtime.refuse_unwritable(parser, "--out", tmp_path / "a" / "b" / "c.png")  # to be made
    runtime.refuse_unwritable(parser, "--root", tmp_path / "a" / "b", folder=True)
    assert not (tmp_path / "a").exists()  # checked, not made
    (tmp_path / "file").write_text("")
    for path, folder in ((tmp_path / "file" / "x" / "c.csv", False), (tmp_path / "file", True)):
        with pytest.raises(SystemExit) as e:
            runtime.refuse_unwritable(parser, "--csv", path, folder)
        assert e.value.code == 2 and capsys.readouterr().err.endswith(
            f"error: --csv {path}: cannot write there (Not a directory); give a writable "
            f"{'folder' if folder else 'path'}\n")
    assert list(tmp_path.iterdir()) == [tmp_path / "file"]


def test_an_existing_file_may_be_written_over_and_a_read_only_folder_is_refused(tmp_path,
                                                                                capsys):
    parser = argparse.ArgumentParser()
    (tmp_path / "curves.png").write_text("old")  # a second `plot.py --out curves.png`
    runtime.refuse_unwritable(parser, "--out", tmp_path / "curves.png")
    assert (tmp_path / "curves.png").read_text() == "old"
    try:  # sysfs takes no new file, not even from root (here: "Permission denied")
        tempfile.TemporaryFile(dir="/sys").close()  # no /sys: FileNotFoundError
        pytest.skip("/sys takes new files here: no folder that even root cannot write in")
    except FileNotFoundError:
        pytest.skip("no /sys: no folder here that even root cannot write in")
    except OSError as e:
        why = e.strerror  # a read-only mount of /sys (a container) says so instead
    for path, folder in ((Path("/sys/curves.png"), False), (Path("/sys"), True)):
        with pytest.raises(SystemExit):
            runtime.refuse_unwritable(parser, "--out", path, folder)
        assert capsys.readouterr().err.endswith(
            f"error: --out {path}: cannot write there ({why}); give a writable "
            f"{'folder' if folder else 'path'}\n")


def test_the_machine_is_the_gpus_name_or_the_cpus_model_kernels_and_cores(monkeypatch):
    cpu = runtime.machine("cpu")
    model = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo")
                 if line.startswith("model name"))
    assert cpu == (f"{model}, {torch.backends.cpu.get_cpu_capability()}, {os.cpu_count()} "
                   "cores")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert runtime.machine("auto") == runtime.machine() == cpu  # auto without a GPU: the CPU
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda d: f"GPU {d.type}:{d.index}")
    assert runtime.machine("auto") == runtime.machine("cuda") == "GPU cuda:None"
    assert runtime.machine("cuda:1") == "GPU cuda:1"
    assert runtime.machine("cpu") == cpu
    kernels = f"{torch.backends.cpu.get_cpu_capability()}, {os.cpu_count()} cores"
    info = {"/proc/cpuinfo": "processor\t: 0\nmodel name\t: Odd: CPU 2\nmodel name\t: x\n"}
    fake_files(monkeypatch, info)
    assert runtime.machine("cpu") == f"Odd: CPU 2, {kernels}"  # the first, colons and all
    info["/proc/cpuinfo"] = "processor\t: 0\n"
    assert runtime.machine("cpu") == f"cpu, {kernels}"  # no model named
    monkeypatch.setattr(runtime.os.path, "exists", lambda path: False)  # no /proc/cpuinfo
    assert runtime.machine("cpu") == f"cpu, {kernels}"
    assert runtime.machine("tpu") == "unknown"  # never an error: a label for estimates


def test_counted_says_one_noun_singular_and_any_other_count_plural():
    assert [runtime.counted(n, "episode") for n in (0, 1, 2)] == ["0 episodes", "1 episode",
                                                                  "2 episodes"]
