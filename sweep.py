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
results/NAME.{csv,png} (plot.py) and results/NAME.md, a verdict line per claim.
"""
import argparse
import ctypes
import dataclasses
import fcntl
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

import numpy as np

import plot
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

    @property
    def key(self):
        """What the run computes: Runs with the same key are one run (share_twins)."""
        return self.script, tuple(self.args), self.episodes

    @property
    def done(self):
        """Finished with at least the episodes asked for now (DONE records how many)."""
        marker = self.folder / "DONE"
        if not marker.exists():
            return False
        try:
            return json.loads(marker.read_text())["episodes"] >= self.episodes
        except (ValueError, KeyError, TypeError):  # a marker of before it recorded episodes
            return True

    def mark_done(self):
        record = {"episodes": self.episodes, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
        (self.folder / "DONE").write_text(json.dumps(record) + "\n")

    def run_dir(self):
        """train.py's run directory inside the folder, once it has written its config."""
        return started_in(self.folder)

    def metrics(self):
        """The rows of its metrics.jsonl (one per episode or evaluation); [] before any."""
        started = self.run_dir()
        path = started / "metrics.jsonl" if started is not None else None
        if path is None or not path.exists():
            return []
        rows = []
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:  # the line that the running run is writing now
                pass
        return rows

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


def contradictions(run):
    """{field: (saved, now)} for each field that the config saved by the run's started run holds
    otherwise than its flags resolve to now: the spec, or this code's defaults, changed after the
    run began, and --resume would quietly go on with the old value (or a finished run would be
    summarised beside runs of other settings). {} for a run not started."""
    started = run.run_dir()
    if started is None:
        return {}
    import config as config_lib
    cls = config_class(run.script)
    now = dataclasses.asdict(resolved_config(run))
    saved = config_lib.saved_config(json.loads((started / "config.json").read_text()), cls)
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
           device="auto"):
    """agents x tasks x seeds -> Runs, each one CPU thread (--threads 1). --tiny runs live
    apart (NAME_tiny), and so do pixel runs (AGENT_TASK_pixels_sSEED): neither is ever taken
    for a finished run of the real budget. More --episodes than a finished run had resume it."""
    episodes = episodes or spec["episodes"]
    folder = Path(root) / (name + ("_tiny" if tiny else ""))
    runs = []
    for task in spec["tasks"]:
        for agent in spec["agents"]:
            script = AGENTS[agent][0]
            for variant, flags in variants(agent, spec, tiny):
                for seed in range(seeds or spec["seeds"]):
                    args = [*flags, "--task", task, "--obs", obs, "--seed", str(seed),
                            "--episodes", str(episodes), "--threads", "1", "--no-video",
                            "--device", device, *spec.get("flags", []),
                            *spec.get("agent_flags", {}).get(agent, [])]
                    args += ["--tiny"] if tiny else []
                    run = f"{variant}_{task}{'_pixels' if obs == 'pixels' else ''}_s{seed}"
                    runs.append(Run(run, variant, task, script, args, episodes, folder / run,
                                    folder.name))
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
        twins.setdefault(r.key, []).append(r.folder)

    def rank(folder):  # done first, then started, then the spec's order (a stable sort)
        return not (folder / "DONE").exists(), started_in(folder) is None
    chosen = {k: sorted(folders, key=rank)[0] for k, folders in twins.items()}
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


def run_all(runs, address=None, gpus=0.0, progress=True, cpus=None, finished=None):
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
               disable=not progress, dynamic_ncols=True,
               bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} runs [{elapsed}]{postfix}")
    try:
        while pending:
            if progress:
                try:
                    bar.set_postfix_str(time_left_line(distinct, short=True))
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


# -- the time a sweep has left --------------------------------------------------------------------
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
    import fenet
    import train
    read = {r.folder: (r.metrics(), resolved_config(r)) for r in [*(pool or runs), *runs]}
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
                  + train.evaluations_left(cfg, done) * float(np.median(tests)))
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


