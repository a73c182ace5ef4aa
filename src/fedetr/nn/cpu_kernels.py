"""Compiled CPU inference kernels: softmax attention with heads of two channels, the ConvLSTM update.

Why hand-written (attention): the released CMT block has 8 heads of 2 channels over 336 keys at 346x260.
Torch's fused ``scaled_dot_product_attention`` runs that as blocked GEMMs with an inner dimension
of 2, about 300-400 ms per interval on 2 cores, where the work is really 242 M exponentials. The
kernel here takes each query through all keys in one vectorised loop (score, polynomial ``exp``,
and the three running sums stay in registers) and never stores the ``[L, S]`` matrix: equal to
exact attention within float32 rounding; at the released shape 1.4x faster than SDPA on 2 cores
and 2x on one (``benchmarks/bench_kernels.py``, Intel VM).

Why hand-written (ConvLSTM): its update is ten elementwise torch operations on channel slices of
the gates, about 15 ms per 346x260 step on 2 cores; :func:`lstm_residual_step` does it in one pass
over the pixels (2 ms, Zen 5 VM).

The parallel loops run on torch's OpenMP workers (:mod:`fedetr.threads`).
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from llvmlite import ir
from numba import types
from numba.extending import intrinsic
from torch import Tensor

from fedetr.threads import run_parallel

KERNEL_HEAD_DIM = 2
"""Heads of this many channels use :func:`two_channel_attention`; others torch's SDPA."""
_LOG2E = np.float32(1.4426950408889634)


def compiled_kernel_applies(*tensors: Tensor, dtypes: tuple[torch.dtype, ...] = (torch.float32,)) -> bool:
    """Whether the compiled CPU kernels (here and :mod:`fedetr.nn.deform`'s) can take these:
    CPU tensors of ``dtypes``, no gradient to track, no tracing or compiling (the kernels are opaque
    to both)."""
    return (all(t.device.type == "cpu" and t.dtype in dtypes for t in tensors)
            and not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
            and not (torch.jit.is_tracing() or torch.compiler.is_compiling()))


