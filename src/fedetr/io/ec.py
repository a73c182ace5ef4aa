"""Event Camera Dataset folders (Mueggler et al., IJRR 2017; the EC benchmark of deep_ev_tracker).

A folder holds ``events.txt`` (one ``t x y p`` line per event, ``t`` in seconds, ``p`` 0/1),
optionally ``images.txt`` (``t path`` lines, paths relative to the folder, usually
``images/frame_XXXXXXXX.png``) and ``imu.txt`` (``t ax ay az gx gy gz``, m/s² and rad/s).
``calib.txt`` (:func:`read_ec_calibration`, for ``fedetr track --undistort``), ``groundtruth.txt`` and
the rest are not read with the recording.

deep_ev_tracker's preparation of a folder (``rectify_ec.py``, ``prepare_ec_subseq.py``) rewrites
``images.txt`` as one column of times (``np.savetxt``): those are the times of the PNG frames of
``images/`` in name order (:func:`png_frames`). It also adds undistorted copies, ``events_corrected.txt`` and
``images_corrected/``, in the pixels of the EC/EDS protocol's ground truth: ``camera="corrected"``
(:data:`VIEWS`) reads those instead of the sensor's ``events.txt`` and ``images/``.

* Times are parsed exactly from their decimal text and rounded to whole microseconds.
* EC frames carry one timestamp and no exposure: both exposure bounds are set to it.
* IMU values are converted to fedetr's units (g and deg/s) and back when writing.
* The sensor size is the frames' size; without frames it is read from ``sensor_size.txt``
  (``width height``, written by :func:`write_ec`, ignored by other tools) or, failing that,
  240x180 (the DAVIS240C of the dataset) when every event fits, else the events' extent.
"""

from __future__ import annotations

import re
from pathlib import Path

import numba
import numpy as np

from fedetr.errors import CorruptFileError, FedetrError, InvalidRecordingError, UnknownFormatError
from fedetr.recording import (EVENT_DTYPE, HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us, offset_range,
                              ordered_start_us, time_ordered, time_slice, widened_range)

G = 9.80665
"""Standard gravity (m/s² per g)."""
EC_SENSOR = (240, 180)
VIEWS = {"raw": ("events.txt", "images"), "corrected": ("events_corrected.txt", "images_corrected")}
"""An EC folder's views (``camera=``) → (events file, image folder): ``raw`` (the default) the sensor's,
``corrected`` deep_ev_tracker's undistorted copies (events rounded to whole pixels, as it writes them)."""


@numba.njit(cache=True, nogil=True, inline="always")
def _skip_blanks(buf, i, n):  # pragma: no cover - compiled
    while i < n and (buf[i] == 32 or buf[i] == 9):
        i += 1
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _parse_int(buf, i, n):  # pragma: no cover - compiled
    """Optional '-' then 1..6 digits at ``buf[i]``: (value, ok, next index)."""
    neg = False
    if i < n and buf[i] == 45:
        neg = True
        i += 1
    m = 0
    v = np.int64(0)
    while i < n and 48 <= buf[i] <= 57:
        v = v * 10 + (buf[i] - 48)
        m += 1
        i += 1
    return (-v if neg else v), (0 < m <= 6), i


