"""Where a FENet posterior fails: a run's two policies side by side from the same start states.

    python handover.py sweeps/dense/fenet_quadruped_walk_s2/*/ --episodes 20 --handover 25 100

From the run's last checkpoint, E test episodes (no exploration noise) of each controller:
the policy posterior q_psi (what the agent acts with), the policy prior p_theta, and for each K
of --handover the prior for the first K policy steps and the posterior for the rest. Every
controller meets the same E start states (one test environment per controller, all seeded
alike) and the same draws of the filter's u_t ~ q_phi per episode, so the columns are paired:
a posterior that fails where its prior succeeds, and succeeds once the prior has acted for K
steps, fails in the episode's first K steps (NOTES.md section 8 finds this for the sparse
cheetah and the dense quadruped posteriors). Prints one row per episode and the mean and
standard deviation of each column; --csv writes the rows.
"""
import argparse
import csv
import math
from pathlib import Path

import numpy as np
import torch

import envs
import train
from runtime import refuse_bad_seed, refuse_below_one, refuse_unwritable

SEED = 50_000  # start states: apart from the run's training (seed) and test (seed + 10,000) ones


class Controller:
    """The agent acting with the prior's mean for its first `prior_steps` policy steps and with
    the posterior's from then on: 0 is the posterior throughout, math.inf the prior throughout.
    Has the reset()/act() of train.run_episode's agent."""

    def __init__(self, agent, prior_steps):
        self.agent, self.prior_steps, self.t = agent, prior_steps, 0

    def reset(self):
        self.agent.reset()
        self.t = 0

    def act(self, obs, explore, rng):
        policy = "prior" if self.t < self.prior_steps else "posterior"
        self.t += 1
        return self.agent.act(obs, explore, rng, policy=policy)


def controllers(handover):
    """{column name: prior steps}: the posterior, the prior, each K of `handover`."""
    out = {"posterior": 0, "prior": math.inf}
    out.update({f"prior {k}, then posterior": k for k in handover})
    return out


def compare(cfg, agent, episodes, handover=(), seed=SEED):
    """{column: [return of episode i for i < episodes]} for the controllers above; episode i of
    every column starts from the same state and draws u_t from torch seeded seed + i."""
    columns = {}
    for name, k in controllers(handover).items():
        env, returns = train.make_env(cfg, seed, render=False), []
        for i in range(episodes):
            torch.manual_seed(seed + i)
            _, ret = train.run_episode(env, Controller(agent, k), False, None)  # no noise
            returns.append(ret)
        columns[name] = returns
    return columns


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="a FENet run's folder (train.py's; it holds checkpoint.pt)")
    p.add_argument("--episodes", type=int, default=10, help="start states, each met by every "
                   "controller (default 10, as the paper's test)")
    p.add_argument("--handover", type=int, nargs="*", default=[], metavar="K",
                   help="also the prior for the first K policy steps, then the posterior")
    p.add_argument("--seed", type=int, default=SEED, help="the test environments' seed")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    p.add_argument("--csv", help="also write one row per episode here")
    args = p.parse_args(argv)
    refuse_below_one(p, args, ("episodes", "threads"))
    refuse_bad_seed(p, args.seed)  # one environment, seeded once
    if args.csv:
        refuse_unwritable(p, "--csv", args.csv)  # before the episodes, not after them
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
    envs.use_headless_gl()  # before dm_control is imported
    if any(k < 1 for k in args.handover):
        p.error(f"--handover {args.handover}: each K is a number of policy steps, at least 1")
    torch.set_num_threads(args.threads)
    cfg, _, agent = train.load_agent(args.run)
    steps = envs.episode_steps(cfg.task, cfg.action_repeat, cfg.max_episode_steps)
    if any(k >= steps for k in args.handover):
        p.error(f"--handover {args.handover}: an episode of {cfg.task} has {steps} policy "
                "steps; give each K below that (the prior throughout is a column already)")
    columns = compare(cfg, agent, args.episodes, args.handover, args.seed)
    names = list(columns)
    print(f"{cfg.task}, {'sparse ' if cfg.sparse else ''}return of {args.episodes} test "
          f"episodes from the same start states (env seed {args.seed}):")
    print(" | ".join(["episode"] + names))
    for i in range(args.episodes):
        print(" | ".join([str(i)] + [f"{columns[n][i]:.0f}" for n in names]))
    print(" | ".join(["mean ± std"] + [f"{np.mean(columns[n]):.0f} ± {np.std(columns[n]):.0f}"
                                       for n in names]))
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["episode"] + names)
            w.writerows([i] + [columns[n][i] for n in names] for i in range(args.episodes))
        print(args.csv)


if __name__ == "__main__":
    main()
