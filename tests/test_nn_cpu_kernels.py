"""The compiled kernels: two-channel-head attention against exact softmax attention, the ConvLSTM update
the output head's grouped conv + ReLU + 1x1 and the IRFFN's GELU + BN (+ residual) against their torch
formulations, the Winograd 3x3 conv against float64 convolution, and their dispatch."""

import copy
import os
import subprocess
import sys

import pytest
import torch
import torch.nn.functional as F

from fedetr.nn import cpu_kernels, model
from fedetr.nn.cpu_kernels import (KERNEL_HEAD_DIM, coarse_bottleneck, LANES, PLANAR_CHUNK, concat_leading_channels,
                                  grouped_conv1x1_relu, grouped_conv3x3_planar, inverted_residual_ffn,
                                  grouped_conv_relu_logits, layer_norm_chain, lstm_residual_step, softmax_pooled,
                                  two_channel_attention, WINOGRAD_TILES, winograd_conv3x3, winograd_kernel)


def _exact(q, k, v):
    """Float64 softmax attention, the reference."""
    q, k, v = (t.double() for t in (q, k, v))
    scores = q @ k.transpose(-1, -2) / q.shape[-1] ** 0.5
    return (scores.softmax(-1) @ v).float()


@pytest.mark.parametrize("b, heads, length, keys, spread", [
    (1, 8, 1000, 42, 1.0),   # the released block's shape (smaller map)
    (2, 3, 257, 37, 2.0),    # batch > 1, odd sizes
    (1, 2, 64, 1, 1.0),      # one key: weights are exactly 1
    (1, 1, 1, 5, 4.0),       # one row: a single share
])
def test_matches_exact_attention(b, heads, length, keys, spread):
    g = torch.Generator().manual_seed(length)
    q, k, v = (torch.randn(b, heads, n, KERNEL_HEAD_DIM, generator=g) * s
               for n, s in ((length, spread), (keys, spread), (keys, 1.0)))
    out = two_channel_attention(q, k, v)
    torch.testing.assert_close(out, _exact(q, k, v), atol=2e-6, rtol=1e-5)
    torch.testing.assert_close(out, F.scaled_dot_product_attention(q, k, v), atol=1e-5, rtol=1e-5)
    # the output's memory is [B, L, heads, 2]: a channels-last map of heads * 2 channels
    assert out.transpose(1, 2).is_contiguous()
    # queries read in place from a pixel-major map (a channels-last conv output), any strides
    pixel_major = q.transpose(1, 2).contiguous().transpose(1, 2)
    assert pixel_major.is_contiguous() == (heads == 1 or length == 1)
    # (rounding may differ: the compiler vectorises a strided array's loop its own way)
    torch.testing.assert_close(two_channel_attention(pixel_major, k, v), out, atol=2e-6, rtol=1e-5)


