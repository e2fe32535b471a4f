"""handover.py: the posterior, the prior and the prior-then-posterior from the same start states."""
import csv
import json
import math

import pytest

import handover
import train
from helpers import saved_run, tiny_cfg


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A --tiny FENet run's checkpoint on cheetah_run from states; untrained: its two policy
    heads act differently all the same."""
    folder = tmp_path_factory.mktemp("runs") / "run"
    saved_run(folder, tiny_cfg(task="cheetah_run"))
    return folder


class Recorder:
    """An agent that records which policy each act() asked for."""

    def __init__(self):
        self.asked, self.resets = [], 0

    def reset(self):
        self.resets += 1

    def act(self, obs, explore, rng, policy="posterior"):
        self.asked.append(policy)
        self.given = (explore, rng)
        return obs


def test_the_controller_hands_over_after_k_policy_steps():
    agent = Recorder()
    c = handover.Controller(agent, 2)
    for t in range(4):
        c.act(t, False, None)
    assert agent.asked == ["prior", "prior", "posterior", "posterior"]
    rng = object()
    c.act(0, True, rng)
    assert agent.given == (True, rng)  # exploration and generator handed on as given
    c.reset()  # a new episode begins with the prior again, for K steps again
    for t in range(3):
        c.act(t, False, None)
    assert agent.asked[-3:] == ["prior", "prior", "posterior"] and agent.resets == 1
    throughout = Recorder()
    c = handover.Controller(throughout, handover.controllers([])["prior"])
    for t in range(1000):  # longer than any episode
        c.act(t, False, None)
    assert set(throughout.asked) == {"prior"}
    assert handover.controllers([5, 9]) == {"posterior": 0, "prior": math.inf,
                                            "prior 5, then posterior": 5,
                                            "prior 9, then posterior": 9}


def test_columns_are_paired_by_start_state_and_draws(run_dir):
    cfg, _, agent = train.load_agent(run_dir)
    columns = handover.compare(cfg, agent, 2, handover=[3])
    assert list(columns) == ["posterior", "prior", "prior 3, then posterior"]
    assert all(len(v) == 2 for v in columns.values())
    assert handover.compare(cfg, agent, 2, handover=[3]) == columns  # seeded: repeatable
    assert columns["posterior"] != columns["prior"]  # the two heads act differently
    # with the prior's head made the posterior's, every column must act alike: only if each
    # episode i starts from the same state and draws the same u_t in every column
    agent.nets.prior_action = agent.nets.posterior_action
    same = handover.compare(cfg, agent, 2, handover=[3])
    assert same["prior"] == same["prior 3, then posterior"] == same["posterior"] \
        == columns["posterior"]


def test_cli_prints_and_writes_the_rows(run_dir, tmp_path, capsys, monkeypatch):
    import numpy as np
    import torch
    threads = []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)
    out = tmp_path / "new" / "h.csv"  # its folder made
    handover.main([str(run_dir), "--episodes", "2", "--handover", "1", "3", "--csv", str(out),
                   "--seed", "7", "--threads", "2"])
    assert threads == [2]
    cfg, _, agent = train.load_agent(run_dir)
    columns = handover.compare(cfg, agent, 2, handover=[1, 3], seed=7)
    names = ["posterior", "prior", "prior 1, then posterior", "prior 3, then posterior"]
    assert list(columns) == names  # K = 1, the least, is a column
    printed = capsys.readouterr().out.splitlines()
    assert printed == [
        "cheetah_run, return of 2 test episodes from the same start states (env seed 7):",
        "episode | " + " | ".join(names),
        *(f"{i} | " + " | ".join(f"{columns[n][i]:.0f}" for n in names) for i in range(2)),
        "mean ± std | " + " | ".join(f"{np.mean(columns[n]):.0f} ± {np.std(columns[n]):.0f}"
                                     for n in names),
        str(out)]
    rows = list(csv.reader(out.open()))
    assert rows[0] == ["episode", *names]
    assert [[float(x) for x in row] for row in rows[1:]] == [
        [i, *(columns[n][i] for n in names)] for i in range(2)]
    sparse = tmp_path / "sparse"
    saved_run(sparse, tiny_cfg(task="cheetah_run", sparse=True))
    handover.main([str(sparse), "--episodes", "1"])
    assert capsys.readouterr().out.startswith(
        f"cheetah_run, sparse return of 1 test episodes from the same start states (env seed "
        f"{handover.SEED}):\nepisode | posterior | prior\n")


def test_bad_input_is_refused_before_any_episode(run_dir, tmp_path, capsys):
    with pytest.raises(SystemExit):  # --tiny episodes have 20 policy steps
        handover.main([str(run_dir), "--handover", "20"])
    assert ("--handover [20]: an episode of cheetah_run has 20 policy steps; give each K below "
            "that (the prior throughout is a column already)") in capsys.readouterr().err
    with pytest.raises(SystemExit):
        handover.main([str(run_dir), "--handover", "3", "0"])
    assert "each K is a number of policy steps, at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        handover.main([str(run_dir), "--episodes", "0"])
    with pytest.raises(SystemExit):
        handover.main([str(run_dir), "--threads", "0"])
    assert "--threads 0: give 1 or more" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        handover.main([str(run_dir), "--seed", "-1"])
    assert "--seed -1: give 0 to 4294967295" in capsys.readouterr().err
    (tmp_path / "file").write_text("")  # a file where the CSV's folder must go
    with pytest.raises(SystemExit):
        handover.main([str(run_dir), "--csv", str(tmp_path / "file" / "h.csv")])
    assert "cannot write there" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="no .*checkpoint.pt"):
        handover.main([str(tmp_path)])
    (tmp_path / "checkpoint.pt").write_bytes(b"")
    (tmp_path / "config.json").write_text(json.dumps({"agent": "planet"}))
    with pytest.raises(SystemExit, match="baselines.py's planet"):
        handover.main([str(tmp_path)])


def test_the_cli_defaults_to_the_papers_ten_test_episodes_on_one_thread(run_dir, monkeypatch,
                                                                         capsys):
    import torch
    asked, threads = [], []
    monkeypatch.setattr(torch, "set_num_threads", threads.append)
    monkeypatch.setattr(handover, "compare", lambda cfg, agent, episodes, k, seed: asked.append(
        (episodes, k, seed)) or {"posterior": [1.0] * episodes})
    handover.main([str(run_dir)])
    assert asked == [(10, [], handover.SEED)] and threads == [1]
    assert capsys.readouterr().out.splitlines()[-1] == "mean ± std | 1 ± 0"


def test_the_cli_help_keeps_its_docstrings_layout(capsys):
    with pytest.raises(SystemExit):
        handover.main(["--help"])
    assert ("\n    python handover.py sweeps/dense/fenet_quadruped_walk_s2/*/ --episodes 20 "
            "--handover 25 100\n") in capsys.readouterr().out
