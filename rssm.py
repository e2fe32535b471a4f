"""The networks of FENet (Sec. 3.3 table, Appendix A): PlaNet's Recurrent State Space Model, the
World Models encoder/decoder, and the dense heads.

    State prior             p_theta(u_t | h_t)            RSSM.prior        stochastic
    Observation likelihood  p_theta(o_t | u_t, h_t)       decoder           mean, fixed std
    Reward likelihood       p_theta(r_{t-1} | u_t, h_t)   reward            mean, fixed std
    State posterior         q_phi(u_t | h_t, o_t)         RSSM.posterior    stochastic
    Policy prior            p_theta(a_t | u_t, h_t)       policy_prior      mean, fixed std
    Policy posterior        q_psi(a_t | u_t, h_t)         policy_posterior  mean in [-1, 1]
    Value                   V_omega(u_t)                  value             sees u_t only
    Target value            V_omega_targ(u_t)             value_target      never trained

Appendix A makes the policies and likelihoods deterministic functions; we read each as the mean
of a Gaussian whose std is a config value (obs_std, reward_std, action_std), see losses.py.
Tensors are batch-major everywhere: (B, T, ...).
"""
import copy
import os
from typing import NamedTuple

import torch
from torch import nn
from torch.nn import functional as F


class State(NamedTuple):
    """RSSM state s_t = (u_t, h_t): u_t ~ N(mean, std) is `stoch`, h_t is `deter`."""
    mean: torch.Tensor   # (..., stoch)
    std: torch.Tensor    # (..., stoch)
    stoch: torch.Tensor  # (..., stoch)  u_t
    deter: torch.Tensor  # (..., deter)  h_t


def stack_states(states, dim=1):
    return State(*(torch.stack(x, dim) for x in zip(*states)))


def flatten_state(s):
    """(B, T, ...) -> (B*T, ...)"""
    return State(*(x.reshape(-1, x.shape[-1]) for x in s))


def get_feat(s):
    """[u_t, h_t], the input of every head that conditions on (u_t, h_t)."""
    return torch.cat([s.stoch, s.deter], -1)


def product(x, weight):
    """x W^T, for the CEM rollout's forms below: W a weight tensor, or an int8.Int8Weight that
    stands in for it in baselines.Rollout's int8 copy (--plan-int8), called on x."""
    return F.linear(x, weight) if isinstance(weight, torch.Tensor) else weight(x)


def unfused(layers, x):
    """An nn.Sequential of Linear and ReLU layers applied to x, each bias added after its
    product: the same function. For the compiled CEM rollout (--compile): with the float32
    biases that baselines.Rollout keeps beside bfloat16 weights (--plan-amp) or int8 ones
    (--plan-int8), torch.compile then adds each bias in the pass of the ReLU that follows, where
    a fused product first copies its bias into the output (NOTES.md section 8)."""
    for layer in layers:
        if isinstance(layer, nn.Linear):
            x = product(x, layer.weight) + layer.bias
        else:
            assert isinstance(layer, nn.ReLU), layer
            x = F.relu(x)
    return x


def mlp(inp, out, hidden, layers=3):
    """`layers` dense layers of `hidden` units with ReLU, then a linear output (Appendix A)."""
    mods, size = [], inp
    for _ in range(layers):
        mods += [nn.Linear(size, hidden), nn.ReLU()]
        size = hidden
    return nn.Sequential(*mods, nn.Linear(size, out))


def preprocess_image(image):
    """uint8 (..., 64, 64, 3) -> float in [-0.5, 0.5], as PlaNet."""
    return image.float().div_(255.0).sub_(0.5)  # in place on the fresh copy: 2x faster, same values


class Standardize(nn.Module):
    """o_t -> the input and reconstruction target of the networks.

    Images: uint8 -> [-0.5, 0.5] (preprocess_image), a fixed scale. State vectors: (o_t - m) / s
    with the per-dimension mean m and standard deviation s of D_E, or of the seed episodes when
    the run has no expert data (train.Run.fit_standardizer; NOTES decision 17). Until `fit` is
    called m = 0, s = 1, so --no-standardize feeds raw states. m and s are buffers: they travel
    in every checkpoint.
    """

    def __init__(self, obs_shape, min_std=1e-2):
        super().__init__()
        dims = 1 if len(obs_shape) == 3 else obs_shape[0]
        self.min_std = min_std
        self.register_buffer("mean", torch.zeros(dims))
        self.register_buffer("std", torch.ones(dims))

    @torch.no_grad()
    def fit(self, mean, std):
        """Set m and s (D,); s is floored at min_std so a constant dimension stays finite."""
        self.mean.copy_(torch.as_tensor(mean, dtype=torch.float32))
        self.std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp(min=self.min_std))

    def forward(self, obs):  # (..., 64, 64, 3) uint8 or (..., D) float -> float, same shape
        if obs.dtype == torch.uint8:
            return preprocess_image(obs)
        return (obs - self.mean) / self.std


