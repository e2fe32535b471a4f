"""The paper's baselines (Sec. 4.1-4.3), each a short difference from FENet:

    planet          the same RSSM; F_t without the policy prior (observation, reward, KL with free
                    nats) on agent data; acts by CEM planning over the latent dynamics
    planet_demos    PlaNet plus a second replay pre-populated with the expert trajectories whose
                    loss is minimised in addition to PlaNet's own (Sec. 4.1)
    bc_rnn          behavioural cloning, recurrent policy pi_R(a_t | o_t) (Sec. 4.3)
    bc_rnn_decoder  behavioural cloning, recurrent decoder policy pi_R(a_t, o_{t+1} | o_t)

    python baselines.py --agent planet --task walker_walk --sparse
    python baselines.py --agent bc_rnn --task cheetah_run --expert suboptimal --obs state --tiny

They reuse rssm.py, losses.py, envs.py, replay.py and train.py's loop, run directory, logging,
evaluation, checkpoints and plots, so their curves overlay FENet's in plot.py.
"""
import copy
import dataclasses
import functools
import sys
from dataclasses import dataclass

import torch
from torch import nn

import losses
import train
from config import TINY, Config, doc, flag
from fenet import Agent, explore
from rssm import (ConvDecoder, ConvEncoder, DenseDecoder, DenseEncoder, Networks, Standardize,
                  State, autocast, get_feat, mlp, unfused)

AGENTS = ("planet", "planet_demos", "bc_rnn", "bc_rnn_decoder")
USES = {"planet": {"agent"}, "planet_demos": {"agent", "expert"}, "bc_rnn": {"expert"},
        "bc_rnn_decoder": {"expert"}}  # the replays each learns from, at every update


@dataclass
class BaselineConfig(Config):
    agent: str = doc("baseline: " + ", ".join(AGENTS), default="planet")
    seed_episodes: int = doc("seed episodes (PlaNet's 5; pass 40 for the paper's S)", default=5)
    reward_scale: float = doc("scale of the reward loss (PlaNet's own: 1)", default=1.0)
    planning_horizon: int = doc("CEM horizon H (PlaNet 12)", default=12)
    optimisation_iters: int = doc("CEM iterations I (PlaNet 10)", default=10)
    candidates: int = doc("CEM candidates J (PlaNet 1000)", default=1000)
    top_candidates: int = doc("CEM elites K (PlaNet 100)", default=100)
    plan_amp: bool = doc("bfloat16 autocast in the CEM rollout only (Rollout; --amp also puts "
                         "it there, and the convolutions too): plans within bfloat16's rounding "
                         "of float32's (NOTES.md section 8); off: float32", default=False)
    compile: bool = doc("torch.compile the CEM rollout (Rollout): the same returns up to float "
                        "rounding, the same draws; compiling takes a minute once; pays with "
                        "--plan-amp on a CPU with AMX (NOTES.md section 8)", default=False)

    @staticmethod
    def tiny_overrides():
        return {**TINY, "planning_horizon": 3, "optimisation_iters": 2, "candidates": 16,
                "top_candidates": 4}

    def learner(self):
        return f"--agent {self.agent}"

    def data_at_first_update(self):
        return USES[self.agent]

    def check(self):
        super().check()
        for name in ("planning_horizon", "optimisation_iters", "candidates", "top_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(name)} must be >= 1")
        if self.top_candidates > self.candidates:
            raise ValueError(f"--top-candidates {self.top_candidates} must be at most "
                             f"--candidates {self.candidates}: CEM refits to the best K of J")

    def resolved(self, given=()):
        if self.agent not in AGENTS:
            raise ValueError(f"--agent {self.agent!r} is not one of {', '.join(AGENTS)}")
        cfg = super().resolved(given)
        if self.batch_size is None and not self.tiny:
            cfg = dataclasses.replace(cfg, batch_size=50)  # Appendix A: B=50 for baselines
        return cfg


def datasets_of(cfg):
    """Which replays each baseline learns from (train.py draws B chunks from each)."""
    return lambda episode: USES[cfg.agent]


