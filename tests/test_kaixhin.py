"""kaixhin.py: Kaixhin/PlaNet's world-model step and planner as its main.py builds them, so that
bench.py times the same work as theirs (issue 12). The tests read the step's own models and
batch from its closure, and restate its main.py's loss, clip and Adam by hand."""
import warnings

import pytest
import torch
from torch.distributions import Normal, kl_divergence

import kaixhin
from helpers import KAIXHIN, needs_kaixhin


def test_a_folder_without_its_files_exits_naming_the_one_missing(tmp_path):
    with pytest.raises(SystemExit) as e:
        kaixhin.load(tmp_path)
    assert str(e.value) == (f"bench.py: --kaixhin {tmp_path}: no models.py there; give the folder "
                            "holding Kaixhin/PlaNet's models.py and planner.py")
    (tmp_path / "models.py").write_text("LOADED = 'models'\n")
    with pytest.raises(SystemExit, match=r"no planner\.py there"):
        kaixhin.load(tmp_path)
    (tmp_path / "planner.py").write_text("LOADED = 'planner'\n")
    models, planner = kaixhin.load(tmp_path)
    assert (models.LOADED, models.__name__) == ("models", "kaixhin_models")
    assert (planner.LOADED, planner.__name__) == ("planner", "kaixhin_planner")


def closure(fn):
    """The names a closure reads, to their values: the step's own models and batch."""
    return dict(zip(fn.__code__.co_freevars, (c.cell_contents for c in fn.__closure__)))


def shapes(*modules):
    return [tuple(p.shape) for m in modules for p in m.parameters()]


def papers_models(models, symbolic=True, size=17):
    """Their four models at PlaNet's sizes: belief 200, state 30, walker's 6 actions, hidden
    200, embedding 1024 (the observation's: `size` for states, None for pixels)."""
    return {"enc": models.Encoder(symbolic, size, 1024),
            "trans": models.TransitionModel(200, 30, 6, 200, 1024),
            "dec": models.ObservationModel(symbolic, size, 200, 30, 1024),
            "rew": models.RewardModel(200, 30, 200)}


@needs_kaixhin
@pytest.mark.parametrize("obs_shape", [(17,), (3, 64, 64)], ids=["state", "pixels"])
def test_the_world_model_step_is_their_main_pys(obs_shape, monkeypatch):
    models, _ = kaixhin.load(KAIXHIN)
    torch.manual_seed(0)
    B, L = 3, 4
    step = kaixhin.world_model_update(models, obs_shape, B, L, "cpu")
    c = closure(step)
    symbolic = len(obs_shape) == 1
    size = obs_shape[0] if symbolic else None
    names = ("enc", "trans", "dec", "rew")
    copies = papers_models(models, symbolic, size)  # for the same step by hand, below
    assert [shapes(c[name]) for name in names] == [shapes(copies[name]) for name in names]
    obs, act, reward = c["obs"], c["act"], c["reward"]
    assert obs.shape == (L, B, *obs_shape) and obs.min() < -1 < 1 < obs.max()  # randn
    assert act.shape == (L, B, 6) and act.min() < -0.2 and act.max() > 0.2
    assert -1 <= act.min() and act.max() <= 1
    assert reward.shape == (L, B) and 0 <= reward.min() and reward.max() < 1
    assert torch.equal(c["nonterminals"], torch.ones(L, B, 1))
    assert torch.equal(c["free_nats"], torch.tensor([3.0]))
    assert [g["lr"] for g in c["opt"].param_groups] == [1e-3]
    assert [g["eps"] for g in c["opt"].param_groups] == [1e-4]
    params = c["params"]
    assert [id(p) for p in params] == [id(p) for name in names for p in c[name].parameters()]
    assert [id(p) for p in c["opt"].param_groups[0]["params"]] == [id(p) for p in params]

    with torch.no_grad():  # a posterior far from the prior: KL above the 3 free nats (7.8-8.7)
        c["trans"].fc_state_posterior.bias[:30] += torch.linspace(0, 1, 30)

    # the same step by hand, on copies: their main.py's loss, clip at norm 1000, Adam
    for name in names:
        copies[name].load_state_dict(c[name].state_dict())
    enc, trans, dec, rew = (copies[name] for name in names)
    mine = [p for m in (enc, trans, dec, rew) for p in m.parameters()]
    opt = torch.optim.Adam(mine, lr=1e-3, eps=1e-4)
    torch.manual_seed(1)  # the transition draws its states: the same draws for both steps
    beliefs, _, prior_m, prior_s, post, post_m, post_s = trans(
        torch.zeros(B, 30), act[:-1], torch.zeros(B, 200),
        models.bottle(enc, (obs[1:],)), torch.ones(L - 1, B, 1))
    dims = tuple(range(2, obs.dim()))
    obs_loss = ((models.bottle(dec, (beliefs, post)) - obs[1:]) ** 2).sum(dim=dims).mean()
    rew_loss = ((models.bottle(rew, (beliefs, post)) - reward[:-1]) ** 2).mean()
    kl = kl_divergence(Normal(post_m, post_s), Normal(prior_m, prior_s)).sum(dim=2)
    (obs_loss + rew_loss + kl.clamp(min=3.0).mean()).backward()
    torch.nn.utils.clip_grad_norm_(mine, 1000.0)
    opt.step()

    clipped = []
    real_clip = torch.nn.utils.clip_grad_norm_
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", lambda ps, max_norm, norm_type=2.0: (
        clipped.append((max_norm, norm_type)) or real_clip(ps, max_norm, norm_type=norm_type)))
    torch.manual_seed(1)
    step()
    assert clipped == [(1000, 2)]
    for theirs, ours in zip(params, mine):
        torch.testing.assert_close(theirs.grad, ours.grad, rtol=1e-4, atol=1e-6)
        torch.testing.assert_close(theirs, ours, rtol=1e-5, atol=1e-7)


