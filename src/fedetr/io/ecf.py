"""Prophesee's ECF event codec, decoded here: Metavision HDF5 files without the ``hdf5_ecf`` plugin.

Metavision writes its HDF5 event tables (``/CD/events``) with HDF5 filter ``0x8ECF``, whose codec
ships only as a compiled plugin outside PyPI. This module reads the stored chunks directly
(``h5py``'s ``read_direct_chunk``, no filter pipeline) and decodes them with a numba kernel.

Why hand-written: no package on PyPI decodes ECF, and without it Metavision's default HDF5 output
could not be read at all. The codec is small (run lengths and bit packing), written here from its
published description:

* one chunk is one block of at most 65535 events: a little-endian ``uint32`` header
  (``count << 2 | yxp_packed << 1 | xp_packed``), then the first time stamp (``uint64`` µs);
* time stamps: one byte per run, high nibble the increment (0-14 µs) from the previous stamp, low
  nibble the run length (15: a ``uint16`` length follows); bytes whose high nibble is 15 carry a
  larger jump, 4 bits per byte, least significant first, before the run that starts there;
* then either every (y, x, p) packed in 24 bits (``y << 12 | x << 1 | p``; 4 events in 3 ``uint32``),
  or y as runs (``uint16``: ``y << 5 | length``, length 31: a ``uint16`` length follows) and then
  (x, p) packed in 12 bits (4 events in 3 ``uint16``) or x as ``uint16`` words ``x << 5 | mask``
  (event x, then x + 1 + j for each set bit 4 - j of the mask) and p as runs (a byte
  ``p << 7 | length``, length 127: a ``uint16`` length follows).

A chunk that ends early or whose runs overrun its event count is reported as damaged, by its
index; nothing is read past a chunk's bytes.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np

from fedetr.errors import CorruptFileError

ECF_FILTER_ID = 0x8ECF
"""HDF5 filter id of Prophesee's ECF codec."""
MAX_BLOCK_EVENTS = 65535
"""Most events one ECF block holds."""
CD_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])
"""A Metavision CD event as decoded (the codec's event struct: 16 bytes with padding before t)."""
RAW_CD_DTYPE = np.dtype({"names": ["x", "y", "p", "t"], "formats": ["<u2", "<u2", "<i2", "<i8"],
                          "offsets": [0, 2, 4, 8], "itemsize": 16})
"""The same struct in memory: a chunk stored without the filter (its bit set in the chunk's filter mask)."""


def is_ecf_table(table) -> bool:
    """Whether the h5py dataset ``table`` is compressed by the ECF filter."""
    plist = table.id.get_create_plist()
    return any(plist.get_filter(i)[0] == ECF_FILTER_ID for i in range(plist.get_nfilters()))