# -- the planner ------------------------------------------------------------------------------
def cem(objective, horizon, action_dim, iters, candidates, top, device=None, generator=None):
    """Cross-entropy method over action sequences in [-1, 1], batched over candidates.

    objective: (J, H, A) actions -> (J,) returns. Starts from N(0, I), refits a diagonal Gaussian
    to the top K sequences each iteration, and returns the final mean (H, A).
    """
    mean = torch.zeros(horizon, action_dim, device=device)
    std = torch.ones(horizon, action_dim, device=device)
    for _ in range(iters):
        noise = torch.randn(candidates, horizon, action_dim, device=device, generator=generator)
        actions = (mean + std * noise).clamp(-1.0, 1.0)             # (J, H, A)
        returns = objective(actions)                                 # (J,)
        elite = actions[returns.topk(top).indices]                   # (K, H, A)
        mean, std = elite.mean(0), elite.std(0, unbiased=False)
    return mean


def imagined_return(nets, state, actions, compiled=False):
    """Sum of the reward likelihood's means along the prior rollout p_theta(u|h) of `actions`,
    in float32 also under bfloat16 autocast (--plan-amp), so near-equal returns still rank apart.
    compiled: RSSM.img_step_planning's and the reward head's form for torch.compile."""
    J, H, _ = actions.shape
    s = State(*(x.expand(J, -1) for x in state))
    total = torch.zeros(J, device=actions.device)
    for t in range(H):
        s = nets.rssm.img_step_planning(s, actions[:, t], compiled)
        feat = get_feat(s)
        reward = unfused(nets.reward, feat).squeeze(-1) if compiled else nets.reward_mean(feat)
        total = total + reward.float()
    return total


class _RolloutHeads(nn.Module):
    """What imagined_return reads of rssm.Networks: the RSSM and the reward head."""

    def __init__(self, rssm, reward):
        super().__init__()
        self.rssm, self.reward = rssm, reward

    reward_mean = Networks.reward_mean  # the same head, the same function


class Rollout:
    """CEM's objective for PlaNetAgent.act: imagined_return through the agent's networks.
    With --plan-amp (or --amp) it rolls out a bfloat16 copy of the RSSM and the reward head,
    refreshed from the float32 ones before each plan: under autocast every product then finds
    its weights in bfloat16 instead of casting them again (1,000 products an action), so the
    returns are the same to the bit. With --compile the rollout runs through torch.compile,
    drawing u_t from torch's own generator (inductor's fallback_random), so that it returns what
    the plain one does up to float rounding and CEM picks the same plan
    (tests/test_baselines.py); with both, the copy keeps its biases in float32, so that each is
    added in the fused pass of what follows its product (rssm.unfused). Where torch.compile
    fails (its first call compiles), it says so once and plans uncompiled."""

    def __init__(self, nets, amp=False, compiled=False):
        self.source = nets
        self.nets = nets
        if amp:
            self.nets = (_RolloutHeads(copy.deepcopy(nets.rssm), copy.deepcopy(nets.reward))
                         .to(torch.bfloat16).requires_grad_(False))
            if compiled:  # float32 biases: rssm.unfused adds them in the next pass
                for name, p in self.nets.named_parameters():
                    if name.rsplit(".", 1)[-1].startswith("bias"):  # Linear's, GRUCell's bias_*
                        p.data = p.data.float()
        self.compiled, self.compiled_once = compiled, False
        if compiled:
            # cpp_wrapper: the compiled graph's calls made from C++, not Python (0.94-0.96x)
            self.fn = torch.compile(functools.partial(imagined_return, compiled=True),
                                    dynamic=False, options={"cpp_wrapper": True})
        else:
            self.fn = imagined_return

    @torch.no_grad()
    def refresh(self):
        """The copy's weights := the agent's (a no-op without a copy)."""
        if self.nets is not self.source:
            theirs = [*self.source.rssm.parameters(), *self.source.reward.parameters()]
            for mine, src in zip(self.nets.parameters(), theirs, strict=True):
                mine.copy_(src)

    def __call__(self, state, actions):  # (J, H, A) -> (J,), as imagined_return
        if not self.compiled:
            return self.fn(self.nets, state, actions)
        import torch._inductor.config as inductor
        try:
            with inductor.patch(fallback_random=True):
                out = self.fn(self.nets, state, actions)
        except Exception as e:  # noqa: BLE001 - the first call compiles; a failure there falls back
            if self.compiled_once:
                raise
            print(f"baselines.py: --compile: torch.compile failed on this machine "
                  f"({type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}); "
                  "planning uncompiled, the same plans", file=sys.stderr)
            self.compiled, self.fn = False, imagined_return
            return self.fn(self.nets, state, actions)
        self.compiled_once = True  # an error from now on is a real one
        return out


