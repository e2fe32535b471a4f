"""The paper's comparisons as sweeps: many train.py / baselines.py runs, one command, on Ray.

    python sweep.py sparse                          # local Ray, one run per core, --threads 1
    python sweep.py sparse suboptimal ablation      # several, in this order, in one queue
    python sweep.py sparse --seeds 1 --episodes 10  # a smaller budget than experiments.toml's
    python sweep.py dense --address HEAD_IP:6379 --obs pixels --device cuda --gpus 1
    python sweep.py ablation --tiny --seeds 1       # tiny runs: checks the machinery
    python sweep.py sparse dense --status           # each run's progress; runs nothing
    python sweep.py sparse --only 'planet_*'        # only these runs, in the patterns' order
    python sweep.py sparse dense --hours 2.5        # start only the runs that end in time
    python sweep.py dense --hours 2.5 --fill        # start all; resumed by the next job
    python sweep.py dense --threads 2               # each run 2 threads, on 2 reserved cores

experiments.toml names each experiment's agents, tasks, flags, episodes and seeds (one entry per
paper figure). Runs live in sweeps/NAME/AGENT_TASK_sSEED/ with their output in log.txt; a
finished run holds DONE and is skipped, an interrupted one continues with --resume, so a sweep
stopped by Ctrl-C, SIGTERM or a crash restarts where it stopped; a run another sweep is running
(its LOCK held) is left to that one. A failed run is reported with its log and the sweep goes
on. A run that two experiments ask for alike (the same agent, flags and budget, e.g. the
ablation's imitation-RL FENet and the dense comparison's) runs once, in one folder, and both
read it (experiments.share_twins). When every run of an experiment is done (at once,
also while the runs of another experiment named in the same command go on):
results/NAME.{csv,png} (plot.py) and results/NAME.md, a verdict line per claim (verdicts.py);
fewer --seeds or other --episodes than the spec's write beside them (NAME_seeds1_episodes10.*),
more seeds over them, each .md naming its command.
--status and the bar tell where the sweep stands and the time it has left (progress.py).
"""
import argparse
import ctypes
import fcntl
import fnmatch
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import envs
import experiments
import progress
import verdicts
from runtime import refuse_below_one, refuse_unwritable, stop_on_sigterm


def _die_with_parent():
    """In the child: SIGTERM when the Ray worker that started it dies (Linux), so a stopped
    sweep never leaves runs behind; train.py checkpoints on SIGTERM."""
    try:
        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


BUSY = "busy"  # execute's answer for a run that another sweep is running
NO_TIME = "no time"  # and for one that would not finish before the sweep's deadline
LATE = "late"  # and for one that Ray started after the deadline (by its node's clock)
STOPPED = "stopped at the deadline"  # and for one that was still going at the deadline


def execute(argv, log, cwd, stop, deadline=None, estimate=None):
    """Run one command, its output to `log`; returns its exit status, or BUSY (running nothing)
    while another sweep runs it: the run's folder holds a LOCK that its runner keeps locked
    (flock; the lock dies with the process), so two sweeps never run one run at once. If the
    file `stop` appears (the sweep was interrupted; a shared file system on a cluster), the run
    gets SIGTERM, saves its checkpoint and stops. With a deadline (time.time() seconds), a run
    that starts after it returns LATE unstarted, one whose estimate (seconds; None: unknown)
    would end after it NO_TIME, and a run still going at the deadline is stopped so. The two
    answers are this node's reading of its own clock: a cluster's driver may read another."""
    if stop.exists():  # the sweep was stopped while this task waited in Ray's queue
        return 130
    now = time.time()
    if deadline is not None and now > deadline:
        return LATE
    if deadline is not None and now + (estimate or 0) > deadline:
        return NO_TIME
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log.parent / "LOCK", "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return BUSY
        return _run_to_log(argv, log, cwd, stop, deadline)


