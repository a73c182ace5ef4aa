"""fedetr's own HDF5 recording format (``.h5`` / ``.hdf5``).

Layout (format ``fedetr-recording``, version :data:`FORMAT_VERSION`)::

    /                      attrs: format, format_version, sensor_size [w, h], metadata (JSON)
    /events/t, x, y, p     int64 µs, uint16, uint16, int8 {-1,+1}; chunked, compressed columns
    /events/block_t0       int64: t of every CHUNK-th event (the coarse time index)
    /frames/images         [M, H, W] uint8 or float32, one chunk per frame
    /frames/exposure_start_us, /frames/exposure_end_us   [M] int64
    /imu                   compound IMU_DTYPE table
    /homographies/t_us, /homographies/H                 [K] int64, [K, 3, 3] float64

The files are written in HDF5's 1.8 object format (``libver="v108"``, readable by HDF5 1.8 of 2008
and later), whose object headers carry checksums, with every string a fixed-length UTF-8 value
stored in its attribute or dataset (:func:`create_file`, :func:`utf8_text`), not a variable-length
one in the file's global heap: libhdf5 (2.0, h5py 3.16) spins forever reading a variable-length
string whose heap entry is damaged (about one damaged copy in 300 to 1000 of our files did that:
``benchmarks/damaged_files.py``). Files of earlier fedetr versions (variable-length strings) read
as before.

A time-range read touches only what it returns: the event bounds come from a binary search in
``block_t0`` (one int64 per :data:`EVENT_CHUNK` events) followed by a search inside one chunk of
``t`` per bound, so reading 1 ms of a one-hour file decompresses two or three chunks of ``t``
plus the chunks of the events returned.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

import numpy as np

from fedetr.atomic import atomic_output
from fedetr.errors import CorruptFileError, FedetrError, UnknownFormatError
from fedetr.recording import (EVENT_DTYPE, IMU_DTYPE, Frames, Homographies, Recording, earliest_time_us, offset_range,
                              time_slice)

FORMAT_NAME = "fedetr-recording"
FORMAT_VERSION = 1
EVENT_CHUNK = 1 << 16
"""Events per HDF5 chunk, and the stride of the coarse time index."""
_COMPRESSION = dict(compression="gzip", compression_opts=1, shuffle=True)
_MAX_ATTR_BYTES = 60_000  # HDF5 compact attributes must stay below 64 KiB


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (set, tuple)):
        return list(obj)
    raise TypeError(f"metadata value of type {type(obj).__name__} is not JSON-serialisable")


def create_file(path: Path):
    """An ``h5py.File`` created at ``path`` in the 1.8 object format (checksummed object headers),
    whose root group stores no time stamps (:func:`create_group` for the others): the same content
    gives the same bytes, whenever it is written (h5py 3.9's HDF5 1.12 stamps groups by default)."""
    import h5py

    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5py.h5f.LIBVER_V18, h5py.h5f.LIBVER_LATEST)
    fcpl = h5py.h5p.create(h5py.h5p.FILE_CREATE)
    fcpl.set_obj_track_times(False)
    return h5py.File(h5py.h5f.create(os.fsencode(path), h5py.h5f.ACC_TRUNC, fapl=fapl, fcpl=fcpl))


def create_group(parent, name: str):
    """``parent.create_group(name)`` without time stamps (see :func:`create_file`)."""
    import h5py

    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    return h5py.Group(h5py.h5g.create(parent.id, name.encode("utf-8"), gcpl=gcpl))


def utf8_text(text: str) -> np.ndarray:
    """``text`` as a fixed-length UTF-8 HDF5 string (a 0-d array whose dtype h5py maps to one),
    stored inline where it is written, no global heap entry to damage: ``attrs[name] = utf8_text(t)``,
    ``create_dataset(name, data=utf8_text(t))``."""
    import h5py

    data = text.encode("utf-8")
    return np.array(data, dtype=h5py.string_dtype("utf-8", max(len(data), 1)))


