import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

import baselines
import losses
import replay
from baselines import AGENTS, BaselineConfig, BCAgent, Rollout, cem, imagined_return
from data import record_random
from helpers import random_batch, terms_without_a_panel
from rssm import ConvDecoder, ConvEncoder, Networks, State


@pytest.fixture(scope="module")
def expert_dir(tmp_path_factory):
    return record_random("cheetah_run", tmp_path_factory.mktemp("experts"), episodes=2)


@pytest.mark.parametrize("agent", AGENTS)
def test_each_baseline_runs_tiny_on_states(agent, expert_dir, tmp_path, capsys):
    run_dir = baselines.main(["--agent", agent, "--task", "cheetah_run", "--obs", "state",
                              "--tiny", "--video", "--expert-dir", str(expert_dir),
                              "--logdir", str(tmp_path)])
    bars = capsys.readouterr().err.replace("\r", "\n")  # the updates' bar names the agent
    assert re.search(rf"^{agent}: 100%\|.*\| 4/4 \[", bars, re.M), bars
    # beliefs for agents with a world model (PlaNet's untrained policy heads left out)
    assert (Path(run_dir) / "beliefs").exists() == agent.startswith("planet")
    rows = [json.loads(x) for x in (Path(run_dir) / "metrics.jsonl").read_text().splitlines()]
    trained = [r for r in rows if "train/return" in r]
    assert len(trained) == 2 and all("loss" in r for r in trained)
    assert any("test/return_mean" in r for r in rows)
    assert not any("test/prior_return_mean" in r for r in rows)  # FENet's diagnostic only
    cfg = json.loads((Path(run_dir) / "config.json").read_text())
    assert cfg["agent"] == agent and Path(run_dir).name.startswith(agent)
    keys = set().union(*trained)
    assert ("expert/F/obs" in keys) == (agent == "planet_demos")
    assert ("agent/F/obs" in keys) == agent.startswith("planet")
    assert ("expert/BC/obs" in keys) == (agent == "bc_rnn_decoder")
    # every loss term and gradient norm it logs has its panel in `plot.py --terms`
    assert not terms_without_a_panel(
        keys, lambda k: k == "loss" or k.startswith(("F", "BC/", "grad_norm/")))


def test_planet_defaults():
    cfg = BaselineConfig().resolved()
    assert (cfg.planning_horizon, cfg.optimisation_iters, cfg.candidates,
            cfg.top_candidates) == (12, 10, 1000, 100)
    assert cfg.seed_episodes == 5 and cfg.batch_size == 50 and cfg.free_nats == 3
    assert BaselineConfig(batch_size=20).resolved().batch_size == 20  # B=50 only by default
    with pytest.raises(ValueError, match="--agent 'x' is not one of " + ", ".join(AGENTS)):
        BaselineConfig(agent="x").resolved()


@pytest.mark.parametrize("flag", ["--plan-amp", "--amp"])
def test_plan_amp_puts_only_the_cem_rollout_in_bfloat16_and_amp_the_convolutions_too(flag,
                                                                                     monkeypatch):
    import train
    import fenet
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: True)  # AMX, say
    parsed = train.parse(["--agent", "planet", "--tiny", flag], BaselineConfig)
    cfg = parsed[0].resolved(parsed[3])
    agent = baselines.PlaNetAgent(cfg, (64, 64, 3), 2)
    assert {p.dtype for p in agent.rollout.nets.parameters()} == {torch.bfloat16}
    assert {p.dtype for p in agent.nets.parameters()} == {torch.float32}  # what is trained
    assert agent.nets.encoder.amp == agent.nets.decoder.amp == (flag == "--amp")
    agent.reset()
    action = agent.act(np.zeros((64, 64, 3), np.uint8), False, np.random.default_rng(0))
    assert action.shape == (2,) and np.isfinite(action).all()
    plain = baselines.PlaNetAgent(BaselineConfig(agent="planet", tiny=True).resolved(),
                                  (64, 64, 3), 2)
    assert plain.rollout.nets is plain.nets  # float32: no copy


def assert_plans_as_float32(agent):
    """agent (a state PlaNet of 24 dimensions and 2 actions) acts to the bit as a plain float32
    PlaNet with its weights does, from the same seeds."""
    plain = baselines.PlaNetAgent(BaselineConfig(agent="planet", tiny=True).resolved(), (24,), 2)
    plain.nets.load_state_dict(agent.nets.state_dict())
    obs = np.linspace(-1, 1, 24, dtype=np.float32)
    actions = []
    for a in (agent, plain):
        a.reset()
        torch.manual_seed(0)
        actions.append(a.act(obs, False, np.random.default_rng(0)))
    np.testing.assert_array_equal(*actions)


