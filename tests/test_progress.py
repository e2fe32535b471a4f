"""progress.py: the time a sweep has left, by the logged times of runs of each kind."""

import pytest

import progress
import experiments
from helpers import expand_spec, make_sweep_spec, write_run_dir


def start_run(run, rows, config=None):
    """The run's folder as train.py leaves it once started."""
    write_run_dir(run.folder / "some_run", config, rows)


def test_the_time_left_counts_each_run_by_the_logged_times_of_its_kind(tmp_path):
    run = experiments.Run("x", "fenet", "cheetah_run", "train.py",
                    ["--task", "cheetah_run", "--seed", "1", "--sparse", "--expert", "suboptimal",
                     "--episodes", "3", "--threads", "1"], 3, tmp_path)
    assert progress.kind(run) == ("train.py", ("--task", "cheetah_run", "--threads", "1"))
    spec = make_sweep_spec(tmp_path)
    # 2 episodes, an evaluation after the 2nd (tiny: 1 test)
    runs = expand_spec("two", tmp_path / "sweeps", spec, seeds=2, tiny=True)
    fenet0, fenet1, planet0, planet1 = runs
    # fenet_rl_only s0 done, logged before time/: episodes of 2 updates at 0.5 and 1 per s
    start_run(fenet0, [{"episode": 1, "update": 2, "updates_per_s": 0.5},
                   {"episode": 2, "update": 4, "updates_per_s": 1.0},
                   {"episode": 2, "test/return_mean": 1.0, "time/test_s": 3.0}])
    fenet0.mark_done()
    # planet s0 after one episode, not yet evaluated: a test episode acts as long as it did
    start_run(planet0, [{"episode": 1, "update": 2, "updates_per_s": 0.2, "time/collect_s": 10.0,
                     "time/act_s": 6.0}])
    with open(planet0.folder / "some_run" / "metrics.jsonl", "a") as f:
        f.write('{"episode": 2, "upd')  # the line the run is writing as the sweep reads
    assert planet0.metrics() == [{"episode": 1, "update": 2, "updates_per_s": 0.2,
                                  "time/collect_s": 10.0, "time/act_s": 6.0}]
    seconds, untimed, scaled = progress.seconds_left(runs)
    # fenet s1: 2 episodes x median(4, 2) + 1 evaluation x 3; planet s1: 2 x 10 + 1 x 6;
    # planet s0: 1 x 10 + 1 x 6
    assert seconds == pytest.approx(2 * 3 + 3 + 2 * 10 + 6 + 10 + 6) and untimed == scaled == []
    assert progress.time_left_line(runs).startswith("about 0.0 core-hours left for 3 runs")
    (planet0.folder / "some_run" / "metrics.jsonl").unlink()
    seconds, untimed, scaled = progress.seconds_left(runs)
    assert seconds == pytest.approx(2 * 3 + 3) and untimed == [planet0, planet1] and scaled == []
    assert progress.time_left_line(runs).endswith(
        "for 1 run, by the logged times of runs of their kind; 2 runs not counted, no run of "
        "their kind timed yet on any task: planet on cheetah_run")
    assert progress.time_left_line(runs, short=True).endswith("; 2 runs not timed yet")
    assert progress.time_left_line([planet1]) == (
        "1 run not counted, no run of their kind timed yet on any task: planet on cheetah_run")


