"""The objectives of FENet, Sec. 3.1-3.3: F_t, G^IL_{t+1}, G^RL_{t+1}, F_IL, F_RL, value loss L.

Gradient routing (a decision; the paper's Algorithm 1 writes grad_theta of (F_IL + F_RL)):
    F_t                    -> theta, phi   the world model explains o_t, r_{t-1} and a_t
    G^IL, G^RL, gamma*V_targ -> psi only     gradients flow *through* the frozen world model
                                             into the imagined actions, but never change it
    L (value loss)         -> omega only
"By minimizing G, the agent learns the policy posterior" (Sec. 3.1); letting G move theta would
let the reward model inflate imagined rewards and the epistemic term inflate the state KL.
G starts from the detached posterior state and runs under `frozen(...)`, so one backward of the
summed losses fills each group with exactly its own gradient.

Distributions: the policies and the observation/reward likelihoods are deterministic functions
(Appendix A), read as Gaussian means with fixed std sigma (cfg.obs_std, reward_std, action_std):
-ln p is a scaled squared error plus a constant, and
KL(q_psi || p_theta) = ||mu_q - mu_p||^2 / (2 sigma^2).
"""
import contextlib
import math

import torch

from rssm import get_feat, flatten_state

LOG_2PI = math.log(2 * math.pi)


# -- Gaussian helpers (tested against torch.distributions) ----------------------------------
def gaussian_nll(x, mean, std, event_dims=1):
    """-ln N(x; mean, std), summed over the last `event_dims` dims. std: tensor or float."""
    if isinstance(std, (int, float)) and x.shape == mean.shape:  # fixed std: every F_t term
        # sum (x - mean)^2 / (2 std^2) + n ln(std sqrt(2 pi)): one fused pass over the elements
        # (mse_loss), where the general form below makes five; 5x faster on 64x64x3 images
        # (NOTES section 8), the same value up to float rounding (tested)
        sq = torch.nn.functional.mse_loss(mean, x, reduction="none")
        n = math.prod(x.shape[-event_dims:])
        sq = sq.sum(dim=tuple(range(-event_dims, 0)))
        return sq * (0.5 / std ** 2) + n * (math.log(std) + 0.5 * LOG_2PI)
    std = torch.as_tensor(std, dtype=mean.dtype, device=mean.device)
    nll = 0.5 * ((x - mean) / std) ** 2 + torch.log(std) + 0.5 * LOG_2PI
    return nll.sum(dim=tuple(range(-event_dims, 0)))


def gaussian_kl(mean_q, std_q, mean_p, std_p):
    """KL(N(mean_q, std_q) || N(mean_p, std_p)) of diagonal Gaussians, summed over the last dim."""
    kl = (torch.log(std_p / std_q) + (std_q ** 2 + (mean_q - mean_p) ** 2) / (2 * std_p ** 2)
          - 0.5)
    return kl.sum(-1)


def policy_kl(mean_q, mean_p, std):
    """KL(q_psi(a|u,h) || p_theta(a|u,h)) for two Gaussians of the same fixed std."""
    return ((mean_q - mean_p) ** 2).sum(-1) / (2 * std ** 2)


def gaussian_entropy(std, dims):
    """H[N(., std I_dims)]: a constant when std is fixed, as for p(o_{t+1}|u_{t+1}, h_{t+1})."""
    return dims * (0.5 * math.log(2 * math.pi * math.e) + math.log(std))


def floor(value, minimum):
    """max(value, minimum), per element: free nats (3) on KL(q(u_t)||p(u_t)), and the policy-KL
    floor (0.6). The floor sits on each (batch, time) element, *after* summing over the latent or
    action dimensions and *before* the mean over batch and time, as official PlaNet and
    Kaixhin/PlaNet do (Dreamer floors after the mean instead). So an element below the floor gets
    zero gradient while the others keep theirs; flooring after the mean would switch off the
    gradient of the whole batch at once."""
    return torch.clamp(value, min=minimum)


def weighted_sum(terms, scales):
    """sum_k scales[k] * terms[k]; every term must have a scale (Appendix A loss scales)."""
    unknown = set(terms) - set(scales)
    assert not unknown, f"loss terms without a scale: {unknown}"
    return sum(scales[k] * v for k, v in terms.items())


