"""Payloads of ``event_camera_msgs/EventPacket`` messages: the encodings of the ROS drivers
metavision_driver (Prophesee, ``evt3``) and libcaer_driver (DAVIS, DVXplorer: ``libcaer_cmp``,
the default, or ``libcaer``), and the ``mono`` encoding of their earlier versions, decoded with
numpy and one compiled loop over 16-bit words.

Facts from the public sources of ros-event-camera on GitHub (read, not copied): event_camera_msgs
(``msg_ros2/EventPacket.msg``, README), event_camera_codecs (``evt3_types.h``, ``evt3_decoder.h``,
``libcaer_cmp_types.h``, ``libcaer_cmp_decoder.h``, ``libcaer_decoder.h``, ``mono_decoder.h``,
``mono_encoder.h``, ``decoder_factory.h``),
metavision_driver (``src/driver_ros2.cpp``, README), libcaer_driver (``src/message_converter.cpp``,
``include/libcaer_driver/compression_tokens.hpp``, ``src/driver.cpp``, README); and Prophesee's
EVT 3.0 page.

* The message: ``header, uint32 height, uint32 width, uint64 seq, uint64 time_base, string encoding,
  bool is_bigendian, uint8[] events``; both drivers fill ``width``/``height`` with the sensor size,
  libcaer_driver ``is_bigendian`` with the host's (metavision_driver leaves it false); rosbag.py
  parses it.
* ``evt3`` (metavision_driver: the SDK's raw buffers copied as they come, ``time_base = 0``,
  ``header.stamp`` the host time the message's first buffer arrived): little-endian 16-bit words,
  the code in bits 15-12:

  - 0 ADDR_Y: y = bits 10-0 (bit 11: master/slave), the row of what follows;
  - 2 ADDR_X: one event, x = bits 10-0, polarity = bit 11, at that row and the time;
  - 3 VECT_BASE_X: x = bits 10-0 and polarity = bit 11 of the vector words after it;
  - 4 VECT_12: events at x = base + i for each set bit i of bits 11-0, then base += 12;
  - 5 VECT_8: the same with bits 7-0, base += 8;
  - 6 TIME_LOW, 8 TIME_HIGH: bits 11-0 and 23-12 of the 24-bit sensor time (µs);
  - 7, 9, 10, 14, 15 (CONTINUED_4, padding of Lucid cameras, EXT_TRIGGER, OTHERS, CONTINUED_12):
    skipped; 1, 11, 12, 13 are no EVT 3.0 words: the packet is damaged.

  The time is valid from the first TIME_LOW after a TIME_HIGH; the 24-bit time wraps every
  16.78 s, a TIME_HIGH more than 10 steps (41 ms) below the last one counting as a wrap (smaller
  steps back are bit noise, as the codec has it). The decoder state (time, row, vector base) runs
  on from packet to packet, as the codec's (one decoder per topic): the SDK's buffers split the
  stream anywhere, and a message need not hold a TIME_HIGH (one every 4.1 ms). Where a stream
  starts mid-way, an event before its first ADDR_Y (a vector before its first VECT_BASE_X) is
  dropped, where the codec puts it on row 0 (column 0).
* ``libcaer_cmp`` (libcaer_driver's default): the same 16-bit word frame with other codes and the
  roles crossed over (a column, then vectors along y): 0 TIME_HIGH, 1 TIME_LOW (the 24-bit time, µs,
  since the message's first event, whose sensor time is ``time_base`` ns), 2 ADDR_X (x = bits 10-0,
  the column of what follows), 3 ADDR_Y (one event: y = bits 10-0, polarity = bit 11), 4
  VECT_BASE_Y (y base, polarity), 5 VECT_8 (events at y = base + i for bits 7-0; base += 8); 6 and
  up are damage (6, VECT_12, is named in the codec's types, but neither written by the driver nor
  decoded by the codec). Each message starts at time 0 with an ADDR_X word: nothing runs on
  between messages.
* ``mono`` (the encoding of the drivers' earlier ``event_array_msgs/EventArray`` messages, the same
  fields): one little-endian uint64 per event, bits 31-0 ``dt`` (ns), 47-32 x, 62-48 y, 63
  polarity. ``time_base + dt`` is the sensor time, ``header.stamp + dt`` the ROS time (event_camera_msgs'
  README; metavision_driver stamps a message with the ROS time of the sensor time in its
  ``time_base``): decoded on the ROS clock, the evt3 packets' clock.
* ``trigger``: external trigger pulses (no camera events): refused by the reader.
* ``libcaer``: libcaer's polarity events as they are, 8 bytes each: uint32 ``data`` (bit 1
  polarity, bits 16-2 y, bits 31-17 x; bit 0, libcaer's valid mark, is ignored, as by the codec)
  and int32 time stamp (µs, 31 bits); the time is ``time_base`` ns + stamp µs, plus 2^31 µs for
  each time the stamp goes back within the message.

Events outside the message's ``width`` x ``height`` are dropped, as the codec does.
"""

