"""AEDAT 1.0 / 2.0 files (jAER, v2e, AedatTools: DVS128, DAVIS240, DAVIS346, DAVIS640): events,
APS frames and IMU samples.

Layout (iniVation's AEDAT 2.0 description; the bit fields as jAER's extractors decode them):
``#`` header lines (the first ``#!AER-DAT2.0``; ``# AEChip: <class>`` names the camera), then
big-endian records to the end of the file: AEDAT 2.0 a uint32 address and an int32 time stamp
(µs), AEDAT 1.0 a uint16 address and an int32 time stamp. Time stamps wrap at 32 bits (71.6 min)
and are unwrapped here.

Addresses, by the camera's layout:

* **DVS128** (``Tmpdiff128``, ``DVS128``; every AEDAT 1.0 file): polarity bit 0 (0 is ON), x bits
  1-7, y bits 8-14.
* **DAVIS**: bit 31 clear is a DVS word (bit 10 set: an external-input event, skipped and counted
  in ``metadata["external_input_events"]``; else polarity bit 11, 1 is ON, x bits 12-21, y bits
  22-30); bit 31 set with bits 10-11 both set is one of the seven words of an IMU sample (type
  code bits 28-30: accelerometer x, y, z, temperature, gyroscope x, y, z; an int16 at bits 12-27);
  else an APS sample (ADC value bits 0-9, read bits 10-11: 0 reset, 1 signal, x bits 12-21, y bits
  22-30).

jAER's origin is the bottom-left pixel and its DVS x addresses run right to left, so events are
``(W-1-x, H-1-y)`` of their address fields here (top-left origin, as every fedetr recording), APS
samples ``(x, H-1-y)`` (their x runs left to right). A frame is the samples from a reset read of the
first pixel read out (address ``(W-1, H-1)``) to the next; its grey level is libcaer's correlated
double sampling, ``reset - signal`` clipped to 0..1023 (1023 where the reset read is below 384 or the
signal read is 0: a saturated pixel), scaled to 0..255. Its exposure ends at the first signal read;
it starts at the last pixel's reset read (global shutter: every reset read comes before the first
signal read) or at the first one (rolling shutter). Frames missing a pixel's reset or signal read
(the recording's first and last, a region of interest), or whose exposure would not end after the
previous frame's, are left out and counted in ``metadata["frames_left_out"]``. A colour DAVIS's
frames (an ``AEChip`` name with ``Color`` or ``RGBW``) are its raw mosaic, averaged to grey by
:func:`fedetr.recording.mosaic_to_grey` without a pattern. IMU samples are
scaled by jAER's defaults (the full scale is not in the file): 8192 LSB/g, 65.5 LSB/(°/s), with
jAER's camera-frame signs (``ax``, ``gx``, ``gz`` negated), as DV writes them into AEDAT4.

The sensor size comes from the ``AEChip`` class name (DAVIS240 / SBret10 240x180, DAVIS346
346x260, DAVIS640 640x480, DAVIS208 208x192, DAVIS128 and DVS128 128x128). Without a known name
(v2e writes none) the layout is DVS128 (128x128) when every address is below 2^15 and DAVIS
otherwise, the size the smallest DAVIS sensor holding every address (240x180, 346x260, 640x480), else
their extent; ``metadata["sensor_size_from"]`` says which (``camera``, ``layout`` or ``events``).
The file is memory-mapped and decoded in chunks (:class:`Aedat2RangeReader`): a range read decodes
only the chunks that reach into it.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.recording import (FRAME_REACH_US, HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us, make_events,
                              mosaic_to_grey, offset_range, ordered_start_us, time_ordered, time_slice, widened_range)

_CHIPS = (("davis346", (346, 260), "davis"), ("davi346", (346, 260), "davis"), ("davis240", (240, 180), "davis"),
          ("sbret10", (240, 180), "davis"), ("davis640", (640, 480), "davis"), ("davis208", (208, 192), "davis"),
          ("davis128", (128, 128), "davis"), ("dvs128", (128, 128), "dvs128"), ("tmpdiff128", (128, 128), "dvs128"))
"""``AEChip`` name (lower case, its last dotted part contains the key) → (sensor (width, height), layout)."""
_DAVIS_SIZES = ((240, 180), (346, 260), (640, 480))
"""DAVIS sensors tried, smallest first, for a file that names no known camera."""
_APS_FULL_SCALE = 1023
_IMU_SIGNS = {"ax": -1.0, "ay": 1.0, "az": 1.0, "gx": -1.0, "gy": 1.0, "gz": -1.0}
_IMU_CODES = {"ax": 0, "ay": 1, "az": 2, "gx": 4, "gy": 5, "gz": 6}
"""Type code of each IMU word (3 is the temperature, not kept)."""
_IMU_LSB = {"a": 8192.0, "g": 65.5}
"""jAER's default IMU scale: LSB per g (accelerometer, ±4 g) and per °/s (gyroscope, ±500 °/s)."""


