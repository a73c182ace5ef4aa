"""AEDAT 1.0 / 2.0 (jAER) files: DVS events, APS frames and IMU samples read, bad files refused.

The files are written here from image coordinates by the bit fields of the AEDAT 2.0 description
(jAER's origin bottom-left, its DVS x addresses right to left), independently of the reader."""

import numpy as np
import pytest

from fedetr.errors import CorruptFileError, UnknownFormatError
from fedetr.io import detect_format, read_recording
from fedetr.io.stream import stream_recording

HEADER = "#!AER-DAT2.0\r\n# This is a raw AE data file\r\n{chip}# Timestamps tick is 1 us\r\n"


def _write(path, records, chip="eu.seebetter.ini.chips.davis.DAVIS240C", version=2):
    """``records``: [(address, t)] in file order."""
    chip_line = f"# AEChip: {chip}\r\n" if chip else ""
    head = (HEADER.format(chip=chip_line) if version == 2 else "#!AER-DAT1.0\r\n").encode()
    table = np.array(records, dtype=[("a", ">u4" if version == 2 else ">u2"), ("t", ">i4")])
    path.write_bytes(head + table.tobytes())


def _dvs(x, y, p, size):
    w, h = size
    return ((h - 1 - np.asarray(y)) << 22) | ((w - 1 - np.asarray(x)) << 12) | (np.asarray(p) << 11)


def _aps_frame(image, t0, size, rolling=False, drop_last=False):
    """Records of one frame of 10-bit CDS levels ``image`` [H, W]: reset reads of 600, signal
    reads of ``600 - image``, from raw address (W-1, H-1) down to (0, 0); global shutter: every
    reset read, then every signal read, one µs apart; rolling: each column's reset then signal."""
    w, h = size
    cols, rows = np.meshgrid(np.arange(w - 1, -1, -1), np.arange(h - 1, -1, -1), indexing="ij")
    raw_x, raw_y = cols.ravel(), rows.ravel()  # (W-1, H-1) first, (0, 0) last
    level = image[h - 1 - raw_y, raw_x]
    base = (1 << 31) | (raw_y << 22) | (raw_x << 12)
    resets, signals = base | 600, base | (1 << 10) | (600 - level)
    if rolling:
        by_column = [np.concatenate([resets[k * h:(k + 1) * h], signals[k * h:(k + 1) * h]]) for k in range(w)]
        words = np.concatenate(by_column)
    else:
        words = np.concatenate([resets, signals])
    if drop_last:
        words = words[:-1]
    return list(zip(words.tolist(), (t0 + np.arange(len(words))).tolist()))


def _imu_sample(t, raw):
    """The seven IMU words (codes 0-6) of int16 values ``raw`` (ax, ay, az, temp, gx, gy, gz)."""
    return [((1 << 31) | (code << 28) | ((v & 0xFFFF) << 12) | 0xC00, t) for code, v in enumerate(raw)]


def _davis_file(path, size=(240, 180), n=4000, seed=0, chip="eu.seebetter.ini.chips.davis.DAVIS240C"):
    """DVS events across a 32-bit time-stamp wrap, two complete global-shutter frames, a third cut
    short, two IMU samples and an external-input event. Returns what the reader should give."""
    rng = np.random.default_rng(seed)
    w, h = size
    t0 = (1 << 31) - 30_000  # signed time stamps: the wrap from 2^31 - 1 to -2^31 comes 30 ms in
    t = t0 + np.sort(rng.integers(0, 200_000, n))
    x, y, p = rng.integers(0, w, n), rng.integers(0, h, n), rng.integers(0, 2, n)
    records = [(int(a), int(s)) for a, s in zip(_dvs(x, y, p, size), t)]
    images = [rng.integers(0, 500, (h, w)) for _ in range(2)]
    images[1][3, 5] = 0  # a signal read of 600: level 0
    frames = _aps_frame(images[0], t0 + 10_000, size) + _aps_frame(images[1], t0 + 100_000, size)
    frames += _aps_frame(images[0], t0 + 190_000, size, drop_last=True)
    imu = _imu_sample(t0 + 50_000, [8192, -4096, 100, 7, 655, -131, -131]) + _imu_sample(t0 + 60_000, [0] * 7)
    external = [((1 << 10) | (5 << 12), t0 + 70_000)]
    everything = sorted(records + frames + imu + external, key=lambda r: r[1])
    _write(path, [(a, ((s + (1 << 31)) % (1 << 32)) - (1 << 31)) for a, s in everything], chip=chip)  # int32
    return {"t": t, "x": x, "y": y, "p": p, "images": images, "frame_t0": [t0 + 10_000, t0 + 100_000],
            "pixels": w * h}


