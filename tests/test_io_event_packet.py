"""EventPacket payloads (evt3, libcaer_cmp, libcaer, mono): decoded as an independent small encoder of the
documented word layouts (here) writes them, word by word and across packet boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from fedetr.io.event_packet import (EVT3_WRAP_US, decode_evt3, decode_libcaer, decode_libcaer_cmp, decode_mono,
                                    evt3_has_state, evt3_state)
from fedetr.recording import make_events


def _u16(words) -> np.ndarray:
    """``[n]`` uint8 payload of 16-bit ``words``, little-endian."""
    return np.asarray(words, "<u2").view(np.uint8)


def _runs(keys: list[tuple], along: np.ndarray, reach: int) -> list[tuple[int, int]]:
    """``(start, end)`` runs of consecutive events with equal ``keys`` and ``along`` rising within ``reach``."""
    runs, i = [], 0
    while i < len(keys):
        j = i + 1
        while j < len(keys) and keys[j] == keys[i] and along[j - 1] < along[j] < along[i] + reach:
            j += 1
        runs.append((i, j))
        i = j
    return runs


def evt3_encode(t, x, y, p) -> tuple[np.ndarray, np.ndarray]:
    """EVT 3.0 words of events sorted by ``(t, y, p, x)`` (``t`` sensor µs, wrapping at 2^24), and
    each word's event index: TIME_HIGH (0x8) and TIME_LOW (0x6) where they change, ADDR_Y (0x0) where
    the row does; runs of one time, row and polarity within 20 columns as VECT_BASE_X (0x3) and
    VECT_8 (0x5), or VECT_12 (0x4) and a VECT_8 for columns 12-19; other events as ADDR_X (0x2)."""
    words, owner, high, low, row = [], [], None, None, None
    keys = list(zip(t.tolist(), y.tolist(), p.tolist()))
    for i, j in _runs(keys, x, 20):
        now = int(t[i]) % EVT3_WRAP_US
        head = [0x8000 | now >> 12] if now >> 12 != high else []
        head += [0x6000 | now & 0xFFF] if now & 0xFFF != low else []
        head += [int(y[i])] if y[i] != row else []
        high, low, row = now >> 12, now & 0xFFF, y[i]
        pol = int(p[i]) << 11
        if j - i == 1:
            body = [0x2000 | pol | int(x[i])]
        else:
            offsets = (x[i:j] - x[i]).astype(np.int64)
            low12, high8 = (sum(1 << int(o) for o in part) for part in (offsets[offsets < 12], offsets[offsets >= 12] - 12))
            body = [0x3000 | pol | int(x[i])]
            if offsets.max() < 8:
                body.append(0x5000 | low12)
            else:
                body += [0x4000 | low12] + ([0x5000 | high8] if high8 else [])
        words += head + body
        owner += [i] * (len(head) + len(body))
    return np.array(words, np.uint16), np.array(owner, np.int64)


def libcaer_cmp_encode(t, x, y, p) -> np.ndarray:
    """libcaer_cmp payload of one message's events sorted by ``(t, x, p, y)`` (``t`` µs): an ADDR_X
    (0x2) first, TIME_HIGH (0x0) / TIME_LOW (0x1) of the time since the first event where they change,
    ADDR_X where the column does, runs of one time, column and polarity within one 8-row block as
    VECT_BASE_Y (0x4) + VECT_8 (0x5), others as ADDR_Y (0x3)."""
    words, high, low, col = [0x2000 | int(x[0])], 0, 0, int(x[0])
    keys = list(zip(t.tolist(), x.tolist(), p.tolist(), (y // 8).tolist()))
    for i, j in _runs(keys, y, 8):
        dt = int(t[i] - t[0])
        if dt >> 12 != high:
            words.append(dt >> 12)
        if dt & 0xFFF != low:
            words.append(0x1000 | dt & 0xFFF)
        if x[i] != col:
            words.append(0x2000 | int(x[i]))
        high, low, col = dt >> 12, dt & 0xFFF, int(x[i])
        pol = int(p[i]) << 11
        if j - i == 1:
            words.append(0x3000 | pol | int(y[i]))
        else:
            base = int(y[i]) & ~7
            words += [0x4000 | pol | base, 0x5000 | sum(1 << int(v - base) for v in y[i:j])]
    return _u16(words)


def libcaer_encode(camera_us, x, y, p) -> np.ndarray:
    """libcaer payload: per event uint32 ``x << 17 | y << 2 | p << 1 | 1`` (valid) and int32 camera
    time (µs) modulo 2^31."""
    raw = np.empty(len(x), [("data", "<u4"), ("ts", "<i4")])
    raw["data"] = (x.astype(np.uint32) << 17) | (y.astype(np.uint32) << 2) | (p.astype(np.uint32) << 1) | 1
    raw["ts"] = camera_us % (1 << 31)
    return raw.view(np.uint8)


def mono_encode(dt_ns, x, y, p) -> np.ndarray:
    """mono payload (event_camera_msgs' README): per event one little-endian uint64
    ``p << 63 | y << 48 | x << 32 | dt`` (ns after the packet's stamp)."""
    packed = ((p.astype(np.uint64) << np.uint64(63)) | (y.astype(np.uint64) << np.uint64(48))
              | (x.astype(np.uint64) << np.uint64(32)) | dt_ns.astype(np.uint64))
    return packed.astype("<u8").view(np.uint8)


def random_events(n: int, t0: int, span_us: int, size: tuple[int, int], seed: int, order: str = "typx"):
    """``(t, x, y, p)`` of ``n`` events, many in runs of one time, row and polarity (vectors), unique
    ``(t, x, y)``, sorted by the fields ``order`` names (``"typx"``: evt3's, ``"txpy"``: libcaer_cmp's)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(t0, t0 + span_us, n)).astype(np.int64)
    x, y, p = rng.integers(0, size[0], n), rng.integers(0, size[1], n), rng.integers(0, 2, n)
    runs = rng.random(n) < 0.6  # the event of the one before it, a column or a row on
    along = (x, y) if order == "typx" else (y, x)
    for k in np.flatnonzero(runs[1:]) + 1:
        t[k], along[1][k], p[k] = t[k - 1], along[1][k - 1], p[k - 1]
        along[0][k] = min(along[0][k - 1] + int(rng.integers(1, 4)), size[0 if order == "typx" else 1] - 1)
    fields = {"t": t, "x": x, "y": y, "p": p}
    keep = np.unique(np.stack([t, x, y]), axis=1, return_index=True)[1]
    cols = [fields[k][keep] for k in "txyp"]
    at = np.lexsort([dict(zip("txyp", cols))[k] for k in reversed(order)])
    return tuple(c[at] for c in cols)


def test_evt3_words_vectors_time_and_state_across_packets():
    state = evt3_state()
    words = [0x2005, 0x4FFF, 0x0003,  # mid-stream: an event and a vector before any time: nothing
             0x8123, 0x6456, 0x0007, 0x2805,  # time 0x123456, row 7, x 5 ON
             0xA001, 0xE019, 0x9000, 0x7000, 0xF000,  # trigger, OTHERS, padding, CONTINUED: skipped
             0x3810, 0x4803, 0x5081,  # base x 16 ON: vector bits 0, 1, 11 → 16, 17, 27; base 28: bits 0, 7 → 28, 35
             0x6457, 0x0009]  # the packet ends after the row: its event comes in the next one
    first = decode_evt3(_u16(words), state, (640, 480))
    assert evt3_has_state(state)
    second = decode_evt3(_u16([0x200A, 0x8122, 0x2001, 0x3000, 0x5001, 0x8000, 0x6000, 0x2000]), state, (640, 480))
    t0 = 0x123456
    expect = make_events([t0, t0, t0, t0, t0, t0, t0 + 1, 0x122457, 0x122457, EVT3_WRAP_US],
                         [5, 16, 17, 27, 28, 35, 10, 1, 0, 0], [7, 7, 7, 7, 7, 7, 9, 9, 9, 9],
                         [1, 1, 1, 1, 1, 1, 0, 0, 0, 0])
    # 0x122 after 0x123: one step back is bit noise, not a wrap; 0x000 after 0x122: a wrap
    np.testing.assert_array_equal(np.concatenate([first, second]), expect)
    inside = decode_evt3(_u16([0x8000, 0x6000, 0x01DF, 0x2010, 0x01E0, 0x2011, 0x0001, 0x2280, 0x3800, 0x4C01]),
                         evt3_state(), (640, 480))  # rows 479 and 480, then columns 640, 0, 10, 11 of row 1
    np.testing.assert_array_equal(inside, make_events([0] * 4, [16, 0, 10, 11], [479, 1, 1, 1], [0, 1, 1, 1]))
    with pytest.raises(ValueError, match=r"word 1 \(0xb000\) is no EVT 3.0 word"):
        decode_evt3(_u16([0x8000, 0xB000]), evt3_state(), (640, 480))
    with pytest.raises(ValueError, match="3 bytes, not whole 16-bit EVT 3.0 words"):
        decode_evt3(np.zeros(3, np.uint8), evt3_state(), (640, 480))


def test_evt3_encoder_and_decoder_agree_over_a_wrap_in_any_split():
    t, x, y, p = random_events(5000, EVT3_WRAP_US - 20_000, 60_000, (1280, 720), 1)
    words, _ = evt3_encode(t, x, y, p)
    assert {w >> 12 for w in words.tolist()} == {0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x8}
    cuts = np.sort(np.random.default_rng(2).choice(len(words), 200, replace=False))
    state = evt3_state()
    got = np.concatenate([decode_evt3(_u16(part), state, (1280, 720)) for part in np.split(words, cuts)])
    np.testing.assert_array_equal(got, make_events(t - t[0] // EVT3_WRAP_US * EVT3_WRAP_US, x, y, p))


def test_libcaer_cmp_and_libcaer_payloads():
    time_base = 1_700_000_000_123_456_000  # ns, the ROS clock
    t, x, y, p = random_events(3000, 0, 9000, (346, 260), 3, order="txpy")  # > 4096 µs: TIME_HIGH steps
    payload = libcaer_cmp_encode(t, x, y, p)
    assert {w >> 12 for w in payload.view("<u2").tolist()} == {0, 1, 2, 3, 4, 5}
    np.testing.assert_array_equal(decode_libcaer_cmp(payload, time_base + t[0] * 1000, (346, 260)),
                                  make_events(time_base // 1000 + t, x, y, p))
    with pytest.raises(ValueError, match=r"word 1 \(0x6001\) is no libcaer_cmp word"):
        decode_libcaer_cmp(_u16([0x2001, 0x6001]), 0, (346, 260))
    camera = (1 << 31) - 500 + np.arange(0, 3000, 3)  # the camera's 31-bit clock wraps in the packet
    n = len(camera)
    cx, cy, cp = np.arange(n) % 346, np.arange(n) % 260, np.arange(n) % 2
    base = time_base + (camera[0] >> 31 << 31) * 1000  # libcaer_driver: the ROS base + the stamp's high bits
    np.testing.assert_array_equal(decode_libcaer(libcaer_encode(camera, cx, cy, cp), base, (346, 260)),
                                  make_events(time_base // 1000 + camera, cx, cy, cp))
    with pytest.raises(ValueError, match="12 bytes, not whole 8-byte libcaer events"):
        decode_libcaer(np.zeros(12, np.uint8), 0, (346, 260))
    with pytest.raises(ValueError, match="a negative libcaer time stamp"):
        decode_libcaer(np.array([0, 0, 0, 0, 0, 0, 0, 0x80], np.uint8), 0, (346, 260))


def test_evt3_decoder_equals_faery_on_a_real_recording_re_encoded(tmp_path):
    """Cross-check with faery (a test extra): the shared data's real Gen3 recording (EVT 2.0, 521,252
    events over 24-bit wraps of its 913 s sensor clock) re-encoded as EVT 3.0 by faery's writer
    decodes to the same events with ours."""
    faery = pytest.importorskip("faery")
    from conftest import DATA
    from fedetr.io.prophesee import read_header, sensor_size_from_header

    source = DATA / "prophesee_gen3_evt2.raw"
    stream = faery.events_stream_from_file(source)
    theirs = stream.to_array()
    evt3 = tmp_path / "gen3_evt3.raw"
    faery.events_stream_from_array(theirs, stream.dimensions()).to_file(evt3, version="evt3", zero_t0=False)
    raw, start = evt3.read_bytes(), 0
    while raw.startswith(b"%", start):  # the header's lines
        start = raw.index(b"\n", start) + 1
    size = sensor_size_from_header(read_header(source))
    ours = decode_evt3(np.frombuffer(raw, np.uint8, (len(raw) - start) // 2 * 2, start), evt3_state(), size)
    assert len(theirs) == 521_252 and int(theirs["t"][-1]) > 50 * EVT3_WRAP_US
    np.testing.assert_array_equal(ours["t"], theirs["t"].astype(np.int64))
    np.testing.assert_array_equal(ours["x"], theirs["x"])
    np.testing.assert_array_equal(ours["y"], theirs["y"])
    np.testing.assert_array_equal(ours["p"] > 0, theirs["on"])


def test_mono_payload_on_the_clock_of_the_stamp():
    stamp_ns = 1_700_000_000_123_456_789  # a header stamp with a sub-µs part
    t, x, y, p = random_events(2000, 0, 4_000_000, (1280, 720), 4)  # µs after the stamp, > 2^31 ns: the full 32 bits
    dt = t * 1000 + 333
    np.testing.assert_array_equal(decode_mono(mono_encode(dt, x, y, p), stamp_ns, (1280, 720)),
                                  make_events((stamp_ns + dt) // 1000, x, y, p))
    # events outside the message's size are dropped; x and y take their full 16 and 15 bits
    wide = mono_encode(np.array([5, 6, 7]), np.array([3, 65535, 4]), np.array([2, 1, 32767]), np.array([1, 0, 1]))
    np.testing.assert_array_equal(decode_mono(wide, 0, (640, 480)), make_events(np.array([0]), np.array([3]),
                                                                                  np.array([2]), np.array([1])))
    assert decode_mono(wide, 0, (0, 0))["y"].tolist() == [2, 1, 32767]
    with pytest.raises(ValueError, match="12 bytes, not whole 8-byte mono events"):
        decode_mono(np.zeros(12, np.uint8), 0, (640, 480))
