import math

import pytest
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

import losses
from fenet import FENet
from helpers import assert_same_gradients, random_batch, tiny_cfg
from rssm import Networks, State, get_feat


# -- Gaussian algebra against torch.distributions ------------------------------------------
def test_gaussian_kl_matches_torch_distributions():
    g = torch.Generator().manual_seed(0)
    mq, mp = torch.randn(4, 7, generator=g), torch.randn(4, 7, generator=g)
    sq, sp = torch.rand(4, 7, generator=g) + 0.1, torch.rand(4, 7, generator=g) + 0.1
    expected = kl_divergence(Normal(mq, sq), Normal(mp, sp)).sum(-1)
    torch.testing.assert_close(losses.gaussian_kl(mq, sq, mp, sp), expected)


def test_gaussian_nll_and_entropy_match_torch_distributions():
    x, m = torch.randn(3, 2, 4), torch.randn(3, 2, 4)
    torch.testing.assert_close(losses.gaussian_nll(x, m, 0.7, event_dims=2),
                               -Normal(m, 0.7).log_prob(x).sum((-1, -2)))  # the fused path
    std = torch.tensor([0.7, 1.3, 0.2, 2.0])
    torch.testing.assert_close(losses.gaussian_nll(x, m, std, event_dims=2),  # the general one
                               -Normal(m, std).log_prob(x).sum((-1, -2)))
    m.requires_grad_()
    fused = torch.autograd.grad(losses.gaussian_nll(x, m, 0.7, 2).sum(), m)[0]
    plain = torch.autograd.grad(-Normal(m, 0.7).log_prob(x).sum(), m)[0]
    torch.testing.assert_close(fused, plain)
    assert losses.gaussian_nll(x[:, :1], m, 0.7).shape == (3, 2)  # broadcast: the general path
    assert losses.gaussian_entropy(0.7, 12) == pytest.approx(
        float(Normal(0.0, 0.7).entropy()) * 12)


def test_policy_kl_is_kl_of_fixed_std_gaussians():
    mq, mp = torch.randn(5, 3), torch.randn(5, 3)
    expected = kl_divergence(Normal(mq, 0.5), Normal(mp, 0.5)).sum(-1)
    torch.testing.assert_close(losses.policy_kl(mq, mp, 0.5), expected)
    torch.testing.assert_close(losses.policy_kl(mq, mp, 1.0),
                               ((mq - mp) ** 2).sum(-1) / 2)  # ||mu_q - mu_p||^2 / 2 sigma^2


def test_floor_gradient_zero_below_and_one_above():
    kl = torch.tensor([1.0, 2.9, 3.5, 10.0], requires_grad=True)
    out = losses.floor(kl, 3.0)
    out.sum().backward()
    assert out.tolist() == [3.0, 3.0, 3.5, 10.0]
    assert kl.grad.tolist() == [0.0, 0.0, 1.0, 1.0]  # per element, not after the mean


def test_weighted_sum_requires_a_scale_per_term():
    assert losses.weighted_sum({"a": 2.0, "b": 3.0}, {"a": 10.0, "b": 1.0}) == 23.0
    with pytest.raises(AssertionError, match="without a scale"):
        losses.weighted_sum({"c": 1.0}, {"a": 1.0})


# -- the terms of F ----------------------------------------------------------------------
def grads(nets, loss):
    nets.zero_grad(set_to_none=True)
    loss.backward()
    out = {}
    for name, params in nets.param_groups().items():
        out[name] = sum(float(p.grad.abs().sum()) for p in params if p.grad is not None)
    return out


@pytest.mark.parametrize("obs_shape", [(5,), (64, 64, 3)])
def test_free_energy_terms_shapes_and_metrics(obs_shape):
    cfg = tiny_cfg()
    nets = Networks(cfg, obs_shape, 2)
    loss, m, posts = losses.free_energy(nets, random_batch(obs_shape), cfg, with_reward=True)
    assert loss.shape == () and posts.deter.shape == (3, 8 - cfg.burn_in, cfg.deter_size)
    expected = (m["F/obs"] + m["F/kl"] + cfg.reward_scale * m["F/reward"]
                + cfg.policy_prior_scale * m["F/policy_prior"])
    torch.testing.assert_close(loss.detach(), expected)
    assert m["F/kl"] >= cfg.free_nats  # floored