def test_davis_events_frames_and_imu(tmp_path):
    path = tmp_path / "rec.aedat"
    want = _davis_file(path)
    assert detect_format(path) == "aedat2"
    rec = read_recording(path)
    assert rec.sensor_size == (240, 180) and rec.metadata["format"] == "aedat2"
    assert rec.metadata["sensor_size_from"] == "camera" and rec.metadata["external_input_events"] == 1
    np.testing.assert_array_equal(rec.events["t"], want["t"])  # past the wrap: above 2^31 µs
    np.testing.assert_array_equal(rec.events["x"], want["x"])
    np.testing.assert_array_equal(rec.events["y"], want["y"])
    np.testing.assert_array_equal(rec.events["p"], np.where(want["p"] > 0, 1, -1))
    assert len(rec.frames.images) == 2 and rec.metadata["frames_left_out"] == 1
    for got, level in zip(rec.frames.images, want["images"]):
        np.testing.assert_array_equal(got, np.round(level * 255 / 1023).astype(np.uint8))
    n = want["pixels"]  # global shutter: from the last reset read to the first signal read
    np.testing.assert_array_equal(rec.frames.exposure_start_us, np.array(want["frame_t0"]) + n - 1)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, np.array(want["frame_t0"]) + n)
    imu = rec.imu
    assert len(imu) == 2
    np.testing.assert_allclose([imu["ax"][0], imu["ay"][0], imu["az"][0]], [-1.0, -0.5, 100 / 8192], rtol=1e-6)
    np.testing.assert_allclose([imu["gx"][0], imu["gy"][0], imu["gz"][0]], [-10.0, -2.0, 2.0], rtol=1e-6)
    lo, hi = int(want["t"][500]), int(want["t"][3000])
    np.testing.assert_array_equal(read_recording(path, t_start_us=lo, t_end_us=hi).events["t"],
                                  want["t"][(want["t"] >= lo) & (want["t"] < hi)])
    pieces = list(stream_recording(path, piece_us=40_000).pieces())
    assert len(pieces) > 1 and sum(len(q.frames.images) for q in pieces if q.frames is not None) == 2
    np.testing.assert_array_equal(np.concatenate([q.events for q in pieces]), rec.events)


def _same(a, b):
    np.testing.assert_array_equal(a.events, b.events)
    assert (a.frames is None) == (b.frames is None)
    if a.frames is not None:
        np.testing.assert_array_equal(a.frames.images, b.frames.images)
        np.testing.assert_array_equal(a.frames.exposure_start_us, b.frames.exposure_start_us)
        np.testing.assert_array_equal(a.frames.exposure_end_us, b.frames.exposure_end_us)
    np.testing.assert_array_equal(a.imu, b.imu)


def test_chunks_decode_as_the_whole_file(tmp_path, monkeypatch):
    """Decoded in chunks of 997 records (frames and IMU samples across chunk edges), whole and in
    ranges, the file reads as decoded in one chunk; a range read equals that part of the whole."""
    from fedetr.io import aedat2

    path = tmp_path / "rec.aedat"
    want = _davis_file(path)
    whole = read_recording(path)
    monkeypatch.setattr(aedat2, "CHUNK_RECORDS", 997)
    chunked = read_recording(path)
    _same(chunked, whole)
    assert chunked.metadata == whole.metadata and len(chunked.frames.images) == 2
    reader = aedat2.Aedat2RangeReader(path)
    assert len(reader._lowest) > 100 and reader.first_time_us() == whole.t_start_us
    lo, hi = int(want["frame_t0"][1]) + 10_000, int(want["t"][-1]) - 5_000  # the second frame ends in it
    _same(read_recording(path, t_start_us=lo, t_end_us=hi), whole.slice(lo, hi))
    assert len(read_recording(path, t_start_us=lo, t_end_us=hi).frames.images) == 1
    _same(read_recording(path, t_start_us=20_000, t_end_us=90_000, relative=True),
          whole.cut(20_000, 90_000, relative=True))
    pieces = list(stream_recording(path, piece_us=30_000).pieces())
    np.testing.assert_array_equal(np.concatenate([q.events for q in pieces]), whole.events)
    assert sum(len(q.frames.images) for q in pieces if q.frames is not None) == 2


