"""FeDeTr with random weights: shapes, init, recurrent state, input checks, fusion, training."""

import math

import pytest
import torch

from fedetr.errors import ModelInputError
from fedetr.nn import FeDeTr, FeDeTrConfig
from fedetr.nn.model import PROPAGATION_LANES

H, W = 32, 48


@pytest.fixture(scope="module")
def model():
    return FeDeTr().eval()


def _inputs(b=1, seed=0, h=H, w=W):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(b, 1, h, w, generator=g), torch.randint(-2, 3, (b, 10, h, w), generator=g).float()


def _randomise_bn(model, seed=0):
    """Give every BN non-trivial running statistics and affine parameters (as trained weights have)."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=g) * 0.2)
            m.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(n, generator=g) * 0.1)
    return model


def test_shapes_and_parameter_count():
    model = FeDeTr()
    with torch.no_grad():
        out = model(*_inputs(b=2))
    assert out.shape == (2, 10, H, W)
    # The release's 217,757 parameters, less the 8 dead taps of its two 3x3 convs on 1x1 maps.
    assert sum(p.numel() for p in model.parameters()) == 217_757 - (32 * 8 + 32 * 36) * 8


def test_seeded_init_is_reproducible_and_follows_release_rules():
    torch.manual_seed(7)
    a = FeDeTr()
    torch.manual_seed(7)
    b = FeDeTr()
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        assert torch.equal(pa, pb), name
    attn = a.fusion.transformer.attn
    assert torch.count_nonzero(attn.proj.bias) == 0  # CMT conv init: zero bias
    assert abs(attn.query.weight.std().item() - math.sqrt(2 / 16)) < 0.1
    bound = math.sqrt(6 / (14 * 9))  # kaiming-uniform(relu) of the deformable convs
    w = a.head.propagation[0].weight
    assert w.abs().max() <= bound and w.abs().max() > 0.8 * bound


def test_state_persists_and_resets():
    model = FeDeTr().eval()
    frame, voxel = _inputs()
    with torch.no_grad():
        first = model(frame, voxel)
        second = model(frame, voxel)
        model.reset_state()
        again = model(frame, voxel)
    assert not torch.allclose(first, second)  # the ConvLSTM state changed the output
    torch.testing.assert_close(again, first)


def test_per_sample_reset_mask():
    model = _randomise_bn(FeDeTr()).eval()
    frames, voxels = _inputs(b=2, seed=1)
    with torch.no_grad():
        model(frames, voxels)
        state = [t.clone() for t in model.head.recurrent.state]
        model.reset_state(torch.tensor([True, False]))
        out = model(frames, voxels)
        fresh = FeDeTr().eval()
        fresh.load_state_dict(model.state_dict())
        expected0 = fresh(frames[:1], voxels[:1])
        fresh.head.recurrent.state = (state[0][1:], state[1][1:])
        expected1 = fresh(frames[1:], voxels[1:])
    torch.testing.assert_close(out[:1], expected0)
    torch.testing.assert_close(out[1:], expected1)


def test_state_restarts_when_the_size_changes():
    model = FeDeTr().eval()
    with torch.no_grad():
        model(*_inputs())
        small = model(*_inputs(h=16, w=32))
        model.reset_state()
        fresh = model(*_inputs(h=16, w=32))
    torch.testing.assert_close(small, fresh)


@pytest.mark.parametrize("frame_shape, voxel_shape, message", [
    ((1, 3, H, W), (1, 10, H, W), "frame must be"),
    ((1, 1, H, W), (1, 9, H, W), "voxel must be"),
    ((1, 1, H, W), (1, 10, H, W + 1), "differ"),
    ((2, 1, H, W), (1, 10, H, W), "differ"),
    ((1, H, W), (1, 10, H, W), "frame must be"),
    ((1, 1, 8, 8), (1, 10, 8, 8), "at least 16x16"),
])
def test_bad_shapes_raise(model, frame_shape, voxel_shape, message):
    with pytest.raises(ModelInputError, match=message):
        model(torch.zeros(frame_shape), torch.zeros(voxel_shape))


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_inputs_raise(model, bad):
    frame, voxel = _inputs()
    voxel[0, 3, 5, 5] = bad
    with pytest.raises(ModelInputError, match="voxel holds NaN"):
        model(frame, voxel)
    frame[0, 0, 1, 1] = bad
    with pytest.raises(ModelInputError, match="frame holds NaN"):
        model(frame, voxel)


def test_finite_inputs_whose_sum_overflows_pass_and_opposite_infinities_do_not(model):
    frame, voxel = _inputs()
    voxel[0, :2, 0, 0] = 3e38  # finite, but the float32 sum overflows to inf
    model.check_inputs(frame, voxel)
    voxel[0, :2, 0, 0] = torch.tensor([float("inf"), -float("inf")])  # the sum is NaN
    with pytest.raises(ModelInputError, match="voxel holds NaN"):
        model.check_inputs(frame, voxel)


def test_fused_model_computes_the_same_function():
    torch.manual_seed(3)
    faithful = _randomise_bn(FeDeTr(FeDeTrConfig(deform="torchvision", attention="matmul"))).eval()
    fast = FeDeTr().eval()
    fast.load_state_dict(faithful.state_dict())
    fast.fuse()
    assert fast.is_fused and not any(isinstance(m, torch.nn.BatchNorm2d) for m in fast.modules()
                                     if m is not fast.fusion.transformer.ffn.expand[2]
                                     and m is not fast.fusion.transformer.ffn.depthwise[2])
    assert all(step.weight.shape[:2] == (PROPAGATION_LANES, PROPAGATION_LANES) for step in fast.head.propagation)
    assert fast.head.static.conv.weight.is_contiguous(memory_format=torch.channels_last)
    padding = []
    hooks = [step.register_forward_hook(lambda m, i, out: padding.append(out[:, 14:].abs().max()))
             for step in fast.head.propagation]
    with torch.no_grad():
        for seed in range(3):  # three recurrent steps of a batch of two (the per-sample weights)
            frame, voxel = _inputs(b=2, seed=seed)
            frame[1], voxel[1] = frame[1] ** 3, voxel[1] * torch.linspace(0, 4, W)  # unlike the first sample
            out = fast(frame, voxel)
            assert out.is_contiguous()
            torch.testing.assert_close(out, faithful(frame, voxel), atol=1e-4, rtol=1e-4)
    assert len(padding) == 27 and max(padding) == 0  # the widened channels stay zero through every step
    for hook in hooks:
        hook.remove()


@pytest.mark.parametrize("size", [(5, 7), (3, 3), (16, 20)])
def test_composed_fusion_mix_equals_the_gated_branches(size):
    """The fused model's merge conv with the gates and 1x1 mixes in its weights (per sample; the
    mixes' biases through the zero padding of the border rows and columns) equals the branches
    gated, mixed and merged apart."""
    torch.manual_seed(5)
    fusion = FeDeTr().eval().fuse().fusion
    for layer in (fusion.frame_mix, fusion.event_mix, fusion.merge):
        layer.bias.data.normal_()  # biases that show at the border
    g = torch.Generator().manual_seed(1)
    a, b = (torch.rand(2, 32, *size, generator=g).contiguous(memory_format=torch.channels_last) for _ in range(2))
    frame_scale, event_scale = torch.rand(2, 32, generator=g) + 0.5, torch.rand(2, 32, generator=g) + 0.5
    with torch.no_grad():
        composed = fusion._composed_merge((a, b), frame_scale, event_scale)
        plain = fusion.merge(torch.cat([fusion.frame_mix(a * frame_scale[:, :, None, None]),
                                        fusion.event_mix(b * event_scale[:, :, None, None])], dim=1))
    torch.testing.assert_close(composed, plain, atol=1e-5, rtol=1e-5)
    assert fusion.composed_mix  # what the fused model's forward takes


def test_widen_propagation_needs_folded_batchnorms():
    with pytest.raises(RuntimeError, match="folded"):
        FeDeTr().eval().head.widen_propagation(16)


def test_widened_stem_is_the_same_function():
    """The event encoder's stem padded from 10 to 16 channels (zero weights in the two convs that
    read it) gives the same features, and its padding channels are 0."""
    torch.manual_seed(6)
    encoder = _randomise_bn(FeDeTr()).eval().event_encoder
    with pytest.raises(RuntimeError, match="folded"):
        encoder.widen_stem(16)
    encoder.reduce.fold()
    voxel = _inputs(b=2, seed=3)[1]
    with torch.no_grad():
        before = encoder(voxel)
        encoder.widen_stem(16)
        stem = encoder.stem(voxel)
        after = encoder(voxel)
    assert encoder.stem.out_channels == 16 and encoder.shortcut.in_channels == 16
    assert stem[:, 10:].abs().max() == 0
    torch.testing.assert_close(after, before, atol=1e-5, rtol=1e-5)


def test_calibrate_logits_is_an_exact_affine_map_of_the_output():
    torch.manual_seed(4)
    plain = _randomise_bn(FeDeTr()).eval()
    calibrated = FeDeTr().eval()
    calibrated.load_state_dict(plain.state_dict())
    assert calibrated.calibrate_logits(2.5, -1.25) is calibrated
    with torch.no_grad():
        for seed in range(2):  # the recurrent state is untouched: two steps
            frame, voxel = _inputs(seed=seed)
            torch.testing.assert_close(calibrated(frame, voxel), 2.5 * plain(frame, voxel) - 1.25, atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="scale > 0"):
        calibrated.calibrate_logits(0.0, 1.0)


def test_fuse_needs_eval_mode():
    with pytest.raises(RuntimeError, match="eval"):
        FeDeTr().fuse()


def test_training_step_reaches_every_parameter():
    torch.manual_seed(0)
    model = FeDeTr().train()
    frames, voxels = _inputs(b=2)
    loss = 0
    for _ in range(2):  # two recurrent steps, gradients through the state
        loss = loss + model(frames, voxels).square().mean()
    loss.backward()
    model.detach_state()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing
    assert not model.head.recurrent.state[0].requires_grad
