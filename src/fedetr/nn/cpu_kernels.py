"""Compiled CPU inference kernels: softmax attention with tiny heads, and the row-band runner.

Why hand-written: the released CMT block has 8 heads of dimension 2 over 336 keys at 346x260.
Torch's fused ``scaled_dot_product_attention`` runs that as blocked GEMMs with an inner dimension
of 2, about 400 ms per interval on 2 cores, where the work is really 242 M exponentials. The
kernel here streams each query's scores through a vectorised polynomial ``exp`` and never
stores the ``[L, S]`` matrix: about twice faster, equal within float32 rounding.

Kernels release the GIL and run in row bands on Python threads (:func:`run_in_bands`); a numba
``parallel=True`` kernel would bring its own OpenMP pool, whose spinning threads fight torch's
pool for the cores (twice slower end to end on 2 cores).
"""

from __future__ import annotations

import functools
from concurrent.futures import ThreadPoolExecutor
from typing import Callable

import numba
import numpy as np
import torch
from torch import Tensor

MAX_HEAD_DIM = 4
"""Head dimensions up to this use :func:`small_head_attention`; larger ones suit GEMMs better."""
_LOG2E = np.float32(1.4426950408889634)


def run_in_bands(kernel: Callable, rows: int, *args) -> None:
    """Call ``kernel(*args, lo, hi)`` over ``torch.get_num_threads()`` bands of ``range(rows)``.

    The kernel must release the GIL (``nogil=True``) and write disjoint outputs per band.
    """
    threads = max(1, min(torch.get_num_threads(), rows))
    if threads == 1:
        kernel(*args, 0, rows)
        return
    bounds = [rows * i // threads for i in range(threads + 1)]
    jobs = [_pool(threads).submit(kernel, *args, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
    for job in jobs:
        job.result()


@functools.lru_cache(maxsize=4)
def _pool(threads: int) -> ThreadPoolExecutor:
    return ThreadPoolExecutor(threads, thread_name_prefix="fedetr-kernel")


def small_head_attention(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """``softmax(q kᵀ / sqrt(d)) v`` for float32 CPU tensors ``[B, heads, L, d]`` / ``[B, heads, S, d]``.

    No autograd; meant for ``d <= MAX_HEAD_DIM``. Returns a new contiguous ``[B, heads, L, d]``.
    """
    b, heads, length, d = q.shape
    qn = q.detach().reshape(b * heads, length, d).contiguous().numpy()
    kn = (k.detach() * d ** -0.5).reshape(b * heads, -1, d).contiguous().numpy()
    vn = v.detach().reshape(b * heads, -1, d).contiguous().numpy()
    out = torch.empty(b, heads, length, d, dtype=q.dtype)
    run_in_bands(_attention_rows, b * heads * length, qn, kn, vn, out.view(b * heads, length, d).numpy())
    return out


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp_scores(kt, qv, shift, score, mantissa, exponent):  # pragma: no cover - compiled
    """``mantissa[j] * 2^(exponent[j] - 127) = exp(qv . kt[:, j] - shift)`` for every key ``j``.

    ``exp(s) = 2^y``, ``y = s log2(e)`` split as ``n + f`` with ``n = round(y)``, ``|f| <= 1/2``;
    ``2^f`` by its degree-6 Taylor polynomial (relative error below 2e-7). ``y`` is clamped at
    -126 (the smallest normal exponent), which only matters for terms 1e-38 below the largest.
    """
    d, n_keys = kt.shape
    for j in range(n_keys):
        score[j] = -shift
    for c in range(d):
        qc = qv[c]
        for j in range(n_keys):
            score[j] += qc * kt[c, j]
    for j in range(n_keys):
        y = np.maximum(score[j] * _LOG2E, np.float32(-126.0))
        n = np.floor(y + np.float32(0.5))
        exponent[j] = np.int32(n) + np.int32(127)
        f = y - n
        p = np.float32(1.5403530393381606e-4)
        p = p * f + np.float32(1.3333558146428443e-3)
        p = p * f + np.float32(9.6181291076284772e-3)
        p = p * f + np.float32(5.5504108664821580e-2)
        p = p * f + np.float32(2.4022650695910071e-1)
        p = p * f + np.float32(6.9314718055994531e-1)
        mantissa[j] = p * f + np.float32(1.0)


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _softmax_weights(kt, qv, shift, score, weight, exponent, scale):  # pragma: no cover - compiled
    """Fill ``weight[j] = exp(qv . k_j - shift)``; returns their sum."""
    _exp_scores(kt, qv, shift, score, weight, exponent)
    bits = scale.view(np.int32)
    for j in range(weight.shape[0]):
        bits[j] = exponent[j] << 23  # 2^(exponent - 127) as a float32
    total = np.float32(0.0)
    for j in range(weight.shape[0]):
        weight[j] = weight[j] * scale[j]
        total += weight[j]
    return total


@numba.njit(cache=True, nogil=True, fastmath=True)
def _attention_rows(q, k, v, out, row_start, row_stop):  # pragma: no cover - compiled
    """``out[r, i] = softmax_j(q[r, i] . k[r, j]) v[r]`` for rows ``row_start <= r * L + i < row_stop``.

    The softmax shift is the cheap upper bound ``sum_c max_j q_c k_jc`` of the scores (exact
    arithmetic for any shift that neither overflows nor underflows the largest term); when the
    weights sum below 1e-20 the bound was too loose and the query is redone with the true maximum.
    """
    n_rows, length, d = q.shape
    n_keys = k.shape[1]
    kt = np.empty((d, n_keys), np.float32)
    vt = np.empty((d, n_keys), np.float32)
    k_max = np.empty(d, np.float32)
    k_min = np.empty(d, np.float32)
    qv = np.empty(d, np.float32)
    score = np.empty(n_keys, np.float32)
    weight = np.empty(n_keys, np.float32)
    scale = np.empty(n_keys, np.float32)
    exponent = np.empty(n_keys, np.int32)
    current = -1
    for row in range(row_start, row_stop):
        r = row // length
        i = row % length
        if r != current:
            for c in range(d):
                k_max[c] = k[r, 0, c]
                k_min[c] = k[r, 0, c]
                for j in range(n_keys):
                    kt[c, j] = k[r, j, c]
                    vt[c, j] = v[r, j, c]
                    k_max[c] = max(k_max[c], k[r, j, c])
                    k_min[c] = min(k_min[c], k[r, j, c])
            current = r
        shift = np.float32(0.0)
        for c in range(d):
            qv[c] = q[r, i, c]
            shift += qv[c] * (k_max[c] if qv[c] >= 0 else k_min[c])
        total = _softmax_weights(kt, qv, shift, score, weight, exponent, scale)
        if total < np.float32(1e-20):
            shift = -np.inf
            for j in range(n_keys):
                s = np.float32(0.0)
                for c in range(d):
                    s += qv[c] * kt[c, j]
                shift = max(shift, s)
            total = _softmax_weights(kt, qv, shift, score, weight, exponent, scale)
        inv = np.float32(1.0) / total
        for c in range(d):
            acc = np.float32(0.0)
            for j in range(n_keys):
                acc += weight[j] * vt[c, j]
            out[r, i, c] = acc * inv
