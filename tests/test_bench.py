"""bench.py prints numbers and asserts none; this checks that it still runs, and that what it
times is built from the checkout and with the settings it names."""
import builtins
import re
import sys
import time
from pathlib import Path

import pytest
import torch

import bench
import runtime
from helpers import KAIXHIN, needs_kaixhin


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


@needs_kaixhin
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


@pytest.mark.parametrize("argv,message", [
    (["--parts", "update,env", "--task", "walker_wlak"], "unknown task 'walker_wlak'"),
    (["--device", "cuda"], "--device cuda: no CUDA device is visible to torch"),
    (["--device", "cdua"], "--device cdua: not a device torch knows; give cpu or cuda"),
])
def test_a_bad_task_or_device_is_refused_before_any_timing(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as e:
        bench.main(["--tiny", *argv])
    out, err = capsys.readouterr()
    assert e.value.code == 2 and message in err and "# fenet bench" not in out


# What each timed work is: built from a stand-in checkout whose modules record what bench asks
STUB_CHECKOUT = {
    "config.py": """
import builtins, dataclasses
@dataclasses.dataclass
class Config:
    tiny: bool = False
    obs: str = "pixels"
    task: str = "cheetah_run"
    mode: str = "rl_only"
    max_episode_steps: int = 1000
    chunk_length: int = 50
    batch_size: int = 25
    burn_in: int = 20
    lr: float = 1e-3
    grad_clip: float = 100.0
    def resolved(self, given=()):
        builtins.bench_log.append(("resolved", self.tiny))
        return self
""",
    "fenet.py": """
import builtins, torch
class FENet:
    def __init__(self, cfg, shape, actions, device):
        builtins.bench_log.append(("FENet", cfg.obs, cfg.tiny, cfg.batch_size, cfg.chunk_length,
                                   cfg.burn_in, tuple(shape), actions, device))
        weight = torch.nn.Parameter(torch.zeros(1))
        self.nets = type("Nets", (), {"param_groups": lambda self: {"theta": [weight],
                                                                    "phi": []}})()
    def update(self, expert, agent, datasets):
        builtins.bench_log.append(("update", tuple(expert["obs"].shape), sorted(datasets),
                                   sorted({t.device.type for b in (expert, agent)
                                           for t in b.values()})))
""",
    "losses.py": """
import builtins
def free_energy(nets, batch, cfg, with_reward=True, with_policy_prior=True):
    builtins.bench_log.append(("F", tuple(batch["obs"].shape), cfg.burn_in, with_reward,
                               with_policy_prior, sorted({t.device.type for t in batch.values()})))
    return (nets.param_groups()["theta"][0] * 0).sum(), None, None
""",
    "train.py": """
import builtins, numpy as np
class Env:
    action_dim = 2
    def reset(self):
        return {"state": np.zeros(5, np.float32)}
def make_env(cfg, seed):
    builtins.bench_log.append(("env", cfg.obs, cfg.task, cfg.mode, cfg.max_episode_steps, seed))
    return Env()
def run_episode(env, agent, explore, rng):
    builtins.bench_log.append(("episode", type(agent).__name__, explore, type(rng).__name__))
    return {"action": [0] * 21}, 0.0
def parse(argv, cls):
    builtins.bench_log.append(("parse", argv))
    return cls(), None, None, {"given"}
""",
    "baselines.py": """
import builtins, dataclasses
@dataclasses.dataclass
class BaselineConfig:
    def resolved(self, given=None):  # None: a checkout whose parse gave no flags
        builtins.bench_log.append(("resolved", None if given is None else sorted(given)))
        return self
class PlaNetAgent:
    def __init__(self, cfg, shape, actions, device):
        builtins.bench_log.append(("PlaNet", shape, actions, device))
    def reset(self):
        builtins.bench_log.append(("reset",))
    def act(self, obs, explore, rng):
        return obs.shape, obs.dtype.name, explore, int(rng.integers(10**9))
""",
}


@pytest.fixture
def stub_checkout(tmp_path, monkeypatch):
    """A folder of STUB_CHECKOUT's modules; what they are asked lands in `bench_log`."""
    for name, text in STUB_CHECKOUT.items():
        (tmp_path / name).write_text(text)
    log = []
    monkeypatch.setattr(builtins, "bench_log", log, raising=False)
    return tmp_path, log


def test_the_updates_are_built_from_the_checkout_at_its_defaults_for_the_observations_asked(
        stub_checkout):
    import config
    stub, log = stub_checkout
    steps = bench.updates_of(stub, "state", (17,), 3, 8, "cpu", True)
    assert log == [("resolved", True), ("FENet", "state", True, 3, 8, 3, (17,), 6, "cpu")]
    assert sys.modules["config"] is config  # this checkout's modules are back
    log.clear()
    steps["fenet"]()  # one update on B chunks of each dataset, of the shape asked
    assert log == [("update", (3, 8, 17), ["agent", "expert"], ["cpu"])]
    log.clear()
    steps["wm"]()  # F_t on 2B chunks, all L rows, with the reward and no policy prior
    assert log == [("F", (6, 8, 17), 0, True, False, ["cpu"])]
    assert set(steps) == {"fenet", "wm"}


def test_the_cycle_is_built_from_the_checkout_as_a_walker_state_run_of_imitation_rl(
        stub_checkout):
    stub, log = stub_checkout
    cycle = bench.cycle_from(stub, "cpu", True, 2)
    assert log == [("resolved", True), ("env", "state", "walker_walk", "imitation_rl", 20, 0),
                   ("FENet", "state", True, 25, 50, 20, (5,), 2, "cpu"),
                   ("update", (25, 50, 5), ["agent", "expert"], ["cpu"])]  # the warm-up
    log.clear()
    began = time.perf_counter()
    t_updates, t_act, steps = cycle()  # the cycle itself, not the test episode
    explored = ("episode", "FENet", True, "Generator")  # the agent's, with noise
    assert log == [("update", (25, 50, 5), ["agent", "expert"], ["cpu"])] * 2 + [explored]
    assert steps == 20 and 0 <= t_updates + t_act <= time.perf_counter() - began
    log.clear()
    bench.cycle_from(stub, "cpu", False, 1)
    assert log[:2] == [("resolved", False), ("env", "state", "walker_walk", "imitation_rl",
                                             None, 0)]  # the task's own episode length


@pytest.mark.parametrize("tiny, amp, flags, argv", [
    (True, True, ["--compile"], ["--compile", "--tiny", "--amp"]),
    (False, False, [], [])])
def test_the_cem_action_is_built_from_the_checkout_with_the_flags_asked(stub_checkout, tiny, amp,
                                                                       flags, argv):
    stub, log = stub_checkout
    act = bench.cem_from(stub, tiny, "cpu", amp, flags)
    assert log == [("parse", argv), ("resolved", ["given"]), ("PlaNet", (64, 64, 3), 6, "cpu"),
                   ("reset",)]
    assert act()[:3] == ((64, 64, 3), "uint8", False)  # a pixel observation, no exploration
    assert act()[3] == act()[3]  # each action from the same fixed seed: the same draws


def test_bench_against_times_each_work_of_both_checkouts_and_reports_it_against_the_other(
        monkeypatch, capsys):
    import timing
    built, reported = [], []

    def builder(name):
        def build(*args):
            built.append((name, *args))
            return {"fenet": (name, args, "fenet"), "wm": (name, args, "wm")} if (
                name == "updates_of") else (name, args)
        return build
    for name in ("updates_of", "cycle_from", "cem_from"):
        monkeypatch.setattr(bench, name, builder(name))
    timed = []

    def interleaved(works, rounds):  # each label's own seconds
        timed.append(works)
        return {label: [rounds, len(str(label))] for label in works}
    monkeypatch.setattr(timing, "interleaved", interleaved)
    monkeypatch.setattr(timing, "products_work", lambda work: (("alone of", work), None))
    monkeypatch.setattr(timing, "report_against", lambda *a: reported.append(a))
    for native in (True, False):
        probed = []

        def probe(device):
            probed.append(device)
            return native
        monkeypatch.setattr(bench, "bfloat16_native", probe)
        monkeypatch.setattr(bench, "plans_int8", probe)
        built.clear(), reported.clear()
        bench.bench_against({"update", "cycle", "cem"}, "THIS", "THAT", "cpu", True, 3,
                            [(4, 9)], 2, compiled=True)
        assert probed == ["cpu", "cpu"]  # the device's own probes
        assert built[:4] == [("updates_of", code, obs, shape, 4, 9, "cpu", True)
                             for obs, shape in (("pixels", (64, 64, 3)), ("state", (17,)))
                             for code in ("THIS", "THAT")]
        assert built[4:6] == [("cycle_from", code, "cpu", True, 2) for code in ("THIS", "THAT")]
        kinds = (False, True) if native else (False,)
        assert built[6:] == [("cem_from", code, True, "cpu", amp) for code in ("THIS", "THAT")
                             for amp in kinds] + [
            ("cem_from", "THIS", True, "cpu", native, ["--compile"])] + (
            [("cem_from", "THIS", True, "cpu", False, bench.INT8)] if native else [])

        def seconds(label):
            return [3, len(str(label))]
        rows = [(f"update {obs} B=4+4 L=9", name, 3, "THIS", "THAT", seconds(("THIS", kind)),
                 seconds(("THAT", kind))) for obs in ("pixels", "state")
                for kind, name in (("fenet", "FENet imitation RL"), ("wm", "world model alone"))]
        rows += [("cycle walker_walk state", "2 imitation-RL updates plus one exploring episode",
                  3, "THIS", "THAT", seconds("THIS"), seconds("THAT"))]
        names = ("fp32", "--amp") if native else ("fp32",)
        rows += [("CEM action (pixels model)", name, 3, "THIS", "THAT", seconds(("THIS", name)),
                  seconds(("THAT", name))) for name in names]
        fast = "--amp --compile" if native else "--compile"
        against = [(fast, f"this code {fast}, that fp32")] + (
            [("alone", "this code's --amp bfloat16 products alone, that fp32"),
             ("int8", "this code --plan-int8 --compile, that fp32")] if native else [])
        rows += [("CEM action (pixels model)", name, 3, "THIS", "THAT", seconds(("THIS", key)),
                  seconds(("THAT", "fp32"))) for key, name in against]
        assert reported == rows
        cem = timed[-1]  # the works of one label each: what was built for it
        assert cem["THAT", "fp32"] == ("cem_from", ("THAT", True, "cpu", False))
        if native:
            assert cem["THIS", "alone"] == ("alone of", ("cem_from", ("THIS", True, "cpu", True)))
        assert [timed[0]["THAT", "wm"], timed[2]["THIS"]] == [
            ("updates_of", ("THAT", "pixels", (64, 64, 3), 4, 9, "cpu", True), "wm"),
            ("cycle_from", ("THIS", "cpu", True, 2))]
        timed.clear()
    capsys.readouterr()


def test_bench_cycle_times_one_cycle_of_t_steps_and_then_a_test_episode(monkeypatch):
    import config
    import timing
    monkeypatch.setattr(timing, "flops_of", lambda update: 7.0)
    began = time.perf_counter()
    t_updates, t_act, t_test, steps, flops = bench.bench_cycle(
        config.Config(tiny=True).resolved(), "cpu", 1, 20)
    assert steps == 20 and flops == 7.0
    assert 0 <= t_updates and 0 <= t_act and 0 <= t_test <= time.perf_counter() - began


@pytest.mark.parametrize("task, camera, repeat", [("quadruped_walk", 2, 2),
                                                  ("cheetah_run", 0, 4)])
def test_bench_env_rates_ours_and_raw_dm_control_by_the_clock(monkeypatch, task, camera, repeat):
    from dm_control import suite
    loaded, rendered, stepped = [], [], []

    class Raw:  # dm_control's environment as bench_env drives it
        physics = type("Physics", (), {"render": lambda self, h, w, camera_id: rendered.append(
            (h, w, camera_id))})()

        def reset(self):
            pass

        def step(self, action):
            stepped.append(action.shape)
            return type("TimeStep", (), {"last": lambda self: False})()
    real_load = suite.load

    def load(*a, **kw):  # envs.make's environment is dm_control's own, bench_env's raw one not
        loaded.append((a, kw))
        return real_load(*a, **kw) if len(loaded) == 1 else Raw()
    monkeypatch.setattr(suite, "load", load)
    clock = iter([5.0, 7.0, 10.0, 14.0])  # ours: 2 s; raw: 4 s
    real = time.perf_counter
    monkeypatch.setattr(bench.time, "perf_counter", lambda: next(clock))
    ours, raw, R = bench.bench_env(task, 6)
    monkeypatch.setattr(bench.time, "perf_counter", real)
    assert (ours, raw, R) == (3.0, 1.5, repeat)  # agent steps a second; the action repeat
    assert loaded[1:] == [(tuple(task.split("_")), {"task_kwargs": {"random": 0}})]
    assert rendered == [(64, 64, camera)] * 6 and len(stepped) == 6 * repeat


def test_the_cycles_test_episode_and_update_are_the_agents(stub_checkout):
    import timing
    stub, log = stub_checkout
    with timing.imports_from(stub):
        import config
        _, test, update = bench.cycle_of(config.Config(tiny=True).resolved(), "cpu", 2, 20)
    log.clear()
    test()
    update()
    assert log == [("episode", "FENet", False, "Generator"),  # no noise
                   ("update", (25, 50, 5), ["agent", "expert"], ["cpu"])]


def test_plans_int8_asks_the_device_and_the_checkouts_config(monkeypatch):
    probed = []
    monkeypatch.setattr(bench, "native_int8", lambda device: probed.append(device) or True)
    assert bench.plans_int8("cpu") and probed == ["cpu"]  # this checkout has --plan-int8
    monkeypatch.setattr(bench, "baseline_knows", lambda field: field != "plan_int8")
    assert not bench.plans_int8("cpu")  # a checkout of before it


def test_the_chunks_and_the_updates_are_on_the_device_asked(stub_checkout):
    b = bench.batch((17,), 3, 8, 6, "meta")  # "meta": a device other than the CPU, on any machine
    assert tuple(b["obs"].shape) == (3, 8, 17) and "state" not in b and len(b) > 2
    assert {t.device.type for t in b.values()} == {"meta"}
    stub, log = stub_checkout
    steps = bench.updates_of(stub, "state", (17,), 3, 8, "meta", True)
    steps["fenet"]()
    steps["wm"]()
    assert log[-2:] == [("update", (3, 8, 17), ["agent", "expert"], ["meta"]),
                        ("F", (6, 8, 17), 0, True, False, ["meta"])]


def test_a_checkout_of_before_the_newer_signatures_is_still_timed(stub_checkout):
    stub, log = stub_checkout
    # free_energy without with_policy_prior (its F_t had the prior): called without it
    (stub / "losses.py").write_text(STUB_CHECKOUT["losses.py"].replace(
        ", with_policy_prior=True):", "):").replace("with_policy_prior,", "None,"))
    bench.updates_of(stub, "state", (17,), 3, 8, "cpu", True)["wm"]()
    assert log[-1] == ("F", (6, 8, 17), 0, True, None, ["cpu"])
    # parse giving (cfg, run_dir, parser), before it kept the flags given: resolved() bare
    (stub / "train.py").write_text(STUB_CHECKOUT["train.py"].replace(
        'return cls(), None, None, {"given"}', "return cls(), None, None"))
    log.clear()
    act = bench.cem_from(stub, True, "cpu", False)
    assert log[:2] == [("parse", ["--tiny"]), ("resolved", None)] and act()[2] is False
    # rssm without native_bfloat16: such a checkout planned in bfloat16 everywhere
    import timing
    (stub / "rssm.py").write_text("")
    with timing.imports_from(stub):
        assert bench.bfloat16_native("cpu") is True
    (stub / "rssm.py").write_text("native_bfloat16 = lambda device: device == 'bf16 here'\n")
    with timing.imports_from(stub):
        assert bench.bfloat16_native("bf16 here") is True and bench.bfloat16_native("cpu") is False


def test_a_state_model_plans_from_a_float_observation(stub_checkout):
    import timing
    stub, log = stub_checkout
    with timing.imports_from(stub):
        act = bench.planet_act(True, (5,), "cpu")
    assert act()[:2] == ((5,), "float32")
    assert log[0] == ("parse", ["--tiny"]) and ("PlaNet", (5,), 6, "cpu") in log  # fp32 default


def scripted_bench(monkeypatch, per_round=(), onednn=False):
    """bench.main's measurements as stand-ins, on a CPU with neither bfloat16 nor int8
    products; what main asks of them lands in the list returned. Each answer is fixed, so each
    printed number can be checked by hand. per_round: {work's name: its seconds in each round,
    repeated as the rounds need}, beside and over the defaults below. onednn: the product also
    through oneDNN's linear (timing.onednn_matmul_work), at 250 GFLOPS; else none."""
    import timing
    calls = []

    def work(*labels):  # a work that says what it was built as
        fn = lambda: None  # noqa: E731
        fn.labels = labels
        return fn

    def planet_act(tiny, shape, device, amp=False, planner=()):
        calls.append(("planet", tiny, shape, device, amp, list(planner)))
        return work("planet", tuple(planner))

    # seconds: matmul at 100 GFLOPS; fp32 1.5 s, compiled 1.4 s; any other (products) 1.25 s
    per_round = {"matmul": [timing.MATMUL_FLOP / 100e9], "fp32": [1.5], "--compile": [1.4],
                 bench.ONEDNN: [timing.MATMUL_FLOP / 250e9], **dict(per_round)}

    def interleaved(works, rounds):
        calls.append(("rounds", rounds, list(works)))
        seconds = {n: per_round.get(n, [1.25]) for n in works}
        return {n: [t[i % len(t)] for i in range(rounds)] for n, t in seconds.items()}
    as_machine(monkeypatch, bfloat16=False, int8=False)
    monkeypatch.setattr(bench, "bench_updates", lambda cfg, shape, B, L, device, repeats: (
        calls.append(("updates", cfg.obs, cfg.amp, cfg.tiny, shape, B, L, device, repeats))
        or (1.5, 0.25)))
    monkeypatch.setattr(bench, "bench_cycle", lambda base, device, C, steps: (
        calls.append(("cycle", base.tiny, device, C, steps)) or (10.0, 5.0, 2.0, 500, 2e9)))
    monkeypatch.setattr(bench, "planet_act", planet_act)
    monkeypatch.setattr(bench, "bench_env", lambda task, steps: (
        calls.append(("env", task, steps)) or (120.0, 80.0, 4)))
    monkeypatch.setattr(timing, "matmul_gflops", lambda device: 100.0)
    monkeypatch.setattr(timing, "flops_of", lambda act: 1.2e11)
    monkeypatch.setattr(timing, "products_work", lambda act: (work("products"), 1088))
    monkeypatch.setattr(timing, "matmul_work", lambda device: work("matmul"))
    monkeypatch.setattr(timing, "onednn_matmul_work",
                        lambda device: work("onednn") if onednn else None)
    monkeypatch.setattr(timing, "onednn_matmul_gflops",
                        lambda device: 250.0 if onednn else None)
    monkeypatch.setattr(timing, "interleaved", interleaved)
    monkeypatch.setattr(timing, "timed", lambda fn, repeats: (
        calls.append(("timed", fn.labels, repeats)) or (1.0 if "300" in fn.labels[1] else 6.0)))
    return calls


def test_bench_at_its_defaults_times_every_part_at_the_papers_sizes_and_prints_the_arithmetic(
        monkeypatch, capsys):
    calls = scripted_bench(monkeypatch)
    bench.main([])  # every part, kaixhin left out without --kaixhin: the defaults a user gets
    out = capsys.readouterr().out.splitlines()
    assert re.fullmatch(r"# fenet bench  \d{4}-\d\d-\d\d \d\d:\d\d  code \S.*  torch \S+  "
                        r"device cpu  \S.*  threads \d+  malloc \S.*", out[0]), out[0]
    assert out[1] == ("update pixels --amp: not timed: this cpu has no native bfloat16, so --amp "
                      "runs the convolutions in float32")
    updates = [("updates", obs, False, False, shape, B, L, "cpu", 2)  # --repeats 2
               for obs, shape in (("pixels", (64, 64, 3)), ("state", (17,)))
               for B, L in ((25, 50), (8, 20))]
    assert calls[:5] == [*updates, ("cycle", False, "cpu", 100, None)]  # C = 100, the paper's
    import experiments
    planner = experiments.load_spec("planner")["planner"]
    cpu, paper = planner["cpu"], planner["paper"]
    assert calls[5:8] == [("planet", False, (64, 64, 3), "cpu", False, []),
                          ("rounds", 4, ["matmul", "fp32", "products alone (its 1088 products "
                                         "in its order, nothing between)"]),
                          ("planet", False, (24,), "cpu", False, cpu)]
    plain = [f for f in paper if f not in ("--plan-amp", "--compile")]  # the float32 round
    assert calls[-2:] == [("timed", ("planet", tuple(plain)), 2), ("env", "cheetah_run", 300)]
    assert "update pixels       B=25+25 L=50: FENet imitation RL 1.500 s; world model alone (F_t " \
           "on 50 chunks, no burn-in) 0.250 s" in out
    assert ("cycle walker_walk state: 100 imitation-RL updates 10.0 s + one 500-step episode of "
            "acting 5.0 s = 15.0 s per episode cycle; a test episode 2.0 s; an update is 2.00 "
            "GFLOP, so at the fp32 matmul rate (100 GFLOPS) the 100 updates take at least "
            "2.0 s") in out
    assert ("CEM action (pixels model): 1500 ms; 120.0 GFLOP; matmul (1000x200)@(200x600) fp32 "
            "100 GFLOPS, so the fp32 limit is 1200 ms: 80% of it reached (medians of 4 "
            "interleaved rounds; per round 80-80%)") in out
    assert any(line.startswith("CEM action (pixels model) products alone (its 1088 products")
               and line.endswith(": 96% of it reached (medians of 4 interleaved rounds; per "
                                 "round 96-96%)") for line in out)
    assert ("CEM action over its products alone (the time of all that is not a product): fp32 "
            "x1.20 (median per round)") in out
    assert ("CEM action (walker state model) --plan-amp --compile: experiments.toml's paper "
            f"preset 6000 ms, its cpu preset ({' '.join(cpu)}) 1000 ms: x6.0 less") in out
    assert ("CEM action (walker state model) float32: experiments.toml's paper preset 6000 ms, "
            f"its cpu preset ({' '.join(cpu[:6])}) 1000 ms: x6.0 less") in out
    assert ("CEM action --amp: not timed: this cpu has no native bfloat16, so --amp and "
            "--plan-amp plan in float32 (the lines above)") in out
    assert cpu[6:] == ["--plan-amp", "--compile"]  # what the float32 round leaves out
    assert ("env cheetah_run R=4: 120.0 agent steps/s with fast 64x64 pixels; raw simulator + "
            "default render 80.0/s") in out
    assert not any("Kaixhin" in line for line in out)
    assert not any("oneDNN" in line for line in out)  # none on this machine


def test_bench_prints_the_fp32_limit_through_onednn_too_where_torch_has_it(monkeypatch, capsys):
    calls = scripted_bench(monkeypatch, onednn=True)
    bench.main(["--parts", "cycle,cem", "--compile"])
    out = capsys.readouterr().out.splitlines()
    rounds = next(c for c in calls if c[0] == "rounds")
    assert bench.ONEDNN in rounds[2]  # timed in the same rounds as torch.mm's product
    assert ("cycle walker_walk state: 100 imitation-RL updates 10.0 s + one 500-step episode of "
            "acting 5.0 s = 15.0 s per episode cycle; a test episode 2.0 s; an update is 2.00 "
            "GFLOP, so at the fp32 matmul rate (100 GFLOPS) the 100 updates take at least "
            "2.0 s (at oneDNN's fp32 rate, 250 GFLOPS, at least 0.8 s)") in out
    # 120 GFLOP at 250 GFLOPS: 480 ms; --compile's 1.4 s reaches 34% of it
    assert ("matmul (1000x200)@(200x600) fp32 through oneDNN's linear: 250 GFLOPS, x2.50 "
            "torch.mm's; at that rate the fp32 limit is 480 ms, and the CEM action --compile "
            "reaches 34% of it (per round 34-34%)") in out
    assert not any(line.startswith("CEM action (pixels model) oneDNN") for line in out)


def test_bench_names_what_it_refuses_and_the_fix(monkeypatch, capsys, tmp_path):
    calls = scripted_bench(monkeypatch)
    for argv, message in (
            (["--parts", "cyle,cem"], "--parts: unknown ['cyle']; choose from update, cycle, "
                                      "cem, env, kaixhin"),
            (["--code", str(tmp_path)], f"--code {tmp_path}: no fenet.py there; give a "
                                        "checkout of this project"),
            (["--against", str(tmp_path)], f"--against {tmp_path}: no fenet.py there; give a "
                                           "checkout of this project"),
            (["--against", str(Path(bench.__file__).parent), "--parts", "env"],
             "--against times the update, cycle and cem parts: add one of them to --parts")):
        with pytest.raises(SystemExit) as e:
            bench.main(argv)
        assert e.value.code == 2 and capsys.readouterr().err.endswith(f"error: {message}\n")
    assert calls == []  # before any timing
    # --kaixhin without the kaixhin part: its folder is not read
    bench.main(["--parts", "env", "--kaixhin", str(tmp_path)])
    assert calls == [("env", "cheetah_run", 300)]


def test_bench_code_imports_from_the_checkout_named_first_and_threads_are_set(monkeypatch,
                                                                              tmp_path):
    scripted_bench(monkeypatch)
    (tmp_path / "fenet.py").write_text("")
    monkeypatch.setattr(sys, "path", list(sys.path))
    threads = []
    monkeypatch.setattr(bench.torch, "set_num_threads", threads.append)
    bench.main(["--code", str(tmp_path / ".." / tmp_path.name), "--parts", "env"])
    assert sys.path[0] == str(tmp_path.resolve()) and threads == []  # torch's choice
    bench.main(["--threads", "3", "--parts", "env"])
    assert threads == [3]


def test_bench_against_hands_its_parts_to_bench_against_and_times_them_once(monkeypatch,
                                                                           tmp_path):
    calls = scripted_bench(monkeypatch)
    monkeypatch.setattr(bench, "bench_against",  # the parts as given (main then drops them)
                        lambda parts, *a: calls.append(("against", set(parts), *a)))
    (tmp_path / "fenet.py").write_text("")
    this = Path(bench.__file__).resolve().parent
    bench.main(["--against", str(tmp_path / ".." / tmp_path.name), "--parts", "update,env",
                "--compile"])
    assert calls == [("against", {"update", "env"}, this, tmp_path.resolve(), "cpu",
                      False, 4, [(25, 50), (8, 20)], 100, True), ("env", "cheetah_run", 300)]
    calls.clear()
    bench.main(["--against", str(tmp_path), "--parts", "cem"])  # each of the three parts alone
    assert [c[:2] for c in calls] == [("against", {"cem"})]
    calls.clear()
    bench.main(["--against", str(tmp_path), "--parts", "cycle", "--tiny", "--rounds", "2",
                "--updates", "7", "--device", "meta"])
    assert calls == [("against", {"cycle"}, this, tmp_path.resolve(), "meta", True, 2, [(3, 8)],
                      2, False)]  # --tiny: 2 updates a cycle


def test_bench_where_bfloat16_and_int8_are_native_reads_each_precision_against_fp32(
        monkeypatch, capsys):
    calls = scripted_bench(monkeypatch)
    as_machine(monkeypatch, bfloat16=True, int8=True)
    probed = []
    monkeypatch.setattr(bench, "bfloat16_native", lambda device: probed.append(device) or True)
    bench.main(["--parts", "update,cem", "--compile", "--rounds", "3", "--repeats", "1"])
    assert probed == ["cpu", "cpu"]  # the update part's and the cem part's
    out = capsys.readouterr().out.splitlines()
    pixels = [c[4:] for c in calls if c[0] == "planet" and c[2] == (64, 64, 3)]
    assert pixels == [(False, []), (False, ["--compile"]), (True, []), (True, ["--compile"]),
                      (False, ["--plan-int8", "--compile"])]  # fp32 first, then in round order
    assert {c[1:4] for c in calls if c[0] == "planet"} == {(False, (64, 64, 3), "cpu"),
                                                          (False, (24,), "cpu")}  # not --tiny
    amp = [c for c in calls if c[0] == "updates" and c[2]]
    assert amp == [("updates", "pixels", True, False, (64, 64, 3), 25, 50, "cpu", 1)]  # one size
    rounds, = [c for c in calls if c[0] == "rounds"]
    assert rounds[1] == 3 and rounds[2][-4:] == [
        "--amp", "--amp: its bfloat16 products alone (the least any bfloat16 planner of these "
        "products can take)", "--amp --compile", "--plan-int8 --compile"]
    assert ("CEM action (pixels model) --compile: 1400 ms; 120.0 GFLOP (the plain planner's; "
            "this form multiplies W_hh h_0 once, not J times); matmul (1000x200)@(200x600) fp32 "
            "100 GFLOPS, so the fp32 limit is 1200 ms: 86% of it reached (medians of 3 "
            "interleaved rounds; per round 86-86%)") in out
    assert ("CEM action over its products alone (the time of all that is not a product): fp32 "
            "x1.20, --compile x1.12 (median per round)") in out
    assert ("CEM action --amp --compile: 1250 ms, x0.83 of fp32 (median per round, 0.83-0.83; 3 "
            "interleaved rounds)") in out
    assert sum("of fp32 (median per round" in line for line in out) == 4
    assert not any("not timed" in line for line in out)


def test_bench_gives_each_measurement_the_device_and_the_tiny_sizes(monkeypatch, capsys):
    calls = scripted_bench(monkeypatch)
    import timing
    asked = []
    for name in ("matmul_gflops", "matmul_work"):
        measure = getattr(timing, name)
        monkeypatch.setattr(timing, name, lambda device, m=measure, n=name: (
            asked.append((n, device)) or m(device)))
    monkeypatch.setattr(bench, "native_int8", lambda device: asked.append(("int8", device)))
    bench.main(["--tiny", "--device", "meta", "--parts", "cycle,cem,env", "--compile",
                "--updates", "7", "--rounds", "5"])
    assert calls[-1] == ("env", "cheetah_run", 20)  # --tiny: 20 steps
    assert calls[0] == ("cycle", True, "meta", 2, 20)  # --tiny: 2 updates, 20-step episodes
    assert {c[1:4] for c in calls if c[0] == "planet"} == {(True, (64, 64, 3), "meta"),
                                                          (True, (24,), "meta")}
    assert [c[1] for c in calls if c[0] == "rounds"] == [1]  # --tiny: one round
    assert asked == [("matmul_gflops", "meta"), ("matmul_work", "meta"), ("int8", "meta")]


def test_bench_says_why_it_plans_int8_in_float32_and_times_an_old_checkout_in_float32(
        monkeypatch, capsys):
    from int8 import NOT_NATIVE_INT8
    scripted_bench(monkeypatch)
    probed = []
    monkeypatch.setattr(bench, "native_int8", lambda device: probed.append(device) and False)
    bench.main(["--parts", "cem", "--compile"])
    out = capsys.readouterr().out.splitlines()
    assert probed == ["cpu", "cpu"]  # plans_int8's, then the line's
    assert (f"CEM action --plan-int8 --compile: not timed: this cpu has {NOT_NATIVE_INT8}, so "
            "--plan-int8 plans in float32") in out
    # a checkout of before --plan-amp (--code DIR): its state planners in float32 only
    monkeypatch.setattr(bench, "baseline_knows", lambda field: False)
    bench.main(["--parts", "cem"])
    state = [line for line in capsys.readouterr().out.splitlines() if "walker state" in line]
    assert len(state) == 1 and state[0].startswith("CEM action (walker state model) float32: ")


def test_bench_reads_each_of_ours_against_kaixhin_planet_per_round(monkeypatch, capsys, tmp_path):
    calls = scripted_bench(monkeypatch, {"theirs": [2.0, 4.0, 2.0], "": [1.0]})  # x0.5, .25, .5
    monkeypatch.setattr(bench.kaixhin, "load", lambda d: calls.append(("load", d)) or ("M", "P"))
    monkeypatch.setattr(bench.kaixhin, "world_model_update", lambda models, shape, B, L, device: (
        calls.append(("theirs wm", models, shape, B, L, device))))
    monkeypatch.setattr(bench.kaixhin, "planner_action", lambda models, planner, device, tiny: (
        calls.append(("theirs cem", models, planner, device, tiny))))
    monkeypatch.setattr(bench, "fenet_agent", lambda cfg, shape, B, L, device: (
        calls.append(("ours", cfg.obs, cfg.amp, shape, B, L, device)) or ("agent", cfg)))
    monkeypatch.setattr(bench, "world_model_update", lambda agent, cfg, shape, B, L, device: (
        calls.append(("ours wm", device)) or (lambda: None)))
    probed = []
    monkeypatch.setattr(bench, "bfloat16_native", lambda device: probed.append(device) and False)
    bench.main(["--parts", "kaixhin", "--kaixhin", str(tmp_path), "--rounds", "3"])
    out = [line for line in capsys.readouterr().out.splitlines() if "Kaixhin" in line]
    assert probed == ["cpu"]
    assert calls[:5] == [("load", str(tmp_path)),
                         ("ours", "pixels", False, (64, 64, 3), 50, 50, "cpu"), ("ours wm", "cpu"),
                         ("theirs wm", "M", (64, 64, 3), 50, 50, "cpu"),
                         ("rounds", 3, ["theirs", ""])]
    assert ("theirs cem", "M", "P", "cpu", False) in calls
    assert out[0] == ("world-model update pixels B=50 L=50: fenet 1.000 s, Kaixhin/PlaNet 2.000 s "
                      "(fp32; medians of 3 interleaved rounds): x0.50 per round (range "
                      "0.25-0.50)")
    assert out[1].startswith("world-model update state B=50 L=50: fenet 1.000 s")
    assert out[2].startswith("CEM action: fenet 1.000 s, Kaixhin/PlaNet 2.000 s") and len(out) == 3
    calls.clear()
    bench.main(["--parts", "kaixhin", "--kaixhin", str(tmp_path), "--tiny", "--rounds", "3"])
    out = [line for line in capsys.readouterr().out.splitlines() if "Kaixhin" in line]
    assert ("ours", "state", False, (17,), 6, 8, "cpu") in calls
    assert {c[1] for c in calls if c[0] == "rounds"} == {1}  # --tiny: one round
    assert all(line.endswith("(range 0.50-0.50)  (--tiny: our networks are tiny, theirs full: "
                             "no ratio to read)") for line in out) and len(out) == 3
    # where bfloat16 and int8 are native, with --compile: --amp rows beside fp32's
    monkeypatch.setattr(bench, "bfloat16_native", lambda device: True)
    monkeypatch.setattr(bench, "native_int8", lambda device: probed.append(device) or True)
    calls.clear()
    probed.clear()
    bench.main(["--parts", "kaixhin", "--kaixhin", str(tmp_path), "--compile", "--device", "meta"])
    assert [c[1:3] for c in calls if c[0] == "ours"] == [("pixels", False), ("pixels", True),
                                                        ("state", False)]
    assert {c for c in calls if c[0] == "ours wm"} == {("ours wm", "meta")}
    assert [c[4:] for c in calls if c[0] == "planet"] == [
        (False, []), (True, []), (True, ["--compile"]), (False, ["--plan-int8", "--compile"])]
    assert {c[1:4] for c in calls if c[0] == "planet"} == {(False, (64, 64, 3), "meta")}
    assert probed == ["meta"]  # the int8 probe's


def test_bench_ends_with_its_peak_memory_and_cudas_where_there_is_one(monkeypatch, capsys):
    scripted_bench(monkeypatch)
    usage = type("Usage", (), {"ru_maxrss": 2048 * 1024})()  # KiB on Linux
    monkeypatch.setattr(bench.resource, "getrusage", lambda who: usage)
    monkeypatch.setattr(bench.torch.cuda, "is_available", lambda: False)
    bench.main(["--parts", "env"])
    assert capsys.readouterr().out.splitlines()[-1] == "peak memory: 2048 MiB RSS"
    monkeypatch.setattr(bench.torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(bench.torch.cuda, "max_memory_allocated", lambda: 3 * 2**20)
    bench.main(["--parts", "env"])
    assert capsys.readouterr().out.splitlines()[-1] == "peak memory: 2048 MiB RSS, CUDA 3 MiB"
