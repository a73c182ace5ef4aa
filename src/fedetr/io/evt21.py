"""Prophesee EVT 2.1 ``.raw`` files (GenX320's default format; IMX636 can write it too), decoded here.

Why hand-written: faery 0.7, which decodes fedetr's other Prophesee formats, stops on EVT 2.1 with a
``todo!()`` (a Rust panic, not an error). The format (Prophesee's documentation, "EVT 2.1 Format"):
64-bit words after the ``%`` header lines, the word's type in bits 63-60:

* ``0x0`` / ``0x1`` (CD OFF / ON): bits 59-54 the time stamp's 6 low bits, 53-43 x, 42-32 y, 31-0 a
  mask of valid pixels: bit ``i`` is an event at ``(x + i, y)``;
* ``0x8`` (TIME_HIGH): bits 59-32 the time stamp's 28 high bits, ``t = high << 6 | low`` µs; a
  high part that falls by more than half its range has wrapped (every 2^34 µs, 4.8 h);
* ``0xA`` (external trigger), ``0xE`` (others), ``0xF`` (continued): skipped.

Byte order: a GenX320 writes each word as one little-endian 64-bit integer, an IMX636 as two
little-endian 32-bit halves, the high half first. The file does not say which; the order whose
TIME_HIGH words climb in small steps over the first words is taken (:func:`word_order`).
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from fedetr.errors import CorruptFileError

PACKET_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("on", "?")])
"""Decoded events, field names as faery's packets (what :mod:`fedetr.io.prophesee` reads)."""
CHUNK_WORDS = 1 << 20
"""Words decoded together (8 MiB of the file)."""
_PROBE_WORDS = 1 << 16


def is_evt21(header: dict[str, str]) -> bool:
    """Whether a Prophesee header (:func:`fedetr.io.prophesee.read_header`) names EVT 2.1
    (``% evt 2.1``, ``% Version 2.1`` or ``% format EVT21;...`` / ``EVT2.1``)."""
    fmt = header.get("format", "").split(";")[0].strip().lower()
    return "2.1" in (header.get("evt", "").strip(), header.get("version", "").strip()) or fmt in ("evt21", "evt2.1")


@numba.njit(cache=True, nogil=True)
def _halves_swapped(w):  # pragma: no cover - compiled
    return ((w & np.uint64(0xFFFFFFFF)) << np.uint64(32)) | (w >> np.uint64(32))


@numba.njit(cache=True, nogil=True)
def _climbing_time_highs(words, swap):  # pragma: no cover - compiled
    """How many TIME_HIGH words come 0 to 16 steps after the previous one."""
    good, previous = 0, np.int64(-1)
    for k in range(words.shape[0]):
        w = _halves_swapped(words[k]) if swap else words[k]
        if (w >> np.uint64(60)) == 8:
            high = np.int64((w >> np.uint64(32)) & np.uint64(0x0FFFFFFF))
            if previous >= 0 and 0 <= high - previous <= 16:
                good += 1
            previous = high
    return good


def word_order(words: np.ndarray) -> bool:
    """Whether the words ``[N]`` (uint64, read little-endian) are an IMX636's swapped halves."""
    probe = words[:_PROBE_WORDS]
    return bool(_climbing_time_highs(probe, True) > _climbing_time_highs(probe, False))


@numba.njit(cache=True, nogil=True)
def _count(words, swap):  # pragma: no cover - compiled
    """Events in ``words``: the set bits of the CD words' masks."""
    n = 0
    for k in range(words.shape[0]):
        w = _halves_swapped(words[k]) if swap else words[k]
        if (w >> np.uint64(60)) <= 1:
            mask = w & np.uint64(0xFFFFFFFF)
            while mask:
                mask &= mask - np.uint64(1)
                n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _decode(words, swap, high, wraps, width, height, t, x, y, on):  # pragma: no cover - compiled
    """Decode ``words`` into the event columns; returns ``(events, high, wraps, first bad word or -1)``.

    ``high`` is the last TIME_HIGH value (-1: none yet), ``wraps`` how often it wrapped; an event
    off the ``width`` x ``height`` sensor stops the decoding at its word."""
    n = 0
    for k in range(words.shape[0]):
        w = _halves_swapped(words[k]) if swap else words[k]
        kind = w >> np.uint64(60)
        if kind == 8:
            value = np.int64((w >> np.uint64(32)) & np.uint64(0x0FFFFFFF))
            if high >= 0 and value < high - (1 << 27):
                wraps += 1
            high = value
        elif kind <= 1:
            base = (wraps << 28) + max(high, 0)
            stamp = (base << 6) | np.int64((w >> np.uint64(54)) & np.uint64(63))
            x0 = np.int64((w >> np.uint64(43)) & np.uint64(0x7FF))
            row = np.int64((w >> np.uint64(32)) & np.uint64(0x7FF))
            mask = w & np.uint64(0xFFFFFFFF)
            if mask and (row >= height or x0 + 63 - _leading_zeros(mask) >= width):
                return n, high, wraps, k
            i = 0
            while mask:
                if mask & np.uint64(1):
                    t[n] = stamp
                    x[n] = x0 + i
                    y[n] = row
                    on[n] = kind == 1
                    n += 1
                mask >>= np.uint64(1)
                i += 1
    return n, high, wraps, -1


@numba.njit(cache=True, nogil=True)
def _leading_zeros(v):  # pragma: no cover - compiled
    """Leading zero bits of a nonzero uint64."""
    n = 0
    while not (v & (np.uint64(1) << np.uint64(63))):
        v <<= np.uint64(1)
        n += 1
    return n


def packets(path: Path, dims: tuple[int, int], start: int):
    """Yield the events of an EVT 2.1 file whose words start at byte ``start`` (after the header,
    :func:`fedetr.io.prophesee.header_and_size`) in :data:`PACKET_DTYPE` arrays, :data:`CHUNK_WORDS`
    words at a time, in file order. A trailing partial word (a cut file) is left out; an event off
    the ``dims`` (width, height) sensor is a :class:`CorruptFileError` naming its byte."""
    size = path.stat().st_size
    count = (size - start) // 8
    if count <= 0:
        return
    words = np.memmap(path, dtype="<u8", mode="r", offset=start, shape=(count,))
    swap = word_order(words)
    high, wraps = -1, 0
    for lo in range(0, count, CHUNK_WORDS):
        chunk = np.ascontiguousarray(words[lo:lo + CHUNK_WORDS])
        total = _count(chunk, swap)
        t, x, y, on = np.empty(total, np.int64), np.empty(total, np.uint16), np.empty(total, np.uint16), \
            np.empty(total, np.bool_)
        n, high, wraps, bad = _decode(chunk, swap, high, wraps, dims[0], dims[1], t, x, y, on)
        if bad >= 0:
            raise CorruptFileError(f"the EVT 2.1 word at byte {start + 8 * (lo + bad)} holds events off the "
                                   f"{dims[0]}x{dims[1]} sensor (a corrupt file, or not EVT 2.1)", path)
        if n:
            out = np.empty(n, PACKET_DTYPE)
            out["t"], out["x"], out["y"], out["on"] = t[:n], x[:n], y[:n], on[:n]
            yield out
