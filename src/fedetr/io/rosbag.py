"""ROS 1 bags (``.bag``, format 2.0) of event cameras: read, and written as rpg_dvs_ros would.

What is read, from one camera's topics:

* events: ``dvs_msgs/EventArray`` (rpg_dvs_ros: DAVIS, DVS; the bags of the EC, MVSEC and many other
  datasets) or ``prophesee_event_msgs/EventArray`` (Prophesee's ROS driver): ``x, y, ts, polarity``;
  the sensor size is the messages' ``width`` and ``height``;
* frames: ``sensor_msgs/Image`` (``mono8``, ``mono16``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``,
  ``8UC1``, ``16UC1``; converted to grey uint8). rpg_dvs_ros stamps a frame at libcaer's frame time,
  the middle of its exposure, and publishes the exposure (µs) on ``<camera>/exposure``
  (``std_msgs/Int32``): with that topic, each image takes the exposure message nearest to it in bag
  time and its exposure is ``[stamp - e // 2, stamp - e // 2 + e)``; without it both bounds are the stamp;
* IMU: ``sensor_msgs/Imu``, converted from m/s² and rad/s to fedetr's g and deg/s.

The camera is a topic namespace (``/dvs``, ``/davis/left``): by default the namespace of the first
event topic in sorted order (MVSEC: ``/davis/left``), else of the first image topic; frames,
exposure and IMU come from the same namespace only (``image_raw`` first where it has several image
topics). ``metadata["ros_topics"]`` says which were read.

Times are the messages' ROS time stamps (ns since the epoch) floored to µs. The container (chunks,
bz2/LZ4 compression, the index) is read by ``rosbags``; the messages are decoded here with numpy,
because the generic deserialiser builds one Python object per event (minutes for a few minutes of
DAVIS data), where a structured view of a message's bytes costs microseconds.

A time-range read bisects each topic's index by the messages' own time stamps (an event message by
the median of its first, middle and last event, so that one event whose clock jumped cannot
mislead it) and decodes only the messages that can hold the range: events
:data:`~fedetr.recording.REORDER_TOLERANCE_US` more on each side (they are then repaired like every
other reader's, :func:`~fedetr.recording.time_ordered`), frames from :data:`FRAME_REACH_US` before
(a frame is kept when its exposure ends in the range), IMU samples by their stamps; exposures are
found by bag time in the index. Opening a bag reads its whole index (rosbags), some 10 µs a message.
ROS 2 bags (``.db3``, ``.mcap``) and ``event_camera_msgs/EventPacket`` topics (encoded packets of
metavision_driver and libcaer_driver) are not read: a bag whose events come only in such packets is an error.

:func:`write_rosbag` writes a recording as rpg_dvs_ros's topics (``<camera>/events``,
``/image_raw``, ``/exposure``, ``/imu``; LZ4 chunks), for ROS tools (ESVO, EVO, rqt_bag) and back.
"""

from __future__ import annotations

import functools
import heapq
import struct
from pathlib import Path
from typing import Iterator

import numpy as np

from fedetr.errors import CorruptFileError, FedetrError
from fedetr.io.ec import events_extent
from fedetr.recording import (HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us, make_events, offset_range,
                              ordered_start_us, time_ordered, time_slice, widened_range)

EVENT_TYPES = ("dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray")
IMAGE_TYPE = "sensor_msgs/msg/Image"
IMU_TYPE = "sensor_msgs/msg/Imu"
EXPOSURE_TYPE = "std_msgs/msg/Int32"
PACKET_TYPE = "event_camera_msgs/msg/EventPacket"
"""Encoded event packets (evt3, libcaer; metavision_driver, libcaer_driver): not read, and said so."""

FRAME_REACH_US = 1_000_000
"""How far before a range a frame's stamp may lie and its exposure still end inside (µs): a range
read decodes the images stamped from that much before it (exposures up to 2 s are found)."""

G = 9.80665  # m/s² per g

_ROS_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
"""One event of an EventArray in ROS 1 serialisation: 13 packed bytes."""

