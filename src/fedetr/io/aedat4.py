"""AEDAT4 (iniVation DV) files: frames with exposures, events, IMU.

dv-processing 2.0 spins forever, holding the GIL, on a corrupt LZ4 block, and can crash on a
damaged flatbuffer. So :func:`scan_container` first walks every packet of the file and checks
each LZ4 frame as the LZ4 library would (header checksum, block bounds, match offsets); the
events and IMU samples of LZ4 or uncompressed files are then decoded here, in compiled code that
makes the same checks as it goes, and bounds-checks the flatbuffers (:func:`decode_events`,
:func:`decode_imu`). Only frames, and the events and IMU
of ZSTD files, go through dv-processing. The results equal dv-processing's, bit for bit
(tests/test_io_aedat4.py).

Triggers and any other stream are ignored. A frame's exposure runs from the frame's timestamp
(dv-processing: "start of exposure") for its ``exposure`` duration. Colour frames are converted
to grey (BGR to GRAY, as the FE-DeTr release does). Frames that do not cover the whole sensor (a
region of interest) are left out, counted in ``metadata["frames_left_out"]``, with one warning.
"""

from __future__ import annotations

import struct
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from fedetr.atomic import atomic_output
from fedetr.errors import CorruptFileError, FedetrError, InvalidRecordingError, RepairedDataWarning
from fedetr.recording import (EVENT_DTYPE, HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us, frames_in_order,
                              offset_range, ordered_start_us, time_ordered, time_slice, widened_range)

_DV_EVENT_DTYPE = np.dtype({"names": ["timestamp", "x", "y", "polarity"], "formats": ["<i8", "<i2", "<i2", "i1"],
                            "offsets": [0, 8, 10, 12], "itemsize": 16})
_WRITE_BLOCK = 1 << 17  # events per writeEvents call, at most
_PACKET_US = 10_000  # an event packet spans less than this (µs): DV's cameras write 10 ms packets


def _dv():
    import dv_processing as dv

    return dv


def _events_to_ours(batches: list[np.ndarray]) -> np.ndarray:
    """Concatenate dv-processing event arrays and convert them to EVENT_DTYPE (one copy)."""
    n = sum(len(b) for b in batches)
    raw = np.empty(n, dtype=_DV_EVENT_DTYPE)
    pos = 0
    for b in batches:
        raw[pos:pos + len(b)] = b
        pos += len(b)
    # Same byte layout (t at 0, x at 8, y at 10, p at 12; 16 bytes): reinterpret, then map polarity
    # {0,1} -> {-1,+1} in place. Negative int16 coordinates become >= 32768 and fail validation.
    ev = raw.view(EVENT_DTYPE)
    p = ev["p"]
    np.multiply(p, 2, out=p)
    np.subtract(p, 1, out=p)
    return ev


assert all(_DV_EVENT_DTYPE.fields[a][1] == EVENT_DTYPE.fields[b][1] for a, b in zip(_DV_EVENT_DTYPE.names, EVENT_DTYPE.names))
assert _DV_EVENT_DTYPE.itemsize == EVENT_DTYPE.itemsize


# ----------------------------------------------------------------------------- container check
_MAGIC = b"#!AER-DAT4.0\r\n"
_COMPRESSION_NAMES = {0: "none", 1: "LZ4", 2: "LZ4 high", 3: "ZSTD", 4: "ZSTD high"}


@numba.njit(cache=True, nogil=True, inline="always")
def _largest(a):  # pragma: no cover - compiled
    """``a.max()`` of a non-empty 1-D array, as a loop (numba's reduction takes 2 s more to compile)."""
    m = a[0]
    for v in a:
        m = max(m, v)
    return m


@intrinsic
def _copy(typingctx, dst, d, src, s, n):  # pragma: no cover - compiled
    """``dst[d:d + n] = src[s:s + n]`` for 1-D arrays of one dtype, as one ``llvm.memcpy`` (no
    bounds check). Not numba's slice assignment: that one's shape-checked error message alone takes
    about 20 s to compile, on every first run."""
    def codegen(context, builder, sig, args):
        dary = context.make_array(sig.args[0])(context, builder, args[0])
        sary = context.make_array(sig.args[2])(context, builder, args[2])
        itemsize = context.get_abi_sizeof(context.get_data_type(sig.args[0].dtype))
        i64 = ir.IntType(64)
        count = builder.sext(args[4], i64) if args[4].type.width < 64 else args[4]
        cgutils.raw_memcpy(builder, builder.gep(dary.data, [args[1]]), builder.gep(sary.data, [args[3]]),
                           count, itemsize)
        return context.get_dummy_value()

    if dst.dtype != src.dtype:
        return None
    return types.void(dst, d, src, s, n), codegen


@numba.njit(cache=True, nogil=True, inline="always")
def _u32(buf, i):  # pragma: no cover - compiled
    return (np.uint64(buf[i]) | (np.uint64(buf[i + 1]) << np.uint64(8)) | (np.uint64(buf[i + 2]) << np.uint64(16))
            | (np.uint64(buf[i + 3]) << np.uint64(24)))