@needs_kaixhin
def test_the_world_model_step_is_built_and_runs_on_the_device_asked(monkeypatch):
    # "meta": not the CPU on any machine, and a step there mixes in no CPU tensor (its initial
    # belief and state are made in the step); meta tensors hold no values, so neither Normal's
    # argument checks nor the clip's norm can run
    models, _ = kaixhin.load(KAIXHIN)
    step = kaixhin.world_model_update(models, (17,), 2, 3, "meta")
    c = closure(step)
    tensors = [*c["params"], c["obs"], c["act"], c["reward"], c["nonterminals"], c["free_nats"]]
    assert {t.device.type for t in tensors} == {"meta"}
    assert c["dims"] == 2  # a state's squared errors summed over its one dimension
    monkeypatch.setattr(torch.distributions.Distribution, "_validate_args", False)
    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", lambda *args, **kwargs: None)
    step()
    assert {p.grad.device.type for p in c["params"]} == {"meta"}


@needs_kaixhin
def test_loading_silences_torch_jits_deprecation_of_their_torchscript_only():
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        models, _ = kaixhin.load(KAIXHIN)
        models.TransitionModel(200, 30, 6, 200, 1024)  # TorchScript: torch.jit warns, silenced
        assert seen == []
        warnings.warn("another deprecation", DeprecationWarning)
        warnings.warn_explicit("torch.jit's other warnings", UserWarning, "f.py", 1,
                               module="torch.jit")
    assert [str(w.message) for w in seen] == ["another deprecation", "torch.jit's other warnings"]


@needs_kaixhin
@pytest.mark.parametrize("tiny, sizes", [(False, (10, 1000, 100)), (True, (2, 50, 5))])
def test_the_planner_is_their_cem_at_the_papers_sizes_or_tiny(tiny, sizes):
    models, _ = kaixhin.load(KAIXHIN)
    made, calls = [], []

    class MPCPlanner:  # a stand-in for theirs: what it is built with and called on
        def __init__(self, *args):
            made.append(args)

        def __call__(self, belief, state):
            calls.append((belief, state, torch.is_grad_enabled()))

    act = kaixhin.planner_action(models, type("planner", (), {"MPCPlanner": MPCPlanner}), "meta",
                                 tiny)  # "meta": a device that is not the CPU on any machine
    (action_size, H, I, J, K, trans, rew, low, high), = made
    assert (action_size, H, (I, J, K), low, high) == (6, 12, sizes, -1.0, 1.0)
    papers = papers_models(models)
    assert (shapes(trans), shapes(rew)) == (shapes(papers["trans"]), shapes(papers["rew"]))
    assert calls == []
    act()
    act()
    (belief, state, grad), _ = calls
    assert {p.device.type for m in (trans, rew) for p in m.parameters()} == {"meta"}
    assert (belief.device.type, state.device.type) == ("meta", "meta")
    assert (belief.shape, state.shape) == ((1, 200), (1, 30))
    assert not grad  # planning builds no autograd graph
