"""rundir.py: metrics.jsonl, the checkpoint's round trip with every generator, run folders.
(tests/test_train.py runs them inside whole runs; these are the parts alone, on tiny objects.)"""
import json
import random
import re

import numpy as np
import pytest
import torch

import baselines
import config
import rundir


def test_the_logger_appends_rows_and_drops_those_after_a_step(tmp_path, capsys):
    log = rundir.Logger(tmp_path)
    log.drop_after(5)  # nothing logged yet: nothing to drop
    for step in (10, 20, 30):
        log.write(step, {"episode": step // 10, "name": "x"})
    log.close()
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows == [{"env_steps": s, "episode": s // 10, "name": "x"} for s in (10, 20, 30)]
    assert any((tmp_path / "tb").iterdir())  # TensorBoard's events beside it
    rundir.Logger(tmp_path).drop_after(20)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["env_steps"] for r in rows] == [10, 20]  # a row at the step itself is kept
    assert capsys.readouterr().err == ("metrics.jsonl: dropped 1 rows logged after the "
                                       "checkpoint; that work is redone\n")
    rundir.Logger(tmp_path).drop_after(20)
    assert capsys.readouterr().err == "" and not list(tmp_path.glob("*.tmp"))
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"note": "a row without env_steps"}\n')  # counts as logged at step 0
    rundir.Logger(tmp_path).drop_after(0)
    assert [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()] == \
        [{"note": "a row without env_steps"}]
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"env_steps": 0, "episode": 1, "loss')  # a row that a kill cut short
    capsys.readouterr()
    rundir.Logger(tmp_path).drop_after(10)  # dropped with the rows after the checkpoint
    assert (tmp_path / "metrics.jsonl").read_text() == '{"note": "a row without env_steps"}\n'
    assert "dropped 1 rows" in capsys.readouterr().err


def draws():
    return random.random(), float(np.random.rand()), float(torch.rand(()))


def test_seed_everything_seeds_each_generator_and_returns_its_own():
    rng = rundir.seed_everything(3)
    first = draws(), float(rng.random())
    rng = rundir.seed_everything(3)
    assert (draws(), float(rng.random())) == first
    rundir.seed_everything(4)
    assert all(a != b for a, b in zip(draws(), first[0]))


def test_kept_global_rngs_restores_them_also_after_an_error():
    rundir.seed_everything(0)
    want = draws()
    rundir.seed_everything(0)
    with rundir.kept_global_rngs():
        draws()
    assert draws() == want
    rundir.seed_everything(0)
    with pytest.raises(KeyError), rundir.kept_global_rngs():
        draws()
        raise KeyError
    assert draws() == want


class Env:
    """What a checkpoint reads and sets of an environment: its generator."""

    def __init__(self, seed):
        self.rng = np.random.RandomState(seed)

    def rng_state(self):
        return self.rng.get_state()

    def set_rng_state(self, state):
        self.rng.set_state(state)


class Agent(torch.nn.Module):
    device = "cpu"

    def __init__(self):
        super().__init__()
        self.net = torch.nn.Linear(2, 2)


def test_a_checkpoint_restores_the_agent_counters_and_every_generator(tmp_path):
    agent, rngs = Agent(), {"numpy": np.random.default_rng(1), "env": Env(2),
                            "test_env": Env(3)}
    path = tmp_path / "checkpoint.pt"
    rundir.seed_everything(5)
    rundir.save_checkpoint(path, agent, {"episode": 7}, rngs, config.Config(task="cheetah_run"))
    assert not list(tmp_path.glob("*.tmp"))  # written beside, then moved into place

    def every_draw():
        return (draws(), float(rngs["numpy"].random()), float(rngs["env"].rng.rand()),
                float(rngs["test_env"].rng.rand()))
    want, weight = every_draw(), agent.net.weight.detach().clone()
    with torch.no_grad():
        agent.net.weight.add_(1.0)
    assert rundir.load_checkpoint(path, agent, rngs) == {"episode": 7}
    assert torch.equal(agent.net.weight, weight)
    assert every_draw() == want  # each of the five generators where it was
    assert torch.load(path, weights_only=False)["config"]["task"] == "cheetah_run"


def test_an_unreadable_or_foreign_checkpoint_is_one_line_naming_the_file(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"not a torch file")
    rngs = {"numpy": np.random.default_rng(), "env": Env(0), "test_env": Env(0)}
    with pytest.raises(rundir.CheckpointError, match=re.escape(f"{bad} cannot be read (") +
                       r"\w+Error: .*\); train.py writes it atomically, so it was damaged from "
                       r"outside \(a full disk, a partial copy\). Start a new run, or restore"):
        rundir.load_checkpoint(bad, Agent(), rngs)
    torch.save({"weights": 1, "step": 2}, bad)
    with pytest.raises(rundir.CheckpointError, match=re.escape(
            f"{bad} is not a checkpoint of train.py or baselines.py (keys ['step', 'weights']); "
            "start a new run")):
        rundir.load_checkpoint(bad, Agent(), rngs)
    for half in ({"agent": {}}, {"counters": {}}):  # each is needed
        torch.save(half, bad)
        with pytest.raises(rundir.CheckpointError, match="is not a checkpoint"):
            rundir.load_checkpoint(bad, Agent(), rngs)


def test_run_names_and_folders_never_shared(tmp_path):
    name = rundir.run_name(config.Config(task="walker_walk", obs="state", sparse=True, seed=3))
    assert re.fullmatch(r"imitation_rl_walker_walk_state_sparse_optimal_s3_\d{8}-\d{6}", name)
    name = rundir.run_name(baselines.BaselineConfig(agent="planet", task="cheetah_run",
                                                    expert="suboptimal"))
    assert re.fullmatch(r"planet_cheetah_run_pixels_suboptimal_s0_\d{8}-\d{6}", name)
    made = [rundir.new_run_dir(tmp_path / "new" / "runs", "x") for _ in range(3)]
    assert [p.name for p in made] == ["x", "x-2", "x-3"] and all(p.is_dir() for p in made)
