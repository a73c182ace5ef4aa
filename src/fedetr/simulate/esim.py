"""Event simulator: the ESIM / Metavision per-pixel model (spec/simulator.md §3.1), streaming.

Model, per pixel, between consecutive render times ``t0 < t1`` (µs) with linear irradiance
``E`` (1.0 = white; HDR scenes go above):

1. Log intensity ``L = log(E + log_eps)``; optionally the photoreceptor low-pass, two cascaded
   first-order stages with the intensity-dependent gain
   ``eps = clip((255 E + 20) / 275 * dt[s] * 2 pi cutoff_hz, 0, 1)``.
2. Leak: the reference level drops by ``dt[s] * leak_hz * C_on`` (so leak produces ON events).
3. Levels already crossed at ``t0`` (after a leak drift) fire at ``t0``; then, with ``L`` linear in
   time from ``a = L(t0)`` to ``b = L(t1)``, each crossing of ``ref ± C`` fires at the linearly
   interpolated time ``t0 + (level - a) / (b - a) * (t1 - t0)`` (truncated to µs) and moves the
   reference by ``±C``. Per pixel and polarity ``C ~ N(mu, sigma)`` clamped to
   ``[threshold_min, threshold_max]``.
4. Refractory period: an event closer than ``refractory_us`` to the pixel's previous emitted event
   is dropped, but the reference still moves (as the reference kernel).
5. Shot noise, stamped at ``t1``: ON/OFF each with probability
   ``shot_hz / 2 * dt[s] / (1 + n) * max(0, 1 - 0.75 E) * mu / C`` (``n`` = events of the pixel in
   this interval: the reference's formula, more noise in the dark); the reference resets to ``b``.
6. Hot pixels (a fraction of pixels): ON events at ``hot_pixel_hz``, stamped at ``t1``.

Differences from the reference kernel, on purpose: a reference level that lags more than one
threshold behind (after leak) fires catch-up events instead of silencing the pixel (the reference's
quirk), and shot-noise events reset the reference to the current level instead of moving it by
``±C`` (which would make every noise event fire a spurious opposite event next interval).

Why hand-written: no maintained event simulator is installable from PyPI (spec §3.4). The kernel
is numba-compiled, parallel over rows; random draws come from a counter-based hash of (seed,
pixel, render step), so results do not depend on the thread count or chunking.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import cv2
import numba
import numpy as np

from fedetr.errors import ConfigError
from fedetr.recording import EVENT_DTYPE
from fedetr.threads import run_parallel


@dataclass(frozen=True)
class EventParams:
    """Event camera settings. Defaults are Metavision's simulator defaults (no noise).

    Attributes:
        threshold_on, threshold_off: mean contrast thresholds ``mu`` (log-intensity units).
        threshold_sigma: per-pixel threshold spread ``sigma`` (log units).
        threshold_min, threshold_max: clamp of the per-pixel thresholds.
        refractory_us: refractory period (µs).
        cutoff_hz: photoreceptor low-pass cutoff at white (Hz); 0 disables the filter.
        leak_hz: leak rate (Hz, in thresholds per second).
        shot_hz: shot-noise rate (Hz per pixel, at zero intensity).
        hot_pixel_fraction: fraction of hot pixels; hot_pixel_hz: their ON event rate (Hz).
        log_eps: offset of the log, ``L = log(E + log_eps)``.
    """

    threshold_on: float = 0.1
    threshold_off: float = 0.1
    threshold_sigma: float = 0.022
    threshold_min: float = 0.01
    threshold_max: float = 1.0
    refractory_us: float = 10.0
    cutoff_hz: float = 0.0
    leak_hz: float = 0.0
    shot_hz: float = 0.0
    hot_pixel_fraction: float = 0.0
    hot_pixel_hz: float = 200.0
    log_eps: float = 1e-5

    def __post_init__(self):
        for name in ("threshold_on", "threshold_off", "threshold_min", "log_eps"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"event parameter {name} must be positive, got {getattr(self, name)}")
        for name in ("threshold_sigma", "refractory_us", "cutoff_hz", "leak_hz", "shot_hz", "hot_pixel_hz"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"event parameter {name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.hot_pixel_fraction <= 1:
            raise ConfigError(f"hot_pixel_fraction must lie in [0, 1], got {self.hot_pixel_fraction}")
        if self.threshold_max < self.threshold_min:
            raise ConfigError("threshold_max is below threshold_min")

    def noiseless(self) -> "EventParams":
        """The same camera without noise, mismatch, low-pass or refractory period (for ground-truth checks)."""
        return replace(self, threshold_sigma=0.0, refractory_us=0.0, cutoff_hz=0.0, leak_hz=0.0, shot_hz=0.0,
                       hot_pixel_fraction=0.0)

    def to_dict(self) -> dict:
        return asdict(self)


def release_params(rng: np.random.Generator) -> EventParams:
    """One draw of the release's per-video noise randomisation (spec/simulator.md §3.2).

    mu_on, mu_off ~ U(0.3, 0.4); sigma ~ U(0.01, 0.08); cutoff 70 Hz with p = 0.1 (else off);
    leak 0.1 Hz with p = 0.1; shot noise 10 Hz with p = 0.1; refractory ~ U(10, 200) µs.
    """
    mu_on, mu_off = rng.uniform(0.3, 0.4, 2)
    sigma = rng.uniform(0.01, 0.08)
    cutoff, leak, shot = rng.uniform(size=3) < 0.1
    return EventParams(threshold_on=float(mu_on), threshold_off=float(mu_off), threshold_sigma=float(sigma),
                       cutoff_hz=70.0 if cutoff else 0.0, leak_hz=0.1 if leak else 0.0,
                       shot_hz=10.0 if shot else 0.0, refractory_us=float(rng.uniform(10, 200)))


# ---------------------------------------------------------------------------------------- kernel
_NEVER = -(1 << 62)
"""``last_t`` of a pixel that has not fired yet: any refractory test against it passes."""
_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xBF58476D1CE4E5B9)
_M3 = np.uint64(0x94D049BB133111EB)


@numba.njit(inline="always")
def _uniform(seed, pixel, step, stream):  # pragma: no cover - compiled
    """Counter-based uniform in [0, 1): splitmix64 of (seed, pixel, step, stream)."""
    z = seed ^ (np.uint64(pixel) * _M1) ^ (np.uint64(step) * _M2) ^ (np.uint64(stream) * _M3)
    z = z + _M1
    z = (z ^ (z >> np.uint64(30))) * _M2
    z = (z ^ (z >> np.uint64(27))) * _M3
    z = z ^ (z >> np.uint64(31))
    return float(z >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@numba.njit(parallel=True, cache=True, nogil=True)
def _kernel(images, logs, times, prev_t, step0, log_prev, ref, last_t, s0, s1, hot_phase, c_on, c_off, hot_rate,
            refractory, cutoff_hz, leak_hz, shot_hz, mu_on, mu_off, seed,
            out_t, out_x, out_p, counts):  # pragma: no cover - compiled
    n_frames, height, width = images.shape
    cap = out_t.shape[1]
    two_pi = 2.0 * np.pi
    for y in numba.prange(height):
        # row views: one row's state stays in L1 cache over all the chunk's sub-frames
        lp, rf, lt, f0, f1, hp = log_prev[y], ref[y], last_t[y], s0[y], s1[y], hot_phase[y]
        cn, cf, hrt = c_on[y], c_off[y], hot_rate[y]
        ot, ox, op = out_t[y], out_x[y], out_p[y]
        n = 0
        t_prev = prev_t
        for k in range(n_frames):
            t1 = times[k]
            dt = float(t1 - t_prev)
            dt_s = dt * 1e-6
            step = step0 + k
            im, lg = images[k, y], logs[k, y]
            for x in range(width):
                e = float(im[x])
                lv = float(lg[x])
                if cutoff_hz > 0.0:
                    g = (255.0 * e + 20.0) / 275.0 * dt_s * two_pi * cutoff_hz
                    g = min(max(g, 0.0), 1.0)
                    f0[x] = (1.0 - g) * f0[x] + g * lv
                    f1[x] = (1.0 - g) * f1[x] + g * f0[x]
                    lv = f1[x]
                a = lp[x]
                lp[x] = lv
                con = cn[x]
                coff = cf[x]
                r = rf[x] - dt_s * leak_hz * con
                tl = lt[x]
                n_pix = 0
                # Fast path, branch-free test: no level within [min(a, lv), max(a, lv)] (most pixels of
                # most sub-frames). It spares the unpredictable branches on the sign of lv - a.
                if (max(a, lv) - r >= con) | (r - min(a, lv) >= coff):
                    # catch-up: levels already crossed at t0 (only after a leak drift) fire at t0
                    while a - r >= con or r - a >= coff:
                        pol = 1 if a - r >= con else -1
                        r += con if pol > 0 else -coff
                        if t_prev - tl >= refractory:
                            if n < cap:
                                ot[n] = t_prev; ox[n] = x; op[n] = pol
                            n += 1
                            tl = t_prev
                        n_pix += 1
                    # crossings between t0 and t1, linearly interpolated in time
                    if lv > a:
                        while lv - r >= con:
                            r += con
                            te = t_prev + np.int64((r - a) * dt / (lv - a))
                            if te - tl >= refractory:
                                if n < cap:
                                    ot[n] = te; ox[n] = x; op[n] = 1
                                n += 1
                                tl = te
                            n_pix += 1
                    elif lv < a:
                        while r - lv >= coff:
                            r -= coff
                            te = t_prev + np.int64((a - r) * dt / (a - lv))
                            if te - tl >= refractory:
                                if n < cap:
                                    ot[n] = te; ox[n] = x; op[n] = -1
                                n += 1
                                tl = te
                            n_pix += 1
                pix = y * width + x
                if shot_hz > 0.0:
                    f = shot_hz / 2.0 * dt_s / (1.0 + n_pix) * max(0.0, 1.0 - 0.75 * e)
                    for stream in range(2):
                        pol = 1 if stream == 0 else -1
                        p = f * (mu_on / con if pol > 0 else mu_off / coff)
                        if _uniform(seed, pix, step, stream) < p:
                            r = lv
                            if t1 - tl >= refractory:
                                if n < cap:
                                    ot[n] = t1; ox[n] = x; op[n] = pol
                                n += 1
                                tl = t1
                hr = hrt[x]
                if hr > 0.0:
                    ph = hp[x] + dt_s * hr
                    if ph >= 1.0:
                        ph = min(ph - 1.0, 1.0)
                        if t1 - tl >= refractory:
                            if n < cap:
                                ot[n] = t1; ox[n] = x; op[n] = 1
                            n += 1
                            tl = t1
                    hp[x] = ph
                rf[x] = r
                lt[x] = tl
            t_prev = t1
        counts[y] = n


@numba.njit(cache=True, nogil=True)
def _gather(out_t, out_x, out_p, counts, t0, span, events_t, events_x, events_y, events_p):  # pragma: no cover
    """Flatten the per-row buffers into time order by a stable counting sort on ``t - t0``.

    ``span`` is one more than the largest ``t - t0``, or 0 to keep the buffer order (the caller
    sorts). Ties keep row-major order, so the result is deterministic; it is O(events + span),
    several times faster than an argsort of the chunk.
    """
    if span > 0:
        slot = np.zeros(span + 1, dtype=np.int64)
        for y in range(out_t.shape[0]):
            for j in range(counts[y]):
                slot[out_t[y, j] - t0 + 1] += 1
        for i in range(span):
            slot[i + 1] += slot[i]
    i = 0
    for y in range(out_t.shape[0]):
        for j in range(counts[y]):
            if span > 0:
                d = out_t[y, j] - t0
                i = slot[d]
                slot[d] += 1
            events_t[i] = out_t[y, j]
            events_x[i] = out_x[y, j]
            events_y[i] = y
            events_p[i] = out_p[y, j]
            if span == 0:
                i += 1


class EventSimulator:
    """A streaming event camera of ``width x height`` pixels: feed it rendered irradiance images in time order.

    Example::

        sim = EventSimulator(346, 260, EventParams(threshold_on=0.25, threshold_off=0.25), seed=0)
        sim.reset(first_image, t_us=0)                  # first frame of a video: no events
        events = sim.simulate(images, times_us)         # [K, H, W] images at [K] increasing times

    Args:
        width, height: sensor size (pixels).
        params: :class:`EventParams`.
        seed: seeds the per-pixel thresholds, the hot-pixel map and the noise draws.
        hot_rate: optional ``[H, W]`` ON-event rates (Hz) of hot pixels, 0 elsewhere, in place of the
            map drawn from ``params.hot_pixel_fraction`` and ``hot_pixel_hz`` (which is still drawn,
            so that the other draws of a seed stay the same).
    """

    _STATE = ("log_prev", "ref", "last_t", "s0", "s1", "hot_phase")

    def __init__(self, width: int, height: int, params: EventParams = EventParams(), seed: int = 0,
                 hot_rate: np.ndarray | None = None):
        self.width, self.height, self.params = int(width), int(height), params
        rng = np.random.default_rng(seed)
        lo, hi = params.threshold_min, params.threshold_max
        shape = (self.height, self.width)
        self.c_on = np.clip(rng.normal(params.threshold_on, params.threshold_sigma, shape), lo, hi).astype(np.float32)
        self.c_off = np.clip(rng.normal(params.threshold_off, params.threshold_sigma, shape), lo, hi).astype(np.float32)
        hot = rng.uniform(size=shape) < params.hot_pixel_fraction
        self.hot_rate = np.where(hot, params.hot_pixel_hz, 0.0).astype(np.float32)
        if hot_rate is not None:
            hot_rate = np.asarray(hot_rate, np.float32)
            if hot_rate.shape != shape or not (np.isfinite(hot_rate).all() and (hot_rate >= 0).all()):
                raise ConfigError(f"hot_rate must be a [{self.height}, {self.width}] map of finite rates >= 0 Hz, "
                                  f"got shape {hot_rate.shape}")
            self.hot_rate = hot_rate
        self._seed = np.uint64(rng.integers(0, 2**63))
        self._cap = 256  # events per row and call the output buffers hold
        self._out = None
        self.t_us: int | None = None

    def reset(self, image: np.ndarray, t_us: int) -> None:
        """Start a video at ``image`` (``[H, W]`` linear irradiance) and time ``t_us``: no events, reference = image."""
        image = self._check(np.asarray(image)[None])[0]
        lv = self._log(image[None])[0].astype(np.float64)
        self.log_prev, self.ref, self.s0, self.s1 = lv.copy(), lv.copy(), lv.copy(), lv.copy()
        self.last_t = np.full(lv.shape, _NEVER, dtype=np.int64)
        self.hot_phase = np.zeros(lv.shape, dtype=np.float64)
        self.t_us = int(t_us)
        self._step = 0

    def simulate(self, images: np.ndarray, times_us: np.ndarray) -> np.ndarray:
        """Events between the previous time and ``times_us[-1]``, sorted by time (:data:`EVENT_DTYPE`).

        Args:
            images: ``[K, H, W]`` (or ``[H, W]``) float32 linear irradiance (1.0 = white), ``>= 0``.
            times_us: ``[K]`` int64 render times (µs), strictly increasing and after the previous call's.

        Returns:
            Events with ``previous time <= t <= times_us[-1]``; across calls the stream stays sorted.
        """
        if self.t_us is None:
            raise ConfigError("EventSimulator.simulate called before reset(first_image, t_us)")
        images = np.asarray(images, dtype=np.float32)
        if images.ndim == 2:
            images = images[None]
        images = self._check(images)
        times = np.atleast_1d(np.asarray(times_us, dtype=np.int64))
        if len(times) != len(images):
            raise ConfigError(f"{len(images)} images but {len(times)} times")
        if len(times) == 0:
            return np.empty(0, dtype=EVENT_DTYPE)
        if times[0] <= self.t_us or np.any(np.diff(times) <= 0):
            raise ConfigError(f"render times must increase strictly from the previous time {self.t_us} µs")
        p = self.params
        logs = self._log(images)
        saved = {k: getattr(self, k).copy() for k in self._STATE}
        counts = np.zeros(self.height, dtype=np.int64)
        while True:
            if self._out is None or self._out[0].shape[1] < self._cap:
                self._out = (np.empty((self.height, self._cap), dtype=np.int64),
                             np.empty((self.height, self._cap), dtype=np.uint16),
                             np.empty((self.height, self._cap), dtype=np.int8))
            out_t, out_x, out_p = self._out
            run_parallel(_kernel, images, logs, times, np.int64(self.t_us), np.int64(self._step),
                         self.log_prev, self.ref, self.last_t, self.s0, self.s1, self.hot_phase, self.c_on,
                         self.c_off, self.hot_rate, float(p.refractory_us), float(p.cutoff_hz),
                         float(p.leak_hz), float(p.shot_hz), float(p.threshold_on), float(p.threshold_off),
                         self._seed, out_t, out_x, out_p, counts)
            if counts.max(initial=0) <= out_t.shape[1]:
                break
            # A row overflowed its buffer: restore the state and run again with room to spare. The
            # buffers never shrink, so this happens only a few times per video.
            for k, v in saved.items():
                setattr(self, k, v.copy())
            self._cap = 2 * int(counts.max())
        n_events = int(counts.sum())
        events = np.empty(n_events, dtype=EVENT_DTYPE)
        span = int(times[-1] - self.t_us) + 1
        counting = span <= 4 * n_events + 65_536  # else the histogram would dwarf the events
        _gather(out_t, out_x, out_p, counts, np.int64(self.t_us), span if counting else 0,
                events["t"], events["x"], events["y"], events["p"])
        if not counting:
            events = events[np.argsort(events["t"], kind="stable")]
        self.t_us = int(times[-1])
        self._step += len(times)
        return events

    def _log(self, images: np.ndarray) -> np.ndarray:
        """``log(E + log_eps)`` of ``[K, H, W]`` float32 images (OpenCV's SIMD log: 3x faster than numpy's)."""
        shifted = np.ascontiguousarray(images, dtype=np.float32) + np.float32(self.params.log_eps)
        return cv2.log(shifted.reshape(-1, self.width)).reshape(images.shape)

    def _check(self, images: np.ndarray) -> np.ndarray:
        if images.ndim != 3 or images.shape[1:] != (self.height, self.width):
            raise ConfigError(f"images of shape {images.shape[1:]} do not fit the {self.width}x{self.height} sensor")
        return images