@intrinsic
def _load64(typingctx, arr, idx):  # pragma: no cover - compiled
    """Unaligned little-endian uint64 load from a uint8 array (no bounds check)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        return builder.load(builder.bitcast(ptr, ir.IntType(64).as_pointer()), align=1)

    return types.uint64(arr, idx), codegen


@intrinsic
def _store64(typingctx, arr, idx, val):  # pragma: no cover - compiled
    """Unaligned uint64 store into a uint8 array (no bounds check)."""
    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        builder.store(args[2], builder.bitcast(ptr, ir.IntType(64).as_pointer()), align=1)
        return context.get_dummy_value()

    return types.void(arr, idx, val), codegen


@numba.njit(cache=True, nogil=True)
def _xxh32_small(buf, lo, n):  # pragma: no cover - compiled
    """xxHash32 (seed 0) of ``buf[lo:lo+n]`` for ``n < 16`` (LZ4 frame descriptors)."""
    mask = np.uint64(0xFFFFFFFF)
    p1, p2, p3 = np.uint64(2654435761), np.uint64(2246822519), np.uint64(3266489917)
    p4, p5 = np.uint64(668265263), np.uint64(374761393)
    h = (p5 + np.uint64(n)) & mask
    i = lo
    end = lo + n
    while i + 4 <= end:
        h = (h + _u32(buf, i) * p3) & mask
        h = (((h << np.uint64(17)) | (h >> np.uint64(15))) & mask) * p4 & mask
        i += 4
    while i < end:
        h = (h + np.uint64(buf[i]) * p5) & mask
        h = (((h << np.uint64(11)) | (h >> np.uint64(21))) & mask) * p1 & mask
        i += 1
    h ^= h >> np.uint64(15)
    h = (h * p2) & mask
    h ^= h >> np.uint64(13)
    h = (h * p3) & mask
    h ^= h >> np.uint64(16)
    return h


@numba.njit(cache=True, nogil=True)
def _lz4_block(buf, ip, iend, capacity, prefix, out, op0, write):  # pragma: no cover - compiled
    """Decode one LZ4 block ``buf[ip:iend]`` to ``out[op0:]`` (only walk it when ``write`` is
    False; when writing, ``out`` needs 16 bytes of slack after the decoded size), with every
    check of LZ4_decompress_safe. Returns the decoded size, or -1 where the
    real decoder would fail. ``prefix``: how much earlier output a match may reach back into."""
    op = 0
    # The two length-extension loops below are written out: an inlined helper returning
    # (length, ip) made this loop 3x slower.
    while True:
        if ip >= iend:
            return -1
        token = buf[ip]
        ip += 1
        length = np.int64(token >> 4)
        if length == 15:
            while True:
                if ip >= iend:
                    return -1
                s = buf[ip]
                ip += 1
                length += s
                if s != 255:
                    break
        cpy = op + length
        last = cpy > capacity - 12 or ip + length > iend - 8
        if last and (ip + length != iend or cpy > capacity):
            return -1
        if write:
            dst = op0 + op
            if last:
                for j in range(length):
                    out[dst + j] = buf[ip + j]
            else:  # 8 bytes at a time: reads stay inside the block (>= 8 bytes follow), writes
                j = 0  # may run 7 bytes past the literals (the caller leaves 16 bytes of slack)
                while j < length:
                    _store64(out, dst + j, _load64(buf, ip + j))
                    j += 8
        if last:
            return cpy  # the last sequence holds literals only
        ip += length
        op = cpy
        offset = np.int64(buf[ip]) | (np.int64(buf[ip + 1]) << 8)
        ip += 2
        if offset == 0 or offset > op + prefix:
            return -1
        length = np.int64(token & 15)
        if length == 15:
            while True:
                if ip >= iend:
                    return -1
                s = buf[ip]
                ip += 1
                length += s
                if s != 255:
                    break
        cpy = op + length + 4
        if cpy > capacity - 5:
            return -1
        if write:
            dst = op0 + op
            src = dst - offset
            if offset >= 8:  # each 8-byte chunk reads only bytes already written
                j = 0
                while j < cpy - op:
                    _store64(out, dst + j, _load64(out, src + j))
                    j += 8
            else:  # byte by byte: a close overlapping match repeats the last `offset` bytes
                for j in range(cpy - op):
                    out[dst + j] = out[src + j]
        op = cpy


_CHECK, _DECODE = 0, 1


@numba.njit(cache=True, nogil=True)
def _lz4_frame_header(buf, ip, end):  # pragma: no cover - compiled
    """Skip any skippable frames at ``buf[ip:end]``, then read an LZ4 frame descriptor.

    Returns (descriptor position, descriptor length, FLG byte, largest block size); the position
    is a negative error code, or ``end`` when only skippable frames were left."""
    while ip < end:
        if end - ip < 7:
            return -2, 0, 0, 0
        magic = _u32(buf, ip)
        if (magic & np.uint64(0xFFFFFFF0)) == np.uint64(0x184D2A50):  # skippable frame
            ip += 8 + np.int64(_u32(buf, ip + 4))
            if ip > end:
                return -3, 0, 0, 0
            continue
        if magic != np.uint64(0x184D2204):
            return -4, 0, 0, 0
        flg = buf[ip + 4]
        bd = buf[ip + 5]
        if (flg >> 6) != 1 or (flg & 0x02) or (bd & 0x8F) or ((bd >> 4) & 7) < 4:
            return -5, 0, 0, 0
        desc = 2 + (8 if flg & 0x08 else 0) + (4 if flg & 0x01 else 0)
        if ip + 4 + desc + 1 > end:
            return -6, 0, 0, 0
        return ip + 4, desc, np.int64(flg), np.int64(1) << (8 + 2 * ((bd >> 4) & 7))
    return end, 0, 0, 0


@numba.njit(cache=True, nogil=True)
def _lz4_frames(buf, ip, end, out, op0, mode):  # pragma: no cover - compiled
    """Check (mode 0) or decode to ``out[op0:]`` (mode 1) the LZ4 frame(s) filling ``buf[ip:end]``.

    Returns the decoded size, or a negative error code."""
    write = mode == 1
    if ip >= end:
        return -1
    total = 0
    while ip < end:
        dpos, desc, flg, max_block = _lz4_frame_header(buf, ip, end)
        if dpos < 0:
            return dpos
        if dpos == end:
            break
        hc = (_xxh32_small(buf, dpos, desc) >> np.uint64(8)) & np.uint64(0xFF)
        if hc != np.uint64(buf[dpos + desc]):
            return -7
        ip = dpos + desc + 1
        linked = (flg & 0x20) == 0
        in_frame = 0
        while True:
            if ip + 4 > end:
                return -8
            bs = np.int64(_u32(buf, ip))
            ip += 4
            if bs == 0:
                break
            raw = bs & 0x80000000
            bs &= 0x7FFFFFFF
            if bs > max_block or ip + bs > end:
                return -9
            if raw:
                if write:
                    _copy(out, op0 + total, buf, ip, bs)
                n = bs
            else:
                n = _lz4_block(buf, ip, ip + bs, max_block, min(in_frame, 65536) if linked else 0,
                               out, op0 + total, write)
                if n < 0:
                    return -10
            total += n
            in_frame += n
            ip += bs + (4 if flg & 0x10 else 0)
        if flg & 0x04:
            ip += 4
        if ip > end:
            return -11
    return total


@numba.njit(cache=True, nogil=True)
def _lz4_bound(buf, ip, end):  # pragma: no cover - compiled
    """An upper bound of the decoded size of the LZ4 frame(s) filling ``buf[ip:end]``, from the
    frame and block headers alone (no checksum, no decoding: the decoders check as they go), or a
    negative error code. Not :func:`_lz4_frames`: a caller of that compiles for seconds more."""
    if ip >= end:
        return -1
    total = 0
    while ip < end:
        dpos, desc, flg, max_block = _lz4_frame_header(buf, ip, end)
        if dpos < 0:
            return dpos
        if dpos == end:
            break
        ip = dpos + desc + 1
        bs = np.int64(1)
        while bs:
            if ip + 4 > end:
                return -8
            bs = np.int64(_u32(buf, ip)) & 0x7FFFFFFF
            if bs > max_block or ip + 4 + bs > end:
                return -9
            total += bs if _u32(buf, ip) & np.uint64(0x80000000) else (max_block if bs else 0)
            ip += 4 + bs + (4 if bs and flg & 0x10 else 0)
        ip += 4 if flg & 0x04 else 0
        if ip > end:
            return -11
    return total


@numba.njit(cache=True, nogil=True)
def _walk_packets(buf, pos, end, lz4, bound_ids):  # pragma: no cover - compiled
    """Walk the packets (int32 stream id, int32 size, payload) of ``buf[pos:end]``: compiled, so
    that opening a long recording does not spend seconds in Python on its hundreds of thousands of
    packet headers (about 200 a second from a DVXplorer).

    Returns (layout, packets, error, byte offset): ``layout[k]`` is packet k's (stream, payload
    start, payload end, size), the size being the payload's, or, for LZ4 packets of the streams in
    ``bound_ids``, a bound of their decoded size. Error 0 is none; otherwise packet number
    ``packets``, at the byte offset, has 1 a header cut short, 2 an invalid size, 3 a payload
    beyond ``end``, or 4 + c an LZ4 frame whose headers fail with code c."""
    out = np.empty((1024, 4), np.int64)
    k = 0
    while pos < end:
        if pos + 8 > end:
            return out, k, 1, pos
        stream = np.int64(np.int32(_u32(buf, pos)))
        size = np.int64(np.int32(_u32(buf, pos + 4)))
        if size <= 0:
            return out, k, 2, pos
        if pos + 8 + size > end:
            return out, k, 3, pos
        if k == out.shape[0]:
            grown = np.empty((2 * k, 4), np.int64)
            for i in range(k):  # a loop: numba's slice assignment compiles its error messages (slow)
                for j in range(4):
                    grown[i, j] = out[i, j]
            out = grown
        decoded = size
        if lz4:
            for sid in bound_ids:
                if sid == stream:
                    decoded = _lz4_bound(buf, pos + 8, pos + 8 + size)
            if decoded < 0:
                return out, k, 4 - decoded, pos
        out[k, 0] = stream
        out[k, 1] = pos + 8
        out[k, 2] = pos + 8 + size
        out[k, 3] = decoded
        k += 1
        pos += 8 + size
    return out, k, 0, 0


@numba.njit(cache=True, nogil=True, inline="always")
def _fb_table(src, tpos, base, end):  # pragma: no cover - compiled
    """The vtable position of the flatbuffer table at ``tpos`` (bounds-checked), or -1."""
    if tpos < base or tpos + 4 > end:
        return -1
    soff = np.int64(_u32(src, tpos))
    if soff >= 1 << 31:
        soff -= 1 << 32
    vt = tpos - soff
    if vt < base or vt + 4 > end:
        return -1
    vsize = np.int64(src[vt]) | (np.int64(src[vt + 1]) << 8)
    if vsize < 4 or vt + vsize > end:
        return -1
    return vt


@numba.njit(cache=True, nogil=True, inline="always")
def _fb_field(src, tpos, vt, fid, width, end):  # pragma: no cover - compiled
    """Position of field ``fid`` (``width`` bytes) of the table at ``tpos``: 0 if absent, -1 if out of bounds."""
    vsize = np.int64(src[vt]) | (np.int64(src[vt + 1]) << 8)
    if 4 + 2 * fid + 2 > vsize:
        return 0
    off = np.int64(src[vt + 4 + 2 * fid]) | (np.int64(src[vt + 5 + 2 * fid]) << 8)
    if off == 0:
        return 0
    if tpos + off + width > end:
        return -1
    return tpos + off


@numba.njit(cache=True, nogil=True)
def _packet_vector(buf, start, stop, size, lz4, scratch):  # pragma: no cover - compiled
    """Decode one packet: a size-prefixed flatbuffer whose root table's field 0 is a vector.

    Returns (bytes, vector position, element count, end): the vector's elements start at
    ``position + 4``; count -1 marks a malformed packet."""
    if lz4:
        m = _lz4_frames(buf, start, stop, scratch, 0, 1)
        src = scratch
        base = 0
        if m < 0 or m > size:
            return src, 0, -1, 0
    else:
        src = buf
        base = start
        m = stop - start
    end = base + m
    if m < 12:
        return src, 0, -1, end
    root = base + 4 + np.int64(_u32(src, base + 4))
    vt = _fb_table(src, root, base, end)
    if vt < 0:
        return src, 0, -1, end
    fpos = _fb_field(src, root, vt, 0, 4, end)
    if fpos <= 0:
        return src, 0, 0 if fpos == 0 else -1, end  # no elements: an empty packet
    vec = fpos + np.int64(_u32(src, fpos))
    if vec < base or vec + 4 > end:
        return src, 0, -1, end
    return src, vec, np.int64(_u32(src, vec)), end


@numba.njit(cache=True, nogil=True)
def _copy_in_range(out, pos, src, first, count, t_lo, t_hi):  # pragma: no cover - compiled
    """Copy those of ``count`` 16-byte events at ``src[first:]`` with ``t_lo <= t < t_hi`` to
    ``out[pos:]`` (room for all of them). A packet whose first and last events lie in the range is
    copied whole; one the range cuts is filtered event by event, not bisected, so that an event
    whose clock jumped (see time_ordered) cannot misplace the cut. Returns (new pos, whether any
    event lies before ``t_hi``)."""
    if count == 0:
        return pos, False
    if t_lo <= np.int64(_load64(src, first)) and np.int64(_load64(src, first + 16 * (count - 1))) < t_hi:
        _copy(out, pos, src, first, 16 * count)
        return pos + 16 * count, True
    before_hi = False
    for i in range(count):
        t = np.int64(_load64(src, first + 16 * i))
        before_hi |= t < t_hi
        if t_lo <= t < t_hi:
            _copy(out, pos, src, first + 16 * i, 16)
            pos += 16
    return pos, before_hi


@numba.njit(cache=True, nogil=True)
def _first_packet_reaching(buf, starts, ends, sizes, lz4, scratch, t):  # pragma: no cover - compiled
    """A packet index from which decoding misses no event with time >= ``t``: every packet before it
    holds only earlier events. Bisects the time-ordered packets, decompressing about log2(count) of
    them; -(k + 1) for a malformed packet k."""
    lo, hi = 0, starts.shape[0]
    while lo < hi:
        mid = (lo + hi) // 2
        k, count, src, vec = mid, 0, scratch, 0
        while k < hi:  # the first packet with events at or after mid
            src, vec, count, end = _packet_vector(buf, starts[k], ends[k], sizes[k], lz4, scratch)
            if count < 0 or vec + 4 + 16 * count > end:
                return -(k + 1)
            if count:
                break
            k += 1
        latest = np.int64(_INT64_MIN)  # of the packet's last three events: one whose clock jumped back
        for i in range(max(count - 3, 0), count):  # cannot make the packet look earlier than it is
            latest = max(latest, np.int64(_load64(src, vec + 4 + 16 * i)))
        if count and latest < t:
            lo = k + 1  # packets mid..k hold only events before t
        else:
            hi = mid
    return lo


@numba.njit(cache=True, nogil=True)
def _decode_event_packets(buf, starts, ends, sizes, lz4, capacity, t_lo, t_hi):  # pragma: no cover - compiled
    """The 16-byte Event structs (t int64, x int16, y int16, polarity bool) of dv EventPackets
    ``buf[starts[k]:ends[k]]`` with ``t_lo <= t < t_hi``, in a byte buffer of first ``capacity``
    bytes that doubles when full. Packets are in time order (as dv writes them), so the packets
    before ``t_lo`` are skipped by bisection and decoding stops at the first packet that starts at
    or after ``t_hi``. Returns (buffer, bytes written), the count being -(k + 1) for a malformed
    packet k."""
    scratch = np.empty(_largest(sizes) + 16 if lz4 else 0, np.uint8)  # slack for 8-byte copies
    out = np.empty(capacity, np.uint8)
    pos = 0
    first_packet = _first_packet_reaching(buf, starts, ends, sizes, lz4, scratch, t_lo) if t_lo > _INT64_MIN else 0
    if first_packet < 0:
        return out, first_packet
    for k in range(first_packet, starts.shape[0]):
        src, vec, count, end = _packet_vector(buf, starts[k], ends[k], sizes[k], lz4, scratch)
        if count < 0:
            return out, -(k + 1)
        first = vec + 4
        if first + 16 * count > end:
            return out, -(k + 1)
        if pos + 16 * count > out.shape[0]:
            grown = np.empty(max(2 * out.shape[0], pos + 16 * count), np.uint8)
            _copy(grown, 0, out, 0, pos)
            out = grown
        pos, before_hi = _copy_in_range(out, pos, src, first, count, t_lo, t_hi)
        if count and not before_hi:  # this packet lies at or after t_hi: so do all later ones
            break
    return out, pos


@numba.njit(cache=True, nogil=True)
def _decode_imu_packets(buf, starts, ends, sizes, lz4):  # pragma: no cover - compiled
    """Decode dv IMUPackets (a vector of IMU tables: timestamp int64, temperature, accelerometer
    x/y/z, gyroscope x/y/z, magnetometer x/y/z float32). Returns (n, t, vals): times and the float32
    bits of accelerometer and gyroscope x/y/z in ``vals[:n, 0:6]``; n = -(k + 1) for a malformed
    packet k."""
    scratch = np.empty(_largest(sizes) + 16 if lz4 else 0, np.uint8)
    t = np.empty(1024, np.int64)
    vals = np.empty((1024, 6), np.uint32)
    n = 0
    for k in range(starts.shape[0]):
        src, vec, count, end = _packet_vector(buf, starts[k], ends[k], sizes[k], lz4, scratch)
        if count < 0 or vec + 4 + 4 * count > end:
            return -(k + 1), t, vals
        if n + count > t.shape[0]:  # grow
            cap = max(2 * t.shape[0], n + count)
            t2 = np.empty(cap, np.int64)
            v2 = np.empty((cap, 6), np.uint32)
            _copy(t2, 0, t, 0, n)
            for i in range(n):
                for j in range(6):
                    v2[i, j] = vals[i, j]
            t, vals = t2, v2
        for i in range(count):
            ep = vec + 4 + 4 * i
            tpos = ep + np.int64(_u32(src, ep))
            vt = _fb_table(src, tpos, 0 if lz4 else starts[k], end)
            if vt < 0:
                return -(k + 1), t, vals
            fpos = _fb_field(src, tpos, vt, 0, 8, end)
            if fpos < 0:
                return -(k + 1), t, vals
            t[n] = np.int64(_load64(src, fpos)) if fpos else 0
            for j in range(6):  # fields 2..7
                fpos = _fb_field(src, tpos, vt, 2 + j, 4, end)
                if fpos < 0:
                    return -(k + 1), t, vals
                bits = np.uint32(_u32(src, fpos)) if fpos else np.uint32(0)
                vals[n, j] = bits
            n += 1
    return n, t, vals


_NO_OUTPUT = np.zeros(0, np.uint8)
_INT64_MIN, _INT64_MAX = int(np.iinfo(np.int64).min), int(np.iinfo(np.int64).max)
_RANGE_BUFFER = 1 << 24  # first output buffer (bytes) of a time-range decode: 1 M events


def _flatbuffer_fields(buf, root_base: int) -> tuple[int, list[int]]:
    """Root table position and its vtable's field offsets (0 = absent)."""
    root = root_base + struct.unpack_from("<I", buf, root_base)[0]
    vt = root - struct.unpack_from("<i", buf, root)[0]
    vsize = struct.unpack_from("<H", buf, vt)[0]
    return root, [struct.unpack_from("<H", buf, vt + 4 + 2 * i)[0] for i in range((vsize - 4) // 2)]


@dataclass
class Container:
    """The packet layout of an AEDAT4 file (see :func:`scan_container`)."""

    buf: np.ndarray          # the whole file (memory-mapped, copy-on-write)
    compression: int         # 0 none, 1 LZ4, 2 LZ4 high, 3 ZSTD, 4 ZSTD high
    info_xml: str            # the header's stream description
    stream: np.ndarray       # per packet: stream id
    start: np.ndarray        # per packet: payload start (byte offset)
    end: np.ndarray          # per packet: payload end
    size: np.ndarray         # per packet: decoded size (LZ4; or a bound, see scan_container), else payload size

    @property
    def lz4(self) -> bool:
        return self.compression in (1, 2)

    def streams(self) -> dict[int, dict[str, str]]:
        """Stream id -> its attributes (typeIdentifier, originalOutputName, sizeX, sizeY, ...)."""
        return _parse_streams(self.info_xml)


def _parse_streams(info_xml: str) -> dict[int, dict[str, str]]:
    """Stream id -> attributes, from the header's XML description."""
    import xml.etree.ElementTree as ET

    out: dict[int, dict[str, str]] = {}
    try:
        root = ET.fromstring(info_xml)
    except ET.ParseError:
        return out
    for node in root.iter("node"):
        if not node.get("name", "").isdigit():
            continue
        attrs = {a.get("key"): (a.text or "") for a in node.findall("attr")}
        info = node.find("node[@name='info']")
        if info is not None:
            attrs.update({a.get("key"): (a.text or "") for a in info.findall("attr")})
        if "typeIdentifier" in attrs:
            out[int(node.get("name"))] = attrs
    return out


def _stream_of_type(streams: dict[int, dict[str, str]], type_id: str, name: str) -> int | None:
    """The id of the stream dv-processing reads as ``name`` (type ``type_id``: EVTS, IMUS), if any."""
    found = {sid: a for sid, a in streams.items() if a.get("typeIdentifier") == type_id}
    for sid, attrs in found.items():
        if attrs.get("originalOutputName") == name:
            return sid
    return min(found) if found else None


def scan_container(path: str | Path, *, skip_native: bool = False) -> Container:
    """Read an AEDAT4 file's header and walk its packets, checking every LZ4 frame.

    Raises :class:`CorruptFileError` (naming the file, the packet and its byte offset) for a
    truncated file, a packet running past the end, or an LZ4 frame the LZ4 library would reject
    (header checksum, block bounds, match offsets). ZSTD files get only the structural checks.
    With ``skip_native``, the LZ4 frames of the event and IMU streams are not walked (their
    decoders check as they go) and their ``size`` is an upper bound.
    """
    path = Path(path)
    # Mapped, not read: a time-range read touches the packets it decodes and the headers only.
    buf = np.memmap(path, dtype=np.uint8, mode="c") if path.stat().st_size else np.zeros(0, np.uint8)
    data = buf.data
    n = len(buf)
    if n < len(_MAGIC) + 4 or bytes(buf[:len(_MAGIC)]) != _MAGIC:
        raise CorruptFileError("the AEDAT4 header is missing or truncated", path)
    hsize = struct.unpack_from("<i", data, len(_MAGIC))[0]
    hstart = len(_MAGIC) + 4
    if hsize <= 8 or hstart + hsize > n:
        raise CorruptFileError(f"the AEDAT4 header claims {hsize} bytes but the file has {n - hstart}", path)
    try:
        root, fields = _flatbuffer_fields(data, hstart)
        compression = struct.unpack_from("<i", data, root + fields[0])[0] if len(fields) > 0 and fields[0] else 0
        table = struct.unpack_from("<q", data, root + fields[1])[0] if len(fields) > 1 and fields[1] else -1
        info_xml = ""
        if len(fields) > 2 and fields[2]:
            at = root + fields[2]
            at += struct.unpack_from("<I", data, at)[0]
            length = struct.unpack_from("<I", data, at)[0]
            info_xml = bytes(buf[at + 4:at + 4 + length]).decode("utf-8", "replace")
    except (struct.error, IndexError):
        raise CorruptFileError("the AEDAT4 header cannot be decoded", path) from None
    if compression not in _COMPRESSION_NAMES:
        raise CorruptFileError(f"unknown AEDAT4 compression {compression}", path)
    lz4 = compression in (1, 2)
    native = set()
    if skip_native and lz4:
        attrs = _parse_streams(info_xml)
        native = {sid for sid in (_stream_of_type(attrs, "EVTS", "events"), _stream_of_type(attrs, "IMUS", "imu"))
                  if sid is not None}
    end = table if table > 0 else n
    if end > n:
        raise CorruptFileError(f"the packet index is at byte {table} but the file has {n} bytes (truncated)", path)
    layout, count, err, at = _walk_packets(buf, hstart + hsize, end, lz4, np.array(sorted(native), np.int64))
    if err:
        stream, size = struct.unpack_from("<ii", data, at) if at + 8 <= end else (0, 0)
        where = f"packet {count} at byte {at}" + ("" if err == 1 else f" (stream {stream})")
        if err == 1:
            raise CorruptFileError(f"{where} is cut short (truncated)", path)
        if err == 2:
            raise CorruptFileError(f"{where} has an invalid size {size} (corrupt)", path)
        if err == 3:
            raise CorruptFileError(f"{where} claims {size} bytes, beyond "
                                   f"{'the packet index' if table > 0 else 'the end of the file'} "
                                   f"(truncated or corrupt)", path)
        raise CorruptFileError(f"{where} has a corrupt LZ4 frame (check {err - 4})", path)
    stream, start, stop, size = (np.ascontiguousarray(layout[:count, j]) for j in range(4))
    if lz4:  # the other streams' frames are checked in full, as dv-processing decodes them
        for k in np.flatnonzero(~np.isin(stream, list(native))).tolist():
            size[k] = _lz4_frames(buf, int(start[k]), int(stop[k]), _NO_OUTPUT, 0, _CHECK)
            if size[k] < 0:
                raise CorruptFileError(f"packet {k} at byte {int(start[k]) - 8} (stream {int(stream[k])}) has a "
                                       f"corrupt LZ4 frame (check {-int(size[k])})", path)
    if lz4 and table > 0 and _lz4_frames(buf, table, n, _NO_OUTPUT, 0, _CHECK) < 0:
        raise CorruptFileError(f"the packet index at byte {table} is corrupt", path)
    return Container(buf, compression, info_xml, stream, start, stop, size)


def check_container(path: str | Path) -> None:
    """Raise :class:`CorruptFileError` if :func:`scan_container` finds the file damaged."""
    scan_container(path)


def decode_events(cont: Container, stream: int, path: Path, t_start_us: int | None = None,
                  t_end_us: int | None = None) -> np.ndarray:
    """The events of ``stream`` in ``[t_start_us, t_end_us)`` (µs; None: unbounded) as
    :data:`EVENT_DTYPE`, decoded without dv-processing (LZ4 or uncompressed files): one LZ4 pass
    into a scratch buffer, one copy of the event structs, none of the events outside the range."""
    sel = cont.stream == stream
    starts, ends, sizes = cont.start[sel], cont.end[sel], cont.size[sel]
    if not len(starts):
        return np.zeros(0, EVENT_DTYPE)
    # The events are a part of the decoded bytes: a whole read needs one buffer of their size; a
    # time range starts small and grows, so a short range of a long file costs its own memory only.
    ranged = t_start_us is not None or t_end_us is not None
    total = int(sizes.sum())
    t_lo = _INT64_MIN if t_start_us is None else int(t_start_us)
    t_hi = _INT64_MAX if t_end_us is None else int(t_end_us)
    out, nbytes = _decode_event_packets(cont.buf, starts, ends, sizes, cont.lz4,
                                        min(total, _RANGE_BUFFER) if ranged else total, t_lo, t_hi)
    if nbytes < 0:
        k = -nbytes - 1
        raise CorruptFileError(f"event packet at byte {int(starts[k]) - 8} is corrupt (LZ4 frame or "
                               f"flatbuffer)", path)
    ev = out[:nbytes].view(EVENT_DTYPE)
    p = ev["p"]  # dv polarity is a bool (0/1): map to -1/+1 in place
    np.multiply(p, 2, out=p)
    np.subtract(p, 1, out=p)
    return ev


def decode_imu(cont: Container, stream: int, path: Path) -> np.ndarray:
    """All IMU samples of ``stream`` as :data:`IMU_DTYPE`, decoded without dv-processing."""
    sel = cont.stream == stream
    starts, ends, sizes = cont.start[sel], cont.end[sel], cont.size[sel]
    if not len(starts):
        return np.zeros(0, IMU_DTYPE)
    n, t, vals = _decode_imu_packets(cont.buf, starts, ends, sizes, cont.lz4)
    if n < 0:
        k = -n - 1
        raise CorruptFileError(f"IMU packet at byte {int(starts[k]) - 8} is corrupt (LZ4 frame or flatbuffer)",
                               path)
    imu = np.empty(n, IMU_DTYPE)
    imu["t"] = t[:n]
    f = vals[:n].view(np.float32)
    for j, name in enumerate(("ax", "ay", "az", "gx", "gy", "gz")):
        imu[name] = f[:, j]
    return imu


def _dv_message(exc: Exception) -> str:
    """dv-processing's exception text without its C++ location and stack trace: one line."""
    text = str(exc)
    if "Error info:" in text:
        text = text.split("Error info:", 1)[1]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("Stacktrace")]
    msg = lines[0] if lines else type(exc).__name__
    return msg.replace("EndOfFile: ", "")


def read_aedat4(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False, camera: str | None = None) -> Recording:
    """Read events, frames and IMU of one camera of an AEDAT4 file, optionally only ``[t_start_us, t_end_us)``.

    ``camera``: the camera's name in a file of several (a stereo recording: DV names each stream's
    camera, e.g. ``"DAVIS346_00000499"``); None: the first, as dv-processing opens it.

    Events and IMU of LZ4 and uncompressed files are decoded here (:func:`decode_events`, which
    takes less CPU time than dv-processing's event reader: benchmarks/bench_io.py); frames, and
    the events and IMU of ZSTD files, go through dv-processing. With a time range (µs, the file's
    clock, or from its first time stamp with ``relative``; None: unbounded) the result equals
    :meth:`Recording.slice` of the whole file, but only the range's events and frames are kept in
    memory, and decoding stops after the range. Streams are chosen by type (see :class:`_OpenFile`),
    so outputs such as "undistortedEvents" are read too.
    """
    def read(f: _OpenFile) -> Recording:
        if relative and (t_start_us is not None or t_end_us is not None):
            return f.read(*offset_range(f.first_time_us(), t_start_us, t_end_us))
        return f.read(t_start_us, t_end_us)

    return _with_open(path, read, camera=camera)


class Aedat4RangeReader:
    """Range reads of one AEDAT4 file that walk and check its packets once, not at every read
    (for a long file the walk is most of a short range's time; :func:`fedetr.io.stream.stream_recording`
    reads a file this way). ``reader(t_start_us, t_end_us)`` equals :func:`read_aedat4` of that range."""

    def __init__(self, path: str | Path, camera: str | None = None):
        self.path, self.camera = Path(path), camera
        self._cont = scan_container(self.path, skip_native=True)
        self._imu: np.ndarray | None = None  # all IMU samples, decoded at the first read

    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        def read(f: _OpenFile) -> Recording:
            rec = f.read(t_start_us, t_end_us)
            if "imu" in f.streams:
                self._imu = f.imu()
            return rec
        return _with_open(self.path, read, self._cont, self._imu, self.camera)


def _with_open(path: str | Path, read, cont: Container | None = None, imu: np.ndarray | None = None,
               camera: str | None = None):
    """``read(_OpenFile)`` on the checked (``cont``: already), opened file (``imu``: its IMU samples,
    already decoded), for ``camera`` (None: the first); dv-processing's errors become one
    :class:`CorruptFileError` naming the file."""
    dv = _dv()
    path = Path(path)
    if cont is None:
        cont = scan_container(path, skip_native=True)
    if camera is not None:
        cameras = sorted({a["source"] for a in cont.streams().values() if "source" in a})
        if camera not in cameras:
            raise FedetrError(f"no camera {camera!r} in this AEDAT4 file (its cameras: "
                              f"{', '.join(cameras) or 'none named'})", path)
    try:
        rec = dv.io.MonoCameraRecording(str(path)) if camera is None else dv.io.MonoCameraRecording(str(path), camera)
    except RuntimeError as exc:
        raise CorruptFileError(f"dv-processing cannot open this AEDAT4 file: {_dv_message(exc)}", path) from None
    try:
        return read(_OpenFile(rec, cont, path, imu))
    except (RuntimeError, ValueError) as exc:
        if isinstance(exc, FedetrError):
            raise
        raise CorruptFileError(f"AEDAT4 data cannot be decoded (truncated or corrupt?): {_dv_message(exc)}",
                               path) from None


_STREAM_TYPES = {"events": "EVTS", "frames": "FRME", "imu": "IMUS"}


class _OpenFile:
    """An opened AEDAT4 file: dv-processing's reader, our packet layout, and the stream read for
    each kind ("events", "frames", "imu") among the streams of the camera dv-processing opened: the
    one with dv's default name (the kind itself), else the lowest-numbered stream of that type
    (e.g. an "undistortedEvents" or "accumulatedFrames" output). ``self.streams[kind]`` is
    ``(stream id, stream name)``."""

    def __init__(self, rec, cont: Container, path: Path, imu: np.ndarray | None = None):
        self.rec, self.cont, self.path = rec, cont, path
        camera = rec.getCameraName()  # a stereo file's streams name their camera in "source"
        attrs = {sid: a for sid, a in cont.streams().items() if a.get("source", camera) == camera}
        self.streams = {}
        for kind, type_id in _STREAM_TYPES.items():
            sid = _stream_of_type(attrs, type_id, kind)
            if sid is not None:
                self.streams[kind] = (sid, attrs[sid].get("originalOutputName") or kind)
        if "frames" in self.streams and "events" in self.streams and not np.any(cont.stream == self.streams["frames"][0]):
            del self.streams["frames"]  # declared, never written (a DAVIS recorded with its frames off): no frames
        self.native = cont.compression in (0, 1, 2)  # events and IMU decoded here, not by dv-processing
        # what first_time_us() took from dv-processing's sequential readers, handed out again first
        self._peeked = {"events": [], "frames": []}
        self._imu = imu  # all IMU samples: given, or decoded by imu() when first asked for

    def name(self, kind: str) -> str | None:
        return self.streams[kind][1] if kind in self.streams else None

    def sensor_size(self) -> tuple[int, int]:
        """(width, height) of the event stream, else of the frames; checks that both agree."""
        rec, path = self.rec, self.path
        if "events" in self.streams:
            res = rec.getEventResolution(self.name("events"))
        elif "frames" in self.streams:
            res = rec.getFrameResolution(self.name("frames"))
        else:
            raise InvalidRecordingError(f"the AEDAT4 file has no event or frame stream (streams: "
                                        f"{rec.getStreamNames()})", path)
        if res is None:
            raise CorruptFileError("the AEDAT4 file does not declare its sensor resolution", path)
        width, height = int(res[0]), int(res[1])
        if "events" in self.streams and "frames" in self.streams:
            fres = rec.getFrameResolution(self.name("frames"))
            if fres is not None and tuple(fres) != (width, height):
                raise InvalidRecordingError(f"frames are {fres[0]}x{fres[1]} but events {width}x{height}", path)
        return width, height

    def _next(self, kind: str):
        """The next event batch or frame of dv-processing's reader (None at the end)."""
        if self._peeked[kind]:
            return self._peeked[kind].pop(0)
        if kind == "events":
            return self.rec.getNextEventBatch(self.name(kind))
        return self.rec.getNextFrame(self.name(kind))

    def events(self, t_start_us=None, t_end_us=None) -> np.ndarray:
        """The events in ``[t_start_us, t_end_us)`` (µs; None: unbounded), in file order (packets are
        bisected as if sorted)."""
        sid, name = self.streams["events"]
        if self.native:
            return decode_events(self.cont, sid, self.path, t_start_us, t_end_us)
        if t_start_us is not None:  # through dv-processing's packet index: only the range is decoded
            store = self.rec.getEventsTimeRange(int(t_start_us), _INT64_MAX if t_end_us is None else int(t_end_us),
                                                name)
            events = _events_to_ours([store.numpy()] if store is not None and store.size() else [])
            return events[time_slice(events["t"], t_start_us, t_end_us)]
        batches = []
        while (b := self._next("events")) is not None:
            if b.size():
                if t_end_us is not None and b.getLowestTime() >= t_end_us:
                    break
                batches.append(b.numpy())
        events = _events_to_ours(batches)
        return events[time_slice(events["t"], t_start_us, t_end_us)]

    def first_event_us(self) -> int | None:
        """Where the time-ordered event stream starts (µs; :func:`ordered_start_us` of the first
        packets' :data:`HEAD_EVENTS` events), or None without events."""
        sid, name = self.streams["events"]
        head, count = [], 0
        if not self.native:
            while count < HEAD_EVENTS and (b := self._next("events")) is not None:
                self._peeked["events"].append(b)
                if b.size():
                    head.append(b.numpy()["timestamp"])
                    count += len(head[-1])
        else:
            cont = self.cont
            for k in np.flatnonzero(cont.stream == sid):
                one = replace(cont, **{f: getattr(cont, f)[k:k + 1] for f in ("stream", "start", "end", "size")})
                head.append(decode_events(one, sid, self.path)["t"])
                count += len(head[-1])
                if count >= HEAD_EVENTS:
                    break
        return ordered_start_us(np.concatenate(head) if head else np.zeros(0, np.int64))

    def imu(self) -> np.ndarray:
        """All IMU samples (decoded once)."""
        if self._imu is None:
            sid, name = self.streams["imu"]
            if self.native:
                self._imu = decode_imu(self.cont, sid, self.path)
            else:
                rows = []
                while (batch := self.rec.getNextImuBatch(name)) is not None:
                    rows.extend((s.timestamp, s.accelerometerX, s.accelerometerY, s.accelerometerZ,
                                 s.gyroscopeX, s.gyroscopeY, s.gyroscopeZ) for s in batch)
                self._imu = np.array(rows, dtype=IMU_DTYPE) if rows else np.zeros(0, IMU_DTYPE)
        return self._imu

    def _grey(self, f, size: tuple[int, int]) -> np.ndarray | None:
        """The grey uint8 image ``[H, W]`` of dv frame ``f``; None where it is not ``size`` (a region of interest)."""
        img = f.image
        if img.ndim == 3:
            if img.shape[2] == 1:
                img = img[:, :, 0]
            else:
                import cv2

                code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
                img = cv2.cvtColor(img, code)
        return img if img.shape == (size[1], size[0]) else None

    @staticmethod
    def _exposure(f) -> tuple[int, int]:
        """(exposure start, exposure end) µs of dv frame ``f`` (its timestamp is the start)."""
        exp = f.exposure
        exp_us = int(round(exp.total_seconds() * 1e6)) if hasattr(exp, "total_seconds") else int(exp)
        return int(f.timestamp), int(f.timestamp) + exp_us

    def _frames_reaching(self, t_start_us: int, t_end_us: int | None) -> list | None:
        """The dv frames that start before ``t_end_us``, from two that start before ``t_start_us``
        on, through dv-processing's packet index (only they are decoded); None when their exposures
        overlap, so that an earlier, longer exposure could still end in the range."""
        name, first = self.name("frames"), int(self.rec.getTimeRange()[0])
        hi = _INT64_MAX if t_end_us is None else int(t_end_us)
        reach = 1_000_000
        while True:  # widen until two frames start before the range, or the file's start is reached
            got = self.rec.getFramesTimeRange(int(t_start_us) - reach, hi, name) or []
            if sum(f.timestamp < t_start_us for f in got) >= 2 or int(t_start_us) - reach <= first:
                break
            reach *= 4
        times = [self._exposure(f) for f in got]
        if any(nxt[0] < cur[1] for cur, nxt in zip(times, times[1:])):
            return None
        return got

    def read(self, t_start_us=None, t_end_us=None) -> Recording:
        width, height = self.sensor_size()
        events, repair = np.zeros(0, EVENT_DTYPE), {}
        if "events" in self.streams:  # cameras' packets may be slightly out of order: see time_ordered
            events, repair = time_ordered(self.events(*widened_range(t_start_us, t_end_us)), self.path,
                                          t_start_us, t_end_us)
        frames = None
        if "frames" in self.streams:
            # Frames are kept when their exposure ends in the range (Recording.slice); one that
            # starts at or after its end cannot, nor can any later one. A range's frames come from
            # dv's index where the exposures seen there do not overlap (as a camera's do not): the
            # last frame that starts before the range is then the only earlier one that can end
            # inside it. Otherwise the frames are read one after another from the file's start.
            window = None if t_start_us is None else self._frames_reaching(t_start_us, t_end_us)
            source = window if window is not None else iter(lambda: self._next("frames"), None)
            images, starts, ends, left_out = [], [], [], {}
            for f in source:
                start, end = self._exposure(f)
                if t_end_us is not None and start >= t_end_us:
                    break
                if (t_start_us is None or end >= t_start_us) and (t_end_us is None or end < t_end_us):
                    image = self._grey(f, (width, height))
                    if image is None:
                        shape = f"{f.image.shape[1]}x{f.image.shape[0]}"
                        left_out[shape] = left_out.get(shape, 0) + 1
                        continue
                    images.append(image)
                    starts.append(start)
                    ends.append(end)
            if left_out:  # the network needs whole frames; events-only detection goes on without them
                sizes = ", ".join(f"{n} of {shape}" for shape, n in left_out.items())
                warnings.warn(f"{self.path}: {sum(left_out.values())} frame(s) left out ({sizes}), "
                              f"not the sensor's {width}x{height} (a region of interest)", RepairedDataWarning,
                              stacklevel=2)
            stack = np.stack(images) if images else np.zeros((0, height, width), np.uint8)
            frames, frame_repair = frames_in_order(Frames(stack, np.array(starts, np.int64),
                                                          np.array(ends, np.int64)), self.path)
        imu = None
        if "imu" in self.streams:
            imu = self.imu()
            imu = imu[time_slice(imu["t"], t_start_us, t_end_us)]
        meta = {"source": str(self.path), "format": "aedat4", "camera": self.rec.getCameraName(),
                "streams": list(self.rec.getStreamNames())}
        if repair:
            meta["event_repair"] = repair
        if frames is not None:
            meta["frames_left_out"] = sum(left_out.values())
            if frame_repair:
                meta["frame_repair"] = frame_repair
        return Recording(events=events, sensor_size=(width, height), frames=frames, imu=imu, metadata=meta)

    def first_time_us(self) -> int:
        """The recording's first time stamp (µs) over events, frame exposures and IMU."""
        first_frame = self._next("frames") if "frames" in self.streams else None
        if first_frame is not None:
            self._peeked["frames"].append(first_frame)  # handed out again by the read
        imu = self.imu() if "imu" in self.streams else None  # IMU streams are small
        return earliest_time_us((self.first_event_us() if "events" in self.streams else None,
                                 None if first_frame is None else first_frame.timestamp,
                                 imu["t"][0] if imu is not None and len(imu) else None), self.path)


def _frame_uint8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    return np.ascontiguousarray(np.clip(np.rint(img), 0, 255).astype(np.uint8))


def _packet_bounds(t_us: np.ndarray) -> list[tuple[int, int]]:
    """(first, end) indices of the event packets to write for the sorted times ``t_us`` (µs): each
    spans less than ``_PACKET_US`` and holds at most ``_WRITE_BLOCK`` events."""
    if not len(t_us):
        return []
    cuts = np.searchsorted(t_us, np.arange(int(t_us[0]) + _PACKET_US, int(t_us[-1]) + 1, _PACKET_US), "left")
    cuts = np.unique(np.concatenate(([0], cuts, [len(t_us)]))).tolist()
    return [(lo, min(lo + _WRITE_BLOCK, b)) for a, b in zip(cuts[:-1], cuts[1:]) for lo in range(a, b, _WRITE_BLOCK)]


def write_aedat4(rec: Recording, path: str | Path) -> Path:
    """Write events, frames and IMU of ``rec`` to an AEDAT4 file (LZ4), atomically.

    Events go in packets of less than 10 ms, as DV's cameras write them (and at most 131,072
    events). Frames are stored as uint8 (float frames are rounded and clipped to 0..255); a frame's
    timestamp is its exposure start and its exposure the duration. Homographies and metadata
    other than the camera name are not stored (AEDAT4 has no place for them; use HDF5).
    Writing goes through dv-processing one event at a time: about 0.7 µs per event.
    """
    dv = _dv()
    path = Path(path)
    res = (rec.width, rec.height)
    cfg = dv.io.MonoCameraWriter.Config(str(rec.metadata.get("camera") or "fedetr"))
    cfg.addEventStream(res)
    has_frames = rec.frames is not None and len(rec.frames) > 0
    has_imu = rec.imu is not None and len(rec.imu) > 0
    if has_frames:
        cfg.addFrameStream(res)
    if has_imu:
        cfg.addImuStream()
    ev = rec.events
    with atomic_output(path) as tmp:
        try:
            writer = dv.io.MonoCameraWriter(str(tmp), cfg)
        except RuntimeError as exc:
            raise FedetrError(f"cannot write AEDAT4: {_dv_message(exc)}", path) from None
        try:
            for lo, hi in _packet_bounds(ev["t"]):
                block = ev[lo:hi]
                store = dv.EventStore()
                push = store.push_back
                for tup in zip(block["t"].tolist(), block["x"].tolist(), block["y"].tolist(),
                               (block["p"] > 0).tolist()):
                    push(tup)
                writer.writeEvents(store)
            if has_frames:
                fr = rec.frames
                for k in range(len(fr)):
                    start = int(fr.exposure_start_us[k])
                    exposure = int(fr.exposure_end_us[k] - fr.exposure_start_us[k])
                    writer.writeFrame(dv.Frame(start, exposure, 0, 0, _frame_uint8(fr.images[k]),
                                               dv.FrameSource.SENSOR))
            if has_imu:
                imu = rec.imu
                for s in imu.tolist():
                    t, ax, ay, az, gx, gy, gz = s
                    writer.writeImu(dv.IMU(int(t), 0.0, ax, ay, az, gx, gy, gz, 0.0, 0.0, 0.0))
        except RuntimeError as exc:
            raise FedetrError(f"cannot write AEDAT4: {_dv_message(exc)}", path) from None
        finally:
            del writer  # flushes and closes the file
    return path
