"""Streaming keypoint detection with FE-DeTr: :class:`Detector`.

A :class:`~fedetr.recording.Recording` is consumed one :class:`~fedetr.recording.FrameInterval` at a
time (``Recording.intervals()``; without frames, windows of a fixed event count by default, see
:meth:`Detector.event_windows`): the frame (grey / ``frame_scale``; for recordings without frames
the window's event-count image, :func:`~fedetr.events.event_image`) and the voxel grid of the
interval's events (``fedetr.events.voxel_grid`` with the model's convention) go through the
recurrent network, which returns N heatmaps per interval. A blank frame (grey-level standard
deviation below ``blank_frame_std``, 2 DN: clipped or dark all over) is replaced by the event
image too: on a frame clipped white all over, the released network fires nothing. Heatmap k is
stamped ``t_end - (N - 1 - k) * Δ / N`` (µs, rounded), Δ the interval length, as the release's
evaluation does (spec/network.md (b)); heatmap N - 1 is the frame instant.

Keypoints are heat = sigmoid(logit) above ``threshold`` after non-maximum suppression:

* ``nms="local"`` (default): a true local maximum of its ``nms_size x nms_size`` neighbourhood
  (compared on logits, which do not saturate in float32 as the sigmoid does near 1);
* ``nms="block"``: the release's post-processing, the arg-max of each non-overlapping
  ``nms_size x nms_size`` tile (rows and columns past the last whole tile are never selected).

Where the network's frame input is the event image, a keypoint is kept only if enough pixels of
its 5x5 window had events (``min_event_pixels``: by default 5, but none for the released weights):
our shipped weights fire on lone noise events, bright dots of the event image.

Optional sub-pixel refinement (:func:`refine_subpixel`) moves each peak to the heat-weighted
centroid of its 7x7 window (default) or to the vertex of a parabola through the logits of the
peak and its two neighbours along each axis.

Optional frame refinement (``frame_refinement``, off by default) then corrects the keypoints with
the interval's frame, where the network saw one, by OpenCV's ``cornerSubPix``
(:func:`refine_on_frame`), in one of two ways (:data:`FRAME_REFINEMENTS`):

* ``"snap"`` (``True`` too): each keypoint moves to the frame's corner next to it, which is where
  the corner was at the middle of the frame's exposure; from there it is carried to its own
  instant at the corner's velocity since the previous interval's frame (the nearest corner snapped
  there, if within :data:`FRAME_MOTION_RADIUS_PX`; else it stays). Where the Lucas-Kanade flow
  (:func:`~fedetr.flow.lk_flow`) follows that previous corner into this frame to within
  :data:`FRAME_FLOW_GATE_PX` of the snapped one, the corner's position is
  ``w * snapped + (1 - w) * (previous + flow)``, ``w = frame_corner_weight`` (default
  :data:`FRAME_CORNER_WEIGHT`): a constant-gain filter whose flow, matching a whole window, moves less
  from frame to frame than ``cornerSubPix``'s estimate, while the corner keeps the position from
  drifting (the previous position is the previous frame's filtered one). Right for weights whose heatmaps
  hold a corner still within an interval (fedetr's shipped weights, README "Frame refinement"),
  whose offsets between instants are noise rather than motion: the motion within the interval then
  comes from the frames, not from the events;
* ``"shift"``: each keypoint's *anchor* is the peak of the frame-instant heatmap (channel N - 1)
  within 3 network pixels of it; the anchor moves to the frame's corner and the keypoint takes the
  same shift, so the other instants keep the network's motion relative to the frame instant: for
  weights that follow the motion within an interval (the released ones).

Either helps weights whose peaks sit less precisely than the frame's gradients allow (ours:
ground-truth error in Dark halved), not the released weights, and needs frames that are
sharp at the corner.

``input_scale`` resizes the frame (bilinear) and the voxel grid (nearest: every event cell keeps
its value) by that factor before the network and maps the keypoints back to sensor pixels. The
released weights were trained on 180x240 crops and draw blobs of a fixed size in network pixels;
on small sensors, an input scale of 2 separates corners that merge at 1x and halves the
quantisation of the positions, at 4x the cost (README, "Input scale").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from fedetr.errors import FedetrError
from fedetr.events import HotPixelFilter, event_image, event_surface, voxel_grid
from fedetr.flow import lk_flow
from fedetr.nn.checkpoint import is_release_model
from fedetr.nn.export import OnnxStep, load_network
from fedetr.nn.model import FeDeTr
from fedetr.recording import MAX_EVENT_WINDOW_US, FrameInterval, Recording, check_event_window

NMS_MODES = ("local", "block")
DETECTION_THRESHOLD = 0.95
"""Default heat a keypoint must exceed (the release's), and the birth score of fedetr's tracker."""
KEEP_THRESHOLD = 0.8
"""Default lowest heat that may continue a track of fedetr's tracker (below the birth score)."""
SUBPIXEL_MODES = ("centroid", "parabola")
FRAME_REFINEMENTS = ("snap", "shift")
"""The frame refinement's modes (module docstring); ``True`` means ``"snap"``."""
FRAME_WINDOW_PX = 9
"""Default half-size (sensor pixels) of ``cornerSubPix``'s window in the frame refinement: 19x19."""
FRAME_MAX_SHIFT_PX = 2.5
"""Default largest shift (sensor pixels) the frame refinement may give a keypoint; a larger one is discarded."""
ANCHOR_SEARCH_PX = 3
"""How far (network pixels) from a keypoint the frame refinement looks for its frame-instant peak."""
FRAME_MOTION_RADIUS_PX = 5.0
"""How far (sensor pixels) a snapped corner may lie from the previous frame's nearest one to take its motion."""
FRAME_CORNER_WEIGHT = 0.25
"""Default ``frame_corner_weight``: the weight of a snapped corner's own position against its previous frame's
position carried by Lucas-Kanade flow (1: the corner as ``cornerSubPix`` finds it; README "Frame corners filtered with
the flow")."""
FRAME_FLOW_GATE_PX = 1.0
"""Where the flow's position and the snapped corner lie farther apart (px), the corner is taken alone: the flow lost it,
or a change of motion blur moved the corner (on the Blur condition's 100 ms frames a 2 px gate let the tracks lag)."""
SHARP_CORNER_WINDOW_PX = 7
"""Side (pixels) of the window of the frame's structure tensor in :func:`corner_isotropy`."""
SHARP_CORNER_ISOTROPY = 0.3
"""Least :func:`corner_isotropy` of the frame at a keypoint on a sharp corner (:attr:`Keypoints.on_sharp_corner`)."""
SHARP_CORNER_MAX_BLUR_PX = 1.0
"""Most motion (pixels) of a sharp corner during its frame's exposure: its speed since the previous frame times the
exposure (:attr:`Keypoints.on_sharp_corner`)."""
ABLATIONS = (None, "events-only", "frames-only", "event-image")
BLANK_FRAME_STD = 2.0
"""Default ``blank_frame_std`` (DN): a frame whose grey levels spread less carries no texture."""
EVENT_SUPPORT_PX = 2
"""Half-size (sensor pixels) of the window in which :class:`Detector` counts the pixels with events
around a keypoint of an event image: 5x5."""
MIN_EVENT_PIXELS = 5
"""``min_event_pixels="auto"`` for any weights but the release's: a keypoint of an event image needs this
many pixels with events in its 5x5 window (README, "Keypoints on isolated events")."""
SURFACE_TAU_SHARE = 0.7
"""Time constant of :attr:`Heatmaps.event_surface`, as a share of its interval (17.5 ms at 40 frames/s: the
interval's last events weigh 4x its first; chosen on the held-out and unseen sets, ``sweep_postprocessing.py --sweep
carry``, and on recordings without frames, ``frameless.py``)."""
SURFACE_BLUR_PX = 1.0
"""Gaussian blur (px) of :attr:`Heatmaps.event_surface`."""


@dataclass
class Keypoints:
    """Keypoints of one heatmap instant (arrays ``[K]``, one entry per keypoint).

    Attributes:
        x, y: float32 pixel coordinates (column, row; pixel centres are integers).
        t: int64 time stamp of the heatmap (µs), equal for all entries.
        score: float32 heat (sigmoid of the logit) at the peak.
        channel: int64 heatmap channel (0 oldest, N - 1 the interval end), equal for all entries.
        time_us: the heatmap's time stamp (µs), also when K = 0.
        interval: index of the recording interval (frame index) the heatmap belongs to.
        on_frame_corner: bool, True where the frame refinement moved the keypoint to a corner of the
            frame (all False without refinement, on blank frames and where no corner is near).
        on_sharp_corner: bool, True where that corner is sharp: the frame's structure tensor there is
            isotropic (:func:`corner_isotropy` at least :data:`SHARP_CORNER_ISOTROPY`, not a straight or
            motion-smeared edge) and the corner moved at most :data:`SHARP_CORNER_MAX_BLUR_PX` during the
            frame's exposure (its speed since the previous frame; unknown: not sharp; a frame stored without
            its exposure time, as in EC folders, counts as sharp in time). ``"snap"`` refinement only.
    """

    x: np.ndarray
    y: np.ndarray
    t: np.ndarray
    score: np.ndarray
    channel: np.ndarray
    time_us: int
    interval: int
    on_frame_corner: np.ndarray
    on_sharp_corner: np.ndarray

    def __len__(self) -> int:
        return len(self.x)

    def subset(self, keep: np.ndarray) -> "Keypoints":
        """The keypoints where ``keep`` (``[K]`` bool) is True, in their order."""
        return replace(self, x=self.x[keep], y=self.y[keep], t=self.t[keep], score=self.score[keep],
                       channel=self.channel[keep], on_frame_corner=self.on_frame_corner[keep],
                       on_sharp_corner=self.on_sharp_corner[keep])


@dataclass
class Heatmaps:
    """Network output for one interval.

    Attributes:
        logits: ``[N, H', W']`` float32 tensor on the detector's device, at the network's input size.
        t_us: ``[N]`` int64 time stamps (µs) of the channels.
        interval: the interval's index (frame index).
        sensor_size: ``(width, height)`` of the recording (pixels); None: the logits' own size.
        frame: the interval's frame ``[H, W]`` (grey levels 0..255, sensor pixels) where the network
            was given it; None where it got none (a blank frame, an ablation, no frames).
        frame_time_us: the middle of that frame's exposure (µs), where there is one.
        event_pixels: ``[H, W]`` uint8 where the network's frame input was the event image (sensor
            pixels): how many pixels of each pixel's 5x5 window (:data:`EVENT_SUPPORT_PX`) have
            events in the interval; None where it got a frame or a zero frame.
        event_surface: ``[H, W]`` uint8 :func:`~fedetr.events.event_surface` of the interval's events at its end
            (time constant :data:`SURFACE_TAU_SHARE` of the interval, blur :data:`SURFACE_BLUR_PX`), where the
            detector was asked for it (``event_surfaces``); else None.
    """

    logits: torch.Tensor
    t_us: np.ndarray
    interval: int
    sensor_size: tuple[int, int] | None = None
    frame: np.ndarray | None = None
    frame_time_us: int | None = None
    event_pixels: np.ndarray | None = None
    event_surface: np.ndarray | None = None

    @property
    def frame_exposure_us(self) -> int | None:
        """The exposure (µs) of :attr:`frame`: the interval ends at the end of the exposure, the last channel's time."""
        return None if self.frame_time_us is None else 2 * (int(self.t_us[-1]) - int(self.frame_time_us))

    def event_pixels_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``[K]`` :attr:`event_pixels` at ``(x, y)`` (:func:`values_at`); needs :attr:`event_pixels`."""
        return values_at(self.event_pixels, x, y)

    @property
    def heat(self) -> np.ndarray:
        """``[N, H, W]`` float32 sigmoid heatmaps (host memory)."""
        return torch.sigmoid(self.logits).cpu().numpy()


def channel_times(t_start_us: int, t_end_us: int, n: int) -> np.ndarray:
    """``[n]`` int64 µs stamps ``t_end - (n - 1 - k) * (t_end - t_start) / n`` for k = 0..n-1."""
    k = np.arange(n)
    return t_end_us - np.rint((n - 1 - k) * (t_end_us - t_start_us) / n).astype(np.int64)


def values_at(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``[K]`` values of ``image`` ``[H, W]`` at the pixels nearest to ``(x, y)`` (``[K]`` pixels, clipped to it)."""
    h, w = image.shape
    return image[np.clip(np.rint(y), 0, h - 1).astype(np.intp), np.clip(np.rint(x), 0, w - 1).astype(np.intp)]


def corner_isotropy(frame: np.ndarray) -> np.ndarray:
    """``[H, W]`` float32 ratio λmin / λmax of the eigenvalues of ``frame``'s structure tensor (``[H, W]`` grey levels)
    over :data:`SHARP_CORNER_WINDOW_PX`-wide windows, by OpenCV's ``cornerEigenValsAndVecs``: near 1 at a corner
    whose gradients point every way, near 0 on a straight edge, and on a corner that motion blur smeared along
    one direction; 0 on flat frame."""
    import cv2

    eig = cv2.cornerEigenValsAndVecs(np.ascontiguousarray(frame, dtype=np.float32), SHARP_CORNER_WINDOW_PX, 3)
    low, high = np.minimum(eig[..., 0], eig[..., 1]), np.maximum(eig[..., 0], eig[..., 1])  # OpenCV's are unsorted
    return np.where(high > 0, low / np.maximum(high, np.float32(1e-30)), np.float32(0)).astype(np.float32)


def count_event_pixels(active: np.ndarray) -> np.ndarray:
    """``[H, W]`` uint8: how many pixels of each pixel's ``(2 * EVENT_SUPPORT_PX + 1)``-square window are
    ``active`` (``[H, W]`` bool, e.g. had events); the window is cut at the border."""
    import cv2

    size = 2 * EVENT_SUPPORT_PX + 1
    return cv2.boxFilter(active.astype(np.uint8), -1, (size, size), normalize=False, borderType=cv2.BORDER_CONSTANT)


def threshold_calibration(keep: float, birth: float, to_keep: float = KEEP_THRESHOLD,
                          to_birth: float = DETECTION_THRESHOLD) -> tuple[float, float]:
    """``(scale, shift)`` of the logit map that sends heat ``keep`` to ``to_keep`` and ``birth`` to ``to_birth``.

    For weights whose heat peaks lie lower than the released network's: fold the result into the
    model with :meth:`FeDeTr.calibrate_logits <fedetr.nn.model.FeDeTr.calibrate_logits>` and the
    default thresholds (keep 0.8, birth 0.95) select what ``keep`` / ``birth`` selected before.

    Raises:
        FedetrError: unless ``0 < keep < birth < 1`` and ``0 < to_keep < to_birth < 1``.
    """
    for name, low, high in (("keep < birth", keep, birth), ("to_keep < to_birth", to_keep, to_birth)):
        if not 0 < low < high < 1:
            raise FedetrError(f"calibration needs 0 < {name} < 1, got {low} and {high}")

    def logit(p: float) -> float:
        return math.log(p / (1.0 - p))

    scale = (logit(to_birth) - logit(to_keep)) / (logit(birth) - logit(keep))
    return scale, logit(to_birth) - scale * logit(birth)


def nms_mask(logits: torch.Tensor, threshold: float = DETECTION_THRESHOLD, mode: str = "local",
             size: int = 9) -> torch.Tensor:
    """Keypoint mask ``[..., H, W]`` bool from logits ``[..., H, W]``: NMS then sigmoid > threshold.

    ``mode="block"`` reproduces the release (tile arg-max of non-overlapping ``size`` tiles, strict
    ``>``, on the sigmoid); ``mode="local"`` keeps pixels whose logit is the maximum of their
    ``size x size`` window.
    """
    if mode not in NMS_MODES:
        raise FedetrError(f"unknown NMS mode {mode!r}; choose one of {NMS_MODES}")
    if not 0.0 < threshold < 1.0:
        raise FedetrError(f"the detection threshold must lie in (0, 1), got {threshold}")
    shape = logits.shape
    x = logits.reshape(-1, 1, *shape[-2:])
    if mode == "local":
        limit = math.log(threshold / (1.0 - threshold))  # sigmoid(l) > threshold  <=>  l > logit(threshold)
        keep = local_maxima(x, size, limit)
    else:  # on the sigmoid, as the release: its float32 saturation at 1.0 decides ties (first index wins)
        tiles, idx = F.max_pool2d(torch.sigmoid(x), size, stride=size, return_indices=True)
        keep = torch.zeros(x.numel(), dtype=torch.bool, device=x.device)
        offsets = (torch.arange(x.shape[0], device=x.device) * (shape[-2] * shape[-1])).view(-1, 1, 1, 1)
        chosen = (idx + offsets)[tiles > threshold]
        keep[chosen] = True
    return keep.view(shape)


def local_maxima(x: torch.Tensor, size: int, limit: float) -> torch.Tensor:
    """``(x > limit) & (x == max of its size x size window)`` for ``x`` ``[C, 1, H, W]``; bool, same shape.

    The window is centred (odd ``size``) and reads ``-inf`` past the border, as
    ``F.max_pool2d(x, size, stride=1, padding=size // 2)``. Why not that pool: on CPU it visits all
    ``size²`` taps of every pixel (54 ms for 10 heatmaps at 346x260 with a 9x9 window, 2 threads,
    a seventh of a network step), while only the pixels above ``limit`` can be kept. Their windows
    are compared directly; where more than ``1 / size²`` of the pixels pass, a separable pool
    (rows, then columns: the same maxima, 2 size taps a pixel) does it for all.
    """
    above = x > limit
    r = size // 2
    if int(above.sum()) * size * size > x.numel():
        pooled = F.max_pool2d(F.max_pool2d(x, (size, 1), stride=1, padding=(r, 0)), (1, size), stride=1, padding=(0, r))
        return above & (x == pooled)
    c, _, h, w = x.shape
    padded = F.pad(x, (r, r, r, r), value=-math.inf).reshape(-1)
    ci, _, ys, xs = torch.nonzero(above, as_tuple=True)
    row = w + 2 * r
    taps = (torch.arange(size, device=x.device)[:, None] * row + torch.arange(size, device=x.device)).reshape(-1)
    corner = ci * ((h + 2 * r) * row) + ys * row + xs  # the window's top-left tap in the padded maps
    window_max = padded[corner[:, None] + taps].amax(dim=1)
    keep = torch.zeros_like(above)
    keep[ci, 0, ys, xs] = x[ci, 0, ys, xs] == window_max
    return keep


def _parabola_offsets(logits: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A parabola through the peak and its two neighbours along each axis, offsets in [-0.5, 0.5];
    0 at the image border or where the curvature is not negative."""
    h, w = logits.shape

    def axis(centre, before, after, valid):
        curv = before - 2 * centre + after
        d = torch.where(valid & (curv < 0), 0.5 * (before - after) / curv.clamp(max=-1e-12), torch.zeros_like(centre))
        return d.clamp(-0.5, 0.5)

    c = logits[ys, xs]
    up, down = logits[(ys - 1).clamp(min=0), xs], logits[(ys + 1).clamp(max=h - 1), xs]
    left, right = logits[ys, (xs - 1).clamp(min=0)], logits[ys, (xs + 1).clamp(max=w - 1)]
    dy = axis(c, up, down, (ys > 0) & (ys < h - 1))
    dx = axis(c, left, right, (xs > 0) & (xs < w - 1))
    return dy, dx


def _centroid_offsets(logits: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor,
                      radius: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Heat-weighted centroid of the ``(2 radius + 1)²`` window around each peak (zero heat outside the image)."""
    heat = F.pad(torch.sigmoid(logits)[None, None], (radius,) * 4)[0, 0]
    off = torch.arange(-radius, radius + 1, device=logits.device)
    window = heat[ys[:, None, None] + radius + off[None, :, None], xs[:, None, None] + radius + off[None, None, :]]
    total = window.sum(dim=(1, 2)).clamp(min=1e-12)
    dy = (window * off[None, :, None]).sum(dim=(1, 2)) / total
    dx = (window * off[None, None, :]).sum(dim=(1, 2)) / total
    return dy, dx


def refine_subpixel(logits: torch.Tensor, ys: torch.Tensor, xs: torch.Tensor, mode: str = "centroid",
                    radius: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Sub-pixel offsets ``(dy, dx)`` (pixels) of peaks at integer ``(ys, xs)`` of ``logits`` ``[H, W]``.

    * ``"centroid"`` (default): the heat-weighted centroid of the ``(2 radius + 1)²`` window (7x7).
      The released network draws round blobs about 5 px wide, saturated at the top; their centroid
      is steadier than the top three pixels (ground-truth median error at 100 ms 5 to 20 % lower on
      held-out synthetic sequences, README "Sub-pixel refinement").
    * ``"parabola"``: a parabola through the peak and its two neighbours along each axis (logits;
      offsets within ±0.5 px, 0 at the border or where the curvature is not negative).
    """
    if mode == "centroid":
        return _centroid_offsets(logits, ys, xs, radius)
    if mode == "parabola":
        return _parabola_offsets(logits, ys, xs)
    raise FedetrError(f"unknown sub-pixel mode {mode!r}; choose one of {SUBPIXEL_MODES}")


def refine_on_frame(frame: np.ndarray, x: np.ndarray, y: np.ndarray, window_px: int = FRAME_WINDOW_PX,
                    max_shift_px: float = FRAME_MAX_SHIFT_PX) -> tuple[np.ndarray, np.ndarray]:
    """Move points to the frame's corner next to them: OpenCV's ``cornerSubPix``.

    ``cornerSubPix`` (a well-kept implementation of Förstner's corner estimate) finds, in a
    ``(2 window_px + 1)²`` window, the point that the image gradients around it point away from;
    on an ideal area-sampled corner within about 0.1 px (its gradients' pixel-locking bias). Where
    the window has no texture it leaves the point where it is.

    Args:
        frame: ``[H, W]`` grey levels (uint8 or float, 0..255).
        x, y: ``[K]`` positions (sensor pixels, pixel centres are integers).
        window_px: half-size of the window (pixels).
        max_shift_px: a point moved by more than this (or to a non-finite place) keeps its position.

    Returns:
        ``(x, y)``: float32 ``[K]`` positions.
    """
    import cv2

    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    if not len(x):
        return x, y
    points = np.stack([x, y], axis=1).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01)
    found = cv2.cornerSubPix(np.ascontiguousarray(frame, dtype=np.float32), points.copy(), (window_px, window_px),
                             (-1, -1), criteria).reshape(-1, 2)
    shift = np.hypot(found[:, 0] - x, found[:, 1] - y)
    kept = np.isfinite(shift) & (shift <= max_shift_px)
    return np.where(kept, found[:, 0], x), np.where(kept, found[:, 1], y)


class Detector:
    """Stream a recording through FE-DeTr and yield keypoints per heatmap instant, in time order.

    Args:
        model: a :class:`FeDeTr` or :class:`~fedetr.nn.export.OnnxStep`, or a path for
            :func:`~fedetr.nn.export.load_network`: a checkpoint (None: the shipped weights) or an
            exported ``.onnx`` graph (ONNX Runtime, CPU, the size it was exported for).
        threshold: keep peaks with sigmoid heat above this (strict).
        nms: "local" (true local maxima, default) or "block" (the release's tile arg-max).
        nms_size: NMS window / tile size (pixels, odd for "local").
        subpixel: sub-pixel refinement of the peaks, ``"centroid"`` (default) or ``"parabola"``
            (:func:`refine_subpixel`); None keeps integer pixels.
        subpixel_radius: half-size of the centroid window (network pixels; 3: 7x7).
        ablation: None, "events-only" (frame = 0), "frames-only" (voxel = 0) or "event-image" (the
            frame replaced by :func:`~fedetr.events.event_image`, what recordings without frames get).
        device: torch device the network runs on.
        interval_us: recordings without frames: detector steps of this many µs.
        events_per_interval: recordings without frames: detector steps of this many events.
            Neither given: :meth:`Recording.default_event_window
            <fedetr.recording.Recording.default_event_window>` (see :meth:`event_windows`); both given is an error, as is either for a recording with frames.
        max_interval_us: recordings without frames: a window of events is cut after this many µs
            (default :data:`~fedetr.recording.MAX_EVENT_WINDOW_US`; None: never).
        input_scale: resize factor of the network input (module docstring); keypoints are returned
            in sensor pixels either way, ``nms_size`` counts network pixels.
        blank_frame_std: without an ablation, an interval whose frame's grey levels (DN) have a
            standard deviation below this (a frame clipped white or black all over, or flat)
            gets the event image instead, as recordings without frames do: fed a frame clipped
            white all over, the released network fires nothing (README, "Where frames fail").
            None: never.
        frame_refinement: correct the keypoints with the interval's frame where the network saw
            one: ``"snap"`` (or True) or ``"shift"`` (module docstring; :func:`refine_on_frame`);
            None or False: not at all.
        frame_window_px, frame_max_shift_px: the frame refinement's window half-size and largest
            shift (sensor pixels).
        frame_corner_weight: ``"snap"``: the weight in (0, 1] of a snapped corner's own position against
            the previous frame's corner carried into this frame by Lucas-Kanade flow (module docstring;
            1: ``cornerSubPix``'s estimate alone).
        hot_pixels: events of these pixels are dropped before the voxel grid: ``"auto"`` (default)
            those :meth:`Recording.hot_pixels <fedetr.recording.Recording.hot_pixels>` finds in
            the recording's first 2 s and those found hot in each later 2 s, from the next 2 s on
            (:class:`~fedetr.events.HotPixelFilter`), a ``[H, W]`` bool mask of the sensor
            (throughout), or None (keep every event). :attr:`hot_pixel_mask` holds the pixels
            judged hot in the last recording.
        min_event_pixels: where the network's frame input is the event image (blank frames,
            recordings without frames, the ``"event-image"`` ablation), a keypoint is kept only
            if at least this many pixels of its 5x5 window had events in the interval: a lone
            noise event is a bright dot in the event image, and our shipped weights fire on it
            (README, "Keypoints on isolated events"). ``"auto"`` (default): :data:`MIN_EVENT_PIXELS`,
            but 0 for the released weights, which hardly fire there and lose tracks to the rule.
            None or 0: keep them all.
        event_surfaces: also give every interval's :class:`Heatmaps` its :attr:`~Heatmaps.event_surface`
            (the same events as the network's, hot pixels dropped; not with the ``"frames-only"`` ablation).
    """

    def __init__(self, model: FeDeTr | OnnxStep | str | Path | None = None, *,
                 threshold: float = DETECTION_THRESHOLD, nms: str = "local",
                 nms_size: int = 9, subpixel: str | None = "centroid", subpixel_radius: int = 3, ablation: str | None = None,
                 device: str | torch.device = "cpu", interval_us: int | None = None,
                 events_per_interval: int | None = None, max_interval_us: int | None = MAX_EVENT_WINDOW_US,
                 input_scale: float = 1.0,
                 blank_frame_std: float | None = BLANK_FRAME_STD, frame_refinement: str | bool | None = None,
                 frame_window_px: int = FRAME_WINDOW_PX, frame_max_shift_px: float = FRAME_MAX_SHIFT_PX,
                 frame_corner_weight: float = FRAME_CORNER_WEIGHT, hot_pixels: str | np.ndarray | None = "auto",
                 min_event_pixels: int | str | None = "auto",
                 event_surfaces: bool = False):
        if ablation not in ABLATIONS:
            raise FedetrError(f"unknown ablation {ablation!r}; choose one of {ABLATIONS}")
        if nms not in NMS_MODES:
            raise FedetrError(f"unknown NMS mode {nms!r}; choose one of {NMS_MODES}")
        if subpixel is not None and subpixel not in SUBPIXEL_MODES:
            raise FedetrError(f"unknown sub-pixel mode {subpixel!r}; choose one of {SUBPIXEL_MODES} or None")
        if subpixel_radius < 1:
            raise FedetrError(f"subpixel_radius must be a positive integer, got {subpixel_radius}")
        if nms_size < 1 or (nms == "local" and nms_size % 2 == 0):
            raise FedetrError(f"nms_size must be a positive (odd for local NMS) integer, got {nms_size}")
        if not 0.0 < threshold < 1.0:
            raise FedetrError(f"the detection threshold must lie in (0, 1), got {threshold}")
        if blank_frame_std is not None and not blank_frame_std >= 0:
            raise FedetrError(f"blank_frame_std must be None or >= 0 DN, got {blank_frame_std}")
        if frame_refinement is True:
            frame_refinement = "snap"
        if frame_refinement not in (None, False) + FRAME_REFINEMENTS:
            raise FedetrError(f"unknown frame refinement {frame_refinement!r}; choose one of {FRAME_REFINEMENTS} "
                              "or None")
        if not (isinstance(frame_window_px, int) and frame_window_px >= 1) or not frame_max_shift_px > 0:
            raise FedetrError(f"the frame refinement needs frame_window_px >= 1 and frame_max_shift_px > 0, got "
                              f"{frame_window_px!r} and {frame_max_shift_px!r}")
        if not 0.0 < frame_corner_weight <= 1.0:
            raise FedetrError(f"frame_corner_weight must lie in (0, 1], got {frame_corner_weight!r}")
        if not (hot_pixels is None or isinstance(hot_pixels, np.ndarray) and hot_pixels.dtype == bool
                and hot_pixels.ndim == 2 or isinstance(hot_pixels, str) and hot_pixels == "auto"):
            raise FedetrError(f"hot_pixels must be 'auto', None or an [H, W] bool mask, got {hot_pixels!r}")
        check_event_window(interval_us, events_per_interval)
        if max_interval_us is not None and not max_interval_us > 0:
            raise FedetrError(f"max_interval_us must be None or positive, got {max_interval_us}")
        if not 0.25 <= input_scale <= 4.0:
            raise FedetrError(f"input_scale must lie in [0.25, 4], got {input_scale}")
        window = (2 * EVENT_SUPPORT_PX + 1) ** 2
        if not (min_event_pixels is None or isinstance(min_event_pixels, str) and min_event_pixels == "auto"
                or isinstance(min_event_pixels, (int, np.integer)) and 0 <= min_event_pixels <= window):
            raise FedetrError(f"min_event_pixels must be 'auto', None or an integer in [0, {window}], got "
                              f"{min_event_pixels!r}")
        self.device = torch.device(device)
        if not isinstance(model, (FeDeTr, OnnxStep)):
            model = load_network(model, device=self.device)
        self.model = model.to(self.device)
        self.model.eval()
        self.threshold, self.nms, self.nms_size, self.subpixel = threshold, nms, nms_size, subpixel
        self.subpixel_radius = int(subpixel_radius)
        self.ablation = ablation
        self.interval_us = interval_us
        self.events_per_interval = events_per_interval
        self.max_interval_us = max_interval_us
        self.input_scale = float(input_scale)
        self.blank_frame_std = blank_frame_std
        self.frame_refinement = frame_refinement or None
        self.frame_window_px, self.frame_max_shift_px = frame_window_px, float(frame_max_shift_px)
        self.frame_corner_weight = float(frame_corner_weight)
        self.hot_pixels = hot_pixels
        if min_event_pixels == "auto":
            min_event_pixels = 0 if is_release_model(self.model) else MIN_EVENT_PIXELS
        self.min_event_pixels = int(min_event_pixels or 0)
        self.event_surfaces = bool(event_surfaces)
        self._hot_pixel_filter: HotPixelFilter | None = None
        # interval -> (frame time µs, [K, 2] corners px at that time, [H, W] uint8 frame), for the interval last
        # refined and the one before
        self._frame_corners: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """``(height, width)`` of the network input for a ``height`` x ``width`` sensor (pixels)."""
        return max(1, round(height * self.input_scale)), max(1, round(width * self.input_scale))

    def _inputs(self, interval: FrameInterval, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor,
                                                                               np.ndarray | None, np.ndarray | None,
                                                                               np.ndarray | None]:
        """``(frame [1, C, H', W'], voxel [1, bins, H', W'], the recording's frame if the network gets it,
        the event pixels of :class:`Heatmaps` where its frame input is the event image, the event surface if asked
        for)``."""
        cfg = self.model.config
        seen = event_pixels = surface = None
        if self.ablation == "frames-only":
            voxel = np.zeros((cfg.event_bins, height, width), dtype=np.float32)
        else:
            events = interval.events
            if self._hot_pixel_filter is not None:
                events = self._hot_pixel_filter(events, interval.t_start_us, interval.t_end_us)
            voxel = voxel_grid(events, interval.t_start_us, interval.t_end_us, cfg.event_bins,
                               height=height, width=width, convention=cfg.voxel_convention)
            if self.event_surfaces:
                tau_us = SURFACE_TAU_SHARE * (interval.t_end_us - interval.t_start_us)
                surface = event_surface(events, interval.t_end_us, tau_us, (width, height), blur_px=SURFACE_BLUR_PX)
        if self.ablation == "events-only":
            frame = np.zeros((height, width), dtype=np.float32)
        elif self.ablation == "event-image" or interval.frame is None or self.is_blank(interval.frame):
            frame = event_image(voxel)
            event_pixels = count_event_pixels(frame > 0)
        else:
            seen = interval.frame
            frame = np.asarray(seen, dtype=np.float32) / cfg.frame_scale
        frame_t = torch.from_numpy(frame)[None, None].to(self.device)
        voxel_t = torch.from_numpy(voxel)[None].to(self.device)
        size = self.network_size(height, width)
        if size != (height, width):
            frame_t = F.interpolate(frame_t, size=size, mode="bilinear", align_corners=False)
            voxel_t = F.interpolate(voxel_t, size=size, mode="nearest")
        return frame_t, voxel_t, seen, event_pixels, surface

    @property
    def hot_pixel_mask(self) -> np.ndarray | None:
        """``[H, W]`` bool: the pixels judged hot in the last recording so far (None: no filter)."""
        return None if self._hot_pixel_filter is None else self._hot_pixel_filter.ever_hot

    def _hot_pixel_filter_for(self, recording: Recording) -> HotPixelFilter | None:
        """The filter of the hot pixels' events of ``recording`` (None: every event is kept)."""
        if self.hot_pixels is None or self.ablation == "frames-only":
            return None
        if isinstance(self.hot_pixels, str):
            return HotPixelFilter(recording.sensor_size, recording.hot_pixels())
        if self.hot_pixels.shape != (recording.height, recording.width):
            raise FedetrError(f"the hot-pixel mask is {self.hot_pixels.shape[1]}x{self.hot_pixels.shape[0]}, the "
                              f"sensor {recording.width}x{recording.height}", recording.source)
        return HotPixelFilter(recording.sensor_size, self.hot_pixels, span_us=None)

    def is_blank(self, frame: np.ndarray) -> bool:
        """Whether the default pipeline replaces ``frame`` ``[H, W]`` (DN) by the event image (``blank_frame_std``)."""
        return self.ablation is None and self.blank_frame_std is not None and float(np.std(frame)) < self.blank_frame_std

    def event_windows(self, recording: Recording) -> dict:
        """``Recording.intervals`` options for ``recording``: none when it has frames, else the
        detector's window, by default :meth:`~fedetr.recording.Recording.default_event_window`.

        A window of fixed event count keeps the network's input equally dense whatever the event
        rate (a fixed 25 ms of a DVXplorer's 0.2 Mev/s at 320x240 is 0.06 events per pixel), and
        shortens with fast motion; ``max_interval_us`` cuts it where events come slowly (an HD
        sensor seeing a small scene: 0.5 events per pixel of a 1280x720 sensor at 0.1 Mev/s take 4 s).
        """
        if recording.steps_follow_frames:
            return {"interval_us": self.interval_us, "events_per_interval": self.events_per_interval}
        if self.interval_us is not None:
            return {"interval_us": self.interval_us}
        return {"events_per_interval": self.events_per_interval or recording.default_event_window(),
                "max_interval_us": self.max_interval_us}

    def heatmaps(self, recording: Recording, progress: bool = False) -> Iterator[Heatmaps]:
        """Run the network over every interval of ``recording`` (state reset first); yield :class:`Heatmaps`.

        ``recording`` may also be a :class:`~fedetr.io.stream.RecordingStream`: the same steps, read piece by piece."""
        self.model.reset_state()
        self._frame_corners = {}
        n = self.model.config.num_heatmaps
        self._hot_pixel_filter = self._hot_pixel_filter_for(recording)
        intervals = recording.intervals(**self.event_windows(recording))
        total = recording.interval_count()
        for interval in tqdm(intervals, total=total, disable=not progress, desc="detect", unit="interval"):
            frame, voxel, seen, event_pixels, surface = self._inputs(interval, recording.height, recording.width)
            with torch.inference_mode():
                logits = self.model(frame, voxel)[0]
            yield Heatmaps(logits, channel_times(interval.t_start_us, interval.t_end_us, n), interval.index,
                           recording.sensor_size, seen, None if seen is None else interval.frame_time_us,
                           event_pixels, surface)

    def keypoints(self, heatmaps: Heatmaps) -> list[Keypoints]:
        """The keypoints of every channel of one interval's heatmaps, oldest channel first (sensor pixels)."""
        logits = heatmaps.logits
        mask = nms_mask(logits, self.threshold, self.nms, self.nms_size)
        peaks = [torch.nonzero(mask[k], as_tuple=True) for k in range(logits.shape[0])]
        positions = [self._sensor_position(heatmaps, logits[k], ys, xs) for k, (ys, xs) in enumerate(peaks)]
        refined, sharp = positions, None
        if self.frame_refinement and heatmaps.frame is not None:
            refined, sharp = self._refine_on_frame(heatmaps, peaks, positions)
        out = []
        for k, ((ys, xs), (fx, fy), (rx, ry)) in enumerate(zip(peaks, positions, refined)):
            count = len(ys)
            kp = Keypoints(x=rx.astype(np.float32), y=ry.astype(np.float32),
                           t=np.full(count, heatmaps.t_us[k], dtype=np.int64),
                           score=torch.sigmoid(logits[k, ys, xs]).cpu().numpy().astype(np.float32),
                           channel=np.full(count, k, dtype=np.int64), time_us=int(heatmaps.t_us[k]),
                           interval=heatmaps.interval, on_frame_corner=(rx != fx) | (ry != fy),
                           on_sharp_corner=np.zeros(count, dtype=bool) if sharp is None else sharp[k])
            if self.min_event_pixels and heatmaps.event_pixels is not None and count:
                kp = kp.subset(heatmaps.event_pixels_at(kp.x, kp.y) >= self.min_event_pixels)
            out.append(kp)
        return out

    def _sensor_position(self, heatmaps: Heatmaps, logits: torch.Tensor, ys: torch.Tensor,
                         xs: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
        """``(x, y)`` sensor pixels of the peaks at integer network pixels ``(ys, xs)`` of ``logits`` ``[H', W']``,
        refined to sub-pixel as configured."""
        fy, fx = ys.float(), xs.float()
        if self.subpixel is not None and len(ys):
            dy, dx = refine_subpixel(logits, ys, xs, self.subpixel, self.subpixel_radius)
            fy, fx = fy + dy, fx + dx
        width, height = heatmaps.sensor_size or (logits.shape[-1], logits.shape[-2])
        sx, sy = width / logits.shape[-1], height / logits.shape[-2]
        if sx != 1 or sy != 1:  # pixel centres: (x + 0.5) * s - 0.5
            fx, fy = (fx + 0.5) * sx - 0.5, (fy + 0.5) * sy - 0.5
        return fx.cpu().numpy(), fy.cpu().numpy()

    def _refine_on_frame(self, heatmaps: Heatmaps, peaks, positions):
        """``(positions, sharp)``: each channel's positions corrected on the frame, snapped to its corners or
        shifted by the correction of their anchors (module docstring), and, for ``"snap"``, which of them are on
        a sharp corner (:meth:`_snap_to_frame`; None for ``"shift"``)."""
        if self.frame_refinement == "snap":
            return self._snap_to_frame(heatmaps, positions)
        counts = [len(ys) for ys, _ in peaks]
        if not sum(counts):
            return positions, None
        last = heatmaps.logits[-1]
        w = last.shape[-1]
        # the arg-max of the frame-instant logits within ANCHOR_SEARCH_PX of every pixel
        _, index = F.max_pool2d(last[None, None], 2 * ANCHOR_SEARCH_PX + 1, stride=1, padding=ANCHOR_SEARCH_PX,
                                return_indices=True)
        index = index[0, 0][torch.cat([ys for ys, _ in peaks]), torch.cat([xs for _, xs in peaks])]
        ax, ay = self._sensor_position(heatmaps, last, index // w, index % w)
        rx, ry = refine_on_frame(heatmaps.frame, ax, ay, self.frame_window_px, self.frame_max_shift_px)
        shift_x, shift_y = np.split(rx - ax, np.cumsum(counts)[:-1]), np.split(ry - ay, np.cumsum(counts)[:-1])
        return [(fx + dx, fy + dy) for (fx, fy), dx, dy in zip(positions, shift_x, shift_y)], None

    def _snap_to_frame(self, heatmaps: Heatmaps, positions):
        """``(positions, sharp)``: each channel's positions moved to the frame's corners (filtered with the flow from
        the previous frame where it follows them), then carried from the frame's time to their channel's at the
        velocity of the corner since the previous interval's frame (module docstring); and ``[K]`` bool, which of them
        lie on a sharp corner (:attr:`Keypoints.on_sharp_corner`; the speed is known where the previous frame has a
        corner within :data:`FRAME_MOTION_RADIUS_PX`)."""
        snapped = [refine_on_frame(heatmaps.frame, fx, fy, self.frame_window_px, self.frame_max_shift_px)
                   for fx, fy in positions]
        moved = [(sx != fx) | (sy != fy) for (sx, sy), (fx, fy) in zip(snapped, positions)]
        sharp = [np.zeros(len(m), dtype=bool) for m in moved]
        if heatmaps.frame_time_us is None:
            return snapped, sharp
        i = heatmaps.interval
        frame = heatmaps.frame
        if frame.dtype != np.uint8:
            frame = np.clip(np.rint(frame), 0, 255).astype(np.uint8)
        previous = self._frame_corners.get(i - 1)
        self._frame_corners = {} if previous is None else {i - 1: previous}
        if previous is None or not len(previous[1]):
            here = [np.stack([sx[m], sy[m]], axis=1) for (sx, sy), m in zip(snapped, moved)]
            self._frame_corners[i] = (heatmaps.frame_time_us, np.unique(np.concatenate(here), axis=0), frame)
            return snapped, sharp
        from scipy.spatial import cKDTree

        t_before, before, before_frame = previous
        frame_step_us = heatmaps.frame_time_us - t_before
        w = self.frame_corner_weight
        if w < 1:
            followed, flow_ok = lk_flow(before_frame, frame, before)  # [P, 2] px in this frame, [P] bool
        else:  # the snapped corners alone
            followed, flow_ok = before, np.zeros(len(before), dtype=bool)
        tree = cKDTree(before)
        isotropy = None  # [H, W], computed once a corner with a partner in the previous frame needs it
        out, corners = [], []
        for (sx, sy), m, t_us, on_sharp in zip(snapped, moved, heatmaps.t_us, sharp):
            here = np.stack([sx[m], sy[m]], axis=1)
            if len(here):
                distance, nearest = tree.query(here, distance_upper_bound=FRAME_MOTION_RADIUS_PX)
                found = np.isfinite(distance)
                filtered = found.copy()
                filtered[found] = flow_ok[nearest[found]]
                disagree = here[filtered] - followed[nearest[filtered]]
                filtered[filtered] = np.hypot(disagree[:, 0], disagree[:, 1]) <= FRAME_FLOW_GATE_PX
                here[filtered] = w * here[filtered] + (1 - w) * followed[nearest[filtered]]
                step = np.zeros_like(here)  # [K, 2] px since the previous frame; 0 without a corner within reach
                step[found] = here[found] - before[nearest[found]]
                if found.any():
                    if isotropy is None:
                        isotropy = corner_isotropy(heatmaps.frame)
                    speed = np.hypot(step[found, 0], step[found, 1])
                    blur_px = speed * heatmaps.frame_exposure_us / frame_step_us  # motion during the exposure
                    isotropic = values_at(isotropy, here[found, 0], here[found, 1]) >= SHARP_CORNER_ISOTROPY
                    on_sharp[np.flatnonzero(m)[found]] = isotropic & (blur_px <= SHARP_CORNER_MAX_BLUR_PX)
                corners.append(here)
                carried = here + step * np.float32((t_us - heatmaps.frame_time_us) / frame_step_us)
                sx, sy = sx.copy(), sy.copy()
                sx[m], sy[m] = carried[:, 0], carried[:, 1]
            out.append((sx, sy))
        self._frame_corners[i] = (heatmaps.frame_time_us, np.unique(np.concatenate(corners + [np.empty((0, 2))]),
                                                                    axis=0), frame)
        return out, sharp

    def detect(self, recording: Recording, progress: bool = False) -> Iterator[Keypoints]:
        """Yield :class:`Keypoints` for every heatmap instant of ``recording`` in time order."""
        for hm in self.heatmaps(recording, progress):
            yield from self.keypoints(hm)