CHUNK_RECORDS = 1 << 22
"""Records decoded together (32 MiB of an AEDAT 2.0 file): a file is never held in memory whole."""
_ORIGIN_CHUNKS = 4
"""Chunks whose events suffice to judge where a recording starts when they hold fewer than
:data:`~fedetr.recording.HEAD_EVENTS` (a file of frames and few events)."""


def read_aedat2(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False) -> Recording:
    """Read the events, APS frames and IMU samples of an AEDAT 1.0 / 2.0 file (see the module
    docstring), optionally only ``[t_start_us, t_end_us)`` (µs; from the recording's first time stamp
    with ``relative``; None: unbounded)."""
    reader = Aedat2RangeReader(path)
    if relative:
        t_start_us, t_end_us = offset_range(reader.first_time_us(), t_start_us or 0, t_end_us)
    return reader(t_start_us, t_end_us)


class Aedat2RangeReader:
    """Range reads of one AEDAT 1.0 / 2.0 file, memory-mapped: opening it reads the header and
    walks the records once in chunks of :data:`CHUNK_RECORDS` (each chunk's time span, the 32-bit
    wraps before it, and where the file names no known camera, the address layout and extent);
    ``reader(t_start_us, t_end_us)`` (µs, None: unbounded) then decodes only the chunks that reach
    into the range and those :data:`~fedetr.recording.FRAME_REACH_US` before it (a frame's reads
    start before its exposure ends)."""

    def __init__(self, path: str | Path):
        self.path = path = Path(path)
        try:
            data = np.memmap(path, np.uint8, mode="r")
        except ValueError:  # an empty file
            raise CorruptFileError("the file is empty", path) from None
        version, chip, start = _header(data, path)
        record = np.dtype([("a", ">u4" if version >= 2 else ">u2"), ("t", ">i4")])
        body = len(data) - start
        if body % record.itemsize:
            raise CorruptFileError(f"the records after the header ({body} bytes) are not a whole number of "
                                   f"{record.itemsize}-byte records (truncated file?)", path)
        self.records = data[start:].view(record)
        if not len(self.records):
            raise CorruptFileError("no records after the header", path)
        size, layout = _camera(chip)
        self._wraps, self._lowest, self._highest = [], [], []  # per chunk
        wraps, previous, high, extent = 0, int(self.records["t"][0]), False, (0, 0)
        for first in range(0, len(self.records), CHUNK_RECORDS):
            self._wraps.append((wraps, previous))
            part = self.records[first:first + CHUNK_RECORDS]
            t, wraps, previous = _unwrapped(part["t"].astype(np.int64), wraps, previous)
            self._lowest.append(int(t.min()))
            self._highest.append(int(t.max()))
            if layout is None or size is None:
                address = part["a"].astype(np.int64)
                high = high or bool(np.any(address >> 15))
                pixels = address[(address >> 31 == 0) & (address & 0x400 == 0) | (address >> 31 == 1)
                                 & (address & 0xC00 != 0xC00)]
                if len(pixels):
                    extent = (max(extent[0], int((pixels >> 12 & 0x3FF).max()) + 1),
                              max(extent[1], int((pixels >> 22 & 0x1FF).max()) + 1))
        self.layout = layout or ("dvs128" if version < 2 or not high else "davis")
        size_from = "camera" if size else "layout" if self.layout == "dvs128" else "events"
        if size is None and self.layout == "dvs128":
            size = (128, 128)
        if size is None and extent == (0, 0):
            raise CorruptFileError("no events or APS samples, and no camera of a known size in the header", path)
        self.size = size or next((s for s in _DAVIS_SIZES if extent[0] <= s[0] and extent[1] <= s[1]), extent)
        # a colour DAVIS (jAER's Davis346BColor, DavisRGBW640, ...): its frames are the raw mosaic, whose
        # layout in jAER's flipped read-out the file does not tell, so it is averaged to grey pattern-free
        self.colour = any(word in chip.lower().rsplit(".", 1)[-1] for word in ("color", "colour", "rgbw"))
        self.metadata = {"source": str(path), "format": "aedat2", "version": f"{version}.0", "camera": chip or None,
                         "sensor_size_from": size_from}
        self._first_time_us: int | None = None

    def first_time_us(self) -> int:
        """The recording's first time stamp (µs): the earliest of its first events' (as
        :func:`~fedetr.recording.ordered_start_us` judges them), IMU samples' and frame exposures'.
        Chunks are decoded from the start until no later one can hold anything earlier."""
        if self._first_time_us is None:
            part, chunks = _Decoded(self), len(self._lowest)
            for k in range(chunks):
                part.add(k, final=k == chunks - 1)
                events = np.concatenate(part.t)[:HEAD_EVENTS] if part.t else np.zeros(0, np.int64)
                candidates = [ordered_start_us(events), min((f[0] for f in part.frames), default=None),
                              min((int(i["t"].min()) for i in part.imu if len(i)), default=None)]
                if k == chunks - 1:
                    break
                known = [c for c in candidates if c is not None]
                pending = part.pending_us()
                if ((len(events) >= HEAD_EVENTS or k + 1 >= _ORIGIN_CHUNKS) and known
                        and self._lowest[k + 1] >= min(known) and (pending is None or pending >= min(known))):
                    break
            self._first_time_us = earliest_time_us(candidates, self.path)
        return self._first_time_us

    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        lo, hi = widened_range(t_start_us, t_end_us)
        reach = [k for k in range(len(self._lowest))
                 if (lo is None or self._highest[k] >= lo) and (hi is None or self._lowest[k] < hi)]
        part = _Decoded(self)
        if reach:
            first, last = reach[0], reach[-1]
            while first > 0 and self._highest[first - 1] >= lo - FRAME_REACH_US:
                first -= 1
            for k in range(first, last + 1):
                part.add(k, final=k == last)
        return part.recording(t_start_us, t_end_us)


