"""Prophesee event files: EVT 2.0 / 3.0 ``.raw`` and ``.dat``, decoded by faery (EVT 2.1 ``.raw`` by
:mod:`fedetr.io.evt21`: faery's decoder does not implement it); so are Event Stream ``.es`` files (the
ICNS format of faery and Sepia: DVS and ATIS cameras).

faery (a dependency of fedetr, imported on first use) decodes them. Time stamps are kept
absolute (faery's decoders do not shift them; nothing here subtracts the first one), so they
match the camera's trigger and IMU clocks. Trigger events are ignored.

The sensor size comes from the header (``% geometry WxH`` or ``% format ...;width=W;height=H``);
headers of older cameras have neither, and then the plugin name decides (Gen3/Gen3.1: 640x480,
Gen4/IMX636: 1280x720, GenX320: 320x320). A header that says nothing of the size (the DAT files of
the N-CARS dataset, written by Chronocam's early software) gets the events' extent, found by one
more decoding pass over the file (``metadata["sensor_size_from"]``: ``"header"`` or ``"events"``).
DAT files hold change detection events as type 0 (``Event2d``, early files) or 12 (``EventCD``).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from fedetr.errors import CorruptFileError, FedetrError
from fedetr.io.ecf import EcfTable, is_ecf_table
from fedetr.io.evt21 import is_evt21
from fedetr.io.evt21 import packets as evt21_packets
from fedetr.recording import (EVENT_DTYPE, HEAD_EVENTS, Recording, offset_range, ordered_start_us, time_ordered, time_slice,
                              widened_range)

_CODE_LIMITS = {".dat": (1 << 14, 1 << 14), ".raw": (1 << 11, 1 << 11)}
"""Largest sensor each container's address fields can describe: the size an extent pass decodes with."""
_CD_TYPES = ("cd", "2d")
"""faery's names of the DAT event types that hold change detection events (12 and 0)."""
_PLUGIN_SIZES = (("genx320", (320, 320)), ("imx636", (1280, 720)), ("gen41", (1280, 720)),
                 ("gen4", (1280, 720)), ("imx8", (320, 320)), ("gen31", (640, 480)), ("gen3", (640, 480)))


def read_header(path: Path, limit: int = 1 << 16) -> dict[str, str]:
    """The ``% key value`` header lines at the start of a Prophesee file."""
    return header_and_size(path, limit)[0]


def header_and_size(path: Path, limit: int = 1 << 16) -> tuple[dict[str, str], int]:
    """``(`` :func:`read_header` ``, bytes the header lines take)``: the data starts after its
    ``% end`` line, or at the first line that does not start with ``%``."""
    header: dict[str, str] = {}
    with open(path, "rb") as fh:
        data = fh.read(limit)
    size = 0
    for raw in data.split(b"\n"):
        if not raw.startswith(b"%"):
            break
        size += len(raw) + 1
        line = raw[1:].strip().decode("latin-1")
        if line == "end":
            break
        key, _, value = line.partition(" ")
        header[key.lower()] = value.strip()
    return header, size


def sensor_size_from_header(header: dict[str, str]) -> tuple[int, int] | None:
    """(width, height) from a Prophesee header, or None when it does not say."""
    geom = header.get("geometry")
    if geom:
        m = re.fullmatch(r"\s*(\d+)\s*x\s*(\d+)\s*", geom)
        if m:
            return int(m.group(1)), int(m.group(2))
    fmt = header.get("format", "")
    w = re.search(r"width=(\d+)", fmt)
    h = re.search(r"height=(\d+)", fmt)
    if w and h:
        return int(w.group(1)), int(h.group(1))
    if header.get("width", "").isdigit() and header.get("height", "").isdigit():  # DAT headers
        return int(header["width"]), int(header["height"])
    names = " ".join(header.get(k, "") for k in ("plugin_name", "camera_integrator_name", "sensor_generation",
                                                  "generation")).lower().replace(".", "")
    for key, size in _PLUGIN_SIZES:
        if key in names:
            return size
    return None


