"""Differentiable perspective warp of image batches (the training losses' only geometry op).

Pixel convention (the same as OpenCV's ``cv2.warpPerspective``): a homography acts on pixel
coordinates ``(x, y) = (column, row)`` in pixels, and the centre of pixel ``(row i, column j)`` is the
point ``(j, i)``. The warp uses the forward map: ``out(p) = src(H⁻¹ · p)``, bilinear, zeros outside.

Why hand-written: kornia's ``warp_perspective`` is what the release used, but kornia is not a
dependency; ``F.grid_sample`` with ``align_corners=True`` maps normalised -1/+1 exactly onto the
centres of the first/last pixel, which is this convention, so the op is a few lines around it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from fedetr.errors import ModelInputError


def pixel_grid(height: int, width: int, *, device=None, dtype=torch.float32) -> torch.Tensor:
    """Homogeneous pixel centres ``[H*W, 3]`` (x = column, y = row, 1), row-major."""
    ys, xs = torch.meshgrid(torch.arange(height, device=device, dtype=dtype),
                            torch.arange(width, device=device, dtype=dtype), indexing="ij")
    return torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)], dim=-1)


def warp_perspective(image: torch.Tensor, homography: torch.Tensor, dsize: tuple[int, int] | None = None) -> torch.Tensor:
    """Warp ``image`` by ``homography``: ``out(p) = image(H⁻¹ p)``, bilinear, zero padding.

    Args:
        image: ``[B, C, H, W]`` float tensor.
        homography: ``[B, 3, 3]`` (or ``[3, 3]``, shared) pixel homographies from the source image to
            the output image (see the module docstring for the pixel convention).
        dsize: output ``(height, width)`` in pixels; default the input size.

    Returns:
        ``[B, C, h, w]`` warped image; differentiable with respect to ``image`` and ``homography``.
    """
    if image.ndim != 4:
        raise ModelInputError(f"warp_perspective expects an image batch [B,C,H,W], got shape {tuple(image.shape)}")
    batch, _, height, width = image.shape
    if homography.ndim == 2:
        homography = homography.expand(batch, 3, 3)
    if homography.shape != (batch, 3, 3):
        raise ModelInputError(f"homographies of shape {tuple(homography.shape)} do not fit a batch of {batch} images")
    out_h, out_w = dsize if dsize is not None else (height, width)
    points = pixel_grid(out_h, out_w, device=image.device, dtype=image.dtype)      # [N,3]
    inverse = torch.linalg.inv(homography.to(image.dtype))                         # [B,3,3]
    src = points @ inverse.transpose(1, 2)                                          # [B,N,3]
    xy = src[..., :2] / src[..., 2:3]
    scale = xy.new_tensor([2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)])
    grid = (xy * scale - 1.0).view(batch, out_h, out_w, 2)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def relative_homographies(absolute: torch.Tensor) -> torch.Tensor:
    """Homographies between consecutive instants: ``[..., N, 3, 3] -> [..., N-1, 3, 3]``.

    ``absolute[..., n]`` maps a common reference image to the image at instant ``n``; the result
    ``[..., n]`` maps image ``n`` to image ``n+1`` (``A_{n+1} · A_n⁻¹``, normalised so ``[2, 2] = 1``).
    Computed in float64 and returned in the input dtype.
    """
    a = absolute.double()
    rel = a[..., 1:, :, :] @ torch.linalg.inv(a[..., :-1, :, :])
    return (rel / rel[..., 2:3, 2:3]).to(absolute.dtype)
