"""DSEC-layout event HDF5 files and EDS folders: layout variants, time ranges, sensor size, errors."""

from __future__ import annotations

import functools
import json

import cv2
import h5py
import numpy as np
import pytest

from conftest import make_recording
from test_io_errors import _raises as _raises_named
from fedetr.cli import main
from fedetr.errors import CorruptFileError, FedetrError, InvalidRecordingError, UnknownFormatError
from fedetr.io import detect_format, read_recording, write_recording
from fedetr.io.dsec import read_dsec
from fedetr.io.stream import stream_recording
from fedetr.recording import EVENT_DTYPE

OFFSET = 1_600_000_000_000_000  # µs, a DSEC-like absolute start


def _columns(n=2000, span_us=50_000, width=40, height=30, seed=0):
    rng = np.random.default_rng(seed)
    return {"x": rng.integers(0, width, n).astype(np.uint16), "y": rng.integers(0, height, n).astype(np.uint16),
            "t": np.sort(rng.integers(0, span_us, n)).astype(np.uint32), "p": rng.integers(0, 2, n).astype(np.uint8)}


def _ms_to_idx(t):
    return np.searchsorted(t, np.arange(int(t[-1]) // 1000 + 1) * 1000, side="left").astype(np.uint64)


def _dsec(path, cols=None, *, t_offset=OFFSET, ms_to_idx=True, root=False, names="xytp", attrs=None):
    """Write a DSEC-layout events file (``names`` spells the x, y, t, p datasets)."""
    cols = _columns() if cols is None else cols
    with h5py.File(path, "w") as f:
        g = f if root else f.create_group("events")
        for name, key in zip(names, "xytp"):
            g.create_dataset(name, data=cols[key])
        if ms_to_idx:
            f["ms_to_idx"] = _ms_to_idx(cols["t"])
        if t_offset is not None:
            f["t_offset"] = np.int64(t_offset)
        f.attrs.update(attrs or {})
    return path


def _eds(folder, n_frames=3, size=(40, 30), cols=None, times=None):
    """An EDS folder: events.h5, images/frame_*.png, images_timestamps.txt, plus ignored files."""
    (folder / "images").mkdir(parents=True)
    _dsec(folder / "events.h5", cols)
    rng = np.random.default_rng(1)
    for k in range(n_frames):
        img = rng.integers(0, 256, (size[1], size[0], 3) if k == 0 else (size[1], size[0]), dtype=np.uint8)
        cv2.imwrite(str(folder / "images" / f"frame_{k:010d}.png"), img)
    times = [OFFSET + 10_000 * (k + 1) for k in range(n_frames)] if times is None else times
    (folder / "images_timestamps.txt").write_text("".join(f"{t}\n" for t in times))
    (folder / "calib.yaml").write_text("cam0: {}\n")
    (folder / "stamped_groundtruth.txt").write_text("# timestamp tx ty tz qx qy qz qw\n")
    return folder


_raises = functools.partial(_raises_named, reader=read_dsec)


# ----------------------------------------------------------------------------- events
def test_round_trip(tmp_path):
    cols = _columns()
    rec = read_dsec(_dsec(tmp_path / "events.h5", cols))
    assert rec.events.dtype == EVENT_DTYPE
    np.testing.assert_array_equal(rec.events["t"], cols["t"].astype(np.int64) + OFFSET)
    np.testing.assert_array_equal(rec.events["x"], cols["x"])
    np.testing.assert_array_equal(rec.events["y"], cols["y"])
    np.testing.assert_array_equal(rec.events["p"], np.where(cols["p"] == 1, 1, -1))
    assert rec.sensor_size == (int(cols["x"].max()) + 1, int(cols["y"].max()) + 1)
    assert rec.metadata == {"source": str(tmp_path / "events.h5"), "format": "dsec", "t_offset_us": OFFSET,
                            "sensor_size_from": "events"}
    assert rec.frames is None and rec.imu is None


def test_without_t_offset_and_int64_time(tmp_path):
    cols = _columns()
    cols["t"] = cols["t"].astype(np.int64) + 5_000_000_000
    rec = read_dsec(_dsec(tmp_path / "e.h5", cols, t_offset=None, ms_to_idx=False))
    np.testing.assert_array_equal(rec.events["t"], cols["t"])
    assert rec.metadata["t_offset_us"] == 0


@pytest.mark.parametrize("root,names", [(True, "xytp"), (False, ("xs", "ys", "ts", "ps")),
                                        (True, ("xs", "ys", "ts", "ps"))])
def test_alternative_spellings(tmp_path, root, names):
    cols = _columns()
    ref = read_dsec(_dsec(tmp_path / "ref.h5", cols))
    cols["p"] = cols["p"].astype(bool)
    rec = read_dsec(_dsec(tmp_path / "alt.h5", cols, root=root, names=names))
    np.testing.assert_array_equal(rec.events, ref.events)
    assert detect_format(tmp_path / "alt.h5") == "dsec"


@pytest.mark.parametrize("ms_to_idx", [True, False])
def test_time_range_equals_slice(tmp_path, ms_to_idx):
    cols = _columns(n=30_000, span_us=40_000)  # ~1 event per µs: many share a time stamp
    path = _dsec(tmp_path / "e.h5", cols, ms_to_idx=ms_to_idx)
    full = read_dsec(path)
    t = full.events["t"]
    bounds = [(None, OFFSET + 7_000), (OFFSET + 7_000, None), (int(t[100]), int(t[20_000])),
              (OFFSET + 999, OFFSET + 1_001), (OFFSET - 10**9, OFFSET + 3), (OFFSET + 39_999, OFFSET + 10**9),
              (OFFSET + 10**9, OFFSET + 10**9 + 5), (int(t[-1]), int(t[-1]) + 1)]
    for lo, hi in bounds:
        part = read_dsec(path, t_start_us=lo, t_end_us=hi, sensor_size=full.sensor_size)
        want = full.slice(full.t_start_us if lo is None else lo, full.t_end_us + 1 if hi is None else hi)
        np.testing.assert_array_equal(part.events, want.events)
    assert len(read_recording(path, t_start_us=OFFSET + 1_000, t_end_us=OFFSET + 2_000).events) == \
        np.count_nonzero((cols["t"] >= 1_000) & (cols["t"] < 2_000))
    t0 = full.t_start_us
    for lo, hi in [(None, 7_000), (7_000, None), (999, 1_001)]:  # relative: from the first event
        part = read_recording(path, t_start_us=lo, t_end_us=hi, relative=True)
        want = full.slice(t0 + (lo or 0), full.t_end_us + 1 if hi is None else t0 + hi)
        np.testing.assert_array_equal(part.events, want.events)


@pytest.mark.parametrize("ms_to_idx", [True, False])
def test_time_range_reads_only_that_part(tmp_path, monkeypatch, ms_to_idx):
    n = 400_000
    cols = _columns(n=n, span_us=4_000_000)  # 100 events per ms
    path = _dsec(tmp_path / "big.h5", cols, ms_to_idx=ms_to_idx)
    read = []
    getitem = h5py.Dataset.__getitem__
    monkeypatch.setattr(h5py.Dataset, "__getitem__", lambda self, key, **kw: read.append(
        np.size(out := getitem(self, key, **kw))) or out)
    rec = read_dsec(path, t_start_us=OFFSET + 2_000_000, t_end_us=OFFSET + 2_001_000)
    assert 50 < len(rec.events) < 200
    assert sum(read) < 4 * len(rec.events) + (300 if ms_to_idx else 2 * 4096 + 100), sum(read)


# ----------------------------------------------------------------------------- EDS folders
def test_eds_folder(tmp_path):
    folder = _eds(tmp_path / "peanuts_light")
    rec = read_recording(folder)
    assert detect_format(folder) == "dsec"
    assert rec.sensor_size == (40, 30) and rec.metadata["sensor_size_from"] == "frames"
    assert rec.metadata["format"] == "eds" and rec.source == str(folder)
    ts = OFFSET + np.array([10_000, 20_000, 30_000])
    np.testing.assert_array_equal(rec.frames.exposure_end_us, ts)
    np.testing.assert_array_equal(rec.frames.exposure_start_us, ts)
    assert rec.frames.images.shape == (3, 30, 40) and rec.frames.images.dtype == np.uint8
    np.testing.assert_array_equal(rec.frames.images[1], cv2.imread(str(folder / "images" / "frame_0000000001.png"),
                                                                   cv2.IMREAD_GRAYSCALE))
    part = read_recording(folder, t_start_us=OFFSET + 15_000, t_end_us=OFFSET + 30_001)
    np.testing.assert_array_equal(part.frames.exposure_end_us, ts[1:])
    np.testing.assert_array_equal(part.events, rec.slice(OFFSET + 15_000, OFFSET + 30_001).events)
    none = read_recording(folder, t_start_us=OFFSET, t_end_us=OFFSET + 5_000)
    assert len(none.frames) == 0 and none.sensor_size == (40, 30)
    assert read_dsec(folder / "events.h5").frames is None
    for t_first in (OFFSET + 10_000, OFFSET - 5_000):  # relative: from the first event or frame
        other = _eds(tmp_path / f"first{t_first}", times=[t_first, OFFSET + 20_000, OFFSET + 30_000])
        whole = read_recording(other)
        assert whole.t_start_us == min(t_first, int(whole.events["t"][0]))
        part = read_recording(other, t_start_us=5_000, t_end_us=25_000, relative=True)
        want = whole.slice(whole.t_start_us + 5_000, whole.t_start_us + 25_000)
        np.testing.assert_array_equal(part.events, want.events)
        np.testing.assert_array_equal(part.frames.exposure_end_us, want.frames.exposure_end_us)


def test_eds_folder_without_frames_and_ec_precedence(tmp_path):
    folder = tmp_path / "ev_only"
    folder.mkdir()
    _dsec(folder / "events.h5")
    rec = read_recording(folder)
    assert rec.frames is None and rec.metadata["format"] == "eds"
    (folder / "events.txt").write_text("0.1 1 2 1\n")
    assert detect_format(folder) == "ec"


# ----------------------------------------------------------------------------- sensor size
def test_sensor_size_fallbacks(tmp_path):
    rec = read_dsec(_dsec(tmp_path / "a.h5", attrs={"width": 640, "height": 480}))
    assert rec.sensor_size == (640, 480) and rec.metadata["sensor_size_from"] == "attributes"
    path = _dsec(tmp_path / "b.h5")
    with h5py.File(path, "a") as f:
        f["events"].attrs.update({"width": 346, "height": 260})
    assert read_dsec(path).sensor_size == (346, 260)
    rec = read_dsec(path, sensor_size=(100, 90))
    assert rec.sensor_size == (100, 90) and rec.metadata["sensor_size_from"] == "argument"
    folder = _eds(tmp_path / "seq")
    assert "frames have shape" in _raises(InvalidRecordingError, folder, sensor_size=(64, 48))
    msg = _raises(FedetrError, _dsec(tmp_path / "c.h5"), t_start_us=0, t_end_us=1)
    assert "sensor size" in msg and "sensor_size" in msg


# ----------------------------------------------------------------------------- dispatch and CLI
def test_read_recording_dispatch(tmp_path):
    fedetr_h5 = write_recording(make_recording(), tmp_path / "rec.h5")
    dsec_h5 = _dsec(tmp_path / "events.hdf5")
    assert detect_format(fedetr_h5) == "hdf5" and detect_format(dsec_h5) == "dsec"
    assert read_recording(fedetr_h5).metadata.get("format") is None
    rec = read_recording(dsec_h5)
    assert rec.metadata["format"] == "dsec" and rec.events["t"][0] >= OFFSET
    foreign = tmp_path / "other.h5"
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(3)
    assert "not a fedetr recording" in _raises(UnknownFormatError, foreign, reader=read_recording)
    assert "no DSEC-layout events" in _raises(UnknownFormatError, foreign)


def test_cli_info(tmp_path, capsys):
    path = _dsec(tmp_path / "events.h5", _columns(n=1000))
    assert main(["info", str(path), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["format"] == "dsec" and info["events"] == 1000 and info["sensor_size"] == [40, 30]
    assert info["sensor_size_from"] == "events" and info["t_start_us"] >= OFFSET
    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "dsec" in out and "40 x 30 (width x height, from events)" in out


# ----------------------------------------------------------------------------- errors
def _edit(path, fn):
    with h5py.File(path, "a") as f:
        fn(f)
    return path


def test_missing_column(tmp_path):
    path = _edit(_dsec(tmp_path / "e.h5"), lambda f: f.__delitem__("events/x"))
    assert "missing /events/x" in _raises(CorruptFileError, path, reader=read_recording)


def test_columns_of_different_lengths(tmp_path):
    def cut(f):
        p = f["events/p"][:-1]
        del f["events/p"]
        f["events/p"] = p
    assert "different lengths" in _raises(CorruptFileError, _edit(_dsec(tmp_path / "e.h5"), cut))


def test_non_monotonic_time(tmp_path):
    cols = _columns()
    cols["t"][500], cols["t"][501] = cols["t"][501] + 5, cols["t"][500]
    assert "not sorted" in _raises(InvalidRecordingError, _dsec(tmp_path / "e.h5", cols, ms_to_idx=False))


@pytest.mark.parametrize("key,values,problem", [("t", np.linspace(0, 1, 2000), "expected integers"),
                                                ("p", np.full(2000, 2, np.uint8), "outside 0/1"),
                                                ("x", np.full(2000, -1, np.int32), "outside 0..65535")])
def test_bad_column_values(tmp_path, key, values, problem):
    cols = _columns()
    cols[key] = values
    assert problem in _raises(CorruptFileError, _dsec(tmp_path / "e.h5", cols, ms_to_idx=False))


def test_bad_t_offset(tmp_path):
    path = _dsec(tmp_path / "e.h5", t_offset=None)
    _edit(path, lambda f: f.create_dataset("t_offset", data=[1, 2]))
    assert "t_offset must be one integer" in _raises(CorruptFileError, path)


def test_truncated_file(tmp_path):
    full = _dsec(tmp_path / "full.h5", _columns(n=50_000))
    cut = tmp_path / "cut.h5"
    cut.write_bytes(full.read_bytes()[:4000])
    _raises(CorruptFileError, cut)
    _raises(CorruptFileError, cut, reader=read_recording)


def test_missing_compression_filter_hint(tmp_path, monkeypatch):
    path = _dsec(tmp_path / "e.h5")

    def fail(self, key, **kw):
        raise OSError("Can't read data (required filter 'blosc' is not registered)")
    monkeypatch.setattr(h5py.Dataset, "__getitem__", fail)
    assert "compression filter" in _raises(CorruptFileError, path)


def test_blosc_compressed_dsec_file(tmp_path):
    import hdf5plugin

    cols = _columns()
    path = tmp_path / "blosc.h5"
    with h5py.File(path, "w") as f:
        for key in "xytp":
            f.create_dataset(f"events/{key}", data=cols[key], chunks=True,
                             **hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
        f["ms_to_idx"] = _ms_to_idx(cols["t"])
        f["t_offset"] = np.int64(OFFSET)
    with h5py.File(path, "r") as f:
        assert f["events/x"].id.get_create_plist().get_filter(0)[0] == 32001  # Blosc's registered filter id
    rec = read_recording(path)
    np.testing.assert_array_equal(rec.events["t"], cols["t"].astype(np.int64) + OFFSET)
    np.testing.assert_array_equal(rec.events["x"], cols["x"])


def test_eds_timestamp_count_mismatch(tmp_path):
    folder = _eds(tmp_path / "seq", times=[OFFSET + 1, OFFSET + 2])
    msg = _raises(CorruptFileError, folder, reader=read_recording)
    assert "images_timestamps.txt" in msg and "2 timestamps" in msg and "3 PNG frames" in msg


@pytest.mark.parametrize("text,problem", [("1000\nabc\n2000\n", "line 2"), ("1000\n1000 2\n3000\n", "line 2"),
                                          ("3000\n2000\n4000\n", "not strictly increasing")])
def test_eds_bad_timestamps(tmp_path, text, problem):
    folder = _eds(tmp_path / "seq")
    (folder / "images_timestamps.txt").write_text(text)
    msg = _raises(CorruptFileError, folder)
    assert problem in msg and "images_timestamps.txt" in msg


def test_eds_unreadable_image(tmp_path):
    folder = _eds(tmp_path / "seq")
    (folder / "images" / "frame_0000000001.png").write_bytes(b"not a png")
    assert "frame_0000000001.png: cannot decode" in _raises(CorruptFileError, folder)


def test_eds_missing_files(tmp_path):
    folder = _eds(tmp_path / "seq")
    (folder / "images_timestamps.txt").unlink()
    assert "images_timestamps.txt is missing" in _raises(FedetrError, folder)
    (tmp_path / "empty").mkdir()
    assert "events.h5 is missing" in _raises(UnknownFormatError, tmp_path / "empty")


def _m3ed(path, cols, resolution=(1280, 720)):
    """An M3ED data file: the left event camera in prophesee/left (t int64 µs from 0, p int8,
    ms_map_idx, calib/resolution), its right twin and an OVC camera group that are not read."""
    with h5py.File(path, "w") as f:
        for side in ("left", "right"):
            g = f.create_group(f"prophesee/{side}")
            for key, dtype in (("x", np.uint16), ("y", np.uint16), ("t", np.int64), ("p", np.int8)):
                g.create_dataset(key, data=(cols[key] if side == "left" else cols[key][:10]).astype(dtype))
            g["ms_map_idx"] = _ms_to_idx(cols["t"] if side == "left" else cols["t"][:10])
            g["calib/resolution"] = np.array(resolution, np.int64)
        f["ovc/left/data"] = np.zeros((2, 8, 10), np.uint8)
        f["ovc/ts"] = np.array([0, 40_000], np.int64)
    return path


def test_m3ed_file(tmp_path, monkeypatch):
    n = 200_000
    cols = _columns(n=n, span_us=2_000_000, width=1280, height=720)
    path = _m3ed(tmp_path / "car_urban_day_data.h5", cols)
    assert detect_format(path) == "dsec"
    rec = read_recording(path)
    assert rec.sensor_size == (1280, 720) and rec.metadata["sensor_size_from"] == "attributes"
    np.testing.assert_array_equal(rec.events["t"], cols["t"])
    np.testing.assert_array_equal(rec.events["x"], cols["x"])
    read = []
    getitem = h5py.Dataset.__getitem__
    monkeypatch.setattr(h5py.Dataset, "__getitem__", lambda self, key, **kw: read.append(
        np.size(out := getitem(self, key, **kw))) or out)
    part = read_recording(path, t_start_us=1_000_000, t_end_us=1_001_000)  # through ms_map_idx
    assert 50 < len(part.events) < 200 and sum(read) < 4 * len(part.events) + 300, sum(read)
    np.testing.assert_array_equal(part.events["t"], cols["t"][(cols["t"] >= 1_000_000) & (cols["t"] < 1_001_000)])
    monkeypatch.undo()
    right = read_recording(path, camera="right")
    assert right.metadata["camera"] == "right"
    np.testing.assert_array_equal(right.events["t"], cols["t"][:10])
    assert len(list(stream_recording(path, camera="right", piece_us=1_000).pieces())) >= 1
    assert "no event camera 'middle' in this file (its cameras: left, right)" in _raises(
        FedetrError, path, camera="middle")
    assert "its cameras: none: it holds one event stream" in _raises(FedetrError, _dsec(tmp_path / "one.h5"),
                                                                     camera="right")
    with h5py.File(path, "a") as f:
        f["prophesee/left/calib/resolution"][...] = np.array([0, 720])
    assert "calib/resolution must be two positive integers" in _raises(CorruptFileError, path)


# ------------------------------------------------- EDS folders rectified by deep_ev_tracker
def _rectified(folder, shift=0.4):
    """Add deep_ev_tracker's corrected view to an EDS folder: events_corrected.h5 (root columns, float
    x and y, as eds_rectify_events_and_frames.py writes them) and images_corrected/ (another grey level)."""
    with h5py.File(folder / "events.h5") as f:
        cols = {key: np.asarray(f["events"][key]) for key in "xytp"}
    with h5py.File(folder / "events_corrected.h5", "w") as f:
        for key in "xy":
            f[key] = np.minimum(cols[key].astype(np.float32) + shift, 29)
        f["t"], f["p"] = cols["t"].astype(np.int64) + OFFSET, cols["p"]
    (folder / "images_corrected").mkdir()
    for k, image in enumerate(sorted((folder / "images").glob("*.png"))):
        cv2.imwrite(str(folder / "images_corrected" / image.name), np.full((30, 40), 10 * k, np.uint8))
    return cols


@pytest.mark.parametrize("shift", [0.4, 0.6])
def test_eds_folder_reads_its_corrected_view_where_it_has_one(tmp_path, shift):
    folder = _eds(tmp_path / "seq")
    raw = read_recording(folder)
    cols = _rectified(folder, shift)
    rec = read_recording(folder)
    assert rec.metadata["camera"] == "corrected" and "camera" not in raw.metadata
    np.testing.assert_array_equal(rec.events["x"], np.minimum(np.rint(cols["x"] + np.float32(shift)), 29))
    np.testing.assert_array_equal(rec.events["t"], raw.events["t"])
    np.testing.assert_array_equal(rec.frames.images[:, 0, 0], [0, 10, 20])
    np.testing.assert_array_equal(rec.frames.exposure_end_us, raw.frames.exposure_end_us)
    again = read_recording(folder, camera="raw")
    np.testing.assert_array_equal(again.events, raw.events)
    np.testing.assert_array_equal(again.frames.images, raw.frames.images)
    part = read_recording(folder, t_start_us=OFFSET + 15_000, t_end_us=OFFSET + 30_001, camera="corrected")
    np.testing.assert_array_equal(part.events, rec.slice(OFFSET + 15_000, OFFSET + 30_001).events)
    pieces = list(stream_recording(folder, piece_us=7_000).pieces())
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), rec.events)


def test_eds_views_that_are_not_there_are_one_error(tmp_path):
    folder = _eds(tmp_path / "seq")
    msg = _raises(FedetrError, folder, reader=functools.partial(read_recording, camera="corrected"))
    assert "has no corrected view: events_corrected.h5 and images_corrected/ missing" in msg
    msg = _raises(FedetrError, folder, reader=functools.partial(read_recording, camera="left"))
    assert "an EDS folder's views are 'raw' and 'corrected', not 'left'" in msg
    _rectified(folder)
    with h5py.File(folder / "events_corrected.h5", "r+") as f:
        x = f["x"][()]
        x[7] = np.nan
        del f["x"]
        f["x"] = x
    assert "/x holds a non-finite coordinate (at event 7" in _raises(CorruptFileError, folder, reader=read_recording)


def test_eds_subsequence_folder_of_deep_ev_tracker(tmp_path):
    """``prepare_eds_subseq.py``'s folder: images_corrected/, images_timestamps.txt and the
    sub-sequence's events in events/<dt>/time_surfaces_v2_5/events.h5 (root columns, uint16 x, y),
    beside the time surfaces: read in its corrected view, the only one it holds."""
    folder = tmp_path / "peanuts_light_160_386"
    (folder / "images_corrected").mkdir(parents=True)
    for k in range(3):
        cv2.imwrite(str(folder / "images_corrected" / f"frame_{k:010d}.png"), np.full((30, 40), 50 * k, np.uint8))
    (folder / "images_timestamps.txt").write_text("".join(f"{OFFSET + 10_000 * (k + 1)}\n" for k in range(3)))
    surfaces = folder / "events" / "0.0200" / "time_surfaces_v2_5"
    surfaces.mkdir(parents=True)
    cols = _columns(n=500, span_us=30_000)
    with h5py.File(surfaces / "events.h5", "w") as f:
        f["x"], f["y"], f["p"] = cols["x"], cols["y"], cols["p"]
        f["t"] = cols["t"].astype(np.int64) + OFFSET + 5_000
    with h5py.File(surfaces / "0000000.h5", "w") as f:
        f["time_surface"] = np.zeros((30, 40, 10), np.float32)
    assert detect_format(folder) == "dsec"
    rec = read_recording(folder)
    assert rec.metadata["camera"] == "corrected" and rec.metadata["format"] == "eds" and rec.sensor_size == (40, 30)
    np.testing.assert_array_equal(rec.events["x"], cols["x"])
    np.testing.assert_array_equal(rec.events["t"], cols["t"].astype(np.int64) + OFFSET + 5_000)
    np.testing.assert_array_equal(rec.frames.images[:, 0, 0], [0, 50, 100])
    pieces = list(stream_recording(folder, piece_us=8_000).pieces())
    np.testing.assert_array_equal(np.concatenate([q.events for q in pieces]), rec.events)
    msg = _raises(FedetrError, folder, reader=functools.partial(read_recording, camera="raw"))
    assert "an EDS sub-sequence folder holds its corrected view only, not 'raw'" in msg
