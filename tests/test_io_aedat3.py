"""AEDAT 3.x (cAER) files: polarity, frame and IMU6 packets read, other packets skipped, bad files refused.

The files are written here from libcaer's event structs (the AEDAT 3.1 description), independently of the reader."""

import cv2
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


def _frame(info, t, pixels, position=(0, 0), slot=None):
    """One frame event: ``info`` (its channel count at bits 1-3), start / end of frame and exposure
    ``t`` (4 µs time stamps), ``pixels`` [H, W, C] uint16, padded to ``slot`` bytes."""
    h, w, _ = pixels.shape
    head = np.array([info, *t, w, h, *position], "<i4").tobytes()
    event = head + pixels.astype("<u2").tobytes()
    return event + bytes((slot or len(event)) - len(event))


def _frames_packet(size, rng, t0=0):
    """A frame packet: a grey frame of the whole sensor, an invalid one, a region-of-interest one,
    a colour one. Returns (packet, [(exposure start, end, uint8 image)] of the frames read)."""
    w, h = size
    grey = rng.integers(0, 65536, (h, w, 1))
    colour = rng.integers(0, 65536, (h, w, 3))
    slot = 36 + 2 * 3 * w * h
    t = np.array([[10, 900, 20, 800], [0, 0, 0, 0], [1000, 1900, 1020, 1800], [2000, 2900, 2020, 2800]]) + t0
    events = (_frame(1 | 1 << 1, t[0], grey, slot=slot) + _frame(0 | 1 << 1, t[1], grey, slot=slot)
              + _frame(1 | 1 << 1 | 1 << 7, t[2], grey, slot=slot) + _frame(1 | 3 << 1, t[3], colour, slot=slot))
    want = [(t0 + 20, t0 + 800, (grey[..., 0] >> 8).astype(np.uint8)),
            (t0 + 2020, t0 + 2800, (cv2.cvtColor(colour.astype(np.uint16), cv2.COLOR_RGB2GRAY) >> 8).astype(np.uint8))]
    return _packet(2, events, slot, 4), want


def _imu_packet(t0=3000):
    """Three IMU6 events from ``t0`` µs (the second invalid). Returns (packet, the valid samples' rows)."""
    rows = [(1, t0, 0.5, -1.0, 0.25, 10.0, -20.0, 30.0, 25.0), (0, t0 + 100, 9, 9, 9, 9, 9, 9, 9),
            (1, t0 + 200, 0.0, 1.0, 0.0, -1.5, 0.0, 2.5, 26.0)]
    table = np.array(rows, dtype=[("i", "<u4"), ("t", "<i4")] + [(k, "<f4") for k in "abcdefg"])
    return _packet(3, table.tobytes(), 36, 3), [rows[0], rows[2]]


def _file(path, camera="DAVIS346B", n=3000, seed=0, size=(346, 260)):
    """Two polarity packets (the second after a time-stamp overflow), a frame packet (frames of
    ``size``), an IMU packet and a special-event packet between them, some invalid events. Returns
    the valid events' columns."""
    rng = np.random.default_rng(seed)
    half = n // 2  # 50 s before and 50 s after the 31-bit time stamp wraps (35.8 min)
    t = np.concatenate([(1 << 31) - 50_000_000 + np.sort(rng.integers(0, 50_000_000, half)),
                        np.sort(rng.integers(0, 50_000_000, n - half))]).astype(np.int64)
    x, y, p = rng.integers(0, size[0], n), rng.integers(0, size[1], n), rng.integers(0, 2, n)
    valid = rng.random(n) > 0.05
    frames, _ = _frames_packet(size, rng, t0=(1 << 31) - 40_000_000)
    body = (_polarity(t[:half], x[:half], y[:half], p[:half], valid[:half], spare=7) + frames
            + _imu_packet((1 << 31) - 30_000_000)[0]
            + _packet(0, bytes(16), 8, 2)  # special events (skipped)
            + _polarity(t[half:], x[half:], y[half:], p[half:], valid[half:], overflow=1))
    path.write_bytes(HEADER.format(camera=camera).encode() + body)
    t = t + np.where(np.arange(n) >= half, 1 << 31, 0)
    return t[valid], x[valid], y[valid], p[valid]


def test_aedat3_file(tmp_path):
    path = tmp_path / "rec.aedat"
    t, x, y, p = _file(path)
    rec = read_recording(path)
    assert rec.metadata["format"] == "aedat3" and rec.metadata["camera"] == "DAVIS346B"
    assert rec.sensor_size == (346, 260) and rec.metadata["skipped_packets"] == 1
    assert len(rec.frames.images) == 2 and rec.metadata["frames_left_out"] == 1 and len(rec.imu) == 2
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