def _faery():
    try:
        import faery
    except ImportError:
        raise FedetrError("reading Prophesee RAW/DAT and Event Stream files needs faery, which does not "
                          "import here: pip install faery") from None
    return faery


def read_prophesee(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                   relative: bool = False) -> Recording:
    """Read a Prophesee ``.raw`` (EVT 2/2.1/3) or ``.dat`` file, or an Event Stream ``.es`` file,
    optionally only ``[t_start_us, t_end_us)``.

    With a time range (µs, the file's clock, or from its first event with ``relative``; None:
    unbounded) only its events are kept, and decoding stops at the first packet past its end (the
    files are written in time order).
    """
    reader = PropheseeRangeReader(path)
    if relative and (t_start_us is not None or t_end_us is not None):
        first = reader.first_event_us()  # the first packet's first event starts the recording
        if first is not None:
            t_start_us, t_end_us = offset_range(first, t_start_us, t_end_us)
    return reader(t_start_us, t_end_us)


class PropheseeRangeReader:
    """Range reads of one Prophesee RAW/DAT or Event Stream file that decode it once while the ranges
    move forward.

    faery's decoder cannot seek: a read whose range starts before the previous one's decodes the
    file again from its start. The decoded packets that reach a range are kept for the next read
    (:func:`fedetr.io.stream.stream_recording` reads a file this way).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.header = read_header(self.path)
        self.dims = None
        self._restart()

    def _restart(self) -> None:
        self._packets = _packets(self.path, self.header, self.dims)  # a size from the events' extent is found once
        self.format, self.dims, _ = next(self._packets)
        self._kept: list[np.ndarray] = []  # decoded packets not wholly before the last range
        self._done, self._lo = False, None

    def first_event_us(self) -> int | None:
        """The file's first event time (µs), None without events."""
        self._pull_until(lambda: bool(self._kept))
        return int(self._kept[0]["t"][0]) if self._kept else None

    def _pull_until(self, enough) -> None:
        while not self._done and not enough():
            packet = next(self._packets, None)
            if packet is None:
                self._done = True
            else:
                self._kept.append(packet[2])

    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        """The :class:`Recording` of ``[t_start_us, t_end_us)`` (µs, the file's clock; None: unbounded)."""
        lo, hi = widened_range(t_start_us, t_end_us)  # events slightly out of order are sorted in below
        if self._lo is not None and (lo is None or lo < self._lo):
            self._restart()
        self._lo = lo if lo is not None else self._lo
        if lo is not None:
            self._kept = [ev for ev in self._kept if ev["t"][-1] >= lo]
        self._pull_until(lambda: hi is not None and self._kept and self._kept[-1]["t"][0] >= hi)
        batches = [ev[time_slice(ev["t"], lo, hi)] for ev in self._kept]
        n = sum(len(b) for b in batches)
        events = np.empty(n, dtype=EVENT_DTYPE)
        pos = 0
        for b in batches:
            sl = slice(pos, pos + len(b))
            events["t"][sl] = b["t"]
            events["x"][sl] = b["x"]
            events["y"][sl] = b["y"]
            pol = b["on"] if "on" in b.dtype.names else b["payload"]  # DAT: payload 0/1
            events["p"][sl] = np.where(pol > 0, 1, -1)
            pos += len(b)
        events, repair = time_ordered(events, self.path, t_start_us, t_end_us)
        header = self.header
        meta = {"source": str(self.path), "format": self.format, "camera": header.get("plugin_name")
                or header.get("camera_integrator_name"), "header": header,
                "sensor_size_from": "header" if self.path.suffix.lower() == ".es" or sensor_size_from_header(header)
                else "events"}
        if repair:
            meta["event_repair"] = repair
        return Recording(events=events, sensor_size=(int(self.dims[0]), int(self.dims[1])), metadata=meta)