def test_loose_shift_bound_falls_back_to_the_true_maximum():
    # Keys (+A, -A), (-A, +A), (1, 1): for q = (1, 1) the per-channel bound is 2A / sqrt(2) while
    # the scores are 0, 0, sqrt(2), so every exp(score - bound) underflows to the clamp and the
    # weights would come out equal; the true maximum gives the exact softmax.
    a = 80.0
    k = torch.tensor([[a, -a], [-a, a], [1.0, 1.0]]).view(1, 1, 3, 2)
    v = torch.tensor([[1.0, 2.0], [3.0, 6.0], [-4.0, 5.0]]).view(1, 1, 3, 2)
    q = torch.ones(1, 1, 3, 2)
    out = two_channel_attention(q, k, v)
    # scores of keys of 80 carry float32 rounding of about 4e-6 (a relative 3e-6 in the weights)
    torch.testing.assert_close(out, _exact(q, k, v), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(out, v.mean(dim=2, keepdim=True).expand_as(out), atol=0.1)


def test_large_scores_stay_accurate():
    g = torch.Generator().manual_seed(3)
    q, k, v = (torch.randn(1, 2, 300, 2, generator=g) * s for s in (30.0, 30.0, 1.0))
    k = k[:, :, :40]
    v = v[:, :, :40]
    torch.testing.assert_close(two_channel_attention(q, k, v), _exact(q, k, v), atol=1e-4, rtol=1e-4)


def _smooth_queries(b, heads, side, spread, generator):
    """Queries that vary smoothly over a ``side x side`` map (as a conv's output does), ``[b, heads, side², 2]``."""
    y, x = torch.meshgrid(torch.linspace(-1, 1, side), torch.linspace(-1, 1, side), indexing="ij")
    phase = torch.rand(b, heads, 2, 2, generator=generator) * 3
    field = torch.stack([torch.sin(phase[..., 0, :1, None] * x + phase[..., 0, 1:, None] * y),
                         torch.cos(phase[..., 1, :1, None] * x - phase[..., 1, 1:, None] * y)], -1)
    return spread * field.reshape(b, heads, side * side, 2)


def _expanded(q, k, v):
    """(whether the expansion took it, its output: zeros if not) for ``[B, heads, n, 2]`` inputs."""
    b, heads, length, d = q.shape
    out = torch.zeros(b, length, heads, d).transpose(1, 2)
    used = cpu_kernels._expanded_attention(q, (k * d ** -0.5).reshape(b * heads, -1, d),
                                           v.reshape(b * heads, -1, d).contiguous(), out)
    return used, out


@pytest.mark.parametrize("b, heads, side, keys, spread", [
    (1, 8, 64, 64, 2.0),    # the released block's layout, a smaller map (28 - 197 cells per head)
    (2, 3, 48, 48, 2.0),    # batch > 1, odd sizes (49 - 144 cells)
])
def test_expansion_matches_exact_attention(b, heads, side, keys, spread):
    g = torch.Generator().manual_seed(side)
    q = _smooth_queries(b, heads, side, spread, g)
    k, v = (torch.randn(b, heads, keys, KERNEL_HEAD_DIM, generator=g) * s for s in (1.0, 2.0))
    k = k + torch.tensor([3.0, -2.0])  # an offset common to all keys: the softmax does not see it
    used, out = _expanded(q, k, v)
    assert used  # these spreads fit in few cells
    exact = _exact(q, k, v)
    torch.testing.assert_close(out, exact, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(two_channel_attention(q, k, v), out)
    torch.testing.assert_close(two_channel_attention(q, k, v, expansion=False), exact, atol=2e-6, rtol=1e-5)
    # queries read in place from a pixel-major map
    pixel_major = q.transpose(1, 2).contiguous().transpose(1, 2)
    torch.testing.assert_close(two_channel_attention(pixel_major, k, v), out, atol=1e-6, rtol=1e-6)


def test_expansion_truncation_stays_within_its_bound():
    # keys spread evenly on a circle, values of one sign: with |δ . k'| up to EXPANSION_REACH in
    # every cell, the relative error stays at the documented bound (2.6e-7 for each of the sums
    # F_0 and F_1, so about 5e-7 for their ratio) plus float32 rounding (measured: 1.3e-6)
    g = torch.Generator().manual_seed(11)
    angles = torch.arange(60) * (6.283185 / 60)
    k = torch.stack([angles.cos(), angles.sin()], -1).view(1, 1, 60, 2) * 2.0
    v = torch.rand(1, 1, 60, 2, generator=g) + 1.0
    q = _smooth_queries(1, 1, 64, 3.0, g)
    used, out = _expanded(q, k, v)
    assert used
    exact = _exact(q, k, v).double()
    assert ((out - exact).abs() / exact).max() < 2e-6


def test_expansion_with_equal_keys_is_the_mean():
    g = torch.Generator().manual_seed(12)
    q = _smooth_queries(1, 2, 32, 5.0, g)
    k = torch.full((1, 2, 40, 2), 0.7)
    v = torch.randn(1, 2, 40, 2, generator=g)
    used, out = _expanded(q, k, v)
    assert used  # one cell per head
    torch.testing.assert_close(out, v.mean(2, keepdim=True).expand_as(out), atol=1e-6, rtol=1e-5)


def test_expansion_declines_where_the_direct_loop_is_due():
    g = torch.Generator().manual_seed(13)
    q = _smooth_queries(1, 2, 64, 2.0, g)
    k, v = (torch.randn(1, 2, 40, 2, generator=g) for _ in range(2))
    assert _expanded(q, k, v)[0]
    scattered = torch.randn(1, 2, 4096, 2, generator=g) * 50  # more cells than they save
    not_finite = q.clone()
    not_finite[0, 1, 500, 0] = float("nan")
    # scattered queries, 20 keys (too few to pay for a cell), a NaN query, an infinite key
    for queries, keys, values in ((scattered, k, v), (q, k[:, :, :20], v[:, :, :20]), (not_finite, k, v),
                                  (q, k.clone().index_fill_(2, torch.tensor([3]), float("inf")), v)):
        used, out = _expanded(queries, keys, values)
        assert not used and (out == 0).all()
        # the public function then takes the direct loop
        torch.testing.assert_close(two_channel_attention(queries, keys, values),
                                   two_channel_attention(queries, keys, values, expansion=False), equal_nan=True)


def test_attention_dispatch_keeps_autograd_and_other_heads_on_sdpa():
    g = torch.Generator().manual_seed(4)
    q, k, v = (torch.randn(1, 2, 20, 2, generator=g, requires_grad=True) for _ in range(3))
    out = model.attention(q, k, v, "sdpa")
    assert out.grad_fn is not None  # training goes through torch's differentiable SDPA
    out.sum().backward()
    assert q.grad is not None and torch.isfinite(q.grad).all()
    with torch.no_grad():
        fast = model.attention(q, k, v, "sdpa")
        for d in (1, 3, 4):
            other = torch.randn(1, 2, 20, d, generator=g)
            torch.testing.assert_close(model.attention(other, other, other, "sdpa"),
                                       F.scaled_dot_product_attention(other, other, other))
    torch.testing.assert_close(fast, out.detach(), atol=1e-6, rtol=1e-5)


def test_other_head_sizes_are_refused():
    x = torch.zeros(1, 1, 4, 3)
    with pytest.raises(ValueError, match="2 channels"):
        two_channel_attention(x, x, x)


@pytest.mark.parametrize("channels_last", [True, False])
def test_lstm_residual_step_matches_the_torch_cell(channels_last):
    g = torch.Generator().manual_seed(7)
    input_gates, hidden_gates = (torch.randn(2, 4 * 5, 7, 9, generator=g) * 3 for _ in range(2))
    # saturated gates (0, 1, -1, +1) from either part; a negative input part counts as 0 (its ReLU)
    input_gates[0, :, 0, 0] = torch.tensor([-5.0, 200.0, 0.0, 90.0, -1.0] * 4)
    hidden_gates[0, :, 0, 0] = torch.tensor([-200.0, 0.0, -90.0, 0.0, 0.0] * 4)
    c, x = torch.randn(2, 5, 7, 9, generator=g) * 2, torch.randn(2, 5, 7, 9, generator=g)
    if channels_last:
        input_gates, hidden_gates, c, x = (t.contiguous(memory_format=torch.channels_last)
                                           for t in (input_gates, hidden_gates, c, x))
    y, h, c_next = lstm_residual_step(input_gates, hidden_gates, c, x)
    h_ref, c_ref = model.lstm_cell(input_gates.relu() + hidden_gates, c)
    torch.testing.assert_close(h, h_ref, atol=1e-6, rtol=0)
    torch.testing.assert_close(c_next, c_ref, atol=1e-6, rtol=0)
    torch.testing.assert_close(y, x + h_ref, atol=1e-6, rtol=0)
    assert all(t.is_contiguous(memory_format=torch.channels_last) for t in (y, h, c_next))
    with pytest.raises(ValueError, match="4F"):
        lstm_residual_step(input_gates[:, 1:], hidden_gates[:, 1:], c, x)
    with pytest.raises(ValueError, match="4F"):
        lstm_residual_step(input_gates, hidden_gates[:1], c, x)


@pytest.mark.parametrize("channels_last", [True, False])
def test_softmax_pooled_matches_float64_pooling(channels_last):
    g = torch.Generator().manual_seed(11)
    x = torch.randn(2, 6, 31, 23, generator=g) * 4
    weight = torch.randn(6, generator=g)
    # a dominant logit late in the raster: the other shares and the pixels before it are rescaled to it
    x[1, :, 5, 7] = 30.0 * weight.sign()
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    logits = torch.einsum("bchw,c->bhw", x.double(), weight.double()).flatten(1)
    expected = torch.einsum("bchw,bhw->bc", x.double(), logits.softmax(dim=1).view(2, 31, 23))
    pooled = softmax_pooled(x, weight)
    assert pooled.dtype == torch.float32 and pooled.shape == (2, 6)
    torch.testing.assert_close(pooled.double(), expected, atol=1e-5, rtol=1e-6)
    torch.testing.assert_close(pooled[1], x[1, :, 5, 7].float(), atol=1e-4, rtol=0)  # the softmax picks it out
    with pytest.raises(ValueError, match="float32"):
        softmax_pooled(x, weight[:5])
    with pytest.raises(ValueError, match="float32"):
        softmax_pooled(x.double(), weight)


@pytest.mark.parametrize("parts, keep", [(10, 14), (2, 8), (3, LANES)])
def test_concat_leading_channels_equals_torch_cat(parts, keep):
    g = torch.Generator().manual_seed(parts * keep)
    tensors = [torch.randn(2, LANES, 5, 7, generator=g) for _ in range(parts)]
    tensors[0] = tensors[0].contiguous(memory_format=torch.channels_last)  # either memory format
    out = concat_leading_channels(tensors, keep)
    assert out.is_contiguous(memory_format=torch.channels_last)
    assert torch.equal(out, torch.cat([t[:, :keep] for t in tensors], dim=1))
    with pytest.raises(ValueError, match="keep"):
        concat_leading_channels(tensors, 7)
    with pytest.raises(ValueError, match="one shape"):
        concat_leading_channels([tensors[0], tensors[1][:, :, :4]], keep)


def _plain_and_fused(seed: int) -> tuple[model.FeDeTr, model.FeDeTr]:
    """A seeded eval model and its fused copy."""
    torch.manual_seed(seed)
    plain = model.FeDeTr().eval()
    fused = model.FeDeTr().eval()
    fused.load_state_dict(plain.state_dict())
    return plain, fused.fuse()


def test_only_a_fused_model_takes_the_compiled_lstm_update(monkeypatch):
    calls = []
    monkeypatch.setattr(model, "lstm_residual_step", lambda *a: calls.append(1) or lstm_residual_step(*a))
    plain, fused = _plain_and_fused(1)
    assert not plain.head.recurrent.compiled_update and fused.head.recurrent.compiled_update
    frame, voxel = torch.rand(1, 1, 32, 48), torch.randn(1, 10, 32, 48)
    with torch.no_grad():
        for _ in range(2):  # the second step runs on the state the first left
            torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
    assert len(calls) == 2


def _grouped_tail_case(seed, b, groups, per_group, outputs, h, w):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, groups * per_group, h, w, generator=g)
    weight = torch.randn(groups * outputs, per_group, 3, 3, generator=g) * 0.3
    bias = torch.randn(groups * outputs, generator=g)
    head_weight = torch.randn(groups, outputs, 1, 1, generator=g)
    head_bias = torch.randn(groups, generator=g)
    expected = F.conv2d(F.conv2d(x.double(), weight.double(), bias.double(), padding=1, groups=groups).relu(),
                        head_weight.double(), head_bias.double(), groups=groups)
    return x, weight, bias, head_weight, head_bias, expected


@pytest.mark.parametrize("b, groups, per_group, outputs, h, w", [
    (1, 10, 14, 14, 9, 4 * WINOGRAD_TILES),   # the released head's groups; whole blocks of tiles, an odd height
    (2, 3, 5, 4, 8, 2 * WINOGRAD_TILES + 3),  # batch > 1, fewer outputs than inputs, a short last block
    (1, 2, LANES, LANES, 1, 3),   # one row (both neighbours padding), whole lanes
    (1, 1, 1, 1, 2, 1),                       # one group, one channel, one column
])
@pytest.mark.parametrize("channels_last", [True, False])
def test_grouped_conv_relu_logits_matches_the_torch_layers(b, groups, per_group, outputs, h, w, channels_last):
    x, weight, bias, head_weight, head_bias, expected = _grouped_tail_case(h * w, b, groups, per_group, outputs, h, w)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    out = grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias)
    assert out.shape == (b, groups, h, w)
    torch.testing.assert_close(out.double(), expected, atol=1e-4, rtol=1e-5)
    # with a residual: the conv reads relu(x + residual * scale), per sample and channel
    g = torch.Generator().manual_seed(b * groups)
    residual = torch.randn(x.shape, generator=g)
    scale = torch.rand(b, x.shape[1], generator=g) * 2 - 0.5  # some negative: the ReLU has work to do
    if channels_last:
        residual = residual.contiguous(memory_format=torch.channels_last)
    summed = (x.double() + residual.double() * scale.double()[:, :, None, None]).relu()
    expected = F.conv2d(F.conv2d(summed, weight.double(), bias.double(), padding=1, groups=groups).relu(),
                        head_weight.double(), head_bias.double(), groups=groups)
    out = grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias, residual=residual, residual_scale=scale)
    torch.testing.assert_close(out.double(), expected, atol=1e-4, rtol=1e-5)
    # with the expansion too: x is then the grouped 1x1 conv's input (here 3 channels per group)
    inputs = torch.randn(b, groups * 3, *x.shape[2:], generator=g)
    expand_weight, expand_bias = torch.randn(x.shape[1], 3, 1, 1, generator=g), torch.randn(x.shape[1], generator=g)
    if channels_last:
        inputs = inputs.contiguous(memory_format=torch.channels_last)
    expanded = F.conv2d(inputs.double(), expand_weight.double(), expand_bias.double(), groups=groups)
    for extra in (None, residual):
        summed = expanded if extra is None else (expanded + extra.double() * scale.double()[:, :, None, None]).relu()
        expected = F.conv2d(F.conv2d(summed, weight.double(), bias.double(), padding=1, groups=groups).relu(),
                            head_weight.double(), head_bias.double(), groups=groups)
        out = grouped_conv_relu_logits(inputs, weight, bias, head_weight, head_bias, residual=extra,
                                       residual_scale=None if extra is None else scale,
                                       expand=(expand_weight, expand_bias))
        torch.testing.assert_close(out.double(), expected, atol=1e-4, rtol=1e-5)


