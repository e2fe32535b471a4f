"""The paper's comparisons as sweeps: many train.py / baselines.py runs, one command, on Ray.

    python sweep.py sparse                          # local Ray, one run per core, --threads 1
    python sweep.py sparse suboptimal ablation      # several, in this order, in one queue
    python sweep.py sparse --seeds 1 --episodes 10  # a smaller budget than experiments.toml's
    python sweep.py dense --address HEAD_IP:6379 --obs pixels --device cuda --gpus 1
    python sweep.py ablation --tiny --seeds 1       # tiny runs: checks the machinery
    python sweep.py sparse dense --status           # each run's progress; runs nothing

experiments.toml names each experiment's agents, tasks, flags, episodes and seeds (one entry per
paper figure). Runs live in sweeps/NAME/AGENT_TASK_sSEED/ with their output in log.txt; a
finished run holds DONE and is skipped, an interrupted one continues with --resume, so a sweep
stopped by Ctrl-C, SIGTERM or a crash restarts where it stopped; a run another sweep is running
(its LOCK held) is left to that one. A failed run is reported with its log and the sweep goes
on. A run that two experiments ask for alike (the same agent, flags and budget, e.g. the
ablation's imitation-RL FENet and the dense comparison's) runs once, in one folder, and both
read it (share_twins). When every run of an experiment is done (at once,
also while the runs of another experiment named in the same command go on):
results/NAME.{csv,png} (plot.py) and results/NAME.md, a verdict line per claim (verdicts.py).
--status and the bar tell where the sweep stands and the time it has left (progress.py).
"""
import argparse
import contextlib
import ctypes
import dataclasses
import fcntl
import io
import json
import logging
import os
import signal
import subprocess
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import progress
import verdicts
from runtime import stop_on_sigterm

ROOT = Path(__file__).resolve().parent
SPEC = ROOT / "experiments.toml"
AGENTS = {  # agent name -> (script, its flags)
    "fenet": ("train.py", ["--mode", "imitation_rl"]),
    "fenet_imitation_only": ("train.py", ["--mode", "imitation_only"]),
    "fenet_rl_only": ("train.py", ["--mode", "rl_only"]),
    "fenet_imitation_pretrained_rl": ("train.py", ["--mode", "imitation_pretrained_rl"]),
    "planet": ("baselines.py", ["--agent", "planet"]),
    "planet_demos": ("baselines.py", ["--agent", "planet_demos"]),
    "bc_rnn": ("baselines.py", ["--agent", "bc_rnn"]),
    "bc_rnn_decoder": ("baselines.py", ["--agent", "bc_rnn_decoder"]),
}
PLANNING = {"planet", "planet_demos"}  # agents that plan with CEM: `planner` flags reach them


def started_in(folder):
    """train.py's run directory inside a sweep's run folder, once it has written its config."""
    found = sorted(p.parent for p in folder.glob("*/config.json"))
    return found[-1] if found else None


