"""Event representations: the signed, bilinear-in-time voxel grid of FE-DeTr (paper Eq. 1).

Two time conventions exist:

* ``"paper"``: t* = (t - t_start) / (t_end - t_start) * (bins - 1); the weight of an event is
  split between bins floor(t*) and floor(t*) + 1.
* ``"released"``: the bin-centred variant the released checkpoint was trained with (Metavision's
  ``event_volume``): t* = (t - t_start) * bins / (t_end - t_start) - 0.5, l = clamp(floor(t*), 0,
  bins - 1), r = min(l + 1, bins - 1), w_l = max(0, 1 - |l - t*|), w_r = 1 - w_l. In the first half
  bin part of the weight still goes to bin 1; in the last half bin all of it lands in the last bin.

Either way each event adds exactly its polarity (+1 or -1) in total, so the grid's sum equals the
sum of the polarities of the events used. Events outside ``[t_start, t_end)`` are ignored.

Why hand-written: common implementations get this wrong (tonic's bool polarity counts every event
as positive and its scaling drops weight in the last bin), and a compiled single pass (float64
sums, bin-major so that time-sorted events touch two bin planes at a time) is several times faster
than a numpy ``bincount`` formulation (``benchmarks/bench_voxel.py``).
"""

from __future__ import annotations

import numba
import numpy as np
import torch

from fedetr.errors import EmptyWindowError, FedetrError

CONVENTIONS = ("paper", "released")


@numba.njit(cache=True, nogil=True)
def _accumulate(t, x, y, p, t_start, t_end, bins, height, width, released, out):  # pragma: no cover - compiled
    # One pass over time-sorted events; out is [bins, height * width] float64, so consecutive
    # events hit the same two bin planes (cache friendly). The scale is computed once: a multiply
    # per event instead of a divide (t* differs from the formula's by <= 1 ulp; the weights are
    # continuous in t*, so the grid does too).
    last = bins - 1
    scale = (bins if released else last) / float(t_end - t_start)
    shift = 0.5 if released else 0.0
    for i in range(t.shape[0]):
        ti = t[i]
        if ti < t_start or ti >= t_end:
            continue
        xi = np.int64(x[i])
        yi = np.int64(y[i])
        if xi >= width or yi >= height:
            continue
        ts = (ti - t_start) * scale - shift              # released: [-0.5, bins - 0.5); paper: [0, bins - 1)
        left = min(max(np.int64(ts + 1.0) - 1, 0), last)  # floor (ts > -1), clamped
        right = min(left + 1, last)
        wl = max(0.0, 1.0 - abs(left - ts))              # paper: 1 - (t* - l)
        pol = float(p[i])
        base = yi * width + xi
        out[left, base] += pol * wl
        out[right, base] += pol * (1.0 - wl)


def _check(t_start: int, t_end: int, bins: int, convention: str) -> None:
    if convention not in CONVENTIONS:
        raise FedetrError(f"unknown voxel convention {convention!r}; choose one of {CONVENTIONS}")
    if bins < 2:
        raise FedetrError(f"a voxel grid needs at least 2 bins, got {bins}")
    if t_end <= t_start:
        raise EmptyWindowError(f"empty time window [{t_start}, {t_end}) µs")


def voxel_grid(events: np.ndarray, t_start: int, t_end: int, bins: int = 10, *, height: int, width: int,
               convention: str = "released") -> np.ndarray:
    """Signed bilinear voxel grid of events in ``[t_start, t_end)``.

    Args:
        events: structured array with fields ``t`` (µs), ``x``, ``y`` (pixels), ``p`` (-1/+1).
        t_start, t_end: window bounds (µs); ``t_end > t_start``.
        bins: number of time bins.
        height, width: grid size (pixels); events outside it are ignored.
        convention: ``"released"`` (default: what the released weights and ours expect) or ``"paper"``.

    Returns:
        float32 ``[bins, height, width]`` array of polarity sums.
    """
    _check(t_start, t_end, bins, convention)
    out = np.zeros((bins, height * width), dtype=np.float64)
    if len(events):
        _accumulate(events["t"], events["x"], events["y"], events["p"], np.int64(t_start), np.int64(t_end),
                    bins, height, width, convention == "released", out)
    return out.reshape(bins, height, width).astype(np.float32)