class PlaNetAgent(Agent):
    """PlaNet (Hafner et al. 2019): FENet's RSSM and F_t without the policy prior; CEM acting.
    The policy and value heads of rssm.Networks exist but are never used or trained."""

    def __init__(self, cfg, obs_shape, action_dim, device="cpu"):
        nets = Networks(cfg, obs_shape, action_dim)
        groups = nets.param_groups()
        model = [p for p in groups["theta"] if all(p is not q for q in
                                                  nets.policy_prior.parameters())]
        super().__init__(cfg, nets, {"model": model + groups["phi"]}, device)
        # --plan-amp (or --amp) plans in bfloat16 only where the hardware multiplies in it
        self.plan_bfloat16 = (cfg.amp or cfg.plan_amp) and self.bfloat16
        if cfg.plan_amp and not cfg.amp and not self.plan_bfloat16:  # --amp: Agent says so
            print(f"--plan-amp: {self.device.type} has no native bfloat16 (no AMX or "
                  "AVX512_BF16), where a CEM action in it took 9x float32's time (NOTES.md "
                  "section 8); CEM plans in float32 (logged as plan/bfloat16 = 0)",
                  file=sys.stderr)
        self.rollout = Rollout(self.nets, self.plan_bfloat16, cfg.compile)

    def episode_scalars(self):
        return {"plan/bfloat16": float(self.plan_bfloat16)}

    def losses(self, expert_batch, agent_batch, datasets):
        """PlaNet's loss on each replay it draws from: -ln p(o) - ln p(r) + max(KL, free nats)."""
        total, metrics = 0.0, {}
        drawn = [(n, b) for n, b in (("agent", agent_batch), ("expert", expert_batch))
                 if n in datasets]
        filtered = losses.filter_chunks(self.nets, [b for _, b in drawn], self.cfg)  # one unroll
        for (name, batch), posts_priors in zip(drawn, filtered):
            loss, m, _ = losses.free_energy(self.nets, batch, self.cfg, with_reward=True,
                                            with_policy_prior=False, filtered=posts_priors)
            total = total + loss
            metrics.update({f"{name}/{k}": v for k, v in m.items()})
        metrics["loss"] = total.detach()
        return total, metrics

    @torch.no_grad()
    def act(self, obs, explore_, rng=None):
        """Filter q(u_t|h_t, o_t), plan with CEM, take the first action, add noise if exploring."""
        state, c = self.filter(obs), self.cfg
        self.rollout.refresh()
        with autocast(state.deter, self.plan_bfloat16):  # the rollout's products in bfloat16
            plan = cem(lambda a: self.rollout(state, a), c.planning_horizon,
                       self.nets.action_dim, c.optimisation_iters, c.candidates,
                       c.top_candidates, self.device)
        self._action = explore(plan[:1], c.expl_noise if explore_ else 0.0, rng)
        return self._action[0].cpu().numpy()