@dataclass
class Run:
    name: str        # AGENT_TASK_sSEED
    agent: str
    task: str
    script: str
    args: list       # the run's flags, without --logdir / --resume
    episodes: int
    folder: Path     # sweeps/NAME/RUN: log.txt, DONE, and train.py's run directory inside
    experiment: str = ""  # NAME (NAME_tiny): whose run it is; the folder may be a twin's
    records: Path = None  # results/runs: where finished runs leave their record; None: nowhere

    @property
    def key(self):
        """What the run computes: Runs with the same key are one run (share_twins)."""
        return self.script, tuple(self.args), self.episodes

    @property
    def record(self):
        """records/NAME/RUN.json, the finished run's config and metrics in one small file
        (plot.read_run reads it) to commit: where sweeps/ is gone (another machine, a fresh
        checkout) the run is still done, and summarised, from it. None without records."""
        if self.records is None:
            return None
        return Path(self.records) / self.folder.parent.name / f"{self.folder.name}.json"

    def saved_record(self):
        """The record's contents, or None where there is none (or it is not whole)."""
        if self.record is None or not self.record.exists():
            return None
        try:
            return json.loads(self.record.read_text())
        except ValueError:
            return None

    @property
    def done(self):
        """Finished with at least the episodes asked for now (DONE, or else the record, says
        how many)."""
        marker = self.folder / "DONE"
        if not marker.exists():
            record = self.saved_record()
            return record is not None and record.get("episodes", 0) >= self.episodes
        try:
            return json.loads(marker.read_text())["episodes"] >= self.episodes
        except (ValueError, KeyError, TypeError):  # a marker of before it recorded episodes
            return True

    def mark_done(self):
        """DONE in the folder and, with records, the run's record."""
        stamp = {"episodes": self.episodes, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
        (self.folder / "DONE").write_text(json.dumps(stamp) + "\n")
        self.write_record()

    def write_record(self):
        """The record of the finished run, from its run directory (written whole, then renamed:
        a crash leaves the old one or none)."""
        started = self.run_dir()
        if self.record is None or started is None:
            return
        record = {"run": f"{self.folder.parent.name}/{self.folder.name}",
                  "script": self.script, "args": self.args, "episodes": self.episodes,
                  "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                  "config": json.loads((started / "config.json").read_text()),
                  "metrics": self.metrics()}
        self.record.parent.mkdir(parents=True, exist_ok=True)
        partial = self.record.with_suffix(".json.tmp")
        partial.write_text(json.dumps(record, separators=(",", ":")) + "\n")
        partial.replace(self.record)

    def run_dir(self):
        """train.py's run directory inside the folder, once it has written its config."""
        return started_in(self.folder)

    def results(self):
        """Where its results are read from: the run directory, else the record (None: none)."""
        started = self.run_dir()
        if started is not None:
            return started
        return self.record if self.saved_record() is not None else None

    def saved_config(self):
        """The config dict that the run saved (its run directory's, else its record's), or None."""
        started = self.run_dir()
        if started is not None:
            return json.loads((started / "config.json").read_text())
        record = self.saved_record()
        return record["config"] if record is not None else None

    def metrics(self):
        """The rows of its metrics.jsonl (one per episode or evaluation), else of its record;
        [] before any."""
        started = self.run_dir()
        if started is None:
            record = self.saved_record()
            return record["metrics"] if record is not None else []
        path = started / "metrics.jsonl"
        if not path.exists():
            return []
        rows = []
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:  # the line that the running run is writing now
                pass
        return rows

    def config(self):
        """The config that the run's flags resolve to now."""
        return resolved_config(self)

    def argv(self):
        started = self.run_dir()
        if started is not None:  # interrupted: continue it
            return [self.script, "--resume", str(started), "--episodes", str(self.episodes)]
        return [self.script, *self.args, "--logdir", str(self.folder)]


def config_class(script):
    """The Config class that `script` parses its flags into."""
    if script == "baselines.py":
        from baselines import BaselineConfig
        return BaselineConfig
    import config as config_lib
    return config_lib.Config


def resolved_config(run):
    """The config that the run's flags resolve to now."""
    import train
    cfg, _, _, given = train.parse(run.args, config_class(run.script))
    return cfg.resolved(given)


def refusal(run):
    """Why `run.script` would refuse the run's flags (its error message), or None: checked for
    every run before Ray starts, so a bad flag in the spec fails once, not once per run."""
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):  # argparse prints its usage there
            run.config()
    except ValueError as e:
        return str(e)
    except SystemExit:  # argparse: an unknown flag or a bad value
        return err.getvalue().strip().splitlines()[-1].split("error: ", 1)[-1]
    return None


def contradictions(run):
    """{field: (saved, now)} for each field that the config saved by the run (its run directory,
    else its record) holds otherwise than its flags resolve to now: the spec, or this code's defaults, changed after the
    run began, and --resume would quietly go on with the old value (or a finished run would be
    summarised beside runs of other settings). {} for a run not started."""
    saved = run.saved_config()
    if saved is None:
        return {}
    import config as config_lib
    cls = config_class(run.script)
    now = dataclasses.asdict(resolved_config(run))
    saved = config_lib.saved_config(saved, cls)
    free = {"episodes", "device", "threads", "video", "logdir"}  # --resume changes or ignores
    return {k: (saved.get(k), v) for k, v in sorted(now.items())
            if k not in free and saved.get(k) != v}


