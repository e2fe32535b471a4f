"""beliefs.believe against the same computation written out step by step, on tiny networks with
standardised states: which state each prediction decodes, in the observation's own units.
(tests/test_train.py draws beliefs of real runs.)"""
import numpy as np
import pytest
import torch

import beliefs
from config import Config
from helpers import kept_figures
from rssm import Networks, get_feat


def test_believe_filters_the_context_then_imagines_under_the_recorded_actions():
    torch.manual_seed(0)
    nets = Networks(Config(tiny=True, obs="state").resolved(), (5,), 2)
    with torch.no_grad():
        nets.standardize.mean.copy_(torch.arange(5.0))
        nets.standardize.std.copy_(torch.full((5,), 2.0))
    obs, act = torch.randn(1, 8, 5) * 2 + torch.arange(5.0), torch.rand(1, 8, 2) * 2 - 1
    torch.manual_seed(1)  # the states are drawn: the same draws for both
    belief = beliefs.believe(nets, {"obs": obs, "action": act}, context=3)
    torch.manual_seed(1)
    with torch.no_grad():  # by hand: u_t, h_t filtered on every row; imagined from row 2 on
        posts, _ = nets.rssm.observe(nets.posterior_input((obs - torch.arange(5.0)) / 2), act)
        feat = get_feat(posts)
        state = type(posts)(*(x[:, 2] for x in posts))
        imagined = []
        for t in range(3, 8):  # row t's action is a_{t-1}, the one taken into u_t
            state = nets.rssm.img_step(state, act[:, t])
            imagined.append(nets.decoder(get_feat(state))[0])
        recon = nets.decoder(feat)[0]
    units = lambda x: (x * 2 + torch.arange(5.0)).numpy()  # noqa: E731 - back to o_t's units
    np.testing.assert_allclose(belief["real"], obs[0].numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(belief["recon"], units(recon), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(belief["open_loop"][:3], units(recon[:3]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(belief["open_loop"][3:], units(torch.stack(imagined)), rtol=1e-5,
                               atol=1e-5)
    np.testing.assert_array_equal(belief["action"], act[0, 1:].numpy())  # a_0 .. a_6
    with torch.no_grad():
        np.testing.assert_allclose(belief["prior_action"], nets.prior_action(feat)[0, :-1].numpy(),
                                   rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(belief["posterior_action"],
                                   nets.posterior_action(feat)[0, :-1].numpy(), rtol=1e-5,
                                   atol=1e-6)
    assert not np.allclose(belief["prior_action"], belief["posterior_action"])
    assert belief["context"] == 3


def test_an_episode_is_believed_from_its_start_on_at_most_rows_rows():
    class Agent:  # what believe_episode asks of FENet's Agent
        nets = Networks(Config(tiny=True, obs="state").resolved(), (5,), 2)

        @staticmethod
        def batch_to_torch(batch, key):
            asked.append((key, {k: v.shape for k, v in batch.items()}))
            return {"obs": torch.as_tensor(batch[key]), "action": torch.as_tensor(batch["action"])}
    asked = []
    episode = {"state": np.random.rand(12, 5).astype(np.float32),
               "action": np.random.rand(12, 2).astype(np.float32)}
    belief = beliefs.believe_episode(Agent, episode, 8, "state")
    assert asked == [("state", {"state": (1, 8, 5), "action": (1, 8, 2)})]
    assert belief["real"].shape == (8, 5) and belief["context"] == 5
    np.testing.assert_allclose(belief["real"], episode["state"][:8], rtol=1e-5, atol=1e-5)
    short = beliefs.believe_episode(Agent, {k: v[:4] for k, v in episode.items()}, 8, "state")
    assert short["real"].shape == (4, 5) and short["context"] == 3  # the rows it has, 1 imagined


def test_images_return_to_zero_one_from_the_networks_centred_pixels():
    from types import SimpleNamespace
    x = torch.tensor([[-0.7, -0.5, 0.0, 0.25, 0.6]])
    np.testing.assert_allclose(beliefs._units(SimpleNamespace(pixels=True), x),
                               [[0.0, 0.0, 0.5, 0.75, 1.0]])  # clipped where decoders overshoot


def pixel_belief(L=12, context=5, size=64):
    rng = np.random.default_rng(0)
    return {**{k: rng.random((L, size, size, 3)) for k in ("real", "recon", "open_loop")},
            "action": rng.random((L - 1, 2)), "prior_action": rng.random((L - 1, 2)),
            "posterior_action": None, "context": context}


def test_belief_frames_put_chunks_side_by_side_with_a_red_bar_under_imagination():
    a, b = pixel_belief(L=7, context=2), pixel_belief(L=9, context=4)
    frames = beliefs.belief_frames([a, b])
    assert frames.shape == (7, 3 * 64 + 4, 2 * 64 + 2, 3) and frames.dtype == np.uint8
    np.testing.assert_array_equal(frames[3, 64:128, :64], (a["recon"][3] * 255).astype(np.uint8))
    np.testing.assert_array_equal(frames[3, 128:192, 66:], (b["open_loop"][3] * 255).astype(
        np.uint8))
    assert (frames[:, :, 64:66] == 255).all()  # the white gap between the two chunks
    bars = frames[:, 193, :, 0]  # the bar's red rows, under the open loop
    assert (bars[:2, :64] == 0).all() and (bars[2:, :64] == 255).all()  # a imagines from t=2
    assert (bars[:4, 66:] == 0).all() and (bars[4:, 66:] == 255).all()  # b from t=4
    assert (frames[:, 192, :64, 0] == 0).all() and (frames[:, 195, :64, 0] == 0).all()
    assert (frames[:, 193:195, :64, 1:] == 0).all()  # two red rows in a black bar of four


def test_a_strip_takes_every_kth_frame_up_to_its_columns():
    belief = pixel_belief(L=12)
    image, steps = beliefs.strip_image(belief, every=4)
    assert steps == [0, 4, 8] and image.shape == (3 * 64, 3 * 64, 3)
    np.testing.assert_array_equal(image[:64, 128:], belief["real"][8])
    assert beliefs.strip_image(belief, every=1, columns=5)[1] == [0, 1, 2, 3, 4]
    assert beliefs.strip_image(pixel_belief(L=60))[1] == list(range(0, 50, 5))  # by default


def test_the_state_plot_shows_the_dimensions_that_vary_most_and_every_action(tmp_path,
                                                                              monkeypatch):
    kept = kept_figures(monkeypatch)
    t = np.arange(10.0)[:, None]
    real = np.concatenate([t * 0, t * 3, t * 1, t * 2], 1)  # dimension 1 varies most, then 3
    belief = {"real": real, "recon": real + 1, "open_loop": real + 2, "context": 4,
              "action": np.zeros((9, 3)), "prior_action": np.ones((9, 3)),
              "posterior_action": np.full((9, 3), 2.0)}
    wide = {**belief, **{k: np.tile(belief[k], 3) for k in ("real", "recon", "open_loop")}}
    beliefs.plot_state_beliefs(wide, list("abcdefghijkl"), tmp_path / "w.png")
    assert len(kept.pop().axes) == 2 * 8  # 8 dimensions by default, a column each
    out = beliefs.plot_state_beliefs(belief, ["a", "b", "c", "d"], tmp_path / "s.png", dims=2)
    assert out.read_bytes()[:4] == b"\x89PNG"
    [fig] = kept
    top, bottom = fig.axes[:3], fig.axes[3:]  # 3 columns: 2 dimensions, 3 actions
    assert [ax.get_title() for ax in top] == ["b", "d", ""] and not top[2].get_visible()
    lines = top[0].get_lines()
    np.testing.assert_array_equal(lines[0].get_ydata(), real[:, 1])
    np.testing.assert_array_equal(lines[2].get_ydata(), real[:, 1] + 2)
    assert [ln.get_label() for ln in lines[:3]] == ["real o_t", "posterior reconstruction",
                                                    "open loop (prior)"]
    assert list(lines[3].get_xdata()) == [3.5, 3.5]  # where imagination starts
    assert [ax.get_title() for ax in bottom] == ["action[0]", "action[1]", "action[2]"]
    assert [ln.get_label() for ln in bottom[2].get_lines()] == [
        "recorded a_t", "policy prior mean", "policy posterior mean"]
    assert list(bottom[0].get_lines()[2].get_ydata()) == [2.0] * 9


def test_the_pixel_strip_marks_the_first_imagined_column_and_the_actions_plot_skips_a_policy(
        tmp_path, monkeypatch):
    kept = kept_figures(monkeypatch)
    belief = pixel_belief(L=12, context=6)
    assert beliefs.pixel_strip(belief, tmp_path / "p.png", every=2).read_bytes()[:4] == b"\x89PNG"
    [ax] = kept[0].axes
    [red] = ax.get_lines()
    assert list(red.get_xdata()) == [3 * 64 - 0.5] * 2  # t=6, the fourth column, first imagined
    assert [t.get_text() for t in ax.get_xticklabels()] == [f"t={t}" for t in range(0, 12, 2)]
    assert list(ax.get_xticks()) == [32 + 64 * i for i in range(6)]  # each column's middle
    assert list(ax.get_yticks()) == [32, 96, 160]
    assert [t.get_text() for t in ax.get_yticklabels()] == [
        "real", "posterior\nreconstruction", "open loop\n(from t=6)"]
    beliefs.pixel_strip({**belief, "context": 11}, tmp_path / "q.png", every=5)
    assert not kept[1].axes[0].get_lines()  # no column is imagined: no line
    beliefs.pixel_strip(pixel_belief(L=60, context=6), tmp_path / "r.png")
    assert len(kept[2].axes[0].get_xticks()) == 10  # every 5th step, 10 columns by default
    assert list(kept[2].axes[0].get_lines()[0].get_xdata()) == [2 * 64 - 0.5] * 2  # t=10
    kept.pop()
    assert beliefs.plot_actions(belief, tmp_path / "a.png") == tmp_path / "a.png"
    axes = kept[2].axes
    assert [ax.get_title() for ax in axes] == ["action[0]", "action[1]"]
    assert [ln.get_label() for ln in axes[1].get_lines()] == ["recorded a_t", "policy prior mean"]
    np.testing.assert_array_equal(axes[1].get_lines()[1].get_ydata(), belief["prior_action"][:, 1])


def test_believe_takes_one_episode_and_a_context_inside_it():
    nets = Networks(Config(tiny=True, obs="state").resolved(), (5,), 2)
    obs, act = torch.randn(2, 6, 5), torch.rand(2, 6, 2) * 2 - 1
    assert beliefs.believe(nets, {"obs": obs[:1], "action": act[:1]}, context=1)["context"] == 1
    assert beliefs.believe(nets, {"obs": obs[:1], "action": act[:1]}, context=5)["context"] == 5
    for batch, context in ((slice(0, 2), 3), (slice(0, 1), 0), (slice(0, 1), 6)):
        with pytest.raises(AssertionError):  # two episodes; nothing filtered; nothing imagined
            beliefs.believe(nets, {"obs": obs[batch], "action": act[batch]}, context=context)
