"""Prophesee RAW (EVT 2.0 from a Gen3 camera; EVT 3.0) and DAT, through faery."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import PROPHESEE_EVT2
from fedetr.errors import FedetrError
from fedetr.io import read_recording
from fedetr.io.prophesee import PropheseeRangeReader, read_header, sensor_size_from_header

faery = pytest.importorskip("faery")


@pytest.mark.skipif(not PROPHESEE_EVT2.exists(), reason="../shared data not available")
def test_gen3_evt2_file():
    rec = read_recording(PROPHESEE_EVT2)
    assert rec.sensor_size == (640, 480)
    ev = rec.events
    assert 515_000 < len(ev) < 527_000  # about 521k
    assert len(ev) == 521_252
    assert np.all(np.diff(ev["t"]) >= 0)
    assert ev["x"].max() < 640 and ev["y"].max() < 480
    assert set(np.unique(ev["p"])) == {-1, 1}
    assert 0.09 < (ev["t"][-1] - ev["t"][0]) / 1e6 < 0.11  # about 0.1 s
    assert ev["t"][0] > 900_000_000  # absolute time stamps, not shifted to zero
    assert rec.metadata["format"] == "prophesee-evt2"
    assert read_header(PROPHESEE_EVT2)["evt"] == "2.0"


def _faery_events(n=100, t0=5_000):
    ev = np.zeros(n, dtype=faery.EVENTS_DTYPE)
    ev["t"] = t0 + np.arange(n) * 3
    ev["x"] = np.arange(n) % 300
    ev["y"] = np.arange(n) % 200
    ev["on"] = np.arange(n) % 3 == 0
    return ev


def test_evt3_and_dat_round_trip_with_absolute_time(tmp_path):
    ev = _faery_events()
    with faery.evt.Encoder(tmp_path / "a.raw", "evt3", False, (1280, 720), True) as enc:
        enc.write({"events": ev})
    rec = read_recording(tmp_path / "a.raw")
    assert rec.sensor_size == (1280, 720) and rec.metadata["format"] == "prophesee-evt3"
    assert rec.metadata["sensor_size_from"] == "header"
    np.testing.assert_array_equal(rec.events["t"], ev["t"])
    np.testing.assert_array_equal(rec.events["p"], np.where(ev["on"], 1, -1))
    dat = np.zeros(len(ev), dtype=[("t", "=u8"), ("x", "=u2"), ("y", "=u2"), ("payload", "u1")])
    for k in ("t", "x", "y"):
        dat[k] = ev[k]
    dat["payload"] = ev["on"]
    with faery.dat.Encoder(tmp_path / "b.dat", "dat2", "cd", False, (640, 480)) as enc:
        enc.write(dat)
    rec = read_recording(tmp_path / "b.dat")
    assert rec.sensor_size == (640, 480)
    np.testing.assert_array_equal(rec.events["x"], ev["x"])
    np.testing.assert_array_equal(rec.events["t"], ev["t"])
    np.testing.assert_array_equal(rec.events["p"], np.where(ev["on"], 1, -1))


@pytest.mark.parametrize("header,size", [
    ({"geometry": "1280x720"}, (1280, 720)),
    ({"format": "EVT3;height=720;width=1280"}, (1280, 720)),
    ({"width": "640", "height": "480"}, (640, 480)),
    ({"plugin_name": "hal_plugin_gen3_fx3"}, (640, 480)),
    ({"plugin_name": "hal_plugin_imx636_evk4"}, (1280, 720)),
    ({"plugin_name": "something"}, None),
])
def test_sensor_size_from_header(header, size):
    assert sensor_size_from_header(header) == size


def _early_dat(path, t, x, y, p):
    """A DAT file as Chronocam's early software wrote them (the N-CARS dataset's): event type 0
    (``Event2d``), a header without any size line; words of 32-bit t (µs) and x | y << 14 | p << 28."""
    words = np.empty((len(t), 2), "<u4")
    words[:, 0] = t
    words[:, 1] = np.asarray(x, np.uint32) | np.asarray(y, np.uint32) << 14 | np.asarray(p, np.uint32) << 28
    path.write_bytes(b"% Data file containing N9Chronocam7Event2dE events.\n% Version 2\n% Date 2017-10-31 11:29:21\n"
                     + bytes([0, 8]) + words.tobytes())
    return path


def test_a_header_without_a_size_takes_the_events_extent(tmp_path):
    rng = np.random.default_rng(3)
    t = np.sort(rng.integers(0, 100_000, 2000))
    x, y, p = rng.integers(0, 78, 2000), rng.integers(0, 42, 2000), rng.integers(0, 2, 2000)
    x[7], y[9] = 77, 41  # the extent: 78 x 42
    rec = read_recording(_early_dat(tmp_path / "ncars.dat", t, x, y, p))
    assert rec.sensor_size == (78, 42) and rec.metadata["sensor_size_from"] == "events"
    assert rec.metadata["format"] == "prophesee-dat2"
    np.testing.assert_array_equal(rec.events["t"], t)
    np.testing.assert_array_equal(rec.events["x"], x)
    np.testing.assert_array_equal(rec.events["y"], y)
    np.testing.assert_array_equal(rec.events["p"], np.where(p > 0, 1, -1))
    part = read_recording(tmp_path / "ncars.dat", t_start_us=int(t[500]), t_end_us=int(t[1500]))
    assert part.sensor_size == (78, 42) and len(part.events) == np.sum((t >= t[500]) & (t < t[1500]))
    reader = PropheseeRangeReader(tmp_path / "ncars.dat")
    later, earlier = reader(int(t[1500]), None), reader(None, int(t[500]))  # the second read decodes again
    assert later.sensor_size == earlier.sensor_size == (78, 42) and len(earlier.events) == np.sum(t < t[500])
    ev = _faery_events()
    with faery.evt.Encoder(tmp_path / "sized.raw", "evt3", False, (1280, 720), True) as enc:
        enc.write({"events": ev})
    lines = (tmp_path / "sized.raw").read_bytes().split(b"\n")  # the same file without its size lines
    (tmp_path / "unsized.raw").write_bytes(b"\n".join(line for line in lines if not line.startswith((b"% format",
                                                                                                   b"% geometry"))))
    unsized = read_recording(tmp_path / "unsized.raw")
    assert unsized.sensor_size == (int(ev["x"].max()) + 1, int(ev["y"].max()) + 1)
    assert unsized.metadata["sensor_size_from"] == "events" and unsized.metadata["format"] == "prophesee-evt3"
    np.testing.assert_array_equal(unsized.events, read_recording(tmp_path / "sized.raw").events)
    with pytest.raises(FedetrError, match="no events to take it from") as err:
        read_recording(_early_dat(tmp_path / "empty.dat", [], [], [], []))
    assert "empty.dat" in str(err.value)


_CD_DTYPE = np.dtype([("x", "<u2"), ("y", "<u2"), ("p", "<i2"), ("t", "<i8")])


def _metavision_hdf5(path, rows, **attrs):
    import h5py

    with h5py.File(path, "w") as f:
        f.create_dataset("CD/events", data=rows, chunks=True, compression="gzip")
        f.create_dataset("CD/indexes", data=np.zeros(1, [("id", "<u8"), ("ts", "<i8")]))
        f.attrs.update(attrs)
    return path


def test_metavision_hdf5(tmp_path):
    rows = np.zeros(500, _CD_DTYPE)
    rng = np.random.default_rng(0)
    rows["x"], rows["y"] = rng.integers(0, 640, 500), rng.integers(0, 480, 500)
    rows["p"], rows["t"] = rng.integers(0, 2, 500), 5_000_000 + np.arange(500) * 10
    path = _metavision_hdf5(tmp_path / "rec.hdf5", rows, geometry="640x480", plugin_name="hal_plugin_gen31_fx3")
    rec = read_recording(path, t_start_us=5_001_000)
    assert rec.sensor_size == (640, 480) and rec.metadata["format"] == "prophesee-hdf5"
    assert rec.metadata["camera"] == "hal_plugin_gen31_fx3" and rec.metadata["sensor_size_from"] == "attributes"
    np.testing.assert_array_equal(rec.events["t"], rows["t"][100:])
    np.testing.assert_array_equal(rec.events["p"], np.where(rows["p"][100:] > 0, 1, -1))
    bare = read_recording(_metavision_hdf5(tmp_path / "bare.h5", rows[:3]))
    assert bare.sensor_size == (int(rows["x"][:3].max()) + 1, int(rows["y"][:3].max()) + 1)
    assert bare.metadata["sensor_size_from"] == "events"


def test_metavision_hdf5_errors(tmp_path):
    from fedetr.errors import CorruptFileError

    bad = _metavision_hdf5(tmp_path / "bad.hdf5", np.zeros(3, [("x", "<u2"), ("t", "<i8")]))
    with pytest.raises(CorruptFileError, match="bad.hdf5: /CD/events lacks the field"):
        read_recording(bad)


def _event_stream(path, n=20_000, size=(304, 240), t0=1_000_000):
    rng = np.random.default_rng(7)
    ev = np.zeros(n, faery.EVENTS_DTYPE)
    ev["t"] = t0 + np.sort(rng.integers(0, 300_000, n))
    ev["x"], ev["y"], ev["on"] = rng.integers(0, size[0], n), rng.integers(0, size[1], n), rng.random(n) < 0.5
    faery.events_stream_from_array(ev, dimensions=size).to_file(path, zero_t0=False)
    return ev


def test_event_stream_file(tmp_path):
    from fedetr.io.stream import stream_recording

    path = tmp_path / "rec.es"
    ev = _event_stream(path)
    rec = read_recording(path)
    assert rec.sensor_size == (304, 240) and rec.metadata["format"].startswith("event-stream-")
    np.testing.assert_array_equal(rec.events["t"], ev["t"])
    np.testing.assert_array_equal(rec.events["x"], ev["x"])
    np.testing.assert_array_equal(rec.events["y"], ev["y"])  # top-left origin, as written
    np.testing.assert_array_equal(rec.events["p"], np.where(ev["on"], 1, -1))
    part = read_recording(path, t_start_us=1_100_000, t_end_us=1_150_000)
    np.testing.assert_array_equal(part.events["t"], ev["t"][(ev["t"] >= 1_100_000) & (ev["t"] < 1_150_000)])
    relative = read_recording(path, t_start_us=100_000 - int(ev["t"][0] - 1_000_000), t_end_us=150_000
                              - int(ev["t"][0] - 1_000_000), relative=True)
    np.testing.assert_array_equal(relative.events["t"], part.events["t"])
    pieces = list(stream_recording(path, piece_us=40_000).pieces())
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), rec.events)


def test_damaged_event_stream_file(tmp_path):
    from fedetr.errors import CorruptFileError

    path = tmp_path / "rec.es"
    _event_stream(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.es"
    cut.write_bytes(data[:14])  # the magic and part of the version
    with pytest.raises(CorruptFileError, match="cut.es: faery cannot decode this Event Stream file"):
        read_recording(cut)


def test_damaged_event_stream_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    _event_stream(tmp_path / "source.es", n=3000)
    read_damaged_copies((tmp_path / "source.es").read_bytes(), tmp_path / "damaged.es", "es")


def _evt21_file(path, events, swap, size=(640, 480), extra_words=()):
    """An EVT 2.1 file from ``events`` ``[(t, x, y, on)]`` (time order), written from Prophesee's
    description of the format: a TIME_HIGH word when t >> 6 changes, one CD word per run of events
    sharing t, y and polarity within 32 columns; ``swap``: an IMX636's order (two little-endian
    32-bit halves, the high one first) instead of a GenX320's (one little-endian 64-bit word)."""
    words, high, k = [], None, 0
    while k < len(events):
        t, x0, y, on = events[k]
        mask, k = 1, k + 1
        while k < len(events) and events[k][0] == t and events[k][2] == y and events[k][3] == on \
                and 0 < events[k][1] - x0 < 32 and not mask >> (events[k][1] - x0) & 1:
            mask |= 1 << (events[k][1] - x0)
            k += 1
        if (t >> 6) != high:
            high = t >> 6
            words.append(8 << 60 | (high & 0x0FFFFFFF) << 32)
        words.append(int(on) << 60 | (t & 63) << 54 | x0 << 43 | y << 32 | mask)
    words += list(extra_words)
    arr = np.array(words, dtype=np.uint64)
    if swap:
        arr = ((arr & np.uint64(0xFFFFFFFF)) << np.uint64(32)) | (arr >> np.uint64(32))
    head = f"% camera_integrator_name Prophesee\n% evt 2.1\n% format EVT21;height={size[1]};width={size[0]}\n% end\n"
    path.write_bytes(head.encode() + arr.astype("<u8").tobytes())