from __future__ import annotations

import numba
import numpy as np

from fedetr.recording import make_events

ENCODINGS = ("evt3", "libcaer_cmp", "libcaer", "mono")
"""The ``encoding`` values decoded here."""

EVT3_WRAP_US = 1 << 24
"""Period of EVT 3.0's 24-bit sensor time (µs)."""

_LINE, _SINGLE, _BASE, _VECT12, _VECT8, _TIME_LOW, _TIME_HIGH, _SKIP, _BAD = range(9)
"""Roles of a word: sets the line (evt3: row; libcaer_cmp: column), one event along it, the vector
base, a 12- or 8-bit vector, the time's low or high 12 bits, nothing, damage."""

_EVT3_ROLES = np.array([_LINE, _BAD, _SINGLE, _BASE, _VECT12, _VECT8, _TIME_LOW, _SKIP, _TIME_HIGH, _SKIP, _SKIP,
                        _BAD, _BAD, _BAD, _SKIP, _SKIP], np.int64)
_CMP_ROLES = np.array([_TIME_HIGH, _TIME_LOW, _LINE, _SINGLE, _BASE, _VECT8] + [_BAD] * 10, np.int64)
"""Word code (bits 15-12) → role, of evt3 and of libcaer_cmp."""

_HIGH_SEEN, _VALID, _LINE_SEEN, _BASE_SEEN = 1, 2, 4, 8
"""Bits of the state's flags: a TIME_HIGH seen, the time valid (a TIME_LOW after it), a line, a vector base."""

_WRAP_STEPS = 10
"""How many TIME_HIGH steps back (of 4096 µs) are bit noise rather than a wrap of the 24-bit time."""


def evt3_state() -> np.ndarray:
    """A fresh evt3 decoder state, ``[6]`` int64: time high bits (µs, wraps counted), time low bits,
    flags, row, vector base x, vector polarity; no time, row or base yet."""
    return np.zeros(6, np.int64)


def evt3_has_state(state: np.ndarray) -> bool:
    """Whether ``state`` has a valid time and a row: a decoder started mid-stream that has reached
    them decodes the following words as one started earlier does (its count of wraps aside)."""
    return int(state[2]) & (_VALID | _LINE_SEEN) == _VALID | _LINE_SEEN


