"""Command-line smoke runs of train.py and plot.py with --tiny settings; train.py's own functions
on a scripted environment and agent (the end of the file)."""
import dataclasses
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

import losses
import beliefs
import plot
import rundir
import schedule
import train
import demonstrations
from config import MODES
from data import record_random
from helpers import terms_without_a_panel

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def expert_dir(tmp_path_factory):
    return record_random("cheetah_run", tmp_path_factory.mktemp("experts"), episodes=2)


def run(args, tmp_path):
    return train.main(["--tiny", "--no-video", "--logdir", str(tmp_path)] + args)


def metrics(run_dir):
    return [json.loads(x) for x in (Path(run_dir) / "metrics.jsonl").read_text().splitlines()]


def stopped_run(expert_dir, tmp_path, *flags):
    """A tiny cheetah state run that a stop (KeyboardInterrupt, what SIGTERM becomes) ended with
    exit status 130: its folder and its checkpoint's counters."""
    with pytest.raises(SystemExit) as e:
        run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir), *flags],
            tmp_path)
    assert e.value.code == 130
    run_dir = next(Path(tmp_path).iterdir())
    return run_dir, torch.load(run_dir / "checkpoint.pt", weights_only=False)["counters"]


@pytest.mark.parametrize("mode", MODES)
def test_tiny_run_each_mode_on_states(mode, expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", mode,
                   "--expert-dir", str(expert_dir)], tmp_path)
    rows = metrics(run_dir)
    trained = [r for r in rows if "train/return" in r]
    assert len(trained) == 2 and trained[-1]["update"] == 4
    keys = set().union(*trained)
    uses = {"imitation_rl": {"expert", "agent"}, "imitation_only": {"expert"},
            "rl_only": {"agent"}, "imitation_pretrained_rl": {"expert", "agent"}}[mode]
    assert ("expert/F_IL" in keys) == ("expert" in uses)
    assert ("agent/F_RL" in keys and "agent/L" in keys) == ("agent" in uses)
    assert any("test/return_mean" in r for r in rows)
    import runtime  # each timed row names where it was timed, for progress.py's estimates
    timed = [r for r in rows if "time/collect_s" in r or "time/test_s" in r]
    assert timed and {r["machine"] for r in timed} == {runtime.machine("cpu")}
    assert {r["threads"] for r in timed} == {torch.get_num_threads()}  # and at what threads
    assert len(list((Path(run_dir) / "episodes").glob("*.npz"))) == 1 + 2  # S + episodes
    assert (Path(run_dir) / "checkpoint.pt").exists() and any((Path(run_dir) / "tb").iterdir())
    cfg = json.loads((Path(run_dir) / "config.json").read_text())
    assert cfg["mode"] == mode and cfg["free_nats"] == 3.0 and cfg["tiny"]


def test_imitation_pretrained_switches_from_il_to_rl(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode",
                   "imitation_pretrained_rl", "--expert-dir", str(expert_dir)], tmp_path)
    trained = [r for r in metrics(run_dir) if "train/return" in r]
    assert "expert/F_IL" in trained[0] and "agent/F_RL" not in trained[0]
    assert "agent/F_RL" in trained[1] and "expert/F_IL" not in trained[1]


def test_tiny_run_on_pixels_with_video(expert_dir, tmp_path):
    run_dir = train.main(["--tiny", "--logdir", str(tmp_path), "--task", "cheetah_run",
                          "--expert-dir", str(expert_dir)])
    assert list((Path(run_dir) / "videos").glob("*.gif"))
    assert "expert/F/obs" in metrics(run_dir)[-2]


def test_resume_continues_counters_and_keeps_episodes(expert_dir, tmp_path, capsys):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
                  tmp_path)
    said = capsys.readouterr()
    assert said.err.startswith(f"run directory: {run_dir}\n") and "run directory" not in said.out
    bars = said.err.replace("\r", "\n")  # the progress bars, with rates and ETA
    assert re.search(r"^seed episodes: 100%\|.*\| 1/1 \[\d\d:\d\d<\d\d:\d\d, "
                     r" *[\d.]+(episode/s|s/episode)\]$", bars, re.M), bars
    assert re.search(r"^FENet: 100%\|.*\| 4/4 \[.*, *[\d.]+(update/s|s/update), episode=2, "
                     r"ret=-?\d+\.\d\]$", bars, re.M), bars
    before = sorted(p.name for p in (Path(run_dir) / "episodes").iterdir())
    first = (Path(run_dir) / "episodes" / before[0]).read_bytes()
    train.main(["--resume", str(run_dir), "--episodes", "3"])
    bars = capsys.readouterr().err.replace("\r", "\n")  # each bar from where the run was
    assert "| 1/1 [" in bars and "| 0/1 [" not in bars and "| 0/6 [" not in bars
    assert re.search(r"^FENet:  67%\|.*\| 4/6 \[", bars, re.M) and "| 6/6 [" in bars
    state = torch.load(Path(run_dir) / "checkpoint.pt", weights_only=False)
    assert state["counters"]["episode"] == 3 and state["counters"]["update"] == 6
    after = sorted(p.name for p in (Path(run_dir) / "episodes").iterdir())
    assert after[:len(before)] == before and len(after) == len(before) + 1
    assert (Path(run_dir) / "episodes" / before[0]).read_bytes() == first
    trained = [r["episode"] for r in metrics(run_dir) if "train/return" in r]
    assert trained == [1, 2, 3]


def test_resume_goes_on_to_the_episodes_last_asked_and_never_to_fewer_than_done(
        expert_dir, tmp_path, capsys):
    run_dir = Path(run(["--task", "cheetah_run", "--obs", "state", "--expert-dir",
                        str(expert_dir)], tmp_path))  # --tiny: 2 episodes
    rows = (run_dir / "metrics.jsonl").read_text()
    with pytest.raises(SystemExit) as e:
        train.main(["--resume", str(run_dir), "--episodes", "1"])
    assert e.value.code == (f"error: --episodes 1: {run_dir} has collected 2 episodes already; "
                            "give --episodes 2 or more to resume it")
    assert (run_dir / "metrics.jsonl").read_text() == rows  # no row dropped, nothing run
    assert json.loads((run_dir / "config.json").read_text())["episodes"] == 2
    train.main(["--resume", str(run_dir), "--episodes", "3"])
    assert json.loads((run_dir / "config.json").read_text())["episodes"] == 3
    capsys.readouterr()
    train.main(["--resume", str(run_dir)])  # to the 3 asked last, not the 2 it began with
    err = capsys.readouterr().err
    assert f"{run_dir} has all its 3 episodes; give --episodes more than 3 to go on" in err
    assert "so 0 updates and 0 actions" in err  # none left, never a negative count
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert state["counters"]["episode"] == 3 and not list(run_dir.glob("*.tmp"))


@pytest.mark.parametrize("agent", ["fenet", "planet_demos"])
def test_a_run_is_its_seed_and_a_resumed_run_the_same_run(agent, expert_dir, tmp_path):
    """Two runs of one seed end with the same weights and returns, bit for bit, and so does a
    run stopped after 2 episodes and resumed to 3 (every generator is in the checkpoint; PlaNet's
    CEM draws its candidates from torch's)."""
    import baselines
    main = train.main if agent == "fenet" else baselines.main
    args = ["--tiny", "--no-video", "--task", "cheetah_run", "--obs", "state", "--expert-dir",
            str(expert_dir)] + ([] if agent == "fenet" else ["--agent", agent])

    def start(extra, logdir):
        return main(args + extra + ["--logdir", str(logdir)])
    straight = start(["--episodes", "3"], tmp_path / "a")
    again = start(["--episodes", "3"], tmp_path / "b")
    resumed = start(["--episodes", "2"], tmp_path / "c")
    main(["--resume", str(resumed), "--episodes", "3"])
    other = start(["--episodes", "3", "--seed", "1"], tmp_path / "d")

    def nets(r):
        return torch.load(Path(r) / "checkpoint.pt", weights_only=False)["agent"]["nets"]

    def returns(r):
        return [(m["episode"], m.get("train/return"), m.get("test/return_mean"))
                for m in metrics(r) if "train/return" in m or "test/return_mean" in m]
    want = nets(straight)
    for r in (again, resumed):
        got = nets(r)
        assert want.keys() == got.keys() and all(torch.equal(want[k], got[k]) for k in want)
        assert returns(r) == returns(straight)
    assert len(returns(straight)) == 5  # 3 collected episodes, tests after 2 and 3
    assert not all(torch.equal(want[k], nets(other)[k]) for k in want)


