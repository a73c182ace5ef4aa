"""AEDAT4 (iniVation DV) files through dv-processing: frames with exposures, events, IMU.

Triggers and any other stream are ignored. A frame's exposure runs from the frame's timestamp
(dv-processing: "start of exposure") for its ``exposure`` duration. Colour frames are converted
to grey (BGR to GRAY, as the FE-DeTr release does).
"""

from __future__ import annotations

from pathlib import Path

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
