"""AEDAT 3.x files (iniVation's cAER and early DV: DVS128, DAVIS, DVXplorer): polarity events,
frames, IMU samples.

Layout (iniVation's AEDAT 3.1 description, libcaer's event structs): ``#`` header lines from
``#!AER-DAT3.1`` to ``#!END-HEADER``, then packets, each a 28-byte little-endian header (int16
event type, int16 source, int32 event size, int32 time-stamp offset, int32 time-stamp overflow,
int32 capacity, int32 number, int32 valid) and ``capacity * size`` bytes of events. Every event
starts with a uint32 whose bit 0 marks it valid (invalid events are dropped), and its int32 time
stamps (µs) have 31 bits, above which the packet's overflow counter goes:
``t = overflow << 31 | timestamp``.

* A polarity event (type 1) is that uint32 (bit 1 polarity, bits 2-16 y, bits 17-31 x) and a time stamp.
* A frame event (type 2): the uint32 (bits 1-3 colour channels, bits 4-6 colour filter, bits 7-13
  region of interest), the int32 start and end of frame and of exposure, lengths x and y, positions
  x and y, then ``channels * lengths`` uint16 pixels (16-bit normalised), row by row from the top
  (AEDAT 3.0, libcaer 1, counted rows from the bottom: flipped). Frames of region 0 covering the
  whole sensor are kept (RGB / RGBA ones converted to grey as OpenCV does; a colour DAVIS's
  one-channel raw Bayer mosaic, told by the colour filter, demosaiced to grey,
  :func:`fedetr.recording.mosaic_to_grey`), as uint8 (the top 8 bits), with their exposure; others
  (and frames of other channel counts) are counted in ``metadata["frames_left_out"]``.
* An IMU6 event (type 3): the uint32, a time stamp, accelerometer x, y, z (g), gyroscope x, y, z
  (°/s) and temperature as float32.

Other packets (special events, ...) are skipped and counted in ``metadata["skipped_packets"]``.
The sensor size comes from the camera named in the header's ``#Source`` line (DVS128 128x128,
DAVIS240 240x180, DAVIS346 346x260, DVXplorer 640x480, DVXplorer Lite 320x240), else the frames',
else the events' extent. The file is memory-mapped and its packet headers walked once
(:class:`Aedat3RangeReader`): a range read decodes only the packets that reach into it. AEDAT 1.0 /
2.0 (jAER) files are read by :mod:`fedetr.io.aedat2`.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.recording import (FRAME_REACH_US, HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us, frames_in_order,
                              make_events, mosaic_to_grey, offset_range, ordered_start_us, time_ordered, time_slice,
                              widened_range)

POLARITY_EVENT, FRAME_EVENT, IMU6_EVENT = 1, 2, 3
"""The event types of polarity, frame and IMU6 packets."""
_FRAME_HEAD = np.dtype([("info", "<u4"), ("start_frame", "<i4"), ("end_frame", "<i4"), ("start_exposure", "<i4"),
                        ("end_exposure", "<i4"), ("width", "<i4"), ("height", "<i4"), ("x", "<i4"), ("y", "<i4")])
_IMU6 = np.dtype([("info", "<u4"), ("t", "<i4"), ("ax", "<f4"), ("ay", "<f4"), ("az", "<f4"), ("gx", "<f4"),
                  ("gy", "<f4"), ("gz", "<f4"), ("temperature", "<f4")])
_PACKET_HEADER = np.dtype([("type", "<i2"), ("source", "<i2"), ("size", "<i4"), ("ts_offset", "<i4"),
                           ("ts_overflow", "<i4"), ("capacity", "<i4"), ("number", "<i4"), ("valid", "<i4")])
_CAMERA_SIZES = (("dvxplorer lite", (320, 240)), ("dvxplorer_lite", (320, 240)), ("dvxplorer", (640, 480)),
                 ("davis346", (346, 260)), ("davis240", (240, 180)), ("dvs128", (128, 128)))
"""Camera name (lower case, as the header's ``#Source`` line has it) → sensor (width, height)."""
_END = b"#!END-HEADER\r\n"


def read_aedat3(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False) -> Recording:
    """Read the polarity events, frames and IMU samples of an AEDAT 3.x file (see the module
    docstring), optionally only ``[t_start_us, t_end_us)`` (µs; from the recording's first time
    stamp with ``relative``; None: unbounded)."""
    reader = Aedat3RangeReader(path)
    if relative:
        t_start_us, t_end_us = offset_range(reader.first_time_us(), t_start_us or 0, t_end_us)
    return reader(t_start_us, t_end_us)


class Aedat3RangeReader:
    """Range reads of one AEDAT 3.x file, memory-mapped: opening it walks and checks the packet
    headers once (each packet's kind, place and span of time stamps; the sensor size where the
    header names no known camera); ``reader(t_start_us, t_end_us)`` (µs, None: unbounded) then
    decodes only the packets that reach into the range (frame packets from
    :data:`~fedetr.recording.FRAME_REACH_US` before it: a frame's time stamp is its start)."""

    def __init__(self, path: str | Path):
        self.path = path = Path(path)
        try:
            self.data = data = np.memmap(path, np.uint8, mode="r")
        except ValueError:  # an empty file
            raise CorruptFileError("the file is empty", path) from None
        header, start = _header(data, path)
        self.bottom_up = _version(data) < (3, 1)
        # per packet read: kind, first event's byte, event size, number, overflow, first and last time stamp (µs)
        self.packets: list[tuple[int, int, int, int, int, int, int]] = []
        skipped, pos = 0, start
        while pos < len(data):
            if pos + _PACKET_HEADER.itemsize > len(data):
                raise CorruptFileError(f"a packet header at byte {pos} is cut short (truncated file?)", path)
            head = data[pos:pos + _PACKET_HEADER.itemsize].view(_PACKET_HEADER)[0]
            event_bytes, capacity, number = int(head["size"]), int(head["capacity"]), int(head["number"])
            body = pos + _PACKET_HEADER.itemsize
            end = body + event_bytes * capacity
            if event_bytes <= 0 or capacity < 0 or not 0 <= number <= capacity:
                raise CorruptFileError(f"the packet at byte {pos} has event size {event_bytes}, capacity {capacity} "
                                       f"and number {number}", path)
            if end > len(data):
                raise CorruptFileError(f"the packet at byte {pos} runs past the end of the file (truncated?)", path)
            kind, overflow = int(head["type"]), int(head["ts_overflow"]) << 31
            if kind in _EXPECTED:
                expected, name = _EXPECTED[kind]
                fits = event_bytes >= expected if kind == FRAME_EVENT else event_bytes == expected
                if not fits or head["ts_offset"] != 4:
                    raise CorruptFileError(f"{name} events of {event_bytes} bytes with the time stamp at byte "
                                           f"{int(head['ts_offset'])} in the packet at byte {pos} (expected "
                                           f"{'at least ' if kind == FRAME_EVENT else ''}{expected} and 4)", path)
                info, stamp = (np.ndarray((number,), fmt, data, body + at, (event_bytes,)) for fmt, at in
                               (("<u4", 0), ("<i4", 4)))
                stamps = overflow | (stamp[(info & 1).astype(bool)].astype(np.int64) & 0x7FFFFFFF)
                if len(stamps):
                    self.packets.append((kind, body, event_bytes, number, overflow, int(stamps.min()),
                                         int(stamps.max())))
            else:
                skipped += 1
            pos = end
        camera = header.get("source") or None
        size = _camera_size(camera or "")
        size_from = "camera" if size else None
        if size is None:
            whole = next((f[2].shape[1::-1] for f in self._decoded(FRAME_EVENT) if f[3] == 0 and f[4] == (0, 0)),
                         None)
            size, size_from = (whole, "frames") if whole else (self._extent(), "events")
        if size is None:
            raise CorruptFileError("no polarity events or frames, and no camera of a known size in the header", path)
        self.size = size
        self.metadata = {"source": str(path), "format": "aedat3", "camera": camera, "sensor_size_from": size_from,
                         "skipped_packets": skipped}
        self._first_time_us: int | None = None

    def _decoded(self, kind: int, packets=None):
        """The decoded events of each valid packet of ``kind`` (of ``packets``, default all)."""
        for k, body, event_bytes, number, overflow, _, _ in self.packets if packets is None else packets:
            if k != kind:
                continue
            events = self.data[body:body + event_bytes * number]
            if kind == POLARITY_EVENT:
                yield _polarity_events(events, overflow)
            elif kind == FRAME_EVENT:
                yield from _frame_events(events, event_bytes, number, overflow, body - _PACKET_HEADER.itemsize,
                                         self.path)
            else:
                yield _imu6_events(events, overflow)

    def _extent(self) -> tuple[int, int] | None:
        """The smallest sensor holding every polarity event (None without events)."""
        extent = None
        for t, x, y, _ in self._decoded(POLARITY_EVENT):
            if len(t):
                extent = (max(extent[0] if extent else 0, int(x.max()) + 1),
                          max(extent[1] if extent else 0, int(y.max()) + 1))
        return extent

    def first_time_us(self) -> int:
        """The recording's first time stamp (µs): the earliest of its first events' (as
        :func:`~fedetr.recording.ordered_start_us` judges them), IMU samples' and kept frames'."""
        if self._first_time_us is None:
            head, count = [], 0
            for t, *_ in self._decoded(POLARITY_EVENT):
                head.append(t)
                count += len(t)
                if count >= HEAD_EVENTS:
                    break
            frames = (self._kept([f])[0] for f in self._decoded(FRAME_EVENT))
            first_frame = next((kept.exposure_start_us[0] for kept in frames if kept is not None), None)
            imu = [p[5] for p in self.packets if p[0] == IMU6_EVENT]
            self._first_time_us = earliest_time_us(
                [ordered_start_us(np.concatenate(head)[:HEAD_EVENTS]) if head else None, first_frame,
                 min(imu, default=None)], self.path)
        return self._first_time_us

    def _kept(self, frames: list[tuple]) -> tuple[Frames | None, int, dict]:
        """:func:`_whole_frames` of decoded ``frames`` for this file."""
        return _whole_frames(frames, self.size, bottom_up=self.bottom_up, source=self.path)

    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        lo, hi = widened_range(t_start_us, t_end_us)

        def reaches(packet) -> bool:
            kind, first, last = packet[0], packet[5], packet[6]
            start = lo if lo is None or kind != FRAME_EVENT else lo - FRAME_REACH_US
            return (start is None or last >= start) and (hi is None or first < hi)

        packets = [p for p in self.packets if reaches(p)]
        parts = list(self._decoded(POLARITY_EVENT, packets))
        t, x, y, p = np.concatenate(parts, axis=1) if parts else np.zeros((4, 0), np.int64)
        events, repair = time_ordered(make_events(t, x, y, p), self.path, t_start_us, t_end_us)
        frames, left_out, frame_repair = self._kept(list(self._decoded(FRAME_EVENT, packets)))
        if frames is not None:
            frames = frames.take(time_slice(frames.exposure_end_us, t_start_us, t_end_us))
            frames = frames if len(frames.images) else None
        imu = list(self._decoded(IMU6_EVENT, packets))
        samples = np.concatenate(imu) if imu else None
        if samples is not None:
            samples = samples[np.argsort(samples["t"], kind="stable")]
            samples = samples[time_slice(samples["t"], t_start_us, t_end_us)]
        meta = dict(self.metadata, frames_left_out=left_out)
        if repair:
            meta["event_repair"] = repair
        if frame_repair:
            meta["frame_repair"] = frame_repair
        return Recording(events=events, sensor_size=self.size, frames=frames, imu=samples, metadata=meta)


_CHANNEL_COUNTS = (1, 3, 4)
"""libcaer's frame channel layouts: grey, RGB, RGBA (frames of another count are left out)."""
_EXPECTED = {POLARITY_EVENT: (8, "polarity"), FRAME_EVENT: (_FRAME_HEAD.itemsize, "frame"),
             IMU6_EVENT: (_IMU6.itemsize, "IMU6")}
"""Event type → (event size in bytes, the least for frames; name)."""


def _polarity_events(events: np.ndarray, overflow: int) -> np.ndarray:
    """``[4, n]`` int64 ``t, x, y, p`` of the valid polarity events among ``events`` (raw bytes)."""
    words = events.copy().view("<u4").reshape(-1, 2)
    word, stamp = words[:, 0], words[:, 1].astype(np.int64)
    keep = (word & 1).astype(bool)
    return np.stack([overflow | (stamp[keep] & 0x7FFFFFFF), (word[keep] >> 17) & 0x7FFF, (word[keep] >> 2) & 0x7FFF,
                     (word[keep] >> 1) & 1])


def _frame_events(events, event_bytes, number, overflow, pos, path) -> list[tuple]:
    """``[(start of exposure µs, end of exposure µs, pixels [H, W, C] uint16, region, (x, y), colour filter)]``
    of the valid frame events of a packet at byte ``pos``."""
    out = []
    for k in range(number):
        raw = events[k * event_bytes:(k + 1) * event_bytes]
        head = raw[:_FRAME_HEAD.itemsize].view(_FRAME_HEAD)[0]
        info = int(head["info"])
        if not info & 1:
            continue
        channels, width, height = (info >> 1) & 7, int(head["width"]), int(head["height"])
        count = channels * width * height
        if channels < 1 or width < 1 or height < 1 or _FRAME_HEAD.itemsize + 2 * count > event_bytes:
            raise CorruptFileError(f"frame {k} of the packet at byte {pos} has {channels} channels of "
                                   f"{width}x{height} pixels, more than its {event_bytes} bytes hold", path)
        pixels = raw[_FRAME_HEAD.itemsize:_FRAME_HEAD.itemsize + 2 * count].copy().view("<u2")
        out.append((overflow | (int(head["start_exposure"]) & 0x7FFFFFFF),
                    overflow | (int(head["end_exposure"]) & 0x7FFFFFFF),
                    pixels.reshape(height, width, channels), (info >> 7) & 0x7F, (int(head["x"]), int(head["y"])),
                    (info >> 4) & 7))
    return out


def _whole_frames(frames: list[tuple], size: tuple[int, int], bottom_up: bool,
                  source=None) -> tuple[Frames | None, int, dict]:
    """``(Frames, frames left out, repair)``: frames of region 0 covering the ``size`` sensor, uint8
    grey, in order of exposure end, one per end (:func:`~fedetr.recording.frames_in_order`, whose
    ``repair`` it returns); AEDAT 3.0's bottom-up rows flipped."""
    keep = [f for f in frames if f[3] == 0 and f[4] == (0, 0) and f[2].shape[:2] == (size[1], size[0])
            and f[2].shape[2] in _CHANNEL_COUNTS and f[1] >= f[0]]
    if not keep:
        return None, len(frames), {}
    images = np.stack([_grey(f[2], f[5]) for f in keep]) >> 8
    images = images.astype(np.uint8)
    if bottom_up:
        images = images[:, ::-1].copy()
    ordered, repair = frames_in_order(Frames(images, np.array([f[0] for f in keep], np.int64),
                                             np.array([f[1] for f in keep], np.int64)), source)
    return ordered, len(frames) - len(keep), repair


_MOSAICS = {1: "RGGB", 2: "GRBG", 3: "GBRG", 4: "BGGR", 5: None, 6: None, 7: None}
"""libcaer's colour filter codes (RGBG, GRGB, GBGR, BGRG, as libcaer's own OpenCV demosaic reads them;
5-7 hold white pixels: no OpenCV demosaic) → :func:`~fedetr.recording.mosaic_to_grey`'s pattern."""


def _grey(pixels: np.ndarray, colour_filter: int) -> np.ndarray:
    """``[H, W]`` uint16 grey levels of a frame's ``[H, W, C]`` uint16 pixels: libcaer's RGB or RGBA
    channels converted as OpenCV converts them (as the AEDAT4 reader converts DV's colour frames),
    a one-channel mosaic of a colour filter (``colour_filter`` 1-7) demosaiced."""
    if pixels.shape[2] == 1:
        return pixels[..., 0] if colour_filter == 0 else mosaic_to_grey(pixels[..., 0], _MOSAICS[colour_filter])
    code = cv2.COLOR_RGB2GRAY if pixels.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
    return cv2.cvtColor(np.ascontiguousarray(pixels), code)


def _imu6_events(events: np.ndarray, overflow: int) -> np.ndarray:
    """:data:`IMU_DTYPE` samples of the valid IMU6 events among ``events`` (raw bytes)."""
    table = events.copy().view(_IMU6)
    table = table[(table["info"] & 1).astype(bool)]
    out = np.empty(len(table), IMU_DTYPE)
    out["t"] = overflow | (table["t"].astype(np.int64) & 0x7FFFFFFF)
    for name in ("ax", "ay", "az", "gx", "gy", "gz"):
        out[name] = table[name]
    return out


def _version(data: np.ndarray) -> tuple[int, int]:
    """``(major, minor)`` of the ``#!AER-DAT3.x`` line (``(3, 1)`` when unreadable)."""
    m = re.match(rb"#!AER-DAT(\d+)\.(\d+)", data[:32].tobytes())
    return (int(m.group(1)), int(m.group(2))) if m else (3, 1)


def _header(data: np.ndarray, path: Path) -> tuple[dict[str, str], int]:
    """``({key: value}, index of the first packet)`` of the ``#`` header lines (keys lower case;
    ``#Source 1: DAVIS346`` gives ``source``)."""
    raw = data[:1 << 20].tobytes()
    if not raw.startswith(b"#!AER-DAT3"):
        raise UnknownFormatError("not an AEDAT 3 file (no #!AER-DAT3 line)", path)
    end = raw.find(_END)
    if end < 0:
        raise CorruptFileError("no #!END-HEADER line (truncated header?)", path)
    header = {}
    for line in raw[:end].decode("latin-1").splitlines():
        m = re.match(r"#\s*([^:]+?)(?:\s+\d+)?\s*:\s*(.*)", line)
        if m:
            header.setdefault(m.group(1).strip().lower(), m.group(2).strip())
    return header, end + len(_END)


def _camera_size(name: str) -> tuple[int, int] | None:
    key = name.lower()
    return next((size for camera, size in _CAMERA_SIZES if camera in key), None)
