"""sweep.py on a local Ray: tiny runs finish, a resumed sweep runs only what is missing, a
failing run is reported and the others go on."""
import dataclasses
import logging
import os
import re
import sys
import time

import pytest

import experiments
import progress
import sweep
import verdicts
from helpers import SWEEP_SPEC, evaluations, expand_spec, make_sweep_spec, write_run_dir

# one pytest-xdist worker runs this file (--dist loadgroup, pytest.ini): one Ray, started once
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def one_ray():
    """One local Ray for this file's sweeps, which use it as they would a notebook's: each
    ray.init took 11 s here beside two runs, most of this file's time. Tests of what happens
    before Ray (refusals, --status, execute) go without."""
    import os
    import ray
    ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False,
             log_to_driver=False)
    yield
    ray.shutdown()


def args(tmp_path, spec):
    return ["two", "--spec", str(spec), "--tiny", "--root", str(tmp_path / "sweeps"),
            "--results", str(tmp_path / "results")]


def two_experiments(tmp_path):
    """A spec of `one` (fenet_rl_only) and `two` (fenet_rl_only and planet): their fenet runs
    are twins, run once in one's folder."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC.replace("[two]", "[one]").replace("TASKS", '["cheetah_run"]')
                    .replace(', "planet"', "") + SWEEP_SPEC.replace("TASKS", '["cheetah_run"]'))
    return spec


def began(run, rows):
    """The run directory train.py leaves in a run's folder: its config as the run resolves it
    now, and these metrics rows."""
    return write_run_dir(run.folder / "a_run", dataclasses.asdict(
        experiments.resolved_config(run)), rows)


@pytest.mark.usefixtures("one_ray")
def test_a_tiny_sweep_runs_resumes_only_what_is_missing_and_writes_results(tmp_path, capsys):
    import ray
    spec = make_sweep_spec(tmp_path)
    node = ray.get_runtime_context().get_node_id()
    sweep.main(args(tmp_path, spec))
    assert ray.get_runtime_context().get_node_id() == node  # this process's Ray, left running
    folders = {r.agent: r.folder
               for r in expand_spec("two", tmp_path / "sweeps", spec, tiny=True)}
    assert all((f / "DONE").exists() for f in folders.values())
    for suffix in (".csv", ".png", ".md"):  # a tiny sweep's, never over the states' two.*
        assert (tmp_path / "results" / f"two_tiny{suffix}").exists()
        assert not (tmp_path / "results" / f"two{suffix}").exists()
    assert "Claim: a test." in (tmp_path / "results" / "two_tiny.md").read_text()
    assert "`python sweep.py two --tiny`" in (tmp_path / "results" / "two_tiny.md").read_text()
    # as if the sweep had been stopped during the PlaNet run: it alone runs again, resumed
    (folders["planet"] / "DONE").unlink()
    (tmp_path / "results" / "runs" / "two_tiny" / "planet_cheetah_run_s0.json").unlink()
    capsys.readouterr()
    sweep.main(args(tmp_path, spec))
    bar = capsys.readouterr().err  # the bar's time left, by the PlaNet run's own logged times
    assert "core-hours left for 1 run, by the logged times" in bar, bar
    assert bar.rstrip().endswith("nothing left"), bar  # once the last run is done
    assert "time left unknown" not in bar
    planet_log = (folders["planet"] / "log.txt").read_text()
    fenet_log = (folders["fenet_rl_only"] / "log.txt").read_text()
    assert planet_log.count("\n# ") == 2 and "--resume" in planet_log.split("\n# ")[-1]
    assert fenet_log.count("\n# ") == 1


@pytest.mark.usefixtures("one_ray")
def test_a_failing_run_is_reported_and_the_others_finish(tmp_path, capsys):
    bad = tmp_path / "corrupt"  # flags that pass every check before the run: D_E unreadable
    bad.mkdir()
    (bad / "000000.npz").write_bytes(b"not an episode")
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC.replace("TASKS", '["cheetah_run"]')
                    .replace('"planet"', '"planet_demos"')
                    .replace("flags = []", f'flags = ["--expert-dir", "{bad}"]'))
    with pytest.raises(SystemExit) as e:
        sweep.main(args(tmp_path, spec))
    assert e.value.code == 1
    err = capsys.readouterr().err
    assert "1 of 2 runs failed" in err and "planet_demos_cheetah_run_s0" in err
    log = tmp_path / "sweeps" / "two_tiny" / "planet_demos_cheetah_run_s0" / "log.txt"
    assert str(log) in err and "000000.npz" in log.read_text()
    done = sorted(p.parent.name for p in (tmp_path / "sweeps" / "two_tiny").glob("*/DONE"))
    assert done == ["fenet_rl_only_cheetah_run_s0"]


def test_begun_runs_are_queued_first_the_rest_in_their_order(tmp_path):
    spec = make_sweep_spec(tmp_path, '["cheetah_run", "walker_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
    assert sweep.queued(runs) == runs  # none begun: the order given
    for r in (runs[3], runs[1]):  # as train.py leaves them once started
        (r.folder / "run_x").mkdir(parents=True)
        (r.folder / "run_x" / "config.json").write_text("{}")
    assert [r.name for r in sweep.queued(runs)] == [runs[i].name for i in (1, 3, 0, 2)]


@pytest.mark.usefixtures("one_ray")
def test_a_run_that_another_sweep_holds_is_left_to_it(tmp_path, capsys):
    import fcntl
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC.replace("TASKS", '["cheetah_run"]').replace(', "planet"', ""))
    run, = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
    run.folder.mkdir(parents=True)
    with open(run.folder / "LOCK", "a") as lock:  # as the runner of another sweep holds it
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        sweep.main(args(tmp_path, spec))
    out = capsys.readouterr()
    assert "skipped: fenet_rl_only_cheetah_run_s0 is being run by another sweep" in (
        out.out + out.err)
    assert not run.done and not (run.folder / "log.txt").exists()  # nothing ran, nothing failed
    assert not (tmp_path / "results").exists()


def test_a_ray_that_cannot_be_joined_is_one_line_naming_the_token(tmp_path, monkeypatch):
    import ray

    def refuse(**kwargs):  # what ray.init says to a cluster that asks for a token
        raise ConnectionError("Failed to connect to Ray cluster at 10.0.0.1:6379\nmore")
    monkeypatch.setattr(ray, "is_initialized", lambda: False)  # as a fresh process finds it
    monkeypatch.setattr(ray, "init", refuse)
    spec = make_sweep_spec(tmp_path)
    with pytest.raises(SystemExit, match=r"--address 10\.0\.0\.1:6379: cannot join that Ray "
                                         r"\(ConnectionError: Failed to connect to Ray cluster "
                                         r"at 10\.0\.0\.1:6379\);.*RAY_AUTH_MODE=token"):
        sweep.main(args(tmp_path, spec) + ["--address", "10.0.0.1:6379"])


def test_more_cpus_than_the_machine_has_is_refused_before_anything_runs(tmp_path, capsys):
    import os
    with pytest.raises(SystemExit):
        sweep.main(["sparse", "--cpus", str((os.cpu_count() or 1) + 1),
                    "--root", str(tmp_path / "sweeps")])
    assert "this machine has" in capsys.readouterr().err and not (tmp_path / "sweeps").exists()


@pytest.mark.usefixtures("one_ray")
def test_runs_of_threads_take_as_many_cores_and_a_resume_takes_the_sweeps_threads(tmp_path,
                                                                                   capsys):
    import json
    import os
    cores = os.cpu_count() or 1
    if cores < 2:
        pytest.skip("one core: a run of 2 threads has no room")
    spec = make_sweep_spec(tmp_path)
    with pytest.raises(SystemExit):  # before anything runs
        sweep.main(args(tmp_path, spec) + ["--threads", str(cores + 1)])
    assert f"each run takes that many of the local Ray's {cores} cores" in capsys.readouterr().err
    assert not (tmp_path / "sweeps").exists()
    sweep.main(args(tmp_path, spec) + ["--threads", str(cores)])
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True, threads=cores)
    spans = []
    for r in runs:
        assert json.loads((r.run_dir() / "config.json").read_text())["threads"] == cores
        log = r.folder / "log.txt"
        first = log.read_text().split("\n# ")[1]
        assert f"--threads {cores}" in first
        start = time.mktime(time.strptime(first[:19], "%Y-%m-%d %H:%M:%S"))
        spans.append((start, int(log.stat().st_mtime)))
    (_, end), (start, _) = sorted(spans)
    assert end <= start  # each held every core of the Ray: one after the other
    # begun, a run resumes with the threads of the sweep that resumes it
    one = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)[1]
    assert one.argv()[-4:] == ["--episodes", "2", "--threads", "1"] and "--resume" in one.argv()


def test_bad_budgets_and_flags_are_refused_before_ray_naming_the_fix(tmp_path, capsys):
    spec = make_sweep_spec(tmp_path)
    root = ["--root", str(tmp_path / "sweeps"), "--tiny"]  # were it to run: seconds
    import os
    cores = os.cpu_count()
    for flag, message in (
            (["--seeds", "0"], "--seeds 0: give 1 or more, or leave it out for the spec's"),
            (["--episodes", "-1"], "--episodes -1: give 1 or more, or leave it out for the "
                                   "spec's"),
            (["--gpus", "-1"], "--gpus -1.0: give 0 (CPU runs) or a positive share of a GPU "
                               "per run"),
            (["--cpus", "0"], f"--cpus 0: this machine has {cores} cores; give 1 to {cores}"),
            (["--threads", "0"], f"--threads 0: each run takes that many of the local Ray's "
                                 f"{cores} cores; give 1 to {cores}"),
            (["--hours", "0"], "--hours 0.0: give the hours the sweep may run, more than 0"),
            (["--fill"], "--fill: give --hours H too (without a deadline every run starts "
                         "anyway)"),
            (["--obs", "image"], "argument --obs: invalid choice: 'image'")):
        with pytest.raises(SystemExit):
            sweep.main(["two", "--spec", str(spec), *root, *flag])
        assert message in capsys.readouterr().err
    assert sweep.main(["two", "--spec", str(spec), *root, "--status", "--cpus",
                       str(cores)]) is None  # every core of this machine
    # on a cluster a run may take more threads than this machine has cores
    assert sweep.main(["two", "--spec", str(spec), *root, "--status", "--address", "x:1",
                       "--threads", str(cores + 1)]) is None
    spec.write_text(SWEEP_SPEC.replace("TASKS", '["cheetah_run"]').replace("seeds = 1",
                                                                           "seeds = 0"))
    with pytest.raises(SystemExit, match=r"\[two\]: seeds must be whole numbers >= 1"):
        sweep.main(["two", "--spec", str(spec), *root])
    for flags, why in (('["--batch-size", "0"]', "--batch-size must be >= 1"),
                       ('["--free-nats", "abc"]', "argument --free-nats: invalid float value")):
        spec.write_text(SWEEP_SPEC.replace("TASKS", '["cheetah_run"]').replace("flags = []",
                                                                               f"flags = {flags}"))
        with pytest.raises(SystemExit, match=rf"fenet_rl_only_cheetah_run_s0: train.py refuses "
                                             rf"its flags \(.*\): {why}"):
            sweep.main(["two", "--spec", str(spec), *root])
    assert not (tmp_path / "sweeps").exists()  # nothing ran


def test_a_stopped_sweep_sends_each_run_sigterm_so_it_checkpoints(tmp_path):
    import threading
    script = tmp_path / "run.py"
    script.write_text("import signal, sys, time\n"
                      "signal.signal(signal.SIGTERM, lambda *a: (print('saved'), sys.exit(130)))\n"
                      "print('started', flush=True)\n"
                      "time.sleep(60)\n")
    log, stop, out = tmp_path / "log.txt", tmp_path / "STOP", {}
    worker = threading.Thread(target=lambda: out.update(
        status=sweep.execute([str(script)], log, str(tmp_path), stop)))
    worker.start()
    while "started" not in (log.read_text() if log.exists() else ""):
        worker.join(0.1)
    stop.touch()  # what run_all does on Ctrl-C or SIGTERM
    worker.join(10)
    assert not worker.is_alive() and out["status"] == 130 and "saved" in log.read_text()
    # a task that Ray starts after the sweep was stopped does not start its run
    assert sweep.execute([str(script)], tmp_path / "late.txt", str(tmp_path), stop) == 130
    assert not (tmp_path / "late.txt").exists()


def test_a_deadline_starts_no_run_that_would_end_after_it_and_stops_those_going(tmp_path):
    script = tmp_path / "run.py"
    script.write_text("import signal, sys, time\n"
                      "signal.signal(signal.SIGTERM, lambda *a: (print('saved'), sys.exit(130)))\n"
                      "time.sleep(60)\n")
    stop, now = tmp_path / "STOP", time.time()
    for deadline, estimate, status in ((now + 3600, 7200.0, sweep.NO_TIME),  # too long
                                       (now - 1, None, sweep.LATE),  # too late
                                       (now - 1, 7200.0, sweep.LATE)):  # too late, whatever else
        log = tmp_path / f"never_{deadline}_{estimate}.txt"
        assert sweep.execute([str(script)], log, str(tmp_path), stop, deadline,
                             estimate) == status
        assert not log.exists()
    log = tmp_path / "log.txt"  # an estimate that fits, or none: it runs until the deadline
    t = time.time()
    assert sweep.execute([str(script)], log, str(tmp_path), stop, time.time() + 1.5,
                         None) == sweep.STOPPED
    assert time.time() - t < 10 and "saved" in log.read_text()


@pytest.mark.usefixtures("one_ray")
def test_a_sweep_with_hours_runs_what_fits_and_leaves_the_rest_unfailed(tmp_path, capsys):
    spec = make_sweep_spec(tmp_path)
    sweep.main(args(tmp_path, spec) + ["--only", "fenet_rl_only*"])  # now fenet's kind is timed
    capsys.readouterr()
    # planet's kind has no times: it would start; with 4 us to go the deadline comes first
    sweep.main(args(tmp_path, spec) + ["--hours", "1e-9"])
    out = capsys.readouterr()
    said = out.out + out.err
    assert "not started: planet_cheetah_run_s0: the deadline had come" in said, said
    assert "failed" not in said
    assert not (tmp_path / "sweeps" / "two_tiny" / "planet_cheetah_run_s0" / "DONE").exists()
    # a second seed, estimated by the first's times (an hour an episode, as if on a slow
    # machine), would end after a 2 s deadline: it waits; with --fill it starts and the
    # deadline stops it, its checkpoint kept
    import json
    first, = (tmp_path / "sweeps" / "two_tiny" / "fenet_rl_only_cheetah_run_s0").glob(
        "*/metrics.jsonl")
    rows = [json.loads(x) for x in first.read_text().splitlines()]
    first.write_text("".join(json.dumps({**r, **({"time/collect_s": 3600.0} if "time/collect_s"
                                                  in r else {})}) + "\n" for r in rows))
    second = args(tmp_path, spec) + ["--only", "fenet_rl_only*", "--seeds", "2"]
    sweep.main(second + ["--hours", str(2 / 3600)])
    said = "".join(capsys.readouterr())
    assert "not started: fenet_rl_only_cheetah_run_s1: its estimated" in said, said
    alone = args(tmp_path, spec) + ["--only", "fenet_rl_only_cheetah_run_s1", "--seeds", "2"]
    sweep.main(alone + ["--hours", str(2 / 3600), "--fill"])
    said = "".join(capsys.readouterr())
    assert "stopped at the deadline: fenet_rl_only_cheetah_run_s1" in said, said
    assert "0/1 runs" in said and "1/1 runs" not in said  # the bar counts runs done only
    # the bar's time left, as --status's, by the first seed's times though --only leaves it out
    assert re.search(r"about 2\.\d core-hours left for 1 run, by the logged times of runs of "
                     r"their kind \(about \d+\.\d h on \d+ cores\)", said), said
    assert "failed" not in said


def test_a_run_started_under_other_flags_stops_the_sweep_before_ray(tmp_path):
    import dataclasses, json
    import train
    from baselines import BaselineConfig
    spec = make_sweep_spec(tmp_path)
    spec.write_text(spec.read_text().replace("flags = []", 'flags = ["--free-nats", "2"]'))
    run = [r for r in expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
           if r.agent == "planet"][0]
    assert experiments.contradictions(run) == {}  # not started
    i = run.args.index("--free-nats")
    old = run.args[:i] + run.args[i + 2:]  # as the spec read before
    cfg, _, _, given = train.parse(old, BaselineConfig)
    started = run.folder / "planet_run"
    started.mkdir(parents=True)
    (started / "config.json").write_text(json.dumps(dataclasses.asdict(cfg.resolved(given))))
    assert experiments.contradictions(run) == {"free_nats": (3.0, 2.0)}
    with pytest.raises(SystemExit, match=r"planet_cheetah_run_s0 started with free_nats=3.0 but "
                                         r"the spec and this code now give free_nats=2.0; delete"):
        sweep.main(args(tmp_path, spec))
    # a run begun before a field existed ran as config.BEFORE says, whatever today's default
    saved = json.loads((started / "config.json").read_text())
    saved["free_nats"] = 2.0
    del saved["start_chunk_weight"]
    (started / "config.json").write_text(json.dumps(saved))
    # tiny: L 8 - burn-in 2
    assert experiments.contradictions(run) == {"start_chunk_weight": (1.0, 6.0)}


@pytest.mark.usefixtures("one_ray")
def test_several_experiments_share_one_queue_and_each_is_summarised_when_it_is_done(
        tmp_path, capsys):
    # "two" runs fenet_rl_only with the same flags and budget as "one": that run is run once,
    # in the folder of "one" (first in the spec), and read by both
    spec = two_experiments(tmp_path)
    results = tmp_path / "results"
    argv = ["--spec", str(spec), "--tiny", "--root", str(tmp_path / "sweeps"),
            "--results", str(results)]
    import os
    import ray
    if (os.cpu_count() or 1) > 1:  # the Ray of this process has another size: refused
        with pytest.raises(SystemExit, match=r"Ray is already running in this process, with "
                                             r"\d+ CPUs; call ray.shutdown\(\) first to sweep "
                                             r"on --cpus 1"):
            sweep.main(["one", "two", "one", "--cpus", "1", *argv])
    ray.shutdown()
    try:
        sweep.main(["one", "two", "one", "--cpus", "1", *argv])
        assert not ray.is_initialized()  # the Ray it started, it shut down
    finally:
        ray.init(address="local", num_cpus=os.cpu_count(), include_dashboard=False,
                 log_to_driver=False)  # this file's again
    root = tmp_path / "sweeps"
    shared = root / "one_tiny/fenet_rl_only_cheetah_run_s0"
    planet = root / "two_tiny/planet_cheetah_run_s0"
    assert (shared / "DONE").exists() and (planet / "DONE").exists()
    assert sorted(p.name for p in root.glob("*/*")) == sorted([shared.name, planet.name])
    assert (shared / "log.txt").read_text().count("\n# ") == 1  # run once, not twice
    # one core, queued in the order given: "one" was summarised before "two"'s run ended
    assert (results / "one_tiny.md").stat().st_mtime <= (planet / "DONE").stat().st_mtime
    assert (results / "two_tiny.md").stat().st_mtime >= (planet / "DONE").stat().st_mtime
    assert "fenet_rl_only" in (results / "one_tiny.md").read_text()
    assert "fenet_rl_only" in (results / "two_tiny.md").read_text()  # its twin's return
    capsys.readouterr()
    sweep.main(["two", "--status", *argv])
    assert ("two_tiny/fenet_rl_only_cheetah_run_s0: done (the run of "
            "one_tiny/fenet_rl_only_cheetah_run_s0)") in capsys.readouterr().out


def test_status_tells_each_runs_progress_and_runs_nothing(tmp_path, capsys):
    spec = make_sweep_spec(tmp_path)
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True,
                       records=tmp_path / "results" / "runs")
    fenet, planet = runs  # fenet_rl_only: done; planet: interrupted after its first episode
    for run, rows in ((fenet, [{"episode": 2, "test/return_mean": 12.3,
                                "test/prior_return_mean": 4.0}]), (planet, [{"episode": 1}])):
        write_run_dir(run.folder / "some_run", rows=rows)
    fenet.mark_done()
    sweep.main(args(tmp_path, spec) + ["--status"])
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("two_tiny/fenet_rl_only_cheetah_run_s0: done; test return 12 at "
                             "episode 2 (policy prior 4); last wrote ")
    assert out[1].startswith("two_tiny/planet_cheetah_run_s0: episode 1 of 2; last wrote ")
    assert out[2] == "1 of 2 runs done, 1 begun, 0 not started"
    assert not planet.done and not (tmp_path / "results" / "two_tiny.md").exists()  # nothing ran
    # the finished run's record, kept to commit, was written for it
    assert fenet.saved_record()["metrics"] == [{"episode": 2, "test/return_mean": 12.3,
                                                "test/prior_return_mean": 4.0}]
    sweep.main(args(tmp_path, spec) + ["--status", "--only", "planet_*"])  # this run only
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3 and out[0].startswith("two_tiny/planet_cheetah_run_s0: episode 1 of 2")
    assert out[1] == "0 of 1 runs done, 1 begun, 0 not started"
    (planet.folder / "some_run" / "config.json").unlink()
    (planet.folder / "some_run" / "metrics.jsonl").unlink()
    assert progress.status([planet]) == ["two_tiny/planet_cheetah_run_s0: not started"]


@pytest.mark.usefixtures("one_ray")
def test_a_run_finished_elsewhere_is_done_and_summarised_from_its_committed_record(
        tmp_path, capsys):
    import json, shutil
    spec = make_sweep_spec(tmp_path)
    sweep.main(args(tmp_path, spec))
    records = tmp_path / "results" / "runs"
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True, records=records)
    assert sorted(p.relative_to(records).as_posix() for p in records.rglob("*.json")) == [
        "two_tiny/fenet_rl_only_cheetah_run_s0.json", "two_tiny/planet_cheetah_run_s0.json"]
    kept = {r.name: r.metrics() for r in runs}
    assert all(any("test/return_mean" in x for x in rows) for rows in kept.values())
    csv = (tmp_path / "results" / "two_tiny.csv").read_text()
    # another machine's checkout: sweeps/ is gone, only the committed records are there
    shutil.rmtree(tmp_path / "sweeps")
    (tmp_path / "results" / "two_tiny.csv").unlink()
    assert all(r.done and r.run_dir() is None for r in runs)
    assert {r.name: r.metrics() for r in runs} == kept
    sweep.main(args(tmp_path, spec))  # runs nothing, summarises from the records
    assert not (tmp_path / "sweeps").exists()
    assert (tmp_path / "results" / "two_tiny.csv").read_text() == csv
    capsys.readouterr()
    sweep.main(args(tmp_path, spec) + ["--status"])
    out = capsys.readouterr().out
    assert "two_tiny/planet_cheetah_run_s0: done; test return" in out and "(its record)" in out
    # a record of other settings than the spec's now stops the sweep, naming the record
    record = runs[1].record
    saved = json.loads(record.read_text())
    saved["config"]["free_nats"] = 2.0
    record.write_text(json.dumps(saved))
    with pytest.raises(SystemExit, match=r"started with free_nats=2.0 .*planet_cheetah_run_s0"
                                         r"\.json"):
        sweep.main(args(tmp_path, spec))
    # a record for fewer episodes than asked is not done: the run runs again, afresh
    assert not expand_spec("two", tmp_path / "sweeps", spec, tiny=True, episodes=3,
                           records=records)[0].done


def test_a_root_or_results_folder_that_cannot_be_made_stops_the_sweep_before_ray(tmp_path,
                                                                                    capsys):
    spec = make_sweep_spec(tmp_path)
    (tmp_path / "file").write_text("")  # a file where a folder must go
    for flag in ("--root", "--results"):
        with pytest.raises(SystemExit) as e:  # refused before Ray or any run starts
            sweep.main(args(tmp_path, spec) + [flag, str(tmp_path / "file" / "x")])
        assert e.value.code == 2 and f"{flag} {tmp_path / 'file' / 'x'}: cannot write there" \
            in capsys.readouterr().err
    sweep.main(args(tmp_path, spec) + ["--status", "--root", str(tmp_path / "file" / "x")])
    assert "0 of 2 runs done" in capsys.readouterr().out  # --status writes no run


def test_the_sweep_renders_headless_unless_the_user_chose_a_backend(tmp_path, monkeypatch):
    spec = make_sweep_spec(tmp_path)
    monkeypatch.delenv("MUJOCO_GL")  # as in a user's shell: dm_control would pick glfw
    sweep.main(args(tmp_path, spec) + ["--status"])
    assert os.environ["MUJOCO_GL"] == "egl"
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # the user's choice stays
    sweep.main(args(tmp_path, spec) + ["--status"])
    assert os.environ["MUJOCO_GL"] == "osmesa"


def test_only_selects_the_matching_runs_in_the_patterns_order(tmp_path):
    spec = make_sweep_spec(tmp_path, '["cheetah_run", "walker_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
    assert [r.name for r in sweep.selected(runs, ["planet_w*", "*cheetah*"])] == [
        "planet_walker_walk_s0", "fenet_rl_only_cheetah_run_s0", "planet_cheetah_run_s0"]
    assert sweep.selected(runs, None) == runs
    assert sweep.selected(runs, ["PLANET*"]) == []  # as the shell matches: case counts
    other = expand_spec("two", tmp_path / "other", spec)  # not tiny: experiment "two"
    assert [f"{r.experiment}/{r.name}" for r in sweep.selected(
        [*runs, *other], ["two/planet_w*", "two_tiny/planet_c*"])] == [
        "two/planet_walker_walk_s0", "two_tiny/planet_cheetah_run_s0"]
    with pytest.raises(SystemExit) as e:
        sweep.main(args(tmp_path, spec) + ["--only", "nothing_*", "--only", "x"])
    assert str(e.value) == ("sweep.py: --only nothing_* x matches none of the runs of two; "
                            "--status without --only lists their names")


@pytest.mark.usefixtures("one_ray")
def test_only_runs_the_matching_runs(tmp_path):
    spec = make_sweep_spec(tmp_path, '["cheetah_run", "walker_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
    sweep.main(args(tmp_path, spec) + ["--only", "planet_cheetah*"])
    assert [r.name for r in runs if (r.folder / "DONE").exists()] == ["planet_cheetah_run_s0"]
    assert not (tmp_path / "results" / "two_tiny.md").exists()  # not all of two is done


def test_the_records_are_not_ignored_by_git_so_they_can_be_committed():
    # .gitignore keeps run directories (runs/, sweeps/) out of git, but not results/runs/
    import shutil, subprocess
    root = experiments.ROOT
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    for path in ("results/runs/sparse/planet_walker_walk_s0.json", "results/sparse.md"):
        assert subprocess.run(["git", "check-ignore", "-q", path], cwd=root).returncode == 1, path
    for path in ("runs/some_run/config.json", "sweeps/sparse/planet_walker_walk_s0/log.txt"):
        assert subprocess.run(["git", "check-ignore", "-q", path], cwd=root).returncode == 0, path


def python_script(tmp_path, body):
    path = tmp_path / "run.py"
    path.write_text(body)
    return str(path)


def test_execute_logs_each_command_and_gives_its_exit_status(tmp_path):
    run = python_script(tmp_path, "import sys\nprint('ran', sys.argv[1:])\nsys.exit(3)\n")
    log, stop = tmp_path / "sweeps" / "two" / "a_run" / "log.txt", tmp_path / "STOP"
    for _ in range(2):  # its folder made; a resumed run's output below the first's
        assert sweep.execute([run, "--x", "1"], log, str(tmp_path), stop) == 3
    text = log.read_text()
    assert text.count(f" {run} --x 1\n") == 2 and text.count("ran ['--x', '1']") == 2
    assert re.fullmatch(r"(\n# \d{4}-\d\d-\d\d \d\d:\d\d:\d\d .*\n.*\n){2}", text), text
    assert (log.parent / "LOCK").exists()
    ok = python_script(tmp_path, "")
    assert sweep.execute([ok], log, str(tmp_path), stop, deadline=time.time() + 60,
                         estimate=None) == 0  # no estimate: started, as it may fit


def test_execute_leaves_a_run_whose_lock_is_held_to_the_sweep_holding_it(tmp_path):
    import fcntl
    run, log = python_script(tmp_path, "print('ran')\n"), tmp_path / "a_run" / "log.txt"
    log.parent.mkdir()
    with open(log.parent / "LOCK", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        assert sweep.execute([run], log, str(tmp_path), tmp_path / "STOP") == sweep.BUSY
    assert not log.exists()
    assert sweep.execute([run], log, str(tmp_path), tmp_path / "STOP") == 0  # released


class RunAll:
    """sweep.run_all's stand-in: remembers what main gave it and finishes the runs it names."""

    def __init__(self, finish=(), fail=()):
        self.finish, self.fail, self.calls = finish, fail, []

    def __call__(self, runs, address, gpus, **kw):
        self.calls.append((runs, address, gpus, kw))
        for run in runs:
            if run.agent in self.finish:  # as train.py leaves a run's folder, then DONE
                began(run, evaluations([1.0]))
                run.mark_done()
                kw["finished"](run)
        return [r for r in runs if r.agent in self.fail]


