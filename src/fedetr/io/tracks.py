"""Track files: read and write :class:`~fedetr.track.Tracks` as CSV, EC text or HDF5.

=============  ==========  =====================================================================
format         extension   content
=============  ==========  =====================================================================
CSV            ``.csv``    ``x,y,t,id`` per row, ``t`` in µs (Metavision / FE-DeTr release
                           convention). Written with a ``x,y,t,id`` header line (the release's
                           evaluator skips the first line, so a header costs it nothing);
                           read with or without one.
EC text        ``.txt``    ``id t x y`` per row, whitespace-separated, ``t`` in **seconds**
                           (the EC/EDS benchmark of deep_ev_tracker; GT files are integers).
HDF5           ``.h5``     columns ``/tracks/{x,y,t,id}``; attributes ``format`` =
                           ``"fedetr-tracks"``, ``format_version``, ``sensor_size``, ``metadata``.
=============  ==========  =====================================================================

Malformed files raise :class:`~fedetr.errors.CorruptFileError` naming the file and the line.
Writes are atomic (:func:`fedetr.atomic.atomic_output`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from fedetr.atomic import atomic_output
from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.track import TRACK_DTYPE, Tracks

TRACK_FORMATS = {".csv": "csv", ".txt": "ec", ".h5": "hdf5", ".hdf5": "hdf5"}
"""Extension → track file format."""

HDF5_FORMAT_NAME = "fedetr-tracks"
HDF5_FORMAT_VERSION = 1


def track_format(path: str | Path) -> str:
    """The track file format (``"csv"``, ``"ec"``, ``"hdf5"``) from the extension of ``path``."""
    fmt = TRACK_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise UnknownFormatError(f"unknown track file extension; use one of {', '.join(TRACK_FORMATS)}", path)
    return fmt


def _parse_table(path: Path, n_cols: int, delimiter: str | None, names: str) -> np.ndarray:
    """Numeric ``[N, n_cols]`` float64 table; a first line with a field that is not a number is a header
    (``nan`` and ``inf`` are numbers there, refused as non-finite values)."""
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as exc:
        raise CorruptFileError(f"not a text track file ({exc.reason})", path) from None
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        return np.empty((0, n_cols))
    try:  # numbers (nan and inf too: refused below), else a header
        np.array(lines[first].split(delimiter), dtype=np.float64)
        start = first
    except ValueError:
        start = first + 1
    body = [(i, ln) for i, ln in enumerate(lines[start:], start + 1) if ln.strip() and not ln.startswith("#")]
    if not body:  # a header only: no tracks
        return np.empty((0, n_cols))
    try:
        table = np.array([ln.split(delimiter) for _, ln in body], dtype=np.float64)
    except ValueError:
        for lineno, ln in body:
            cells = ln.split(delimiter)
            try:
                [float(c) for c in cells]
            except ValueError:
                raise CorruptFileError(f"line {lineno}: {ln.strip()!r} is not {n_cols} numbers ({names})",
                                       path) from None
            if len(cells) != n_cols:
                break
        raise CorruptFileError(f"line {lineno}: expected {n_cols} columns ({names}), got {len(cells)}",
                               path) from None
    if table.ndim != 2 or table.shape[1] != n_cols:
        raise CorruptFileError(f"expected {n_cols} columns ({names}), got {table.shape[-1]}", path)
    if not np.isfinite(table).all():
        row = int(np.flatnonzero(~np.isfinite(table).all(axis=1))[0])
        raise CorruptFileError(f"line {body[row][0]}: non-finite value", path)
    return table


def _check_ids(path: Path, ids: np.ndarray) -> np.ndarray:
    if len(ids) and np.any(ids != np.round(ids)):
        raise CorruptFileError("track ids must be integers", path)
    return ids.astype(np.int64)


def read_tracks(path: str | Path) -> Tracks:
    """Read a track file (format by extension); rows come back sorted by time (stable)."""
    path = Path(path)
    fmt = track_format(path)
    if not path.is_file():
        raise CorruptFileError("no such track file", path)
    if fmt == "hdf5":
        return _read_hdf5(path)
    if fmt == "csv":
        tab = _parse_table(path, 4, ",", "x,y,t,id")
        x, y, t, ids = tab.T if len(tab) else np.empty((4, 0))
        t_us = np.round(t).astype(np.int64)
    else:
        tab = _parse_table(path, 4, None, "id t x y")
        ids, t, x, y = tab.T if len(tab) else np.empty((4, 0))
        t_us = np.round(t * 1e6).astype(np.int64)
    return Tracks.from_columns(x, y, t_us, _check_ids(path, ids), metadata={"source": str(path)})


def write_tracks(tracks: Tracks, path: str | Path, *, header: bool = True, integer_coords: bool = False) -> Path:
    """Write ``tracks`` to ``path`` (format by extension), atomically; returns the path.

    Args:
        header: CSV only: write the ``x,y,t,id`` header line.
        integer_coords: text formats: truncate coordinates to integers, as the EC/EDS benchmark
            does for GT and predictions (``%i``); otherwise 3 decimals are written.
    """
    path = Path(path)
    fmt = track_format(path)
    r = tracks.rows
    with atomic_output(path) as tmp:
        if fmt == "hdf5":
            _write_hdf5(tracks, tmp)
            return path
        xy = "%d" if integer_coords else "%.3f"
        x = np.trunc(r["x"]) if integer_coords else r["x"]
        y = np.trunc(r["y"]) if integer_coords else r["y"]
        with open(tmp, "w") as f:
            if fmt == "csv":
                if header:
                    f.write("x,y,t,id\n")
                cols = np.column_stack((x, y, r["t"], r["id"]))
                np.savetxt(f, cols, fmt=[xy, xy, "%d", "%d"], delimiter=",")
            else:
                sec = r["t"] // 1_000_000
                frac = r["t"] % 1_000_000
                for i, s, fr, xx, yy in zip(r["id"], sec, frac, x, y):
                    f.write(f"{i} {s}.{fr:06d} {xy % xx} {xy % yy}\n")
    return path


def _write_hdf5(tracks: Tracks, path: Path) -> None:
    from fedetr.io.hdf5 import create_file, create_group, utf8_text

    with create_file(path) as f:  # the 1.8 object format and fixed-length strings, as recordings
        f.attrs["format"] = utf8_text(HDF5_FORMAT_NAME)
        f.attrs["format_version"] = HDF5_FORMAT_VERSION
        if tracks.sensor_size is not None:
            f.attrs["sensor_size"] = np.array(tracks.sensor_size, dtype=np.int64)
        f.attrs["metadata"] = utf8_text(json.dumps(tracks.metadata, default=str))
        g = create_group(f, "tracks")
        for name in TRACK_DTYPE.names:
            g.create_dataset(name, data=np.ascontiguousarray(tracks.rows[name]), compression="gzip",
                             compression_opts=1)


def _read_hdf5(path: Path) -> Tracks:
    from fedetr.io.hdf5 import read_hdf5_file, read_text

    def read(f):
        found = read_text(f.attrs.get("format"))
        if found != HDF5_FORMAT_NAME:
            raise CorruptFileError(f"not a fedetr track file (format attribute {found!r}, "
                                   f"expected {HDF5_FORMAT_NAME!r})", path)
        version = int(f.attrs.get("format_version", -1))
        if version > HDF5_FORMAT_VERSION:
            raise CorruptFileError(f"track file format version {version} is newer than this fedetr "
                                   f"reads ({HDF5_FORMAT_VERSION})", path)
        missing = [n for n in TRACK_DTYPE.names if n not in f.get("tracks", {})]
        if missing:
            raise CorruptFileError(f"missing dataset(s) /tracks/{', /tracks/'.join(missing)}", path)
        return ({n: f["tracks"][n][()] for n in TRACK_DTYPE.names}, f.attrs.get("sensor_size"),
                json.loads(read_text(f.attrs.get("metadata", "{}"))))

    cols, size, meta = read_hdf5_file(path, read, "track")
    if len({len(c) for c in cols.values()}) != 1:
        raise CorruptFileError("the /tracks columns differ in length", path)
    meta["source"] = str(path)
    return Tracks.from_columns(cols["x"], cols["y"], cols["t"], cols["id"],
                               sensor_size=None if size is None else tuple(int(v) for v in size), metadata=meta)
