"""Keypoint tracks and the streaming spatio-temporal nearest-neighbour tracker.

A *track file* is a table of rows ``(x, y, t, id)``: ``x``/``y`` in pixels (float, sub-pixel),
``t`` in µs, ``id`` the track identity. :class:`Tracks` holds one, sorted by time.

:class:`Tracker` turns a stream of keypoint batches (all keypoints of one heatmap instant) into
track rows. Three modes:

* ``"paper"`` (FE-DeTr paper): a keypoint joins the closest track whose last detection is within
  4 px and 12 ms, otherwise it starts a new track (not one-to-one, no motion model). One row per
  detection.
* ``"release"``: exactly the released evaluation's tracker (openeb's ``CornerTracker`` with
  ``distance_tolerance = 5`` and ``time_tolerance`` = the first frame interval), including its
  store rule and the re-emission of every stored corner at each step (see spec/evaluation.md (f)).
* ``"fedetr"`` (default): one-to-one closest-first assignment against positions predicted by a
  per-track constant-velocity model, a longer memory (60 ms) so tracks survive missed detections,
  a keep threshold below the birth threshold (low-score keypoints may only continue tracks), and
  an alpha-beta filter (time constant 8 ms) that averages sub-pixel detection noise along the
  predicted motion. One row per detection, at the filtered position.

:func:`follow_points` turns any method's tracks into tracks of given query points (the EC/EDS
feature-tracking protocol starts every method at the ground truth's points).

:meth:`Tracks.smoothed` is an offline (two-sided) smoother for whole track files: each row's
position is replaced by a local polynomial fit over the track's rows within a few time constants
before *and after* it; it needs the whole track, so it is for recordings processed after the fact
(SfM, mapping), not for a live pipeline.

The ``paper``/``fedetr`` core is a compiled kernel with a hashed spatial grid (cell = radius), so
one update costs O(keypoints + live tracks); hand-written because no library offers streaming
gated assignment (a KD-tree rebuilt per instant is ~10x slower at a few hundred tracks).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numba
import numpy as np

from fedetr.errors import ConfigError, FedetrError

TRACK_DTYPE = np.dtype([("x", "<f8"), ("y", "<f8"), ("t", "<i8"), ("id", "<i8")])
"""Track rows: ``x``/``y`` pixels, ``t`` µs, ``id`` track identity."""

MODES = ("fedetr", "paper", "release")


@dataclass
class Tracks:
    """Track rows sorted by time (stable), with optional sensor size and free-form metadata.

    Attributes:
        rows: ``[N]`` :data:`TRACK_DTYPE` array sorted by ``t``.
        sensor_size: ``(width, height)`` in pixels, if known.
        metadata: e.g. ``method``, ``source``, tracker settings.
    """

    rows: np.ndarray
    sensor_size: tuple[int, int] | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        rows = np.asarray(self.rows)
        if rows.dtype != TRACK_DTYPE:
            rows = rows.astype(TRACK_DTYPE)
        if len(rows) and np.any(np.diff(rows["t"]) < 0):
            rows = rows[np.argsort(rows["t"], kind="stable")]
        self.rows = rows
        if self.sensor_size is not None:
            self.sensor_size = (int(self.sensor_size[0]), int(self.sensor_size[1]))

    @classmethod
    def from_columns(cls, x, y, t, ids, **kwargs) -> "Tracks":
        """Build from equal-length columns (pixels, µs, ids)."""
        rows = np.empty(len(ids), dtype=TRACK_DTYPE)
        rows["x"], rows["y"], rows["t"], rows["id"] = x, y, t, ids
        return cls(rows, **kwargs)

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def ids(self) -> np.ndarray:
        """Distinct track ids, ascending."""
        return np.unique(self.rows["id"])

    @property
    def n_tracks(self) -> int:
        return len(self.ids)

    def by_id(self) -> dict[int, np.ndarray]:
        """Each track's rows in time order: ``{id: [M] TRACK_DTYPE rows}``, ids ascending."""
        r = self.rows[np.lexsort((self.rows["t"], self.rows["id"]))]
        ids, start = np.unique(r["id"], return_index=True)
        return dict(zip(ids.tolist(), np.split(r, start[1:])))

    def lifetimes_us(self) -> tuple[np.ndarray, np.ndarray]:
        """``(ids, t_last - t_first)`` per track, in µs."""
        ids, inv = np.unique(self.rows["id"], return_inverse=True)
        t = self.rows["t"]
        first = np.full(len(ids), np.iinfo(np.int64).max)
        last = np.full(len(ids), np.iinfo(np.int64).min)
        np.minimum.at(first, inv, t)
        np.maximum.at(last, inv, t)
        return ids, last - first

    def smoothed(self, sigma_us: float, degree: int = 2) -> "Tracks":
        """A copy with every track's positions smoothed along time, using rows before and after each one.

        Each row's ``x, y`` becomes the value at its own time of a polynomial of ``degree`` (0: a
        weighted mean, 1: linear, 2: quadratic) fitted to the same track's rows with Gaussian weights
        ``exp(−Δt² / 2σ²)`` over ``|Δt| ≤ 3σ``; where the rows in reach are too few or too close in
        time for that degree, the next lower degree. Times, ids and row order are kept.

        Args:
            sigma_us: σ (µs) of the time weights; 0 returns an unchanged copy.
            degree: 0, 1 or 2.
        """
        if not sigma_us >= 0 or degree not in (0, 1, 2):
            raise ConfigError(f"smoothing needs sigma_us >= 0 and degree 0, 1 or 2, got {sigma_us!r} and {degree!r}")
        rows = self.rows.copy()
        if sigma_us > 0 and len(rows):
            order = np.lexsort((rows["t"], rows["id"]))
            r = rows[order]
            starts = np.flatnonzero(np.r_[True, r["id"][1:] != r["id"][:-1]])
            x, y = _local_polynomial(r["t"], r["x"], r["y"], starts, float(sigma_us), degree)
            rows["x"][order], rows["y"][order] = x, y
        meta = dict(self.metadata, smoothing={"sigma_us": float(sigma_us), "degree": int(degree)})
        return Tracks(rows, self.sensor_size, meta)

    def shifted(self, dt_us: int) -> "Tracks":
        """A copy with every time stamp moved by ``dt_us``."""
        rows = self.rows.copy()
        rows["t"] += int(dt_us)
        return Tracks(rows, self.sensor_size, dict(self.metadata))


