import dataclasses
import json
import re

import numpy as np
import pytest
import torch
from torch.distributions import Normal, TransformedDistribution
from torch.distributions.transforms import TanhTransform

import experts
import replay
import sac

TASKS = ("cheetah_run", "walker_walk", "quadruped_walk")


def test_tanh_gaussian_log_prob_matches_torch_distributions():
    torch.manual_seed(0)
    actor = sac.Actor(4, 3, hidden=8)
    s = torch.randn(5, 4)
    torch.manual_seed(1)
    a, logp = actor(s)
    mu, log_std = actor.net(s).chunk(2, -1)
    dist = TransformedDistribution(Normal(mu, log_std.clamp(-5, 2).exp()), [TanhTransform()])
    torch.testing.assert_close(logp, dist.log_prob(a.clamp(-0.999999, 0.999999)).sum(-1),
                               atol=1e-3, rtol=1e-3)
    assert a.abs().max() < 1


def test_sac_update_changes_actor_and_critics():
    cfg = sac.SACConfig(batch=16, hidden=16)
    agent = sac.SAC(4, 2, cfg)
    buf = sac.Buffer(4, 2, 100)
    rng = np.random.default_rng(0)
    for _ in range(50):
        buf.add(rng.normal(size=4), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=4), 0.0)
    before = [p.clone() for p in (*agent.actor.parameters(), *agent.q1.parameters())]
    targ_before = [p.clone() for p in agent.q1_targ.parameters()]
    info = agent.update(*buf.sample(16, rng))
    assert all(np.isfinite(v) for v in info.values())
    after = [*agent.actor.parameters(), *agent.q1.parameters()]
    assert all(not torch.equal(a, b) for a, b in zip(before, after))
    for t0, t1, q in zip(targ_before, agent.q1_targ.parameters(), agent.q1.parameters()):
        torch.testing.assert_close(t1, t0 + cfg.tau * (q - t0))  # Polyak step


def test_sac_update_losses_by_hand():
    """The soft Bellman target y = r + gamma (1 - d) (min_j Q'_j(s', a') - alpha log pi(a'|s')),
    a' ~ pi(.|s'); the critics' loss sum_j mean (Q_j(s, a) - y)^2; the actor's mean of
    alpha log pi(a~|s) - min_j Q_j(s, a~), a~ ~ pi(.|s), with the critics just updated; and
    the temperature's first Adam step, lr * sign(mean log pi + target entropy) for log alpha."""
    import copy
    import torch.nn.functional as F
    torch.manual_seed(0)
    cfg = sac.SACConfig(hidden=8, gamma=0.9, lr=2e-3)  # lr apart from Adam's default 1e-3
    agent = sac.SAC(3, 2, cfg)
    assert agent.actor.dims == (3, 2, 8)
    with torch.no_grad():
        agent.log_alpha.fill_(np.log(0.5))
        for p in (*agent.q1_targ.parameters(), *agent.q2_targ.parameters()):
            p.add_(0.3 * torch.randn_like(p))  # the targets apart from the critics
    s, a, s2 = torch.randn(6, 3), torch.rand(6, 2) * 2 - 1, torch.randn(6, 3)
    r, d = torch.randn(6), torch.tensor([0.0, 1.0, 0.0, 0.0, 1.0, 0.0])
    before = copy.deepcopy(agent)
    torch.manual_seed(1)
    info = agent.update(s, a, r, s2, d)
    torch.manual_seed(1)  # the same draws: pi(.|s') first, then pi(.|s)
    with torch.no_grad():
        a2, logp2 = before.actor(s2)
        q_targ = torch.min(before.q1_targ(torch.cat([s2, a2], -1)),
                           before.q2_targ(torch.cat([s2, a2], -1))).squeeze(-1)
        y = r + 0.9 * (1 - d) * (q_targ - 0.5 * logp2)
        sa = torch.cat([s, a], -1)
        q_loss = (F.mse_loss(before.q1(sa).squeeze(-1), y)
                  + F.mse_loss(before.q2(sa).squeeze(-1), y))
        pa, logp = before.actor(s)
        spa = torch.cat([s, pa], -1)
        actor_loss = (0.5 * logp - torch.min(agent.q1(spa), agent.q2(spa)).squeeze(-1)).mean()
    assert info["q_loss"] == pytest.approx(float(q_loss), rel=1e-5)
    assert info["actor_loss"] == pytest.approx(float(actor_loss), rel=1e-5)
    assert info["alpha"] == pytest.approx(0.5) and info["entropy"] == pytest.approx(
        float(-logp.mean()), rel=1e-5)
    step = 2e-3 * np.sign(float(logp.mean()) + agent.target_entropy)
    assert float(agent.log_alpha.detach()) == pytest.approx(np.log(0.5) + step, abs=1e-6)
    assert agent.target_entropy == -2.0
    for net, old in ((agent.actor, before.actor), (agent.q1, before.q1), (agent.q2, before.q2)):
        moved = max(float((p - p0).detach().abs().max()) for p, p0 in zip(net.parameters(),
                                                                 old.parameters()))
        assert moved == pytest.approx(2e-3, rel=1e-3)  # Adam's first step: lr x sign(gradient)
    for p, pt, p0 in zip(agent.q2.parameters(), agent.q2_targ.parameters(),
                         before.q2_targ.parameters()):
        torch.testing.assert_close(pt, p0 + cfg.tau * (p - p0))  # the second target's Polyak


def test_shaped_reward_hand_values_and_telescoping():
    s = torch.tensor([[5.0, 0.0], [5.0, 1.0]])
    s2 = torch.tensor([[5.0, 1.0], [5.0, 0.5]])
    r = torch.tensor([1.0, 0.0])
    # index 1, c = 2, gamma = 0.5: 1 + 2 * (0.5 * 1 - 0) = 2;  0 + 2 * (0.5 * 0.5 - 1) = -1.5
    torch.testing.assert_close(sac.shaped_reward(r, s, s2, 1, 2.0, 0.5),
                               torch.tensor([2.0, -1.5]))
    # Potential-based: the discounted sum of the shaping terms along a trajectory telescopes to
    # gamma^T Phi(s_T) - Phi(s_0), whatever happens in between (Ng et al. 1999).
    g, c = 0.9, 3.0
    states = torch.randn(11, 1, 4)
    terms = [sac.shaped_reward(torch.zeros(1), states[t], states[t + 1], 2, c, g)
             for t in range(10)]
    total = sum(g ** t * x for t, x in enumerate(terms))
    torch.testing.assert_close(total, c * (g ** 10 * states[10, :, 2] - states[0, :, 2]))


def test_train_applies_upright_shaping_to_the_sampled_rewards(tmp_path, monkeypatch):
    calls = []
    real = sac.shaped_reward

    def spy(r, s, s2, index, c, gamma):
        calls.append((index, c, gamma))
        return real(r, s, s2, index, c, gamma)

    monkeypatch.setattr(sac, "shaped_reward", spy)
    cfg = sac.SACConfig(steps=30, start_steps=20, batch=8, hidden=8, eval_every=10**6,
                            checkpoint_every=10**6, upright_shaping=5.0)
    sac.train("quadruped_walk", tmp_path / "run", cfg, progress=False,
                  policy_dir=tmp_path / "policies")
    assert calls == [(47, 5.0, cfg.gamma)] * 11  # one per update, from step 20 on; index 47:
    # egocentric_state (44) and torso_velocity (3) come before torso_upright


