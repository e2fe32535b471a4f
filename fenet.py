"""The FENet agent (Sec. 3): networks, the four training modes' losses, Adam per parameter group,
online filtering of (h_t, u_t) while acting, save and load.

Training modes (Sec. 4.4):
    imitation_rl             F_IL on D_E  +  F_RL and L on D_A     (the proposed FENet)
    imitation_only           F_IL on D_E
    rl_only                  F_RL and L on D_A
    imitation_pretrained_rl  F_IL for cfg.pretrain_episodes, then F_RL and L
"""
import math
import sys

import numpy as np
import torch

import losses
from rssm import NOT_NATIVE, Networks, get_feat, native_bfloat16


class NonFiniteLoss(FloatingPointError):
    """A loss term became NaN or inf; the message names the term(s)."""


def check_finite(metrics):
    """Raise NonFiniteLoss naming every non-finite term of `metrics` (name -> scalar tensor)."""
    values = torch.stack([torch.as_tensor(v, dtype=torch.float32).cpu()
                          for v in metrics.values()])
    if not bool(torch.isfinite(values).all()):
        bad = [k for k, v in zip(metrics, values.tolist()) if not math.isfinite(v)]
        raise NonFiniteLoss(f"non-finite loss term(s): {', '.join(bad)}")


class Agent:
    """What train.py needs of an agent: batches to tensors, one optimiser step per parameter
    group, reset/act, save/load. FENet and every baseline (baselines.py) build on this."""

    def __init__(self, cfg, nets, groups, device):
        self.cfg, self.device = cfg, torch.device(device)
        self.nets = nets.to(self.device)
        self.bfloat16 = native_bfloat16(self.device)  # the hardware multiplies in bfloat16
        if getattr(cfg, "amp", False) and not self.bfloat16:
            for m in self.nets.modules():  # ConvEncoder, ConvDecoder: their autocast off
                if hasattr(m, "amp"):
                    m.amp = False
            print(f"--amp: {self.device.type} has no native bfloat16 ({NOT_NATIVE}): "
                  "torch emulates it, a pixel update took 14x and a CEM action 9x float32's "
                  "time (NOTES.md section 8); running in float32", file=sys.stderr)
        self.optims = {name: torch.optim.Adam(params, lr=cfg.lr) for name, params in groups.items()}
        self._state = self._action = None  # the online filter's (s_{t-1}, a_{t-1}); see filter

    # the policies a test episode can act with (train.evaluate logs each; "posterior" first)
    test_policies = ("posterior",)

    def losses(self, expert_batch, agent_batch, datasets):
        raise NotImplementedError

    def fit_standardizer(self, mean, std):
        """State standardisation from data (rssm.Standardize); it is saved with the networks."""
        self.nets.standardize.fit(mean, std)

    def update(self, expert_batch, agent_batch, datasets):
        """One update step c of Algorithm 1: losses, a clipped gradient step per group."""
        total, metrics = self.losses(expert_batch, agent_batch, datasets)
        check_finite(metrics)  # before any parameter moves, so a checkpoint stays good
        for opt in self.optims.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for name, opt in self.optims.items():
            params = [p for g in opt.param_groups for p in g["params"]]
            norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.grad_clip)
            metrics[f"grad_norm/{name}"] = norm.detach()
            opt.step()
        self.after_update()
        return {k: float(v) for k, v in metrics.items()}

    def after_update(self):
        pass

    def episode_scalars(self):
        """What the agent adds to each collected episode's metrics row (PlaNet: its planning
        precision)."""
        return {}

    # -- online filtering, for agents built on the RSSM (FENet, PlaNet) -----------------------
    def reset(self):
        self._state = self.nets.rssm.initial(1, self.device)
        self._action = torch.zeros(1, self.nets.action_dim, device=self.device)

    def filter(self, obs):
        """u_t ~ q_phi(u_t|h_t, o_t) from (s_{t-1}, a_{t-1}) and one numpy observation o_t."""
        if self._state is None:
            self.reset()
        o = torch.as_tensor(obs, device=self.device)[None]
        obs_in = self.nets.posterior_input(self.nets.standardize(o))
        self._state, _ = self.nets.rssm.obs_step(self._state, self._action, obs_in)
        return self._state

    def batch_to_torch(self, batch, obs_key):
        """numpy chunks {key: (B, L, ...)} -> tensors on the device (images stay uint8)."""
        def t(x):
            return torch.as_tensor(x, device=self.device)
        out = {"obs": t(batch[obs_key]), "action": t(batch["action"]).float(),
               "reward": t(batch["reward"]).float()}
        if "is_first" in batch:  # (B, L) bool: replay.EpisodeDataset.sample
            out["is_first"] = t(batch["is_first"])
        return out

    def state_dict(self):
        return {"nets": self.nets.state_dict(),
                "optims": {k: o.state_dict() for k, o in self.optims.items()}}

    def load_state_dict(self, state):
        self.nets.load_state_dict(state["nets"])
        for k, o in self.optims.items():
            o.load_state_dict(state["optims"][k])


