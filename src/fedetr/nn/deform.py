"""Deformable convolution (DCNv1): a bilinear gather of the kernel taps plus one matmul.

Why hand-written: ``torchvision.ops.deform_conv2d`` on CPU runs its im2col loop on one thread
(about 206 ms per 14-channel call at 346x260, nine calls per network step). Here the gather
builds the columns ``[B, H*W, taps*C]`` and one matmul applies the kernel. Two paths exist:

* :func:`_columns_grid_sample` (any device, differentiable in input and offsets): one
  ``grid_sample`` call with one (batch, tap) pair per sample, so that its batch-parallel CPU
  kernel uses every thread;
* :func:`_deform_compiled` (CPU inference): a numba gather over channels-last features, several
  times faster than ``grid_sample``, in bands of rows whose columns stay in cache, used when no
  gradient is needed. Its parallel loop runs on torch's OpenMP workers (:mod:`fedetr.threads`).

The semantics are torchvision's (and mmcv's): offset channel ``2k`` is Δy and ``2k + 1`` is Δx of
kernel tap ``k = row * kw + col``; a sample at (y, x) reads bilinearly from the zero-padded input,
so it is 0 outside (-1, H) x (-1, W) (``grid_sample``'s ``padding_mode="zeros"``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from fedetr.nn.cpu_kernels import compiled_kernel_applies
from fedetr.threads import run_parallel


def deform_conv2d(x: Tensor, offset: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """Deformable convolution, stride 1, dilation 1, "same" padding, one offset group.

    Args:
        x: ``[B, C, H, W]`` input features (any memory format).
        offset: ``[B, 2 * kh * kw, H, W]`` sampling offsets in pixels, (Δy, Δx) per tap.
        weight: ``[O, C, kh, kw]`` kernel (odd kh, kw).
        bias: optional ``[O]``.

    Returns:
        ``[B, O, H, W]``; equals ``torchvision.ops.deform_conv2d(x, offset, weight, bias,
        padding=(kh // 2, kw // 2))`` up to float rounding. CPU inference returns it in
        channels-last memory (what the next deformable step reads), otherwise contiguous.
    """
    b, c, h, w = x.shape
    o, _, kh, kw = weight.shape
    kernel = weight.permute(0, 2, 3, 1).reshape(o, kh * kw * c)  # tap-major, channel-minor, like columns
    if compiled_kernel_applies(x, offset, dtypes=(torch.float32, torch.float64)):
        out = _deform_compiled(x, offset.to(x.dtype), kernel, kh, kw)  # [B, H, W, O]
        if bias is not None:
            out += bias
        return out.permute(0, 3, 1, 2)
    out = torch.matmul(kernel, _columns_grid_sample(x, offset, kh, kw).transpose(1, 2))  # [B, O, H*W]
    if bias is not None:
        out = out + bias.view(1, o, 1)
    return out.view(b, o, h, w)


def _columns_grid_sample(x: Tensor, offset: Tensor, kh: int, kw: int) -> Tensor:
    """``[B, H*W, taps*C]`` bilinear samples (tap-major) via one differentiable ``grid_sample``."""
    b, c, h, w = x.shape
    taps = kh * kw
    off = offset.view(b, taps, 2, h, w)
    dtype, device = offset.dtype, offset.device
    tap_y = (torch.arange(kh, dtype=dtype, device=device) - kh // 2).repeat_interleave(kw)
    tap_x = (torch.arange(kw, dtype=dtype, device=device) - kw // 2).repeat(kh)
    rows = torch.arange(h, dtype=dtype, device=device).view(1, 1, h, 1)
    cols = torch.arange(w, dtype=dtype, device=device).view(1, 1, 1, w)
    ys = rows + tap_y.view(1, taps, 1, 1) + off[:, :, 0]
    xs = cols + tap_x.view(1, taps, 1, 1) + off[:, :, 1]
    # grid_sample's align_corners=False pixel convention: pixel p sits at (2p + 1) / size - 1.
    grid = torch.stack(((2 * xs + 1) / w - 1, (2 * ys + 1) / h - 1), dim=-1).to(x.dtype)
    source = x.unsqueeze(1).expand(b, taps, c, h, w).reshape(b * taps, c, h, w)
    sampled = F.grid_sample(source, grid.view(b * taps, h, w, 2), mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # [B * taps, C, H, W]
    return sampled.view(b, taps, c, h * w).permute(0, 3, 1, 2).reshape(b, h * w, taps * c)


BAND_BYTES = 4 << 20
"""Size of the column buffer of one band of image rows in :func:`_deform_compiled` (stays in cache)."""


def _deform_compiled(x: Tensor, offset: Tensor, kernel: Tensor, kh: int, kw: int) -> Tensor:
    """``[B, H, W, O]`` deformable convolution by the numba gather (CPU, no autograd).

    Works in bands of image rows: the gather fills one band's columns ``[rows * W, taps * C]``
    (a reused buffer of about :data:`BAND_BYTES`, rows split over torch's threads) and one matmul
    with ``kernel`` ``[O, taps * C]`` writes the band's outputs, while the columns are still in cache.
    """
    b, c, h, w = x.shape
    features = x.detach().permute(0, 2, 3, 1).contiguous().numpy()  # [B, H, W, C]; free if channels-last
    # [B, H, W, 2 * taps], each pixel's offsets side by side: the gather reads them faster than
    # through the strides of a channels-first slice, for a 6.5 MB copy at 346x260. A channel slice
    # of a channels-last tensor (a fused model's offsets) already is that, with a longer pixel stride.
    off = offset.detach().permute(0, 2, 3, 1)
    off = (off if off.stride(-1) == 1 else off.contiguous()).numpy()
    taps = kh * kw
    band = max(1, min(h, BAND_BYTES // (w * taps * c * x.element_size())))
    columns = torch.empty(band * w, taps * c, dtype=x.dtype)
    out = torch.empty(b, h, w, kernel.shape[0], dtype=x.dtype)
    weight_t = kernel.t()
    for n in range(b):
        for top in range(0, h, band):
            rows = min(band, h - top)
            cols = columns[: rows * w]
            run_parallel(_gather, features, off, kh, kw, cols.view(rows, w, taps, c).numpy(), n, top)
            torch.matmul(cols, weight_t, out=out[n, top:top + rows].view(rows * w, -1))
    return out


@numba.njit(cache=True, nogil=True, parallel=True)
def _gather(features, offset, kh, kw, out, n, top):  # pragma: no cover - compiled
    """Fill ``out[r, x, k, :]`` with the samples of tap ``k`` at pixel ``(top + r, x)`` of image ``n``.

    The taps run as two nested loops, not ``k // kw`` and ``k % kw``: a 64-bit division per tap
    cost about a third of the gather.
    """
    _, h, w, c = features.shape
    real = features.dtype.type  # the corner weights are rounded to the features' precision
    zero = real(0.0)
    for r in numba.prange(out.shape[0]):
        y = top + r
        for x in range(w):
            k = 0
            for ky in range(kh):
                for kx in range(kw):
                    py = y + (ky - kh // 2) + np.float64(offset[n, y, x, 2 * k])
                    px = x + (kx - kw // 2) + np.float64(offset[n, y, x, 2 * k + 1])
                    if not (py > -1.0 and py < h and px > -1.0 and px < w):
                        out[r, x, k, :] = 0.0
                        k += 1
                        continue
                    y0 = int(math.floor(py))
                    x0 = int(math.floor(px))
                    ly = py - y0
                    lx = px - x0
                    # Corners outside the image get weight 0 and a clamped (valid) index: no branches below.
                    w0 = real((1.0 - ly) * (1.0 - lx)) if y0 >= 0 and x0 >= 0 else zero
                    w1 = real((1.0 - ly) * lx) if y0 >= 0 and x0 + 1 < w else zero
                    w2 = real(ly * (1.0 - lx)) if y0 + 1 < h and x0 >= 0 else zero
                    w3 = real(ly * lx) if y0 + 1 < h and x0 + 1 < w else zero
                    ya, yb = max(y0, 0), min(y0 + 1, h - 1)
                    xa, xb = max(x0, 0), min(x0 + 1, w - 1)
                    for ch in range(c):
                        out[r, x, k, ch] = (w0 * features[n, ya, xa, ch] + w1 * features[n, ya, xb, ch]
                                            + w2 * features[n, yb, xa, ch] + w3 * features[n, yb, xb, ch])
                    k += 1
