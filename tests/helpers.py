"""Small shared builders for the tests."""
import torch

import replay
from config import Config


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
