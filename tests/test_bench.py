"""bench.py prints numbers and asserts none; this only checks that it still runs."""
from pathlib import Path

import pytest

import bench
import runtime

KAIXHIN = Path(__file__).resolve().parents[2] / "shared" / "anchors" / "kaixhin-planet"


@pytest.fixture(params=[True, False], ids=["bfloat16-native", "no-bfloat16"])
def native(request, monkeypatch):
    """The machine as one with AMX (bfloat16 and int8 plans) and as an AVX2-only CPU (float32
    plans: neither bfloat16 nor int8 products)."""
    as_machine(monkeypatch, bfloat16=request.param, int8=request.param)
    return request.param


def as_machine(monkeypatch, bfloat16=None, int8=None):
    """Each probe that bench.py and the agents it builds read, answering bfloat16 or int8 (None:
    the machine's own)."""
    import baselines
    import fenet
    import rssm
    if bfloat16 is not None:
        for module in (rssm, fenet):  # bench reads rssm's probe, an agent fenet's
            monkeypatch.setattr(module, "native_bfloat16", lambda device: bfloat16)
    if int8 is not None:
        for module in (bench, baselines):  # bench reads int8's probe, the agent baselines'
            monkeypatch.setattr(module, "native_int8", lambda device: int8)


def test_bench_tiny_runs_and_reports_every_number(capsys, native):
    bench.main(["--tiny", "--repeats", "1", "--parts", "update,cycle,cem,env"])
    out = capsys.readouterr().out
    for text in ("update pixels", "update state", "per episode cycle", "CEM action", "GFLOP",
                 "% of it reached", "take at least", "agent steps/s", "peak memory"):
        assert text in out
    assert out.splitlines()[0].endswith(f"  malloc {runtime.malloc()}")  # what it ran under
    # the fp32 limit's fraction, timed with the matmul in the same rounds
    assert out.count("% of it reached (medians of 1 interleaved rounds") == 2  # and its products
    assert "products alone (its " in out and "CEM action over its products alone" in out
    assert ("CEM action --amp: not timed: this cpu has no native bfloat16" in out) == (not native)
    assert ("its bfloat16 products alone" in out) == native
    assert ("update pixels --amp B=" in out) == native


def test_bench_cem_times_every_precision_in_the_rounds_of_fp32(capsys, monkeypatch):
    as_machine(monkeypatch, bfloat16=True, int8=True)  # native bfloat16 and int8: every row
    bench.main(["--tiny", "--repeats", "1", "--parts", "cem", "--compile"])
    out = capsys.readouterr().out
    for name in ("--amp", "--amp: its bfloat16 products alone", "--amp --compile",
                 "--plan-int8 --compile"):
        assert f"CEM action {name}" in out
    assert out.count("of fp32 (median per round, ") == 4
    assert out.count("1 interleaved rounds)") == 4
    assert "not timed" not in out


def test_bench_cem_says_why_it_does_not_time_int8_without_int8_products(capsys, monkeypatch):
    as_machine(monkeypatch, int8=False)  # an AVX2-only CPU
    bench.main(["--tiny", "--repeats", "1", "--parts", "cem", "--compile"])
    out = capsys.readouterr().out
    assert "CEM action --plan-int8 --compile: not timed: this cpu has no AVX512_VNNI" in out
    assert out.count("CEM action --plan-int8 --compile:") == 1  # that line, no timed one
    # int8 products, but a checkout without --plan-int8 (--code DIR): no int8 line, no reason
    as_machine(monkeypatch, int8=True)
    monkeypatch.setattr(bench, "baseline_knows", lambda field: field != "plan_int8")
    bench.main(["--tiny", "--repeats", "1", "--parts", "cem", "--compile"])
    assert "CEM action --plan-int8 --compile" not in capsys.readouterr().out


def test_bench_rejects_an_unknown_part_and_a_folder_without_the_code(tmp_path):
    with pytest.raises(SystemExit):
        bench.main(["--tiny", "--parts", "cyle"])
    with pytest.raises(SystemExit, match="no models.py"):
        bench.main(["--tiny", "--parts", "kaixhin", "--kaixhin", str(tmp_path)])


@pytest.mark.skipif(not KAIXHIN.is_dir(), reason="Kaixhin/PlaNet anchors not in this checkout")
def test_bench_times_kaixhin_planet_beside_ours(capsys, native):
    bench.main(["--tiny", "--repeats", "1", "--parts", "kaixhin", "--kaixhin", str(KAIXHIN),
                "--compile"])
    out = capsys.readouterr().out
    assert "Kaixhin/PlaNet" in out and "world-model update state" in out
    assert "CEM action: fenet" in out
    assert ("CEM action --amp: fenet" in out) == native  # bfloat16 plans only where native
    assert f"CEM action {'--amp ' if native else ''}--compile: fenet" in out
    # each of ours against theirs in alternating rounds: 2-3 world-model updates, 2-3 CEM actions
    assert ("world-model update pixels B=6 L=8 --amp: fenet" in out) == native
    assert ("CEM action --plan-int8 --compile: fenet" in out) == native  # int8 where native
    assert out.count("interleaved rounds): x") == (7 if native else 4)


def test_bench_against_a_checkout_times_both_in_one_process_and_restores_the_imports(capsys):
    import rssm
    here = Path(bench.__file__).resolve().parent
    bench.main(["--tiny", "--parts", "update,cycle", "--against", str(here), "--rounds", "2"])
    out = capsys.readouterr().out
    for obs in ("pixels", "state"):
        for name in ("FENet imitation RL", "world model alone"):
            assert f"update {obs} B=3+3 L=8, {name}, 2 interleaved rounds" in out
    assert "cycle walker_walk state, 2 imitation-RL updates plus one exploring episode" in out
    assert out.count("this / that per round: median x") == 5
    assert "per episode cycle" not in out  # the cycle ran interleaved only, not again alone
    import sys
    assert sys.modules["rssm"] is rssm  # the modules built for the rounds are gone again
    with pytest.raises(SystemExit):
        bench.main(["--tiny", "--parts", "env", "--against", str(here)])
    assert "add one of them to --parts" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--tiny", "--parts", "update", "--against", str(here / "tests")])
    assert "--against" in (err := capsys.readouterr().err) and "no fenet.py there" in err


def test_bench_against_times_cem_of_both_checkouts_and_this_ones_compiled_planner(capsys,
                                                                                    native):
    here = Path(bench.__file__).resolve().parent
    bench.main(["--tiny", "--parts", "cem", "--against", str(here), "--rounds", "1", "--compile"])
    out = capsys.readouterr().out
    names = (("fp32", "--amp", "this code --amp --compile, that fp32",
              "this code's --amp bfloat16 products alone, that fp32") if native else
             ("fp32", "this code --compile, that fp32"))  # float32 plans only: no --amp rows
    names += ("this code --plan-int8 --compile, that fp32",) if native else ()  # int8 too
    for name in names:
        assert f"CEM action (pixels model), {name}, 1 interleaved rounds" in out
    assert out.count("this / that per round: median x") == len(names)
    assert "CEM action (walker state model)" not in out  # the cem part ran interleaved only



@pytest.mark.parametrize("flag", ["--rounds", "--repeats", "--threads", "--updates"])
def test_counts_below_one_are_refused_before_any_timing(flag, capsys):
    with pytest.raises(SystemExit):
        bench.main(["--tiny", flag, "0"])
    assert f"{flag} 0: give 1 or more" in capsys.readouterr().err
