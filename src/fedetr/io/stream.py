"""Recordings read one piece at a time: detector steps of a long file in bounded memory.

A :class:`~fedetr.recording.Recording` holds every event in memory (16 bytes each: 14 GB for
15 minutes of a DAVIS346 at 1 Mev/s). :class:`RecordingStream` reads a recording as consecutive
time ranges of about ``piece_us`` (10 s) and hands out the same detector steps as
:meth:`Recording.intervals` of the whole range, so that :class:`~fedetr.detect.Detector` and the
FE-DeTr pipelines (:mod:`fedetr.baselines.fedetr`) run over it unchanged, with one piece in memory:

* with frames, a piece ends at its last frame's exposure end and the next starts there, holding that
  frame again as the start of its first step;
* without frames, pieces end at the start of their last window that may be incomplete: a window of
  ``interval_us`` on the grid of the first event, or of ``events_per_interval`` events counted from
  the first event (how many of the events at the piece's start time belong before the window's
  first event is carried over, so that ties split as in the whole recording).

A piece grows (doubles) until it holds a whole step; a recording ends at its range's end, or where
:data:`END_GAP_US` (10 s) or more hold no event, frame or IMU sample (event cameras' noise makes
that the end of the file in practice). The first piece grows until it holds two frames, or events
where the file has no frame stream: a file whose frame stream holds a single frame is therefore read whole, as its
steps are then event windows. (An AEDAT4 frame stream that holds no frame at all, as a DAVIS
recorded with its frames off writes, counts as none.)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from fedetr.errors import EmptyWindowError
from fedetr.recording import FrameInterval, Recording, count_window_bounds, time_slice

PIECE_US = 10_000_000
"""Default length of the time ranges a :class:`RecordingStream` reads (µs)."""

END_GAP_US = 10_000_000
"""A stream read from the file's clock has ended after this long without an event, frame or IMU
sample (µs): shorter gaps are read across."""

_PROBE_US = 1_000_000  # longer than any frame's exposure: a read of this long from the start holds the first time stamp


@dataclass
class _Piece:
    """One read: the :class:`Recording` of a range ending at ``hi`` (µs); ``final`` when nothing follows it."""

    rec: Recording
    hi: int
    final: bool


def _own(step: FrameInterval, index_offset: int = 0) -> FrameInterval:
    """``step`` with copies of its events and frame (views would keep their whole piece in memory)."""
    return replace(step, events=step.events.copy(), frame=None if step.frame is None else step.frame.copy(),
                   index=step.index + index_offset)


def _holds_a_step(rec: Recording, hi: int) -> bool:
    """Whether the first piece tells how steps are made: two frames, or events without a frame stream."""
    return len(rec.frames) >= 2 if rec.frames is not None else len(rec.events) > 0


class RecordingStream:
    """A recording read as consecutive time ranges; see the module docstring.

    Offers what the detector and :func:`fedetr.viz.overlay_frames` use of a :class:`Recording`:
    ``sensor_size``, ``width``, ``height``, ``source``, ``t_start_us``, ``steps_follow_frames``, :meth:`default_event_window`, :meth:`first_frame_interval_us`,
    :meth:`interval_count` (None: unknown before the end) and :meth:`intervals`; :meth:`pieces` hands
    out the reads themselves (``fedetr info`` sums them); ``empty`` says that the range holds no
    events, frames or IMU samples at all.

    Args:
        read: ``read(lo, hi)`` → the :class:`Recording` of ``[lo, hi)`` (µs on the file's clock), as
            :meth:`Recording.slice` of the whole file would give it.
        t_start_us: start of the range (µs, the file's clock).
        t_end_us: its end (None: the end of the recording).
        piece_us: length of each read (µs; a piece that holds no whole step grows).
    """

    def __init__(self, read: Callable[[int, int], Recording], t_start_us: int, t_end_us: int | None = None,
                 piece_us: int = PIECE_US):
        if piece_us <= 0:
            raise ValueError(f"piece_us must be positive, got {piece_us}")
        self._read, self._start, self._end, self.piece_us = read, int(t_start_us), t_end_us, int(piece_us)
        self._head: _Piece | None = self._piece(self._start, _holds_a_step)  # kept for the first pass only
        rec = self._head.rec
        self.sensor_size, self.source, self.steps_follow_frames = rec.sensor_size, rec.source, rec.steps_follow_frames
        self.empty = not rec.sample_count()  # the first piece grows to the end where the range holds nothing
        self.t_start_us = rec.t_start_us if rec.sample_count() else self._start  # the range's first time stamp
        self._event_window = rec.default_event_window()
        self._frame_interval_us = rec.first_frame_interval_us() if rec.steps_follow_frames else None

    width = property(lambda self: self.sensor_size[0])
    height = property(lambda self: self.sensor_size[1])

    def default_event_window(self) -> int:
        """As :meth:`Recording.default_event_window`."""
        return self._event_window

    def first_frame_interval_us(self, default_us: int = 25_000) -> int:
        """As :meth:`Recording.first_frame_interval_us` of the whole range."""
        return int(default_us) if self._frame_interval_us is None else self._frame_interval_us

    def hot_pixels(self, span_us: int | None = None) -> np.ndarray:
        """As :meth:`Recording.hot_pixels` of the whole range: from the first piece where it holds
        the span, else from a read of the span."""
        from fedetr.events import HOT_PIXEL_SPAN_US, hot_pixels

        end = self.t_start_us + (span_us or HOT_PIXEL_SPAN_US)
        head = self._head
        rec = head.rec if head is not None and (head.final or head.hi >= end) else self._read(
            self.t_start_us, end if self._end is None else min(end, self._end))
        return hot_pixels(rec.events_between(self.t_start_us, end), self.sensor_size)

    def interval_count(self) -> None:
        """How many steps there are: unknown before the end is read, so None."""
        return None

    def _piece(self, lo: int, whole_step: Callable[[Recording, int], bool]) -> _Piece:
        """The piece from ``lo`` (µs), doubled until ``whole_step(rec, hi)`` holds for the read of
        ``[lo, hi)`` or the end is reached: a read whose second half, :data:`END_GAP_US` or longer,
        holds nothing (a shorter gap in a recording is not taken for its end)."""
        length, before = self.piece_us, -1
        while True:
            hi = lo + length
            if self._end is not None and hi >= self._end:
                return _Piece(self._read(lo, self._end), self._end, True)
            rec = self._read(lo, hi)
            if whole_step(rec, hi):
                return _Piece(rec, hi, False)
            count = rec.sample_count()
            if count == before and length >= 2 * END_GAP_US:
                return _Piece(rec, hi, True)
            before, length = count, 2 * length

    def intervals(self, interval_us: int | None = None, events_per_interval: int | None = None,
                  max_interval_us: int | None = None) -> Iterator[FrameInterval]:
        """The detector steps of :meth:`Recording.intervals` of the whole range, read piece by piece."""
        first, self._head = self._head or self._piece(self._start, _holds_a_step), None
        next(first.rec.intervals(interval_us, events_per_interval, max_interval_us), None)  # the same checks
        if self.steps_follow_frames:
            return self._frame_steps(first)
        if events_per_interval is not None:
            return self._count_windows(first, int(events_per_interval), max_interval_us)
        return self._time_windows(first, int(interval_us or 25_000))

    def pieces(self) -> Iterator[Recording]:
        """The whole range as consecutive reads ``[lo, hi)`` of about ``piece_us`` (µs), in time order:
        every event, frame (by its exposure end) and IMU sample is in exactly one of them (an empty read
        doubles; the recording ends as for :meth:`intervals`)."""
        piece, self._head = self._head or self._piece(self._start, _holds_a_step), None
        while True:
            yield piece.rec
            if piece.final:
                return
            lo = piece.hi
            del piece
            piece = self._piece(lo, lambda rec, hi: rec.sample_count() > 0)

    # Each loop drops its piece before reading the next, and every step holds copies (see _own), so
    # that one piece is in memory at a time.

    def _frame_steps(self, piece: _Piece) -> Iterator[FrameInterval]:
        base = 0
        while True:
            yield from (_own(step, base) for step in piece.rec.frame_intervals())
            frames = piece.rec.frames
            if piece.final or not len(frames):
                return
            base, lo = base + len(frames) - 1, int(frames.exposure_end_us[-1])
            del piece, frames
            piece = self._piece(lo, lambda rec, hi: len(rec.frames) >= 2)

    def _time_windows(self, piece: _Piece, step_us: int) -> Iterator[FrameInterval]:
        """Windows ``[origin + k step, origin + (k + 1) step)`` from the first event up to the one
        holding the last; empty ones after a piece's last event wait for a later event."""
        origin, k, pending = int(piece.rec.events["t"][0]), 0, []
        while True:
            events = piece.rec.events
            last = int(events["t"][-1]) if len(events) else None
            while True:
                t0 = origin + k * step_us
                if piece.final and (last is None or t0 > last):
                    return
                if not piece.final and t0 + step_us > piece.hi:
                    break
                if last is None or t0 > last:
                    pending.append(k)
                else:
                    yield from (FrameInterval(None, events[:0], origin + j * step_us, origin + (j + 1) * step_us, j)
                                for j in pending)
                    pending = []
                    yield _own(FrameInterval(None, piece.rec.events_between(t0, t0 + step_us), t0, t0 + step_us, k))
                k += 1
            del piece, events
            piece = self._piece(origin + k * step_us, lambda rec, hi: len(rec.events) > 0)

    def _count_windows(self, piece: _Piece, n: int, max_us: int | None) -> Iterator[FrameInterval]:
        """Windows of ``n`` events counted from the first (ties in time in one window), each cut at
        ``max_us`` (None: never), as :meth:`Recording.intervals`: :func:`count_window_bounds` of each
        piece, going on from where the last one stopped."""
        start, skip, k = int(piece.rec.events["t"][0]), 0, 0
        while True:
            events = piece.rec.events
            t = events["t"]
            bounds, skip = count_window_bounds(t, start, skip, n, max_us, None if piece.final else piece.hi)
            for t0, t1 in zip(bounds[:-1], bounds[1:]):
                yield _own(FrameInterval(None, events[time_slice(t, t0, t1)], t0, t1, k))
                k += 1
            if piece.final:
                return
            start = bounds[-1]
            del piece, events, t
            piece = self._piece(start, lambda rec, hi, b=start, s=skip: len(
                count_window_bounds(rec.events["t"], b, s, n, max_us, hi)[0]) >= 2)


def stream_recording(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                     relative: bool = False, piece_us: int = PIECE_US, camera: str | None = None) -> RecordingStream:
    """A :class:`RecordingStream` over a file, with :func:`~fedetr.io.read_recording`'s range and
    ``camera`` arguments.

    Every piece is a range read of the file, which for AEDAT4, AEDAT 3.x and 2.0, HDF5 files, ROS bags and EC
    folders reads only that part (an AEDAT4 or AEDAT 3.x file's packets are walked once, an AEDAT 2.0
    file's records once, an EC folder's IMU and frame lists parsed once, a ROS bag opened and its index
    read once, for where it starts too: :class:`~fedetr.io.aedat4.Aedat4RangeReader`,
    :class:`~fedetr.io.aedat3.Aedat3RangeReader`, :class:`~fedetr.io.aedat2.Aedat2RangeReader`,
    :class:`~fedetr.io.ec.EcRangeReader`,
    :class:`~fedetr.io.rosbag.RosbagRangeReader`, :class:`~fedetr.io.rosbag.Rosbag2RangeReader`); a
    Prophesee RAW/DAT or Event Stream file is decoded once, front to back
    (:class:`~fedetr.io.prophesee.PropheseeRangeReader`), and an event list in text parsed once. A
    file whose sensor size only its events tell (an EC folder without frames or ``sensor_size.txt``, a Metavision or DSEC file
    without size attributes, an MVSEC file without images, a ROS bag whose event messages state no
    size and that has no images) is read whole once: pieces would each read the whole file, or
    disagree on the size."""
    from fedetr.io import check_camera, detect_format, read_recording

    read_file = functools.partial(read_recording, path, camera=camera)
    fmt, whole = detect_format(path), None
    bag = fmt in ("rosbag", "rosbag2")  # ROS 1, ROS 2
    check_camera(fmt, camera, path)
    if fmt == "text":  # parsed whole at every read: once
        whole = read_file()
    elif fmt in ("aedat2", "aedat3"):  # opening one walks the file once, for the origin and every piece
        from fedetr.io.aedat2 import Aedat2RangeReader
        from fedetr.io.aedat3 import Aedat3RangeReader

        read = (Aedat2RangeReader if fmt == "aedat2" else Aedat3RangeReader)(path)
    elif fmt == "ec":
        from fedetr.io.ec import EcRangeReader

        read = EcRangeReader(path, camera)
        if not read.size_without_events:  # the size needs every event: read_ec reads the folder whole anyway
            whole = read_file()
    elif bag:  # opening a bag reads its index: once, for the origin and every piece
        from fedetr.io.rosbag import open_rosbag

        read = open_rosbag(path, camera)
    if relative or t_start_us is None:
        origin = (whole.t_start_us if whole is not None else read.first_time_us() if bag or fmt in ("aedat2", "aedat3")
                  else _start_of(read_file, path))
        if relative:
            t_start_us = origin + (t_start_us or 0)
            t_end_us = None if t_end_us is None else origin + t_end_us
        else:
            t_start_us = origin
    if whole is not None:
        read = _slices_of(whole)
    elif fmt in ("prophesee", "event-stream"):
        from fedetr.io.prophesee import PropheseeRangeReader

        read = PropheseeRangeReader(path)
    elif fmt == "aedat4":
        from fedetr.io.aedat4 import Aedat4RangeReader

        read = Aedat4RangeReader(path, camera)
    elif bag:
        if read.stated_size is None:  # no message states the size: the events' extent, as below
            read = _slices_of(read(t_start_us, t_end_us))
    elif fmt not in ("ec", "aedat2", "aedat3"):
        def read(lo: int, hi: int) -> Recording:
            return read_file(t_start_us=lo, t_end_us=hi)

        if read(t_start_us, t_start_us + 1).metadata.get("sensor_size_from") == "events":
            # (Metavision or DSEC without size attributes, MVSEC without images) a range's size would be
            # its events' extent: one read of the whole range keeps it the same for every piece
            read = _slices_of(read_file(t_start_us=t_start_us, t_end_us=t_end_us))
    return RecordingStream(read, t_start_us, t_end_us, piece_us)


def recording_pieces(path: str | Path, piece_us: int = PIECE_US, camera: str | None = None) -> Iterator[Recording]:
    """The whole file (one ``camera`` of it) as :meth:`RecordingStream.pieces` of
    :func:`stream_recording`; a file that holds nothing at all (no event, frame or IMU sample to
    start from) as its one, empty, :class:`Recording`."""
    from fedetr.io import read_recording

    try:
        stream = stream_recording(path, piece_us=piece_us, camera=camera)
    except EmptyWindowError:
        return iter([read_recording(path, camera=camera)])
    return stream.pieces()


def read_ground_truth(path: str | Path) -> Recording:
    """What evaluation needs of a recording file: its sensor size and metadata (from its first piece)
    and its ground-truth homographies (only fedetr HDF5 files hold them; None without), with no
    events, frames or IMU samples, so that a long file never sits in memory whole."""
    head = next(recording_pieces(path))
    return replace(head, events=head.events[:0].copy(), frames=None, imu=None,
                   homographies=file_homographies(path))


def file_homographies(path: str | Path):
    """A recording file's ground-truth :class:`~fedetr.recording.Homographies`, read alone: only
    fedetr HDF5 files hold them (None for every other file, and for one without)."""
    from fedetr.io import detect_format
    from fedetr.io.hdf5 import read_homographies

    return read_homographies(path) if detect_format(path) == "hdf5" else None


def _slices_of(whole: Recording) -> Callable[[int, int], Recording]:
    """``read(lo, hi)``: ``whole.slice(lo, hi)``, where only the slices that hold ``whole``'s start
    report its event repair (``metadata["event_repair"]``), so that it is reported once per stream."""
    start = whole.t_start_us if whole.sample_count() else None

    def read(lo: int, hi: int) -> Recording:
        rec = whole.slice(lo, hi)
        if start is None or not lo <= start < hi:
            rec.metadata.pop("event_repair", None)
        return rec
    return read


def _start_of(read_file: Callable[..., Recording], path) -> int:
    """The recording's first time stamp (µs): the earliest of a read (``read_file(t_start_us=,
    t_end_us=, relative=)``, of the file at ``path``) of its first :data:`_PROBE_US`."""
    probe_us = _PROBE_US
    while True:
        rec = read_file(t_start_us=0, t_end_us=probe_us, relative=True)
        if rec.sample_count():
            return rec.t_start_us
        probe_us *= 16
        if probe_us > 1 << 50:
            raise EmptyWindowError("the recording holds no events, frames or IMU samples", path)
