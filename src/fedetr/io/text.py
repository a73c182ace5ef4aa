"""Event lists in text files (``.csv``, ``.txt``): what DV, Metavision, faery and v2e export.

The columns come from a header line naming them: time ``t``, ``ts``, ``timestamp`` or ``time``;
``x``; ``y``; polarity ``p``, ``pol``, ``polarity`` or ``on`` (other columns are ignored). A unit in
the time column's name (``t_us``, ``timestamp[ns]``, ``time_s``, ``t (ms)``) is obeyed; faery's
``x@W`` and ``y@H`` give the sensor size. Without a header a file holds four columns: ``t x y p``
when its first field has a decimal point (seconds: v2e, the EC dataset), otherwise integers in the
order ``t,x,y,p`` (µs; DV) or ``x,y,p,t`` (µs; Metavision's CSV export), told apart by the time
column, the one that never decreases and is not a polarity.

Times without a unit are seconds when written with a decimal point, µs otherwise. Fields are
separated by commas, semicolons, tabs or spaces; lines starting with ``#`` are comments. Polarity
1 is positive; 0 or -1 negative. The sensor size is faery's, else the events' extent. The whole
file is parsed (numpy's ``loadtxt``), then cut to the range asked for.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from fedetr.errors import CorruptFileError
from fedetr.io.ec import events_extent
from fedetr.recording import Recording, make_events, time_ordered

_NAMES = {"t": ("t", "ts", "timestamp", "time"), "x": ("x",), "y": ("y",), "p": ("p", "pol", "polarity", "on")}
"""Column role → the header names (lower case, unit and faery size stripped) that give it."""
_UNITS = {"s": 1_000_000, "sec": 1_000_000, "ms": 1_000, "us": 1, "µs": 1, "ns": 1e-3}
"""A unit in the time column's name → µs per unit."""
_HEAD_LINES = 1000
"""Lines whose columns decide the order of a file without a header."""


def read_events_text(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                     relative: bool = False) -> Recording:
    """Read an event list in a text file (see the module docstring), optionally only
    ``[t_start_us, t_end_us)`` (µs; from the first event with ``relative``; None: unbounded)."""
    path = Path(path)
    lines = _leading_lines(path)
    if not lines:
        raise CorruptFileError("no event lines (the file is empty or only comments)", path)
    first_no, first = lines[0]
    separator = next((s for s in (",", ";", "\t") if s in first), None)
    fields = _split(first, separator)
    if any(re.search(r"[a-zA-Z]", f) for f in fields):
        columns, scale, size = _header_columns(fields, path)
        data = _load(path, separator, skip=first_no, columns=max(columns.values()) + 1)
        values = _split(lines[1][1], separator) if len(lines) > 1 else []
        decimal = len(values) > columns["t"] and "." in values[columns["t"]]
    else:
        if len(fields) != 4:
            raise CorruptFileError(f"line {first_no}: {len(fields)} fields and no header line naming them "
                                   "(expected t,x,y,p or x,y,p,t; or add a header such as 't,x,y,p')", path)
        data = _load(path, separator, skip=first_no - 1, columns=4)
        decimal = "." in fields[0]
        columns = {"t": 0, "x": 1, "y": 2, "p": 3} if decimal else _headerless_order(data[:_HEAD_LINES], path)
        scale, size = None, None
    t = data[:, columns["t"]]
    if scale is None:
        scale = 1_000_000 if decimal else 1
    t_us = np.rint(t * scale) if scale != 1 else t
    x, y, p = (data[:, columns[k]] for k in ("x", "y", "p"))
    if len(t) and (not np.isfinite(t_us).all() or (x < 0).any() or (y < 0).any() or (x > 65535).any()
                   or (y > 65535).any() or (x != np.floor(x)).any() or (y != np.floor(y)).any()):
        raise CorruptFileError("times must be finite and x, y whole pixels in 0..65535", path)
    events, repair = time_ordered(make_events(t_us.astype(np.int64), x, y, p > 0), path)
    if size is None and not len(events):
        raise CorruptFileError("no events and no sensor size", path)
    meta = {"source": str(path), "format": "text", "sensor_size_from": "header" if size else "events"}
    if repair:
        meta["event_repair"] = repair
    rec = Recording(events=events, sensor_size=size or events_extent(events), metadata=meta)
    return rec.cut(t_start_us, t_end_us, relative=relative)