def _run_to_log(argv, log, cwd, stop, deadline=None):
    with open(log, "a") as f:
        f.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} {' '.join(argv)}\n")
        f.flush()
        # its own session: whatever Ray does to the worker's process group, the run is only
        # ever stopped by SIGTERM (a cancelled task below, or its parent's death)
        proc = subprocess.Popen([sys.executable, *argv], cwd=cwd, stdout=f,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=_die_with_parent)
        try:
            while proc.poll() is None:
                late = deadline is not None and time.time() > deadline
                if stop.exists() or late:
                    proc.terminate()
                    proc.wait()
                    return STOPPED if late else proc.returncode
                time.sleep(0.5)
            return proc.returncode
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait()


def run_all(runs, address=None, gpus=0.0, show_bar=True, cpus=None, finished=None,
            deadline=None, pool=None, fill=False, threads=1):
    """Every run not DONE as a Ray task (`threads` CPUs each; a local Ray gets `cpus` of this
    machine's cores, all by default; a Ray this process has started already is used and left
    running), queued begun runs first, then in the order of `runs` (queued), twins once.
    finished(run): called when a run ends well. deadline (time.time() seconds): start no run
    that its time estimate (progress.estimates, from the runs of `pool`, with a 10% margin)
    says would end after it (with `fill`, start those too), and stop those still going then.
    Returns the runs that failed."""
    import ray
    from tqdm import tqdm
    distinct = experiments.one_per_folder(runs)  # twins queued once, where the first of them stands
    todo = queued([r for r in distinct if not r.done])
    failed = []
    if not todo:
        return failed
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    own = not ray.is_initialized()  # else a Ray this process started (a notebook's, the tests')
    if not own:
        have = int(ray.cluster_resources().get("CPU", 0))
        if address or (cpus is not None and cpus != have):
            raise SystemExit(f"sweep.py: Ray is already running in this process, with {have} "
                             f"CPUs; call ray.shutdown() first to sweep on "
                             f"{'--address ' + address if address else f'--cpus {cpus}'}")
    elif address:
        try:
            ray.init(address=address, **quiet)
        except Exception as e:  # noqa: BLE001 - ConnectionError, ray's AuthenticationError, ...
            first = str(e).strip().splitlines()[0][:160] if str(e).strip() else ""
            raise SystemExit(
                f"sweep.py: --address {address}: cannot join that Ray ({type(e).__name__}: "
                f"{first}); check `ray status --address {address}` on this machine, and with "
                "Ray 2.59 on, whose `ray start` asks for a token, export RAY_AUTH_MODE=token here "
                "and on every node, with the cluster's token in ~/.ray/auth_token or "
                "RAY_AUTH_TOKEN (README, cluster)") from e
    else:  # a new local Ray in this process, on this machine's cores, never another's
        ray.init(address="local", num_cpus=cpus or os.cpu_count(), include_dashboard=False,
                 **quiet)
    stop_on_sigterm()  # again: ray.init installs its own handler
    for run in todo:  # a STOP left by an earlier, stopped sweep
        (run.folder / "STOP").unlink(missing_ok=True)
    task = ray.remote(execute).options(num_cpus=threads, num_gpus=gpus)
    left = progress.estimates(todo, pool) if deadline is not None else {}
    cores = int(ray.cluster_resources().get("CPU", 0)) or None  # the Ray's, a cluster's too

    def margin(folder):  # the estimate with 10% to spare; None: no run of its kind timed yet
        if fill:  # started whatever its estimate; the deadline stops it, resumable
            return None
        seconds = left.get(folder, (None, False))[0]
        return None if seconds is None else 1.1 * seconds
    pending = {task.remote(r.argv(), r.folder / "log.txt", str(experiments.ROOT),
                           r.folder / "STOP", deadline, margin(r.folder)): r
               for r in todo}
    # tqdm's own ETA would count every run alike, but a PlaNet run takes 6x a FENet one
    bar = tqdm(total=len(distinct), initial=len(distinct) - len(todo), unit="run", desc="sweep",
               disable=not show_bar, dynamic_ncols=True,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}]{postfix}")

    def time_left():  # the same times and words as --status: the runs of `pool` time each kind
        if show_bar:
            try:
                bar.set_postfix_str(progress.time_left_line(distinct, pool, cores, short=True))
            except Exception as e:  # noqa: BLE001 - an estimate never stops the sweep
                bar.set_postfix_str(f"time left unknown ({type(e).__name__})")
    try:
        time_left()
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=60)
            if not ready:  # a minute on: the time left again
                time_left()
                continue
            run = pending.pop(ready[0])
            try:
                status = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 - a lost worker is a failed run
                status = f"{type(e).__name__}: {e}"
            if status == 0:
                run.mark_done()
                bar.update(1)  # the bar counts runs done: a stopped or failed one is not
                if finished:
                    finished(run)
            elif status == STOPPED:
                bar.write(f"stopped at the deadline: {run.name} (its checkpoint saved; the same "
                          "command resumes it)")
            elif status == LATE:
                bar.write(f"not started: {run.name}: the deadline had come")
            elif status == NO_TIME:  # only ever for a run with an estimate, the one it was given
                bar.write(f"not started: {run.name}: its estimated {margin(run.folder) / 60:.0f} "
                          "min would end after the deadline")
            elif status == BUSY:
                bar.write(f"skipped: {run.name} is being run by another sweep (its "
                          f"{run.folder / 'LOCK'} is held); it is left to that one")
            else:
                failed.append(run)
                bar.write(f"failed: {run.name} (exit {status}); see {run.folder / 'log.txt'}")
            time_left()  # after the last run too: "nothing left", or what stopped runs have left
    except KeyboardInterrupt:
        bar.close()
        print("\ninterrupted: stopping the runs (each saves a checkpoint)...", file=sys.stderr)
        for ref, run in pending.items():  # also those still queued, whose folder may not exist
            run.folder.mkdir(parents=True, exist_ok=True)
            (run.folder / "STOP").touch()  # a running task sends its run SIGTERM
            ray.cancel(ref)  # a queued one never starts
        ray.wait(list(pending), num_returns=len(pending), timeout=300)
        print("stopped: run the same command again to continue where it stopped",
              file=sys.stderr)
        raise
    finally:
        bar.close()
        if own:  # a Ray the caller started stays theirs
            ray.shutdown()
    return failed