def load_spec(name, path=SPEC):
    """The experiment `name` of the spec, its `planner` (a preset name or a list of them)
    resolved to {preset: flags} from the spec's [planners] table ("paper" when it names none)."""
    experiments = tomllib.loads(Path(path).read_text())
    presets = {"paper": [], **experiments.pop("planners", {})}
    if name not in experiments:
        raise SystemExit(f"sweep.py: no experiment {name!r} in {path}; it has "
                         f"{', '.join(experiments)}")
    spec = experiments[name]
    bad = [k for k in ("episodes", "seeds") if not (isinstance(spec.get(k), int)
                                                    and spec[k] >= 1)]
    if bad:
        raise SystemExit(f"sweep.py: {path} [{name}]: {' and '.join(bad)} must be whole numbers "
                         f">= 1; it has {', '.join(f'{k} = {spec.get(k)!r}' for k in bad)}")
    unknown = [a for a in spec["agents"] if a not in AGENTS]
    if unknown:
        raise SystemExit(f"sweep.py: {path} [{name}]: unknown agents {unknown}; known: "
                         f"{', '.join(AGENTS)}")
    strays = [a for a in spec.get("agent_flags", {}) if a not in spec["agents"]]
    if strays:
        raise SystemExit(f"sweep.py: {path} [{name}]: agent_flags for {strays}, which the "
                         f"experiment does not run; its agents: {', '.join(spec['agents'])}")
    planner = spec.get("planner", "paper")
    planner = [planner] if isinstance(planner, str) else list(planner)
    missing = [p for p in planner if p not in presets]
    if missing:
        raise SystemExit(f"sweep.py: {path} [{name}]: planner {missing} is not in [planners]; "
                         f"it has {', '.join(presets)}")
    return {**spec, "planner": {p: presets[p] for p in planner}}


def variants(agent, spec, tiny=False):
    """(name, flags) of each way `agent` runs in the experiment: a planning agent once per
    planner preset (named AGENT_PRESET when there are several; --tiny keeps its own tiny
    planner), any other agent once."""
    flags = AGENTS[agent][1]
    planner = spec.get("planner", {"paper": []})
    if agent not in PLANNING:
        return [(agent, flags)]
    return [(agent if len(planner) == 1 else f"{agent}_{p}", [*flags, *([] if tiny else extra)])
            for p, extra in planner.items()]


def expand(name, spec, root, obs="state", episodes=None, seeds=None, tiny=False,
           device="auto", records=None):
    """agents x tasks x seeds -> Runs, each one CPU thread (--threads 1). --tiny runs live
    apart (NAME_tiny), and so do pixel runs (AGENT_TASK_pixels_sSEED): neither is ever taken
    for a finished run of the real budget. More --episodes than a finished run had resume it.
    records: the folder of finished runs' records (Run.record; None: none kept)."""
    episodes = spec["episodes"] if episodes is None else episodes
    folder = Path(root) / (name + ("_tiny" if tiny else ""))
    runs = []
    for task in spec["tasks"]:
        for agent in spec["agents"]:
            script = AGENTS[agent][0]
            for variant, flags in variants(agent, spec, tiny):
                for seed in range(spec["seeds"] if seeds is None else seeds):
                    args = [*flags, "--task", task, "--obs", obs, "--seed", str(seed),
                            "--episodes", str(episodes), "--threads", "1", "--no-video",
                            "--device", device, *spec.get("flags", []),
                            *spec.get("agent_flags", {}).get(agent, [])]
                    args += ["--tiny"] if tiny else []
                    run = f"{variant}_{task}{'_pixels' if obs == 'pixels' else ''}_s{seed}"
                    runs.append(Run(run, variant, task, script, args, episodes, folder / run,
                                    folder.name, records))
    return runs


def experiment_names(path=SPEC):
    """The spec's experiments, in its order."""
    return [n for n in tomllib.loads(Path(path).read_text()) if n != "planners"]


def share_twins(runs, everything):
    """Runs that compute the same thing (the same script, flags and episodes: the ablation's
    imitation-RL FENet is the dense comparison's on cheetah and walker, the planner comparison's
    CPU-preset PlaNet is dense's seed 0) are one run, run once and read by each experiment. Each
    of `runs` takes the folder of its twin among `everything` (every run of the spec) that is
    done, else that has started, else of its first twin in the spec's order."""
    twins = {}
    for r in everything:
        twins.setdefault(r.key, []).append(r)

    def rank(run):  # done first, then started, then the spec's order (a stable sort)
        return not run.done, run.run_dir() is None
    chosen = {k: sorted(rs, key=rank)[0].folder for k, rs in twins.items()}
    return [dataclasses.replace(r, folder=chosen.get(r.key, r.folder)) for r in runs]