def test_free_energy_by_torch_distributions():
    """Eq. (proposed_fe), Sec. 3.1/3.3, recomputed from torch.distributions at the same filtered
    states: each term the mean over batch and time of its per-step value, a_t explained at
    (u_t, h_t) one row before it sits, r_{t-1} at the row it sits in, free nats per element."""
    cfg = tiny_cfg(free_nats=0.25)  # the KLs of these weights lie around 0.25: some floored
    torch.manual_seed(0)
    nets = Networks(cfg, (5,), 2)
    b = random_batch((5,))
    torch.manual_seed(1)
    (posts, priors), = losses.filter_chunks(nets, [b], cfg)
    torch.manual_seed(1)
    loss, m, _ = losses.free_energy(nets, b, cfg, with_reward=True)
    K, feat = cfg.burn_in, get_feat(posts)  # (3, 6, 20): [u_t, h_t]

    def nll(x, mean, std):
        return -Normal(mean, std).log_prob(x)
    obs = nll(nets.standardize(b["obs"][:, K:]), nets.decoder(feat), cfg.obs_std).sum(-1)
    kl = kl_divergence(Normal(posts.mean, posts.std), Normal(priors.mean, priors.std)).sum(-1)
    assert (kl < 0.25).any() and (kl > 0.25).any()
    prior = nll(b["action"][:, K + 1:], nets.prior_action(feat[:, :-1]), cfg.action_std).sum(-1)
    reward = nll(b["reward"][:, K:], nets.reward_mean(feat), cfg.reward_std)
    want = {"F/obs": obs.mean(), "F/kl": kl.clamp(min=0.25).mean(),
            "F/policy_prior": prior.mean(), "F/reward": reward.mean(), "F/kl_unfloored": kl.mean()}
    for k, v in want.items():
        torch.testing.assert_close(m[k], v.detach(), msg=k)
    total = (want["F/obs"] + want["F/kl"] + cfg.reward_scale * want["F/reward"]
             + cfg.policy_prior_scale * want["F/policy_prior"])
    torch.testing.assert_close(loss, total)


@pytest.mark.parametrize("scale,head", [("reward_scale", "reward"),
                                        ("policy_prior_scale", "policy_prior")])
def test_doubling_a_loss_scale_doubles_its_gradient(scale, head):
    """Each head gets gradient from its own term of F only, so its gradient scales linearly."""
    out = []
    for factor in (1, 2):
        cfg = tiny_cfg(**{scale: getattr(tiny_cfg(), scale) * factor})
        torch.manual_seed(0)
        nets = Networks(cfg, (5,), 2)
        loss, _, _ = losses.free_energy(nets, random_batch((5,)), cfg, with_reward=True)
        loss.backward()
        out.append(torch.cat([p.grad.flatten() for p in getattr(nets, head).parameters()]))
    torch.testing.assert_close(out[1], 2 * out[0])


def test_burn_in_rows_carry_no_loss():
    cfg = tiny_cfg()
    nets = Networks(cfg, (5,), 2)
    b = random_batch((5,))
    torch.manual_seed(1)
    _, m1, _ = losses.free_energy(nets, b, cfg, with_reward=True)
    b["reward"][:, :cfg.burn_in] += 100.0  # r in burn-in rows: no loss
    torch.manual_seed(1)
    _, m2, _ = losses.free_energy(nets, b, cfg, with_reward=True)
    assert m1["F/reward"] == m2["F/reward"]
    b["reward"][:, cfg.burn_in] += 1.0  # the first row after burn-in carries r_{t-1}
    torch.manual_seed(1)
    _, m3, _ = losses.free_energy(nets, b, cfg, with_reward=True)
    assert m3["F/reward"] != m1["F/reward"]