def concat_rows(chunks: list[np.ndarray]) -> np.ndarray:
    """Concatenate row chunks (possibly none) into one :data:`TRACK_DTYPE` array."""
    return np.concatenate(chunks) if chunks else np.empty(0, TRACK_DTYPE)


# --------------------------------------------------------------------------- compiled core
_HASH_BITS = 12


@numba.njit(cache=True, nogil=True)
def _cell_key(cx, cy):  # pragma: no cover - compiled
    return ((cx * 73856093) ^ (cy * 19349663)) & ((1 << _HASH_BITS) - 1)


@numba.njit(cache=True, nogil=True)
def _candidates(kx, ky, kt, px, py, tt, head, nxt, radius, window, best_j, fill, pk, pj, pd):  # pragma: no cover
    """Gated keypoint-track pairs; sets ``best_j`` (nearest track per keypoint), fills ``pk, pj, pd``
    (keypoint, track, squared distance) when ``fill``; returns the pair count."""
    r2 = radius * radius
    npair = 0
    for k in range(kx.shape[0]):
        cx = np.int64(np.floor(kx[k] / radius))
        cy = np.int64(np.floor(ky[k] / radius))
        best_d = np.inf
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                j = head[_cell_key(cx + ox, cy + oy)]
                while j >= 0:
                    d2 = (kx[k] - px[j]) ** 2 + (ky[k] - py[j]) ** 2
                    if d2 <= r2 and kt[k] - tt[j] <= window and kt[k] > tt[j]:
                        if d2 < best_d:
                            best_d = d2
                            best_j[k] = j
                        if fill:
                            pk[npair] = k
                            pj[npair] = j
                            pd[npair] = d2
                        npair += 1
                    j = nxt[j]
    return npair


@numba.njit(cache=True, nogil=True)
def _closest_first(pk, pj, pd, nk, n_tracks):  # pragma: no cover - compiled
    """Greedy closest-pair-first one-to-one assignment of the pairs ``(pk, pj, pd)``.

    Same result as visiting the pairs sorted by distance (ties by index) without sorting: in
    each round every pair that is the best free pair of both its keypoint and its track is
    assigned (such a pair is also taken by the sorted visit); rounds repeat until none is left.
    Returns the track of each keypoint (-1: none).
    """
    match = np.full(nk, -1, np.int64)
    taken = np.zeros(n_tracks, np.bool_)
    best_k = np.empty(nk, np.int64)
    best_j = np.empty(n_tracks, np.int64)
    while True:
        best_k[:] = -1
        best_j[:] = -1
        for q in range(pk.shape[0]):
            k = pk[q]
            j = pj[q]
            if match[k] >= 0 or taken[j]:
                continue
            if best_k[k] < 0 or pd[q] < pd[best_k[k]]:
                best_k[k] = q
            if best_j[j] < 0 or pd[q] < pd[best_j[j]]:
                best_j[j] = q
        assigned = False
        for k in range(nk):
            q = best_k[k]
            if q >= 0 and best_j[pj[q]] == q:
                match[k] = pj[q]
                taken[pj[q]] = True
                assigned = True
        if not assigned:
            return match


