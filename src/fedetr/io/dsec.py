"""DSEC-layout event HDF5 files (Gehrig et al., RA-L 2021) and EDS sequence folders
(Hidalgo-Carrió et al., CVPR 2022). Read only.

An events file holds ``events/x``, ``events/y`` (pixels), ``events/t`` (µs, relative to
``t_offset``) and ``events/p`` (0/1), an optional ``ms_to_idx`` (index of the first event at or
after each millisecond of ``t``) and an optional scalar ``t_offset`` (µs). The columns may also
sit at the root (``/x`` ...) or be spelled ``xs``, ``ys``, ``ts``, ``ps``; ``ms_to_idx``,
``t_offset`` and ``width``/``height`` attributes are looked up at the root, then in the events group.
M3ED data files keep each event camera's columns in ``prophesee/left`` and ``prophesee/right``
(``camera=``, default ``left``; the index is ``ms_map_idx``, the size ``calib/resolution``; the
frames of M3ED's other cameras are not pixel-aligned with the events and are not read).

An EDS folder holds ``events.h5``, ``images/*.png`` (in name order, numbers as numbers) and ``images_timestamps.txt``
(one timestamp in µs per line, on the events' clock after ``t_offset``); calibration, ground truth
and the rest are ignored. The path of a folder's ``events.h5`` reads the events alone. EDS's frames
and events come from two cameras behind a beam splitter, each with its own lens: ``images/`` and
``events.h5`` are not pixel-aligned. deep_ev_tracker's ``eds_rectify_events_and_frames.py`` maps both
into one undistorted view, ``images_corrected/`` and ``events_corrected.h5`` (columns at the root,
``x`` and ``y`` as floats), the pixels of the EC/EDS protocol's ground truth: a folder that holds
them is read from them (``camera="corrected"``, :data:`EDS_VIEWS`); ``camera="raw"`` reads the
unaligned pair. A sub-sequence folder that deep_ev_tracker's ``prepare_eds_subseq.py`` makes (the
EC/EDS benchmark's ``<sequence>_<first>_<last>``) holds the corrected view only:
``images_corrected/``, ``images_timestamps.txt`` and the sub-sequence's events in
``events/<dt>/<representation>/events.h5`` (:func:`subsequence_events`), beside its time surfaces.

* Times are ``t + t_offset``; polarity 0/1 becomes -1/+1; coordinates stored as floats (a rectified
  file's) are rounded to the nearest pixel, as deep_ev_tracker rounds them.
* A time-range read touches only what it returns: each bound comes from two entries of
  ``ms_to_idx`` and a search in the events of one millisecond or, without ``ms_to_idx``, from a
  bisection on ``t`` (single-element reads down to one block of :data:`BISECT_BLOCK` events).
* EDS frames carry one timestamp and no exposure: both exposure bounds are set to it.
* The sensor size is the ``sensor_size`` argument, else the frames' size, else the
  ``width``/``height`` attributes (or M3ED's ``calib/resolution``), else the extent of the events
  read; ``metadata["sensor_size_from"]`` says which (``argument``, ``frames``, ``attributes``, ``events``).
* DSEC's files are Blosc-compressed: ``hdf5plugin`` (a dependency) registers that filter.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from fedetr.errors import CorruptFileError, FedetrError, UnknownFormatError
from fedetr.io.ec import _read_lines, events_extent, load_frames_between, missing_view_files, png_frames
from fedetr.io.hdf5 import probe_hdf5, read_hdf5_file
from fedetr.recording import Recording, earliest_time_us, make_events, offset_range

import hdf5plugin  # noqa: F401  (registers the Blosc filter of DSEC's files)

COLUMNS = {"x": ("x", "xs"), "y": ("y", "ys"), "t": ("t", "ts"), "p": ("p", "ps")}
"""Event column → the dataset names accepted for it, in order of preference."""
BISECT_BLOCK = 4096
"""Events read at once at the end of a bisection on ``t``."""


EDS_VIEWS = {"raw": ("events.h5", "images"), "corrected": ("events_corrected.h5", "images_corrected")}
"""An EDS folder's views (``camera=``) → (events file, image folder)."""

M3ED_CAMERAS = "prophesee"
"""The group of an M3ED data file (Chaney et al., CVPRW 2023) that holds one group per event camera
(``left``, ``right``)."""