def _packets(path: Path, header: dict[str, str], size: tuple[int, int] | None = None):
    """Yield (format name, sensor dimensions, events) per non-empty packet, decoded by faery,
    after one (format name, dimensions, None) as soon as the decoder has read the header.

    The dimensions are ``size``, else the header's, else the events' extent (:func:`_events_extent`).
    faery's errors become one :class:`FedetrError` naming the file.
    """
    faery = _faery()
    suffix = path.suffix.lower()
    try:
        if suffix == ".es":
            yield from _event_stream_packets(faery, path)
            return
        size = size or sensor_size_from_header(header) or _events_extent(path, header)
        if suffix != ".dat" and is_evt21(header):  # faery 0.7 panics on EVT 2.1: decoded here
            yield "prophesee-evt2.1", size, None
            yield from (("prophesee-evt2.1", size, ev) for ev in evt21_packets(path, size, header_and_size(path)[1]))
            return
        is_dat = suffix == ".dat"
        dec = faery.dat.Decoder(path, size, None) if is_dat else faery.evt.Decoder(path, size, None)
        with dec as decoder:
            name, dims = f"prophesee-{decoder.version}", decoder.dimensions
            if is_dat and decoder.event_type not in _CD_TYPES:
                raise FedetrError(f"DAT file holds {decoder.event_type!r} events, not 'cd' (change detection)", path)
            yield name, dims, None
            for packet in decoder:
                ev = packet if is_dat else packet.get("events")
                if ev is not None and len(ev):
                    yield name, dims, ev
    except FedetrError:
        raise
    except (RuntimeError, OSError) as exc:  # faery's errors (its Event Stream decoder raises OSError too)
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if "no size information" in msg:
            raise FedetrError("the header does not give the sensor size (no 'geometry' or 'format' line, "
                              "unknown plugin)", path) from None
        kind = "Event Stream" if suffix == ".es" else "Prophesee"
        raise CorruptFileError(f"faery cannot decode this {kind} file (truncated or corrupt?): {msg}",
                               path) from None
    except BaseException as exc:  # a Rust panic in faery is a BaseException (pyo3's PanicException)
        if type(exc).__name__ != "PanicException":
            raise
        raise CorruptFileError(f"faery cannot decode this file (it stopped: {str(exc).splitlines()[0][:120]})",
                               path) from None


def _events_extent(path: Path, header: dict[str, str]) -> tuple[int, int]:
    """``(1 + largest x, 1 + largest y)`` of a RAW/DAT file's events (pixels), decoded once at the
    largest size its format can address: for headers that do not give the sensor size."""
    width = height = 0
    for _, _, events in _packets(path, header, _CODE_LIMITS.get(path.suffix.lower(), _CODE_LIMITS[".raw"])):
        if events is not None:
            width, height = max(width, int(events["x"].max()) + 1), max(height, int(events["y"].max()) + 1)
    if not width:
        raise FedetrError("the header does not give the sensor size (no 'geometry' or 'format' line, unknown "
                          "plugin) and the file holds no events to take it from", path)
    return width, height


def _event_stream_packets(faery, path: Path):
    """:func:`_packets` of an Event Stream ``.es`` file (DVS or ATIS; times as stored, from 0 µs).

    faery's stream turns the format's bottom-left origin into the usual top-left one and drops
    ATIS exposure measurements (grey levels), keeping the change detection events."""
    with faery.es.Decoder(path, 0) as decoder:
        kind, dims, name = decoder.event_type, decoder.dimensions, f"event-stream-{decoder.version}"
    if kind not in ("dvs", "atis"):
        raise FedetrError(f"Event Stream file holds {kind!r} events, not DVS or ATIS change detection", path)
    yield name, dims, None
    for ev in faery.events_stream_from_file(path):
        if len(ev):
            yield name, dims, ev