def two_channel_attention(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """``softmax(q kᵀ / sqrt(2)) v`` for float32 CPU tensors ``[B, heads, L, 2]`` / ``[B, heads, S, 2]``.

    No autograd. Returns a new contiguous ``[B, heads, L, 2]``.
    """
    b, heads, length, d = q.shape
    if d != KERNEL_HEAD_DIM or k.shape[-1] != d or v.shape[-1] != d:
        raise ValueError(f"heads must have {KERNEL_HEAD_DIM} channels, got q {tuple(q.shape)}, "
                         f"k {tuple(k.shape)}, v {tuple(v.shape)}")
    qn = q.detach().reshape(b * heads, length, d).contiguous().numpy()
    kn = (k.detach() * d ** -0.5).reshape(b * heads, -1, d).contiguous().numpy()
    vn = v.detach().reshape(b * heads, -1, d).contiguous().numpy()
    out = torch.empty(b, heads, length, d, dtype=q.dtype)
    run_parallel(_attention, qn, kn, vn, out.view(b * heads, length, d).numpy(), torch.get_num_threads())
    return out


@intrinsic
def _pow2(typingctx, n):  # pragma: no cover - compiled
    """``2.0 ** n`` as float32 for int32 ``-126 <= n <= 127``: ``n + 127`` shifted into the exponent
    bits, one bit cast (numba has none for scalars; the kernel's earlier int32 view of a float32
    array cost a separate pass over memory)."""
    sig = types.float32(types.int32)

    def codegen(context, builder, signature, args):
        i32 = ir.IntType(32)
        bits = builder.shl(builder.add(args[0], ir.Constant(i32, 127)), ir.Constant(i32, 23))
        return builder.bitcast(bits, ir.FloatType())

    return sig, codegen


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp(s):  # pragma: no cover - compiled
    """``exp(s)`` for float32 ``s <= 88``, relative error below 2e-7; 0 below about -87.

    ``exp(s) = 2^y``, ``y = s log2(e)`` split as ``n + f`` with ``n = round(y)``, ``|f| <= 1/2``;
    ``2^f`` by its degree-6 Taylor polynomial. ``y`` is clamped at -126 (the smallest normal
    exponent), which only matters for terms 1e-38 below the largest.
    """
    y = np.maximum(s * _LOG2E, np.float32(-126.0))
    n = np.floor(y + np.float32(0.5))
    f = y - n
    p = np.float32(1.5403530393381606e-4)
    p = p * f + np.float32(1.3333558146428443e-3)
    p = p * f + np.float32(9.6181291076284772e-3)
    p = p * f + np.float32(5.5504108664821580e-2)
    p = p * f + np.float32(2.4022650695910071e-1)
    p = p * f + np.float32(6.9314718055994531e-1)
    return (p * f + np.float32(1.0)) * _pow2(np.int32(n))


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _weighted_sums(q0, q1, k0, k1, v0, v1, shift):  # pragma: no cover - compiled
    """``(Σ e_j, Σ e_j v0_j, Σ e_j v1_j)`` with ``e_j = exp(q0 k0_j + q1 k1_j - shift)``."""
    total = np.float32(0.0)
    acc0 = np.float32(0.0)
    acc1 = np.float32(0.0)
    for j in range(k0.shape[0]):
        e = _exp(q0 * k0[j] + q1 * k1[j] - shift)
        total += e
        acc0 += e * v0[j]
        acc1 += e * v1[j]
    return total, acc0, acc1


@numba.njit(cache=True, nogil=True, fastmath=True)
def _attention_rows(q, k, v, out, row_start, row_stop):  # pragma: no cover - compiled
    """``out[r, i] = softmax_j(q[r, i] . k[r, j]) v[r]`` for rows ``row_start <= r * L + i < row_stop``.

    The softmax shift is the cheap upper bound ``sum_c max_j q_c k_jc`` of the scores (exact
    arithmetic for any shift that neither overflows nor underflows the largest term); when the
    weights sum below 1e-20 the bound was too loose and the query is redone with the true maximum.
    """
    length = q.shape[1]
    n_keys = k.shape[1]
    k0 = np.empty(n_keys, np.float32)
    k1 = np.empty(n_keys, np.float32)
    v0 = np.empty(n_keys, np.float32)
    v1 = np.empty(n_keys, np.float32)
    current = -1
    k0_max = k0_min = k1_max = k1_min = np.float32(0.0)
    for row in range(row_start, row_stop):
        r = row // length
        i = row % length
        if r != current:  # a new (batch, head): its keys and values as channel planes
            for j in range(n_keys):
                k0[j] = k[r, j, 0]
                k1[j] = k[r, j, 1]
                v0[j] = v[r, j, 0]
                v1[j] = v[r, j, 1]
            k0_max, k0_min, k1_max, k1_min = k0.max(), k0.min(), k1.max(), k1.min()
            current = r
        q0 = q[r, i, 0]
        q1 = q[r, i, 1]
        shift = q0 * (k0_max if q0 >= 0 else k0_min) + q1 * (k1_max if q1 >= 0 else k1_min)
        total, acc0, acc1 = _weighted_sums(q0, q1, k0, k1, v0, v1, shift)
        if total < np.float32(1e-20):
            shift = q0 * k0[0] + q1 * k1[0]
            for j in range(1, n_keys):
                shift = max(shift, q0 * k0[j] + q1 * k1[j])
            total, acc0, acc1 = _weighted_sums(q0, q1, k0, k1, v0, v1, shift)
        inv = np.float32(1.0) / total
        out[r, i, 0] = acc0 * inv
        out[r, i, 1] = acc1 * inv


@numba.njit(cache=True, nogil=True, parallel=True)
def _attention(q, k, v, out, shares):  # pragma: no cover - compiled
    """:func:`_attention_rows` over all rows in ``shares`` contiguous shares (one per thread)."""
    rows = q.shape[0] * q.shape[1]
    for t in numba.prange(shares):
        _attention_rows(q, k, v, out, rows * t // shares, rows * (t + 1) // shares)


def lstm_residual_step(gates: Tensor, c: Tensor, x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """ConvLSTM update plus residual for float32 CPU tensors, no autograd: ``(x + h', h', c')``.

    ``gates`` ``[B, 4F, H, W]`` are the pre-activations in the order i, f, o, g (as
    :func:`fedetr.nn.model.lstm_cell`); ``c`` and ``x`` are ``[B, F, H, W]``. ``c' = σ(f) c + σ(i) tanh(g)``,
    ``h' = σ(o) tanh(c')``, within 1e-6 of the torch formulation. The outputs are new channels-last
    tensors; channels-last inputs are read in place.
    """
    b, f, h, w = c.shape
    if gates.shape != (b, 4 * f, h, w) or x.shape != c.shape:
        raise ValueError(f"gates {tuple(gates.shape)} must be [B, 4F, H, W] for c and x {tuple(c.shape)}, "
                         f"{tuple(x.shape)}")

    def pixels(t: Tensor):  # [B * H * W, channels] view of a channels-last tensor (else a copy)
        return t.detach().permute(0, 2, 3, 1).reshape(-1, t.shape[1]).numpy()

    outputs = [torch.empty_like(c, memory_format=torch.channels_last) for _ in range(3)]
    run_parallel(_lstm_residual, pixels(gates), pixels(c), pixels(x), *(pixels(t) for t in outputs))
    return outputs[0], outputs[1], outputs[2]


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _sigmoid(s):  # pragma: no cover - compiled
    """``1 / (1 + exp(-s))`` for float32 ``s``; exp's argument clamped at 88 (the result is then 0)."""
    return np.float32(1.0) / (np.float32(1.0) + _exp(np.minimum(-s, np.float32(88.0))))


@numba.njit(cache=True, nogil=True, fastmath=True, parallel=True)
def _lstm_residual(gates, c, x, y_out, h_out, c_out):  # pragma: no cover - compiled
    """Per pixel row of ``[pixels, channels]`` arrays: the update of :func:`lstm_residual_step`
    (``tanh(s) = 2 σ(2 s) - 1``)."""
    f = c.shape[1]
    two = np.float32(2.0)
    one = np.float32(1.0)
    for i in numba.prange(c.shape[0]):
        for k in range(f):
            cell = (_sigmoid(gates[i, f + k]) * c[i, k]
                    + _sigmoid(gates[i, k]) * (two * _sigmoid(two * gates[i, 3 * f + k]) - one))
            hidden = _sigmoid(gates[i, 2 * f + k]) * (two * _sigmoid(two * cell) - one)
            c_out[i, k] = cell
            h_out[i, k] = hidden
            y_out[i, k] = x[i, k] + hidden
