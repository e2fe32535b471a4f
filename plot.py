"""Learning curves like the paper's figures: test return against environment steps.

    python plot.py runs/* --out curves.png
    python plot.py runs/A runs/B --terms --out terms.png   # every logged term, by family
    python plot.py runs/A --beliefs --out beliefs.png      # what its world model believes
    python plot.py runs/* --expert suboptimal              # the shipped expert's return too
    python plot.py results/runs/sparse/*walker*.json      # a sweep's records of finished runs
    python plot.py sweeps/dense results/runs/sparse       # every run or record in those folders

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

from runtime import refuse_unwritable

# test returns in metrics.jsonl: the posterior's (every agent) and FENet's policy prior's
POLICIES = {"test/": "", "test/prior_": " [policy prior]"}
# settings named in a label when a run's value differs from the default
LABELLED = ("obs", "expert", "expert_episodes", "action_std", "policy_kl_floor",
            "policy_prior_scale", "standardize", "prior_on_agent_data", "episode_starts",
            "scales_in_g", "tiny")


EXPERTS = Path(__file__).resolve().parent / "experts"  # experts.py's shipped TASK.json


def expert_return(task, quality, folder=EXPERTS):
    """The shipped `quality` expert's mean test return on `task` (experts/TASK.json, written by
    `experts.py export`: 10 episodes, the task's own dense reward)."""
    path = Path(folder) / f"{task}.json"
    if not path.is_file():
        raise SystemExit(f"error: no {path}; `python experts.py export --task {task}` writes it")
    meta = json.loads(path.read_text())
    if quality not in meta:
        raise SystemExit(f"error: {path} has no {quality!r} expert; it has "
                         f"{', '.join(k for k, v in meta.items() if isinstance(v, dict))}")
    return float(meta[quality]["return_mean"])


X_AXES = {"env_steps": "environment steps", "episode": "collected episodes (after the seed "
                                                            "episodes)"}


def is_run(path):
    """A run directory (config.json and metrics.jsonl in it) or a sweep's record of one (a JSON
    file holding "config" and "metrics"; experts/TASK.json is none)."""
    path = Path(path)
    if path.is_file():
        if path.suffix != ".json":
            return False
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError):
            return False
        return isinstance(record, dict) and {"config", "metrics"} <= set(record)
    return (path / "config.json").exists() and (path / "metrics.jsonl").exists()


def expand(paths):
    """The runs of `paths`: each run directory or record as it is; a folder that is neither
    stands for the runs and records within three levels of it, in name order (sweeps/ holds
    NAME/RUN/RUN_DIR, results/runs holds NAME/RUN.json). A run directory is never searched (its
    config.json is no record); a folder with no runs in it stays, to be reported. A run met
    twice (a finished run's folder and its record, or the records of a run two experiments
    share) is kept once, where it is first met (identity)."""
    def within(folder, depth):
        found = []
        for child in sorted(folder.iterdir()):
            if is_run(child):
                found.append(child)
            elif child.is_dir() and depth > 1:
                found += within(child, depth - 1)
        return found
    runs, seen = [], {}
    for path in map(Path, paths):
        for run in ((within(path, 3) or [path]) if path.is_dir() and not is_run(path)
                    else [path]):
            key = identity(run)
            if key in seen:
                print(f"skipping {run}: the same run as {seen[key]}", file=sys.stderr)
                continue
            seen[key] = run
            runs.append(run)
    return runs


def identity(path):
    """What makes a run the same run wherever it is kept: its config and metrics rows (a
    record copies them from the run's folder; two runs never log the same times). A path that
    reads as neither a run nor a record is itself."""
    try:
        return json.dumps(read_run(path), sort_keys=True)
    except (OSError, ValueError, KeyError, TypeError):  # reported when read again
        return str(Path(path).resolve())


def read_run(path):
    """(config dict, metrics rows) of a run directory, or of a sweep's record of a finished
    run: one JSON file holding the two as "config" and "metrics" (experiments.Run.write_record)."""
    path = Path(path)
    if path.is_file():
        record = json.loads(path.read_text())
        return record["config"], record["metrics"]
    cfg = json.loads((path / "config.json").read_text())
    text = (path / "metrics.jsonl").read_text()
    if not text.endswith("\n"):  # a running run is writing its last line (rundir.Logger)
        text = text[:text.rfind("\n") + 1]
    return cfg, [json.loads(line) for line in text.splitlines() if line.strip()]