def test_plan_amp_plans_in_float32_where_bfloat16_is_not_native(monkeypatch, capsys):
    import train
    import fenet
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: False)  # an AVX2-only CPU
    parsed = train.parse(["--agent", "planet", "--tiny", "--plan-amp"], BaselineConfig)
    agent = baselines.PlaNetAgent(parsed[0].resolved(parsed[3]), (24,), 2)
    assert "no native bfloat16" in capsys.readouterr().err
    assert agent.rollout.nets is agent.nets and agent.episode_scalars() == {"plan/bfloat16": 0.0}
    assert_plans_as_float32(agent)
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: True)
    amp = baselines.PlaNetAgent(parsed[0].resolved(parsed[3]), (24,), 2)
    assert amp.episode_scalars() == {"plan/bfloat16": 1.0} and capsys.readouterr().err == ""


@pytest.mark.parametrize("agent", ["planet", "bc_rnn_decoder"])
def test_amp_runs_the_convolutions_in_float32_where_bfloat16_is_not_native(agent, monkeypatch,
                                                                           capsys):
    import fenet
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: False)
    cfg = BaselineConfig(agent=agent, tiny=True, amp=True).resolved()
    built = baselines.BaselineAgent(cfg, (64, 64, 3), 2)
    convs = [m for m in built.nets.modules() if hasattr(m, "amp")]
    assert convs and not any(m.amp for m in convs)
    err = capsys.readouterr().err
    assert err.count("no native bfloat16") == 1 and "running in float32" in err
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: True)
    built = baselines.BaselineAgent(cfg, (64, 64, 3), 2)
    assert all(m.amp for m in built.nets.modules() if hasattr(m, "amp"))


def uncap_onednn(monkeypatch):
    """No ONEDNN_MAX_CPU_ISA or DNNL_MAX_CPU_ISA in the environment (rssm.native_bfloat16)."""
    for name in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(name, raising=False)


def test_native_bfloat16_reads_the_cpu_flags_as_linux_lists_them(monkeypatch):
    from rssm import native_bfloat16
    flags = Path("/proc/cpuinfo")
    if not flags.exists():
        pytest.skip("no /proc/cpuinfo")
    words = set(flags.read_text().split())
    for cap in (None, "ALL", "avx512_core_amx"):  # no cap, or one above bfloat16: the flags
        uncap_onednn(monkeypatch)
        if cap:
            monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
        assert native_bfloat16("cpu") == bool(words & {"amx_tile", "avx512_bf16"}), cap


@pytest.mark.parametrize("name", ["ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"])
@pytest.mark.parametrize("cap", ["AVX2", "avx512_core_vnni"])
def test_native_bfloat16_is_false_where_onednn_is_capped_below_bfloat16(monkeypatch, name, cap):
    from rssm import native_bfloat16
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    uncap_onednn(monkeypatch)
    assert native_bfloat16("cpu")  # the flags alone: an AMX CPU
    monkeypatch.setenv(name, cap)
    assert not native_bfloat16("cpu")


def test_cem_finds_optimum_of_quadratic():
    target = torch.tensor([[0.5, -0.3, 0.8], [-0.7, 0.1, 0.0]])  # (H, A)

    def objective(actions):  # (J, H, A) -> (J,)
        return -((actions - target) ** 2).sum((1, 2))
    g = torch.Generator().manual_seed(0)
    plan = cem(objective, 2, 3, iters=10, candidates=1000, top=100, generator=g)
    assert (plan - target).abs().max() < 0.05


def test_cem_refits_the_mean_and_population_std_of_the_top_k_each_iteration():
    """Two iterations by hand from the same draws: candidates mean + std * noise clipped to
    [-1, 1], the top K by the objective, their mean and their std with 1/K (not 1/(K-1))."""
    def objective(actions):  # (J, 1, 1) -> (J,): the nearer 0.3, the better
        return -(actions[:, 0, 0] - 0.3).abs()
    J, K = 6, 3
    plan = cem(objective, 1, 1, iters=2, candidates=J, top=K,
               generator=torch.Generator().manual_seed(0))
    g = torch.Generator().manual_seed(0)
    mean, std = 0.0, 1.0
    for _ in range(2):
        x = (mean + std * torch.randn(J, 1, 1, generator=g)).clamp(-1, 1)[:, 0, 0].tolist()
        top = sorted(x, key=lambda a: abs(a - 0.3))[:K]
        mean = sum(top) / K
        std = (sum((a - mean) ** 2 for a in top) / K) ** 0.5
    assert float(plan) == pytest.approx(mean, abs=1e-6)


