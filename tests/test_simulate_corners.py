"""Ground-truth corner targets: sub-pixel corners of a texture and their heatmaps under homographies."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest

from fedetr.errors import ConfigError
from fedetr.simulate.corners import CornerParams, corner_heatmaps, texture_corners
from fedetr.simulate.stream import StreamConfig, TrainingStream


def _square(width=64, height=48, box=(20.0, 14.0, 44.0, 34.0)):
    """A white box on black, drawn with exact area coverage: its corners are at ``box`` (pixel edges)."""
    x0, y0, x1, y1 = box
    xs = np.arange(width) - 0.5  # pixel i covers [i - 0.5, i + 0.5)
    ys = np.arange(height) - 0.5
    cover_x = np.clip(np.minimum(xs + 1, x1) - np.maximum(xs, x0), 0, 1)
    cover_y = np.clip(np.minimum(ys + 1, y1) - np.maximum(ys, y0), 0, 1)
    return (cover_y[:, None] * cover_x[None, :]).astype(np.float32)


def test_texture_corners_finds_the_box_corners_sub_pixel():
    box = (20.3, 14.6, 44.2, 34.4)
    found = texture_corners(_square(box=box))
    inside = found[(found[:, 0] >= 0) & (found[:, 0] < 64) & (found[:, 1] >= 0) & (found[:, 1] < 48)]
    truth = np.array([[box[0], box[1]], [box[2], box[1]], [box[0], box[3]], [box[2], box[3]]])
    assert len(inside) == 4
    nearest = np.linalg.norm(inside[:, None] - truth[None], axis=-1).min(axis=0)
    assert nearest.max() < 0.35, nearest
    # the renderer mirrors the plane beyond its borders: so do the corners (the box's mirror images)
    assert len(found) > 4 and (found[:, 0] < 0).any() and (found[:, 0] >= 64).any()


def test_a_flat_texture_has_no_corners():
    assert texture_corners(np.full((40, 50), 0.5, np.float32)).shape == (0, 2)


def test_heatmap_blob_is_saturated_centred_and_bounded():
    params = CornerParams(sigma_px=1.0, peak_gain=1.5)
    point = np.array([[10.3, 20.7]])
    hm = corner_heatmaps(point, np.eye(3)[None], 40, 30, params)[0]
    assert hm.shape == (40, 30) and hm.dtype == np.float32
    assert hm.max() == 1.0 and hm[21, 10] == 1.0
    ys, xs = np.nonzero(hm)
    assert np.all((xs - 10.3) ** 2 + (ys - 20.7) ** 2 <= 9.0)  # nothing beyond 3 sigma
    w = hm[ys, xs]
    # the clipped Gaussian is symmetric around the point: its centroid is the point
    assert abs((w * xs).sum() / w.sum() - 10.3) < 0.1 and abs((w * ys).sum() / w.sum() - 20.7) < 0.1
    # the value at a pixel follows min(1, gain exp(-d^2 / 2 sigma^2))
    d2 = (12 - 10.3) ** 2 + (20 - 20.7) ** 2
    assert hm[20, 12] == pytest.approx(min(1.0, 1.5 * np.exp(-d2 / 2)), rel=1e-6)


def test_heatmaps_follow_each_homography_and_drop_points_outside():
    shift = np.eye(3)
    shift[:2, 2] = (5.0, -3.0)
    behind = np.diag([1.0, 1.0, -1.0])
    points = np.array([[10.0, 10.0], [200.0, 10.0]])
    hm = corner_heatmaps(points, np.stack([np.eye(3), shift, behind]), 30, 40)
    assert np.unravel_index(hm[0].argmax(), hm[0].shape) == (10, 10)
    assert np.unravel_index(hm[1].argmax(), hm[1].shape) == (7, 15)
    assert hm[2].max() == 0.0  # behind the camera
    assert np.count_nonzero(hm[0][:, 20:]) == 0  # the point at x = 200 is off the sensor
    assert corner_heatmaps(np.empty((0, 2)), np.eye(3)[None], 5, 6).shape == (1, 5, 6)


def test_corner_params_are_checked():
    with pytest.raises(ConfigError):
        CornerParams(peak_gain=0.5)
    with pytest.raises(ConfigError):
        CornerParams(quality=0.0)


def test_stream_targets_are_the_texture_corners_under_the_window_homographies():
    cfg = StreamConfig(size=(96, 64), raw_frames=(19,), frames_per_video=(40, 60))
    plain = list(TrainingStream(["checkerboard"], cfg, seed=2, num_videos=1))
    with_targets = list(TrainingStream(["checkerboard"], replace(cfg, corners=CornerParams()), seed=2, num_videos=1))
    assert all(w.targets is None for w in plain)
    for a, b in zip(plain, with_targets):  # the targets draw nothing from the stream's generator
        assert np.array_equal(a.voxels, b.voxels) and np.array_equal(a.frame, b.frame)
        assert b.targets.shape == (10, 64, 96) and b.targets.max() == 1.0
    # a blob of the first instant, carried by the true motion to the last one, lands on a blob there
    w = with_targets[-1]
    count, labels, stats, _ = cv2.connectedComponentsWithStats((w.targets[0] > 0.05).astype(np.uint8))
    relative = w.homographies[-1] @ np.linalg.inv(w.homographies[0])
    checked = 0
    for c in range(1, count):
        x, y, bw, bh, area = stats[c]
        if not 8 <= area <= 30 or x == 0 or y == 0 or x + bw >= 96 or y + bh >= 64:
            continue  # merged or clipped blobs
        ys, xs = np.nonzero(labels == c)
        weights = w.targets[0][ys, xs]
        centre = np.array([(weights * xs).sum(), (weights * ys).sum(), weights.sum()]) / weights.sum()
        mapped = relative @ centre
        mx, my = np.round(mapped[:2] / mapped[2]).astype(int)
        if 0 <= mx < 96 and 0 <= my < 64:
            assert w.targets[-1][my, mx] > 0.8
            checked += 1
    assert checked >= 3