def test_main_queues_the_selected_runs_with_its_flags_and_summarises_what_finished(
        tmp_path, monkeypatch, capsys):
    spec = make_sweep_spec(tmp_path)
    fake = RunAll(finish=("fenet_rl_only", "planet"))
    monkeypatch.setattr(sweep, "run_all", fake)
    t = time.time()
    sweep.main(args(tmp_path, spec) + ["--gpus", "0.5", "--address", "h:1", "--hours", "2",
                                       "--fill", "--threads", "3", "--only", "planet*"])
    (runs, address, gpus, kw), = fake.calls
    assert [r.name for r in runs] == ["planet_cheetah_run_s0"] and (address, gpus) == ("h:1", 0.5)
    assert kw["cpus"] is None and kw["fill"] and kw["threads"] == 3
    assert runs[0].args[runs[0].args.index("--threads") + 1] == "3"  # each run's torch threads
    assert t + 7200 <= kw["deadline"] <= time.time() + 7200
    # the time left is estimated from every run of the spec, not only those selected
    assert [r.name for r in kw["pool"]] == ["fenet_rl_only_cheetah_run_s0",
                                            "planet_cheetah_run_s0"]
    err = capsys.readouterr().err
    assert f"two: 2 runs, 2 to run, in {tmp_path / 'sweeps' / 'two'}\n" in err
    assert not (tmp_path / "results" / "two_tiny.md").exists()  # fenet_rl_only not run
    fake = RunAll(finish=("fenet_rl_only",))
    monkeypatch.setattr(sweep, "run_all", fake)
    sweep.main(args(tmp_path, spec) + ["--cpus", "1"])
    assert fake.calls[0][3]["deadline"] is None and fake.calls[0][3]["cpus"] == 1
    assert not fake.calls[0][3]["fill"] and fake.calls[0][3]["threads"] == 1
    assert "two: 2 runs, 1 to run" in capsys.readouterr().err
    assert (tmp_path / "results" / "two_tiny.md").exists()  # both done: summarised once
    fake = RunAll()
    monkeypatch.setattr(sweep, "run_all", fake)
    (tmp_path / "results" / "two_tiny.md").unlink()
    sweep.main(args(tmp_path, spec))  # all done before: summarised, nothing to run
    assert (tmp_path / "results" / "two_tiny.md").exists()
    assert [r.done for r in fake.calls[0][0]] == [True, True]  # run_all skips what is done