class IdentityModel:
    """h_t = u_t = a_{t-1} (an identity transition), r = -||u - target||^2."""

    def __init__(self, target):
        self.target, self.rssm = target, self

    def img_step(self, prev, action):
        return State(action, torch.ones_like(action), action, action)

    def img_step_planning(self, prev, action, compiled=False):
        return self.img_step(prev, action)

    def reward_mean(self, feat):
        return -((feat[..., :self.target.shape[-1]] - self.target) ** 2).sum(-1)


def test_cem_through_the_model_rollout():
    target = torch.tensor([0.4, -0.6])
    model, z = IdentityModel(target), torch.zeros(1, 2)
    start = State(z, z + 1, z, z)
    g = torch.Generator().manual_seed(1)
    plan = cem(lambda a: imagined_return(model, start, a), 4, 2, iters=10, candidates=1000,
               top=100, generator=g)
    assert (plan - target).abs().max() < 0.05  # every step of the plan reaches the target


@pytest.mark.parametrize("agent,drawn", [("planet", {"agent"}),
                                         ("planet_demos", {"agent", "expert"})])
def test_planet_loss_is_f_t_with_the_reward_and_without_a_policy_prior_on_each_replay(
        agent, drawn, monkeypatch):
    """PlaNet's objective: -ln p(o_t) - ln p(r_{t-1}) + max(KL, free nats) (losses.free_energy
    with the reward term, no policy prior), summed over the replays it draws."""
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # draws in any order alike
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True).resolved()
    planet = baselines.PlaNetAgent(cfg, (5,), 2)
    e, a = random_batch((5,)), random_batch((5,), seed=1)
    total, m = planet.losses(e, a, drawn)
    want = 0.0
    for name, batch in (("agent", a), ("expert", e)):
        if name in drawn:
            f, _, _ = losses.free_energy(planet.nets, batch, cfg, with_reward=True,
                                         with_policy_prior=False)
            want = want + f
            assert f"{name}/F/reward" in m and f"{name}/F/policy_prior" not in m
    torch.testing.assert_close(total, want)


@pytest.mark.parametrize("agent", ["bc_rnn", "bc_rnn_decoder"])
def test_the_recurrent_bc_starts_its_gru_afresh_where_an_episode_begins(agent):
    """BCAgent.losses resets h to zero at a chunk's marked episode start, as act does after
    reset, and in that chunk only."""
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True).resolved()
    bc = BCAgent(cfg, (5,), 2)
    batch = random_batch((5,), B=3, L=8)
    batch["is_first"] = torch.zeros(3, 8, dtype=torch.bool)
    batch["is_first"][1, 4] = True
    seen, step = [], bc.nets.step
    bc.nets.step = lambda hidden, obs: (seen.append(hidden.detach().clone()), step(hidden, obs))[1]
    bc.losses(batch, None, {"expert"})
    assert (seen[4][1] == 0).all()  # h_{t-1} as o_4 comes in: the start of chunk 1's episode
    assert (seen[4][[0, 2]] != 0).any(-1).all() and (seen[5][1] != 0).any()


@pytest.mark.parametrize("agent,obs_shape,layers,conv", [
    ("bc_rnn", (5,), 3, False), ("bc_rnn_decoder", (5,), 4, False),
    ("bc_rnn", (64, 64, 3), 3, True), ("bc_rnn_decoder", (64, 64, 3), 4, True)])
def test_the_recurrent_bc_networks_of_each_kind(agent, obs_shape, layers, conv):
    """Sec. 4.2's two BC policies: PlaNet's encoder (convolutional from pixels), a GRU cell and
    three dense layers; with the decoder four, and PlaNet's decoder for o_{t+1}."""
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True).resolved()
    net = BCAgent(cfg, obs_shape, 2).nets
    assert sum(isinstance(m, torch.nn.Linear) for m in net.policy) == layers + 1
    assert isinstance(net.encoder, ConvEncoder) == conv
    assert (net.decoder is None) == (agent == "bc_rnn")
    if net.decoder is not None:
        assert isinstance(net.decoder, ConvDecoder) == conv