class EcfTable:
    """The chunks of an ECF-compressed event table, read raw and decoded on demand.

    Chunks are taken in row order; rows past the table's length (the last chunk's tail) are
    dropped. A chunk whose filter-mask bit says it was stored unfiltered is read as raw events.
    """

    def __init__(self, table, path: Path):
        plist = table.id.get_create_plist()
        if plist.get_nfilters() != 1:
            raise CorruptFileError("/CD/events has other HDF5 filters beside ECF; fedetr decodes ECF alone", path)
        self.table, self.path, self.rows = table, path, len(table)
        infos = sorted(_chunk_infos(table), key=lambda info: info.chunk_offset[0])
        expected = -(-self.rows // table.chunks[0])
        if len(infos) < expected:
            raise CorruptFileError(f"{expected - len(infos)} of the {expected} chunks of /CD/events are not stored "
                                   "(the writing stopped early?)", path)
        self.chunk_rows = np.array([info.chunk_offset[0] for info in infos], dtype=np.int64)
        self._masks = [info.filter_mask for info in infos]
        shift = _address_shift(table, path, infos[0]) if infos else 0
        self._byte_offsets = [info.byte_offset + shift for info in infos]

    def __len__(self) -> int:
        return len(self.chunk_rows)

    def first_times(self) -> np.ndarray:
        """``[chunks]`` int64 µs: each chunk's first time stamp, from its first 12 bytes (no decoding)."""
        firsts = np.empty(len(self), np.int64)
        with open(self.path, "rb") as fh:
            for i, (offset, mask) in enumerate(zip(self._byte_offsets, self._masks)):
                fh.seek(offset + (8 if mask & 1 else 4))
                head = fh.read(8)
                if len(head) < 8:
                    raise CorruptFileError(f"ECF chunk {i} of /CD/events lies past the end of the file "
                                           "(truncated?)", self.path)
                firsts[i] = np.frombuffer(head, "<i8")[0]
        return firsts

    def decode(self, first: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows (:data:`CD_DTYPE`) of chunks ``first <= i < stop``, in row order."""
        stop = len(self) if stop is None else stop
        parts = [self._chunk(i) for i in range(first, stop)]
        return np.concatenate(parts) if parts else np.zeros(0, CD_DTYPE)

    def head_times(self, n: int) -> np.ndarray:
        """The first ``n`` (or fewer) time stamps, decoding only the chunks that hold them."""
        parts, count = [], 0
        for i in range(len(self)):
            if count >= n:
                break
            parts.append(self._chunk(i)["t"])
            count += len(parts[-1])
        return np.concatenate(parts)[:n] if parts else np.zeros(0, np.int64)

    def between(self, lo_us: int | None, hi_us: int | None) -> np.ndarray:
        """Rows of the chunks that may hold events in ``[lo_us, hi_us)`` (None: unbounded)."""
        firsts = self.first_times()
        first = 0 if lo_us is None else max(0, int(np.searchsorted(firsts, lo_us, "right")) - 1)
        stop = len(self) if hi_us is None else max(first, int(np.searchsorted(firsts, hi_us, "left")))
        return self.decode(first, stop)

    def _chunk(self, i: int) -> np.ndarray:
        row = int(self.chunk_rows[i])
        mask, data = self.table.id.read_direct_chunk((row,))
        buf = np.frombuffer(data, np.uint8)
        wanted = max(0, min(self.table.chunks[0], self.rows - row))
        if mask & 1:  # stored without the filter
            if len(buf) < wanted * RAW_CD_DTYPE.itemsize:
                raise CorruptFileError(f"unfiltered chunk {i} of /CD/events is short", self.path)
            raw = buf[: wanted * RAW_CD_DTYPE.itemsize].view(RAW_CD_DTYPE)
            return np.array(raw, dtype=CD_DTYPE)
        count = decoded_count(buf)
        if count < 0 or count > MAX_BLOCK_EVENTS:
            raise CorruptFileError(f"ECF chunk {i} of /CD/events is damaged (no valid block header)", self.path)
        if count < wanted:
            raise CorruptFileError(f"ECF chunk {i} of /CD/events holds {count} events for its {wanted} rows",
                                   self.path)
        events = decode_block(buf, count)
        if events is None:
            raise CorruptFileError(f"ECF chunk {i} of /CD/events is damaged (its runs end early or overrun "
                                   f"its {count} events)", self.path)
        return events[:wanted]


def _address_shift(table, path: Path, info) -> int:
    """What to add to a chunk address to find it in the file: 0, or the user block's size where the
    HDF5 library counts addresses from the end of a user block (1.12.2, in h5py 3.9's wheel, does;
    1.14's count from the file's start). Told by the first chunk's bytes, read both ways."""
    _, data = table.id.read_direct_chunk(info.chunk_offset)
    head = bytes(data[:16])
    with open(path, "rb") as fh:
        for shift in dict.fromkeys((0, table.file.userblock_size)):
            fh.seek(info.byte_offset + shift)
            if fh.read(len(head)) == head:
                return shift
    raise CorruptFileError("the chunks of /CD/events are not where the HDF5 index puts them", path)


def _chunk_infos(table) -> list:
    """The stored chunks' ``StoreInfo`` (offset, filter mask, byte offset, size). ``chunk_iter``
    (HDF5 1.14) takes 0.08 s for 60 000 chunks; ``get_chunk_info(i)`` walks the index at every call,
    224 s for the same file, so it is only the fallback of older libraries."""
    if hasattr(table.id, "chunk_iter"):
        infos: list = []
        table.id.chunk_iter(infos.append)
        return infos
    return [table.id.get_chunk_info(i) for i in range(table.id.get_num_chunks())]


def decoded_count(buf: np.ndarray) -> int:
    """Events in the ECF block ``buf`` (uint8) by its header, or -1 if it is too short to have one."""
    if len(buf) < 12:
        return -1
    return int(buf[:4].view("<u4")[0] >> 2)


def decode_block(buf: np.ndarray, count: int) -> np.ndarray | None:
    """The ``count`` events (:data:`CD_DTYPE`) of one ECF block ``buf`` (uint8), or None if damaged."""
    t = np.empty(count, np.int64)
    x = np.empty(count, np.uint16)
    y = np.empty(count, np.uint16)
    p = np.empty(count, np.int16)
    if _decode(buf, t, x, y, p) < 0:
        return None
    events = np.empty(count, CD_DTYPE)
    events["t"], events["x"], events["y"], events["p"] = t, x, y, p
    return events


@numba.njit(cache=True, nogil=True, inline="always")
def _u16(buf, pos):  # pragma: no cover - compiled
    return np.int64(buf[pos]) | (np.int64(buf[pos + 1]) << 8)


@numba.njit(cache=True, nogil=True, inline="always")
def _u32(buf, pos):  # pragma: no cover - compiled
    return _u16(buf, pos) | (_u16(buf, pos + 2) << 16)


@numba.njit(cache=True, nogil=True)
def _decode(buf, t, x, y, p):  # pragma: no cover - compiled
    """Fill ``t, x, y, p`` (length = the header's count) from the block ``buf``; bytes read, or -1."""
    size = buf.shape[0]
    n = t.shape[0]
    if size < 12:
        return -1
    head = _u32(buf, 0)
    cur = _u32(buf, 4) | (_u32(buf, 8) << 32)
    pos = _decode_times(buf, 12, t, cur)
    if pos < 0:
        return -1
    if (head >> 1) & 1:  # y, x, p packed in 24 bits, 4 events per 3 uint32
        values = np.empty(n, np.int64)
        pos = _unpack_quads(buf, pos, values, 4)
        if pos < 0:
            return -1
        for i in range(n):
            y[i] = (values[i] >> 12) & 0x7FF
            x[i] = (values[i] >> 1) & 0x7FF
            p[i] = values[i] & 1
        return pos
    pos = _decode_runs(buf, pos, y, 2, 5)  # y runs: uint16 words y << 5 | length
    if pos < 0:
        return -1
    if head & 1:  # x, p packed in 12 bits, 4 events per 3 uint16
        values = np.empty(n, np.int64)
        pos = _unpack_quads(buf, pos, values, 2)
        if pos < 0:
            return -1
        for i in range(n):
            x[i] = values[i] >> 1
            p[i] = values[i] & 1
        return pos
    i = 0
    while i < n:  # x with a mask of the next five columns
        if pos + 2 > size:
            return -1
        v = _u16(buf, pos)
        pos += 2
        base = v >> 5
        x[i] = base
        i += 1
        for j in range(5):
            if i < n and (v >> (4 - j)) & 1:  # bits past the count are the encoder's padding
                x[i] = base + j + 1
                i += 1
    return _decode_runs(buf, pos, p, 1, 7)  # p runs: bytes p << 7 | length


@numba.njit(cache=True, nogil=True)
def _unpack_quads(buf, pos, values, word_bytes):  # pragma: no cover - compiled
    """Fill ``values`` from groups of three little-endian words of ``word_bytes`` bytes, each group
    four values of three quarters of a word, most significant first; the position after, or -1."""
    n = values.shape[0]
    groups = (n + 3) // 4
    if pos + 3 * word_bytes * groups > buf.shape[0]:
        return -1
    q = 2 * word_bytes  # bits per quarter word
    low, mid, high = (1 << q) - 1, (1 << 2 * q) - 1, (1 << 3 * q) - 1
    for g in range(groups):
        if word_bytes == 4:
            w0, w1, w2 = _u32(buf, pos), _u32(buf, pos + 4), _u32(buf, pos + 8)
        else:
            w0, w1, w2 = _u16(buf, pos), _u16(buf, pos + 2), _u16(buf, pos + 4)
        pos += 3 * word_bytes
        quad = (w0 >> q, (w0 & low) | ((w1 >> 2 * q) << q), (w1 & mid) | ((w2 >> 3 * q) << 2 * q), w2 & high)
        for j in range(4):
            if 4 * g + j < n:
                values[4 * g + j] = quad[j]
    return pos


@numba.njit(cache=True, nogil=True)
def _decode_runs(buf, pos, out, word_bytes, length_bits):  # pragma: no cover - compiled
    """Fill ``out`` from run words at ``buf[pos:]``: ``word_bytes`` little-endian bytes holding
    ``value << length_bits | length``, where the largest length says a ``uint16`` length follows.
    The position after the runs, or -1 if they end early or overrun ``out``."""
    size = buf.shape[0]
    n = out.shape[0]
    escape = (1 << length_bits) - 1
    i = 0
    while i < n:
        if pos + word_bytes > size:
            return -1
        v = _u16(buf, pos) if word_bytes == 2 else np.int64(buf[pos])
        pos += word_bytes
        run = v & escape
        if run == escape:
            if pos + 2 > size:
                return -1
            run = _u16(buf, pos)
            pos += 2
        if i + run > n:
            return -1
        out[i:i + run] = v >> length_bits
        i += run
    return pos


@numba.njit(cache=True, nogil=True)
def _decode_times(buf, pos, t, cur):  # pragma: no cover - compiled
    """Time runs from ``buf[pos:]`` into ``t``, starting at stamp ``cur``; the position after them, or -1."""
    size = buf.shape[0]
    n = t.shape[0]
    i = 0
    while i < n:
        if pos >= size:
            return -1
        v = np.int64(buf[pos])
        if v >> 4 == 15:  # a jump, 4 bits per byte, before the run that follows it
            jump = np.int64(0)
            shift = 0
            while v >> 4 == 15:
                if shift > 60:
                    return -1
                jump |= (v & 15) << shift
                shift += 4
                pos += 1
                if pos >= size:
                    return -1
                v = np.int64(buf[pos])
            cur += jump
            continue
        cur += v >> 4
        run = v & 15
        if run == 15:
            if pos + 3 > size:
                return -1
            run = _u16(buf, pos + 1)
            pos += 2
        pos += 1
        if i + run > n:
            return -1
        t[i:i + run] = cur
        i += run
    return pos
