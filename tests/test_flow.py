"""Lucas-Kanade point flow (fedetr.flow)."""

import cv2
import numpy as np

from fedetr.flow import lk_flow


def test_lk_flow_follows_a_shift_and_rejects_what_it_cannot_follow():
    """Smoothed noise shifted by (1.5, -0.75) px: points inside move by that much; a point on flat ground
    (no texture for the window) and one that leaves the image are rejected."""
    noise = cv2.GaussianBlur(np.random.default_rng(0).uniform(0, 255, (120, 160)).astype(np.float32), (0, 0), 2.0)
    prev = cv2.normalize(noise, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    shift = np.float32([[1, 0, 1.5], [0, 1, -0.75]])
    img = cv2.warpAffine(prev, shift, prev.shape[::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    prev, img = prev.copy(), img.copy()
    flat = np.zeros_like(prev)
    pts = np.array([[60.0, 50.0], [90.0, 70.0], [158.5, 60.0]])
    moved, ok = lk_flow(prev, img, pts)
    assert ok.tolist() == [True, True, False]
    np.testing.assert_allclose(moved[:2] - pts[:2], [[1.5, -0.75]] * 2, atol=0.05)
    assert not lk_flow(flat, flat, pts[:1])[1].any()
    assert lk_flow(prev, img, np.empty((0, 2)))[0].shape == (0, 2)
