"""Compiled CPU inference kernels of the fast model (float32, no autograd), one per part of it.

Softmax attention with heads of two channels, the ConvLSTM update, the IRFFN in one pass, the
CMT block's LayerNorms, the grouped 3x3 convs with planar output (offsets, output head), the output
head's first grouped 1x1 and its end: each function says why torch's own layers are slower there.
The LLVM-vector intrinsics write 16-lane code directly (:data:`LANES`): numba's own loops of 16
channels compile to scalar code.

Why hand-written (attention): the released CMT block has 8 heads of 2 channels over 336 keys at 346x260.
Torch's fused ``scaled_dot_product_attention`` runs that as blocked GEMMs with an inner dimension
of 2, about 300-400 ms per interval on 2 cores, where the work is really 242 M exponentials. With
two channels per head, each head's output is a smooth function of a 2-vector, and the queries of a
conv map cluster in that plane: :func:`two_channel_attention` sums the softmax of each cell of
nearby queries by a Taylor expansion about the cell's centre (one pass over the keys per cell,
then 108 multiply-adds per query; truncation below 2.6e-7 relative), where that is cheaper than
the direct loop, which takes each query through all keys (score, polynomial ``exp``, running sums
in registers, never the ``[L, S]`` matrix).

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
from numba.core import cgutils
from numba.extending import intrinsic
from torch import Tensor

from fedetr.threads import run_parallel

LANES = 16
"""Float32 lanes of one AVX-512 register: the channel block of the vector kernels here
(:func:`grouped_conv_relu_logits`: at most this many inputs and outputs per group) and in
:mod:`fedetr.nn.deform`."""
LANE_VECTOR = ir.VectorType(ir.FloatType(), LANES)
"""The LLVM type of such a register, for the kernels' intrinsics."""


def wide_vector_registers(cpu_name: str | None = None, cpu_features: str | None = None) -> bool:
    """Whether numba compiles for a CPU with AVX-512 (32 registers of :data:`LANES` floats), not AVX2 (16 of 8)
    or less. The kernels' register blocking follows it (:data:`WINOGRAD_TILES`, :data:`PLANAR_CHUNK`,
    :data:`fedetr.nn.deform.PIXELS`): accumulators that fill AVX-512's registers spill on AVX2, where each
    16-lane vector takes two. ``cpu_name`` / ``cpu_features`` are numba's ``NUMBA_CPU_NAME`` /
    ``NUMBA_CPU_FEATURES`` (default: numba's config, then the host's features). A named CPU without a
    feature list (a portable cache, the AVX2 check of docs/performance.md) gets the narrow blocking.
    """
    from numba.core import config

    name = config.CPU_NAME if cpu_name is None else cpu_name
    features = config.CPU_FEATURES if cpu_features is None else cpu_features
    if features:
        return "+avx512f" in features.split(",")
    if name and name != "host":
        return False
    import llvmlite.binding as llvm

    try:
        return bool(llvm.get_host_cpu_features().get("avx512f", False))
    except RuntimeError:  # LLVM reads no features on some hosts
        return False


WIDE_REGISTERS = wide_vector_registers()
""":func:`wide_vector_registers` for this process's numba target."""


def _splat(builder: ir.IRBuilder, scalar: ir.Value, vector_type: ir.VectorType = LANE_VECTOR) -> ir.Value:
    """LLVM IR: ``scalar`` in every lane of a ``vector_type`` (a broadcast; from memory, one operand)."""
    lane0 = builder.insert_element(ir.Constant(vector_type, ir.Undefined), scalar, ir.Constant(ir.IntType(32), 0))
    same = ir.Constant(ir.VectorType(ir.IntType(32), vector_type.count), [0] * vector_type.count)
    return builder.shuffle_vector(lane0, ir.Constant(vector_type, ir.Undefined), same)


def _accumulating_loop(builder: ir.IRBuilder, count: ir.Value, starts: list[ir.Value], body) -> list[ir.Value]:
    """LLVM IR of ``for i in range(count): values = body(i, values)`` from ``values = starts``
    (``count >= 1``, int64), the values in registers (phi nodes); returns the last values, the
    builder positioned after the loop."""
    i64 = ir.IntType(64)
    entry = builder.block
    loop = builder.append_basic_block("loop")
    done = builder.append_basic_block("after")
    builder.branch(loop)
    builder.position_at_end(loop)
    index = builder.phi(i64)
    index.add_incoming(ir.Constant(i64, 0), entry)
    phis = []
    for start in starts:
        phi = builder.phi(start.type)
        phi.add_incoming(start, entry)
        phis.append(phi)
    values = body(index, list(phis))
    following = builder.add(index, ir.Constant(i64, 1))
    index.add_incoming(following, builder.block)
    for phi, value in zip(phis, values):
        phi.add_incoming(value, builder.block)
    builder.cbranch(builder.icmp_signed("<", following, count), loop, done)
    builder.position_at_end(done)
    return values
KERNEL_HEAD_DIM = 2
"""Heads of this many channels use :func:`two_channel_attention`; others torch's SDPA."""
_LOG2E = np.float32(1.4426950408889634)


def _truth(builder: ir.IRBuilder, flag: ir.Value) -> ir.Value:
    """LLVM IR: a boolean argument (``i1``, or an integer) as ``i1``."""
    if flag.type == ir.IntType(1):
        return flag
    return builder.icmp_unsigned("!=", flag, ir.Constant(flag.type, 0))


def compiled_kernel_applies(*tensors: Tensor, dtypes: tuple[torch.dtype, ...] = (torch.float32,)) -> bool:
    """Whether the compiled CPU kernels (here and :mod:`fedetr.nn.deform`'s) can take these:
    CPU tensors of ``dtypes``, no gradient to track, no tracing or compiling (the kernels are opaque
    to both)."""
    return (all(t.device.type == "cpu" and t.dtype in dtypes for t in tensors)
            and not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))
            and not (torch.jit.is_tracing() or torch.compiler.is_compiling()))


EXPANSION_DEGREE = 7
"""Degree ``p`` of the Taylor expansion by which :func:`two_channel_attention` sums each query's
softmax (see there)."""
EXPANSION_REACH = 0.5
"""The largest ``|δ · k'|`` the expansion is used for (``δ`` a query's offset from its cell's
centre, ``k'`` a key less the keys' centre, both scaled by ``d^-1/2``): the truncation error of
every exponential is then below ``e^(2ρ) ρ^(p+1) / (p+1)!`` of it, 2.6e-7 at ``ρ = 0.5, p = 7``
(float32 rounding: 6e-8)."""


def _monomial_tree(degree: int) -> tuple[tuple[int, int, float], ...]:
    """The monomials ``x^a y^b``, ``a + b <= degree``, by total degree, each as ``(parent, axis, 1 / n)``:
    monomial ``t`` is monomial ``parent`` times coordinate ``axis`` (0: x, 1: y), whose power in it
    is ``n``; the product of the factors down the tree is the Taylor term's ``1 / (a! b!)``. Entry 0,
    the constant, is ``(0, 0, 1.0)``."""
    index = {}
    for n in range(degree + 1):
        for b in range(n + 1):
            index[(n - b, b)] = len(index)
    tree = [(0, 0, 1.0)]
    for a, b in list(index)[1:]:
        tree.append((index[(a - 1, b)], 0, 1.0 / a) if a else (index[(a, b - 1)], 1, 1.0 / b))
    return tuple(tree)


_MONOMIALS = _monomial_tree(EXPANSION_DEGREE)
_MONOMIAL_ARRAYS = (np.array([m[0] for m in _MONOMIALS], np.int64), np.array([m[1] for m in _MONOMIALS], np.int64),
                    np.array([m[2] for m in _MONOMIALS], np.float32))
""":data:`_MONOMIALS` as (parents, axes, factors) arrays for the compiled code."""
_MOMENT_VECTORS = -(-3 * len(_MONOMIALS) // LANES)
"""16-lane vectors in one key's (and one cell's) row of moments: the monomials times 1, v0, v1."""


def two_channel_attention(q: Tensor, k: Tensor, v: Tensor, expansion: bool = True) -> Tensor:
    """``softmax(q kᵀ / sqrt(2)) v`` for float32 CPU tensors ``[B, heads, L, 2]`` / ``[B, heads, S, 2]``.

    No autograd. ``q`` is read in place whatever its strides (a channels-last 1x1 conv's output
    viewed as ``[B, heads, L, 2]``, channel ``head * 2 + j``, needs no copy). Returns
    ``[B, heads, L, 2]`` in ``[B, L, heads, 2]`` memory: the channels-last map ``[B, heads * 2, H, W]``
    of the attention output, again without a copy.

    With two channels a head's output is a smooth function of the 2-vector ``q`` alone:
    ``F(q) = sum_j e^(q . k_j) (1, v_j)``, the output ``(F_1 / F_0, F_2 / F_0)``. With ``expansion``
    (where it is cheaper) the queries of a head are binned into square cells of query space, each
    small enough that ``|δ . k'_j| <= EXPANSION_REACH`` for every query offset ``δ`` from the cell's
    centre ``c`` and every key ``k'_j`` less the keys' centre (which the softmax does not see). Then
    ``F(c + δ) = sum_{a+b<=p} δ0^a δ1^b M_ab(c)``, ``M_ab(c) = sum_j e^(c . k'_j) k'0^a k'1^b / (a! b!) (1, v_j)``
    up to the truncation bound of :data:`EXPANSION_REACH` (relative, every term positive): per cell,
    one pass over the keys (``S`` exponentials and ``36 x 3`` multiply-adds each); per query, ``36 x 3``
    multiply-adds instead of ``S`` exponentials. At 346x260 about 1 800 cells replace 720 000 query
    rows of 336 exponentials (``benchmarks/bench_kernels.py``). Non-finite inputs, spreads that need
    too many cells, and few keys take the direct loop: every query through every key, polynomial
    ``exp``, equal to exact attention within float32 rounding.
    """
    b, heads, length, d = q.shape
    if d != KERNEL_HEAD_DIM or k.shape[-1] != d or v.shape[-1] != d:
        raise ValueError(f"heads must have {KERNEL_HEAD_DIM} channels, got q {tuple(q.shape)}, "
                         f"k {tuple(k.shape)}, v {tuple(v.shape)}")
    keys = (k.detach() * d ** -0.5).reshape(b * heads, -1, d).float()
    values = v.detach().reshape(b * heads, -1, d).contiguous()
    out = torch.empty(b, length, heads, d, dtype=q.dtype).transpose(1, 2)
    if not (expansion and _expanded_attention(q.detach(), keys, values, out)):
        run_parallel(_attention, q.detach().numpy(), (keys * float(_LOG2E)).contiguous().numpy(),  # log2 units
                     values.numpy(), out.numpy(), torch.get_num_threads())
    return out


def _expanded_attention(q: Tensor, keys: Tensor, values: Tensor, out: Tensor) -> bool:
    """:func:`two_channel_attention` by the expansion into ``out``, ``keys`` scaled; False (``out``
    untouched) where the direct loop is cheaper or the inputs are not all finite."""
    rows, n_keys, _ = keys.shape
    length = q.shape[2]
    # a cell costs about what 8 queries cost the direct loop, a query about 20 keys' worth
    cell_limit = int(length * (1.0 - 20.0 / n_keys) / 8) if n_keys > 20 else 0
    if cell_limit < 1 or not (torch.isfinite(keys).all() and torch.isfinite(values).all()):
        return False
    table = np.zeros((rows, n_keys, _MOMENT_VECTORS * LANES), np.float32)
    centred = np.empty((rows, n_keys, 2), np.float32)
    order = np.empty((rows, length), np.int32)
    starts = np.empty((rows, cell_limit + 1), np.int32)
    centres = np.empty((rows, cell_limit, 2), np.float32)
    counts = np.empty(rows, np.int64)
    run_parallel(_expansion_cells, q.numpy(), keys.contiguous().numpy(), values.numpy(), _MONOMIAL_ARRAYS,
                 cell_limit, table, centred, order, starts, centres, counts)
    if (counts < 1).any():
        return False
    sizes = np.concatenate([np.diff(starts[r, :counts[r] + 1]) for r in range(rows)])
    first = np.concatenate([[0], np.cumsum(counts)])
    # shares of about equal work: a cell's pass over the keys is worth about 20 blocks of 16 queries
    work = np.cumsum(sizes + 20 * LANES)
    shares = 4 * torch.get_num_threads()
    bounds = np.searchsorted(work, work[-1] * np.arange(shares + 1) / shares, side="left")
    bounds[-1] = len(sizes)
    run_parallel(_expanded_rows, q.numpy(), centred, table, order, starts, centres, first, bounds, out.numpy(),
                 flat_span(q), flat_span(out))
    return True


@numba.njit(cache=True, nogil=True, parallel=True)
def _expansion_cells(q, keys, values, monomials, cell_limit, table, centred, order, starts, centres,
                     counts):  # pragma: no cover - compiled
    """Per row ``r = b * heads + h``: the keys ``keys[r]`` ``[S, 2]`` less their bounding box's centre
    into ``centred[r]``, and their moment rows ``table[r, j] = (P_t, P_t v0_j, P_t v1_j)`` with
    ``P_t = k'0^a k'1^b / (a! b!)`` (``monomials`` = :data:`_MONOMIAL_ARRAYS`); the queries ``q``
    ``[B, heads, L, 2]`` binned into square cells over their bounding box, of side
    ``EXPANSION_REACH * sqrt(2) / max |k'|``: ``counts[r]`` occupied cells (in first-query order),
    their ``centres[r, c]`` and queries ``order[r, starts[r, c]:starts[r, c + 1]]`` (raster order).
    ``counts[r] = 0`` where a query is not finite, or more than ``cell_limit`` cells (or a grid of
    more than 4 L) would be needed."""
    parents, axes, factors = monomials
    terms = parents.shape[0]
    n_keys = keys.shape[1]
    heads, length = q.shape[1], q.shape[2]
    for r in numba.prange(q.shape[0] * heads):
        middle0 = (keys[r, :, 0].max() + keys[r, :, 0].min()) * np.float32(0.5)
        middle1 = (keys[r, :, 1].max() + keys[r, :, 1].min()) * np.float32(0.5)
        reach = np.float32(0.0)
        for j in range(n_keys):
            centred[r, j, 0] = keys[r, j, 0] - middle0
            centred[r, j, 1] = keys[r, j, 1] - middle1
            reach = max(reach, np.sqrt(centred[r, j, 0] ** 2 + centred[r, j, 1] ** 2))
            table[r, j, 0] = 1.0
            for t in range(1, terms):
                table[r, j, t] = table[r, j, parents[t]] * centred[r, j, axes[t]] * factors[t]
            for t in range(terms):
                table[r, j, terms + t] = table[r, j, t] * values[r, j, 0]
                table[r, j, 2 * terms + t] = table[r, j, t] * values[r, j, 1]
        # cells of side EXPANSION_REACH * sqrt(2) / max |k'|, so |δ| . max |k'| <= EXPANSION_REACH
        # (all keys equal: one cell)
        per_side = np.float32(reach / (EXPANSION_REACH * np.sqrt(2.0)))  # cells per unit of query space
        n, h = r // heads, r % heads
        counts[r] = 0
        low0 = high0 = q[n, h, 0, 0]
        low1 = high1 = q[n, h, 0, 1]
        finite = True
        for i in range(length):
            a, b = q[n, h, i, 0], q[n, h, i, 1]
            finite &= np.isfinite(a) and np.isfinite(b)
            low0, high0, low1, high1 = min(low0, a), max(high0, a), min(low1, b), max(high1, b)
        span0, span1 = (high0 - low0) * per_side, (high1 - low1) * per_side
        if not (finite and span0 < 4 * length and span1 < 4 * length
                and (int(span0) + 1) * (int(span1) + 1) <= 4 * length):
            continue
        across = int(span1) + 1
        grid = np.full((int(span0) + 1) * across, -1, np.int32)
        cell = np.empty(length, np.int32)
        size = np.zeros(cell_limit, np.int32)
        count = 0
        for i in range(length):
            i0 = min(int((q[n, h, i, 0] - low0) * per_side), int(span0))
            i1 = min(int((q[n, h, i, 1] - low1) * per_side), int(span1))
            at = i0 * across + i1
            if grid[at] < 0:
                if count == cell_limit:
                    count = -1
                    break
                grid[at] = count
                centres[r, count, 0] = low0 + (i0 + 0.5) / per_side if per_side > 0 else low0
                centres[r, count, 1] = low1 + (i1 + 0.5) / per_side if per_side > 0 else low1
                count += 1
            cell[i] = grid[at]
            size[grid[at]] += 1
        if count < 0:
            continue
        starts[r, 0] = 0
        for c in range(count):
            starts[r, c + 1] = starts[r, c] + size[c]
        fill = starts[r, :count].copy()
        for i in range(length):
            order[r, fill[cell[i]]] = i
            fill[cell[i]] += 1
        counts[r] = count


@intrinsic
def _moment_sums(typingctx, moments, weights, table, table_at, count):  # pragma: no cover - compiled
    """``moments[:V * 16] = sum_{j < count} weights[j] table[table_at + j * V * 16:+V * 16]``, ``V`` =
    :data:`_MOMENT_VECTORS` (one cell's moments from its keys' weights; LLVM vector code, the sums in
    registers; ``count >= 1``)."""
    sig = types.void(moments, weights, table, table_at, count)

    def codegen(context, builder, signature, args):
        moments_p, weights_p, table_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                         for i in (0, 1, 2))
        i64 = ir.IntType(64)
        row = _MOMENT_VECTORS * LANES

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def add_key(j, totals):
            weight = _splat(builder, builder.load(builder.gep(weights_p, [j])))
            at = builder.add(args[3], builder.mul(j, ir.Constant(i64, row)))
            return [builder.fadd(total, builder.fmul(weight, builder.load(
                vector_at(table_p, builder.add(at, ir.Constant(i64, s * LANES))), align=4), flags=("contract",)),
                flags=("contract",)) for s, total in enumerate(totals)]

        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
        totals = _accumulating_loop(builder, args[4], [zero] * _MOMENT_VECTORS, add_key)
        for s, total in enumerate(totals):
            builder.store(total, vector_at(moments_p, ir.Constant(i64, s * LANES)), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _expansion_block(typingctx, result, offsets, moments):  # pragma: no cover - compiled
    """16 queries of one cell: ``offsets`` ``[2 * 16]`` their ``δ0`` then ``δ1`` lanes, ``moments`` the
    cell's; ``result[:16]``, ``result[16:32]`` = ``F_1 / F_0``, ``F_2 / F_0`` (LLVM vector code: the
    monomials and the three sums in registers, :data:`_MONOMIALS` unrolled)."""
    sig = types.void(result, offsets, moments)

    def codegen(context, builder, signature, args):
        result_p, offsets_p, moments_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                          for i in (0, 1, 2))
        i64 = ir.IntType(64)
        contract = ("contract",)

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [ir.Constant(i64, index)]), LANE_VECTOR.as_pointer())

        def moment(index):
            return _splat(builder, builder.load(builder.gep(moments_p, [ir.Constant(i64, index)])))

        count = len(_MONOMIALS)
        delta = [builder.load(vector_at(offsets_p, axis * LANES), align=4) for axis in (0, 1)]
        terms = [None]
        sums = [moment(part * count) for part in range(3)]  # the constant monomial
        for t, (parent, axis, _) in enumerate(_MONOMIALS[1:], start=1):
            term = delta[axis] if parent == 0 else builder.fmul(terms[parent], delta[axis])
            terms.append(term)
            sums = [builder.fadd(s, builder.fmul(term, moment(part * count + t), flags=contract), flags=contract)
                    for part, s in enumerate(sums)]
        for part in (1, 2):
            builder.store(builder.fdiv(sums[part], sums[0]), vector_at(result_p, (part - 1) * LANES), align=4)
        return context.get_dummy_value()

    return sig, codegen


