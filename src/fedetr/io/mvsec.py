"""MVSEC data files (Zhu et al., RA-L 2018: the Multi Vehicle Stereo Event Camera dataset). Read only.

A ``*_data.hdf5`` file holds, per DAVIS 346 camera (``/davis/left``, ``/davis/right``):

* ``events``: ``[N, 4]`` float64 rows ``x, y, t, p`` (pixels, seconds on the ROS clock, polarity
  -1/+1 or 0/1), sorted by time;
* ``image_raw``: ``[M, H, W]`` uint8 grey frames and ``image_raw_ts``: ``[M]`` seconds.

Everything else (IMU, ``image_raw_event_inds``, the VI-Sensor, lidar, ground-truth files) is
ignored. Times become whole microseconds (rounded; float64 seconds near 1.5e9 s resolve 0.24 µs).
Frames carry one timestamp and no exposure: both exposure bounds are set to it. The sensor size
is the frames' size, else the events' extent. A time-range read of a file with frames bisects the
event rows and reads only the range and its frames; without frames the size needs every event, so
the file is read whole, then cut.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from fedetr.errors import CorruptFileError, FedetrError
from fedetr.io.dsec import first_at_or_after
from fedetr.io.ec import events_extent
from fedetr.io.hdf5 import probe_hdf5, read_hdf5_file
from fedetr.recording import (Frames, Recording, earliest_time_us, frames_in_order, make_events, offset_range,
                              time_slice)

CAMERAS = ("left", "right")


def _events_dataset(f: h5py.File, camera: str) -> h5py.Dataset | None:
    ds = f.get(f"davis/{camera}/events")
    return ds if isinstance(ds, h5py.Dataset) else None


def is_mvsec(path: str | Path) -> bool:
    """Whether ``path`` is an HDF5 file with MVSEC's ``/davis/<camera>/events`` rows."""
    return probe_hdf5(path, lambda f: any(_events_dataset(f, camera) is not None for camera in CAMERAS))


class _MicrosecondTimes:
    """The time column of MVSEC event rows as int64 µs, indexable like a 1-D dataset."""

    def __init__(self, rows: h5py.Dataset):
        self.rows = rows

    def __getitem__(self, key):
        return _to_us(self.rows[key, 2])


def _to_us(seconds) -> np.ndarray:
    return np.rint(np.asarray(seconds, np.float64) * 1e6).astype(np.int64)


def read_mvsec(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
               relative: bool = False, camera: str | None = None) -> Recording:
    """Read one camera of an MVSEC data file, optionally only ``[t_start_us, t_end_us)``.

    Args:
        path: an MVSEC ``*_data.hdf5`` file.
        t_start_us, t_end_us: time range (µs on the file's clock, or from its first time stamp
            with ``relative``; None: unbounded); frames are kept when their timestamp lies inside.
        camera: ``"left"`` or ``"right"``; default the left one if the file has it.
    """
    path = Path(path)

    def read(f):
        names = [c for c in CAMERAS if _events_dataset(f, c) is not None]
        cam = camera or (names[0] if names else None)
        if cam not in names:
            raise FedetrError(f"no MVSEC camera {cam!r} in the file (cameras: {', '.join(names) or 'none'})", path)
        rows = _events_dataset(f, cam)
        if rows.ndim != 2 or rows.shape[1] != 4:
            raise CorruptFileError(f"{rows.name} has shape {rows.shape}, expected [N, 4] rows of x, y, t, p", path)
        group = f[f"davis/{cam}"]
        frame_times = images = None
        if "image_raw" in group:
            images, stamps = group["image_raw"], group.get("image_raw_ts")
            if stamps is None or images.ndim != 3 or len(stamps) != images.shape[0]:
                raise CorruptFileError(f"{images.name} needs [M, H, W] images and as many image_raw_ts", path)
            if images.dtype != np.uint8:
                raise CorruptFileError(f"{images.name} has dtype {images.dtype}, expected uint8 grey images", path)
            frame_times = _to_us(stamps[()])
        n = rows.shape[0]
        if images is None:  # the sensor size then needs every event: read all, cut afterwards
            return rows[()], None, None, cam, False
        times = _MicrosecondTimes(rows)
        lo, hi = t_start_us, t_end_us
        if relative and (lo is not None or hi is not None):
            base = earliest_time_us((times[0] if n else None,
                                     frame_times[0] if len(frame_times) else None), path)
            lo, hi = offset_range(base, lo, hi)
        i0 = 0 if lo is None else first_at_or_after(times, int(lo), 0, n)
        i1 = n if hi is None else max(i0, first_at_or_after(times, int(hi), i0, n))
        sel = time_slice(frame_times, lo, hi)
        frames = Frames(images[sel], frame_times[sel], frame_times[sel].copy())
        return rows[i0:i1], frames, (images.shape[2], images.shape[1]), cam, True

    block, frames, size, cam, ranged = read_hdf5_file(path, read, "MVSEC")
    x, y, p = block[:, 0], block[:, 1], block[:, 3]
    if len(block) and not (np.all(x == np.round(x)) and np.all(y == np.round(y)) and x.min() >= 0 and y.min() >= 0
                           and np.all(np.isin(p, (-1, 0, 1)))):
        raise CorruptFileError("event rows must hold whole non-negative pixel coordinates and polarity "
                               "-1/+1 or 0/1", path)
    events = make_events(_to_us(block[:, 2]), x.astype(np.uint16), y.astype(np.uint16), p > 0)
    size_from = "frames"
    if size is None:
        if not len(events):
            raise CorruptFileError("no events and no images to tell the sensor size", path)
        size, size_from = events_extent(events), "events"
    meta = {"source": str(path), "format": "mvsec", "camera": f"davis/{cam}", "sensor_size_from": size_from}
    if frames is not None:
        frames, frame_repair = frames_in_order(frames, path)
        if frame_repair:
            meta["frame_repair"] = frame_repair
    rec = Recording(events=events, sensor_size=size, frames=frames, metadata=meta)
    return rec if ranged else rec.cut(t_start_us, t_end_us, relative=relative)