_GREY = {"mono8": (1, 1), "8UC1": (1, 1), "mono16": (1, 2), "16UC1": (1, 2),
         "rgb8": (3, 1), "bgr8": (3, 1), "rgba8": (4, 1), "bgra8": (4, 1)}
"""Image encoding → (channels, bytes per channel)."""


def _stamp_us(sec, nsec):
    """ROS time (seconds, nanoseconds; scalars or arrays) → int64 µs, floored."""
    return np.asarray(sec, np.int64) * 1_000_000 + np.asarray(nsec, np.int64) // 1000


def _events_of(block: np.ndarray) -> np.ndarray:
    """:data:`~fedetr.recording.EVENT_DTYPE` events of a ``_ROS_EVENT`` block."""
    return make_events(_stamp_us(block["sec"], block["nsec"]), block["x"], block["y"], block["p"] > 0)


def _exposure_start(stamp_us, exposure_us):
    """Exposure start (µs) of a frame that libcaer stamps at ``start + exposure // 2`` (scalars or arrays)."""
    return stamp_us - exposure_us // 2


def _after_header(data: bytes) -> tuple[int, int]:
    """``(stamp µs, offset of the first field after it)`` of a message that starts with a std_msgs/Header."""
    sec, nsec, n = struct.unpack_from("<III", data, 4)
    return sec * 1_000_000 + nsec // 1000, 16 + n


