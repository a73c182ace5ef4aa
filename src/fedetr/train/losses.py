"""FE-DeTr's self-supervised losses (spec/training.md (d)): consistency, peaky, consistency-peaky.

All inputs are heatmaps in [0, 1] (sigmoid of the network logits). A training sequence of ``T``
steps of 10 channels is flattened into one time-ordered list of ``N = 10·T`` maps (flat index
``n = 10·t + c``; channel 9 of step ``t`` is followed by channel 0 of step ``t + 1``), so consecutive
pairs cross step boundaries. ``pair_h[:, n]`` is the ground-truth pixel homography from map ``n`` to
map ``n + 1`` (convention of :mod:`fedetr.train.warp`).

* ``L_consist``: 1 − cosine similarity of 30×30 patches (stride 15) between map ``n + 1`` and map
  ``n`` warped into its frame; averaged over patches, samples and pairs.
* ``L_peaky`` (stage a): 1 − mean(MAX − MEAN), with Q = 3×3 mean of the map, MAX/MEAN = 31×31 max/mean of Q.
* ``L_cp`` (stage b): the peaky term weighted by the consistency map of each pair (patch cosines
  upsampled to the image, min-max normalised per sample, not detached): consistent places are
  pushed to be peaky, inconsistent places to be dark.

fedetr's supervised pretraining (not in the paper) uses :func:`corner_focal_loss` against
ground-truth corner heatmaps instead, optionally plus :func:`blob_shape_loss`, which makes the
blobs' flanks, and with them the sub-pixel position of each heatmap instant, count.

The total is ``L = L_consist + alpha · L_peaky`` (stage a) or ``L_consist + alpha · L_cp`` (stage b).
Border handling: by default the average pools ignore the padding (``include_pad=False``), so a
flat map scores exactly ``L_peaky = 1`` everywhere. The release counted the zero padding
(``include_pad=True``), which lowers the local mean within 16 px of the border and so rewards bright
borders (a flat map of 0.5 scores 0.98 at 400×400, less on smaller maps); that variant is kept for
reproduction.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from fedetr.errors import ModelInputError
from fedetr.train.warp import pixel_grid, warp_perspective

PATCH = 30
STRIDE = 15
PEAK_WINDOW = 31
EPS = 1e-6


def patch_grid_shape(height: int, width: int, patch: int = PATCH, stride: int = STRIDE) -> tuple[int, int]:
    """Rows and columns of the patch grid ``nn.Unfold(patch, stride)`` makes from a ``height``×``width`` map."""
    if height < patch or width < patch:
        raise ModelInputError(f"heatmaps of {height}x{width} px are smaller than the {patch}x{patch} loss patches")
    return (height - patch) // stride + 1, (width - patch) // stride + 1


def patch_cosine(target: torch.Tensor, source: torch.Tensor, patch: int = PATCH, stride: int = STRIDE) -> torch.Tensor:
    """Cosine similarity of corresponding ``patch``×``patch`` patches (stride ``stride``, no padding).

    Args:
        target, source: ``[M, 1, H, W]`` maps.

    Returns:
        ``[M, P]`` cosines in row-major patch order; a patch that is all zero in either map gives 0.
    """
    patch_grid_shape(target.shape[-2], target.shape[-1], patch, stride)
    a = F.normalize(F.unfold(target, patch, stride=stride), dim=1, eps=1e-12)
    b = F.normalize(F.unfold(source, patch, stride=stride), dim=1, eps=1e-12)
    return (a * b).sum(dim=1)


def pair_cosines(heat: torch.Tensor, pair_h: torch.Tensor, patch: int = PATCH, stride: int = STRIDE) -> torch.Tensor:
    """Patch cosines between each map and the previous one warped into its frame.

    Args:
        heat: ``[B, N, H, W]`` time-ordered heatmaps.
        pair_h: ``[B, N-1, 3, 3]`` homographies from map ``n`` to map ``n+1`` (pixels).

    Returns:
        ``[B, N-1, P]`` cosines, ``P`` patches in row-major order.
    """
    batch, n, height, width = heat.shape
    if pair_h.shape != (batch, n - 1, 3, 3):
        raise ModelInputError(f"pair homographies of shape {tuple(pair_h.shape)} do not fit {n} heatmaps per sample")
    previous = heat[:, :-1].reshape(batch * (n - 1), 1, height, width)
    current = heat[:, 1:].reshape(batch * (n - 1), 1, height, width)
    warped = warp_perspective(previous, pair_h.reshape(-1, 3, 3))
    return patch_cosine(current, warped, patch, stride).view(batch, n - 1, -1)


def _masked_mean(values: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    if valid is None:
        return values.mean()
    weights = valid.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def consistency_loss(cosines: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """``L_consist`` from :func:`pair_cosines` output ``[B, N-1, P]``; ``valid`` ``[B, N-1]`` drops pairs (new video)."""
    return _masked_mean(1.0 - cosines.mean(dim=-1), valid)


def peaky_max_mean(heat: torch.Tensor, window: int = PEAK_WINDOW,
                   include_pad: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Local max and local mean of the 3×3-smoothed map: ``([..., H, W], [..., H, W])``.

    Args:
        heat: ``[B, C, H, W]`` heatmaps.
        window: odd size of the max/mean window (31 in the release).
        include_pad: count the zero padding in the means (the release) or not (default).
    """
    q = F.avg_pool2d(heat, 3, stride=1, padding=1, count_include_pad=include_pad)
    local_max = F.max_pool2d(q, window, stride=1, padding=window // 2)
    local_mean = F.avg_pool2d(q, window, stride=1, padding=window // 2, count_include_pad=include_pad)
    return local_max, local_mean


def peaky_loss(heat: torch.Tensor, window: int = PEAK_WINDOW, include_pad: bool = False) -> torch.Tensor:
    """``L_peaky = 1 − mean(MAX − MEAN)`` over every map and pixel of ``heat`` ``[B, C, H, W]``."""
    local_max, local_mean = peaky_max_mean(heat, window, include_pad)
    return 1.0 - (local_max - local_mean).mean()


def consistency_map(cosines: torch.Tensor, grid: tuple[int, int], size: tuple[int, int]) -> torch.Tensor:
    """Patch cosines ``[M, P]`` as a min-max normalised image ``[M, 1, H, W]`` (bilinear, align_corners=True).

    Normalisation is per sample: ``(C − min) / (max − min + 1e-6)``; a constant map becomes 0.
    """
    c = F.interpolate(cosines.view(-1, 1, *grid), size=size, mode="bilinear", align_corners=True)
    lo = c.amin(dim=(2, 3), keepdim=True)
    hi = c.amax(dim=(2, 3), keepdim=True)
    return (c - lo) / (hi - lo + EPS)


def consistency_peaky_terms(heat: torch.Tensor, cosines: torch.Tensor, grid: tuple[int, int],
                            window: int = PEAK_WINDOW, include_pad: bool = False) -> torch.Tensor:
    """Per-map ``pos + neg`` of the consistency-weighted peaky loss.

    Args:
        heat: ``[M, 1, H, W]`` maps (map ``n+1`` of each pair).
        cosines: ``[M, P]`` the pair's patch cosines (gradients flow through them).
        grid: patch grid ``(rows, cols)`` with ``rows·cols = P``.

    Returns:
        ``[M]``: ``Σ((1 − (MAX − MEAN))·Cn·MAX) / Σ(Cn·MAX + ε) + Σ(MEAN·(1 − Cn)) / Σ(1 − Cn + ε)``.
    """
    local_max, local_mean = peaky_max_mean(heat, window, include_pad)
    cn = consistency_map(cosines, grid, heat.shape[-2:])
    pos_mask = cn * local_max
    neg_mask = 1.0 - cn
    dims = (1, 2, 3)
    pos = ((1.0 - (local_max - local_mean)) * pos_mask).sum(dims) / (pos_mask + EPS).sum(dims)
    neg = (local_mean * neg_mask).sum(dims) / (neg_mask + EPS).sum(dims)
    return pos + neg


def consistency_peaky_loss(heat: torch.Tensor, cosines: torch.Tensor, valid: torch.Tensor | None = None,
                           patch: int = PATCH, stride: int = STRIDE, window: int = PEAK_WINDOW,
                           include_pad: bool = False) -> torch.Tensor:
    """``L_cp`` averaged over samples and pairs.

    Args:
        heat: ``[B, N, H, W]`` time-ordered heatmaps; map 0 gets no term.
        cosines: ``[B, N-1, P]`` from :func:`pair_cosines`.
        valid: optional ``[B, N-1]`` mask of usable pairs.
    """
    batch, n, height, width = heat.shape
    grid = patch_grid_shape(height, width, patch, stride)
    terms = consistency_peaky_terms(heat[:, 1:].reshape(-1, 1, height, width), cosines.reshape(batch * (n - 1), -1),
                                    grid, window, include_pad)
    return _masked_mean(terms.view(batch, n - 1), valid)


def corner_focal_loss(logits: torch.Tensor, target: torch.Tensor, alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """Penalty-reduced focal loss of heatmap keypoint detectors (CornerNet, CenterNet), per positive pixel.

    ``−Σ[y = 1] (1 − p)^α log p + Σ[y < 1] (1 − y)^β p^α log(1 − p)``, divided by the number of pixels
    with ``y = 1`` (at least 1), with ``p = sigmoid(logits)``. Normalising by the positives, not by
    all pixels, keeps a few dozen corners from being outvoted by the background (plain
    cross-entropy first learns only the background level), and the ``(1 − y)^β`` factor forgives
    near misses on a blob's flank.

    Args:
        logits: ``[B, C, H, W]`` network logits.
        target: ``[B, C, H, W]`` ground truth in [0, 1]; exactly 1 marks a keypoint pixel.
        alpha, beta: the focusing exponents (2 and 4 as CornerNet).
    """
    log_p, log_not_p = F.logsigmoid(logits), F.logsigmoid(-logits)
    p = log_p.exp()
    positive = target >= 1.0
    pos = ((1.0 - p) ** alpha * log_p)[positive].sum()
    neg = ((1.0 - target) ** beta * p ** alpha * log_not_p)[~positive].sum()
    return -(pos + neg) / positive.sum().clamp(min=1)


def blob_shape_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy against the target's graded values, on the target blobs only.

    The focal loss counts only the saturated pixels (``y = 1``, within 0.9 px of a corner) as
    positives and forgives the flanks, so a blob left where it was a heatmap instant earlier costs
    almost nothing. Here every pixel with ``0 < y`` must match ``y`` itself; the flank values of a
    σ = 1 px blob change by about 20 % for a 0.2 px shift, so the heat centroid is pushed to the
    exact sub-pixel position of each instant (tests/test_losses.py). A 1200-step CPU fine-tune with
    it did not teach our weights the motion within a frame interval (docs/MODEL_CARD.md).

    Args:
        logits: ``[B, C, H, W]`` network logits.
        target: ``[B, C, H, W]`` ground truth in [0, 1] (:func:`~fedetr.simulate.corners.corner_heatmaps`).

    Returns the mean over the blob pixels (0 when there are none).
    """
    blob = target > 0
    if not bool(blob.any()):
        return logits.sum() * 0.0
    return F.binary_cross_entropy_with_logits(logits[blob], target[blob])


def window_centroids(heat: torch.Tensor, radius: int = 3) -> torch.Tensor:
    """Heat-weighted centroid of the ``(2 radius + 1)²`` window around every pixel, as the detector refines.

    Args:
        heat: ``[B, C, H, W]`` heat in [0, 1] (zero outside the image, as
            :func:`fedetr.detect.refine_subpixel`).

    Returns ``[B, C, 2, H, W]``: the centroid's ``(dx, dy)`` offset from each pixel (pixels).
    """
    batch, channels, height, width = heat.shape
    offsets = torch.arange(-radius, radius + 1, dtype=heat.dtype, device=heat.device)
    size = offsets.numel()
    kernels = torch.stack([torch.ones(size, size, dtype=heat.dtype, device=heat.device),
                           offsets.expand(size, size), offsets[:, None].expand(size, size)])[:, None]
    sums = F.conv2d(heat.reshape(-1, 1, height, width), kernels, padding=radius)   # [BC, 3, H, W]
    centroids = sums[:, 1:] / sums[:, :1].clamp(min=1e-6)
    return centroids.view(batch, channels, 2, height, width)


def heat_centroid_loss(logits: torch.Tensor, target: torch.Tensor, radius: int = 3) -> torch.Tensor:
    """Mean distance (pixels) between the predicted and the target heat centroids at the targets' peaks.

    At every saturated target pixel (``y = 1``, within 0.9 px of a corner) the 7x7 heat-weighted
    centroid of ``sigmoid(logits)`` must equal that of the target, i.e. the sub-pixel position the
    detector reads (:func:`fedetr.detect.refine_subpixel`) must be the corner's at that instant. The
    focal loss hardly sees a 0.2 px shift of a blob; this loss sees nothing else. A 1200-step CPU
    fine-tune with it did not lower it (about 0.6 px throughout) nor our weights' benchmark error
    (docs/MODEL_CARD.md).

    Args:
        logits: ``[B, C, H, W]`` network logits.
        target: ``[B, C, H, W]`` ground truth in [0, 1] (:func:`~fedetr.simulate.corners.corner_heatmaps`).

    Returns the mean Euclidean distance over the peak pixels (0 when there are none).
    """
    peaks = target >= 1.0
    if not bool(peaks.any()):
        return logits.sum() * 0.0
    gap = window_centroids(torch.sigmoid(logits), radius) - window_centroids(target, radius)
    return gap.square().sum(dim=2)[peaks].add(1e-6).sqrt().mean()


def frame_instant_warp_loss(logits: torch.Tensor, homographies: torch.Tensor,
                            calibration: tuple[float, float] = (1.0, 0.0),
                            teacher: torch.Tensor | None = None, teacher_peak: bool = False) -> torch.Tensor:
    """Each instant's heat against the frame instant's heat, moved there by the true homography.

    The network's last heatmap of a window (``N - 1``, the frame instant) is where it sees the frame;
    the other instants differ from it only by the scene's motion. Here heatmap ``k`` must equal the
    frame instant's heat warped from instant ``N - 1`` to instant ``k`` by the ground-truth
    homography. Why (fedetr's addition): the focal loss against corner targets left our weights'
    keypoints where the frame shows them for the whole window (docs/MODEL_CARD.md); this term is
    zero only when every instant moves with the events. The per-pixel binary cross-entropy less the
    teacher's own entropy (a KL divergence, 0 where prediction and teacher agree), summed over the
    pixels the warp keeps inside the image and divided by the teacher's heat mass there.

    Args:
        logits: ``[B, T * N, H, W]`` logits of ``T`` windows of ``N`` instants (time order).
        homographies: ``[B, T, N, 3, 3]`` reference-to-image pixel homographies of the instants.
        calibration: ``(scale, shift)``: the loss compares the heat of ``scale · logits + shift``,
            the heat the detector reads once the weights are exported with that logit calibration
            (:func:`fedetr.detect.threshold_calibration`). Weights whose trained heat is low and
            broad see a shifted blob there as the detector does: at our weights' calibration a
            blob held at the frame instant costs 20 times more than on the raw heat.
        teacher: None (the frame instant of ``logits`` itself, detached, is the teacher of the
            other ``N - 1`` instants), or ``[B, T * N, H, W]`` logits of another network (a frozen
            copy of the starting weights): its frame instant is the teacher of all ``N`` instants,
            the frame instant included (identity warp), so that it cannot drift either.
        teacher_peak: with ``teacher``, take per pixel its highest heat over the window's instants
            as its frame instant's: for a teacher that holds its keypoints still (all instants
            where the frame shows the corner) and whose heat peaks at other instants than the
            frame's, as our step-3500 weights (docs/MODEL_CARD.md, "Fine-tuning the motion path").

    Returns the mean over the ``T`` windows (0 for a window without heat).
    """
    batch, windows, n = homographies.shape[:3]
    height, width = logits.shape[-2:]
    if teacher_peak and teacher is None:
        raise ModelInputError("teacher_peak needs a teacher")
    for name, t in (("logits", logits), ("teacher", teacher)):
        if t is not None and (t.ndim != 4 or t.shape[1] != windows * n):
            raise ModelInputError(f"{name} {tuple(t.shape)} do not hold {windows} windows of {n} instants")
    scale, shift = calibration
    maps = logits.view(batch, windows, n, height, width) * scale + shift
    source = (maps if teacher is None else teacher.view(batch, windows, n, height, width) * scale + shift).detach()
    taught = n - 1 if teacher is None else n
    total = logits.sum() * 0.0
    for t in range(windows):
        a = homographies[:, t].double()
        moves = (a[:, :taught] @ torch.linalg.inv(a[:, -1:])).reshape(-1, 3, 3).to(logits.dtype)  # N-1 -> k
        frame_logits = source[:, t].amax(dim=1, keepdim=True) if teacher_peak else source[:, t, -1:]
        frame_heat = torch.sigmoid(frame_logits).expand(batch, taught, height, width)
        moved = warp_perspective(frame_heat.reshape(-1, 1, height, width), moves)
        inside = (warp_perspective(torch.ones_like(moved), moves) > 0.999).view(batch, taught, height, width)
        target = moved.view(batch, taught, height, width).clamp(1e-6, 1 - 1e-6)
        cross = F.binary_cross_entropy_with_logits(maps[:, t, :taught], target, reduction="none")
        entropy = -(target * target.log() + (1 - target) * (1 - target).log())
        mass = target[inside].sum()
        if float(mass) > 0:
            total = total + (cross - entropy)[inside].sum() / mass
    return total / windows


def deformable_step_motion(homographies: torch.Tensor, height: int, width: int) -> list[torch.Tensor]:
    """The true image motion each deformable step should sample along: ``N - 1`` tensors ``[B, H*W, 2]``.

    Deformable step ``i`` (``i = 0 .. N - 2``) builds the feature of instant ``N - 2 - i`` by sampling
    that of instant ``N - 1 - i`` (:class:`fedetr.nn.model.MotionAwareHead`): the point at pixel ``p``
    of the earlier instant is at ``H p`` in the later one, and entry ``i`` is ``H p - p`` as
    ``(dx, dy)`` pixels for every pixel ``p`` (row-major). ``homographies``: ``[B, N, 3, 3]``
    reference-to-image pixel homographies of the window's instants.
    """
    n = homographies.shape[1]
    points = pixel_grid(height, width, device=homographies.device, dtype=torch.float64)    # [H*W, 3]
    a = homographies.double()
    motion = []
    for i in range(n - 1):
        moved = points @ (a[:, n - 1 - i] @ torch.linalg.inv(a[:, n - 2 - i])).transpose(1, 2)   # [B, H*W, 3]
        motion.append((moved[..., :2] / moved[..., 2:] - points[:, :2]).float())
    return motion


def mean_tap_offsets(offset: torch.Tensor) -> torch.Tensor:
    """``[B, 2 * taps, H, W]`` (Δy, Δx) per tap -> ``[B, H*W, 2]`` their mean as ``(dx, dy)`` (pixels)."""
    batch, _, height, width = offset.shape
    return offset.view(batch, -1, 2, height, width).mean(dim=1).flip(1).flatten(2).transpose(1, 2)


def offset_flow_loss(offsets: list[torch.Tensor], homographies: torch.Tensor) -> torch.Tensor:
    """Mean distance (pixels) between each deformable step's mean tap offset and the true image motion.

    A step that carries the features with the scene samples, on average over its taps, along
    :func:`deformable_step_motion`. Why (fedetr's addition): supervising that motion directly gives
    the motion path a signal no heatmap loss can hedge against (docs/MODEL_CARD.md, "Fine-tuning the
    motion path"). The taps' spread around their mean stays free.

    Args:
        offsets: ``N - 1`` tensors ``[B, 2 * taps, H, W]`` (Δy, Δx per tap, pixels), step order.
        homographies: ``[B, N, 3, 3]`` reference-to-image pixel homographies of the window's instants.

    Returns the mean over steps and pixels of the Euclidean error (pixels).
    """
    n = homographies.shape[1]
    if len(offsets) != n - 1:
        raise ModelInputError(f"{len(offsets)} offset maps for a window of {n} instants (want {n - 1})")
    motion = deformable_step_motion(homographies.to(offsets[0].device), *offsets[0].shape[-2:])
    total = offsets[0].sum() * 0.0
    for offset, flow in zip(offsets, motion):
        total = total + (mean_tap_offsets(offset) - flow.to(offset.dtype)).square().sum(-1).add(1e-12).sqrt().mean()
    return total / len(offsets)


@dataclass
class LossTerms:
    """Scalar losses of one batch: ``total = consistency + alpha · peaky``."""

    total: torch.Tensor
    consistency: torch.Tensor
    peaky: torch.Tensor


def fedetr_loss(heat: torch.Tensor, pair_h: torch.Tensor, alpha: float, masked: bool,
                valid: torch.Tensor | None = None, patch: int = PATCH, stride: int = STRIDE,
                window: int = PEAK_WINDOW, include_pad: bool = False) -> LossTerms:
    """The training objective of one batch.

    Args:
        heat: ``[B, N, H, W]`` time-ordered heatmaps in [0, 1].
        pair_h: ``[B, N-1, 3, 3]`` pixel homographies from map ``n`` to map ``n+1``.
        alpha: weight of the peaky term.
        masked: False for stage (a) (``L_peaky`` on all maps), True for stage (b) (``L_cp``).
        valid: optional ``[B, N-1]`` bool, False for pairs that straddle two videos.
        patch, stride: consistency patch size and stride (pixels); window: peaky window (pixels).
        include_pad: count the zero padding in the peaky means (the release) or not (default).
    """
    cos = pair_cosines(heat, pair_h, patch, stride)
    consist = consistency_loss(cos, valid)
    if masked:
        peaky = consistency_peaky_loss(heat, cos, valid, patch, stride, window, include_pad)
    else:
        peaky = peaky_loss(heat, window, include_pad)
    return LossTerms(consist + alpha * peaky, consist, peaky)


class FedetrLoss(nn.Module):
    """Module wrapper of :func:`fedetr_loss` with fixed sizes and padding; ``alpha``/``masked`` per call."""

    def __init__(self, patch: int = PATCH, stride: int = STRIDE, window: int = PEAK_WINDOW, include_pad: bool = False):
        super().__init__()
        self.patch, self.stride, self.window, self.include_pad = patch, stride, window, include_pad

    def forward(self, heat: torch.Tensor, pair_h: torch.Tensor, alpha: float, masked: bool,
                valid: torch.Tensor | None = None) -> LossTerms:
        return fedetr_loss(heat, pair_h, alpha, masked, valid, self.patch, self.stride, self.window, self.include_pad)