def test_a_kind_untimed_on_its_task_goes_by_its_times_on_another_scaled_by_episode_length(
        tmp_path):
    spec = make_sweep_spec(tmp_path, tasks='["cheetah_run", "walker_walk"]')
    runs = expand_spec("two", tmp_path / "sweeps", spec)  # 2 episodes
    fenet_cheetah, planet_cheetah, fenet_walker, planet_walker = runs
    for done in (fenet_cheetah, fenet_walker):
        done.folder.mkdir(parents=True)
        done.mark_done()
    # cheetah: 250 actions an episode (action repeat 4); 5 s of updates and 0.1 s an action,
    # then an evaluation of 10 test episodes at 0.2 s an action
    rows = [{"episode": 1, "update": 100, "updates_per_s": 20, "time/collect_s": 30.0,
             "time/act_s": 25.0}, {"episode": 1, "test/return_mean": 0.0, "time/test_s": 500.0}]
    start_run(planet_cheetah, rows)
    seconds, untimed, scaled = progress.seconds_left(runs)
    # cheetah, its own kind: 1 episode x 30 + the last evaluation 500; walker (500 actions an
    # episode, action repeat 2), scaled: 2 x (5 + 0.1 x 500) + 1 x 0.2 x 500 x 10
    assert seconds == pytest.approx(30 + 500 + 2 * (5 + 0.1 * 500) + 0.2 * 500 * 10)
    assert untimed == [] and scaled == [planet_walker]
    # walker with 5 test episodes: its evaluation scaled to them
    five = experiments.Run("w5", "planet", "walker_walk", "baselines.py",
                           [*planet_walker.args, "--eval-episodes", "5"], 2, tmp_path / "w5")
    assert progress.seconds_left([five], pool=runs)[0] == pytest.approx(
        2 * (5 + 0.1 * 500) + 0.2 * 500 * 5)
    # an action repeat of 4 on both tasks (another kind): walker's episodes then have 250
    # actions, as cheetah's (its default) do
    c4, w4 = (experiments.Run(f"{t}4", "planet", t, "baselines.py",
                              [*r.args, "--action-repeat", "4"], 2, tmp_path / f"{t}4")
              for t, r in (("cheetah_run", planet_cheetah), ("walker_walk", planet_walker)))
    start_run(c4, rows, {"action_repeat": 4})
    assert progress.seconds_left([w4], pool=[c4])[0] == pytest.approx(
        2 * (5 + 0.1 * 250) + 0.2 * 250 * 10)
    # a CEM of half the candidates (500 x 10 iterations x 12 steps): half the acting time
    half = experiments.Run("half", "planet", "cheetah_run", "baselines.py",
                     [*planet_cheetah.args, "--candidates", "500"], 2, tmp_path / "half")
    more, untimed, scaled = progress.seconds_left([half], pool=runs)
    assert more == pytest.approx(2 * (5 + 0.1 * 250 / 2) + 0.2 * 250 / 2 * 10)
    assert untimed == [] and scaled == [half]
    assert progress.time_left_line(runs).endswith(
        "for 2 runs, by the logged times of runs of their kind; 1 of them by their kind's times "
        "on another task or with another planner, scaled to their episodes' length and "
        "planning")
    # with the same CEM timed on another task, that one's times come first: a compiled
    # bfloat16 CEM's time grows slower than its work (NOTES.md section 8)
    half_walker = experiments.Run("hw", "planet", "walker_walk", "baselines.py",
                                  [*planet_walker.args, "--candidates", "500"], 2,
                                  tmp_path / "hw")
    rows = [{"episode": 1, "update": 100, "updates_per_s": 20, "time/collect_s": 25.0,
             "time/act_s": 20.0}]  # cheetah, 500 candidates: 0.08 s an action, not 0.05
    start_run(half, rows, {"candidates": 500})
    walker, untimed, scaled = progress.seconds_left([half_walker], pool=[*runs, half])
    # (its test episodes not yet timed: they act as its collecting does)
    assert walker == pytest.approx(2 * (5 + 0.08 * 500) + 0.08 * 500 * 10)
    assert untimed == [] and scaled == [half_walker]


def test_planet_with_demonstrations_untimed_goes_by_planets_times_its_updates_twice(tmp_path):
    spec = make_sweep_spec(tmp_path)
    spec.write_text(spec.read_text().replace('"planet"]', '"planet", "planet_demos"]'))
    runs = expand_spec("two", tmp_path / "sweeps", spec)
    fenet, planet, demos = runs  # 2 episodes each, evaluated after the 2nd (10 test episodes)
    # cheetah: 250 actions an episode; 5 s of updates and 0.1 s an action
    start_run(planet, [{"episode": 1, "update": 100, "updates_per_s": 20,
                        "time/collect_s": 30.0, "time/act_s": 25.0}])
    seconds, untimed, scaled = progress.seconds_left([demos], pool=runs)
    # 2 episodes x (2 x 5 s of updates + 25 s of acting) + 10 test episodes acting as planet's
    assert seconds == pytest.approx(2 * (2 * 5 + 25) + 10 * 25)
    assert untimed == [] and scaled == [demos]
    assert progress.proxy_kind(fenet) is None


def test_a_run_goes_by_its_kinds_times_on_this_machine_where_there_are_any(tmp_path):
    import runtime
    spec = make_sweep_spec(tmp_path)
    runs = expand_spec("two", tmp_path / "sweeps", spec, seeds=3)  # 2 episodes, 1 evaluation
    planet = [r for r in runs if r.agent == "planet"]
    here, there = runtime.machine("cpu"), "a faster CPU, AVX512, 64 cores"
    assert here != there and "cores" in here

    def write(run, collect_s, machine):
        rows = [{"episode": e, "update": 100 * e, "updates_per_s": 1.0, "time/collect_s":
                 collect_s, "time/act_s": collect_s / 2, "machine": machine} for e in (1, 2)]
        rows.append({"episode": 2, "test/return_mean": 0.0, "time/test_s": collect_s * 5,
                     "machine": machine})
        start_run(run, rows)
        run.mark_done()
    write(planet[0], 10.0, there)
    write(planet[1], 30.0, there)
    left = progress.estimates([planet[2]], pool=planet)[planet[2].folder]
    assert left == (pytest.approx(2 * 20 + 100), False)  # no row of here: every machine's
    import shutil
    shutil.rmtree(planet[1].folder)
    write(planet[1], 40.0, here)
    left = progress.estimates([planet[2]], pool=planet)[planet[2].folder]
    assert left == (pytest.approx(2 * 40 + 200), False)  # this machine's alone