def _short_messages_are_corrupt(method):
    """``method`` of :class:`RosbagRangeReader`, a message too short for its own fields (``struct.error``
    while decoding it) being a :class:`CorruptFileError` naming the bag."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except struct.error as err:
            raise CorruptFileError(f"a message is shorter than its own fields ({err})", self.path) from None
    return wrapper


class RosbagRangeReader:
    """Range reads of one bag, which open it and read its index once (also what
    :func:`fedetr.io.stream.stream_recording` reads a bag with). ``reader(t_start_us, t_end_us)``
    equals :func:`read_rosbag` of that range.

    Args:
        path: a ROS 1 ``.bag`` file.
        camera: the topic namespace to read (e.g. ``"/davis/right"``); default as in the module notes.
    """

    def __init__(self, path: str | Path, camera: str | None = None):
        from rosbags.rosbag1 import Reader, ReaderError

        self.path = Path(path)
        self.bag = Reader(self.path)
        try:
            self.bag.open()
        except ReaderError as err:
            hint = " (run `rosbag reindex` on it)" if "not indexed" in str(err) else ""
            raise CorruptFileError(f"not a readable ROS 1 bag: {err}{hint}", self.path) from None
        try:
            self.camera, self.topics = self._choose_topics(camera)
            self._exposure_times = None
            self.stated_size = _short_messages_are_corrupt(RosbagRangeReader._stated_size)(self)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self.bag.close()

    def __enter__(self) -> "RosbagRangeReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ topics
    def _choose_topics(self, camera: str | None) -> tuple[str, dict]:
        """``(namespace, {"events"|"frames"|"exposure"|"imu": connection})`` of one camera."""
        by_type: dict[str, list] = {}
        for conn in self.bag.connections:
            by_type.setdefault(conn.msgtype, []).append(conn)

        def namespace(conn) -> str:
            return conn.topic.rsplit("/", 1)[0] or "/"

        events = sorted((c for t in EVENT_TYPES for c in by_type.get(t, [])), key=lambda c: c.topic)
        if not events and PACKET_TYPE in by_type:  # rather than the frames alone, or nothing
            raise FedetrError(f"{', '.join(c.topic for c in by_type[PACKET_TYPE])}: {PACKET_TYPE} messages "
                              f"(encoded event packets) are not read; fedetr reads {' and '.join(EVENT_TYPES)}",
                              self.path)
        images = sorted(by_type.get(IMAGE_TYPE, []), key=lambda c: (c.topic.rsplit("/", 1)[-1] != "image_raw", c.topic))
        cameras = sorted({namespace(c) for c in events + images})
        if camera is None:
            camera = namespace(events[0]) if events else namespace(images[0]) if images else None
        camera = None if camera is None else "/" + camera.strip("/")
        if camera not in cameras:
            found = ", ".join(f"{c.topic} ({c.msgtype})" for c in self.bag.connections) or "none"
            what = f"no camera {camera!r}" if camera else "no event or image topic"
            raise FedetrError(f"{what} in the bag (cameras: {', '.join(cameras) or 'none'}; topics: {found})",
                              self.path)

        def first(conns):
            return next((c for c in conns if namespace(c) == camera), None)

        chosen = {"events": first(events), "frames": first(images),
                  "exposure": first(c for c in by_type.get(EXPOSURE_TYPE, []) if c.topic.endswith("/exposure")),
                  "imu": first(sorted(by_type.get(IMU_TYPE, []), key=lambda c: c.topic))}
        return camera, {k: c for k, c in chosen.items() if c is not None}

    # ------------------------------------------------------------------ messages
    def _messages_of(self, ranges: dict[str, tuple[int, int | None]]) -> Iterator[tuple[str, bytes]]:
        """``(kind, raw bytes)`` of the messages ``i0 .. i1 - 1`` of each topic ``kind``, all in one pass
        in bag-time order (a bag's topics share its chunks: each chunk is decompressed once).

        rosbags' ``messages(start=, stop=)`` walks a topic's index from its first entry, which makes
        every bisection probe cost the whole index (a long bag's IMU topic holds a million entries):
        the reader is handed the indexes' slices instead, for as long as it takes to start reading.
        """
        kinds = {self.topics[k].id: k for k in ranges}
        messages = self._guarded(self.bag.messages([self.topics[k] for k in ranges]))
        full = {cid: self.bag.indexes[cid] for cid in kinds}  # rosbags' per-connection indexes, sorted by bag time
        for cid, kind in kinds.items():
            self.bag.indexes[cid] = full[cid][slice(*ranges[kind])]
        try:
            first = next(messages, None)  # the generator has taken its index lists by now
        finally:
            self.bag.indexes.update(full)
        if first is not None:
            yield kinds[first[0].id], first[2]
            yield from ((kinds[conn.id], data) for conn, _, data in messages)

    def _guarded(self, messages: Iterator) -> Iterator:
        """rosbags' ``messages`` with its errors on damaged chunks (its own, LZ4's, bz2's) as one
        :class:`CorruptFileError` naming the bag."""
        from rosbags.rosbag1 import ReaderError

        try:
            yield from messages
        except (ReaderError, RuntimeError, OSError, ValueError, EOFError) as err:
            raise CorruptFileError(f"damaged bag data: {err}", self.path) from None

    def _messages(self, kind: str, i0: int = 0, i1: int | None = None) -> Iterator[bytes]:
        """Raw bytes of topic ``kind``'s messages ``i0 .. i1 - 1``."""
        return (data for _, data in self._messages_of({kind: (i0, i1)}))

    def _bisect(self, kind: str, key, t_us: int) -> int:
        """Index of the first message of topic ``kind`` whose ``key(bytes)`` (µs) is at least ``t_us``,
        the messages being in time order (as a camera's are, to within the repair tolerance)."""
        lo, hi = 0, len(self.bag.indexes[self.topics[kind].id])
        while lo < hi:
            mid = (lo + hi) // 2
            if key(next(self._messages(kind, mid, mid + 1))) < t_us:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def _index_range(self, kind: str, key, lo_us: int | None, hi_us: int | None, before: int = 0) -> tuple[int, int]:
        """Messages of ``kind`` whose key lies in ``[lo_us, hi_us)``, with ``before`` more ahead of them."""
        i0 = 0 if lo_us is None else max(0, self._bisect(kind, key, lo_us) - before)
        i1 = len(self.bag.indexes[self.topics[kind].id]) if hi_us is None else self._bisect(kind, key, hi_us)
        return i0, max(i0, i1)

    # ------------------------------------------------------------------ events
    def _event_block(self, data: bytes) -> tuple[np.ndarray, tuple[int, int]]:
        """``([n] _ROS_EVENT view, (width, height))`` of one EventArray message."""
        _, off = _after_header(data)
        height, width, n = struct.unpack_from("<III", data, off)
        if len(data) != off + 12 + n * _ROS_EVENT.itemsize:
            raise CorruptFileError(f"a message of {self.topics['events'].topic} is {len(data)} bytes, not an "
                                   f"EventArray of {n} events", self.path)
        return np.frombuffer(data, _ROS_EVENT, n, off + 12), (int(width), int(height))

    def _event_key(self, data: bytes) -> int:
        """An event message's time for the bisection: the median of its first, middle and last event."""
        block, _ = self._event_block(data)
        if not len(block):
            return _after_header(data)[0]
        pick = block[[0, len(block) // 2, len(block) - 1]]
        return int(np.median(_stamp_us(pick["sec"], pick["nsec"])))

    def _stated_size(self) -> tuple[tuple[int, int], str] | None:
        """``((width, height), where from)``: the first event message that states a size, else the first
        image; None when only the events' extent can tell."""
        for data in self._messages("events") if "events" in self.topics else ():
            width, height = self._event_block(data)[1]
            if width > 0 and height > 0:
                return (width, height), "events topic"
            break  # a driver that leaves the size out leaves it out of every message
        first = self._first_frame()
        return None if first is None else ((first[1].shape[1], first[1].shape[0]), "frames")

    def first_event_us(self) -> int | None:
        """Where the time-ordered event stream starts (µs, :func:`ordered_start_us` of its first
        :data:`HEAD_EVENTS` events), or None without events."""
        if "events" not in self.topics:
            return None
        head, count = [], 0
        for data in self._messages("events"):
            block, _ = self._event_block(data)
            head.append(_stamp_us(block["sec"], block["nsec"]))
            count += len(block)
            if count >= HEAD_EVENTS:
                break
        return ordered_start_us(np.concatenate(head) if head else np.zeros(0, np.int64))

    # ------------------------------------------------------------------ frames
    def _image(self, data: bytes, index: int) -> tuple[int, np.ndarray]:
        """``(stamp µs, [H, W] uint8 grey image)`` of one sensor_msgs/Image message."""
        import cv2

        topic = self.topics["frames"].topic
        stamp, off = _after_header(data)
        height, width, n = struct.unpack_from("<III", data, off)
        encoding = data[off + 12:off + 12 + n].decode("ascii", "replace")
        off += 12 + n
        big, step, size = struct.unpack_from("<BII", data, off)
        off += 9
        if encoding not in _GREY:
            raise FedetrError(f"{topic}: image encoding {encoding!r} is not supported "
                              f"(supported: {', '.join(_GREY)})", self.path)
        channels, depth = _GREY[encoding]
        if size != len(data) - off or size < step * height or step < width * channels * depth:
            raise CorruptFileError(f"{topic}: image {index} holds {size} bytes, not {height} rows of "
                                   f"{width} {encoding} pixels", self.path)
        rows = np.frombuffer(data, np.uint8, step * height, off).reshape(height, step)[:, :width * channels * depth]
        if depth == 2:
            img = (rows.view(">u2" if big else "<u2") >> 8).astype(np.uint8)
        else:
            img = rows
        img = img.reshape(height, width, channels)
        if channels > 1:
            code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY,
                    "rgba8": cv2.COLOR_RGBA2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY}[encoding]
            return stamp, cv2.cvtColor(np.ascontiguousarray(img), code)
        return stamp, np.ascontiguousarray(img[:, :, 0])

    def _frames(self, first: int, decoded: list[tuple[int, np.ndarray]], lo_us: int | None,
                hi_us: int | None) -> Frames:
        """The frames whose exposure ends in ``[lo_us, hi_us)`` of the ``(stamp, image)`` list
        ``decoded``, images ``first ..`` of the topic."""
        shapes = {img.shape for _, img in decoded}
        if len(shapes) > 1:
            raise CorruptFileError(f"{self.topics['frames'].topic}: images of sizes "
                                   f"{', '.join(f'{w}x{h}' for h, w in sorted(shapes))} in one camera", self.path)
        stamps = np.array([stamp for stamp, _ in decoded], np.int64)
        exposure = self._exposures_of(self.bag.indexes[self.topics["frames"].id][first:first + len(decoded)])
        start = _exposure_start(stamps, exposure)
        end = start + exposure
        keep = np.ones(len(stamps), bool) if lo_us is None else end >= lo_us
        if hi_us is not None:
            keep &= end < hi_us
        keep = np.flatnonzero(keep)
        width, height = self.stated_size[0] if self.stated_size else (0, 0)
        stack = np.stack([decoded[k][1] for k in keep]) if len(keep) else np.zeros((0, height, width), np.uint8)
        return Frames(stack, start[keep], end[keep])

    def _first_frame(self) -> tuple[int, np.ndarray] | None:
        """``(exposure start µs, image)`` of the first frame, or None without frames."""
        if "frames" not in self.topics or not len(self.bag.indexes[self.topics["frames"].id]):
            return None
        stamp, img = self._image(next(self._messages("frames", 0, 1)), 0)
        exposure = self._exposures_of(self.bag.indexes[self.topics["frames"].id][:1])
        return _exposure_start(stamp, int(exposure[0])), img

    def _exposures_of(self, entries) -> np.ndarray:
        """Exposure (µs) of the images at index ``entries``: the exposure message nearest in bag time
        (0 without an exposure topic). Found in the topic's index; only those messages are decoded."""
        if "exposure" not in self.topics or not len(entries):
            return np.zeros(len(entries), np.int64)
        if self._exposure_times is None:
            self._exposure_times = np.array([e.time for e in self.bag.indexes[self.topics["exposure"].id]], np.int64)
        if not len(self._exposure_times):
            return np.zeros(len(entries), np.int64)
        at = _nearest(self._exposure_times, np.array([e.time for e in entries], np.int64))
        lo = int(at.min())
        values = [struct.unpack_from("<i", data)[0] for data in self._messages("exposure", lo, int(at.max()) + 1)]
        return np.array(values, np.int64)[at - lo]

    # ------------------------------------------------------------------ IMU
    @staticmethod
    def _imu_row(data: bytes) -> tuple:
        """One sensor_msgs/Imu message as an :data:`~fedetr.recording.IMU_DTYPE` row (g, deg/s)."""
        t, off = _after_header(data)
        gx, gy, gz = struct.unpack_from("<3d", data, off + 32 + 72)
        ax, ay, az = struct.unpack_from("<3d", data, off + 32 + 72 + 24 + 72)
        return t, ax / G, ay / G, az / G, np.degrees(gx), np.degrees(gy), np.degrees(gz)

    # ------------------------------------------------------------------ reads
    @_short_messages_are_corrupt
    def first_time_us(self) -> int:
        """The recording's first time stamp (µs) over events, frame exposures and IMU."""
        first_frame = self._first_frame()
        imu = [_after_header(data)[0] for _, data in zip(range(16), self._messages("imu"))] if "imu" in self.topics else []
        return earliest_time_us((self.first_event_us(), None if first_frame is None else first_frame[0],
                                 min(imu, default=None)), self.path)

    @_short_messages_are_corrupt
    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        stamp = lambda data: _after_header(data)[0]  # noqa: E731
        ranges = {}
        if "events" in self.topics:  # decoded with the repair margin, and the message before
            ranges["events"] = self._index_range("events", self._event_key, *widened_range(t_start_us, t_end_us),
                                                 before=1)
        if "frames" in self.topics:
            reach = None if t_start_us is None else t_start_us - FRAME_REACH_US
            ranges["frames"] = self._index_range("frames", stamp, reach, t_end_us)
        if "imu" in self.topics:
            ranges["imu"] = self._index_range("imu", stamp, t_start_us, t_end_us)
        blocks, images, rows = [], [], []
        for kind, data in self._messages_of(ranges):
            if kind == "events":  # converted at once, so that the message's bytes are not kept
                blocks.append(_events_of(self._event_block(data)[0]))
            elif kind == "frames":
                images.append(self._image(data, ranges["frames"][0] + len(images)))
            else:
                rows.append(self._imu_row(data))
        events, repair = time_ordered(np.concatenate(blocks) if blocks else _events_of(np.zeros(0, _ROS_EVENT)),
                                      self.path, t_start_us, t_end_us)
        frames = self._frames(ranges["frames"][0], images, t_start_us, t_end_us) if "frames" in self.topics else None
        if self.stated_size is not None:
            size, size_from = self.stated_size
        elif len(events):  # the size then needs every event: stream_recording reads such a bag whole
            size, size_from = events_extent(events), "events"
        else:
            raise CorruptFileError("no event message states the sensor size, and there are no images or "
                                   "events in the range to tell it", self.path)
        imu = None
        if "imu" in self.topics:
            imu = np.array(rows, dtype=IMU_DTYPE) if rows else np.zeros(0, IMU_DTYPE)
            imu = imu[np.argsort(imu["t"], kind="stable")]
            imu = imu[time_slice(imu["t"], t_start_us, t_end_us)]
        meta = {"source": str(self.path), "format": "rosbag", "camera": self.camera, "sensor_size_from": size_from,
                "ros_topics": {k: c.topic for k, c in self.topics.items()}}
        if repair:
            meta["event_repair"] = repair
        return Recording(events=events, sensor_size=size, frames=frames, imu=imu, metadata=meta)


def _nearest(sorted_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index into (non-empty) ``sorted_times`` of the nearest to each of ``times``."""
    if len(sorted_times) == 1:
        return np.zeros(len(times), np.int64)
    at = np.clip(np.searchsorted(sorted_times, times), 1, len(sorted_times) - 1)
    return np.where(times - sorted_times[at - 1] <= sorted_times[at] - times, at - 1, at)


def read_rosbag(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False, camera: str | None = None) -> Recording:
    """Read one camera of a ROS 1 bag, optionally only ``[t_start_us, t_end_us)``.

    Args:
        path: a ``.bag`` file (ROS 1, format 2.0, indexed).
        t_start_us, t_end_us: time range (µs on the bag's clock, or from its first time stamp with
            ``relative``; None: unbounded); only the messages that can hold it are decoded.
        camera: the topic namespace (``"/davis/right"``); default as in the module notes.
    """
    with RosbagRangeReader(path, camera) as reader:
        if relative and (t_start_us is not None or t_end_us is not None):
            t_start_us, t_end_us = offset_range(reader.first_time_us(), t_start_us, t_end_us)
        return reader(t_start_us, t_end_us)


EVENT_MESSAGE_US = 10_000
"""Time span of one written EventArray message (µs): 100 messages a second (rpg_dvs_ros: 30 by default)."""

_DVS_MSGS = {"dvs_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
             "dvs_msgs/msg/EventArray": "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"}


def _ros1_types():
    """rosbags' ROS 1 (Noetic) type store, with rpg_dvs_ros's message types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    types = {}
    for name, text in _DVS_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _header(seq: int, t_us: int) -> bytes:
    """A serialised std_msgs/Header (empty frame_id) stamped ``t_us``."""
    return struct.pack("<IIII", seq, t_us // 1_000_000, t_us % 1_000_000 * 1000, 0)


def event_array_bytes(seq: int, events: np.ndarray, sensor_size: tuple[int, int]) -> bytes:
    """A serialised dvs_msgs/EventArray of ``events`` (:data:`~fedetr.recording.EVENT_DTYPE`, µs ≥ 0),
    stamped at its first event (as rpg_dvs_ros does)."""
    block = np.empty(len(events), _ROS_EVENT)
    t = events["t"].astype(np.int64)
    block["x"], block["y"], block["p"] = events["x"], events["y"], events["p"] > 0
    block["sec"], block["nsec"] = t // 1_000_000, t % 1_000_000 * 1000
    return (_header(seq, int(t[0]) if len(t) else 0) + struct.pack("<III", sensor_size[1], sensor_size[0], len(block))
            + block.tobytes())


def image_bytes(seq: int, t_us: int, image: np.ndarray) -> bytes:
    """A serialised sensor_msgs/Image: ``[H, W]`` uint8 ``mono8`` stamped ``t_us``."""
    height, width = image.shape
    return (_header(seq, t_us) + struct.pack("<III5sBII", height, width, 5, b"mono8", 0, width, height * width)
            + np.ascontiguousarray(image, np.uint8).tobytes())


def imu_bytes(seq: int, sample) -> bytes:
    """A serialised sensor_msgs/Imu of one :data:`~fedetr.recording.IMU_DTYPE` sample (g, deg/s →
    m/s², rad/s); no orientation (its covariance's first element -1, as rpg_dvs_ros)."""
    t, ax, ay, az, gx, gy, gz = (sample[k] for k in IMU_DTYPE.names)
    no_orientation = (-1.0,) + (0.0,) * 8
    return (_header(seq, int(t)) + struct.pack("<4d9d", 0, 0, 0, 1, *no_orientation)
            + struct.pack("<3d9d", *np.radians(np.array([gx, gy, gz], np.float64)), *(0.0,) * 9)
            + struct.pack("<3d9d", *(np.array([ax, ay, az], np.float64) * G), *(0.0,) * 9))


def write_rosbag(rec: Recording, path: str | Path, *, camera: str = "/dvs",
                 message_us: int = EVENT_MESSAGE_US) -> Path:
    """Write ``rec`` as a ROS 1 bag with rpg_dvs_ros's topics under ``camera``, atomically.

    Events go in dvs_msgs/EventArray messages of ``message_us`` each; a frame is stamped at the middle
    of its exposure (``start + exposure // 2``, libcaer's frame time), its exposure (µs) follows on
    ``<camera>/exposure``; IMU samples become sensor_msgs/Imu. Bag times are the messages' stamps.
    Times must be ≥ 0 µs (ROS time is unsigned).
    """
    from rosbags.rosbag1 import Writer

    from fedetr.atomic import atomic_output

    path, camera = Path(path), "/" + camera.strip("/")
    if rec.sample_count() and rec.t_start_us < 0:
        raise FedetrError("ROS bags cannot hold negative times", path)
    store = _ros1_types()

    def connection(writer, name, msgtype):
        msgdef, md5 = store.generate_msgdef(msgtype, ros_version=1)
        return writer.add_connection(f"{camera}/{name}", msgtype, msgdef=msgdef, md5sum=md5)

    def event_messages():
        ev = rec.events
        if not len(ev):
            return
        bounds = np.searchsorted(ev["t"], np.arange(int(ev["t"][0]), int(ev["t"][-1]) + message_us, message_us))
        bounds = np.unique(np.append(bounds, len(ev)))
        for seq, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            yield int(ev["t"][lo]), 0, "events", event_array_bytes(seq, ev[lo:hi], rec.sensor_size)

    def frame_messages():
        fr = rec.frames
        for k in range(0 if fr is None else len(fr)):
            start, exposure = int(fr.exposure_start_us[k]), int(fr.exposure_us[k])
            img = fr.images[k] if fr.images.dtype == np.uint8 else np.clip(np.rint(fr.images[k]), 0, 255).astype(np.uint8)
            stamp = start + exposure // 2
            yield stamp, 1, "image_raw", image_bytes(k, stamp, img)
            yield stamp, 2, "exposure", struct.pack("<i", exposure)

    def imu_messages():
        for k, sample in enumerate(() if rec.imu is None else rec.imu):
            yield int(sample["t"]), 3, "imu", imu_bytes(k, sample)

    has_frames = rec.frames is not None and len(rec.frames) > 0
    present = {"events": len(rec.events) > 0, "image_raw": has_frames, "exposure": has_frames,
               "imu": rec.imu is not None and len(rec.imu) > 0}
    types = {"events": EVENT_TYPES[0], "image_raw": IMAGE_TYPE, "exposure": EXPOSURE_TYPE, "imu": IMU_TYPE}
    with atomic_output(path) as tmp:
        tmp.unlink()  # rosbags creates the file itself, and never over an existing one
        writer = Writer(tmp)
        writer.set_compression(Writer.CompressionFormat.LZ4)
        with writer:
            conns = {name: connection(writer, name, types[name]) for name in types if present[name]}
            # each stream is in time order: merged, one message at a time, never the whole bag in memory
            for t_us, _, name, data in heapq.merge(event_messages(), frame_messages(), imu_messages()):
                writer.write(conns[name], t_us * 1000, data)
    return path
