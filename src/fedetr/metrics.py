"""Track metrics: the released δt-homography protocol, ground-truth errors, and EC/EDS feature age.

Three families (definitions in spec/evaluation.md):

* :func:`homography_metrics` — the FE-DeTr / Metavision protocol without ground truth: chained
  windows ``w`` µs wide, ``δt`` apart; per pair of windows, the last record of every id seen in
  both gives correspondences (integer pixels); with ``>= min_matches`` of them OpenCV RANSAC
  (5 px) fits a homography, and the pair's error is the mean reprojection distance over **all**
  correspondences. RPE = mean over successful pairs, RFM = failed / all pairs, both pooled over
  sequences; Track Time = mean life (s) of the 100 ids with the most records, averaged over
  sequences. Pairs in which the points did not move are counted, so a tracker that never moves
  is flagged ``degenerate`` (it would score RPE 0).
* :func:`gt_metrics` — against the true homography of a synthetic recording: for every record of
  a track and its record ``δt`` later, ``‖π(H_gt(t→t')·p_t) − p_t'‖``; shares within τ px, median,
  tracks longer than 0.1 s, and feature age against ground-truth tracks made from the homography.
* :func:`ec_feature_age` / :func:`ec_benchmark` — the EC/EDS protocol of deep_ev_tracker on
  ``id t x y`` files: feature age (FA) and expected feature age (EFA) over τ = 1..31 px.

Times are µs unless a name ends in ``_s``; coordinates are pixels.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Sequence

import numpy as np

from fedetr.errors import FedetrError
from fedetr.recording import Homographies
from fedetr.track import Tracks, concat_rows

DEFAULT_INTERVAL_US = 25_091
"""The release's ``--time_interval`` for the normal sequences (25,000 for its Blur sequences)."""
DEFAULT_MULTIPLIERS = (1, 2, 4, 6, 8)
EC_THRESHOLDS_PX = tuple(range(1, 32))
"""τ = 1..31 px of the EC/EDS feature-age protocol."""


def release_window_us(interval_us: int) -> int:
    """The release's pairing window: ``int(interval / 10)``, except 10,000 µs for ``interval = 25,000``."""
    return 10_000 if int(interval_us) == 25_000 else int(interval_us / 10)


def delta_ts_us(interval_us: int = DEFAULT_INTERVAL_US, multipliers: Sequence[float] = DEFAULT_MULTIPLIERS) -> list[int]:
    """``δt = interval × m`` for each multiplier, in µs (25,091 → 25,091 / 50,182 / ... / 200,728)."""
    return [int(interval_us * m) for m in multipliers]


