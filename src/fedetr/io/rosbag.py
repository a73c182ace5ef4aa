"""ROS 1 bags (``.bag``, format 2.0) and ROS 2 bags (a folder of ``.db3`` or ``.mcap`` files, or one
such file) of event cameras: read, and written as rpg_dvs_ros would.

What is read, from one camera's topics (the same in ROS 1 and ROS 2):

* events: ``dvs_msgs/EventArray`` (rpg_dvs_ros: DAVIS, DVS; the bags of the EC, MVSEC and many other
  datasets) or ``prophesee_event_msgs/EventArray`` (Prophesee's ROS driver): ``x, y, ts, polarity``;
  or ``event_camera_msgs/EventPacket`` (ROS 2's drivers: metavision_driver, libcaer_driver), encoded
  ``evt3``, ``libcaer_cmp``, ``libcaer`` or the deprecated ``mono``, also under the type's earlier
  name ``event_array_msgs/EventArray`` (:mod:`fedetr.io.event_packet`; other encodings, such as
  ``trigger``, and big-endian packets are errors); the sensor size is the messages'
  ``width`` and ``height``;
* frames: ``sensor_msgs/Image`` (``mono8``, ``mono16``, ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``,
  ``8UC1``, ``16UC1``, a colour camera's raw ``bayer_rggb8`` / ``bggr8`` / ``grbg8`` / ``gbrg8`` and
  their 16-bit mosaics; converted to grey uint8), or, where the camera has no raw image topic,
  image_transport's ``sensor_msgs/CompressedImage`` (``<topic>/compressed``, JPEG or PNG decoded
  by OpenCV). rpg_dvs_ros stamps a frame at libcaer's frame time,
  the middle of its exposure, and publishes the exposure (µs) on ``<camera>/exposure``
  (``std_msgs/Int32``): with that topic, each image takes the exposure message nearest to it in bag
  time and its exposure is ``[stamp - e // 2, stamp - e // 2 + e)``; without it both bounds are the stamp;
* IMU: ``sensor_msgs/Imu``, converted from m/s² and rad/s to fedetr's g and deg/s.

The camera is a topic namespace (``/dvs``, ``/davis/left``): by default the namespace of the first
event topic in sorted order (MVSEC: ``/davis/left``), else of the first image topic; frames,
exposure and IMU come from the same namespace only (``image_raw`` first where it has several image
topics). ``metadata["ros_topics"]`` says which were read; ``metadata["format"]`` is ``rosbag`` (ROS 1)
or ``rosbag2``.

Times are the messages' ROS time stamps (ns since the epoch) floored to µs. The container (ROS 1:
chunks, bz2/LZ4 compression, the index; ROS 2: ``metadata.yaml``, sqlite3 or MCAP storage, zstd
compression) is read by ``rosbags``; the messages are decoded here with numpy, because the generic
deserialiser builds one Python object per event (minutes for a few minutes of DAVIS data), where a
structured view of a message's bytes costs microseconds. ROS 1 messages are packed little-endian
fields; ROS 2 messages are CDR: a 4-byte encapsulation header (little-endian only), then the same
fields, each aligned to its size counted from the end of that header. A CDR ``dvs_msgs/Event``
array is therefore not one stride: the first event takes 13 bytes (``x, y`` at 0, 2; ``ts`` at 4,
8; ``polarity`` at 12) and one byte of padding, every later one 16 (``ts`` at 6 and 10 after two
bytes of padding, ``polarity`` at 14), the last without its trailing byte (:data:`_CDR_NEXT`).

EventPacket events go on the clock their driver stamps its other topics with (sources: the
drivers' READMEs and code, event_camera_msgs, event_camera_py). libcaer_driver's ``time_base`` is
on the sensor clock, its ROS base time + the camera clock (ns; of the message's first event for
``libcaer_cmp``, of the bits above the 31 that each ``libcaer`` event keeps), on which it stamps
its images and IMU samples too, so these events are ``time_base`` + their offset; the header stamps
of its packets are host arrival times, which drift away, and are not used. metavision_driver leaves
``time_base`` 0 and stamps a message with the host time its first SDK buffer arrived; evt3 events
carry only the 24-bit sensor time (µs, wrapping every 16.8 s). They are put on the ROS clock with one
offset, the topic's first packet's stamp minus its first event's sensor time (event_camera_py's
suggestion; the sensor clock's drift against the host's is not corrected), each packet's wraps
counted from its own stamp, so that gaps in the bag keep the count and a range read gives the times
a whole read does. ``mono`` packets (the drivers' earlier ``event_array_msgs/EventArray``, the same
fields) carry each event's ns after the packet's header stamp, the ROS time of its sensor time
``time_base``: they go on the ROS clock too.

A time-range read bisects each topic by the messages' own time stamps (an event message by
the median of its first, middle and last event, so that one event whose clock jumped cannot
mislead it), over its messages in bag-time order (ROS 1: the bag's index; ROS 2: each topic's bag
times, read on opening), and decodes only the messages that can hold the range: events
:data:`~fedetr.recording.REORDER_TOLERANCE_US` more on each side (they are then repaired like every
other reader's, :func:`~fedetr.recording.time_ordered`; an evt3 packet decodes on from the state
of the packets before it, which a range read decodes first, :data:`EVT3_WARMUP_MESSAGES` at most,
until they give the time and the row), frames from :data:`FRAME_REACH_US` before
(a frame is kept when its exposure ends in the range), IMU samples by their stamps; exposures are
found by bag time. Opening a ROS 1 bag reads its whole index (rosbags), some 10 µs a message; a
ROS 2 bag, the chosen topics' bag times (the sqlite3 index or the MCAP message indexes).
Big-endian CDR messages and ROS 2 bags split over files that overlap in time are not read.

:func:`write_rosbag` writes a recording as rpg_dvs_ros's topics (``<camera>/events``,
``/image_raw``, ``/exposure``, ``/imu``), for ROS tools (ESVO, EVO, rqt_bag, ros2 bag) and back: a
``.bag`` path as a ROS 1 bag (LZ4 chunks), any other path as a ROS 2 bag folder (sqlite3 or MCAP
storage, rosbag2 metadata version 9), a ``.db3`` or ``.mcap`` path as that one storage file alone.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import itertools
import os
import struct
from pathlib import Path
from typing import Iterator

import numpy as np

from fedetr.errors import CorruptFileError, FedetrError
from fedetr.io.ec import events_extent
from fedetr.io.event_packet import (ENCODINGS, decode_evt3, decode_libcaer, decode_libcaer_cmp, decode_mono,
                                    evt3_has_state, evt3_state, evt3_to_ros_time)
from fedetr.recording import (BAYER_PATTERNS, HEAD_EVENTS, IMU_DTYPE, Frames, Recording, earliest_time_us,
                              frames_in_order, make_events, mosaic_to_grey, offset_range, ordered_start_us,
                              time_ordered, time_slice, widened_range)

PACKET_TYPE = "event_camera_msgs/msg/EventPacket"
"""Encoded event packets (metavision_driver, libcaer_driver): decoded by :mod:`fedetr.io.event_packet`."""
PACKET_TYPES = (PACKET_TYPE, "event_array_msgs/msg/EventArray")
"""EventPacket and its earlier name (the same fields; the drivers' versions before event_camera_msgs)."""
EVENT_TYPES = ("dvs_msgs/msg/EventArray", "prophesee_event_msgs/msg/EventArray", *PACKET_TYPES)
IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
"""image_transport's compressed images (``<image topic>/compressed``, JPEG or PNG): read where a
camera has no raw image topic."""
IMU_TYPE = "sensor_msgs/msg/Imu"
EXPOSURE_TYPE = "std_msgs/msg/Int32"

EVT3_WARMUP_MESSAGES = 1024
"""At most this many evt3 packets before a range read's first one are decoded to set the decoder's
state (time, row) as a read from the topic's start has it; fewer where they already set it."""

FRAME_REACH_US = 1_000_000
"""How far before a range a frame's stamp may lie and its exposure still end inside (µs): a range
read decodes the images stamped from that much before it (exposures up to 2 s are found)."""

G = 9.80665  # m/s² per g

_ROS_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
"""One event of an EventArray in ROS 1 serialisation: 13 packed bytes."""

_CDR_LE = b"\x00\x01\x00\x00"
"""CDR encapsulation header of a little-endian ROS 2 message."""

_CDR_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<i4"), ("nsec", "<u4"), ("p", "u1")])
"""The first event of a CDR EventArray (4-aligned: 13 packed bytes), and the packed events it decodes to."""

_CDR_NEXT = np.dtype({"names": ["x", "y", "sec", "nsec", "p"], "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
                      "offsets": [0, 2, 6, 10, 14], "itemsize": 15})
"""Every later event of a CDR EventArray: they start at 2 mod 4, so ``ts`` takes two bytes of
padding; 15 bytes, 16 apart (one more byte of padding, but after the last)."""

_GREY = {"mono8": (1, 1), "8UC1": (1, 1), "mono16": (1, 2), "16UC1": (1, 2),
         "rgb8": (3, 1), "bgr8": (3, 1), "rgba8": (4, 1), "bgra8": (4, 1),
         **{f"bayer_{p.lower()}{bits}": (1, bits // 8) for p in BAYER_PATTERNS for bits in (8, 16)}}
"""Image encoding → (channels, bytes per channel); ``bayer_*`` are a colour camera's raw mosaic."""


def _stamp_us(sec, nsec):
    """ROS time (seconds, nanoseconds; scalars or arrays) → int64 µs, floored."""
    return np.asarray(sec, np.int64) * 1_000_000 + np.asarray(nsec, np.int64) // 1000


def _events_of(block: np.ndarray) -> np.ndarray:
    """:data:`~fedetr.recording.EVENT_DTYPE` events of a block with fields ``x, y, sec, nsec, p``."""
    return make_events(_stamp_us(block["sec"], block["nsec"]), block["x"], block["y"], block["p"] > 0)


def _exposure_start(stamp_us, exposure_us):
    """Exposure start (µs) of a frame that libcaer stamps at ``start + exposure // 2`` (scalars or arrays)."""
    return stamp_us - exposure_us // 2


def _short_messages_are_corrupt(method):
    """``method`` of a bag reader, a message too short for its own fields (``struct.error`` while
    decoding it) being a :class:`CorruptFileError` naming the bag."""
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except struct.error as err:
            raise CorruptFileError(f"a message is shorter than its own fields ({err})", self.path) from None
    return wrapper


class _BagRangeReader:
    """What ROS 1 and ROS 2 bags share: the choice of topics, the bisections, the decoding of the
    messages' fields (the same in both but for where the fields start, their alignment and the event
    layout), the assembly of a :class:`Recording`. A subclass provides the container (``_open_bag``,
    ``_count``, ``_bag_times``, ``_messages_of``, ``_damage_errors``) and the serialisation (``ORIGIN``,
    ``STAMP``, ``_align``, ``_event_view``)."""

    FORMAT = ""
    """``metadata["format"]`` of what it reads."""
    ORIGIN = 0
    """Offset (bytes) of a message's first field."""
    STAMP = struct.Struct("<III")
    """``(sec, nsec, frame_id length)`` of a std_msgs/Header at offset 4."""

    def __init__(self, path: str | Path, camera: str | None = None):
        self.path = Path(path)
        self.bag = self._open_bag()
        self._times: dict[str, np.ndarray] = {}
        self._encoding: str | None = None  # of the event packets, once read
        self._offset_us: int | None = None  # evt3 sensor time → ROS time (µs), once found
        try:
            self.camera, self.topics = self._choose_topics(camera)
            self.stated_size = _short_messages_are_corrupt(_BagRangeReader._stated_size)(self)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        self.bag.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ container (per subclass)
    def _open_bag(self):
        """The opened rosbags reader of :attr:`path` (a :class:`CorruptFileError` where it cannot open)."""
        raise NotImplementedError

    def _count(self, kind: str) -> int:
        """Number of messages of topic ``kind``."""
        raise NotImplementedError

    def _bag_times(self, kind: str) -> np.ndarray:
        """``[n]`` int64 bag times (ns) of topic ``kind``'s messages, in the order they are read."""
        raise NotImplementedError

    def _messages_of(self, ranges: dict[str, tuple[int, int | None]]) -> Iterator[tuple[str, bytes]]:
        """``(kind, raw bytes)`` of the messages ``i0 .. i1 - 1`` of each topic ``kind`` (``i1`` None:
        to the end), all in one pass in bag-time order."""
        raise NotImplementedError

    def _damage_errors(self) -> tuple[type[BaseException], ...]:
        """The exceptions rosbags raises while reading damaged bag data."""
        raise NotImplementedError

    def _guarded(self, messages: Iterator) -> Iterator:
        """rosbags' ``messages`` with its errors on damaged data (:meth:`_damage_errors`) as one
        :class:`CorruptFileError` naming the bag."""
        try:
            yield from messages
        except self._damage_errors() as err:
            raise CorruptFileError(f"damaged bag data: {err or type(err).__name__}", self.path) from None

    # ------------------------------------------------------------------ serialisation (per subclass)
    def _align(self, off: int, size: int) -> int:
        """``off`` (bytes) moved on to where a field of ``size`` bytes may start."""
        return off

    def _event_view(self, data: bytes, off: int, n: int) -> np.ndarray | None:
        """``[n]`` events (fields ``x, y, sec, nsec, p``) of an EventArray whose events start at
        ``off``, or None when ``data`` does not end with them."""
        raise NotImplementedError

    def _after_header(self, data: bytes) -> tuple[int, int]:
        """``(stamp µs, offset of the first field after it)`` of a message that starts with a std_msgs/Header."""
        sec, nsec, n = self.STAMP.unpack_from(data, 4)
        return sec * 1_000_000 + nsec // 1000, 16 + n

    # ------------------------------------------------------------------ topics
    def _choose_topics(self, camera: str | None) -> tuple[str, dict]:
        """``(namespace, {"events"|"frames"|"exposure"|"imu": connection})`` of one camera."""
        by_type: dict[str, list] = {}
        for conn in self.bag.connections:
            by_type.setdefault(conn.msgtype, []).append(conn)

        def namespace(conn) -> str:
            topic = conn.topic
            if conn.msgtype == COMPRESSED_IMAGE_TYPE and topic.endswith("/compressed"):  # /dvs/image_raw/compressed
                topic = topic[:-len("/compressed")]
            return topic.rsplit("/", 1)[0] or "/"

        events = sorted((c for t in EVENT_TYPES for c in by_type.get(t, [])), key=lambda c: c.topic)
        images = sorted(by_type.get(IMAGE_TYPE, []) + by_type.get(COMPRESSED_IMAGE_TYPE, []),
                        key=lambda c: (c.msgtype != IMAGE_TYPE, c.topic.removesuffix("/compressed").rsplit("/", 1)[-1]
                                       != "image_raw", c.topic))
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
    def _messages(self, kind: str, i0: int = 0, i1: int | None = None) -> Iterator[bytes]:
        """Raw bytes of topic ``kind``'s messages ``i0 .. i1 - 1``."""
        return (data for _, data in self._messages_of({kind: (i0, i1)}))

    def _bisect(self, kind: str, key, t_us: int) -> int:
        """Index of the first message of topic ``kind`` whose ``key(index)`` (µs) is at least ``t_us``,
        the messages being in time order (as a camera's are, to within the repair tolerance)."""
        lo, hi = 0, self._count(kind)
        while lo < hi:
            mid = (lo + hi) // 2
            if key(mid) < t_us:
                lo = mid + 1
            else:
                hi = mid
        return lo

    def _index_range(self, kind: str, key, lo_us: int | None, hi_us: int | None, before: int = 0) -> tuple[int, int]:
        """Messages of ``kind`` whose key lies in ``[lo_us, hi_us)``, with ``before`` more ahead of them."""
        i0 = 0 if lo_us is None else max(0, self._bisect(kind, key, lo_us) - before)
        i1 = self._count(kind) if hi_us is None else self._bisect(kind, key, hi_us)
        return i0, max(i0, i1)

    def _stamp_key(self, kind: str):
        """``key(index)``: the header stamp (µs) of topic ``kind``'s message ``index``."""
        return lambda index: self._after_header(next(self._messages(kind, index, index + 1)))[0]

    # ------------------------------------------------------------------ events
    def _event_block(self, data: bytes) -> tuple[np.ndarray, tuple[int, int]]:
        """``([n] events with fields x, y, sec, nsec, p, (width, height))`` of one EventArray message."""
        _, off = self._after_header(data)
        off = self._align(off, 4)
        height, width, n = struct.unpack_from("<III", data, off)
        block = self._event_view(data, off + 12, n)
        if block is None:
            raise CorruptFileError(f"a message of {self.topics['events'].topic} is {len(data)} bytes, not an "
                                   f"EventArray of {n} events", self.path)
        return block, (int(width), int(height))

    def _event_decoder(self, first: int):
        """``decode(bytes)``: the :data:`~fedetr.recording.EVENT_DTYPE` events of one event message,
        for the messages ``first, first + 1, ..`` in turn (evt3 packets decode on from the state the
        packets before ``first`` leave)."""
        if self.topics["events"].msgtype not in PACKET_TYPES:
            return lambda data: _events_of(self._event_block(data)[0])
        if self._encoding is None:  # the topic's first packet's ("" without one)
            data = next(self._messages("events", 0, 1), None)
            self._encoding = "" if data is None else self._packet(data)[3]
        encoding = self._encoding
        if encoding != "evt3":
            return lambda data: self._packet_events(self._packet(data, encoding), None)
        state, offset = self._evt3_state_before(first), self._evt3_offset()  # read before the caller's pass

        def decode(data: bytes) -> np.ndarray:
            packet = self._packet(data, encoding)
            return evt3_to_ros_time(self._packet_events(packet, state), packet[0], offset)
        return decode

    def _event_key(self, index: int) -> int:
        """Event message ``index``'s time for the bisection: the median of its first, middle and last
        event, or its stamp without events."""
        decode = self._event_decoder(index)
        data = next(self._messages("events", index, index + 1))
        t = decode(data)["t"]
        if not len(t):
            return self._after_header(data)[0]
        return int(np.median(t[[0, len(t) // 2, len(t) - 1]]))

    def _packet(self, data: bytes, encoding: str | None = None) -> tuple[int, tuple[int, int], int, str, np.ndarray]:
        """``(stamp µs, (width, height), time_base ns, encoding, [n] uint8 payload)`` of one
        event_camera_msgs/EventPacket message (of ``encoding``, where given, as the topic's first);
        big-endian ones are refused. For a mono packet, ``time_base`` is the header stamp (ns), the
        base of its events' ROS times (:func:`~fedetr.io.event_packet.decode_mono`)."""
        topic, given = self.topics["events"].topic, encoding
        stamp, off = self._after_header(data)
        off = self._align(off, 4)
        height, width = struct.unpack_from("<II", data, off)
        off = self._align(off + 8, 8)
        time_base, n = struct.unpack_from("<QI", data, off + 8)
        encoding = data[off + 20:off + 20 + n].rstrip(b"\0").decode("ascii", "replace")
        off += 20 + n
        (big,) = struct.unpack_from("<B", data, off)
        off = self._align(off + 1, 4)
        (size,) = struct.unpack_from("<I", data, off)
        if size != len(data) - off - 4:
            raise CorruptFileError(f"a message of {topic} is {len(data)} bytes, not an EventPacket of {size} bytes "
                                   f"of events", self.path)
        if big:
            raise FedetrError(f"{topic}: big-endian EventPacket messages ({encoding}) are not read", self.path)
        if encoding != (given or encoding):
            raise CorruptFileError(f"{topic}: EventPacket messages of encodings {given!r} and {encoding!r} in one "
                                   f"topic", self.path)
        if encoding == "mono":
            sec, nsec, _ = self.STAMP.unpack_from(data, 4)
            time_base = sec * 1_000_000_000 + nsec
        return stamp, (int(width), int(height)), time_base, encoding, np.frombuffer(data, np.uint8, size, off + 4)

    def _packet_events(self, packet: tuple, state: np.ndarray | None) -> np.ndarray:
        """The events of one :meth:`_packet`: evt3 decoded on from ``state`` (``t`` the sensor time),
        libcaer_cmp and libcaer on the clock of their ``time_base``, mono on the ROS clock of its stamp."""
        _, size, time_base, encoding, payload = packet
        topic = self.topics["events"].topic
        if encoding not in ENCODINGS:
            what = " (external trigger pulses, no camera events)" if encoding == "trigger" else ""
            raise FedetrError(f"{topic}: EventPacket encoding {encoding!r}{what} is not read "
                              f"(read: {', '.join(ENCODINGS)})", self.path)
        decoders = {"libcaer_cmp": decode_libcaer_cmp, "libcaer": decode_libcaer, "mono": decode_mono}
        try:
            if encoding == "evt3":
                return decode_evt3(payload, state, size)
            return decoders[encoding](payload, time_base, size)
        except ValueError as err:
            raise CorruptFileError(f"{topic}: a damaged {encoding} packet: {err}", self.path) from None

    def _evt3_state_before(self, first: int) -> np.ndarray:
        """The evt3 decoder state at event packet ``first``: the packets before it decoded from a fresh
        state, 4, 16, 64 .. of them, until they set its time and row (or from the topic's start, or
        :data:`EVT3_WARMUP_MESSAGES` of them)."""
        back = 4
        while True:
            state, start = evt3_state(), max(0, first - back)
            for data in self._messages("events", start, first):
                self._packet_events(self._packet(data, "evt3"), state)
            if not start or evt3_has_state(state) or back >= EVT3_WARMUP_MESSAGES:
                return state
            back *= 4

    def _evt3_offset(self) -> int:
        """µs from evt3 sensor time to ROS time: the stamp of the topic's first packet with an event
        minus that event's sensor time, decoding from the topic's start (0 without one)."""
        if self._offset_us is None:
            state, self._offset_us = evt3_state(), 0
            for data in self._messages("events"):
                packet = self._packet(data, "evt3")
                t = self._packet_events(packet, state)["t"]
                if len(t):
                    self._offset_us = packet[0] - int(t[0])
                    break
        return self._offset_us

    def _stated_size(self) -> tuple[tuple[int, int], str] | None:
        """``((width, height), where from)``: the first event message that states a size, else the first
        image; None when only the events' extent can tell."""
        for data in self._messages("events") if "events" in self.topics else ():
            is_packet = self.topics["events"].msgtype in PACKET_TYPES
            width, height = self._packet(data)[1] if is_packet else self._event_block(data)[1]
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
        head, count, decode = [], 0, self._event_decoder(0)
        for data in self._messages("events"):
            head.append(decode(data)["t"])
            count += len(head[-1])
            if count >= HEAD_EVENTS:
                break
        return ordered_start_us(np.concatenate(head) if head else np.zeros(0, np.int64))

    # ------------------------------------------------------------------ frames
    def _image(self, data: bytes, index: int) -> tuple[int, np.ndarray]:
        """``(stamp µs, [H, W] uint8 grey image)`` of one sensor_msgs/Image (or CompressedImage) message."""
        import cv2

        topic = self.topics["frames"].topic
        if self.topics["frames"].msgtype == COMPRESSED_IMAGE_TYPE:
            return self._compressed_image(data, index)
        stamp, off = self._after_header(data)
        off = self._align(off, 4)
        height, width, n = struct.unpack_from("<III", data, off)
        encoding = data[off + 12:off + 12 + n].rstrip(b"\0").decode("ascii", "replace")
        off += 12 + n
        big = struct.unpack_from("<B", data, off)[0]
        off = self._align(off + 1, 4)
        step, size = struct.unpack_from("<II", data, off)
        off += 8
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
        if encoding.startswith("bayer_"):
            return stamp, mosaic_to_grey(img[:, :, 0], encoding[6:10].upper())
        if channels > 1:
            code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY,
                    "rgba8": cv2.COLOR_RGBA2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY}[encoding]
            return stamp, cv2.cvtColor(np.ascontiguousarray(img), code)
        return stamp, np.ascontiguousarray(img[:, :, 0])

    def _compressed_image(self, data: bytes, index: int) -> tuple[int, np.ndarray]:
        """``(stamp µs, [H, W] uint8 grey image)`` of one sensor_msgs/CompressedImage message (decoded by
        OpenCV; colour to grey as OpenCV converts BGR, 16 bits to 8)."""
        import cv2

        topic = self.topics["frames"].topic
        stamp, off = self._after_header(data)
        off = self._align(off, 4)
        n = struct.unpack_from("<I", data, off)[0]
        kind = data[off + 4:off + 4 + n].rstrip(b"\0").decode("ascii", "replace")
        off = self._align(off + 4 + n, 4)
        size = struct.unpack_from("<I", data, off)[0]
        off += 4
        if size != len(data) - off:
            raise CorruptFileError(f"{topic}: compressed image {index} holds {len(data) - off} bytes, its "
                                   f"header says {size}", self.path)
        img = cv2.imdecode(np.frombuffer(data, np.uint8, size, off), cv2.IMREAD_UNCHANGED)
        if img is None or img.dtype not in (np.uint8, np.uint16) or img.ndim == 3 and img.shape[2] not in (1, 3, 4):
            raise CorruptFileError(f"{topic}: compressed image {index} ({kind!r}) is not an 8- or 16-bit grey or "
                                   "colour image OpenCV can decode", self.path)
        if img.ndim == 3:
            img = img[:, :, 0] if img.shape[2] == 1 else cv2.cvtColor(
                img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
        return stamp, (img >> 8).astype(np.uint8) if img.dtype == np.uint16 else img

    def _frames(self, first: int, decoded: list[tuple[int, np.ndarray]], lo_us: int | None,
                hi_us: int | None) -> Frames:
        """The frames whose exposure ends in ``[lo_us, hi_us)`` of the ``(stamp, image)`` list
        ``decoded``, images ``first ..`` of the topic."""
        shapes = {img.shape for _, img in decoded}
        if len(shapes) > 1:
            raise CorruptFileError(f"{self.topics['frames'].topic}: images of sizes "
                                   f"{', '.join(f'{w}x{h}' for h, w in sorted(shapes))} in one camera", self.path)
        stamps = np.array([stamp for stamp, _ in decoded], np.int64)
        exposure = self._exposures_of(first, len(decoded))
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
        if "frames" not in self.topics or not self._count("frames"):
            return None
        stamp, img = self._image(next(self._messages("frames", 0, 1)), 0)
        return _exposure_start(stamp, int(self._exposures_of(0, 1)[0])), img

    def _exposures_of(self, first: int, count: int) -> np.ndarray:
        """Exposure (µs) of the images ``first .. first + count - 1``: the exposure message nearest in
        bag time (0 without an exposure topic). Found by the bag times; only those messages are decoded."""
        if "exposure" not in self.topics or not count or not self._count("exposure"):
            return np.zeros(count, np.int64)
        at = _nearest(self._bag_times("exposure"), self._bag_times("frames")[first:first + count])
        lo = int(at.min())
        values = [struct.unpack_from("<i", data, self.ORIGIN)[0]
                  for data in self._messages("exposure", lo, int(at.max()) + 1)]
        return np.array(values, np.int64)[at - lo]

    # ------------------------------------------------------------------ IMU
    def _imu_row(self, data: bytes) -> tuple:
        """One sensor_msgs/Imu message as an :data:`~fedetr.recording.IMU_DTYPE` row (g, deg/s)."""
        t, off = self._after_header(data)
        off = self._align(off, 8)
        gx, gy, gz = struct.unpack_from("<3d", data, off + 32 + 72)
        ax, ay, az = struct.unpack_from("<3d", data, off + 32 + 72 + 24 + 72)
        return t, ax / G, ay / G, az / G, np.degrees(gx), np.degrees(gy), np.degrees(gz)

    # ------------------------------------------------------------------ reads
    @_short_messages_are_corrupt
    def first_time_us(self) -> int:
        """The recording's first time stamp (µs) over events, frame exposures and IMU."""
        first_frame = self._first_frame()
        imu = ([self._after_header(data)[0] for _, data in zip(range(16), self._messages("imu"))]
               if "imu" in self.topics else [])
        return earliest_time_us((self.first_event_us(), None if first_frame is None else first_frame[0],
                                 min(imu, default=None)), self.path)

    @_short_messages_are_corrupt
    def __call__(self, t_start_us: int | None = None, t_end_us: int | None = None) -> Recording:
        ranges = {}
        if "events" in self.topics:  # decoded with the repair margin, and the message before
            ranges["events"] = self._index_range("events", self._event_key, *widened_range(t_start_us, t_end_us),
                                                 before=1)
        if "frames" in self.topics:
            reach = None if t_start_us is None else t_start_us - FRAME_REACH_US
            ranges["frames"] = self._index_range("frames", self._stamp_key("frames"), reach, t_end_us)
        if "imu" in self.topics:
            ranges["imu"] = self._index_range("imu", self._stamp_key("imu"), t_start_us, t_end_us)
        blocks, images, rows = [], [], []
        decode = self._event_decoder(ranges["events"][0]) if "events" in ranges else None
        for kind, data in self._messages_of(ranges):
            if kind == "events":  # converted at once, so that the message's bytes are not kept
                blocks.append(decode(data))
            elif kind == "frames":
                images.append(self._image(data, ranges["frames"][0] + len(images)))
            else:
                rows.append(self._imu_row(data))
        events, repair = time_ordered(np.concatenate(blocks) if blocks else _events_of(np.zeros(0, _ROS_EVENT)),
                                      self.path, t_start_us, t_end_us)
        frames = frame_repair = None
        if "frames" in self.topics:
            frames, frame_repair = frames_in_order(self._frames(ranges["frames"][0], images, t_start_us, t_end_us),
                                                   self.path)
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
        meta = {"source": str(self.path), "format": self.FORMAT, "camera": self.camera, "sensor_size_from": size_from,
                "ros_topics": {k: c.topic for k, c in self.topics.items()}}
        if repair:
            meta["event_repair"] = repair
        if frame_repair:
            meta["frame_repair"] = frame_repair
        return Recording(events=events, sensor_size=size, frames=frames, imu=imu, metadata=meta)


class RosbagRangeReader(_BagRangeReader):
    """Range reads of one ROS 1 bag, which open it and read its index once (also what
    :func:`fedetr.io.stream.stream_recording` reads a bag with). ``reader(t_start_us, t_end_us)``
    equals :func:`read_rosbag` of that range.

    Args:
        path: a ROS 1 ``.bag`` file.
        camera: the topic namespace to read (e.g. ``"/davis/right"``); default as in the module notes.
    """

    FORMAT = "rosbag"

    def _open_bag(self):
        from rosbags.rosbag1 import Reader

        bag = Reader(self.path)
        try:
            bag.open()
        except self._damage_errors() as err:
            hint = " (run `rosbag reindex` on it)" if "not indexed" in str(err) else ""
            raise CorruptFileError(f"not a readable ROS 1 bag: {err or type(err).__name__}{hint}", self.path) from None
        return bag

    def _count(self, kind: str) -> int:
        return len(self.bag.indexes[self.topics[kind].id])

    def _bag_times(self, kind: str) -> np.ndarray:
        if kind not in self._times:
            self._times[kind] = np.array([e.time for e in self.bag.indexes[self.topics[kind].id]], np.int64)
        return self._times[kind]

    def _messages_of(self, ranges: dict[str, tuple[int, int | None]]) -> Iterator[tuple[str, bytes]]:
        """As the base class's, a bag's topics sharing its chunks (each chunk is decompressed once).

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
        if first is None:
            return
        for conn, _, data in itertools.chain([first], messages):
            if conn.id not in kinds:  # a damaged chunk's message naming another topic
                raise CorruptFileError(f"damaged bag data: a message of {conn.topic} where the index lists "
                                       f"{', '.join(self.topics[k].topic for k in ranges)}", self.path)
            yield kinds[conn.id], data

    def _damage_errors(self) -> tuple[type[BaseException], ...]:
        """What rosbags' ROS 1 reader raises on damaged chunks and indexes (its own errors, LZ4's, bz2's,
        its checks' assertions, unknown connection ids, damaged record lengths)."""
        from rosbags.rosbag1 import ReaderError

        return (ReaderError, RuntimeError, OSError, ValueError, EOFError, AssertionError, KeyError, struct.error,
                OverflowError, MemoryError)

    def _event_view(self, data: bytes, off: int, n: int) -> np.ndarray | None:
        if len(data) != off + n * _ROS_EVENT.itemsize:
            return None
        return np.frombuffer(data, _ROS_EVENT, n, off)


class Rosbag2RangeReader(_BagRangeReader):
    """Range reads of one ROS 2 bag (CDR messages), as :class:`RosbagRangeReader` of a ROS 1 bag.

    Opening it reads each chosen topic's bag times: from the sqlite3 index (one query), from an MCAP
    file's message indexes, or, for an MCAP file without them, by reading the topic once.

    Args:
        path: a ROS 2 bag folder (``metadata.yaml`` and its ``.db3`` or ``.mcap`` files), or one
            ``.db3`` or ``.mcap`` file.
        camera: the topic namespace to read; default as in the module notes.
    """

    FORMAT = "rosbag2"
    ORIGIN = 4  # after the CDR encapsulation header; fields are aligned relative to it
    STAMP = struct.Struct("<iII")  # builtin_interfaces/Time: int32 sec, uint32 nanosec

    def _open_bag(self):
        from rosbags.rosbag2 import Reader

        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file():
            raise CorruptFileError("a ROS 2 bag folder without metadata.yaml (one of its .db3 or .mcap files "
                                   "can be read alone)", self.path)
        try:
            bag = Reader(self.path)
            bag.open()
        except _damage_errors() + (FileNotFoundError, TypeError) as err:  # TypeError: damaged metadata
            raise CorruptFileError(f"not a readable ROS 2 bag: {err or type(err).__name__}", self.path) from None
        return bag

    def _count(self, kind: str) -> int:
        return len(self._bag_times(kind))

    def _bag_times(self, kind: str) -> np.ndarray:
        if kind not in self._times:
            conn = self.topics[kind]
            storages = getattr(self.bag.storage, "storages", [self.bag.storage])  # a folder's, or the file
            try:
                parts = [_storage_times(storage, own) for storage in storages for own in storage.connections
                         if (own.topic, own.msgtype) == (conn.topic, conn.msgtype)]
            except _damage_errors() as err:
                raise CorruptFileError(f"damaged bag index: {err}", self.path) from None
            self._times[kind] = np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
        return self._times[kind]

    def _messages_of(self, ranges: dict[str, tuple[int, int | None]]) -> Iterator[tuple[str, bytes]]:
        """As the base class's: one rosbags read of the bag times that span the ranges, each topic's
        messages before its range (in time, then those of the same bag time) skipped."""
        plan = {}  # connection id → [kind, first bag time ns, same-time messages to skip, messages to yield]
        for kind, (i0, i1) in ranges.items():
            times = self._bag_times(kind)
            i1 = len(times) if i1 is None else min(i1, len(times))
            if i0 < i1:
                plan[self.topics[kind].id] = [kind, int(times[i0]), i0 - int(np.searchsorted(times, times[i0])),
                                              i1 - i0, int(times[i1 - 1])]
        if not plan:
            return
        left = sum(p[3] for p in plan.values())
        messages = self._guarded(self.bag.messages([self.topics[p[0]] for p in plan.values()],
                                                   start=min(p[1] for p in plan.values()),
                                                   stop=max(p[4] for p in plan.values()) + 1))
        try:
            for conn, t_ns, data in messages:
                p = plan[conn.id]
                if t_ns < p[1] or not p[3]:
                    continue
                if p[2]:
                    p[2] -= 1
                    continue
                p[3] -= 1
                left -= 1
                yield p[0], data
                if not left:
                    break
            else:  # the storage ran out before the messages its index lists
                topics = ", ".join(self.topics[p[0]].topic for p in plan.values() if p[3])
                raise CorruptFileError(f"damaged bag: its index lists {left} more message(s) of {topics} "
                                       "than its data holds", self.path)
        finally:
            messages.close()

    def _damage_errors(self) -> tuple[type[BaseException], ...]:
        return _damage_errors()

    def _after_header(self, data: bytes) -> tuple[int, int]:
        if data[:2] != _CDR_LE[:2]:
            raise CorruptFileError(f"a message is not little-endian CDR (it starts {bytes(data[:4])!r})", self.path)
        return super()._after_header(data)

    def _align(self, off: int, size: int) -> int:
        return off + (-(off - self.ORIGIN) % size)

    def _event_view(self, data: bytes, off: int, n: int) -> np.ndarray | None:
        if len(data) != off + _cdr_events_size(n):
            return None
        block = np.empty(n, _CDR_EVENT)
        first, rest = _cdr_event_views(data, off, n)
        block[:1], block[1:] = first, rest  # structured assignment: field by field
        return block


def _damage_errors() -> tuple[type[BaseException], ...]:
    """What rosbags' ROS 2 reader and its storages (apsw, zstd) raise on damaged files (OverflowError
    and MemoryError: a damaged record length that it tries to read whole)."""
    import apsw
    from rosbags.rosbag2 import ReaderError

    return (ReaderError, apsw.Error, RuntimeError, OSError, ValueError, EOFError, struct.error, IndexError, KeyError,
            OverflowError, MemoryError)


def _storage_times(storage, conn) -> np.ndarray:
    """``[n]`` int64 bag times (ns, sorted) of connection ``conn``'s messages in one rosbags storage
    (``Sqlite3Reader``: its index; ``McapReader``: its chunks' message indexes, else a read of the topic)."""
    from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

    if isinstance(storage, Sqlite3Reader):
        rows = storage.dbconn.execute("SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp",
                                      (conn.id,))
        return np.fromiter((t for (t,) in rows), np.int64)
    offsets = [chunk.message_index_offsets[conn.id] for chunk in storage.chunks
               if conn.id in chunk.message_index_offsets]
    parts = []
    with open(storage.path, "rb") as fh:  # MCAP MessageIndex record: op 0x07, u64 record length,
        for offset in offsets:  # u16 channel, u32 length of the (u64 log time ns, u64 offset) pairs, the pairs
            fh.seek(offset)
            op, _, channel, size = struct.unpack("<BQHI", fh.read(15))
            if op != 0x07 or channel != conn.id:
                raise ValueError(f"no MCAP message index at offset {offset}")
            parts.append(np.frombuffer(fh.read(size), "<u8").reshape(-1, 2)[:, 0].astype(np.int64))
    times = np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
    if len(times) != conn.msgcount:  # unindexed: read the topic once
        times = np.fromiter((t for _, t, _ in storage.messages([conn])), np.int64)
    return times


def _cdr_events_size(n: int) -> int:
    """Bytes of ``n`` CDR dvs_msgs/Event after the sequence length: 13, then 16 each (see _CDR_NEXT)."""
    return 16 * n - 3 if n else 0


def _cdr_event_views(buffer, off: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``([min(n, 1)] _CDR_EVENT, [max(n - 1, 0)] _CDR_NEXT)`` views of the ``n`` CDR events at byte
    ``off`` of ``buffer`` (writable where ``buffer`` is)."""
    first = np.ndarray((min(n, 1),), _CDR_EVENT, buffer, off)
    if n < 2:
        return first, np.zeros(0, _CDR_NEXT)
    return first, np.ndarray((n - 1,), _CDR_NEXT, buffer, off + 14, (16,))


def _nearest(sorted_times: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index into (non-empty) ``sorted_times`` of the nearest to each of ``times``."""
    if len(sorted_times) == 1:
        return np.zeros(len(times), np.int64)
    at = np.clip(np.searchsorted(sorted_times, times), 1, len(sorted_times) - 1)
    return np.where(times - sorted_times[at - 1] <= sorted_times[at] - times, at - 1, at)


ROS2_SUFFIXES = {".db3": "sqlite3", ".mcap": "mcap"}
"""Suffix of a ROS 2 storage file → its storage (a ROS 2 bag is a folder of them, with ``metadata.yaml``)."""


def is_rosbag2(path: str | Path) -> bool:
    """Whether ``path`` names a ROS 2 bag: a folder (with ``metadata.yaml``) or a ``.db3``/``.mcap`` file."""
    path = Path(path)
    return path.is_dir() or path.suffix.lower() in ROS2_SUFFIXES


def open_rosbag(path: str | Path, camera: str | None = None) -> _BagRangeReader:
    """A :class:`Rosbag2RangeReader` of a ROS 2 bag (:func:`is_rosbag2`), else a :class:`RosbagRangeReader`."""
    return (Rosbag2RangeReader if is_rosbag2(path) else RosbagRangeReader)(path, camera)


def read_rosbag(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                relative: bool = False, camera: str | None = None) -> Recording:
    """Read one camera of a ROS 1 or ROS 2 bag, optionally only ``[t_start_us, t_end_us)``.

    Args:
        path: a ``.bag`` file (ROS 1, format 2.0, indexed), a ROS 2 bag folder, or one ``.db3`` or
            ``.mcap`` file of one.
        t_start_us, t_end_us: time range (µs on the bag's clock, or from its first time stamp with
            ``relative``; None: unbounded); only the messages that can hold it are decoded.
        camera: the topic namespace (``"/davis/right"``); default as in the module notes.
    """
    with open_rosbag(path, camera) as reader:
        if relative and (t_start_us is not None or t_end_us is not None):
            t_start_us, t_end_us = offset_range(reader.first_time_us(), t_start_us, t_end_us)
        return reader(t_start_us, t_end_us)


EVENT_MESSAGE_US = 10_000
"""Time span of one written EventArray message (µs): 100 messages a second (rpg_dvs_ros: 30 by default)."""

_DVS_MSGS = {"dvs_msgs/msg/Event": "uint16 x\nuint16 y\ntime ts\nbool polarity\n",
             "dvs_msgs/msg/EventArray": "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"}


def _types(store_name: str):
    """rosbags' type store ``store_name`` (a ``rosbags.typesys.Stores`` name), with rpg_dvs_ros's
    message types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores[store_name])
    types = {}
    for name, text in _DVS_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def _ros1_types():
    """rosbags' ROS 1 (Noetic) type store, with rpg_dvs_ros's message types registered."""
    return _types("ROS1_NOETIC")


def _ros2_types():
    """rosbags' ROS 2 (Humble) type store, with rpg_dvs_ros's message types registered."""
    return _types("ROS2_HUMBLE")


def _header(seq: int, t_us: int) -> bytes:
    """A serialised std_msgs/Header (empty frame_id) stamped ``t_us``."""
    return struct.pack("<IIII", seq, t_us // 1_000_000, t_us % 1_000_000 * 1000, 0)


def event_array_bytes(seq: int, events: np.ndarray, sensor_size: tuple[int, int]) -> bytes:
    """A serialised dvs_msgs/EventArray of ``events`` (:data:`~fedetr.recording.EVENT_DTYPE`, µs ≥ 0),
    stamped at its first event (as rpg_dvs_ros does)."""
    block = np.empty(len(events), _ROS_EVENT)
    _fill_events(block, events)
    t = events["t"]
    return (_header(seq, int(t[0]) if len(t) else 0) + struct.pack("<III", sensor_size[1], sensor_size[0], len(block))
            + block.tobytes())


def event_array_cdr(events: np.ndarray, sensor_size: tuple[int, int]) -> bytes:
    """A CDR (ROS 2) dvs_msgs/EventArray of ``events`` (:data:`~fedetr.recording.EVENT_DTYPE`, µs),
    stamped at its first event, empty frame_id: the bytes rosbags' ``serialize_cdr`` makes of it."""
    t = events["t"].astype(np.int64)
    t0 = int(t[0]) if len(t) else 0
    head = (_CDR_LE + struct.pack("<iII", t0 // 1_000_000, t0 % 1_000_000 * 1000, 1) + b"\0\0\0\0"
            + struct.pack("<III", sensor_size[1], sensor_size[0], len(t)))  # frame_id "" (NUL, 3 padding)
    buffer = bytearray(len(head) + _cdr_events_size(len(t)))
    buffer[:len(head)] = head
    for view, lo in zip(_cdr_event_views(buffer, len(head), len(t)), (0, 1)):
        _fill_events(view, events[lo:lo + len(view)])
    return bytes(buffer)


def _fill_events(block: np.ndarray, events: np.ndarray) -> None:
    """Write ``events`` (:data:`~fedetr.recording.EVENT_DTYPE`, µs ≥ 0) into the ``x, y, sec, nsec, p``
    fields of ``block`` (a ROS 1 or CDR event layout), in place."""
    t = events["t"].astype(np.int64)
    block["x"], block["y"], block["p"] = events["x"], events["y"], events["p"] > 0
    block["sec"], block["nsec"] = t // 1_000_000, t % 1_000_000 * 1000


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


class _Ros2Messages:
    """The CDR bytes of the messages :func:`write_rosbag` writes to a ROS 2 bag: events by
    :func:`event_array_cdr`, the others by rosbags' serialiser (one message per frame or sample)."""

    def __init__(self, store):
        self.store, self.types = store, store.types

    def _header(self, t_us: int):
        time = self.types["builtin_interfaces/msg/Time"](sec=t_us // 1_000_000, nanosec=t_us % 1_000_000 * 1000)
        return self.types["std_msgs/msg/Header"](stamp=time, frame_id="")

    def events(self, seq: int, events: np.ndarray, sensor_size: tuple[int, int]) -> bytes:
        return event_array_cdr(events, sensor_size)

    def image(self, seq: int, t_us: int, image: np.ndarray) -> bytes:
        height, width = image.shape
        msg = self.types[IMAGE_TYPE](header=self._header(t_us), height=height, width=width, encoding="mono8",
                                     is_bigendian=0, step=width, data=np.ascontiguousarray(image, np.uint8).ravel())
        return bytes(self.store.serialize_cdr(msg, IMAGE_TYPE))

    def exposure(self, exposure_us: int) -> bytes:
        return bytes(self.store.serialize_cdr(self.types[EXPOSURE_TYPE](data=exposure_us), EXPOSURE_TYPE))

    def imu(self, seq: int, sample) -> bytes:
        vector, no_covariance = self.types["geometry_msgs/msg/Vector3"], np.zeros(9)
        gyro = np.radians(np.array([sample["gx"], sample["gy"], sample["gz"]], np.float64))
        accel = np.array([sample["ax"], sample["ay"], sample["az"]], np.float64) * G
        msg = self.types[IMU_TYPE](
            header=self._header(int(sample["t"])),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=np.array([-1.0] + [0.0] * 8), angular_velocity=vector(*gyro),
            angular_velocity_covariance=no_covariance, linear_acceleration=vector(*accel),
            linear_acceleration_covariance=no_covariance)
        return bytes(self.store.serialize_cdr(msg, IMU_TYPE))


class _Ros1Messages:
    """The ROS 1 bytes of the messages :func:`write_rosbag` writes to a ROS 1 bag."""

    events = staticmethod(event_array_bytes)
    image = staticmethod(image_bytes)
    imu = staticmethod(imu_bytes)

    @staticmethod
    def exposure(exposure_us: int) -> bytes:
        return struct.pack("<i", exposure_us)


_TOPIC_TYPES = {"events": EVENT_TYPES[0], "image_raw": IMAGE_TYPE, "exposure": EXPOSURE_TYPE, "imu": IMU_TYPE}
"""Topic (under the camera) → message type, of what :func:`write_rosbag` writes."""


def _bag_messages(rec: Recording, message_us: int, encode) -> Iterator[tuple[int, str, bytes]]:
    """``(bag time µs, topic name, bytes)`` of ``rec`` as rpg_dvs_ros's messages, serialised by
    ``encode`` (:class:`_Ros1Messages`, :class:`_Ros2Messages`), in time order: each stream is,
    and they are merged one message at a time, never the whole bag in memory."""
    def event_messages():
        ev = rec.events
        if not len(ev):
            return
        bounds = np.searchsorted(ev["t"], np.arange(int(ev["t"][0]), int(ev["t"][-1]) + message_us, message_us))
        bounds = np.unique(np.append(bounds, len(ev)))
        for seq, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:])):
            yield int(ev["t"][lo]), 0, "events", encode.events(seq, ev[lo:hi], rec.sensor_size)

    def frame_messages():
        fr = rec.frames
        for k in range(0 if fr is None else len(fr)):
            start, exposure = int(fr.exposure_start_us[k]), int(fr.exposure_us[k])
            img = fr.images[k] if fr.images.dtype == np.uint8 else np.clip(np.rint(fr.images[k]), 0, 255).astype(np.uint8)
            stamp = start + exposure // 2
            yield stamp, 1, "image_raw", encode.image(k, stamp, img)
            yield stamp, 2, "exposure", encode.exposure(exposure)

    def imu_messages():
        for k, sample in enumerate(() if rec.imu is None else rec.imu):
            yield int(sample["t"]), 3, "imu", encode.imu(k, sample)

    for t_us, _, name, data in heapq.merge(event_messages(), frame_messages(), imu_messages()):
        yield t_us, name, data


def _present_topics(rec: Recording) -> list[str]:
    """The topic names (under the camera) :func:`write_rosbag` writes for ``rec``: those it has data for."""
    has_frames = rec.frames is not None and len(rec.frames) > 0
    present = {"events": len(rec.events) > 0, "image_raw": has_frames, "exposure": has_frames,
               "imu": rec.imu is not None and len(rec.imu) > 0}
    return [name for name in _TOPIC_TYPES if present[name]]


def write_rosbag(rec: Recording, path: str | Path, *, camera: str = "/dvs", message_us: int = EVENT_MESSAGE_US,
                 storage: str = "sqlite3") -> Path:
    """Write ``rec`` as a ROS bag with rpg_dvs_ros's topics under ``camera``, atomically.

    ``path`` ending in ``.bag``: a ROS 1 bag (LZ4 chunks); in ``.db3`` or ``.mcap``: a single ROS 2
    storage file (sqlite3, MCAP) without ``metadata.yaml`` (fedetr, rosbags and ``ros2 bag`` read it);
    otherwise a ROS 2 bag folder holding ``metadata.yaml`` and ``<name>.db3`` or ``<name>.mcap``
    (``storage``: ``"sqlite3"`` or ``"mcap"``), never over an existing folder.

    Events go in dvs_msgs/EventArray messages of ``message_us`` each; a frame is stamped at the middle
    of its exposure (``start + exposure // 2``, libcaer's frame time), its exposure (µs) follows on
    ``<camera>/exposure``; IMU samples become sensor_msgs/Imu. Bag times are the messages' stamps.
    Times must be ≥ 0 µs (ROS time is unsigned).
    """
    path, camera = Path(path), "/" + camera.strip("/")
    if rec.sample_count() and rec.t_start_us < 0:
        raise FedetrError("ROS bags cannot hold negative times", path)
    if path.suffix.lower() == ".bag":
        return _write_ros1(rec, path, camera, message_us)
    if path.suffix.lower() in ROS2_SUFFIXES:  # the one storage file of a folder written beside it
        with _staging(path) as tmp:
            folder = _write_ros2(rec, tmp / path.stem, camera, message_us, ROS2_SUFFIXES[path.suffix.lower()])
            os.replace(folder / f"{path.stem}{path.suffix.lower()}", path)
        return path
    if storage not in ("sqlite3", "mcap"):
        raise FedetrError(f"ROS 2 storage {storage!r} is not written (written: sqlite3, mcap)", path)
    if path.exists():
        raise FedetrError("already exists; ROS 2 bag folders are not overwritten", path)
    with _staging(path) as tmp:
        _write_ros2(rec, tmp / path.name, camera, message_us, storage).rename(path)
    return path


@contextlib.contextmanager
def _staging(path: Path) -> Iterator[Path]:
    """A temporary folder beside ``path``, removed afterwards whatever happens (what is to stay is
    renamed out of it first)."""
    import shutil
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent))
    try:
        yield tmp
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _write_ros1(rec: Recording, path: Path, camera: str, message_us: int) -> Path:
    """:func:`write_rosbag` of a ``.bag`` path."""
    from rosbags.rosbag1 import Writer

    from fedetr.atomic import atomic_output

    store = _ros1_types()
    with atomic_output(path) as tmp:
        tmp.unlink()  # rosbags creates the file itself, and never over an existing one
        writer = Writer(tmp)
        writer.set_compression(Writer.CompressionFormat.LZ4)
        with writer:
            conns = {}
            for name in _present_topics(rec):
                msgdef, md5 = store.generate_msgdef(_TOPIC_TYPES[name], ros_version=1)
                conns[name] = writer.add_connection(f"{camera}/{name}", _TOPIC_TYPES[name], msgdef=msgdef, md5sum=md5)
            for t_us, name, data in _bag_messages(rec, message_us, _Ros1Messages):
                writer.write(conns[name], t_us * 1000, data)
    return path


def _write_ros2(rec: Recording, folder: Path, camera: str, message_us: int, storage: str) -> Path:
    """``rec`` as a new ROS 2 bag ``folder`` (rosbag2 version 9; ``storage`` ``"sqlite3"`` or ``"mcap"``)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = _ros2_types()
    with Writer(folder, version=9, storage_plugin=StoragePlugin[storage.upper()]) as writer:
        conns = {name: writer.add_connection(f"{camera}/{name}", _TOPIC_TYPES[name], typestore=store)
                 for name in _present_topics(rec)}
        for t_us, name, data in _bag_messages(rec, message_us, _Ros2Messages(store)):
            writer.write(conns[name], t_us * 1000, data)
    return folder