QUERIES_AHEAD = LANES
"""Queries ahead (in a cell's order) whose query and output lines :func:`_expanded_rows` prefetches: a cell's
queries lie scattered over the map, and their loads otherwise waited on the cache (the attention at 346x260 about
15 % faster, Zen 3 VM)."""


def flat_span(t: Tensor) -> np.ndarray:
    """The 1-D numpy view of the storage from ``t``'s first element to its last (any non-negative
    strides): the kernels index it with ``t.stride()``."""
    span = 1 + sum((size - 1) * stride for size, stride in zip(t.shape, t.stride()))
    return torch.as_strided(t, (span,), (1,)).numpy()


@intrinsic
def _prefetch(typingctx, array, at):  # pragma: no cover - compiled
    """Prefetch the cache line of ``array[at]`` (flat) for reading (``llvm.prefetch``; never faults)."""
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


@numba.njit(cache=True, nogil=True, parallel=True, fastmath=True)  # inputs known finite
def _expanded_rows(q, keys, table, order, starts, centres, first, bounds, out, q_span,
                   out_span):  # pragma: no cover - compiled
    """The expansion of :func:`two_channel_attention` for the cells ``bounds[s] <= g < bounds[s + 1]``
    of each share ``s`` (cells numbered over all rows: row ``r`` has ``first[r] <= g < first[r + 1]``):
    the cell's weights ``e^(c . k'_j - max)`` and moments, then its queries 16 at a time, the next
    block's query and output lines prefetched (``q_span``, ``out_span``: the flat spans of ``q``, ``out``)."""
    heads = q.shape[1]
    n_keys = keys.shape[1]
    row_length = table.shape[2]
    flat_table = table.reshape(-1)
    q_strides = (q.strides[0] // q.itemsize, q.strides[1] // q.itemsize, q.strides[2] // q.itemsize)
    out_strides = (out.strides[0] // out.itemsize, out.strides[1] // out.itemsize, out.strides[2] // out.itemsize)
    for share in numba.prange(bounds.shape[0] - 1):
        weights = np.empty(n_keys, np.float32)
        moments = np.empty(row_length, np.float32)
        offsets = np.zeros(2 * LANES, np.float32)
        result = np.empty(2 * LANES, np.float32)
        if bounds[share] == bounds[share + 1]:
            continue
        r = np.searchsorted(first, bounds[share], side="right") - 1
        for g in range(bounds[share], bounds[share + 1]):
            while first[r + 1] <= g:
                r += 1
            c = g - first[r]
            n, h = r // heads, r % heads
            c0, c1 = centres[r, c, 0], centres[r, c, 1]
            for j in range(n_keys):
                weights[j] = c0 * keys[r, j, 0] + c1 * keys[r, j, 1]
            top = weights.max()
            for j in range(n_keys):
                weights[j] = _exp(weights[j] - top)
            _moment_sums(moments, weights, flat_table, r * n_keys * row_length, n_keys)
            for block in range(starts[r, c], starts[r, c + 1], LANES):
                filled = min(LANES, starts[r, c + 1] - block)
                for later in range(block + QUERIES_AHEAD, min(block + QUERIES_AHEAD + LANES, order.shape[1])):
                    i = order[r, later]  # the next block's (of this cell or the next)
                    _prefetch(q_span, n * q_strides[0] + h * q_strides[1] + i * q_strides[2])
                    _prefetch(out_span, n * out_strides[0] + h * out_strides[1] + i * out_strides[2])
                for p in range(filled):
                    i = order[r, block + p]
                    offsets[p] = q[n, h, i, 0] - c0
                    offsets[LANES + p] = q[n, h, i, 1] - c1
                _expansion_block(result, offsets, moments)
                for p in range(filled):
                    i = order[r, block + p]
                    out[n, h, i, 0] = result[p]
                    out[n, h, i, 1] = result[LANES + p]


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


_EXP2_POLY = tuple(np.float32(c) for c in (1.326697038645984e-3, 9.67545974552153e-3, 5.5507426160022556e-2,
                                            2.4022121753561676e-1, 6.931469491610642e-1, 1.000000071029699))
"""``2^f`` on ``[-1/2, 1/2]``, degree 5, highest first: a least-squares fit of the relative error on
Chebyshev nodes, below 2.3e-7 in float32 (the degree-6 Taylor polynomial it replaced: 1.0e-7,
one multiply-add more per exponential)."""


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp2(y):  # pragma: no cover - compiled
    """``2^y`` for float32 ``y <= 127``, relative error below 3e-7; 0 below about -126.

    ``y = n + f`` with ``n = round(y)`` (one rounding instruction), ``|f| <= 1/2``, ``2^f`` by
    :data:`_EXP2_POLY`. ``y`` is clamped at -126 (the smallest normal exponent), which only matters
    for terms 1e-38 below the largest.
    """
    y = np.maximum(y, np.float32(-126.0))
    n = np.rint(y)
    f = y - n
    c5, c4, c3, c2, c1, c0 = _EXP2_POLY
    p = ((((c5 * f + c4) * f + c3) * f + c2) * f + c1) * f + c0
    return p * _pow2(np.int32(n))


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _exp(s):  # pragma: no cover - compiled
    """``exp(s)`` for float32 ``s <= 88`` by :func:`_exp2`; 0 below about -87."""
    return _exp2(s * _LOG2E)


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _weighted_sums(q0, q1, k0, k1, v0, v1, shift):  # pragma: no cover - compiled
    """``(Σ e_j, Σ e_j v0_j, Σ e_j v1_j)`` with ``e_j = 2^(q0 k0_j + q1 k1_j - shift)`` (the keys
    carry the factor log2(e): one multiplication per key fewer)."""
    total = np.float32(0.0)
    acc0 = np.float32(0.0)
    acc1 = np.float32(0.0)
    for j in range(k0.shape[0]):
        e = _exp2(q0 * k0[j] + q1 * k1[j] - shift)
        total += e
        acc0 += e * v0[j]
        acc1 += e * v1[j]
    return total, acc0, acc1


@numba.njit(cache=True, nogil=True, fastmath=True)
def _attention_rows(q, k, v, out, row_start, row_stop):  # pragma: no cover - compiled
    """``out[b, h, i] = softmax_j(q[b, h, i] . k[r, j]) v[r]``, ``r = b * heads + h``, for the rows
    ``row_start <= r * L + i < row_stop`` (``q`` and ``out`` ``[B, heads, L, 2]`` of any strides).

    The softmax shift is the cheap upper bound ``sum_c max_j q_c k_jc`` of the scores (exact
    arithmetic for any shift that neither overflows nor underflows the largest term); when the
    weights sum below 1e-20 the bound was too loose and the query is redone with the true maximum.
    """
    heads, length = q.shape[1], q.shape[2]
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
        n, head = r // heads, r % heads
        if r != current:  # a new (batch, head): its keys and values as channel planes
            for j in range(n_keys):
                k0[j] = k[r, j, 0]
                k1[j] = k[r, j, 1]
                v0[j] = v[r, j, 0]
                v1[j] = v[r, j, 1]
            k0_max, k0_min, k1_max, k1_min = k0.max(), k0.min(), k1.max(), k1.min()
            current = r
        q0 = q[n, head, i, 0]
        q1 = q[n, head, i, 1]
        shift = q0 * (k0_max if q0 >= 0 else k0_min) + q1 * (k1_max if q1 >= 0 else k1_min)
        total, acc0, acc1 = _weighted_sums(q0, q1, k0, k1, v0, v1, shift)
        if total < np.float32(1e-20):
            shift = q0 * k0[0] + q1 * k1[0]
            for j in range(1, n_keys):
                shift = max(shift, q0 * k0[j] + q1 * k1[j])
            total, acc0, acc1 = _weighted_sums(q0, q1, k0, k1, v0, v1, shift)
        inv = np.float32(1.0) / total
        out[n, head, i, 0] = acc0 * inv
        out[n, head, i, 1] = acc1 * inv


@numba.njit(cache=True, nogil=True, parallel=True)
def _attention(q, k, v, out, shares):  # pragma: no cover - compiled
    """:func:`_attention_rows` over all rows in ``shares`` contiguous shares (one per thread)."""
    rows = q.shape[0] * q.shape[1] * q.shape[2]
    for t in numba.prange(shares):
        _attention_rows(q, k, v, out, rows * t // shares, rows * (t + 1) // shares)


def _pixels(t: Tensor) -> np.ndarray:
    """``[B * H * W, C]`` numpy view of a channels-last ``[B, C, H, W]`` tensor (of others, a copy)."""
    return t.detach().permute(0, 2, 3, 1).reshape(-1, t.shape[1]).numpy()


def lstm_residual_step(input_gates: Tensor, hidden_gates: Tensor, c: Tensor,
                       x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """ConvLSTM update plus residual for float32 CPU tensors, no autograd: ``(x + h', h', c')``.

    The gate pre-activations are ``relu(input_gates) + hidden_gates`` (the input conv's ReLU and
    the sum of the two gate convs taken into the pass: two fewer passes over the 64-channel maps),
    each ``[B, 4F, H, W]``, in the order i, f, o, g (as :func:`fedetr.nn.model.lstm_cell`); ``c``
    and ``x`` are ``[B, F, H, W]``. ``c' = σ(f) c + σ(i) tanh(g)``, ``h' = σ(o) tanh(c')``, within
    1e-6 of the torch formulation. The outputs are new channels-last tensors; channels-last inputs
    are read in place.
    """
    b, f, h, w = c.shape
    if input_gates.shape != (b, 4 * f, h, w) or hidden_gates.shape != input_gates.shape or x.shape != c.shape:
        raise ValueError(f"gates {tuple(input_gates.shape)}, {tuple(hidden_gates.shape)} must be [B, 4F, H, W] "
                         f"for c and x {tuple(c.shape)}, {tuple(x.shape)}")
    outputs = [torch.empty_like(c, memory_format=torch.channels_last) for _ in range(3)]
    run_parallel(_lstm_residual, _pixels(input_gates), _pixels(hidden_gates), _pixels(c), _pixels(x),
                 *(_pixels(t) for t in outputs))
    return outputs[0], outputs[1], outputs[2]


def softmax_pooled(x: Tensor, weight: Tensor) -> Tensor:
    """``sum_i softmax_i(w . x_i) x_i``: each sample's channels pooled over its pixels by the spatial
    softmax of a 1x1 conv's logits, for float32 CPU tensors, no autograd.

    Why hand-written: the motion extractor's context vector took a 1x1 conv to one logit map, a softmax
    over the pixels, the product of that map with the 36-channel features (a 13 MB map at 346x260)
    and a sum of it: 5-7 ms at 346x260 on a Zen 3 VM. Here one pass over the pixels (an online
    softmax, the sums in float64, each share's rescaled to the largest logit once it is known).

    Args:
        x: ``[B, C, H, W]`` (channels-last is read in place).
        weight: ``[C]`` (the logit conv's ``[1, C, 1, 1]`` weights flattened; no bias: the softmax
            does not see it).

    Returns:
        ``[B, C]`` float32, the float64 sum of ``(x * softmax(conv1x1(x) over H * W)).sum((2, 3))``.
    """
    b, c, h, w = x.shape
    if weight.shape != (c,) or x.dtype != torch.float32 or weight.dtype != torch.float32:
        raise ValueError(f"softmax_pooled takes float32 [B, C, H, W] features and a [C] weight, got "
                         f"{x.dtype} {tuple(x.shape)} and {weight.dtype} {tuple(weight.shape)}")
    shares = 4 * torch.get_num_threads()
    sums = np.zeros((b, shares, c + 1), np.float64)  # per image and share: the weighted channels, then the weights'
    peaks = np.full((b, shares), -np.inf, np.float64)  # each share's largest logit so far
    run_parallel(_softmax_pooled, _pixels(x).reshape(b, h * w, c), weight.detach().double().numpy(), sums, peaks)
    scale = np.exp(peaks - peaks.max(axis=1, keepdims=True))[..., None]  # every share to its image's largest logit
    total = (sums * scale).sum(axis=1)
    return torch.from_numpy(total[:, :c] / total[:, c:]).float()


@numba.njit(cache=True, nogil=True, parallel=True, fastmath={"contract", "reassoc"})  # vectorised sums
def _softmax_pooled(pixels, weight, sums, peaks):  # pragma: no cover - compiled
    """:func:`softmax_pooled` on ``pixels`` ``[B, H * W, C]``: share ``s`` of image ``n``'s pixels into
    ``sums[n, s]`` (``sum_i e^(l_i - peaks[n, s]) (x_i, 1)``) and ``peaks[n, s]`` (its largest logit)."""
    b, count, c = pixels.shape
    shares = sums.shape[1]
    for task in numba.prange(b * shares):
        n, share = task // shares, task % shares
        total = np.zeros(c + 1, np.float64)
        peak = -np.inf
        for i in range(count * share // shares, count * (share + 1) // shares):
            logit = 0.0
            for k in range(c):
                logit += weight[k] * pixels[n, i, k]
            if logit > peak:  # rescale what the share has summed to the new largest logit
                total *= np.exp(peak - logit)
                peak = logit
            p = np.exp(logit - peak)
            for k in range(c):
                total[k] += p * pixels[n, i, k]
            total[c] += p
        sums[n, share] = total
        peaks[n, share] = peak


@numba.njit(cache=True, nogil=True, fastmath=True, inline="always")
def _sigmoid(s):  # pragma: no cover - compiled
    """``1 / (1 + exp(-s))`` for float32 ``s``; exp's argument clamped at 88 (the result is then 0)."""
    return np.float32(1.0) / (np.float32(1.0) + _exp(np.minimum(-s, np.float32(88.0))))


@numba.njit(cache=True, nogil=True, fastmath=True, parallel=True)
def _lstm_residual(input_gates, hidden_gates, c, x, y_out, h_out, c_out):  # pragma: no cover - compiled
    """Per pixel row of ``[pixels, channels]`` arrays: the update of :func:`lstm_residual_step`
    (``tanh(s) = 2 σ(2 s) - 1``)."""
    f = c.shape[1]
    two = np.float32(2.0)
    one = np.float32(1.0)
    zero = np.float32(0.0)
    for i in numba.prange(c.shape[0]):
        for k in range(f):
            i_gate = max(input_gates[i, k], zero) + hidden_gates[i, k]
            f_gate = max(input_gates[i, f + k], zero) + hidden_gates[i, f + k]
            o_gate = max(input_gates[i, 2 * f + k], zero) + hidden_gates[i, 2 * f + k]
            g_gate = max(input_gates[i, 3 * f + k], zero) + hidden_gates[i, 3 * f + k]
            cell = _sigmoid(f_gate) * c[i, k] + _sigmoid(i_gate) * (two * _sigmoid(two * g_gate) - one)
            hidden = _sigmoid(o_gate) * (two * _sigmoid(two * cell) - one)
            c_out[i, k] = cell
            h_out[i, k] = hidden
            y_out[i, k] = x[i, k] + hidden


def coarse_bottleneck(x: Tensor, reduce: tuple[Tensor, Tensor], spatial: tuple[Tensor, Tensor],
                      expand: tuple[Tensor, Tensor], shortcut: tuple[Tensor, Tensor]) -> Tensor:
    """A coarse extractor's bottleneck in one pass, for float32 CPU tensors, no autograd:
    ``relu(expand(relu(spatial3x3(relu(reduce(x))))) + shortcut(x))`` (1x1 convs but the 3x3, BNs folded).

    Why hand-written: at the encoders' widths (16 stem channels, a bottleneck of 9, 36 outputs) oneDNN runs each
    conv at a small part of its rate (the 9 -> 9 3x3 at 50, the 1x1s at 20 - 50 GFLOP/s; 346x260, Zen 3 VM,
    ``bench_network.py --conv-rates``) and each ReLU and the sum is a pass over the map. Here each share reduces
    its image rows once into a ring of three rows (one 16-lane vector a pixel), then takes :data:`FFN_PIXELS`
    pixels at a time through the 3x3 taps and one 1x1 conv of the bottleneck and the stem output together (the
    expansion and the shortcut as one), writing only the output (346x260, Zen 3 VM, two runs: the event encoder,
    its stem included, 13.1 / 18.8 ms against 15.1 / 21.1 ms with the torch layers).

    Args:
        x: ``[B, S, H, W]`` (channels-last is read in place).
        reduce: ``([M, S, 1, 1], [M])``, ``M <= 16``; spatial: ``([M, M, 3, 3], [M])``;
        expand: ``([C, M, 1, 1], [C])``; shortcut: ``([C, S, 1, 1], [C])``.

    Returns:
        ``[B, C, H, W]`` channels-last, equal to the torch layers ("same" zero padding) within float32 rounding.
    """
    b, stem, h, w = x.shape
    width, out_channels = reduce[0].shape[0], expand[0].shape[0]
    shapes = {"reduce": (reduce[0].shape, (width, stem, 1, 1)), "reduce bias": (reduce[1].shape, (width,)),
              "spatial": (spatial[0].shape, (width, width, 3, 3)), "spatial bias": (spatial[1].shape, (width,)),
              "expand": (expand[0].shape, (out_channels, width, 1, 1)),
              "expand bias": (expand[1].shape, (out_channels,)),
              "shortcut": (shortcut[0].shape, (out_channels, stem, 1, 1)),
              "shortcut bias": (shortcut[1].shape, (out_channels,))}
    wrong = [f"{name} {tuple(got)} (not {want})" for name, (got, want) in shapes.items() if tuple(got) != want]
    if wrong or not 0 < width <= LANES:
        raise ValueError(f"coarse_bottleneck takes a bottleneck of at most {LANES} channels on x {tuple(x.shape)}: "
                         + (", ".join(wrong) or f"width {width}"))
    tensors = (x,) + reduce + spatial + expand + shortcut
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in tensors):
        raise ValueError("coarse_bottleneck takes float32 CPU tensors")
    vectors = -(-out_channels // LANES)
    reduce_rows = x.new_zeros(stem, LANES)  # [S, 16]: input j's weights to the bottleneck (zero lanes past M)
    reduce_rows[:, :width] = reduce[0].detach().view(width, stem).t()
    spatial_rows = x.new_zeros(9, width, LANES)  # [tap, input, 16]
    spatial_rows[..., :width] = spatial[0].detach().view(width, width, 9).permute(2, 1, 0)
    # [output vector, M + S, 16]: the expansion's rows (its inputs the bottleneck's), then the shortcut's (the stem's)
    out_rows = x.new_zeros(vectors * LANES, width + stem)
    out_rows[:out_channels] = torch.cat([expand[0].detach().view(out_channels, width),
                                         shortcut[0].detach().view(out_channels, stem)], dim=1)
    out_rows = out_rows.view(vectors, LANES, width + stem).transpose(1, 2).contiguous()
    biases = x.new_zeros(3, vectors * LANES)  # the reduction's, the 3x3's, the output's (expansion + shortcut)
    biases[0, :width], biases[1, :width] = reduce[1].detach(), spatial[1].detach()
    biases[2, :out_channels] = expand[1].detach() + shortcut[1].detach()
    out = torch.empty(b, h, w, out_channels)
    run_parallel(_coarse_bottleneck, x.detach().permute(0, 2, 3, 1).contiguous().numpy(), reduce_rows.numpy(),
                 spatial_rows.numpy(), out_rows.numpy(), biases.numpy(), out.numpy(), 4 * torch.get_num_threads())
    return out.permute(0, 3, 1, 2)


@intrinsic
def _conv3x3_pixels(typingctx, dst, dst_at, dst_stride, ring, row0, row1, row2, pixel_stride, inputs, kern, bias,
                    count):  # pragma: no cover - compiled
    """``dst[dst_at + p * dst_stride:+16] = relu(bias[0:16] + sum_{ky, kx, m < inputs} ring[row_ky + (p + kx)
    pixel_stride + m] kern[(3 ky + kx) inputs 16 + 16 m:+16])`` for the first ``count`` of :data:`FFN_PIXELS`
    pixels ``p`` (``row_ky`` at the first pixel's left neighbour; the others store nothing; flat float32 arrays, in
    range by construction): a 3x3 conv of at most 16 channels, the pixels' totals in registers."""
    sig = types.void(dst, dst_at, dst_stride, ring, row0, row1, row2, pixel_stride, inputs, kern, bias, count)

    def codegen(context, builder, signature, args):
        dst_p, ring_p, kern_p, bias_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                         for i in (0, 3, 9, 10))
        i64 = ir.IntType(64)
        contract = ("contract",)
        bias = builder.load(_vector_at(builder, bias_p, ir.Constant(i64, 0)), align=4)

        def add_input(m, totals):
            for tap in range(9):
                ky, kx = divmod(tap, 3)
                row = builder.load(_vector_at(builder, kern_p, builder.mul(builder.add(builder.mul(
                    ir.Constant(i64, tap), args[8]), m), ir.Constant(i64, LANES))), align=4)
                for p in range(FFN_PIXELS):
                    at = builder.add(builder.add(args[4 + ky], builder.mul(args[7], ir.Constant(i64, p + kx))), m)
                    value = _splat(builder, builder.load(builder.gep(ring_p, [at])))
                    totals[p] = builder.fadd(totals[p], builder.fmul(value, row, flags=contract), flags=contract)
            return totals

        totals = _accumulating_loop(builder, args[8], [bias] * FFN_PIXELS, add_input)
        for p, total in enumerate(totals):
            with builder.if_then(builder.icmp_signed("<", ir.Constant(i64, p), args[11])):
                _store_rectified(builder, total, _vector_at(builder, dst_p, builder.add(args[1], builder.mul(
                    args[2], ir.Constant(i64, p)))), ir.Constant(ir.IntType(1), 1), ir.Constant(i64, LANES))
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _coarse_bottleneck(features, reduce_rows, spatial_rows, out_rows, biases, out,
                       shares):  # pragma: no cover - compiled
    """:func:`coarse_bottleneck` of ``features`` ``[B, H, W, S]`` with ``reduce_rows`` ``[S, 16]``, ``spatial_rows``
    ``[9, M, 16]``, ``out_rows`` ``[vectors, M + S, 16]`` and ``biases`` ``[3, vectors * 16]`` into ``out``
    ``[B, H, W, C]``; image rows in ``shares`` contiguous shares.

    Each share keeps three reduced rows (``relu(reduce(x))``, 16 floats a pixel) in a ring ``[3, W + 2, 16]``, a
    zero column on either side and zero rows outside the image (the 3x3 conv's zero padding); a block of pixels'
    3x3 outputs and stem channels side by side in ``mixed`` ``[FFN_PIXELS, M + S]`` feed the output conv.
    """
    b, h, w, stem = features.shape
    width = spatial_rows.shape[1]
    vectors, inputs = out_rows.shape[0], out_rows.shape[1]
    c = out.shape[3]
    flat = features.reshape(-1)
    flat_reduce = reduce_rows.reshape(-1)
    flat_spatial = spatial_rows.reshape(-1)
    flat_rows = out_rows.reshape(-1)
    flat_biases = biases.reshape(-1)
    flat_out = out.reshape(-1)
    slot = (w + 2) * LANES  # one reduced image row of the ring
    rows = b * h
    for share in numba.prange(shares):
        ring = np.zeros(3 * slot, np.float32)
        held = np.full(3, -1, np.int64)  # which (image, row) each ring slot holds
        spatial = np.empty(FFN_PIXELS * LANES, np.float32)
        mixed = np.empty(FFN_PIXELS * inputs, np.float32)
        for row in range(rows * share // shares, rows * (share + 1) // shares):
            n = row // h
            y = row % h
            for yy in range(y - 1, y + 2):
                at, fill = _ring_row(held, ring, slot, n, yy, h)
                if not fill:
                    continue
                for x0 in range(0, w, FFN_PIXELS):
                    _conv1x1_pixels(ring, at + (x0 + 1) * LANES, LANES, flat, ((n * h + yy) * w + x0) * stem, stem,
                                    stem, flat_reduce, 0, flat_biases, 0, min(FFN_PIXELS, w - x0), True, LANES)
            top, middle, bottom = ((y + 2) % 3) * slot, ((y + 3) % 3) * slot, ((y + 4) % 3) * slot
            for x0 in range(0, w, FFN_PIXELS):
                count = min(FFN_PIXELS, w - x0)
                column = x0 * LANES  # the first pixel's left neighbour
                _conv3x3_pixels(spatial, 0, LANES, ring, top + column, middle + column, bottom + column, LANES, width,
                                flat_spatial, flat_biases[vectors * LANES:], count)
                for p in range(count):
                    for m in range(width):
                        mixed[p * inputs + m] = spatial[p * LANES + m]
                    source = ((n * h + y) * w + x0 + p) * stem
                    for j in range(stem):
                        mixed[p * inputs + width + j] = flat[source + j]
                for v in range(vectors):
                    _conv1x1_pixels(flat_out, ((n * h + y) * w + x0) * c + v * LANES, c, mixed, 0, inputs, inputs,
                                    flat_rows, v * inputs * LANES, flat_biases, 2 * vectors * LANES + v * LANES, count,
                                    True, min(LANES, c - v * LANES))


def inverted_residual_ffn(x: Tensor, expand: tuple[Tensor, Tensor], expand_norm: tuple[Tensor, Tensor],
                          depthwise: tuple[Tensor, Tensor], depthwise_norm: tuple[Tensor, Tensor],
                          project: tuple[Tensor, Tensor]) -> Tensor:
    """CMT's IRFFN in one pass, for float32 CPU tensors, no autograd: ``y = GELU(conv1x1(x)) * s1 + t1``,
    ``z = y + GELU(dwconv3x3(y)) * s2 + t2``, ``conv1x1(z)`` (each eval BN after a GELU as its ``(scale, shift)``,
    the last conv with its BN folded in).

    Why hand-written: torch runs the IRFFN as three convs and two activation passes over 64-channel maps (23 MB
    each at 346x260, written and read five times); the exact GELU's erf made each activation pass about 4 ms on
    its own (Zen 3 VM). Here each share expands its image rows once into a ring of three rows (the GELU and the
    BN applied as they are stored), then takes every pixel through the depthwise taps, the second GELU and BN, the
    residual and the projection without writing anything but the 16-channel output: LLVM vector code, 16 hidden
    channels per vector (346x260, Zen 3 VM, ``bench_kernels.py --repeats 3 --threads 2``: 7.3 against 19.5 ms for
    the torch layers; the earlier compiled activations between oneDNN's convs took 14 - 15). GELU is the exact
    (erf) form, erf by the rational approximation of Eigen and XLA (``x P(x^2) / Q(x^2)`` on ``[-4, 4]``, 6.5e-8
    from erf in float64, 4.4e-7 in float32, no exponential).

    Args:
        x: ``[B, 16, H, W]`` (channels-last is read in place).
        expand: ``([M, 16, 1, 1], [M])``, ``M`` a multiple of 16; expand_norm: ``([M], [M])`` scale and shift.
        depthwise: ``([M, 1, 3, 3], [M])``; depthwise_norm: ``([M], [M])``.
        project: ``([16, M, 1, 1], [16])``.

    Returns:
        ``[B, 16, H, W]`` channels-last, equal to the torch layers ("same" zero padding) within float32 rounding.
    """
    b, c, h, w = x.shape
    hidden = expand[0].shape[0]
    shapes = {"expand": (expand[0].shape, (hidden, c, 1, 1)), "expand bias": (expand[1].shape, (hidden,)),
              "depthwise": (depthwise[0].shape, (hidden, 1, 3, 3)), "depthwise bias": (depthwise[1].shape, (hidden,)),
              "project": (project[0].shape, (c, hidden, 1, 1)), "project bias": (project[1].shape, (c,))}
    shapes.update({f"norm {i}": (t.shape, (hidden,)) for i, t in enumerate(expand_norm + depthwise_norm)})
    wrong = [f"{name} {tuple(got)} (not {want})" for name, (got, want) in shapes.items() if tuple(got) != want]
    if c != LANES or hidden % LANES or hidden == 0 or wrong:
        raise ValueError(f"inverted_residual_ffn takes x [B, {LANES}, H, W] and a hidden width that is a multiple "
                         f"of {LANES}; x {tuple(x.shape)}, " + (", ".join(wrong) or f"hidden {hidden}"))
    tensors = (x,) + expand + expand_norm + depthwise + depthwise_norm + project
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in tensors):
        raise ValueError("inverted_residual_ffn takes float32 CPU tensors")
    vectors = hidden // LANES
    # [M / 16, 16 inputs, 16 outputs]: the expansion's rows for each vector of hidden channels
    expand_rows = expand[0].detach().view(vectors, LANES, c).transpose(1, 2).contiguous()
    params = torch.stack([expand[1], *expand_norm, depthwise[1], *depthwise_norm]).detach().contiguous()  # [6, M]
    taps = depthwise[0].detach().view(hidden, 9).t().contiguous()  # [9, M]
    project_rows = project[0].detach().view(c, hidden).t().contiguous()  # [M, 16]
    out = torch.empty(b, h, w, c)
    run_parallel(_inverted_residual_ffn, x.detach().permute(0, 2, 3, 1).contiguous().numpy(), expand_rows.numpy(),
                 params.numpy(), taps.numpy(), project_rows.numpy(), project[1].detach().contiguous().numpy(),
                 out.numpy(), 4 * torch.get_num_threads())
    return out.permute(0, 3, 1, 2)


_ERF_NUMERATOR = (-1.60960333262415e-02, -2.95459980854025e-03, -7.34990630326855e-04, -5.69250639462346e-05,
                  -2.10102402082508e-06, 2.77068142495902e-08, -2.72614225801306e-10)
_ERF_DENOMINATOR = (-1.42647390514189e-02, -7.37332916720468e-03, -1.68282697438203e-03, -2.13374055278905e-04,
                    -1.45660718464996e-05)
"""erf(z) ~ z P(z^2) / Q(z^2) for ``|z| <= 4`` (beyond, +-1 in float32): the coefficients of P and Q from the
lowest power up, as Eigen's ``generic_fast_erf_float`` and XLA's ``ErfImpl32`` use them."""


def _gelu_lanes(builder: ir.IRBuilder, x: ir.Value) -> ir.Value:
    """LLVM IR: ``x / 2 (1 + erf(x / sqrt 2))`` of a :data:`LANE_VECTOR`, erf by :data:`_ERF_NUMERATOR` /
    :data:`_ERF_DENOMINATOR`."""
    contract = ("contract",)

    def floats(value):
        return ir.Constant(LANE_VECTOR, [float(np.float32(value))] * LANES)

    def horner(z2, coefficients):
        total = floats(coefficients[-1])
        for a in coefficients[-2::-1]:
            total = builder.fadd(builder.fmul(total, z2, flags=contract), floats(a), flags=contract)
        return total

    z = builder.fmul(x, floats(0.7071067811865476))
    z = builder.select(builder.fcmp_ordered("<", z, floats(4.0)), z, floats(4.0))
    z = builder.select(builder.fcmp_ordered(">", z, floats(-4.0)), z, floats(-4.0))
    z2 = builder.fmul(z, z)
    erf = builder.fdiv(builder.fmul(z, horner(z2, _ERF_NUMERATOR)), horner(z2, _ERF_DENOMINATOR))
    return builder.fmul(builder.fmul(x, floats(0.5)), builder.fadd(erf, floats(1.0)))


@intrinsic
def _gelu_affine_lanes(typingctx, dst, dst_at, src, src_at, params, scale_at, shift_at, residual, residual_at,
                       add):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = GELU(src[src_at:+16]) * params[scale_at:+16] + params[shift_at:+16]`` (``+
    residual[residual_at:+16]`` where ``add``; flat float32 arrays, in range by construction; ``src`` may be
    ``dst``)."""
    sig = types.void(dst, dst_at, src, src_at, params, scale_at, shift_at, residual, residual_at, add)

    def codegen(context, builder, signature, args):
        dst_p, src_p, params_p, residual_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                              for i in (0, 2, 4, 7))
        value = _gelu_lanes(builder, builder.load(_vector_at(builder, src_p, args[3]), align=4))
        value = builder.fadd(builder.fmul(value, builder.load(_vector_at(builder, params_p, args[5]), align=4),
                                          flags=("contract",)),
                             builder.load(_vector_at(builder, params_p, args[6]), align=4), flags=("contract",))
        with_residual = builder.fadd(value, builder.load(_vector_at(builder, residual_p, args[8]), align=4))
        builder.store(builder.select(_truth(builder, args[9]), with_residual, value),
                      _vector_at(builder, dst_p, args[1]), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _depthwise_lanes(typingctx, dst, dst_at, ring, row0, row1, row2, pixel_stride, taps, taps_at, tap_stride, params,
                     bias_at):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = params[bias_at:+16] + sum_{ky, kx} ring[row_ky + kx * pixel_stride:+16]
    taps[taps_at + (3 ky + kx) * tap_stride:+16]``: a depthwise 3x3 conv of 16 channels at one pixel (``row_ky``
    at its left neighbour; flat float32 arrays, in range by construction)."""
    sig = types.void(dst, dst_at, ring, row0, row1, row2, pixel_stride, taps, taps_at, tap_stride, params, bias_at)

    def codegen(context, builder, signature, args):
        dst_p, ring_p, taps_p, params_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                           for i in (0, 2, 7, 10))
        i64 = ir.IntType(64)
        total = builder.load(_vector_at(builder, params_p, args[11]), align=4)
        for ky in range(3):
            for kx in range(3):
                value = builder.load(_vector_at(builder, ring_p, builder.add(args[3 + ky], builder.mul(
                    args[6], ir.Constant(i64, kx)))), align=4)
                tap = builder.load(_vector_at(builder, taps_p, builder.add(args[8], builder.mul(
                    args[9], ir.Constant(i64, 3 * ky + kx)))), align=4)
                total = builder.fadd(total, builder.fmul(value, tap, flags=("contract",)), flags=("contract",))
        builder.store(total, _vector_at(builder, dst_p, args[1]), align=4)
        return context.get_dummy_value()

    return sig, codegen


FFN_PIXELS = 8 if WIDE_REGISTERS else 4
"""Pixels of a row that :func:`inverted_residual_ffn` and :func:`coarse_bottleneck` take through a conv together
(:func:`_conv1x1_pixels`, :func:`_conv3x3_pixels`), one accumulator each: independent chains of multiply-adds sharing
each weight row's load (one pixel at a time, the IRFFN projection's chain of 64 dependent multiply-adds made that
kernel as slow as the torch layers)."""


@intrinsic
def _conv1x1_pixels(typingctx, dst, dst_at, dst_stride, src, src_at, src_stride, inputs, rows, rows_at, bias, bias_at,
                    count, relu, lanes):  # pragma: no cover - compiled
    """``dst[dst_at + p * dst_stride:+lanes] = bias[bias_at:+16] + sum_{j < inputs} src[src_at + p * src_stride + j]
    rows[rows_at + 16 j:+16]`` (``max(., 0)`` where ``relu``; a masked store where ``lanes < 16``) for the first
    ``count`` of :data:`FFN_PIXELS` pixels ``p`` (the others read the last one and store nothing; flat float32
    arrays, in range by construction, ``inputs >= 1``)."""
    sig = types.void(dst, dst_at, dst_stride, src, src_at, src_stride, inputs, rows, rows_at, bias, bias_at, count,
                     relu, lanes)

    def codegen(context, builder, signature, args):
        dst_p, src_p, rows_p, bias_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                        for i in (0, 3, 7, 9))
        i64 = ir.IntType(64)
        contract = ("contract",)
        last = builder.sub(args[11], ir.Constant(i64, 1))
        starts = [builder.add(args[4], builder.mul(args[5], builder.select(
            builder.icmp_signed("<", ir.Constant(i64, p), args[11]), ir.Constant(i64, p), last)))
            for p in range(FFN_PIXELS)]
        bias = builder.load(_vector_at(builder, bias_p, args[10]), align=4)

        def add_input(j, totals):
            row = builder.load(_vector_at(builder, rows_p, builder.add(args[8], builder.mul(j, ir.Constant(
                i64, LANES)))), align=4)
            for p in range(FFN_PIXELS):
                value = _splat(builder, builder.load(builder.gep(src_p, [builder.add(starts[p], j)])))
                totals[p] = builder.fadd(totals[p], builder.fmul(value, row, flags=contract), flags=contract)
            return totals

        totals = _accumulating_loop(builder, args[6], [bias] * FFN_PIXELS, add_input)
        for p, total in enumerate(totals):
            with builder.if_then(builder.icmp_signed("<", ir.Constant(i64, p), args[11])):
                _store_rectified(builder, total, _vector_at(builder, dst_p, builder.add(args[1], builder.mul(
                    args[2], ir.Constant(i64, p)))), args[12], args[13])
        return context.get_dummy_value()

    return sig, codegen


def _store_rectified(builder: ir.IRBuilder, value: ir.Value, where: ir.Value, relu: ir.Value, lanes: ir.Value) -> None:
    """LLVM IR: store the :data:`LANE_VECTOR` ``value`` (``max(value, 0)`` where ``relu``) at ``where``, only its first
    ``lanes`` lanes where fewer than 16 (a masked store)."""
    i32 = ir.IntType(32)
    zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
    value = builder.select(_truth(builder, relu), builder.select(builder.fcmp_ordered(">", value, zero), value, zero),
                           value)
    count = builder.trunc(lanes, i32)
    lane_ints = ir.VectorType(i32, LANES)
    mask = builder.icmp_signed("<", ir.Constant(lane_ints, list(range(LANES))), _splat(builder, count, lane_ints))
    masked_store = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(ir.VoidType(), [LANE_VECTOR, LANE_VECTOR.as_pointer(), i32,
                                                        ir.VectorType(ir.IntType(1), LANES)]),
        f"llvm.masked.store.v{LANES}f32.p0v{LANES}f32")
    with builder.if_else(builder.icmp_signed(">=", count, ir.Constant(i32, LANES))) as (whole, part):
        with whole:
            builder.store(value, where, align=4)
        with part:
            builder.call(masked_store, [value, where, ir.Constant(i32, 4), mask])


@numba.njit(cache=True, nogil=True, parallel=True)
def _inverted_residual_ffn(features, expand_rows, params, taps, project_rows, project_bias, out,
                           shares):  # pragma: no cover - compiled
    """:func:`inverted_residual_ffn` of ``features`` ``[B, H, W, 16]`` with ``expand_rows`` ``[M / 16, 16, 16]``,
    ``params`` ``[6, M]`` (expansion bias, first BN scale and shift, depthwise bias, second BN scale and shift),
    ``taps`` ``[9, M]``, ``project_rows`` ``[M, 16]`` and ``project_bias`` ``[16]`` into ``out`` ``[B, H, W, 16]``;
    image rows in ``shares`` contiguous shares.

    Each share keeps three expanded rows (``GELU(conv1x1) * s1 + t1``) in a ring ``[3, W + 2, M]``, a zero column
    on either side and zero rows outside the image (the depthwise conv's zero padding).
    """
    b, h, w, c = features.shape
    hidden = params.shape[1]
    flat = features.reshape(-1)
    flat_rows = expand_rows.reshape(-1)
    flat_params = params.reshape(-1)
    flat_taps = taps.reshape(-1)
    flat_project = project_rows.reshape(-1)
    flat_out = out.reshape(-1)
    slot = (w + 2) * hidden  # one expanded image row of the ring
    rows = b * h
    for share in numba.prange(shares):
        ring = np.zeros(3 * slot, np.float32)
        held = np.full(3, -1, np.int64)  # which (image, row) each ring slot holds
        mixed = np.empty(FFN_PIXELS * hidden, np.float32)  # z of a block of pixels
        for row in range(rows * share // shares, rows * (share + 1) // shares):
            n = row // h
            y = row % h
            for yy in range(y - 1, y + 2):
                at, fill = _ring_row(held, ring, slot, n, yy, h)
                if not fill:
                    continue
                for x0 in range(0, w, FFN_PIXELS):
                    count = min(FFN_PIXELS, w - x0)
                    source = ((n * h + yy) * w + x0) * c
                    for v in range(0, hidden, LANES):
                        _conv1x1_pixels(ring, at + (x0 + 1) * hidden + v, hidden, flat, source, c, c, flat_rows, v * c,
                                        flat_params, v, count, False, LANES)
                    for x in range(x0, x0 + count):
                        for v in range(0, hidden, LANES):
                            target = at + (x + 1) * hidden + v
                            _gelu_affine_lanes(ring, target, ring, target, flat_params, hidden + v, 2 * hidden + v,
                                               ring, 0, False)
            top, middle, bottom = ((y + 2) % 3) * slot, ((y + 3) % 3) * slot, ((y + 4) % 3) * slot
            for x0 in range(0, w, FFN_PIXELS):
                count = min(FFN_PIXELS, w - x0)
                for p in range(count):
                    for v in range(0, hidden, LANES):
                        column = (x0 + p) * hidden + v  # the left neighbour's
                        _depthwise_lanes(mixed, p * hidden + v, ring, top + column, middle + column, bottom + column,
                                         hidden, flat_taps, v, hidden, flat_params, 3 * hidden + v)
                        _gelu_affine_lanes(mixed, p * hidden + v, mixed, p * hidden + v, flat_params, 4 * hidden + v,
                                           5 * hidden + v, ring, middle + column + hidden, True)
                _conv1x1_pixels(flat_out, ((n * h + y) * w + x0) * c, c, mixed, 0, hidden, hidden, flat_project, 0,
                                project_bias, 0, count, False, LANES)


def layer_norm_chain(x: Tensor, residual: Tensor | None, norms: list[tuple[Tensor, Tensor, float]],
                     keep_sum: bool = True) -> list[Tensor]:
    """``s = x (+ residual)``, then ``y_1 = LN_1(s)``, ``y_j = LN_j(y_{j-1})``: per-pixel LayerNorms
    over the 16 channels of float32 CPU tensors (no autograd), in one pass over the pixels.

    Args:
        x, residual: ``[B, 16, H, W]`` (channels-last is read in place); ``residual`` may be None.
        norms: ``(weight [16], bias [16], eps)`` of each LayerNorm in turn (biased variance, as
            :func:`fedetr.nn.model.channel_layer_norm`).
        keep_sum: return ``s`` too (only with a residual).

    Returns:
        ``[s,] y_1, ..., y_k``, new channels-last tensors, within float32 rounding of torch's.

    Why hand-written: the CMT block runs four LayerNorms and two residual sums on its 16-channel
    map, six torch passes (about 7 ms per 346x260 step on the Zen 5 VM, most of it each LayerNorm's
    permuted layout); three passes here (``benchmarks/bench_kernels.py``).
    """
    if x.ndim != 4 or x.shape[1] != LANES or (residual is not None and residual.shape != x.shape) or not norms:
        raise ValueError(f"layer_norm_chain takes [B, {LANES}, H, W] tensors and at least one norm, got "
                         f"{tuple(x.shape)}" + (f" and {tuple(residual.shape)}" if residual is not None else ""))
    tensors = [x] + ([residual] if residual is not None else []) + [t for w, b, _ in norms for t in (w, b)]
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in tensors):
        raise ValueError("layer_norm_chain takes float32 CPU tensors")
    if any(w.shape != (LANES,) or b.shape != (LANES,) for w, b, _ in norms):
        raise ValueError(f"each norm needs a [{LANES}] weight and bias")
    params = torch.stack([torch.stack([w.detach(), b.detach(), torch.full((LANES,), float(eps))])
                          for w, b, eps in norms]).numpy()  # [k, 3, 16]: weight, bias, eps (splat)
    keep = keep_sum and residual is not None
    outputs = torch.empty(len(norms) + keep, x.shape[0], x.shape[2], x.shape[3], LANES)
    extra = _pixels(residual) if residual is not None else np.zeros((0, LANES), np.float32)
    run_parallel(_layer_norm_chain, _pixels(x), extra, params, outputs.view(len(outputs), -1).numpy(), keep,
                 4 * torch.get_num_threads())
    return [out.permute(0, 3, 1, 2) for out in outputs]


@intrinsic
def _add_lanes(typingctx, dst, dst_at, a, a_at, b, b_at):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = a[a_at:+16] + b[b_at:+16]`` (flat float32 arrays, in range by construction)."""
    sig = types.void(dst, dst_at, a, a_at, b, b_at)

    def codegen(context, builder, signature, args):
        dst_p, a_p, b_p = (context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 2, 4))

        def vector(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        total = builder.fadd(builder.load(vector(a_p, args[3]), align=4), builder.load(vector(b_p, args[5]), align=4))
        builder.store(total, vector(dst_p, args[1]), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _layer_norm_lanes(typingctx, dst, dst_at, src, src_at, params, params_at):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = LN(src[src_at:+16])``, ``params[params_at:+48]`` the norm's weight, bias
    and eps (splat): mean and biased variance by butterfly sums of the 16 lanes, all in registers
    (flat float32 arrays, in range by construction)."""
    sig = types.void(dst, dst_at, src, src_at, params, params_at)

    def codegen(context, builder, signature, args):
        dst_p, src_p, params_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                  for i in (0, 2, 4))
        i32, i64 = ir.IntType(32), ir.IntType(64)

        def vector(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def lane_mean(v):  # every lane: the mean of v's 16 lanes
            width = 1
            while width < LANES:
                swapped = ir.Constant(ir.VectorType(i32, LANES), [j ^ width for j in range(LANES)])
                v = builder.fadd(v, builder.shuffle_vector(v, v, swapped))
                width *= 2
            return builder.fmul(v, ir.Constant(LANE_VECTOR, [1.0 / LANES] * LANES))

        value = builder.load(vector(src_p, args[3]), align=4)
        centred = builder.fsub(value, lane_mean(value))
        variance = lane_mean(builder.fmul(centred, centred))
        weight, bias, eps = (builder.load(vector(params_p, builder.add(args[5], ir.Constant(i64, j * LANES))),
                                          align=4) for j in range(3))
        sqrt = cgutils.get_or_insert_function(builder.module, ir.FunctionType(LANE_VECTOR, [LANE_VECTOR]),
                                              f"llvm.sqrt.v{LANES}f32")
        scale = builder.fdiv(weight, builder.call(sqrt, [builder.fadd(variance, eps)]))
        builder.store(builder.fadd(builder.fmul(centred, scale), bias), vector(dst_p, args[1]), align=4)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _layer_norm_chain(x, residual, params, outputs, keep_sum, shares):  # pragma: no cover - compiled
    """:func:`layer_norm_chain` on ``[pixels, 16]`` arrays into ``outputs`` ``[m, pixels * 16]`` (the
    sum first if ``keep_sum``), pixels in ``shares`` contiguous shares; an empty ``residual`` adds nothing."""
    n = x.shape[0]
    flat = x.reshape(-1)
    extra = residual.reshape(-1)
    add = residual.shape[0] > 0
    norms = params.shape[0]
    first = 1 if keep_sum else 0
    flat_params = params.reshape(-1)
    for share in numba.prange(shares):
        total = np.empty(LANES, np.float32)
        for i in range(n * share // shares, n * (share + 1) // shares):
            at = i * LANES
            if add and keep_sum:
                _add_lanes(outputs[0], at, flat, at, extra, at)
                _layer_norm_lanes(outputs[first], at, outputs[0], at, flat_params, 0)
            elif add:
                _add_lanes(total, 0, flat, at, extra, at)
                _layer_norm_lanes(outputs[first], at, total, 0, flat_params, 0)
            else:
                _layer_norm_lanes(outputs[first], at, flat, at, flat_params, 0)
            for j in range(1, norms):
                _layer_norm_lanes(outputs[first + j], at, outputs[first + j - 1], at, flat_params, 3 * LANES * j)

WINOGRAD_TILES = 8 if WIDE_REGISTERS else 4
"""Output tiles (2x2 pixels each) of one image row pair that :func:`winograd_conv3x3` multiplies together, one
accumulator of 16 output channels each (:func:`wide_vector_registers`: four fill AVX2's registers as eight fill
AVX-512's)."""
_WINOGRAD = {
    2: (((1, 0, -1, 0), (0, 1, 1, 0), (0, -1, 1, 0), (0, 1, 0, -1)),
        ((1, 0, 0), (1 / 2, 1 / 2, 1 / 2), (1 / 2, -1 / 2, 1 / 2), (0, 0, 1)),
        ((1, 1, 1, 0), (0, 1, -1, -1))),
    4: (((4, 0, -5, 0, 1, 0), (0, -4, -4, 1, 1, 0), (0, 4, -4, -1, 1, 0), (0, -2, -1, 2, 1, 0), (0, 2, -1, -2, 1, 0),
         (0, 4, 0, -5, 0, 1)),
        ((1 / 4, 0, 0), (-1 / 6, -1 / 6, -1 / 6), (-1 / 6, 1 / 6, -1 / 6), (1 / 24, 1 / 12, 1 / 6),
         (1 / 24, -1 / 12, 1 / 6), (0, 0, 1)),
        ((1, 1, 1, 1, 1, 0), (0, 1, -1, 2, -2, 0), (0, 1, 1, 4, 4, 0), (0, 1, -1, 8, -8, 1))),
}
"""``(B^T, G, A^T)`` of F(m x m, 3 x 3) by output tile ``m`` (Lavin and Gray 2016): a tile's outputs are
``A^T ((G g G^T) * (B^T d B)) A`` for the ``(m + 2) x (m + 2)`` input patch ``d``."""
TAIL_TILE = 4
"""The output tile of the output head's 3x3 conv (:func:`grouped_conv_relu_logits`): F(4x4, 3x3), 4 times fewer
multiply-adds than the direct conv (F(2x2, 3x3), the dense convs': 2.25). Its float32 error is about ten times the
direct conv's (the transforms' larger constants); there, before the logits, it moves them by 1e-4 at most
(``tests/test_nn_checkpoint.py``), where the dense convs' error would travel on through the deformable steps."""


def winograd_kernel(weight: Tensor, tile: int = 2) -> Tensor:
    """The transformed kernel ``[(m + 2)^2, C, O']`` of a 3x3 conv's ``weight`` ``[O, C, 3, 3]`` for F(m x m, 3x3),
    ``m = tile`` (2 for :func:`winograd_conv3x3`): entry ``((m + 2) a + b, c, o)`` is ``(G g_oc G^T)[a, b]``,
    computed in float64, stored float32; ``O'`` is ``O`` rounded up to a multiple of :data:`LANES` (zero columns)."""
    if weight.ndim != 4 or weight.shape[2:] != (3, 3) or tile not in _WINOGRAD:
        raise ValueError(f"winograd_kernel takes a 3x3 conv weight [O, C, 3, 3] and a tile in {sorted(_WINOGRAD)}, "
                         f"got {tuple(weight.shape)} and {tile}")
    o, c = weight.shape[:2]
    g = torch.tensor(_WINOGRAD[tile][1], dtype=torch.float64, device=weight.device)
    positions = (tile + 2) ** 2
    u = torch.einsum("ai,ocij,bj->abco", g, weight.detach().double(), g).reshape(positions, c, o)
    padded = u.new_zeros(positions, c, -(-o // LANES) * LANES)
    padded[..., :o] = u
    return padded.float()


def winograd_applies(x: Tensor | tuple[Tensor, ...]) -> bool:
    """Whether :func:`winograd_conv3x3` takes ``x`` ``[B, C, H, W]`` (or the parts of one along its channels): float32
    on the CPU, no autograd, wide enough for one block of :data:`WINOGRAD_TILES` tiles (``W >= 2 * WINOGRAD_TILES -
    1``)."""
    parts = x if isinstance(x, tuple) else (x,)
    return (all(t.ndim == 4 and t.shape[0] == parts[0].shape[0] and t.shape[2:] == parts[0].shape[2:] for t in parts)
            and parts[0].shape[3] >= 2 * WINOGRAD_TILES - 1 and compiled_kernel_applies(*parts))


def winograd_conv3x3(x: Tensor | tuple[Tensor, ...], kernel: Tensor, bias: Tensor | None, out_channels: int,
                     relu: bool = False) -> Tensor:
    """Dense 3x3 conv, stride 1, zero padding 1, by Winograd's minimal filtering F(2x2, 3x3), ReLU'd if
    ``relu``, for float32 CPU tensors, no autograd.

    Why hand-written: torch's CPU convolutions (oneDNN) compute these convs directly, 9 multiply-adds per
    input channel, output channel and pixel; F(2x2, 3x3) takes 16 per 2x2 tile, 2.25 times fewer, for a few
    additions per value (Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016). Each
    parallel share walks pairs of image rows, keeping four padded input rows in a ring (two new ones a
    pair); for :data:`WINOGRAD_TILES` tiles at a time it transforms the 4x4 input patches (``B^T d B``, 16
    channels per LLVM vector), multiplies each of the 16 positions by the transformed kernel (the tiles'
    totals in registers, the kernel rows shared) and transforms the products back (``A^T m A``), adding the
    bias and the ReLU as it stores them. The float32 error is below the direct conv's
    (``tests/test_nn_cpu_kernels.py``: about half of it against float64 on the network's shapes).

    Args:
        x: ``[B, C, H, W]``, any ``C`` (channels-last is read in place), ``W >= 2 * WINOGRAD_TILES - 1``; or a
            tuple of the parts of such a map along its channels, each ``[B, C_i, H, W]``, which the kernel reads into
            its ring side by side (the concatenation is never written).
        kernel: ``[16, C, O']`` from :func:`winograd_kernel`; bias: ``[out_channels]`` or None.
        out_channels: ``O <= O'``, the conv's output channels.

    Returns:
        ``[B, O, H, W]`` channels-last, equal to ``F.conv2d(x, weight, bias, padding=1)`` (then ``relu``)
        within float32 rounding.
    """
    parts = x if isinstance(x, tuple) else (x,)
    b, _, h, w = parts[0].shape
    c = sum(t.shape[1] for t in parts)
    wide = -(-out_channels // LANES) * LANES
    if kernel.shape != (16, c, wide) or (bias is not None and bias.shape != (out_channels,)):
        raise ValueError(f"x {[tuple(t.shape) for t in parts]}, kernel {tuple(kernel.shape)}, bias "
                         f"{None if bias is None else tuple(bias.shape)}: not a Winograd kernel of {c} inputs and "
                         f"{out_channels} outputs")
    if not winograd_applies(x) or kernel.dtype != torch.float32 or kernel.device.type != "cpu":
        raise ValueError(f"winograd_conv3x3 takes float32 CPU tensors without autograd at least "
                         f"{2 * WINOGRAD_TILES - 1} pixels wide, parts of one size, got "
                         f"{[(t.dtype, tuple(t.shape), t.device.type) for t in parts]}")
    shift = torch.zeros(wide)
    if bias is not None:
        shift[:out_channels] = bias.detach()
    out = torch.empty(b, h, w, out_channels)
    features = tuple(t.detach().permute(0, 2, 3, 1).contiguous().numpy() for t in parts)
    run_parallel(_winograd_conv, features, kernel.contiguous().numpy(), shift.numpy(), relu, out.numpy(),
                 4 * torch.get_num_threads())
    return out.permute(0, 3, 1, 2)


def _vector_at(builder: ir.IRBuilder, base: ir.Value, index: ir.Value) -> ir.Value:
    """LLVM IR: the :data:`LANE_VECTOR` pointer at ``base[index]``."""
    return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())


def _linear_combinations(builder: ir.IRBuilder, matrix, values: list[ir.Value]) -> list[ir.Value]:
    """LLVM IR: ``matrix @ values`` for vectors ``values`` and a constant ``matrix`` (the Winograd transforms:
    zeros skipped, ones as additions and subtractions, other entries as multiply-adds)."""
    out = []
    for row in matrix:
        total = None
        for coefficient, value in zip(row, values):
            if coefficient == 0:
                continue
            if abs(coefficient) != 1:
                value = builder.fmul(value, ir.Constant(LANE_VECTOR, [float(abs(coefficient))] * LANES),
                                     flags=("contract",))
            if total is None:
                total = value if coefficient > 0 else builder.fneg(value)
            else:
                total = (builder.fadd if coefficient > 0 else builder.fsub)(total, value, flags=("contract",))
        out.append(total)
    return out


def _winograd_input_intrinsic(tile: int):
    """The intrinsic ``(v, v_at, v_stride, ring, rows, column, pixel_stride)`` of F(m x m, 3x3), ``m = tile``:
    ``v[v_at + p * v_stride:+16] = (B^T d B)[p // a, p % a]`` for the ``a x a`` patch (``a = m + 2``) ``d[i, j] =
    ring[rows[i] + column + j * pixel_stride:+16]`` (16 channels; flat arrays, ``rows`` int64, in range by
    construction)."""
    transform = _WINOGRAD[tile][0]
    size = tile + 2

    @intrinsic
    def winograd_input(typingctx, v, v_at, v_stride, ring, rows, column, pixel_stride):  # pragma: no cover - compiled
        sig = types.void(v, v_at, v_stride, ring, rows, column, pixel_stride)

        def codegen(context, builder, signature, args):
            v_p, ring_p, rows_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                   for i in (0, 3, 4))
            i64 = ir.IntType(64)
            patch = []
            for i in range(size):
                start = builder.add(builder.load(builder.gep(rows_p, [ir.Constant(i64, i)])), args[5])
                patch.append([builder.load(_vector_at(builder, ring_p, builder.add(start, builder.mul(
                    args[6], ir.Constant(i64, j)))), align=4) for j in range(size)])
            # columns[j][i] = (B^T d)[i, j]
            columns = [_linear_combinations(builder, transform, [patch[i][j] for i in range(size)])
                       for j in range(size)]
            for i in range(size):
                row = _linear_combinations(builder, transform, [columns[j][i] for j in range(size)])
                for j, value in enumerate(row):
                    at = builder.add(args[1], builder.mul(args[2], ir.Constant(i64, size * i + j)))
                    builder.store(value, _vector_at(builder, v_p, at), align=4)
            return context.get_dummy_value()

        return sig, codegen

    return winograd_input


def _winograd_inverse(builder: ir.IRBuilder, tile: int, m: list[list[ir.Value]]) -> list[list[ir.Value]]:
    """LLVM IR: ``A^T m A`` of F(m x m, 3x3), ``m = tile``, for the ``(m + 2) x (m + 2)`` products ``m`` (rows of
    vectors): the tile's ``m x m`` outputs."""
    transform = _WINOGRAD[tile][2]
    size = tile + 2
    columns = [_linear_combinations(builder, transform, [m[i][j] for i in range(size)]) for j in range(size)]
    return [_linear_combinations(builder, transform, [columns[j][r] for j in range(size)]) for r in range(tile)]


_winograd_input = _winograd_input_intrinsic(2)
_tail_input = _winograd_input_intrinsic(TAIL_TILE)


@intrinsic
def _winograd_product(typingctx, m, m_at, v, v_at, v_tile, u, u_at, u_row, depth):  # pragma: no cover - compiled
    """``m[m_at + t * u_row:+16] = sum_{k < depth} v[v_at + t * v_tile + k] u[u_at + k * u_row:+16]`` for the
    :data:`WINOGRAD_TILES` tiles ``t`` (one position's product of 16 outputs; flat float32 arrays, in range by
    construction): the tiles' totals stay in registers, each kernel row loaded once for all of them."""
    sig = types.void(m, m_at, v, v_at, v_tile, u, u_at, u_row, depth)

    def codegen(context, builder, signature, args):
        m_p, v_p, u_p = (context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 2, 5))
        i64 = ir.IntType(64)
        contract = ("contract",)
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)

        def add_input(k, totals):
            row = builder.load(_vector_at(builder, u_p, builder.add(args[6], builder.mul(k, args[7]))), align=4)
            for t in range(WINOGRAD_TILES):
                at = builder.add(builder.add(args[3], builder.mul(args[4], ir.Constant(i64, t))), k)
                value = _splat(builder, builder.load(builder.gep(v_p, [at])))
                totals[t] = builder.fadd(totals[t], builder.fmul(value, row, flags=contract), flags=contract)
            return totals

        totals = _accumulating_loop(builder, args[8], [zero] * WINOGRAD_TILES, add_input)
        for t, total in enumerate(totals):
            at = builder.add(args[1], builder.mul(args[7], ir.Constant(i64, t)))
            builder.store(total, _vector_at(builder, m_p, at), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _winograd_output(typingctx, out, out_at, row_stride, pixel_stride, m, m_at, m_stride, bias, bias_at, relu,
                     lanes, right, below):  # pragma: no cover - compiled
    """One tile's 2x2 outputs of 16 channels: ``(A^T m A)[r, s] + bias[bias_at:+16]`` (``max(., 0)`` where
    ``relu``) stored at ``out[out_at + r * row_stride + s * pixel_stride]``, from ``m[m_at + p * m_stride:+16]``
    for the 16 positions ``p``; only the first ``lanes`` channels (a masked store where ``lanes < 16``), the
    right column where ``right``, the lower row where ``below`` (flat float32 arrays, in range by construction)."""
    sig = types.void(out, out_at, row_stride, pixel_stride, m, m_at, m_stride, bias, bias_at, relu, lanes, right,
                     below)

    def codegen(context, builder, signature, args):
        out_p, m_p, bias_p = (context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 4, 7))
        i64 = ir.IntType(64)

        m = [[builder.load(_vector_at(builder, m_p, builder.add(args[5], builder.mul(args[6], ir.Constant(
            i64, 4 * i + j)))), align=4) for j in range(4)] for i in range(4)]
        bias = builder.load(_vector_at(builder, bias_p, args[8]), align=4)
        for r, row in enumerate(_winograd_inverse(builder, 2, m)):
            for s, value in enumerate(row):
                value = builder.fadd(value, bias)
                where = _vector_at(builder, out_p, builder.add(args[1], builder.add(
                    builder.mul(args[2], ir.Constant(i64, r)), builder.mul(args[3], ir.Constant(i64, s)))))
                wanted = [flag for flag, needed in ((args[11], s == 1), (args[12], r == 1)) if needed]
                condition = ir.Constant(ir.IntType(1), 1)
                for flag in wanted:
                    condition = builder.and_(condition, _truth(builder, flag))
                with builder.if_then(condition):
                    _store_rectified(builder, value, where, args[9], args[10])
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _winograd_conv(parts, kernel, bias, relu, out, shares):  # pragma: no cover - compiled
    """:func:`winograd_conv3x3` of the channels-last ``[B, H, W, C]`` map whose channels are those of ``parts`` (a
    tuple of ``[B, H, W, C_i]`` arrays) side by side, with ``kernel`` ``[16, C, O']`` and ``bias``
    ``[O']`` into ``out`` ``[B, H, W, O]``; pairs of image rows in ``shares`` contiguous shares.

    Each share keeps the four input rows of a row pair in a ring ``[4, W' + 2, C']`` (``W'`` the width rounded up
    to even, ``C'`` the channels to a multiple of 16; zero borders and padding channels, whose transforms the
    products never read). A pair's last block of tiles starts at ``tiles - WINOGRAD_TILES``, overlapping the
    block before it (the same values written twice).
    """
    b, h, w = out.shape[:3]
    c = 0
    for part in parts:
        c += part.shape[3]
    o = out.shape[3]
    wide = kernel.shape[2]
    lanes_c = -(-c // LANES) * LANES
    tiles_y, tiles_x = (h + 1) // 2, (w + 1) // 2
    slot = (2 * tiles_x + 2) * lanes_c  # one padded input row of the ring
    flat_kernel = kernel.reshape(-1)
    flat_out = out.reshape(-1)
    pairs = b * tiles_y
    for share in numba.prange(shares):
        ring = np.zeros(4 * slot, np.float32)
        v = np.empty(16 * WINOGRAD_TILES * lanes_c, np.float32)  # [position, tile, channel]
        m = np.empty(16 * WINOGRAD_TILES * wide, np.float32)  # [position, tile, output]
        rows = np.empty(4, np.int64)
        first = pairs * share // shares
        for pair in range(first, pairs * (share + 1) // shares):
            n = pair // tiles_y
            ty = pair % tiles_y
            for i in range(4):
                y = 2 * ty - 1 + i
                at = ((y + 1) % 4) * slot
                rows[i] = at
                if i < 2 and ty > 0 and pair > first:
                    continue  # held from the pair above
                if y < 0 or y >= h:
                    ring[at:at + slot] = 0.0
                    continue
                offset = 0  # the part's first channel in the ring
                for part in parts:
                    flat = part.reshape(-1)
                    k = part.shape[3]
                    source = (n * h + y) * w * k
                    for x in range(w):
                        dst, src = at + (x + 1) * lanes_c + offset, source + x * k
                        for cb in range(0, k - LANES + 1, LANES):
                            _copy_lanes(ring, dst + cb, flat, src + cb)
                        for ch in range(k - k % LANES, k):
                            ring[dst + ch] = flat[src + ch]
                    offset += k
            oy = 2 * ty
            for t0 in range(0, tiles_x, WINOGRAD_TILES):
                t0 = min(t0, tiles_x - WINOGRAD_TILES)
                for t in range(WINOGRAD_TILES):
                    column = 2 * (t0 + t) * lanes_c
                    for cb in range(0, lanes_c, LANES):
                        _winograd_input(v, t * lanes_c + cb, WINOGRAD_TILES * lanes_c, ring, rows, column + cb, lanes_c)
                for p in range(16):
                    for ob in range(0, wide, LANES):
                        _winograd_product(m, p * WINOGRAD_TILES * wide + ob, v, p * WINOGRAD_TILES * lanes_c, lanes_c,
                                          flat_kernel, p * c * wide + ob, wide, c)
                for t in range(WINOGRAD_TILES):
                    ox = 2 * (t0 + t)
                    for ob in range(0, wide, LANES):
                        _winograd_output(flat_out, ((n * h + oy) * w + ox) * o + ob, w * o, o, m, t * wide + ob,
                                         WINOGRAD_TILES * wide, bias, ob, relu, o - ob, ox + 1 < w, oy + 1 < h)


def grouped_conv_relu_logits(x: Tensor, weight: Tensor, bias: Tensor, head_weight: Tensor, head_bias: Tensor,
                             residual: Tensor | None = None, residual_scale: Tensor | None = None,
                             expand: tuple[Tensor, Tensor] | None = None) -> Tensor:
    """``conv1x1(relu(conv3x3(t)))``, both grouped in ``G`` groups, for float32 CPU tensors, no autograd.

    ``t`` is ``x``, or with ``expand = (weight, bias)`` the grouped 1x1 conv of ``x`` by them; with a
    ``residual``, ``relu(t + residual * residual_scale)``. That is the output head from its
    bottleneck's last conv on (the expansion, the sum with the block's input, its ReLU and the
    squeeze-excitation scale of that input), formed as the kernel takes each image row in: the
    140-channel maps in between (50 MB each at 346x260) are never written.

    Why hand-written: these are the output head's last layers, and oneDNN runs a 3x3 conv of 10
    groups of 14 channels at about half its rate for the network's dense 3x3 convolutions (119
    against 260 - 351 GFLOP/s on the Zen 5 VM: ``benchmarks/bench_network.py --conv-rates``),
    then writes the 140-channel result (50 MB at 346x260) for the ReLU and the 1x1 conv to read
    again. With 14 outputs per group, a vector of outputs takes one input value per multiply-add,
    so the kernel shares each kernel row across tiles instead. The 3x3 conv is Winograd's F(4x4, 3x3)
    (:data:`TAIL_TILE`; 4 times fewer multiply-adds than the direct conv): rows are taken in bands of four,
    :data:`WINOGRAD_TILES` 4x4 tiles at a time, each kernel row loaded once for all of them, each transformed
    input value one broadcast operand of a multiply-add, and a pixel's group outputs stay in one register from
    the inverse transform to its logit. 346x260, Zen 3 VM: with F(2x2, 3x3) the tail took 28.5 / 33.6 ms against
    34.3 / 43.4 ms with the direct conv's nine taps (two alternating runs of ``bench_kernels.py --repeats 3
    --threads 2``); F(4x4, 3x3) took the output head from 58.1 to 54.4 ms (``bench_against.py``, 20 pairs).

    Args:
        x: ``[B, G * C, H, W]`` (channels-last is read in place), or ``[B, G * M, H, W]`` with ``expand``
            (planar is read in place).
        weight: ``[G * K, C, 3, 3]``, ``C`` and ``K`` at most 16 per group; bias: ``[G * K]``.
        head_weight: ``[G, K, 1, 1]``; head_bias: ``[G]``.
        residual: optional, ``[B, G * C, H, W]`` (channels-last is read in place);
        residual_scale: ``[B, G * C]``, with ``residual`` (per sample and channel).
        expand: optional ``([G * C, M, 1, 1], [G * C])``.

    Returns:
        ``[B, G, H, W]`` logits (channels-last memory), zero padding ("same"), equal to the torch
        layers within float32 rounding.
    """
    b, in_channels, h, w = x.shape
    groups = head_weight.shape[0]
    channels = groups * weight.shape[1]
    per_group, outputs, per_input = weight.shape[1], weight.shape[0] // groups, in_channels // groups
    if expand is not None and (expand[0].shape != (channels, per_input, 1, 1) or expand[1].shape != (channels,)
                               or in_channels != groups * per_input):
        raise ValueError(f"expand {tuple(expand[0].shape)}, {tuple(expand[1].shape)} does not take x "
                         f"{tuple(x.shape)} to {groups} groups of {per_group} channels")
    if expand is None and in_channels != channels:
        raise ValueError(f"x {tuple(x.shape)}, weight {tuple(weight.shape)}, head {tuple(head_weight.shape)}: "
                         f"not {groups} groups of at most {LANES} inputs and outputs")
    if (channels != groups * per_group or weight.shape != (groups * outputs, per_group, 3, 3)
            or bias.shape != (groups * outputs,) or head_weight.shape != (groups, outputs, 1, 1)
            or head_bias.shape != (groups,) or max(per_group, outputs) > LANES):
        raise ValueError(f"x {tuple(x.shape)}, weight {tuple(weight.shape)}, head {tuple(head_weight.shape)}: "
                         f"not {groups} groups of at most {LANES} inputs and outputs")
    if (residual is None) != (residual_scale is None) or (
            residual is not None and (residual.shape != (b, channels, h, w) or residual_scale.shape != (b, channels))):
        raise ValueError(f"residual and residual_scale go together, as {(b, channels, h, w)} and {(b, channels)}")
    tensors = ((x, weight, bias, head_weight, head_bias) + ((residual, residual_scale) if residual is not None else ())
               + (tuple(expand) if expand is not None else ()))
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in tensors):
        raise ValueError("grouped_conv_relu_logits takes float32 CPU tensors")
    # [G, position, C, 16]: each group's transformed kernel, zero outputs padding the vector
    kernel = torch.stack([winograd_kernel(part, TAIL_TILE)
                          for part in weight.detach().view(groups, outputs, per_group, 3, 3)])
    vectors = weight.new_zeros(groups, 2, LANES)  # per group: the conv's bias, the 1x1 head's weights
    vectors[:, 0, :outputs] = bias.detach().view(groups, outputs)
    vectors[:, 1, :outputs] = head_weight.detach().view(groups, outputs)
    scales = x.new_zeros(b if residual is not None else 0, groups, LANES)  # per group, 16 lanes
    if residual is not None:
        scales[..., :per_group] = residual_scale.detach().view(b, groups, per_group)
        residual = residual.detach().permute(0, 2, 3, 1).contiguous().numpy()
    else:
        residual = np.zeros((0, 0, 0, 0), np.float32)
    # per group: the expansion's [M, 16] weight rows (one per input) and its 16-lane bias
    expand_rows = x.new_zeros(groups if expand is not None else 0, per_input, LANES)
    expand_bias = x.new_zeros(groups if expand is not None else 0, LANES)
    if expand is not None:
        expand_rows[..., :per_group] = expand[0].detach().view(groups, per_group, per_input).transpose(1, 2)
        expand_bias[:, :per_group] = expand[1].detach().view(groups, per_group)
    out = torch.empty(b, h, w, groups)
    # the expansion reads its input planar (as grouped_conv3x3_planar writes it), the conv channels-last
    features = x.detach().contiguous() if expand is not None else x.detach().permute(0, 2, 3, 1).contiguous()
    run_parallel(_grouped_conv_logits, features.numpy(), residual,
                 scales.numpy(), expand_rows.numpy(), expand_bias.numpy(), kernel.numpy(), vectors.numpy(),
                 head_bias.detach().contiguous().numpy(), out.numpy(), 4 * torch.get_num_threads())
    return out.permute(0, 3, 1, 2)


@intrinsic
def _copy_lanes(typingctx, dst, dst_at, src, src_at):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = src[src_at:+16]`` (flat float32 arrays, in range by construction)."""
    sig = types.void(dst, dst_at, src, src_at)

    def codegen(context, builder, signature, args):
        dst_p, src_p = (context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 2))
        value = builder.load(builder.bitcast(builder.gep(src_p, [args[3]]), LANE_VECTOR.as_pointer()), align=4)
        builder.store(value, builder.bitcast(builder.gep(dst_p, [args[1]]), LANE_VECTOR.as_pointer()), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _residual_relu_lanes(typingctx, dst, dst_at, src, src_at, residual, residual_at, scale,
                         scale_at):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = max(src[src_at:+16] + residual[residual_at:+16] * scale[scale_at:+16], 0)``
    (flat float32 arrays, in range by construction; ``src`` may be ``dst``)."""
    sig = types.void(dst, dst_at, src, src_at, residual, residual_at, scale, scale_at)

    def codegen(context, builder, signature, args):
        dst_p, src_p, res_p, scale_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                        for i in (0, 2, 4, 6))

        def vector(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        total = builder.fadd(builder.load(vector(src_p, args[3]), align=4),
                             builder.fmul(builder.load(vector(res_p, args[5]), align=4),
                                          builder.load(vector(scale_p, args[7]), align=4), flags=("contract",)),
                             flags=("contract",))
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
        builder.store(builder.select(builder.fcmp_ordered(">", total, zero), total, zero), vector(dst_p, args[1]),
                      align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _expand_lanes(typingctx, dst, dst_at, src, src_at, src_stride, count, rows, rows_at, bias, bias_at,
                  relu):  # pragma: no cover - compiled
    """``dst[dst_at:+16] = bias[bias_at:+16] + sum_{j < count} src[src_at + j src_stride] rows[rows_at + 16 j:+16]``
    (then ``max(., 0)`` where ``relu``): one pixel's grouped 1x1 conv into a 16-lane slot (flat
    float32 arrays, in range by construction, ``count >= 1``; ``src_stride`` 1 for a channels-last
    source, the plane for a planar one)."""
    sig = types.void(dst, dst_at, src, src_at, src_stride, count, rows, rows_at, bias, bias_at, relu)

    def codegen(context, builder, signature, args):
        dst_p, src_p, rows_p, bias_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                        for i in (0, 2, 6, 8))
        i64 = ir.IntType(64)

        def vector(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def add_input(j, totals):
            value = _splat(builder, builder.load(builder.gep(src_p, [builder.add(args[3], builder.mul(j, args[4]))])))
            row = builder.load(vector(rows_p, builder.add(args[7], builder.mul(j, ir.Constant(i64, LANES)))), align=4)
            return [builder.fadd(totals[0], builder.fmul(value, row, flags=("contract",)), flags=("contract",))]

        (total,) = _accumulating_loop(builder, args[5], [builder.load(vector(bias_p, args[9]), align=4)], add_input)
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
        total = builder.select(_truth(builder, args[10]), builder.select(builder.fcmp_ordered(">", total, zero),
                                                                          total, zero), total)
        builder.store(total, vector(dst_p, args[1]), align=4)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _ring_row(held, ring, slot, n, yy, h):  # pragma: no cover - compiled
    """``(at, fill)``: where image row ``yy`` (-1 to ``h + len(held) - 3``, the padding rows included) of image
    ``n`` starts in ``ring``, a flat ring of ``len(held)`` rows of ``slot`` floats each, and whether the caller must
    copy the row in (it is newly held there and inside the image; a newly held row outside the image is zeroed
    here). ``held`` records each ring row's image row."""
    size = held.shape[0]
    index = (yy + size) % size
    at = index * slot
    key = n * (h + size) + yy + 1  # rows -1 to h + size - 3 (a band's last reaches past the image): one key each
    if held[index] == key:
        return at, False
    held[index] = key
    if yy < 0 or yy >= h:
        ring[at:at + slot] = 0.0
        return at, False
    return at, True


@intrinsic
def _winograd_logits(typingctx, logits, m, m_at, m_stride, vectors, vectors_at,
                     head_bias):  # pragma: no cover - compiled
    """``logits[m r + s] = head_bias + head . relu(bias + (A^T m A)[r, s])`` for one tile of a group (``m =``
    :data:`TAIL_TILE`), from ``m[m_at + p * m_stride:+16]`` (its ``(m + 2)^2`` positions' products) and the group's
    bias and head vectors at ``vectors[vectors_at:+16]``, ``[vectors_at + 16:+16]`` (flat float32 arrays, in range by
    construction)."""
    sig = types.void(logits, m, m_at, m_stride, vectors, vectors_at, head_bias)

    def codegen(context, builder, signature, args):
        logits_p, m_p, vectors_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                    for i in (0, 1, 4))
        i32, i64 = ir.IntType(32), ir.IntType(64)
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)

        size = TAIL_TILE + 2
        m = [[builder.load(_vector_at(builder, m_p, builder.add(args[2], builder.mul(args[3], ir.Constant(
            i64, size * i + j)))), align=4) for j in range(size)] for i in range(size)]
        bias = builder.load(_vector_at(builder, vectors_p, args[5]), align=4)
        head = builder.load(_vector_at(builder, vectors_p, builder.add(args[5], ir.Constant(i64, LANES))), align=4)
        for r, row in enumerate(_winograd_inverse(builder, TAIL_TILE, m)):
            for s, value in enumerate(row):
                value = builder.fadd(value, bias)
                terms = builder.fmul(builder.select(builder.fcmp_ordered(">", value, zero), value, zero), head)
                width = LANES
                while width > 1:  # pairwise sum of the 16 products
                    width //= 2
                    low = builder.shuffle_vector(terms, terms, ir.Constant(ir.VectorType(i32, width),
                                                                           list(range(width))))
                    high = builder.shuffle_vector(terms, terms, ir.Constant(ir.VectorType(i32, width),
                                                                            list(range(width, 2 * width))))
                    terms = builder.fadd(low, high)
                logit = builder.fadd(builder.extract_element(terms, ir.Constant(i32, 0)), args[6])
                builder.store(logit, builder.gep(logits_p, [ir.Constant(i64, TAIL_TILE * r + s)]))
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _grouped_conv_logits(features, residual, scales, expand_rows, expand_bias, kernel, vectors, head_bias, out,
                         shares):  # pragma: no cover - compiled
    """:func:`grouped_conv_relu_logits` on ``features`` ``[B, H, W, G * C]`` (or planar ``[B, G * M, H, W]``
    taken through ``expand_rows`` ``[G, M, 16]`` and ``expand_bias`` ``[G, 16]`` unless those are
    empty; plus ``residual`` ``[B, H, W, G * C]`` times ``scales`` ``[B, G, 16]``, ReLU'd, unless
    ``residual`` is empty), ``kernel`` ``[G, 16, C, 16]`` (each group's Winograd kernel), ``vectors``
    ``[G, 2, 16]`` into ``out`` ``[B, H, W, G]``; bands of :data:`TAIL_TILE` image rows in ``shares`` contiguous
    shares.

    Each share keeps ``TAIL_TILE + 2`` image rows in a ring ``band`` ``[TAIL_TILE + 2, G, columns, 16]``: every
    pixel's group channels
    in a 16-float slot (its lanes past the group's channels hold the next group's, which the products never
    read), a zero column on either side (the padding) and spare zero columns up to a whole block of tiles
    (never written: only columns 1 to W take data; the outputs they give are not stored). A row is copied in
    once, when the share reaches it, and serves the bands of rows that read it.
    """
    b, h, w = out.shape[:3]
    groups, per_group = kernel.shape[0], kernel.shape[2]
    channels = groups * per_group
    with_expand = expand_rows.size > 0
    in_channels = features.shape[1] if with_expand else channels
    plane = h * w
    flat = features.reshape(-1)
    with_residual = residual.size > 0
    flat_residual = residual.reshape(-1)
    flat_scales = scales.reshape(-1)
    per_input = in_channels // groups
    flat_rows = expand_rows.reshape(-1)
    flat_expand_bias = expand_bias.reshape(-1)
    total = b * h * w * channels
    weights = kernel.reshape(-1)
    vector_rows = vectors.reshape(-1)
    size = TAIL_TILE + 2  # a tile's input patch
    positions = size * size
    tiles_y, tiles_x = -(-h // TAIL_TILE), -(-w // TAIL_TILE)
    blocks = -(-tiles_x // WINOGRAD_TILES)
    columns = TAIL_TILE * blocks * WINOGRAD_TILES + 2
    slot = groups * columns * LANES  # one image row of the ring
    bands = b * tiles_y
    for share in numba.prange(shares):
        band = np.zeros(size * slot, np.float32)
        held = np.full(size, -1, np.int64)  # which (image, row) each ring slot holds
        v = np.empty(positions * WINOGRAD_TILES * LANES, np.float32)  # [position, tile, channel]
        m = np.empty(positions * WINOGRAD_TILES * LANES, np.float32)  # [position, tile, output]
        logits = np.empty(TAIL_TILE * TAIL_TILE, np.float32)
        rows = np.empty(size, np.int64)
        group_rows = np.empty(size, np.int64)
        for band_index in range(bands * share // shares, bands * (share + 1) // shares):
            n = band_index // tiles_y
            y0 = TAIL_TILE * (band_index % tiles_y)
            for i in range(size):
                yy = y0 - 1 + i
                at, fill = _ring_row(held, band, slot, n, yy, h)
                rows[i] = at
                if not fill:
                    continue
                if with_expand:  # group by group: each reads its planes' rows in order
                    for g in range(groups):
                        for x in range(w):
                            _expand_lanes(band, at + g * columns * LANES + (x + 1) * LANES, flat,
                                          (n * in_channels + g * per_input) * plane + yy * w + x, plane, per_input,
                                          flat_rows, g * per_input * LANES, flat_expand_bias, g * LANES, False)
                # pixel by pixel, each pixel's groups in turn: its channels-last row is read in order (group by
                # group, each pass read 64 of every 560 bytes: the output tail 59 -> 44 ms at 346x260, Zen 3 VM)
                for x in range(w):
                    pixel = (n * h + yy) * w + x
                    for g in range(groups):
                        source = pixel * channels + g * per_group  # t's (and the residual's) group channels
                        target = at + g * columns * LANES + (x + 1) * LANES
                        scale_at = (n * groups + g) * LANES
                        if source + LANES > total:  # the last pixel's last group: a 16-lane read would overrun
                            for j in range(per_group):
                                value = band[target + j] if with_expand else flat[source + j]
                                if with_residual:
                                    value = max(value + flat_residual[source + j] * flat_scales[scale_at + j], 0.0)
                                band[target + j] = value
                        elif with_residual and with_expand:
                            _residual_relu_lanes(band, target, band, target, flat_residual, source, flat_scales,
                                                 scale_at)
                        elif with_residual:
                            _residual_relu_lanes(band, target, flat, source, flat_residual, source, flat_scales,
                                                 scale_at)
                        elif not with_expand:
                            _copy_lanes(band, target, flat, source)
            for g in range(groups):  # group by group: its 32 KB of transformed kernel stay near along the band
                for i in range(size):
                    group_rows[i] = rows[i] + g * columns * LANES
                for block in range(blocks):
                    t0 = block * WINOGRAD_TILES
                    for t in range(WINOGRAD_TILES):
                        _tail_input(v, t * LANES, WINOGRAD_TILES * LANES, band, group_rows,
                                    TAIL_TILE * (t0 + t) * LANES, LANES)
                    for p in range(positions):
                        _winograd_product(m, p * WINOGRAD_TILES * LANES, v, p * WINOGRAD_TILES * LANES, LANES,
                                          weights, (g * positions + p) * per_group * LANES, LANES, per_group)
                    for t in range(WINOGRAD_TILES):
                        x0 = TAIL_TILE * (t0 + t)
                        if x0 >= w:
                            break
                        _winograd_logits(logits, m, t * LANES, WINOGRAD_TILES * LANES, vector_rows, g * 2 * LANES,
                                         head_bias[g])
                        for r in range(min(TAIL_TILE, h - y0)):
                            for s in range(min(TAIL_TILE, w - x0)):
                                out[n, y0 + r, x0 + s, g] = logits[TAIL_TILE * r + s]


def concat_leading_channels(parts: list[Tensor], keep: int) -> Tensor:
    """``torch.cat([t[:, :keep] for t in parts], dim=1)`` for float32 CPU tensors ``[B, 16, H, W]`` (channels-last
    is read in place), ``8 <= keep <= 16``, no autograd; channels-last output ``[B, len(parts) * keep, H, W]``.

    Why hand-written: the output head's 140-channel input is the first 14 of the 16 channels of the ten
    propagated features (the chain padded to 16, :meth:`fedetr.nn.model.MotionAwareHead.widen_propagation`).
    Torch's ``cat`` of those channels-last slices took 14 ms at 346x260 (Zen 3 VM), three times the
    time of its memory traffic; here each pixel's parts are copied one 16-float vector each, in order (a
    vector's last lanes are overwritten by the next part's), the last part's ``keep`` floats one by one.
    """
    b, c, h, w = parts[0].shape
    if (len(parts) < 2 or c != LANES or not 8 <= keep <= LANES
            or any(t.shape != parts[0].shape or t.dtype != torch.float32 or t.device.type != "cpu" for t in parts)):
        raise ValueError(f"concat_leading_channels takes two or more float32 CPU tensors [B, {LANES}, H, W] of one "
                         f"shape and 8 <= keep <= {LANES}, got {[tuple(t.shape) for t in parts]} and keep {keep}")
    out = torch.empty(b, h, w, len(parts) * keep)
    run_parallel(_concat_leading, tuple(_pixels(t).reshape(-1) for t in parts), keep, out.view(-1).numpy(),
                 4 * torch.get_num_threads())
    return out.permute(0, 3, 1, 2)


@numba.njit(cache=True, nogil=True, parallel=True)
def _concat_leading(parts, keep, out, shares):  # pragma: no cover - compiled
    """:func:`concat_leading_channels` of ``parts`` (a tuple of flat ``[pixels * 16]`` arrays) into flat
    ``out`` ``[pixels * len(parts) * keep]``, pixels in ``shares`` contiguous shares."""
    count = len(parts)
    row = count * keep
    pixels = out.shape[0] // row
    for share in numba.prange(shares):
        for p in range(pixels * share // shares, pixels * (share + 1) // shares):
            for g in range(count - 1):
                _copy_lanes(out, p * row + g * keep, parts[g], p * LANES)
            last = parts[count - 1]
            for j in range(keep):
                out[p * row + (count - 1) * keep + j] = last[p * LANES + j]


def grouped_conv1x1_relu(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """``relu(conv1x1(x))`` in ``G`` groups with weights of its own for each sample, for float32 CPU
    tensors, no autograd.

    Why hand-written: the output head's first conv (10 groups of 14 channels to 7 each, the SE
    scale folded into its weights per sample) ran in oneDNN at about a tenth of its dense rate (7 ms
    at 346x260 on the Zen 5 VM, plus a ReLU pass), its vectors of output channels straddling groups.
    Here each pixel's group is one 16-lane register of outputs, 14 broadcast multiply-adds, ReLU'd
    as it is stored.

    Args:
        x: ``[B, G * C, H, W]`` (channels-last is read in place).
        weight: ``[B, G * K, C]``, ``K <= 16``: sample ``b``'s weights; bias: ``[G * K]``.

    Returns:
        ``[B, G * K, H, W]`` channels-last, equal to ``relu(F.conv2d(x[b:b+1], weight[b, ..., None, None],
        bias, groups=G))`` per sample within float32 rounding.
    """
    b, channels, h, w = x.shape
    per_group = weight.shape[2] if weight.ndim == 3 else 0
    groups = channels // per_group if per_group else 0
    outputs = weight.shape[1] // groups if groups else 0
    if (weight.ndim != 3 or weight.shape[0] != b or groups * per_group != channels or outputs * groups != weight.shape[1]
            or not 0 < outputs <= LANES or bias.shape != (weight.shape[1],)):
        raise ValueError(f"x {tuple(x.shape)}, weight {tuple(weight.shape)}, bias {tuple(bias.shape)}: not a "
                         f"grouped 1x1 conv with per-sample weights of at most {LANES} outputs per group")
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in (x, weight, bias)):
        raise ValueError("grouped_conv1x1_relu takes float32 CPU tensors")
    rows = weight.new_zeros(b, groups, per_group, LANES)  # [B, G, C, 16]: input c's weights to the group's outputs
    rows[..., :outputs] = weight.detach().view(b, groups, outputs, per_group).transpose(2, 3)
    shifts = bias.new_zeros(groups, LANES)
    shifts[:, :outputs] = bias.detach().view(groups, outputs)
    flat = np.empty(b * h * w * groups * outputs + LANES, np.float32)  # the spare lanes take the last stores' spill
    run_parallel(_grouped_conv1x1_relu, x.detach().permute(0, 2, 3, 1).reshape(b * h * w, channels).contiguous().numpy(),
                 rows.numpy(), shifts.numpy(), outputs, flat, 4 * torch.get_num_threads())
    return torch.from_numpy(flat)[:-LANES].view(b, h, w, groups * outputs).permute(0, 3, 1, 2)


@numba.njit(cache=True, nogil=True, parallel=True)
def _grouped_conv1x1_relu(pixels, rows, shifts, outputs, out, shares):  # pragma: no cover - compiled
    """:func:`grouped_conv1x1_relu` on ``pixels`` ``[B * H * W, G * C]``, ``rows`` ``[B, G, C, 16]``,
    ``shifts`` ``[G, 16]`` into flat ``out`` (``[B * H * W, G * outputs]`` and 16 spare floats); pixels
    in ``shares`` contiguous shares. A group's 16-lane store also covers the next groups' first
    channels, which their own stores overwrite; a group whose store would reach the next pixel (in
    another share, perhaps) goes through a scratch slot."""
    n_pixels, channels = pixels.shape
    b, groups, per_group = rows.shape[0], rows.shape[1], rows.shape[2]
    per_image = n_pixels // b
    width = groups * outputs
    flat_pixels = pixels.reshape(-1)
    flat_rows = rows.reshape(-1)
    flat_shifts = shifts.reshape(-1)
    for share in numba.prange(shares):
        scratch = np.empty(LANES, np.float32)
        for p in range(n_pixels * share // shares, n_pixels * (share + 1) // shares):
            n = p // per_image
            for g in range(groups):
                source, weights = p * channels + g * per_group, (n * groups + g) * per_group * LANES
                if g * outputs + LANES <= width:
                    _expand_lanes(out, p * width + g * outputs, flat_pixels, source, 1, per_group, flat_rows, weights,
                                  flat_shifts, g * LANES, True)
                else:
                    _expand_lanes(scratch, 0, flat_pixels, source, 1, per_group, flat_rows, weights, flat_shifts,
                                  g * LANES, True)
                    out[p * width + g * outputs:p * width + (g + 1) * outputs] = scratch[:outputs]


PLANAR_CHUNK = 9 if WIDE_REGISTERS else 6
"""The most output channels of one group that :func:`grouped_conv3x3_planar` accumulates together (one
register each, for :data:`LANES` pixels). A group's outputs are split into chunks as equal as this allows
(:func:`planar_chunk`), each size its own compiled loop: on a Zen 3 VM without AVX-512, ``bench_kernels.py``'s offsets
conv (18 outputs a group) took 19 ms in chunks of 5 (5 + 5 + 5 + 3, the last one's padding computed too), 17 ms in 6
(6 + 6 + 6); the output head's conv (7 a group) 15 ms in 5 (5 + 2), 13 ms in 4 (4 + 3)."""


def planar_chunk(per_output: int) -> int:
    """The chunk size :func:`grouped_conv3x3_planar` takes for ``per_output`` outputs per group: the fewest
    chunks of at most :data:`PLANAR_CHUNK`, as equal as they can be."""
    return -(-per_output // -(-per_output // PLANAR_CHUNK))


def grouped_conv3x3_planar(x: Tensor, weight: Tensor, bias: Tensor, relu: bool = False) -> Tensor:
    """Grouped 3x3 conv ("same" zero padding), ReLU'd if ``relu``, into a planar (NCHW) map, for float32
    CPU tensors, no autograd.

    Why hand-written: the fused offset predictor (9 groups of 7 motion channels to 18 offsets) ran
    in oneDNN at about 90 GFLOP/s, a fifth of its dense 3x3 rate, because a vector of 16 output
    channels spans groups. Here the vector lanes are 16 pixels of one image row: every multiply-add
    is a whole one (a run of 16 inputs of one channel times one broadcast weight), the image rows
    are transposed once into a ring of three planar rows, and the output comes out planar, one
    run of pixels per offset channel, as the deformable kernel reads it (``bench_kernels.py``).

    Args:
        x: ``[B, G * C, H, W]`` (channels-last is read in place), ``W >= 16``.
        weight: ``[G * K, C, 3, 3]``; bias: ``[G * K]``.

    Returns:
        ``[B, G * K, H, W]`` contiguous, equal to ``F.conv2d(x, weight, bias, padding=1, groups=G)``
        (then ``relu``) within float32 rounding.
    """
    b, channels, h, w = x.shape
    outputs, per_group = weight.shape[:2]
    groups = channels // per_group if per_group else 0
    if (weight.ndim != 4 or weight.shape[2:] != (3, 3) or groups == 0 or channels != groups * per_group
            or outputs % groups or bias.shape != (outputs,) or w < LANES):
        raise ValueError(f"x {tuple(x.shape)}, weight {tuple(weight.shape)}, bias {tuple(bias.shape)}: "
                         f"not a grouped 3x3 conv on an image at least {LANES} wide")
    if not all(t.dtype == torch.float32 and t.device.type == "cpu" for t in (x, weight, bias)):
        raise ValueError("grouped_conv3x3_planar takes float32 CPU tensors")
    per_output = outputs // groups
    chunk = planar_chunk(per_output)
    chunks = -(-per_output // chunk)
    # [G, chunk index, C, tap, chunk]: one (channel, tap)'s weights of a chunk side by side; zero
    # weights pad the last chunk (its padding outputs are never stored)
    kernel = weight.new_zeros(groups, chunks * chunk, per_group, 9)
    kernel[:, :per_output] = weight.detach().view(groups, per_output, per_group, 9)
    kernel = kernel.view(groups, chunks, chunk, per_group, 9).permute(0, 1, 3, 4, 2).contiguous()
    shifts = bias.new_zeros(groups, chunks * chunk)
    shifts[:, :per_output] = bias.detach().view(groups, per_output)
    out = torch.empty(b, outputs, h, w)
    run_parallel(_grouped_conv_planar, x.detach().permute(0, 2, 3, 1).contiguous().numpy(), kernel.numpy(),
                 shifts.numpy(), per_output, relu, out.numpy(), 4 * torch.get_num_threads(), chunk)
    return out


_OCTET = ir.VectorType(ir.FloatType(), 8)


@intrinsic
def _transpose_octet(typingctx, dst, dst_at, dst_stride, src, src_at, src_stride):  # pragma: no cover - compiled
    """``dst[dst_at + j * dst_stride + i] = src[src_at + i * src_stride + j]`` for ``i, j < 8``: an 8x8 block
    transposed through registers (eight 8-float loads, three rounds of shuffles, eight stores; flat float32
    arrays, in range by construction)."""
    sig = types.void(dst, dst_at, dst_stride, src, src_at, src_stride)

    def codegen(context, builder, signature, args):
        dst_p, src_p = (context.make_array(signature.args[i])(context, builder, args[i]).data for i in (0, 3))
        i32, i64 = ir.IntType(32), ir.IntType(64)

        def at(base, start, stride, k):
            index = builder.add(start, builder.mul(stride, ir.Constant(i64, k)))
            return builder.bitcast(builder.gep(base, [index]), _OCTET.as_pointer())

        def mix(a, b, lanes):
            return builder.shuffle_vector(a, b, ir.Constant(ir.VectorType(i32, 8), lanes))

        rows = [builder.load(at(src_p, args[4], args[5], k), align=4) for k in range(8)]
        # pairs of rows interleaved, then pairs of pairs, then the 128-bit halves exchanged
        low, high = [0, 8, 1, 9, 4, 12, 5, 13], [2, 10, 3, 11, 6, 14, 7, 15]
        pairs = [mix(rows[k], rows[k + 1], lanes) for k in range(0, 8, 2) for lanes in (low, high)]
        even, odd = [0, 1, 8, 9, 4, 5, 12, 13], [2, 3, 10, 11, 6, 7, 14, 15]
        quads = [mix(pairs[k + part], pairs[k + 2 + part], lanes) for k in (0, 4) for part in (0, 1)
                 for lanes in (even, odd)]  # channels 0/4, 1/5, 2/6, 3/7 of rows 0-3, then of rows 4-7
        for j in range(4):
            builder.store(mix(quads[j], quads[j + 4], [0, 1, 2, 3, 8, 9, 10, 11]), at(dst_p, args[1], args[2], j),
                          align=4)
            builder.store(mix(quads[j], quads[j + 4], [4, 5, 6, 7, 12, 13, 14, 15]),
                          at(dst_p, args[1], args[2], j + 4), align=4)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _planar_conv_block(typingctx, out, out_at, plane, outputs, band, row0, row1, row2, row_len, channels, kern,
                       kern_at, shifts, shifts_at, relu, chunk):  # pragma: no cover - compiled
    """``out[out_at + j * plane:+16] = shifts[shifts_at + j] + sum_{c, tap} band[row_ky + c * row_len + kx:+16]
    kern[kern_at + (9 c + tap) * chunk + j]`` for the chunk's outputs ``j < outputs`` (``outputs <= chunk <=``
    :data:`PLANAR_CHUNK`): 16 pixels of a row, ``band`` the three planar input rows (from ``row0``,
    ``row1``, ``row2``, column 0 the left padding). LLVM vector code, one loop over the ``channels``
    inputs for each chunk size (a switch on ``chunk``) with the chunk's accumulators in registers;
    ``max(., 0)`` where ``relu``."""
    sig = types.void(out, out_at, plane, outputs, band, row0, row1, row2, row_len, channels, kern, kern_at, shifts,
                     shifts_at, relu, chunk)

    def codegen(context, builder, signature, args):
        out_p, band_p, kern_p, shifts_p = (context.make_array(signature.args[i])(context, builder, args[i]).data
                                           for i in (0, 4, 10, 12))
        i64 = ir.IntType(64)
        contract = ("contract",)
        zero = ir.Constant(LANE_VECTOR, [0.0] * LANES)
        relu = _truth(builder, args[14])

        def vector_at(base, index):
            return builder.bitcast(builder.gep(base, [index]), LANE_VECTOR.as_pointer())

        def convolve(size):
            starts = [_splat(builder, builder.load(builder.gep(shifts_p, [builder.add(args[13], ir.Constant(i64, j))])))
                      for j in range(size)]

            def add_channel(c, totals):
                channel_at = builder.mul(c, args[8])
                kern_c = builder.add(args[11], builder.mul(c, ir.Constant(i64, 9 * size)))
                for tap in range(9):
                    ky, kx = divmod(tap, 3)
                    at = builder.add(builder.add(args[5 + ky], channel_at), ir.Constant(i64, kx))
                    value = builder.load(vector_at(band_p, at), align=4)
                    for j in range(size):
                        weight_at = builder.add(kern_c, ir.Constant(i64, tap * size + j))
                        weight = builder.load(builder.gep(kern_p, [weight_at]))
                        totals[j] = builder.fadd(totals[j], builder.fmul(value, _splat(builder, weight),
                                                                         flags=contract), flags=contract)
                return totals

            totals = _accumulating_loop(builder, args[9], starts, add_channel)
            for j, total in enumerate(totals):
                total = builder.select(relu, builder.select(builder.fcmp_ordered(">", total, zero), total, zero),
                                       total)
                with builder.if_then(builder.icmp_signed(">", args[3], ir.Constant(i64, j))):
                    at = builder.add(args[1], builder.mul(args[2], ir.Constant(i64, j)))
                    builder.store(total, vector_at(out_p, at), align=4)

        done = builder.append_basic_block("done")
        switch = builder.switch(args[15], done)
        for size in range(1, PLANAR_CHUNK + 1):
            case = builder.append_basic_block(f"chunk{size}")
            switch.add_case(ir.Constant(args[15].type, size), case)
            builder.position_at_end(case)
            convolve(size)
            builder.branch(done)
        builder.position_at_end(done)
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True, parallel=True)
def _grouped_conv_planar(features, kernel, shifts, per_output, relu, out, shares,
                         chunk):  # pragma: no cover - compiled
    """:func:`grouped_conv3x3_planar` on ``features`` ``[B, H, W, G * C]``, ``kernel``
    ``[G, chunks, C, 9, chunk]``, ``shifts`` ``[G, chunks * chunk]`` into ``out``
    ``[B, G * per_output, H, W]``; image rows in ``shares`` contiguous shares.

    Each share keeps three image rows in a ring ``band`` ``[3, G * C, W + 2]`` of planar rows, a zero
    column on either side (the padding). A row's last block of 16 pixels starts at ``W - 16``,
    overlapping the one before it (the same values written twice).
    """
    b, h, w, channels = features.shape
    groups, chunks, per_group = kernel.shape[0], kernel.shape[1], kernel.shape[2]
    flat_features = features.reshape(-1)
    flat_kernel = kernel.reshape(-1)
    flat_shifts = shifts.reshape(-1)
    flat_out = out.reshape(-1)
    row_len = w + 2
    slot = channels * row_len  # one image row of the ring
    plane = h * w
    rows = b * h
    for share in numba.prange(shares):
        band = np.zeros(3 * slot, np.float32)
        held = np.full(3, -1, np.int64)  # which (image, row) each ring slot holds
        for row in range(rows * share // shares, rows * (share + 1) // shares):
            n = row // h
            y = row % h
            for yy in range(y - 1, y + 2):
                at, fill = _ring_row(held, band, slot, n, yy, h)
                if not fill:
                    continue
                # 8x8 blocks through registers (pixel by pixel, a scalar copy each, took a third of the offsets
                # conv's time), the channels and pixels past the last whole block one by one
                source = (n * h + yy) * w * channels
                for x0 in range(0, w - 7, 8):
                    for c0 in range(0, channels - 7, 8):
                        _transpose_octet(band, at + c0 * row_len + x0 + 1, row_len, flat_features,
                                         source + x0 * channels + c0, channels)
                    for x in range(x0, x0 + 8):
                        for c in range(channels - channels % 8, channels):
                            band[at + c * row_len + x + 1] = features[n, yy, x, c]
                for x in range(w - w % 8, w):
                    for c in range(channels):
                        band[at + c * row_len + x + 1] = features[n, yy, x, c]
            top, middle, bottom = ((y + 2) % 3) * slot, ((y + 3) % 3) * slot, ((y + 4) % 3) * slot
            for g in range(groups):
                for part in range(chunks):
                    first = part * chunk
                    count = min(chunk, per_output - first)
                    out_channel = n * groups * per_output + g * per_output + first
                    kern_at = (g * chunks + part) * per_group * 9 * chunk
                    input_at = g * per_group * row_len
                    for x0 in range(0, w, LANES):
                        x0 = min(x0, w - LANES)
                        _planar_conv_block(flat_out, out_channel * plane + y * w + x0, plane, count, band,
                                           top + input_at + x0, middle + input_at + x0, bottom + input_at + x0,
                                           row_len, per_group, flat_kernel, kern_at, flat_shifts,
                                           g * chunks * chunk + first, relu, chunk)


