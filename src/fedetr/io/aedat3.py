"""AEDAT 3.1 files (iniVation's cAER and early DV: DVS128, DAVIS, DVXplorer): polarity events.

Layout (iniVation's AEDAT 3.1 description): ``#`` header lines from ``#!AER-DAT3.1`` to
``#!END-HEADER``, then packets, each a 28-byte little-endian header (int16 event type, int16
source, int32 event size, int32 time-stamp offset, int32 time-stamp overflow, int32 capacity,
int32 number, int32 valid) and ``capacity * size`` bytes of events. A polarity event (type 1) is
a uint32 (bit 0 valid, bit 1 polarity, bits 2-16 y, bits 17-31 x) and an int32 time stamp (µs),
31 bits, above which the packet's overflow counter goes: ``t = overflow << 31 | timestamp``.

Only polarity events are read: frame, IMU and other packets are skipped and counted in
``metadata["skipped_packets"]`` (their layouts could not be checked against a recorded file
here). Invalid events (bit 0 clear) are dropped. The sensor size comes from the camera named
in the header's ``#Source`` line (DVS128 128x128, DAVIS240 240x180, DAVIS346 346x260, DVXplorer
640x480, DVXplorer Lite 320x240), else the events' extent. The file is read whole, then cut to
the range asked for. AEDAT 1.0 / 2.0 (jAER) files are read by :mod:`fedetr.io.aedat2`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.io.ec import events_extent
from fedetr.recording import Recording, make_events, time_ordered

POLARITY_EVENT = 1
"""The event type of polarity packets."""
_PACKET_HEADER = np.dtype([("type", "<i2"), ("source", "<i2"), ("size", "<i4"), ("ts_offset", "<i4"),
                           ("ts_overflow", "<i4"), ("capacity", "<i4"), ("number", "<i4"), ("valid", "<i4")])
_CAMERA_SIZES = (("dvxplorer lite", (320, 240)), ("dvxplorer_lite", (320, 240)), ("dvxplorer", (640, 480)),
                 ("davis346", (346, 260)), ("davis240", (240, 180)), ("dvs128", (128, 128)))
"""Camera name (lower case, as the header's ``#Source`` line has it) → sensor (width, height)."""
_END = b"#!END-HEADER\r\n"


def read_aedat3(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False) -> Recording:
    """Read the polarity events of an AEDAT 3.1 file (see the module docstring), optionally only
    ``[t_start_us, t_end_us)`` (µs; from the first event with ``relative``; None: unbounded)."""
    path = Path(path)
    data = np.fromfile(path, np.uint8)
    header, start = _header(data, path)
    parts, skipped, pos = [], 0, start
    while pos < len(data):
        if pos + _PACKET_HEADER.itemsize > len(data):
            raise CorruptFileError(f"a packet header at byte {pos} is cut short (truncated file?)", path)
        head = data[pos:pos + _PACKET_HEADER.itemsize].view(_PACKET_HEADER)[0]
        event_bytes, capacity, number = int(head["size"]), int(head["capacity"]), int(head["number"])
        body = pos + _PACKET_HEADER.itemsize
        end = body + event_bytes * capacity
        if event_bytes <= 0 or capacity < 0 or not 0 <= number <= capacity:
            raise CorruptFileError(f"the packet at byte {pos} has event size {event_bytes}, capacity {capacity} and "
                                   f"number {number}", path)
        if end > len(data):
            raise CorruptFileError(f"the packet at byte {pos} runs past the end of the file (truncated?)", path)
        if head["type"] == POLARITY_EVENT:
            if event_bytes != 8 or head["ts_offset"] != 4:
                raise CorruptFileError(f"polarity events of {event_bytes} bytes with the time stamp at byte "
                                       f"{int(head['ts_offset'])} in the packet at byte {pos} (expected 8 and 4)", path)
            words = data[body:body + 8 * number].copy().view("<u4").reshape(number, 2)
            word, stamp = words[:, 0], words[:, 1].astype(np.int64)
            keep = (word & 1).astype(bool)
            parts.append(np.stack([(int(head["ts_overflow"]) << 31) | (stamp[keep] & 0x7FFFFFFF),
                                   (word[keep] >> 17) & 0x7FFF, (word[keep] >> 2) & 0x7FFF,
                                   (word[keep] >> 1) & 1]))
        else:
            skipped += 1
        pos = end
    t, x, y, p = np.concatenate(parts, axis=1) if parts else np.zeros((4, 0), np.int64)
    events, repair = time_ordered(make_events(t, x, y, p), path)
    size = _camera_size(header.get("source", ""))
    if size is None and not len(events):
        raise CorruptFileError("no polarity events and no camera of a known size in the header", path)
    meta = {"source": str(path), "format": "aedat3", "camera": header.get("source") or None,
            "sensor_size_from": "camera" if size else "events", "skipped_packets": skipped}
    if repair:
        meta["event_repair"] = repair
    rec = Recording(events=events, sensor_size=size or events_extent(events), metadata=meta)
    return rec.cut(t_start_us, t_end_us, relative=relative)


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
