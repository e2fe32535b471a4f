"""Speed benchmark: prints numbers, asserts nothing (timings never belong in tests).

    python bench.py --threads 1 --parts cycle     # the unit of every CPU experiment
    python bench.py --kaixhin ../shared/anchors/kaixhin-planet   # Kaixhin/PlaNet, same process
    python bench.py --code /tmp/old --parts cycle # another checkout's modules: commits back to back
    python bench.py --against /tmp/old --parts update,cycle,cem  # both in one process, interleaved
    python bench.py --device cuda
    python bench.py --tiny                        # seconds; checks the script itself runs

Parts (--parts, comma-separated; default all):
    update   seconds per FENet imitation-RL update and per world-model (F_t) update, pixels
             (also --amp) and states
    cycle    one episode cycle of a state run: C imitation-RL updates (B=25+25, L=50) plus one
             500-step walker_walk episode of acting, and one test episode apart; an update's
             FLOPs and the least time the C updates can take at this machine's matmul rate
             (torch.mm's, and on a CPU oneDNN's linear's)
    cem      one CEM action of the PlaNet baseline (H=12, I=10, J=1000, K=100), fp32 (and with
             --compile): its FLOPs, this machine's fp32 matmul rate timed in the same --rounds
             and the fraction of that limit reached, and on a CPU the same product through
             oneDNN's linear (torch.mm's BLAS can run below the machine's fp32 rate: MKL on a
             Zen 5 AMD ran at AVX2's); --amp where bfloat16 is native (AMX, AVX512_BF16, a
             GPU), with its bfloat16 products alone (the least any bfloat16
             planner of them can take), and with --compile --amp --compile and, on a CPU,
             --plan-int8 --compile, each against fp32 in the same rounds; and a state-model CEM
             action at the paper's planner against experiments.toml's cpu preset
    env      agent steps/s against the raw simulator-plus-render rate
    kaixhin  with --kaixhin DIR: Kaixhin/PlaNet's world-model update (as its main.py computes
             it) and its planner, imported from DIR at run time, beside ours, with the ratio
Timings vary across machines and sessions: compare only numbers printed by one run (or runs
back to back on one machine), never against numbers written down elsewhere. On a shared VM even
runs back to back differ by 10-50%: `--against DIR` builds the update, cycle and cem parts' agents
of this code and of the checkout in DIR side by side in one process and times them in alternating
rounds, printing the ratio of each round, which that noise leaves nearly untouched.
"""
import argparse
import dataclasses
import importlib.util
import inspect
import platform
import resource
import sys
import time
from statistics import median
from pathlib import Path

import numpy as np
import torch

import kaixhin
import timing
from int8 import NOT_NATIVE_INT8, native_int8  # the machine's, whichever checkout is timed
from runtime import malloc, refuse_below_one, resolve_device

PARTS = ("update", "cycle", "cem", "env", "kaixhin")