@contextlib.contextmanager
def frozen(*modules):
    """Parameters of `modules` get no gradient inside; gradients still flow through them."""
    params = [p for m in modules for p in m.parameters()]
    flags = [p.requires_grad for p in params]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p, f in zip(params, flags):
            p.requires_grad_(f)


def f_scales(cfg):
    """Appendix A: reward-related loss x100, policy-prior-related loss x10 (the terms of F)."""
    return {"obs": 1.0, "kl": 1.0, "reward": cfg.reward_scale,
            "policy_prior": cfg.policy_prior_scale}


def g_weights(cfg):
    """Weights of the terms of G (paper: all 1). With cfg.scales_in_g the Appendix A scales of
    the "reward-related" and "policy-prior-related" losses multiply r^ and KL(q_psi||p_theta)."""
    reward, policy = ((cfg.reward_scale, cfg.policy_prior_scale) if cfg.scales_in_g
                      else (1.0, 1.0))
    return {"entropy": 1.0, "epistemic": -cfg.epistemic_weight,
            "reward": -cfg.g_reward_weight * reward, "policy_kl": cfg.policy_kl_weight * policy}


# -- F_t --------------------------------------------------------------------------------------
def filter_chunks(nets, batches, cfg):
    """q_phi(u_t|h_t, o_t) over every chunk of `batches` (a list of batch dicts), in one RSSM
    unroll of their chunks side by side: one step of T serial steps serves all of them, so D_E
    and D_A together cost one unroll of B_E + B_A rows instead of two (rows never mix: the result
    equals filtering each batch alone, tests/test_losses.py). The first cfg.burn_in rows
    (Appendix A burn-in) only recover h_t, with no gradient.
    Returns [(posts, priors)] per batch, States of (B_i, L - burn_in, ...).
    """
    sizes = [b["action"].shape[0] for b in batches]
    cat = (lambda key: batches[0][key] if len(batches) == 1
           else torch.cat([b[key] for b in batches], 0))
    obs, act = cat("obs"), cat("action")
    has_first = {"is_first" in b for b in batches}
    assert len(has_first) == 1, "every batch or none marks its episode starts (is_first)"
    first = cat("is_first") if has_first.pop() else None  # (B, L): where h_t starts afresh
    K = cfg.burn_in
    burn_in, rest = slice(0, K), slice(K, None)

    def inputs(rows):  # W_e e(o_t), a_{t-1} and is_first of those rows
        return (nets.posterior_input(nets.standardize(obs[:, rows])), act[:, rows],
                None if first is None else first[:, rows])
    state = nets.rssm.initial(obs.shape[0], act.device)
    if K:
        with torch.no_grad():
            obs_in, a, f = inputs(burn_in)
            burn, _ = nets.rssm.observe(obs_in, a, state, f)
            state = type(burn)(*(x[:, -1] for x in burn))
    obs_in, a, f = inputs(rest)
    posts, priors = nets.rssm.observe(obs_in, a, state, f)
    return list(zip(_split(posts, sizes), _split(priors, sizes)))