class RecurrentBC(nn.Module):
    """pi_R(a_t | o_t): PlaNet's encoder (an MLP for states), one GRU cell, three dense layers.
    With `decoder`: pi_R(a_t, o_{t+1} | o_t), four dense layers and PlaNet's deconvolutional
    decoder (an MLP for states) predicting o_{t+1} from the GRU state as well."""

    def __init__(self, cfg, obs_shape, action_dim, decoder=False):
        super().__init__()
        pixels = len(obs_shape) == 3
        self.standardize = Standardize(obs_shape)  # as FENet's, fitted to the same data
        self.encoder = (ConvEncoder(cfg.cnn_depth, cfg.amp) if pixels else
                        DenseEncoder(obs_shape[0], cfg.embed_size, cfg.hidden_size))
        self.cell = nn.GRUCell(self.encoder.out_size, cfg.deter_size)
        self.policy = mlp(cfg.deter_size, action_dim, cfg.hidden_size, layers=4 if decoder else 3)
        self.decoder = None
        if decoder:
            self.decoder = (ConvDecoder(cfg.deter_size, cfg.cnn_depth, cfg.amp) if pixels else
                            DenseDecoder(cfg.deter_size, obs_shape[0], cfg.hidden_size))
        self.pixels, self.obs_shape, self.action_dim = pixels, tuple(obs_shape), action_dim

    def embed(self, obs):
        return self.encoder(self.standardize(obs))

    def step(self, hidden, obs):
        """h_t = GRU(h_{t-1}, e(o_t)) -> (h_t, mean of a_t in [-1, 1])."""
        hidden = self.cell(self.embed(obs), hidden)
        return hidden, torch.tanh(self.policy(hidden))


class BCAgent(Agent):
    """Behavioural cloning on D_E: -ln pi(a_t|o_<=t) (+ -ln p(o_{t+1}|o_<=t) with the decoder).
    Same fixed-std Gaussians and loss scales as F_t; the first burn_in rows only warm the GRU."""

    def __init__(self, cfg, obs_shape, action_dim, device="cpu"):
        net = RecurrentBC(cfg, obs_shape, action_dim, decoder=cfg.agent == "bc_rnn_decoder")
        super().__init__(cfg, net, {"policy": list(net.parameters())}, device)
        self._hidden = None

    def losses(self, expert_batch, agent_batch, datasets):
        obs, act, first = expert_batch["obs"], expert_batch["action"], expert_batch.get("is_first")
        B, L, A = act.shape
        K, net = self.cfg.burn_in, self.nets
        hidden = torch.zeros(B, self.cfg.deter_size, device=self.device)
        hiddens, means = [], []
        for t in range(L - 1):  # o_t in row t; its action a_t is in row t+1
            if first is not None:  # an episode begins: the GRU state starts at zero, as in act
                hidden = hidden * (~first[:, t]).to(hidden.dtype)[:, None]
            with torch.set_grad_enabled(t >= K):
                hidden, mean = net.step(hidden, obs[:, t])
            hiddens.append(hidden)
            means.append(mean)
        hiddens, means = torch.stack(hiddens[K:], 1), torch.stack(means[K:], 1)  # (B, L-1-K, .)
        terms = {"policy_prior": losses.gaussian_nll(act[:, K + 1:], means, self.cfg.action_std)}
        if net.decoder is not None:  # o_{t+1} from h_t
            target = net.standardize(obs[:, K + 1:])
            terms["obs"] = losses.gaussian_nll(target, net.decoder(hiddens), self.cfg.obs_std,
                                               len(net.obs_shape))
        mean_terms = {k: v.mean() for k, v in terms.items()}
        total = losses.weighted_sum(mean_terms, losses.f_scales(self.cfg))
        metrics = {f"expert/BC/{k}": v.detach() for k, v in mean_terms.items()}
        metrics["loss"] = total.detach()
        return total, metrics

    def reset(self):
        self._hidden = torch.zeros(1, self.cfg.deter_size, device=self.device)

    @torch.no_grad()
    def act(self, obs, explore_, rng=None):
        self._hidden, mean = self.nets.step(self._hidden, torch.as_tensor(obs, device=self.device)
                                            [None])
        return explore(mean, self.cfg.expl_noise if explore_ else 0.0, rng)[0].cpu().numpy()


def agent_class(cfg):
    return PlaNetAgent if cfg.agent in ("planet", "planet_demos") else BCAgent


class BaselineAgent:
    """Dispatch on cfg.agent, with the constructor signature train.train expects."""

    def __new__(cls, cfg, obs_shape, action_dim, device="cpu"):
        return agent_class(cfg)(cfg, obs_shape, action_dim, device)


def main(argv=None):
    return train.main(argv, cls=BaselineConfig, agent_cls=BaselineAgent, datasets_of=datasets_of,
                      description=__doc__)


if __name__ == "__main__":
    main()