def test_burn_in_recovers_h_t_as_one_unroll_of_the_whole_chunk(monkeypatch):
    """The burn-in rows run without gradient and hand their last state on: the states after
    them equal the rows K: of one unroll of the whole chunk, episode starts (is_first) in the
    burn-in rows and after them included, and their gradient that of an unroll of rows K:
    from that unroll's state at row K-1, detached."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # no noise: comparable
    cfg = tiny_cfg(burn_in=3)  # 3, not 2: row -1 of the burn-in is not row 1
    torch.manual_seed(0)
    nets = Networks(cfg, (5,), 2)
    b = random_batch((5,))
    b["is_first"] = torch.zeros(3, 8, dtype=torch.bool)
    b["is_first"][0, 1] = b["is_first"][2, 5] = True  # a start in the burn-in, one after it
    obs_in, act = nets.posterior_input(nets.standardize(b["obs"])), b["action"]
    (posts, _), = losses.filter_chunks(nets, [b], cfg)
    whole, _ = nets.rssm.observe(obs_in, act, is_first=b["is_first"])
    for x, y in zip(posts, whole):
        torch.testing.assert_close(x, y[:, 3:])
    unmarked, _ = nets.rssm.observe(obs_in, act)
    for row in (0, 2):  # each start changes what follows it
        assert not torch.allclose(unmarked.deter[row, 5:], whole.deter[row, 5:])
    handed = State(*(x[:, 2].detach() for x in whole))
    rest, _ = nets.rssm.observe(obs_in[:, 3:], act[:, 3:], handed, b["is_first"][:, 3:])
    assert_same_gradients(posts.deter.sum(), rest.deter.sum(),
                          [p for p in nets.parameters() if p.requires_grad])


# -- gradient routing --------------------------------------------------------------------
@pytest.mark.parametrize("obs_shape", [(5,), (64, 64, 3)])
def test_each_loss_updates_exactly_its_parameter_groups(obs_shape):
    cfg = tiny_cfg(policy_kl_floor=0.0)  # so G's policy KL carries gradient
    torch.manual_seed(0)
    nets = Networks(cfg, obs_shape, 2)
    batch = random_batch(obs_shape)

    f, _, posts = losses.free_energy(nets, batch, cfg, with_reward=True)
    start = losses.flatten_state(losses._detach(posts))
    g = grads(nets, f)
    assert g["theta"] > 0 and g["phi"] > 0 and g["psi"] == 0 and g["omega"] == 0

    gil, _ = losses.expected_free_energy_il(nets, start, cfg)
    g = grads(nets, gil.mean())
    assert g["psi"] > 0 and g["theta"] == g["phi"] == g["omega"] == 0

    grl, v_next, s1, _ = losses.expected_free_energy_rl(nets, start, cfg)
    g = grads(nets, (grl + v_next).mean())
    assert g["psi"] > 0 and g["theta"] == g["phi"] == g["omega"] == 0

    grl, v_next, s1, _ = losses.expected_free_energy_rl(nets, start, cfg)
    lv, _ = losses.value_loss(nets, grl, v_next, s1)
    g = grads(nets, lv)
    assert g["omega"] > 0 and g["theta"] == g["phi"] == g["psi"] == 0
    # frozen() restored every flag
    assert all(p.requires_grad for ps in nets.param_groups().values() for p in ps)
    assert not any(p.requires_grad for p in nets.value_target.parameters())


def test_update_never_trains_the_target_network():
    cfg = tiny_cfg(target_rate=0.0)
    agent = FENet(cfg, (5,), 2)
    before = [p.clone() for p in agent.nets.value_target.parameters()]
    agent.update(random_batch((5,)), random_batch((5,), seed=1), {"expert", "agent"})
    assert all(torch.equal(a, b) for a, b in zip(before, agent.nets.value_target.parameters()))
    assert all(p.grad is None for p in agent.nets.value_target.parameters())


# -- G on a mock model with hand-computed values (as planet's test_overshooting) ----------
class Fn(nn.Module):
    def __init__(self, fn):
        super().__init__()
        self.fn = fn

    def forward(self, x):
        return self.fn(x)


class MockRSSM(nn.Module):
    """h' = h + a, p(u'|h') = N(h', 1) with u' = its mean; q(u|h, e) = N(e, 0.5)."""

    def img_step(self, prev, action):
        deter = prev.deter + action
        return State(deter, torch.ones_like(deter), deter, deter)

    def posterior(self, deter, obs_in):
        return State(obs_in, torch.full_like(obs_in, 0.5), obs_in, deter)