def fail_update(monkeypatch, error):
    """FENet's update raising `error` at its fifth call (the start-up estimate's two, then two
    of the run's, so in episode 2); returns the real one."""
    calls, real = [], train.FENet.update

    def update(self, *a):
        calls.append(1)
        if len(calls) == 5:
            raise error
        return real(self, *a)
    monkeypatch.setattr(train.FENet, "update", update)
    return real


def test_interrupted_run_saves_checkpoint_and_resumes(expert_dir, tmp_path, monkeypatch,
                                                      capsys):
    real = fail_update(monkeypatch, KeyboardInterrupt)
    run_dir, counters = stopped_run(expert_dir, tmp_path)
    assert (f"interrupted: checkpoint saved; continue with `python {Path(sys.argv[0]).name} "
            f"--resume {run_dir}`") in capsys.readouterr().err
    assert counters["update"] == 2 and counters["episode"] == 1
    monkeypatch.setattr(train.FENet, "update", real)
    train.main(["--resume", str(run_dir)])
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert state["counters"]["update"] == 4 and state["counters"]["episode"] == 2


def test_an_episodes_terms_go_on_from_those_its_checkpoint_kept():
    # a resumed episode: 2 updates and 100 s of it before the stop, terms a = 3 and 1
    counters = {"update_partial": {"sums": {"a": 4.0}, "updates": 2, "seconds": 100.0}}
    terms = train.EpisodeTerms(counters)
    terms.add({"a": 6.0, "b": 1.0})  # a term the stopped updates did not log counts from here
    assert counters["update_partial"]["sums"] == {"a": 10.0, "b": 1.0}
    assert counters["update_partial"]["updates"] == 3
    assert 100.0 <= counters["update_partial"]["seconds"] < 110.0
    row = terms.row()
    assert row["a"] == pytest.approx(10 / 3) and row["b"] == pytest.approx(1 / 3)
    assert 100.0 <= row["time/collect_s"] < 110.0  # the seconds before the stop count
    assert row["updates_per_s"] == pytest.approx(3 / row["time/collect_s"], rel=1e-3)
    assert "update_partial" not in counters  # the episode has ended
    fresh = train.EpisodeTerms({})
    assert fresh.row()["updates_per_s"] == 0 and fresh.row()["time/collect_s"] < 10


def test_a_stop_while_acting_keeps_the_episodes_update_terms(expert_dir, tmp_path,
                                                            monkeypatch):
    """A stop after an episode's C updates, while it acts (where PlaNet's planner spends most
    of an episode): the resumed episode's row still averages those C updates' terms."""
    seen, real_update = [], train.FENet.update

    def update(self, *a):  # each update's terms, as logged
        out = real_update(self, *a)
        seen.append(out)
        return out
    monkeypatch.setattr(train.FENet, "update", update)
    acted, real_episode = [], train.run_episode

    def run_episode(env, agent, explore, *a, **k):
        if agent is not None and explore:
            acted.append(1)
            if len(acted) == 2:  # episode 2's collection
                raise KeyboardInterrupt
        return real_episode(env, agent, explore, *a, **k)
    monkeypatch.setattr(train, "run_episode", run_episode)
    run_dir, counters = stopped_run(expert_dir, tmp_path)
    assert counters["episode"] == 1 and counters["c"] == 2
    assert counters["update_partial"]["updates"] == 2
    stopped = seen[-2:]  # episode 2's updates, before the stop
    train.main(["--resume", str(run_dir)])
    assert len(seen) == 2 + 4 + 2  # each start-up estimate's 2, 2 an episode: none redone
    row = next(r for r in metrics(run_dir) if r.get("episode") == 2 and "train/return" in r)
    assert row["expert/F_IL"] == pytest.approx(
        (stopped[0]["expert/F_IL"] + stopped[1]["expert/F_IL"]) / 2, rel=1e-6)
    assert row["updates_per_s"] > 0
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert "update_partial" not in state["counters"] and state["counters"]["update"] == 4


def test_sigterm_during_an_update_stops_after_it_is_taken_and_counted(expert_dir, tmp_path,
                                                                     monkeypatch):
    import runtime
    import signal
    monkeypatch.setattr(runtime, "_stop_asked", False)
    calls, whole, real = [], [], train.FENet.update

    def update(self, *a):
        calls.append(1)
        if len(calls) == 4:  # episode 1's second update (after the start-up estimate's two)
            signal.getsignal(signal.SIGTERM)(signal.SIGTERM, None)  # train.main's handler
        out = real(self, *a)  # what the signal would have cut short
        whole.append(1)
        return out
    monkeypatch.setattr(train.FENet, "update", update)
    _, counters = stopped_run(expert_dir, tmp_path)
    assert len(calls) == len(whole) == 4
    assert counters["update"] == 2 and counters["c"] == 2  # counted
    assert counters["update_partial"]["updates"] == 2 and counters["episode"] == 0


def test_a_stop_before_the_seed_episodes_says_what_is_kept(expert_dir, tmp_path, monkeypatch,
                                                            capsys):
    def stop(*args, **kwargs):  # as Ctrl-C or SIGTERM while demonstrations are recorded
        raise KeyboardInterrupt
    monkeypatch.setattr(train.demonstrations, "expert_dataset", stop)
    flags = ["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)]
    with pytest.raises(SystemExit) as e:
        run(flags, tmp_path / "fresh")
    assert e.value.code == 130 and not list((tmp_path / "fresh").iterdir())  # no folder left
    err = capsys.readouterr().err
    assert err.endswith("interrupted before the seed episodes; the run had not begun, so its "
                        "folder is removed\n")  # --expert-dir: nothing recorded
    with pytest.raises(SystemExit):  # imitation RL's demonstrations recorded into the cache
        run(flags[:4], tmp_path / "fresh")
    assert capsys.readouterr().err.endswith(
        "the run had not begun, so its folder is removed; the demonstrations recorded so far "
        "stay cached, and the next run goes on from them\n")
    monkeypatch.undo()
    run_dir = run(flags, tmp_path / "begun")
    monkeypatch.setattr(train.demonstrations, "expert_dataset", stop)
    with pytest.raises(SystemExit) as e:
        train.main(["--resume", str(run_dir), "--episodes", "3"])
    assert e.value.code == 130 and (Path(run_dir) / "checkpoint.pt").exists()
    assert (f"interrupted before the seed episodes; continue with `python "
            f"{Path(sys.argv[0]).name} --resume {run_dir}`") in capsys.readouterr().err


def test_a_run_that_another_process_runs_is_not_resumed_beside_it(expert_dir, tmp_path):
    run_dir = Path(run(["--task", "cheetah_run", "--obs", "state", "--expert-dir",
                        str(expert_dir)], tmp_path))
    before = {p.name: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()}
    with rundir.hold(run_dir):  # as a train.py still running it holds its lock
        with pytest.raises(SystemExit) as e:
            train.main(["--resume", str(run_dir), "--episodes", "3"])
        assert e.value.code == (f"error: {run_dir} is being run by another process (PID "
                                f"{os.getpid()}); stop it first (`kill {os.getpid()}` saves its "
                                "checkpoint), then resume it")
        assert {p.name: p.stat().st_mtime_ns for p in run_dir.rglob("*") if p.is_file()
                and p.name != "LOCK"} == {k: v for k, v in before.items() if k != "LOCK"}
    train.main(["--resume", str(run_dir), "--episodes", "3"])  # the lock went with its holder
    assert torch.load(run_dir / "checkpoint.pt", weights_only=False)["counters"]["episode"] == 3


def test_an_evaluation_a_stop_cut_short_runs_again_on_resume(expert_dir, tmp_path, monkeypatch):
    # SIGTERM (here KeyboardInterrupt) during the test episodes after the last collected
    # episode: the checkpoint already counts that episode, so resume must evaluate first, or
    # the run would end without its final test return
    real = train.evaluate

    def stopped(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(train, "evaluate", stopped)
    run_dir, counters = stopped_run(expert_dir, tmp_path)
    assert counters["episode"] == 2  # tiny: 2 episodes, evaluated after the 2nd
    assert not [r for r in metrics(run_dir) if "test/return_mean" in r]
    monkeypatch.setattr(train, "evaluate", real)
    train.main(["--resume", str(run_dir)])
    assert [r["episode"] for r in metrics(run_dir) if "test/return_mean" in r] == [2]
    train.main(["--resume", str(run_dir)])  # evaluated: not again
    assert [r["episode"] for r in metrics(run_dir) if "test/return_mean" in r] == [2]


def test_a_stopped_evaluation_plays_only_its_missing_test_episodes_on_resume(
        expert_dir, tmp_path, monkeypatch):
    from unittest.mock import ANY

    import numpy as np
    real, tests, stop = train.run_episode, [], {"at": 1}  # SIGTERM in the 2nd test episode

    def counted(env, agent, explore, rng, frames=None, policy="posterior"):
        if agent is not None and not explore:  # a test episode
            if stop["at"] == len(tests):
                raise KeyboardInterrupt
            out = real(env, agent, explore, rng, frames, policy)
            tests.append((policy, out[1]))
            return out
        return real(env, agent, explore, rng, frames, policy)
    monkeypatch.setattr(train, "run_episode", counted)
    run_dir, counters = stopped_run(expert_dir, tmp_path, "--eval-episodes", "3",
                                    "--eval-every", "5")  # tiny: one evaluation, after ep. 2
    assert counters["test_partial"]["done"] == {"posterior": [[tests[0][1], ANY]]}
    stop["at"] = None
    train.main(["--resume", str(run_dir)])
    assert [p for p, _ in tests] == ["posterior"] * 3 + ["prior"] * 3  # 1 before, 5 resumed
    row, = [r for r in metrics(run_dir) if "test/return_mean" in r]
    assert row["episode"] == 2 and row["time/test_s"] > 0
    assert row["test/return_mean"] == pytest.approx(np.mean([r for _, r in tests[:3]]))
    assert row["test/prior_return_mean"] == pytest.approx(np.mean([r for _, r in tests[3:]]))
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert "test_partial" not in state["counters"]


def test_a_long_evaluation_checkpoints_its_test_episodes_as_it_goes(expert_dir, tmp_path,
                                                                    monkeypatch):
    real, seen = train.run_episode, []

    def look(env, agent, explore, rng, frames=None, policy="posterior"):
        if agent is not None and not explore:  # what a kill now would leave on disk
            state = torch.load(next(Path(tmp_path).iterdir()) / "checkpoint.pt",
                               weights_only=False)
            seen.append(len(state["counters"].get("test_partial", {}).get("done", {})
                            .get("posterior", [])))
        return real(env, agent, explore, rng, frames, policy)
    monkeypatch.setattr(train, "run_episode", look)
    monkeypatch.setattr(train, "TEST_SAVE_EVERY_S", 0)  # as if each test episode took minutes
    run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
         "--eval-episodes", "3", "--eval-every", "5", "--mode", "rl_only"], tmp_path)
    assert seen == [0, 1, 2]


