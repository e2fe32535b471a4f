"""The FENet agent (fenet.py): its loss composition, acting and exploration."""
import numpy as np
import pytest
import torch

import fenet
import losses
from fenet import FENet
from helpers import random_batch, tiny_cfg
from rssm import get_feat


def test_explore_adds_appendix_a_noise_and_clips_to_the_action_box():
    a = torch.tensor([[0.2, -0.9, 0.95]])
    got = fenet.explore(a, 0.3, np.random.default_rng(0))
    noise = np.random.default_rng(0).normal(0.0, 0.3, 3)
    torch.testing.assert_close(got, (a + torch.tensor(noise, dtype=a.dtype)).clamp(-1, 1))
    rng = np.random.default_rng(0)
    torch.testing.assert_close(fenet.explore(torch.tensor([[1.5, -2.0]]), 0.0, rng),
                               torch.tensor([[1.0, -1.0]]))  # no noise: clipped only
    assert rng.random() == np.random.default_rng(0).random()  # and no draw taken
    many = fenet.explore(torch.zeros(1, 20000), 0.3, np.random.default_rng(1))
    assert abs(float(many.mean())) < 0.01 and float(many.std()) == pytest.approx(0.3, rel=0.02)
    assert float(many.abs().max()) <= 1.0


@pytest.mark.parametrize("mode,prior_on_agent,policies", [
    ("imitation_rl", False, ("posterior", "prior")),
    ("imitation_only", False, ("posterior", "prior")),
    ("imitation_pretrained_rl", False, ("posterior", "prior")),
    ("rl_only", False, ("posterior",)),  # no prior fitted to any data: nothing to test
    ("rl_only", True, ("posterior", "prior")),
])
def test_the_test_policies_of_each_mode(mode, prior_on_agent, policies):
    assert fenet.test_policies(tiny_cfg(mode=mode, prior_on_agent_data=prior_on_agent)) == \
        policies


def test_acting_filters_online_as_the_losses_filter_a_chunk(monkeypatch):
    """Agent.filter, one observation at a time with the action the agent took, gives the states
    RSSM.observe gives the whole episode (a_{-1} = 0), and act returns q_psi's mean there
    without exploration, p_theta's with policy="prior"."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # no noise: comparable
    torch.manual_seed(0)
    agent = FENet(tiny_cfg(), (5,), 2)
    nets = agent.nets
    obs = np.random.default_rng(0).normal(size=(6, 5)).astype(np.float32)
    agent.reset()
    taken = [agent.act(o, explore_=False) for o in obs]
    prev = torch.as_tensor(np.stack([np.zeros(2, np.float32)] + taken[:-1]))[None]  # a_{t-1}
    with torch.no_grad():
        posts, _ = nets.rssm.observe(nets.posterior_input(nets.standardize(
            torch.as_tensor(obs)[None])), prev)
        feat = get_feat(posts)[0]
        torch.testing.assert_close(torch.as_tensor(np.stack(taken)), nets.posterior_action(feat))
    torch.testing.assert_close(agent._state.deter[0], posts.deter[0, -1])
    agent.reset()
    first = agent.act(obs[0], explore_=False, policy="prior")
    torch.testing.assert_close(torch.as_tensor(first), nets.prior_action(feat[:1])[0].detach())


def test_exploring_adds_the_noise_to_the_action_acted_on_and_fed_back():
    torch.manual_seed(0)
    agent = FENet(tiny_cfg(expl_noise=0.3), (5,), 2)
    o = np.zeros(5, np.float32)
    agent.reset()
    torch.manual_seed(1)  # the same draw of u_t in both
    plain = agent.act(o, explore_=False)
    agent.reset()
    torch.manual_seed(1)
    noisy = agent.act(o, explore_=True, rng=np.random.default_rng(0))
    want = np.clip(plain + np.random.default_rng(0).normal(0.0, 0.3, 2), -1, 1)
    np.testing.assert_allclose(noisy, want, rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(agent._action[0].numpy(), noisy)  # a_{t-1} of the next step


def test_fenet_losses_are_f_il_plus_f_rl_plus_the_value_loss(monkeypatch):
    """Algorithm 1 with Eq. (fil), (frl) and (value_loss), Sec. 3.3: the total that one backward
    takes is F_IL on D_E + F_RL on D_A + L, each as losses.py computes it alone."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # draws in any order alike
    cfg = tiny_cfg(policy_kl_floor=0.0)
    torch.manual_seed(0)
    agent = FENet(cfg, (5,), 2)
    e, a = random_batch((5,)), random_batch((5,), seed=1)
    want = {"expert": losses.f_il(agent.nets, e, cfg)[0]}
    f, lv, _ = losses.f_rl(agent.nets, a, cfg, cfg.prior_on_agent_data)
    want["agent"], want["value"] = f, lv
    assert min(abs(float(x.detach())) for x in want.values()) > 1e-3  # each term counts
    for datasets, parts in (({"expert"}, ["expert"]), ({"agent"}, ["agent", "value"]),
                            ({"expert", "agent"}, ["expert", "agent", "value"])):
        total, _ = agent.losses(e, a, datasets)
        torch.testing.assert_close(total, sum(want[k] for k in parts), msg=str(datasets))


def test_a_batch_reaches_torch_with_its_episode_starts_and_the_images_still_uint8():
    agent = FENet(tiny_cfg(), (64, 64, 3), 2)
    rng = np.random.default_rng(0)
    first = np.zeros((3, 8), bool)
    first[1, 4] = True
    batch = {"image": rng.integers(0, 255, (3, 8, 64, 64, 3), dtype=np.uint8),
             "action": rng.normal(size=(3, 8, 2)), "reward": rng.normal(size=(3, 8)),
             "is_first": first}
    out = agent.batch_to_torch(batch, "image")
    assert out["obs"].dtype == torch.uint8 and out["action"].dtype == torch.float32
    assert out["reward"].dtype == torch.float32
    assert out["is_first"].dtype == torch.bool and out["is_first"].tolist() == first.tolist()
    del batch["is_first"]
    assert "is_first" not in agent.batch_to_torch(batch, "image")
