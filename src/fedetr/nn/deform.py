"""Deformable convolution (DCNv1) built from ``grid_sample`` and one matmul.

Why hand-written: ``torchvision.ops.deform_conv2d`` on CPU runs its im2col loop on one thread
(about 206 ms per 14-channel call at 346x260, nine calls per network step). Here the bilinear
gather of every kernel tap is one ``grid_sample`` call (vectorised, multithreaded over the taps,
with autograd on input and offsets, and on any device) and the weighted sum over channels and taps
is one matmul. The semantics are torchvision's (and mmcv's): offset channel ``2k`` is Δy and
``2k + 1`` is Δx of kernel tap ``k = row * kw + col``; a sample at (y, x) reads bilinearly from the
zero-padded input, so it is 0 outside (-1, H) x (-1, W), exactly like ``padding_mode="zeros"``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def deform_conv2d(x: Tensor, offset: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """Deformable convolution, stride 1, dilation 1, "same" padding, one offset group.

    Args:
        x: ``[B, C, H, W]`` input features.
        offset: ``[B, 2 * kh * kw, H, W]`` sampling offsets in pixels, (Δy, Δx) per tap.
        weight: ``[O, C, kh, kw]`` kernel (odd kh, kw).
        bias: optional ``[O]``.

    Returns:
        ``[B, O, H, W]``; equals ``torchvision.ops.deform_conv2d(x, offset, weight, bias,
        padding=(kh // 2, kw // 2))`` up to float rounding.
    """
    b, c, h, w = x.shape
    o, _, kh, kw = weight.shape
    taps = kh * kw
    off = offset.view(b, taps, 2, h, w)
    dtype, device = x.dtype, x.device
    tap_y = (torch.arange(kh, dtype=dtype, device=device) - kh // 2).repeat_interleave(kw)
    tap_x = (torch.arange(kw, dtype=dtype, device=device) - kw // 2).repeat(kh)
    rows = torch.arange(h, dtype=dtype, device=device).view(1, 1, h, 1)
    cols = torch.arange(w, dtype=dtype, device=device).view(1, 1, 1, w)
    ys = rows + tap_y.view(1, taps, 1, 1) + off[:, :, 0]
    xs = cols + tap_x.view(1, taps, 1, 1) + off[:, :, 1]
    # grid_sample's align_corners=False pixel convention: pixel p sits at (2p + 1) / size - 1.
    grid = torch.stack(((2 * xs + 1) / w - 1, (2 * ys + 1) / h - 1), dim=-1)  # [B, taps, H, W, 2]
    # One sample per (batch, tap) so that grid_sample's batch-parallel CPU kernel uses every thread.
    source = x.unsqueeze(1).expand(b, taps, c, h, w).reshape(b * taps, c, h, w)
    sampled = F.grid_sample(source, grid.view(b * taps, h, w, 2), mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # [B * taps, C, H, W]
    columns = sampled.view(b, taps * c, h * w)
    kernel = weight.permute(0, 2, 3, 1).reshape(o, taps * c)  # tap-major, like ``columns``
    out = torch.matmul(kernel, columns)
    if bias is not None:
        out = out + bias.view(1, o, 1)
    return out.view(b, o, h, w)