# --------------------------------------------------------------------------- the released protocol
@dataclass
class HomographyMetrics:
    """Pooled δt-homography metrics of one or more track files (dict keys: δt in µs).

    Attributes:
        rpe_px: mean reprojection error over successful pairs (NaN when none succeeded).
        rfm: ratio of failed matches (pairs with < ``min_matches`` ids or no homography).
        matched_features: mean number of correspondences per pair (failed pairs count 0).
        n_pairs: number of window pairs.
        static_fraction: share of successful pairs whose median displacement is below
            ``min_motion_px`` (points that did not move).
        track_time_s: mean over files of the mean life of the top ids by record count.
        degenerate: more than half of the successful pairs at the largest δt are static: RPE and
            Track Time say nothing about accuracy then.
        settings: every parameter used.
    """

    rpe_px: dict[int, float]
    rfm: dict[int, float]
    matched_features: dict[int, float]
    n_pairs: dict[int, int]
    static_fraction: dict[int, float]
    track_time_s: float
    degenerate: bool
    settings: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready: per-δt objects keyed by the δt in µs as strings; NaN becomes None."""
        def clean(v):
            return None if isinstance(v, float) and not np.isfinite(v) else v
        out = {}
        for k, v in asdict(self).items():
            out[k] = {str(d): clean(x) for d, x in v.items()} if isinstance(v, dict) and k != "settings" else clean(v)
        return out


def _last_per_id(ids: np.ndarray, x: np.ndarray, y: np.ndarray):
    """The last record of each id: ``(unique ids, x, y)``."""
    uniq, first_rev = np.unique(ids[::-1], return_index=True)
    idx = len(ids) - 1 - first_rev
    return uniq, x[idx], y[idx]


def evaluate_pair(src: np.ndarray, dst: np.ndarray, *, min_matches: int = 6, ransac_px: float = 5.0):
    """One window pair: ``src``, ``dst`` ``[N, 2]`` correspondences → ``(N, error px)``, or ``(0, -1.0)``.

    The error is the mean distance between ``π(H·src)`` and ``dst`` over all ``N`` points, with H
    fitted by ``cv2.findHomography(src, dst, cv2.RANSAC, ransac_px)``.
    """
    import cv2

    n = len(src)
    if n < min_matches:
        return 0, -1.0
    src32 = np.ascontiguousarray(src, np.float32).reshape(-1, 1, 2)
    dst32 = np.ascontiguousarray(dst, np.float32).reshape(-1, 1, 2)
    H, _ = cv2.findHomography(src32, dst32, cv2.RANSAC, float(ransac_px))
    if H is None or H.shape != (3, 3):
        return 0, -1.0
    proj = cv2.perspectiveTransform(src32.astype(np.float64), H).reshape(-1, 2)
    return n, float(np.linalg.norm(proj - np.asarray(dst, np.float64).reshape(-1, 2), axis=1).mean())


def _file_pairs(rows: np.ndarray, delta_t: int, window: int, *, min_matches: int, ransac_px: float,
                min_motion_px: float, integer_coords: bool):
    """All chained pairs of one file for one δt: list of ``(N, err, static)``."""
    if not len(rows):
        return []
    t = rows["t"]
    x = np.trunc(rows["x"]) if integer_coords else rows["x"]
    y = np.trunc(rows["y"]) if integer_coords else rows["y"]
    s = int(t[0])
    t_last = int(t[-1])
    if t_last < s + window:
        return []
    n_pairs = (t_last - s - window) // delta_t + 1
    starts = s + delta_t * np.arange(n_pairs + 1)
    lo = np.searchsorted(t, starts, "left")
    hi = np.searchsorted(t, starts + window, "left")
    out = []
    prev = _last_per_id(rows["id"][lo[0]:hi[0]], x[lo[0]:hi[0]], y[lo[0]:hi[0]])
    for k in range(1, n_pairs + 1):
        cur = _last_per_id(rows["id"][lo[k]:hi[k]], x[lo[k]:hi[k]], y[lo[k]:hi[k]])
        common, ia, ib = np.intersect1d(prev[0], cur[0], assume_unique=True, return_indices=True)
        src = np.column_stack((prev[1][ia], prev[2][ia]))
        dst = np.column_stack((cur[1][ib], cur[2][ib]))
        n, err = evaluate_pair(src, dst, min_matches=min_matches, ransac_px=ransac_px)
        static = bool(n) and float(np.median(np.linalg.norm(dst - src, axis=1))) < min_motion_px
        out.append((n, err, static))
        prev = cur
    return out


def track_time_s(tracks: Tracks, top: int = 100) -> float:
    """Mean ``t_last − t_first`` (s) of the ``top`` ids with the most records (all ids if fewer).

    The release needs >= 100 ids (``np.argpartition`` fails otherwise); using all ids when there
    are fewer is our extension. Returns NaN for an empty file.
    """
    if not len(tracks):
        return float("nan")
    ids, inv, counts = np.unique(tracks.rows["id"], return_inverse=True, return_counts=True)
    _, life = tracks.lifetimes_us()
    pick = np.argpartition(counts, -top)[-top:] if len(ids) > top else np.arange(len(ids))
    return float(life[pick].mean() * 1e-6)


def homography_metrics(files: Sequence[Tracks] | Tracks, *, interval_us: int = DEFAULT_INTERVAL_US,
                       multipliers: Sequence[float] = DEFAULT_MULTIPLIERS, window_us: int | None = None,
                       min_matches: int = 6, ransac_px: float = 5.0, integer_coords: bool = True,
                       skip_records: int = 2, top_tracks: int = 100, min_motion_px: float = 0.5) -> HomographyMetrics:
    """δt-homography RPE, RFM and Track Time of one or more track files, pooled as the release does.

    Args:
        files: one :class:`Tracks` per sequence.
        interval_us: frame interval ``I``; δt = ``I × multipliers``.
        window_us: pairing window; default :func:`release_window_us` (``I/10``).
        min_matches: fewer common ids than this make a failed pair.
        ransac_px: RANSAC inlier threshold of ``cv2.findHomography``.
        integer_coords: truncate coordinates to integers first, like the release's ``u16`` cast.
        skip_records: leading records ignored; the release loses 2 of its header-less CSV (the
            "header" line and ``seek_event(1)``).
        top_tracks: ids (by record count) averaged for Track Time.
        min_motion_px: a successful pair with a smaller median displacement counts as static.
    """
    if isinstance(files, Tracks):
        files = [files]
    window = release_window_us(interval_us) if window_us is None else int(window_us)
    deltas = delta_ts_us(interval_us, multipliers)
    if window <= 0 or min(deltas) < window:
        raise FedetrError(f"pairing window {window} µs must be positive and no longer than the smallest δt")
    rows = [f.rows[skip_records:] for f in files]
    res = {d: [] for d in deltas}
    for r in rows:
        for d in deltas:
            res[d] += _file_pairs(r, d, window, min_matches=min_matches, ransac_px=ransac_px,
                                  min_motion_px=min_motion_px, integer_coords=integer_coords)
    rpe, rfm, matched, npairs, static = {}, {}, {}, {}, {}
    for d in deltas:
        a = np.array([(n, e, s) for n, e, s in res[d]], dtype=np.float64).reshape(-1, 3)
        ok = a[:, 0] != 0
        npairs[d] = int(len(a))
        rpe[d] = float(a[ok, 1].mean()) if ok.any() else float("nan")
        rfm[d] = float((~ok).mean()) if len(a) else float("nan")
        matched[d] = float(a[:, 0].mean()) if len(a) else float("nan")
        static[d] = float(a[ok, 2].mean()) if ok.any() else float("nan")
    times = [track_time_s(Tracks(r), top_tracks) for r in rows]
    times = [v for v in times if np.isfinite(v)]
    last = static[deltas[-1]]
    settings = dict(interval_us=int(interval_us), window_us=window, delta_t_us=deltas, min_matches=min_matches,
                    ransac_px=ransac_px, integer_coords=integer_coords, skip_records=skip_records,
                    top_tracks=top_tracks, min_motion_px=min_motion_px, n_files=len(rows))
    return HomographyMetrics(rpe, rfm, matched, npairs, static,
                             float(np.mean(times)) if times else float("nan"),
                             bool(np.isfinite(last) and last > 0.5), settings)


# --------------------------------------------------------------------------- feature age (EC/EDS)
def feature_age(t: np.ndarray, err: np.ndarray, thresholds: Sequence[float] = EC_THRESHOLDS_PX) -> np.ndarray:
    """Feature age of one track for each τ: ``[len(thresholds)]`` in [0, 1].

    ``t`` ``[n]`` GT sample times, ``err`` ``[n]`` errors (px) at them; ``err[0]`` (the initial
    point) is ignored. deep_ev_tracker's rule: with k* the first index of ``err[1:]`` above τ,
    the track ends at GT sample k*−1 (0 if k* <= 1), or at the last sample if none is; the age is
    ``(t[end] − t[0]) / (t[-1] − t[0])``. A track with one sample or no time span has age 0.
    """
    t = np.asarray(t, np.float64)
    e = np.asarray(err, np.float64)[1:]
    tau = np.asarray(thresholds, np.float64)
    if len(t) < 2 or t[-1] <= t[0]:
        return np.zeros(len(tau))
    above = e[None, :] > tau[:, None]
    k = np.where(above.any(axis=1), above.argmax(axis=1), -1)
    end = np.where(k < 0, len(t) - 1, np.where(k > 1, k - 1, 0))
    return (t[end] - t[0]) / (t[-1] - t[0])


def aggregate_feature_age(fa: np.ndarray, thresholds: Sequence[float] = EC_THRESHOLDS_PX) -> dict:
    """``fa`` ``[n_tracks, n_τ]`` → ``{"fa", "efa", "inlier_ratio", "fa_per_tau", "n_tracks"}``.

    FA(τ) = mean of the ages > 0, r(τ) = their share; FA = mean_τ FA(τ), EFA = mean_τ r(τ)·FA(τ).
    """
    fa = np.asarray(fa, np.float64).reshape(-1, len(thresholds))
    alive = fa > 0
    r = alive.mean(axis=0) if len(fa) else np.zeros(len(thresholds))
    with np.errstate(invalid="ignore", divide="ignore"):
        per_tau = np.where(alive.any(axis=0), (fa * alive).sum(axis=0) / alive.sum(axis=0), 0.0)
    return {"fa": float(per_tau.mean()), "efa": float((r * per_tau).mean()), "inlier_ratio": r.tolist(),
            "fa_per_tau": per_tau.tolist(), "thresholds_px": [float(v) for v in thresholds], "n_tracks": int(len(fa))}


def still_point_tracks(gt: Tracks) -> Tracks:
    """The query points of ``gt`` (:func:`fedetr.track.query_points`) kept where they start, at every
    ground-truth time: the floor of :func:`ec_feature_age`, which any tracker should beat by as much
    as the scene moves."""
    from fedetr.track import query_points

    start, times = query_points(gt), np.unique(gt.rows["t"])
    return Tracks.from_columns(np.tile(start["x"], len(times)), np.tile(start["y"], len(times)),
                               np.repeat(times, len(start)), np.tile(start["id"], len(times)))


def ec_feature_age(pred: Tracks, gt: Tracks, *, thresholds: Sequence[float] = EC_THRESHOLDS_PX,
                   crop_to_prediction: bool = True, shift_to_gt: bool = True, integer_coords: bool = True) -> dict:
    """EC/EDS feature age of one sequence (deep_ev_tracker ``compute_tracking_errors``, synchronous).

    Predictions are matched to GT tracks by id. ``shift_to_gt`` moves the prediction's time axis
    so that its first time equals the GT's; ``crop_to_prediction`` keeps only GT samples up to the
    prediction's last time (the protocol's synchronous mode). The prediction is linearly
    interpolated at the GT times. A GT id without a prediction counts as age 0 (the protocol
    initialises every method at every GT track, so this does not arise there). ``integer_coords``
    truncates the prediction's coordinates as the protocol's track files do (``np.savetxt`` with
    ``%i``, for predictions and ground truth alike).
    """
    if not len(gt):
        raise FedetrError("the ground-truth track file is empty", gt.metadata.get("source"))
    if shift_to_gt and len(pred):
        pred = pred.shifted(int(gt.rows["t"][0]) - int(pred.rows["t"][0]))
    p_by = pred.by_id()
    ages = []
    for i, g in gt.by_id().items():
        p = p_by.get(i)
        if p is None:
            ages.append(np.zeros(len(thresholds)))
            continue
        if crop_to_prediction:
            g = g[g["t"] <= p["t"][-1]]
        tg = g["t"].astype(np.float64)
        x, y = (np.trunc(p["x"]), np.trunc(p["y"])) if integer_coords else (p["x"], p["y"])
        px = np.interp(tg, p["t"], x)
        py = np.interp(tg, p["t"], y)
        ages.append(feature_age(tg, np.hypot(px - g["x"], py - g["y"]), thresholds))
    return aggregate_feature_age(np.array(ages), thresholds)


def ec_benchmark(preds: Sequence[Tracks], gts: Sequence[Tracks], **options) -> dict:
    """Per-sequence :func:`ec_feature_age` and their unweighted means ``fa``, ``efa``."""
    if len(preds) != len(gts):
        raise FedetrError(f"{len(preds)} prediction files but {len(gts)} ground-truth files")
    seqs = [ec_feature_age(p, g, **options) for p, g in zip(preds, gts)]
    return {"fa": float(np.mean([s["fa"] for s in seqs])), "efa": float(np.mean([s["efa"] for s in seqs])),
            "sequences": [{"fa": s["fa"], "efa": s["efa"], "n_tracks": s["n_tracks"],
                           "source": g.metadata.get("source")} for s, g in zip(seqs, gts)]}


# --------------------------------------------------------------------------- ground-truth metrics
def gt_pair_vectors(tracks: Tracks, homographies: Homographies, delta_t_us: int,
                    tolerance_us: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth error vectors of every record and the same track's record ``δt`` later.

    For each record ``(p, t)``, the record of the same id nearest to ``t + δt`` is taken if it is
    within ``tolerance_us``; the error is ``p' − π(H_gt(t→t')·p)`` with its actual time ``t'``.
    Returns ``(errors [P, 2] px, source record indices [P], destination record indices [P])``, the
    indices into ``tracks.rows``.
    """
    r = tracks.rows
    if not len(r):
        return np.empty((0, 2)), np.empty(0, np.int64), np.empty(0, np.int64)
    order = np.lexsort((r["t"], r["id"]))
    s = r[order]
    _, rank = np.unique(s["id"], return_inverse=True)
    t_rel = s["t"] - s["t"].min()
    stride = int(t_rel.max()) + 2 * (int(delta_t_us) + int(tolerance_us)) + 1
    key = rank.astype(np.int64) * stride + t_rel
    target = key + int(delta_t_us)
    j = np.searchsorted(key, target)
    cand = np.stack([np.clip(j - 1, 0, len(s) - 1), np.clip(j, 0, len(s) - 1)])
    gap = np.abs(key[cand] - target[None])
    same = rank[cand] == rank[None]
    gap = np.where(same, gap, np.iinfo(np.int64).max)
    pick = cand[gap.argmin(axis=0), np.arange(len(s))]
    ok = (gap.min(axis=0) <= tolerance_us) & (pick != np.arange(len(s)))
    src = np.flatnonzero(ok)
    dst = pick[ok]
    if not len(src):
        return np.empty((0, 2)), np.empty(0, np.int64), np.empty(0, np.int64)
    H = homographies.between(s["t"][src], s["t"][dst])
    p = np.stack([s["x"][src], s["y"][src], np.ones(len(src))], axis=-1)
    q = np.einsum("nij,nj->ni", H, p)
    err = np.stack([s["x"][dst] - q[:, 0] / q[:, 2], s["y"][dst] - q[:, 1] / q[:, 2]], axis=-1)
    return err, order[src], order[dst]