def test_getup_objective_rewards_torso_upright(tmp_path, monkeypatch):
    s2 = torch.tensor([[9.0, -0.5], [9.0, 1.0]])
    torch.testing.assert_close(sac.getup_reward(s2, 1), torch.tensor([-0.5, 1.0]))
    calls = []
    real = sac.getup_reward
    monkeypatch.setattr(sac, "getup_reward", lambda s2, i: calls.append(i) or real(s2, i))
    cfg = sac.SACConfig(steps=30, start_steps=20, batch=8, hidden=8, eval_every=30,
                            eval_episodes=2, checkpoint_every=10**6, objective="getup",
                            episode_steps=5)
    curve = sac.train("quadruped_walk", tmp_path / "run", cfg, progress=False,
                          policy_dir=tmp_path / "policies")
    assert calls == [47] * 11
    # test episodes of 5 agent steps, each scoring torso_upright in [-1, 1]: |return| <= 5
    assert abs(curve[0]["return_mean"]) <= 5 and curve[0]["return_mean"] != 0
    snapshot = torch.load(tmp_path / "run" / "snapshots" / "step_00000030.pt", weights_only=False)
    up = sac.evaluate_policy(experts._actor_from(snapshot), "quadruped_walk", 2,
                             objective="getup", max_steps=5)
    assert curve[0]["return_mean"] == pytest.approx(np.mean(up))  # the curve scores the objective
    with pytest.raises(ValueError, match="objective"):
        sac.train("quadruped_walk", tmp_path / "bad", sac.SACConfig(objective="up"),
                      progress=False, policy_dir=tmp_path / "policies")


def _marked_actor(state_dim, action_dim, mark):
    """An actor whose deterministic action is tanh(mark) in every dimension."""
    actor = sac.Actor(state_dim, action_dim, hidden=4)
    torch.nn.init.zeros_(actor.net[-1].weight)
    torch.nn.init.constant_(actor.net[-1].bias, mark)
    return actor


def test_righted_plays_the_sequence_while_on_its_side():
    sequence = np.array([[-0.5, -0.5], [0.25, 0.25]], np.float32)
    policy = experts.Righted(_marked_actor(3, 2, 1.0), sequence, hold=2, index=1, band=0.3)
    upright, side = np.array([0.0, 0.95, 0.0]), np.array([0.0, -0.1, 0.0])
    walk = [np.tanh(1.0)] * 2
    np.testing.assert_allclose(policy.act(upright), walk, rtol=1e-6)
    # on its side: each action of the sequence held 2 steps, whatever the state says meanwhile
    got = [policy.act(s) for s in (side, upright, side, upright)]
    np.testing.assert_allclose(got, [[-0.5] * 2, [-0.5] * 2, [0.25] * 2, [0.25] * 2])
    np.testing.assert_allclose(policy.act(upright), walk, rtol=1e-6)  # done: the actor again
    policy.act(side)  # starts again; reset() (a new episode) drops it
    policy.reset()
    np.testing.assert_allclose(policy.act(upright), walk, rtol=1e-6)
    at_band = np.array([0.0, 0.3, 0.0])  # |z| at the band itself: upright enough to walk
    np.testing.assert_allclose(policy.act(at_band), walk, rtol=1e-6)
    torch.manual_seed(0)  # off its side, a stochastic request reaches the actor as asked
    sampled = policy.act(upright, deterministic=False)
    torch.manual_seed(0)
    np.testing.assert_array_equal(sampled, policy.actor.act(upright, deterministic=False))
    assert not np.allclose(sampled, walk)


def test_find_righting_scores_its_sequence_with_the_simulator():
    torch.manual_seed(0)
    actor = sac.Actor(78, 12, hidden=4)
    kw = dict(settle=3, band=2.0, seed=0)  # band 2: any state counts as lying on its side
    seq, score = experts.find_righting("quadruped_walk", actor, states=2, horizon=4, hold=2,
                                       population=4, elites=2, iterations=1, progress=False, **kw)
    assert seq.shape == (2, 12) and np.abs(seq).max() <= 1
    env, starts = experts.side_states("quadruped_walk", actor, 2, **kw)
    ups = [env.simulate(s, np.repeat(seq, 2, 0)).torso_upright() for s in starts]
    assert score == pytest.approx(np.mean(ups)) and -1 <= score <= 1


class _FakeSideEnv:
    """side_states' env for find_righting: the score of a sequence is minus its squared
    distance to `target`, so the search has one known best."""
    action_dim = 2

    def __init__(self, target):
        self.target, self.lengths = np.asarray(target), []

    def simulate(self, start, actions):
        self.lengths.append(len(actions))
        seq = actions[::3]  # each action held hold = 3 agent steps
        up = -float(((seq - self.target) ** 2).sum()) + start
        return type("Physics", (), {"torso_upright": lambda self: up})()


def test_find_righting_climbs_to_the_best_sequence(monkeypatch):
    target = np.array([[0.6, -0.8], [-0.4, 0.2]])
    env = _FakeSideEnv(target)
    monkeypatch.setattr(experts, "side_states", lambda *a: (env, [0.0, 0.5]))
    kw = dict(states=2, horizon=6, hold=3, population=64, elites=8, iterations=12,
              progress=False)
    seq, score = experts.find_righting("quadruped_walk", None, seed=3, **kw)
    assert seq.shape == (2, 2) and seq.dtype == np.float32
    assert set(env.lengths) == {6}  # every candidate played for `horizon` agent steps
    np.testing.assert_allclose(seq, target, atol=0.05)  # the elites are the best-scored
    assert score == pytest.approx(0.25 - float(((seq - target) ** 2).sum()))  # mean over starts
    again, _ = experts.find_righting("quadruped_walk", None, seed=3, **kw)
    np.testing.assert_array_equal(again, seq)  # seeded
    corner = np.array([[-1.0, -1.0], [1.0, -1.0]])  # on the action bounds: clipped, not past
    env.target = corner
    seq, _ = experts.find_righting("quadruped_walk", None, seed=3, **kw)
    np.testing.assert_allclose(seq, corner, atol=0.05)
    assert np.abs(seq).max() <= 1


def test_side_states_finds_n_or_says_how_many():
    torch.manual_seed(0)
    actor = sac.Actor(78, 12, hidden=4)
    env, found = experts.side_states("quadruped_walk", actor, 3, settle=1, band=2.0, seed=0)
    assert len(found) == 3 and found[0].shape == env.physics.get_state().shape
    assert not np.array_equal(found[0], found[1])  # one per episode, each its own start
    with pytest.raises(ValueError, match=r"on its side \(\|torso_upright\| < --band -1.0\) in "
                       "only 0 of 2 episodes, fewer than --states 1: give a wider --band"):
        experts.side_states("quadruped_walk", actor, 1, settle=1, band=-1.0, tries=2)


