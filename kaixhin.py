"""Kaixhin/PlaNet's world-model step and planner, built from its models.py and planner.py
imported from a folder at run time, for bench.py to time beside ours in one process (issue 12:
`python bench.py --parts kaixhin --kaixhin ../shared/anchors/kaixhin-planet`). None of its code
is in fenet: only the calls that its main.py makes are written here.
"""
import importlib.util
import sys
import warnings
from pathlib import Path

import torch


def load_module(path, name):
    """The Python file at `path`, imported as module `name`."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def load(directory):
    """Its (models, planner) modules from `directory`; a folder without them exits naming it."""
    # its modules are TorchScript, which torch 2.13 calls deprecated on every construction
    warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
    mods = {}
    for name in ("models", "planner"):
        path = Path(directory) / f"{name}.py"
        if not path.is_file():
            sys.exit(f"bench.py: --kaixhin {directory}: no {name}.py there; give the folder "
                     "holding Kaixhin/PlaNet's models.py and planner.py")
        mods[name] = load_module(path, f"kaixhin_{name}")
    return mods["models"], mods["planner"]


def world_model_update(models, obs_shape, B, L, device):
    """Its world-model step as its main.py computes it: encoder over o_1:L, the transition with
    posterior, observation MSE summed over dims, reward MSE, KL floored at 3 free nats, Adam
    (lr 1e-3, eps 1e-4), gradient-norm clip 1000. Time-major (L, B, ...)."""
    from torch.distributions import Normal, kl_divergence
    symbolic = len(obs_shape) == 1
    size = obs_shape[0] if symbolic else None
    enc = models.Encoder(symbolic, size, 1024).to(device)
    trans = models.TransitionModel(200, 30, 6, 200, 1024).to(device)
    dec = models.ObservationModel(symbolic, size, 200, 30, 1024).to(device)
    rew = models.RewardModel(200, 30, 200).to(device)
    params = [p for m in (enc, trans, dec, rew) for p in m.parameters()]
    opt = torch.optim.Adam(params, lr=1e-3, eps=1e-4)
    shape = obs_shape if symbolic else (3, 64, 64)
    obs = torch.randn(L, B, *shape, device=device)
    act = torch.rand(L, B, 6, device=device) * 2 - 1
    reward = torch.rand(L, B, device=device)
    nonterminals = torch.ones(L, B, 1, device=device)
    free_nats = torch.full((1,), 3.0, device=device)
    dims = 2 if symbolic else (2, 3, 4)

    def step():
        belief, state = torch.zeros(B, 200, device=device), torch.zeros(B, 30, device=device)
        beliefs, _, prior_m, prior_s, post, post_m, post_s = trans(
            state, act[:-1], belief, models.bottle(enc, (obs[1:],)), nonterminals[:-1])
        obs_loss = ((models.bottle(dec, (beliefs, post)) - obs[1:]) ** 2).sum(dim=dims).mean()
        rew_loss = ((models.bottle(rew, (beliefs, post)) - reward[:-1]) ** 2).mean()
        kl = kl_divergence(Normal(post_m, post_s), Normal(prior_m, prior_s)).sum(dim=2)
        loss = obs_loss + rew_loss + torch.max(kl, free_nats).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 1000, norm_type=2)
        opt.step()
    return step


def planner_action(models, planner, device, tiny):
    """One action of its MPCPlanner (CEM at H=12, I=10, J=1000, K=100) on fresh models."""
    trans = models.TransitionModel(200, 30, 6, 200, 1024).to(device)
    rew = models.RewardModel(200, 30, 200).to(device)
    J, K = (50, 5) if tiny else (1000, 100)
    plan = planner.MPCPlanner(6, 12, 2 if tiny else 10, J, K, trans, rew, -1.0, 1.0)
    belief, state = torch.zeros(1, 200, device=device), torch.zeros(1, 30, device=device)

    def act():
        with torch.no_grad():
            plan(belief, state)
    return act