def _events_group(f: h5py.File, camera: str | None = None, path: Path | None = None) -> h5py.Group | None:
    """The group holding the event columns (``events``, an M3ED camera's, by default ``left``, or
    the root), or None. A ``camera`` that is not in the file is an error naming those it has."""
    cameras = f.get(M3ED_CAMERAS)
    if camera is not None:
        names = sorted(cameras) if isinstance(cameras, h5py.Group) else []
        if camera not in names:
            raise FedetrError(f"no event camera {camera!r} in this file (its cameras: "
                              f"{', '.join(names) or 'none: it holds one event stream'})", path)
        return cameras[camera]
    if isinstance(f.get("events"), h5py.Group):
        return f["events"]
    if isinstance(cameras, h5py.Group) and isinstance(cameras.get("left"), h5py.Group):
        return cameras["left"]
    if any(isinstance(f.get(name), h5py.Dataset) for name in COLUMNS["t"]):
        return f
    return None


def is_dsec(path: str | Path) -> bool:
    """Whether ``path`` is an HDF5 file with DSEC-layout events and no fedetr ``format`` attribute."""
    return probe_hdf5(path, lambda f: "format" not in f.attrs and _events_group(f) is not None)


def _column(g: h5py.Group, key: str, path: Path) -> h5py.Dataset:
    names = [f"{g.name.rstrip('/')}/{name}" for name in COLUMNS[key]]
    ds = next((g[name] for name in COLUMNS[key] if name in g), None)
    if ds is None:
        raise CorruptFileError(f"missing {names[0]} (or {', '.join(names[1:])})", path)
    if not isinstance(ds, h5py.Dataset) or ds.ndim != 1:
        raise CorruptFileError(f"{ds.name} is not a 1-D dataset", path)
    if ds.dtype.kind not in {"p": "iub", "t": "iu"}.get(key, "iuf"):
        raise CorruptFileError(f"{ds.name} has dtype {ds.dtype}, expected integers", path)
    return ds


def _lookup(f: h5py.File, g: h5py.Group, name: str):
    """Dataset ``name`` at the root, else in the events group; None when absent."""
    return next((where[name] for where in (f, g) if name in where), None)


def _t_offset(ds: h5py.Dataset | None, path: Path) -> int:
    if ds is None:
        return 0
    v = np.asarray(ds[()])
    if v.size != 1 or v.dtype.kind not in "iu":
        raise CorruptFileError(f"{ds.name} must be one integer (µs), got {v.dtype} of shape {v.shape}", path)
    return int(v.reshape(()))


def first_at_or_after(t_ds, value: int, lo: int, hi: int) -> int:
    """Index of the first event of ``t_ds[lo:hi]`` (a sorted 1-D dataset of times, or a field of a
    table) with ``t >= value``, or ``hi``, reading three elements a probe down to one block.

    Each probe takes the median of an element and its neighbours, and the block is counted, not
    bisected, so that in a file whose events are slightly out of order (Metavision HDF5, see
    :func:`~fedetr.recording.time_ordered`) a single event whose clock jumped cannot send the
    search astray; for sorted times the result is exact."""
    while hi - lo > BISECT_BLOCK:
        mid = (lo + hi) // 2
        if int(np.sort(t_ds[mid - 1:mid + 2])[1]) < value:
            lo = mid + 1
        else:
            hi = mid
    return lo + int(np.count_nonzero(t_ds[lo:hi] < value))


def _ms_window(ms_ds: h5py.Dataset, value: int, n: int) -> tuple[int, int]:
    """``(lo, hi)`` holding the first event with ``t >= value`` µs, from two entries of ``ms_to_idx``."""
    m = len(ms_ds)
    k_lo, k_hi = value // 1000, max(-(-value // 1000), 0)
    lo = int(ms_ds[min(k_lo, m - 1)]) if k_lo >= 0 and m else 0
    hi = int(ms_ds[k_hi]) if k_hi < m else n
    return min(max(lo, 0), n), min(max(hi, lo), n)


def _bound(t_ds: h5py.Dataset, ms_ds: h5py.Dataset | None, value: int, n: int) -> int:
    lo, hi = (0, n) if ms_ds is None else _ms_window(ms_ds, value, n)
    return first_at_or_after(t_ds, value, lo, hi)