class MockNets(nn.Module):
    obs_shape = (2,)

    def __init__(self):
        super().__init__()
        self.rssm = MockRSSM()
        self.decoder = Fn(lambda f: f)            # o^ = [u, h]
        self.encoder = Fn(lambda o: o[..., :1])   # e(o) = u, and W_e = 1
        self.reward = Fn(lambda f: f.sum(-1))
        self.policy_prior = Fn(lambda f: torch.zeros_like(f[..., :1]))

    def posterior_input(self, obs):
        return self.encoder(obs)                   # W_e e(o) = u

    def posterior_action(self, feat):
        return 0.5 * feat[..., 1:]                 # mu_q = h / 2

    def prior_action(self, feat):
        return self.policy_prior(feat)             # mu_p = 0

    def reward_mean(self, feat):
        return self.reward(feat)                   # r^ = u + h

    def value_of(self, stoch, target=False):
        return 2 * stoch.squeeze(-1)               # V(u) = 2u


def mock_cfg(**kw):
    """The mock's hand-computed values take sigma_a = 1:
    KL(q_psi||p_theta) = ||mu_q - mu_p||^2 / 2."""
    return tiny_cfg(action_std=1.0, **kw)


def mock_start():
    one = torch.ones(1, 1)
    return State(one, one, one, 2 * one)  # u_t = 1, h_t = 2


def test_expected_free_energy_rl_by_hand():
    cfg = mock_cfg(gamma=0.99, policy_kl_floor=0.6)
    g, v_next, s1, m = losses.expected_free_energy_rl(MockNets(), mock_start(), cfg)
    # a_t = h/2 = 1 -> h_{t+1} = 3, u_{t+1} = 3; o^ = [3, 3]; q_phi = N(3, .5) vs q(u) = N(3, 1)
    epistemic = math.log(1 / 0.5) + 0.25 / 2 - 0.5
    reward = 3 + 3
    policy_kl = 1.5 ** 2 / 2  # mu_q = 1.5, mu_p = 0, sigma = 1: 1.125 > 0.6
    assert float(g) == pytest.approx(-epistemic - reward + policy_kl)
    # a_{t+1} = 1.5 -> h_{t+2} = u_{t+2} = 4.5; gamma V_targ = 0.99 * 9
    assert float(v_next) == pytest.approx(0.99 * 9.0)
    assert float(m["G_RL/epistemic"]) == pytest.approx(epistemic)
    lv, _ = losses.value_loss(MockNets(), g, v_next, s1)  # V(u_{t+1}) = 6
    assert float(lv) == pytest.approx((-epistemic - reward + policy_kl + 0.99 * 9 - 6) ** 2)


def test_expected_free_energy_il_by_hand_and_policy_floor():
    cfg = mock_cfg(policy_kl_floor=0.6)
    g, m = losses.expected_free_energy_il(MockNets(), mock_start(), cfg)
    entropy = 2 * 0.5 * math.log(2 * math.pi * math.e)  # H[N(., I_2)], a constant
    assert float(g) == pytest.approx(entropy + 1.125)
    cfg = mock_cfg(policy_kl_floor=2.0)  # the floor takes over below 2
    g, _ = losses.expected_free_energy_il(MockNets(), mock_start(), cfg)
    assert float(g) == pytest.approx(entropy + 2.0)
    cfg = tiny_cfg(policy_kl_floor=0.6)  # the default sigma_a = 0.3: KL = 1.5^2 / (2 * 0.09)
    g, _ = losses.expected_free_energy_il(MockNets(), mock_start(), cfg)
    assert cfg.action_std == 0.3 and float(g) == pytest.approx(entropy + 12.5)


def test_g_term_weights_apply():
    cfg = mock_cfg(epistemic_weight=0.0, g_reward_weight=2.0, policy_kl_weight=0.0)
    g, _, _, _ = losses.expected_free_energy_rl(MockNets(), mock_start(), cfg)
    assert float(g) == pytest.approx(-12.0)


def test_deterministic_with_fixed_seed():
    out = []
    for _ in range(2):
        torch.manual_seed(3)
        agent = FENet(tiny_cfg(), (5,), 2)
        out.append(agent.update(random_batch((5,)), random_batch((5,), seed=1),
                                {"expert", "agent"}))
    assert out[0] == out[1]


