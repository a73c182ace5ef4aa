"""Deformable convolution (DCNv1): a bilinear gather of the kernel taps and their product with the kernel.

Why hand-written: ``torchvision.ops.deform_conv2d`` on CPU runs its im2col loop on one thread
(about 206 ms per 14-channel call at 346x260, nine calls per network step). Here the taps are
sampled in parallel and multiplied by the kernel in one pass or one matmul. Two paths exist:

* :func:`_columns_grid_sample` (any device, differentiable in input and offsets): one
  ``grid_sample`` call with one (batch, tap) pair per sample, so that its batch-parallel CPU
  kernel uses every thread;
* :func:`_deform_compiled` (CPU inference, no gradient): numba kernels over channels-last
  features, several times faster than ``grid_sample``. Float32 with channel counts in multiples of
  16 (a fused model's propagation chain, :meth:`fedetr.nn.model.MotionAwareHead.widen_propagation`)
  go through :func:`_fused_taps`, which samples each tap and multiplies it into the output in
  AVX-512-wide registers, four pixels at a time (no columns, no matmul: about half the time per
  step of the gather below); others are gathered into columns ``[B, H*W, taps*C]`` in bands of rows that stay
  in cache, then one matmul per band applies the kernel.
  The parallel loops run on torch's OpenMP workers (:mod:`fedetr.threads`).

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
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from torch import Tensor

from fedetr.nn.cpu_kernels import LANE_VECTOR, LANES, compiled_kernel_applies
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
        return _deform_compiled(x, offset.to(x.dtype), kernel, bias, kh, kw).permute(0, 3, 1, 2)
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


def _deform_compiled(x: Tensor, offset: Tensor, kernel: Tensor, bias: Tensor | None, kh: int, kw: int) -> Tensor:
    """``[B, H, W, O]`` deformable convolution by the numba kernels (CPU, no autograd).

    Float32 with ``C`` and ``O`` multiples of :data:`LANES`: :func:`_fused_taps`. Otherwise in bands
    of image rows: the gather fills one band's columns ``[rows * W, taps * C]`` (a reused buffer of
    about :data:`BAND_BYTES`, rows split over torch's threads) and one matmul with ``kernel``
    ``[O, taps * C]`` writes the band's outputs, while the columns are still in cache.
    """
    b, c, h, w = x.shape
    o = kernel.shape[0]
    features = x.detach().permute(0, 2, 3, 1).contiguous().numpy()  # [B, H, W, C]; free if channels-last
    # [B, 2 * taps, H, W] read in place, whatever the strides: a channel slice of the fused offset
    # predictor's planar output (a run of pixels of one tap side by side) or of a channels-last map
    off = offset.detach().numpy()
    out = torch.empty(b, h, w, o, dtype=x.dtype)
    if x.dtype == torch.float32 and c % LANES == 0 and o % LANES == 0:
        taps_first = kernel.detach().t().contiguous().numpy()  # [taps * C, O]
        shift = (bias.detach() if bias is not None else torch.zeros(o)).contiguous().numpy()
        run_parallel(_fused_taps, features, off, taps_first, shift, kh, kw, out.numpy(), 4 * torch.get_num_threads())
        return out
    taps = kh * kw
    band = max(1, min(h, BAND_BYTES // (w * taps * c * x.element_size())))
    columns = torch.empty(band * w, taps * c, dtype=x.dtype)
    weight_t = kernel.t()
    for n in range(b):
        for top in range(0, h, band):
            rows = min(band, h - top)
            cols = columns[: rows * w]
            run_parallel(_gather, features, off, kh, kw, cols.view(rows, w, taps, c).numpy(), n, top)
            torch.matmul(cols, weight_t, out=out[n, top:top + rows].view(rows * w, -1))
    if bias is not None:
        out += bias
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _tap_corners(offset, n, y, x, k, dy, dx, h, w, real):  # pragma: no cover - compiled
    """Where tap ``k`` (kernel position ``dy, dx`` from the centre) of pixel ``(y, x)`` samples:
    ``(inside, ya, yb, xa, xb, w0, w1, w2, w3)``, the rows and columns of its four corners and
    their bilinear weights (rounded to ``real``). Outside ``(-1, h) x (-1, w)`` the sample is 0
    (``inside`` False); a corner outside the image gets weight 0 and a clamped, valid index."""
    py = y + dy + np.float64(offset[n, 2 * k, y, x])
    px = x + dx + np.float64(offset[n, 2 * k + 1, y, x])
    zero = real(0.0)
    if not (py > -1.0 and py < h and px > -1.0 and px < w):
        return False, 0, 0, 0, 0, zero, zero, zero, zero
    fy = math.floor(py)
    fx = math.floor(px)
    ly = py - fy
    lx = px - fx
    y0 = int(fy)
    x0 = int(fx)
    w0 = real((1.0 - ly) * (1.0 - lx))
    w1 = real((1.0 - ly) * lx)
    w2 = real(ly * (1.0 - lx))
    w3 = real(ly * lx)
    if y0 >= 0 and x0 >= 0 and y0 + 1 < h and x0 + 1 < w:  # all four inside: most taps
        return True, y0, y0 + 1, x0, x0 + 1, w0, w1, w2, w3
    if y0 < 0:
        w0 = w1 = zero
    if y0 + 1 >= h:
        w2 = w3 = zero
    if x0 < 0:
        w0 = w2 = zero
    if x0 + 1 >= w:
        w1 = w3 = zero
    return True, max(y0, 0), min(y0 + 1, h - 1), max(x0, 0), min(x0 + 1, w - 1), w0, w1, w2, w3


@numba.njit(cache=True, nogil=True, parallel=True)
def _gather(features, offset, kh, kw, out, n, top):  # pragma: no cover - compiled
    """Fill ``out[r, x, k, :]`` with the samples of tap ``k`` at pixel ``(top + r, x)`` of image ``n``.

    The taps run as two nested loops, not ``k // kw`` and ``k % kw``: a 64-bit division per tap
    cost about a third of the gather.
    """
    _, h, w, c = features.shape
    real = features.dtype.type  # the corner weights are rounded to the features' precision
    for r in numba.prange(out.shape[0]):
        y = top + r
        for x in range(w):
            k = 0
            for ky in range(kh):
                for kx in range(kw):
                    inside, ya, yb, xa, xb, w0, w1, w2, w3 = _tap_corners(offset, n, y, x, k, ky - kh // 2,
                                                                          kx - kw // 2, h, w, real)
                    if not inside:
                        out[r, x, k, :] = 0.0
                    else:
                        for ch in range(c):
                            out[r, x, k, ch] = (w0 * features[n, ya, xa, ch] + w1 * features[n, ya, xb, ch]
                                                + w2 * features[n, yb, xa, ch] + w3 * features[n, yb, xb, ch])
                    k += 1


PIXELS = 4
"""Pixels of one image row that :func:`_fused_taps` takes through the taps together."""


@intrinsic
def _blend_and_apply(typingctx, acc, acc_at, acc_stride, feat, feat_at, corners, weights, kern, kern_at, kern_stride,
                     samples):
    """For each of :data:`PIXELS` pixels ``p``: ``acc[acc_at + p * acc_stride:+16] += v_p @ kern[rows]``,
    ``v_p = sum_q weights[4p + q] feat[corners[4p + q] + feat_at:+16]`` the bilinear sample of 16
    channels from its four corners, row ``j`` of ``kern`` (16 outputs) at ``kern_at + j * kern_stride``
    (flat float32 arrays, int64 ``corners``, ``samples`` a scratch of ``16 * PIXELS`` floats; indices
    are in range by construction: no checks).

    As LLVM vectors, so that the 16 channels stay in one register: numba's own vectoriser leaves
    16-long loops scalar (its SLP pass is off, and the loop vectoriser's 64-wide body skips a loop of
    16). The pixels share each kernel row's load and, above all, run independent chains of
    multiply-adds: one pixel's 16 dependent adds per tap left the core waiting on each result
    (``benchmarks/bench_kernels.py``: 9 steps at 346x260 97 - 109 ms one pixel at a time, 69 - 88
    four; Zen 5 VM). Each sample goes through ``samples`` so that its channels enter the
    multiply-adds as broadcast loads (load ports) rather than 16 register shuffles (one shuffle unit).
    """
    sig = types.void(acc, acc_at, acc_stride, feat, feat_at, corners, weights, kern, kern_at, kern_stride, samples)

    def codegen(context, builder, signature, args):
        acc_p, feat_p, corners_p, weights_p, kern_p, samples_p = (
            context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 3, 5, 6, 7, 10))
        i32, i64 = ir.IntType(32), ir.IntType(64)
        broadcast = ir.Constant(ir.VectorType(i32, LANES), [0] * LANES)
        contract = ("contract",)  # fused multiply-adds allowed

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def splat(scalar):
            lane0 = builder.insert_element(ir.Constant(LANE_VECTOR, ir.Undefined), scalar, ir.Constant(i32, 0))
            return builder.shuffle_vector(lane0, ir.Constant(LANE_VECTOR, ir.Undefined), broadcast)

        totals, acc_ptrs = [], []
        for p in range(PIXELS):
            sample = None
            for q in range(4 * p, 4 * p + 4):
                corner = builder.add(builder.load(builder.gep(corners_p, [ir.Constant(i64, q)])), args[4])
                term = builder.fmul(builder.load(vector_at(feat_p, corner), align=4),
                                    splat(builder.load(builder.gep(weights_p, [ir.Constant(i64, q)]))), flags=contract)
                sample = term if sample is None else builder.fadd(sample, term, flags=contract)
            builder.store(sample, vector_at(samples_p, ir.Constant(i64, p * LANES)), align=4)
            acc_ptrs.append(vector_at(acc_p, builder.add(args[1], builder.mul(args[2], ir.Constant(i64, p)))))
            totals.append(builder.load(acc_ptrs[-1], align=4))
        for j in range(LANES):
            row = builder.load(vector_at(kern_p, builder.add(args[8], builder.mul(args[9], ir.Constant(i64, j)))),
                               align=4)
            for p in range(PIXELS):
                channel = splat(builder.load(builder.gep(samples_p, [ir.Constant(i64, p * LANES + j)])))
                totals[p] = builder.fadd(totals[p], builder.fmul(channel, row, flags=contract), flags=contract)
        for total, ptr in zip(totals, acc_ptrs):
            builder.store(total, ptr, align=4)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _fused_taps(features, offset, kernel, bias, kh, kw, out, shares):  # pragma: no cover - compiled
    """``out[n, y, x] = bias + sum_k kernel_k^T sample_k(y, x)`` for float32 ``features``
    ``[B, H, W, C]``, ``kernel`` ``[taps * C, O]`` (tap-major), ``C`` and ``O`` multiples of
    :data:`LANES`; image rows in ``shares`` contiguous shares (one per parallel task), each row
    in blocks of :data:`PIXELS` pixels (the last block of a row repeats its last pixel, unstored).

    A tap that samples outside the image gets four zero corner weights (on valid corners): the
    features must be finite, as every activation of the network is.
    """
    b, h, w, c = features.shape
    o = out.shape[3]
    flat = features.reshape(-1)
    weights = kernel.reshape(-1)
    rows = b * h
    for share in numba.prange(shares):
        acc = np.empty(PIXELS * o, np.float32)
        corners = np.empty(4 * PIXELS, np.int64)
        corner_weights = np.empty(4 * PIXELS, np.float32)
        samples = np.empty(PIXELS * LANES, np.float32)
        for row in range(rows * share // shares, rows * (share + 1) // shares):
            n = row // h
            y = row % h
            for x0 in range(0, w, PIXELS):
                for p in range(PIXELS):
                    acc[p * o:(p + 1) * o] = bias
                k = 0
                for ky in range(kh):
                    for kx in range(kw):
                        for p in range(PIXELS):
                            _, ya, yb, xa, xb, w0, w1, w2, w3 = _tap_corners(
                                offset, n, y, min(x0 + p, w - 1), k, ky - kh // 2, kx - kw // 2, h, w, np.float32)
                            top, bottom = (n * h + ya) * w, (n * h + yb) * w
                            corners[4 * p] = (top + xa) * c
                            corners[4 * p + 1] = (top + xb) * c
                            corners[4 * p + 2] = (bottom + xa) * c
                            corners[4 * p + 3] = (bottom + xb) * c
                            corner_weights[4 * p] = w0
                            corner_weights[4 * p + 1] = w1
                            corner_weights[4 * p + 2] = w2
                            corner_weights[4 * p + 3] = w3
                        for cb in range(0, c, LANES):
                            for ob in range(0, o, LANES):
                                _blend_and_apply(acc, ob, o, flat, cb, corners, corner_weights, weights,
                                                 (k * c + cb) * o + ob, o, samples)
                        k += 1
                for p in range(min(PIXELS, w - x0)):
                    out[n, y, x0 + p, :] = acc[p * o:(p + 1) * o]