def test_main_exits_1_naming_each_failed_run_and_its_log(tmp_path, monkeypatch, capsys):
    spec = make_sweep_spec(tmp_path)
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("planet",), fail=("fenet_rl_only",)))
    with pytest.raises(SystemExit) as e:
        sweep.main(args(tmp_path, spec))
    folder = tmp_path / "sweeps" / "two_tiny" / "fenet_rl_only_cheetah_run_s0"
    assert e.value.code == 1
    assert (f"1 of 2 runs failed: fenet_rl_only_cheetah_run_s0 ({folder / 'log.txt'})"
            in capsys.readouterr().err)
    assert not (tmp_path / "results" / "two_tiny.md").exists()


def test_main_passes_the_budget_and_device_on_and_times_every_run_of_the_spec(
        tmp_path, monkeypatch, capsys):
    spec = two_experiments(tmp_path)
    fake = RunAll()
    monkeypatch.setattr(sweep, "run_all", fake)
    t = time.time()
    sweep.main(args(tmp_path, spec) + ["--episodes", "3", "--seeds", "2", "--device", "cpu",
                                       "--hours", "0.5"])
    (runs, _, gpus, kw), = fake.calls
    assert gpus == 0.0 and t + 1800 <= kw["deadline"] <= time.time() + 1800
    assert [r.name for r in runs] == ["fenet_rl_only_cheetah_run_s0",
                                      "fenet_rl_only_cheetah_run_s1", "planet_cheetah_run_s0",
                                      "planet_cheetah_run_s1"]
    assert {r.episodes for r in runs} == {3} and all(
        r.args[r.args.index("--device") + 1] == "cpu" for r in runs)
    assert runs[0].folder.parent.name == "one_tiny"  # the twin, run in one's folder
    assert runs[0].record == tmp_path / "results" / "runs" / "one_tiny" / (runs[0].name +
                                                                          ".json")
    # the pool that times the runs: every distinct run of the spec, one's too
    assert sorted(r.folder.relative_to(tmp_path / "sweeps").as_posix() for r in kw["pool"]) == [
        f"one_tiny/fenet_rl_only_cheetah_run_s{s}" for s in (0, 1)] + [
        f"two_tiny/planet_cheetah_run_s{s}" for s in (0, 1)]
    assert ("two: 4 runs, 4 to run, in " + str(tmp_path / "sweeps" / "two") + " (2 of them "
            "another experiment's, the same run)\n") in capsys.readouterr().err