def test_nan_loss_stops_naming_the_term(expert_dir, tmp_path, monkeypatch):
    real = losses.expected_free_energy_rl

    def poisoned(*a, **k):
        g, v, s1, m = real(*a, **k)
        return g * float("nan"), v, s1, m | {"G_RL/reward": torch.tensor(float("nan"))}

    monkeypatch.setattr(losses, "expected_free_energy_rl", poisoned)
    with pytest.raises(SystemExit) as e:
        run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
            tmp_path)
    assert "non-finite" in str(e.value.code) and "agent/G_RL/reward" in str(e.value.code)
    run_dir = next(Path(tmp_path).iterdir())
    assert (run_dir / "checkpoint.pt").exists()
    assert re.search(rf"at update \d+; the checkpoint in {re.escape(str(run_dir))} holds the "
                     r"parameters before this step$", e.value.code), e.value.code


@pytest.mark.parametrize("args,message", [
    (["--mode", "dagger"], "--mode 'dagger' is not one of"),
    (["--task", "walker_fly"], "unknown task 'walker_fly'"),
    (["--burn-in", "50"], "--burn-in 50"),
    (["--chunk-length", "x"], "invalid int value"),
    (["--start-chunk-weight", "0"], "--start-chunk-weight 0.0 must be > 0"),
    (["--expert-episodes", "0"], "--expert-episodes 0: --mode imitation_rl draws chunks of D_E"),
    (["--expert-episodes", "-1", "--mode", "rl_only"], "--expert-episodes -1 must be >= 0"),
    (["--seed-episodes", "0", "--mode", "rl_only"], "--mode rl_only draws chunks of D_A"),
    (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
    (["--threads", "0"], "--threads must be >= 1"),
    (["--lr", "0"], "--lr 0.0 must be > 0"),
    (["--gamma", "1.5"], "--gamma 1.5 must be in [0, 1]"),
    (["--action-std", "0"], "--action-std 0.0 must be > 0"),
    (["--max-episode-steps", "6"], "gives episodes of 7 rows, fewer than --chunk-length 8"),
    (["--seed", "-3"], "--seed -3 must be in [0, 4294957295]"),
])
def test_bad_flags_give_clear_errors(args, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        run(args, tmp_path)
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_a_logdir_that_cannot_hold_runs_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "file").write_text("")  # a file where a folder must go
    with pytest.raises(SystemExit) as e:
        train.main(["--tiny", "--logdir", str(tmp_path / "file" / "runs")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "Traceback" not in err
    assert f"--logdir {tmp_path / 'file' / 'runs'}: cannot make a run directory there (" in err
    assert "estimate:" not in err  # refused before any timing


def test_a_flag_the_mode_never_reads_is_a_warning_on_a_fresh_run_only(tmp_path, monkeypatch,
                                                                      capsys):
    def saves_config(cfg, run_dir, *args):  # what train() does first, and no more
        (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
    monkeypatch.setattr(train, "train", saves_config)
    train.main(["--tiny", "--pretrain-episodes", "3", "--logdir", str(tmp_path)])
    assert ("warning: --mode imitation_rl does not use --pretrain-episodes; ignoring it\n"
            in capsys.readouterr().err)
    train.main(["--tiny", "--mode", "imitation_pretrained_rl", "--pretrain-episodes", "1",
                "--logdir", str(tmp_path)])
    assert "warning" not in capsys.readouterr().err  # the mode that reads it
    run_dir, = tmp_path.glob("imitation_rl_*")  # its saved pretrain_episodes: 3
    assert json.loads((run_dir / "config.json").read_text())["pretrain_episodes"] == 3
    train.main(["--resume", str(run_dir)])  # a resumed run's saved fields are not "given"
    assert "warning" not in capsys.readouterr().err


def test_missing_expert_dir_names_the_fix(tmp_path):
    with pytest.raises(SystemExit) as e:
        run(["--obs", "state", "--expert-dir", str(tmp_path / "nope")], tmp_path)
    assert "no such directory" in str(e.value.code)
    assert "python experts.py record" in str(e.value.code)


def test_missing_expert_policy_names_the_command_before_any_timing(tmp_path, monkeypatch,
                                                                    capsys):
    import experts
    monkeypatch.setattr(experts, "POLICY_DIR", tmp_path / "none")
    monkeypatch.setattr(experts, "DATA_DIR", tmp_path / "data")
    with pytest.raises(SystemExit) as e:
        run(["--task", "quadruped_walk", "--obs", "state"], tmp_path)
    assert "python experts.py train --task quadruped_walk" in str(e.value.code)
    assert "estimate:" not in capsys.readouterr().err  # the run's cost is not timed first


def test_plot_draws_png_from_runs(expert_dir, tmp_path):
    runs = [run(["--task", "cheetah_run", "--obs", "state", "--seed", str(s), "--expert-dir",
                 str(expert_dir)], tmp_path) for s in (0, 1)]
    out = plot.plot(runs, tmp_path / "curves.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import csv
    rows = list(csv.reader(plot.write_csv(runs, tmp_path / "curves.csv").open()))
    assert rows[0][:3] == ["task", "label", "runs"] and rows[1][0] == "cheetah_run"
    assert rows[1][2] == "2"  # two runs averaged
    groups = plot.group_runs(runs)["cheetah_run"]
    label = (f"FENet imitation rl (obs state, expert episodes 2, tiny) [expert dir "
             f"{expert_dir.name}]")  # what differs from the defaults, named
    assert set(groups) == {label, label + " [policy prior]"}
    assert len(groups[label]) == len(groups[label + " [policy prior]"]) == 2
    steps = groups[label][0][0]
    episodes = plot.group_runs(runs, x="episode")["cheetah_run"][label][0][0]
    assert list(episodes) == [2] and steps[0] > 2  # tiny: one evaluation, after episode 2


def test_cli_entry_point_runs_as_a_script(expert_dir, tmp_path):
    out = subprocess.run([sys.executable, "train.py", "--tiny", "--obs", "state", "--no-video",
                          "--task", "cheetah_run", "--expert-dir", str(expert_dir), "--logdir",
                          str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "episode 2" in out.stdout and "test return" in out.stdout  # bar on stderr


def test_sigterm_stops_a_run_with_a_checkpoint(expert_dir, tmp_path):
    import signal
    import time
    proc = subprocess.Popen([sys.executable, "train.py", "--tiny", "--obs", "state", "--no-video",
                             "--task", "cheetah_run", "--expert-dir", str(expert_dir),
                             "--episodes", "1000", "--logdir", str(tmp_path)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not list(tmp_path.glob("*/checkpoint.pt")):
        time.sleep(0.5)
    time.sleep(2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "interrupted: checkpoint saved" in err and "--resume" in err


@pytest.mark.parametrize("mode", ["imitation_only", "rl_only", "imitation_rl"])
def test_states_standardised_by_the_expert_data_else_the_seed_episodes(mode, expert_dir,
                                                                       tmp_path):
    import replay
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", mode,
                   "--expert-dir", str(expert_dir), "--episodes", "1"], tmp_path)
    nets = torch.load(Path(run_dir) / "checkpoint.pt", weights_only=False)["agent"]["nets"]
    expert = replay.EpisodeDataset(expert_dir, keys=("state",), limit=2)
    seed = replay.EpisodeDataset(Path(run_dir) / "episodes", keys=("state",), limit=1)
    data = {"imitation_only": [expert], "rl_only": [seed], "imitation_rl": [expert]}[mode]
    mean, std = replay.moments(data, "state")
    torch.testing.assert_close(nets["standardize.mean"], torch.as_tensor(mean).float())
    torch.testing.assert_close(nets["standardize.std"],
                               torch.as_tensor(std).float().clamp(min=1e-2))


def test_no_standardize_feeds_raw_states(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--no-standardize",
                   "--expert-dir", str(expert_dir), "--episodes", "1"], tmp_path)
    nets = torch.load(Path(run_dir) / "checkpoint.pt", weights_only=False)["agent"]["nets"]
    assert not nets["standardize.mean"].any() and bool((nets["standardize.std"] == 1).all())


def test_fenet_evaluation_logs_the_policy_prior_return_too(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", "imitation_only",
                   "--expert-dir", str(expert_dir)], tmp_path)
    tests = [r for r in metrics(run_dir) if "test/return_mean" in r]
    assert tests and all("test/prior_return_mean" in r for r in tests)
    trained = [r for r in metrics(run_dir) if "train/return" in r]
    assert "expert/mse/prior" in trained[-1] and "expert/G_IL/policy_kl_below_floor" in trained[-1]
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", "rl_only"], tmp_path)
    tests = [r for r in metrics(run_dir) if "test/return_mean" in r]  # the prior never learns
    assert tests and not any("test/prior_return_mean" in r for r in tests)


def test_a_flag_given_with_tiny_wins_even_at_its_default():
    import baselines
    for cls in (train.config_lib.Config, baselines.BaselineConfig):
        cfg, _, _, given = train.parse(["--tiny", "--eval-every", "10", "--checkpoint-every",
                                        "5", "--no-fast-render"], cls)
        cfg = cfg.resolved(given)
        assert (cfg.eval_every, cfg.checkpoint_every) == (10, 5)  # the defaults, as given
        assert cfg.episodes == 2 and cfg.hidden_size == 16       # the rest from the preset
        assert cfg.batch_size == 3 and not cfg.fast_render


def test_resume_reads_a_field_the_saved_config_predates_as_the_run_began(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", "imitation_only",
                   "--expert-dir", str(expert_dir)], tmp_path)
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["start_chunk_weight"] == 6 and saved["policy_kl_at_filtered"]  # tiny defaults
    for name in train.config_lib.BEFORE:
        saved.pop(name, None)  # (compile is a baseline's field)
    (run_dir / "config.json").write_text(json.dumps(saved))
    cfg, _, _, given = train.parse(["--resume", str(run_dir), "--episodes", "3"])
    cfg = cfg.resolved(given)
    assert (cfg.episode_starts, cfg.start_chunk_weight, cfg.policy_kl_at_filtered) == (
        False, 1.0, False)


def test_resume_keeps_the_saved_values_under_tiny(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--mode", "imitation_only",
                   "--expert-dir", str(expert_dir), "--eval-every", "10"], tmp_path)
    assert json.loads((run_dir / "config.json").read_text())["eval_every"] == 10
    cfg, _, _, given = train.parse(["--resume", str(run_dir), "--episodes", "3"])
    assert cfg.resolved(given).eval_every == 10


def test_recording_the_demonstrations_leaves_the_run_generators_alone(expert_dir, monkeypatch):
    import random

    import numpy as np

    import experts

    def record(*args, **kwargs):  # as recording does: build a policy, act with noise
        torch.nn.Linear(4, 4)
        np.random.rand(3), random.random()
        return expert_dir
    monkeypatch.setattr(experts, "ensure_demonstrations", record)
    cfg = train.config_lib.Config(tiny=True, obs="state", task="cheetah_run").resolved()
    draws = []
    for recording in (False, True):
        rundir.seed_everything(0)
        if recording:
            demonstrations.expert_dataset(cfg, "state")
        draws.append((torch.rand(2).tolist(), np.random.rand(2).tolist(), random.random()))
    assert draws[0] == draws[1]


def _rewrite(src, dst, change):
    import replay
    dst.mkdir()
    for f in sorted(src.glob("*.npz")):
        replay.save_episode(dst / f.name, change(replay.load_episode(f)))
    return dst


def test_expert_episodes_of_another_task_or_shape_fail_before_any_timing(
        expert_dir, tmp_path, capsys):
    import numpy as np
    walker = record_random("walker_walk", tmp_path / "walker", episodes=1)
    big = _rewrite(expert_dir, tmp_path / "big", lambda ep: {
        **ep, "image": np.zeros((len(ep["action"]), 84, 84, 3), np.uint8)})
    def unmark(ep):
        return {k: v for k, v in ep.items() if k not in ("task", "action_repeat")}
    unmarked = _rewrite(expert_dir, tmp_path / "unmarked", unmark)
    repeat2 = _rewrite(expert_dir, tmp_path / "repeat2", lambda ep: {**ep, "action_repeat": 2})
    walker_unmarked = _rewrite(walker, tmp_path / "walker_unmarked", unmark)
    for obs, folder, message in (("pixels", walker, "expert episodes of walker_walk"),
                                 ("state", walker, "expert episodes of walker_walk"),
                                 ("pixels", big, "of shape (84, 84, 3)"),
                                 ("state", repeat2, "cheetah_run (action repeat 2), but this "
                                                    "run is cheetah_run (action repeat 4)"),
                                 ("state", walker_unmarked, "of shape (24,)")):
        with pytest.raises(SystemExit, match=r"error: .*" + re.escape(message)):
            run(["--task", "cheetah_run", "--obs", obs, "--expert-dir", str(folder)],
                tmp_path / "runs")
        assert not (tmp_path / "runs").exists() or not list((tmp_path / "runs").iterdir())
        assert "estimate:" not in capsys.readouterr().err  # said before the run is timed
    run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(unmarked)], tmp_path)
    assert capsys.readouterr().err.count("do not record their task") == 1


def test_resume_after_a_kill_in_the_seed_episodes_continues_them(expert_dir, tmp_path,
                                                                 capsys):
    # kill -9 leaves episodes and metrics but no checkpoint: simulate by removing it
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
                   "--seed-episodes", "2", "--episodes", "1"], tmp_path)
    assert len([r for r in metrics(run_dir) if "seed/return" in r]) == 2  # S seed episodes
    for f in sorted((run_dir / "episodes").glob("*.npz"))[1:]:
        f.unlink()  # one seed episode done
    (run_dir / "checkpoint.pt").unlink()
    rows = [r for r in metrics(run_dir) if "seed/return" in r][:1]
    (run_dir / "metrics.jsonl").write_text(json.dumps(rows[0]) + "\n")
    train.main(["--resume", str(run_dir)])
    names = sorted(p.name for p in (run_dir / "episodes").iterdir())
    assert names == ["000000.npz", "000001.npz", "000002.npz"]  # 1 kept + 1 seed + 1 collected
    seeds = [r for r in metrics(run_dir) if "seed/return" in r]
    assert len(seeds) == 2 and seeds[0] == rows[0]
    assert "resumed " + str(run_dir) + ": 1 of 2 seed episodes, 0 collected" in (
        capsys.readouterr().err)
    steps = 20 * 4  # --tiny's 20 agent steps an episode, cheetah's action repeat 4
    assert [r["env_steps"] for r in metrics(run_dir) if "seed/return" in r or
            "train/return" in r] == [steps, 2 * steps, 3 * steps]  # the kept episode counted


