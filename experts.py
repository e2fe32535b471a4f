"""Expert demonstrations (paper Sec. 4.3, Appendix B): train state-based SAC experts, ship their
actors, record demonstrations in the episode format of replay.py.

The paper trained PlaNet (cheetah, walker) and SAC (quadruped) experts; no trained expert can be
downloaded here, so every expert is Soft Actor-Critic from proprioceptive states (sac.py). This
file picks and ships its actors, adds the quadruped's righting motion, and records.

    python experts.py train    --task cheetah_run          # resumable; exports when done
    python experts.py export   --task cheetah_run          # pick optimal/suboptimal, measure
    python experts.py righting --task quadruped_walk       # its righting motion (Righted)
    python experts.py evaluate --task cheetah_run --expert optimal --episodes 10
    python experts.py record   --task cheetah_run --expert optimal --episodes 100 --out DIR
"""
import argparse
import fcntl
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

import envs
import replay
import rundir
import sac
from config import add_arguments, flag, from_args
from runtime import (counted, refuse_bad_seed, refuse_below_one, refuse_unwritable,
                     stop_on_sigterm)
from sac import POLICY_DIR, ROOT, Actor, SACConfig, atomic_torch_save, evaluate_policy

DATA_DIR = Path(os.environ.get("FENET_DATA", ROOT / "data"))
SUBOPTIMAL_FRACTION = 0.4  # suboptimal expert: the snapshot nearest 40% of the optimal return


class MissingPolicyError(FileNotFoundError):
    """No usable shipped policy; the message says which command produces it."""