def test_main_summarises_each_experiment_once_and_beside_the_states_one(tmp_path, monkeypatch,
                                                                         capsys):
    spec = make_sweep_spec(tmp_path)
    said = []
    real = verdicts.summarise
    monkeypatch.setattr(verdicts, "summarise", lambda *a: said.append(a[4]) or real(*a))
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("fenet_rl_only", "planet")))
    sweep.main(args(tmp_path, spec) + ["--obs", "pixels"])
    assert said == ["_pixels_tiny"]  # once, when both runs are done
    assert (tmp_path / "results" / "two_pixels_tiny.md").exists()
    said.clear()
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("fenet_rl_only", "planet")))
    root = ["--spec", str(spec), "--root", str(tmp_path / "sweeps"), "--results",
            str(tmp_path / "results")]
    sweep.main(["two", *root])  # not tiny: the states' summary
    assert said == [""] and (tmp_path / "results" / "two.md").exists()
    assert "`python sweep.py two` on" in (tmp_path / "results" / "two.md").read_text()
    said.clear()  # more seeds than the spec's: the same summary, which names its command
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("fenet_rl_only", "planet")))
    sweep.main(["two", *root, "--seeds", "2"])
    assert said == [""]
    md = (tmp_path / "results" / "two.md").read_text()
    assert "`python sweep.py two --seeds 2` on" in md and "Runs: 4 " in md
    said.clear()  # fewer episodes than the spec's 2: beside it, read at the episodes asked for
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("fenet_rl_only", "planet")))
    sweep.main(["two", *root, "--episodes", "1"])
    assert said == ["_episodes1"] and (tmp_path / "results" / "two.md").read_text() == md
    assert "`python sweep.py two --episodes 1` on" in (
        tmp_path / "results" / "two_episodes1.md").read_text()
    said.clear()  # each experiment once, as its last run ends: one's when fenet's twin ends
    monkeypatch.setattr(verdicts, "summarise", lambda *a: said.append(a[0]) or real(*a))
    monkeypatch.setattr(sweep, "run_all", RunAll(finish=("fenet_rl_only", "planet")))
    (tmp_path / "twins").mkdir()
    sweep.main(["one", "two", "--spec", str(two_experiments(tmp_path / "twins")), "--tiny",
                "--root", str(tmp_path / "twins"), "--results", str(tmp_path / "twins")])
    assert said == ["one", "two"]