def gt_pairs(tracks: Tracks, homographies: Homographies, delta_t_us: int,
             tolerance_us: int) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth errors ``[P]`` px of every record and the same track's record ``δt`` later, and the
    source record indices ``[P]`` (:func:`gt_pair_vectors`)."""
    err, src, _ = gt_pair_vectors(tracks, homographies, delta_t_us, tolerance_us)
    return np.hypot(err[:, 0], err[:, 1]), src


def _moved_on_sensor(homographies: Homographies, t0_us: int, times_us: np.ndarray, x: float, y: float,
                     sensor_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, int]:
    """``(x [T], y [T], n)``: the point ``(x, y)`` at ``t0_us`` moved by the true homography to each of
    ``times_us`` ``[T]`` (px), and how many of the first positions lie on the sensor."""
    w, h = sensor_size
    q = np.einsum("nij,j->ni", homographies.between(np.full(len(times_us), t0_us), times_us), np.array([x, y, 1.0]))
    gx, gy = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
    inside = (gx >= 0) & (gx < w) & (gy >= 0) & (gy < h)
    return gx, gy, int(np.argmin(inside)) if not inside.all() else len(times_us)


def ground_truth_point_tracks(x, y, t0_us: int, times_us, homographies: Homographies,
                              sensor_size: tuple[int, int]) -> Tracks:
    """Ground-truth tracks of points ``(x, y)`` ``[P]`` (px) at ``t0_us``: each moved by the true
    homography to every one of ``times_us`` (µs, from ``t0_us`` on), until it leaves the sensor; ids
    ``0 .. P-1``. EC-style ground truth for a simulated recording (``benchmarks/query_points.py``)."""
    times = np.asarray(times_us, np.int64)
    times = times[times >= t0_us]
    chunks = []
    for i, (px, py) in enumerate(zip(np.atleast_1d(x), np.atleast_1d(y))):
        gx, gy, n = _moved_on_sensor(homographies, int(t0_us), times, float(px), float(py), sensor_size)
        chunks.append(Tracks.from_columns(gx[:n], gy[:n], times[:n], np.full(n, i)).rows)
    return Tracks(concat_rows(chunks), sensor_size)


def frame_corner_tracks(recording, first_frame: int | None = None, n: int = 20) -> Tracks:
    """EC-style ground truth of a simulated ``recording`` (frames and ``homographies``): up to ``n``
    Shi-Tomasi corners of frame ``first_frame`` (default: the one a quarter of the way in; quality
    0.05, 12 px apart), moved by the true homography to every later frame's exposure end
    (:func:`ground_truth_point_tracks`). For ``fedetr track --points`` and ``fedetr eval --gt-tracks``."""
    import cv2

    if recording.frames is None or recording.homographies is None or not len(recording.frames):
        raise FedetrError("ground-truth tracks need a recording with frames and true homographies (fedetr "
                          "simulate)", recording.source)
    ends = recording.frames.exposure_end_us
    k = len(ends) // 4 if first_frame is None else int(first_frame)
    corners = cv2.goodFeaturesToTrack(recording.frames.images[k], n, 0.05, 12)
    corners = np.empty((0, 2)) if corners is None else corners.reshape(-1, 2)
    return ground_truth_point_tracks(corners[:, 0], corners[:, 1], int(ends[k]), ends, recording.homographies,
                                     recording.sensor_size)


def gt_feature_ages(tracks: Tracks, homographies: Homographies, sensor_size: tuple[int, int], *,
                    step_us: int = DEFAULT_INTERVAL_US, thresholds: Sequence[float] = EC_THRESHOLDS_PX,
                    min_gt_samples: int = 3) -> np.ndarray:
    """Feature ages ``[n_tracks, n_τ]`` against ground-truth tracks made from the true homography.

    Each track's GT track starts at its first record and follows ``H_gt`` every ``step_us`` until
    the point leaves the sensor or the ground truth or the track file ends. The prediction is
    interpolated at the GT times; GT samples after the track's last record count as lost (no crop:
    a track that dies early ages less). Tracks with fewer than ``min_gt_samples`` GT samples (born
    at the very end) are left out. Aggregate with :func:`aggregate_feature_age`.
    """
    w, h = sensor_size
    if not len(tracks):
        return np.empty((0, len(thresholds)))
    t_end = min(int(homographies.t_us[-1]), int(tracks.rows["t"][-1]))
    ages = []
    for p in tracks.by_id().values():
        t0 = int(p["t"][0])
        tg = np.arange(t0, t_end + 1, int(step_us), dtype=np.int64)
        if len(tg) < min_gt_samples:
            continue
        gx, gy, n_in = _moved_on_sensor(homographies, t0, tg, p["x"][0], p["y"][0], (w, h))
        if n_in < min_gt_samples:
            continue
        tg, gx, gy = tg[:n_in], gx[:n_in], gy[:n_in]
        err = np.hypot(np.interp(tg, p["t"], p["x"]) - gx, np.interp(tg, p["t"], p["y"]) - gy)
        err[tg > p["t"][-1]] = np.inf
        ages.append(feature_age(tg.astype(np.float64), err, thresholds))
    return np.array(ages).reshape(-1, len(thresholds))


def gt_metrics(tracks: Tracks | Sequence[Tracks], recordings, *, interval_us: int = DEFAULT_INTERVAL_US,
               multipliers: Sequence[float] = DEFAULT_MULTIPLIERS, tolerance_us: int | None = None,
               thresholds_px: Sequence[float] = (1, 3, 5), min_track_s: float = 0.1,
               feature_age_step_us: int | None = None) -> dict:
    """Ground-truth metrics of tracks on synthetic recordings, pooled over sequences.

    Args:
        tracks: one :class:`Tracks` per sequence (or a single one).
        recordings: the matching recordings (or a single one); each needs ``homographies``.
        interval_us, multipliers: δt = ``interval × m`` as in :func:`homography_metrics`.
        tolerance_us: how far from ``t + δt`` the later record may be (default the release window).
        thresholds_px: τ for the shares of pairs within τ px.
        min_track_s: tracks living longer than this are counted (summed over sequences).
        feature_age_step_us: GT sample spacing for :func:`gt_feature_ages` (default ``interval_us``);
            the ages of all tracks of all sequences are pooled.

    Returns ``{"per_delta_t": {δt: {"n_pairs", "median_px", "mean_px", "within_px": {τ: share}}},
    "n_tracks", "n_tracks_longer", "min_track_s", "feature_age": {"fa", "efa", "n_tracks"}}``;
    δt and τ keys are strings, missing values None.
    """
    if isinstance(tracks, Tracks):
        tracks, recordings = [tracks], [recordings]
    if len(tracks) != len(recordings):
        raise FedetrError(f"{len(tracks)} track sets but {len(recordings)} recordings")
    for rec in recordings:
        if rec.homographies is None:
            raise FedetrError("ground-truth metrics need a recording with ground-truth homographies", rec.source)
    tol = release_window_us(interval_us) if tolerance_us is None else int(tolerance_us)
    per = {}
    for d in delta_ts_us(interval_us, multipliers):
        err = np.concatenate([gt_pairs(t, r.homographies, d, tol)[0] for t, r in zip(tracks, recordings)])
        per[str(d)] = {
            "n_pairs": int(len(err)),
            "median_px": float(np.median(err)) if len(err) else None,
            "mean_px": float(err.mean()) if len(err) else None,
            "within_px": {f"{t:g}": (float((err <= t).mean()) if len(err) else None) for t in thresholds_px},
        }
    n_tracks = n_longer = 0
    for t in tracks:
        ids, life = t.lifetimes_us()
        n_tracks += len(ids)
        n_longer += int((life > min_track_s * 1e6).sum())
    ages = np.concatenate([gt_feature_ages(t, r.homographies, r.sensor_size,
                                           step_us=feature_age_step_us or interval_us)
                           for t, r in zip(tracks, recordings)])
    fa = aggregate_feature_age(ages)
    return {"per_delta_t": per, "n_tracks": n_tracks, "n_tracks_longer": n_longer, "min_track_s": min_track_s,
            "feature_age": {k: fa[k] for k in ("fa", "efa", "n_tracks")}}