@pytest.mark.parametrize("swap", [False, True], ids=["genx320-order", "imx636-order"])
def test_evt21_files_are_decoded_in_either_word_order(tmp_path, swap):
    """faery 0.7 panics on EVT 2.1; fedetr decodes it: events in runs of up to 32 pixels, times across
    the 2^34 µs wrap of the time stamp, trigger and other words skipped, both byte orders."""
    rng = np.random.default_rng(4)
    rows = set()
    for t in np.sort((1 << 34) - 400_000 + rng.integers(0, 800_000, 1000)):  # crosses the wrap at 2^34 µs
        x0, y, on = int(rng.integers(0, 600)), int(rng.integers(0, 480)), bool(rng.integers(0, 2))
        for dx in np.flatnonzero(rng.random(32) < 0.3):  # a run of up to 32 pixels in one word
            rows.add((int(t), min(x0 + int(dx), 639), y, on))
    rows = sorted(rows, key=lambda r: (r[0], r[2], r[3], r[1]))  # (t, y, polarity, x): runs together
    extra = [0xA << 60 | 3 << 40 | 1 << 32, 0xE << 60 | 12345]  # a trigger and an "others" word
    _evt21_file(tmp_path / "g.raw", rows, swap, extra_words=extra)
    rec = read_recording(tmp_path / "g.raw")
    assert rec.metadata["format"] == "prophesee-evt2.1" and rec.sensor_size == (640, 480)
    got = sorted(zip(rec.events["t"].tolist(), rec.events["x"].tolist(), rec.events["y"].tolist(),
                     (rec.events["p"] > 0).tolist()))
    assert got == sorted(rows) and len(rows) > 8000  # about 9.6 events a word
    part = read_recording(tmp_path / "g.raw", t_start_us=rows[1000][0], t_end_us=rows[5000][0])
    assert len(part.events) == sum(rows[1000][0] <= r[0] < rows[5000][0] for r in rows)