@numba.njit(cache=True, nogil=True)
def _parse_events(buf, t, x, y, p):  # pragma: no cover - compiled
    """Parse ``t x y p`` lines. Returns (count, bad_line): bad_line is the 1-based number of the
    first malformed line, or 0. Blank lines and lines starting with ``#`` are skipped."""
    n = buf.shape[0]
    i = 0
    k = 0
    line = 0
    while i < n:
        line += 1
        i = _skip_blanks(buf, i, n)
        if i >= n:
            break
        c = buf[i]
        if c == 10 or c == 13 or c == 35:  # blank line or comment
            while i < n and buf[i] != 10:
                i += 1
            i += 1
            continue
        # time: digits [. digits], exact to the microsecond, rounded half up
        sec = np.int64(0)
        nd = 0
        while i < n and 48 <= buf[i] <= 57:
            sec = sec * 10 + (buf[i] - 48)
            nd += 1
            i += 1
        frac = np.int64(0)
        nf = 0
        round_up = 0
        if i < n and buf[i] == 46:
            i += 1
            while i < n and 48 <= buf[i] <= 57:
                if nf < 6:
                    frac = frac * 10 + (buf[i] - 48)
                elif nf == 6 and buf[i] >= 53:
                    round_up = 1
                nf += 1
                i += 1
        if nd + nf == 0 or nd > 12 or k >= t.shape[0]:
            return k, line
        while nf < 6:
            frac *= 10
            nf += 1
        if i >= n or not (buf[i] == 32 or buf[i] == 9):
            return k, line
        xv, ok, i = _parse_int(buf, _skip_blanks(buf, i, n), n)
        if not ok or i >= n or not (buf[i] == 32 or buf[i] == 9):
            return k, line
        yv, ok, i = _parse_int(buf, _skip_blanks(buf, i, n), n)
        if not ok or i >= n or not (buf[i] == 32 or buf[i] == 9):
            return k, line
        pv, ok, i = _parse_int(buf, _skip_blanks(buf, i, n), n)
        if not ok:
            return k, line
        while i < n and (buf[i] == 32 or buf[i] == 9 or buf[i] == 13):
            i += 1
        if i < n and buf[i] != 10:
            return k, line
        i += 1
        if xv < 0 or yv < 0 or xv > 65535 or yv > 65535:
            return k, line
        if pv == 1:
            p[k] = 1
        elif pv == 0 or pv == -1:
            p[k] = -1
        else:
            return k, line
        t[k] = sec * 1_000_000 + frac + round_up
        x[k] = xv
        y[k] = yv
        k += 1
    return k, 0


@numba.njit(cache=True, nogil=True, inline="always")
def _put_uint(out, j, v):  # pragma: no cover - compiled
    """Write the decimal digits of ``v >= 0`` at ``out[j]``; return the next index."""
    if v == 0:
        out[j] = 48
        return j + 1
    m = 0
    w = v
    while w > 0:
        w //= 10
        m += 1
    for d in range(m - 1, -1, -1):
        out[j + d] = 48 + v % 10
        v //= 10
    return j + m


