"""Where a sweep stands (sweep.py --status and its bar): each run's progress, and the core-hours
its runs have left by the logged times of runs of their kind. Runs are experiments.Run objects."""
import time

import numpy as np

import envs
from config import value_index
from runtime import counted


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
        when = ""
        if rows and started is not None:
            when = time.strftime("%Y-%m-%d %H:%M", time.localtime(
                (started / "metrics.jsonl").stat().st_mtime))
        elif rows:  # done on another machine: only its record is here
            when = f"{r.saved_record()['date'][:16]} (its record)"
        own = f"{r.experiment}/{r.name}"
        where = f"{r.folder.parent.name}/{r.folder.name}"
        lines.append(f"{own}: {state}" + ("" if where == own else f" (the run of {where})")
                     + "".join(f"; {x}" for x in (test, when and f"last wrote {when}") if x))
    return lines


# -- the time a sweep has left ------------------------------------------------------------------
COST_NEUTRAL = {"--seed": 1, "--episodes": 1, "--expert": 1, "--sparse": 0}  # flag: its values
SCALED = {"--task": 1, "--candidates": 1, "--top-candidates": 1, "--optimisation-iters": 1,
          "--planning-horizon": 1, "--eval-episodes": 1}  # flags whose work estimates() scales by


def kind(run, exact=True, same_planner=False):
    """What a run's time depends on: its script and flags less those that leave the work the
    same (seed, episodes, reward, expert quality). Runs of one kind take alike long. With
    exact=False the task and CEM's sizes are left out too: runs of one such kind differ in the
    length of their episodes and the work of a planned action (per_action_times); with
    same_planner as well, only the task (and the test episodes): CEM's sizes stay."""
    scaled = ({k: SCALED[k] for k in ("--task", "--eval-episodes")} if same_planner
              else SCALED)
    neutral = COST_NEUTRAL if exact else {**COST_NEUTRAL, **scaled}
    flags, args = [], iter(run.args)
    for a in args:
        if a in neutral:
            for _ in range(neutral[a]):
                next(args)
        else:
            flags.append(a)
    return run.script, tuple(flags)


def at_threads(kind_, threads):
    """kind_ (kind()'s) as if its run had --threads `threads`: rows go by the threads they were
    logged at (their `threads`, else their run's saved config's), not by what the sweep asks
    for now."""
    script, flags = kind_
    flags, i = list(flags), value_index(flags, "--threads")
    if i is not None:
        flags[i] = str(threads)
    return script, tuple(flags)


def rows_by_threads(run, rows):
    """{threads: the rows logged at them}: a row's `threads`, else its run's saved config's
    (before train.py logged them), else 1."""
    saved = (run.saved_config() or {}).get("threads") or 1
    out = {}
    for x in rows:
        out.setdefault(x.get("threads", saved), []).append(x)
    return out


# An agent that no run has timed yet goes by another's times: PlaNet with demonstrations acts as
# PlaNet does, and its updates draw B chunks from each of its two replays (D_A and D_E), so they
# take about twice PlaNet's. agent: (the agent it goes by, the factor on that one's updates).
PROXIES = {"planet_demos": ("planet", 2.0)}


def proxy_kind(run):
    """(kind(run, exact=False) of the agent that PROXIES names for the run's, the factor on its
    updates' time), or None where the run's agent has no proxy."""
    script, flags = kind(run, exact=False)
    flags, i = list(flags), value_index(flags, "--agent")
    if i is not None and flags[i] in PROXIES:
        flags[i], factor = PROXIES[flags[i]]
        return (script, tuple(flags)), factor
    return None


def planning_work(cfg):
    """Candidates x iterations x horizon of PlaNet's CEM (1 for an agent that does not plan): a
    planned action's products scale with it, so its time does (NOTES.md section 8)."""
    return (getattr(cfg, "candidates", 1) * getattr(cfg, "optimisation_iters", 1)
            * getattr(cfg, "planning_horizon", 1))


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


def per_action_times(rows, steps, tests_per_evaluation, work=1):
    """(seconds of each collected episode's C updates, seconds per action and unit of planning
    work of its acting, the same of each evaluation) in the rows that timed their acting
    (time/act_s), for a run of episodes of `steps` actions and planning_work `work`: what a run
    of the same kind on another task or with another planner is estimated by. Untimed
    evaluations act as collecting does."""
    updates, acting, tests = [], [], []
    for r in rows:
        if "time/act_s" in r and "time/collect_s" in r:
            updates.append(r["time/collect_s"] - r["time/act_s"])
            acting.append(r["time/act_s"] / (steps * work))
        if "time/test_s" in r:
            tests.append(r["time/test_s"] / (tests_per_evaluation * steps * work))
    return updates, acting, tests or acting


def seconds_left(runs, pool=None):
    """(core-seconds the runs not done have left, the runs not done with no times to go by,
    the runs counted by others' times, scaled): estimates() summed, each run's seconds times
    its threads (the cores it holds; a run's kind includes its --threads, so its seconds are
    those of runs at its threads)."""
    left = estimates(runs, pool)
    untimed = [r for r in runs if r.folder in left and left[r.folder][0] is None]
    scaled = [r for r in runs if r.folder in left and left[r.folder][1]]
    threads = {r.folder: r.threads for r in runs}
    return (sum(t * threads[f] for f, (t, _) in left.items() if t is not None), untimed,
            scaled)


