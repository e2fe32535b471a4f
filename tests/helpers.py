"""Small shared builders for the tests."""
import torch

from config import Config


def tiny_cfg(**kw):
    return Config(tiny=True, obs="state", **kw).resolved()


def random_batch(obs_shape, B=3, L=8, A=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    if len(obs_shape) == 3:
        obs = torch.randint(0, 256, (B, L, *obs_shape), dtype=torch.uint8, generator=g)
    else:
        obs = torch.randn(B, L, *obs_shape, generator=g)
    return {"obs": obs, "action": torch.rand(B, L, A, generator=g) * 2 - 1,
            "reward": torch.rand(B, L, generator=g)}