def test_grouped_conv_relu_logits_refuses_more_channels_than_lanes():
    for inputs, outputs in ((3, LANES + 1), (LANES + 1, 3)):
        x, weight, bias, head_weight, head_bias, _ = _grouped_tail_case(0, 1, 2, inputs, outputs, 4, 4)
        with pytest.raises(ValueError, match="at most 16 inputs and outputs"):
            grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias)
    x, weight, bias, head_weight, head_bias, _ = _grouped_tail_case(0, 1, 2, 3, 4, 4, 4)
    with pytest.raises(ValueError, match="not 2 groups"):
        grouped_conv_relu_logits(x[:, 1:], weight[:, :, :2], bias, head_weight, head_bias)
    with pytest.raises(ValueError, match="float32 CPU"):
        grouped_conv_relu_logits(x.double(), weight.double(), bias.double(), head_weight.double(), head_bias.double())
    with pytest.raises(ValueError, match="does not take x"):
        grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias, expand=(torch.ones(6, 2, 1, 1), torch.ones(6)))
    with pytest.raises(ValueError, match="go together"):
        grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias, residual=x)
    with pytest.raises(ValueError, match="go together"):
        grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias, residual=x, residual_scale=torch.ones(1, 5))
    with pytest.raises(ValueError, match="float32 CPU"):
        grouped_conv_relu_logits(x, weight, bias, head_weight, head_bias, residual=x.double(),
                                 residual_scale=torch.ones(1, 6))