def free_energy(nets, batch, cfg, with_reward, with_policy_prior=True, filtered=None):
    """Eq. (proposed_fe), Sec. 3.1, in its Sec. 3.3 form, at every step t after the burn-in:

        F_t = E_q[-ln p(o_t|u_t,h_t) - ln p(a_t|u_t,h_t)] + KL(q(u_t|h_t,o_t) || p(u_t|h_t))
              (+ E_q[-ln p(r_{t-1}|u_t,h_t)] on agent data)

    batch: obs (B, L, *obs_shape), action (B, L, A) with action[:, t] = a_{t-1}, reward (B, L)
    with reward[:, t] = r_{t-1} (replay.py). The first cfg.burn_in rows only recover h_t.
    filtered: this batch's (posts, priors) from filter_chunks, when it filtered several at once.
    Returns (loss, metrics, posterior states (B, L - burn_in, ...)).
    """
    obs, act, rew = batch["obs"], batch["action"], batch["reward"]
    B, L, A = act.shape  # batch, chunk length, action dims
    K = cfg.burn_in
    posts, priors = filtered or filter_chunks(nets, [batch], cfg)[0]
    feat = get_feat(posts)  # (B, T, stoch + deter), T = L - K
    T = L - K
    assert feat.shape[:2] == (B, T), (feat.shape, B, T)

    target = nets.standardize(obs[:, K:])  # what the encoder saw: scaled pixels or states
    obs_dims = len(nets.obs_shape)
    terms = {"obs": gaussian_nll(target, nets.decoder(feat), cfg.obs_std, obs_dims)}
    kl = gaussian_kl(posts.mean, posts.std, priors.mean, priors.std)  # (B, T)
    terms["kl"] = floor(kl, cfg.free_nats)
    if with_policy_prior:  # p(a_t|u_t,h_t) for t < T-1: a_t sits in row t+1
        terms["policy_prior"] = gaussian_nll(act[:, K + 1:], nets.prior_action(feat[:, :-1]),
                                             cfg.action_std)
    if with_reward:  # p(r_{t-1}|u_t,h_t): r_{t-1} sits in row t
        terms["reward"] = gaussian_nll(rew[:, K:, None], nets.reward_mean(feat)[..., None],
                                       cfg.reward_std)
    for k, v in terms.items():
        assert v.shape == ((B, T - 1) if k == "policy_prior" else (B, T)), (k, v.shape)
    means = {k: v.mean() for k, v in terms.items()}
    loss = weighted_sum(means, f_scales(cfg))
    metrics = {f"F/{k}": v.detach() for k, v in means.items()}
    metrics["F/kl_unfloored"] = kl.mean().detach()
    metrics["F"] = loss.detach()
    return loss, metrics, posts


# -- imagination under the policy posterior --------------------------------------------------
def imagine_step(nets, state, action=None):
    """a_t = mean of q_psi(a_t|u_t,h_t); h_{t+1} = f(h_t, u_t, a_t); u_{t+1} ~ p_theta(u|h_{t+1}).

    This is q(u_{t+1}) = E_{q(u_t) q_psi(a_t|.)}[p_theta(u_{t+1}|h_{t+1})] (Sec. 3.3), one sample.
    action: that mean, when the caller has computed it at `state` already.
    """
    action = nets.posterior_action(get_feat(state)) if action is None else action
    return action, nets.rssm.img_step(state, action)


def world_model(nets):
    """theta and phi modules: frozen while G is computed."""
    return (nets.rssm, nets.encoder, nets.decoder, nets.reward, nets.policy_prior)


def _policy_kl_term(nets, feat, cfg):
    """KL(q_psi(a_{t+1}|u_{t+1},h_{t+1}) || p_theta(a_{t+1}|.)), floored at cfg.policy_kl_floor.
    Returns (floored (N,), unfloored (N,), share of elements below the floor: no gradient,
    the mean of q_psi (N, A))."""
    mean_q = nets.posterior_action(feat)
    kl = policy_kl(mean_q, nets.prior_action(feat), cfg.action_std)
    below = (kl < cfg.policy_kl_floor).float().mean()
    return floor(kl, cfg.policy_kl_floor), kl, below, mean_q


@torch.no_grad()
def action_errors(nets, posts, batch, cfg, means=None):
    """A diagnostic, no gradient: teacher-forced mean squared error (per action dimension) of the
    policy prior's and the posterior's means against the recorded a_t, at the filtered posterior
    states (u_t, h_t) of `posts` (B, T, ...) where the agent acts; a_t sits in row t+1.
    means: (p_theta's, q_psi's) means at those states, (B * T, A), when the caller has them."""
    B, T = posts.deter.shape[:2]
    target = batch["action"][:, cfg.burn_in + 1:]
    mean_p, mean_q = means or filtered_action_means(nets, flatten_state(posts))
    mean_p, mean_q = (m.detach().reshape(B, T, -1)[:, :-1] for m in (mean_p, mean_q))
    assert mean_p.shape[:2] == target.shape[:2], (mean_p.shape, target.shape)
    return {"mse/prior": ((mean_p - target) ** 2).mean(),
            "mse/posterior": ((mean_q - target) ** 2).mean()}