class _Decoded:
    """What consecutive chunks of an :class:`Aedat2RangeReader`'s file hold, decoded one after
    another: the APS samples of a frame not yet complete and the IMU words of a sample not yet whole
    are carried over to the next chunk."""

    def __init__(self, reader: Aedat2RangeReader):
        self.reader = reader
        self.t, self.x, self.y, self.p = [], [], [], []  # polarity events, per chunk
        self.frames: list[tuple[int, int, np.ndarray]] = []  # (exposure start, end µs, image)
        self.imu: list[np.ndarray] = []
        self.frames_left_out = self.external = 0
        self._aps = np.zeros((2, 0), np.int64)  # time, address of the samples since the last frame start
        self._imu_tail = np.zeros((2, 0), np.int64)  # address, time of the chunk's last six records

    def pending_us(self) -> int | None:
        """The time of the earliest APS sample carried over (None: none)."""
        return int(self._aps[0].min()) if self._aps.shape[1] else None

    def add(self, k: int, final: bool) -> None:
        """Decode chunk ``k``; ``final``: no chunk follows it here (its last frame is taken if complete)."""
        reader = self.reader
        w, h = reader.size
        part = reader.records[k * CHUNK_RECORDS:(k + 1) * CHUNK_RECORDS]
        address = part["a"].astype(np.int64)
        stamp = _unwrapped(part["t"].astype(np.int64), *reader._wraps[k])[0]
        if reader.layout == "dvs128":
            self._keep(stamp, 127 - (address >> 1 & 0x7F), 127 - (address >> 8 & 0x7F), 1 - (address & 1))
            return
        dvs = address >> 31 == 0
        polarity = dvs & (address & 0x400 == 0)
        aps = ~dvs & (address & 0xC00 != 0xC00)
        self.external += int(np.count_nonzero(dvs & ~polarity))
        a = address[polarity]
        self._keep(stamp[polarity], w - 1 - (a >> 12 & 0x3FF), h - 1 - (a >> 22 & 0x1FF), a >> 11 & 1)
        samples = np.concatenate([self._aps, np.stack([stamp[aps], address[aps]])], axis=1)
        frames, left_out, rest = _frames(samples[0], samples[1], reader.size, final)
        self._aps = samples[:, rest:]
        for frame in frames:  # each exposure ends after the one before
            if self.frames and frame[1] <= self.frames[-1][1]:
                left_out += 1
            else:
                self.frames.append(frame)
        self.frames_left_out += left_out
        records = np.concatenate([self._imu_tail, np.stack([np.where(~dvs & ~aps, address, -1), stamp])], axis=1)
        self.imu.append(_imu(records[0], records[1]))
        self._imu_tail = records[:, -6:]

    def _keep(self, t, x, y, p) -> None:
        w, h = self.reader.size
        outside = (x < 0) | (x >= w) | (y < 0) | (y >= h)
        if np.any(outside):
            first = int(np.argmax(outside))
            raise CorruptFileError(f"{int(np.count_nonzero(outside))} events lie outside the {w}x{h} sensor, the "
                                   f"first at ({int(x[first])}, {int(y[first])})", self.reader.path)
        for column, values in zip((self.t, self.x, self.y, self.p), (t, x, y, p)):
            column.append(values)

    def recording(self, t_start_us: int | None, t_end_us: int | None) -> Recording:
        """The decoded chunks' :class:`Recording` in ``[t_start_us, t_end_us)`` (µs, None: unbounded)."""
        reader = self.reader
        columns = [np.concatenate(c) if c else np.zeros(0, np.int64) for c in (self.t, self.x, self.y, self.p)]
        events, repair = time_ordered(make_events(*columns), reader.path, t_start_us, t_end_us)
        meta = dict(reader.metadata)
        if repair:
            meta["event_repair"] = repair
        frames = imu = None
        if reader.layout == "davis":
            meta.update(frames_left_out=self.frames_left_out, external_input_events=self.external)
            ends = np.array([f[1] for f in self.frames], np.int64)
            inside = self.frames[time_slice(ends, t_start_us, t_end_us)]
            if inside:
                images = np.stack([mosaic_to_grey(f[2]) if reader.colour else f[2] for f in inside])
                frames = Frames(images, np.array([f[0] for f in inside], np.int64),
                                np.array([f[1] for f in inside], np.int64))
            samples = np.concatenate(self.imu) if self.imu else np.zeros(0, IMU_DTYPE)
            if len(samples):
                samples = samples[np.argsort(samples["t"], kind="stable")]
                imu = samples[time_slice(samples["t"], t_start_us, t_end_us)]
        return Recording(events=events, sensor_size=reader.size, frames=frames, imu=imu, metadata=meta)