def test_only_a_fused_model_takes_the_compiled_output_tail(monkeypatch):
    calls = []
    monkeypatch.setattr(model, "grouped_conv_relu_logits",
                        lambda *a, **k: calls.append(1) or grouped_conv_relu_logits(*a, **k))
    plain, fused = _plain_and_fused(2)
    assert not plain.head.output.compiled_tail and fused.head.output.compiled_tail
    # a batch of two different samples: each gets its own SE scale folded into the first conv (the
    # excitation weights made large, so that the two samples' scales differ well beyond the tolerance)
    for m in (plain, fused):
        m.head.se.excite.weight.data.mul_(300)
    frame, voxel = torch.rand(2, 1, 24, 40), torch.randn(2, 10, 24, 40)
    voxel[1] *= 3
    with torch.no_grad():
        torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
        assert calls == [1]
        for sample in range(2):  # and each sample alone gives what it gave in the batch
            fused.reset_state()
            plain.reset_state()
            torch.testing.assert_close(fused(frame[sample:sample + 1], voxel[sample:sample + 1]),
                                       plain(frame[sample:sample + 1], voxel[sample:sample + 1]), atol=1e-4, rtol=1e-4)
    assert calls == [1, 1, 1]
    fused.reset_state()
    fused(frame, voxel)  # with autograd on, the torch layers
    assert calls == [1, 1, 1]


def _ffn_layers(hidden, seed):
    """An eval-mode IRFFN of 16 channels with BN statistics away from the identity, its project BN folded."""
    torch.manual_seed(seed)
    ffn = model.InvertedResidualFFN(LANES, hidden // LANES).eval()
    for norm in (ffn.expand[2], ffn.depthwise[2], ffn.project.norm):
        norm.running_mean.copy_(torch.linspace(-1, 1, norm.num_features))
        norm.running_var.copy_(torch.linspace(0.5, 2, norm.num_features))
        norm.weight.data.normal_()
    ffn.project.fold()
    return ffn


def _ffn_args(ffn):
    expand, depthwise, project = ffn.expand[0], ffn.depthwise[0], ffn.project.conv
    return ((expand.weight, expand.bias), model._batch_norm_affine(ffn.expand[2]), (depthwise.weight, depthwise.bias),
            model._batch_norm_affine(ffn.depthwise[2]), (project.weight, project.bias))


@pytest.mark.parametrize("b, hidden, h, w", [(1, 64, 9, 13), (2, 32, 1, 5), (1, 16, 4, 1)])
@pytest.mark.parametrize("channels_last", [True, False])
def test_inverted_residual_ffn_matches_the_torch_layers(b, hidden, h, w, channels_last):
    ffn = _ffn_layers(hidden, b + hidden)
    g = torch.Generator().manual_seed(h * w)
    x = torch.randn(b, LANES, h, w, generator=g) * 3  # GELU's whole range: erf saturates beyond |x| ~ 4
    x.view(-1)[:4] = torch.tensor([0.0, -0.0, 30.0, -30.0])
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        expected = ffn.double()(x.double())
        out = inverted_residual_ffn(x, *_ffn_args(ffn.float()))
    assert out.shape == x.shape and out.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out.double(), expected, atol=2e-5, rtol=1e-5)