def filtered_action_means(nets, start):
    """(mean of p_theta(a_t|u_t,h_t), no gradient; mean of q_psi(a_t|u_t,h_t)) at the filtered
    states `start` (N, ...), detached. f_il computes them once for the three that read them:
    G^IL's first imagined action, the policy KL at the filtered states and the action errors
    (the same values and gradients as each computing its own, tests/test_losses.py)."""
    feat = get_feat(start)
    with torch.no_grad():
        mean_p = nets.prior_action(feat)
    return mean_p, nets.posterior_action(feat)


def expected_free_energy_il(nets, start, cfg, action=None):
    """Eq. (imitationG), Sec. 3.1, in its Sec. 3.3 form:

        G^IL_{t+1} = E_{q(u_{t+1})}[ H[p(o_{t+1}|u_{t+1},h_{t+1})]
                                     + KL(q_psi(a_{t+1}|u_{t+1},h_{t+1}) || p_theta(a_{t+1}|.)) ]

    With a fixed-std observation likelihood the entropy is a constant: it is reported, and has
    no gradient. start: posterior State (N, ...), detached; action: q_psi's mean there, when
    the caller has it (filtered_action_means). Returns (G (N,), metrics).
    """
    assert not start.deter.requires_grad, "G must start from the detached posterior state"
    with frozen(*world_model(nets)):
        _, s1 = imagine_step(nets, start, action)
        f1 = get_feat(s1)
        dims = math.prod(nets.obs_shape)
        terms = {"entropy": torch.full_like(s1.deter[:, 0], gaussian_entropy(cfg.obs_std, dims))}
        terms["policy_kl"], raw_kl, below, _ = _policy_kl_term(nets, f1, cfg)
        g = weighted_sum(terms, g_weights(cfg))
    metrics = {f"G_IL/{k}": v.mean().detach() for k, v in terms.items()}
    metrics["G_IL/policy_kl_unfloored"] = raw_kl.mean().detach()
    metrics["G_IL/policy_kl_below_floor"] = below
    return g, metrics


def policy_kl_at_filtered(nets, start, cfg, means=None):
    """G^IL's policy term also at the filtered expert states, where q_psi acts (NOTES decision
    22; `--no-policy-kl-at-filtered` leaves it out, as eq. (imitationG), Sec. 3.3, does):

        KL(q_psi(a|u_t,h_t) || p_theta(a|u_t,h_t)),  u_t ~ q_phi(u_t|h_t,o_t),

    weighted like G's policy KL but *not floored*: Appendix A's 0.6 floor belongs to the paper's
    own policy KLs (at the imagined u_{t+1}); floored, this term sits at the floor from the first
    update and never acts (runs FC0, FC1, NOTES section 8). Eq. (imitationG) takes the KL only at
    the imagined u_{t+1}, so at the states where it acts q_psi is shaped only through the action's
    effect on the imagined next state. Moves psi only. start: filtered States (N, ...), detached;
    means: filtered_action_means(nets, start), when the caller has them. Returns ((N,), metrics)."""
    assert not start.deter.requires_grad, "the filtered states enter detached"
    mean_p, mean_q = means or filtered_action_means(nets, start)
    assert not mean_p.requires_grad, "the policy prior's mean enters without gradient"
    kl = policy_kl(mean_q, mean_p, cfg.action_std)
    below = (kl < cfg.policy_kl_floor).float().mean()
    g = g_weights(cfg)["policy_kl"] * kl
    return g, {"G_IL/policy_kl_filtered": kl.mean().detach(),
               "G_IL/policy_kl_filtered_below_floor": below}