@pytest.mark.parametrize("version", ["3.1", "3.0"])
def test_frames_and_imu(tmp_path, version):
    """Frames of the whole sensor with their exposure (colour ones grey), region-of-interest and
    invalid ones left out, IMU6 samples; AEDAT 3.0's frames counted their rows from the bottom."""
    rng = np.random.default_rng(1)
    frames, want = _frames_packet((16, 12), rng)
    imu, rows = _imu_packet()
    path = tmp_path / "frames.aedat"
    header = HEADER.format(camera="SomeSensor").replace("3.1", version).encode()
    path.write_bytes(header + _polarity([5, 6], [1, 2], [3, 4], [1, 0]) + frames + imu)
    rec = read_recording(path)
    assert rec.sensor_size == (16, 12) and rec.metadata["sensor_size_from"] == "frames"
    assert len(rec.frames.images) == 2 and rec.metadata["frames_left_out"] == 1  # (the invalid one dropped)
    for k, (start, end, image) in enumerate(want):
        assert (rec.frames.exposure_start_us[k], rec.frames.exposure_end_us[k]) == (start, end)
        np.testing.assert_array_equal(rec.frames.images[k], image if version == "3.1" else image[::-1])
    np.testing.assert_array_equal(rec.imu["t"], [3000, 3200])
    for name, column in zip(("ax", "ay", "az", "gx", "gy", "gz"), range(2, 8)):
        np.testing.assert_array_equal(rec.imu[name], np.float32([r[column] for r in rows]))
    part = read_recording(path, t_start_us=1000, t_end_us=3100)  # the colour frame's exposure ends at 2800
    np.testing.assert_array_equal(part.frames.exposure_end_us, [2800])
    np.testing.assert_array_equal(part.imu["t"], [3000])
    assert len(part.events) == 0 and part.sensor_size == rec.sensor_size
    relative = read_recording(path, t_start_us=10, t_end_us=3000, relative=True)  # from 5 µs (the first event)
    cut = rec.cut(10, 3000, relative=True)
    np.testing.assert_array_equal(relative.frames.exposure_end_us, cut.frames.exposure_end_us)
    np.testing.assert_array_equal(relative.imu, cut.imu)


@pytest.mark.parametrize("camera, size", [("DVS128", (128, 128)), ("DVXplorer Lite", (320, 240)),
                                          ("DVXplorer", (640, 480)), ("SomeSensor", None)])
def test_sensor_size_from_the_camera(tmp_path, camera, size):
    path = tmp_path / "rec.aedat"
    _, x, y, _ = _file(path, camera=camera, size=(100, 90))
    rec = read_recording(path)
    if size is None:  # the frames' size
        assert rec.sensor_size == (100, 90) and rec.metadata["sensor_size_from"] == "frames"
        assert len(rec.frames.images) == 2
    else:  # the frames are not the camera's size: left out
        assert rec.sensor_size == size and rec.metadata["sensor_size_from"] == "camera"
        assert rec.frames is None and rec.metadata["frames_left_out"] == 3


@pytest.mark.parametrize("data, error, message", [
    (HEADER.format(camera="DVS128").encode()[:-5], CorruptFileError, "no #!END-HEADER line"),
    (HEADER.format(camera="DVS128").encode() + bytes(20), CorruptFileError, "packet header at byte .* is cut short"),
    (HEADER.format(camera="DVS128").encode() + _polarity([1, 2], [3, 4], [5, 6], [1, 0])[:-3], CorruptFileError,
     "runs past the end of the file"),
    (HEADER.format(camera="DVS128").encode() + _packet(1, bytes(24), 12, 2), CorruptFileError,
     "polarity events of 12 bytes"),
    (HEADER.format(camera="DVS128").encode() + _packet(2, bytes(24), 24, 1), CorruptFileError,
     r"frame events of 24 bytes .* \(expected at least 36"),
    (HEADER.format(camera="DVS128").encode() + _packet(2, _frame(3, (0,) * 4, np.zeros((4, 4, 1)))[:40], 40, 1),
     CorruptFileError, "has 1 channels of 4x4 pixels, more than its 40 bytes hold"),  # info 3: valid, 1 channel
    (HEADER.format(camera="DVS128").encode() + _packet(3, bytes(40), 40, 1), CorruptFileError,
     "IMU6 events of 40 bytes"),
])
def test_bad_aedat3_files(tmp_path, data, error, message):
    path = tmp_path / "bad.aedat"
    path.write_bytes(data)
    with pytest.raises(error, match=f"bad.aedat: .*{message}"):
        read_recording(path)