@numba.njit(cache=True, nogil=True)
def _track_batch(kx, ky, kt, ks, kb, kraw, out_id, out_x, out_y,
                 tx, ty, tt, tvx, tvy, tid, tn, n_live, next_id,
                 radius, window, one_to_one, predict, tau_p, tau_v, head, nxt):  # pragma: no cover
    """Associate one batch of keypoints (one time stamp) with the live tracks, in place.

    Keypoints: ``kx, ky`` px, ``kt`` µs, ``ks`` scores, ``kb`` the score each needs to start a track,
    ``kraw`` whether its row keeps its own position; ``out_id`` receives the id (-1: dropped), ``out_x, out_y``
    the emitted position (the filtered one for the keypoint updating a track, unless ``kraw``).
    Track state follows an alpha-beta filter whose gains depend on the time since the last
    detection: ``1 - exp(-dt / tau)`` with time constants ``tau_p`` (position; 0: raw detections)
    and ``tau_v`` (velocity), so sparse detections are trusted more than dense ones.
    Tracks (first ``n_live`` entries): last position, time, velocity (px/µs), id, observation count.
    Returns ``(n_live, next_id)``. The track arrays must hold ``n_live + len(kx)`` entries.
    """
    nk = kx.shape[0]
    t_now = kt[0]
    for k in range(nk):
        if kt[k] < t_now:
            t_now = kt[k]
    # 1. expire tracks whose last detection is older than the window
    j = 0
    while j < n_live:
        if t_now - tt[j] > window:
            n_live -= 1
            tx[j] = tx[n_live]; ty[j] = ty[n_live]; tt[j] = tt[n_live]
            tvx[j] = tvx[n_live]; tvy[j] = tvy[n_live]; tid[j] = tid[n_live]; tn[j] = tn[n_live]
        else:
            j += 1
    # 2. hash the (predicted) track positions into a grid of cell size = radius
    px = np.empty(n_live)
    py = np.empty(n_live)
    head[:] = -1
    for j in range(n_live):
        dt = t_now - tt[j]
        px[j] = tx[j] + (tvx[j] * dt if predict else 0.0)
        py[j] = ty[j] + (tvy[j] * dt if predict else 0.0)
        key = _cell_key(np.int64(np.floor(px[j] / radius)), np.int64(np.floor(py[j] / radius)))
        nxt[j] = head[key]
        head[key] = j
    # 3. nearest gated track per keypoint (3x3 cells around it) and the number of gated pairs
    best_j = np.full(nk, -1, np.int64)
    pk = np.empty(0, np.int64)
    pj = np.empty(0, np.int64)
    pd = np.empty(0)
    npair = _candidates(kx, ky, kt, px, py, tt, head, nxt, radius, window, best_j, False, pk, pj, pd)
    # 4. assignment: each keypoint takes its nearest track; one-to-one resolves shared tracks
    #    closest pair first (if no track is anyone else's nearest, that is already the result)
    match = best_j
    if one_to_one:
        claims = np.zeros(n_live, np.int64)
        shared = False
        for k in range(nk):
            if best_j[k] >= 0:
                claims[best_j[k]] += 1
                shared = shared or claims[best_j[k]] > 1
        if shared:
            pk = np.empty(npair, np.int64)
            pj = np.empty(npair, np.int64)
            pd = np.empty(npair)
            _candidates(kx, ky, kt, px, py, tt, head, nxt, radius, window, best_j, True, pk, pj, pd)
            match = _closest_first(pk, pj, pd, nk, n_live)
    # 5. update matched tracks (the closest keypoint updates the state), birth the others
    upd_d = np.full(n_live, np.inf)
    upd_k = np.full(n_live, -1, np.int64)
    for k in range(nk):
        j = match[k]
        if j >= 0:
            out_id[k] = tid[j]
            d2 = (kx[k] - px[j]) ** 2 + (ky[k] - py[j]) ** 2
            if d2 < upd_d[j]:
                upd_d[j] = d2
                upd_k[j] = k
    for j in range(n_live):
        k = upd_k[j]
        if k < 0:
            continue
        dt = float(kt[k] - tt[j])
        if tn[j] == 1:  # second observation: velocity from the two, position as detected
            tvx[j] = (kx[k] - tx[j]) / dt; tvy[j] = (ky[k] - ty[j]) / dt
            tx[j] = kx[k]; ty[j] = ky[k]
        else:  # alpha-beta update around the constant-velocity prediction
            gain_p = 1.0 - np.exp(-dt / tau_p) if tau_p > 0 else 1.0
            gain_v = 1.0 - np.exp(-dt / tau_v) if tau_v > 0 else 1.0
            rx = kx[k] - (tx[j] + tvx[j] * dt)
            ry = ky[k] - (ty[j] + tvy[j] * dt)
            tx[j] += tvx[j] * dt + gain_p * rx; ty[j] += tvy[j] * dt + gain_p * ry
            tvx[j] += gain_v * rx / dt; tvy[j] += gain_v * ry / dt
        if not kraw[k]:
            out_x[k] = tx[j]; out_y[k] = ty[j]
        tt[j] = kt[k]; tn[j] += 1
    for k in range(nk):
        if match[k] >= 0:
            continue
        if ks[k] < kb[k]:
            out_id[k] = -1
            continue
        tx[n_live] = kx[k]; ty[n_live] = ky[k]; tt[n_live] = kt[k]
        tvx[n_live] = 0.0; tvy[n_live] = 0.0; tid[n_live] = next_id; tn[n_live] = 1
        out_id[k] = next_id
        next_id += 1
        n_live += 1
    return n_live, next_id


