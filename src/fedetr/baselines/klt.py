"""Shi-Tomasi + Lucas-Kanade: the paper's frame baseline (OpenCV, no image pyramid)."""

from __future__ import annotations

import numpy as np

from fedetr.baselines.frames import gray_frames
from fedetr.flow import lk_flow
from fedetr.recording import Recording
from fedetr.track import Tracks, concat_rows, TRACK_DTYPE


def _detect(img: np.ndarray, existing: np.ndarray, n: int, *, quality_level: float, min_distance: float,
            block_size: int) -> np.ndarray:
    """Up to ``n`` Shi-Tomasi corners ``[n', 2]`` (sub-pixel) at least ``min_distance`` from ``existing``."""
    import cv2

    if n <= 0:
        return np.empty((0, 2), np.float32)
    mask = np.full(img.shape, 255, np.uint8)
    for x, y in existing:
        cv2.circle(mask, (int(round(x)), int(round(y))), int(np.ceil(min_distance)), 0, -1)
    pts = cv2.goodFeaturesToTrack(img, n, quality_level, min_distance, mask=mask, blockSize=block_size)
    if pts is None:
        return np.empty((0, 2), np.float32)
    pts = cv2.cornerSubPix(img, pts.astype(np.float32), (3, 3), (-1, -1),
                           (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.01))
    return pts.reshape(-1, 2)


def track_shitomasi_lk(recording: Recording, *, max_corners: int = 200, quality_level: float = 0.01,
                       min_distance: float = 7.0, block_size: int = 7, win_size: int = 21, max_level: int = 0,
                       fb_threshold_px: float = 1.0, redetect_below: float = 0.8, border_px: float = 2.0,
                       points: np.ndarray | None = None, progress=None) -> Tracks:
    """Track Shi-Tomasi corners through the frames with pyramidal-free Lucas-Kanade flow.

    Args:
        recording: a recording with frames; rows are stamped with each frame's exposure end (µs).
        max_corners, quality_level, min_distance, block_size: ``cv2.goodFeaturesToTrack``.
        win_size, max_level: ``cv2.calcOpticalFlowPyrLK`` window (px) and pyramid levels
            (0 = none, as in the paper).
        fb_threshold_px: a point whose forward-backward flow misses its start by more is dropped.
        redetect_below: when fewer than this share of ``max_corners`` survive, new corners away
            from the live ones are added (new ids).
        border_px: points closer to the image border are dropped.
        points: query points instead of Shi-Tomasi corners (:data:`~fedetr.track.TRACK_DTYPE` rows, e.g.
            :func:`~fedetr.track.query_points` of ground-truth tracks): each starts at the first frame
            at or after its time, at its own position and with its own id, and nothing else is detected
            (KLT as the EC/EDS feature-tracking protocol runs it).
        progress: optional callable called once per frame (e.g. a tqdm ``update``).

    Returns:
        :class:`Tracks` with one row per live point per frame.
    """
    chunks, prev, pts, ids, next_id = [], None, np.empty((0, 2), np.float32), np.empty(0, np.int64), 0
    waiting = None if points is None else points[np.argsort(points["t"], kind="stable")]
    for _, img, t in gray_frames(recording, "shitomasi-lk"):
        if prev is not None and len(pts):
            moved, ok = lk_flow(prev, img, pts, win_size=win_size, max_level=max_level,
                                fb_threshold_px=fb_threshold_px, border_px=border_px)
            pts, ids = moved[ok], ids[ok]
        if waiting is not None:
            due = waiting["t"] <= t
            pts = np.vstack([pts, np.column_stack([waiting["x"][due], waiting["y"][due]])]).astype(np.float32)
            ids = np.concatenate([ids, waiting["id"][due]])
            waiting = waiting[~due]
        elif len(pts) < redetect_below * max_corners:
            new = _detect(img, pts, max_corners - len(pts), quality_level=quality_level,
                          min_distance=min_distance, block_size=block_size)
            pts = np.vstack([pts, new]).astype(np.float32)
            ids = np.concatenate([ids, next_id + np.arange(len(new))])
            next_id += len(new)
        rows = np.empty(len(pts), TRACK_DTYPE)
        rows["x"], rows["y"], rows["t"], rows["id"] = pts[:, 0], pts[:, 1], t, ids
        chunks.append(rows)
        prev = img
        if progress is not None:
            progress()
    return Tracks(concat_rows(chunks), recording.sensor_size, {"method": "shitomasi-lk"})
