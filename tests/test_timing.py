"""timing.py: how bench.py times, on scripted clocks and tiny products (no speed measured)."""
import sys
from pathlib import Path

import pytest
import torch

import timing


@pytest.fixture
def clock(monkeypatch):
    """A perf_counter that moves only when a test moves it (clock["t"]); calls to sync() are
    counted."""
    state = {"t": 0.0, "syncs": 0}
    monkeypatch.setattr(timing.time, "perf_counter", lambda: state["t"])
    monkeypatch.setattr(timing, "sync", lambda: state.__setitem__("syncs", state["syncs"] + 1))
    return state


def test_sync_waits_for_cuda_only_where_there_is_one(monkeypatch):
    waited = []
    monkeypatch.setattr(torch.cuda, "synchronize", lambda: waited.append(1))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    timing.sync()
    assert waited == []
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    timing.sync()
    assert waited == [1]


def test_timed_warms_up_once_then_averages_the_repeats(clock):
    calls = []

    def work():  # the n-th call lasts n seconds
        calls.append(1)
        clock["t"] += len(calls)
    assert timing.timed(work, 4) == (2 + 3 + 4 + 5) / 4  # the first call not counted
    assert len(calls) == 1 + 4 and clock["syncs"] == 2


def test_interleaved_alternates_the_order_and_drops_the_warm_up_round(clock):
    order = []

    def work(label, seconds):
        def call():  # the n-th call of all lasts n seconds, plus 10 for b
            order.append(label)
            clock["t"] += len(order) + seconds
        return call
    seconds = timing.interleaved({"a": work("a", 0), "b": work("b", 10)}, rounds=2)
    assert order == ["a", "b", "b", "a", "a", "b"]
    assert seconds == {"a": [4, 5], "b": [13, 16]}  # round 0 (calls 1 and 2) dropped
    assert clock["syncs"] == 2 * 6


def test_report_against_prints_both_codes_and_the_ratio_per_round(capsys):
    timing.report_against("update", "pixels", 3, "this", "that code", [2.0, 3.0, 1.0],
                          [1.0, 2.0, 2.0])
    assert capsys.readouterr().out == (
        "update, pixels, 3 interleaved rounds: this code min 1.000 s, median 2.000 s; that code "
        "min 1.000 s, median 2.000 s; this / that per round: median x1.50 (range 0.50-2.00)\n")


def test_the_matmul_rate_times_fifty_products_of_the_cem_shape_into_one_output(monkeypatch):
    assert timing.flops_of(timing.matmul_work("cpu")) == timing.MATMUL_FLOP == 50 * 2.4e8
    calls, real_mm = [], torch.mm

    def mm(a, b, out):  # out's shape as given: mm resizes a wrong one, with a warning
        calls.append((a.shape, b.shape, out, out.shape))
        return real_mm(a, b, out=out)
    monkeypatch.setattr(torch, "mm", mm)
    timing.matmul_work("cpu")()
    monkeypatch.undo()
    assert len(calls) == 50 and {c[:2] for c in calls} == {((1000, 200), (200, 600))}
    assert all(c[2] is calls[0][2] and c[3] == (1000, 600) for c in calls)
    timed = []
    monkeypatch.setattr(timing, "timed", lambda work, repeats: timed.append(
        (timing.flops_of(work), repeats)) or 2.0)
    assert timing.matmul_gflops("cpu") == timing.MATMUL_FLOP / 2.0 / 1e9
    assert timed == [(timing.MATMUL_FLOP, 1)]  # one call, after timed's warm-up


def test_the_onednn_product_is_torch_mm_s_product_through_onednn_fifty_times(monkeypatch):
    from torch.utils._python_dispatch import TorchDispatchMode
    ops = []

    class Ops(TorchDispatchMode):
        def __torch_dispatch__(self, op, types, args=(), kwargs=None):
            ops.append(str(op))
            return op(*args, **(kwargs or {}))
    torch.manual_seed(0)
    work = timing.onednn_matmul_work("cpu")
    torch.manual_seed(0)
    x, w = torch.randn(1000, 200), torch.randn(600, 200)
    with Ops():
        y = work()
    assert ops == ["mkldnn._linear_pointwise.default"] * 50  # no torch.mm, no copy
    assert y.shape == (1000, 600) and torch.allclose(y, x @ w.T, rtol=1e-4, atol=1e-3)
    assert timing.onednn_matmul_work("meta") is None  # not a CPU: no oneDNN product
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    assert timing.onednn_matmul_work("cpu") is None and timing.onednn_matmul_gflops("cpu") is None
    monkeypatch.undo()
    monkeypatch.setattr(timing, "timed", lambda work, repeats: 2.0)
    assert timing.onednn_matmul_gflops("cpu") == timing.MATMUL_FLOP / 2.0 / 1e9