def autocast(x, enabled):
    """bfloat16 autocast for the convolutions (cfg.amp); the losses stay in float32."""
    return torch.autocast(x.device.type, dtype=torch.bfloat16, enabled=enabled)


# oneDNN's instruction sets without bfloat16 dot products: ONEDNN_MAX_CPU_ISA capped at one of
# them (e.g. AVX2, to time an older CPU on a newer one) makes oneDNN emulate bfloat16 products
ONEDNN_WITHOUT_BFLOAT16 = {"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE",
                           "AVX512_CORE_VNNI"}
NOT_NATIVE = "no AMX or AVX512_BF16 that oneDNN may use"  # why, in the --amp messages


def native_bfloat16(device):
    """Whether `device` multiplies in bfloat16 in hardware: a CUDA GPU from Ampere on, or a
    CPU with AMX or AVX512_BF16 that oneDNN may use (ONEDNN_MAX_CPU_ISA not capped below it).
    Elsewhere torch emulates bfloat16 and a CEM action in it took 9x float32's time (an
    AVX2-only AMD EPYC; 7x with AVX2 emulated by those caps, NOTES.md section 8), so planning
    stays float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported(including_emulation=False)  # Ampere on
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or ""
    if cap.strip().upper() in ONEDNN_WITHOUT_BFLOAT16:
        return False
    cpu = torch.cpu  # private probes (torch 2.x); a torch without them: assume none
    return any(getattr(cpu, probe, lambda: False)()
               for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


# glibc's malloc serves each block above its largest mmap threshold, 32 MiB, by a fresh mmap and
# gives it back on free, so a pixel update that allocates such blocks faults them in again, a
# page at a time, every update (NOTES.md section 8, sessions 41-42)
MMAP_THRESHOLD = 32 * 2 ** 20


def frames_per_call(floats_per_frame):
    """Frames per call of a convolutional net on a CPU that keep an activation of this many
    float32s a frame below MMAP_THRESHOLD: at depth 32, 272 for the encoder, 291 for the
    decoder."""
    return max(1, MMAP_THRESHOLD // (4 * floats_per_frame))


def in_pieces(fn, x, frames):
    """fn(x) for a fn that maps each frame (row of x) on its own, called on pieces of `frames`
    rows on a CPU, so that its activations (kept for the backward) and their gradients stay
    blocks that malloc reuses (MMAP_THRESHOLD): the same map, its weight gradients summed over
    the pieces (tested). One call on a GPU, whose caching allocator keeps its blocks."""
    if x.device.type != "cpu" or x.shape[0] <= frames:
        return fn(x)
    return torch.cat([fn(piece) for piece in x.split(frames)])


class ConvEncoder(nn.Module):
    """World Models / PlaNet encoder: 32-64-128-256 channels, kernel 4, stride 2 -> 1024."""

    def __init__(self, depth=32, amp=False):
        super().__init__()
        d, self.amp = depth, amp
        relu = lambda: nn.ReLU(inplace=True)  # on the conv's own output: no 300 MB copy per update
        self.net = nn.Sequential(nn.Conv2d(3, d, 4, 2), relu(), nn.Conv2d(d, 2 * d, 4, 2),
                                 relu(), nn.Conv2d(2 * d, 4 * d, 4, 2), relu(),
                                 nn.Conv2d(4 * d, 8 * d, 4, 2), relu(), nn.Flatten())
        self.out_size = 8 * d * 2 * 2  # 1024 for depth 32 on 64x64 images
        self.frames = frames_per_call(d * 31 * 31)  # the first conv's output is the largest

    def forward(self, obs):  # (..., 64, 64, 3) float -> (..., 1024)
        lead = obs.shape[:-3]
        x = obs.reshape(-1, *obs.shape[-3:]).permute(0, 3, 1, 2)
        with autocast(x, self.amp):
            out = in_pieces(self.net, x, self.frames)
        return out.float().reshape(*lead, self.out_size)

    def project(self, obs, weight):
        """W e(o_t) for a linear map W (out, 1024) that follows the encoder."""
        return F.linear(self(obs), weight)


class ConvDecoder(nn.Module):
    """World Models / PlaNet decoder: dense -> 1024 -> deconv 128-64-32-3, kernels 5,5,6,6."""

    def __init__(self, feat_size, depth=32, amp=False):
        super().__init__()
        d, self.amp = depth, amp
        self.embed = 32 * d
        self.fc = nn.Linear(feat_size, self.embed)
        relu = lambda: nn.ReLU(inplace=True)
        self.net = nn.Sequential(nn.ConvTranspose2d(self.embed, 4 * d, 5, 2), relu(),
                                 nn.ConvTranspose2d(4 * d, 2 * d, 5, 2), relu(),
                                 nn.ConvTranspose2d(2 * d, d, 6, 2), relu(),
                                 nn.ConvTranspose2d(d, 3, 6, 2))
        self.frames = frames_per_call(d * 30 * 30)  # the third deconv's output is the largest

    def forward(self, feat):  # (..., feat) -> mean of p(o_t|u_t,h_t), (..., 64, 64, 3)
        lead = feat.shape[:-1]
        with autocast(feat, self.amp):
            out = in_pieces(self.frames_of, feat.reshape(-1, feat.shape[-1]), self.frames)
        return out.float().permute(0, 2, 3, 1).reshape(*lead, 64, 64, 3)

    def frames_of(self, feat):  # (N, feat) -> (N, 3, 64, 64), laid out channels_last
        out = self.net[1:-1](self.first_deconv(self.fc(feat)))
        return deconv_as_conv(out, self.net[-1])

    def first_deconv(self, x):  # (N, 1024) -> (N, 128, 5, 5)
        """net[0] on a 1x1 input, written as the product it is: out[o, y, x] = sum_i W[i, o, y, x]
        in_i + b_o. The same map as net[0](x[:, :, None, None]) (tested); oneDNN's deconvolution
        of a 1x1 input ran 12x slower than this product on a CPU core (NOTES section 8). The
        result is laid out channels_last: the decoder's convolutions run faster so, and its
        output is then already in the (N, 64, 64, 3) layout of the images."""
        deconv = self.net[0]
        c, k = deconv.out_channels, deconv.kernel_size[0]
        out = torch.matmul(x, deconv.weight.flatten(1))  # (N, 1024) @ (1024, 128*5*5)
        out = out.view(-1, c, k, k) + deconv.bias.to(out.dtype)[:, None, None]
        return out.contiguous(memory_format=torch.channels_last)


def deconv_as_conv(x, deconv):
    """A stride-2 transposed convolution of even kernel k as one convolution and a pixel shuffle:
    output pixel (2m + py, 2n + px) sums the taps W[:, :, py + 2a, px + 2b] of input pixel
    (m - a, n - b), so each of the four parities (py, px) is a k/2 x k/2 convolution of the input
    padded by k/2 - 1, with the taps flipped; pixel_shuffle interleaves the four. The same map
    as deconv(x) (tested); for the decoder's last layer, whose 3 output channels oneDNN's
    deconvolution runs slowly, the forward is twice as fast on a CPU (NOTES section 8)."""
    ci, co, k = deconv.in_channels, deconv.out_channels, deconv.kernel_size[0]
    assert deconv.stride == (2, 2) and k % 2 == 0 and deconv.padding == (0, 0), deconv
    h = k // 2
    w = deconv.weight.reshape(ci, co, h, 2, h, 2).flip(2, 4)  # [i, o, a, py, b, px], a flipped
    w = w.permute(1, 3, 5, 0, 2, 4).reshape(4 * co, ci, h, h)  # channel o*4 + py*2 + px
    out = F.conv2d(x, w, deconv.bias.repeat_interleave(4), padding=h - 1)
    return F.pixel_shuffle(out, 2)  # (N, co, 2H + k - 2, 2W + k - 2)


class DenseEncoder(nn.Module):
    """For obs='state': an MLP with the ConvEncoder's interface."""

    def __init__(self, state_dim, embed_size, hidden):
        super().__init__()
        self.net, self.out_size = mlp(state_dim, embed_size, hidden), embed_size

    def forward(self, obs):
        return self.net(obs)

    def project(self, obs, weight):
        """W e(o_t) for a linear map W (out, embed) that follows the encoder. The encoder ends in
        a linear layer, e = W_L x + b_L, so W e = (W W_L) x + W b_L: the same function of the
        same parameters. Folded, the embed-wide (1024) products leave every row (a third of a
        state update's FLOPs) for one product of the weights, which pays from about 110 rows
        on: fewer rows (acting, one at a time) take the plain order. tests/test_rssm.py checks
        both orders' values and gradients against each other."""
        last, x = self.net[-1], self.net[:-1](obs)
        rows, (out, (embed, inp)) = x.numel() // x.shape[-1], (weight.shape[0], last.weight.shape)
        if out * embed * inp + rows * inp * out < rows * embed * (inp + out):  # multiply-adds
            return F.linear(x, weight @ last.weight, weight @ last.bias)
        return F.linear(last(x), weight)