def one_per_folder(runs):
    """The first run of each folder, in order: twins (share_twins) are one run."""
    first = {}
    for r in runs:
        first.setdefault(r.folder, r)
    return list(first.values())


def _die_with_parent():
    """In the child: SIGTERM when the Ray worker that started it dies (Linux), so a stopped
    sweep never leaves runs behind; train.py checkpoints on SIGTERM."""
    try:
        ctypes.CDLL("libc.so.6").prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


BUSY = "busy"  # execute's answer for a run that another sweep is running


def execute(argv, log, cwd, stop):
    """Run one command, its output to `log`; returns its exit status, or BUSY (running nothing)
    while another sweep runs it: the run's folder holds a LOCK that its runner keeps locked
    (flock; the lock dies with the process), so two sweeps never run one run at once. If the
    file `stop` appears (the sweep was interrupted; a shared file system on a cluster), the run
    gets SIGTERM, saves its checkpoint and stops."""
    if stop.exists():  # the sweep was stopped while this task waited in Ray's queue
        return 130
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log.parent / "LOCK", "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return BUSY
        return _run_to_log(argv, log, cwd, stop)


def _run_to_log(argv, log, cwd, stop):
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
                if stop.exists():
                    proc.terminate()
                    proc.wait()
                    break
                time.sleep(0.5)
            return proc.returncode
        finally:
            if proc.poll() is None:
                proc.terminate()
                proc.wait()


