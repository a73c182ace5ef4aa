"""The one data type every stage consumes and produces: :class:`Recording`.

Units: time in microseconds (int64), coordinates in pixels, sensor size as ``(width, height)``.
Events are a structured numpy array of :data:`EVENT_DTYPE`, sorted by time; slicing by time is a
binary search (O(log n)) and returns views, never copies.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field, replace
from typing import Iterator

import numpy as np

from fedetr.errors import ConfigError, EmptyWindowError, InvalidRecordingError, RepairedDataWarning

EVENT_DTYPE = np.dtype([("t", "<i8"), ("x", "<u2"), ("y", "<u2"), ("p", "i1")], align=True)
"""Events: ``t`` µs, ``x``/``y`` pixels, ``p`` polarity in {-1, +1}. Aligned (16 bytes per event) so
that field views can be passed to compiled kernels."""

IMU_DTYPE = np.dtype(
    [("t", "<i8"), ("ax", "<f4"), ("ay", "<f4"), ("az", "<f4"), ("gx", "<f4"), ("gy", "<f4"), ("gz", "<f4")]
)
"""IMU samples: ``t`` µs, accelerometer in g, gyroscope in deg/s (as DAVIS/DVXplorer report them)."""


def make_events(t, x, y, p) -> np.ndarray:
    """Pack columns into an :data:`EVENT_DTYPE` array. ``p`` may be {0,1}/bool (mapped to -1/+1) or {-1,+1}."""
    p = np.asarray(p)
    events = np.empty(len(p), dtype=EVENT_DTYPE)
    events["t"] = t
    events["x"] = x
    events["y"] = y
    if p.dtype == bool or (p.size and p.min() >= 0):
        events["p"] = np.where(p.astype(bool), 1, -1)
    else:
        events["p"] = p
    return events


EVENTS_PER_PIXEL = 0.5
"""Default detector window of recordings without frames, in events per sensor pixel: the best of
0.1 / 0.25 / 0.5 / 1 / 2 on synthetic sequences without frames (``benchmarks/frameless.py``)."""
MAX_EVENT_WINDOW_US = 200_000
"""Longest detector window of recordings without frames (µs): a window of :data:`EVENTS_PER_PIXEL`
events is cut there when the events come slowly (a large sensor that sees a small or slow scene)."""


def check_event_window(interval_us: int | None, events_per_interval: int | None,
                       max_interval_us: int | None = None) -> None:
    """Raise :class:`ConfigError` unless at most one of the two event-window options is given, positive
    (``max_interval_us`` only with ``events_per_interval``)."""
    if interval_us is not None and events_per_interval is not None:
        raise ConfigError("give interval_us or events_per_interval, not both")
    if max_interval_us is not None and events_per_interval is None:
        raise ConfigError("max_interval_us caps windows of events_per_interval events; give that too")
    if any(v is not None and v <= 0 for v in (interval_us, events_per_interval, max_interval_us)):
        raise ConfigError(f"event windows must be positive, got interval_us={interval_us}, "
                          f"events_per_interval={events_per_interval}, max_interval_us={max_interval_us}")


def count_window_bounds(t: np.ndarray, start_us: int, skip: int, n: int, max_us: int | None,
                        known_until_us: int | None) -> tuple[list[int], int]:
    """Bounds ``[start_us, b1, b2, ...]`` (µs) of consecutive windows of ``n`` events, each cut at
    ``max_us`` if it would last longer (None: never), over sorted event times ``t`` (µs) that hold
    every event from ``start_us`` up to ``known_until_us`` (None: to the recording's end, where the
    last window ends after the last event).

    Counting starts ``skip`` events after the first event at or after ``start_us``: a window's end is
    the time of its ``n``-th event after its first, so events tied with it open the next window,
    which counts on from that event (a window without events of its own, all tied, is dropped). A
    window cut at ``max_us`` ends where no event need be, and the next counts afresh. Returns the
    bounds and the ``skip`` at the last one, where the windows of a later read go on.
    """
    bounds, b = [int(start_us)], int(start_us)
    j = int(np.searchsorted(t, b, side="left")) + int(skip)
    if max_us is None:  # every n-th event from the j-th: one vectorised pass
        at = np.arange(j, len(t), n)
        ends = t[at[1:]] if known_until_us is not None or not len(at) else np.append(t[at[1:]], t[-1] + 1)
        bounds += np.unique(ends[ends > b]).tolist()
        return bounds, (int(at[-1]) if len(at) else j) - int(np.searchsorted(t, bounds[-1], side="left"))
    last = int(t[-1]) if len(t) else None
    while True:
        count = int(t[j + n]) if j + n < len(t) else None
        cap = b + int(max_us)
        if count is not None and count <= cap:
            if count > b:
                bounds.append(count)
                b = count
            j += n
            continue
        # cut at the cap where the n-th event comes later and an event at or after the cap shows
        # that the recording goes on (else a later read, or the recording's end, decides)
        if count is not None or (last is not None and cap <= last):
            bounds.append(cap)
            b, j = cap, int(np.searchsorted(t, cap, side="left"))
            continue
        if known_until_us is None and last is not None and b <= last:  # the last window, up to the last event
            bounds.append(last + 1)
            j = len(t)
        break
    return bounds, j - int(np.searchsorted(t, bounds[-1], side="left"))


@dataclass
class Frames:
    """Intensity frames with their exposure windows.

    Attributes:
        images: ``[M, H, W]`` uint8 (or float32 in 0..255) grey levels.
        exposure_start_us: ``[M]`` int64, start of each exposure (µs).
        exposure_end_us: ``[M]`` int64, end of each exposure (µs); frame time is the end.
    """

    images: np.ndarray
    exposure_start_us: np.ndarray
    exposure_end_us: np.ndarray

    def __post_init__(self):
        self.exposure_start_us = np.asarray(self.exposure_start_us, dtype=np.int64)
        self.exposure_end_us = np.asarray(self.exposure_end_us, dtype=np.int64)

    def __len__(self) -> int:
        return len(self.images)

    @property
    def exposure_us(self) -> np.ndarray:
        """``[M]`` int64 exposure durations (µs)."""
        return self.exposure_end_us - self.exposure_start_us

    def take(self, index) -> "Frames":
        """The frames selected by a slice or index array."""
        return Frames(self.images[index], self.exposure_start_us[index], self.exposure_end_us[index])


@dataclass
class Homographies:
    """Ground-truth planar motion sampled densely in time (synthetic recordings).

    ``H[k]`` maps pixel coordinates of the reference plane image to sensor pixel coordinates at
    time ``t_us[k]``. Samples are dense (every simulator sub-frame, image motion <= 1 px apart), so
    linear interpolation of the normalised matrices between samples is accurate to well below 0.1 px.

    Attributes:
        t_us: ``[K]`` int64 sample times (µs), strictly increasing.
        H: ``[K, 3, 3]`` float64 homographies, ``H[k, 2, 2] == 1``.
    """

    t_us: np.ndarray
    H: np.ndarray

    def at(self, t_us) -> np.ndarray:
        """Reference-to-image homographies at times ``t_us`` (scalar or ``[N]``): ``[3,3]`` or ``[N,3,3]``."""
        t = np.asarray(t_us, dtype=np.float64)
        flat = self.H.reshape(len(self.H), 9)
        out = np.stack([np.interp(t.ravel(), self.t_us, flat[:, j]) for j in range(9)], axis=-1)
        return out.reshape(t.shape + (3, 3))

    def between(self, t_from_us, t_to_us) -> np.ndarray:
        """Homography mapping image pixels at ``t_from_us`` to image pixels at ``t_to_us`` (``[...,3,3]``)."""
        h = self.at(t_to_us) @ np.linalg.inv(self.at(t_from_us))
        return h / h[..., 2:3, 2:3]

    def slice(self, t_start_us: int, t_end_us: int) -> "Homographies":
        """Samples in ``[t_start_us, t_end_us]`` plus one on each side, so :meth:`at` stays exact inside."""
        lo = max(int(np.searchsorted(self.t_us, t_start_us, "right")) - 1, 0)
        hi = min(int(np.searchsorted(self.t_us, t_end_us, "left")) + 1, len(self.t_us))
        return Homographies(self.t_us[lo:hi], self.H[lo:hi])


def time_slice(t_us: np.ndarray, t_start_us: int | None = None, t_end_us: int | None = None) -> slice:
    """The indices of sorted times ``t_us`` (µs) with ``t_start_us <= t < t_end_us`` (None: unbounded),
    found by binary search."""
    lo = 0 if t_start_us is None else int(np.searchsorted(t_us, t_start_us, side="left"))
    hi = len(t_us) if t_end_us is None else int(np.searchsorted(t_us, t_end_us, side="left"))
    return slice(lo, max(lo, hi))


REORDER_TOLERANCE_US = 50_000
"""How far (µs) an event may lie behind an earlier one and still be sorted into place on reading.
Cameras' drivers deliver packets slightly out of order (iniVation's USB packets, ROS messages), a
few ms at most; DAVIS recordings also hold single events whose clock jumped 0.1 to 1 s back
(uzh-rpg/rpg_dvs_ros#57), which libcaer and jAER drop. 50 ms lies between the two."""

_MOST_DROPPED = 1e-3  # more events than this share (or than 1) that far off: the file is not repairable


FRAME_REACH_US = 1_000_000
"""How far before a range (µs) a reader of a file whose frames are stored as their samples or
start times decodes, for the frames whose exposure ends in the range (AEDAT 2.0 and 3.x): their
reads began before it. A frame whose reads began earlier than this is missed."""


def widened_range(t_start_us: int | None, t_end_us: int | None,
                  margin_us: int = REORDER_TOLERANCE_US) -> tuple[int | None, int | None]:
    """``[t_start_us, t_end_us)`` widened by ``margin_us`` on both sides (µs; None stays unbounded):
    what a range read decodes so that no event moved by :func:`time_ordered` is missed."""
    return (None if t_start_us is None else int(t_start_us) - margin_us,
            None if t_end_us is None else int(t_end_us) + margin_us)


def _off_clock(t: np.ndarray, tolerance_us: int) -> np.ndarray:
    """Mask of the times ``t`` (µs, file order) that :func:`time_ordered` drops: more than
    ``tolerance_us`` off the time at their own index in the sorted stream, and not fitting the times
    of their neighbours that are not."""
    off = np.abs(t - np.sort(t)) > tolerance_us
    # An event off the clock also flags the event at its place in the sorted order: keep the flagged
    # events whose time fits those of their unflagged neighbours.
    flagged, clean = np.flatnonzero(off), np.flatnonzero(~off)
    if len(flagged) and len(clean):
        at = np.searchsorted(clean, flagged)
        before, after = t[clean[np.maximum(at - 1, 0)]], t[clean[np.minimum(at, len(clean) - 1)]]
        fits = ((t[flagged] >= np.minimum(before, after) - tolerance_us)
                & (t[flagged] <= np.maximum(before, after) + tolerance_us))
        off[flagged[fits]] = False
    return off


HEAD_EVENTS = 1 << 16
"""How many of a file's first events a relative range read looks at to find where its stream starts."""


def ordered_start_us(head_t: np.ndarray, tolerance_us: int = REORDER_TOLERANCE_US) -> int | None:
    """Where the time-ordered stream starts (µs), judged from the times of its first events in file
    order (:data:`HEAD_EVENTS` of them suffice): their earliest time that :func:`time_ordered` keeps,
    so that stale events left from before the camera's clock started do not move the origin of a
    relative range read. None without events."""
    if not len(head_t):
        return None
    kept = head_t[~_off_clock(head_t, tolerance_us)]
    return int((kept if len(kept) else head_t).min())


def _in_range(t_start_us: int | None, t_end_us: int | None):
    """``mask(t)``: whether times ``t`` (µs) lie in ``[t_start_us, t_end_us)`` (None: unbounded)."""
    lo = -np.inf if t_start_us is None else t_start_us
    hi = np.inf if t_end_us is None else t_end_us
    return lambda t: (t >= lo) & (t < hi)


def time_ordered(events: np.ndarray, source=None, t_start_us: int | None = None, t_end_us: int | None = None,
                 tolerance_us: int = REORDER_TOLERANCE_US) -> tuple[np.ndarray, dict]:
    """Events as read from a file, time-sorted and cut to ``[t_start_us, t_end_us)`` (µs; None: unbounded).

    Sorted input comes back as it is (a view). Otherwise each event is compared with the time at its
    own index in the sorted stream: a late packet moves its events by its delay only, up to
    ``tolerance_us``, and they are sorted into place (stable). An event further off that fits none
    of its neighbours' times (a time stamp that jumped back or forward, stale data from before the
    camera's clock started) is dropped. When more than 0.1 % of the events (and more than one) are
    dropped, the clock was reset or recordings were joined: :class:`InvalidRecordingError` names
    the first such event.
    A repair is reported as a :class:`RepairedDataWarning` naming ``source``.

    Returns:
        ``(events, repair)``: ``repair`` is empty where the range needed none, else ``{"time_breaks":
        events of the range whose time went back, "dropped": events dropped after a kept event of
        the range (in file order), "tolerance_us": tolerance_us}``.
    """
    t = events["t"]
    if not len(t) or not np.any(t[1:] < t[:-1]):
        return events[time_slice(t, t_start_us, t_end_us)], {}
    off = _off_clock(t, tolerance_us)
    dropped = int(np.count_nonzero(off))
    if dropped > max(1, _MOST_DROPPED * len(t)):
        first = int(np.argmax(off))
        raise InvalidRecordingError(
            f"{dropped} events lie more than {tolerance_us} µs off the time order, the first at event {first} "
            f"(t = {int(t[first])} µs): a clock reset or joined recordings, which fedetr does not split", source)
    out = events[~off] if dropped else events
    tk = out["t"]
    # what is reported is this range's: events in it that went back, and dropped events whose
    # last kept event before them (in file order) is in it, so that consecutive range reads, whose
    # reads overlap, each count a repair once
    in_range = _in_range(t_start_us, t_end_us)
    breaks = int(np.count_nonzero(in_range(tk[1:][tk[1:] < tk[:-1]])))
    if dropped:
        kept_before = np.searchsorted(np.flatnonzero(~off), np.flatnonzero(off)) - 1
        dropped = int(np.count_nonzero(in_range(tk[np.maximum(kept_before, 0)])))
    out = out[np.argsort(tk, kind="stable")]
    if not breaks and not dropped:
        return out[time_slice(out["t"], t_start_us, t_end_us)], {}
    done = ([f"event times went back at {breaks} place(s) and were sorted"] if breaks else []) + (
        [f"{dropped} event(s) more than {tolerance_us} µs off the clock were dropped"] if dropped else [])
    warnings.warn(f"{source}: {'; '.join(done)}", RepairedDataWarning, stacklevel=2)
    return out[time_slice(out["t"], t_start_us, t_end_us)], {"time_breaks": breaks, "dropped": dropped,
                                                             "tolerance_us": tolerance_us}


BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")
"""Colour filter mosaics by their top-left 2x2 block read row by row (ROS's ``bayer_rggb8`` is ``"RGGB"``)."""


def mosaic_to_grey(mosaic: np.ndarray, pattern: str | None = None) -> np.ndarray:
    """``[H, W]`` grey levels (same dtype, uint8 or uint16) of a colour sensor's raw ``[H, W]`` mosaic.

    With a known ``pattern`` (:data:`BAYER_PATTERNS`) OpenCV demosaics it and converts the colour to
    grey. With ``pattern=None`` (a colour camera whose mosaic the file does not tell, or one with
    white pixels) a binomial 3x3 filter, ``[1 2 1]^T [1 2 1] / 16``, averages every 2x2 block of any
    mosaic alike: a quarter red, half green, a quarter blue at every pixel, slightly blurred. Left as
    it is, the mosaic's pixel-to-pixel checker would look like texture everywhere.
    """
    import cv2

    mosaic = np.ascontiguousarray(mosaic)
    if pattern is None:
        kernel = np.array([1.0, 2.0, 1.0]) / 4.0
        grey = cv2.sepFilter2D(mosaic.astype(np.float32), -1, kernel, kernel, borderType=cv2.BORDER_REFLECT_101)
        return np.clip(np.rint(grey), 0, np.iinfo(mosaic.dtype).max).astype(mosaic.dtype)
    # OpenCV names a mosaic by the second row's second and third pixels: RGGB is its "BayerBG"
    code = {"RGGB": cv2.COLOR_BayerBG2GRAY, "BGGR": cv2.COLOR_BayerRG2GRAY, "GRBG": cv2.COLOR_BayerGB2GRAY,
            "GBRG": cv2.COLOR_BayerGR2GRAY}[pattern]
    return cv2.cvtColor(mosaic, code)


def frames_in_order(frames: Frames, source=None) -> tuple[Frames, dict]:
    """Frames as read from a file, in order of exposure end, one per end time.

    Recorded frame streams can hold a frame twice (a republished image, merged bag topics) or out of
    order (header stamps against arrival order). Frames are sorted by exposure end (stable); of
    frames ending at the same µs the first read is kept. A repair is reported as one
    :class:`RepairedDataWarning` naming ``source``.

    Returns:
        ``(frames, repair)``: ``frames`` unchanged and ``{}`` where none was needed, else
        ``{"time_breaks": places where the end time went back, "dropped": frames dropped}``.
    """
    ends = frames.exposure_end_us
    if len(ends) < 2 or np.all(ends[1:] > ends[:-1]):
        return frames, {}
    order = np.argsort(ends, kind="stable")
    keep = order[np.r_[True, ends[order][1:] > ends[order][:-1]]]
    repair = {"time_breaks": int(np.count_nonzero(ends[1:] < ends[:-1])), "dropped": len(ends) - len(keep)}
    done = ([f"frame times went back at {repair['time_breaks']} place(s) and were sorted"]
            if repair["time_breaks"] else []) + (
        [f"{repair['dropped']} frame(s) ending at the same µs as an earlier one were dropped"]
        if repair["dropped"] else [])
    warnings.warn(f"{source}: {'; '.join(done)}", RepairedDataWarning, stacklevel=2)
    return frames.take(keep), repair


def earliest_time_us(candidates, source=None) -> int:
    """The earliest of ``candidates`` (first time stamps of a recording's streams, µs; None for an
    empty stream): the recording's start. Raises :class:`EmptyWindowError` when every one is None."""
    times = [int(t) for t in candidates if t is not None]
    if not times:
        raise EmptyWindowError("the recording holds no events, frames or IMU samples", source)
    return min(times)


def offset_range(base_us: int, t_start_us: int | None, t_end_us: int | None) -> tuple[int | None, int | None]:
    """A time range counted from ``base_us`` moved onto the clock of ``base_us`` (µs; None stays unbounded)."""
    return (None if t_start_us is None else base_us + int(t_start_us),
            None if t_end_us is None else base_us + int(t_end_us))


@dataclass
class FrameInterval:
    """One detector step: a frame and the events of its window ``[t_start_us, t_end_us)``.

    ``frame`` is ``[H, W]`` (None for event-only recordings); ``t_end_us`` is the end of the frame's
    exposure; ``index`` is the frame's index in the recording; ``frame_time_us`` the middle of the
    frame's exposure (µs; None without a frame), the instant its image shows.
    """

    frame: np.ndarray | None
    events: np.ndarray
    t_start_us: int
    t_end_us: int
    index: int
    frame_time_us: int | None = None


@dataclass
class Recording:
    """Events, frames, IMU and ground truth of one camera, on one time axis (µs).

    Attributes:
        events: :data:`EVENT_DTYPE` array sorted by ``t``.
        sensor_size: ``(width, height)`` in pixels.
        frames: optional :class:`Frames` of shape ``[M, height, width]``.
        imu: optional :data:`IMU_DTYPE` array sorted by ``t``.
        homographies: optional ground-truth :class:`Homographies` (synthetic data).
        metadata: free-form source information (``source`` path, camera, simulator settings).
    """

    events: np.ndarray
    sensor_size: tuple[int, int]
    frames: Frames | None = None
    imu: np.ndarray | None = None
    homographies: Homographies | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.sensor_size = (int(self.sensor_size[0]), int(self.sensor_size[1]))
        self.validate()

    @property
    def source(self):
        return self.metadata.get("source")

    @property
    def width(self) -> int:
        return self.sensor_size[0]

    @property
    def height(self) -> int:
        return self.sensor_size[1]

    def validate(self) -> None:
        """Check the invariants; raise :class:`InvalidRecordingError` naming the source on failure."""
        src = self.source
        ev = self.events
        if ev.dtype != EVENT_DTYPE:
            raise InvalidRecordingError(f"events have dtype {ev.dtype}, expected {EVENT_DTYPE}", src)
        w, h = self.sensor_size
        if w <= 0 or h <= 0:
            raise InvalidRecordingError(f"invalid sensor size {self.sensor_size}", src)
        if len(ev):
            t = ev["t"]
            bad = np.flatnonzero(t[1:] < t[:-1])
            if bad.size:
                i = int(bad[0]) + 1
                raise InvalidRecordingError(
                    f"event timestamps are not sorted (event {i}: {t[i]} µs after {t[i - 1]} µs)", src
                )
            if int(ev["x"].max()) >= w or int(ev["y"].max()) >= h:
                raise InvalidRecordingError(
                    f"event coordinates up to ({ev['x'].max()}, {ev['y'].max()}) lie outside the "
                    f"{w}x{h} sensor", src
                )
            p = ev["p"]
            if np.any((p != 1) & (p != -1)):
                raise InvalidRecordingError("event polarities must be -1 or +1", src)
        fr = self.frames
        if fr is not None and len(fr):
            if fr.images.ndim != 3 or fr.images.shape[1:] != (h, w):
                raise InvalidRecordingError(
                    f"frames have shape {fr.images.shape[1:]}, expected (height, width) = {(h, w)}", src
                )
            if not (len(fr.exposure_start_us) == len(fr.exposure_end_us) == len(fr.images)):
                raise InvalidRecordingError("frame and exposure counts differ", src)
            if np.any(fr.exposure_end_us < fr.exposure_start_us):
                raise InvalidRecordingError("a frame exposure ends before it starts", src)
            if np.any(np.diff(fr.exposure_end_us) <= 0):
                raise InvalidRecordingError("frame timestamps are not strictly increasing", src)
        if self.imu is not None and len(self.imu) and np.any(np.diff(self.imu["t"]) < 0):
            raise InvalidRecordingError("IMU timestamps are not sorted", src)

    # ----------------------------------------------------------------------------- time axis
    @property
    def t_start_us(self) -> int:
        """First time stamp of any stream (µs)."""
        return int(min(self._stream_bounds()[0]))

    @property
    def t_end_us(self) -> int:
        """Last time stamp of any stream (µs)."""
        return int(max(self._stream_bounds()[1]))

    def _stream_bounds(self):
        lo, hi = [], []
        if len(self.events):
            lo.append(self.events["t"][0]); hi.append(self.events["t"][-1])
        if self.frames is not None and len(self.frames):
            lo.append(self.frames.exposure_start_us[0]); hi.append(self.frames.exposure_end_us[-1])
        if self.imu is not None and len(self.imu):
            lo.append(self.imu["t"][0]); hi.append(self.imu["t"][-1])
        if not lo:
            raise EmptyWindowError("the recording holds no events, frames or IMU samples", self.source)
        return lo, hi

    def events_between(self, t_start_us: int, t_end_us: int) -> np.ndarray:
        """Events with ``t_start_us <= t < t_end_us``: a view found by binary search."""
        return self.events[time_slice(self.events["t"], t_start_us, t_end_us)]

    def hot_pixels(self, span_us: int | None = None) -> np.ndarray:
        """``[H, W]`` bool: :func:`fedetr.events.hot_pixels` of the events of the recording's first
        ``span_us`` (µs from :attr:`t_start_us`; None: :data:`~fedetr.events.HOT_PIXEL_SPAN_US`)."""
        from fedetr.events import HOT_PIXEL_SPAN_US, hot_pixels

        start = self.t_start_us if self.sample_count() else 0
        return hot_pixels(self.events_between(start, start + (span_us or HOT_PIXEL_SPAN_US)), self.sensor_size)

    def slice(self, t_start_us: int, t_end_us: int) -> "Recording":
        """The part of every stream in ``[t_start_us, t_end_us)``; frames are kept if their exposure ends inside."""
        frames = imu = None
        if self.frames is not None:
            frames = self.frames.take(time_slice(self.frames.exposure_end_us, t_start_us, t_end_us))
        if self.imu is not None:
            imu = self.imu[time_slice(self.imu["t"], t_start_us, t_end_us)]
        hom = None if self.homographies is None else self.homographies.slice(t_start_us, t_end_us)
        return replace(self, events=self.events_between(t_start_us, t_end_us), frames=frames, imu=imu,
                       homographies=hom, metadata=dict(self.metadata))

    def cut(self, t_start_us: int | None = None, t_end_us: int | None = None, *, relative: bool = False) -> "Recording":
        """:meth:`slice` with optional bounds (None: unbounded), counted from :attr:`t_start_us` with ``relative``."""
        if t_start_us is None and t_end_us is None:
            return self
        lo, hi = offset_range(self.t_start_us if relative else 0, t_start_us, t_end_us)
        return self.slice(self.t_start_us if lo is None else lo, self.t_end_us + 1 if hi is None else hi)

    def default_event_window(self) -> int:
        """Events per detector step of a recording without frames: :data:`EVENTS_PER_PIXEL` per sensor pixel."""
        return max(1, round(EVENTS_PER_PIXEL * self.width * self.height))

    @property
    def steps_follow_frames(self) -> bool:
        """Whether detector steps follow the frames (two or more) rather than event windows."""
        return self.frames is not None and len(self.frames) >= 2

    def frame_intervals(self) -> Iterator[FrameInterval]:
        """One step per frame after the first (none with fewer than two frames): the frame and the
        events from the end of the previous exposure to the end of its own (spec/network.md (b))."""
        if self.frames is None:
            return
        starts, ends = self.frames.exposure_start_us, self.frames.exposure_end_us
        for k in range(1, len(ends)):
            t0, t1 = int(ends[k - 1]), int(ends[k])
            yield FrameInterval(self.frames.images[k], self.events_between(t0, t1), t0, t1, k,
                                (int(starts[k]) + t1) // 2)

    def interval_count(self) -> int | None:
        """How many steps :meth:`intervals` makes with frames; None without (it depends on the window)."""
        return len(self.frames) - 1 if self.steps_follow_frames else None

    def first_frame_interval_us(self, default_us: int = 25_000) -> int:
        """The first frame interval (µs; the release tracker's time tolerance); ``default_us`` without frames."""
        if self.steps_follow_frames:
            ends = self.frames.exposure_end_us
            return int(ends[1] - ends[0])
        return int(default_us)

    def intervals(self, interval_us: int | None = None, events_per_interval: int | None = None,
                  max_interval_us: int | None = None) -> Iterator[FrameInterval]:
        """Iterate over detector steps.

        With frames: one step per frame after the first, with the release's window from the end
        of the previous exposure to the end of the current one (spec/network.md (b)); the window
        options are for recordings without frames and raise :class:`ConfigError` here.
        Without frames (event-only cameras), with ``frame=None``: consecutive windows from the
        first event, each of ``events_per_interval`` events (ties in time stay in one window), cut
        at ``max_interval_us`` µs if given (:func:`count_window_bounds`), or else of ``interval_us``
        µs (default 25,000).
        """
        check_event_window(interval_us, events_per_interval, max_interval_us)
        if self.steps_follow_frames:
            if interval_us is not None or events_per_interval is not None:
                raise ConfigError("the recording has frames, so its detector steps follow them; event windows "
                                  "(interval_us, events_per_interval) are for recordings without frames",
                                  self.source)
            yield from self.frame_intervals()
            return
        if not len(self.events):
            raise EmptyWindowError("no frames and no events to make detector steps from", self.source)
        t = self.events["t"]
        if events_per_interval is not None:
            bounds = np.array(count_window_bounds(t, int(t[0]), 0, int(events_per_interval), max_interval_us, None)[0])
        else:
            step = int(interval_us or 25_000)
            bounds = np.arange(int(t[0]), int(t[-1]) + step + 1, step)
            bounds = bounds[: np.searchsorted(bounds, t[-1], side="right") + 1]
        for k, (t0, t1) in enumerate(zip(bounds[:-1].tolist(), bounds[1:].tolist())):
            yield FrameInterval(None, self.events_between(t0, t1), t0, t1, k)

    def sample_count(self) -> int:
        """Events, frames and IMU samples together (0: an empty recording, which has no time span)."""
        return len(self.events) + (0 if self.frames is None else len(self.frames)) + (
            0 if self.imu is None else len(self.imu))

    def __repr__(self) -> str:
        nf = 0 if self.frames is None else len(self.frames)
        ni = 0 if self.imu is None else len(self.imu)
        return (f"Recording({self.width}x{self.height}, {len(self.events)} events, {nf} frames, {ni} IMU, "
                f"gt={'yes' if self.homographies is not None else 'no'}, source={self.source!r})")