def _header(data: np.ndarray, path: Path) -> tuple[int, str, int]:
    """``(major version, AEChip name or "", index of the first record)`` of the ``#`` header lines."""
    head = data[:1 << 20].tobytes()
    m = re.match(rb"#!AER-DAT([12])\.\d+\r?\n", head)
    if m is None:
        raise UnknownFormatError("not an AEDAT 1.0 / 2.0 file (no #!AER-DAT1.x or 2.x line)", path)
    pos, chip = 0, ""
    while pos < len(head) and head[pos:pos + 1] == b"#":
        end = head.find(b"\n", pos)
        if end < 0:
            raise CorruptFileError("the header's last line does not end (truncated header?)", path)
        line = head[pos:end].decode("latin-1").strip()
        found = re.match(r"#\s*AEChip\s*:\s*(\S.*)", line)
        if found and not chip:
            chip = found.group(1).strip()
        pos = end + 1
    if pos >= len(head) and len(data) > len(head):
        raise CorruptFileError("the header runs past its first MiB", path)
    return int(m.group(1)), chip, pos


def _camera(chip: str) -> tuple[tuple[int, int] | None, str | None]:
    """Sensor size and address layout of the ``AEChip`` name, ``(None, None)`` when unknown."""
    key = chip.lower().rsplit(".", 1)[-1].replace(" ", "")
    return next(((size, layout) for name, size, layout in _CHIPS if name in key), (None, None))