@numba.njit(cache=True, nogil=True)
def _decode_words(words, roles, state, along, line, pol, t):  # pragma: no cover - compiled
    """Run the word state machine over ``words`` ([n] uint16) from ``state`` (updated in place),
    writing each event's coordinate along its vector, its line, polarity (0/1) and time (µs) to
    the output arrays. Returns the event count, or ``-1 - i`` for a word ``i`` whose role is bad."""
    high, low, flags, cur, base, vpol = state[0], state[1], state[2], state[3], state[4], state[5]
    ready = _VALID | _LINE_SEEN
    n = 0
    for i in range(words.shape[0]):
        w = np.int64(words[i])
        role = roles[w >> 12]
        v = w & 0xFFF
        if role == _SINGLE:
            if flags & ready == ready:
                along[n], line[n], pol[n], t[n] = v & 0x7FF, cur, v >> 11, high | low
                n += 1
        elif role == _LINE:
            cur = v & 0x7FF
            flags |= _LINE_SEEN
        elif role == _BASE:
            base, vpol = v & 0x7FF, v >> 11
            flags |= _BASE_SEEN
        elif role == _VECT12 or role == _VECT8:
            size = 12 if role == _VECT12 else 8
            if flags & (ready | _BASE_SEEN) == ready | _BASE_SEEN:
                for b in range(size):
                    if (v >> b) & 1:
                        along[n], line[n], pol[n], t[n] = base + b, cur, vpol, high | low
                        n += 1
            base += size
        elif role == _TIME_LOW:
            low = v
            if flags & _HIGH_SEEN:
                flags |= _VALID
        elif role == _TIME_HIGH:
            last = (high >> 12) & 0xFFF
            if v < last and last - v > _WRAP_STEPS:
                high += 1 << 24
            high = ((high >> 24) << 24) | (v << 12)
            flags |= _HIGH_SEEN
        elif role == _BAD:
            return -1 - i
    state[0], state[1], state[2], state[3], state[4], state[5] = high, low, flags, cur, base, vpol
    return n


def _set_bits(values: np.ndarray) -> int:
    """How many bits are set in ``values`` (``[n]`` uint16); ``np.bitwise_count`` needs numpy 2,
    fedetr supports numpy 1.26 on."""
    return int(np.unpackbits(np.ascontiguousarray(values, "<u2").view(np.uint8)).sum())


def _word_events(payload: np.ndarray, roles: np.ndarray, state: np.ndarray, name: str,
                 lines_are_rows: bool) -> tuple[np.ndarray, ...]:
    """``(t µs, x, y, polarity 0/1)`` of the 16-bit words of ``payload`` (``[n]`` uint8) run through
    the state machine with ``roles`` from ``state``; a ``ValueError`` where a word is no ``name`` word."""
    if len(payload) % 2:
        raise ValueError(f"{len(payload)} bytes, not whole 16-bit {name} words")
    words = payload.view("<u2")
    role = roles[words >> 12]
    v = words & 0xFFF
    cap = (int(np.count_nonzero(role == _SINGLE)) + _set_bits(v[role == _VECT12])
           + _set_bits(v[role == _VECT8] & 0xFF))
    along, line, t = np.empty(cap, np.int64), np.empty(cap, np.int64), np.empty(cap, np.int64)
    pol = np.empty(cap, np.int64)
    n = _decode_words(words, roles, state, along, line, pol, t)
    if n < 0:
        raise ValueError(f"word {-1 - n} (0x{int(words[-1 - n]):04x}) is no {name} word")
    x, y = (along, line) if lines_are_rows else (line, along)
    return t[:n], x[:n], y[:n], pol[:n]


def _events_inside(t, x, y, p, sensor_size: tuple[int, int]) -> np.ndarray:
    """:data:`~fedetr.recording.EVENT_DTYPE` events of the columns, those outside ``sensor_size``
    (width, height; 0: unknown) dropped."""
    width, height = sensor_size
    if width > 0 and height > 0:
        keep = (x < width) & (y < height)
        if not keep.all():
            t, x, y, p = t[keep], x[keep], y[keep], p[keep]
    return make_events(t, x, y, np.asarray(p) > 0)