@numba.njit(cache=True, nogil=True)
def _format_events(t, x, y, p, out):  # pragma: no cover - compiled
    """Write ``t x y p`` lines (t as seconds with 9 decimals, p as 0/1) into ``out``; return the length."""
    j = 0
    for k in range(t.shape[0]):
        j = _put_uint(out, j, t[k] // 1_000_000)
        out[j] = 46
        frac = t[k] % 1_000_000
        for d in range(5, -1, -1):
            out[j + 1 + d] = 48 + frac % 10
            frac //= 10
        out[j + 7] = 48
        out[j + 8] = 48
        out[j + 9] = 48
        out[j + 10] = 32
        j = _put_uint(out, j + 11, np.int64(x[k]))
        out[j] = 32
        j = _put_uint(out, j + 1, np.int64(y[k]))
        out[j] = 32
        out[j + 1] = 49 if p[k] > 0 else 48
        out[j + 2] = 10
        j += 3
    return j


def events_extent(events: np.ndarray) -> tuple[int, int]:
    """The smallest sensor ``(width, height)`` (pixels) holding every one of (non-empty) ``events``."""
    return int(events["x"].max()) + 1, int(events["y"].max()) + 1


def _read_lines(path: Path) -> list[tuple[int, list[str]]]:
    """Non-blank, non-comment lines of a small text file as (line number, fields)."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise CorruptFileError("is not a text file", path) from None
    out = []
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((no, s.split()))
    return out


def _seconds_to_us(text: str, path: Path, no: int) -> int:
    """Exact decimal seconds to rounded microseconds."""
    from decimal import Decimal, InvalidOperation, ROUND_HALF_UP

    try:
        v = Decimal(text)
    except InvalidOperation:
        raise CorruptFileError(f"line {no}: {text!r} is not a time in seconds", path) from None
    if not v.is_finite() or v < 0:
        raise CorruptFileError(f"line {no}: {text!r} is not a non-negative time in seconds", path)
    return int((v * 1_000_000).quantize(Decimal(1), rounding=ROUND_HALF_UP))


def _map(path: Path) -> np.ndarray:
    """The bytes of ``path`` (memory-mapped: a range read touches only the pages it parses)."""
    try:
        return np.memmap(path, dtype=np.uint8, mode="r") if path.stat().st_size else np.zeros(0, np.uint8)
    except OSError as exc:
        raise FedetrError(f"cannot read: {exc.strerror or exc}", path) from None


def _bad_line(raw: bytes, line_no: int, path: Path) -> CorruptFileError:
    text = raw[:80].decode("utf-8", "replace").rstrip("\r\n")
    return CorruptFileError(f"line {line_no}: cannot parse {text!r} as 't x y p' (seconds, pixels, polarity 0/1)",
                            path)


def _parse_block(buf: np.ndarray, path: Path, first_line: int = 1) -> np.ndarray:
    """Parse the ``t x y p`` lines of ``buf`` (whole lines); ``first_line`` numbers the first in errors."""
    cap = int(np.count_nonzero(buf == 10)) + 1
    t = np.empty(cap, np.int64)
    x = np.empty(cap, np.uint16)
    y = np.empty(cap, np.uint16)
    p = np.empty(cap, np.int8)
    k, bad = _parse_events(buf, t, x, y, p)
    if bad:
        raise _bad_line(bytes(buf).split(b"\n")[bad - 1], first_line + bad - 1, path)
    events = np.empty(k, dtype=EVENT_DTYPE)
    events["t"], events["x"], events["y"], events["p"] = t[:k], x[:k], y[:k], p[:k]
    return events


def read_events_txt(path: str | Path) -> np.ndarray:
    """Parse an EC ``events.txt`` into an :data:`EVENT_DTYPE` array (not yet validated)."""
    path = Path(path)
    return _parse_block(_map(path), path)


def _line_start(buf: np.ndarray, pos: int) -> int:
    """The first line start at or after byte ``pos`` (``len(buf)`` when none)."""
    n = len(buf)
    if pos <= 0:
        return 0
    step = 256
    while pos - 1 < n:
        hits = np.flatnonzero(buf[pos - 1:pos - 1 + step] == 10)
        if hits.size:
            return pos + int(hits[0])
        pos, step = pos + step, step * 4
    return n


def _times_from(buf: np.ndarray, start: int, path: Path, count: int = 1) -> np.ndarray:
    """The times (µs, file order) of the first ``count`` event lines at or after line start ``start``
    (fewer at the end of the file)."""
    t = np.empty(count, np.int64)
    k, bad = _parse_events(buf[start:], t, np.empty(count, np.uint16), np.empty(count, np.uint16),
                           np.empty(count, np.int8))
    if bad and k < count:  # (a full buffer also stops the parse)
        pos = start
        for _ in range(bad - 1):  # past the lines before it
            pos = _line_start(buf, pos + 1)
        raise _bad_line(bytes(buf[pos:_line_start(buf, pos + 1)]), int(np.count_nonzero(buf[:start] == 10)) + bad,
                        path)
    return t[:k]


def _first_line_at(buf: np.ndarray, t_us: int, path: Path) -> int:
    """The start of the first line whose event time is >= ``t_us``, by bisection over the bytes of
    a time-sorted ``events.txt`` (about 30 three-line parses for a 1 GB file).

    Each probe takes the median time of three lines (for sorted lines, the second's), so that a single
    event whose clock jumped (see :func:`~fedetr.recording.time_ordered`) cannot send the bisection
    astray; the lines found before the first one at or after ``t_us`` are then stepped over."""
    lo, hi = 0, len(buf)  # the probe at or after line_start(b) has median time >= t_us for b = hi
    while lo < hi:
        mid = (lo + hi) // 2
        t = _times_from(buf, _line_start(buf, mid), path, 3)
        if not len(t) or np.sort(t)[len(t) // 2] >= t_us:
            hi = mid
        else:
            lo = mid + 1
    start = _line_start(buf, lo)
    while len(t := _times_from(buf, start, path)) and t[0] < t_us:  # lines before the first at or after t_us
        start = _line_start(buf, start + 1)
    return start


def read_events_txt_range(path: Path, t_start_us: int | None, t_end_us: int | None) -> np.ndarray:
    """The events of a time-sorted ``events.txt`` with ``t_start_us <= t < t_end_us`` (None:
    unbounded), parsing only their lines (the file is bisected by byte offset)."""
    buf = _map(path)
    lo = 0 if t_start_us is None else _first_line_at(buf, t_start_us, path)
    hi = len(buf) if t_end_us is None else max(lo, _first_line_at(buf, t_end_us, path))
    try:
        return _parse_block(buf[lo:hi], path)
    except CorruptFileError:  # number the bad line within the whole file
        return _parse_block(buf[lo:hi], path, first_line=1 + int(np.count_nonzero(buf[:lo] == 10)))


def load_frames(paths: list[Path], times_us) -> Frames | None:
    """8-bit grey frames from image files, one timestamp (µs) each; None when ``paths`` is empty.

    The files carry no exposure: both exposure bounds are set to the timestamp.
    """
    import cv2

    images = []
    for img_path in paths:
        img = cv2.imread(str(img_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CorruptFileError("cannot decode the image", img_path)
        if img.ndim == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        if img.dtype != np.uint8:
            raise InvalidRecordingError(f"images must be 8-bit grey, this one is {img.dtype}", img_path)
        if images and img.shape != images[0].shape:
            raise InvalidRecordingError(f"image is {img.shape[1]}x{img.shape[0]}, the first one is "
                                        f"{images[0].shape[1]}x{images[0].shape[0]}", img_path)
        images.append(img)
    if not images:
        return None
    ts = np.array(times_us, np.int64)
    return Frames(np.stack(images), ts, ts.copy())


def load_frames_between(paths: list[Path], times_us: np.ndarray, t_start_us=None, t_end_us=None) -> Frames | None:
    """The frames of :func:`load_frames` whose time lies in ``[t_start_us, t_end_us)`` (µs; None:
    unbounded), decoding only those; a range without frames gives empty frames of the images' size.
    None when ``paths`` is empty."""
    if not len(paths):
        return None
    sel = time_slice(times_us, t_start_us, t_end_us)
    if sel.start == sel.stop:
        return load_frames(paths[:1], times_us[:1]).take(slice(0, 0))
    return load_frames(paths[sel], times_us[sel])


def png_frames(folder: Path) -> list[Path]:
    """The PNG files of ``folder`` in name order, numbers compared as numbers (``frame_9`` before
    ``frame_10``; zero-padded names, as EC's and EDS's, sort as they would as text)."""
    def key(path: Path):
        return [(0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", path.name)]

    return sorted(folder.glob("*.png"), key=key)


def _frame_list(folder: Path, view: str = "raw") -> tuple[list[Path], np.ndarray] | None:
    """The images listed in ``images.txt`` and their times (µs), or None without the file.

    ``t path`` lines name each image (in the ``corrected`` view the file of that name in
    ``images_corrected/``); lines of one time each are the times of the view's PNG frames in name order."""
    listing = folder / "images.txt"
    image_dir = folder / VIEWS[view][1]
    if not listing.exists():
        if view != "raw" and any(image_dir.glob("*.png")):
            raise FedetrError(f"{image_dir.name}/ holds PNG frames but images.txt (their times) is missing", folder)
        return None
    rows = _read_lines(listing)
    width = len(rows[0][1]) if rows else 2
    for no, fields in rows:
        if len(fields) not in (1, 2) or len(fields) != width:
            raise CorruptFileError(f"line {no}: expected 't path' or 't' on every line, got "
                                   f"{' '.join(fields)[:80]!r}", listing)
    times = _seconds_to_us_many([f[0] for _, f in rows], [no for no, _ in rows], listing)
    if width == 1:
        paths = png_frames(image_dir)
        if len(paths) != len(rows):
            raise CorruptFileError(f"holds {len(rows)} times (one per line) but {image_dir.name}/ holds {len(paths)} "
                                   "PNG frames", listing)
        return paths, times
    names = [fields[1] if view == "raw" else f"{image_dir.name}/{Path(fields[1]).name}" for _, fields in rows]
    paths = [folder / name for name in names]
    for (no, _), name, image in zip(rows, names, paths):
        if not image.is_file():
            raise FedetrError(f"line {no}: image {name!r} is missing", listing)
    return paths, times


def _seconds_to_us_many(texts: list[str], line_nos: list[int], path: Path) -> np.ndarray:
    """:func:`_seconds_to_us` of many texts: plain ``digits[.digits]`` vectorised (half up at the
    7th decimal, as exact decimal rounding), anything else (signs, exponents) one by one."""
    whole, _, frac = np.char.partition(np.array(texts, dtype=str), ".").T if texts else (np.array([], str),) * 3
    plain = (np.char.str_len(whole) > 0) & (np.char.str_len(whole) <= 12) & np.char.isdigit(whole) \
        & (np.char.isdigit(frac) | (np.char.str_len(frac) == 0))
    out = np.zeros(len(texts), np.int64)
    if plain.any():
        seven = np.char.ljust(frac[plain], 7, "0").astype("U7").astype(np.int64)  # 7 decimals, cut after
        out[plain] = whole[plain].astype(np.int64) * 1_000_000 + seven // 10 + (seven % 10 >= 5)
    for k in np.flatnonzero(~plain):
        out[k] = _seconds_to_us(texts[k], path, line_nos[k])
    return out


def _read_imu(folder: Path) -> np.ndarray | None:
    path = folder / "imu.txt"
    if not path.exists():
        return None
    rows = _read_lines(path)
    for no, fields in rows:
        if len(fields) != 7:
            raise CorruptFileError(f"line {no}: expected 't ax ay az gx gy gz', got {len(fields)} fields", path)
    imu = np.zeros(len(rows), dtype=IMU_DTYPE)
    imu["t"] = _seconds_to_us_many([f[0] for _, f in rows], [no for no, _ in rows], path)
    try:
        vals = np.array([f[1:] for _, f in rows], dtype=np.float64).reshape(len(rows), 6)
    except ValueError:
        no = next(no for no, f in rows if not all(_is_number(v) for v in f[1:]))
        raise CorruptFileError(f"line {no}: IMU values are not numbers", path) from None
    for j, name in enumerate(("ax", "ay", "az")):
        imu[name] = vals[:, j] / G
    for j, name in enumerate(("gx", "gy", "gz")):
        imu[name] = np.degrees(vals[:, 3 + j])
    return imu


def read_ec_calibration(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """``(camera matrix [3, 3], distortion [5])`` of an EC ``calib.txt``: ``fx fy cx cy k1 k2 p1 p2 [k3]``
    (pixels; OpenCV's radial-tangential model, the one deep_ev_tracker undistorts the EC sequences with)."""
    path = Path(path)
    try:
        values = [float(v) for v in path.read_text().split()]
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CorruptFileError(f"not an EC calibration (fx fy cx cy k1 k2 p1 p2 [k3]): {exc}", path) from None
    if len(values) not in (8, 9) or not np.all(np.isfinite(values)) or values[0] <= 0 or values[1] <= 0:
        raise CorruptFileError(f"an EC calibration holds fx fy cx cy k1 k2 p1 p2 [k3] (fx, fy > 0), not "
                               f"{len(values)} numbers {values[:9]}", path)
    fx, fy, cx, cy = values[:4]
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), np.array((values[4:] + [0.0])[:5])


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def read_ec(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
            relative: bool = False, camera: str | None = None) -> Recording:
    """Read an EC dataset folder (or the path of its ``events.txt``), optionally only
    ``[t_start_us, t_end_us)`` (µs; from the first time stamp with ``relative``; None: unbounded);
    ``camera``: the folder's view (:data:`VIEWS`, default ``raw``).

    A range read equals :meth:`Recording.slice` of the whole folder. Where the sensor size is known
    without the events (frames, ``sensor_size.txt``) it parses only the range's lines of the
    time-sorted events file and decodes only its images; otherwise it reads everything, then slices.
    """
    folder, ev_path, frame_list, imu = _open_folder(path, camera)
    has_frames = frame_list is not None and len(frame_list[0]) > 0
    if (t_start_us is not None or t_end_us is not None) and _size_without_events(folder, frame_list):
        if relative:
            head = _times_from(_map(ev_path), 0, ev_path, HEAD_EVENTS)
            base = earliest_time_us((ordered_start_us(head), frame_list[1][0] if has_frames else None,
                                     imu["t"][0] if imu is not None and len(imu) else None), folder)
            t_start_us, t_end_us = offset_range(base, t_start_us, t_end_us)
        return _assemble(folder, ev_path, read_events_txt_range(ev_path, *widened_range(t_start_us, t_end_us)),
                         frame_list, imu, t_start_us, t_end_us)
    return _assemble(folder, ev_path, read_events_txt(ev_path), frame_list, imu).cut(t_start_us, t_end_us,
                                                                                     relative=relative)


def _open_folder(path: str | Path, camera: str | None = None):
    """``(folder, events file, frame list or None, IMU samples or None)`` of an EC folder (or of
    the path of its ``events.txt``) in the view ``camera`` (:data:`VIEWS`; None: ``raw``)."""
    folder = Path(path)
    if folder.name == "events.txt" and folder.is_file():
        folder = folder.parent
    view = "raw" if camera is None else camera
    if view not in VIEWS:
        raise FedetrError(f"an EC folder's views are {' and '.join(map(repr, VIEWS))}, not {camera!r}", folder)
    ev_path = folder / VIEWS[view][0]
    if not (folder / "events.txt").is_file():
        raise UnknownFormatError("is not an EC dataset folder: events.txt is missing", folder)
    missing = [] if view == "raw" else missing_view_files(folder, VIEWS[view])
    if missing:
        raise FedetrError(f"has no {view} view: {' and '.join(missing)} missing (deep_ev_tracker's rectify_ec.py "
                          "writes them)", folder)
    return folder, ev_path, _frame_list(folder, view), _read_imu(folder)


def missing_view_files(folder: Path, view: tuple[str, str]) -> list[str]:
    """Which of a view's ``(events file, image folder)`` ``folder`` lacks (the folder with a ``/``)."""
    return [name for name in (view[0], view[1] + "/") if not (folder / name).exists()]


def _size_without_events(folder: Path, frame_list) -> bool:
    """Whether the folder tells its sensor size without its events: by frames or ``sensor_size.txt``."""
    return (frame_list is not None and len(frame_list[0]) > 0) or (folder / "sensor_size.txt").exists()


class EcRangeReader:
    """Range reads of one EC folder that parse its ``images.txt`` and ``imu.txt`` once, not at every
    read (for a long recording ``imu.txt`` is most of a short range's time;
    :func:`fedetr.io.stream.stream_recording` reads a folder this way). ``reader(t_start_us, t_end_us)``
    equals :func:`read_ec` of that range where the folder has frames or ``sensor_size.txt``."""

    def __init__(self, path: str | Path, camera: str | None = None):
        self.folder, self._events_txt, self._frame_list, self._imu = _open_folder(path, camera)
        self.size_without_events = _size_without_events(self.folder, self._frame_list)

    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        events = read_events_txt_range(self._events_txt, *widened_range(t_start_us, t_end_us))
        return _assemble(self.folder, self._events_txt, events, self._frame_list, self._imu, t_start_us, t_end_us)


def _assemble(folder: Path, ev_path: Path, events: np.ndarray, frame_list, imu, t_start_us=None,
              t_end_us=None) -> Recording:
    """The Recording of ``events`` (of ``ev_path``, in file order) and the frames and IMU samples of
    ``[t_start_us, t_end_us)``."""
    events, repair = time_ordered(events, ev_path, t_start_us, t_end_us)
    frames = None if frame_list is None else load_frames_between(*frame_list, t_start_us, t_end_us)
    if imu is not None:
        imu = imu[time_slice(imu["t"], t_start_us, t_end_us)]
    size_file = folder / "sensor_size.txt"
    if frames is not None:
        size, size_from = (frames.images.shape[2], frames.images.shape[1]), "frames"
    elif size_file.exists():
        try:
            w, h = (int(v) for v in size_file.read_text().split())
        except ValueError:
            raise CorruptFileError("expected 'width height'", size_file) from None
        size, size_from = (w, h), "sensor_size.txt"
    elif not len(events) or (events["x"].max() < EC_SENSOR[0] and events["y"].max() < EC_SENSOR[1]):
        size, size_from = EC_SENSOR, "default"
    else:
        size, size_from = events_extent(events), "events"
    meta = {"source": str(folder), "format": "ec", "sensor_size_from": size_from}
    if ev_path.name != VIEWS["raw"][0]:
        meta["camera"] = next(view for view, (name, _) in VIEWS.items() if name == ev_path.name)
    if repair:
        meta["event_repair"] = repair
    return Recording(events=events, sensor_size=size, frames=frames, imu=imu, metadata=meta)


def _fmt_seconds(t_us: np.ndarray) -> np.ndarray:
    t_us = np.asarray(t_us, np.int64)
    if len(t_us) and t_us.min() < 0:
        raise FedetrError("EC text files cannot hold negative times")
    sec = (t_us // 1_000_000).astype(str)
    frac = np.char.zfill((t_us % 1_000_000).astype(str), 6)
    return np.char.add(np.char.add(sec, "."), np.char.add(frac, "000"))


def write_ec(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` as an EC dataset folder (events.txt, images.txt + images/, imu.txt,
    sensor_size.txt), atomically: the folder appears complete or not at all.

    Frame times are the exposure ends; frames are written as PNG (float frames are rounded to uint8).
    """
    import shutil
    import tempfile

    folder = Path(path)
    if folder.exists():
        raise FedetrError("already exists; EC folders are not overwritten", folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".partial", dir=folder.parent))
    try:
        ev = rec.events
        if len(ev) and ev["t"][0] < 0:
            raise FedetrError("EC text files cannot hold negative times", folder)
        with open(tmp / "events.txt", "wb") as fh:
            block = 1 << 20
            out = np.empty(min(len(ev), block) * 48, np.uint8)  # <= 20+10+1+5+1+5+3 bytes a line
            for lo in range(0, len(ev), block):
                part = ev[lo:lo + block]
                m = _format_events(part["t"], part["x"], part["y"], part["p"], out)
                fh.write(out[:m].tobytes())
        (tmp / "sensor_size.txt").write_text(f"{rec.width} {rec.height}\n")
        if rec.frames is not None and len(rec.frames):
            import cv2

            (tmp / "images").mkdir()
            names = []
            for k, img in enumerate(rec.frames.images):
                name = f"images/frame_{k:08d}.png"
                if img.dtype != np.uint8:
                    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
                if not cv2.imwrite(str(tmp / name), img):
                    raise FedetrError(f"cannot write {name}", folder)
                names.append(name)
            ts = _fmt_seconds(rec.frames.exposure_end_us)
            (tmp / "images.txt").write_text("".join(f"{t} {n}\n" for t, n in zip(ts, names)))
        if rec.imu is not None and len(rec.imu):
            imu = rec.imu
            ts = _fmt_seconds(imu["t"])
            rows = [f"{t} {ax * G:.9g} {ay * G:.9g} {az * G:.9g} {np.radians(gx):.9g} {np.radians(gy):.9g} "
                    f"{np.radians(gz):.9g}\n"
                    for t, ax, ay, az, gx, gy, gz in zip(ts, *(imu[n].astype(np.float64) for n in IMU_DTYPE.names[1:]))]
            (tmp / "imu.txt").write_text("".join(rows))
        tmp.rename(folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder
