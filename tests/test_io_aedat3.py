"""AEDAT 3.1 (cAER) files: polarity packets read, other packets skipped, bad files refused."""

import numpy as np
import pytest

from fedetr.errors import CorruptFileError
from fedetr.io import read_recording
from fedetr.io.stream import stream_recording

HEADER = "#!AER-DAT3.1\r\n#Format: RAW\r\n#Source 1: {camera}\r\n#Start-Time: 2018-03-01 12:00:00\r\n#!END-HEADER\r\n"


def _packet(event_type, events: bytes, size, number, overflow=0, capacity=None) -> bytes:
    capacity = number if capacity is None else capacity
    head = np.array([(event_type, 1, size, 4, overflow, capacity, number, number)],
                    dtype=[("a", "<i2"), ("b", "<i2"), ("c", "<i4"), ("d", "<i4"), ("e", "<i4"), ("f", "<i4"),
                           ("g", "<i4"), ("h", "<i4")])
    return head.tobytes() + events + bytes(size * capacity - len(events))


def _polarity(t, x, y, p, valid=None, overflow=0, spare=0) -> bytes:
    """A polarity packet (``spare`` unused slots of capacity after the events)."""
    valid = np.ones(len(t), bool) if valid is None else valid
    word = (np.asarray(x, np.uint32) << 17) | (np.asarray(y, np.uint32) << 2) | (np.asarray(p, np.uint32) << 1) | valid
    events = np.stack([word, np.asarray(t, np.uint32) & 0x7FFFFFFF], axis=1).astype("<u4").tobytes()
    return _packet(1, events, 8, len(t), overflow, len(t) + spare)


def _file(path, camera="DAVIS346B", n=3000, seed=0, size=(346, 260)):
    """Two polarity packets (the second after a time-stamp overflow), a frame packet and an IMU
    packet between them, some invalid events. Returns the valid events' columns."""
    rng = np.random.default_rng(seed)
    half = n // 2  # 50 s before and 50 s after the 31-bit time stamp wraps (35.8 min)
    t = np.concatenate([(1 << 31) - 50_000_000 + np.sort(rng.integers(0, 50_000_000, half)),
                        np.sort(rng.integers(0, 50_000_000, n - half))]).astype(np.int64)
    x, y, p = rng.integers(0, size[0], n), rng.integers(0, size[1], n), rng.integers(0, 2, n)
    valid = rng.random(n) > 0.05
    body = (_polarity(t[:half], x[:half], y[:half], p[:half], valid[:half], spare=7)
            + _packet(2, bytes(36 + 8 * 6 * 2), 36 + 8 * 6 * 2, 1)  # a frame event (skipped)
            + _packet(3, bytes(36 * 2), 36, 2)  # IMU6 events (skipped)
            + _polarity(t[half:], x[half:], y[half:], p[half:], valid[half:], overflow=1))
    path.write_bytes(HEADER.format(camera=camera).encode() + body)
    t = t + np.where(np.arange(n) >= half, 1 << 31, 0)
    return t[valid], x[valid], y[valid], p[valid]


def test_aedat3_file(tmp_path):
    path = tmp_path / "rec.aedat"
    t, x, y, p = _file(path)
    rec = read_recording(path)
    assert rec.metadata["format"] == "aedat3" and rec.metadata["camera"] == "DAVIS346B"
    assert rec.sensor_size == (346, 260) and rec.metadata["skipped_packets"] == 2
    np.testing.assert_array_equal(rec.events["t"], t)  # the second packet's times above 2^31 µs
    np.testing.assert_array_equal(rec.events["x"], x)
    np.testing.assert_array_equal(rec.events["y"], y)
    np.testing.assert_array_equal(rec.events["p"], np.where(p > 0, 1, -1))
    lo, hi = int(t[100]), int(t[2000])
    np.testing.assert_array_equal(read_recording(path, t_start_us=lo, t_end_us=hi).events["t"],
                                  t[(t >= lo) & (t < hi)])
    pieces = list(stream_recording(path, piece_us=20_000_000).pieces())
    assert len(pieces) > 3
    np.testing.assert_array_equal(np.concatenate([q.events for q in pieces]), rec.events)


@pytest.mark.parametrize("camera, size", [("DVS128", (128, 128)), ("DVXplorer Lite", (320, 240)),
                                          ("DVXplorer", (640, 480)), ("SomeSensor", None)])
def test_sensor_size_from_the_camera(tmp_path, camera, size):
    path = tmp_path / "rec.aedat"
    _, x, y, _ = _file(path, camera=camera, size=(100, 90))
    rec = read_recording(path)
    if size is None:
        assert rec.sensor_size == (int(x.max()) + 1, int(y.max()) + 1) and rec.metadata["sensor_size_from"] == "events"
    else:
        assert rec.sensor_size == size and rec.metadata["sensor_size_from"] == "camera"


@pytest.mark.parametrize("data, error, message", [
    (HEADER.format(camera="DVS128").encode()[:-5], CorruptFileError, "no #!END-HEADER line"),
    (HEADER.format(camera="DVS128").encode() + bytes(20), CorruptFileError, "packet header at byte .* is cut short"),
    (HEADER.format(camera="DVS128").encode() + _polarity([1, 2], [3, 4], [5, 6], [1, 0])[:-3], CorruptFileError,
     "runs past the end of the file"),
    (HEADER.format(camera="DVS128").encode() + _packet(1, bytes(24), 12, 2), CorruptFileError,
     "polarity events of 12 bytes"),
])
def test_bad_aedat3_files(tmp_path, data, error, message):
    path = tmp_path / "bad.aedat"
    path.write_bytes(data)
    with pytest.raises(error, match=f"bad.aedat: .*{message}"):
        read_recording(path)


def test_damaged_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    _file(tmp_path / "source.aedat", n=2000)
    read_damaged_copies((tmp_path / "source.aedat").read_bytes(), tmp_path / "damaged.aedat", "aedat3")