def decode_evt3(payload: np.ndarray, state: np.ndarray, sensor_size: tuple[int, int]) -> np.ndarray:
    """``[n]`` :data:`~fedetr.recording.EVENT_DTYPE` events of one evt3 packet (``[m]`` uint8), ``t`` the
    sensor time (µs, wraps counted from where ``state`` started), decoding on from ``state``
    (:func:`evt3_state`; updated). A ``ValueError`` where a word is no EVT 3.0 word."""
    return _events_inside(*_word_events(payload, _EVT3_ROLES, state, "EVT 3.0", True), sensor_size)


def evt3_to_ros_time(events: np.ndarray, stamp_us: int, offset_us: int) -> np.ndarray:
    """evt3 ``events`` of one packet (``t``: sensor time, wraps counted from anywhere) moved, in place,
    to the ROS clock: sensor time + ``offset_us``, with as many 24-bit wraps as put the packet's first
    event nearest to its ``stamp_us`` (right while the host and sensor clocks drift apart by less
    than half a wrap, 8.4 s). Returns ``events``."""
    if len(events):
        wraps = round((stamp_us - offset_us - int(events["t"][0])) / EVT3_WRAP_US)
        events["t"] += wraps * EVT3_WRAP_US + offset_us
    return events


def decode_libcaer_cmp(payload: np.ndarray, time_base_ns: int, sensor_size: tuple[int, int]) -> np.ndarray:
    """``[n]`` events of one libcaer_cmp packet (``[m]`` uint8), ``t`` µs on the clock of ``time_base_ns``."""
    state = np.array([0, 0, _HIGH_SEEN | _VALID, 0, 0, 0], np.int64)  # each message starts at time 0
    t, x, y, p = _word_events(payload, _CMP_ROLES, state, "libcaer_cmp", False)
    return _events_inside(t + time_base_ns // 1000, x, y, p, sensor_size)


_LIBCAER_EVENT = np.dtype([("data", "<u4"), ("ts", "<i4")])
"""libcaer's polarity event: the packed bit fields, the time stamp (µs)."""


def decode_libcaer(payload: np.ndarray, time_base_ns: int, sensor_size: tuple[int, int]) -> np.ndarray:
    """``[n]`` events of one libcaer packet (``[m]`` uint8), ``t`` µs on the clock of ``time_base_ns``.
    A ``ValueError`` for a size that is not whole events or a negative time stamp."""
    if len(payload) % _LIBCAER_EVENT.itemsize:
        raise ValueError(f"{len(payload)} bytes, not whole 8-byte libcaer events")
    raw = payload.view(_LIBCAER_EVENT)
    ts = raw["ts"].astype(np.int64)
    if len(ts) and ts.min() < 0:
        raise ValueError(f"a negative libcaer time stamp ({int(ts.min())} µs)")
    wraps = np.cumsum(np.diff(ts, prepend=ts[:1]) < 0) << 31
    data = raw["data"].astype(np.int64)
    return _events_inside(time_base_ns // 1000 + ts + wraps, (data >> 17) & 0x7FFF, (data >> 2) & 0x7FFF,
                          (data >> 1) & 1, sensor_size)


def decode_mono(payload: np.ndarray, stamp_ns: int, sensor_size: tuple[int, int]) -> np.ndarray:
    """``[n]`` events of one mono packet (``[m]`` uint8), ``t`` µs on the ROS clock: ``(stamp_ns + dt) // 1000``.
    A ``ValueError`` for a size that is not whole 8-byte events."""
    if len(payload) % 8:
        raise ValueError(f"{len(payload)} bytes, not whole 8-byte mono events")
    raw = payload.view("<u8").astype(np.uint64)
    dt = (raw & np.uint64(0xFFFFFFFF)).astype(np.int64)
    return _events_inside((stamp_ns + dt) // 1000, ((raw >> np.uint64(32)) & np.uint64(0xFFFF)).astype(np.int64),
                          ((raw >> np.uint64(48)) & np.uint64(0x7FFF)).astype(np.int64),
                          (raw >> np.uint64(63)).astype(np.int64), sensor_size)
