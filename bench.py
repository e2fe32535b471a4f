"""Speed benchmark: prints numbers, asserts nothing (timings never belong in tests).

    python bench.py                  # paper sizes (B=50, L=50) and a smaller one, CPU or GPU
    python bench.py --device cuda
    python bench.py --tiny           # seconds; checks the script itself runs

Reports seconds per update for FENet (pixels and states; the full FENet update and the
world-model part F_t alone, which is what a PlaNet update computes), milliseconds per CEM action
of the PlaNet baseline, agent environment steps per second against the raw simulator-plus-render
rate, and peak memory. Reference on this CPU (Kaixhin/PlaNet): 10.8 s per B=50, L=50 world-model
update, 0.91 s per CEM action, 4.3 agent steps/s for its cheetah wrapper at R=4.
"""
import argparse
import dataclasses
import platform
import resource
import time

import numpy as np
import torch

import envs

KAIXHIN = {"wm_update_s": 10.8, "cem_action_s": 0.91, "env_steps_per_s": 4.3}


def timed(fn, repeats):
    fn()  # warm-up
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return (time.perf_counter() - t) / repeats


def batch(obs_shape, B, L, A, device):
    if len(obs_shape) == 3:
        obs = torch.randint(0, 256, (B, L, *obs_shape), dtype=torch.uint8, device=device)
    else:
        obs = torch.randn(B, L, *obs_shape, device=device)
    return {"obs": obs, "action": torch.rand(B, L, A, device=device) * 2 - 1,
            "reward": torch.rand(B, L, device=device)}


def bench_updates(cfg, obs_shape, B, L, device, repeats):
    """Seconds per FENet update (imitation_rl: B per dataset) and per world-model (F_t) update
    on 2B chunks without burn-in, i.e. over all L rows, as a PlaNet update computes it."""
    import losses
    from fenet import FENet
    # burn-in 20 of L=50 as the paper; the same 40% of a shorter chunk
    cfg = dataclasses.replace(cfg, chunk_length=L, batch_size=B, burn_in=min(cfg.burn_in,
                                                                            2 * L // 5))
    agent = FENet(cfg, obs_shape, 6, device)
    e, a = batch(obs_shape, B, L, 6, device), batch(obs_shape, B, L, 6, device)
    full = timed(lambda: agent.update(e, a, {"expert", "agent"}), repeats)
    params = [*agent.nets.param_groups()["theta"], *agent.nets.param_groups()["phi"]]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    b2 = batch(obs_shape, 2 * B, L, 6, device)  # a PlaNet-style update sees 2B = 50 chunks

    no_burn_in = dataclasses.replace(cfg, burn_in=0)

    def world_model():
        loss, _, _ = losses.free_energy(agent.nets, b2, no_burn_in, with_reward=True)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
        opt.step()
    return full, timed(world_model, repeats)


def bench_env(task, steps):
    """Agent steps/s of envs.DMCEnv (pixels, fast render) vs raw dm_control step x R plus
    physics.render at MuJoCo's default quality."""
    env = envs.make(task)
    env.reset()
    zeros = np.zeros(env.action_dim)
    t = time.perf_counter()
    for _ in range(steps):
        if env.step(zeros)["is_last"]:
            env.reset()
    ours = steps / (time.perf_counter() - t)
    from dm_control import suite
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


def bench_cem(tiny, obs_shape, device, repeats):
    """Seconds per CEM action of the PlaNet baseline (horizon 12, 10 iterations, 1000/100)."""
    from baselines import BaselineConfig, PlaNetAgent
    cfg = BaselineConfig(tiny=tiny).resolved()
    agent = PlaNetAgent(cfg, obs_shape, 6, device)
    agent.reset()
    obs = np.zeros(obs_shape, np.uint8 if len(obs_shape) == 3 else np.float32)
    return timed(lambda: agent.act(obs, False, np.random.default_rng(0)), repeats)


def main(argv=None):
    envs.use_headless_gl()
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--tiny", action="store_true", help="tiny sizes: checks the script runs")
    p.add_argument("--task", default="cheetah_run")
    args = p.parse_args(argv)
    from config import Config
    base = Config(tiny=args.tiny).resolved()
    device = args.device
    print(f"# fenet bench  {time.strftime('%Y-%m-%d')}  torch {torch.__version__}  device "
          f"{device}  {platform.processor() or platform.machine()}  "
          f"threads {torch.get_num_threads()}")
    sizes = [(3, 8)] if args.tiny else [(25, 50), (8, 20)]
    for obs, shape, amp in (("pixels", (64, 64, 3), False), ("pixels", (64, 64, 3), True),
                            ("state", (17,), False)):
        cfg = dataclasses.replace(base, obs=obs, amp=amp)
        for B, L in sizes[:1] if amp else sizes:
            full, wm = bench_updates(cfg, shape, B, L, device, args.repeats)
            ref = KAIXHIN["wm_update_s"]
            ratio = (f"  (Kaixhin/PlaNet {ref} s: x{ref / wm:.2f} faster)"
                     if obs == "pixels" and (B, L) == (25, 50) else "")
            print(f"update {obs + (' --amp' if amp else ''):12s} B={B}+{B} L={L}: FENet "
                  f"imitation RL {full:.3f} s; world "
                  f"model alone (F_t on {2 * B} chunks, no burn-in) {wm:.3f} s{ratio}")
    cem = bench_cem(args.tiny, (64, 64, 3), device, args.repeats)
    print(f"CEM action (pixels model): {1000 * cem:.0f} ms  (Kaixhin/PlaNet "
          f"{KAIXHIN['cem_action_s']} s: x{KAIXHIN['cem_action_s'] / cem:.2f})")
    ours, raw, R = bench_env(args.task, 20 if args.tiny else 300)
    print(f"env {args.task} R={R}: {ours:.1f} agent steps/s with fast 64x64 pixels; raw "
          f"simulator + default render {raw:.1f}/s; (Kaixhin/PlaNet wrapper "
          f"{KAIXHIN['env_steps_per_s']}/s: x{ours / KAIXHIN['env_steps_per_s']:.1f})")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    cuda = (f", CUDA {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB"
            if torch.cuda.is_available() else "")
    print(f"peak memory: {peak:.0f} MiB RSS{cuda}")


if __name__ == "__main__":
    main()