def test_policy_kl_share_below_floor_by_hand():
    # mu_q = h/2 = 1.5 at h_{t+1} = 3 (mock), mu_p = 0: KL = 1.125 per element
    start = State(*(torch.tensor([[1.0], [1.0]]),) * 2, torch.ones(2, 1),
                  torch.tensor([[2.0], [0.0]]))  # h_t = 2 -> KL 1.125; h_t = 0 -> KL 0
    _, m = losses.expected_free_energy_il(MockNets(), start, mock_cfg(policy_kl_floor=0.6))
    assert float(m["G_IL/policy_kl_below_floor"]) == pytest.approx(0.5)
    *_, m = losses.expected_free_energy_rl(MockNets(), start, mock_cfg(policy_kl_floor=2.0))
    assert float(m["G_RL/policy_kl_below_floor"]) == pytest.approx(1.0)
    # at the filtered states themselves: mu_q = h/2 = 1 -> KL 0.5; h = 0 -> KL 0
    _, m = losses.policy_kl_at_filtered(MockNets(), start, mock_cfg(policy_kl_floor=0.25))
    assert float(m["G_IL/policy_kl_filtered_below_floor"]) == pytest.approx(0.5)
    assert float(m["G_IL/policy_kl_filtered"]) == pytest.approx(0.25)


def test_g_metrics_and_the_value_loss_are_means_over_the_states_by_hand():
    # two start states (u, h) = (1, 2) and (1, 0) on the mock; per state, as in
    # test_expected_free_energy_rl_by_hand: a_t = h/2, h_{t+1} = u_{t+1} = 1.5 h, o^ = [u, h]
    # encoded to e = u, so the epistemic KL(N(u, .5) || N(u, 1)) is the same for both
    start = State(*(torch.tensor([[1.0], [1.0]]),) * 2, torch.ones(2, 1),
                  torch.tensor([[2.0], [0.0]]))
    cfg = mock_cfg(gamma=0.99, policy_kl_floor=0.0)
    epistemic = math.log(2) + 0.125 - 0.5
    h1 = torch.tensor([3.0, 0.0])
    kl = (h1 / 2) ** 2 / 2  # mu_q = h/2, mu_p = 0, sigma = 1
    reward = 2 * h1  # r^ = u + h
    v_next = 0.99 * 2 * (1.5 * h1)  # u_{t+2} = h_{t+1} + a_{t+1} = 1.5 h_{t+1}, V = 2u
    _, m = losses.expected_free_energy_il(MockNets(), start, cfg)
    assert float(m["G_IL/policy_kl"]) == float(m["G_IL/policy_kl_unfloored"]) == float(kl.mean())
    g, v, s1, m = losses.expected_free_energy_rl(MockNets(), start, cfg)
    want = {"epistemic": epistemic, "reward": reward.mean(), "policy_kl": kl.mean(),
            "policy_kl_unfloored": kl.mean(), "gamma_V_targ": v_next.mean()}
    for k, x in want.items():
        assert float(m[f"G_RL/{k}"]) == pytest.approx(float(x)), k
    target = -epistemic - reward + kl + v_next
    lv, mv = losses.value_loss(MockNets(), g, v, s1)  # V(u_{t+1}) = 2 u_{t+1} = 2 h_{t+1}
    assert float(lv) == pytest.approx(float(((target - 2 * h1) ** 2).mean()))
    assert float(mv["V"]) == pytest.approx(float((2 * h1).mean()))


def test_f_rl_is_f_plus_g_rl_plus_the_discounted_target_value():
    """Eq. (frl), Sec. 3.3: F_RL = F_t + G^RL_{t+1} + gamma V_targ(u_{t+2}), each part as the
    functions above compute it alone, in value and in every parameter's gradient; and the value
    loss of Eq. (value_loss) beside it."""
    cfg = tiny_cfg(policy_kl_floor=0.0)
    torch.manual_seed(0)
    nets, batch = Networks(cfg, (5,), 2), random_batch((5,))
    torch.manual_seed(1)
    loss, lv, m = losses.f_rl(nets, batch, cfg)
    torch.manual_seed(1)
    f, _, posts = losses.free_energy(nets, batch, cfg, with_reward=True)
    g, v_next, s1, _ = losses.expected_free_energy_rl(nets, losses.flatten_state(
        losses._detach(posts)), cfg)
    plain, lv_plain = f + g.mean() + v_next.mean(), losses.value_loss(nets, g, v_next, s1)[0]
    torch.testing.assert_close(loss, plain)
    torch.testing.assert_close(lv, lv_plain)
    torch.testing.assert_close(m["F_RL"], plain.detach())
    assert min(abs(float(x.mean().detach())) for x in (g, v_next)) > 1e-3  # both count
    assert_same_gradients(loss + lv, plain + lv_plain,
                          [p for p in nets.parameters() if p.requires_grad])


