"""Where a sweep stands (sweep.py --status and its bar): each run's progress, and the core-hours
its runs have left by the logged times of runs of their kind. Runs are sweep.Run objects."""
import time

import numpy as np


def status(runs):
    """One line per run, nothing started: done, interrupted at episode k of N, or not started;
    its last test return (and the policy prior's, for FENet) and when it last wrote."""
    lines = []
    for r in runs:
        started, rows = r.run_dir(), r.metrics()
        episode = max((x["episode"] for x in rows if "episode" in x), default=0)
        state = ("done" if r.done else f"episode {episode} of {r.episodes}" if started
                 else "not started")
        tests = [x for x in rows if "test/return_mean" in x]
        test = ""
        if tests:
            last = tests[-1]
            test = f"test return {last['test/return_mean']:.0f} at episode {last.get('episode')}"
            if "test/prior_return_mean" in last:
                test += f" (policy prior {last['test/prior_return_mean']:.0f})"
        when = (time.strftime("%Y-%m-%d %H:%M", time.localtime(
            (started / "metrics.jsonl").stat().st_mtime)) if rows else "")
        own = f"{r.experiment}/{r.name}"
        where = f"{r.folder.parent.name}/{r.folder.name}"
        lines.append(f"{own}: {state}" + ("" if where == own else f" (the run of {where})")
                     + "".join(f"; {x}" for x in (test, when and f"last wrote {when}") if x))
    return lines


COST_NEUTRAL = {"--seed": 1, "--episodes": 1, "--expert": 1, "--sparse": 0}  # flag: its values


def kind(run):
    """What a run's time depends on: its script and flags less those that leave the work the
    same (seed, episodes, reward, expert quality). Runs of one kind take alike long."""
    flags, args = [], iter(run.args)
    for a in args:
        if a in COST_NEUTRAL:
            for _ in range(COST_NEUTRAL[a]):
                next(args)
        else:
            flags.append(a)
    return run.script, tuple(flags)


def logged_times(rows, tests_per_evaluation):
    """(seconds of each collected episode, seconds of each evaluation) in metrics rows. An
    evaluation not yet timed counts as `tests_per_evaluation` times a collected episode's
    acting (time/act_s): test episodes act alike, without noise. Rows from before train.py
    logged time/collect_s give it as their updates over updates_per_s (the same span); their
    acting and evaluations were not timed."""
    collect, acting, tests, update = [], [], [], 0
    for r in rows:
        if "updates_per_s" in r:
            n, update = r["update"] - update, r["update"]
            collect.append(r.get("time/collect_s", n / max(r["updates_per_s"], 1e-9)))
            acting += [r["time/act_s"]] if "time/act_s" in r else []
        tests += [r["time/test_s"]] if "time/test_s" in r else []
    return collect, tests or [tests_per_evaluation * a for a in acting]


def seconds_left(runs, pool=None):
    """(seconds the runs not done have left, by the median logged times of the runs of their
    kind among `pool` (default: `runs`), the runs not done with no such times: no run of their
    kind has yet logged a collected episode and an evaluation)."""
    import fenet  # torch: only once a time is asked for
    import schedule
    read = {r.folder: (r.metrics(), r.config()) for r in [*(pool or runs), *runs]}
    times = {}
    for r in pool or runs:
        rows, cfg = read[r.folder]
        policies = len(fenet.test_policies(cfg)) if r.script == "train.py" else 1
        collect, tests = logged_times(rows, cfg.eval_episodes * policies)
        c, t = times.setdefault(kind(r), ([], []))
        c += collect
        t += tests
    total, untimed = 0.0, []
    for r in (x for x in runs if not x.done):
        collect, tests = times.get(kind(r), ([], []))
        if not collect or not tests:
            untimed.append(r)
            continue
        rows, cfg = read[r.folder]
        done = max((x["episode"] for x in rows if "episode" in x), default=0)
        total += ((r.episodes - done) * float(np.median(collect))
                  + schedule.evaluations_left(cfg, done) * float(np.median(tests)))
    return total, untimed


def time_left_line(runs, pool=None, cores=None, short=False):
    """'about H core-hours left ...' for --status; `short`, for the sweep's bar, names no
    kinds."""
    seconds, untimed = seconds_left(runs, pool)
    left = sum(not r.done for r in runs)
    if not left:
        return "nothing left"

    def count(n):
        return f"{n} run{'s' * (n != 1)}"
    parts = []
    if left > len(untimed):
        parts.append(f"about {seconds / 3600:.1f} core-hours left for {count(left - len(untimed))}"
                     ", by the logged times of runs of their kind"
                     + (f" (about {seconds / 3600 / cores:.1f} h on {cores} cores)"
                        if cores else ""))
    if untimed and short:
        parts.append(f"{count(len(untimed))} not timed yet")
    elif untimed:
        kinds = sorted({f"{r.agent} on {r.task}" for r in untimed})
        parts.append(f"{count(len(untimed))} not counted, no run of their kind timed yet: "
                     + ", ".join(kinds))
    return "; ".join(parts)
