"""Small shared builders for the tests."""
import json
from pathlib import Path

import pytest
import torch

import replay
from config import Config


# Kaixhin/PlaNet's models.py and planner.py beside the project (issue 12), absent in a clean clone
KAIXHIN = Path(__file__).resolve().parents[2] / "shared" / "anchors" / "kaixhin-planet"
needs_kaixhin = pytest.mark.skipif(not KAIXHIN.is_dir(),
                                   reason="Kaixhin/PlaNet anchors not in this checkout")


def assert_same_gradients(a, b, params, **tolerance):
    """d a / d p equals d b / d p for every p of `params`; a parameter neither reaches alike.
    `tolerance`: torch.testing.assert_close's rtol and atol, both or neither."""
    for grad_a, grad_b in zip(torch.autograd.grad(a, params, allow_unused=True),
                              torch.autograd.grad(b, params, allow_unused=True)):
        assert (grad_a is None) == (grad_b is None)
        if grad_a is not None:
            torch.testing.assert_close(grad_a, grad_b, **tolerance)


def tiny_cfg(**kw):
    return Config(tiny=True, obs="state", **kw).resolved()


def random_batch(obs_shape, B=3, L=8, A=2, seed=0):
    """replay.random_chunks as tensors, without episode starts."""
    chunks = replay.random_chunks(B, L, obs_shape, A, seed)
    return {"obs": torch.as_tensor(chunks["image" if len(obs_shape) == 3 else "state"]),
            "action": torch.as_tensor(chunks["action"]),
            "reward": torch.as_tensor(chunks["reward"])}


SWEEP_SPEC = """
[two]
section = "test"
claim = "a test"
agents = ["fenet_rl_only", "planet"]
tasks = TASKS
flags = []
expert_line = "optimal"
episodes = 2
seeds = 1
"""


def make_sweep_spec(tmp_path, tasks='["cheetah_run"]'):
    """experiments.toml's form: one experiment `two` of two agents, 2 episodes, 1 seed."""
    path = tmp_path / "spec.toml"
    path.write_text(SWEEP_SPEC.replace("TASKS", tasks))
    return path


def expand_spec(name, root, spec=None, **kw):
    """experiments.expand of experiment `name` as the spec file `spec` (default: the committed
    experiments.toml) has it."""
    import experiments
    path = experiments.SPEC if spec is None else spec
    return experiments.expand(name, experiments.load_spec(name, path), root, **kw)


def write_run_dir(folder, config=None, rows=(), partial=""):
    """A run directory as train.py leaves it: config.json and metrics.jsonl, whose last line
    `partial` the run may be writing as a reader looks."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(config or {}))
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows) + partial)
    return folder


def write_record(path, config, rows):
    """A sweep's record of a finished run: its config and metrics in one JSON (plot.read_run)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"config": config, "metrics": rows}))
    return path


def evaluations(returns, std=1.0, prior=None):
    """metrics rows: an episode row, then one evaluation per return, at episode 10, 20, ..."""
    rows = [{"episode": 0, "env_steps": 500, "train/return": 3.0}]
    for i, r in enumerate(returns):
        row = {"episode": 10 * (i + 1), "env_steps": 1000 * (i + 1),
               "test/return_mean": r, "test/return_std": std}
        if prior is not None:
            row |= {"test/prior_return_mean": prior[i], "test/prior_return_std": 2.0}
        rows.append(row)
    return rows


def terms_without_a_panel(keys, terms):
    """The logged `keys` (expert/ and agent/ prefixes left off) that `terms(key)` calls loss
    terms and that no panel of `plot.py --terms` draws."""
    import plot
    drawn = {k for _, _, family in plot.TERM_FAMILIES for k in family}
    logged = {k.split("/", 1)[1] if k.startswith(("expert/", "agent/")) else k for k in keys}
    return {k for k in logged if terms(k)} - drawn


def kept_figures(monkeypatch):
    """The figures plt.close is given, kept open to be read: a list that fills as they come."""
    import matplotlib.pyplot as plt
    kept = []
    monkeypatch.setattr(plt, "close", kept.append)
    return kept


def saved_run(folder, cfg, agent_cls=None):
    """A run directory as train.py's checkpoint leaves it, with no training: config.json and
    checkpoint.pt (RNG states too) of an agent of `cfg` (FENet, or agent_cls) whose parameters
    are moved off a fresh agent's draws. Returns the agent."""
    import dataclasses

    import numpy as np

    import rundir
    import train
    from fenet import FENet
    env = train.make_env(cfg, cfg.seed)
    agent = (agent_cls or FENet)(cfg, train.observation_shape(env, train.obs_key(cfg)),
                                 env.action_dim)
    with torch.no_grad():
        for x in agent.nets.parameters():
            x.add_(torch.randn_like(x) * 0.1)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(json.dumps(dataclasses.asdict(cfg)))
    rundir.save_checkpoint(folder / "checkpoint.pt", agent, {"episode": 1},
                           {"numpy": np.random.default_rng(0), "env": env, "test_env": env}, cfg)
    env.close()
    return agent
