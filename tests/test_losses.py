"""Analytic cases of the training losses (spec/training.md (d))."""

import math

import pytest
import torch

from fedetr.errors import ModelInputError
from fedetr.train.losses import (blob_shape_loss, consistency_loss, corner_focal_loss, consistency_peaky_loss, consistency_peaky_terms, fedetr_loss,
                                 frame_instant_warp_loss, heat_centroid_loss, offset_flow_loss, pair_cosines, window_centroids,
                                 patch_grid_shape, peaky_loss, peaky_max_mean)
from fedetr.simulate.corners import corner_heatmaps
from fedetr.train.warp import relative_homographies


def _shift(dx: float, dy: float) -> torch.Tensor:
    return torch.tensor([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _blobs(height, width, centres, sigma=2.0):
    ys, xs = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                            indexing="ij")
    out = torch.zeros(height, width)
    for cx, cy in centres:
        out = torch.maximum(out, torch.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * sigma ** 2)))
    return out


def test_identical_heatmaps_under_identity_warp_give_zero_consistency():
    torch.manual_seed(0)
    heat = torch.rand(2, 5, 60, 75)
    same = heat[:, :1].expand(2, 5, 60, 75).contiguous()
    eye = torch.eye(3).expand(2, 4, 3, 3)
    cos = pair_cosines(same, eye)
    assert cos.shape == (2, 4, patch_grid_shape(60, 75)[0] * patch_grid_shape(60, 75)[1])
    assert consistency_loss(cos).item() == pytest.approx(0.0, abs=1e-6)
    # different random maps are not consistent
    assert consistency_loss(pair_cosines(heat, eye)).item() > 0.1


def test_consistency_follows_the_ground_truth_motion():
    # map n+1 is map n moved by (+3, -2) px: zero loss with the true homography, positive with identity
    a = _blobs(60, 90, [(20, 20), (50, 35), (70, 25)])
    b = _blobs(60, 90, [(23, 18), (53, 33), (73, 23)])
    heat = torch.stack([a, b])[None]
    good = consistency_loss(pair_cosines(heat, _shift(3, -2)[None, None]))
    bad = consistency_loss(pair_cosines(heat, torch.eye(3)[None, None]))
    assert good.item() < 1e-3 < 0.3 < bad.item()


def test_invalid_pairs_are_ignored():
    a = _blobs(40, 40, [(20, 20)])
    heat = torch.stack([a, a, torch.rand(40, 40)])[None]
    cos = pair_cosines(heat, torch.eye(3).expand(1, 2, 3, 3))
    assert consistency_loss(cos, torch.tensor([[True, False]])).item() == pytest.approx(0.0, abs=1e-6)
    assert consistency_loss(cos).item() > 0.1


@pytest.mark.parametrize("value", [0.0, 0.3, 1.0])
def test_flat_heatmap_gives_peaky_loss_one(value):
    heat = torch.full((1, 2, 80, 90), value)
    assert peaky_loss(heat).item() == pytest.approx(1.0, abs=1e-5)
    # the release's zero-padded means: exact only away from the 16-px border band, bright borders rewarded
    local_max, local_mean = peaky_max_mean(heat, include_pad=True)
    assert torch.allclose((local_max - local_mean)[..., 16:-16, 16:-16], torch.zeros(1), atol=1e-6)
    if value > 0:
        assert peaky_loss(heat, include_pad=True).item() < 1.0 - 1e-3


def test_isolated_peaks_are_peakier_than_noise():
    peaks = _blobs(64, 64, [(16 + 31 * i, 16 + 31 * j) for i in range(2) for j in range(2)], sigma=1.0)
    noise = torch.rand(64, 64)
    assert peaky_loss(peaks[None, None]).item() < peaky_loss(noise[None, None]).item() < 1.0


def test_mask_suppresses_inconsistent_patches():
    # 60x90 maps: a 3x5 patch grid, consistent (cos 1) in the two left columns, inconsistent (cos 0) on the right
    grid = patch_grid_shape(60, 90)
    cos = torch.tensor([1.0, 1.0, 0.5, 0.0, 0.0]).repeat(grid[0])[None]
    background = 0.05
    left = (background + _blobs(60, 90, [(15, 30)], sigma=1.0)).clamp(max=1)[None, None]
    right = (background + _blobs(60, 90, [(74, 30)], sigma=1.0)).clamp(max=1)[None, None]
    # unmasked peaky does not care where the peak is; the masked loss rewards it only where consistent
    assert peaky_loss(left).item() == pytest.approx(peaky_loss(right).item(), abs=1e-4)
    cp_left, cp_right = (consistency_peaky_terms(h, cos, grid).item() for h in (left, right))
    assert cp_left < cp_right - 0.05
    # gradient descent darkens the inconsistent side and sharpens the consistent one
    heat = right.clone().requires_grad_(True)
    consistency_peaky_terms(heat, cos, grid).sum().backward()
    g = heat.grad[0, 0]
    assert g[:, 67:].sum() > 0 and (g[:, 67:] >= -1e-6).float().mean() > 0.95
    heat = left.clone().requires_grad_(True)
    consistency_peaky_terms(heat, cos, grid).sum().backward()
    assert heat.grad[0, 0, 30, 15] < 0  # the consistent peak is pushed up