def read_text(value) -> str | None:
    """A string attribute or dataset value as ``str``: fixed-length bytes (decoded as UTF-8) or a
    variable-length string (earlier files); None stays None."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    return value.decode("utf-8") if isinstance(value, bytes) else value


def write_hdf5(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path`` atomically (nothing is left under ``path`` on failure)."""
    path = Path(path)
    try:
        meta_json = json.dumps(rec.metadata, default=_json_default)
    except (TypeError, ValueError) as exc:
        raise FedetrError(f"cannot store the recording's metadata: {exc}", path) from None
    with atomic_output(path) as tmp, create_file(tmp) as f:
        f.attrs["format"] = utf8_text(FORMAT_NAME)
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["sensor_size"] = np.array(rec.sensor_size, dtype=np.int64)
        meta = utf8_text(meta_json)
        if meta.nbytes <= _MAX_ATTR_BYTES:
            f.attrs["metadata"] = meta
        else:
            f.create_dataset("metadata_json", data=meta)
        ev = rec.events
        g = create_group(f, "events")
        n = len(ev)
        chunk = (min(EVENT_CHUNK, n),) if n else None
        for name, dt in (("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")):
            data = np.ascontiguousarray(ev[name], dtype=dt)
            if n:
                g.create_dataset(name, data=data, chunks=chunk, maxshape=(None,), **_COMPRESSION)
            else:
                g.create_dataset(name, shape=(0,), dtype=dt, maxshape=(None,), chunks=(1024,))
        g.create_dataset("block_t0", data=np.ascontiguousarray(ev["t"][::EVENT_CHUNK], dtype=np.int64))
        g.attrs["block_size"] = EVENT_CHUNK
        if rec.frames is not None:
            fg = create_group(f, "frames")
            imgs = np.ascontiguousarray(rec.frames.images)
            if len(imgs):
                fg.create_dataset("images", data=imgs, chunks=(1,) + imgs.shape[1:], **_COMPRESSION)
            else:
                fg.create_dataset("images", data=imgs.reshape((0, rec.height, rec.width)))
            fg.create_dataset("exposure_start_us", data=rec.frames.exposure_start_us.astype(np.int64))
            fg.create_dataset("exposure_end_us", data=rec.frames.exposure_end_us.astype(np.int64))
        if rec.imu is not None:
            f.create_dataset("imu", data=np.asarray(rec.imu, dtype=IMU_DTYPE))
        if rec.homographies is not None:
            hg = create_group(f, "homographies")
            hg.create_dataset("t_us", data=np.asarray(rec.homographies.t_us, dtype=np.int64))
            hg.create_dataset("H", data=np.asarray(rec.homographies.H, dtype=np.float64), **_COMPRESSION)
    return path


def _bound(t_ds, block_t0: np.ndarray, block: int, value: int, n: int) -> int:
    """Index of the first event with ``t >= value`` reading at most one chunk of ``t``."""
    k = int(np.searchsorted(block_t0, value, side="left"))
    if k == 0:
        return 0
    lo = (k - 1) * block
    hi = min(k * block, n)
    local = t_ds[lo:hi]
    return lo + int(np.searchsorted(local, value, side="left"))


def read_hdf5(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
              relative: bool = False) -> Recording:
    """Read a fedetr HDF5 recording, optionally only the part in ``[t_start_us, t_end_us)``.

    Frames are kept when their exposure ends inside the range (as :meth:`Recording.slice`);
    homographies keep one sample beyond each bound so interpolation stays exact inside.
    ``relative``: the range counts from the recording's first time stamp (:attr:`Recording.t_start_us`).
    ``metadata["source"]`` is set to ``path`` (so errors name the file); a different stored
    ``source`` is kept as ``metadata["original_source"]``.
    """
    path = Path(path)
    return read_hdf5_file(path, lambda f: _read_open(f, path, t_start_us, t_end_us, relative), "fedetr")


def _homographies(f) -> Homographies | None:
    """All ground-truth homographies of an open fedetr HDF5 file (None without)."""
    if "homographies" not in f:
        return None
    hg = f["homographies"]
    return Homographies(hg["t_us"][()].astype(np.int64), hg["H"][()].astype(np.float64))


def read_homographies(path: str | Path) -> Homographies | None:
    """The ground-truth homographies of a fedetr HDF5 file (None without), reading nothing else."""
    path = Path(path)

    def read(f):
        _check_format(f, path)
        return _homographies(f)
    return read_hdf5_file(path, read, "fedetr")


def _first_time_us(f, path: Path) -> int:
    """The recording's first time stamp (µs) over events, frame exposures and IMU
    (:attr:`Recording.t_start_us`), reading only the first element of each."""
    columns = [f["events"]["t"]] + ([f["frames"]["exposure_start_us"]] if "frames" in f else [])
    imu = f["imu"][0]["t"] if "imu" in f and f["imu"].shape[0] else None
    return earliest_time_us([c[0] if c.shape[0] else None for c in columns] + [imu], path)


HDF5_DAMAGE = (OSError, RuntimeError, KeyError, ValueError, TypeError, AttributeError)
"""What h5py raises on a damaged file's content (RuntimeError: damaged object headers or attribute
tables; AttributeError: a damaged link that names an object of another kind, e.g. a datatype where
a dataset was; ValueError includes json.JSONDecodeError)."""


