"""experiments.toml read into runs: each named experiment (a paper figure) expanded into agents
x tasks x seeds Runs of train.py / baselines.py, each with its folder in sweeps/, its record in
results/runs/ and what it knows of itself (done, started, its metrics and saved config). sweep.py
runs them; progress.py and verdicts.py read them.
"""
import contextlib
import dataclasses
import io
import json
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

from config import value_index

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
    def threads(self):
        """Its torch threads (--threads in its flags; 1 without), which a resume may change."""
        i = value_index(self.args, "--threads")
        return 1 if i is None else int(self.args[i])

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
            return [self.script, "--resume", str(started), "--episodes", str(self.episodes),
                    "--threads", str(self.threads)]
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
    else its record) holds otherwise than its flags resolve to now: the spec, or this code's
    defaults, changed after the run began, and --resume would quietly go on with the old value
    (or a finished run would be summarised beside runs of other settings). {} for a run not
    started."""
    saved = run.saved_config()
    if saved is None:
        return {}
    import config as config_lib
    cls = config_class(run.script)
    now = dataclasses.asdict(resolved_config(run))
    saved = config_lib.saved_config(saved, cls)
    free = {*config_lib.RESUME_CHANGES, "video", "logdir"}  # --resume changes or ignores
    return {k: (saved.get(k), v) for k, v in sorted(now.items())
            if k not in free and saved.get(k) != v}


def read_spec(path=SPEC):
    """The spec file as a dict; a missing or malformed file is a one-line error."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise SystemExit(f"sweep.py: no spec file {path}; give --spec an experiments.toml")
    except tomllib.TOMLDecodeError as e:
        raise SystemExit(f"sweep.py: {path} is not valid TOML: {e}")


def load_spec(name, path=SPEC):
    """The experiment `name` of the spec, its `planner` (a preset name or a list of them)
    resolved to {preset: flags} from the spec's [planners] table ("paper" when it names none),
    each preset's flags followed by the experiment's `planner_flags` for it."""
    experiments = read_spec(path)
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
    empty = [k for k in ("agents", "tasks") if not (isinstance(spec.get(k), list) and spec[k])]
    if empty:
        raise SystemExit(f"sweep.py: {path} [{name}]: give {' and '.join(empty)} as "
                         f"{'a list' if len(empty) == 1 else 'lists'} of names, e.g. "
                         "tasks = [\"walker_walk\"]")
    import envs  # dm_control's task list
    for task in spec["tasks"]:
        try:
            envs.split_task(task)
        except ValueError as e:
            raise SystemExit(f"sweep.py: {path} [{name}]: {e}")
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
    own = spec.get("planner_flags", {})  # flags of one preset's runs in this experiment only
    strays = [p for p in own if p not in planner]
    if strays:
        raise SystemExit(f"sweep.py: {path} [{name}]: planner_flags for {strays}, which the "
                         f"experiment does not plan with; its planner: {', '.join(planner)}")
    return {**spec, "planner": {p: [*presets[p], *own.get(p, [])] for p in planner}}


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
           device="auto", records=None, threads=1):
    """agents x tasks x seeds -> Runs, each `threads` CPU threads (--threads). --tiny runs live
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
                            "--episodes", str(episodes), "--threads", str(threads), "--no-video",
                            "--device", device, *spec.get("flags", []),
                            *spec.get("agent_flags", {}).get(agent, [])]
                    args += ["--tiny"] if tiny else []
                    run = f"{variant}_{task}{'_pixels' if obs == 'pixels' else ''}_s{seed}"
                    runs.append(Run(run, variant, task, script, args, episodes, folder / run,
                                    folder.name, records))
    return runs


def experiment_names(path=SPEC):
    """The spec's experiments, in its order."""
    return [n for n in read_spec(path) if n != "planners"]


def share_twins(runs, everything):
    """Runs that compute the same thing (the same script, flags and episodes: the ablation's
    imitation-RL FENet is the dense comparison's on cheetah and walker, the planner comparison's
    cpu-preset PlaNet is dense's seed 0) are one run, run once and read by each experiment. Each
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