def test_masked_loss_runs_on_pairs():
    eye = torch.eye(3).expand(2, 3, 3, 3)
    heat = torch.rand(2, 4, 45, 60, requires_grad=True)
    loss = consistency_peaky_loss(heat, pair_cosines(heat, eye), torch.tensor([[True] * 3, [True, False, True]]))
    loss.backward()
    assert math.isfinite(loss.item()) and heat.grad[:, 0].abs().sum() > 0  # through the masks' cosines


def test_total_loss_is_weighted_sum_and_differentiable():
    torch.manual_seed(2)
    logits = torch.randn(2, 6, 32, 48, requires_grad=True)
    pair_h = relative_homographies(torch.stack([_shift(0.5 * k, 0.2 * k) for k in range(6)]).expand(2, 6, 3, 3))
    for masked in (False, True):
        terms = fedetr_loss(logits.sigmoid(), pair_h, alpha=0.25, masked=masked)
        assert torch.allclose(terms.total, terms.consistency + 0.25 * terms.peaky)
        assert math.isfinite(terms.total.item())
        grad, = torch.autograd.grad(terms.total, logits)
        assert torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_relative_homographies_compose_back():
    absolute = torch.stack([_shift(1.0 * k, -0.5 * k) @ torch.diag(torch.tensor([1 + 0.01 * k, 1.0, 1.0]))
                            for k in range(4)])
    rel = relative_homographies(absolute)
    assert torch.allclose(rel[2] @ rel[1] @ rel[0] @ absolute[0], absolute[3], atol=1e-5)


def test_corner_focal_loss_matches_its_formula_and_counts_positives():
    torch.manual_seed(0)
    logits = torch.randn(2, 3, 8, 9, dtype=torch.float64)
    target = torch.rand(2, 3, 8, 9, dtype=torch.float64) * 0.9
    target[0, 1, 2, 3] = target[1, 2, 5, 5] = target[1, 0, 0, 8] = 1.0
    p = torch.sigmoid(logits)
    pos = target == 1
    expected = -(((1 - p) ** 2 * torch.log(p))[pos].sum()
                 + ((1 - target) ** 4 * p ** 2 * torch.log(1 - p))[~pos].sum()) / 3
    assert corner_focal_loss(logits, target).item() == pytest.approx(expected.item(), rel=1e-9)


def test_corner_focal_loss_is_zero_for_a_confident_right_answer_and_pulls_peaks_up():
    target = torch.zeros(1, 1, 6, 6)
    target[0, 0, 2, 2] = 1.0
    right = torch.where(target == 1, 30.0, -30.0)
    assert corner_focal_loss(right, target).item() < 1e-10
    # a flat map: the gradient raises the keypoint pixel and lowers the background
    flat = torch.zeros(1, 1, 6, 6, requires_grad=True)
    corner_focal_loss(flat, target).backward()
    assert flat.grad[0, 0, 2, 2] < 0 and (flat.grad[0, 0][target[0, 0] == 0] > 0).all()
    # no keypoint at all: normalised by one, finite
    assert math.isfinite(corner_focal_loss(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4)).item())


def _corner_target(x: float, y: float) -> torch.Tensor:
    """``[1, 1, 16, 16]`` target of one corner at (x, y) px (the training targets' blob)."""
    hm = corner_heatmaps(torch.tensor([[x, y]]).numpy().astype("float64"), torch.eye(3)[None].numpy(), 16, 16)
    return torch.from_numpy(hm)[None]


def _centroid_x(logits: torch.Tensor) -> float:
    """x (px) of the heat centroid in the 7×7 window around pixel (8, 8): the pipeline's refinement."""
    heat = torch.sigmoid(logits)[0, 0, 5:12, 5:12]
    return float((heat.sum(0) * torch.arange(5, 12.0)).sum() / heat.sum())