@pytest.mark.parametrize("agent", ["bc_rnn", "bc_rnn_decoder"])
def test_bc_memorises_a_tiny_dataset(agent):
    torch.manual_seed(0)
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True, hidden_size=64, deter_size=64,
                         embed_size=32, lr=1e-2).resolved()
    bc = BCAgent(cfg, (5,), 2)
    batch = random_batch((5,), B=2, L=8)
    for _ in range(150):
        metrics = bc.update(batch, None, {"expert"})
    K = cfg.burn_in
    with torch.no_grad():
        h = torch.zeros(2, cfg.deter_size)
        means = []
        for t in range(7):
            h, m = bc.nets.step(h, batch["obs"][:, t])
            means.append(m)
        err = ((torch.stack(means, 1)[:, K:] - batch["action"][:, K + 1:]) ** 2).mean()
    assert err < 1e-2, err
    if agent == "bc_rnn_decoder":
        const = 5 * 0.5 * torch.log(torch.tensor(2 * torch.pi))  # -ln p at zero error
        assert metrics["expert/BC/obs"] - float(const) < 0.05


def gru_states(net, obs):
    """h_t = GRU(e(o_t), h_{t-1}) from h = 0 for o_t of obs (B, T, ...), the recurrent BC's
    encoder and cell called one by one: the reference its act and losses are held to."""
    h, states = torch.zeros(obs.shape[0], net.cell.hidden_size), []
    with torch.no_grad():
        for t in range(obs.shape[1]):
            h = net.cell(net.encoder(net.standardize(obs[:, t])), h)
            states.append(h)
    return states


@pytest.mark.parametrize("agent", ["bc_rnn", "bc_rnn_decoder"])
def test_the_recurrent_bc_acts_from_its_gru_state_carried_step_to_step(agent):
    """act: h_t = GRU(e(o_t), h_{t-1}) from h = 0 after reset, a_t = tanh(pi(h_t)); written
    here with the cell and heads called one by one."""
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True).resolved()
    bc = BCAgent(cfg, (5,), 2)
    net = bc.nets
    obs = torch.randn(4, 5)
    bc.reset()
    acted = [bc.act(o.numpy(), False) for o in obs]
    for a, h in zip(acted, gru_states(net, obs[None])):
        np.testing.assert_allclose(a, torch.tanh(net.policy(h))[0].detach().numpy(), atol=1e-6)
    bc.reset()  # afresh: the first action again
    np.testing.assert_allclose(bc.act(obs[0].numpy(), False), acted[0], atol=1e-6)


@pytest.mark.parametrize("obs_shape", [(5,), (64, 64, 3)])
def test_the_recurrent_bc_decoder_term_is_the_gaussian_nll_of_the_next_observation(obs_shape):
    """-ln N(o_{t+1}; dec(h_t), sigma_o), summed over the observation's dims, meaned over the
    batch and the rows after the burn-in (torch.distributions as the reference)."""
    cfg = BaselineConfig(agent="bc_rnn_decoder", obs="state", tiny=True, obs_std=0.5).resolved()
    bc = BCAgent(cfg, obs_shape, 2)
    net, K = bc.nets, cfg.burn_in
    key = "image" if len(obs_shape) == 3 else "state"
    batch = bc.batch_to_torch(replay.random_chunks(2, 6, obs_shape, 2), key)  # as sampled
    _, metrics = bc.losses(batch, None, {"expert"})
    with torch.no_grad():  # h_t of o_0 ... o_4, each predicting o_{t+1}
        mean = net.decoder(torch.stack(gru_states(net, batch["obs"][:, :5])[K:], 1))
        target = net.standardize(batch["obs"][:, K + 1:])
        dims = tuple(range(-len(obs_shape), 0))
        want = -torch.distributions.Normal(mean, 0.5).log_prob(target).sum(dims).mean()
    torch.testing.assert_close(metrics["expert/BC/obs"], want, rtol=1e-5, atol=1e-3)


def test_planet_trains_its_world_model_and_not_the_unused_policy_heads():
    cfg = BaselineConfig(obs="state", tiny=True).resolved()
    planet = baselines.PlaNetAgent(cfg, (5,), 2)
    trained = {id(p) for o in planet.optims.values() for g in o.param_groups
               for p in g["params"]}
    groups = planet.nets.param_groups()
    prior = {id(p) for p in planet.nets.policy_prior.parameters()}
    assert trained == {id(p) for p in groups["theta"] + groups["phi"]} - prior
    assert not trained & {id(p) for p in groups["psi"] + groups["omega"]}


