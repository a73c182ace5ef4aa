"""Lucas-Kanade flow of points between two grey images (OpenCV, no image pyramid by default).

Shared by the Shi-Tomasi+LK baseline (frame to frame), fedetr's pipelines over blank frames (event
surface to event surface) and the detector's frame refinement (a frame corner's motion since the
previous frame).
"""

from __future__ import annotations

import numpy as np


def lk_flow(prev: np.ndarray, img: np.ndarray, pts: np.ndarray, *, win_size: int = 21, max_level: int = 0,
            fb_threshold_px: float = 1.0, border_px: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """Move points ``pts`` ``[K, 2]`` (px) from image ``prev`` to ``img`` (``[H, W]`` uint8) by Lucas-Kanade flow.

    Returns ``(moved [K, 2] float32 px, ok [K] bool)``: ``ok`` where both the forward and the backward flow
    converged, the backward flow ends within ``fb_threshold_px`` of the start and the moved point lies at
    least ``border_px`` inside the image. ``win_size`` / ``max_level``: ``cv2.calcOpticalFlowPyrLK``'s window
    (px) and pyramid levels (0: none).
    """
    import cv2

    pts = np.ascontiguousarray(pts, dtype=np.float32).reshape(-1, 2)
    if not len(pts):
        return pts, np.zeros(0, dtype=bool)
    lk = dict(winSize=(win_size, win_size), maxLevel=max_level,
              criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    fwd, st, _ = cv2.calcOpticalFlowPyrLK(prev, img, pts.reshape(-1, 1, 2), None, **lk)
    bwd, st2, _ = cv2.calcOpticalFlowPyrLK(img, prev, fwd, None, **lk)
    fwd, bwd = fwd.reshape(-1, 2), bwd.reshape(-1, 2)
    h, w = img.shape
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(bwd - pts, axis=1) <= fb_threshold_px)
    ok &= (fwd[:, 0] >= border_px) & (fwd[:, 0] < w - 1 - border_px)
    ok &= (fwd[:, 1] >= border_px) & (fwd[:, 1] < h - 1 - border_px)
    return fwd, ok
