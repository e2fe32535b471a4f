"""experiments.py without Ray: a Run's command line, its DONE marker and record, what it reads
of itself from its run directory or its record, the spec's errors word for word, the runs an
experiment expands to, and twins. (tests/test_sweep.py runs sweeps of them.)"""
import dataclasses
import json

import pytest

import experiments
from helpers import SWEEP_SPEC, expand_spec, make_sweep_spec, write_run_dir


def a_run(tmp_path, records=True, **kw):
    """The planet run of the test spec's experiment `two`, with its records under tmp_path."""
    [run] = [r for r in expand_spec("two", tmp_path / "sweeps", make_sweep_spec(tmp_path),
                                    tiny=True, records=tmp_path / "records" if records else None,
                                    **kw) if r.agent == "planet"]
    return run


def start(run, cfg=None, rows=(), partial=""):
    """train.py's run directory in the run's folder, as a run leaves it."""
    return write_run_dir(run.folder / "planet_cheetah_run_s0_20261222-000000", cfg, rows, partial)


def test_a_run_starts_with_its_flags_and_goes_on_with_resume(tmp_path):
    run = a_run(tmp_path, threads=2)
    assert run.argv() == ["baselines.py", *run.args, "--logdir", str(run.folder)]
    assert run.args[:2] == ["--agent", "planet"] and run.threads == 2
    started = start(run)
    assert run.argv() == ["baselines.py", "--resume", str(started), "--episodes", "2",
                          "--threads", "2"]
    assert run.run_dir() == started == experiments.started_in(run.folder)
    by_hand = dataclasses.replace(run, args=run.args[:2])  # no --threads: one thread
    assert by_hand.threads == 1 and by_hand.argv()[-2:] == ["--threads", "1"]


def test_a_record_holds_what_the_run_was_and_what_it_logged(tmp_path, monkeypatch):
    monkeypatch.setattr(experiments.time, "strftime", lambda f: f"T({f})")
    run = a_run(tmp_path)
    assert run.record == tmp_path / "records" / "two_tiny" / "planet_cheetah_run_s0.json"
    assert not run.done and run.saved_record() is None and run.results() is None
    assert run.metrics() == [] and run.saved_config() is None
    rows = [{"episode": 1, "env_steps": 40}, {"episode": 2, "test/return_mean": 3.0}]
    started = start(run, {"task": "cheetah_run", "seed": 0}, rows, partial='{"episode": 3, "en')
    assert run.metrics() == rows  # the line being written is left out
    assert run.results() == started and run.saved_config() == {"task": "cheetah_run", "seed": 0}
    run.mark_done()
    assert json.loads((run.folder / "DONE").read_text()) == {
        "episodes": 2, "date": "T(%Y-%m-%d %H:%M:%S)"}
    text = run.record.read_text()
    assert json.loads(text) == {
        "run": "two_tiny/planet_cheetah_run_s0", "script": "baselines.py", "args": run.args,
        "episodes": 2, "date": "T(%Y-%m-%d %H:%M:%S)",
        "config": {"task": "cheetah_run", "seed": 0}, "metrics": rows}
    assert text.endswith("]}\n") and ", " not in text and '": ' not in text  # compact
    assert not list(run.record.parent.glob("*.tmp"))
    run.write_record()  # again, into the folder that exists now
    assert json.loads(run.record.read_text())["metrics"] == rows
    # elsewhere (a fresh checkout): no sweeps/ folder, only the committed record
    (run.folder / "DONE").unlink()
    for f in sorted(started.iterdir()):
        f.unlink()
    started.rmdir()
    assert run.done and run.results() == run.record and run.metrics() == rows
    assert run.saved_config() == {"task": "cheetah_run", "seed": 0}
    assert not a_run(tmp_path, episodes=3).done  # a longer budget: not done
    run.record.write_text('{"config": ')  # half written: as none
    assert run.saved_record() is None and not run.done and run.results() is None
    run.record.write_text('{"config": {}}')  # a record that does not say its episodes
    assert not a_run(tmp_path, episodes=1).done


