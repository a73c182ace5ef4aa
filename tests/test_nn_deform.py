"""Our deformable convolution against torchvision.ops.deform_conv2d (forward and backward)."""

import pytest
import torch
import torchvision

from fedetr.nn import deform
from fedetr.nn.deform import deform_conv2d


def _case(seed, dtype=torch.float64, b=2, c=3, o=4, h=7, w=9, spread=3.0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(b, c, h, w, generator=g, dtype=dtype)
    # Offsets up to several pixels: many taps land outside the image or straddle its border.
    offset = torch.randn(b, 18, h, w, generator=g, dtype=dtype) * spread
    weight = torch.randn(o, c, 3, 3, generator=g, dtype=dtype)
    bias = torch.randn(o, generator=g, dtype=dtype)
    return x, offset, weight, bias


@pytest.mark.parametrize("seed", [0, 1])
def test_forward_matches_torchvision_both_gathers(seed):
    x, offset, weight, bias = _case(seed)
    expected = torchvision.ops.deform_conv2d(x, offset, weight, bias, padding=1)
    with torch.no_grad():  # numba gather
        compiled = deform_conv2d(x, offset, weight, bias)
    x.requires_grad_(True)  # grid_sample gather
    sampled = deform_conv2d(x, offset, weight, bias)
    torch.testing.assert_close(compiled, expected, atol=1e-10, rtol=0)
    torch.testing.assert_close(sampled.detach(), expected, atol=1e-10, rtol=0)


def test_backward_matches_torchvision():
    x, offset, weight, bias = _case(2)
    grads = []
    for fn in (lambda *a: torchvision.ops.deform_conv2d(*a, padding=1), deform_conv2d):
        leaves = [t.clone().requires_grad_(True) for t in (x, offset, weight, bias)]
        out = fn(*leaves)
        upstream = torch.linspace(-1, 1, out.numel(), dtype=out.dtype).view(out.shape)
        (out * upstream).sum().backward()
        grads.append([t.grad for t in leaves])
    for name, ours, theirs in zip(("input", "offset", "weight", "bias"), grads[1], grads[0]):
        assert ours.abs().max() > 0, name
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=0, msg=f"gradient wrt {name}")


def test_samples_on_the_border_read_zero_padding():
    # Offsets that put every tap exactly on y = -1 or x = W: torchvision and ours give 0 there.
    x = torch.rand(1, 2, 5, 6, dtype=torch.float64) + 1
    weight = torch.ones(1, 2, 3, 3, dtype=torch.float64)
    offset = torch.zeros(1, 18, 5, 6, dtype=torch.float64)
    offset[:, 0::2] = -10.0  # far above the image
    with torch.no_grad():
        out = deform_conv2d(x, offset, weight)
    assert torch.count_nonzero(out) == 0
    expected = torchvision.ops.deform_conv2d(x, offset * 0 + 0.3, weight, padding=1)
    with torch.no_grad():
        torch.testing.assert_close(deform_conv2d(x, offset * 0 + 0.3, weight), expected)


def test_float32_and_channels_last_input():
    x, offset, weight, bias = _case(4, dtype=torch.float32, b=1, c=14, o=14, h=20, w=24)
    with torch.no_grad():
        out = deform_conv2d(x.contiguous(memory_format=torch.channels_last), offset, weight, bias)
    assert out.shape == (1, 14, 20, 24) and out.is_contiguous(memory_format=torch.channels_last)
    expected = torchvision.ops.deform_conv2d(x, offset, weight, bias, padding=1)
    torch.testing.assert_close(out, expected, atol=2e-4, rtol=1e-5)


def test_offsets_as_a_channel_slice_of_a_channels_last_tensor():
    # a fused model's nine steps read their offsets from one [B, 9 * 18, H, W] channels-last conv output
    x, offset, weight, bias = _case(6, dtype=torch.float32, b=2, c=6, o=4, h=9, w=12)
    all_steps = torch.cat([torch.randn_like(offset), offset, torch.randn_like(offset)], dim=1)
    sliced = all_steps.contiguous(memory_format=torch.channels_last)[:, 18:36]
    assert not sliced.is_contiguous() and not sliced.is_contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        torch.testing.assert_close(deform_conv2d(x, sliced, weight, bias),
                                   torchvision.ops.deform_conv2d(x, offset, weight, bias, padding=1),
                                   atol=2e-4, rtol=1e-5)


