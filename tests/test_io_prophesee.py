"""Prophesee RAW (EVT 2.0 from a Gen3 camera; EVT 3.0) and DAT, through faery."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import PROPHESEE_EVT2
from fedetr.io import read_recording
from fedetr.io.prophesee import read_header, sensor_size_from_header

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