def test_imports_from_builds_from_the_checkout_and_restores_sys_modules_after(tmp_path):
    import bench
    import rssm
    (tmp_path / "rssm.py").write_text("WHERE = 'checkout'\n")
    (tmp_path / "envs.py").write_text("WHERE = 'checkout envs'\n")
    before, path = dict(sys.modules), list(sys.path)
    with timing.imports_from(tmp_path):
        import envs as inside_envs
        import rssm as inside
        assert inside.WHERE == "checkout" and inside_envs.WHERE == "checkout envs"
        assert sys.path[0] == str(tmp_path)
        # the timer and its caller stay this checkout's
        assert sys.modules["timing"] is timing and sys.modules["bench"] is bench
    assert sys.modules["rssm"] is rssm and sys.path == path
    assert {n: m for n, m in sys.modules.items() if n in before} == before
    assert not set(sys.modules) - set(before) & {p.stem for p in Path(timing.__file__).parent
                                                  .glob("*.py")}


def test_products_work_replays_each_product_of_a_call_alone_in_its_order():
    x, w, b, y = torch.randn(5, 3), torch.randn(4, 3), torch.randn(4), torch.randn(4, 2)
    work = lambda: torch.nn.functional.linear(x, w, b) @ y  # noqa: E731 - addmm, then mm
    replay, count = timing.products_work(work)
    assert count == 2
    assert timing.flops_of(replay) == timing.flops_of(work) == 2 * 5 * 3 * 4 + 2 * 5 * 4 * 2
    # linear's weight enters transposed (a column-major view), as F.linear passes it
    assert [(a.shape, b.shape, b.stride(), out.shape) for a, b, out in replayed(work)] == [
        ((5, 3), (3, 4), (1, 3), (5, 4)), ((5, 4), (4, 2), (2, 1), (5, 2))]
    # a weight read twice is one tensor; no product writes into one of its own inputs
    v = torch.randn(3, 3)
    operands = replayed(lambda: x @ v @ v)
    assert len(operands) == 2 and operands[0][1] is operands[1][1]
    assert all(out is not a for a, _, out in operands) and operands[0][0] is operands[1][0]


def replayed(work):
    """The operands (a, b, out) of each torch.mm that products_work's replay of work makes."""
    replay, count = timing.products_work(work)
    calls, real_mm = [], torch.mm
    try:
        torch.mm = lambda a, b, out: calls.append((a, b, out))
        replay()
    finally:
        torch.mm = real_mm
    assert count == len(calls)
    return calls


def test_products_work_keys_weights_by_address_and_the_rest_by_shape_layout_and_extent():
    x, w1, w2 = torch.randn(5, 3), torch.randn(3, 3), torch.randn(3, 3)
    calls = replayed(lambda: x @ w1 @ w2 @ w1 @ w2)  # two weights of one shape, each read twice
    weights = [b for _, b, _ in calls]
    assert weights[0] is weights[2] and weights[1] is weights[3] and weights[0] is not weights[1]
    big = torch.randn(7, 3)  # views of one storage: a slice's extent starts at its offset
    calls = replayed(lambda: (big[:5] @ w1, big @ w2, big[2:] @ w1.T))
    assert [a.shape for a, _, _ in calls] == [(5, 3), (7, 3), (5, 3)]
    assert [a.untyped_storage().nbytes() for a, _, _ in calls] == [21 * 4, 21 * 4, 15 * 4]
    assert calls[2][1].stride() == (1, 3)  # the transposed weight's layout as it came
    one, = replayed(lambda: torch.ones(1, 1) @ torch.ones(1, 1))
    assert one[0].untyped_storage().nbytes() == 4
    half, = replayed(lambda: x.bfloat16() @ w1.bfloat16())
    assert half[0].dtype == half[1].dtype == half[2].dtype == torch.bfloat16


def test_recording_the_products_leaves_the_works_results_alone():
    x, w, b = torch.randn(5, 3), torch.randn(4, 3), torch.randn(4)
    seen = []
    work = lambda: seen.append(torch.addmm(b, x, w.T, beta=0.5, alpha=2.0))  # noqa: E731
    work()
    timing.products_work(work)
    torch.testing.assert_close(seen[1], seen[0], rtol=0, atol=0)