def test_planet_compiles_its_planner_under_compile():
    for compiled in (False, True):
        cfg = BaselineConfig(obs="state", tiny=True, compile=compiled).resolved()
        assert baselines.PlaNetAgent(cfg, (5,), 2).rollout.compiled == compiled


def tiny_world_model():
    """A tiny state PlaNet's networks (seed 0) and a start state off the initial one: what the
    rollout tests plan from."""
    torch.manual_seed(0)
    nets = Networks(BaselineConfig(tiny=True, obs="state").resolved(), (5,), 2)
    return nets, State(*(x + 0.3 * torch.randn_like(x) for x in nets.rssm.initial(1)))


def test_cem_rollout_under_bfloat16_autocast_stays_close_in_float32():
    # --amp runs PlaNet's CEM rollout under bfloat16 autocast; the returns that rank the
    # candidates stay float32 and close to the float32 rollout's
    nets, start = tiny_world_model()
    with torch.no_grad():
        actions = torch.rand(64, 5, 2) * 2 - 1
        torch.manual_seed(1)
        fp32 = imagined_return(nets, start, actions)
        torch.manual_seed(1)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            amp = imagined_return(nets, start, actions)
    assert amp.dtype == torch.float32
    assert torch.allclose(amp, fp32, rtol=0.05, atol=0.05 * fp32.abs().mean())


def test_the_planner_picks_the_plan_of_a_plain_reference():
    # imagined_return rolls out with RSSM.img_step_planning; a plain rollout with img_step and
    # the same seed ranks the candidates alike, so CEM returns the same plan (issue 12)
    nets, start = tiny_world_model()

    def plain_return(actions):
        s = State(*(x.expand(actions.shape[0], -1) for x in start))
        total = torch.zeros(actions.shape[0])
        for t in range(actions.shape[1]):
            s = nets.rssm.img_step(s, actions[:, t])
            total = total + nets.reward_mean(torch.cat([s.stoch, s.deter], -1))
        return total

    plans = []
    compiled = Rollout(nets, compiled=True)  # --compile: through torch.compile, its form
    for objective in (plain_return, lambda a: imagined_return(nets, start, a),
                      lambda a: compiled(start, a)):
        torch.manual_seed(2)  # the draws of u_t
        with torch.no_grad():
            plans.append(cem(objective, 6, 2, iters=5, candidates=200, top=20,
                             generator=torch.Generator().manual_seed(3)))
    assert plans[0].abs().sum() > 0
    assert compiled.compiled and compiled.compiled_once  # it compiled: no fallback
    for plan in plans[1:]:
        assert torch.allclose(plans[0], plan, atol=1e-5), (plans[0] - plan).abs().max()


def test_the_compiled_form_multiplies_h_0_by_w_hh_once_for_all_candidates():
    # imagined_return(compiled=True) keeps h_0 at its one row: the first step's W_hh h_0 is one
    # (1 x D) product, broadcast to the J candidates, where the eager form makes J equal ones;
    # every other product and the returns stay the same
    import timing
    nets, start = tiny_world_model()
    J, H, D = 64, 5, nets.rssm.deter_size
    actions = torch.rand(J, H, 2) * 2 - 1
    returns, flops = [], []
    for compiled in (False, True):
        torch.manual_seed(1)
        with torch.no_grad():
            returns.append(imagined_return(nets, start, actions, compiled))
            flops.append(timing.flops_of(lambda: imagined_return(nets, start, actions, compiled)))
    assert flops[0] - flops[1] == (J - 1) * 2 * D * 3 * D  # W_hh is (3D, D)
    assert torch.allclose(*returns, atol=1e-6), (returns[0] - returns[1]).abs().max()