def test_the_caches_paths_and_what_they_lack(tmp_path, monkeypatch):
    monkeypatch.setattr(experts, "DATA_DIR", tmp_path)
    full = tmp_path / "experts" / "cheetah_run_optimal"
    assert experts.default_data_dir("cheetah_run", "optimal") == full
    assert experts.default_data_dir("cheetah_run", "optimal", 20) == \
        tmp_path / "experts" / "cheetah_run_optimal_20steps"  # --tiny's shortened episodes
    assert experts.missing_demonstrations("cheetah_run", "optimal", 3) == 3  # no folder yet
    full.mkdir(parents=True)
    for i in range(2):
        (full / f"{i:06d}.npz").write_bytes(b"")
    assert experts.missing_demonstrations("cheetah_run", "optimal", 3) == 1
    assert experts.missing_demonstrations("cheetah_run", "optimal", 2) == 0
    assert experts.missing_demonstrations("cheetah_run", "optimal", 1) == 0
    assert experts.missing_demonstrations("cheetah_run", "optimal", 3, max_steps=20) == 3
    assert experts.missing_demonstrations("walker_walk", "optimal", 3) == 3
    assert experts.missing_demonstrations("cheetah_run", "suboptimal", 3) == 3
    assert experts.righting_path("quadruped_walk", tmp_path) == \
        tmp_path / "quadruped_walk_righting.pt"
    assert experts.righting_path("quadruped_walk") == \
        sac.POLICY_DIR / "quadruped_walk_righting.pt"


def test_evaluate_resets_the_policy_every_episode():
    actor = sac.Actor(17, 6, hidden=4)
    resets = []
    actor.reset = lambda: resets.append(1)
    assert len(experts.evaluate_policy(actor, "cheetah_run", 2, max_steps=3)) == 2
    assert len(resets) == 2


def test_evaluate_returns_each_episodes_sum_of_dense_rewards_or_of_torso_upright():
    import envs
    torch.manual_seed(0)
    actor = sac.Actor(78, 12, hidden=8)  # quadruped_walk's states and actions

    def by_hand(key, seed=10_000, episodes=2, steps=4):
        env, out = envs.make("quadruped_walk", obs="state", render=False, seed=seed,
                             max_steps=steps), []
        for _ in range(episodes):
            row, total = env.reset(), 0.0
            while not row["is_last"]:
                row = env.step(actor.act(row["state"]))
                total += float(key(row))
            out.append(total)
        return out
    task = by_hand(lambda r: r["dense_reward"])
    assert sac.evaluate_policy(actor, "quadruped_walk", 2, max_steps=4) == pytest.approx(task)
    assert task[0] != task[1]  # two start states, each episode summed from 0 on its own
    i = envs.make("quadruped_walk", obs="state", render=False).state_index("torso_upright")
    up = by_hand(lambda r: r["state"][i])
    assert sac.evaluate_policy(actor, "quadruped_walk", 2, objective="getup",
                               max_steps=4) == pytest.approx(up)
    assert sac.evaluate_policy(actor, "quadruped_walk", 1, seed=3, max_steps=4) == \
        pytest.approx(by_hand(lambda r: r["dense_reward"], seed=3, episodes=1))


def test_export_ships_righted_experts_where_a_righting_sequence_exists(tmp_path, monkeypatch):
    (tmp_path / "run" / "snapshots").mkdir(parents=True)
    for step, curve_return in ((1, 300.0), (2, 800.0)):
        torch.save({"actor": _marked_actor(78, 12, 0.5).state_dict(), "dims": (78, 12, 4),
                    "step": step, "return_mean": curve_return},
                   tmp_path / "run" / "snapshots" / f"step_{step:08d}.pt")
    (tmp_path / "out").mkdir()
    torch.save({"sequence": np.full((1, 12), -0.5, np.float32), "hold": 1, "index": 47,
                "band": 0.3}, experts.righting_path("quadruped_walk", tmp_path / "out"))
    seen = []

    def fake_evaluate(policy, task, episodes, seed=10_000, deterministic=True):
        seen.append(policy)
        return [300.0 if len(seen) == 2 else 800.0] * episodes

    monkeypatch.setattr(experts, "evaluate_policy", fake_evaluate)
    summary = experts.export("quadruped_walk", tmp_path / "run", episodes=1,
                             out_dir=tmp_path / "out", candidates=2)
    assert summary["righting"] and all(isinstance(p, experts.Righted) for p in seen)
    policy = experts.load_policy("quadruped_walk", "optimal", tmp_path / "out")
    assert isinstance(policy, experts.Righted)
    state = np.zeros(78, np.float32)  # torso_upright 0: lying on its side
    np.testing.assert_allclose(policy.act(state), [-0.5] * 12)
    state[47] = 1.0
    np.testing.assert_allclose(policy.act(state), [np.tanh(0.5)] * 12, rtol=1e-6)
    experts.righting_path("quadruped_walk", tmp_path / "out").write_bytes(b"garbage")
    with pytest.raises(experts.MissingPolicyError, match="python experts.py righting"):
        experts.export("quadruped_walk", tmp_path / "run", episodes=1, out_dir=tmp_path / "out")


def test_target_entropy_scale():
    assert sac.SAC(4, 6, sac.SACConfig(hidden=8)).target_entropy == -6.0
    cfg = sac.SACConfig(hidden=8, target_entropy_scale=0.25)
    assert sac.SAC(4, 6, cfg).target_entropy == -1.5


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """SAC on a tiny budget, exported to a temporary policy directory."""
    root = tmp_path_factory.mktemp("sac")
    cfg = sac.SACConfig(steps=120, start_steps=60, batch=16, hidden=16, eval_every=60,
                            eval_episodes=1, checkpoint_every=60)
    curve = sac.train("cheetah_run", root / "run", cfg, progress=False,
                          policy_dir=root / "policies")
    summary = experts.export("cheetah_run", root / "run", episodes=1, out_dir=root / "policies")
    return root, curve, summary


def test_train_is_determined_by_its_seed(tmp_path):
    """Its initial weights too: the seed is set before the networks are made (a second run in
    one process once began from weights that the first had left torch's generator at)."""
    def actor_after(seed, name):
        cfg = sac.SACConfig(steps=30, start_steps=20, batch=8, hidden=8, eval_every=30,
                            eval_episodes=1, checkpoint_every=30, episode_steps=10, seed=seed)
        sac.train("cheetah_run", tmp_path / name, cfg, progress=False,
                  policy_dir=tmp_path / name / "policies")
        return torch.load(tmp_path / name / "snapshots" / "step_00000030.pt",
                          weights_only=False)["actor"]
    first, again, other = actor_after(0, "a"), actor_after(0, "b"), actor_after(1, "c")
    assert all(torch.equal(first[k], again[k]) for k in first)
    assert not torch.equal(first["net.0.weight"], other["net.0.weight"])