def test_a_run_goes_by_the_rows_logged_at_its_threads_and_counts_as_many_cores(tmp_path):
    spec = make_sweep_spec(tmp_path)
    one = expand_spec("two", tmp_path / "sweeps", spec, tiny=True)[1]  # planet, --threads 1
    two = expand_spec("two", tmp_path / "sweeps2", spec, tiny=True, threads=2)[1]
    assert progress.kind(one) != progress.kind(two)  # a run's speed depends on its threads
    for run, act, logged in ((one, 6.0, {}), (two, 4.0, {"threads": 2})):  # after 1 of 2
        # episodes; rows of before `threads`: their config's
        start_run(run, [{"episode": 1, "update": 2, "updates_per_s": 0.2,
                         "time/collect_s": act + 4.0, "time/act_s": act, **logged}])
    left = progress.estimates([one, two])
    # each by its own rows: 1 episode + 1 evaluation of 1 test episode (tiny) acting as it did
    assert left[one.folder][0] == pytest.approx(10 + 6)
    assert left[two.folder][0] == pytest.approx(8 + 4)
    seconds, _, _ = progress.seconds_left([one, two])
    assert seconds == pytest.approx(16 + 2 * 12)  # core-seconds: the 2-thread run holds 2 cores
    # the 1-thread run as a sweep of --threads 2 resumes it: by the rows logged at 2 threads
    one_at_2 = expand_spec("two", tmp_path / "sweeps", spec, tiny=True, threads=2)[1]
    left = progress.estimates([one_at_2], pool=[one_at_2, two])
    assert left[one_at_2.folder][0] == pytest.approx(8 + 4)


def test_a_flags_value_is_the_word_after_it_none_where_absent_or_last():
    from config import value_index
    argv = ["--task", "walker_walk", "--threads", "2", "--agent"]
    assert value_index(argv, "--threads") == 3
    assert value_index(argv, "--agent") is None  # last: no value after it
    assert value_index(argv, "--seed") is None
    kind_ = ("train.py", ("--threads", "1", "--obs", "state"))
    assert progress.at_threads(kind_, 2) == ("train.py", ("--threads", "2", "--obs", "state"))
    assert progress.at_threads(("train.py", ("--threads",)), 2) == ("train.py", ("--threads",))


def test_the_time_left_line_in_core_hours_and_on_the_cores_given(monkeypatch):
    from types import SimpleNamespace as Run
    runs = [Run(done=False, agent="planet", task="walker_walk"),
            Run(done=False, agent="bc_rnn", task="walker_walk"),
            Run(done=False, agent="fenet", task="cheetah_run"), Run(done=True)]
    monkeypatch.setattr(progress, "seconds_left", lambda runs, pool: (3_600_000.0, runs[:2], []))
    assert progress.time_left_line(runs, cores=4) == (
        "about 1000.0 core-hours left for 1 run, by the logged times of runs of their kind "
        "(about 250.0 h on 4 cores); 2 runs not counted, no run of their kind timed yet on any "
        "task: bc_rnn on walker_walk, planet on walker_walk")
    assert progress.time_left_line(runs, short=True) == (
        "about 1000.0 core-hours left for 1 run, by the logged times of runs of their kind; 2 "
        "runs not timed yet")
    assert progress.time_left_line([Run(done=True)]) == "nothing left"


def test_planning_work_is_cems_candidates_iterations_and_horizon():
    import baselines
    import config
    assert progress.planning_work(baselines.BaselineConfig(
        candidates=300, optimisation_iters=5, planning_horizon=12)) == 300 * 5 * 12
    assert progress.planning_work(config.Config()) == 1  # FENet does not plan


def test_logged_and_per_action_times_read_every_row_by_hand():
    rows = [{"episode": 1, "update": 2, "updates_per_s": 1.0, "time/collect_s": 5.0,
             "time/act_s": 1.0},
            {"episode": 2, "update": 4, "updates_per_s": 1.0, "time/collect_s": 6.0,
             "time/act_s": 2.0}]
    tests = [{"episode": 2, "time/test_s": 7.0}, {"episode": 2, "time/test_s": 9.0}]
    assert progress.logged_times(rows + tests, 3) == ([5.0, 6.0], [7.0, 9.0])
    # untimed evaluations: 3 test episodes acting as each collected episode did
    assert progress.logged_times(rows, 3) == ([5.0, 6.0], [3.0, 6.0])
    old = [{"update": 2, "updates_per_s": 0.5}, {"update": 6, "updates_per_s": 2.0}]
    assert progress.logged_times(old, 3) == ([4.0, 2.0], [])  # their updates over their rate
    # per action and unit of planning work: 10 steps, work 3, 2 test episodes an evaluation
    updates, acting, per_test = progress.per_action_times(rows + tests, 10, 2, work=3)
    assert updates == [4.0, 4.0] and acting == pytest.approx([1 / 30, 2 / 30])
    assert per_test == pytest.approx([7 / 60, 9 / 60])
    assert progress.per_action_times(rows, 10, 2)[1:] == ([0.1, 0.2], [0.1, 0.2])  # work 1
    assert progress.per_action_times([{"time/collect_s": 5.0}], 10, 2) == ([], [], [])