def test_main_writes_the_missing_records_of_finished_runs_and_says_so(tmp_path, monkeypatch,
                                                                      capsys):
    spec = make_sweep_spec(tmp_path)
    fenet, planet = expand_spec("two", tmp_path / "sweeps", spec, tiny=True,
                                records=tmp_path / "results" / "runs")
    for run in (fenet, planet):  # finished by a sweep from before records
        began(run, evaluations([1.0]))
        (run.folder / "DONE").write_text("{}\n")
    planet.write_record()
    monkeypatch.setattr(sweep, "run_all", RunAll())
    sweep.main(args(tmp_path, spec) + ["--status"])
    out = capsys.readouterr()
    assert fenet.saved_record() is not None and (
        f"wrote the records of 1 finished runs to {tmp_path / 'results' / 'runs'}: commit them "
        "to keep the runs\n") in out.err
    sweep.main(args(tmp_path, spec) + ["--status"])
    assert "wrote the records" not in capsys.readouterr().err  # none missing now


def test_status_counts_done_begun_and_waiting_runs_and_their_time_left(tmp_path, monkeypatch,
                                                                         capsys):
    spec = make_sweep_spec(tmp_path, '["cheetah_run", "walker_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True,
                       records=tmp_path / "results" / "runs")
    began(runs[0], evaluations([1.0]))
    runs[0].mark_done()
    for run in runs[1:3]:
        began(run, [{"episode": 1}])
    lines = []
    monkeypatch.setattr(progress, "time_left_line", lambda *a: lines.append(a) or "TIME LEFT")
    sweep.main(args(tmp_path, spec) + ["--status", "--cpus", "1"])
    out = capsys.readouterr().out.splitlines()
    assert out[-2:] == ["1 of 4 runs done, 2 begun, 1 not started", "TIME LEFT"]
    (unique, pool, cores), = lines
    assert [r.name for r in unique] == [r.name for r in runs] and cores == 1
    assert [r.name for r in pool] == [r.name for r in runs]