def test_rolling_shutter_frame_and_saturated_pixels(tmp_path):
    size = (240, 180)
    image = np.full((180, 240), 200)
    records = _aps_frame(image, 1000, size, rolling=True) + _aps_frame(image, 500_000, size, rolling=True)
    records[1] = (records[1][0] & ~0x3FF | 100, records[1][1])  # a reset read below 384: saturated
    path = tmp_path / "rolling.aedat"
    _write(path, records)
    rec = read_recording(path)
    want = np.full((180, 240), round(200 * 255 / 1023), np.uint8)
    want[180 - 1 - 178, 239] = 255  # the second sample of the first column: raw (239, 178)
    np.testing.assert_array_equal(rec.frames.images[0], want)
    assert rec.frames.exposure_start_us[0] == 1000  # rolling: the first reset read
    assert rec.frames.exposure_end_us[0] == 1000 + 180  # the first column's first signal read


@pytest.mark.parametrize("version", [1, 2])
def test_dvs128_files(tmp_path, version):
    rng = np.random.default_rng(3)
    x, y, p = rng.integers(0, 128, 500), rng.integers(0, 128, 500), rng.integers(0, 2, 500)
    t = np.sort(rng.integers(0, 1_000_000, 500))
    address = ((127 - y) << 8) | ((127 - x) << 1) | (1 - p)  # raw polarity 0 is ON
    path = tmp_path / "dvs.aedat"
    _write(path, list(zip(address.tolist(), t.tolist())), chip="ch.unizh.ini.jaer.chip.retina.DVS128" if version == 2
           else None, version=version)
    rec = read_recording(path)
    assert rec.sensor_size == (128, 128) and rec.frames is None and rec.imu is None
    assert rec.metadata["version"] == f"{version}.0"
    assert rec.metadata["sensor_size_from"] == ("camera" if version == 2 else "layout")  # 1.0: no AEChip line
    np.testing.assert_array_equal(rec.events["x"], x)
    np.testing.assert_array_equal(rec.events["y"], y)
    np.testing.assert_array_equal(rec.events["p"], np.where(p > 0, 1, -1))


@pytest.mark.parametrize("reach, size", [((300, 200), (346, 260)), ((200, 100), (240, 180)), ((700, 300), (700, 300))])
def test_a_file_naming_no_camera(tmp_path, reach, size):
    """As v2e writes them: DAVIS addresses, no AEChip line: the smallest DAVIS sensor holding them."""
    x, y = np.array([0, reach[0] - 1, 7]), np.array([0, reach[1] - 1, 9])
    path = tmp_path / "v2e.aedat2"
    _write(path, list(zip(_dvs(x, y, [1, 0, 1], size).tolist(), [1, 2, 3])), chip=None)
    rec = read_recording(path)
    assert rec.sensor_size == size and rec.metadata["sensor_size_from"] == "events"
    np.testing.assert_array_equal(rec.events["x"], x)
    np.testing.assert_array_equal(rec.events["y"], y)


@pytest.mark.parametrize("data, error, message", [
    (HEADER.format(chip="").encode() + bytes(13), CorruptFileError, "not a whole number of 8-byte records"),
    (b"#!AER-DAT2.0\r\n# a header line without its end", CorruptFileError, "header's last line does not end"),
    (HEADER.format(chip="# AEChip: DAVIS240C\r\n").encode() + np.array([(300 << 12, 5)], ">u4").tobytes(),
     CorruptFileError, r"1 events lie outside the 240x180 sensor"),
    (HEADER.format(chip="").encode(), CorruptFileError, "no records after the header"),
    (HEADER.format(chip="").encode() + np.array([(1 << 31 | 0xC00, 5)], ">u4").tobytes(), CorruptFileError,
     "no events or APS samples"),
    (b"#!AER-DATX\r\n" + bytes(8), UnknownFormatError, "first bytes"),
])
def test_bad_aedat2_files(tmp_path, data, error, message):
    path = tmp_path / "bad.aedat"
    path.write_bytes(data)
    with pytest.raises(error, match=f"bad.aedat: .*{message}"):
        read_recording(path)