HOT_PIXEL_RATIO = 10.0
"""A pixel is hot when its event count exceeds this many times its neighbours' mean count plus one."""
HOT_PIXEL_SPAN_US = 2_000_000
"""How much of a recording (µs) one judgement of its hot pixels counts: the first span
(:meth:`fedetr.recording.Recording.hot_pixels`), then every span again (:class:`HotPixelFilter`)."""


def event_counts(events: np.ndarray, sensor_size: tuple[int, int]) -> np.ndarray:
    """``[H, W]`` int64: how many of ``events`` each pixel fired; ``sensor_size`` is ``(width, height)``."""
    width, height = sensor_size
    return np.bincount(events["y"].astype(np.int64) * width + events["x"],
                       minlength=width * height).reshape(height, width)


def hot_pixels_of_counts(counts: np.ndarray, ratio: float = HOT_PIXEL_RATIO) -> np.ndarray:
    """``[H, W]`` bool: the pixels of ``counts`` ``[H, W]`` (events per pixel) that :func:`hot_pixels` finds."""
    import cv2

    counts = np.asarray(counts, dtype=np.float64)

    def box(a: np.ndarray) -> np.ndarray:
        return cv2.boxFilter(a, -1, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)

    neighbours = (box(counts) - counts) / np.maximum(box(np.ones_like(counts)) - 1, 1)
    return counts > ratio * (neighbours + 1)


def hot_pixels(events: np.ndarray, sensor_size: tuple[int, int], ratio: float = HOT_PIXEL_RATIO) -> np.ndarray:
    """``[H, W]`` bool: the pixels that fire far more events than the pixels around them.

    A pixel is hot when its count ``c`` exceeds ``ratio * (m + 1)``, ``m`` the mean count of the
    other pixels of its 5x5 neighbourhood that lie on the sensor. Scene edges sweep over many
    neighbouring pixels, so their counts stay close to their neighbours'; a hot pixel (a DVXplorer's
    fire at about 1 kHz, their neighbours at a few Hz) stands alone, and the network's input would
    show it as a bright dot, which our weights take for a corner. ``sensor_size`` is
    ``(width, height)``.
    """
    return hot_pixels_of_counts(event_counts(events, sensor_size), ratio)


class HotPixelFilter:
    """Drop the events of hot pixels from consecutive windows of a recording, re-judged as it goes.

    A window's events are filtered by ``initial`` (the hot pixels of the recording's first span,
    :meth:`Recording.hot_pixels <fedetr.recording.Recording.hot_pixels>`) together with the hot
    pixels of the last whole span of ``span_us`` the filter has counted before the window (every
    event, dropped or not, is counted). A pixel that turns hot later is so caught one to two spans
    after it starts, and one that fired hard during a single span only (a short flash) is let
    through again a span later. The filter only looks back, so a recording read piece by piece and
    read whole are filtered alike.

    Args:
        sensor_size: ``(width, height)``.
        initial: ``[H, W]`` bool mask applied throughout (None: none).
        span_us: length of a counted span (µs); None: ``initial`` alone, never re-judged.
        ratio: :func:`hot_pixels_of_counts`' ratio.
    """

    def __init__(self, sensor_size: tuple[int, int], initial: np.ndarray | None = None,
                 span_us: int | None = HOT_PIXEL_SPAN_US, ratio: float = HOT_PIXEL_RATIO):
        width, height = sensor_size
        self.sensor_size, self.span_us, self.ratio = (width, height), span_us, float(ratio)
        self.initial = np.zeros((height, width), bool) if initial is None else np.asarray(initial, bool)
        self.mask = self.initial.copy()
        """``[H, W]`` bool: the pixels whose events the next window loses."""
        self.ever_hot = self.mask.copy()
        """``[H, W]`` bool: every pixel judged hot so far."""
        self._counts = np.zeros((height, width), np.int64)
        self._span_start: int | None = None

    def __call__(self, events: np.ndarray, t_start_us: int, t_end_us: int) -> np.ndarray:
        """The events of the window ``[t_start_us, t_end_us)`` (µs, after the previous window's) without
        those of hot pixels."""
        at_hot = self.mask[events["y"], events["x"]]
        if self.span_us is None:
            return events[~at_hot]
        self._counts += event_counts(events, self.sensor_size)
        if self._span_start is None:
            self._span_start = int(t_start_us)
        if t_end_us - self._span_start >= self.span_us:
            self.mask = self.initial | hot_pixels_of_counts(self._counts, self.ratio)
            self.ever_hot |= self.mask
            self._counts[:] = 0
            self._span_start = int(t_end_us)
        return events[~at_hot]