class DenseDecoder(nn.Module):
    """For obs='state': an MLP with the ConvDecoder's interface."""

    def __init__(self, feat_size, state_dim, hidden):
        super().__init__()
        self.net = mlp(feat_size, state_dim, hidden)

    def forward(self, feat):
        return self.net(feat)


class RSSM(nn.Module):
    """PlaNet's Recurrent State Space Model (Sec. 3.3).

    transition  h_t = f(h_{t-1}, u_{t-1}, a_{t-1})   dense + GRU cell       theta
    prior       p_theta(u_t | h_t)                   dense -> mean, std     theta
    posterior   q_phi(u_t | h_t, o_t)                dense -> mean, std     phi  (o_t as embed)
    """

    def __init__(self, action_dim, embed_size, stoch=30, deter=200, hidden=200, min_std=0.1):
        super().__init__()
        self.stoch_size, self.deter_size, self.min_std = stoch, deter, min_std
        self.transition_in = nn.Sequential(nn.Linear(stoch + action_dim, hidden), nn.ReLU())
        self.cell = nn.GRUCell(hidden, deter)
        self.prior_net = nn.Sequential(nn.Linear(deter, hidden), nn.ReLU(),
                                       nn.Linear(hidden, 2 * stoch))
        self.posterior_net = nn.Sequential(nn.Linear(deter + embed_size, hidden), nn.ReLU(),
                                           nn.Linear(hidden, 2 * stoch))

    def initial(self, batch, device=None):
        z = torch.zeros(batch, self.stoch_size, device=device)
        return State(z, z + 1.0, z, torch.zeros(batch, self.deter_size, device=device))

    def _gaussian(self, out, deter):
        mean, std = out.chunk(2, -1)
        # softplus plus a minimum, as PlaNet; on contiguous memory: on the strided half of
        # `out` torch's CPU softplus ran 10x slower (1000 x 30, 1 thread, 2026-12-14)
        std = F.softplus(std.contiguous()) + self.min_std
        # drawn in float32, then rounded: the numbers of a bfloat16 draw (--amp's CEM rollout),
        # whose CPU kernel ran 2.7x slower (1000 x 30, 1 thread, beside two runs, 2026-12-14)
        noise = torch.randn_like(std, dtype=torch.float32).to(std.dtype)
        return State(mean, std, mean + std * noise, deter)

    def img_step(self, prev, prev_action):
        """Prior step: h_t = f(h_{t-1}, u_{t-1}, a_{t-1}), u_t ~ p_theta(u_t|h_t)."""
        x = self.transition_in(torch.cat([prev.stoch, prev_action], -1))
        deter = self.cell(x, prev.deter)
        return self._gaussian(self.prior_net(deter), deter)

    @torch.no_grad()
    def img_step_planning(self, prev, prev_action, compiled=False):
        """img_step for rollouts without gradients (PlaNet's CEM: 1000 candidates x 12 steps x
        10 iterations an action), the same function faster on a CPU (NOTES.md section 8, Speed):
        nn.GRUCell's gates written out, in weight_ih's order (r, z, n), and
        tanh(x) = 2 sigmoid(2x) - 1, as torch's CPU tanh ran 4x slower than its sigmoid (2.5x
        under torch.compile). Eager: the gates in place. compiled: the form for torch.compile,
        which turns in-place ops on views into copies: out of place, each layer's bias added
        after its product (unfused; also the form of the int8 copy, --plan-int8). Equal to
        img_step within float rounding, the same draw of u_t (tests/test_rssm.py)."""
        D, cell = self.deter_size, self.cell
        if compiled:
            x = unfused(self.transition_in, torch.cat([prev.stoch, prev_action], -1))
            gi = product(x, cell.weight_ih) + cell.bias_ih            # (..., 3D): W_i x + b_i
            gh = product(prev.deter, cell.weight_hh) + cell.bias_hh   # (..., 3D): W_h h + b_h
            rz = torch.sigmoid(gi[..., :2 * D] + gh[..., :2 * D])     # reset r, update z
            n = 2 * torch.sigmoid(2 * (gh[..., 2 * D:] * rz[..., :D]  # n = tanh(r(W_hn h + b)
                                       + gi[..., 2 * D:])) - 1        #        + W_in x + b)
        else:
            x = self.transition_in(torch.cat([prev.stoch, prev_action], -1))
            gi = F.linear(x, cell.weight_ih, cell.bias_ih)            # (..., 3D): W_i x + b_i
            gh = F.linear(prev.deter, cell.weight_hh, cell.bias_hh)   # (..., 3D): W_h h + b_h
            rz = gi[..., :2 * D].add_(gh[..., :2 * D]).sigmoid_()     # reset r, update z
            n = gh[..., 2 * D:].mul_(rz[..., :D]).add_(gi[..., 2 * D:])  # r(W_hn h+b) + W_in x+b
            n = n.mul_(2).sigmoid_().mul_(2).sub_(1)                  # n = tanh of that
        deter = torch.addcmul(n, rz[..., D:], prev.deter - n)     # (1 - z) n + z h
        prior = unfused(self.prior_net, deter) if compiled else self.prior_net(deter)
        return self._gaussian(prior, deter)

    # The posterior's first layer is W [h_t; e_t] + b = W_h h_t + W_e e_t + b. The W_e e_t part
    # does not depend on the recurrence: the posterior takes it ready-made, `obs_in`, computed for
    # all T rows of a chunk in one product (Networks.posterior_input), and each serial step only
    # multiplies h_t. tests/test_rssm.py checks this against the layer applied to [h_t; e_t].
    def embed_weight(self):
        """W_e, the columns of the posterior's first layer that multiply e_t: (hidden, embed)."""
        return self.posterior_net[0].weight[:, self.deter_size:]

    def posterior(self, deter, obs_in, w_deter=None):
        """q_phi(u_t | h_t, o_t), o_t given as obs_in = W_e e(o_t) (..., hidden). w_deter: W_h,
        when the caller slices it once for many steps."""
        first = self.posterior_net[0]
        w_deter = first.weight[:, :self.deter_size] if w_deter is None else w_deter
        hidden = F.relu(F.linear(deter, w_deter, first.bias) + obs_in)
        return self._gaussian(self.posterior_net[2](hidden), deter)

    def obs_step(self, prev, prev_action, obs_in, w_deter=None):
        """Filter one step: returns (posterior, prior) at t; obs_in = W_e e(o_t)."""
        prior = self.img_step(prev, prev_action)
        return self.posterior(prior.deter, obs_in, w_deter), prior

    def observe(self, obs_in, actions, state=None, is_first=None):
        """Filter a chunk with the posterior.

            row t       0        1        2     ...
            obs_in    o_0      o_1      o_2         (as W_e e(o_t), Networks.posterior_input)
            actions   a_{-1}   a_0      a_1         (actions[:, t] = a_{t-1}, see replay.py)
            state     s_{-1} ->  s_0  ->  s_1   -> ...   s_t from (s_{t-1}, a_{t-1}, o_t)

        obs_in (B, T, hidden), actions (B, T, A), is_first (B, T) bool or None -> posts, priors:
        State of (B, T, ...). Where is_first[b, t], s_{t-1} is replaced by the initial state, so
        row t is filtered as the first step of an episode, exactly as acting starts (Agent.reset).
        """
        B, T, _ = obs_in.shape
        assert actions.shape[:2] == (B, T), (actions.shape, obs_in.shape)
        assert is_first is None or is_first.shape == (B, T), is_first.shape
        start = self.initial(B, obs_in.device)
        state = start if state is None else state
        firsts = is_first.unbind(1) if is_first is not None else [None] * T
        # rows where some chunk begins an episode, read to the host once, not once per step
        resets = is_first.any(0).tolist() if is_first is not None else [False] * T
        w_deter = self.posterior_net[0].weight[:, :self.deter_size]  # sliced once, not T times
        posts, priors = [], []
        # unbind, not obs_in[:, t]: the backward of T slices fills T zero tensors of the whole
        # (B, T, H) shape, unbind's backward stacks once (a state update measured 2% faster,
        # interleaved back to back on a 2-core AMD EPYC, 1 thread, 2026-12-13)
        for a_prev, x, first, reset in zip(actions.unbind(1), obs_in.unbind(1), firsts, resets):
            if reset:
                keep = (~first).to(x.dtype)[:, None]  # (B, 1): 0 where an episode begins
                state = State(*(s * keep + s0 * (1 - keep) for s, s0 in zip(state, start)))
            state, prior = self.obs_step(state, a_prev, x, w_deter)
            posts.append(state)
            priors.append(prior)
        return stack_states(posts), stack_states(priors)