def test_train_explores_at_random_then_with_the_stochastic_actor_and_keeps_its_files(
        tmp_path, monkeypatch):
    """start_steps uniform actions, then draws of the actor (not its mean); episodes of
    episode_steps; a checkpoint every checkpoint_every steps and at the end; the curve with its
    simulator steps, also as curve.csv; a finished run asked again returns its curve."""
    import csv
    import envs
    asked, saved, resets = [], [], {}
    act, save, reset = sac.Actor.act, sac.atomic_torch_save, envs.DMCEnv.reset
    monkeypatch.setattr(sac.Actor, "act", lambda self, s, deterministic=True:
                        asked.append(deterministic) or act(self, s, deterministic))
    monkeypatch.setattr(sac, "atomic_torch_save", lambda obj, path:
                        saved.append((path.name, obj["step"])) or save(obj, path))
    monkeypatch.setattr(envs.DMCEnv, "reset", lambda self:
                        resets.__setitem__(id(self), resets.get(id(self), 0) + 1) or reset(self))
    cfg = sac.SACConfig(steps=30, start_steps=20, batch=8, hidden=8, eval_every=15,
                        eval_episodes=1, checkpoint_every=20, episode_steps=10)
    run, policies = tmp_path / "run", tmp_path / "new" / "policies"  # its parent made too
    curve = sac.train("cheetah_run", run, cfg, progress=False, policy_dir=policies)
    # a 10-step test episode at step 15 and at 30 takes the actor's mean; steps 20..29 draw
    assert asked == [True] * 10 + [False] * 10 + [True] * 10
    assert list(resets.values())[0] == 4  # the training env: at 0, 10, 20, 30
    assert saved == [("checkpoint.pt", 20), ("cheetah_run_progress.pt", 20),
                     ("checkpoint.pt", 30), ("cheetah_run_progress.pt", 30)]
    a = torch.load(run / "checkpoint.pt", weights_only=False)["buffer"]["a"]
    assert a.shape == (30, 6) and np.abs(a).max() <= 1
    assert a[:20].min() < -0.8 and a[:20].max() > 0.8  # uniform in [-1, 1]
    assert [c["step"] for c in curve] == [15, 30] and [c["sim_steps"] for c in curve] == [60, 120]
    assert {"return_mean", "return_std", "q_loss", "alpha"} <= set(curve[1])
    with open(run / "curve.csv") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["return_mean"]) for r in rows] == pytest.approx(
        [c["return_mean"] for c in curve])
    assert json.loads((run / "config.json").read_text()) == \
        {**dataclasses.asdict(cfg), "task": "cheetah_run"}
    assert sac.train("cheetah_run", run, cfg, progress=False, policy_dir=policies) == curve


def test_sigterm_inside_a_sac_step_stops_after_it_is_counted(tmp_path, monkeypatch,
                                                              stop_handler):
    calls, whole, update = [], [], sac.SAC.update

    def stopped_update(self, *a):
        calls.append(1)
        if len(calls) == 3:  # step 22's (the first at step 20, once 20 transitions are in)
            stop_handler()  # SIGTERM now
        out = update(self, *a)
        whole.append(1)
        return out
    monkeypatch.setattr(sac.SAC, "update", stopped_update)
    cfg = sac.SACConfig(steps=30, start_steps=20, batch=8, hidden=8, eval_every=15,
                        eval_episodes=1, checkpoint_every=1000, episode_steps=10)
    with pytest.raises(KeyboardInterrupt):
        sac.train("cheetah_run", tmp_path / "run", cfg, progress=False,
                  policy_dir=tmp_path / "policies")
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    assert len(calls) == len(whole) == 3  # the update the signal came in ran to its end
    assert state["step"] == 22 and state["buffer"]["n"] == 22  # and its step was counted


def test_train_keeps_snapshots_curve_and_resumes(trained):
    root, curve, _ = trained
    assert [c["step"] for c in curve] == [60, 120]
    assert len(list((root / "run" / "snapshots").glob("*.pt"))) == 2
    cfg = sac.SACConfig(steps=180, start_steps=60, batch=16, hidden=16, eval_every=60,
                            eval_episodes=1, checkpoint_every=60)
    curve = sac.train("cheetah_run", root / "run", cfg, progress=False,
                          policy_dir=root / "policies")  # resumes at 120
    assert [c["step"] for c in curve] == [60, 120, 180]


def test_train_resumes_from_the_small_progress_file(trained, tmp_path, capsys):
    root, _, _ = trained
    progress = torch.load(sac.progress_path("cheetah_run", root / "policies"),
                          weights_only=False)
    assert "buffer" not in progress and progress["step"] >= 120
    cfg = sac.SACConfig(steps=progress["step"] + 60, start_steps=30, batch=16, hidden=16,
                            eval_every=60, eval_episodes=1, checkpoint_every=60)
    curve = sac.train("cheetah_run", tmp_path / "fresh_run", cfg, progress=False,
                          policy_dir=root / "policies")  # no checkpoint.pt in the new run dir
    assert curve[-1]["step"] == progress["step"] + 60 and len(curve) == len(progress["curve"]) + 1
    assert capsys.readouterr().err == (
        f"resuming cheetah_run at step {progress['step']} from "
        f"{sac.progress_path('cheetah_run', root / 'policies')} (the replay refills)\n")


def test_train_at_the_shipped_step_says_so_instead_of_a_circular_export_error(trained,
                                                                                 tmp_path):
    root, _, _ = trained
    step = torch.load(sac.progress_path("cheetah_run", root / "policies"),
                      weights_only=False)["step"]
    cfg = sac.SACConfig(steps=step, start_steps=30, batch=16, hidden=16, eval_every=60,
                            eval_episodes=1, checkpoint_every=60)
    with pytest.raises(sac.AlreadyTrained, match=f"already at step {step}.*--steps above"):
        sac.train("cheetah_run", tmp_path / "fresh_run", cfg, progress=False,
                      policy_dir=root / "policies")


def test_export_writes_policies_with_measured_returns(trained):
    root, _, summary = trained
    meta = json.loads((root / "policies" / "cheetah_run.json").read_text())
    for name in ("optimal", "suboptimal"):
        assert (root / "policies" / f"cheetah_run_{name}.pt").exists()
        assert meta[name]["episodes"] == 1 and len(meta[name]["returns"]) == 1
    assert (root / "policies" / "cheetah_run_curve.csv").exists()


def marked_snapshot(curve_return, step):
    """A snapshot whose actor's output bias is its curve return, so that a fake evaluation can
    tell which snapshot it measures."""
    actor = sac.Actor(3, 1, hidden=4)
    torch.nn.init.constant_(actor.net[-1].bias, curve_return)
    return {"actor": actor.state_dict(), "dims": actor.dims, "step": step,
            "return_mean": curve_return}


def export_marked(tmp_path, monkeypatch, curve_returns, measured):
    """experts.export over snapshots of these curve returns at steps 1, 2, ..., each measured
    as measured[its curve return]; returns (summary, the curve returns measured)."""
    (tmp_path / "run" / "snapshots").mkdir(parents=True)
    for step, curve_return in enumerate(curve_returns, 1):
        torch.save(marked_snapshot(curve_return, step),
                   tmp_path / "run" / "snapshots" / f"step_{step:08d}.pt")
    calls = []

    def fake_evaluate(actor, task, episodes, seed=10_000, deterministic=True):
        calls.append(mark := actor.net[-1].bias[0].item())
        return [measured[mark]] * episodes

    monkeypatch.setattr(experts, "evaluate_policy", fake_evaluate)
    summary = experts.export("cheetah_run", tmp_path / "run", episodes=2,
                             out_dir=tmp_path / "out", candidates=3)
    return summary, sorted(calls)