def _write_davis240(rec, path):
    """``rec`` (240x180, 8-bit frames) as a jAER DAVIS240C AEDAT 2.0 file: its events, and its frames
    as global-shutter reads (every reset read of 1023 at the exposure's start, every signal read of
    ``1023 - level`` at its end, ``level`` the grey level in 10 bits)."""
    w, h = rec.sensor_size
    ev = rec.events
    records = [(_dvs(ev["x"].astype(np.int64), ev["y"].astype(np.int64), (ev["p"] > 0).astype(np.int64), (w, h)),
                ev["t"])]
    cols, rows = np.meshgrid(np.arange(w - 1, -1, -1), np.arange(h - 1, -1, -1), indexing="ij")
    raw_x, raw_y = cols.ravel(), rows.ravel()  # (W-1, H-1) read first
    base = (1 << 31) | (raw_y << 22) | (raw_x << 12)
    for image, start, end in zip(rec.frames.images, rec.frames.exposure_start_us, rec.frames.exposure_end_us):
        level = np.round(image[h - 1 - raw_y, raw_x].astype(np.float64) * 1023 / 255).astype(np.int64)
        records.append((np.concatenate([base | 1023, base | (1 << 10) | (1023 - level)]),
                        np.concatenate([np.full(w * h, start), np.full(w * h, end)])))
    address = np.concatenate([a for a, _ in records])
    t = np.concatenate([t for _, t in records])
    order = np.argsort(t, kind="stable")
    _write(path, list(zip(address[order].tolist(), t[order].tolist())))


def test_fedetr_track_reads_a_jaer_file_as_its_source(tmp_path):
    """A simulated recording written as a DAVIS240C AEDAT 2.0 file: the same events, frames and
    exposures come back, and ``fedetr track`` finds the same tracks in it as in the HDF5 file."""
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "polygons", 0.15, seed=3, size=(240, 180))
    _write_davis240(rec, tmp_path / "davis240.aedat")
    reads_back_and_tracks_alike(rec, tmp_path / "davis240.aedat", tmp_path)


def reads_back_and_tracks_alike(rec, written, folder) -> None:
    """``written`` (a file made from ``rec``) reads back as ``rec`` (events, frames, exposures), and
    ``fedetr track`` finds the same tracks in it as in ``rec`` written as fedetr HDF5 (in ``folder``)."""
    from fedetr.cli import main
    from fedetr.io import write_recording

    back = read_recording(written)
    np.testing.assert_array_equal(back.events, rec.events)
    np.testing.assert_array_equal(back.frames.images, rec.frames.images)
    np.testing.assert_array_equal(back.frames.exposure_start_us, rec.frames.exposure_start_us)
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us)
    source = write_recording(rec, folder / "source.h5")
    for path, out in ((source, "source.csv"), (written, "written.csv")):
        assert main(["track", str(path), "-o", str(folder / out)]) == 0
    tracks = (folder / "written.csv").read_text()
    assert tracks == (folder / "source.csv").read_text() and len(tracks.splitlines()) > 100


def test_damaged_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    _davis_file(tmp_path / "source.aedat", size=(240, 180), n=1000)
    read_damaged_copies((tmp_path / "source.aedat").read_bytes(), tmp_path / "damaged.aedat", "aedat2")


@pytest.mark.parametrize("chip, averaged", [("eu.seebetter.ini.chips.davis.Davis346BColor", True),
                                            ("eu.seebetter.ini.chips.davis.Davis346B", False)])
def test_a_colour_davis_frame_is_averaged_to_grey(tmp_path, chip, averaged):
    """A colour DAVIS's frame is its raw mosaic (here RGGB, gains 1.3 / 1.0 / 0.6): averaged to the
    scene's grey levels; a mono DAVIS346's frame is kept as read."""
    from test_io_aedat3 import _mosaic_scene

    mosaic, _, grey = _mosaic_scene((346, 260))
    levels = np.clip(np.rint(mosaic / 65535 * 1023 * 0.5), 0, 1023).astype(np.int64)  # 10-bit CDS levels
    path = tmp_path / "colour.aedat"
    _write(path, _aps_frame(levels, 1000, (346, 260)) + _aps_frame(levels, 500_000, (346, 260)), chip=chip)
    rec = read_recording(path)
    want = (grey / 65535 * 1023 * 0.5 * 255 / 1023)[2:-2, 2:-2]
    error = np.abs(rec.frames.images[0][2:-2, 2:-2].astype(float) - want).mean()
    assert (error < 1.0) if averaged else (error > 5), error
