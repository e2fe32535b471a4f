import pytest
import torch
from torch import nn

from int8 import Int8Weight, quantize

# W's rows quantize to s_w = (1/127, 2/127): W_q = [[32, -127], [127, 32]] (31.75 rounds to 32)
W = torch.tensor([[0.25, -1.0], [2.0, 0.5]])


def test_int8_product_by_hand():
    # x = [1, -0.25]: s_x = 1/127, x_q = [127, -32]; x W^T ~= s_x (x_q W_q^T) s_w
    x = torch.tensor([[1.0, -0.25]])
    q = Int8Weight(W)
    assert q.w_q.dtype == torch.int8 and q.w_q.t().tolist() == [[32, -127], [127, 32]]
    torch.testing.assert_close(q.s_w, torch.tensor([1 / 127, 2 / 127]))
    want = torch.tensor([[(127 * 32 + 32 * 127) / 127**2, 2 * (127 * 127 - 32 * 32) / 127**2]])
    torch.testing.assert_close(q(x), want, rtol=1e-6, atol=0)
    torch.testing.assert_close(q(x), x @ W.t(), rtol=0, atol=0.01)  # the float product: 0.5, 1.875


def test_int8_product_with_a_bound_uses_a_fixed_scale():
    # bound 1: s_x = 1/127 whatever the row; x = [0.6, -0.2] -> x_q = [76, -25]
    x = torch.tensor([[0.6, -0.2]])
    got = Int8Weight(W, bound=1.0)(x)
    want = torch.tensor([[(76 * 32 + 25 * 127) / 127**2, 2 * (76 * 127 - 25 * 32) / 127**2]])
    torch.testing.assert_close(got, want, rtol=1e-6, atol=0)
    # a row's own maximum gives another rounding: s_x = 0.6/127, x_q = [127, -42]
    own = Int8Weight(W)(x)
    assert not torch.equal(own, got)
    torch.testing.assert_close(own, torch.tensor([[0.6 / 127 * (127 * 32 + 42 * 127) / 127,
                                                   0.6 / 127 * 2 * (127 * 127 - 42 * 32) / 127]]))
    # beyond the bound, x is clamped to it, never wrapped round int8
    torch.testing.assert_close(Int8Weight(W, bound=1.0)(torch.tensor([[3.0, -0.25]])),
                               Int8Weight(W)(torch.tensor([[1.0, -0.25]])))
    torch.testing.assert_close(Int8Weight(W, bound=1.0)(torch.tensor([[-3.0, 0.25]])),
                               Int8Weight(W)(torch.tensor([[-1.0, 0.25]])))


def test_int8_scale_is_each_rows_own():
    # row 2 is row 1 halved: its own s_x = 0.5/127 gives the same x_q = [127, -32], so its
    # product is row 1's halved to the bit; one scale for all rows would round it as [64, -16]
    q = Int8Weight(W)
    out = q(torch.tensor([[1.0, -0.25], [0.5, -0.125]]))
    assert torch.equal(out[1], out[0] / 2)
    assert torch.equal(out[0], q(torch.tensor([[1.0, -0.25]]))[0])


def test_int8_product_keeps_leading_dims_zeros_and_follows_requantizing():
    torch.manual_seed(0)
    w, x = torch.randn(24, 40), torch.randn(2, 3, 40)
    x[0, 1] = 0.0  # a row of zeros
    q = Int8Weight(w)
    out = q(x)
    assert out.shape == (2, 3, 24) and out.dtype == torch.float32
    assert torch.equal(out[0, 1], torch.zeros(24))
    exact = x @ w.t()
    err = (out - exact).abs().max() / exact.abs().max()
    assert 1e-5 < err < 0.02, err  # two int8 roundings: near, not equal
    w2 = w.flip(0)
    q.quantize_(w2)  # as Rollout.refresh after an update
    torch.testing.assert_close(q(x), Int8Weight(w2)(x), rtol=0, atol=0)


def test_quantize_replaces_a_parameter_by_its_int8_weight():
    layer = nn.Linear(2, 2)
    with torch.no_grad():
        layer.weight.copy_(W)
    bounded = quantize(nn.Linear(2, 2), "weight", bound=1.0)
    assert bounded.bound == 1.0  # h_t's bound reaches the copy
    q = quantize(layer, "weight")
    assert layer.weight is q and isinstance(q, Int8Weight)
    assert [n for n, _ in layer.named_parameters()] == ["bias"]  # the bias stays float32
    assert sorted(n for n, _ in layer.named_buffers()) == ["weight.s_w", "weight.w_q"]
    with pytest.raises(AssertionError):
        q.quantize_(torch.zeros(3, 2))