def is_prophesee_hdf5(path: str | Path) -> bool:
    """Whether ``path`` is a Metavision HDF5 event file (a ``/CD/events`` table)."""
    import h5py

    from fedetr.io.hdf5 import probe_hdf5

    return probe_hdf5(path, lambda f: isinstance(f.get("CD/events"), h5py.Dataset))


def read_prophesee_hdf5(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                        relative: bool = False) -> Recording:
    """Read a Metavision HDF5 event file: the ``/CD/events`` table (x, y, p 0/1, t µs), optionally
    only ``[t_start_us, t_end_us)`` (µs; from the first event with ``relative``; None: unbounded).

    Metavision compresses it with its ECF codec: where Prophesee's ``hdf5_ecf`` plugin is not
    installed, the chunks are decoded here (:mod:`fedetr.io.ecf`; a range read decodes only the
    chunks that may hold the range). The sensor size comes from the
    root attributes (``geometry`` ``WxH``, ``width``/``height`` or the camera generation, as in RAW
    headers), else from the events' extent (``metadata["sensor_size_from"]``). A range read bisects
    the time-sorted table and reads only the range's rows, where the attributes give the size
    (otherwise the size needs every event: the table is read whole, then sliced).
    """
    from fedetr.io.dsec import first_at_or_after
    from fedetr.io.ec import events_extent
    from fedetr.io.hdf5 import read_hdf5_file

    path = Path(path)

    def read(f):
        table = f["CD/events"]
        missing = [k for k in ("x", "y", "p", "t") if k not in (table.dtype.names or ())]
        if missing:
            raise CorruptFileError(f"/CD/events lacks the field(s) {', '.join(missing)}", path)
        ecf = EcfTable(table, path) if is_ecf_table(table) and not table.id.get_create_plist().all_filters_avail() \
            else None
        attrs = {k.lower(): (v.decode() if isinstance(v, bytes) else str(v)) for k, v in f.attrs.items()}
        bisect = (t_start_us is not None or t_end_us is not None) and sensor_size_from_header(attrs) and len(table) > 0
        if not bisect:
            return (ecf.decode() if ecf else table[()]), attrs, None
        start, end = t_start_us, t_end_us
        if relative:
            head = ecf.head_times(HEAD_EVENTS) if ecf else table.fields("t")[:HEAD_EVENTS]
            start, end = offset_range(ordered_start_us(head), t_start_us, t_end_us)
        lo_us, hi_us = widened_range(start, end)  # events slightly out of order are sorted in below
        rows = ecf.between(lo_us, hi_us) if ecf else table  # ECF: the decoded chunks that may hold the range
        t = rows["t"] if ecf else table.fields("t")
        n = len(rows)
        lo = 0 if lo_us is None else first_at_or_after(t, lo_us, 0, n)
        hi = n if hi_us is None else max(lo, first_at_or_after(t, hi_us, lo, n))
        return rows[lo:hi], attrs, (start, end)

    rows, attrs, bisected_range = read_hdf5_file(path, read, "Metavision")
    events = np.empty(len(rows), dtype=EVENT_DTYPE)
    events["t"], events["x"], events["y"] = rows["t"], rows["x"], rows["y"]
    events["p"] = np.where(rows["p"] > 0, 1, -1)
    events, repair = time_ordered(events, path, *(bisected_range or (None, None)))
    size = sensor_size_from_header(attrs)
    if size is None and not len(events):
        raise CorruptFileError("no events and no sensor size in the attributes", path)
    meta = {"source": str(path), "format": "prophesee-hdf5", "camera": attrs.get("plugin_name")
            or attrs.get("camera_integrator_name"), "sensor_size_from": "attributes" if size else "events"}
    if repair:
        meta["event_repair"] = repair
    rec = Recording(events=events, sensor_size=size or events_extent(events), metadata=meta)
    return rec if bisected_range else rec.cut(t_start_us, t_end_us, relative=relative)