def test_resume_never_overwrites_an_episode_and_drops_rows_of_redone_work(expert_dir, tmp_path,
                                                                          capsys):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
                   "--checkpoint-every", "5"], tmp_path)  # checkpoints: after seeds, at the end
    (run_dir / "episodes" / "000000.npz").unlink()  # as for a corrupt episode
    last = (run_dir / "episodes" / "000002.npz").read_bytes()
    with open(run_dir / "metrics.jsonl", "a") as f:  # a row logged after the checkpoint
        f.write(json.dumps({"env_steps": 10 ** 9, "train/return": 0.0, "episode": 3}) + "\n")
    train.main(["--resume", str(run_dir), "--episodes", "3", "--batch-size", "7"])
    err = capsys.readouterr().err
    assert "dropped 1 rows" in err and "ignoring --batch-size" in err
    assert (run_dir / "episodes" / "000002.npz").read_bytes() == last
    assert (run_dir / "episodes" / "000003.npz").exists()
    assert [r["episode"] for r in metrics(run_dir) if "train/return" in r] == [1, 2, 3]


def test_a_damaged_checkpoint_or_the_other_entry_point_gives_one_line(expert_dir, tmp_path,
                                                                      capsys):
    import baselines
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
                  tmp_path / "fenet")
    (run_dir / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(SystemExit, match="checkpoint.pt cannot be read .* Start a new run"):
        train.main(["--resume", str(run_dir)])
    planet = baselines.main(["--agent", "planet", "--tiny", "--no-video", "--obs", "state",
                             "--task", "cheetah_run", "--logdir", str(tmp_path / "planet")])
    with pytest.raises(SystemExit):
        train.main(["--resume", str(planet)])
    assert "python baselines.py --resume" in capsys.readouterr().err
    fenet = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
                tmp_path / "fenet2")
    baselines.main(["--resume", str(fenet), "--episodes", "3"])  # resumes it as FENet
    assert torch.load(fenet / "checkpoint.pt", weights_only=False)["counters"]["episode"] == 3