def test_action_errors_at_filtered_states_by_hand():
    # posts over T = 3 rows (burn-in 1 of L = 4): h = [2, 4, 6]; mu_q = h/2, here mu_p = h/4
    cfg = mock_cfg(burn_in=1, chunk_length=4)
    h = torch.tensor([2.0, 4.0, 6.0]).reshape(1, 3, 1)
    posts = State(h, h, torch.zeros_like(h), h)
    actions = torch.tensor([9.0, 9.0, 1.0, 1.0]).reshape(1, 4, 1)  # a_t in row t+1
    nets = MockNets()
    nets.policy_prior = Fn(lambda f: 0.25 * f[..., 1:])
    m = losses.action_errors(nets, posts, {"action": actions}, cfg)
    # a_1 = 1 at h = 2 and a_2 = 1 at h = 4 (the last filtered row has no recorded a_t)
    assert float(m["mse/prior"]) == pytest.approx(((0.5 - 1) ** 2 + (1 - 1) ** 2) / 2)
    assert float(m["mse/posterior"]) == pytest.approx(((1 - 1) ** 2 + (2 - 1) ** 2) / 2)


def test_f_il_logs_action_errors_and_floor_share():
    agent = FENet(tiny_cfg(), (5,), 2)
    m = agent.update(random_batch((5,)), None, {"expert"})
    for k in ("expert/mse/prior", "expert/mse/posterior", "expert/G_IL/policy_kl_below_floor"):
        assert k in m and math.isfinite(m[k])


def test_scales_in_g_multiply_reward_and_policy_kl():
    # mock: epistemic = ln 2 + 1/8 - 1/2, r^ = 6, KL = 1.125 (test_expected_free_energy_rl_by_hand)
    epistemic = math.log(2) + 0.125 - 0.5
    cfg = mock_cfg(scales_in_g=True, reward_scale=100.0, policy_prior_scale=10.0)
    g, *_ = losses.expected_free_energy_rl(MockNets(), mock_start(), cfg)
    assert float(g) == pytest.approx(-epistemic - 100 * 6 + 10 * 1.125)
    g, _ = losses.expected_free_energy_il(MockNets(), mock_start(), cfg)
    assert float(g) == pytest.approx(2 * 0.5 * math.log(2 * math.pi * math.e) + 10 * 1.125)


@pytest.mark.parametrize("on_agent", [False, True])
def test_policy_prior_fitted_on_agent_data_only_when_asked(on_agent):
    """Default: p_theta(a_t|u_t,h_t) explains the experts only (Sec. 3.1); F_RL leaves it alone."""
    agent = FENet(tiny_cfg(prior_on_agent_data=on_agent), (5,), 2)
    loss, _, m = losses.f_rl(agent.nets, random_batch((5,)), agent.cfg,
                             with_policy_prior=agent.cfg.prior_on_agent_data)
    loss.backward()
    grad = sum(float(p.grad.abs().sum()) for p in agent.nets.policy_prior.parameters()
               if p.grad is not None)
    assert ("F/policy_prior" in m) == on_agent
    assert (grad > 0) == on_agent  # G's KL reaches the prior head only as a frozen module


@pytest.mark.parametrize("agent_cls", ["fenet", "planet"])
def test_one_unroll_of_both_batches_equals_filtering_each_alone(agent_cls, monkeypatch):
    # FENet.losses (and PlaNet's) filter D_E and D_A chunks side by side in one RSSM unroll;
    # rows never mix, so every loss term and gradient equals the plain path: each batch alone.
    from baselines import BaselineConfig, PlaNetAgent
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # no noise: comparable
    cfg = tiny_cfg() if agent_cls == "fenet" else BaselineConfig(tiny=True, obs="state").resolved()
    agent = (FENet if agent_cls == "fenet" else PlaNetAgent)(cfg, (5,), 2)
    e, a = random_batch((5,)), random_batch((5,), B=2, seed=1)
    e["is_first"], a["is_first"] = torch.zeros(3, 8, dtype=torch.bool), torch.zeros(2, 8).bool()
    e["is_first"][0, 5] = a["is_first"][1, 3] = True
    params = [p for p in agent.nets.parameters() if p.requires_grad]
    joint, m_joint = agent.losses(e, a, {"expert", "agent"})
    separate = (agent.losses(e, a, {"expert"}), agent.losses(e, a, {"agent"}))
    m_sep = {**separate[0][1], **separate[1][1]}
    m_sep.pop("loss", None)
    for k, v in m_sep.items():
        assert torch.allclose(m_joint[k], v, atol=1e-5), k
    assert torch.allclose(joint, separate[0][0] + separate[1][0], atol=1e-5)
    # allclose's tolerance, as the metrics above: |a - b| <= 1e-5 + 1e-5 |b|
    assert_same_gradients(joint, separate[0][0] + separate[1][0], params, rtol=1e-5, atol=1e-5)