def probe_hdf5(path: str | Path, test: Callable) -> bool:
    """Whether ``test(file)`` holds for ``path`` opened with h5py; False where h5py cannot open or read
    it (the reader then names the damage)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            return bool(test(f))
    except HDF5_DAMAGE:
        return False


def read_hdf5_file(path: Path, read: Callable, kind: str):
    """``read(file)`` on ``path`` opened with h5py; h5py and content errors become one
    :class:`CorruptFileError` naming the file and ``kind`` (e.g. "fedetr", "DSEC")."""
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CorruptFileError(f"cannot open as HDF5 (truncated or corrupt?): {exc}", path) from None
    try:
        with f:
            return read(f)
    except HDF5_DAMAGE as exc:
        hint = "; it needs an HDF5 compression filter that is not installed" if "filter" in str(exc) else ""
        raise CorruptFileError(f"unreadable {kind} HDF5 content ({type(exc).__name__}: {exc}){hint}", path) from None


def _check_format(f, path: Path) -> None:
    found = read_text(f.attrs.get("format"))
    if found != FORMAT_NAME:
        raise UnknownFormatError(f"HDF5 file is not a fedetr recording (format attribute "
                                 f"{found!r}, expected {FORMAT_NAME!r})", path)
    version = int(f.attrs.get("format_version", -1))
    if version > FORMAT_VERSION or version < 1:
        raise UnknownFormatError(f"fedetr HDF5 format version {version} is not supported "
                                 f"(this fedetr reads versions 1..{FORMAT_VERSION})", path)


def _read_open(f, path: Path, t_start_us, t_end_us, relative: bool) -> Recording:
    _check_format(f, path)
    if relative and (t_start_us is not None or t_end_us is not None):
        t_start_us, t_end_us = offset_range(_first_time_us(f, path), t_start_us, t_end_us)
    w, h = (int(v) for v in f.attrs["sensor_size"])
    metadata = json.loads(read_text(f.attrs["metadata"] if "metadata" in f.attrs else f["metadata_json"][()]))
    if not isinstance(metadata, dict):
        raise CorruptFileError("the metadata attribute is not a JSON object", path)

    g = f["events"]
    t_ds = g["t"]
    n = t_ds.shape[0]
    lengths = {name: g[name].shape[0] for name in ("t", "x", "y", "p")}
    if len(set(lengths.values())) != 1:
        raise CorruptFileError(f"event columns have different lengths {lengths}", path)
    block = int(g.attrs.get("block_size", EVENT_CHUNK))
    block_t0 = g["block_t0"][()]
    if len(block_t0) != (n + block - 1) // block:
        raise CorruptFileError("the event time index does not match the number of events", path)
    lo = 0 if t_start_us is None else _bound(t_ds, block_t0, block, int(t_start_us), n)
    hi = n if t_end_us is None else _bound(t_ds, block_t0, block, int(t_end_us), n)
    hi = max(lo, hi)
    events = np.empty(hi - lo, dtype=EVENT_DTYPE)
    if hi > lo:
        for name in ("t", "x", "y", "p"):
            events[name] = g[name][lo:hi]

    frames = None
    if "frames" in f:
        fg = f["frames"]
        ends = fg["exposure_end_us"][()]
        starts = fg["exposure_start_us"][()]
        if not (len(ends) == len(starts) == fg["images"].shape[0]):
            raise CorruptFileError("frame images and exposure times have different counts", path)
        sel = time_slice(ends, t_start_us, t_end_us)
        frames = Frames(fg["images"][sel], starts[sel], ends[sel])
    imu = None
    if "imu" in f:
        imu_all = f["imu"][()]
        if imu_all.dtype.names != IMU_DTYPE.names:
            raise CorruptFileError(f"IMU table has fields {imu_all.dtype.names}, expected {IMU_DTYPE.names}", path)
        imu = np.ascontiguousarray(imu_all.astype(IMU_DTYPE)[time_slice(imu_all["t"], t_start_us, t_end_us)])
    hom = _homographies(f)
    if hom is not None:
        if t_start_us is not None or t_end_us is not None:
            lo_t = hom.t_us[0] if t_start_us is None else t_start_us
            hi_t = hom.t_us[-1] + 1 if t_end_us is None else t_end_us
            hom = hom.slice(int(lo_t), int(hi_t))
    if "source" in metadata and metadata["source"] != str(path):
        metadata["original_source"] = metadata["source"]
    metadata["source"] = str(path)
    return Recording(events=events, sensor_size=(w, h), frames=frames, imu=imu, homographies=hom,
                     metadata=metadata)