def test_the_start_up_estimate_comes_first_and_changes_nothing(expert_dir, tmp_path, capsys,
                                                              monkeypatch):
    args = ["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)]
    with_estimate = metrics(run(args, tmp_path / "a"))
    err = capsys.readouterr().err
    assert "estimate: " in err and " s per update and " in err and " s per action on cpu" in err
    assert err.index("estimate: ") < err.index("seed episodes")
    monkeypatch.setattr(schedule, "estimate_cost", lambda run: None)
    without = metrics(run(args, tmp_path / "b"))

    def measured(rows):  # everything but the wall-clock rates and times
        return [{k: v for k, v in r.items()
                 if k != "updates_per_s" and not k.startswith("time/")} for r in rows]
    assert measured(with_estimate) == measured(without)


def test_plot_terms_draws_every_logged_family(expert_dir, tmp_path):
    fenet = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
                tmp_path)
    out, panels = plot.plot_terms([fenet], tmp_path / "terms.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert panels == [title for title, _, _ in plot.TERM_FAMILIES  # imitation RL logs all
                      if not title.startswith("behavioural cloning")]  # but the BC baselines'
    keys = set().union(*(r for r in metrics(fenet) if "train/return" in r))
    assert len(keys) > 30 and not terms_without_a_panel(  # each loss term, each gradient norm
        keys, lambda k: k in ("L", "V") or k.startswith(("F", "G_", "mse/", "grad_norm/")))
    only = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
                "--mode", "imitation_only"], tmp_path)
    _, panels = plot.plot_terms([fenet, only], tmp_path / "both.png")
    assert "G^RL (Eq. rlG)" in panels  # overlaid: a family drawn if any run logged it
    _, panels = plot.plot_terms([only], tmp_path / "only.png")
    assert "G^RL (Eq. rlG)" not in panels and "G^IL (Eq. imitationG)" in panels
    plot.main([str(fenet), "--terms", "--out", str(tmp_path / "cli.png")])
    assert (tmp_path / "cli.png").exists()


def test_state_runs_draw_what_the_model_believes(expert_dir, tmp_path):
    import beliefs
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
                   "--video"], tmp_path)
    assert (run_dir / "beliefs" / "episode_00002.png").read_bytes()[:4] == b"\x89PNG"
    nets = train.FENet(train.config_lib.Config(tiny=True, obs="state").resolved(), (5,), 2).nets
    b = {"obs": torch.randn(1, 8, 5), "action": torch.rand(1, 8, 2) * 2 - 1}
    belief = beliefs.believe(nets, b, context=3)
    assert belief["real"].shape == belief["recon"].shape == belief["open_loop"].shape == (8, 5)
    assert belief["action"].shape == belief["prior_action"].shape == (7, 2)
    import numpy as np
    np.testing.assert_allclose(belief["real"], b["obs"][0].numpy(), atol=1e-5)  # own units
    np.testing.assert_allclose(belief["open_loop"][:3], belief["recon"][:3])  # the context
    assert not np.allclose(belief["open_loop"][3:], belief["recon"][3:])  # then imagined


def test_plot_beliefs_of_a_run(expert_dir, tmp_path):
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
                  tmp_path)
    [out] = plot.plot_beliefs(run_dir, tmp_path / "beliefs.png")
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_plot_beliefs_of_a_pixel_run_is_a_strip_of_frames_and_the_actions(expert_dir, tmp_path):
    import imageio.v3 as iio
    run_dir = run(["--task", "cheetah_run", "--expert-dir", str(expert_dir)], tmp_path)
    strip, actions = plot.plot_beliefs(run_dir, tmp_path / "pixels.png")
    assert actions == tmp_path / "pixels_actions.png" and actions.read_bytes()[:4] == b"\x89PNG"
    assert iio.imread(strip).ndim == 3
    import numpy as np
    belief = {k: np.random.rand(8, 64, 64, 3) for k in ("real", "recon", "open_loop")}
    image, steps = beliefs.strip_image(belief, every=5)
    assert steps == [0, 5] and image.shape == (3 * 64, 2 * 64, 3)  # 8 rows a chunk (--tiny)
    np.testing.assert_array_equal(image[64:128, 64:], belief["recon"][5])
    np.testing.assert_array_equal(image[128:, :64], belief["open_loop"][0])
    plot.main(["--beliefs", str(run_dir), "--out", str(tmp_path / "cli.png")])
    assert (tmp_path / "cli.png").exists() and (tmp_path / "cli_actions.png").exists()


def test_pixel_runs_write_a_belief_video_and_the_actions(expert_dir, tmp_path):
    import imageio.v3 as iio
    run_dir = run(["--task", "cheetah_run", "--expert-dir", str(expert_dir), "--video"],
                  tmp_path)
    frames = iio.imread(run_dir / "beliefs" / "episode_00002.gif")
    # 8 rows a chunk (--tiny), 2 expert + 2 agent chunks: rows real/recon/open loop + marker
    assert frames.shape[:3] == (8, 3 * 64 + 4, 4 * 64 + 3 * 2)
    assert (run_dir / "beliefs" / "episode_00002_actions.png").exists()
    quiet = run(["--task", "cheetah_run", "--expert-dir", str(expert_dir)], tmp_path / "q")
    assert not (quiet / "beliefs").exists()  # --no-video (run's default here): none of it