def test_without_records_a_finished_run_is_its_done_marker(tmp_path):
    run = a_run(tmp_path, records=False)
    assert run.record is None and run.saved_record() is None
    start(run)
    run.mark_done()
    assert run.done and not (tmp_path / "records").exists()
    (run.folder / "DONE").write_text("finished\n")  # a marker of before it held episodes
    assert run.done
    (run.folder / "DONE").write_text("3\n")  # one that is JSON, not an object of episodes
    assert run.done


def test_a_refusal_is_the_scripts_one_line_error():
    def refused(*flags):
        return experiments.refusal(experiments.Run("r", "planet", "cheetah_run", "baselines.py",
                                                   list(flags), 1, None))
    assert refused("--candidates", "4", "--top-candidates", "5") == (
        "--top-candidates 5 must be at most --candidates 4: CEM refits to the best K of J")
    assert refused("--free-nats", "x") == "argument --free-nats: invalid float value: 'x'"
    assert refused("--agent", "error: x") == "--agent 'error: x' is not one of planet, " \
        "planet_demos, bc_rnn, bc_rnn_decoder"
    assert refused("--bogus", "error: y") == "unrecognized arguments: --bogus error: y"
    assert refused() is None


def test_a_saved_config_contradicts_its_flags_except_where_resume_may_change_it(tmp_path):
    import dataclasses
    run = a_run(tmp_path)
    saved = dataclasses.asdict(run.config())
    start(run, {**saved, "video": True, "logdir": "elsewhere", "threads": 7, "episodes": 9,
                "device": "cuda"})
    assert experiments.contradictions(run) == {}
    (run.run_dir() / "config.json").write_text(json.dumps({**saved, "gamma": 0.5}))
    assert experiments.contradictions(run) == {"gamma": (0.5, 0.99)}