# -- results --------------------------------------------------------------------------------------
def final_returns(runs):
    """{task: {agent: [last test return of each seed]}} of the finished runs."""
    out = {}
    for r in runs:
        tests = [x["test/return_mean"] for x in r.metrics() if "test/return_mean" in x]
        if tests:
            out.setdefault(r.task, {}).setdefault(r.agent, []).append(tests[-1])
    return out


def verdicts(name, final):
    """One line per claim of Sec. 4.1-4.4: supported or not, with the numbers. A comparison
    whose gap is smaller than the seeds' spread (the larger standard deviation over seeds of
    the two sides) says so: at 3 seeds such an order is not a finding either way."""
    mean = {t: {a: float(np.mean(v)) for a, v in agents.items()} for t, agents in final.items()}

    def best(task, *agents):
        return max(agents, key=lambda a: mean[task].get(a, -np.inf), default=None)

    def runner_up(task, first):
        return best(task, *(a for a in mean[task] if a != first))
    checks = []  # (task, text, holds, the pairs of sides it rests on: agents or numbers)
    for task, m in sorted(mean.items()):
        if name == "dense":
            checks.append((task, "PlaNet with demonstrations above PlaNet",
                           m.get("planet_demos", -1) > m.get("planet", np.inf),
                           [("planet_demos", "planet")]))
            if task == "quadruped_walk":
                checks.append((task, "FENet best", best(task, *m) == "fenet",
                               [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":
                top = 0.9 * max(m.values())
                checks.append((task, "FENet within 10% of the best",
                               m.get("fenet", -1) >= top, [("fenet", top)]))
        elif name == "sparse":
            checks.append((task, "FENet above PlaNet and PlaNet with demonstrations",
                           best(task, *m) == "fenet", [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":  # "not able to get even a single reward": both
                for agent, label in (("planet", "PlaNet"),
                                     ("planet_demos", "PlaNet with demonstrations")):
                    checks.append((task, f"{label} gets no reward (< 1)",
                                   m.get(agent, 1) < 1, []))
        elif name == "suboptimal":
            expert = plot.expert_return(task, "suboptimal")
            checks.append((task, f"FENet above the suboptimal expert's {expert:.0f}",
                           m.get("fenet", -1) > expert, [("fenet", expert)]))
            for bc in ("bc_rnn", "bc_rnn_decoder"):
                checks.append((task, f"{bc} not above the expert", m.get(bc, 0) <= expert,
                               [(bc, expert)]))
        elif name == "planner":
            for preset in sorted(a for a in m if a.startswith("planet_") and a != "planet_paper"):
                checks.append((task, f"PlaNet with the {preset[len('planet_'):]} planner "
                               "within 20% of the paper's planner",
                               abs(m[preset] - m.get("planet_paper", np.inf))
                               <= 0.2 * abs(m.get("planet_paper", 0)), []))
        elif name == "ablation":
            order = sorted(m, key=m.get, reverse=True)
            if task == "walker_walk":
                checks.append((task, "imitation RL best", order[0] == "fenet",
                               [("fenet", runner_up(task, "fenet"))]))
            if task == "cheetah_run":
                checks.append((task, "imitation only best, imitation RL second",
                               order[:2] == ["fenet_imitation_only", "fenet"],
                               list(zip(order, order[1:3]))))

    def ties(task, pairs):  # " (...)" naming each pair whose gap lies within the seeds' spread
        def side(x):
            v = final[task].get(x, [np.nan]) if isinstance(x, str) else [x]
            return float(np.mean(v)), float(np.std(v, ddof=1)) if len(v) > 1 else 0.0, x
        notes = []
        for (ma, sa, a), (mb, sb, b) in ((side(a), side(b)) for a, b in pairs
                                         if b is not None):  # None: no runner-up
            if abs(ma - mb) < max(sa, sb):
                name_b = b if isinstance(b, str) else f"{b:.0f}"
                notes.append(f"{a} - {name_b} = {ma - mb:.0f}, within the seeds' spread, "
                             f"std {max(sa, sb):.0f}")
        return f" ({'; '.join(notes)})" if notes else ""
    numbers = "; ".join(f"{t}: " + ", ".join(
        f"{a} {v:.0f} ({', '.join(f'{x:.0f}' for x in final[t][a])})" for a, v in sorted(m.items()))
        for t, m in sorted(mean.items()))
    return [f"- {'supported' if ok else 'not supported'}: {task}: {text}{ties(task, pairs)}"
            for task, text, ok, pairs in checks], numbers


def summarise(name, spec, runs, results=ROOT / "results"):
    """results/NAME.{csv,png} and NAME.md once every run is done."""
    results.mkdir(parents=True, exist_ok=True)
    dirs = [r.run_dir() for r in runs]
    plot.plot(dirs, results / f"{name}.png", x="episode", expert=spec.get("expert_line"))
    plot.write_csv(dirs, results / f"{name}.csv", x="episode")
    lines, numbers = verdicts(name, final_returns(runs))
    text = [f"# {name}: Sec. {spec['section']}", "", f"Claim: {spec['claim']}.", "",
            f"Runs: {len(runs)} ({', '.join(spec['agents'])} on {', '.join(spec['tasks'])}); "
            f"final test return, mean over seeds (each seed): {numbers}.", "", *lines, "",
            f"Written by `python sweep.py {name}` on {time.strftime('%Y-%m-%d')}."]
    (results / f"{name}.md").write_text("\n".join(text) + "\n")
    return results / f"{name}.md"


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
    if args.cpus is not None and not 1 <= args.cpus <= (os.cpu_count() or 1):
        p.error(f"--cpus {args.cpus}: this machine has {os.cpu_count()} cores; give 1 to "
                f"{os.cpu_count()}")
    stop_on_sigterm()
    names = list(dict.fromkeys(args.experiments))  # each once, in the order given
    specs = {name: load_spec(name, args.spec) for name in names}  # a bad name fails here

    def runs_of(name, spec):
        return expand(name, spec, args.root, args.obs, args.episodes, args.seeds, args.tiny,
                      args.device)
    everything = [r for n in experiment_names(args.spec)
                  for r in runs_of(n, specs.get(n) or load_spec(n, args.spec))]
    runs = {name: share_twins(runs_of(name, specs[name]), everything) for name in names}
    if args.status:
        print("\n".join(line for rs in runs.values() for line in status(rs)))
        unique = one_per_folder([r for rs in runs.values() for r in rs])
        done = sum(r.done for r in unique)
        begun = sum(not r.done and r.run_dir() is not None for r in unique)
        print(f"{done} of {len(unique)} runs done, {begun} begun, "
              f"{len(unique) - done - begun} not started")
        pool = one_per_folder(share_twins(everything, everything))  # every kind's times
        print(time_left_line(unique, pool, args.cpus or os.cpu_count()))
        return
    for run in (r for rs in runs.values() for r in rs):
        for field, (saved, now) in contradictions(run).items():
            raise SystemExit(
                f"sweep.py: {run.folder} started with {field}={saved!r} but the spec and this "
                f"code now give {field}={now!r}; delete that folder to run it afresh, or pass "
                "another --root")
    for name, rs in runs.items():
        shared = sum(r.folder.parent.name != r.experiment for r in rs)
        print(f"{name}: {len(rs)} runs, {sum(not r.done for r in rs)} to run, in "
              f"{Path(args.root) / name}" + (f" ({shared} of them another experiment's, the "
                                             "same run)" if shared else ""), file=sys.stderr)
    written = set()

    def summarise_finished(_run=None):  # every experiment whose runs are all done, once
        for name, rs in runs.items():
            if name not in written and all(r.done for r in rs):
                written.add(name)
                print(summarise(name, specs[name], rs, Path(args.results)))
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
