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
from int8 import NOT_NATIVE_INT8, native_int8, quantize
from rssm import (NOT_NATIVE, ConvDecoder, ConvEncoder, DenseDecoder, DenseEncoder, Networks,
                  Standardize, State, autocast, get_feat, mlp, unfused)

AGENTS = ("planet", "planet_demos", "bc_rnn", "bc_rnn_decoder")
PLANNERS = ("planet", "planet_demos")  # the agents that act by CEM planning
USES = {"planet": {"agent"}, "planet_demos": {"agent", "expert"}, "bc_rnn": {"expert"},
        "bc_rnn_decoder": {"expert"}}  # the replays each learns from, at every update


PLAN_INT8_CPU = ("--plan-int8: its int8 products (torch._int_mm) are for the CPU; on a GPU "
                 "plan in bfloat16 with --plan-amp")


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
    plan_int8: bool = doc("int8 products in the CEM rollout only (int8.py; CPU only, not with "
                          "--plan-amp; --amp then keeps its convolutions): returns within int8's "
                          "rounding of float32's; with --compile 0.69-0.84x --plan-amp's time on "
                          "a CPU with AVX512_VNNI and no AMX; without AVX512_VNNI it plans in "
                          "float32 and says so (NOTES.md section 8)", default=False)
    compile: bool = doc("torch.compile the CEM rollout (Rollout): the same returns up to float "
                        "rounding, the same draws; compiling takes a minute once; pays with "
                        "--plan-amp on a CPU with AMX (NOTES.md section 8)", default=False)

    @staticmethod
    def tiny_overrides():
        return {**TINY, "planning_horizon": 3, "optimisation_iters": 2, "candidates": 16,
                "top_candidates": 4}

    def learner(self):
        return f"--agent {self.agent}"

    def unread(self):
        planner = ("planning_horizon", "optimisation_iters", "candidates", "top_candidates",
                   "plan_amp", "plan_int8", "compile")  # PlaNet's CEM
        return ("mode", "pretrain_episodes") + (() if self.agent in PLANNERS else planner)

    def data_at_first_update(self):
        return USES[self.agent]

    def check(self):
        super().check()
        for name in ("planning_horizon", "optimisation_iters", "candidates", "top_candidates"):
            if getattr(self, name) < 1:
                raise ValueError(f"{flag(name)} must be >= 1")
        if self.plan_int8 and self.plan_amp:
            raise ValueError("--plan-int8 and --plan-amp are two precisions for the CEM rollout: "
                             "give one")
        if self.plan_int8 and self.device == "cuda":
            raise ValueError(PLAN_INT8_CPU)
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
    compiled: RSSM.img_step_planning's and the reward head's form for torch.compile, in which
    h_0 keeps its own rows (act's one filtered state): the first step's W_hh h_0 is then one
    product that all J candidates share, not J equal ones (1/H of the W_hh products, 2.4% of a
    CEM action's FLOPs; the same returns: NOTES.md section 8, session 40). The eager form's
    in-place gates write into W_hh h's rows, so it expands h_0 to J rows first."""
    J, H, _ = actions.shape
    s = State(*(x.expand(J, -1) for x in state[:3]),
              state.deter if compiled else state.deter.expand(J, -1))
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


def _rollout_weights(heads):
    """(name, module, attribute, bound on |x|) of each weight W that imagined_return multiplies
    x by, but the reward head's last (one output column, 0.05% of the FLOPs; it stays float32).
    The two that multiply h_t are bounded, |h_t| <= 1: h_t = (1 - z) n + z h_{t-1} mixes tanh's
    n in [-1, 1] and h_{t-1}, from h = 0 (RSSM.initial), so they need no maximum over each row
    (tests/test_rssm.py)."""
    rssm = heads.rssm
    yield "rssm.cell.weight_ih", rssm.cell, "weight_ih", None
    yield "rssm.cell.weight_hh", rssm.cell, "weight_hh", 1.0
    for prefix, layers in (("rssm.transition_in", rssm.transition_in),
                           ("rssm.prior_net", rssm.prior_net), ("reward", heads.reward)):
        for i, layer in enumerate(layers):
            if isinstance(layer, nn.Linear) and layer.out_features > 1:
                bound = 1.0 if layers is rssm.prior_net and i == 0 else None  # reads h_t
                yield f"{prefix}.{i}.weight", layer, "weight", bound


class Rollout:
    """CEM's objective for PlaNetAgent.act: imagined_return through the agent's networks.
    With --plan-amp (or --amp) it rolls out a bfloat16 copy of the RSSM and the reward head,
    refreshed from the float32 ones before each plan: under autocast every product then finds
    its weights in bfloat16 instead of casting them again (1,000 products an action), so the
    returns are the same to the bit. With --plan-int8 the copy stays float32 but each of its
    weights is an int8.Int8Weight, re-quantized before each plan, in the rollout's out-of-place
    form (rssm.unfused), compiled or not. With --compile the rollout runs through torch.compile,
    drawing u_t from torch's own generator (inductor's fallback_random), so that it returns what
    the plain one does up to float rounding and CEM picks the same plan
    (tests/test_baselines.py); with --plan-amp too, the copy keeps its biases in float32, so that
    each is added in the fused pass of what follows its product (rssm.unfused). Where
    torch.compile fails (its first call compiles), it says so once and plans uncompiled."""

    def __init__(self, nets, amp=False, compiled=False, int8=False):
        assert not (amp and int8), "one precision for the rollout"
        self.nets, self.int8 = nets, {}
        if amp or int8:
            self.nets = _RolloutHeads(copy.deepcopy(nets.rssm), copy.deepcopy(nets.reward))
            self.nets = (self.nets.to(torch.bfloat16) if amp else self.nets).requires_grad_(False)
            if amp and compiled:  # float32 biases: rssm.unfused adds them in the next pass
                for name, p in self.nets.named_parameters():
                    if name.rsplit(".", 1)[-1].startswith("bias"):  # Linear's, GRUCell's bias_*
                        p.data = p.data.float()
        if int8:  # name -> Int8Weight, for each weight the rollout multiplies by
            self.int8 = {name: quantize(owner, attr, bound)
                         for name, owner, attr, bound in _rollout_weights(self.nets)}
        # the copy's parameters and int8 weights, each beside the agent's one that it copies
        source = dict(nets.named_parameters())
        self.pairs = ([(mine, source[name]) for name, mine in self.nets.named_parameters()]
                      if self.nets is not nets else [])
        self.pairs_int8 = [(q, source[name]) for name, q in self.int8.items()]
        self.compiled, self.compiled_once = compiled, False
        # the out-of-place form: torch.compile's, and the only one int8 weights run in
        # (rssm.product)
        form = functools.partial(imagined_return, compiled=True)
        self.plain = form if int8 else imagined_return
        # cpp_wrapper: the compiled graph's calls made from C++, not Python (0.94-0.96x)
        self.fn = (torch.compile(form, dynamic=False, options={"cpp_wrapper": True}) if compiled
                   else self.plain)

    @torch.no_grad()
    def refresh(self):
        """The copy's weights := the agent's (a no-op without a copy); int8 ones re-quantized."""
        for mine, src in self.pairs:
            mine.copy_(src)
        for q, src in self.pairs_int8:
            q.quantize_(src)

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
            self.compiled, self.fn = False, self.plain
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
        self.plan_bfloat16 = (cfg.amp or cfg.plan_amp) and self.bfloat16 and not cfg.plan_int8
        if cfg.plan_int8 and self.device.type != "cpu":  # --device auto found a GPU
            raise ValueError(PLAN_INT8_CPU)
        # --plan-int8 plans in int8 only where the CPU multiplies in it
        self.plan_int8 = cfg.plan_int8 and native_int8(self.device)
        if cfg.plan_int8 and not self.plan_int8:
            print(f"--plan-int8: this CPU has {NOT_NATIVE_INT8}; CEM plans in float32 (logged "
                  "as plan/int8 = 0)", file=sys.stderr)
        elif cfg.plan_int8 and not cfg.compile:
            print("--plan-int8 without --compile: its rounding runs as separate passes, a CEM "
                  "action took 0.89-1.04x float32's time so (NOTES.md section 8); add --compile",
                  file=sys.stderr)
        if cfg.plan_amp and not cfg.amp and not self.plan_bfloat16:  # --amp: Agent says so
            print(f"--plan-amp: {self.device.type} has no native bfloat16 ({NOT_NATIVE}), "
                  "where a CEM action in it took 9x float32's time (NOTES.md section 8); CEM "
                  "plans in float32 (logged as plan/bfloat16 = 0)",
                  file=sys.stderr)
        self.rollout = Rollout(self.nets, self.plan_bfloat16, cfg.compile, self.plan_int8)

    def episode_scalars(self):
        return {"plan/bfloat16": float(self.plan_bfloat16),
                **({"plan/int8": float(self.plan_int8)} if self.cfg.plan_int8 else {})}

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
    return PlaNetAgent if cfg.agent in PLANNERS else BCAgent


class BaselineAgent:
    """Dispatch on cfg.agent, with the constructor signature train.train expects."""

    def __new__(cls, cfg, obs_shape, action_dim, device="cpu"):
        return agent_class(cfg)(cfg, obs_shape, action_dim, device)


def main(argv=None):
    return train.main(argv, cls=BaselineConfig, agent_cls=BaselineAgent, datasets_of=datasets_of,
                      description=__doc__)


if __name__ == "__main__":
    main()