def test_two_fresh_runs_started_in_the_same_second_get_their_own_folders(
        expert_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(rundir.time, "strftime", lambda fmt: "20261214-000000")
    base = ["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)]
    first, second = run(base, tmp_path), run(base + ["--free-nats", "2"], tmp_path)
    assert first != second and second.name == first.name + "-2"
    assert json.loads((first / "config.json").read_text())["free_nats"] == 3.0
    assert json.loads((second / "config.json").read_text())["free_nats"] == 2.0
    assert len(metrics(second)) == len(metrics(first))  # the second started afresh


def test_resume_may_change_the_threads_and_the_saved_config_keeps_the_rest(tmp_path, capsys):
    import dataclasses
    saved = train.config_lib.Config(task="cheetah_run", obs="state", threads=1, batch_size=9)
    (tmp_path / "config.json").write_text(json.dumps(dataclasses.asdict(saved)))
    cfg, _, _, _ = train.parse(["--resume", str(tmp_path), "--threads", "2", "--batch-size", "7"])
    assert (cfg.threads, cfg.batch_size) == (2, 9)
    err = capsys.readouterr().err
    assert "ignoring --batch-size (only --episodes, --device and --threads change on resume)" in err


# train.py's own functions on a scripted environment and agent: no run

class ScriptedEnv:
    """T steps of rows as envs.DMCEnv gives them; the reward of step t is t, its dense reward
    10 t (so the two returns differ), and each episode's state starts at its number."""
    task, action_repeat, action_dim = "cheetah_run", 2, 2

    def __init__(self, steps=3, obs_kind="state", render_images=False):
        self.steps, self.obs_kind, self.render_images = steps, obs_kind, render_images
        self.resets, self.actions = 0, []

    def _row(self, t):
        return {"state": np.full(3, 100 * self.resets + t, np.float32),
                "image": np.full((4, 4, 3), 10 * self.resets + t, np.uint8),
                "reward": np.float32(t), "dense_reward": np.float32(10 * t),
                "is_last": t == self.steps}

    def reset(self):
        self.resets, self.t = self.resets + 1, 0
        return self._row(0)

    def step(self, a):
        self.actions.append(a)
        self.t += 1
        return self._row(self.t)


class ScriptedAgent:
    """Acts a_t = (policy's number, t) and remembers what it was given."""
    test_policies = ("posterior", "prior")

    def __init__(self):
        self.resets, self.seen = 0, []

    def reset(self):
        self.resets += 1

    def act(self, obs, explore, rng, **kwargs):
        self.seen.append((obs.copy(), explore, rng, kwargs))
        policy = kwargs.get("policy", "posterior")
        return np.array([self.test_policies.index(policy), len(self.seen)], np.float32)


def test_observation_shape_and_key_follow_the_observation_kind():
    env = SimpleNamespace(size=64, state_dim=17)
    assert train.observation_shape(env, "image") == (64, 64, 3)
    assert train.observation_shape(env, "state") == (17,)
    assert train.obs_key(SimpleNamespace(obs="pixels")) == "image"
    assert train.obs_key(SimpleNamespace(obs="state")) == "state"


def test_a_random_episode_draws_uniform_actions_and_films_each_acting_step():
    env, frames = ScriptedEnv(steps=3, render_images=True), []
    episode, ret = train.run_episode(env, None, True, np.random.default_rng(5), frames)
    expected = np.random.default_rng(5).uniform(-1, 1, (3, 2)).astype(np.float32)
    np.testing.assert_array_equal(np.stack(env.actions), expected)
    np.testing.assert_array_equal(episode["action"], np.concatenate([np.zeros((1, 2)), expected]))
    assert ret == 0 + 1 + 2 + 3 and train.dense_return(episode) == 10 * (1 + 2 + 3)
    assert episode["task"] == "cheetah_run" and episode["action_repeat"] == 2
    assert [f[0, 0, 0] for f in frames] == [10, 11, 12]  # o_0..o_2: not the last row


def test_an_agent_episode_resets_the_agent_and_passes_obs_exploration_and_policy():
    agent, rng = ScriptedAgent(), np.random.default_rng(0)
    episode, _ = train.run_episode(ScriptedEnv(steps=2), agent, True, rng)
    assert agent.resets == 1 and [s[1:] for s in agent.seen] == [(True, rng, {})] * 2
    assert [s[0][0] for s in agent.seen] == [100, 101]
    np.testing.assert_array_equal(episode["action"][1:], [[0, 1], [0, 2]])
    agent = ScriptedAgent()
    train.run_episode(ScriptedEnv(steps=1, obs_kind="pixels"), agent, False, None,
                      policy="prior")
    assert agent.seen[0][0].shape == (4, 4, 3)
    assert agent.seen[0][1:] == (False, None, {"policy": "prior"})


def test_evaluate_plays_each_policy_e_times_and_only_the_episodes_it_lacks():
    cfg, env, agent, calls = SimpleNamespace(eval_episodes=2), ScriptedEnv(steps=2), \
        ScriptedAgent(), []
    rng = np.random.default_rng(0)
    out = train.evaluate(cfg, agent, env, rng, after_episode=lambda d: calls.append(
        {k: len(v) for k, v in d.items()}))
    # no exploration noise; the run's generator; each policy by name but the posterior
    assert [s[1:] for s in agent.seen] == [(False, rng, {})] * 4 + [
        (False, rng, {"policy": "prior"})] * 4
    assert env.resets == 4 and calls == [{"posterior": 1}, {"posterior": 2},
                                         {"posterior": 2, "prior": 1},
                                         {"posterior": 2, "prior": 2}]
    assert out == {"test/return_mean": 3.0, "test/return_std": 0.0,
                   "test/dense_return_mean": 30.0, "test/prior_return_mean": 3.0,
                   "test/prior_return_std": 0.0, "test/prior_dense_return_mean": 30.0}
    done = {"posterior": [[1.0, 7.0], [5.0, 9.0], [99.0, 99.0]]}  # more than E: the first E
    env = ScriptedEnv(steps=2)
    out = train.evaluate(cfg, agent, env, None, done=done)
    assert env.resets == 2 and done["prior"] == [[3.0, 30.0], [3.0, 30.0]]
    assert (out["test/return_mean"], out["test/return_std"]) == (3.0, 2.0)
    assert out["test/dense_return_mean"] == 8.0


def test_evaluate_films_the_posterior_first_test_episode_where_the_env_renders(tmp_path):
    import imageio.v3 as iio
    cfg, video = SimpleNamespace(eval_episodes=2), tmp_path / "run" / "videos" / "e.gif"
    for _ in range(2):  # its folders made as needed; a second evaluation overwrites it
        train.evaluate(cfg, ScriptedAgent(), ScriptedEnv(steps=3, render_images=True), None,
                       video)
    frames = iio.imread(video)
    assert len(frames) == 3 and [f[0, 0, 0] for f in frames] == [10, 11, 12]
    assert iio.immeta(video)["duration"] == 40 and iio.immeta(video)["loop"] == 0  # 25 fps
    train.evaluate(cfg, ScriptedAgent(), ScriptedEnv(steps=3), None, tmp_path / "none.gif")
    assert not (tmp_path / "none.gif").exists()  # an environment that does not render


def test_the_summary_line_names_the_losses_logged():
    counters = {"episode": 3, "env_steps": 1200}
    line = {"expert/F_IL": 1.23456, "agent/F_RL": 2.0, "agent/L": 0.5, "other": 9.0}
    assert train.summary_line(counters, 12.34, line) == (
        "episode 3 steps 1200 return 12.3 F_IL=1.235 F_RL=2 L=0.5")
    assert train.summary_line(counters, 1.0, {"loss": 0.25}) == (
        "episode 3 steps 1200 return 1.0 loss=0.25")


def test_has_evaluation_finds_the_test_row_of_that_episode(tmp_path):
    run = SimpleNamespace(run_dir=tmp_path)
    assert not train.Run.has_evaluation(run, 2)
    (tmp_path / "metrics.jsonl").write_text(
        '{"episode": 2, "train/return": 1}\n\n{"episode": 3, "test/return_mean": 4}\n')
    assert not train.Run.has_evaluation(run, 2) and train.Run.has_evaluation(run, 3)


def test_load_agent_refuses_a_folder_without_checkpoint_and_runs_of_the_other_script(tmp_path):
    import baselines
    with pytest.raises(SystemExit) as e:
        train.load_agent(tmp_path)
    assert str(e.value) == (f"error: no {tmp_path / 'checkpoint.pt'}; give the folder train.py "
                            "made for the run (a sweep's run holds it one level down: "
                            "sweeps/NAME/RUN/*/)")
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    (tmp_path / "config.json").write_text(json.dumps({"agent": "bc_rnn"}))
    with pytest.raises(SystemExit, match="is a run of baselines.py's bc_rnn; this reads FENet"):
        train.load_agent(tmp_path)
    (tmp_path / "config.json").write_text(json.dumps({"task": "cheetah_run"}))
    with pytest.raises(SystemExit, match="is a FENet run of train.py; this reads runs of base"):
        train.load_agent(tmp_path, baselines.BaselineConfig)


def test_resume_of_a_folder_without_config_or_of_a_baseline_run_names_the_fix(tmp_path, capsys):
    with pytest.raises(SystemExit):
        train.parse(["--resume", str(tmp_path)])
    assert (f"--resume {tmp_path}: no config.json there; give a run directory that train.py "
            "created") in capsys.readouterr().err
    (tmp_path / "config.json").write_text(json.dumps({"agent": "bc_rnn"}))
    with pytest.raises(SystemExit):
        train.parse(["--resume", str(tmp_path)])
    assert "resume it with `python baselines.py --resume" in capsys.readouterr().err


@pytest.mark.parametrize("agent,obs", [("fenet", "state"), ("bc_rnn", "pixels")])
def test_load_agent_gives_the_saved_config_its_environment_and_the_checkpoint_networks(
        agent, obs, tmp_path):
    import baselines
    from fenet import FENet
    from helpers import saved_run
    cls, agent_cls, extra = ((train.config_lib.Config, FENet, {}) if agent == "fenet" else
                             (baselines.BaselineConfig, baselines.BaselineAgent,
                              {"agent": agent}))
    cfg = cls(tiny=True, task="cheetah_run", obs=obs, seed=3, **extra).resolved()
    saved = saved_run(tmp_path, cfg, agent_cls)
    env = train.make_env(cfg, cfg.seed)
    first = env.reset()["state"]  # the first start state of an environment seeded cfg.seed
    env.close()
    loaded_cfg, env, loaded = train.load_agent(tmp_path, cls, agent_cls)
    assert loaded_cfg == cfg and env.task == "cheetah_run" and env.render_images == (
        obs == "pixels")
    np.testing.assert_array_equal(env.reset()["state"], first)
    assert type(loaded) is type(saved)
    for key, value in saved.nets.state_dict().items():
        torch.testing.assert_close(loaded.nets.state_dict()[key], value, rtol=0, atol=0)
    env.close()


def test_parse_shows_the_usage_and_the_resume_flag(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "200")
    with pytest.raises(SystemExit):
        train.parse(["--help"])
    out = capsys.readouterr().out
    assert "\n    python train.py --resume runs/RUN_DIR" in out  # the docstring as written
    assert re.search(r"--resume RUN_DIR +continue the run in RUN_DIR with its saved config "
                     r"\(--episodes, --device and --threads may be changed; --episodes is "
                     r"saved for the next --resume\)", out)


def test_parse_gives_each_script_its_config_and_a_resume_the_saved_one(tmp_path, capsys):
    import dataclasses
    import baselines
    cfg, run_dir, _, given = train.parse(["--agent", "bc_rnn"], baselines.BaselineConfig)
    assert type(cfg) is baselines.BaselineConfig and cfg.agent == "bc_rnn"
    assert run_dir is None and given == {"agent"}
    saved = baselines.BaselineConfig(agent="bc_rnn", task="cheetah_run", episodes=7, lr=0.5)
    (tmp_path / "config.json").write_text(json.dumps(dataclasses.asdict(saved)))
    cfg, run_dir, _, given = train.parse(["--resume", str(tmp_path), "--lr", "1", "--gamma",
                                          "0.5"], baselines.BaselineConfig)
    assert cfg == saved and run_dir == tmp_path  # --episodes not given: the saved 7 stays
    assert given == {f.name for f in dataclasses.fields(baselines.BaselineConfig)}
    assert "ignoring --gamma, --lr (only --episodes" in capsys.readouterr().err
    fenet_run = tmp_path / "fenet"
    fenet_run.mkdir()
    (fenet_run / "config.json").write_text(json.dumps(dataclasses.asdict(
        train.config_lib.Config(task="cheetah_run", episodes=7))))
    cfg, *_ = train.parse(["--resume", str(fenet_run), "--episodes", "9"],
                          baselines.BaselineConfig)  # baselines.py resuming a FENet run
    assert type(cfg) is train.config_lib.Config and cfg.episodes == 9


def test_a_phase_draws_b_chunks_of_l_rows_with_decision_19s_rows_before_the_start():
    calls = []
    data = SimpleNamespace(sample=lambda *a: calls.append(a) or {"chunk": len(calls)})
    for starts, before in ((True, 2), (False, 0)):
        cfg = SimpleNamespace(batch_size=3, chunk_length=8, burn_in=2, episode_starts=starts,
                              start_chunk_weight=0.25)
        run = SimpleNamespace(cfg=cfg, rng=np.random.default_rng(0), key="state",
                              agent=SimpleNamespace(batch_to_torch=lambda c, k: (c, k)))
        assert train.Run.draw(run, data, {"expert", "agent"}, "agent") == (
            {"chunk": len(calls)}, "state")
        assert calls[-1] == (3, 8, run.rng, before, 0.25)
        assert train.Run.draw(run, data, {"expert"}, "agent") is None  # not this phase's data
    assert len(calls) == 2


def test_env_steps_count_each_episode_s_acting_steps_times_the_action_repeat(tmp_path):
    added = []
    run = SimpleNamespace(data_a=SimpleNamespace(add=lambda ep, path: added.append(path.name)),
                          episode_dir=tmp_path, next_file=7, env=SimpleNamespace(action_repeat=4),
                          counters={"env_steps": 100})
    for rows in (6, 3):  # T + 1 rows each
        train.Run.add_episode(run, {"action": np.zeros((rows, 2))})
    assert run.counters["env_steps"] == 100 + 4 * 5 + 4 * 2
    assert added == ["000007.npz", "000008.npz"] and run.next_file == 9


def test_the_standardizer_is_fitted_once_before_the_first_update(monkeypatch):
    fitted = []
    monkeypatch.setattr(train.replay, "moments", lambda datasets, key: (datasets[0].name, key))

    def run_with(update, obs="state", standardize=True, expert=True):
        return SimpleNamespace(cfg=SimpleNamespace(obs=obs, standardize=standardize),
                               counters={"update": update}, key="state",
                               data_e=SimpleNamespace(name="D_E") if expert else None,
                               data_a=SimpleNamespace(name="D_A"),
                               agent=SimpleNamespace(fit_standardizer=lambda *m: fitted.append(m)))
    train.Run.fit_standardizer(run_with(0))
    train.Run.fit_standardizer(run_with(0, expert=False))
    for skipped in (run_with(1), run_with(0, obs="pixels"), run_with(0, standardize=False)):
        train.Run.fit_standardizer(skipped)  # resumed after an update; pixels; --no-standardize
    assert fitted == [("D_E", "state"), ("D_A", "state")]  # D_E's moments where there is D_E


def test_an_evaluation_logs_its_time_saves_each_minute_and_says_its_returns(tmp_path,
                                                                           monkeypatch):
    now, calls = [1000.0], []
    monkeypatch.setattr(train.time, "time", lambda: now[0])

    def scripted(cfg, agent, env, rng, video, done, after_episode):
        calls.append((rng, video, done))
        for step in (train.TEST_SAVE_EVERY_S, 30):  # two test episodes
            now[0] += step
            after_episode(done)
            calls.append(dict(run.counters["test_partial"]))
        return test
    monkeypatch.setattr(train, "evaluate", scripted)
    lines, rows, saves, drawn = [], [], [], []
    bar = SimpleNamespace(write=lines.append)
    run = SimpleNamespace(run_dir=tmp_path, rng=np.random.default_rng(0), agent=None,
                          test_env=None, machine="m", save=lambda: saves.append(now[0]),
                          log=rows.append, draw_beliefs=drawn.append)
    # a fresh evaluation, no video
    run.cfg, run.counters = SimpleNamespace(video=False, eval_episodes=2), {"episode": 3}
    test = {"test/return_mean": 3.04, "test/return_std": 0.5}
    train.Run.evaluate(run, bar)
    assert calls[0] == (run.rng, None, {})
    assert [c["seconds"] for c in calls[1:]] == [60.0, 90.0]
    assert saves == [1060.0] and drawn == [] and run.counters == {"episode": 3}
    assert rows == [{**test, "episode": 3, "time/test_s": 90.0, "machine": "m",
                     "threads": torch.get_num_threads()}]
    assert lines == ["  test return 3.0 +- 0.5 over 2 episodes"]
    # one a stop cut short, resumed: its time goes on; filmed; FENet's prior said too
    calls.clear(), rows.clear(), lines.clear()
    done = {"posterior": [[1.0, 1.0]]}
    run.cfg = SimpleNamespace(video=True, eval_episodes=2)
    run.counters = {"episode": 3, "test_partial": {"episode": 3, "done": done, "seconds": 50.0}}
    test = {**test, "test/prior_return_mean": 1.0, "test/prior_return_std": 0.25}
    train.Run.evaluate(run, bar)
    assert calls[0] == (run.rng, tmp_path / "videos" / "episode_00003.gif", done)
    assert calls[0][2] is done and [c["seconds"] for c in calls[1:]] == [110.0, 140.0]
    assert rows[0]["time/test_s"] == 140.0 and drawn == [3]
    assert lines == ["  test return 3.0 +- 0.5 over 2 episodes; policy prior 1.0 +- 0.2"]
    # a partial evaluation of another episode is not this one's
    calls.clear(), rows.clear()
    run.counters = {"episode": 4, "test_partial": {"episode": 3, "done": done, "seconds": 50.0}}
    train.Run.evaluate(run, bar)
    assert calls[0][2] == {} and rows[0]["time/test_s"] == 90.0
    lines.clear()
    run.cfg = SimpleNamespace(video=False, eval_episodes=1)
    train.Run.evaluate(run, bar)
    assert lines == ["  test return 3.0 +- 0.5 over 1 episode; policy prior 1.0 +- 0.2"]


def test_beliefs_are_drawn_from_episodes_the_evaluation_s_number_picks(tmp_path, monkeypatch):
    import imageio.v3 as iio
    from fenet import FENet
    believed, drawn = [], {}

    def believe(agent, episode, rows, key):
        believed.append((episode, rows, key))
        return {"episode": episode, "prior_action": "p", "posterior_action": "q"}
    monkeypatch.setattr(beliefs, "believe_episode", believe)
    monkeypatch.setattr(beliefs, "plot_state_beliefs",
                        lambda b, names, out: drawn.setdefault(out.name, (b, names)))

    def frames(chunks):  # two distinct frames: a GIF merges equal ones, adding their durations
        drawn["frames"] = chunks
        return np.stack([np.full((4, 4, 3), v, np.uint8) for v in (0, 9)])
    monkeypatch.setattr(beliefs, "belief_frames", frames)
    monkeypatch.setattr(beliefs, "plot_actions", lambda b, out: drawn.setdefault(out, b))

    class Data:
        def __init__(self, name, n):
            self.name, self.n = name, n

        def __len__(self):
            return self.n

        def episode(self, i):
            return self.name, i
    fenet_agent = FENet.__new__(FENet)
    fenet_agent.nets = SimpleNamespace(rssm=None)
    run = SimpleNamespace(agent=fenet_agent, data_e=Data("E", 1000), data_a=Data("A", 1000),
                          key="state", cfg=SimpleNamespace(chunk_length=8), run_dir=tmp_path,
                          env=SimpleNamespace(state_names=lambda: ["x", "v"]))
    picked = [int(i) for i in np.random.default_rng(5).integers(1000, size=2)]
    for _ in range(2):  # the same episode's draw twice: the same pick, the folder kept
        train.Run.draw_beliefs(run, 5)
    # a state run: D_E's first pick only, FENet's policy actions kept, a PNG
    assert believed == [(("E", picked[0]), 8, "state")] * 2
    assert drawn == {"episode_00005.png": ({"episode": ("E", picked[0]), "prior_action": "p",
                                            "posterior_action": "q"}, ["x", "v"])}
    believed.clear(), drawn.clear()
    run.data_e = Data("E", 0)  # no demonstrations held: D_A's
    train.Run.draw_beliefs(run, 5)
    assert believed == [(("A", picked[0]), 8, "state")]
    # a pixel run of an agent whose policy heads are never trained: two chunks of each, a GIF
    believed.clear(), drawn.clear()
    run.agent, run.key, run.data_e = SimpleNamespace(nets=SimpleNamespace(rssm=None)), "image", \
        Data("E", 1000)
    train.Run.draw_beliefs(run, 7)
    draws = np.random.default_rng(7)  # two of D_E's, then two of D_A's
    episodes = [(s, int(i)) for s in "EA" for i in draws.integers(1000, size=2)]
    assert believed == [(e, 8, "image") for e in episodes]
    nothing = [{"episode": e, "prior_action": None, "posterior_action": None} for e in episodes]
    gif = tmp_path / "beliefs" / "episode_00007.gif"
    assert drawn == {"frames": nothing, f"{gif.with_suffix('')}_actions.png": nothing[0]}
    assert iio.immeta(gif)["duration"] == 80 and iio.immeta(gif)["loop"] == 0
    believed.clear()
    run.agent = SimpleNamespace(nets=SimpleNamespace())  # no RSSM (the BC policies): nothing
    train.Run.draw_beliefs(run, 9)
    assert believed == [] and not (tmp_path / "beliefs" / "episode_00009.gif").exists()


def test_a_run_films_its_test_episodes_only_for_pixels_or_a_video_and_takes_its_threads(
        tmp_path):
    from config import Config
    from fenet import FENet
    threads = torch.get_num_threads()
    try:
        for i, (obs, video) in enumerate((("state", False), ("state", True), ("pixels", False))):
            cfg = Config(tiny=True, task="cheetah_run", obs=obs, video=video, mode="rl_only",
                         threads=1).resolved()
            torch.set_num_threads(2)
            run = train.Run(cfg, tmp_path / "runs" / str(i), FENet, lambda episode: {"agent"})
            assert run.test_env.render_images == (obs == "pixels" or video)
            assert run.env.render_images == (obs == "pixels") and torch.get_num_threads() == 1
            text = (tmp_path / "runs" / str(i) / "config.json").read_text()  # folders made
            assert json.loads(text)["obs"] == obs and text.startswith('{\n  "')  # for reading
    finally:
        torch.set_num_threads(threads)


def test_d_a_holds_the_episodes_the_counters_count_and_d_e_is_checked_against_the_run(
        tmp_path, monkeypatch):
    made = []
    monkeypatch.setattr(train.replay, "EpisodeDataset", lambda *a, **k: made.append((a, k)))
    monkeypatch.setattr(train.demonstrations, "expert_dataset", lambda *a: ("D_E", a))
    run = SimpleNamespace(cfg="cfg", key="state", obs_shape=(17,), uses_expert=True,
                          env=SimpleNamespace(action_repeat=4), episode_dir=tmp_path,
                          counters={"seed_episodes": 2, "episode": 3})
    train.Run.init_datasets(run)  # files past these 5 (written after the checkpoint) stay out
    assert run.data_e == ("D_E", ("cfg", "state", (17,), 4))
    assert made == [((tmp_path,), {"keys": ("state", "action", "reward"), "limit": 5})]
    made.clear()
    run.uses_expert, run.counters = False, {"seed_episodes": 0, "episode": 0}
    train.Run.init_datasets(run)  # a fresh run: none read, whatever the folder holds
    assert run.data_e is None
    assert made == [((None,), {"keys": ("state", "action", "reward"), "limit": 0})]


@pytest.mark.parametrize("C", [2, 1])
def test_an_episode_s_row_logs_the_mean_of_its_updates_and_the_agent_collects_it(
        C, expert_dir, tmp_path, monkeypatch):
    from fenet import FENet
    values, acted = [], []

    def update(self, expert, own, datasets):
        values.append(float(len(values) ** 2))  # 0, 1, 4, 9, ...: no two means alike
        return {"expert/F_IL": values[-1]}

    def act(self, obs, explore, rng=None, policy="posterior"):
        acted.append((explore, rng))
        return np.full(6, 0.5, np.float32)  # cheetah's 6 joints
    monkeypatch.setattr(FENet, "update", update)
    monkeypatch.setattr(FENet, "act", act)
    began = time.time()
    run_dir = run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir),
                   "--collect-interval", str(C)], tmp_path)
    rows = [r for r in metrics(run_dir) if "train/return" in r]
    c1, c2 = values[-2 * C:-C], values[-C:]  # C updates an episode (the estimate's before them)
    assert [r["expert/F_IL"] for r in rows] == [sum(c1) / C, sum(c2) / C]
    for r, f in zip(rows, ("000001.npz", "000002.npz")):
        episode = train.replay.load_episode(run_dir / "episodes" / f)
        np.testing.assert_array_equal(episode["action"][1:], 0.5)  # collected by the agent
        assert r["train/dense_return"] == train.dense_return(episode)
        assert 0 <= r["time/act_s"] <= r["time/collect_s"] <= time.time() - began  # progress.py
        assert r["updates_per_s"] == pytest.approx(C / r["time/collect_s"])
    explored = [rng for explore, rng in acted if explore]  # the 2 episodes of T steps
    assert len(explored) == 2 * 20 and all(isinstance(g, np.random.Generator) for g in explored)


