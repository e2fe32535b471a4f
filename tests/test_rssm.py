import numpy as np
import pytest
import torch

from config import Config
from helpers import random_batch, tiny_cfg
from rssm import (ConvDecoder, ConvEncoder, Networks, Standardize, State, deconv_as_conv,
                  get_feat)


def test_conv_encoder_decoder_paper_sizes():
    enc, dec = ConvEncoder(32), ConvDecoder(230, 32)
    x = torch.zeros(2, 5, 64, 64, 3)
    assert enc(x).shape == (2, 5, 1024)  # 32-64-128-256, k4 s2 -> 1024
    assert dec(torch.zeros(2, 5, 230)).shape == (2, 5, 64, 64, 3)  # 128-64-32-3, k 5,5,6,6
    channels = [m.out_channels for m in enc.net if isinstance(m, torch.nn.Conv2d)]
    kernels = [m.kernel_size[0] for m in dec.net if isinstance(m, torch.nn.ConvTranspose2d)]
    assert channels == [32, 64, 128, 256] and kernels == [5, 5, 6, 6]
    # each convolution but the decoder's last followed by a ReLU; kernel 4, stride 2 in
    conv, deconv, relu = torch.nn.Conv2d, torch.nn.ConvTranspose2d, torch.nn.ReLU
    assert [type(m) for m in enc.net] == [conv, relu] * 4 + [torch.nn.Flatten]
    assert [type(m) for m in dec.net] == [deconv, relu] * 3 + [deconv]
    assert {(m.kernel_size, m.stride) for m in enc.net if isinstance(m, conv)} == {((4, 4),
                                                                                     (2, 2))}
    assert [(m.out_channels, m.stride) for m in dec.net if isinstance(m, deconv)] == [
        (128, (2, 2)), (64, (2, 2)), (32, (2, 2)), (3, (2, 2))]


@pytest.mark.parametrize("obs_shape", [(5,), (64, 64, 3)])
def test_every_network_shape(obs_shape):
    cfg = tiny_cfg()
    nets = Networks(cfg, obs_shape, action_dim=2)
    b = random_batch(obs_shape)
    embed = nets.embed(b["obs"])
    assert embed.shape == (3, 8, nets.encoder.out_size)
    posts, priors = nets.rssm.observe(nets.posterior_input(nets.standardize(b["obs"])),
                                      b["action"])
    S, D = cfg.stoch_size, cfg.deter_size
    for s in (posts, priors):
        assert s.mean.shape == s.std.shape == s.stoch.shape == (3, 8, S)
        assert s.deter.shape == (3, 8, D) and bool((s.std >= cfg.min_std).all())
    feat = get_feat(posts)
    assert nets.decoder(feat).shape == (3, 8, *obs_shape)
    assert nets.reward_mean(feat).shape == (3, 8)
    assert nets.prior_action(feat).shape == nets.posterior_action(feat).shape == (3, 8, 2)
    assert nets.posterior_action(feat * 100).abs().max() <= 1  # bounded to [-1, 1]
    assert nets.value_of(posts.stoch).shape == nets.value_of(posts.stoch, True).shape == (3, 8)