class Networks(nn.Module):
    """All of FENet's functions, with the paper's parameter groups theta, phi, psi, omega."""

    def __init__(self, cfg, obs_shape, action_dim):
        super().__init__()
        self.pixels = len(obs_shape) == 3
        self.standardize = Standardize(obs_shape)  # o_t as the networks see and predict it
        if self.pixels:
            assert tuple(obs_shape) == (64, 64, 3), obs_shape
            self.encoder = ConvEncoder(cfg.cnn_depth, cfg.amp)
        else:
            self.encoder = DenseEncoder(obs_shape[0], cfg.embed_size, cfg.hidden_size)
        feat = cfg.stoch_size + cfg.deter_size
        self.rssm = RSSM(action_dim, self.encoder.out_size, cfg.stoch_size, cfg.deter_size,
                         cfg.hidden_size, cfg.min_std)
        self.decoder = (ConvDecoder(feat, cfg.cnn_depth, cfg.amp) if self.pixels
                        else DenseDecoder(feat, obs_shape[0], cfg.hidden_size))
        h = cfg.hidden_size
        self.reward = mlp(feat, 1, h)                      # p_theta(r_{t-1} | u_t, h_t)
        self.policy_prior = mlp(feat, action_dim, h)       # p_theta(a_t | u_t, h_t)
        self.policy_posterior = mlp(feat, action_dim, h)   # q_psi(a_t | u_t, h_t)
        self.value = mlp(cfg.stoch_size, 1, h)             # V_omega(u_t)
        self.value_target = copy.deepcopy(self.value)      # V_omega_targ(u_t)
        self.value_target.requires_grad_(False)
        self.obs_shape, self.action_dim = tuple(obs_shape), action_dim

    # -- the heads, named after what they compute ------------------------------------------
    def embed(self, obs):
        """e(o_t), the encoder's embedding of an observation."""
        return self.encoder(self.standardize(obs))

    def posterior_input(self, x):
        """W_e e(o_t): o_t's share of the posterior's first layer (RSSM.posterior), for x the
        standardised o_t (self.standardize) or a decoded o^_t, any leading shape."""
        return self.encoder.project(x, self.rssm.embed_weight())

    def prior_action(self, feat):
        """Mean of p_theta(a_t | u_t, h_t); unbounded, it regresses expert actions."""
        return self.policy_prior(feat)

    def posterior_action(self, feat):
        """Mean of q_psi(a_t | u_t, h_t), bounded to [-1, 1] by tanh."""
        return torch.tanh(self.policy_posterior(feat))

    def reward_mean(self, feat):
        return self.reward(feat).squeeze(-1)

    def value_of(self, stoch, target=False):
        return (self.value_target if target else self.value)(stoch).squeeze(-1)

    # -- parameter groups (Sec. 3.3) -------------------------------------------------------
    def param_groups(self):
        """theta: state prior, transition, likelihoods, policy prior; phi: state posterior and
        encoder; psi: policy posterior; omega: value. The target value is in none."""
        r = self.rssm
        groups = {
            "theta": [*r.transition_in.parameters(), *r.cell.parameters(),
                      *r.prior_net.parameters(), *self.decoder.parameters(),
                      *self.reward.parameters(), *self.policy_prior.parameters()],
            "phi": [*r.posterior_net.parameters(), *self.encoder.parameters()],
            "psi": list(self.policy_posterior.parameters()),
            "omega": list(self.value.parameters()),
        }
        ids = [id(p) for g in groups.values() for p in g]
        trainable = [p for n, p in self.named_parameters() if not n.startswith("value_target")]
        assert len(ids) == len(set(ids)) == len(trainable), "parameter groups must partition"
        return groups

    @torch.no_grad()
    def update_target(self, rate):
        """omega_targ <- (1 - rho) omega_targ + rho omega  (Algorithm 1, rho = target_rate).

        The paper prints rho*omega_targ + (1 - rho)*omega with rho = 0.01, which would copy
        omega almost whole every step; a 'smoothing rate' of 0.01 means the target moves 1%.
        """
        for t, s in zip(self.value_target.parameters(), self.value.parameters()):
            t.lerp_(s, rate)