def test_policy_kl_at_filtered_states_by_hand_and_it_moves_psi_only():
    # mock at the filtered (u, h) = (1, 2): mu_q = h/2 = 1, mu_p = 0, sigma_a = 1: KL = 1/2
    g, m = losses.policy_kl_at_filtered(MockNets(), mock_start(), mock_cfg(policy_kl_floor=0.0))
    assert float(g) == pytest.approx(0.5) and float(m["G_IL/policy_kl_filtered"]) == 0.5
    # not floored: Appendix A's floor is for the paper's policy KLs; the share below it is logged
    g, m = losses.policy_kl_at_filtered(MockNets(), mock_start(), mock_cfg(policy_kl_floor=0.6))
    assert float(g) == pytest.approx(0.5) and float(m["G_IL/policy_kl_filtered_below_floor"]) == 1
    g, _ = losses.policy_kl_at_filtered(MockNets(), mock_start(),
                                        mock_cfg(policy_kl_floor=0.0, policy_kl_weight=3.0))
    assert float(g) == pytest.approx(1.5)
    cfg = tiny_cfg(policy_kl_floor=0.0)
    torch.manual_seed(0)
    nets = Networks(cfg, (5,), 2)
    _, _, posts = losses.free_energy(nets, random_batch((5,)), cfg, with_reward=False)
    start = losses.flatten_state(losses._detach(posts))
    g, _ = losses.policy_kl_at_filtered(nets, start, cfg)
    assert g.shape == (start.deter.shape[0],)
    got = grads(nets, g.mean())
    assert got["psi"] > 0 and got["theta"] == got["phi"] == got["omega"] == 0


def test_f_il_shares_the_filtered_action_means_as_the_plain_path_would_compute_them():
    # f_il computes q_psi's and p_theta's means at the filtered states once, for G^IL's first
    # action, the filtered policy KL and the action errors; the plain path lets each compute its
    # own: the same loss, metrics and gradient of every parameter
    cfg = tiny_cfg(policy_kl_floor=0.0)
    torch.manual_seed(0)
    nets = Networks(cfg, (5,), 2)
    batch = random_batch((5,))
    params = [p for p in nets.parameters() if p.requires_grad]
    torch.manual_seed(1)
    fast, m_fast = losses.f_il(nets, batch, cfg)
    torch.manual_seed(1)
    f, _, posts = losses.free_energy(nets, batch, cfg, with_reward=False)
    start = losses.flatten_state(losses._detach(posts))
    g, _ = losses.expected_free_energy_il(nets, start, cfg)
    g_filtered, _ = losses.policy_kl_at_filtered(nets, start, cfg)
    plain = f + (g + g_filtered).mean()
    errors = losses.action_errors(nets, posts, batch, cfg)
    torch.testing.assert_close(fast, plain)
    for k, v in errors.items():
        torch.testing.assert_close(m_fast[k], v)
    assert_same_gradients(fast, plain, params)
    assert float(errors["mse/posterior"]) > 0


def test_f_il_adds_the_filtered_policy_kl_only_when_asked():
    torch.manual_seed(0)
    nets = Networks(tiny_cfg(), (5,), 2)
    batch = random_batch((5,))
    out = {}
    for on in (False, True):
        torch.manual_seed(1)
        out[on] = losses.f_il(nets, batch, tiny_cfg(policy_kl_floor=0.0,
                                                    policy_kl_at_filtered=on))
    assert "G_IL/policy_kl_filtered" not in out[False][1]
    added = float((out[True][0] - out[False][0]).detach())
    assert added == pytest.approx(float(out[True][1]["G_IL/policy_kl_filtered"]), rel=1e-5)