def load_run(run_dir, prefix="test/", x="env_steps"):
    """(config dict, x (n,), return mean (n,), return std (n,)) of one run (read_run); x is
    "env_steps" or "episode"; prefix "test/prior_" reads the policy prior's test returns."""
    cfg, rows = read_run(run_dir)
    steps, means, stds = [], [], []
    for row in rows:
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


# settings that never split runs into separate lines: seeds are averaged, the rest does not
# change what a curve measures (a shorter run is a shorter curve)
NOT_SPLIT = {"seed", "logdir", "device", "threads", "video", "checkpoint_every", "episodes",
             "eval_every", "eval_episodes", "expert_dir", "compile"}


def settings_that_differ(cfgs):
    """Config keys, outside NOT_SPLIT and LABELLED, whose values differ among `cfgs`. A key a
    run's config predates counts as what that run did (config.BEFORE: e.g. plan_int8 False),
    so runs of before and after a field was added share a line where they computed alike."""
    from config import BEFORE
    keys = set().union(*cfgs) - NOT_SPLIT - set(LABELLED)
    return sorted(k for k in keys if len({json.dumps(c.get(k, BEFORE.get(k))) for c in cfgs}) > 1)


def group_runs(run_dirs, x="env_steps"):
    """{task: {label: [(steps, mean, std), ...]}}, skipping directories without evaluations.
    Runs share a line only if every setting but those in NOT_SPLIT is the same: a label names
    the non-default settings of LABELLED, the expert folder, and any other setting that differs
    among the runs the rest of the label would merge."""
    runs = []
    for d in run_dirs:
        if d is None or not is_run(d):
            print(f"skipping {d}: not a run directory or record", file=sys.stderr)
            continue
        runs.append((d, read_run(d)[0]))
    alike = collections.defaultdict(list)  # runs that the named settings alone would merge
    for _, cfg in runs:
        alike[(cfg["task"], label_of(cfg))].append(cfg)
    differ = {key: settings_that_differ(cfgs) for key, cfgs in alike.items()}
    groups = collections.defaultdict(lambda: collections.defaultdict(list))
    for d, cfg in runs:
        extra = [f"{k.replace('_', ' ')} {cfg.get(k)}"
                 for k in differ[(cfg["task"], label_of(cfg))]]
        if cfg.get("expert_dir"):
            extra.append(f"expert dir {Path(cfg['expert_dir']).name}")
        label = label_of(cfg) + (f" [{', '.join(extra)}]" if extra else "")
        for prefix, suffix in POLICIES.items():
            _, steps, mean, std = load_run(d, prefix, x)
            if len(steps):
                groups[cfg["task"]][label + suffix].append((steps, mean, std))
    return groups


def aggregate(runs, label=""):
    """Mean line and band of several runs at each x any of them reached, with the number of
    runs behind each point; where some runs stop earlier, says so (stderr). The band: the std
    across runs where there are several, else the std over that run's test episodes."""
    steps = np.unique(np.concatenate([r[0] for r in runs]))
    mean, band, count = [], [], []
    for s in steps:
        at = [(m[r == s][0], sd[r == s][0]) for r, m, sd in runs if (r == s).any()]
        values = np.array([v for v, _ in at])
        mean.append(values.mean())
        band.append(values.std() if len(at) > 1 else at[0][1])
        count.append(len(at))
    count = np.array(count)
    if (count < len(runs)).any():
        print(f"note: {label}: {len(runs)} runs, but only {count.min()} reach some points (up to "
              f"x={int(steps[count < len(runs)].max())}); those points average fewer runs",
              file=sys.stderr)
    return steps, np.array(mean), np.array(band), count


def write_csv(run_dirs, out, x="env_steps"):
    """The curves as rows: task, label, runs, x, mean, std (what the plot draws)."""
    import csv
    with open(out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "label", "runs", x, "test_return_mean", "test_return_std"])
        for task, labels in sorted(group_runs(run_dirs, x).items()):
            for label, runs in sorted(labels.items()):
                for s, m, b, n in zip(*aggregate(runs, f"{task}: {label}")):
                    w.writerow([task, label, n, int(s), f"{m:.2f}", f"{b:.2f}"])
    return out


