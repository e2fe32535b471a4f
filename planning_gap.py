"""What a PlaNet run's model knows against what its planner finds (the dense and sparse
comparisons, NOTES.md section 8): from the run's last checkpoint, on its last agent episodes
and on expert episodes of its task.

    python planning_gap.py sweeps/dense/planet_demos_cheetah_run_s1/*/ --paper-planner

At every --every-th step t of each episode, from the filtered state (u_t, h_t) (q_phi on the
recorded o_<=t, a_<t), over the next H = planning_horizon steps:
    actual        r_t + ... + r_{t+H-1}, the rewards recorded after o_t
    recorded      the model's imagined return of the recorded actions a_t..a_{t+H-1}: the sum of
                  the reward head's means along the prior rollout p_theta(u|h) (baselines'
                  imagined_return, CEM's objective)
    planned       that return of the plan CEM finds there, with the run's planner (J candidates,
                  K elites, I iterations; in float32, uncompiled: the run's plans up to rounding)
    paper         the same with the paper's planner (J=1000, K=100, I=10), with --paper-planner
and the teacher-forced reward error (the reward head at each filtered state against r_{t-1}).
"recorded" near "actual" on expert data and "planned" far below "recorded" says the model knows
that the expert's actions earn more than any plan the planner finds in it.
"""
import argparse
import dataclasses

import numpy as np
import torch

import baselines
import demonstrations
import envs
import replay
import train
from rssm import State, get_feat
from runtime import refuse_bad_seed, refuse_below_one

PAPER = (1000, 100, 10)  # the paper's CEM: candidates J, elites K, iterations I (Appendix A)


def positions(rows, horizon, every, first=10):
    """The steps t whose next `horizon` rewards the episode holds: row t + horizon is its last
    such row (row t + 1 holds r_t, replay.py), so t <= rows - 1 - horizon."""
    return list(range(first, rows - horizon, every))


@torch.no_grad()
def measure(agent, episode, key, horizon, every, planners, generator):
    """(reward squared errors (rows - 1,), [[actual, recorded, planned per planner] per t])."""
    nets = agent.nets
    batch = agent.batch_to_torch({k: episode[k][None] for k in (key, "action", "reward")}, key)
    obs, act, rew = batch["obs"], batch["action"], batch["reward"][0]  # (1, L, ...), (L,)
    L, A = act.shape[1], act.shape[2]
    posts, _ = nets.rssm.observe(nets.posterior_input(nets.standardize(obs)), act)
    errors = (nets.reward_mean(get_feat(posts))[0, 1:] - rew[1:]) ** 2  # row t: r_{t-1}
    rows = []
    for t in positions(L, horizon, every):
        state = State(*(x[:, t] for x in posts))  # (u_t, h_t), (1, ...)
        actions = act[:, t + 1:t + 1 + horizon]  # a_t .. a_{t+H-1}, (1, H, A)
        row = [float(rew[t + 1:t + 1 + horizon].sum()),
               float(baselines.imagined_return(nets, state, actions)[0])]
        for J, K, iters in planners:
            plan = baselines.cem(lambda a: baselines.imagined_return(nets, state, a), horizon,
                                 A, iters, J, K, agent.device, generator)
            row.append(float(baselines.imagined_return(nets, state, plan[None])[0]))
        rows.append(row)
    return errors.cpu().numpy(), np.array(rows).reshape(len(rows), 2 + len(planners))


def gap(agent, episodes, key, horizon, every, planners, seed=0):
    """{column: mean over every window of `episodes`} and the number of windows."""
    torch.manual_seed(seed)  # the prior rollout's draws of u
    generator = torch.Generator(device=agent.device).manual_seed(seed)  # CEM's
    errors, rows = [], []
    for episode in episodes:
        e, r = measure(agent, episode, key, horizon, every, planners, generator)
        errors.append(e)
        rows.append(r)
    rows = np.concatenate(rows)
    names = ["actual", "recorded"] + [f"planned {J}x{iters}" for J, _, iters in planners]
    out = {"reward squared error": float(np.concatenate(errors).mean())}
    out.update({n: float(rows[:, i].mean()) for i, n in enumerate(names)})
    return out, len(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="PlaNet runs' folders (baselines.py's; each holds "
                   "checkpoint.pt)")
    p.add_argument("--episodes", type=int, default=3,
                   help="the run's last N agent episodes, and N expert episodes (default 3)")
    p.add_argument("--every", type=int, default=24, help="a window every K steps (default 24)")
    p.add_argument("--paper-planner", action="store_true",
                   help="also plan with the paper's CEM (J=1000, K=100, I=10)")
    p.add_argument("--seed", type=int, default=0, help="the draws' seed (default 0)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    args = p.parse_args(argv)
    refuse_below_one(p, args, ("episodes", "every", "threads"))
    refuse_bad_seed(p, args.seed, why="it seeds torch's draws; every seed here is below 2^32")
    envs.use_headless_gl()  # before dm_control is imported
    torch.set_num_threads(args.threads)
    header = None
    for run in args.runs:
        cfg, env, agent = train.load_agent(run, baselines.BaselineConfig,
                                           baselines.BaselineAgent)
        if cfg.agent not in baselines.PLANNERS:
            raise SystemExit(f"error: {run} is a run of {cfg.agent}, which does not plan")
        key = train.obs_key(cfg)
        mine = replay.EpisodeDataset(f"{run}/episodes", keys=(key, "action", "reward"))
        # only the N expert episodes read (recorded into the task's cache if it lacks them)
        expert = demonstrations.expert_dataset(
            dataclasses.replace(cfg, expert_episodes=args.episodes), key,
            train.observation_shape(env, key), env.action_repeat)
        planners = [(cfg.candidates, cfg.top_candidates, cfg.optimisation_iters)]
        if args.paper_planner and planners[0] != PAPER:
            planners.append(PAPER)
        label = str(run).rstrip("/")
        for name, data, picks in (("agent", mine, range(max(len(mine) - args.episodes, 0),
                                                        len(mine))),
                                  ("expert", expert, range(min(args.episodes, len(expert))))):
            if not len(picks):  # a run folder whose episodes/ is gone
                print(f"{label} | {name} | 0 | no episodes")
                continue
            means, n = gap(agent, [data.episode(i) for i in picks], key,
                           cfg.planning_horizon, args.every, planners, args.seed)
            if header != ["run", "data", "windows", *means]:  # the first, or other planners
                header = ["run", "data", "windows", *means]
                print(" | ".join(header))
            print(" | ".join([label, name, str(n)] + [
                f"{v:.4f}" if k.startswith("reward") else f"{v:.2f}"
                for k, v in means.items()]))
        env.close()


if __name__ == "__main__":
    main()