class Righted(nn.Module):
    """A walking actor with a righting reflex (quadruped). dm_control's quadruped starts each
    episode in a random orientation, and the SAC actor, started tilted, ends up walking on its
    side. Here, whenever |torso_upright| < `band` (lying on its side), the open-loop `sequence`
    (K, A) found by find_righting is played, each action held `hold` agent steps, and then the
    actor acts again."""

    def __init__(self, actor, sequence, hold, index, band):
        super().__init__()
        self.actor, self.hold, self.index, self.band = actor, int(hold), int(index), float(band)
        self.sequence = np.asarray(sequence, np.float32)
        self.t = None  # agent steps into the sequence, None while the actor acts

    def reset(self):
        self.t = None
        self.actor.reset()

    @torch.no_grad()
    def act(self, state, deterministic=True):
        if self.t is None and abs(state[self.index]) < self.band:
            self.t = 0
        if self.t is None:
            return self.actor.act(state, deterministic)
        action = self.sequence[self.t // self.hold].copy()
        self.t += 1
        if self.t == len(self.sequence) * self.hold:
            self.t = None
        return action


def side_states(task, actor, n, settle=100, band=0.3, seed=0, tries=1000):
    """Physics states where `actor`, started as the task starts, lies on its side
    (|torso_upright| < band) after `settle` agent steps."""
    env = envs.make(task, obs="state", render=False, seed=seed)
    index, found = env.state_index("torso_upright"), []
    for _ in range(tries):
        row = env.reset()
        for _ in range(settle):
            row = env.step(actor.act(row["state"]))
        if abs(row["state"][index]) < band:
            found.append(env.physics.get_state().copy())
            if len(found) == n:
                return env, found
    raise ValueError(f"the actor lay on its side (|torso_upright| < --band {band}) in only "
                     f"{len(found)} of {tries} episodes, fewer than --states {n}: give a wider "
                     "--band or fewer --states")


def find_righting(task, actor, states=6, horizon=30, hold=3, population=128, elites=8,
                  iterations=10, seed=0, progress=True, settle=100, band=0.3):
    """The cross-entropy method, with the simulator itself, over one open-loop action sequence
    of `horizon` agent steps (horizon / hold actions, each held `hold` steps) that maximises the
    mean torso_upright at its end over `states` side states of `actor`.
    Returns (sequence (horizon // hold, A) in [-1, 1], that mean for the final mean sequence)."""
    from tqdm import tqdm
    env, starts = side_states(task, actor, states, settle, band, seed)
    rng = np.random.default_rng(seed)
    k, a_dim = horizon // hold, env.action_dim

    def score(seq):  # mean torso_upright after the sequence, over the start states
        return float(np.mean([env.simulate(s, np.repeat(seq, hold, 0)).torso_upright()
                              for s in starts]))

    mean, std = np.zeros((k, a_dim)), np.ones((k, a_dim))
    for _ in tqdm(range(iterations), desc=f"righting {task}", unit="iteration",
                  disable=not progress, dynamic_ncols=True):
        seqs = np.clip(mean + std * rng.normal(size=(population, k, a_dim)), -1, 1)
        best = seqs[np.argsort([score(q) for q in seqs])[-elites:]]
        mean, std = best.mean(0), best.std(0) + 0.05  # a floor keeps the search exploring
    return mean.astype(np.float32), score(mean)


def righting_path(task, policy_dir=None):
    return Path(policy_dir or POLICY_DIR) / f"{task}_righting.pt"


def export(task, run_dir, episodes=10, out_dir=POLICY_DIR, candidates=3):
    """Ship the best snapshot as 'optimal' and the one nearest SUBOPTIMAL_FRACTION of its return
    as 'suboptimal', each with its return measured again over `episodes` test episodes.

    The training curve's few-episode returns are noisy (quadruped_walk's are bimodal: an episode
    either rights the robot or not), so the `candidates` best snapshots by that curve are measured
    over `episodes` episodes and the best measured one ships as 'optimal'; likewise the
    `candidates` earlier snapshots whose curve returns are nearest SUBOPTIMAL_FRACTION of that
    are measured, and the one measured nearest it ships as 'suboptimal'. Where out_dir holds a
    righting sequence for the task (`experts.py righting`), every candidate is measured and
    shipped as a Righted expert with it."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    extra, righting = {}, righting_path(task, out_dir)
    if righting.exists():
        try:
            extra = {"righting": torch.load(righting, weights_only=False)}
        except Exception as e:  # noqa: BLE001 - any unreadable file gets the same advice
            raise MissingPolicyError(
                f"righting sequence {righting} is corrupt ({e}); restore it with "
                f"`git checkout -- {righting}` or re-create it with "
                f"`python experts.py righting --task {task}`") from e
    snaps = sorted((run_dir / "snapshots").glob("step_*.pt"))
    if not snaps:
        raise MissingPolicyError(f"no snapshots in {run_dir / 'snapshots'}; run "
                                 f"`python experts.py train --task {task}` first")
    meta = [torch.load(p, weights_only=False) for p in snaps]
    shipped = Path(out_dir) / f"{task}_suboptimal.pt"
    if shipped.exists():  # snapshots from before a resume may be gone; the shipped one is kept
        old = torch.load(shipped, weights_only=False)
        meta.insert(0, {"actor": old["actor"], "dims": old["dims"], "step": old["train_step"],
                        "return_mean": old["return_mean"]})
    meta.sort(key=lambda m: m["step"])

    def measure(i):
        return evaluate_policy(_actor_from(meta[i] | extra), task, episodes)

    top = sorted(range(len(meta)), key=lambda i: meta[i]["return_mean"])[-candidates:]
    measured = {i: measure(i) for i in top}
    best = max(top, key=lambda i: np.mean(measured[i]))
    goal = SUBOPTIMAL_FRACTION * np.mean(measured[best])
    near = sorted(range(best), key=lambda i: abs(meta[i]["return_mean"] - goal))[:candidates]
    measured |= {i: measure(i) for i in near if i not in measured}
    sub = min(near or [best], key=lambda i: abs(np.mean(measured[i]) - goal))
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = {}
    for name, i in (("optimal", best), ("suboptimal", sub)):
        returns = measured[i]  # best and sub are among the measured candidates
        summary[name] = {"train_step": meta[i]["step"], "episodes": episodes,
                         "return_mean": float(np.mean(returns)),
                         "return_std": float(np.std(returns)), "returns": returns}
        atomic_torch_save({"actor": meta[i]["actor"], "dims": meta[i]["dims"], "task": task,
                            "expert": name, **summary[name], **extra},
                           out_dir / f"{task}_{name}.pt")
    summary["righting"] = bool(extra)
    summary["date"] = time.strftime("%Y-%m-%d")
    summary["command"] = (f"python experts.py export --task {task} --run-dir {run_dir} "
                          f"--episodes {episodes} --candidates {candidates}")
    (out_dir / f"{task}.json").write_text(json.dumps(summary, indent=2))
    if (run_dir / "curve.csv").exists():
        (out_dir / f"{task}_curve.csv").write_text((run_dir / "curve.csv").read_text())
    return summary


def _actor_from(sd):
    """The Actor of a snapshot or shipped policy file's contents; Righted if it has righting."""
    actor = Actor(*sd["dims"])
    actor.load_state_dict(sd["actor"])
    if "righting" not in sd:
        return actor.eval()
    r = sd["righting"]
    return Righted(actor.eval(), r["sequence"], r["hold"], r["index"], r["band"]).eval()


def make_righting(task, policy_dir=None, states=6, horizon=30, hold=3, band=0.3, seed=0):
    """Find a righting sequence for the shipped optimal actor and save it beside it."""
    actor = load_policy(task, "optimal", policy_dir)
    walker = actor.actor if isinstance(actor, Righted) else actor
    sequence, score = find_righting(task, walker, states, horizon, hold, seed=seed, band=band)
    index = envs.make(task, obs="state", render=False).state_index("torso_upright")
    out = {"sequence": sequence, "hold": hold, "index": index, "band": band, "score": score,
           "states": states, "horizon": horizon, "seed": seed, "date": time.strftime("%Y-%m-%d"),
           "command": f"python experts.py righting --task {task} --states {states} "
                      f"--horizon {horizon} --hold {hold} --band {band} --seed {seed}"}
    atomic_torch_save(out, righting_path(task, policy_dir))
    return out


def load_policy(task, expert, policy_dir=None):
    """The shipped actor for (task, expert); a clear error if it is missing or corrupt."""
    path = Path(policy_dir or POLICY_DIR) / f"{task}_{expert}.pt"
    train_cmd = (f"`python experts.py train --task {task}` (SAC from states, resumable; it "
                 f"exports {path.name} when done)")
    if expert not in ("optimal", "suboptimal"):
        raise ValueError(f"expert must be 'optimal' or 'suboptimal', got {expert!r}")
    if not path.exists():
        raise MissingPolicyError(f"no {expert} expert policy for {task} at {path}. Produce it "
                                 f"with {train_cmd}, or pass --expert-dir DIR with recorded "
                                 "episodes.")
    try:
        actor = _actor_from(torch.load(path, weights_only=False, map_location="cpu"))
    except Exception as e:  # noqa: BLE001 - any unreadable file gets the same advice
        raise MissingPolicyError(f"expert policy {path} is corrupt ({type(e).__name__}: {e}); "
                                 f"restore it with `git checkout -- {path}` if it is shipped, "
                                 f"or re-create it with {train_cmd}") from e
    return actor


def record(task, expert, episodes, out_dir, noise=0.0, seed=1, size=64, progress=True,
           policy_dir=None, max_steps=None):
    """Render and save `episodes` demonstrations (image, state, action, dense and sparse reward).

    The expert acts from states without exploration noise unless `noise` > 0 (Gaussian, clipped).
    Files already in out_dir count, so an interrupted recording continues where it stopped.
    """
    from tqdm import tqdm
    actor = load_policy(task, expert, policy_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = len(list(out_dir.glob("*.npz")))
    env = envs.make(task, obs="pixels", seed=seed + done, size=size, max_steps=max_steps)
    rng = np.random.default_rng(seed + done)
    for i in tqdm(range(done, episodes), desc=f"recording {expert} {task}", initial=done,
                  total=episodes, unit="episode", disable=not progress, dynamic_ncols=True):
        rows, actions = [env.reset()], []
        actor.reset()
        while not rows[-1]["is_last"]:
            a = actor.act(rows[-1]["state"])
            if noise > 0:
                a = np.clip(a + rng.normal(0, noise, a.shape), -1, 1).astype(np.float32)
            actions.append(a)
            rows.append(env.step(a))
        ep = replay.episode_from_rows(rows, actions, task, env.action_repeat)  # and both rewards
        replay.save_episode(out_dir / f"{i:06d}.npz", ep)
    return out_dir


def demonstration_returns(out_dir, episodes):
    """The dense and the sparse (Sec. 4.2) return of each of the first `episodes` recorded
    demonstrations in `out_dir`, as a run's D_E takes them: the expert's score on the very data a
    run imitates, the reference a sparse run's return is read against."""
    data = replay.EpisodeDataset(out_dir, keys=("dense_reward", "sparse_reward"), limit=episodes)
    eps = [data.episode(i) for i in range(len(data))]  # D_E's episodes, in D_E's order
    return {kind: [float(ep[f"{kind}_reward"].sum()) for ep in eps]
            for kind in ("dense", "sparse")}


def default_data_dir(task, expert, max_steps=None):
    """The cache of recorded demonstrations; shortened episodes (--tiny) get their own."""
    suffix = f"_{max_steps}steps" if max_steps else ""
    return DATA_DIR / "experts" / f"{task}_{expert}{suffix}"


def missing_demonstrations(task, expert, episodes, out_dir=None, max_steps=None):
    """How many of `episodes` demonstrations the cache lacks."""
    out_dir = Path(out_dir or default_data_dir(task, expert, max_steps))
    return max(0, episodes - (len(list(out_dir.glob("*.npz"))) if out_dir.exists() else 0))


def ensure_demonstrations(task, expert, episodes, out_dir=None, progress=True, max_steps=None):
    """Expert data for train.py: record what is missing (cached), or say how to get a policy.
    One process records at a time (a lock beside the folder): two sweep runs that start
    together wait for one recording instead of both making it."""
    out_dir = Path(out_dir or default_data_dir(task, expert, max_steps))
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    with open(out_dir.parent / f"{out_dir.name}.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or the process dies
        missing = missing_demonstrations(task, expert, episodes, out_dir)
        if missing:
            load_policy(task, expert)  # raises MissingPolicyError with the command to run
            print(f"recording {missing} {expert} expert episodes for {task} into "
                  f"{out_dir} (cached for later runs)", file=sys.stderr)
            record(task, expert, episodes, out_dir, progress=progress, max_steps=max_steps)
    return out_dir


TASK = "DeepMind Control task, domain_task (the paper's: cheetah_run, walker_walk, quadruped_walk)"


def main(argv=None):
    envs.use_headless_gl()
    stop_on_sigterm()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train a SAC expert from states (resumable)")
    t.add_argument("--task", required=True, help=TASK)
    t.add_argument("--run-dir", default=None, help="default runs/experts/TASK")
    add_arguments(t, SACConfig)
    t.add_argument("--no-export", action="store_true", help="do not export when done")
    t.add_argument("--policy-dir", default=None,
                   help="where the progress checkpoint and exported actors go (default experts/)")
    x = sub.add_parser("export", help="ship optimal and suboptimal actors from a training run")
    x.add_argument("--task", required=True, help=TASK)
    x.add_argument("--run-dir", default=None, help="the training run (default runs/experts/TASK)")
    x.add_argument("--episodes", type=int, default=10, help="test episodes a candidate is "
                   "measured over (default 10)")
    x.add_argument("--candidates", type=int, default=3,
                   help="how many of the best snapshots by the training curve to measure "
                        "(default 3)")
    g = sub.add_parser("righting", help="find an open-loop righting sequence for the optimal "
                                        "expert (quadruped); `export` then ships it")
    g.add_argument("--task", required=True, help=TASK)
    g.add_argument("--states", type=int, default=6,
                   help="side states the sequence must right (default 6)")
    g.add_argument("--horizon", type=int, default=30,
                   help="agent steps of the sequence (default 30)")
    g.add_argument("--hold", type=int, default=3,
                   help="agent steps each action is held (default 3)")
    g.add_argument("--band", type=float, default=0.3,
                   help="play the sequence while |torso_upright| < band (default 0.3)")
    g.add_argument("--seed", type=int, default=0,
                   help="of the environment the side states are found in (default 0)")
    for name, h in (("evaluate", "mean and std of an expert's return"),
                    ("record", "record demonstrations (those in the folder kept) and print "
                               "their dense and sparse return")):
        c = sub.add_parser(name, help=h)
        c.add_argument("--task", required=True, help=TASK)
        c.add_argument("--expert", choices=("optimal", "suboptimal"), default="optimal",
                       help="the shipped actor (default optimal)")
        c.add_argument("--episodes", type=int, default=10, help="episodes (default 10)")
        c.add_argument("--seed", type=int, default=1,
                       help="the environment's seed (default 1)" + (
                           "; a recording resumed after k episodes seeds it with seed + k"
                           if name == "record" else ""))
        if name == "record":
            c.add_argument("--out", default=None, help="default data/experts/TASK_EXPERT")
            c.add_argument("--noise", type=float, default=0.0,
                           help="std of Gaussian action noise (default: none)")
    args = p.parse_args(argv)
    refuse_below_one(p, args, ("episodes", "candidates", "states", "horizon", "hold"))
    if args.command == "righting" and args.horizon < args.hold:  # the sequence: horizon // hold
        p.error(f"--horizon {args.horizon} is shorter than --hold {args.hold}, so the sequence "
                "would hold no action: give --horizon at least --hold")
    if args.command == "righting" and not args.band > 0:
        p.error(f"--band {args.band}: give a number above 0 (a side state has |torso_upright| "
                "below it)")
    if args.command == "record" and args.noise < 0:
        p.error(f"--noise {args.noise}: give 0 (none) or more (the std of the action noise)")
    if hasattr(args, "seed"):  # a record resumed after k episodes seeds with seed + k
        refuse_bad_seed(p, args.seed, 2**32 - (args.episodes if args.command == "record" else 1))
    try:
        envs.split_task(args.task)
        for name in {"record": ("out",), "train": ("run_dir", "policy_dir")}.get(args.command, ()):
            if getattr(args, name):  # folders given: made now, or refused before any work
                refuse_unwritable(p, flag(name), getattr(args, name), folder=True)
        run_dir = Path(getattr(args, "run_dir", None) or ROOT / "runs" / "experts" / args.task)
        if args.command == "train":
            cfg = from_args(args, SACConfig)
            sac.train(args.task, run_dir, cfg, policy_dir=args.policy_dir)
            if not args.no_export:
                print(json.dumps(export(args.task, run_dir, out_dir=args.policy_dir or POLICY_DIR),
                                 indent=2))
        elif args.command == "export":
            print(json.dumps(export(args.task, run_dir, args.episodes, candidates=args.candidates),
                             indent=2))
        elif args.command == "righting":
            r = make_righting(args.task, None, args.states, args.horizon, args.hold, args.band,
                              args.seed)
            print(f"{righting_path(args.task)}: mean torso_upright {r['score']:.3f} after the "
                  f"sequence over {args.states} side states; now run `python experts.py export "
                  f"--task {args.task}` to ship it")
        elif args.command == "evaluate":
            returns = evaluate_policy(load_policy(args.task, args.expert), args.task,
                                      args.episodes, seed=args.seed)
            print(f"{args.task} {args.expert}: return {np.mean(returns):.1f} +- "
                  f"{np.std(returns):.1f} over {counted(args.episodes, 'episode')}")
        elif args.command == "record":
            out = args.out or default_data_dir(args.task, args.expert)
            new = missing_demonstrations(args.task, args.expert, args.episodes, out)
            out = record(args.task, args.expert, args.episodes, out, args.noise, args.seed)
            r = demonstration_returns(out, args.episodes)
            print(f"{counted(args.episodes, 'episode')} in {out} ({new} recorded now); their "
                  "return: " + ", ".join(f"{k} {np.mean(v):.1f} +- {np.std(v):.1f}"
                                         for k, v in r.items()))
    except (ValueError, MissingPolicyError, replay.EpisodeError, rundir.CheckpointError) as e:
        sys.exit(f"error: {e}")
    except KeyboardInterrupt:
        done = {"train": "the checkpoint is saved; run the same command again to continue",
                "record": "the episodes recorded are kept; run it again to record the rest"}
        print(f"\ninterrupted: {done.get(args.command, 'nothing was saved')}", file=sys.stderr)
        sys.exit(130)


if __name__ == "__main__":
    main()