@pytest.mark.parametrize("band_bytes", [1, 3 * 13 * 9 * 5 * 4, deform.BAND_BYTES])
def test_compiled_bands_match_grid_sample(monkeypatch, band_bytes):
    # 1 byte: one image row per band; 3 rows per band (the last band is shorter); one band.
    monkeypatch.setattr(deform, "BAND_BYTES", band_bytes)
    x, offset, weight, bias = _case(5, dtype=torch.float32, b=2, c=5, o=3, h=11, w=13)
    with torch.no_grad():
        compiled = deform_conv2d(x, offset, weight, bias)
    sampled = deform_conv2d(x.requires_grad_(True), offset, weight, bias)
    torch.testing.assert_close(compiled, sampled.detach(), atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("c, o, w", [(16, 16, 21), (32, 16, 16), (16, 48, 37)])
def test_fused_taps_float32_multiples_of_16(monkeypatch, c, o, w):
    # float32, 16-channel blocks, rows of at least 16 pixels: each tap multiplied into the output in
    # registers, no columns; rows in blocks of 16 pixels (16: one block, 21 and 37: a last block that
    # overlaps the one before it)
    def no_gather(*args):
        raise AssertionError("the column gather ran")

    monkeypatch.setattr(deform, "_gather", no_gather)
    x, offset, weight, bias = _case(7, dtype=torch.float32, b=2, c=c, o=o, h=10, w=w)
    offset[0, :, 0, :6] = torch.tensor([float("nan"), float("inf"), -float("inf"), 1e30, -1.0, -0.999]).view(1, 6)
    both = torch.cat([torch.randn_like(offset), offset], dim=1)
    outside = torch.nan_to_num(offset, nan=1e30)  # a NaN offset samples 0, as one far outside (torchvision: undefined)
    expected = torchvision.ops.deform_conv2d(x.double(), outside.double(), weight.double(), bias.double(), padding=1)
    tv32 = torchvision.ops.deform_conv2d(x, outside, weight, bias, padding=1)
    with torch.no_grad():
        # plain, a channel slice of a planar map (the fused offset predictor's), of a channels-last map
        for off in (offset, both[:, 18:], both.contiguous(memory_format=torch.channels_last)[:, 18:]):
            out = deform_conv2d(x.contiguous(memory_format=torch.channels_last), off, weight, bias)
            assert out.is_contiguous(memory_format=torch.channels_last)
            torch.testing.assert_close(out.double(), expected, atol=1e-4, rtol=1e-5)
            torch.testing.assert_close(out, tv32, atol=1e-5, rtol=1e-5)  # float32 coordinates, as torchvision's
        no_bias = deform_conv2d(x, offset, weight)
    torch.testing.assert_close(no_bias.double(), expected - bias.double().view(1, o, 1, 1), atol=1e-4, rtol=1e-5)


@pytest.mark.parametrize("c, o, w, dtype", [(16, 16, 21, torch.float32), (16, 32, 37, torch.float32),
                                             (16, 16, 15, torch.float32), (3, 4, 9, torch.float64)])
def test_relu_and_channel_sums_on_every_path(c, o, w, dtype):
    # the fused taps (w 21, 37: a last block overlapping the one before, counted once), the column
    # gather (a row narrower than a block; float64), and the differentiable path
    x, offset, weight, bias = _case(9, dtype=dtype, b=2, c=c, o=o, h=6, w=w)
    expected = torchvision.ops.deform_conv2d(x.double(), offset.double(), weight.double(), bias.double(),
                                             padding=1).relu()
    for grad in (False, True):
        sums = torch.full((2, o), float("nan"), dtype=torch.float64)
        with torch.set_grad_enabled(grad):
            out = deform_conv2d(x.clone().requires_grad_(grad), offset, weight, bias, relu=True, channel_sums=sums)
        torch.testing.assert_close(out.detach().double(), expected, atol=1e-4, rtol=1e-5)
        torch.testing.assert_close(sums, expected.sum(dim=(2, 3)), atol=1e-3, rtol=1e-6)
    with pytest.raises(ValueError, match="channel_sums must be a float64 tensor of shape"):
        deform_conv2d(x, offset, weight, bias, channel_sums=torch.zeros(2, o))


def test_rows_narrower_than_a_block_take_the_column_gather(monkeypatch):
    calls = []
    gather = deform._gather
    monkeypatch.setattr(deform, "_gather", lambda *a: calls.append(1) or gather(*a))
    x, offset, weight, bias = _case(8, dtype=torch.float32, b=1, c=16, o=16, h=6, w=15)
    expected = torchvision.ops.deform_conv2d(x.double(), offset.double(), weight.double(), bias.double(), padding=1)
    with torch.no_grad():
        out = deform_conv2d(x.contiguous(memory_format=torch.channels_last), offset, weight, bias)
    assert calls
    torch.testing.assert_close(out.double(), expected, atol=1e-4, rtol=1e-5)
