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
  and rows of at least 16 pixels go through :func:`_fused_taps`: the bilinear corners of 16 pixels
  of a tap at once, in float32 like ``torchvision``'s (:func:`_block_corners`), then each sample
  multiplied into the output in 16-float vectors, eight pixels at a time (four without AVX-512; no columns, no
  matmul: about half the time per step of the gather below); others are gathered into columns
  ``[B, H*W, taps*C]`` in bands of rows that stay in cache (corners in float64), then one matmul
  per band applies the kernel.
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
from numba.core import cgutils
from numba.extending import intrinsic
from torch import Tensor

from fedetr.nn.cpu_kernels import LANE_VECTOR, LANES, WIDE_REGISTERS, compiled_kernel_applies, flat_span
from fedetr.threads import run_parallel


def deform_conv2d(x: Tensor, offset: Tensor, weight: Tensor, bias: Tensor | None = None, *, relu: bool = False,
                  channel_sums: Tensor | None = None) -> Tensor:
    """Deformable convolution, stride 1, dilation 1, "same" padding, one offset group.

    Args:
        x: ``[B, C, H, W]`` input features (any memory format).
        offset: ``[B, 2 * kh * kw, H, W]`` sampling offsets in pixels, (Δy, Δx) per tap.
        weight: ``[O, C, kh, kw]`` kernel (odd kh, kw).
        bias: optional ``[O]``.
        relu: apply a ReLU to the result (the compiled kernels as they store it).
        channel_sums: optional float64 ``[B, O]`` tensor that receives each output channel's sum over
            the pixels (of the ReLU'd result with ``relu``): the fused-taps kernel adds them up as it
            stores the outputs, so that a squeeze-excitation needs no pass over them.

    Returns:
        ``[B, O, H, W]``; equals ``torchvision.ops.deform_conv2d(x, offset, weight, bias,
        padding=(kh // 2, kw // 2))`` up to float rounding. CPU inference returns it in
        channels-last memory (what the next deformable step reads), otherwise contiguous.
    """
    b, c, h, w = x.shape
    o, _, kh, kw = weight.shape
    if channel_sums is not None and (channel_sums.shape != (b, o) or channel_sums.dtype != torch.float64):
        raise ValueError(f"channel_sums must be a float64 tensor of shape {(b, o)}, got {channel_sums.dtype} "
                         f"{tuple(channel_sums.shape)}")
    kernel = weight.permute(0, 2, 3, 1).reshape(o, kh * kw * c)  # tap-major, channel-minor, like columns
    if compiled_kernel_applies(x, offset, dtypes=(torch.float32, torch.float64)):
        return _deform_compiled(x, offset.to(x.dtype), kernel, bias, kh, kw, relu, channel_sums).permute(0, 3, 1, 2)
    y = torch.matmul(kernel, _columns_grid_sample(x, offset, kh, kw).transpose(1, 2))  # [B, O, H*W]
    if bias is not None:
        y = y + bias.view(1, o, 1)
    y = y.view(b, o, h, w).relu() if relu else y.view(b, o, h, w)
    if channel_sums is not None:
        channel_sums.copy_(y.detach().sum(dim=(2, 3), dtype=torch.float64))
    return y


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


def _deform_compiled(x: Tensor, offset: Tensor, kernel: Tensor, bias: Tensor | None, kh: int, kw: int,
                     relu: bool = False, channel_sums: Tensor | None = None) -> Tensor:
    """``[B, H, W, O]`` deformable convolution by the numba kernels (CPU, no autograd), ReLU'd where
    ``relu``, its channels' sums into ``channel_sums`` ``[B, O]`` (float64) if given.

    Float32 with ``C`` and ``O`` multiples of :data:`LANES` and ``W >= 16``: :func:`_fused_taps`
    (offsets whose pixels are not side by side in memory, such as a channels-last map's, are copied
    into planar memory first). Otherwise in bands
    of image rows: the gather fills one band's columns ``[rows * W, taps * C]`` (a reused buffer of
    about :data:`BAND_BYTES`, rows split over torch's threads) and one matmul with ``kernel``
    ``[O, taps * C]`` writes the band's outputs, while the columns are still in cache.
    """
    b, c, h, w = x.shape
    o = kernel.shape[0]
    features = x.detach().permute(0, 2, 3, 1).contiguous().numpy()  # [B, H, W, C]; free if channels-last
    # [B, 2 * taps, H, W] read in place: by the fused taps a channel slice of the fused offset
    # predictor's planar output (16 pixels of one tap are one vector load), by the gather any strides
    out = torch.empty(b, h, w, o, dtype=x.dtype)
    if (x.dtype == torch.float32 and c % LANES == 0 and o % LANES == 0 and w >= LANES
            and b * h * w * c < 2 ** 31):  # the block corners are int32 feature indices
        planar = offset.detach() if offset.stride(3) == 1 else offset.detach().contiguous()
        taps_first = kernel.detach().t().contiguous().numpy()  # [taps * C, O]
        shift = (bias.detach() if bias is not None else torch.zeros(o)).contiguous().numpy()
        shares = 4 * torch.get_num_threads()
        sums = np.zeros((shares, b, o) if channel_sums is not None else (0, 0, 0), np.float64)
        run_parallel(_fused_taps, features, flat_span(planar), np.array(planar.stride(), np.int64), taps_first,
                     shift, kh, kw, relu, out.numpy(), sums, shares)
        if channel_sums is not None:
            channel_sums.copy_(torch.from_numpy(sums.sum(axis=0)))
        return out
    off = offset.detach().numpy()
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
    if relu:
        out.relu_()
    if channel_sums is not None:
        channel_sums.copy_(out.sum(dim=(1, 2), dtype=torch.float64))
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