@numba.njit(cache=True, nogil=True)
def _track_batches(kx, ky, kt, ks, kb, kraw, out_id, out_x, out_y, starts, ends, b, tx, ty, tt, tvx, tvy, tid, tn,
                   n_live, next_id, radius, window, one_to_one, predict, tau_p, tau_v,
                   head, nxt):  # pragma: no cover
    """Run :func:`_track_batch` over batches ``b, b+1, ...`` while the track arrays have room.

    Returns ``(next batch, n_live, next_id)``; the caller grows the arrays and calls again.
    """
    cap = tx.shape[0]
    while b < starts.shape[0]:
        lo = starts[b]
        hi = ends[b]
        if n_live + (hi - lo) > cap:
            break
        n_live, next_id = _track_batch(kx[lo:hi], ky[lo:hi], kt[lo:hi], ks[lo:hi], kb[lo:hi], kraw[lo:hi],
                                       out_id[lo:hi], out_x[lo:hi], out_y[lo:hi], tx, ty, tt, tvx, tvy, tid, tn, n_live,
                                       next_id, radius, window, one_to_one, predict, tau_p, tau_v,
                                       head, nxt)
        b += 1
    return b, n_live, next_id


@numba.njit(cache=True, nogil=True)
def _local_polynomial(t, x, y, starts, sigma, degree):  # pragma: no cover - compiled
    """Gaussian-weighted local polynomial fits at every row of tracks stored one after another.

    ``t, x, y``: rows sorted by track then time; ``starts``: first row of each track. Returns the
    fitted ``(x, y)``. Hand-written: no library offers a windowed, irregularly sampled, per-group
    polynomial smoother (scipy's Savitzky-Golay needs equal spacing), and a dense fit per row is
    O(n²) for the hour-long tracks of a real recording.
    """
    n = t.shape[0]
    ox = x.copy()
    oy = y.copy()
    reach = 3.0 * sigma
    ends = np.empty_like(starts)
    ends[:-1] = starts[1:]
    ends[-1] = n
    A = np.empty((3, 3))
    bx = np.empty(3)
    by = np.empty(3)
    for g in range(starts.shape[0]):
        lo = starts[g]
        hi = ends[g]
        a = lo
        b = lo
        for i in range(lo, hi):
            while t[i] - t[a] > reach:
                a += 1
            while b < hi and t[b] - t[i] <= reach:
                b += 1
            m = np.zeros(5)
            mx = np.zeros(3)
            my = np.zeros(3)
            for j in range(a, b):
                d = (t[j] - t[i]) / sigma
                w = np.exp(-0.5 * d * d)
                p = w
                for k in range(5):
                    m[k] += p
                    if k < 3:
                        mx[k] += p * (x[j] - x[i])
                        my[k] += p * (y[j] - y[i])
                    p *= d
            for deg in range(degree, -1, -1):  # the highest degree the rows in reach support
                size = deg + 1
                for r in range(size):
                    for c in range(size):
                        A[r, c] = m[r + c]
                    bx[r] = mx[r]
                    by[r] = my[r]
                ok = True
                for c in range(size):  # Gaussian elimination with partial pivoting
                    piv = c
                    for r in range(c + 1, size):
                        if abs(A[r, c]) > abs(A[piv, c]):
                            piv = r
                    if abs(A[piv, c]) <= 1e-9 * m[0]:
                        ok = False
                        break
                    if piv != c:
                        for k in range(size):
                            A[c, k], A[piv, k] = A[piv, k], A[c, k]
                        bx[c], bx[piv] = bx[piv], bx[c]
                        by[c], by[piv] = by[piv], by[c]
                    for r in range(c + 1, size):
                        f = A[r, c] / A[c, c]
                        for k in range(c, size):
                            A[r, k] -= f * A[c, k]
                        bx[r] -= f * bx[c]
                        by[r] -= f * by[c]
                if not ok:
                    continue
                for r in range(size - 1, -1, -1):  # back substitution; the constant term is the fit at t[i]
                    for k in range(r + 1, size):
                        bx[r] -= A[r, k] * bx[k]
                        by[r] -= A[r, k] * by[k]
                    bx[r] /= A[r, r]
                    by[r] /= A[r, r]
                ox[i] = x[i] + bx[0]
                oy[i] = y[i] + by[0]
                break
    return ox, oy


# --------------------------------------------------------------------------- the tracker
_MODE_DEFAULTS = {
    "paper": dict(radius_px=4.0, window_us=12_000, one_to_one=False, predict=False, keep_score=0.0,
                  birth_score=0.0, smoothing_us=0.0),
    "release": dict(radius_px=5.0, window_us=25_091, one_to_one=False, predict=False, keep_score=0.0,
                    birth_score=0.0, smoothing_us=0.0),
    "fedetr": dict(radius_px=3.0, window_us=60_000, one_to_one=True, predict=True, keep_score=0.0,
                   birth_score=0.0, smoothing_us=8_000.0),
}