def test_the_amp_rollout_of_bfloat16_copies_returns_what_autocast_does_to_the_bit():
    # --amp: Rollout keeps the RSSM and reward head in bfloat16 (no weight casts in the 1,000
    # products an action); under autocast the returns equal those of the float32 networks
    # exactly, as long as the copy is refreshed after the networks change
    nets, start = tiny_world_model()
    actions = torch.rand(64, 5, 2) * 2 - 1
    rollout = Rollout(nets, amp=True)

    def both():
        out = []
        for fn in (lambda: imagined_return(nets, start, actions), lambda: rollout(start, actions)):
            torch.manual_seed(1)
            with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
                out.append(fn())
        return out
    rollout.refresh()
    a, b = both()
    assert a.dtype == b.dtype == torch.float32 and torch.equal(a, b)
    assert {p.dtype for p in rollout.nets.parameters()} == {torch.bfloat16}
    with torch.no_grad():  # as an update moves the weights
        nets.reward[0].weight.add_(0.5)
    a, b = both()
    assert not torch.equal(a, b)  # the stale copy
    rollout.refresh()
    a, b = both()
    assert torch.equal(a, b)


def test_the_compiled_amp_rollout_returns_what_the_eager_one_does_within_bfloat16_rounding():
    # --amp --compile: the compiled form adds each float32 bias after its bfloat16 product
    # (rssm.unfused), one rounding more per layer than the eager --amp rollout's fused
    # products; its returns stay within bfloat16's rounding of those, the same draws of u_t
    nets, start = tiny_world_model()
    actions = torch.rand(64, 5, 2) * 2 - 1
    returns, rollouts = [], (Rollout(nets, amp=True), Rollout(nets, amp=True, compiled=True))
    dtypes = {n: p.dtype for n, p in rollouts[1].nets.named_parameters()}
    assert {d for n, d in dtypes.items() if "weight" in n} == {torch.bfloat16}
    assert {d for n, d in dtypes.items() if "bias" in n} == {torch.float32}
    for rollout in rollouts:
        torch.manual_seed(1)
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
            returns.append(rollout(start, actions))
    eager, compiled = returns
    assert rollouts[1].compiled_once  # it compiled: no fallback
    assert compiled.dtype == torch.float32 and not torch.equal(eager, compiled)
    scale = eager.abs().mean()
    assert torch.allclose(eager, compiled, rtol=0.02, atol=0.02 * scale), \
        ((eager - compiled).abs().max(), scale)


@pytest.mark.parametrize("compiled", [False, True])
def test_the_int8_rollout_stays_within_int8_rounding_and_follows_the_networks(compiled):
    # --plan-int8: an int8.Int8Weight for each product but the reward head's last, the biases
    # float32; returns near float32's (within 2% of their mean size, not equal), the same
    # draws of u_t; refreshed, the copy follows the networks as an update moves them
    from int8 import Int8Weight
    nets, start = tiny_world_model()
    actions = torch.rand(64, 5, 2) * 2 - 1
    rollout = Rollout(nets, compiled=compiled, int8=True)
    quantized = {n for n, m in rollout.nets.named_modules() if isinstance(m, Int8Weight)}
    assert quantized == {"rssm.cell.weight_ih", "rssm.cell.weight_hh",
                         "rssm.transition_in.0.weight", "rssm.prior_net.0.weight",
                         "rssm.prior_net.2.weight", "reward.0.weight", "reward.2.weight",
                         "reward.4.weight"}
    bounds = {n: rollout.nets.get_submodule(n).bound for n in quantized}
    assert {n for n, b in bounds.items() if b is not None} == {"rssm.cell.weight_hh",
                                                              "rssm.prior_net.0.weight"}
    assert {p.dtype for p in rollout.nets.parameters()} == {torch.float32}
    assert isinstance(rollout.nets.reward[6].weight, torch.nn.Parameter)

    def returns(fn):
        torch.manual_seed(1)
        with torch.no_grad():
            return fn()
    fp32 = returns(lambda: imagined_return(nets, start, actions))
    got = returns(lambda: rollout(start, actions))
    assert rollout.compiled_once == compiled  # it compiled: no fallback
    scale = fp32.abs().mean()
    assert got.dtype == torch.float32 and not torch.equal(got, fp32)
    assert torch.allclose(got, fp32, rtol=0, atol=0.02 * scale), ((got - fp32).abs().max(), scale)
    with torch.no_grad():  # as an update moves the weights
        nets.reward[0].weight.add_(0.5)
        nets.reward[0].bias.add_(0.5)
    assert torch.equal(returns(lambda: rollout(start, actions)), got)  # the stale copy
    rollout.refresh()
    assert not torch.equal(returns(lambda: rollout(start, actions)), got)
    fresh = Rollout(nets, int8=True).nets  # the copy as it would be built from the moved nets
    for (name, mine), (_, theirs) in zip([*rollout.nets.named_parameters(),
                                          *rollout.nets.named_buffers()],
                                         [*fresh.named_parameters(), *fresh.named_buffers()],
                                         strict=True):
        assert torch.equal(mine, theirs), name