def _splat(builder: ir.IRBuilder, scalar: ir.Value, vector_type: ir.VectorType = LANE_VECTOR) -> ir.Value:
    """LLVM IR: ``scalar`` in every lane of a ``vector_type``. The twin of
    :func:`fedetr.nn.cpu_kernels._splat`, kept here on purpose: numba's on-disk cache keys a kernel on
    its own source file, so IR written by another module's helper could go stale after an edit."""
    lane0 = builder.insert_element(ir.Constant(vector_type, ir.Undefined), scalar, ir.Constant(ir.IntType(32), 0))
    same = ir.Constant(ir.VectorType(ir.IntType(32), vector_type.count), [0] * vector_type.count)
    return builder.shuffle_vector(lane0, ir.Constant(vector_type, ir.Undefined), same)


PIXELS = 8 if WIDE_REGISTERS else 4
"""Pixels of one image row that :func:`_blend_and_apply` takes through a tap together, one accumulator each
(:func:`~fedetr.nn.cpu_kernels.wide_vector_registers`; on a Zen 3 VM without AVX-512, ``bench_kernels.py``'s 9 steps
at 16 channels: 100 ms with 8, 69 ms with 4)."""
_LANE_INTS = ir.VectorType(ir.IntType(32), LANES)


@intrinsic
def _block_corners(typingctx, offset, dy_at, dx_at, tap_y, tap_x, h, w, c, image_row, corners,
                   weights):  # pragma: no cover - compiled
    """Where one tap of 16 pixels of a row samples: ``corners[q * 16 + i]`` (int32 flat indices of
    the features ``[B, H, W, C]``) and ``weights[q * 16 + i]`` of the four bilinear corners ``q`` of
    pixel ``i``, as :func:`_tap_corners` decides them, in float32 as ``torchvision`` computes them.

    ``offset[dy_at + i]``, ``offset[dx_at + i]`` are the pixels' Δy and Δx; ``tap_y = y + dy`` and
    ``tap_x = x0 + dx`` the tap's position for the first pixel ``x0``; ``image_row = n * H``.
    LLVM vector code on 16 lanes (one pixel per lane): the scalar corners took about half of each
    step's time.
    """
    sig = types.void(offset, dy_at, dx_at, tap_y, tap_x, h, w, c, image_row, corners, weights)

    def codegen(context, builder, signature, args):
        off_p, corners_p, weights_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                       for i in (0, 9, 10))
        i32, i64 = ir.IntType(32), ir.IntType(64)
        same = ir.Constant(_LANE_INTS, [0] * LANES)

        def vector_at(base, index, vector_type):
            return builder.bitcast(builder.gep(base, [index]), vector_type.as_pointer())

        def ints(arg):
            return _splat(builder, builder.trunc(arg, i32), _LANE_INTS)

        def floats(value):
            return ir.Constant(LANE_VECTOR, [value] * LANES)

        def pick(condition, a, b):
            return builder.select(condition, a, b)

        floor = cgutils.get_or_insert_function(builder.module, ir.FunctionType(LANE_VECTOR, [LANE_VECTOR]),
                                               f"llvm.floor.v{LANES}f32")
        h_, w_ = ints(args[5]), ints(args[6])
        ys = builder.sitofp(ints(args[3]), LANE_VECTOR)
        xs = builder.sitofp(builder.add(ints(args[4]), ir.Constant(_LANE_INTS, list(range(LANES)))), LANE_VECTOR)
        py = builder.fadd(ys, builder.load(vector_at(off_p, args[1], LANE_VECTOR), align=4))
        px = builder.fadd(xs, builder.load(vector_at(off_p, args[2], LANE_VECTOR), align=4))
        # outside (-1, H) x (-1, W) (NaN included: ordered compares) the sample is 0
        inside = builder.and_(
            builder.and_(builder.fcmp_ordered(">", py, floats(-1.0)),
                         builder.fcmp_ordered("<", py, builder.sitofp(h_, LANE_VECTOR))),
            builder.and_(builder.fcmp_ordered(">", px, floats(-1.0)),
                         builder.fcmp_ordered("<", px, builder.sitofp(w_, LANE_VECTOR))))
        py, px = pick(inside, py, floats(0.0)), pick(inside, px, floats(0.0))
        fy, fx = builder.call(floor, [py]), builder.call(floor, [px])
        ly, lx = builder.fsub(py, fy), builder.fsub(px, fx)
        hy, hx = builder.fsub(floats(1.0), ly), builder.fsub(floats(1.0), lx)
        y0, x0 = builder.fptosi(fy, _LANE_INTS), builder.fptosi(fx, _LANE_INTS)
        one = ir.Constant(_LANE_INTS, [1] * LANES)
        y1, x1 = builder.add(y0, one), builder.add(x0, one)
        top_valid = builder.and_(inside, builder.icmp_signed(">=", y0, same))
        bottom_valid = builder.and_(inside, builder.icmp_signed("<", y1, h_))
        left_valid, right_valid = builder.icmp_signed(">=", x0, same), builder.icmp_signed("<", x1, w_)
        # a corner outside the image: weight 0 on a clamped, valid index
        rows = [builder.mul(builder.add(ints(args[8]), row), w_) for row in (
            pick(top_valid, y0, same), pick(builder.icmp_signed("<", y1, h_), y1, builder.sub(h_, one)))]
        cols = [pick(left_valid, x0, same), pick(right_valid, x1, builder.sub(w_, one))]
        valid = [(top_valid, hy), (bottom_valid, ly)]
        across = [(left_valid, hx), (right_valid, lx)]
        for q in range(4):
            (row_ok, wy), (col_ok, wx) = valid[q // 2], across[q % 2]
            index = builder.mul(builder.add(rows[q // 2], cols[q % 2]), ints(args[7]))
            weight = pick(builder.and_(row_ok, col_ok), builder.fmul(wy, wx), floats(0.0))
            builder.store(index, vector_at(corners_p, ir.Constant(i64, q * LANES), _LANE_INTS), align=4)
            builder.store(weight, vector_at(weights_p, ir.Constant(i64, q * LANES), LANE_VECTOR), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _blend_and_apply(typingctx, acc, acc_stride, feat, feat_at, corners, weights, first, taps, kern, kern_at,
                     kern_tap_stride, kern_stride, samples):  # pragma: no cover - compiled
    """For each of :data:`PIXELS` pixels ``p`` and each tap ``t < taps``:
    ``acc[p * acc_stride:+16] += v_pt @ kern[rows of t]``, ``v_pt = sum_q w feat[corner + feat_at:+16]``
    the bilinear sample of 16 channels from its four corners (``corner``, ``w`` at
    ``64 t + 16 q + first + p`` of ``corners``, int32, and ``weights``, as :func:`_block_corners`
    writes them for tap ``t``), row ``j`` of ``kern`` (16 outputs) at
    ``kern_at + t * kern_tap_stride + j * kern_stride`` (flat float32 arrays, ``samples`` a scratch of
    ``16 * PIXELS`` floats; indices are in range by construction: no checks).

    As LLVM vectors, so that the 16 channels stay in one register: numba's own vectoriser leaves
    16-long loops scalar (its SLP pass is off, and the loop vectoriser's 64-wide body skips a loop of
    16). The pixels share each kernel row's load and run independent chains of multiply-adds (one
    pixel's 16 dependent adds per tap left the core waiting on each result: ``bench_kernels.py``, 9
    steps at 346x260 97 - 109 ms one pixel at a time, 69 - 88 four; Zen 5 VM); their totals stay in
    registers through all the taps (a loop here, not one call per tap with the totals going through
    memory: the 9 steps at 346x260 61.6 -> 47.3 ms, ``benchmarks/bench_against.py`` against 92aecd4,
    Zen 5 VM). Each sample goes through ``samples``
    so that its channels enter the multiply-adds as broadcast loads rather than register shuffles.
    :data:`PIXELS` at a time: with AVX-512 eight (the 9 steps in the network 68.1 -> 47.3 ms against four,
    ``bench_against.py`` against 550174a, Zen 5 VM; 3 - 5 % on random offsets alone; sixteen slower), without
    it four (eight totals of two registers each fill AVX2's sixteen and spill).
    """
    sig = types.void(acc, acc_stride, feat, feat_at, corners, weights, first, taps, kern, kern_at, kern_tap_stride,
                     kern_stride, samples)

    def codegen(context, builder, signature, args):
        acc_p, feat_p, corners_p, weights_p, kern_p, samples_p = (
            context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 2, 4, 5, 8, 12))
        i64 = ir.IntType(64)
        contract = ("contract",)  # fused multiply-adds allowed

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        acc_ptrs = [vector_at(acc_p, builder.mul(args[1], ir.Constant(i64, p))) for p in range(PIXELS)]
        starts = [builder.load(ptr, align=4) for ptr in acc_ptrs]
        entry = builder.block
        loop = builder.append_basic_block("taps")
        done = builder.append_basic_block("store")
        builder.branch(loop)
        builder.position_at_end(loop)
        tap = builder.phi(i64)
        tap.add_incoming(ir.Constant(i64, 0), entry)
        phis = []
        for start in starts:
            phi = builder.phi(LANE_VECTOR)
            phi.add_incoming(start, entry)
            phis.append(phi)
        totals = list(phis)
        corner_base = builder.add(builder.mul(tap, ir.Constant(i64, 4 * LANES)), args[6])
        kern_base = builder.add(args[9], builder.mul(tap, args[10]))
        for p in range(PIXELS):
            sample = None
            for q in range(4):
                at = builder.add(corner_base, ir.Constant(i64, q * LANES + p))
                corner = builder.add(builder.sext(builder.load(builder.gep(corners_p, [at])), i64), args[3])
                term = builder.fmul(builder.load(vector_at(feat_p, corner), align=4),
                                    _splat(builder, builder.load(builder.gep(weights_p, [at]))), flags=contract)
                sample = term if sample is None else builder.fadd(sample, term, flags=contract)
            builder.store(sample, vector_at(samples_p, ir.Constant(i64, p * LANES)), align=4)
        for j in range(LANES):
            row = builder.load(vector_at(kern_p, builder.add(kern_base, builder.mul(args[11], ir.Constant(i64, j)))),
                               align=4)
            for p in range(PIXELS):
                channel = _splat(builder, builder.load(builder.gep(samples_p, [ir.Constant(i64, p * LANES + j)])))
                totals[p] = builder.fadd(totals[p], builder.fmul(channel, row, flags=contract), flags=contract)
        following = builder.add(tap, ir.Constant(i64, 1))
        tap.add_incoming(following, builder.block)
        for phi, total in zip(phis, totals):
            phi.add_incoming(total, builder.block)
        builder.cbranch(builder.icmp_signed("<", following, args[7]), loop, done)
        builder.position_at_end(done)
        for total, ptr in zip(totals, acc_ptrs):
            builder.store(total, ptr, align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _store_lanes(typingctx, dst, dst_at, src, src_at, relu, sums, sums_at, add):  # pragma: no cover - compiled
    """``v = src[src_at:+16]`` (``max(v, 0)`` where ``relu``) stored at ``dst[dst_at:+16]``, and added
    to ``sums[sums_at:+16]`` where ``add`` (flat float32 arrays, in range by construction)."""
    sig = types.void(dst, dst_at, src, src_at, relu, sums, sums_at, add)

    def codegen(context, builder, signature, args):
        dst_p, src_p, sums_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                for i in (0, 2, 5))

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def truth(flag):
            return builder.icmp_unsigned("!=", flag, ir.Constant(flag.type, 0))

        value = builder.load(vector_at(src_p, args[3]), align=4)
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
        rectified = builder.select(builder.fcmp_ordered(">", value, zero), value, zero)
        value = builder.select(truth(args[4]), rectified, value)
        builder.store(value, vector_at(dst_p, args[1]), align=4)
        with builder.if_then(truth(args[7])):
            total = vector_at(sums_p, args[6])
            builder.store(builder.fadd(builder.load(total, align=4), value), total, align=4)
        return context.get_dummy_value()

    return sig, codegen


OFFSETS_AHEAD = 32
"""Pixels ahead along the row at which :func:`_fused_taps` prefetches each offset plane: the 9 steps at 346x260
took 15 % less time with it (the offsets are read once, 18 planes a step, and their loads otherwise stalled the
blocks' corner arithmetic; Zen 3 VM, 16 / 64 pixels about the same)."""


@intrinsic
def _prefetch(typingctx, array, at):  # pragma: no cover - compiled
    """Prefetch the cache line of ``array[at]`` (flat) for reading (``llvm.prefetch``; never faults). The twin
    of :func:`fedetr.nn.cpu_kernels._prefetch`, kept here on purpose, as :func:`_splat`."""
    sig = types.void(array, at)

    def codegen(context, builder, signature, args):
        byte_pointer = ir.IntType(8).as_pointer()
        base = context.make_array(signature.args[0])(context, builder, args[0]).data
        i32 = ir.IntType(32)
        prefetch = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte_pointer, i32, i32, i32]), "llvm.prefetch.p0i8")
        builder.call(prefetch, [builder.bitcast(builder.gep(base, [args[1]]), byte_pointer), ir.Constant(i32, 0),
                                ir.Constant(i32, 3), ir.Constant(i32, 1)])  # read, keep in all levels, data
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _fused_taps(features, offset, offset_strides, kernel, bias, kh, kw, relu, out, sums,
                shares):  # pragma: no cover - compiled
    """``out[n, y, x] = bias + sum_k kernel_k^T sample_k(y, x)`` (ReLU'd where ``relu``; each share's
    channel sums per image into ``sums`` ``[shares, B, O]`` float64 unless it is empty) for float32 ``features``
    ``[B, H, W, C]``, ``offset`` the flat span of a ``[B, 2 * taps, H, W]`` tensor with
    ``offset_strides`` (unit pixel stride), ``kernel`` ``[taps * C, O]`` (tap-major), ``C`` and
    ``O`` multiples of :data:`LANES`, ``W >= 16``; image rows in ``shares`` contiguous shares
    (one per parallel task), each row in blocks of 16 pixels (the last block starts at ``W - 16``,
    overlapping the one before it: the same values written twice), all taps' corners for the whole
    block first (:func:`_block_corners`), then :data:`PIXELS` pixels at a time through all the taps.

    A tap that samples outside the image gets four zero corner weights (on valid corners): the
    features must be finite, as every activation of the network is.
    """
    b, h, w, c = features.shape
    o = out.shape[3]
    taps = kh * kw
    flat = features.reshape(-1)
    weights = kernel.reshape(-1)
    batch_stride, channel_stride, row_stride = offset_strides[0], offset_strides[1], offset_strides[2]
    rows = b * h
    flat_out = out.reshape(-1)
    with_sums = sums.size > 0
    for share in numba.prange(shares):
        acc = np.empty(LANES * o, np.float32)
        row_sums = np.zeros(o, np.float32)  # float32 over one row, float64 across rows
        corners = np.empty(4 * LANES * taps, np.int32)  # per tap, as _block_corners writes them
        corner_weights = np.empty(4 * LANES * taps, np.float32)
        samples = np.empty(PIXELS * LANES, np.float32)
        for row in range(rows * share // shares, rows * (share + 1) // shares):
            n = row // h
            y = row % h
            for block in range(0, w, LANES):
                x0 = min(block, w - LANES)
                for p in range(LANES):
                    acc[p * o:(p + 1) * o] = bias
                ahead = n * batch_stride + y * row_stride + min(x0 + OFFSETS_AHEAD, w - 1)
                for plane in range(2 * taps):
                    _prefetch(offset, ahead + plane * channel_stride)
                k = 0
                for ky in range(kh):
                    for kx in range(kw):
                        dy_at = n * batch_stride + 2 * k * channel_stride + y * row_stride + x0
                        _block_corners(offset, dy_at, dy_at + channel_stride, y + ky - kh // 2, x0 + kx - kw // 2,
                                       h, w, c, n * h, corners[k * 4 * LANES:], corner_weights[k * 4 * LANES:])
                        k += 1
                for first in range(0, LANES, PIXELS):
                    for cb in range(0, c, LANES):
                        for ob in range(0, o, LANES):
                            _blend_and_apply(acc[first * o + ob:], o, flat, cb, corners, corner_weights, first, taps,
                                             weights, cb * o + ob, c * o, o, samples)
                for p in range(LANES):
                    at = ((n * h + y) * w + x0 + p) * o
                    counted = with_sums and x0 + p >= block  # the last block's overlap is already counted
                    for ob in range(0, o, LANES):
                        _store_lanes(flat_out, at + ob, acc, p * o + ob, relu, row_sums, ob, counted)
            if with_sums:
                for j in range(o):
                    sums[share, n, j] += row_sums[j]
                    row_sums[j] = 0.0
