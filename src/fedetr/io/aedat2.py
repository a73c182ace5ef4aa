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
* **DAVIS**: bit 31 clear is a DVS word (bit 10 set: an external-input event, skipped; else
  polarity bit 11, 1 is ON, x bits 12-21, y bits 22-30); bit 31 set with bits 10-11 both set is
  one of the seven words of an IMU sample (type code bits 28-30: accelerometer x, y, z,
  temperature, gyroscope x, y, z; an int16 at bits 12-27); else an APS sample (ADC value bits
  0-9, read bits 10-11: 0 reset, 1 signal, x bits 12-21, y bits 22-30).

jAER's origin is the bottom-left pixel and its DVS x addresses run right to left, so events are
``(W-1-x, H-1-y)`` of their address fields here (top-left origin, as every fedetr recording), APS
samples ``(x, H-1-y)`` (their x runs left to right). A frame is the samples from a reset read of the
first pixel read out (address ``(W-1, H-1)``) to the next; its grey level is libcaer's correlated
double sampling, ``reset - signal`` clipped to 0..1023 (1023 where the reset read is below 384 or the
signal read is 0: a saturated pixel), scaled to 0..255. Its exposure ends at the first signal read;
it starts at the last pixel's reset read (global shutter: every reset read comes before the first
signal read) or at the first one (rolling shutter). Frames missing a pixel's reset or signal read
(the recording's first and last, a region of interest), or whose exposure would not end after the
previous frame's, are left out and counted in ``metadata["frames_left_out"]``. IMU samples are
scaled by jAER's defaults (the full scale is not in the file): 8192 LSB/g, 65.5 LSB/(°/s), with
jAER's camera-frame signs (``ax``, ``gx``, ``gz`` negated), as DV writes them into AEDAT4.

The sensor size comes from the ``AEChip`` class name (DAVIS240 / SBret10 240x180, DAVIS346
346x260, DAVIS640 640x480, DAVIS208 208x192, DAVIS128 and DVS128 128x128). Without a known name
(v2e writes none) the layout is DVS128 when every address is below 2^15 and DAVIS otherwise, the
size the smallest DAVIS sensor holding every address (240x180, 346x260, 640x480), else their extent;
``metadata["sensor_size_from"]`` says which. The file is read whole, then cut to the range asked for.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.recording import IMU_DTYPE, Frames, Recording, make_events, time_ordered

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


def read_aedat2(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False) -> Recording:
    """Read the events, APS frames and IMU samples of an AEDAT 1.0 / 2.0 file (see the module
    docstring), optionally only ``[t_start_us, t_end_us)`` (µs; from the first time stamp with
    ``relative``; None: unbounded)."""
    path = Path(path)
    data = np.fromfile(path, np.uint8)
    version, chip, start = _header(data, path)
    record = np.dtype([("a", ">u4" if version >= 2 else ">u2"), ("t", ">i4")])
    body = len(data) - start
    if body % record.itemsize:
        raise CorruptFileError(f"the records after the header ({body} bytes) are not a whole number of "
                               f"{record.itemsize}-byte records (truncated file?)", path)
    records = data[start:].view(record)
    if not len(records):
        raise CorruptFileError("no records after the header", path)
    address, stamp = records["a"].astype(np.int64), _unwrapped(records["t"].astype(np.int64))
    size, layout = _camera(chip)
    if layout is None:
        layout = "dvs128" if version < 2 or not np.any(address >> 15) else "davis"
    meta = {"source": str(path), "format": "aedat2", "version": f"{version}.0", "camera": chip or None,
            "sensor_size_from": "camera" if size else "events"}
    if layout == "dvs128":
        size = size or (128, 128)
        t, x, y, p = stamp, 127 - ((address >> 1) & 0x7F), 127 - ((address >> 8) & 0x7F), 1 - (address & 1)
        frames = imu = None
    else:
        dvs = (address >> 31) == 0
        polarity = dvs & ((address & 0x400) == 0)
        aps = ~dvs & ((address & 0xC00) != 0xC00)
        size = size or _davis_size(address[polarity | aps], path)
        w, h = size
        raw_x, raw_y = (address >> 12) & 0x3FF, (address >> 22) & 0x1FF
        t, x, y, p = (stamp[polarity], w - 1 - raw_x[polarity], h - 1 - raw_y[polarity],
                      (address[polarity] >> 11) & 1)
        frames, meta["frames_left_out"] = _frames(stamp[aps], raw_x[aps], raw_y[aps], address[aps], size, path)
        imu = _imu(address, stamp, ~dvs & ~aps)
        meta["external_input_events"] = int(np.count_nonzero(dvs & ~polarity))
    outside = (x < 0) | (x >= size[0]) | (y < 0) | (y >= size[1])
    if np.any(outside):
        first = int(np.argmax(outside))
        raise CorruptFileError(f"{int(np.count_nonzero(outside))} events lie outside the {size[0]}x{size[1]} "
                               f"sensor, the first at ({int(x[first])}, {int(y[first])})", path)
    events, repair = time_ordered(make_events(t, x, y, p), path)
    if repair:
        meta["event_repair"] = repair
    if imu is not None and len(imu) and np.any(np.diff(imu["t"]) < 0):
        imu = imu[np.argsort(imu["t"], kind="stable")]
    rec = Recording(events=events, sensor_size=size, frames=frames, imu=imu, metadata=meta)
    return rec.cut(t_start_us, t_end_us, relative=relative)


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


def _davis_size(address: np.ndarray, path: Path) -> tuple[int, int]:
    """The smallest DAVIS sensor holding the x and y fields of every DVS / APS ``address``, else their extent."""
    if not len(address):
        raise CorruptFileError("no events or APS samples, and no camera of a known size in the header", path)
    extent = int(((address >> 12) & 0x3FF).max()) + 1, int(((address >> 22) & 0x1FF).max()) + 1
    return next((s for s in _DAVIS_SIZES if extent[0] <= s[0] and extent[1] <= s[1]), extent)


def _unwrapped(stamp: np.ndarray) -> np.ndarray:
    """int64 µs of 32-bit time stamps: 2^32 added after each step back of more than 2^31 (a wrap)."""
    steps = np.diff(stamp, prepend=stamp[:1])
    return stamp + (np.cumsum(steps < -(1 << 31)) << 32)


def _frames(t, raw_x, raw_y, address, size, path) -> tuple[Frames | None, int]:
    """``(frames, frames left out)`` of the APS samples (file order; see the module docstring)."""
    w, h = size
    inside = (raw_x < w) & (raw_y < h)
    t, raw_x, raw_y, address = t[inside], raw_x[inside], raw_y[inside], address[inside]
    read, adc = (address >> 10) & 3, address & 0x3FF
    first = (raw_x == w - 1) & (raw_y == h - 1)
    starts = np.flatnonzero((read == 0) & first)
    images, exposure_start, exposure_end, left_out = [], [], [], 0
    for begin, end in zip(starts, np.append(starts[1:], len(t))):
        part = slice(begin, end)
        pixel = (h - 1 - raw_y[part]) * w + raw_x[part]
        resets, signals = read[part] == 0, read[part] == 1
        signal_first = np.flatnonzero(signals & first[part])
        if (not len(signal_first) or np.bincount(pixel[resets], minlength=w * h).min() == 0
                or np.bincount(pixel[signals], minlength=w * h).min() == 0):
            left_out += 1
            continue
        reset_level, signal_level = np.zeros(w * h, np.int64), np.zeros(w * h, np.int64)
        reset_level[pixel[resets]] = adc[part][resets]
        signal_level[pixel[signals]] = adc[part][signals]
        level = np.clip(reset_level - signal_level, 0, _APS_FULL_SCALE)
        level[(reset_level < 384) | (signal_level == 0)] = _APS_FULL_SCALE  # saturated (libcaer's rule)
        times = t[part]
        reset_at = np.flatnonzero(resets)
        global_shutter = reset_at[-1] < np.flatnonzero(signals)[0]
        last_reset = reset_at[np.flatnonzero((raw_x[part][resets] == 0) & (raw_y[part][resets] == 0))]
        opened = times[last_reset[-1]] if global_shutter and len(last_reset) else times[0]
        closed = times[signal_first[0]]
        if closed < opened or (exposure_end and closed <= exposure_end[-1]):
            left_out += 1
            continue
        images.append(np.round(level * (255 / _APS_FULL_SCALE)).astype(np.uint8).reshape(h, w))
        exposure_start.append(opened)
        exposure_end.append(closed)
    if not images:
        return None, left_out
    return Frames(np.stack(images), np.array(exposure_start, np.int64), np.array(exposure_end, np.int64)), left_out


def _imu(address: np.ndarray, stamp: np.ndarray, is_imu: np.ndarray) -> np.ndarray | None:
    """:data:`IMU_DTYPE` samples of the runs of seven consecutive IMU words with type codes 0-6
    (time: the first word's), or None when the file has no IMU word."""
    if not np.any(is_imu):
        return None
    code = np.where(is_imu, (address >> 28) & 7, -1)
    first = np.flatnonzero(code == 0)
    first = first[first + 6 < len(code)]
    whole = np.all([code[first + k] == k for k in range(7)], axis=0) if len(first) else np.zeros(0, bool)
    first = first[whole]
    imu = np.empty(len(first), IMU_DTYPE)
    imu["t"] = stamp[first]
    for name, k in _IMU_CODES.items():
        raw = ((address[first + k] >> 12) & 0xFFFF).astype(np.uint16).view(np.int16).astype(np.float32)
        imu[name] = _IMU_SIGNS[name] * raw / _IMU_LSB[name[0]]
    return imu