def plot(run_dirs, out, x="env_steps", expert=None):
    """The test-return curves of run_dirs (curves()) saved to `out`; the figure is closed, so a
    process that plots many (sweep.py) holds none."""
    fig = curves(run_dirs, x, expert)  # selects the Agg backend before pyplot is imported
    import matplotlib.pyplot as plt
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def curves(run_dirs, x="env_steps", expert=None):
    """One panel per task: mean and band over seeds per agent. expert: a quality ('optimal',
    'suboptimal'): that shipped expert's return as a dotted line on each task's panel, as the
    paper's Fig. exp3 draws the suboptimal expert's. Returns the matplotlib figure."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = group_runs(run_dirs, x)
    if not groups:
        raise SystemExit("error: no evaluations found in the given run directories")
    lines = {task: expert_return(task, expert) for task in groups} if expert else {}
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.8), squeeze=False)
    for ax, (task, labels) in zip(axes[0], sorted(groups.items())):
        if task in lines:
            ax.axhline(lines[task], color="gray", linestyle=":",
                       label=f"{expert} expert ({lines[task]:.0f})")
        for label, runs in sorted(labels.items()):
            steps, mean, band, _ = aggregate(runs, f"{task}: {label}")
            line, = ax.plot(steps, mean, label=f"{label} (n={len(runs)})", marker="o",
                            markersize=2.5,
                            linestyle="--" if label.endswith(POLICIES["test/prior_"]) else "-")
            if len(steps) == 1:  # a band of one point is invisible: an error bar instead
                ax.errorbar(steps, mean, band, color=line.get_color(), capsize=3)
            ax.fill_between(steps, mean - band, mean + band, color=line.get_color(), alpha=0.2)
        ax.set(title=task, xlabel=X_AXES[x], ylabel="test return")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    return fig


# plot.py --terms: one panel per family of logged terms (NOTES.md section 7), y unit, keys
TERM_FAMILIES = (
    ("F_t (Eq. proposed_fe)", "nats", ("F/obs", "F/reward", "F/policy_prior", "F/kl",
                                       "F/kl_unfloored")),
    ("objectives: F_t, F_IL (Eq. fil), F_RL (Eq. frl), loss", "nats",
     ("F", "F_IL", "F_RL", "loss")),
    ("behavioural cloning (baselines.BCAgent)", "nats", ("BC/policy_prior", "BC/obs")),
    ("G^IL (Eq. imitationG)", "nats", ("G_IL/policy_kl", "G_IL/policy_kl_unfloored",
                                       "G_IL/policy_kl_filtered", "G_IL/entropy")),
    ("G^RL (Eq. rlG)", "nats", ("G_RL/epistemic", "G_RL/reward", "G_RL/policy_kl",
                                "G_RL/policy_kl_unfloored", "G_RL/gamma_V_targ")),
    ("policy KL below its floor", "share of (batch, time)", (
        "G_IL/policy_kl_below_floor", "G_IL/policy_kl_filtered_below_floor",
        "G_RL/policy_kl_below_floor")),
    ("value (Eq. value_loss)", "nats", ("L", "V")),
    ("teacher-forced action error", "squared error per dimension", ("mse/prior",
                                                                     "mse/posterior")),
    ("gradient norms", "L2 norm before clipping", ("grad_norm/theta", "grad_norm/phi",
                                                   "grad_norm/psi", "grad_norm/omega",
                                                   "grad_norm/model", "grad_norm/policy")),
    ("speed", "updates per second", ("updates_per_s",)),
    ("wall-clock time", "seconds", ("time/collect_s", "time/act_s", "time/test_s")),
    ("test return", "return", ("test/return_mean", "test/prior_return_mean")),
)


def load_terms(run_dir):
    """{key: (env_steps (n,), values (n,))} of every logged scalar of one run (read_run)."""
    series = collections.defaultdict(lambda: ([], []))
    for row in read_run(run_dir)[1]:
        for k, v in row.items():
            if k != "env_steps" and isinstance(v, (int, float)):
                series[k][0].append(row["env_steps"])
                series[k][1].append(v)
    return {k: (np.array(x), np.array(y)) for k, (x, y) in series.items()}


def plot_terms(run_dirs, out):
    """Every logged term by family, expert data solid, agent data dashed, runs overlaid; one
    PNG with one panel per family that has data. Returns (out, titles of the panels drawn)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    runs = [(Path(d).stem if Path(d).is_file() else Path(d).name, load_terms(d))
            for d in run_dirs if is_run(d)]  # a record's name less its .json
    if not runs:
        raise SystemExit("error: no run directory or record among the given paths")
    drawn = []
    for title, unit, keys in TERM_FAMILIES:
        lines = []
        for name, terms in runs:
            for key in keys:
                for data in ("expert/", "agent/", ""):
                    if data + key in terms:
                        lines.append((name, data, key, *terms[data + key]))
        if lines:
            drawn.append((title, unit, lines))
    cols = 3
    rows = -(-len(drawn) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(15, 3.6 * rows), squeeze=False)
    for ax, (title, unit, lines) in zip(axes.flat, drawn):
        # a term constant over the whole run (G^IL's entropy of a fixed-std likelihood) beside
        # ones that vary would flatten them at its distance: named with its value, not drawn
        varies = [len(y) > 1 and np.ptp(y) > 0 for *_, y in lines]
        for (name, data, key, x, y), v in zip(lines, varies):
            label = (f"{name}: " if len(runs) > 1 else "") + f"{data}{key}"
            if any(varies) and not v and len(y) > 1:
                ax.plot([], [], " ", label=f"{label} = {y[0]:.4g} throughout")
                continue
            ax.plot(x, y, linestyle="--" if data == "agent/" else "-", marker="." if len(x) < 3
                    else None, label=label)
        ax.set(title=title, xlabel="environment steps", ylabel=unit)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    for ax in list(axes.flat)[len(drawn):]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out, [t for t, _, _ in drawn]


