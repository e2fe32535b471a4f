"""How bench.py times: one call after a warm-up, rounds that alternate between codes, this
machine's matmul rate and a call's FLOPs, and another checkout's modules imported for a while
(`--code`, `--against`). Nothing here knows the agents."""
import contextlib
import statistics
import sys
import time
from pathlib import Path

import torch


def sync():
    if torch.cuda.is_available():
        torch.cuda.synchronize()


def timed(fn, repeats):
    """Seconds per call of fn, after one warm-up call."""
    fn()
    sync()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    sync()
    return (time.perf_counter() - t) / repeats


@contextlib.contextmanager
def imports_from(directory):
    """Inside: this project's modules import afresh from `directory` (a checkout), so what is
    built there keeps that checkout's code (a function holds its own module's globals). After:
    sys.modules holds again exactly the project modules it held before."""
    names = {p.stem for p in Path(__file__).parent.glob("*.py")} - {"bench", "timing"}
    saved = {n: sys.modules[n] for n in names if n in sys.modules}

    def drop():
        for n in names:
            sys.modules.pop(n, None)
    drop()
    sys.path.insert(0, str(directory))
    try:
        yield
    finally:
        sys.path.remove(str(directory))
        drop()
        sys.modules.update(saved)


def interleaved(works, rounds):
    """works: {label: fn}. rounds + 1 rounds, each calling every fn once, the order reversed
    every other round; the first round warms up and is dropped. Returns {label: [seconds]}."""
    seconds = {label: [] for label in works}
    for r in range(rounds + 1):
        for label in (list(works) if r % 2 == 0 else list(works)[::-1]):
            sync()
            t = time.perf_counter()
            works[label]()
            sync()
            if r:
                seconds[label].append(time.perf_counter() - t)
    return seconds


def report_against(what, name, rounds, this, other, mine, theirs):
    ratios = [m / t for m, t in zip(mine, theirs)]
    print(f"{what}, {name}, {rounds} interleaved rounds: this code min {min(mine):.3f} s, median "
          f"{statistics.median(mine):.3f} s; {other} min {min(theirs):.3f} s, median "
          f"{statistics.median(theirs):.3f} s; this / that per round: median "
          f"x{statistics.median(ratios):.2f} (range {min(ratios):.2f}-{max(ratios):.2f})")


MATMUL_FLOP = 50 * 2 * 1000 * 200 * 600  # what one call of matmul_work() does


def matmul_work(device):
    """50 fp32 products of the CEM's typical shape, (1000x200) @ (200x600): MATMUL_FLOP."""
    x, w = torch.randn(1000, 200, device=device), torch.randn(200, 600, device=device)
    out = torch.empty(1000, 600, device=device)  # the product alone: no allocation, no faults

    def work():
        for _ in range(50):
            torch.mm(x, w, out=out)
    return work


def matmul_gflops(device):
    """This machine's fp32 rate on the CEM's typical product (matmul_work)."""
    return MATMUL_FLOP / timed(matmul_work(device), 1) / 1e9


def flops_of(work):
    """FLOPs of one call of work() as torch counts them (matmuls: the dense work)."""
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as counter:
        work()
    return counter.get_total_flops()
