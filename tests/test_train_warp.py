"""The differentiable warp is exact bilinear interpolation and agrees with OpenCV's warpPerspective."""

import cv2
import numpy as np
import pytest
import torch

from fedetr.errors import ModelInputError
from fedetr.train.warp import warp_perspective


def test_warp_matches_cv2_in_the_interior():
    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(rng.random((48, 64)).astype(np.float32), (5, 5), 1.0)
    h = np.array([[0.97, 0.05, 2.5], [-0.03, 1.02, -1.7], [2e-4, -1e-4, 1.0]])
    expected = cv2.warpPerspective(image, h, (64, 48), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    got = warp_perspective(torch.from_numpy(image)[None, None], torch.from_numpy(h).float()[None])[0, 0].numpy()
    # interior: where the source point lies well inside the source image
    ys, xs = np.mgrid[0:48, 0:64]
    src = np.linalg.inv(h) @ np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)])
    sx, sy = (src[:2] / src[2]).reshape(2, 48, 64)
    inside = (sx > 1) & (sx < 62) & (sy > 1) & (sy < 46)
    assert inside.sum() > 1500
    # exact bilinear interpolation at the same source points (float64)
    x, y = sx[inside], sy[inside]
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy, im = x - x0, y - y0, image.astype(np.float64)
    exact = ((1 - fy) * ((1 - fx) * im[y0, x0] + fx * im[y0, x0 + 1])
             + fy * ((1 - fx) * im[y0 + 1, x0] + fx * im[y0 + 1, x0 + 1]))
    # (float32 source coordinates: 1.6e-5 off with torch 2.5, 8e-7 with 2.15)
    np.testing.assert_allclose(got[inside], exact, atol=5e-5)
    # OpenCV 4 quantises the bilinear weights to 1/32 (an error of up to 1/64 of a neighbour difference
    # per axis: 3.0e-3 with 4.10 here; 5.1 agrees to 1e-6), hence the looser tolerance
    np.testing.assert_allclose(got[inside], expected[inside], atol=4e-3)


def test_identity_and_integer_shift():
    image = torch.rand(2, 3, 20, 30)
    assert torch.allclose(warp_perspective(image, torch.eye(3)), image, atol=1e-5)
    shift = torch.tensor([[1.0, 0, 2], [0, 1, 1], [0, 0, 1]])
    out = warp_perspective(image, shift)
    assert torch.allclose(out[..., 1:, 2:], image[..., :-1, :-2], atol=1e-5)
    assert out[..., 0, :].abs().max() < 1e-5  # outside the source: zero


def test_warp_is_differentiable_in_the_homography():
    image = torch.rand(1, 1, 20, 30)
    h = torch.eye(3)[None].clone().requires_grad_(True)
    warp_perspective(image, h + torch.tensor([[0, 0, 0.3], [0, 0, 0], [0, 0, 0]])).sum().backward()
    assert h.grad.abs().sum() > 0


def test_bad_shapes_raise():
    with pytest.raises(ModelInputError):
        warp_perspective(torch.rand(20, 30), torch.eye(3))
    with pytest.raises(ModelInputError):
        warp_perspective(torch.rand(2, 1, 20, 30), torch.eye(3).expand(3, 3, 3))