def plot_beliefs(run_dir, out, episode=0):
    """beliefs.py for a FENet run's checkpoint, on the first L rows of expert episode `episode`
    (D_E as the run had it): for a state run the PNG train.py writes at each evaluation with
    --video; for a pixel run a still strip of frames (beliefs.pixel_strip) at `out` and the
    actions beside it (OUT_actions.png). Returns the paths written."""
    import beliefs
    import demonstrations
    import train
    cfg, env, agent = train.load_agent(run_dir)
    key = train.obs_key(cfg)
    ep = demonstrations.expert_dataset(cfg, key).episode(episode)
    belief = beliefs.believe_episode(agent, ep, cfg.chunk_length, key)
    if key == "state":
        return [beliefs.plot_state_beliefs(belief, env.state_names(), out)]
    out = Path(out)
    actions = out.with_name(out.stem + "_actions.png")
    return [beliefs.pixel_strip(belief, out), beliefs.plot_actions(belief, actions)]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run directories made by train.py or baselines.py, "
                   "a sweep's records of them (results/runs/NAME/RUN.json), or folders of "
                   "those (sweeps/NAME, results/runs/NAME)")
    p.add_argument("--out", default="curves.png", help="the figure (default: curves.png)")
    p.add_argument("--csv", default=None, help="also write the curves as CSV here")
    p.add_argument("--x", choices=tuple(X_AXES), default="env_steps",
                   help="horizontal axis: environment steps (seed episodes included) or "
                        "collected episodes (C updates each)")
    p.add_argument("--terms", action="store_true",
                   help="draw every logged free-energy term, by family, over training instead")
    p.add_argument("--beliefs", action="store_true",
                   help="draw what one FENet state run's world model believes on an expert "
                        "chunk instead (beliefs.py)")
    p.add_argument("--expert", choices=("optimal", "suboptimal"),
                   help="draw that shipped expert's return (experts/TASK.json) on each panel")
    args = p.parse_args(argv)
    missing = [path for path in args.runs if not Path(path).exists()]
    if missing:  # a typo, or a shell pattern that matched nothing (`runs/*` with no runs)
        p.error(f"{missing[0]}: no such file or folder; give run directories made by train.py "
                "or baselines.py, records of them (.json) or folders of those")
    for flag, path in (("--out", args.out), ("--csv", args.csv)):
        if path is not None:
            refuse_unwritable(p, flag, path)
            Path(path).parent.mkdir(parents=True, exist_ok=True)  # --out figures/curves.png
    args.runs = expand(args.runs)
    if args.terms:
        print(plot_terms(args.runs, args.out)[0])
        return
    if args.beliefs:
        import envs
        envs.use_headless_gl()  # before dm_control is imported
        print(*plot_beliefs(args.runs[0], args.out), sep="\n")
        return
    print(plot(args.runs, args.out, args.x, args.expert))
    if args.csv:
        print(write_csv(args.runs, args.csv, args.x))


if __name__ == "__main__":
    main()