def _read_events(f: h5py.File, path: Path, t_start_us, t_end_us,
                 first_frame_us: int | None = None, relative: bool = False, camera: str | None = None):
    """Events in ``[t_start_us, t_end_us)``, ``t_offset``, the ``(width, height)`` attributes and the
    range on the file's clock.

    ``relative``: the range counts from the first event or ``first_frame_us``, whichever is earlier."""
    g = _events_group(f, camera, path)
    if g is None:
        raise UnknownFormatError("HDF5 file has no DSEC-layout events (events/x, y, t, p)", path)
    cols = {key: _column(g, key, path) for key in COLUMNS}
    lengths = {ds.name: len(ds) for ds in cols.values()}
    if len(set(lengths.values())) != 1:
        raise CorruptFileError(f"event columns have different lengths {lengths}", path)
    n = len(cols["t"])
    offset = _t_offset(_lookup(f, g, "t_offset"), path)
    ms_ds = next((ds for name in ("ms_to_idx", "ms_map_idx") if (ds := _lookup(f, g, name)) is not None), None)
    if relative:
        base = earliest_time_us((int(cols["t"][0]) + offset if n else None, first_frame_us), path)
        t_start_us, t_end_us = offset_range(base, t_start_us, t_end_us)
    lo = 0 if t_start_us is None else _bound(cols["t"], ms_ds, int(t_start_us) - offset, n)
    hi = n if t_end_us is None else _bound(cols["t"], ms_ds, int(t_end_us) - offset, n)
    x, y, t, p = (cols[key][lo:max(lo, hi)] for key in "xytp")
    x, y = (_whole_pixels(col, cols[key].name, path) for key, col in (("x", x), ("y", y)))
    for key, col, top in (("x", x, 65535), ("y", y, 65535), ("p", p, 1)):
        if len(col) and (int(col.min()) < (-1 if key == "p" else 0) or int(col.max()) > top):
            raise CorruptFileError(f"{cols[key].name} holds values {int(col.min())}..{int(col.max())}, "
                                   f"outside {'0/1' if key == 'p' else f'0..{top}'}", path)
    size = next(((int(w.attrs["width"]), int(w.attrs["height"])) for w in (f, g)
                 if "width" in w.attrs and "height" in w.attrs), None) or _calib_resolution(g, path)
    return make_events(t.astype(np.int64) + offset, x, y, p), offset, size, (t_start_us, t_end_us)


def _whole_pixels(col: np.ndarray, name: str, path: Path) -> np.ndarray:
    """Float coordinates rounded to the nearest pixel (integers as they are); a non-finite one is an error."""
    if col.dtype.kind != "f":
        return col
    if not np.isfinite(col).all():
        raise CorruptFileError(f"{name} holds a non-finite coordinate (at event {int(np.argmin(np.isfinite(col)))} "
                               "of the range read)", path)
    return np.rint(col).astype(np.int64)


def _calib_resolution(g: h5py.Group, path: Path) -> tuple[int, int] | None:
    """``(width, height)`` from M3ED's ``calib/resolution`` beside the events, or None."""
    ds = g.get("calib/resolution")
    if not isinstance(ds, h5py.Dataset):
        return None
    v = np.asarray(ds[()]).reshape(-1)
    if v.size != 2 or v.dtype.kind not in "iu" or v.min() <= 0:
        raise CorruptFileError(f"{ds.name} must be two positive integers (width, height), got {v!r}", path)
    return int(v[0]), int(v[1])


def _eds_frame_list(folder: Path, view: str = "raw") -> tuple[list[Path], np.ndarray] | None:
    """The PNG frames of an EDS folder's view and their timestamps (µs, strictly increasing), or None."""
    listing = folder / "images_timestamps.txt"
    image_dir = EDS_VIEWS[view][1]
    paths = png_frames(folder / image_dir)
    if not listing.exists():
        if paths:
            raise FedetrError(f"{image_dir}/ holds {len(paths)} PNG frames but images_timestamps.txt is missing",
                              folder)
        return None
    times = []
    for no, fields in _read_lines(listing):
        try:
            (value,) = fields
            times.append(int(value))
        except ValueError:
            raise CorruptFileError(f"line {no}: expected one timestamp in µs, got {' '.join(fields)[:80]!r}",
                                   listing) from None
    if len(times) != len(paths):
        raise CorruptFileError(f"holds {len(times)} timestamps but {image_dir}/ holds {len(paths)} PNG frames",
                               listing)
    if not paths:
        return None
    ts = np.array(times, np.int64)
    bad = np.flatnonzero(np.diff(ts) <= 0)
    if bad.size:
        raise CorruptFileError(f"timestamps are not strictly increasing ({ts[bad[0] + 1]} µs after "
                               f"{ts[bad[0]]} µs)", listing)
    return paths, ts


