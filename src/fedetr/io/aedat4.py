"""AEDAT4 (iniVation DV) files through dv-processing: frames with exposures, events, IMU.

Before dv-processing sees a file, :func:`check_container` walks its packets and checks every LZ4
frame (header checksum, block bounds, match offsets): dv-processing 2.0 spins forever, holding
the GIL, on a corrupt LZ4 block, so a damaged file would hang instead of failing. The check reads
the compressed bytes once and costs a few percent of the read.

Triggers and any other stream are ignored. A frame's exposure runs from the frame's timestamp
(dv-processing: "start of exposure") for its ``exposure`` duration. Colour frames are converted
to grey (BGR to GRAY, as the FE-DeTr release does).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numba
import numpy as np

from fedetr.atomic import atomic_output
from fedetr.errors import CorruptFileError, FedetrError, InvalidRecordingError
from fedetr.recording import EVENT_DTYPE, IMU_DTYPE, Frames, Recording

_DV_EVENT_DTYPE = np.dtype({"names": ["timestamp", "x", "y", "polarity"], "formats": ["<i8", "<i2", "<i2", "i1"],
                            "offsets": [0, 8, 10, 12], "itemsize": 16})
_WRITE_BLOCK = 1 << 17  # events per writeEvents call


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
def _u32(buf, i):  # pragma: no cover - compiled
    return (np.uint64(buf[i]) | (np.uint64(buf[i + 1]) << np.uint64(8)) | (np.uint64(buf[i + 2]) << np.uint64(16))
            | (np.uint64(buf[i + 3]) << np.uint64(24)))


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
def _lz4_block_ok(buf, ip, iend, capacity, prefix):  # pragma: no cover - compiled
    """Walk one LZ4 block with LZ4_decompress_safe's checks, writing nothing.

    Returns the decoded size, or -1 where the real decoder would fail. ``prefix`` is how much
    earlier output a match may reach back into (linked blocks)."""
    op = 0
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
        if cpy > capacity - 12 or ip + length > iend - 8:
            if ip + length != iend or cpy > capacity:
                return -1
            return cpy  # last sequence: literals only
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
        op = cpy


@numba.njit(cache=True, nogil=True)
def _lz4_frames_ok(buf, ip, end):  # pragma: no cover - compiled
    """Check the LZ4 frame(s) filling ``buf[ip:end]``: 0 if decodable, else an error code."""
    if ip >= end:
        return 1
    while ip < end:
        if end - ip < 7:
            return 2
        magic = _u32(buf, ip)
        if (magic & np.uint64(0xFFFFFFF0)) == np.uint64(0x184D2A50):  # skippable frame
            ip += 8 + np.int64(_u32(buf, ip + 4))
            if ip > end:
                return 3
            continue
        if magic != np.uint64(0x184D2204):
            return 4
        flg = buf[ip + 4]
        bd = buf[ip + 5]
        if (flg >> 6) != 1 or (flg & 0x02) or (bd & 0x8F) or ((bd >> 4) & 7) < 4:
            return 5
        max_block = np.int64(1) << (8 + 2 * ((bd >> 4) & 7))
        desc = 2 + (8 if flg & 0x08 else 0) + (4 if flg & 0x01 else 0)
        if ip + 4 + desc + 1 > end:
            return 6
        hc = (_xxh32_small(buf, ip + 4, desc) >> np.uint64(8)) & np.uint64(0xFF)
        if hc != np.uint64(buf[ip + 4 + desc]):
            return 7
        ip += 4 + desc + 1
        linked = (flg & 0x20) == 0
        total = 0
        while True:
            if ip + 4 > end:
                return 8
            bs = np.int64(_u32(buf, ip))
            ip += 4
            if bs == 0:
                break
            raw = bs & 0x80000000
            bs &= 0x7FFFFFFF
            if bs > max_block or ip + bs > end:
                return 9
            if raw:
                out = bs
            else:
                out = _lz4_block_ok(buf, ip, ip + bs, max_block, min(total, 65536) if linked else 0)
                if out < 0:
                    return 10
            total += out
            ip += bs + (4 if flg & 0x10 else 0)
        if flg & 0x04:
            ip += 4
        if ip > end:
            return 11
    return 0


def _flatbuffer_fields(buf: bytes, root_base: int) -> tuple[int, list[int]]:
    """Root table position and its vtable's field offsets (0 = absent)."""
    root = root_base + struct.unpack_from("<I", buf, root_base)[0]
    vt = root - struct.unpack_from("<i", buf, root)[0]
    vsize = struct.unpack_from("<H", buf, vt)[0]
    return root, [struct.unpack_from("<H", buf, vt + 4 + 2 * i)[0] for i in range((vsize - 4) // 2)]


def check_container(path: str | Path) -> None:
    """Check an AEDAT4 file's packet structure and LZ4 frames before dv-processing decodes it.

    Raises :class:`CorruptFileError` (naming the file, the packet and its byte offset) for a
    truncated file, a packet running past the end, or an undecodable LZ4 frame. ZSTD files get
    only the structural checks.
    """
    path = Path(path)
    buf = np.fromfile(path, dtype=np.uint8)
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
    except struct.error:
        raise CorruptFileError("the AEDAT4 header cannot be decoded", path) from None
    if compression not in _COMPRESSION_NAMES:
        raise CorruptFileError(f"unknown AEDAT4 compression {compression}", path)
    lz4 = compression in (1, 2)
    end = table if table > 0 else n
    if end > n:
        raise CorruptFileError(f"the packet index is at byte {table} but the file has {n} bytes (truncated)", path)
    pos = hstart + hsize
    k = 0
    while pos < end:
        if pos + 8 > end:
            raise CorruptFileError(f"packet {k} at byte {pos} is cut short (truncated)", path)
        stream, size = struct.unpack_from("<ii", data, pos)
        if size <= 0 or pos + 8 + size > end:
            raise CorruptFileError(f"packet {k} at byte {pos} (stream {stream}) claims {size} bytes, beyond "
                                   f"{'the packet index' if table > 0 else 'the end of the file'} "
                                   f"(truncated or corrupt)", path)
        if lz4:
            code = _lz4_frames_ok(buf, pos + 8, pos + 8 + size)
            if code:
                raise CorruptFileError(f"packet {k} at byte {pos} (stream {stream}) has a corrupt LZ4 frame "
                                       f"(check {code})", path)
        pos += 8 + size
        k += 1
    if lz4 and table > 0 and _lz4_frames_ok(buf, table, n):
        raise CorruptFileError(f"the packet index at byte {table} is corrupt", path)


def _dv_message(exc: Exception) -> str:
    """dv-processing's exception text without its C++ location and stack trace: one line."""
    text = str(exc)
    if "Error info:" in text:
        text = text.split("Error info:", 1)[1]
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("Stacktrace")]
    msg = lines[0] if lines else type(exc).__name__
    return msg.replace("EndOfFile: ", "")


def read_aedat4(path: str | Path) -> Recording:
    """Read events, frames and IMU of a single-camera AEDAT4 file."""
    dv = _dv()
    path = Path(path)
    check_container(path)
    try:
        rec = dv.io.MonoCameraRecording(str(path))
    except RuntimeError as exc:
        raise CorruptFileError(f"dv-processing cannot open this AEDAT4 file: {_dv_message(exc)}", path) from None
    try:
        return _read_open(dv, rec, path)
    except (RuntimeError, ValueError) as exc:
        if isinstance(exc, FedetrError):
            raise
        raise CorruptFileError(f"AEDAT4 data cannot be decoded (truncated or corrupt?): {_dv_message(exc)}",
                               path) from None


def _read_open(dv, rec, path: Path) -> Recording:
    has_events = rec.isEventStreamAvailable()
    has_frames = rec.isFrameStreamAvailable()
    if has_events:
        res = rec.getEventResolution()
    elif has_frames:
        res = rec.getFrameResolution()
    else:
        raise InvalidRecordingError(f"the AEDAT4 file has no event or frame stream (streams: "
                                    f"{rec.getStreamNames()})", path)
    if res is None:
        raise CorruptFileError("the AEDAT4 file does not declare its sensor resolution", path)
    width, height = int(res[0]), int(res[1])
    if has_events and has_frames:
        fres = rec.getFrameResolution()
        if fres is not None and tuple(fres) != (width, height):
            raise InvalidRecordingError(f"frames are {fres[0]}x{fres[1]} but events {width}x{height}", path)

    batches = []
    if has_events:
        while True:
            b = rec.getNextEventBatch()
            if b is None:
                break
            if b.size():
                batches.append(b.numpy())
    events = _events_to_ours(batches)

    frames = None
    if has_frames:
        images, starts, ends = [], [], []
        while True:
            f = rec.getNextFrame()
            if f is None:
                break
            img = f.image
            if img.ndim == 3:
                if img.shape[2] == 1:
                    img = img[:, :, 0]
                else:
                    import cv2

                    code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
                    img = cv2.cvtColor(img, code)
            if img.shape != (height, width):
                raise InvalidRecordingError(f"frame {len(images)} is {img.shape[1]}x{img.shape[0]}, "
                                            f"expected {width}x{height}", path)
            exp = f.exposure
            exp_us = int(round(exp.total_seconds() * 1e6)) if hasattr(exp, "total_seconds") else int(exp)
            images.append(img)
            starts.append(int(f.timestamp))
            ends.append(int(f.timestamp) + exp_us)
        stack = np.stack(images) if images else np.zeros((0, height, width), np.uint8)
        frames = Frames(stack, np.array(starts, np.int64), np.array(ends, np.int64))

    imu = None
    if rec.isImuStreamAvailable():
        rows = []
        while True:
            batch = rec.getNextImuBatch()
            if batch is None:
                break
            rows.extend((s.timestamp, s.accelerometerX, s.accelerometerY, s.accelerometerZ,
                         s.gyroscopeX, s.gyroscopeY, s.gyroscopeZ) for s in batch)
        imu = np.array(rows, dtype=IMU_DTYPE) if rows else np.zeros(0, IMU_DTYPE)

    meta = {"source": str(path), "format": "aedat4", "camera": rec.getCameraName(),
            "streams": list(rec.getStreamNames())}
    return Recording(events=events, sensor_size=(width, height), frames=frames, imu=imu, metadata=meta)


def _frame_uint8(img: np.ndarray) -> np.ndarray:
    if img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    return np.ascontiguousarray(np.clip(np.rint(img), 0, 255).astype(np.uint8))


def write_aedat4(rec: Recording, path: str | Path) -> Path:
    """Write events, frames and IMU of ``rec`` to an AEDAT4 file (LZ4), atomically.

    Frames are stored as uint8 (float frames are rounded and clipped to 0..255); a frame's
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
            for lo in range(0, len(ev), _WRITE_BLOCK):
                block = ev[lo:lo + _WRITE_BLOCK]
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