def test_paper_dense_layers():
    nets = Networks(Config(obs="state").resolved(), (5,), 2)  # paper sizes
    linears = [m for m in nets.policy_posterior if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [200, 200, 200, 2]  # three dense layers of 200
    assert nets.value[0].in_features == 30  # V sees u_t only


def test_the_rssm_layers_are_planets():
    """PlaNet's RSSM: [u_{t-1}, a_{t-1}] -> dense + ReLU -> GRU cell -> h_t; the prior and
    the posterior each dense + ReLU then dense to (mean, std); std = softplus + min_std. The
    config's sizes, std floor and bfloat16 flag reach the networks they name."""
    cfg = Config(obs="state", min_std=0.3).resolved()
    r = Networks(cfg, (5,), 2).rssm
    linear, relu = torch.nn.Linear, torch.nn.ReLU
    assert [type(m) for m in r.transition_in] == [linear, relu]
    assert r.transition_in[0].in_features == 30 + 2 and r.cell.hidden_size == 200
    for head, inputs in ((r.prior_net, 200), (r.posterior_net, 200 + 1024)):
        assert [type(m) for m in head] == [linear, relu, linear]
        assert (head[0].in_features, head[0].out_features, head[-1].out_features) == (
            inputs, 200, 60)
    assert r.min_std == 0.3
    pixels = Networks(Config(obs="pixels", amp=True).resolved(), (64, 64, 3), 2)
    assert pixels.encoder.amp and pixels.decoder.amp
    assert pixels.decoder.fc.out_features == 1024  # dense -> 1024, then the deconvolutions


def test_parameter_groups_partition_and_are_named():
    nets = Networks(tiny_cfg(), (5,), 2)
    groups = nets.param_groups()
    assert set(groups) == {"theta", "phi", "psi", "omega"}
    ids = {name: {id(p) for p in ps} for name, ps in groups.items()}
    assert {id(p) for p in nets.rssm.posterior_net.parameters()} <= ids["phi"]
    assert {id(p) for p in nets.encoder.parameters()} <= ids["phi"]
    assert {id(p) for p in nets.rssm.prior_net.parameters()} <= ids["theta"]
    assert {id(p) for p in nets.policy_prior.parameters()} <= ids["theta"]
    assert {id(p) for p in nets.policy_posterior.parameters()} == ids["psi"]
    assert not {id(p) for p in nets.value_target.parameters()} & set().union(*ids.values())


def test_observe_is_causal_in_time():
    nets = Networks(tiny_cfg(), (5,), 2)
    b = random_batch((5,))
    torch.manual_seed(0)
    a, _ = nets.rssm.observe(nets.posterior_input(b["obs"]), b["action"])
    b["action"][:, 3] += 1.0  # a_2, consumed by h_3
    torch.manual_seed(0)
    c, _ = nets.rssm.observe(nets.posterior_input(b["obs"]), b["action"])
    assert torch.equal(a.deter[:, :3], c.deter[:, :3])
    assert not torch.allclose(a.deter[:, 3], c.deter[:, 3])


def test_target_update_rate():
    nets = Networks(tiny_cfg(), (5,), 2)
    for p in nets.value.parameters():
        torch.nn.init.constant_(p, 1.0)
    for p in nets.value_target.parameters():
        torch.nn.init.constant_(p, 0.0)
    nets.update_target(0.01)
    assert all(torch.allclose(p, torch.full_like(p, 0.01)) for p in nets.value_target.parameters())


def test_bfloat16_autocast_keeps_float32_outputs_close():
    torch.manual_seed(0)
    enc, dec = ConvEncoder(4), ConvDecoder(10, 4)
    x, f = torch.rand(2, 64, 64, 3) - 0.5, torch.randn(2, 10)
    ref_e, ref_d = enc(x), dec(f)
    enc.amp = dec.amp = True
    e, d = enc(x), dec(f)
    assert e.dtype == d.dtype == torch.float32
    torch.testing.assert_close(e, ref_e, atol=0.05, rtol=0.05)
    torch.testing.assert_close(d, ref_d, atol=0.05, rtol=0.05)
    assert not torch.equal(e, ref_e)  # bfloat16 really ran


def test_standardize_states_and_pixels():
    s = Standardize((3,))
    x = torch.tensor([[1.0, 2.0, 3.0]])
    assert torch.equal(s(x), x)  # identity until fitted
    s.fit(np.array([1.0, 0.0, 3.0]), np.array([2.0, 4.0, 0.0]))
    torch.testing.assert_close(s(x), torch.tensor([[0.0, 0.5, 0.0]]))
    assert float(s.std[2]) == pytest.approx(0.01)  # a constant dimension stays finite
    s.fit(np.zeros(3), np.array([0.005, 0.011, 2.0]))  # floored at 0.01, and only below it
    torch.testing.assert_close(s.std, torch.tensor([0.01, 0.011, 2.0]))
    image = torch.full((2, 64, 64, 3), 255, dtype=torch.uint8)
    assert float(Standardize((64, 64, 3))(image).max()) == 0.5  # pixels: fixed scale
    image = torch.arange(256, dtype=torch.uint8).repeat(3)
    assert torch.equal(Standardize((64, 64, 3))(image), image.float() / 255.0 - 0.5)
    assert image.max() == 255  # the input is left as it was


def test_standardization_travels_with_the_networks():
    cfg = tiny_cfg()
    a, b = Networks(cfg, (3,), 2), Networks(cfg, (3,), 2)
    a.standardize.fit(np.ones(3), 2 * np.ones(3))
    b.load_state_dict(a.state_dict())
    torch.testing.assert_close(b.standardize.mean, torch.ones(3))
    torch.testing.assert_close(b.embed(torch.ones(1, 3)), a.embed(torch.ones(1, 3)))


def test_observe_restarts_the_state_where_an_episode_begins():
    cfg = tiny_cfg()
    nets = Networks(cfg, (5,), 2)
    b = random_batch((5,))
    embed = nets.posterior_input(b["obs"])  # W_e e(o_t)
    first = torch.zeros(3, 8, dtype=torch.bool)
    first[1, 4] = True  # chunk 1: the episode starts at row 4
    posts, _ = nets.rssm.observe(embed, b["action"], is_first=first)
    fresh, _ = nets.rssm.obs_step(nets.rssm.initial(1), b["action"][1:2, 4], embed[1:2, 4])
    torch.testing.assert_close(posts.deter[1, 4], fresh.deter[0])  # as Agent.reset starts
    torch.testing.assert_close(posts.mean[1, 4], fresh.mean[0])
    torch.manual_seed(0)
    plain, _ = nets.rssm.observe(embed, b["action"])
    torch.manual_seed(0)
    marked, _ = nets.rssm.observe(embed, b["action"], is_first=first)
    torch.testing.assert_close(plain.deter[0], marked.deter[0])  # other chunks unchanged
    assert not torch.allclose(plain.deter[1, 4:], marked.deter[1, 4:])


def test_observe_equals_the_plain_posterior_layer_step_by_step(monkeypatch):
    # observe takes W_e e(o_t) for all t at once, and a state encoder folds W_e into its last
    # layer; the plain reading applies the encoder, then nn.Linear to [h_t; e_t] at every step.
    # Same means, stds and gradients, for both encoders.
    monkeypatch.setattr(torch, "randn_like", torch.zeros_like)  # u_t = mean: comparable
    for obs_shape in ((5,), (64, 64, 3)):
        nets = Networks(tiny_cfg(), obs_shape, 2)
        r, b = nets.rssm, random_batch(obs_shape)
        params = [*r.parameters(), *nets.encoder.parameters()]
        first = torch.zeros(3, 8, dtype=torch.bool)
        first[1, 4] = True
        posts, _ = r.observe(nets.posterior_input(nets.standardize(b["obs"])), b["action"],
                             is_first=first)
        fast = torch.autograd.grad(posts.mean.sum() + posts.std.sum(), params, allow_unused=True)
        embed, state, means, stds = nets.embed(b["obs"]), r.initial(3), [], []
        for t in range(8):
            state = State(*(torch.where(first[:, t, None], x0, x) for x, x0 in
                            zip(state, r.initial(3))))
            prior = r.img_step(state, b["action"][:, t])
            mean, std = r.posterior_net(torch.cat([prior.deter, embed[:, t]], -1)).chunk(2, -1)
            std = torch.nn.functional.softplus(std) + r.min_std
            state = State(mean, std, mean, prior.deter)
            means.append(mean)
            stds.append(std)
        plain = torch.autograd.grad(sum(m.sum() + s.sum() for m, s in zip(means, stds)), params,
                                    allow_unused=True)
        assert torch.allclose(posts.mean, torch.stack(means, 1), atol=1e-5)
        assert torch.allclose(posts.std, torch.stack(stds, 1), atol=1e-5)
        assert sum(g is not None for g in fast) >= 10  # transition, GRU, posterior, encoder
        for g_fast, g_plain in zip(fast, plain):
            assert (g_fast is None) == (g_plain is None)
            assert g_fast is None or torch.allclose(g_fast, g_plain, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("rows", [1, 400])  # below and above where folding W_e pays
def test_state_encoder_projection_in_either_order_equals_the_plain_one(rows):
    torch.manual_seed(0)
    nets = Networks(Config(obs="state").resolved(), (5,), 2)  # paper sizes: embed 1024
    x, w = torch.randn(rows, 5), nets.rssm.embed_weight()
    params = [*nets.encoder.parameters(), nets.rssm.posterior_net[0].weight]
    fast = nets.encoder.project(x, w)
    plain = torch.nn.functional.linear(nets.encoder(x), w)
    assert torch.allclose(fast, plain, atol=1e-5)
    g_fast = torch.autograd.grad(fast.square().sum(), params)
    g_plain = torch.autograd.grad(plain.square().sum(), params)
    for a, b in zip(g_fast, g_plain):
        assert torch.allclose(a, b, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("compiled", [False, True])  # eager's in-place gates; compile's form
@pytest.mark.parametrize("sizes", [dict(stoch=4, deter=8, hidden=16), dict()])  # tiny; paper
def test_planning_step_equals_the_plain_prior_step(sizes, compiled):
    # RSSM.img_step_planning (PlaNet's CEM rollout) writes nn.GRUCell's gates out by hand and
    # tanh as 2 sigmoid(2x) - 1, in place, or out of place with each bias added apart
    # (rssm.unfused): the same h_t, the same p_theta(u_t|h_t) and, drawn with the same
    # generator state, the same u_t as img_step, up to float rounding
    from rssm import RSSM
    torch.manual_seed(0)
    r = RSSM(action_dim=3, embed_size=10, **sizes)
    J = 64
    prev = State(torch.randn(J, r.stoch_size), torch.rand(J, r.stoch_size) + 0.1,
                 torch.randn(J, r.stoch_size), 2 * torch.randn(J, r.deter_size))
    action = torch.rand(J, 3) * 2 - 1
    torch.manual_seed(1)
    with torch.no_grad():
        plain = r.img_step(prev, action)
    torch.manual_seed(1)
    fast = r.img_step_planning(prev, action, compiled)
    for name, a, b in zip(State._fields, plain, fast):
        assert a.shape == b.shape, name
        assert torch.allclose(a, b, atol=1e-5, rtol=1e-5), (name, (a - b).abs().max())
    assert not torch.equal(plain.deter, prev.deter)  # it stepped


def test_the_gru_state_stays_within_one_from_the_initial_state():
    # --plan-int8 multiplies h_t at a fixed scale, |h_t| <= 1 (baselines._rollout_weights): from
    # h = 0, each step mixes tanh's n and h_{t-1}, whatever the inputs; filtered or imagined
    from rssm import RSSM
    torch.manual_seed(0)
    r = RSSM(action_dim=3, embed_size=10, stoch=4, deter=8, hidden=16)
    with torch.no_grad():
        for p in r.parameters():
            p.mul_(50)  # saturated gates
        state, peaks = r.initial(32), []
        for t in range(20):
            action = 100 * torch.randn(32, 3)
            if t % 2:
                state, _ = r.obs_step(state, action, 100 * torch.randn(32, 16))
            else:
                state = r.img_step_planning(state, action, compiled=t % 4 == 0)
            peaks.append(state.deter.abs().max())
    assert max(peaks) <= 1.0 and max(peaks) > 0.99, peaks  # at the bound, never beyond it


def test_decoder_first_and_last_layers_rewritten_equal_the_deconvolutions():
    torch.manual_seed(0)
    dec = ConvDecoder(10, 4)
    feat = torch.randn(3, 2, 10)
    out = dec(feat)  # the product path
    x = dec.fc(feat.reshape(-1, 10))[:, :, None, None]
    ref = dec.net(x).permute(0, 2, 3, 1).reshape(3, 2, 64, 64, 3)  # nn.ConvTranspose2d, all 4
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    grads = torch.autograd.grad((out * ref.detach().sin()).sum(), list(dec.parameters()))
    ref_grads = torch.autograd.grad((ref * ref.detach().sin()).sum(), list(dec.parameters()))
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, atol=1e-5, rtol=1e-5)
    assert dec.first_deconv(x[:, :, 0, 0]).shape == (6, 16, 5, 5)


def test_conv_nets_take_a_cpu_batch_in_pieces_below_the_mmap_threshold_the_same_map():
    import copy
    from rssm import MMAP_THRESHOLD
    enc, dec = ConvEncoder(32), ConvDecoder(230, 32)
    # the largest activation of a piece: the encoder's first conv, the decoder's third deconv
    assert (enc.frames, dec.frames) == (272, 291)
    assert 4 * 32 * 31 * 31 * 272 <= MMAP_THRESHOLD < 4 * 32 * 31 * 31 * 273
    assert 4 * 32 * 30 * 30 * 291 <= MMAP_THRESHOLD < 4 * 32 * 30 * 30 * 292
    torch.manual_seed(2)
    enc, dec = ConvEncoder(4), ConvDecoder(10, 4)
    whole_enc, whole_dec = copy.deepcopy(enc), copy.deepcopy(dec)
    enc.frames = dec.frames = 2  # 7 frames: pieces of 2, 2, 2 and 1
    whole_enc.frames = whole_dec.frames = 7
    calls = []
    enc.net.register_forward_hook(lambda m, i, o: calls.append(("enc", len(i[0]))))
    dec.net[2].register_forward_pre_hook(lambda m, i: calls.append(("dec", len(i[0]))))
    obs, feat = torch.rand(7, 64, 64, 3), torch.randn(7, 10)
    outs = enc(obs), dec(feat)
    assert calls == [("enc", 2)] * 3 + [("enc", 1)] + [("dec", 2)] * 3 + [("dec", 1)]
    refs = whole_enc(obs), whole_dec(feat)
    assert len(calls) == 8  # the whole batch: no pieces
    for out, ref, a, b in zip(outs, refs, (enc, dec), (whole_enc, whole_dec)):
        torch.testing.assert_close(out, ref, atol=1e-6, rtol=1e-5)
        g = torch.randn_like(ref)
        grads = torch.autograd.grad(out, list(a.parameters()), g)
        for x, y in zip(grads, torch.autograd.grad(ref, list(b.parameters()), g)):
            torch.testing.assert_close(x, y, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("ci, co, k, h, w", [(3, 2, 6, 5, 7), (4, 5, 4, 1, 3), (2, 3, 2, 4, 4)])
def test_stride_2_deconvolution_as_a_shuffled_convolution(ci, co, k, h, w):
    torch.manual_seed(1)
    deconv = torch.nn.ConvTranspose2d(ci, co, k, 2)
    x = torch.randn(2, ci, h, w, requires_grad=True)
    out, ref = deconv_as_conv(x, deconv), deconv(x)
    assert out.shape == ref.shape == (2, co, 2 * h + k - 2, 2 * w + k - 2)
    torch.testing.assert_close(out, ref, atol=1e-5, rtol=1e-5)
    g = torch.randn_like(ref)
    grads = torch.autograd.grad(out, [x, *deconv.parameters()], g)
    ref_grads = torch.autograd.grad(ref, [x, *deconv.parameters()], g)
    for a, b in zip(grads, ref_grads):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-5)
    with pytest.raises(AssertionError):  # odd kernels have no 4-parity split of equal size
        deconv_as_conv(x, torch.nn.ConvTranspose2d(ci, co, 5, 2))


def test_a_bfloat16_state_draw_is_torchs_own_bfloat16_draw():
    # _gaussian draws u_t's noise in float32 and rounds it (faster on a CPU): under --amp's
    # autocast the same numbers as torch's bfloat16 draw from the same generator state
    from rssm import RSSM
    r = RSSM(action_dim=3, embed_size=10, stoch=4, deter=8, hidden=16)
    out = torch.randn(500, 8).to(torch.bfloat16)
    torch.manual_seed(4)
    s = r._gaussian(out, None)
    assert s.stoch.dtype == torch.bfloat16
    torch.manual_seed(4)
    noise = torch.randn(500, 4, dtype=torch.bfloat16)
    assert torch.equal(s.stoch, s.mean + s.std * noise)