def test_fedetr_track_reads_a_cAER_file_as_its_source(tmp_path):
    """A simulated recording written as a cAER DAVIS240 AEDAT 3.1 file (polarity packets of 4096
    events, one frame per packet, 16-bit pixels): the same events, frames and exposures come back,
    and ``fedetr track`` finds the same tracks in it as in the HDF5 file."""
    from fedetr.simulate import simulate_recording
    from test_io_aedat2 import reads_back_and_tracks_alike

    rec = simulate_recording("normal", "polygons", 0.15, seed=3, size=(240, 180))
    ev = rec.events
    packets = [(int(ev["t"][k]), _polarity(ev["t"][k:k + 4096], ev["x"][k:k + 4096], ev["y"][k:k + 4096],
                                            (ev["p"][k:k + 4096] > 0).astype(np.uint32)))
               for k in range(0, len(ev), 4096)]
    for image, start, end in zip(rec.frames.images, rec.frames.exposure_start_us, rec.frames.exposure_end_us):
        pixels = image[..., None].astype(np.uint16) << 8
        frame = _frame(1 | 1 << 1, (start, end, start, end), pixels)
        packets.append((int(end), _packet(2, frame, len(frame), 1)))
    cAER = tmp_path / "davis240.aedat"
    body = b"".join(p for _, p in sorted(packets, key=lambda q: q[0]))
    cAER.write_bytes(HEADER.format(camera="DAVIS240C").encode() + body)
    reads_back_and_tracks_alike(rec, cAER, tmp_path)


def test_damaged_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    _file(tmp_path / "source.aedat", n=2000)
    read_damaged_copies((tmp_path / "source.aedat").read_bytes(), tmp_path / "damaged.aedat", "aedat3")


def _mosaic_scene(size=(64, 48)):
    """A smooth grey scene (16-bit) and its raw mosaic through an RGGB filter whose red, green and
    blue pixels pass 1.3, 1.0 and 0.6 of the light; returns (mosaic [H, W], the grey levels a
    demosaic gives (OpenCV's weights 0.299, 0.587, 0.114) and those of the pattern-free average
    (a quarter red, half green, a quarter blue) [H, W], all float)."""
    w, h = size
    yy, xx = np.mgrid[0:h, 0:w]
    scene = 20000 + 15000 * np.sin(xx / 9.0) * np.cos(yy / 7.0)
    gain = np.ones((h, w))
    gain[0::2, 0::2], gain[1::2, 1::2] = 1.3, 0.6
    return scene * gain, scene * (0.299 * 1.3 + 0.587 * 1.0 + 0.114 * 0.6), scene * (1.3 / 4 + 1 / 2 + 0.6 / 4)


@pytest.mark.parametrize("colour_filter", [1, 5])
def test_a_colour_davis_mosaic_is_demosaiced_to_grey(tmp_path, colour_filter):
    """A one-channel frame with libcaer's colour filter 1 (RGBG, OpenCV's BayerBG: red at the top
    left) is demosaiced; filter 5 (a white pixel in the mosaic, no OpenCV demosaic) averaged by the
    pattern-free binomial filter; filter 0 (mono) kept as stored, checker and all."""
    mosaic, demosaiced, averaged = _mosaic_scene()
    want = (demosaiced if colour_filter == 1 else averaged)[2:-2, 2:-2] / 256
    pixels = np.clip(mosaic, 0, 65535).astype(np.uint16)[..., None]
    frames = {}
    for code in (colour_filter, 0):
        frame = _frame(1 | 1 << 1 | code << 4, (100, 900, 100, 900), pixels)
        path = tmp_path / f"filter{code}.aedat"
        path.write_bytes(HEADER.format(camera="a test camera").encode()  # unknown: the size from the frames
                         + _polarity([5, 6], [1, 2], [1, 2], [0, 1]) + _packet(2, frame, len(frame), 1))
        rec = read_recording(path)
        assert rec.sensor_size == (64, 48) and rec.frames.images.shape == (1, 48, 64)
        frames[code] = rec.frames.images[0].astype(float)[2:-2, 2:-2]
    raw_error, error = np.abs(frames[0] - want).mean(), np.abs(frames[colour_filter] - want).mean()
    assert raw_error > 10 and error < 1.5, (raw_error, error)


def test_frames_out_of_order_or_twice_are_sorted_and_one_kept_with_a_repair(tmp_path):
    """Three whole frames ending at 800, 500 and 500 µs (a repeated and an earlier one): read in order
    of exposure end, the first of each end kept, as every reader does (``frames_in_order``)."""
    from fedetr.errors import RepairedDataWarning

    rng = np.random.default_rng(2)
    images = [rng.integers(0, 65536, (12, 16, 1)) for _ in range(3)]
    times = [[10, 900, 20, 800], [0, 600, 100, 500], [0, 600, 200, 500]]
    events = b"".join(_frame(1 | 1 << 1, t, image) for t, image in zip(times, images))
    path = tmp_path / "order.aedat"
    path.write_bytes(HEADER.format(camera="SomeSensor").encode() + _polarity([5, 6], [1, 2], [3, 4], [1, 0])
                     + _packet(2, events, len(events) // 3, 3))
    with pytest.warns(RepairedDataWarning, match="order.aedat: frame times went back at 1 place"):
        rec = read_recording(path)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, [500, 800])
    np.testing.assert_array_equal(rec.frames.exposure_start_us, [100, 20])
    np.testing.assert_array_equal(rec.frames.images[0], (images[1][..., 0] >> 8).astype(np.uint8))
    assert rec.metadata["frame_repair"] == {"time_breaks": 1, "dropped": 1} and rec.metadata["frames_left_out"] == 0