def test_export_ships_the_best_measured_of_the_top_snapshots(tmp_path, monkeypatch):
    """Curve returns 38, 10, 45, 50, 90, 95 at steps 1..6: the top three by the curve (95, 90, 50)
    are measured again; step 5 measures best (100 > 80) and ships as optimal although step 6 led
    the curve. The goal for the suboptimal is 40% of 100: of steps 1..4 the three whose curve
    returns are nearest 40 (38, 45, 50) are measured, and step 3, measured at 41, ships."""
    measured = {38: 20.0, 10: 4.0, 45: 41.0, 50: 60.0, 90: 100.0, 95: 80.0}  # curve -> measured
    summary, calls = export_marked(tmp_path, monkeypatch, list(measured), measured)
    assert calls == [38.0, 45.0, 50.0, 90.0, 95.0]  # each measured once; never 10
    assert summary["optimal"]["train_step"] == 5 and summary["optimal"]["return_mean"] == 100
    assert summary["suboptimal"]["train_step"] == 3 and summary["suboptimal"]["returns"] == [41] * 2


def test_export_picks_by_the_curve_not_the_order_and_keeps_the_shipped_suboptimal(
        tmp_path, monkeypatch):
    """Curve returns 30, 97, 41, 60, 10, 20 at steps 1..6, and the shipped suboptimal (step 0,
    curve 39) whose snapshot a resumed training no longer holds: the top three by the curve are
    steps 2, 4, 3 (not the last three); step 2 measures best (100), so the goal is 40; of the
    snapshots before it, the shipped one measures nearest (42 against step 1's 25) and ships
    again as the suboptimal."""
    measured = {30: 25.0, 97: 100.0, 41: 45.0, 60: 70.0, 10: 1.0, 20: 2.0, 39: 42.0}
    (tmp_path / "out").mkdir()
    torch.save(marked_snapshot(39, 0) | {"train_step": 0},
               tmp_path / "out" / "cheetah_run_suboptimal.pt")
    summary, calls = export_marked(tmp_path, monkeypatch, [30, 97, 41, 60, 10, 20], measured)
    assert calls == [30.0, 39.0, 41.0, 60.0, 97.0]
    assert summary["optimal"] == {"train_step": 2, "episodes": 2, "return_mean": 100.0,
                                  "return_std": 0.0, "returns": [100.0, 100.0]}
    assert summary["suboptimal"]["train_step"] == 0
    assert summary["suboptimal"]["returns"] == [42] * 2
    shipped = torch.load(tmp_path / "out" / "cheetah_run_suboptimal.pt", weights_only=False)
    assert shipped["actor"]["net.4.bias"].tolist() == [39.0, 39.0]
    assert shipped["expert"] == "suboptimal"


def test_record_writes_episodes_that_load_as_expert_data(trained, tmp_path):
    root, _, _ = trained
    out = experts.record("cheetah_run", "optimal", 2, tmp_path, policy_dir=root / "policies",
                         progress=False, max_steps=12)
    for keys in (("image", "action", "reward"), ("state", "action", "reward")):
        data = replay.EpisodeDataset(out, keys=keys)
        batch = data.sample(3, 8, np.random.default_rng(0))
        assert batch[keys[0]].shape[:2] == (3, 8) and len(data) == 2
    ep = replay.load_episode(out / "000000.npz")
    assert ep["image"].shape == (13, 64, 64, 3) and ep["state"].shape == (13, 17)
    assert {"dense_reward", "sparse_reward"} <= set(ep)
    assert np.abs(ep["action"]).max() <= 1


def test_demonstration_returns_sums_each_of_the_first_episodes_rewards(tmp_path):
    # the dense and the sparse return of the episodes D_E takes (the first N by name), by hand
    from data import record_random
    record_random("walker_walk", tmp_path, episodes=3, steps=4)
    for i, (dense, sparse) in enumerate([([0, 0.9, 0.2, 0.6, 0.8], [0, 0.9, 0, 0.6, 0.8]),
                                         ([0, 0.1, 0.1, 0.1, 0.1], [0, 0, 0, 0, 0]),
                                         ([0, 5, 5, 5, 5], [0, 5, 5, 5, 5])]):
        path = tmp_path / f"{i:06d}.npz"
        ep = replay.load_episode(path)
        ep["dense_reward"], ep["sparse_reward"] = (np.array(x, np.float32) for x in (dense, sparse))
        replay.save_episode(path, ep)
    r = experts.demonstration_returns(tmp_path, 2)  # the third is not among them
    assert r.keys() == {"dense", "sparse"}
    np.testing.assert_allclose(r["dense"], [2.5, 0.4], rtol=1e-6)
    np.testing.assert_allclose(r["sparse"], [2.3, 0.0], rtol=1e-6)


def _expert_rows(actor, seed, steps, noise=0.0):
    """An expert episode by hand as record makes it: env and noise seeded `seed`."""
    import envs
    env = envs.make("cheetah_run", obs="pixels", seed=seed, size=64, max_steps=steps)
    rng, row = np.random.default_rng(seed), env.reset()
    actor.reset()
    states, actions = [row["state"]], []
    while not row["is_last"]:
        a = actor.act(row["state"])
        if noise:
            a = np.clip(a + rng.normal(0, noise, a.shape), -1, 1)
        actions.append(a)
        row = env.step(a)
        states.append(row["state"])
    return np.array(states), np.array(actions, np.float32)


def test_record_stores_the_experts_own_actions_and_resumes_with_the_next_seed(trained,
                                                                             tmp_path):
    """Row t + 1 holds a_t, the expert's action at o_t (replay.py's table), deterministic
    unless --noise adds clipped Gaussian noise; a recording that finds k episodes continues at
    episode k, its env and noise seeded seed + k."""
    root, _, _ = trained
    actor = experts.load_policy("cheetah_run", "optimal", root / "policies")
    kw = dict(policy_dir=root / "policies", progress=False, max_steps=5)
    out = experts.record("cheetah_run", "optimal", 1, tmp_path / "new" / "d", noise=2.0, seed=7,
                         **kw)  # its parent made too
    first = (out / "000000.npz").read_bytes()
    experts.record("cheetah_run", "optimal", 2, out, noise=2.0, seed=7, **kw)  # records 1 more
    assert sorted(p.name for p in out.glob("*.npz")) == ["000000.npz", "000001.npz"]
    assert (out / "000000.npz").read_bytes() == first  # kept as it was
    clipped = []
    for i, seed in ((0, 7), (1, 8)):
        ep = replay.load_episode(out / f"{i:06d}.npz")
        states, actions = _expert_rows(actor, seed, 5, noise=2.0)
        np.testing.assert_allclose(ep["state"], states, atol=1e-6)
        np.testing.assert_allclose(ep["action"][1:], actions, atol=1e-6)
        assert not ep["action"][0].any()  # row 0 holds no action
        assert replay.meta(ep) == {"task": "cheetah_run", "action_repeat": 4}
        clipped += [(actions == 1).any(), (actions == -1).any()]
    assert all(clipped)  # each bound met in each episode: clipped there, not past it
    plain = experts.record("cheetah_run", "optimal", 1, tmp_path / "p", **kw)  # seed 1, no noise
    states, actions = _expert_rows(actor, 1, 5)
    ep = replay.load_episode(plain / "000000.npz")
    np.testing.assert_allclose(ep["state"], states, atol=1e-6)
    np.testing.assert_allclose(ep["action"][1:], actions, atol=1e-6)
    assert np.abs(actions - _expert_rows(actor, 1, 5, noise=2.0)[1]).max() > 0.1