def read_dsec(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
              relative: bool = False, sensor_size: tuple[int, int] | None = None,
              camera: str | None = None) -> Recording:
    """Read a DSEC-layout events file or an EDS folder, optionally only ``[t_start_us, t_end_us)``.

    Args:
        path: an events ``.h5`` file or an EDS folder (holding ``events.h5``).
        t_start_us, t_end_us: time range (µs, after ``t_offset``); frames are kept when their
            timestamp lies inside.
        relative: the range counts from the recording's first time stamp (first event or frame).
        sensor_size: ``(width, height)`` in pixels, overriding the frames, attributes and extent.
        camera: an M3ED file's event camera (``"left"``, ``"right"``); None: ``left``. An EDS folder's
            view (:data:`EDS_VIEWS`); None: ``corrected`` where the folder has it, else ``raw``.
    """
    path = Path(path)
    folder = path if path.is_dir() else None
    events_path, view = path, None
    if folder:
        (events_path, view), camera = _eds_events(folder, camera), None
    frame_list = None if folder is None else _eds_frame_list(folder, view)
    first_frame_us = None if frame_list is None else int(frame_list[1][0])
    relative = relative and (t_start_us is not None or t_end_us is not None)
    events, offset, attr_size, (t_start_us, t_end_us) = read_hdf5_file(
        events_path, lambda f: _read_events(f, events_path, t_start_us, t_end_us, first_frame_us, relative, camera),
        "DSEC")
    frames = None if frame_list is None else load_frames_between(*frame_list, t_start_us, t_end_us)
    if sensor_size is not None:
        size, size_from = sensor_size, "argument"
    elif frames is not None:
        size, size_from = (frames.images.shape[2], frames.images.shape[1]), "frames"
    elif attr_size is not None:
        size, size_from = attr_size, "attributes"
    elif len(events):
        size, size_from = events_extent(events), "events"
    else:
        raise FedetrError("cannot tell the sensor size (no frames, no width/height attributes, no events "
                          "read); pass sensor_size", path)
    meta = {"source": str(path), "format": "eds" if folder else "dsec", "t_offset_us": offset,
            "sensor_size_from": size_from}
    if camera is not None or view == "corrected":
        meta["camera"] = camera or view
    return Recording(events=events, sensor_size=size, frames=frames, metadata=meta)


def subsequence_events(folder: Path) -> Path | None:
    """The events file of a deep_ev_tracker EDS sub-sequence folder, ``events/<dt>/<representation>/
    events.h5`` (the first in name order: each time-surface folder holds the same crop), or None."""
    return next(iter(sorted(folder.glob("events/*/*/events.h5"))), None)


def _eds_events(folder: Path, camera: str | None) -> tuple[Path, str]:
    """``(events file, view)`` of an EDS folder (:data:`EDS_VIEWS`): ``camera``, or by default
    ``corrected`` where the folder holds it; a sub-sequence folder's own events file in its only view."""
    if not (folder / "events.h5").is_file():
        cropped = subsequence_events(folder)
        if cropped is None or not (folder / EDS_VIEWS["corrected"][1]).is_dir():
            raise UnknownFormatError("is not an EDS folder: events.h5 is missing", folder)
        if camera not in (None, "corrected"):
            raise FedetrError(f"an EDS sub-sequence folder holds its corrected view only, not {camera!r}", folder)
        return cropped, "corrected"
    view = _eds_view(folder, camera)
    return folder / EDS_VIEWS[view][0], view


def _eds_view(folder: Path, camera: str | None) -> str:
    """The view of an EDS folder with ``events.h5`` to read: ``camera``, or ``corrected`` where the
    folder holds it, else ``raw``."""
    missing = missing_view_files(folder, EDS_VIEWS["corrected"])
    if camera is None:
        return "raw" if missing else "corrected"
    if camera not in EDS_VIEWS:
        raise FedetrError(f"an EDS folder's views are {' and '.join(map(repr, EDS_VIEWS))}, not {camera!r}", folder)
    if camera == "corrected" and missing:
        raise FedetrError(f"has no corrected view: {' and '.join(missing)} missing (deep_ev_tracker's "
                          "eds_rectify_events_and_frames.py writes them)", folder)
    return camera