def explore(action, noise_std, rng):
    """Add Normal(0, noise_std) exploration noise (Appendix A: 0.3) and clip to [-1, 1]."""
    if noise_std > 0:
        noise = (rng or np.random).normal(0.0, noise_std, action.shape[-1])
        action = action + torch.as_tensor(noise, dtype=action.dtype, device=action.device)
    return action.clamp(-1.0, 1.0)


def test_policies(cfg):
    """The policies FENet's test episodes act with: with a prior fitted to some data, also the
    prior's mean (does it imitate, does q_psi do better?)."""
    if cfg.mode != "rl_only" or cfg.prior_on_agent_data:
        return ("posterior", "prior")
    return ("posterior",)


class FENet(Agent):
    def __init__(self, cfg, obs_shape, action_dim, device="cpu"):
        nets = Networks(cfg, obs_shape, action_dim)
        # Algorithm 1 lists one update per group: theta, phi, psi with F_IL + F_RL, omega with L.
        super().__init__(cfg, nets, nets.param_groups(), device)
        self.test_policies = test_policies(cfg)

    # -- learning ------------------------------------------------------------------------------
    def losses(self, expert_batch, agent_batch, datasets):
        """The mode's loss composition; returns (sum of losses, metrics)."""
        total, metrics = 0.0, {}
        both = datasets == {"expert", "agent"}  # then one RSSM unroll filters both batches
        filtered = (losses.filter_chunks(self.nets, [expert_batch, agent_batch], self.cfg)
                    if both else [None, None])
        if "expert" in datasets:  # Eq. (fil)
            loss, m = losses.f_il(self.nets, expert_batch, self.cfg, filtered[0])
            total = total + loss
            metrics.update({f"expert/{k}": v for k, v in m.items()})
        if "agent" in datasets:  # Eq. (frl) and Eq. (value_loss)
            loss, lv, m = losses.f_rl(self.nets, agent_batch, self.cfg,
                                      self.cfg.prior_on_agent_data, filtered[1])
            total = total + loss + lv
            metrics.update({f"agent/{k}": v for k, v in m.items()})
        return total, metrics

    def after_update(self):
        self.nets.update_target(self.cfg.target_rate)  # omega_targ toward omega

    # -- acting: Algorithm 1, environment interaction ------------------------------------------
    @torch.no_grad()
    def act(self, obs, explore_, rng=None, policy="posterior"):
        """Infer u_t ~ q_phi(u_t|h_t, o_t), take a_t = mean of q_psi(a_t|u_t, h_t), add
        Normal(0, cfg.expl_noise) if `explore_`, clip to [-1, 1]. obs: one observation (numpy).
        policy="prior" acts with the mean of p_theta(a_t|u_t, h_t) instead (a diagnostic)."""
        feat = get_feat(self.filter(obs))
        head = {"posterior": self.nets.posterior_action, "prior": self.nets.prior_action}[policy]
        action = head(feat)
        self._action = explore(action, self.cfg.expl_noise if explore_ else 0.0, rng)
        return self._action[0].cpu().numpy()