def test_the_recording_bar_counts_episodes(trained, tmp_path, capsys):
    root, _, _ = trained
    experts.record("cheetah_run", "optimal", 1, tmp_path, policy_dir=root / "policies",
                   max_steps=3)
    bar = capsys.readouterr().err.replace("\r", "\n")
    assert re.search(r"^recording optimal cheetah_run: 100%.*\| 1/1 \[.*(episode/s|s/episode)\]$",
                     bar, re.M), bar


def test_train_py_records_expert_data_on_first_use_and_caches_it(trained, tmp_path,
                                                                  monkeypatch):
    import train
    root, _, _ = trained
    monkeypatch.setattr(experts, "POLICY_DIR", root / "policies")
    monkeypatch.setattr(experts, "DATA_DIR", tmp_path / "data")
    args = ["--tiny", "--no-video", "--obs", "state", "--task", "cheetah_run", "--logdir",
            str(tmp_path / "runs")]
    train.main(args)
    cache = tmp_path / "data" / "experts" / "cheetah_run_optimal_20steps"  # not the full cache
    files = sorted(cache.glob("*.npz"))
    assert len(files) == 2  # --tiny: N = 2 expert episodes of 20 steps
    assert replay.load_episode(files[0])["image"].shape == (21, 64, 64, 3)
    stamp = files[0].stat().st_mtime_ns
    train.main(args)  # the second run reuses the cache
    assert files[0].stat().st_mtime_ns == stamp


def test_two_runs_starting_together_record_the_demonstrations_once(tmp_path, monkeypatch,
                                                                   capsys):
    import threading
    import time
    calls = []

    def record(task, expert, episodes, out_dir, **kw):  # slow enough for the other to wait
        calls.append(task)
        time.sleep(0.5)
        for i in range(episodes):
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / f"{i:06d}.npz").write_bytes(b"")
    monkeypatch.setattr(experts, "record", record)
    monkeypatch.setattr(experts, "load_policy", lambda task, expert: None)
    out = tmp_path / "cheetah_run_optimal"
    runs = [threading.Thread(target=experts.ensure_demonstrations,
                             args=("cheetah_run", "optimal", 3, out)) for _ in range(2)]
    for r in runs:
        r.start()
    for r in runs:
        r.join()
    assert calls == ["cheetah_run"] and len(list(out.glob("*.npz"))) == 3
    assert capsys.readouterr().err == (f"recording 3 optimal expert episodes for cheetah_run "
                                       f"into {out} (cached for later runs)\n")  # once