def expected_free_energy_rl(nets, start, cfg):
    """Eq. (rlG), Sec. 3.1, in its Sec. 3.3 form:

        G^RL_{t+1} = E_{q(o_{t+1})}[-KL(q_phi(u_{t+1}|h_{t+1},o^_{t+1}) || q(u_{t+1})) - r^_t]
                     + E_{q(u_{t+1})}[KL(q_psi(a_{t+1}|.) || p_theta(a_{t+1}|.))]

    o^_{t+1}: the decoder's mean at (u_{t+1}, h_{t+1}) stands for a draw of q(o_{t+1}); it is
    encoded again for the state posterior, so the epistemic term is real. r^_t is the reward
    likelihood's mean at (u_{t+1}, h_{t+1}). Also returns gamma*V_targ(u_{t+2}) with u_{t+2} from
    one more imagined step, and the imagined state at t+1 for the value loss. The paper writes
    gamma*V_targ inside G^RL and again in F_RL and L; it is counted once, here, kept apart.
    Returns (G (N,), gamma*V_targ(u_{t+2}) (N,), s_{t+1}, metrics).
    """
    assert not start.deter.requires_grad, "G must start from the detached posterior state"
    with frozen(*world_model(nets)):
        _, s1 = imagine_step(nets, start)
        f1 = get_feat(s1)
        o_hat = nets.decoder(f1)
        q_post = nets.rssm.posterior(s1.deter, nets.posterior_input(o_hat))  # W_e e(o^_{t+1})
        terms = {"epistemic": gaussian_kl(q_post.mean, q_post.std, s1.mean, s1.std),
                 "reward": nets.reward_mean(f1)}
        terms["policy_kl"], raw_kl, below, a1 = _policy_kl_term(nets, f1, cfg)
        g = weighted_sum(terms, g_weights(cfg))
        _, s2 = imagine_step(nets, s1, a1)  # a_{t+1}: q_psi's mean at s_{t+1}, computed above
        v_next = cfg.gamma * nets.value_of(s2.stoch, target=True)  # gamma V_omega_targ(u_{t+2})
    metrics = {f"G_RL/{k}": v.mean().detach() for k, v in terms.items()}
    metrics["G_RL/policy_kl_unfloored"] = raw_kl.mean().detach()
    metrics["G_RL/policy_kl_below_floor"] = below
    metrics["G_RL/gamma_V_targ"] = v_next.mean().detach()
    return g, v_next, s1, metrics


def value_loss(nets, g, v_next, s1):
    """Eq. (value_loss), Sec. 3.3: L = (G^RL_{t+1} + gamma V_targ(u_{t+2}) - V_omega(u_{t+1}))^2,
    the target held constant and u_{t+1} detached, so L updates omega only."""
    target = (g + v_next).detach()
    v = nets.value_of(s1.stoch.detach())
    loss = ((target - v) ** 2).mean()
    return loss, {"L": loss.detach(), "V": v.mean().detach()}


# -- the objectives ---------------------------------------------------------------------------
def f_il(nets, batch, cfg, filtered=None):
    """Eq. (fil), Sec. 3.3: F_IL = F_t + G^IL_{t+1}, on expert data (no reward term)."""
    f, metrics, posts = free_energy(nets, batch, cfg, with_reward=False, filtered=filtered)
    start = flatten_state(_detach(posts))
    means = filtered_action_means(nets, start)  # one product each, read by the three below
    g, m = expected_free_energy_il(nets, start, cfg, action=means[1])
    if cfg.policy_kl_at_filtered:
        g_filtered, m_filtered = policy_kl_at_filtered(nets, start, cfg, means)
        g, m = g + g_filtered, {**m, **m_filtered}
    loss = f + g.mean()
    errors = action_errors(nets, posts, batch, cfg, means)
    return loss, {**metrics, **m, **errors, "F_IL": loss.detach()}


def f_rl(nets, batch, cfg, with_policy_prior=True, filtered=None):
    """Eq. (frl) and (value_loss), Sec. 3.3, on agent data:
    F_RL = F_t + G^RL_{t+1} + gamma V_targ(u_{t+2}); returns (F_RL, L, metrics)."""
    f, metrics, posts = free_energy(nets, batch, cfg, with_reward=True,
                                    with_policy_prior=with_policy_prior, filtered=filtered)
    g, v_next, s1, m = expected_free_energy_rl(nets, flatten_state(_detach(posts)), cfg)
    loss = f + (g + v_next).mean()
    lv, mv = value_loss(nets, g, v_next, s1)
    return loss, lv, {**metrics, **m, **mv, "F_RL": loss.detach()}


def _split(state, sizes):
    """A State of (sum(sizes), ...) -> one State per size, along the batch dim."""
    return [type(state)(*parts) for parts in zip(*(x.split(sizes) for x in state))]


def _detach(state):
    return type(state)(*(x.detach() for x in state))