def estimates(runs, pool=None):
    """{run folder: (seconds it has left or None, whether by others' times, scaled)} of each
    run not done. A run goes by the median logged times of the runs of its kind among `pool`
    (default: `runs`); without those, by the runs of its kind with the same CEM on another task
    (kind(exact=False, same_planner=True)), else with another CEM (kind(exact=False)), per
    update and per action, scaled to its own episodes' length, planning work and test
    episodes (a compiled bfloat16 CEM's time grows slower than its work: the paper's planner
    took 4.6x the cpu preset's for 6.7x the work, NOTES.md section 8, so the same planner's
    times come first); without those, by the agent that PROXIES names for its own, so scaled
    too; without those either, its time is None. Each of these goes by the rows logged on
    this machine (their `machine`, runtime.machine) where its kind has any, else by all."""
    import fenet  # torch: only once a time is asked for
    import runtime
    import schedule
    read = {r.folder: (r.metrics(), r.config()) for r in [*(pool or runs), *runs]}
    here = {}  # device -> runtime.machine(device), this machine's name in the rows

    def on_this_machine(rows, cfg):
        if cfg.device not in here:
            here[cfg.device] = runtime.machine(cfg.device)
        return [x for x in rows if x.get("machine") == here[cfg.device]]

    def tests_per_evaluation(r, cfg):
        return cfg.eval_episodes * (len(fenet.test_policies(cfg)) if r.script == "train.py"
                                    else 1)

    def steps_of(cfg):  # the agent steps of the run's episodes, as its environment counts them
        return envs.episode_steps(cfg.task, cfg.action_repeat, cfg.max_episode_steps)

    def gather(select):  # per kind: the logged times of its runs' rows that `select` keeps;
        times, elsewhere, same_cem = {}, {}, {}  # per action, by kind(exact=False), same CEM
        for r in pool or runs:
            rows, cfg = read[r.folder]
            n = tests_per_evaluation(r, cfg)
            for t, rows in rows_by_threads(r, select(rows, cfg)).items():
                per_action = per_action_times(rows, steps_of(cfg), n, planning_work(cfg))
                for lists, logged in (
                        (times.setdefault(at_threads(kind(r), t), ([], [])),
                         logged_times(rows, n)),
                        (elsewhere.setdefault(at_threads(kind(r, exact=False), t), ([], [], [])),
                         per_action),
                        (same_cem.setdefault(at_threads(kind(r, exact=False, same_planner=True),
                                                        t), ([], [], [])), per_action)):
                    for into, new in zip(lists, logged):  # each kind's lists gather every run's
                        into += new
        return times, elsewhere, same_cem

    # a kind's times from this machine's rows where it has any, else every machine's: on
    # session 18's AMD the sweep read 15.9 core-hours for its 15 PlaNet runs left by times
    # mostly logged on an Intel, where one of those runs estimated its own 3.1 h
    def prefer(mine, every):
        return {k: mine[k] if mine.get(k) and mine[k][0] else v for k, v in every.items()}
    times, elsewhere, same_cem = (prefer(m, e) for m, e in
                                  zip(gather(on_this_machine), gather(lambda rows, cfg: rows)))
    left = {}
    for r in (x for x in runs if not x.done):
        rows, cfg = read[r.folder]
        done = max((x["episode"] for x in rows if "episode" in x), default=0)
        collect, tests = times.get(kind(r), ([], []))
        by_others = not collect or not tests
        if by_others:
            updates, acting, per_test = same_cem.get(kind(r, exact=False, same_planner=True),
                                                     ([], [], []))
            if not updates:
                updates, acting, per_test = elsewhere.get(kind(r, exact=False), ([], [], []))
            proxy = proxy_kind(r)
            if not updates and proxy:  # its agent untimed: another agent's times, scaled
                updates, acting, per_test = elsewhere.get(proxy[0], ([], [], []))
                updates = [proxy[1] * u for u in updates]
            if not updates:
                left[r.folder] = (None, False)
                continue
            actions = steps_of(cfg) * planning_work(cfg)  # in units of per_action_times
            collect = [float(np.median(updates)) + float(np.median(acting)) * actions]
            tests = [float(np.median(per_test)) * actions * tests_per_evaluation(r, cfg)]
        left[r.folder] = ((r.episodes - done) * float(np.median(collect))
                          + schedule.evaluations_left(cfg, done) * float(np.median(tests)),
                          by_others)
    return left


def time_left_line(runs, pool=None, cores=None, short=False):
    """'about H core-hours left ...' for --status; `short`, for the sweep's bar, names no
    kinds."""
    seconds, untimed, scaled = seconds_left(runs, pool)
    left = sum(not r.done for r in runs)
    if not left:
        return "nothing left"

    def count(n):
        return counted(n, "run")
    parts = []
    if left > len(untimed):
        parts.append(f"about {seconds / 3600:.1f} core-hours left for {count(left - len(untimed))}"
                     ", by the logged times of runs of their kind"
                     + (f" (about {seconds / 3600 / cores:.1f} h on {cores} cores)"
                        if cores else ""))
        if scaled and not short:
            parts.append(f"{len(scaled)} of them by their kind's times on another task or "
                         "with another planner, scaled to their episodes' length and planning")
    if untimed and short:
        parts.append(f"{count(len(untimed))} not timed yet")
    elif untimed:
        kinds = sorted({f"{r.agent} on {r.task}" for r in untimed})
        parts.append(f"{count(len(untimed))} not counted, no run of their kind timed yet on any "
                     "task: "
                     + ", ".join(kinds))
    return "; ".join(parts)
