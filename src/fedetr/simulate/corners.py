"""Ground-truth corner heatmaps for supervised pretraining (fedetr's addition; not in the paper).

The paper trains FE-DeTr self-supervised only. On a CPU budget that objective is slow to leave its
degenerate solutions (flat or streaky maps, see docs/MODEL_CARD.md), so fedetr can first teach the
network *where* keypoints are, as SuperPoint's synthetic pretraining does: the simulator knows the
plane, so the corners of its texture, mapped by the exact homography of each heatmap instant, give
a target for every one of the N heatmaps of a window, even where the blurred, clipped or dark
frame hides them and only the events show them.

* :func:`texture_corners` — Shi-Tomasi corners of a texture with sub-pixel refinement, including
  the texture's mirror images (the renderer mirrors the plane beyond its borders).
* :func:`corner_heatmaps` — ``[N, H, W]`` targets: a saturated round blob per corner (about 5 px
  wide, like the released network's), centred at the corner's sub-pixel position.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from fedetr.errors import ConfigError


@dataclass(frozen=True)
class CornerParams:
    """How corner targets are made.

    Attributes:
        quality: Shi-Tomasi quality level (share of the strongest corner's response).
        min_distance_px: least distance between two corners of a texture (pixels).
        per_kilopixel: most corners per 1000 texture pixels (density cap).
        sigma_px: Gaussian width of a target blob (pixels).
        peak_gain: the Gaussian is scaled by this and clipped at 1: a gain above 1 saturates the
            blob's centre (about 2 px wide at 1.5), a peak the detector's 0.95 threshold can pass
            wherever the corner falls between pixels.
    """

    quality: float = 0.05
    min_distance_px: float = 6.0
    per_kilopixel: float = 8.0
    sigma_px: float = 1.0
    peak_gain: float = 1.5

    def __post_init__(self):
        if not (0 < self.quality < 1 and self.min_distance_px > 0 and self.per_kilopixel > 0
                and self.sigma_px > 0 and self.peak_gain >= 1):
            raise ConfigError(f"corner target settings out of range: {self}")


def texture_corners(texture: np.ndarray, params: CornerParams = CornerParams()) -> np.ndarray:
    """Corners of a texture and of its mirror images around it.

    Args:
        texture: ``[h, w]`` float32 reference image in ``[0, 1]``.
        params: :class:`CornerParams`.

    Returns:
        ``[K, 2]`` float64 ``(x, y)`` in reference pixels, sub-pixel; mirrored copies lie outside
        ``[0, w) x [0, h)`` (up to half the texture size beyond each border).
    """
    h, w = texture.shape
    pad_y, pad_x = h // 2, w // 2
    padded = cv2.copyMakeBorder(np.ascontiguousarray(texture, dtype=np.float32), pad_y, pad_y, pad_x, pad_x,
                                cv2.BORDER_REFLECT_101)
    limit = max(1, int(params.per_kilopixel * padded.size / 1000))
    found = cv2.goodFeaturesToTrack(padded, limit, params.quality, params.min_distance_px, blockSize=3)
    if found is None:
        return np.empty((0, 2))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 0.01)
    refined = cv2.cornerSubPix(padded, found.astype(np.float32), (2, 2), (-1, -1), criteria)
    return refined.reshape(-1, 2).astype(np.float64) - (pad_x, pad_y)


def corner_heatmaps(corners: np.ndarray, homographies: np.ndarray, height: int, width: int,
                    params: CornerParams = CornerParams()) -> np.ndarray:
    """Target heatmaps: each corner mapped by each homography, drawn as a clipped Gaussian blob.

    Args:
        corners: ``[K, 2]`` reference-image points ``(x, y)`` (pixels).
        homographies: ``[N, 3, 3]`` reference-to-sensor homographies (pixels).
        height, width: sensor size (pixels).
        params: blob width and gain.

    Returns:
        ``[N, height, width]`` float32 in ``[0, 1]``: ``min(1, gain · exp(−d² / 2σ²))`` of the
        nearest corner, pixel centres at integer coordinates; 0 beyond 3σ.
    """
    n = len(homographies)
    out = np.zeros((n, height, width), dtype=np.float32)
    if len(corners) == 0:
        return out
    radius = int(np.ceil(3 * params.sigma_px))
    offsets = np.arange(-radius, radius + 1)
    homogeneous = np.concatenate([corners, np.ones((len(corners), 1))], axis=1)      # [K, 3]
    for k, H in enumerate(np.asarray(homographies, dtype=np.float64)):
        mapped = homogeneous @ H.T
        front = mapped[:, 2] > 1e-9
        xy = mapped[front, :2] / mapped[front, 2:]
        inside = (xy[:, 0] > -radius) & (xy[:, 0] < width + radius) & (xy[:, 1] > -radius) & (xy[:, 1] < height + radius)
        xy = xy[inside]
        if len(xy) == 0:
            continue
        px = np.round(xy[:, 0]).astype(np.int64)[:, None, None] + offsets[None, None, :]   # [M, 1, D]
        py = np.round(xy[:, 1]).astype(np.int64)[:, None, None] + offsets[None, :, None]   # [M, D, 1]
        d2 = (px - xy[:, 0, None, None]) ** 2 + (py - xy[:, 1, None, None]) ** 2
        value = np.minimum(1.0, params.peak_gain * np.exp(-d2 / (2 * params.sigma_px ** 2)))
        value[d2 > (3 * params.sigma_px) ** 2] = 0.0
        px, py = np.broadcast_to(px, value.shape), np.broadcast_to(py, value.shape)
        keep = (px >= 0) & (px < width) & (py >= 0) & (py < height)
        np.maximum.at(out[k], (py[keep], px[keep]), value[keep].astype(np.float32))
    return out