@pytest.mark.parametrize("edit,message", [
    (lambda s: s.replace("episodes = 2", "episodes = 0").replace("seeds = 1", 'seeds = "3"'),
     "[two]: episodes and seeds must be whole numbers >= 1; it has episodes = 0, seeds = '3'"),
    (lambda s: s.replace('agents = ["fenet_rl_only", "planet"]', "agents = []").replace(
        'tasks = ["cheetah_run"]', 'tasks = "cheetah_run"'),
     '[two]: give agents and tasks as lists of names, e.g. tasks = ["walker_walk"]'),
    (lambda s: s.replace('agents = ["fenet_rl_only", "planet"]', "agents = []"),
     '[two]: give agents as a list of names, e.g. tasks = ["walker_walk"]'),
    (lambda s: s.replace('"planet"]', '"planet", "dreamer", "sac"]'),
     "[two]: unknown agents ['dreamer', 'sac']; known: fenet, fenet_imitation_only, "
     "fenet_rl_only, fenet_imitation_pretrained_rl, planet, planet_demos, bc_rnn, "
     "bc_rnn_decoder"),
    (lambda s: s + 'agent_flags = {bc_rnn = ["--lr", "1"]}\n',
     "[two]: agent_flags for ['bc_rnn'], which the experiment does not run; its agents: "
     "fenet_rl_only, planet"),
    (lambda s: s + 'planner = ["paper", "fast"]\n' + "[planners]\ncpu = []\n",
     "[two]: planner ['fast'] is not in [planners]; it has paper, cpu"),
    (lambda s: s + 'planner = ["paper", "cpu"]\nplanner_flags = {fast = ["--candidates", "9"]}'
     "\n[planners]\ncpu = []\nfast = []\n",
     "[two]: planner_flags for ['fast'], which the experiment does not plan with; its planner: "
     "paper, cpu"),
])
def test_a_bad_spec_is_one_line_naming_what_to_fix(edit, message, tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text(edit(SWEEP_SPEC.replace("TASKS", '["cheetah_run"]')))
    with pytest.raises(SystemExit) as e:
        experiments.load_spec("two", path)
    assert str(e.value) == f"sweep.py: {path} {message}"


def test_an_experiment_expands_to_agents_tasks_seeds_and_planner_presets(tmp_path):
    path = tmp_path / "spec.toml"
    path.write_text("[planners]\ncpu = [\"--candidates\", \"9\"]\n" + SWEEP_SPEC.replace(
        "TASKS", '["cheetah_run"]').replace("flags = []", 'flags = ["--gamma", "0.9"]').replace(
        "seeds = 1", 'seeds = 2\nplanner = ["paper", "cpu"]'))
    assert experiments.experiment_names(path) == ["two"]
    spec = experiments.load_spec("two", path)
    assert spec["planner"] == {"paper": [], "cpu": ["--candidates", "9"]}
    runs = experiments.expand("two", spec, tmp_path / "sweeps", obs="pixels", device="cpu")
    assert [r.name for r in runs] == [
        "fenet_rl_only_cheetah_run_pixels_s0", "fenet_rl_only_cheetah_run_pixels_s1",
        "planet_paper_cheetah_run_pixels_s0", "planet_paper_cheetah_run_pixels_s1",
        "planet_cpu_cheetah_run_pixels_s0", "planet_cpu_cheetah_run_pixels_s1"]
    assert runs[4].args == ["--agent", "planet", "--candidates", "9", "--task", "cheetah_run",
                            "--obs", "pixels", "--seed", "0", "--episodes", "2", "--threads", "1",
                            "--no-video", "--device", "cpu", "--gamma", "0.9"]
    assert runs[4].folder == tmp_path / "sweeps" / "two" / runs[4].name
    assert (runs[4].experiment, runs[4].agent, runs[4].script) == ("two", "planet_cpu",
                                                                   "baselines.py")
    tiny = experiments.expand("two", spec, tmp_path / "sweeps", tiny=True)
    assert tiny[4].args[:2] == ["--agent", "planet"] and tiny[4].args[-1] == "--tiny"
    assert "--candidates" not in tiny[4].args  # --tiny keeps its own tiny planner
    assert experiments.variants("planet", {}) == [("planet", ["--agent", "planet"])]
    assert experiments.variants("planet", spec) == [
        ("planet_paper", ["--agent", "planet"]),
        ("planet_cpu", ["--agent", "planet", "--candidates", "9"])]
    bare = {k: v for k, v in spec.items() if k not in ("flags", "planner")}
    assert experiments.expand("two", bare, tmp_path)[0].args[-2:] == ["--device", "auto"]


def test_a_twin_that_is_done_or_started_is_taken_over_the_specs_first(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC.replace("[two]", "[one]").replace("TASKS", '["cheetah_run"]')
                    + SWEEP_SPEC.replace("TASKS", '["cheetah_run"]'))
    everything = [r for n in experiments.experiment_names(spec)
                  for r in expand_spec(n, tmp_path, spec, tiny=True)]
    one, two = everything[:2], everything[2:]
    assert [r.folder for r in experiments.share_twins(two, everything)] == [r.folder for r in one]
    two[1].folder.mkdir(parents=True)
    two[1].mark_done()  # two's planet finished before the twins were shared (an older sweep)
    assert [r.folder for r in experiments.share_twins(one, everything)] == [one[0].folder,
                                                                            two[1].folder]
    differ = expand_spec("two", tmp_path, spec, episodes=3, tiny=True)
    assert experiments.share_twins(differ, everything) == differ  # another budget: another run
    (tmp_path / "three" / "run").mkdir(parents=True)  # not done, but started: taken first
    (tmp_path / "three" / "run" / "config.json").write_text("{}")
    started = dataclasses.replace(one[1], folder=tmp_path / "three")
    assert experiments.share_twins([one[1]], [one[1], started])[0].folder == tmp_path / "three"


def test_an_unknown_experiment_task_or_spec_file_names_the_fix(tmp_path):
    with pytest.raises(SystemExit, match="no experiment 'x'.*dense, sparse"):
        experiments.load_spec("x")
    bad = tmp_path / "spec.toml"
    bad.write_text(SWEEP_SPEC.replace("TASKS", '["cheetah_fly"]'))
    with pytest.raises(SystemExit, match=r"\[two\]: unknown task 'cheetah_fly'; valid tasks"):
        experiments.load_spec("two", bad)
    bad.write_text(SWEEP_SPEC.replace("TASKS", '"cheetah_run"'))
    with pytest.raises(SystemExit, match=r"\[two\]: give tasks as a list of names"):
        experiments.load_spec("two", bad)
    bad.write_text("[two\n")
    with pytest.raises(SystemExit, match="is not valid TOML"):
        experiments.experiment_names(bad)
    with pytest.raises(SystemExit, match="no spec file"):
        experiments.load_spec("two", tmp_path / "none.toml")


def test_the_committed_experiments_expand_to_the_paper_comparisons():
    runs = {name: expand_spec(name, "/tmp/x")
            for name in ("dense", "sparse", "suboptimal", "ablation")}
    assert len(runs["dense"]) == 3 * 3 * 3 and len(runs["ablation"]) == 4 * 2 * 3
    assert all("--sparse" in r.args for r in runs["sparse"])
    assert all(r.args[r.args.index("--expert") + 1] == "suboptimal"
               for r in runs["suboptimal"])
    pretrain = {r.agent: r.args[r.args.index("--pretrain-episodes") + 1]
                for r in runs["ablation"] if "--pretrain-episodes" in r.args}
    assert pretrain == {"fenet_imitation_pretrained_rl": "10"}  # leaves F_IL within 30 episodes
    episodes = experiments.load_spec("ablation")["episodes"]
    assert int(pretrain["fenet_imitation_pretrained_rl"]) < episodes


def test_every_committed_record_agrees_with_the_committed_spec(tmp_path):
    # a fresh checkout has no sweeps/, only results/runs/: `python sweep.py NAME` compares each
    # record's config with what the spec resolves to now and refuses the whole sweep at the first
    # difference. A field added after a run (plan_int8, session 33) must read, through
    # config.BEFORE, as what the run did, or `python sweep.py NAME` stops there.
    checked = 0
    for name in experiments.experiment_names():
        runs = expand_spec(name, tmp_path, records=experiments.ROOT / "results" / "runs")
        found = {r.name: experiments.contradictions(r) for r in runs
                 if r.saved_config() is not None}
        assert {run: c for run, c in found.items() if c} == {}, name
        checked += len(found)
    assert checked >= 60  # dense 27, sparse 18, suboptimal 9, ablation's own, planner's own


def test_planet_plans_with_the_experiments_planner_preset(tmp_path):
    cpu = ["--candidates", "300", "--top-candidates", "30", "--optimisation-iters", "5",
           "--plan-amp", "--compile"]  # in bfloat16, compiled (NOTES.md section 5)
    sparse = expand_spec("sparse", tmp_path)
    planned = [r for r in sparse if r.agent in ("planet", "planet_demos")]
    assert planned and all(r.args[2:10] == cpu for r in planned)
    assert not any("--candidates" in r.args for r in sparse if r.agent == "fenet")
    assert not any("--candidates" in r.args  # --tiny keeps the tiny planner of baselines.py
                   for r in expand_spec("sparse", tmp_path, tiny=True))
    both = expand_spec("planner", tmp_path)
    names = {r.name: r for r in both}
    assert {"planet_cpu_walker_walk_s0", "planet_paper_walker_walk_s0"} <= set(names)
    assert "--candidates" not in names["planet_paper_walker_walk_s0"].args
    assert names["planet_paper_walker_walk_s0"].args[2:4] == ["--plan-amp", "--compile"]
    assert names["planet_cpu_walker_walk_s0"].args[2:10] == cpu
    # planner_flags: the paper preset's runs alone evaluate on 5 test episodes, so the cpu
    # preset's are dense's seed 0, one run for both experiments
    assert names["planet_paper_walker_walk_s0"].args[4:6] == ["--eval-episodes", "5"]
    assert "--eval-episodes" not in names["planet_cpu_walker_walk_s0"].args
    dense = {r.name: r for r in expand_spec("dense", tmp_path)}
    assert names["planet_cpu_walker_walk_s0"].key == dense["planet_walker_walk_s0"].key


def test_tiny_pixel_and_longer_sweeps_never_take_a_run_for_done(tmp_path):
    spec = experiments.load_spec("sparse")
    real = experiments.expand("sparse", spec, tmp_path)
    tiny = experiments.expand("sparse", spec, tmp_path, tiny=True)
    pixels = experiments.expand("sparse", spec, tmp_path, obs="pixels")
    assert not {r.folder for r in real} & ({r.folder for r in tiny} | {r.folder for r in pixels})
    run = real[0]
    run.folder.mkdir(parents=True)
    run.mark_done()
    assert run.done
    longer = experiments.expand("sparse", spec, tmp_path, episodes=run.episodes + 10)[0]
    assert longer.folder == run.folder and not longer.done  # resumed to the new budget
