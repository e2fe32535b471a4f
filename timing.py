"""How bench.py times: one call after a warm-up, rounds that alternate between codes, this
machine's matmul rate, a call's FLOPs and its products replayed alone, and another checkout's
modules imported for a while (`--code`, `--against`). Nothing here knows the agents."""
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


def onednn_matmul_work(device):
    """matmul_work's 50 products through oneDNN's fp32 linear instead of torch.mm's BLAS (MKL),
    on weights prepacked for it; None where that is not this device's (a GPU, a build without
    oneDNN). On a Zen 5 AMD MKL's sgemm ran at its AVX2 rate and oneDNN's at 2.2x it (NOTES.md
    section 8, session 57), so the fp32 limit read from torch.mm alone can be the BLAS's, not the
    machine's. Each call allocates its output (the op has no out= form). work() returns the last
    product, x @ w^T (1000x600)."""
    if torch.device(device).type != "cpu" or not torch.backends.mkldnn.is_available():
        return None
    x, w = torch.randn(1000, 200), torch.randn(600, 200)  # w as a linear's weight, (out, in)
    packed = torch.ops.mkldnn._reorder_linear_weight(w, x.shape[0])

    def work():
        for _ in range(50):
            y = torch.ops.mkldnn._linear_pointwise(x, packed, None, "none", [], "")
        return y
    return work


def onednn_matmul_gflops(device):
    """This machine's fp32 rate on the same product through oneDNN (onednn_matmul_work), or
    None where that is not this device's."""
    work = onednn_matmul_work(device)
    return None if work is None else MATMUL_FLOP / timed(work, 1) / 1e9


def flops_of(work):
    """FLOPs of one call of work() as torch counts them (matmuls: the dense work)."""
    from torch.utils.flop_counter import FlopCounterMode
    with FlopCounterMode(display=False) as counter:
        work()
    return counter.get_total_flops()


def products_work(work):
    """The matrix products one call of work() makes (aten.mm, aten.addmm), replayed alone in
    the same order: each with its shapes, dtype and operand layout, into a preallocated output,
    with none of the work between them. An operand read more than once (a weight: each step
    rereads the same memory) is one replay tensor; every other operand is one input buffer per
    shape and every output one output buffer per shape, each hot where it recurs. Its time is
    what the products cost where they come, so `FLOPs / that time` bounds what any fusion of the
    rest can reach. Returns (replay, count)."""
    from collections import Counter

    from torch.utils._python_dispatch import TorchDispatchMode
    aten = torch.ops.aten
    order = []  # per product: (a, b, out), each (address, shape, stride, dtype, device, size)

    def meta(t):
        size = t.untyped_storage().nbytes() // t.element_size() - t.storage_offset()
        return t.data_ptr(), tuple(t.shape), t.stride(), t.dtype, t.device, size

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if func in (aten.mm.default, aten.addmm.default):
                a, b = args[-2:] if func is aten.mm.default else args[1:3]
                order.append((meta(a), meta(b), meta(out)))
            return out

    with Record():
        work()
    reads = Counter(m for a, b, _ in order for m in (a, b))
    tensors = {}

    def tensor(m, role):  # a weight (read again) by its address, anything else by its shape
        k = m if role == "in" and reads[m] > 1 else (role, *m[1:])  # an output never an input
        if k not in tensors:  # shape and layout as met: e.g. a Linear's weight transposed
            _, shape, stride, dtype, device, size = m
            tensors[k] = torch.randn(max(size, 1), dtype=dtype, device=device).as_strided(
                shape, stride)
        return tensors[k]

    products = [(tensor(a, "in"), tensor(b, "in"), tensor(out, "out")) for a, b, out in order]

    def replay():
        for a, b, out in products:
            torch.mm(a, b, out=out)
    return replay, len(products)