def load_module(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def batch(obs_shape, B, L, A, device):
    """replay.random_chunks as tensors on the device, as Agent.batch_to_torch makes them. This
    checkout's replay.py, also under --code (an older checkout may lack random_chunks)."""
    replay = load_module(Path(__file__).with_name("replay.py"), "bench_replay")
    chunks = replay.random_chunks(B, L, obs_shape, A)
    obs = chunks.pop("image" if len(obs_shape) == 3 else "state")
    return {"obs": torch.as_tensor(obs, device=device),
            **{k: torch.as_tensor(v, device=device) for k, v in chunks.items()}}


def fenet_agent(cfg, obs_shape, B, L, device, action_dim=6):
    """FENet imitation RL at chunk length L, burn-in 20 of 50 as the paper (40% of shorter L)."""
    from fenet import FENet
    cfg = dataclasses.replace(cfg, chunk_length=L, batch_size=B,
                              burn_in=min(cfg.burn_in, 2 * L // 5))
    return FENet(cfg, obs_shape, action_dim, device), cfg


def update_steps(cfg, obs_shape, B, L, device):
    """{'fenet': one FENet update (imitation_rl: B per dataset), 'wm': one world-model (F_t)
    update on 2B chunks without burn-in, i.e. over all L rows, as a PlaNet update computes it}."""
    agent, cfg = fenet_agent(cfg, obs_shape, B, L, device)
    e, a = batch(obs_shape, B, L, 6, device), batch(obs_shape, B, L, 6, device)
    return {"fenet": lambda: agent.update(e, a, {"expert", "agent"}),
            "wm": world_model_update(agent, cfg, obs_shape, 2 * B, L, device)}


def bench_updates(cfg, obs_shape, B, L, device, repeats):
    """Seconds per call of each of update_steps: (FENet update, world-model update)."""
    steps = update_steps(cfg, obs_shape, B, L, device)
    return timing.timed(steps["fenet"], repeats), timing.timed(steps["wm"], repeats)


def world_model_update(agent, cfg, obs_shape, B, L, device):
    """One PlaNet-style step of F_t (with reward, no policy prior, no burn-in) on B chunks."""
    import losses
    params = [*agent.nets.param_groups()["theta"], *agent.nets.param_groups()["phi"]]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    b = batch(obs_shape, B, L, 6, device)
    no_burn_in = dataclasses.replace(cfg, burn_in=0)

    # an older checkout's free_energy may lack with_policy_prior (its F_t then had the prior)
    no_prior = ({"with_policy_prior": False}
                if "with_policy_prior" in inspect.signature(losses.free_energy).parameters else {})

    def step():
        loss, _, _ = losses.free_energy(agent.nets, b, no_burn_in, with_reward=True, **no_prior)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
    return step


def updates_of(directory, obs, shape, B, L, device, tiny):
    """update_steps built from the modules of the checkout in `directory`, at that checkout's
    Config defaults."""
    with timing.imports_from(directory):
        import config
        cfg = dataclasses.replace(config.Config(tiny=tiny).resolved(), obs=obs)
        return update_steps(cfg, shape, B, L, device)


def cycle_from(directory, device, tiny, updates):
    """One episode cycle (cycle_of) built from the checkout in `directory`."""
    with timing.imports_from(directory):
        import config
        return cycle_of(config.Config(tiny=tiny).resolved(), device, updates,
                        20 if tiny else None)[0]


def bfloat16_native(device):
    """rssm.native_bfloat16 of the modules imported now; a checkout from before the probe
    (--code DIR) planned in bfloat16 everywhere."""
    import rssm
    return getattr(rssm, "native_bfloat16", lambda d: True)(device)


def cem_from(directory, tiny, device, amp, flags=()):
    """planet_act (the pixels model, the paper's planner) built from the checkout in
    `directory`, with --amp and any other of its flags (e.g. --compile)."""
    with timing.imports_from(directory):
        return planet_act(tiny, (64, 64, 3), device, amp, list(flags))


INT8 = ["--plan-int8", "--compile"]  # PlaNet's CEM rollout with int8 products, compiled
ONEDNN = "oneDNN's linear"  # timing.onednn_matmul_work: torch.mm's product, not through MKL


def baseline_knows(field):
    """Whether the imported checkout's BaselineConfig has this field (--code DIR: a checkout
    of before --plan-amp or --plan-int8 lacks it)."""
    from baselines import BaselineConfig
    return field in {f.name for f in dataclasses.fields(BaselineConfig)}


def plans_int8(device):
    """Whether --plan-int8 plans in int8 here: on a CPU with int8 products (int8.native_int8),
    in a checkout that has the flag."""
    return native_int8(device) and baseline_knows("plan_int8")


def bench_against(parts, this, other, device, tiny, rounds, sizes, updates, compiled=False):
    """Print this code's and the other checkout's times of the update part (per observation
    kind), of the cycle part and of a CEM action (fp32, --amp; with `compiled` also this code's
    --amp --compile and, on a CPU, --plan-int8 --compile against the other's fp32, issue 12's
    target; where bfloat16 is native also this code's --amp products alone against the other's
    fp32, the floor under bfloat16's time) from interleaved rounds in one process, with the
    ratio this / other of each round."""
    if "update" in parts:
        for obs, shape in (("pixels", (64, 64, 3)), ("state", (17,))):
            B, L = sizes[0]
            works = {(code, kind): fn for code in (this, other)
                     for kind, fn in updates_of(code, obs, shape, B, L, device, tiny).items()}
            seconds = timing.interleaved(works, rounds)
            for kind, name in (("fenet", "FENet imitation RL"), ("wm", "world model alone")):
                timing.report_against(f"update {obs} B={B}+{B} L={L}", name, rounds, this, other,
                               seconds[this, kind], seconds[other, kind])
    if "cycle" in parts:
        works = {code: cycle_from(code, device, tiny, updates) for code in (this, other)}
        seconds = timing.interleaved(works, rounds)
        timing.report_against("cycle walker_walk state", f"{updates} imitation-RL updates plus one "
                       "exploring episode", rounds, this, other, seconds[this], seconds[other])
    if "cem" in parts:
        native = bfloat16_native(device)  # else --amp plans in float32 (this code)
        kinds = ("fp32", "--amp") if native else ("fp32",)
        works = {(code, name): cem_from(code, tiny, device, name == "--amp")
                 for code in (this, other) for name in kinds}
        fast = "--amp --compile" if native else "--compile"
        if compiled:  # the first round, a warm-up, compiles
            works[this, fast] = cem_from(this, tiny, device, native, ["--compile"])
        if native:  # the floor under issue 12's 0.33x: --amp's bfloat16 products, nothing else
            works[this, "alone"] = timing.products_work(works[this, "--amp"])[0]
        if compiled and plans_int8(device):  # int8 products (int8.py)
            works[this, "int8"] = cem_from(this, tiny, device, False, INT8)
        seconds = timing.interleaved(works, rounds)
        for name in kinds:
            timing.report_against("CEM action (pixels model)", name, rounds, this, other,
                                  seconds[this, name], seconds[other, name])
        against_fp32 = {fast: f"this code {fast}, that fp32",
                        "alone": "this code's --amp bfloat16 products alone, that fp32",
                        "int8": f"this code {' '.join(INT8)}, that fp32"}
        for key in [k for k in against_fp32 if (this, k) in works]:
            timing.report_against("CEM action (pixels model)", against_fp32[key], rounds, this,
                                  other, seconds[this, key], seconds[other, "fp32"])


def cycle_of(cfg, device, updates, max_steps):
    """(cycle, test, update): cycle() runs `updates` FENet imitation-RL updates on B=25+25
    chunks of L=50 of a walker_walk state run plus one exploring episode and returns (seconds of
    the updates, seconds of acting, agent steps); test() plays one test episode (no noise);
    update() is one of those updates."""
    import train
    cfg = dataclasses.replace(cfg, obs="state", task="walker_walk", mode="imitation_rl",
                              max_episode_steps=max_steps)
    env = train.make_env(cfg, 0)
    shape = env.reset()["state"].shape
    agent, cfg = fenet_agent(cfg, shape, cfg.batch_size, cfg.chunk_length, device,
                             env.action_dim)
    e, a = (batch(shape, cfg.batch_size, cfg.chunk_length, env.action_dim, device)
            for _ in range(2))
    rng = np.random.default_rng(0)
    agent.update(e, a, {"expert", "agent"})  # warm-up

    def cycle():
        t = time.perf_counter()
        for _ in range(updates):
            agent.update(e, a, {"expert", "agent"})
        timing.sync()
        t_updates = time.perf_counter() - t
        t = time.perf_counter()
        episode, _ = train.run_episode(env, agent, True, rng)
        return t_updates, time.perf_counter() - t, len(episode["action"]) - 1
    return (cycle, lambda: train.run_episode(env, agent, False, rng),
            lambda: agent.update(e, a, {"expert", "agent"}))


def bench_cycle(cfg, device, updates, max_steps):
    """An episode cycle (cycle_of) and one test episode: (updates s, acting s, test s, steps,
    FLOPs of one update)."""
    cycle, test, update = cycle_of(cfg, device, updates, max_steps)
    t_updates, t_act, steps = cycle()
    t = time.perf_counter()
    test()
    return t_updates, t_act, time.perf_counter() - t, steps, timing.flops_of(update)


def planet_act(tiny, obs_shape, device, amp=False, planner=()):
    """act() of the PlaNet baseline at the paper's planner settings, or with the flags of a
    planner preset (experiments.toml's [planners], e.g. ["--candidates", "300", ...])."""
    import train
    from baselines import BaselineConfig, PlaNetAgent
    argv = [*planner, *(["--tiny"] if tiny else []), *(["--amp"] if amp else [])]
    parsed = train.parse(argv, BaselineConfig)  # the planner's flags, as a run reads them
    # (cfg, run_dir, parser) in checkouts of before the flags given were kept (--code DIR)
    cfg = parsed[0].resolved(parsed[3]) if len(parsed) == 4 else parsed[0].resolved()
    agent = PlaNetAgent(cfg, obs_shape, 6, device)
    agent.reset()
    obs = np.zeros(obs_shape, np.uint8 if len(obs_shape) == 3 else np.float32)
    return lambda: agent.act(obs, False, np.random.default_rng(0))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu", help="cpu or cuda (default: cpu)")
    p.add_argument("--repeats", type=int, default=2,
                   help="calls averaged per timing, after a warm-up (default 2)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--parts", default="update,cycle,cem,env,kaixhin",
                   help=f"comma-separated, of {', '.join(PARTS)}")
    p.add_argument("--updates", type=int, default=100, help="C, updates per cycle (paper: 100)")
    p.add_argument("--kaixhin", metavar="DIR", help="folder with Kaixhin/PlaNet's models.py and "
                   "planner.py (e.g. ../shared/anchors/kaixhin-planet), timed beside ours")
    p.add_argument("--code", metavar="DIR", help="import fenet's modules from this checkout "
                   "instead (time another commit back to back with this one)")
    p.add_argument("--against", metavar="DIR", help="the update, cycle and cem parts: this code "
                   "and the checkout in DIR built in one process, timed in --rounds alternating "
                   "rounds")
    p.add_argument("--rounds", type=int, default=4, help="rounds of --against and of the kaixhin "
                   "part (after a warm-up)")
    p.add_argument("--compile", action="store_true", help="the cem and kaixhin parts: also time "
                   "PlaNet's rollout through torch.compile (--compile; a minute to compile)")
    p.add_argument("--tiny", action="store_true", help="tiny sizes: checks the script runs")
    p.add_argument("--task", default="cheetah_run", help="the env part's task")
    args = p.parse_args(argv)
    parts = set(args.parts.split(","))
    refuse_below_one(p, args, ("repeats", "threads", "updates", "rounds"))
    if parts - set(PARTS):
        p.error(f"--parts: unknown {sorted(parts - set(PARTS))}; choose from {', '.join(PARTS)}")
    if "kaixhin" in parts and args.kaixhin:
        theirs_modules = kaixhin.load(args.kaixhin)  # a bad folder fails before any timing
    else:
        parts.discard("kaixhin")
    for flag, folder in (("--code", args.code), ("--against", args.against)):
        if folder and not (Path(folder) / "fenet.py").is_file():
            p.error(f"{flag} {folder}: no fenet.py there; give a checkout of this project")
    if args.against and not parts & {"update", "cycle", "cem"}:
        p.error("--against times the update, cycle and cem parts: add one of them to --parts")
    try:
        torch.device(resolve_device(args.device))
    except ValueError as e:
        p.error(str(e))
    except RuntimeError:  # torch's long list of device types
        p.error(f"--device {args.device}: not a device torch knows; give cpu or cuda")
    if args.code:
        sys.path.insert(0, str(Path(args.code).resolve()))
    if args.threads:
        torch.set_num_threads(args.threads)
    import envs
    from config import Config
    envs.use_headless_gl()
    if "env" in parts:
        try:
            envs.split_task(args.task)  # an unknown task fails now, not after the other parts
        except ValueError as e:
            p.error(str(e))
    base = Config(tiny=args.tiny).resolved()
    device, tiny = args.device, args.tiny
    print(f"# fenet bench  {time.strftime('%Y-%m-%d %H:%M')}  code {Path(envs.__file__).parent}"
          f"  torch {torch.__version__}  device {device}  "
          f"{platform.processor() or platform.machine()}  threads {torch.get_num_threads()}  "
          f"malloc {malloc()}")
    sizes = [(3, 8)] if tiny else [(25, 50), (8, 20)]
    if args.against:
        bench_against(parts, Path(envs.__file__).resolve().parent, Path(args.against).resolve(),
                      device, tiny, args.rounds, sizes, 2 if tiny else args.updates, args.compile)
        parts -= {"update", "cycle", "cem"}
    if "update" in parts:
        native = bfloat16_native(device)
        if not native:
            print(f"update pixels --amp: not timed: this {device} has no native bfloat16, so "
                  "--amp runs the convolutions in float32")
        for obs, shape, amp in (("pixels", (64, 64, 3), False),
                                *([("pixels", (64, 64, 3), True)] if native else []),
                                ("state", (17,), False)):
            cfg = dataclasses.replace(base, obs=obs, amp=amp)
            for B, L in sizes[:1] if amp else sizes:
                full, wm = bench_updates(cfg, shape, B, L, device, args.repeats)
                print(f"update {obs + (' --amp' if amp else ''):12s} B={B}+{B} L={L}: FENet "
                      f"imitation RL {full:.3f} s; world model alone (F_t on {2 * B} chunks, no "
                      f"burn-in) {wm:.3f} s")
    if "cycle" in parts:
        C = 2 if tiny else args.updates
        up, act, test, steps, flops = bench_cycle(base, device, C, 20 if tiny else None)
        rate, onednn = timing.matmul_gflops(device), timing.onednn_matmul_gflops(device)
        print(f"cycle walker_walk state: {C} imitation-RL updates {up:.1f} s + one {steps}-step "
              f"episode of acting {act:.1f} s = {up + act:.1f} s per episode cycle; a test "
              f"episode {test:.1f} s; an update is {flops / 1e9:.2f} GFLOP, so at the fp32 "
              f"matmul rate ({rate:.0f} GFLOPS) the {C} updates take at least "
              f"{C * flops / (rate * 1e9):.1f} s" + ("" if onednn is None else
              f" (at oneDNN's fp32 rate, {onednn:.0f} GFLOPS, at least "
              f"{C * flops / (onednn * 1e9):.1f} s)"))
    if "cem" in parts:  # the matmul rate measured in the same interleaved rounds as CEM
        act = planet_act(tiny, (64, 64, 3), device)
        flops = timing.flops_of(act)
        products, count = timing.products_work(act)
        works = {"matmul": timing.matmul_work(device), "fp32": act}
        onednn = timing.onednn_matmul_work(device)  # the same product, not through torch.mm
        if onednn is not None:
            works[ONEDNN] = onednn
        if args.compile:  # the warm-up round compiles
            works["--compile"] = planet_act(tiny, (64, 64, 3), device, False, ["--compile"])
        works[f"products alone (its {count} products in its order, nothing between)"] = products
        native = bfloat16_native(device)
        int8 = args.compile and plans_int8(device)
        others = {}  # other precisions, in the same rounds, each read against fp32
        if native:
            amp = planet_act(tiny, (64, 64, 3), device, amp=True)
            others["--amp"] = amp
            others["--amp: its bfloat16 products alone (the least any bfloat16 planner of these "
                   "products can take)"] = timing.products_work(amp)[0]
            if args.compile:
                others["--amp --compile"] = planet_act(tiny, (64, 64, 3), device, True,
                                                       ["--compile"])
        if int8:
            others[" ".join(INT8)] = planet_act(tiny, (64, 64, 3), device, False, INT8)
        rounds = 1 if tiny else args.rounds
        seconds = timing.interleaved({**works, **others}, rounds)
        rates = [timing.MATMUL_FLOP / t / 1e9 for t in seconds["matmul"]]
        # the compiled form does less: W_hh h_0 once for all candidates (imagined_return)
        shared = " (the plain planner's; this form multiplies W_hh h_0 once, not J times)"
        for name in [n for n in works if n not in ("matmul", ONEDNN)]:
            reached = [flops / (r * 1e9) / t for r, t in zip(rates, seconds[name])]
            print(f"CEM action (pixels model){'' if name == 'fp32' else ' ' + name}: "
                  f"{1000 * median(seconds[name]):.0f} ms; {flops / 1e9:.1f} GFLOP"
                  f"{shared if name == '--compile' else ''}; matmul "
                  f"(1000x200)@(200x600) fp32 {median(rates):.0f} GFLOPS, so the fp32 limit is "
                  f"{1000 * flops / (median(rates) * 1e9):.0f} ms: {100 * median(reached):.0f}% "
                  f"of it reached (medians of {rounds} interleaved rounds; per round "
                  f"{100 * min(reached):.0f}-{100 * max(reached):.0f}%)")
        if onednn is not None:
            fast = [timing.MATMUL_FLOP / t / 1e9 for t in seconds[ONEDNN]]
            best = "--compile" if "--compile" in works else "fp32"
            reached = [flops / (r * 1e9) / t for r, t in zip(fast, seconds[best])]
            print(f"matmul (1000x200)@(200x600) fp32 through {ONEDNN}: {median(fast):.0f} "
                  f"GFLOPS, x{median(f / r for f, r in zip(fast, rates)):.2f} torch.mm's; at that "
                  f"rate the fp32 limit is {1000 * flops / (median(fast) * 1e9):.0f} ms, and the "
                  f"CEM action {best} reaches {100 * median(reached):.0f}% of it (per round "
                  f"{100 * min(reached):.0f}-{100 * max(reached):.0f}%)")
        alone = seconds[next(n for n in works if n.startswith("products alone"))]
        over = {n: median(t / a for t, a in zip(seconds[n], alone)) for n in ("fp32", "--compile")
                if n in works}
        print("CEM action over its products alone (the time of all that is not a product): "
              + ", ".join(f"{n} x{r:.2f}" for n, r in over.items()) + " (median per round)")
        for name in others:
            ratios = [t / f for t, f in zip(seconds[name], seconds["fp32"])]
            print(f"CEM action {name}: {1000 * median(seconds[name]):.0f} ms, x"
                  f"{median(ratios):.2f} of fp32 (median per round, {min(ratios):.2f}-"
                  f"{max(ratios):.2f}; {rounds} interleaved rounds)")
        if not native:
            print(f"CEM action --amp: not timed: this {device} has no native bfloat16, so --amp "
                  "and --plan-amp plan in float32 (the lines above)")
        if args.compile and torch.device(device).type == "cpu" and not native_int8(device):
            print(f"CEM action {' '.join(INT8)}: not timed: this cpu has {NOT_NATIVE_INT8}, so "
                  "--plan-int8 plans in float32")
        import experiments
        presets = experiments.load_spec("planner")["planner"]  # {"cpu": flags, "paper": flags}
        known = baseline_knows("plan_amp")
        # as the sweeps plan (where the checkout knows --plan-amp), then in float32
        for precision in [("--plan-amp", "--compile"), ()] if known else [()]:
            flags = {name: [f for f in fs if f not in ("--plan-amp", "--compile") or
                            f in precision] for name, fs in presets.items()}
            state = {name: timing.timed(planet_act(tiny, (24,), device, planner=fs),
                                        args.repeats) for name, fs in flags.items()}
            print(f"CEM action (walker state model) {' '.join(precision) or 'float32'}: "
                  f"experiments.toml's paper preset {1000 * state['paper']:.0f} ms, its cpu "
                  f"preset ({' '.join(flags['cpu'])}) {1000 * state['cpu']:.0f} ms: "
                  f"x{state['paper'] / state['cpu']:.1f} less")
    if "env" in parts:
        ours, raw, R = bench_env(args.task, 20 if tiny else 300)
        print(f"env {args.task} R={R}: {ours:.1f} agent steps/s with fast 64x64 pixels; raw "
              f"simulator + default render {raw:.1f}/s")
    if "kaixhin" in parts:  # theirs and ours in alternating rounds, as --against
        models, planner = theirs_modules
        note = "  (--tiny: our networks are tiny, theirs full: no ratio to read)" if tiny else ""
        rounds = 1 if tiny else args.rounds

        def against_theirs(what, theirs, ours):  # ours: {label: fn}; each round's ratio
            seconds = timing.interleaved({"theirs": theirs, **ours}, rounds)
            for label in ours:
                ratios = [m / t for m, t in zip(seconds[label], seconds["theirs"])]
                print(f"{what}{label}: fenet {median(seconds[label]):.3f} s, Kaixhin/PlaNet "
                      f"{median(seconds['theirs']):.3f} s (fp32; medians of {rounds} "
                      f"interleaved rounds): x{median(ratios):.2f} per round (range "
                      f"{min(ratios):.2f}-{max(ratios):.2f}){note}")
        native = bfloat16_native(device)  # else no bfloat16 rows
        for obs, shape in (("pixels", (64, 64, 3)), ("state", (17,))):
            B, L = (6, 8) if tiny else (50, 50)
            ours = {}
            for amp in (False, True) if obs == "pixels" and native else (False,):
                cfg = dataclasses.replace(base, obs=obs, amp=amp)
                agent, cfg = fenet_agent(cfg, shape, B, L, device)
                ours[" --amp" if amp else ""] = world_model_update(agent, cfg, shape, B, L,
                                                                   device)
            against_theirs(f"world-model update {obs} B={B} L={L}",
                           kaixhin.world_model_update(models, shape, B, L, device), ours)
        plans = [("", False, []), *([(" --amp", True, [])] if native else []),
                 *([(" --amp --compile" if native else " --compile", native, ["--compile"])]
                   if args.compile else []),
                 *([(" " + " ".join(INT8), False, INT8)] if args.compile and plans_int8(device)
                   else [])]
        ours = {label: planet_act(tiny, (64, 64, 3), device, amp, flags)
                for label, amp, flags in plans}
        against_theirs("CEM action", kaixhin.planner_action(models, planner, device, tiny), ours)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cuda = (f", CUDA {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB"
            if torch.cuda.is_available() else "")
    print(f"peak memory: {peak:.0f} MiB RSS{cuda}")


def bench_env(task, steps):
    """Agent steps/s of envs.DMCEnv (pixels, fast render) vs raw dm_control step x R plus
    physics.render at MuJoCo's default quality."""
    import envs
    from dm_control import suite
    env = envs.make(task)
    env.reset()
    zeros = np.zeros(env.action_dim)
    t = time.perf_counter()
    for _ in range(steps):
        if env.step(zeros)["is_last"]:
            env.reset()
    ours = steps / (time.perf_counter() - t)
    raw = suite.load(*envs.split_task(task), task_kwargs={"random": 0})
    raw.reset()
    cam = envs.CAMERA.get(envs.split_task(task)[0], 0)
    t = time.perf_counter()
    for _ in range(steps):
        for _ in range(env.action_repeat):
            ts = raw.step(zeros)
        raw.physics.render(64, 64, camera_id=cam)
        if ts.last():
            raw.reset()
    return ours, steps / (time.perf_counter() - t), env.action_repeat


if __name__ == "__main__":
    main()