def run_all(runs, address=None, gpus=0.0, show_bar=True, cpus=None, finished=None):
    """Every run not DONE as a Ray task (one CPU each; a local Ray gets `cpus` of this
    machine's cores, all by default), queued in the order of `runs`, twins once.
    finished(run): called when a run ends well. Returns the runs that failed."""
    import ray
    from tqdm import tqdm
    distinct = one_per_folder(runs)  # twins queued once, where the first of them stands
    todo = [r for r in distinct if not r.done]
    failed = []
    if not todo:
        return failed
    quiet = {"log_to_driver": False, "logging_level": logging.WARNING}
    if address:
        ray.init(address=address, **quiet)
    else:  # a new local Ray in this process, on this machine's cores, never another's
        ray.init(address="local", num_cpus=cpus or os.cpu_count(), include_dashboard=False,
                 **quiet)
    stop_on_sigterm()  # again: ray.init installs its own handler
    for run in todo:  # a STOP left by an earlier, stopped sweep
        (run.folder / "STOP").unlink(missing_ok=True)
    task = ray.remote(execute).options(num_cpus=1, num_gpus=gpus)
    pending = {task.remote(r.argv(), r.folder / "log.txt", str(ROOT), r.folder / "STOP"): r
               for r in todo}
    # tqdm's own ETA would count every run alike, but a PlaNet run takes 6x a FENet one
    bar = tqdm(total=len(distinct), initial=len(distinct) - len(todo), unit="run", desc="sweep",
               disable=not show_bar, dynamic_ncols=True,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}]{postfix}")
    try:
        while pending:
            if show_bar:
                try:
                    bar.set_postfix_str(progress.time_left_line(distinct, short=True))
                except Exception as e:  # noqa: BLE001 - an estimate never stops the sweep
                    bar.set_postfix_str(f"time left unknown ({type(e).__name__})")
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=60)
            if not ready:  # a minute on: the time left again
                continue
            run = pending.pop(ready[0])
            try:
                status = ray.get(ready[0])
            except Exception as e:  # noqa: BLE001 - a lost worker is a failed run
                status = f"{type(e).__name__}: {e}"
            if status == 0:
                run.mark_done()
                if finished:
                    finished(run)
            elif status == BUSY:
                bar.write(f"skipped: {run.name} is being run by another sweep (its "
                          f"{run.folder / 'LOCK'} is held); it is left to that one")
            else:
                failed.append(run)
                bar.write(f"failed: {run.name} (exit {status}); see {run.folder / 'log.txt'}")
            bar.update(1)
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
        ray.shutdown()
    return failed


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("experiments", nargs="+", metavar="experiment",
                   help="entries of experiments.toml (dense, sparse, suboptimal, ablation, "
                        "planner); several run in one queue, in the order given")
    p.add_argument("--obs", choices=("state", "pixels"), default="state")
    p.add_argument("--episodes", type=int, help="collected episodes per run (default: spec)")
    p.add_argument("--seeds", type=int, help="seeds per agent and task (default: spec)")
    p.add_argument("--device", default="auto")
    p.add_argument("--gpus", type=float, default=0.0, help="GPUs per run (Ray num_gpus)")
    p.add_argument("--address", help="join this Ray cluster (`ray start --head` on a node)")
    p.add_argument("--cpus", type=int, help="cores of this machine for a local Ray, one run "
                                            "each (default: all)")
    p.add_argument("--root", default=str(ROOT / "sweeps"), help="where the runs live")
    p.add_argument("--results", default=str(ROOT / "results"))
    p.add_argument("--spec", default=str(SPEC))
    p.add_argument("--tiny", action="store_true", help="--tiny runs: checks the machinery")
    p.add_argument("--status", action="store_true", help="print each run's progress and last "
                   "test return, and run nothing")
    args = p.parse_args(argv)
    for flag, value in (("--episodes", args.episodes), ("--seeds", args.seeds)):
        if value is not None and value < 1:
            p.error(f"{flag} {value}: give 1 or more, or leave it out for the spec's")
    if args.gpus < 0:
        p.error(f"--gpus {args.gpus}: give 0 (CPU runs) or a positive share of a GPU per run")
    if args.cpus is not None and not 1 <= args.cpus <= (os.cpu_count() or 1):
        p.error(f"--cpus {args.cpus}: this machine has {os.cpu_count()} cores; give 1 to "
                f"{os.cpu_count()}")
    stop_on_sigterm()
    names = list(dict.fromkeys(args.experiments))  # each once, in the order given
    specs = {name: load_spec(name, args.spec) for name in names}  # a bad name fails here

    def runs_of(name, spec):
        return expand(name, spec, args.root, args.obs, args.episodes, args.seeds, args.tiny,
                      args.device, records=Path(args.results) / "runs")
    everything = [r for n in experiment_names(args.spec)
                  for r in runs_of(n, specs.get(n) or load_spec(n, args.spec))]
    runs = {name: share_twins(runs_of(name, specs[name]), everything) for name in names}
    for run in one_per_folder([r for rs in runs.values() for r in rs]):
        refused = refusal(run)
        if refused:
            raise SystemExit(f"sweep.py: {run.name}: {run.script} refuses its flags "
                             f"({' '.join(run.args)}): {refused}; mend the spec's flags for it "
                             "(or the override given)")
    unique = one_per_folder([r for rs in runs.values() for r in rs])
    backfill = [r for r in unique if (r.folder / "DONE").exists() and r.saved_record() is None]
    for run in backfill:  # finished by a sweep of before records (or one that crashed after DONE)
        run.write_record()
    if backfill:
        print(f"wrote the records of {len(backfill)} finished runs to "
              f"{Path(args.results) / 'runs'}: commit them to keep the runs", file=sys.stderr)
    if args.status:
        print("\n".join(line for rs in runs.values() for line in progress.status(rs)))
        done = sum(r.done for r in unique)
        begun = sum(not r.done and r.run_dir() is not None for r in unique)
        print(f"{done} of {len(unique)} runs done, {begun} begun, "
              f"{len(unique) - done - begun} not started")
        pool = one_per_folder(share_twins(everything, everything))  # every kind's times
        print(progress.time_left_line(unique, pool, args.cpus or os.cpu_count()))
        return
    for run in (r for rs in runs.values() for r in rs):
        for field, (saved, now) in contradictions(run).items():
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

    def summarise_finished(_run=None):  # every experiment whose runs are all done, once
        for name, rs in runs.items():
            if name not in written and all(r.done for r in rs):
                written.add(name)
                print(verdicts.summarise(name, specs[name], rs, Path(args.results), stem))
    summarise_finished()  # those finished before this command
    every = [r for rs in runs.values() for r in rs]
    try:
        failed = run_all(every, args.address, args.gpus, cpus=args.cpus,
                         finished=summarise_finished)
    except KeyboardInterrupt:
        sys.exit(130)
    if failed:
        print(f"{len(failed)} of {len(every)} runs failed: " + ", ".join(
            f"{r.name} ({r.folder / 'log.txt'})" for r in failed), file=sys.stderr)
        sys.exit(1)

if __name__ == "__main__":
    main()