def test_evt21_damage_is_one_clear_error(tmp_path):
    """A CD word whose run reaches past the sensor's edge: one error naming its byte."""
    from fedetr.errors import CorruptFileError

    _evt21_file(tmp_path / "bad.raw", [(100, 630, 5, True)], False, extra_words=[1 << 60 | 620 << 43 | 1 << 31])
    with pytest.raises(CorruptFileError, match=r"bad\.raw: the EVT 2\.1 word at byte \d+ holds events off the 640x480"):
        read_recording(tmp_path / "bad.raw")


def test_damaged_evt21_copies_give_a_recording_or_one_fedetr_error(tmp_path):
    from test_io_damaged import read_damaged_copies

    rows = [(5000 + 37 * i, (11 * i) % 600, (7 * i) % 480, bool(i % 3)) for i in range(3000)]
    _evt21_file(tmp_path / "source.raw", rows, True)
    read_damaged_copies((tmp_path / "source.raw").read_bytes(), tmp_path / "damaged.raw", "evt21")


def test_a_panic_in_faery_is_one_clear_error(tmp_path, monkeypatch):
    """faery's Rust panics reach Python as pyo3's PanicException, a BaseException that no reader
    would catch: it becomes one CorruptFileError naming the file."""
    class PanicException(BaseException):  # pyo3_runtime.PanicException's name and base
        pass

    def panicking(*args, **kwargs):
        raise PanicException("not yet implemented: something")

    monkeypatch.setattr(faery.evt, "Decoder", panicking)
    path = tmp_path / "x.raw"
    path.write_bytes(b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n" + bytes(64))
    from fedetr.errors import CorruptFileError

    with pytest.raises(CorruptFileError, match=r"x\.raw: faery cannot decode this file \(it stopped: not yet"):
        read_recording(path)


def test_evt21_is_told_by_any_of_its_header_lines():
    from fedetr.io.evt21 import is_evt21

    assert is_evt21({"evt": "2.1"}) and is_evt21({"version": "2.1"}) and is_evt21({"format": "EVT21;height=320"})
    assert is_evt21({"format": "evt2.1"}) and not is_evt21({"evt": "3.0", "format": "EVT3;width=1"})