@pytest.mark.parametrize("compiled", [False, True])
def test_the_int8_planner_picks_the_plan_of_float32(compiled):
    # on a small fixed model with a fixed seed, int8's rounding leaves the ranking of the
    # candidates as it was, so CEM returns float32's plan (issue 12's test of a fast planner)
    nets, start = tiny_world_model()
    plans = []
    for rollout in (Rollout(nets), Rollout(nets, compiled=compiled, int8=True)):
        torch.manual_seed(2)
        with torch.no_grad():
            plans.append(cem(lambda a: rollout(start, a), 6, 2, iters=5, candidates=200, top=20,
                             generator=torch.Generator().manual_seed(3)))
    assert plans[0].abs().sum() > 0
    assert torch.allclose(*plans, atol=1e-5), (plans[0] - plans[1]).abs().max()


def test_plan_int8_config_refuses_a_second_precision_and_the_gpu(monkeypatch, capsys):
    import fenet
    import train
    with pytest.raises(ValueError, match="--plan-int8 and --plan-amp are two precisions"):
        BaselineConfig(plan_int8=True, plan_amp=True).resolved()
    with pytest.raises(ValueError, match="--plan-int8: its int8 products .* are for the CPU"):
        BaselineConfig(plan_int8=True, device="cuda").resolved()
    monkeypatch.setattr(fenet, "native_bfloat16", lambda device: True)
    monkeypatch.setattr(baselines, "native_int8", lambda device: True)  # AVX512_VNNI, say
    parsed = train.parse(["--agent", "planet", "--tiny", "--amp", "--plan-int8"], BaselineConfig)
    agent = baselines.PlaNetAgent(parsed[0].resolved(parsed[3]), (64, 64, 3), 2)
    assert agent.episode_scalars() == {"plan/bfloat16": 0.0, "plan/int8": 1.0}
    assert agent.nets.encoder.amp and agent.rollout.int8  # --amp keeps its convolutions
    assert "--plan-int8 without --compile" in capsys.readouterr().err  # it pays compiled only
    agent.reset()
    action = agent.act(np.zeros((64, 64, 3), np.uint8), False, np.random.default_rng(0))
    assert action.shape == (2,) and np.isfinite(action).all()


def test_plan_int8_plans_in_float32_where_the_cpu_has_no_int8_products(monkeypatch, capsys):
    # an AVX2-only CPU, where torch._int_mm took 31x float32's time (int8.native_int8)
    import train
    monkeypatch.setattr(baselines, "native_int8", lambda device: False)
    parsed = train.parse(["--agent", "planet", "--tiny", "--plan-int8", "--compile"],
                         BaselineConfig)
    agent = baselines.PlaNetAgent(parsed[0].resolved(parsed[3]), (24,), 2)
    err = capsys.readouterr().err
    assert "--plan-int8: this CPU has no AVX512_VNNI" in err and "plans in float32" in err
    assert "without --compile" not in err
    assert not agent.rollout.int8 and agent.rollout.nets is agent.nets  # float32: no copy
    assert agent.episode_scalars() == {"plan/bfloat16": 0.0, "plan/int8": 0.0}
    agent.rollout = baselines.Rollout(agent.nets)  # uncompiled, as the plain one: to the bit
    assert_plans_as_float32(agent)


def test_native_int8_reads_torchs_avx512_vnni_probe(monkeypatch):
    from int8 import native_int8
    for vnni in (True, False):
        monkeypatch.setattr(torch.cpu, "_is_vnni_supported", lambda: vnni, raising=False)
        assert native_int8("cpu") == vnni
        assert not native_int8("meta")  # only a CPU
    monkeypatch.delattr(torch.cpu, "_is_vnni_supported", raising=False)
    assert not native_int8("cpu")  # a torch without the probe: assume none