def _leading_lines(path: Path, count: int = 3) -> list[tuple[int, str]]:
    """The first ``count`` non-blank, non-comment lines as (1-based line number, text)."""
    found = []
    with open(path, "rb") as fh:
        for no, raw in enumerate(fh, start=1):
            text = raw.decode("utf-8", "replace").strip()
            if text and not text.startswith("#"):
                found.append((no, text))
                if len(found) == count:
                    break
    return found


def _split(line: str, separator: str | None) -> list[str]:
    return [f.strip() for f in (line.split(separator) if separator else line.split())]


def _header_columns(names: list[str], path: Path) -> tuple[dict[str, int], float | None, tuple[int, int] | None]:
    """``(role → column, µs per time unit or None, faery's sensor size or None)`` of a header line."""
    columns, scale, dims = {}, None, {}
    for i, raw in enumerate(names):
        name = raw.lower().strip("\"' ")
        faery = re.fullmatch(r"(.+)@(\d+)", name)  # faery: x@W, y@H
        if faery:
            name = faery.group(1)
        unit = re.fullmatch(r"(.+?)\s*(?:[_\[(]\s*(s|sec|ms|us|µs|ns)\s*[\])]?)", name)
        base = unit.group(1) if unit else name
        for role, choices in _NAMES.items():
            if base in choices and role not in columns:
                columns[role] = i
                if faery and role in ("x", "y"):
                    dims[role] = int(faery.group(2))
                if role == "t" and unit:
                    scale = _UNITS[unit.group(2)]
    missing = [role for role in _NAMES if role not in columns]
    if missing:
        wanted = "; ".join(f"{role}: {' / '.join(_NAMES[role])}" for role in missing)
        raise CorruptFileError(f"the header {','.join(names)!r} names no column for {wanted}", path)
    size = (dims["x"], dims["y"]) if len(dims) == 2 else None
    return columns, scale, size


def _headerless_order(head: np.ndarray, path: Path) -> dict[str, int]:
    """``t,x,y,p`` or ``x,y,p,t`` of four integer columns: the time is the one that never decreases
    and is not a polarity (0, 1, -1 only) while the other candidate is."""
    def is_time(col):
        return bool(np.all(np.diff(head[:, col]) >= 0)) and not np.isin(head[:, col], (-1, 0, 1)).all()

    def is_polarity(col):
        return bool(np.isin(head[:, col], (-1, 0, 1)).all())

    if is_time(0) and is_polarity(3) and not (is_time(3) and is_polarity(2)):
        return {"t": 0, "x": 1, "y": 2, "p": 3}
    if is_time(3) and is_polarity(2) and not (is_time(0) and is_polarity(3)):
        return {"x": 0, "y": 1, "p": 2, "t": 3}
    raise CorruptFileError("four integer columns in no order known here (t,x,y,p with t never decreasing, "
                           "or x,y,p,t): add a header line naming them, such as 't,x,y,p'", path)


def _load(path: Path, separator: str | None, *, skip: int, columns: int) -> np.ndarray:
    """``[lines, columns]`` float64 of the file's lines after the first ``skip`` (comments skipped)."""
    try:
        with warnings.catch_warnings():  # a header alone: an empty table, said by the caller
            warnings.filterwarnings("ignore", "loadtxt: input contained no data")
            data = np.loadtxt(path, delimiter=separator, comments="#", skiprows=skip, usecols=range(columns),
                              dtype=np.float64, ndmin=2)
    except ValueError as exc:
        raise CorruptFileError(f"cannot parse as event lines: {exc}", path) from None
    return data