def test_a_crash_keeps_a_checkpoint_and_says_where(expert_dir, tmp_path, monkeypatch, capsys):
    fail_update(monkeypatch, RuntimeError("boom"))
    with pytest.raises(RuntimeError, match="^boom$"):
        run(["--task", "cheetah_run", "--obs", "state", "--expert-dir", str(expert_dir)],
            tmp_path)
    run_dir = next(Path(tmp_path).iterdir())
    assert f"crashed: checkpoint saved in {run_dir}\n" in capsys.readouterr().err
    state = torch.load(run_dir / "checkpoint.pt", weights_only=False)
    assert state["counters"]["update"] == 2 and state["counters"]["episode"] == 1


def test_a_run_trained_without_progress_shows_no_bar(expert_dir, tmp_path, capsys):
    cfg, _, _, given = train.parse(["--tiny", "--no-video", "--task", "cheetah_run", "--obs",
                                    "state", "--expert-dir", str(expert_dir)])
    train.train(cfg.resolved(given), tmp_path / "run", progress=False)
    err = capsys.readouterr().err
    assert "seed episodes" not in err and "FENet" not in err and "%|" not in err, err
    assert len([r for r in metrics(tmp_path / "run") if "train/return" in r]) == 2  # it ran


def test_a_cuda_run_without_cuda_is_refused_before_a_run_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as e:
        run(["--task", "cheetah_run", "--obs", "state", "--device", "cuda"], tmp_path)
    assert e.value.code == 2 and not list(Path(tmp_path).iterdir())
    assert "error: --device cuda: no CUDA device is visible to torch" in capsys.readouterr().err