def test_inverted_residual_ffn_refusals():
    ffn = _ffn_layers(32, 0)
    args = _ffn_args(ffn)
    x = torch.randn(1, LANES, 4, 5)
    with pytest.raises(ValueError, match="multiple of 16"):
        inverted_residual_ffn(torch.randn(1, 8, 4, 5), *args)
    with pytest.raises(ValueError, match="depthwise"):
        inverted_residual_ffn(x, args[0], args[1], (args[2][0][:, :, :2], args[2][1]), args[3], args[4])
    with pytest.raises(ValueError, match="float32 CPU"):
        inverted_residual_ffn(x.double(), *args)


def test_only_a_fused_model_takes_the_compiled_ffn(monkeypatch):
    calls = []
    monkeypatch.setattr(model, "inverted_residual_ffn",
                        lambda *a, **k: calls.append(1) or inverted_residual_ffn(*a, **k))
    plain, fused = _plain_and_fused(3)
    for m in (plain, fused):  # BN statistics away from the identity
        for norm in (m.fusion.transformer.ffn.expand[2], m.fusion.transformer.ffn.depthwise[2]):
            norm.running_mean.copy_(torch.linspace(-1, 1, norm.num_features))
            norm.running_var.copy_(torch.linspace(0.5, 2, norm.num_features))
    assert not plain.fusion.transformer.ffn.compiled and fused.fusion.transformer.ffn.compiled
    frame, voxel = torch.rand(1, 1, 24, 40), torch.randn(1, 10, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
    assert calls == [1]


@pytest.mark.parametrize("channels_last", [True, False])
def test_layer_norm_chain_matches_torch(channels_last):
    g = torch.Generator().manual_seed(11)
    x = torch.randn(2, LANES, 5, 7, generator=g) * 3 + 2
    x[0, :, 0, 0] = 4.0  # a constant pixel: variance 0, the output is the bias
    residual = torch.randn(2, LANES, 5, 7, generator=g)
    if channels_last:
        x, residual = (t.contiguous(memory_format=torch.channels_last) for t in (x, residual))
    norms = [(torch.randn(LANES, generator=g), torch.randn(LANES, generator=g), eps) for eps in (1e-5, 1e-3)]

    def ln(t, norm):
        return model.channel_layer_norm(t.double(), norm[0].double(), norm[1].double(), norm[2])

    first, second = layer_norm_chain(x, None, norms)
    torch.testing.assert_close(first.double(), ln(x, norms[0]), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(second.double(), ln(ln(x, norms[0]).float(), norms[1]), atol=1e-5, rtol=1e-5)
    total, normed = layer_norm_chain(x, residual, norms[1:])
    torch.testing.assert_close(total, x + residual, atol=0, rtol=0)
    torch.testing.assert_close(normed.double(), ln(x + residual, norms[1]), atol=1e-5, rtol=1e-5)
    (alone,) = layer_norm_chain(x, residual, norms[1:], keep_sum=False)
    torch.testing.assert_close(alone, normed, atol=0, rtol=0)
    assert all(t.is_contiguous(memory_format=torch.channels_last) for t in (first, second, total, alone))


def test_layer_norm_chain_refusals():
    x = torch.randn(1, LANES, 3, 3)
    norm = (torch.ones(LANES), torch.zeros(LANES), 1e-5)
    for args in ((x[:, 1:], None, [norm]), (x, x[:, :, 1:], [norm]), (x, None, []), (x[0], None, [norm])):
        with pytest.raises(ValueError, match="takes"):
            layer_norm_chain(*args)
    with pytest.raises(ValueError, match="float32 CPU"):
        layer_norm_chain(x.double(), None, [norm])
    with pytest.raises(ValueError, match="weight and bias"):
        layer_norm_chain(x, None, [(torch.ones(3), torch.zeros(3), 1e-5)])


def test_only_a_fused_model_takes_the_compiled_norms(monkeypatch):
    calls = []
    monkeypatch.setattr(model, "layer_norm_chain", lambda *a, **k: calls.append(1) or layer_norm_chain(*a, **k))
    plain, fused = _plain_and_fused(3)
    for ours, theirs in zip(plain.fusion.transformer.modules(), fused.fusion.transformer.modules()):
        if isinstance(ours, model.ChannelLayerNorm):  # norms that are not the identity, the same in both
            ours.weight.data.uniform_(0.5, 1.5)
            ours.bias.data.uniform_(-0.5, 0.5)
            theirs.weight.data.copy_(ours.weight)
            theirs.bias.data.copy_(ours.bias)
    assert not plain.fusion.transformer.compiled_norms and fused.fusion.transformer.compiled_norms
    frame, voxel = torch.rand(1, 1, 24, 40), torch.randn(1, 10, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
    assert calls == [1, 1, 1]


def test_planar_chunks_are_as_few_and_as_equal_as_the_registers_allow():
    assert [cpu_kernels.planar_chunk(n) for n in (1, PLANAR_CHUNK, PLANAR_CHUNK + 1)] == [
        1, PLANAR_CHUNK, -(-(PLANAR_CHUNK + 1) // 2)]
    for n in range(1, 40):
        chunk = cpu_kernels.planar_chunk(n)
        chunks = -(-n // chunk)
        assert chunk <= PLANAR_CHUNK and chunks == -(-n // PLANAR_CHUNK) and chunks * chunk - n < chunks


@pytest.mark.parametrize("b, groups, per_group, per_output, h, w", [
    (1, 9, 7, 18, 5, 2 * LANES + 3),            # the fused offset predictor's groups; a last, overlapping block
    (2, 3, 4, PLANAR_CHUNK + 2, 3, LANES),      # batch > 1, two chunks, one block per row
    (1, 2, 3, 2 * PLANAR_CHUNK + 1, 4, LANES),  # three chunks, the last one partial
    (1, 10, 7, 7, 3, LANES + 5),                # the output head's groups
    (1, 1, 1, 1, 1, LANES + 1),                 # one row (both neighbours padding), one channel
])
@pytest.mark.parametrize("channels_last", [True, False])
def test_grouped_conv3x3_planar_matches_torch(b, groups, per_group, per_output, h, w, channels_last):
    g = torch.Generator().manual_seed(h * w)
    x = torch.randn(b, groups * per_group, h, w, generator=g)
    weight = torch.randn(groups * per_output, per_group, 3, 3, generator=g)
    bias = torch.randn(groups * per_output, generator=g)
    if channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    out = grouped_conv3x3_planar(x, weight, bias)
    assert out.is_contiguous() and out.shape == (b, groups * per_output, h, w)
    expected = F.conv2d(x.double(), weight.double(), bias.double(), padding=1, groups=groups)
    torch.testing.assert_close(out.double(), expected, atol=2e-5, rtol=1e-5)
    assert (expected < 0).any()
    torch.testing.assert_close(grouped_conv3x3_planar(x, weight, bias, relu=True).double(), expected.relu(),
                               atol=2e-5, rtol=1e-5)


def test_grouped_conv3x3_planar_refusals():
    x, weight, bias = torch.randn(1, 6, 4, LANES), torch.randn(9, 2, 3, 3), torch.randn(9)
    for args in ((x[..., 1:], weight, bias), (x, weight[..., :1], bias), (x[:, 1:], weight, bias),
                 (x, weight, bias[1:]), (x, weight[:8], bias[:8])):
        with pytest.raises(ValueError, match="not a grouped 3x3 conv"):
            grouped_conv3x3_planar(*args)
    with pytest.raises(ValueError, match="float32 CPU"):
        grouped_conv3x3_planar(x.double(), weight.double(), bias.double())


@pytest.mark.parametrize("b, groups, per_group, outputs, h, w", [
    (1, 10, 14, 7, 13, 21),  # the output head's first conv; the last two groups' stores go through the scratch
    (2, 10, 14, 7, 5, 7),    # per-sample weights
    (1, 3, 5, 16, 4, 4),     # whole vectors of outputs: every store direct
    (3, 2, 3, 9, 3, 5),      # the last group's 16-lane store would reach the next pixel
])
def test_grouped_conv1x1_relu_matches_torch(b, groups, per_group, outputs, h, w):
    g = torch.Generator().manual_seed(h * w + b)
    x = torch.randn(b, groups * per_group, h, w, generator=g).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(b, groups * outputs, per_group, generator=g)
    bias = torch.randn(groups * outputs, generator=g)
    out = grouped_conv1x1_relu(x, weight, bias)
    assert out.shape == (b, groups * outputs, h, w) and out.is_contiguous(memory_format=torch.channels_last)
    expected = torch.cat([F.conv2d(x[n:n + 1].double(), weight[n, :, :, None, None].double(), bias.double(),
                                   groups=groups) for n in range(b)])
    assert (expected < 0).any() and (expected > 0).any()
    torch.testing.assert_close(out.double(), expected.relu(), atol=1e-5, rtol=1e-5)
    # a planar input is read the same
    torch.testing.assert_close(grouped_conv1x1_relu(x.contiguous(), weight, bias), out)


def test_grouped_conv1x1_relu_refusals():
    x, weight, bias = torch.randn(1, 6, 4, 4), torch.randn(1, 9, 2), torch.randn(9)
    for args in ((x[:, 1:], weight, bias), (x, weight[:, :8], bias[:8]), (x, weight, bias[1:]),
                 (x, weight[0], bias), (x, torch.randn(2, 9, 2), bias), (x, torch.randn(1, 51, 2), torch.randn(51))):
        with pytest.raises(ValueError, match="not a grouped 1x1 conv"):
            grouped_conv1x1_relu(*args)
    with pytest.raises(ValueError, match="float32 CPU"):
        grouped_conv1x1_relu(x.double(), weight.double(), bias.double())


def test_only_a_fused_model_takes_the_planar_convs(monkeypatch):
    calls = []  # (output channels, relu) per call
    monkeypatch.setattr(model, "grouped_conv3x3_planar",
                        lambda *a, **kw: calls.append((a[1].shape[0], kw.get("relu", False)))
                        or grouped_conv3x3_planar(*a, **kw))
    plain, fused = _plain_and_fused(4)
    frame, voxel = torch.rand(1, 1, 24, 40), torch.randn(1, 10, 24, 40)
    cfg = plain.config
    offsets = 18 * (cfg.num_heatmaps - 1)
    with torch.no_grad():
        torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
        # the offset predictors, then the output head's grouped 3x3 (with its ReLU)
        assert calls == [(offsets, False), (cfg.static_channels * cfg.num_heatmaps // 2, True)]
        plain(frame, voxel)
    assert len(calls) == 2
    # an image narrower than one block of pixels (a config whose attention allows it): the torch conv
    torch.manual_seed(4)
    small = model.FeDeTr(model.FeDeTrConfig(attention_reduction=8)).eval()
    narrow = (frame[..., :LANES - 1], voxel[..., :LANES - 1])
    with torch.no_grad():
        expected = small(*narrow)
        small.reset_state()
        torch.testing.assert_close(small.fuse()(*narrow), expected, atol=1e-4, rtol=1e-4)
    assert len(calls) == 2


def test_register_blocking_follows_the_numba_target():
    """AVX-512's 32 registers take the wide blocking, AVX2 (or a named CPU without features) the narrow one."""
    assert cpu_kernels.wide_vector_registers("host", "+avx2,+fma,+avx512f")
    assert not cpu_kernels.wide_vector_registers("host", "+avx2,+fma,-avx512f")
    assert not cpu_kernels.wide_vector_registers("haswell", "")
    code = ("from fedetr.nn import cpu_kernels, deform; "
            "print(cpu_kernels.WIDE_REGISTERS, cpu_kernels.WINOGRAD_TILES, cpu_kernels.PLANAR_CHUNK, deform.PIXELS)")
    env = dict(os.environ, NUMBA_CPU_NAME="haswell")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "4", "6", "4"]


@pytest.mark.parametrize("b, cin, cout, h, w, relu, bias", [
    (1, 36, 63, 13, 2 * WINOGRAD_TILES - 1, True, False),  # the motion conv's channels, the narrowest width
    (2, 16, 64, 8, 21, False, True),   # batch > 1, the ConvLSTM's gate convs
    (1, 64, 16, 9, 40, True, True),    # the fusion's merge; odd height: the last pair's lower row is not stored
    (1, 20, 5, 6, 33, False, True),    # fewer outputs than a vector: masked stores only
])
def test_winograd_conv3x3_matches_convolution(b, cin, cout, h, w, relu, bias):
    g = torch.Generator().manual_seed(cin + cout)
    x = torch.randn(b, cin, h, w, generator=g).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(cout, cin, 3, 3, generator=g) * 0.2
    shift = torch.randn(cout, generator=g) if bias else None
    exact = F.conv2d(x.double(), weight.double(), None if shift is None else shift.double(), padding=1)
    exact = exact.relu() if relu else exact
    out = winograd_conv3x3(x, winograd_kernel(weight), shift, cout, relu=relu)
    direct = F.conv2d(x, weight, shift, padding=1)
    direct_error = ((direct.relu() if relu else direct).double() - exact).abs().max().item()
    assert out.shape == (b, cout, h, w) and out.is_contiguous(memory_format=torch.channels_last)
    # every output written (no stale memory, no masked store spilling onto a neighbour), as exact as direct
    assert (out.double() - exact).abs().max().item() <= max(1.5 * direct_error, 2e-6)
    assert torch.equal(out, winograd_conv3x3(x, winograd_kernel(weight), shift, cout, relu=relu))


@pytest.mark.parametrize("tile", [2, 4])
def test_winograd_transforms_compute_a_tile_of_the_correlation(tile):
    """``A^T ((G g G^T) * (B^T d B)) A`` is the 3x3 correlation of the patch ``d`` (valid part), and
    :func:`winograd_kernel` holds ``G g G^T`` for each input and output, padded to whole vectors."""
    data, kernel_transform, inverse = (torch.tensor(m, dtype=torch.float64) for m in cpu_kernels._WINOGRAD[tile])
    g = torch.Generator().manual_seed(tile)
    patch, weight = torch.randn(tile + 2, tile + 2, generator=g, dtype=torch.float64), torch.randn(3, 3, generator=g,
                                                                                                  dtype=torch.float64)
    tile_out = inverse @ ((kernel_transform @ weight @ kernel_transform.T) * (data @ patch @ data.T)) @ inverse.T
    torch.testing.assert_close(tile_out, F.conv2d(patch[None, None], weight[None, None])[0, 0])
    weights = torch.randn(3, 2, 3, 3, generator=torch.Generator().manual_seed(0))
    kernel = winograd_kernel(weights, tile)
    assert kernel.shape == ((tile + 2) ** 2, 2, LANES) and not kernel[..., 3:].any()
    torch.testing.assert_close(kernel[:, 1, 2].double().view(tile + 2, tile + 2),
                               kernel_transform @ weights[2, 1].double() @ kernel_transform.T)


def test_winograd_conv3x3_reads_parts_side_by_side():
    """A tuple of maps is the conv of their concatenation along the channels (the fusion's two projections)."""
    g = torch.Generator().manual_seed(3)
    parts = tuple(torch.randn(2, c, 7, 19, generator=g).contiguous(memory_format=torch.channels_last) for c in (20, 12))
    weight = torch.randn(16, 32, 3, 3, generator=g) * 0.2
    whole = torch.cat(parts, dim=1)
    out = winograd_conv3x3(parts, winograd_kernel(weight), None, 16)
    assert torch.equal(out, winograd_conv3x3(whole, winograd_kernel(weight), None, 16))
    torch.testing.assert_close(out, F.conv2d(whole, weight, padding=1), atol=1e-5, rtol=1e-5)
    assert torch.equal(model.conv3x3(parts, weight), out)


def test_winograd_conv3x3_refusals():
    x = torch.randn(1, 16, 8, 32)
    kernel = winograd_kernel(torch.randn(16, 16, 3, 3))
    with pytest.raises(ValueError, match="3x3"):
        winograd_kernel(torch.randn(16, 16, 5, 5))
    with pytest.raises(ValueError, match="tile"):
        winograd_kernel(torch.randn(16, 16, 3, 3), tile=3)
    with pytest.raises(ValueError, match="not a Winograd kernel"):
        winograd_conv3x3(torch.randn(1, 8, 8, 32), kernel, None, 16)
    with pytest.raises(ValueError, match="not a Winograd kernel"):
        winograd_conv3x3(x, kernel, torch.zeros(15), 16)
    with pytest.raises(ValueError, match="wide"):
        winograd_conv3x3(torch.randn(1, 16, 8, 2 * WINOGRAD_TILES - 2), kernel, None, 16)
    with pytest.raises(ValueError, match="float32"):
        winograd_conv3x3(x.double(), kernel, None, 16)
    with pytest.raises(ValueError, match="parts of one size"):
        winograd_conv3x3((x[:, :8], torch.randn(1, 8, 8, 31)), kernel, None, 16)


def test_winograd_conv_layers_replace_the_dense_3x3_convs_of_a_fused_model_only():
    torch.manual_seed(0)
    net = model.FeDeTr().eval()
    state = torch.get_rng_state()
    net.fuse()
    assert torch.equal(state, torch.get_rng_state())  # fusing draws nothing from torch's generator
    replaced = {name for name, m in net.named_modules() if isinstance(m, model.WinogradConv2d)}
    assert replaced == {"fusion.event_proj.conv", "fusion.merge", "fusion.output.conv", "head.static.conv",
                        "head.recurrent.input_conv.conv", "head.recurrent.hidden_conv", "head.motion.output"}
    conv = net.head.recurrent.hidden_conv
    g = torch.Generator().manual_seed(2)
    for x in (torch.randn(1, 16, 9, 30, generator=g), torch.randn(1, 16, 9, 5, generator=g)):  # kernel; too narrow
        with torch.no_grad():
            torch.testing.assert_close(conv(x, relu=True), F.conv2d(x, conv.weight, conv.bias, padding=1).relu(),
                                       atol=1e-5, rtol=1e-5)
    x = torch.randn(1, 16, 9, 30, generator=g, requires_grad=True)  # autograd: nn.Conv2d's forward
    conv(x).sum().backward()
    assert x.grad is not None and not model.WinogradConv2d.takes(net.head.offsets.conv)  # grouped: not taken


def _folded_encoder(cin, stem, cout, seed):
    """A coarse extractor with BN statistics away from the identity, folded, and its float64 twin (unfolded)."""
    torch.manual_seed(seed)
    encoder = model.CoarseExtractor(cin, stem, cout).eval()
    for layer in (encoder.reduce, encoder.spatial, encoder.expand):
        layer.norm.running_mean.normal_()
        layer.norm.running_var.uniform_(0.5, 2)
        layer.norm.weight.data.normal_()
    exact = copy.deepcopy(encoder).double()
    for layer in (encoder.reduce, encoder.spatial, encoder.expand):
        layer.fold()
    return encoder, exact


@pytest.mark.parametrize("b, cin, stem, cout, h, w", [
    (1, 10, 10, 36, 9, 21),   # the event encoder's widths (a last, partial block of pixels)
    (2, 1, 8, 8, 5, 3),       # the frame encoder's, batch > 1, a row narrower than a block
    (1, 3, 16, 20, 1, 1),     # one pixel: all neighbours padding
])
def test_coarse_bottleneck_matches_the_torch_layers(b, cin, stem, cout, h, w):
    encoder, exact = _folded_encoder(cin, stem, cout, cin + cout)
    x = torch.randn(b, cin, h, w, generator=torch.Generator().manual_seed(h))
    x = x.contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        expected = exact(x.double())
        y = encoder.stem(x)
        out = coarse_bottleneck(y, *((m.conv.weight, m.conv.bias) for m in (encoder.reduce, encoder.spatial,
                                                                             encoder.expand)),
                                (encoder.shortcut.weight, encoder.shortcut.bias))
    assert out.shape == (b, cout, h, w) and out.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(out.double(), expected, atol=1e-5, rtol=1e-5)


def test_coarse_bottleneck_refusals():
    encoder, _ = _folded_encoder(2, 8, 8, 0)
    args = [(m.conv.weight, m.conv.bias) for m in (encoder.reduce, encoder.spatial, encoder.expand)]
    args.append((encoder.shortcut.weight, encoder.shortcut.bias))
    x = torch.randn(1, 8, 4, 4)
    with pytest.raises(ValueError, match="spatial"):
        coarse_bottleneck(x, args[0], (args[1][0][:, :1], args[1][1]), args[2], args[3])
    with pytest.raises(ValueError, match="at most 16"):
        wide = torch.randn(17, 8, 1, 1)
        coarse_bottleneck(x, (wide, torch.zeros(17)), (torch.randn(17, 17, 3, 3), torch.zeros(17)),
                          (torch.randn(8, 17, 1, 1), torch.zeros(8)), args[3])
    with pytest.raises(ValueError, match="float32 CPU"):
        coarse_bottleneck(x.double(), *args)


def test_only_a_fused_model_takes_the_compiled_bottlenecks(monkeypatch):
    calls = []
    monkeypatch.setattr(model, "coarse_bottleneck", lambda *a, **k: calls.append(1) or coarse_bottleneck(*a, **k))
    plain, fused = _plain_and_fused(4)
    assert not plain.event_encoder.compiled_bottleneck and fused.event_encoder.compiled_bottleneck
    assert not fused.frame_encoder.compiled_bottleneck
    frame, voxel = torch.rand(1, 1, 24, 40), torch.randn(1, 10, 24, 40)
    with torch.no_grad():
        torch.testing.assert_close(fused(frame, voxel), plain(frame, voxel), atol=1e-4, rtol=1e-4)
    assert calls == [1]  # the event encoder's (the frame encoder's is too narrow to gain)


def test_the_wide_register_blocking_computes_the_same(tmp_path):
    """AVX-512's blocking (8 tiles, 8 pixels at a time) on this CPU: the Winograd, IRFFN, bottleneck and output
    tail tests pass with those constants too (compiled afresh, in a process of their own)."""
    code = ("import sys, pytest, fedetr.nn.cpu_kernels as k; k.WINOGRAD_TILES = 8; k.FFN_PIXELS = 8; "
            f"sys.exit(pytest.main(['-v', '-p', 'no:cacheprovider', {__file__!r}, '-k', "
            "'(winograd or ffn or bottleneck or grouped_conv_relu_logits) and not wide_register']))")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    # the narrowest Winograd case is 2 * 8 - 1 pixels wide there: the constants took
    assert "1-36-63-13-15-True-False] PASSED" in out.stdout