def event_image(voxel: np.ndarray, percentile: float = 99.0) -> np.ndarray:
    """``[H, W]`` float32 event-count image in [0, 1], the frame input of recordings without frames.

    Sum over bins of ``|voxel|`` (``[bins, H, W]``; about the pixel's event count), divided by its
    ``percentile`` over all pixels (at least 1 event) and clipped at 1. Fed in place of the
    missing frame, it keeps the released network detecting: with a zero frame its recurrent
    state drifts until it detects almost nothing (``benchmarks/frameless.py``).
    """
    counts = np.abs(voxel).sum(axis=0, dtype=np.float32)
    scale = max(1.0, float(np.percentile(counts, percentile)))
    return np.minimum(counts / np.float32(scale), np.float32(1.0))


def event_surface(events: np.ndarray, t_end_us: int, tau_us: float, sensor_size: tuple[int, int], *,
                  blur_px: float = 1.0, percentile: float = 99.0) -> np.ndarray:
    """``[H, W]`` uint8 image of where the scene's edges are at ``t_end_us``: the events of the last
    ``4 * tau_us`` µs before it, each weighted ``exp(-(t_end - t) / tau)``, summed per pixel, blurred by a
    Gaussian of ``blur_px`` px (0: none) and scaled so that the ``percentile`` of the pixels above 0 is 255.

    It is the texture that Lucas-Kanade flow follows from one interval to the next where a frame is blank
    or missing (the ``refined`` and ``corners`` pipelines, :func:`fedetr.baselines.fedetr.carry_over_surface`):
    unlike :func:`event_image` (the network's input: every event of the interval alike, from the voxel grid)
    the later events weigh more, so the edges lean towards where they are at ``t_end_us``. ``sensor_size`` is
    ``(width, height)``; ``events`` sorted by time.
    """
    import cv2

    width, height = sensor_size
    lo, hi = np.searchsorted(events["t"], [t_end_us - 4 * tau_us, t_end_us], side="right")
    e = events[lo:hi]
    weight = np.exp((e["t"] - np.float64(t_end_us)) / tau_us)
    surface = np.bincount(e["y"].astype(np.int64) * width + e["x"], weights=weight,
                          minlength=width * height).reshape(height, width).astype(np.float32)
    if blur_px > 0:
        surface = cv2.GaussianBlur(surface, (0, 0), blur_px)
    active = surface[surface > 0]
    if not len(active):
        return np.zeros((height, width), np.uint8)
    scale = float(np.percentile(active, percentile))
    return np.rint(255 * np.minimum(surface / np.float32(scale), np.float32(1.0))).astype(np.uint8)


def voxel_grid_torch(t: torch.Tensor, x: torch.Tensor, y: torch.Tensor, p: torch.Tensor, t_start: int,
                     t_end: int, bins: int = 10, *, height: int, width: int,
                     convention: str = "released") -> torch.Tensor:
    """Torch version of :func:`voxel_grid` (any device).

    Args:
        t: ``[N]`` int64 times (µs); x, y: ``[N]`` integer pixel coordinates; p: ``[N]`` polarities -1/+1.

    Returns:
        float32 ``[bins, height, width]`` tensor on the device of ``t``.
    """
    _check(t_start, t_end, bins, convention)
    device = t.device
    out = torch.zeros(bins * height * width, dtype=torch.float64, device=device)
    x = x.long(); y = y.long()
    keep = (t >= t_start) & (t < t_end) & (x < width) & (y < height)
    t, x, y, pol = t[keep], x[keep], y[keep], p[keep].double()
    duration = float(t_end - t_start)
    rel = (t - t_start).double()
    if convention == "released":
        ts = rel * bins / duration - 0.5
        left = ts.floor().long().clamp(0, bins - 1)
        wl = (1.0 - (left.double() - ts).abs()).clamp(min=0.0)
    else:
        ts = rel * (bins - 1) / duration
        left = ts.floor().long()
        wl = 1.0 - (ts - left.double())
    right = (left + 1).clamp(max=bins - 1)
    pix = y * width + x
    out.index_add_(0, left * (height * width) + pix, pol * wl)
    out.index_add_(0, right * (height * width) + pix, pol * (1.0 - wl))
    return out.view(bins, height, width).float()