def test_missing_and_corrupt_policy_errors(tmp_path):
    with pytest.raises(experts.MissingPolicyError, match="python experts.py train --task "
                                                         "walker_walk"):
        experts.load_policy("walker_walk", "optimal", tmp_path)
    (tmp_path / "walker_walk_optimal.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(experts.MissingPolicyError, match="corrupt"):
        experts.load_policy("walker_walk", "optimal", tmp_path)


SHIPPED = sorted(experts.POLICY_DIR.glob("*_optimal.pt")) + sorted(
    experts.POLICY_DIR.glob("*_suboptimal.pt"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_policy_loads_and_acts_within_bounds(path):
    task, expert = path.stem.rsplit("_", 1)
    actor = experts.load_policy(task, expert)
    import envs
    env = envs.make(task, obs="state", render=False, max_steps=5)
    row = env.reset()
    for _ in range(5):
        a = actor.act(row["state"])
        assert a.shape == (env.action_dim,) and np.abs(a).max() <= 1
        row = env.step(a)
    meta = json.loads((experts.POLICY_DIR / f"{task}.json").read_text())
    assert meta[expert]["episodes"] >= 10


def test_shipped_quadruped_experts_carry_their_righting_sequence(tmp_path):
    assert json.loads((experts.POLICY_DIR / "quadruped_walk.json").read_text())["righting"]
    for expert in ("optimal", "suboptimal"):
        policy = experts.load_policy("quadruped_walk", expert)
        assert isinstance(policy, experts.Righted)
        assert policy.sequence.shape == (10, 12) and np.abs(policy.sequence).max() <= 1
        on_its_side = np.zeros(78, np.float32)  # torso_upright (index 47) 0
        np.testing.assert_array_equal(policy.act(on_its_side), policy.sequence[0])
    out = experts.record("quadruped_walk", "optimal", 1, tmp_path, progress=False, max_steps=4)
    ep = replay.load_episode(out / "000000.npz")
    assert ep["action"].shape == (5, 12) and np.abs(ep["action"]).max() <= 1  # 4 steps + first


def test_the_righting_command_searches_with_its_flags_and_saves_beside_the_policies(
        tmp_path, monkeypatch, capsys):
    import shutil
    shutil.copy(experts.POLICY_DIR / "quadruped_walk_optimal.pt", tmp_path)
    monkeypatch.setattr(experts, "POLICY_DIR", tmp_path)
    asked = []

    def search(task, actor, states, horizon, hold, seed, band):
        asked.append((task, type(actor), states, horizon, hold, seed, band))
        return np.full((horizon // hold, 12), 0.5, np.float32), 0.75
    monkeypatch.setattr(experts, "find_righting", search)
    experts.main(["righting", "--task", "quadruped_walk", "--states", "2", "--horizon", "4",
                  "--hold", "2", "--band", "0.5", "--seed", "3"])
    # the walking actor inside the shipped Righted expert, each flag handed on
    assert asked == [("quadruped_walk", sac.Actor, 2, 4, 2, 3, 0.5)]
    saved = torch.load(tmp_path / "quadruped_walk_righting.pt", weights_only=False)
    np.testing.assert_array_equal(saved.pop("sequence"), np.full((2, 12), 0.5))
    assert saved.pop("date")
    assert saved == {"hold": 2, "index": 47, "band": 0.5, "score": 0.75, "states": 2,
                     "horizon": 4, "seed": 3, "command": "python experts.py righting --task "
                     "quadruped_walk --states 2 --horizon 4 --hold 2 --band 0.5 --seed 3"}
    assert capsys.readouterr().out == (
        f"{tmp_path / 'quadruped_walk_righting.pt'}: mean torso_upright 0.750 after the sequence "
        "over 2 side states; now run `python experts.py export --task quadruped_walk` to ship "
        "it\n")
    experts.main(["righting", "--task", "quadruped_walk"])  # the shipped sequence's settings
    assert asked[-1] == ("quadruped_walk", sac.Actor, 6, 30, 3, 0, 0.3)


def test_each_command_hands_its_flags_on(tmp_path, monkeypatch, capsys):
    calls = []

    def stub(name, result):
        return lambda *a, **kw: calls.append((name, a, kw)) or result
    monkeypatch.setattr(experts, "record", stub("record", tmp_path / "out"))
    monkeypatch.setattr(experts, "evaluate_policy", stub("evaluate", [1.0, 3.0]))
    monkeypatch.setattr(experts, "demonstration_returns",
                        stub("returns", {"dense": [1.0, 3.0], "sparse": [0.0, 1.0]}))
    monkeypatch.setattr(experts, "load_policy", stub("load", "POLICY"))
    monkeypatch.setattr(experts, "export", stub("export", {"optimal": 1}))
    monkeypatch.setattr(sac, "train", stub("train", []))
    experts.main(["record", "--task", "walker_walk", "--expert", "suboptimal", "--episodes", "3",
                  "--seed", "5", "--noise", "0.2", "--out", str(tmp_path / "out")])
    assert calls.pop() == ("returns", (tmp_path / "out", 3), {})  # of the first 3 in the folder
    assert calls.pop() == ("record", ("walker_walk", "suboptimal", 3, str(tmp_path / "out"),
                                      0.2, 5), {})
    assert capsys.readouterr().out == (f"3 episodes in {tmp_path / 'out'} (3 recorded now); "
                                       "their return: dense 2.0 +- 1.0, sparse 0.5 +- 0.5\n")
    experts.main(["record", "--task", "walker_walk"])  # the defaults: 10 optimal, no noise
    assert calls.pop()[0] == "returns"
    assert calls.pop() == ("record", ("walker_walk", "optimal", 10,
                                      experts.default_data_dir("walker_walk", "optimal"),
                                      0.0, 1), {})
    capsys.readouterr()
    experts.main(["evaluate", "--task", "cheetah_run", "--expert", "suboptimal", "--episodes",
                  "2", "--seed", "4"])
    assert calls[-2:] == [("load", ("cheetah_run", "suboptimal"), {}),
                          ("evaluate", ("POLICY", "cheetah_run", 2), {"seed": 4})]
    assert capsys.readouterr().out == \
        "cheetah_run suboptimal: return 2.0 +- 1.0 over 2 episodes\n"
    experts.main(["evaluate", "--task", "cheetah_run", "--episodes", "1"])
    experts.main(["record", "--task", "walker_walk", "--episodes", "1", "--out", "one"])
    assert capsys.readouterr().out == ("cheetah_run optimal: return 2.0 +- 1.0 over 1 episode\n"
                                       f"1 episode in {tmp_path / 'out'} (1 recorded now); their "
                                       "return: dense 2.0 +- 1.0, sparse 0.5 +- 0.5\n")
    experts.main(["export", "--task", "cheetah_run", "--run-dir", str(tmp_path / "run"),
                  "--episodes", "4", "--candidates", "2"])
    assert calls.pop() == ("export", ("cheetah_run", tmp_path / "run", 4), {"candidates": 2})
    assert json.loads(capsys.readouterr().out) == {"optimal": 1}
    experts.main(["export", "--task", "cheetah_run"])  # the defaults
    assert calls.pop() == ("export", ("cheetah_run", sac.ROOT / "runs" / "experts" /
                                      "cheetah_run", 10), {"candidates": 3})
    experts.main(["train", "--task", "cheetah_run", "--run-dir", str(tmp_path / "run"),
                  "--steps", "7", "--lr", "0.5", "--policy-dir", str(tmp_path / "p")])
    (name, a, kw), (name2, a2, kw2) = calls[-2:]
    assert (name, a[:2], kw) == ("train", ("cheetah_run", tmp_path / "run"),
                                 {"policy_dir": str(tmp_path / "p")})
    assert a[2] == sac.SACConfig(steps=7, lr=0.5)  # each SACConfig field a flag
    assert (name2, a2, kw2) == ("export", ("cheetah_run", tmp_path / "run"),
                                {"out_dir": str(tmp_path / "p")})  # then exported there
    experts.main(["train", "--task", "cheetah_run", "--no-export"])
    assert calls[-1][0] == "train" and calls[-1][1][1] == sac.ROOT / "runs" / "experts" / \
        "cheetah_run"  # the default run folder, and no export
    with pytest.raises(SystemExit, match="error: .*"):
        experts.main(["evaluate", "--task", "walker"])  # not domain_task: one line, no work
    for argv in (["record"], ["train"], ["export"], ["righting"], ["evaluate"], [],
                 ["record", "--task", "walker_walk", "--expert", "best"]):
        with pytest.raises(SystemExit):
            experts.main(argv)  # argparse: each needs --task; experts are the two
    assert "argument --expert: invalid choice: 'best'" in capsys.readouterr().err
    assert calls[-1][0] == "train"


def test_a_second_training_of_one_run_folder_stops_before_any_work(tmp_path, monkeypatch):
    import os
    import rundir
    monkeypatch.setattr(sac, "_train", lambda *a: pytest.fail("trained beside the first"))
    (tmp_path / "run").mkdir()
    with rundir.hold(tmp_path / "run"):  # as a training still going holds it
        with pytest.raises(SystemExit) as e:
            experts.main(["train", "--task", "cheetah_run", "--run-dir", str(tmp_path / "run"),
                          "--policy-dir", str(tmp_path / "p"), "--steps", "1"])
    assert e.value.code == (f"error: {tmp_path / 'run'} is being run by another process (PID "
                            f"{os.getpid()}); stop it first (`kill {os.getpid()}` saves its "
                            "checkpoint), then resume it")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["LOCK", "snapshots"]


def test_ctrl_c_or_sigterm_in_any_command_says_what_was_kept(monkeypatch, capsys):
    def stop(*args, **kwargs):
        raise KeyboardInterrupt  # what SIGTERM becomes (runtime.stop_on_sigterm)
    monkeypatch.setattr(experts, "make_righting", stop)
    with pytest.raises(SystemExit) as e:
        experts.main(["righting", "--task", "quadruped_walk"])
    assert e.value.code == 130 and "interrupted: nothing was saved" in capsys.readouterr().err
    monkeypatch.setattr(experts, "record", stop)
    with pytest.raises(SystemExit):
        experts.main(["record", "--task", "cheetah_run", "--episodes", "1"])
    assert "recorded are kept" in capsys.readouterr().err
    monkeypatch.setattr(sac, "train", stop)
    with pytest.raises(SystemExit):
        experts.main(["train", "--task", "cheetah_run", "--run-dir", "unused"])
    assert ("interrupted: the checkpoint is saved; run the same command again to continue"
            in capsys.readouterr().err)


@pytest.mark.parametrize("argv,flag", [
    (["record", "--task", "walker_walk", "--episodes", "0", "--out", "OUT"], "--episodes 0"),
    (["evaluate", "--task", "walker_walk", "--episodes", "-1"], "--episodes -1"),
    (["export", "--task", "walker_walk", "--candidates", "0"], "--candidates 0"),
])
def test_counts_below_one_are_refused_before_any_work(argv, flag, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit):
        experts.main([str(out) if a == "OUT" else a for a in argv])
    assert f"{flag}: give 1 or more" in capsys.readouterr().err
    assert not out.exists()  # record made no folder


@pytest.mark.parametrize("flags,message", [
    (["--eval-every", "0"], "--eval-every must be >= 1"),  # was a ZeroDivisionError at step 1
    (["--batch", "0"], "--batch must be >= 1"),  # these two trained on regardless
    (["--hidden", "0"], "--hidden must be >= 1"),
    (["--steps", "0"], "--steps must be >= 1"),
    (["--eval-episodes", "0"], "--eval-episodes must be >= 1"),
    (["--start-steps", "-1"], "--start-steps -1 must be >= 0"),
    (["--tau", "0"], "--tau 0.0 must be in (0, 1] (the target critics' Polyak rate)"),
    (["--gamma", "1.5"], "--gamma 1.5 must be in [0, 1]"),
    (["--lr", "0"], "--lr 0.0 must be > 0"),
    (["--objective", "up"], "--objective 'up' is not one of task, getup"),
    (["--device", "tpu"], "--device 'tpu' is not one of auto, cpu, cuda"),  # was a traceback
    (["--device", "cuda"], "--device cuda: no CUDA device is visible to torch"),
])
def test_sac_settings_it_cannot_train_with_are_refused_before_any_folder(flags, message,
                                                                        tmp_path, monkeypatch):
    monkeypatch.setattr(sac, "_train", lambda *a: pytest.fail("trained"))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(SystemExit) as e:
        experts.main(["train", "--task", "walker_walk", "--run-dir", str(tmp_path / "run"),
                      "--policy-dir", str(tmp_path / "p"), *flags])
    assert str(e.value.code).startswith(f"error: {message}")
    assert not (tmp_path / "run").exists() and not (tmp_path / "p").exists()


# (field, values allowed, values refused): the bounds of sac.SAC_RANGES, each side of them
SAC_BOUNDS = [("start_steps", [0], [-1]), ("lr", [1e-9], [0.0, -1.0]),
              ("gamma", [0.0, 1.0], [-0.01, 1.01]), ("tau", [1e-9, 1.0], [0.0, 1.01]),
              ("upright_shaping", [0.0], [-0.01]), ("episode_steps", [0], [-1])]


@pytest.mark.parametrize("name,allowed,refused", SAC_BOUNDS)
def test_each_sac_range_holds_its_bound_and_names_it(name, allowed, refused):
    assert [n for n, _, _ in sac.SAC_RANGES] == [n for n, _, _ in SAC_BOUNDS]
    what = {n: w for n, _, w in sac.SAC_RANGES}[name]
    for value in allowed:
        sac.SACConfig(**{name: value}).check()
    for value in refused:
        with pytest.raises(ValueError) as e:
            sac.SACConfig(**{name: value}).check()
        assert str(e.value) == f"--{name.replace('_', '-')} {value} must be {what}"


@pytest.mark.parametrize("name", ["steps", "batch", "hidden", "buffer", "eval_every",
                                  "eval_episodes", "checkpoint_every"])
def test_each_sac_count_must_be_at_least_one(name):
    sac.SACConfig(**{name: 1}).check()
    with pytest.raises(ValueError) as e:
        sac.SACConfig(**{name: 0}).check()
    assert str(e.value) == f"--{name.replace('_', '-')} must be >= 1"


@pytest.mark.parametrize("argv,message", [
    (["righting", "--task", "quadruped_walk", "--hold", "0"], "--hold 0: give 1 or more"),
    (["righting", "--task", "quadruped_walk", "--states", "0"], "--states 0: give 1 or more"),
    (["righting", "--task", "quadruped_walk", "--horizon", "2"],  # --hold 3: no action at all
     "--horizon 2 is shorter than --hold 3, so the sequence would hold no action"),
    (["righting", "--task", "quadruped_walk", "--band", "0"], "--band 0.0: give a number above 0"),
    (["record", "--task", "walker_walk", "--noise", "-0.1", "--out", "OUT"],
     "--noise -0.1: give 0 (none) or more"),
])
def test_righting_and_record_settings_are_refused_before_any_work(argv, message, tmp_path,
                                                                 capsys, monkeypatch):
    monkeypatch.setattr(experts, "make_righting", lambda *a: pytest.fail("searched"))
    monkeypatch.setattr(experts, "record", lambda *a: pytest.fail("recorded"))
    with pytest.raises(SystemExit) as e:  # righting would overwrite the shipped sequence
        experts.main([str(tmp_path / "out") if a == "OUT" else a for a in argv])
    assert e.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("argv,work,given", [
    (["righting", "--task", "quadruped_walk", "--horizon", "3", "--hold", "3", "--states", "1",
      "--band", "1e-9"], "make_righting", (1, 3, 3, 1e-9)),  # one action held for the horizon
    (["record", "--task", "walker_walk", "--noise", "0", "--episodes", "1", "--out", "OUT"],
     "record", (1, 0.0)),
])
def test_the_righting_and_record_settings_at_their_bounds_reach_the_work(argv, work, given,
                                                                         tmp_path, monkeypatch):
    class Reached(Exception):
        pass

    def reached(*a):
        raise Reached(a)

    monkeypatch.setattr(experts, work, reached)
    with pytest.raises(Reached) as e:
        experts.main([str(tmp_path / "out") if a == "OUT" else a for a in argv])
    args = e.value.args[0]
    assert args[2:6] == given if work == "make_righting" else (args[2], args[4]) == given


@pytest.mark.parametrize("argv,flag", [
    (["record", "--task", "walker_walk", "--out", "FILE/out"], "--out"),
    (["train", "--task", "walker_walk", "--run-dir", "FILE/run"], "--run-dir"),
    (["train", "--task", "walker_walk", "--policy-dir", "FILE/policies"], "--policy-dir"),
])
def test_a_folder_that_cannot_be_made_is_refused_before_any_work(argv, flag, tmp_path, capsys,
                                                                  monkeypatch):
    monkeypatch.setattr(sac, "train", lambda *a, **k: pytest.fail("trained"))
    monkeypatch.setattr(experts, "record", lambda *a, **k: pytest.fail("recorded"))
    (tmp_path / "file").write_text("")  # a file where the folder's parent must go
    argv = [a.replace("FILE", str(tmp_path / "file")) for a in argv]
    with pytest.raises(SystemExit) as e:
        experts.main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and f"{flag} {tmp_path / 'file'}/" in err
    assert "cannot write there (Not a directory); give a writable folder" in err


@pytest.mark.parametrize("argv,fix", [
    (["record", "--task", "walker_walk", "--seed", "-1", "--out", "OUT"],
     "-1: give 0 to 4294967286"),  # 10 episodes by default: seeds up to seed + 9
    (["record", "--task", "walker_walk", "--episodes", "2", "--seed", str(2**32 - 1), "--out",
      "OUT"], f"{2**32 - 1}: give 0 to {2**32 - 2}"),  # the second episode's seed is 2^32
    (["evaluate", "--task", "walker_walk", "--seed", str(2**32)],
     f"{2**32}: give 0 to {2**32 - 1}"),
    (["righting", "--task", "quadruped_walk", "--seed", "-5"], "-5: give 0 to 4294967295"),
])
def test_a_seed_out_of_the_environments_range_is_refused_before_any_work(argv, fix, tmp_path,
                                                                           capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        experts.main([str(out) if a == "OUT" else a for a in argv])
    assert e.value.code == 2 and f"--seed {fix} (the environments' seeds are below 2^32)" \
        in capsys.readouterr().err
    assert not out.exists()