class Tracker:
    """Streaming keypoint tracker; feed batches with :meth:`update`, collect rows.

    Args:
        mode: ``"fedetr"`` (default), ``"paper"`` or ``"release"`` (see the module docstring).
        radius_px: gating distance (px) between a keypoint and a track's (predicted) position.
        window_us: a track is continued only by keypoints at most this many µs after its last
            detection; ``"release"`` uses it as ``time_tolerance`` (the first frame interval).
        one_to_one: each track takes at most one keypoint per batch (closest pairs first).
        predict: match against positions extrapolated with the track's smoothed velocity.
        keep_score: keypoints scoring below this are ignored.
        birth_score: unmatched keypoints scoring below this do not start tracks (they may only
            continue one); must be >= ``keep_score``.
        smoothing_us: time constant (µs) of the emitted position's alpha-beta filter: detection
            noise is averaged along the predicted motion over about this long; 0 emits the raw
            detections. The gain of a detection ``dt`` after the last is ``1 - exp(-dt / tau)``.
        velocity_smoothing_us: time constant (µs) of the velocity estimate used for prediction.

    ``"release"`` accepts only ``radius_px`` and ``window_us``.
    """

    def __init__(self, mode: str = "fedetr", *, radius_px: float | None = None, window_us: int | None = None,
                 one_to_one: bool | None = None, predict: bool | None = None, keep_score: float | None = None,
                 birth_score: float | None = None, smoothing_us: float | None = None,
                 velocity_smoothing_us: float = 20_000.0):
        if mode not in MODES:
            raise ConfigError(f"unknown tracker mode {mode!r}; choose one of {', '.join(MODES)}")
        given = dict(radius_px=radius_px, window_us=window_us, one_to_one=one_to_one, predict=predict,
                     keep_score=keep_score, birth_score=birth_score, smoothing_us=smoothing_us)
        if mode == "release":
            extra = [k for k in ("one_to_one", "predict", "keep_score", "birth_score", "smoothing_us")
                     if given[k] is not None]
            if extra:
                raise ConfigError(f"the release tracker has no option {', '.join(extra)}")
        cfg = {k: (v if given[k] is None else given[k]) for k, v in _MODE_DEFAULTS[mode].items()}
        if cfg["radius_px"] <= 0 or cfg["window_us"] <= 0:
            raise ConfigError("tracker radius_px and window_us must be positive")
        if cfg["smoothing_us"] < 0 or velocity_smoothing_us < 0:
            raise ConfigError("smoothing time constants must be >= 0")
        if cfg["birth_score"] < cfg["keep_score"]:
            raise ConfigError("birth_score must be >= keep_score")
        self.mode = mode
        self.config = dict(cfg, mode=mode)
        self.radius_px = float(cfg["radius_px"])
        self.window_us = int(cfg["window_us"])
        self.one_to_one = bool(cfg["one_to_one"])
        self.predict = bool(cfg["predict"])
        self.keep_score = float(cfg["keep_score"])
        self.birth_score = float(cfg["birth_score"])
        self.smoothing_us = float(cfg["smoothing_us"])
        self.velocity_smoothing_us = float(velocity_smoothing_us)
        self.next_id = 0
        self._last_t = np.iinfo(np.int64).min
        self._n_live = 0
        self._alloc(256)
        self._store = np.empty(0, TRACK_DTYPE)  # release mode: x, y, t (last detection), id

    def _alloc(self, capacity: int) -> None:
        old = getattr(self, "_state", None)
        st = [np.zeros(capacity), np.zeros(capacity), np.zeros(capacity, np.int64), np.zeros(capacity),
              np.zeros(capacity), np.zeros(capacity, np.int64), np.zeros(capacity, np.int64)]
        if old is not None:
            for a, b in zip(st, old):
                a[: self._n_live] = b[: self._n_live]
        self._state = st
        self._nxt = np.empty(capacity, np.int64)
        self._head = np.empty(1 << _HASH_BITS, np.int64)

    def update(self, x, y, t, score=None, birth_score=None, window_us=None, raw=None) -> np.ndarray:
        """Feed keypoints (``[K]`` columns: px, px, µs, optional score); returns new track rows.

        ``birth_score``: optional ``[K]`` score each keypoint needs to start a track, in place of the
        tracker's ``birth_score`` (``paper``/``fedetr``; e.g. lower for keypoints that a frame corner
        confirms). ``window_us``: optional memory (µs) for this update in place of the tracker's
        ``window_us`` (``paper``/``fedetr``): tracks whose last detection is older when a batch
        arrives end, the others may continue. ``raw``: optional ``[K]`` bool, True where a keypoint's row
        is where it was detected, not the track's filtered position (``fedetr``; the track's state, which
        predicts where it goes next, is filtered all the same). Keypoints are grouped into batches of equal time
        stamp, processed in time order; a time before the last one of an earlier update raises
        :class:`FedetrError`. Returns a
        :data:`TRACK_DTYPE` array: for ``paper``/``fedetr`` one row per kept keypoint (at its
        filtered position, its own time); for ``release`` every stored corner after each batch,
        stamped with the batch time. An update without keypoints (or none scoring ``keep_score``)
        changes nothing and emits nothing.
        """
        x = np.ascontiguousarray(x, dtype=np.float64)
        y = np.ascontiguousarray(y, dtype=np.float64)
        t = np.ascontiguousarray(t, dtype=np.int64)
        s = np.ones(len(x)) if score is None else np.ascontiguousarray(score, dtype=np.float64)
        births = np.asarray(self.birth_score if birth_score is None else birth_score, dtype=np.float64)
        births = np.full(len(x), float(births)) if births.ndim == 0 else np.ascontiguousarray(births)
        raws = np.zeros(len(x), dtype=bool) if raw is None else np.ascontiguousarray(raw, dtype=bool)
        if not (len(x) == len(y) == len(t) == len(s) == len(births) == len(raws)):
            raise FedetrError("keypoint columns x, y, t, score, birth_score, raw differ in length")
        if (birth_score is not None or window_us is not None or raw is not None) and self.mode == "release":
            raise ConfigError("the release tracker takes no birth score, window or raw rows per update")
        window = self.window_us if window_us is None else int(window_us)
        if window <= 0:
            raise ConfigError(f"tracker window_us must be positive, got {window_us}")
        if not len(x):
            return np.empty(0, TRACK_DTYPE)
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise FedetrError("keypoint coordinates must be finite")
        if np.any(np.diff(t) < 0):
            order = np.argsort(t, kind="stable")
            x, y, t, s, births, raws = x[order], y[order], t[order], s[order], births[order], raws[order]
        if t[0] < self._last_t:
            raise FedetrError(f"keypoint time {t[0]} µs is before the previous update's {self._last_t} µs")
        self._last_t = int(t[-1])
        if self.mode == "release":
            return self._update_release(x, y, t)
        keep = s >= self.keep_score
        if not keep.any():  # an empty batch would reach the compiled core without a time stamp
            return np.empty(0, TRACK_DTYPE)
        x, y, t, s, births, raws = x[keep], y[keep], t[keep], s[keep], births[keep], raws[keep]
        bounds = np.flatnonzero(np.diff(t)) + 1
        starts = np.concatenate(([0], bounds))
        ends = np.concatenate((bounds, [len(t)]))
        ids = np.empty(len(t), np.int64)
        ox, oy = x.copy(), y.copy()
        b = 0
        while b < len(starts):
            need = self._n_live + int(ends[b] - starts[b])
            if need > len(self._state[0]):
                self._alloc(2 * need)
            b, self._n_live, self.next_id = _track_batches(
                x, y, t, s, births, raws, ids, ox, oy, starts, ends, b, *self._state, self._n_live, self.next_id,
                self.radius_px, window, self.one_to_one, self.predict,
                self.smoothing_us, self.velocity_smoothing_us, self._head, self._nxt)
        ok = ids >= 0
        rows = np.empty(int(ok.sum()), TRACK_DTYPE)
        rows["x"], rows["y"], rows["t"], rows["id"] = ox[ok], oy[ok], t[ok], ids[ok]
        return rows

    def live(self, t_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ids [L], x [L], y [L])`` of the tracks a keypoint at ``t_us`` (µs) could still continue (last
        detection at most ``window_us`` before), at their positions predicted for ``t_us`` (px).

        ``fedetr`` / ``paper`` modes (as :meth:`carry`)."""
        if self.mode == "release":
            raise ConfigError("the release tracker has no track state to carry")
        tx, ty, tt, tvx, tvy, tid, _ = (a[: self._n_live] for a in self._state)
        alive = int(t_us) - tt <= self.window_us
        dt = (int(t_us) - tt[alive]) if self.predict else 0
        return tid[alive].copy(), tx[alive] + tvx[alive] * dt, ty[alive] + tvy[alive] * dt

    def carry(self, ids, x, y, t_us: int) -> np.ndarray:
        """Move the tracks ``ids`` ``[K]`` to ``(x, y)`` ``[K]`` px at ``t_us`` (µs), as if detected there with
        a raw row, and end every other track; returns their rows (``fedetr``/``paper``).

        For motion measured by other means than detections, e.g. Lucas-Kanade flow between event surfaces
        where the frame is blank (:mod:`fedetr.baselines.fedetr`): the velocity follows as for a detection
        (``velocity_smoothing_us``), the position is taken as it is. ``t_us`` may not precede the last update,
        and ``ids`` names each track at most once, from those :meth:`live` gave at an earlier time.
        """
        if self.mode == "release":
            raise ConfigError("the release tracker has no track state to carry")
        ids = np.asarray(ids, dtype=np.int64)
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if not len(ids) == len(x) == len(y):
            raise FedetrError("carried track columns ids, x, y differ in length")
        if not (np.isfinite(x).all() and np.isfinite(y).all()):
            raise FedetrError("carried track positions must be finite")
        if int(t_us) < self._last_t:
            raise FedetrError(f"carry time {t_us} µs is before the previous update's {self._last_t} µs")
        n = self._n_live
        tx, ty, tt, tvx, tvy, tid, tn = self._state
        slot = {int(i): j for j, i in enumerate(tid[:n])}
        if len(set(ids.tolist())) != len(ids) or any(int(i) not in slot for i in ids):
            raise FedetrError("carry() takes each track the tracker holds at most once")
        j = np.array([slot[int(i)] for i in ids], dtype=np.int64)
        dt = (int(t_us) - tt[j]).astype(np.float64)
        moving = dt > 0
        tau = self.velocity_smoothing_us
        gain = np.where(tn[j] == 1, 1.0, 1.0 - np.exp(-dt / tau) if tau > 0 else 1.0)  # 2nd observation: measured
        for v, p, new in ((tvx, tx, x), (tvy, ty, y)):
            measured = np.divide(new - p[j], dt, out=np.zeros(len(j)), where=moving)
            v[j] = np.where(moving, v[j] + gain * (measured - v[j]), v[j])
        state = (x, y, np.full(len(j), int(t_us)), tvx[j], tvy[j], tid[j], tn[j] + moving)  # fancy indexing: copies
        for a, value in zip(self._state, state):
            a[: len(j)] = value
        self._n_live = len(ids)
        self._last_t = int(t_us)
        rows = np.empty(len(ids), TRACK_DTYPE)
        rows["x"], rows["y"], rows["t"], rows["id"] = x, y, int(t_us), ids
        return rows

    def _update_release(self, x, y, t) -> np.ndarray:
        """openeb ``CornerTracker.update`` + ``save_nn_corners`` for each batch (spec (f), steps 1-5)."""
        from scipy.spatial import cKDTree

        out = []
        bounds = np.flatnonzero(np.diff(t)) + 1
        for bx, by, bt in zip(np.split(x, bounds), np.split(y, bounds), np.split(t, bounds)):
            store = self._store
            store = store[bt.min() - store["t"] <= self.window_us]  # 1. drop expired corners
            new = np.empty(len(bx), TRACK_DTYPE)
            new["x"], new["y"], new["t"] = bx, by, bt
            if not len(store):  # 2. no stored corner: all fresh ids
                new["id"] = self.next_id + np.arange(len(new))
                self.next_id += len(new)
                self._store = new
            else:  # 3. nearest stored corner, not one-to-one
                dist, nn = cKDTree(np.column_stack((store["x"], store["y"]))).query(np.column_stack((bx, by)))
                matched = (dist <= self.radius_px) & (bt - store["t"][nn] <= self.window_us)
                new["id"][matched] = store["id"][nn[matched]]
                n_new = int((~matched).sum())
                new["id"][~matched] = self.next_id + np.arange(n_new)
                self.next_id += n_new
                # 4. keep the stored corners that were the nearest of an unmatched keypoint
                self._store = np.concatenate((store[nn[~matched]], new[matched], new[~matched]))
            rows = self._store.copy()  # 5. every stored corner, stamped with the batch time
            rows["t"] = bt[0]
            out.append(rows)
        return concat_rows(out)

    def run(self, batches: Iterable) -> Tracks:
        """Feed an iterable of keypoint batches (structured arrays with ``x, y, t`` [, ``score``])."""
        chunks = [self.update(b["x"], b["y"], b["t"], b["score"] if "score" in b.dtype.names else None)
                  for b in batches]
        return Tracks(concat_rows(chunks), metadata={"tracker": dict(self.config)})


def undistort_points(x, y, camera_matrix: np.ndarray, distortion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(x, y)`` ``[N]`` sensor pixels of a lens with OpenCV ``distortion`` coefficients → the
    pixels of the undistorted image with the same ``camera_matrix`` ``[3, 3]`` (``cv2.undistortPointsIter``)."""
    import cv2

    pts = np.column_stack([np.asarray(x, np.float64), np.asarray(y, np.float64)]).reshape(-1, 1, 2)
    if not len(pts):
        return np.empty(0), np.empty(0)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)  # the default 5 steps miss by
    # 0.5 px at an EC sensor's corners; OpenCV 4 takes the criteria in undistortPointsIter, OpenCV 5 in undistortPoints
    undistort = getattr(cv2, "undistortPointsIter", cv2.undistortPoints)
    out = undistort(pts, camera_matrix, distortion, R=None, P=camera_matrix, criteria=criteria).reshape(-1, 2)
    return out[:, 0], out[:, 1]