def queued(runs):
    """The runs that have begun (an interrupted sweep's), then the others, each group in the
    order given: a resumed sweep finishes what it had started before it starts anything new,
    so a deadline (--hours) never leaves two half-done runs where one would be done."""
    return sorted(runs, key=lambda r: r.run_dir() is None)  # stable: False (begun) first


def selected(runs, patterns):
    """The runs whose name, or EXPERIMENT/name as --status prints it, matches one of the shell
    patterns, in the patterns' order (each run once); all runs, in their order, without
    patterns."""
    if not patterns:
        return runs
    chosen = {}
    for pattern in patterns:
        for r in runs:
            if any(fnmatch.fnmatchcase(n, pattern) for n in (r.name, f"{r.experiment}/{r.name}")):
                chosen.setdefault(id(r), r)
    return list(chosen.values())


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiments", nargs="+", metavar="experiment",
                   help="entries of experiments.toml (dense, sparse, suboptimal, ablation, "
                        "planner); several run in one queue, in the order given")
    p.add_argument("--obs", choices=("state", "pixels"), default="state", help="(default: state)")
    p.add_argument("--episodes", type=int, help="collected episodes per run (default: spec)")
    p.add_argument("--seeds", type=int, help="seeds per agent and task (default: spec)")
    p.add_argument("--device", default="auto", help="each run's: auto, cpu, cuda (default: auto)")
    p.add_argument("--gpus", type=float, default=0.0, help="GPUs per run (Ray num_gpus, default 0)")
    p.add_argument("--address", help="join this Ray cluster (`ray start --head` on a node)")
    p.add_argument("--cpus", type=int, help="cores of this machine for a local Ray, one run "
                                            "each (default: all)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads of each run; Ray reserves as many CPUs for it "
                        "(default 1: one run per core). More end each run sooner where one "
                        "core would not finish it within a job's time; a begun run resumes at "
                        "this value")
    p.add_argument("--root", default=str(experiments.ROOT / "sweeps"),
                   help="where the runs live (default: sweeps/)")
    p.add_argument("--results", default=str(experiments.ROOT / "results"),
                   help="where the summaries (NAME.csv, .png, .md) and the finished runs' "
                        "records (runs/NAME/RUN.json, to commit) go (default: results/)")
    p.add_argument("--spec", default=str(experiments.SPEC), help="(default: experiments.toml)")
    p.add_argument("--tiny", action="store_true", help="--tiny runs: checks the machinery")
    p.add_argument("--status", action="store_true", help="print each run's progress and last "
                   "test return, and run nothing")
    p.add_argument("--hours", type=float, metavar="H",
                   help="a deadline H hours from now (a job's time limit): start no run that "
                        "its estimate from logged times says would end later, and stop those "
                        "still going then (each saves its checkpoint)")
    p.add_argument("--fill", action="store_true",
                   help="with --hours: start runs also where their estimate ends after the "
                        "deadline, so every core works until then; each is stopped there with "
                        "its checkpoint and the same command resumes it (where the run folders "
                        "outlive the job: a cluster's shared file system, a machine that stays)")
    p.add_argument("--only", action="append", metavar="PATTERN",
                   help="run only the runs whose name (AGENT_TASK_sSEED, or EXPERIMENT/"
                        "AGENT_TASK_sSEED) matches this shell pattern, e.g. 'planet_walker*' or "
                        "'sparse/planet_*' (repeatable); they queue in the order of the "
                        "patterns (begun runs first, as always); the experiment is still "
                        "summarised only when all its runs are done; with --status, only these "
                        "are listed")
    args = p.parse_args(argv)
    envs.use_headless_gl()  # before the flags' check imports dm_control (else glfw, no display)
    refuse_below_one(p, args, ("episodes", "seeds"), ", or leave it out for the spec's")
    if args.gpus < 0:
        p.error(f"--gpus {args.gpus}: give 0 (CPU runs) or a positive share of a GPU per run")
    if args.cpus is not None and not 1 <= args.cpus <= (os.cpu_count() or 1):
        p.error(f"--cpus {args.cpus}: this machine has {os.cpu_count()} cores; give 1 to "
                f"{os.cpu_count()}")
    cores = args.cpus or os.cpu_count() or 1
    if args.threads < 1 or (args.address is None and args.threads > cores):
        p.error(f"--threads {args.threads}: each run takes that many of the local Ray's "
                f"{cores} cores; give 1 to {cores}")
    if args.hours is not None and args.hours <= 0:
        p.error(f"--hours {args.hours}: give the hours the sweep may run, more than 0")
    if args.fill and args.hours is None:
        p.error("--fill: give --hours H too (without a deadline every run starts anyway)")
    deadline = None if args.hours is None else time.time() + 3600 * args.hours
    stop_on_sigterm()
    names = list(dict.fromkeys(args.experiments))  # each once, in the order given
    specs = {name: experiments.load_spec(name, args.spec)  # a bad name fails here
             for name in names}

    def runs_of(name, spec):
        return experiments.expand(name, spec, args.root, args.obs, args.episodes, args.seeds,
                                  args.tiny, args.device, records=Path(args.results) / "runs",
                                  threads=args.threads)
    everything = [r for n in experiments.experiment_names(args.spec)
                  for r in runs_of(n, specs.get(n) or experiments.load_spec(n, args.spec))]
    runs = {name: experiments.share_twins(runs_of(name, specs[name]), everything) for name in names}
    for run in experiments.one_per_folder([r for rs in runs.values() for r in rs]):
        refused = experiments.refusal(run)
        if refused:
            raise SystemExit(f"sweep.py: {run.name}: {run.script} refuses its flags "
                             f"({' '.join(run.args)}): {refused}; mend the spec's flags for it "
                             "(or the override given)")
    every = selected([r for rs in runs.values() for r in rs], args.only)
    if not every:
        raise SystemExit(f"sweep.py: --only {' '.join(args.only)} matches none of the runs of "
                         f"{', '.join(names)}; --status without --only lists their names")
    if not args.status:  # where the runs and their records go: before Ray starts
        for name in ("root", "results"):
            refuse_unwritable(p, f"--{name}", getattr(args, name), folder=True)
    unique = experiments.one_per_folder([r for rs in runs.values() for r in rs])
    # every distinct run of the spec: whose logged times estimate the time left of each kind
    pool = experiments.one_per_folder(experiments.share_twins(everything, everything))
    backfill = [r for r in unique if (r.folder / "DONE").exists() and r.saved_record() is None]
    for run in backfill:  # finished by a sweep of before records (or one that crashed after DONE)
        run.write_record()
    if backfill:
        print(f"wrote the records of {len(backfill)} finished runs to "
              f"{Path(args.results) / 'runs'}: commit them to keep the runs", file=sys.stderr)
    if args.status:  # of the runs --only selects, in the spec's order
        chosen, folders = {id(r) for r in every}, {r.folder for r in every}
        print("\n".join(progress.status([r for rs in runs.values() for r in rs
                                         if id(r) in chosen])))
        unique = [r for r in unique if r.folder in folders]  # a run and its twins: one
        done = sum(r.done for r in unique)
        begun = sum(not r.done and r.run_dir() is not None for r in unique)
        print(f"{done} of {len(unique)} runs done, {begun} begun, "
              f"{len(unique) - done - begun} not started")
        print(progress.time_left_line(unique, pool, args.cpus or os.cpu_count()))
        return
    for run in (r for rs in runs.values() for r in rs):
        for field, (saved, now) in experiments.contradictions(run).items():
            raise SystemExit(
                f"sweep.py: {run.folder} started with {field}={saved!r} but the spec and this "
                f"code now give {field}={now!r}; delete that folder (and {run.record}) to run "
                "it afresh, or pass another --root and --results")
    for name, rs in runs.items():
        shared = sum(r.folder.parent.name != r.experiment for r in rs)
        print(f"{name}: {len(rs)} runs, {sum(not r.done for r in rs)} to run, in "
              f"{Path(args.root) / name}" + (f" ({shared} of them another experiment's, the "
                                             "same run)" if shared else ""), file=sys.stderr)
    written = set()
    # a tiny or pixel sweep's summary lies beside the states' one, never over it
    stem = "".join(["_pixels" if args.obs == "pixels" else "", "_tiny" if args.tiny else ""])
    # the budget given over the spec's, named in each summary's "Written by" command
    budget = "".join(f" --{k} {getattr(args, k)}" for k in ("seeds", "episodes")
                     if getattr(args, k) is not None)

    def beside(spec):  # fewer seeds or other episodes than the spec's: a summary of its own
        fewer = args.seeds is not None and args.seeds < spec["seeds"]
        other = args.episodes is not None and args.episodes != spec["episodes"]
        return (f"_seeds{args.seeds}" if fewer else "") + (
            f"_episodes{args.episodes}" if other else "")

    def summarise_finished(_run=None):  # every experiment whose runs are all done, once
        for name, rs in runs.items():
            if name not in written and all(r.done for r in rs):
                written.add(name)
                print(verdicts.summarise(name, specs[name], rs, Path(args.results),
                                         stem + beside(specs[name]), budget))
    summarise_finished()  # those finished before this command
    try:
        failed = run_all(every, args.address, args.gpus, cpus=args.cpus,
                         finished=summarise_finished, deadline=deadline, pool=pool,
                         fill=args.fill, threads=args.threads)
    except KeyboardInterrupt:
        sys.exit(130)
    if failed:
        print(f"{len(failed)} of {len(every)} runs failed: " + ", ".join(
            f"{r.name} ({r.folder / 'log.txt'})" for r in failed), file=sys.stderr)
        sys.exit(1)

if __name__ == "__main__":
    main()