def test_a_compiler_that_fails_falls_back_to_the_plain_rollout_once(capsys):
    # --compile on a machine where torch.compile cannot build the rollout (its first call):
    # one line on stderr, then the uncompiled rollout's returns; later errors are not hidden
    nets, start = tiny_world_model()
    actions = torch.rand(16, 3, 2) * 2 - 1
    rollout = Rollout(nets, compiled=True)

    def broken(*args):
        raise RuntimeError("no C++ compiler here\nmore")
    rollout.fn = broken
    torch.manual_seed(1)
    with torch.no_grad():
        got = rollout(start, actions)
    torch.manual_seed(1)
    with torch.no_grad():
        assert torch.equal(got, imagined_return(nets, start, actions))
    err = capsys.readouterr().err
    assert "torch.compile failed" in err and "no C++ compiler here" in err and "more" not in err
    assert rollout.fn is imagined_return and not rollout.compiled
    int8 = Rollout(nets, compiled=True, int8=True)  # falls back to its own form, uncompiled
    int8.fn = broken
    torch.manual_seed(1)
    with torch.no_grad():
        got = int8(start, actions)
    assert int8.fn is int8.plain and not int8.compiled and int8.plain.keywords["compiled"]
    torch.manual_seed(1)
    with torch.no_grad():
        assert torch.equal(got, Rollout(nets, int8=True)(start, actions))
    ok = Rollout(nets, compiled=True)
    ok.fn = lambda *args: torch.zeros(16)
    ok(start, actions)
    ok.fn = broken  # after a first call that compiled and ran
    with pytest.raises(RuntimeError, match="no C"):
        ok(start, actions)



@pytest.mark.parametrize("flags,message", [
    (dict(top_candidates=20, candidates=16), "--top-candidates 20 must be at most --candidates 16"),
    (dict(optimisation_iters=0), "--optimisation-iters must be >= 1"),
    (dict(agent="planet_demos", seed_episodes=0), "--agent planet_demos draws chunks of D_A"),
    (dict(agent="planet", seed_episodes=-2), "--seed-episodes -2 must be >= 0"),
])
def test_bad_planner_and_replay_settings_are_refused_naming_the_flag(flags, message):
    with pytest.raises(ValueError, match=message):
        BaselineConfig(**flags).resolved()


def test_the_least_planner_settings_are_allowed():
    cfg = BaselineConfig(planning_horizon=1, optimisation_iters=1, candidates=4,
                         top_candidates=4).resolved()  # K = J: CEM refits to all of them
    assert (cfg.planning_horizon, cfg.optimisation_iters, cfg.top_candidates) == (1, 1, 4)


def test_behavioural_cloning_needs_no_seed_episodes():
    for agent in ("bc_rnn", "bc_rnn_decoder"):
        assert BaselineConfig(agent=agent, seed_episodes=0).resolved().seed_episodes == 0


@pytest.mark.parametrize("agent", ["planet", "bc_rnn"])
def test_exploring_adds_the_runs_own_gaussian_noise_to_the_action_and_clips(agent):
    """act(explore=True, rng): the action acted without noise, plus Normal(0, expl_noise)
    drawn from the run's generator `rng`, clipped to [-1, 1]; the same draws give the same
    action."""
    cfg = BaselineConfig(agent=agent, obs="state", tiny=True, expl_noise=0.5).resolved()
    a = baselines.BaselineAgent(cfg, (5,), 3)
    obs = np.random.default_rng(0).normal(size=5).astype(np.float32)

    def act(explore, rng):
        a.reset()
        torch.manual_seed(0)  # CEM's draws
        return a.act(obs, explore, rng)
    plain = act(False, np.random.default_rng(1))
    want = np.clip(plain + np.random.default_rng(1).normal(0.0, 0.5, 3), -1, 1)
    np.testing.assert_allclose(act(True, np.random.default_rng(1)), want, atol=1e-6)
    np.testing.assert_array_equal(act(False, np.random.default_rng(2)), plain)  # no noise


def test_baselines_help_is_its_own(capsys):
    with pytest.raises(SystemExit) as e:
        baselines.main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and baselines.__doc__.strip().splitlines()[0] in out
    assert "--agent" in out


@pytest.mark.parametrize("agent,warned", [
    ("bc_rnn", "--mode, --candidates, --plan-amp; ignoring them"),
    ("planet", "--mode; ignoring it")])
def test_a_flag_the_agent_never_reads_is_a_warning(agent, warned, monkeypatch, tmp_path, capsys):
    import train
    monkeypatch.setattr(train, "train", lambda *a, **k: None)  # the warning comes first
    baselines.main(["--agent", agent, "--tiny", "--mode", "rl_only", "--candidates", "5",
                    "--plan-amp", "--logdir", str(tmp_path)])
    assert f"warning: --agent {agent} does not use {warned}\n" in \
        capsys.readouterr().err
