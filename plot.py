"""Learning curves like the paper's figures: test return against environment steps.

    python plot.py runs/* --out curves.png

One panel per task; one line per agent (FENet mode or baseline), the mean over its runs, with a
band of one standard deviation: across runs when there are several, else across the test
episodes of each evaluation (the paper: "means and standard deviations over 10 trajectories").
"""
import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np


# test returns in metrics.jsonl: the posterior's (every agent) and FENet's policy prior's
POLICIES = {"test/": "", "test/prior_": " [policy prior]"}
# settings named in a label when a run's value differs from the default
LABELLED = ("obs", "expert", "expert_episodes", "action_std", "policy_kl_floor",
            "policy_prior_scale", "standardize", "prior_on_agent_data", "episode_starts",
            "scales_in_g", "tiny")


X_AXES = {"env_steps": "environment steps", "episode": "collected episodes (after the seed "
                                                            "episodes)"}


def load_run(run_dir, prefix="test/", x="env_steps"):
    """(config dict, x (n,), return mean (n,), return std (n,)) of one run directory; x is
    "env_steps" or "episode"; prefix "test/prior_" reads the policy prior's test returns."""
    run_dir = Path(run_dir)
    cfg = json.loads((run_dir / "config.json").read_text())
    steps, means, stds = [], [], []
    with open(run_dir / "metrics.jsonl") as f:
        for line in f:
            row = json.loads(line)
            if f"{prefix}return_mean" in row:
                steps.append(row[x])
                means.append(row[f"{prefix}return_mean"])
                stds.append(row[f"{prefix}return_std"])
    return cfg, np.array(steps), np.array(means), np.array(stds)


def label_of(cfg):
    from config import Config
    name = cfg.get("agent") or f"FENet {cfg['mode'].replace('_', ' ')}"
    extras = ["sparse"] if cfg.get("sparse") else []
    for k in LABELLED:
        default = getattr(Config, k)
        if k in cfg and cfg[k] != default:
            extras.append(f"{k.replace('_', ' ')} {cfg[k]}" if not isinstance(default, bool)
                          else (k.replace("_", " ") if cfg[k] else f"no {k.replace('_', ' ')}"))
    return name + (f" ({', '.join(extras)})" if extras else "")


def group_runs(run_dirs, x="env_steps"):
    """{task: {label: [(steps, mean, std), ...]}}, skipping directories without evaluations."""
    groups = collections.defaultdict(lambda: collections.defaultdict(list))
    for d in run_dirs:
        if not (Path(d) / "config.json").exists() or not (Path(d) / "metrics.jsonl").exists():
            print(f"skipping {d}: not a run directory", file=sys.stderr)
            continue
        for prefix, suffix in POLICIES.items():
            cfg, steps, mean, std = load_run(d, prefix, x)
            if len(steps):
                groups[cfg["task"]][label_of(cfg) + suffix].append((steps, mean, std))
    return groups


def aggregate(runs):
    """Mean line and std band of several runs, aligned on the evaluations all of them reached."""
    n = min(len(r[0]) for r in runs)
    steps = runs[0][0][:n]
    means = np.stack([r[1][:n] for r in runs])
    band = means.std(0) if len(runs) > 1 else runs[0][2][:n]
    return steps, means.mean(0), band


def write_csv(run_dirs, out, x="env_steps"):
    """The curves as rows: task, label, runs, x, mean, std (what the plot draws)."""
    import csv
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "label", "runs", x, "test_return_mean", "test_return_std"])
        for task, labels in sorted(group_runs(run_dirs, x).items()):
            for label, runs in sorted(labels.items()):
                for s, m, b in zip(*aggregate(runs)):
                    w.writerow([task, label, len(runs), int(s), f"{m:.2f}", f"{b:.2f}"])
    return out


def plot(run_dirs, out, x="env_steps"):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = group_runs(run_dirs, x)
    if not groups:
        raise SystemExit("error: no evaluations found in the given run directories")
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.8), squeeze=False)
    for ax, (task, labels) in zip(axes[0], sorted(groups.items())):
        for label, runs in sorted(labels.items()):
            steps, mean, band = aggregate(runs)
            line, = ax.plot(steps, mean, label=f"{label} (n={len(runs)})",
                            linestyle="--" if label.endswith(POLICIES["test/prior_"]) else "-")
            ax.fill_between(steps, mean - band, mean + band, color=line.get_color(), alpha=0.2)
        ax.set(title=task, xlabel=X_AXES[x], ylabel="test return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories made by train.py or baselines.py")
    p.add_argument("--out", default="curves.png")
    p.add_argument("--csv", default=None, help="also write the curves as CSV here")
    p.add_argument("--x", choices=tuple(X_AXES), default="env_steps",
                   help="horizontal axis: environment steps (seed episodes included) or "
                        "collected episodes (C updates each)")
    args = p.parse_args(argv)
    print(plot(args.runs, args.out, args.x))
    if args.csv:
        print(write_csv(args.runs, args.csv, args.x))


if __name__ == "__main__":
    main()