def _unwrapped(stamp: np.ndarray, wraps: int, previous: int) -> tuple[np.ndarray, int, int]:
    """``(t, wraps, last)``: int64 µs of 32-bit time stamps that follow ``wraps`` wraps and the stamp
    ``previous``, 2^32 added after each step back of more than 2^31 (a wrap); the wraps after them and
    their last stamp."""
    count = wraps + np.cumsum(np.diff(stamp, prepend=previous) < -(1 << 31))
    return stamp + (count << 32), int(count[-1]), int(stamp[-1])


def _frames(t: np.ndarray, address: np.ndarray, size: tuple[int, int], final: bool) -> tuple[list, int, int]:
    """``(frames, left out, rest)`` of APS samples (time µs, address; file order; see the module
    docstring): ``[(exposure start µs, exposure end µs, [H, W] uint8)]`` of the complete frames from
    each reset read of the first pixel read out to the next (the last one too where ``final``), how
    many were incomplete, and the index of the first sample still to be taken with the next chunk's."""
    w, h = size
    raw_x, raw_y, read, adc = address >> 12 & 0x3FF, address >> 22 & 0x1FF, address >> 10 & 3, address & 0x3FF
    first = (raw_x == w - 1) & (raw_y == h - 1)
    starts = np.flatnonzero((read == 0) & first)
    if not len(starts):  # a frame's first reset read may follow: carry up to two frames' samples
        return [], 0, len(t) if final or len(t) > 4 * w * h else 0
    ends = np.append(starts[1:], len(t)) if final else starts[1:]
    frames, left_out = [], 0
    for begin, end in zip(starts, ends):
        part = slice(begin, end)
        inside = (raw_x[part] < w) & (raw_y[part] < h)
        pixel = ((h - 1 - raw_y[part]) * w + raw_x[part])[inside]
        resets, signals = (read[part] == 0)[inside], (read[part] == 1)[inside]
        signal_first = np.flatnonzero(signals & first[part][inside])
        if (not len(signal_first) or np.bincount(pixel[resets], minlength=w * h).min() == 0
                or np.bincount(pixel[signals], minlength=w * h).min() == 0):
            left_out += 1
            continue
        levels, times = adc[part][inside], t[part][inside]
        reset_level, signal_level = np.zeros(w * h, np.int64), np.zeros(w * h, np.int64)
        reset_level[pixel[resets]] = levels[resets]
        signal_level[pixel[signals]] = levels[signals]
        level = np.clip(reset_level - signal_level, 0, _APS_FULL_SCALE)
        level[(reset_level < 384) | (signal_level == 0)] = _APS_FULL_SCALE  # saturated (libcaer's rule)
        reset_at = np.flatnonzero(resets)
        global_shutter = reset_at[-1] < np.flatnonzero(signals)[0]
        last_reset = reset_at[(pixel[resets] == (h - 1) * w)]  # raw (0, 0): image row H-1, column 0
        opened = times[last_reset[-1]] if global_shutter and len(last_reset) else times[0]
        closed = times[signal_first[0]]
        if closed < opened:
            left_out += 1
            continue
        image = np.round(level * (255 / _APS_FULL_SCALE)).astype(np.uint8).reshape(h, w)
        frames.append((int(opened), int(closed), image))
    return frames, left_out, int(ends[-1]) if len(ends) else int(starts[0])


def _imu(words: np.ndarray, times: np.ndarray) -> np.ndarray:
    """:data:`IMU_DTYPE` samples of the runs of seven consecutive IMU words (``words``: the
    addresses, -1 for other records) with type codes 0-6; time: the first word's."""
    code = np.where(words >= 0, words >> 28 & 7, -1)
    first = np.flatnonzero(code == 0)
    first = first[first + 6 < len(code)]
    if len(first):
        first = first[np.all([code[first + k] == k for k in range(7)], axis=0)]
    imu = np.empty(len(first), IMU_DTYPE)
    imu["t"] = times[first]
    for name, k in _IMU_CODES.items():
        raw = (words[first + k] >> 12 & 0xFFFF).astype(np.uint16).view(np.int16).astype(np.float32)
        imu[name] = _IMU_SIGNS[name] * raw / _IMU_LSB[name[0]]
    return imu