def test_shape_and_centroid_losses_move_a_stale_blob_to_the_sub_pixel_target_where_the_focal_loss_does_not():
    target = _corner_target(8.4, 7.8)
    stale = torch.logit(_corner_target(8.2, 7.8).clamp(1e-4, 1 - 1e-4))  # the blob of an instant earlier
    assert ((stale.sigmoid() >= 1 - 1e-3) == (target >= 1)).all()  # the same saturated pixels
    ends = {}
    for loss_fn in (corner_focal_loss, blob_shape_loss, heat_centroid_loss):
        logits = stale.clone().requires_grad_(True)
        opt = torch.optim.Adam([logits], lr=0.05)
        for _ in range(300):
            opt.zero_grad()
            loss_fn(logits, target).backward()
            opt.step()
        ends[loss_fn] = _centroid_x(logits.detach())
    assert _centroid_x(stale) == pytest.approx(8.2, abs=0.02)
    assert ends[blob_shape_loss] == pytest.approx(8.4, abs=0.01)
    assert ends[heat_centroid_loss] == pytest.approx(8.4, abs=0.01)
    assert abs(ends[corner_focal_loss] - 8.4) > 0.05


def test_blob_shape_loss_is_the_blob_entropy_at_its_minimum():
    target = _corner_target(8.3, 7.8)
    right = torch.logit(target.clamp(1e-6, 1 - 1e-6)).requires_grad_(True)
    loss = blob_shape_loss(right, target)
    loss.backward()
    y = target[target > 0].clamp(1e-6, 1 - 1e-6)
    assert loss.item() == pytest.approx((-(y * y.log() + (1 - y) * (1 - y).log())).mean().item(), abs=1e-5)
    assert right.grad.abs().max().item() < 1e-6
    # no blob: zero, and still differentiable
    empty = torch.zeros(1, 1, 4, 4, requires_grad=True)
    blob_shape_loss(empty, torch.zeros(1, 1, 4, 4)).backward()
    assert empty.grad is not None and empty.grad.abs().max().item() == 0.0


def test_window_centroids_are_the_detectors_refinement():
    from fedetr.detect import refine_subpixel
    logits = torch.randn(1, 1, 12, 14) * 3
    centroids = window_centroids(torch.sigmoid(logits))[0, 0]                        # [2, H, W]
    ys, xs = torch.tensor([0, 5, 11]), torch.tensor([3, 7, 13])                      # border pixels included
    dy, dx = refine_subpixel(logits[0, 0], ys, xs, mode="centroid")
    assert torch.allclose(centroids[0, ys, xs], dx, atol=1e-5) and torch.allclose(centroids[1, ys, xs], dy, atol=1e-5)


def test_heat_centroid_loss_is_the_centroid_distance_in_pixels():
    target = _corner_target(8.3, 7.8)
    for shift in (0.0, 0.2, 0.5):
        moved = torch.logit(_corner_target(8.3 + shift, 7.8).clamp(1e-6, 1 - 1e-6))
        assert heat_centroid_loss(moved, target).item() == pytest.approx(shift, abs=0.02)
    # no target corner: zero, and still differentiable
    empty = torch.zeros(1, 1, 4, 4, requires_grad=True)
    heat_centroid_loss(empty, torch.zeros(1, 1, 4, 4)).backward()
    assert empty.grad is not None and empty.grad.abs().max().item() == 0.0


def _moving_window(step_px: float, instants: int = 10, height: int = 40, width: int = 56):
    """One window whose instant k shows two blobs moved by ``(k - 9) * step_px`` in x, its homographies
    ``[1, 1, N, 3, 3]`` and the heat of a window that holds the frame instant's blobs still."""
    moves = torch.stack([_shift((k - instants + 1) * step_px, 0.0) for k in range(instants)]).double()
    centres = [(20.0, 15.0), (38.0, 26.0)]
    moving = torch.stack([_blobs(height, width, [(x + (k - instants + 1) * step_px, y) for x, y in centres])
                          for k in range(instants)])
    still = moving[-1:].expand(instants, height, width)
    return moves[None, None], moving[None] * 0.9 + 0.01, still[None] * 0.9 + 0.01


def test_frame_instant_warp_loss_is_zero_for_heat_that_moves_with_the_scene():
    homographies, moving, _ = _moving_window(0.5)
    assert frame_instant_warp_loss(torch.logit(moving), homographies).item() < 5e-3  # bilinear warp only
    still_scene, _, frozen = _moving_window(0.0)
    assert frame_instant_warp_loss(torch.logit(frozen), still_scene).item() == pytest.approx(0.0, abs=1e-4)