def distort_points(x, y, camera_matrix: np.ndarray, distortion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`undistort_points`: undistorted pixels → sensor pixels (``cv2.projectPoints``)."""
    import cv2

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if not len(x):
        return np.empty(0), np.empty(0)
    k_inv = np.linalg.inv(camera_matrix)
    rays = np.column_stack([x, y, np.ones(len(x))]) @ k_inv.T
    out, _ = cv2.projectPoints(rays.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), camera_matrix, distortion)
    return out[:, 0, 0], out[:, 0, 1]


def undistort_tracks(tracks: Tracks, camera_matrix: np.ndarray, distortion: np.ndarray,
                     inverse: bool = False) -> Tracks:
    """A copy of ``tracks`` in the pixels of the undistorted image (:func:`undistort_points`; the EC/EDS
    ground truth is given there); ``inverse``: from there back to the sensor's (:func:`distort_points`)."""
    rows = tracks.rows.copy()
    move = distort_points if inverse else undistort_points
    rows["x"], rows["y"] = move(rows["x"], rows["y"], camera_matrix, distortion)
    meta = dict(tracks.metadata)
    if inverse:
        meta.pop("undistorted", None)
    else:
        meta["undistorted"] = {"camera_matrix": np.asarray(camera_matrix).tolist(),
                               "distortion": np.asarray(distortion).tolist()}
    return Tracks(rows, tracks.sensor_size, meta)


FOLLOW_RADIUS_PX = 12.0
""":func:`follow_points`: how far (px) a track may pass from a query point to carry it: the nearest
one does, so a point beside a corner takes that corner's track, and one that a detector's keypoints
miss (a frame's KLT feature on an edge) a neighbouring corner's motion."""
CHAIN_RADIUS_PX = 5.0
""":func:`follow_points`: how far (px) from where the carrying track ended the next one may start (the
same corner re-found; the release tracker's distance tolerance)."""
FOLLOW_WINDOW_US = 60_000
""":func:`follow_points`: how long (µs) before or after a point's time a track's row may be, and how
long after the followed track's end the next one may start (the fedetr tracker's memory)."""


def query_points(points: Tracks) -> np.ndarray:
    """The first row of each id of ``points`` (a track file; ground-truth tracks give their start): ``[P]``
    :data:`TRACK_DTYPE` rows, by id."""
    r = points.rows[np.lexsort((points.rows["t"], points.rows["id"]))]
    return r[np.r_[True, r["id"][1:] != r["id"][:-1]]] if len(r) else r


def follow_points(tracks: Tracks, points: Tracks, *, radius_px: float = FOLLOW_RADIUS_PX,
                  chain_radius_px: float = CHAIN_RADIUS_PX, window_us: int = FOLLOW_WINDOW_US) -> Tracks:
    """Tracks of given query points made from any method's ``tracks``: each point moves as the track beside it.

    Each query point (the first row of each id of ``points``: position px, time µs) takes the track
    whose row nearest in time to the point's, within ``window_us``, lies nearest to it, within
    ``radius_px``, and moves by that track's displacement since that row: ``p(t) = p0 + q(t) - q(ta)``.
    Where the followed track ends, the track that starts within ``window_us`` after the end and
    ``chain_radius_px`` of its last position, nearest to it, takes over with the same offset (a
    detector re-finds a corner under a new id after missing it). A detector's keypoint need not sit exactly
    on a ground-truth point (a frame's KLT feature), so the point keeps its own position and takes
    only the motion.

    Returns:
        :class:`Tracks` with the query points' ids: a row at each point itself, then one per row
        of the tracks it follows after that row's time. A point no track passes near has its first
        row only.
    """
    if not radius_px > 0 or not chain_radius_px > 0 or not window_us > 0:
        raise ConfigError(f"follow_points needs radius_px > 0, chain_radius_px > 0 and window_us > 0, got "
                          f"{radius_px!r}, {chain_radius_px!r} and {window_us!r}")
    seeds = query_points(points)
    r = tracks.rows[np.lexsort((tracks.rows["t"], tracks.rows["id"]))]
    starts = np.flatnonzero(np.r_[True, r["id"][1:] != r["id"][:-1]]) if len(r) else np.zeros(0, np.int64)
    ends = np.r_[starts[1:], len(r)].astype(np.int64)
    first_t, last_t = r["t"][starts], r["t"][ends - 1]
    out = [seeds.copy()]
    for seed in seeds:
        near = np.flatnonzero((first_t <= seed["t"] + window_us) & (last_t >= seed["t"] - window_us))
        best, best_d, anchor = -1, np.inf, -1
        for k in near:  # the row of track k nearest in time to the point
            rows = r[starts[k]:ends[k]]
            i = int(np.abs(rows["t"] - seed["t"]).argmin())
            d = float(np.hypot(rows["x"][i] - seed["x"], rows["y"][i] - seed["y"]))
            if abs(int(rows["t"][i]) - int(seed["t"])) <= window_us and d <= radius_px and d < best_d:
                best, best_d, anchor = k, d, starts[k] + i
        if best < 0:
            continue
        dx, dy = seed["x"] - r["x"][anchor], seed["y"] - r["y"][anchor]
        used, k, lo = {best}, best, anchor
        while True:
            rows = r[lo:ends[k]]
            rows = rows[rows["t"] > seed["t"]]
            moved = rows.copy()
            moved["x"] += dx
            moved["y"] += dy
            moved["id"] = seed["id"]
            out.append(moved)
            end_t, end_x, end_y = last_t[k], r["x"][ends[k] - 1], r["y"][ends[k] - 1]
            gap = (first_t > end_t) & (first_t <= end_t + window_us)
            d = np.where(gap, np.hypot(r["x"][starts] - end_x, r["y"][starts] - end_y), np.inf)
            d[list(used)] = np.inf
            k = int(np.argmin(d)) if len(d) else -1
            if k < 0 or d[k] > chain_radius_px:
                break
            used.add(k)
            lo = starts[k]
    meta = dict(tracks.metadata, query_points={"source": points.metadata.get("source"), "points": int(len(seeds)),
                                               "radius_px": float(radius_px), "chain_radius_px": float(chain_radius_px),
                                               "window_us": int(window_us)})
    return Tracks(concat_rows(out), tracks.sensor_size, meta)


def track_keypoints(keypoints: np.ndarray, mode: str = "fedetr", **options) -> Tracks:
    """Track a whole keypoint table at once (structured ``[K]`` array with ``x, y, t`` [, ``score``]).

    Equivalent to one :class:`Tracker` fed every batch in time order; ``options`` go to it.
    """
    names = keypoints.dtype.names or ()
    missing = [n for n in ("x", "y", "t") if n not in names]
    if missing:
        raise FedetrError(f"keypoints lack the field(s) {', '.join(missing)}")
    return Tracker(mode, **options).run([keypoints])