def test_an_estimate_ending_at_the_deadline_starts_and_a_ctrl_c_exits_130(tmp_path,
                                                                           monkeypatch):
    run, stop = python_script(tmp_path, ""), tmp_path / "STOP"
    monkeypatch.setattr(sweep.time, "time", lambda: 1000.0)
    assert sweep.execute([run], tmp_path / "a.txt", str(tmp_path), stop, 1010.0, 10.0) == 0
    assert sweep.execute([run], tmp_path / "b.txt", str(tmp_path), stop, 1000.0, None) == 0
    assert sweep.execute([run], tmp_path / "c.txt", str(tmp_path), stop, 1010.0,
                         10.5) == sweep.NO_TIME
    assert sweep.execute([run], tmp_path / "d.txt", str(tmp_path), stop, 999.99,
                         None) == sweep.LATE
    monkeypatch.undo()

    def interrupted(*a, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(sweep, "run_all", interrupted)
    with pytest.raises(SystemExit) as e:
        sweep.main(args(tmp_path, make_sweep_spec(tmp_path)))
    assert e.value.code == 130


def test_main_reads_the_committed_spec_into_sweeps_and_results_by_default(monkeypatch):
    fake = RunAll()
    monkeypatch.setattr(sweep, "run_all", fake)  # runs nothing, writes nothing
    sweep.main(["ablation", "--tiny", "--seeds", "1", "--only", "fenet_imitation_only_cheetah*"])
    (run,), *_ = fake.calls[0]
    assert run.folder == experiments.ROOT / "sweeps" / "ablation_tiny" / run.name
    assert run.record == experiments.ROOT / "results" / "runs" / "ablation_tiny" / (
        run.name + ".json")
    assert run.name == "fenet_imitation_only_cheetah_run_s0"  # experiments.toml's agent


def test_a_run_starts_in_the_projects_folder_in_a_session_of_its_own_bound_to_its_parent(
        tmp_path):
    import os
    import signal
    run = python_script(tmp_path, "\n".join([
        "import ctypes, os, sys",
        "sig = ctypes.c_int()",
        "ctypes.CDLL('libc.so.6').prctl(2, ctypes.byref(sig))  # PR_GET_PDEATHSIG",
        "print('cwd', os.getcwd())",
        "print('leader', os.getsid(0) == os.getpid(), 'pdeathsig', sig.value)",
        "print('to stderr', file=sys.stderr)", ""]))
    log, cwd = tmp_path / "log.txt", tmp_path / "project"
    cwd.mkdir()
    assert os.getcwd() != str(cwd)
    assert sweep.execute([run], log, str(cwd), tmp_path / "STOP") == 0
    text = log.read_text()
    assert f"cwd {cwd}\n" in text and "to stderr" in text
    assert f"leader True pdeathsig {int(signal.SIGTERM)}" in text


def test_an_interrupted_sweep_stops_the_run_it_was_waiting_on(tmp_path, monkeypatch):
    run = python_script(tmp_path, "import signal, sys, time\n"
                        "signal.signal(signal.SIGTERM, lambda *a: (print('saved', flush=True), "
                        "sys.exit(130)))\nprint('started', flush=True)\ntime.sleep(60)\n")
    log, real_sleep = tmp_path / "log.txt", time.sleep

    def sleep(seconds):  # Ctrl-C once the run has started
        real_sleep(seconds)
        if "started" in log.read_text():
            raise KeyboardInterrupt
    monkeypatch.setattr(sweep.time, "sleep", sleep)
    t = time.time()
    with pytest.raises(KeyboardInterrupt):
        sweep.execute([run], log, str(tmp_path), tmp_path / "STOP")
    assert "saved" in log.read_text() and time.time() - t < 30


# run_all against a scripted Ray: what it asks of Ray, and what it does and says with each
# answer; the sweeps above run the same function on a real one, slowly


class ScriptedRay:
    """sys.modules["ray"] for run_all: each run's task answers `answers[run name]` (an exit
    status, or an exception that ray.get raises, as for a lost worker), the tasks end in the
    order submitted, the first `idle` waits time out empty, and with `interrupt` the first wait
    is a Ctrl-C; `refuse`: an exception ray.init raises. `calls` lists what was asked, in
    order."""

    def __init__(self, answers=None, running=False, cpus=2, idle=0, interrupt=False,
                 refuse=None):
        self.answers, self.running, self.cpus, self.refuse = answers or {}, running, cpus, refuse
        self.idle, self.interrupt, self.calls, self.tasks = idle, interrupt, [], {}

    def is_initialized(self):
        return self.running

    def init(self, **kw):
        self.calls.append(("init", kw))
        if self.refuse:
            raise self.refuse
        self.running = True

    def shutdown(self):
        self.calls.append(("shutdown",))

    def cluster_resources(self):  # cpus None: a Ray without CPUs, which names none
        return {"memory": 1e9} | ({} if self.cpus is None else {"CPU": float(self.cpus)})

    def remote(self, function):
        assert function is sweep.execute
        return ScriptedTask(self)

    def wait(self, refs, num_returns, timeout):
        self.calls.append(("wait", len(refs), num_returns, timeout))
        if self.interrupt:
            self.interrupt = False
            raise KeyboardInterrupt
        if self.idle:
            self.idle -= 1
            return [], refs
        return refs[:num_returns], refs[num_returns:]

    def get(self, ref):
        folder = self.tasks[ref][1].parent  # the task's log's
        answer = self.answers[folder.name]
        if isinstance(answer, Exception):
            raise answer
        folder.mkdir(parents=True, exist_ok=True)  # as execute leaves it
        return answer

    def cancel(self, ref):
        self.calls.append(("cancel", self.tasks[ref][1].parent.name))


class ScriptedTask:
    """ray.remote(execute): its options recorded, each call queued in `ray.tasks`."""

    def __init__(self, ray):
        self.ray = ray

    def options(self, **kw):
        self.ray.calls.append(("options", kw))
        return self

    def remote(self, *args):
        ref = object()
        self.ray.tasks[ref] = args
        self.ray.calls.append(("task", args))
        return ref


@pytest.fixture
def scripted_ray(monkeypatch):
    """Installs a ScriptedRay(**kw) as `ray` for run_all and returns it; stop_on_sigterm is
    recorded among its calls instead of replacing this process's handlers."""
    def install(**kw):
        ray = ScriptedRay(**kw)
        monkeypatch.setitem(sys.modules, "ray", ray)
        monkeypatch.setattr(sweep, "stop_on_sigterm", lambda: ray.calls.append(("sigterm",)))
        return ray
    return install


def six_runs(tmp_path):
    """Two agents on three tasks (fenet_rl_only, planet on cheetah_run, walker_walk,
    quadruped_walk): the first done, the fourth begun, a STOP left in the first two."""
    spec = make_sweep_spec(tmp_path, '["cheetah_run", "walker_walk", "quadruped_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)
    for r in runs[:2]:
        r.folder.mkdir(parents=True)
        (r.folder / "STOP").touch()  # an earlier sweep's, stopped
    (runs[0].folder / "DONE").write_text('{"episodes": 2}')
    write_run_dir(runs[3].folder / "run_x")
    return runs


def test_run_all_starts_a_local_ray_queues_each_run_once_and_says_what_each_answer_means(
        tmp_path, scripted_ray, monkeypatch, capsys):
    runs = six_runs(tmp_path)
    todo = [runs[i] for i in (3, 1, 2, 4, 5)]  # begun first
    ray = scripted_ray(answers={
        todo[0].name: 0, todo[1].name: sweep.STOPPED, todo[2].name: sweep.BUSY,
        todo[3].name: 3, todo[4].name: RuntimeError("the worker died")})
    monkeypatch.setattr(progress, "estimates", lambda *a: pytest.fail("no deadline, no estimate"))
    monkeypatch.setattr(progress, "time_left_line", lambda *a, **kw: "LEFT")
    twin = dataclasses.replace(runs[2], experiment="another")  # its folder: one run
    finished = []
    failed = sweep.run_all(runs + [twin], gpus=0.5, threads=2, finished=finished.append)
    assert failed == todo[3:] and finished == todo[:1]
    assert [c[0] for c in ray.calls[:3]] == ["init", "sigterm", "options"]
    assert ray.calls[0][1] == {"address": "local", "num_cpus": os.cpu_count(),
                               "include_dashboard": False, "log_to_driver": False,
                               "logging_level": logging.WARNING}
    assert ray.calls[2][1] == {"num_cpus": 2, "num_gpus": 0.5}
    tasks = [c[1] for c in ray.calls if c[0] == "task"]
    assert tasks == [(r.argv(), r.folder / "log.txt", str(experiments.ROOT), r.folder / "STOP",
                      None, None) for r in todo]
    assert "--resume" in tasks[0][0]
    assert ray.calls[-1] == ("shutdown",)
    waits = [c for c in ray.calls if c[0] == "wait"]
    assert waits == [("wait", n, 1, 60) for n in (5, 4, 3, 2, 1)]
    assert (runs[0].folder / "STOP").exists() and not (runs[1].folder / "STOP").exists()
    assert [r.done for r in runs] == [True, False, False, True, False, False]
    text = "".join(capsys.readouterr())
    assert (f"stopped at the deadline: {todo[1].name} (its checkpoint saved; the same command "
            "resumes it)") in text
    assert (f"skipped: {todo[2].name} is being run by another sweep (its "
            f"{todo[2].folder / 'LOCK'} is held); it is left to that one") in text
    assert f"failed: {todo[3].name} (exit 3); see {todo[3].folder / 'log.txt'}" in text
    assert (f"failed: {todo[4].name} (exit RuntimeError: the worker died); see "
            f"{todo[4].folder / 'log.txt'}") in text
    assert "1/6 runs" in text and "2/6 runs" in text and "3/6" not in text  # done runs only
    assert "LEFT" in text


def test_run_all_with_nothing_to_do_asks_nothing_of_ray(tmp_path, scripted_ray):
    runs = six_runs(tmp_path)[:1]
    ray = scripted_ray()
    assert sweep.run_all(runs) == [] and ray.calls == []


def test_run_all_on_given_cores_or_a_cluster_starts_its_ray_so(tmp_path, scripted_ray):
    run = six_runs(tmp_path)[1]
    ray = scripted_ray(answers={run.name: 0})
    sweep.run_all([run], cpus=3, show_bar=False)
    assert ray.calls[0] == ("init", {"address": "local", "num_cpus": 3,
                                     "include_dashboard": False, "log_to_driver": False,
                                     "logging_level": logging.WARNING})
    assert ray.calls[2] == ("options", {"num_cpus": 1, "num_gpus": 0.0})
    (run.folder / "DONE").unlink()
    ray = scripted_ray(answers={run.name: 0})
    sweep.run_all([run], address="10.0.0.1:6379", show_bar=False)
    assert ray.calls[0] == ("init", {"address": "10.0.0.1:6379", "log_to_driver": False,
                                     "logging_level": logging.WARNING})
    assert ray.calls[1] == ("sigterm",) and ray.calls[-1] == ("shutdown",)


def test_a_cluster_that_refuses_is_one_line_with_the_first_line_of_what_ray_said(
        tmp_path, scripted_ray):
    run = six_runs(tmp_path)[1]
    for error, said_first in ((ConnectionError("  at 10.0.0.1:6379: refused\nmore  "),
                               "at 10.0.0.1:6379: refused"),
                              (TimeoutError(" "), ""), (OSError("x" * 200), "x" * 160)):
        ray = scripted_ray(refuse=error)
        with pytest.raises(SystemExit) as e:
            sweep.run_all([run], address="10.0.0.1:6379")
        assert str(e.value) == (
            f"sweep.py: --address 10.0.0.1:6379: cannot join that Ray ({type(error).__name__}: "
            f"{said_first}); check `ray status --address 10.0.0.1:6379` on this machine, and "
            "with Ray 2.59 on, whose `ray start` asks for a token, export RAY_AUTH_MODE=token "
            "here and on every node, with the cluster's token in ~/.ray/auth_token or "
            "RAY_AUTH_TOKEN (README, cluster)")
        assert e.value.__cause__ is error and [c[0] for c in ray.calls] == ["init"]


def test_run_all_uses_a_ray_already_running_and_leaves_it_or_refuses_other_cores(
        tmp_path, scripted_ray):
    run = six_runs(tmp_path)[1]
    for cpus, address, have, asked in ((3, None, 2, "--cpus 3"),
                                       (None, "h:1", 2, "--address h:1"),
                                       (2, "h:1", 2, "--address h:1"),
                                       (3, None, None, "--cpus 3")):  # None: names no CPUs
        ray = scripted_ray(running=True, cpus=have)
        with pytest.raises(SystemExit) as e:
            sweep.run_all([run], address=address, cpus=cpus)
        assert str(e.value) == ("sweep.py: Ray is already running in this process, with "
                                f"{have or 0} CPUs; call ray.shutdown() first to sweep on {asked}")
        assert ray.calls == [] and (run.folder / "STOP").exists()  # before anything
    for cpus in (None, 2):
        ray = scripted_ray(running=True, cpus=2, answers={run.name: 0})
        assert sweep.run_all([run], cpus=cpus, show_bar=False) == []
        assert [c[0] for c in ray.calls] == ["sigterm", "options", "task", "wait"]  # left running
        (run.folder / "DONE").unlink()


def test_run_all_gives_each_task_the_deadline_and_its_estimate_with_a_margin(
        tmp_path, scripted_ray, monkeypatch, capsys):
    runs = six_runs(tmp_path)[1:4]
    pool, asked = runs[:1], []

    def estimates(todo, given):
        asked.append((todo, given))
        return {runs[0].folder: (3000.0, False), runs[1].folder: (None, True)}
    monkeypatch.setattr(progress, "estimates", estimates)
    monkeypatch.setattr(sweep.time, "time", lambda: 1000.0)
    # every task answers unstarted, as its node's clock reads it: the run with an estimate
    # NO_TIME where it had one to go by, the others LATE. The driver's clock (1000 s) is before
    # both deadlines: on a cluster the nodes' clocks differ, and the line gives the node's reason
    # (last: a node whose clock is past the deadline answers LATE for the run with an estimate)
    for deadline, fill, first in ((9000.0, False, sweep.NO_TIME), (9000.0, True, sweep.LATE),
                                  (1001.0, False, sweep.NO_TIME), (1001.0, False, sweep.LATE)):
        answers = {r.name: sweep.LATE for r in runs} | {runs[0].name: first}
        ray = scripted_ray(answers=answers)
        filling = {"fill": True} if fill else {}  # by default: False
        assert sweep.run_all(runs, deadline=deadline, pool=pool, show_bar=False,
                             **filling) == []
        todo = [runs[i] for i in (2, 0, 1)]  # begun first
        assert asked.pop() == (todo, pool)
        tasks = [c[1] for c in ray.calls if c[0] == "task"]
        margin = None if fill else pytest.approx(3300.0)  # 1.1 x 3000 s
        assert [t[4:] for t in tasks] == [(deadline, None), (deadline, margin), (deadline, None)]
        printed = "".join(capsys.readouterr()).splitlines()
        lines = [line for line in printed if line.startswith("not started")]
        late = [f"not started: {r.name}: the deadline had come" for r in todo]
        if first == sweep.NO_TIME:
            late[1] = (f"not started: {runs[0].name}: its estimated 55 min would end after the "
                       "deadline")
        assert lines == late
        assert not any(r.done for r in runs)


def test_run_all_tells_the_time_left_at_its_start_each_idle_minute_and_each_end(
        tmp_path, scripted_ray, monkeypatch, capsys):
    runs = six_runs(tmp_path)
    asked = []

    def time_left_line(distinct, pool, cores, short):
        asked.append((distinct, pool, cores, short))
        return f"LEFT{len(asked)}"
    monkeypatch.setattr(progress, "time_left_line", time_left_line)
    pool = runs[:2]
    ray = scripted_ray(answers={r.name: 0 for r in runs}, idle=2, cpus=8)
    sweep.run_all(runs + runs[1:2], pool=pool)
    assert len(asked) == 1 + 2 + 5 and asked[0] == (runs, pool, 8, True)  # start, idle, ends
    assert [c for c in ray.calls if c[0] == "wait"][:3] == [("wait", 5, 1, 60)] * 3
    last = "".join(capsys.readouterr()).rstrip().split("\r")[-1]  # the bar's last state
    assert last == "sweep: 100%|██████████| 6/6 runs [00:00], LEFT8", last
    for r in runs[1:]:
        (r.folder / "DONE").unlink()
    asked.clear()

    def fails(*a, **kw):
        asked.append(a)
        return 1 / 0
    monkeypatch.setattr(progress, "time_left_line", fails)
    scripted_ray(answers={r.name: 0 for r in runs}, cpus=None)
    sweep.run_all(runs)  # an estimate that fails never stops the sweep
    assert asked[0][2] is None  # a Ray that names no CPUs: cores unknown
    last = "".join(capsys.readouterr()).rstrip()
    assert last.endswith("6/6 runs [00:00], time left unknown (ZeroDivisionError)"), last
    for r in runs[1:]:
        (r.folder / "DONE").unlink()
    monkeypatch.setattr(progress, "time_left_line", time_left_line)
    scripted_ray(answers={r.name: 0 for r in runs}, cpus=0, idle=1)
    asked.clear()
    sweep.run_all(runs)
    assert len(asked) == 1 + 1 + 5 and asked[0][2] is None  # a Ray of 0 CPUs: the same
    capsys.readouterr()
    for r in runs[1:]:
        (r.folder / "DONE").unlink()
    asked.clear()
    scripted_ray(answers={r.name: 0 for r in runs})
    sweep.run_all(runs, show_bar=False)
    assert asked == [] and "".join(capsys.readouterr()) == ""  # no bar, no estimates


def test_an_interrupted_run_all_stops_every_run_it_queued_and_says_how_to_go_on(
        tmp_path, scripted_ray, capsys):
    runs = six_runs(tmp_path)[1:4]
    for r in runs:  # not even the experiment's folder: as a sweep's first runs wait queued
        r.folder = tmp_path / "new" / "two" / r.name
    runs[1].folder.mkdir(parents=True)  # but one begun before: its folder is there
    ray = scripted_ray(interrupt=True)
    with pytest.raises(KeyboardInterrupt):
        sweep.run_all(runs)
    assert all((r.folder / "STOP").exists() for r in runs)  # folders made where none was, one kept
    todo = runs
    assert [c for c in ray.calls if c[0] in ("cancel", "wait")] == [
        ("wait", 3, 1, 60), *[("cancel", r.name) for r in todo], ("wait", 3, 3, 300)]
    assert ray.calls[-1] == ("shutdown",)
    err = capsys.readouterr().err
    assert err.endswith("\ninterrupted: stopping the runs (each saves a checkpoint)...\n"
                        "stopped: run the same command again to continue where it stopped\n")