def test_frame_instant_warp_loss_punishes_heat_held_at_the_frame_instant_and_moves_it():
    homographies, moving, still = _moving_window(0.5)
    held = torch.logit(still).requires_grad_(True)
    loss = frame_instant_warp_loss(held, homographies)
    assert loss.item() > 0.3
    loss.backward()
    assert held.grad[0, -1].abs().max().item() == 0.0  # the frame instant is the teacher, not trained
    assert held.grad[0, :-1].abs().max().item() > 0
    logits = torch.logit(still).clone().requires_grad_(True)
    opt = torch.optim.Adam([logits], lr=0.05)
    for _ in range(200):
        opt.zero_grad()
        frame_instant_warp_loss(logits, homographies).backward()
        opt.step()
    heat = torch.sigmoid(logits.detach())[0, 0]
    xs = torch.arange(heat.shape[1], dtype=torch.float32)
    row = heat[15]
    window = (xs - 15.5).abs() <= 4  # the first blob, 4.5 px left of its frame-instant place (20)
    assert float((row[window] * xs[window]).sum() / row[window].sum()) == pytest.approx(15.5, abs=0.3)


def test_frame_instant_warp_loss_takes_several_windows_and_checks_shapes():
    homographies, moving, still = _moving_window(0.5)
    two = torch.cat([torch.logit(moving), torch.logit(still)], dim=1)
    both = frame_instant_warp_loss(two, torch.cat([homographies, homographies], dim=1))
    alone = frame_instant_warp_loss(torch.logit(still), homographies)
    assert both.item() == pytest.approx((alone.item() + frame_instant_warp_loss(torch.logit(moving), homographies).item()) / 2,
                                        rel=1e-5)
    with pytest.raises(ModelInputError, match="windows"):
        frame_instant_warp_loss(two[:, :15], torch.cat([homographies, homographies], dim=1))
    # a calibration compares the heat of the mapped logits (what the detector reads after export)
    raw = torch.logit(still) * 0.4 - 1.0
    assert frame_instant_warp_loss(raw, homographies, (2.5, 2.5)).item() == pytest.approx(
        frame_instant_warp_loss(raw * 2.5 + 2.5, homographies).item(), rel=1e-6)


def test_a_frozen_teachers_frame_instant_teaches_every_instant_the_frame_instant_included():
    homographies, moving, still = _moving_window(0.5)
    teacher = torch.logit(moving)
    assert frame_instant_warp_loss(teacher, homographies, teacher=teacher).item() < 5e-3
    drifted = torch.logit(moving).clone()
    drifted[:, -1] -= 2.0  # the frame instant's heat sank: the teacher's pulls it back
    drifted.requires_grad_(True)
    loss = frame_instant_warp_loss(drifted, homographies, teacher=teacher)
    loss.backward()
    assert loss.item() > 0.05 and drifted.grad[0, -1].abs().max().item() > 0
    with pytest.raises(ModelInputError, match="teacher"):
        frame_instant_warp_loss(teacher, homographies, teacher=teacher[:, :5])
    # teacher_peak: a still teacher whose heat peaks mid-window teaches that level at the frame instant's place
    level = torch.linspace(0.4, 1.0, 10).view(1, 10, 1, 1)
    held = torch.logit((still - 0.01) / 0.9 * level * 0.9 + 0.01)
    peak_taught = frame_instant_warp_loss(torch.logit(moving), homographies, teacher=held.flip(1), teacher_peak=True)
    frame_taught = frame_instant_warp_loss(torch.logit(moving), homographies, teacher=held.flip(1))
    assert peak_taught.item() < 5e-3 < frame_taught.item()
    with pytest.raises(ModelInputError, match="needs a teacher"):
        frame_instant_warp_loss(teacher, homographies, teacher_peak=True)


def test_offset_flow_loss_is_the_distance_of_the_mean_tap_offset_from_the_motion():
    # the scene moves 0.3 px right and 0.1 px down per instant: the earlier instant's point p is at p + (0.3, 0.1) later
    homographies = torch.stack([_shift(0.3 * k, 0.1 * k) for k in range(10)]).double()[None]
    zero = [torch.zeros(1, 18, 12, 16) for _ in range(9)]
    assert offset_flow_loss(zero, homographies).item() == pytest.approx(math.hypot(0.3, 0.1), rel=1e-4)
    spread = torch.randn(1, 9, 2, 12, 16)
    spread -= spread.mean(dim=1, keepdim=True)  # taps spread around their mean: free
    carried = [(spread + torch.tensor([0.1, 0.3]).view(1, 1, 2, 1, 1)).view(1, 18, 12, 16) for _ in range(9)]
    assert offset_flow_loss(carried, homographies).item() == pytest.approx(0.0, abs=1e-5)
    assert offset_flow_loss(zero, torch.eye(3, dtype=torch.float64).expand(1, 10, 3, 3)).item() == pytest.approx(0.0, abs=1e-5)
    with pytest.raises(ModelInputError, match="offset maps"):
        offset_flow_loss(zero[:5], homographies)
