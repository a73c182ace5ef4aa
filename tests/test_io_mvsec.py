"""MVSEC data files: /davis/<camera>/events rows (x, y, t s, p) and image_raw frames."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import assert_same_recording
from fedetr.errors import CorruptFileError, FedetrError
from fedetr.io import detect_format, read_recording
from fedetr.io.mvsec import read_mvsec

T0 = 1_504_645_177.0  # s: MVSEC's ROS clock


def _mvsec(path, n=20_000, n_frames=5, cameras=("left",), polarity=(-1, 1), seed=0):
    rng = np.random.default_rng(seed)
    with h5py.File(path, "w") as f:
        for cam in cameras:
            t_us = np.sort(rng.integers(0, 200_000, n))
            rows = np.stack([rng.integers(0, 346, n), rng.integers(0, 260, n), T0 + t_us * 1e-6,
                             rng.choice(polarity, n)], axis=1).astype(np.float64)
            g = f.create_group(f"davis/{cam}")
            g.create_dataset("events", data=rows, chunks=(4096, 4), compression="gzip")
            if n_frames:
                g.create_dataset("image_raw", data=rng.integers(0, 256, (n_frames, 260, 346), dtype=np.uint8))
                g.create_dataset("image_raw_ts", data=T0 + (np.arange(n_frames) * 40_000 + 1_000) * 1e-6)
                g.create_dataset("image_raw_event_inds", data=np.zeros(n_frames, np.int64))
            g.create_dataset("imu", data=np.zeros((10, 6)))
    return path


def test_reads_events_and_frames(tmp_path):
    path = _mvsec(tmp_path / "indoor_flying1_data.hdf5")
    assert detect_format(path) == "mvsec"
    rec = read_recording(path)
    with h5py.File(path) as f:
        rows = f["davis/left/events"][()]
        ts = f["davis/left/image_raw_ts"][()]
        images = f["davis/left/image_raw"][()]
    np.testing.assert_array_equal(rec.events["t"], np.rint(rows[:, 2] * 1e6).astype(np.int64))
    np.testing.assert_array_equal(rec.events["x"], rows[:, 0])
    np.testing.assert_array_equal(rec.events["p"], np.where(rows[:, 3] > 0, 1, -1))
    np.testing.assert_array_equal(rec.frames.images, images)
    np.testing.assert_array_equal(rec.frames.exposure_end_us, np.rint(ts * 1e6).astype(np.int64))
    assert rec.sensor_size == (346, 260) and rec.metadata["camera"] == "davis/left"


def test_a_repeated_image_time_is_read_once_with_a_warning(tmp_path):
    from fedetr.errors import RepairedDataWarning

    path = _mvsec(tmp_path / "repeat_data.hdf5")
    with h5py.File(path, "r+") as f:
        ts = f["davis/left/image_raw_ts"]
        ts[2] = ts[1]
        images = f["davis/left/image_raw"][()]
    with pytest.warns(RepairedDataWarning, match=r"1 frame\(s\) ending at the same µs as an earlier one were dropped"):
        rec = read_recording(path)
    assert rec.metadata["frame_repair"] == {"time_breaks": 0, "dropped": 1}
    np.testing.assert_array_equal(rec.frames.images, images[[0, 1, 3, 4]])


def test_polarity_0_1_cameras_and_size_from_events(tmp_path):
    path = _mvsec(tmp_path / "s.hdf5", n_frames=0, cameras=("left", "right"), polarity=(0, 1))
    left, right = read_recording(path), read_mvsec(path, camera="right")
    assert right.metadata["camera"] == "davis/right" and not np.array_equal(left.events, right.events)
    assert set(np.unique(left.events["p"])) == {-1, 1} and left.frames is None
    assert left.sensor_size == (int(left.events["x"].max()) + 1, int(left.events["y"].max()) + 1)
    with pytest.raises(FedetrError, match="no MVSEC camera 'middle'"):
        read_mvsec(path, camera="middle")
    wide = tmp_path / "wide.hdf5"  # without frames a range read keeps the whole file's sensor size
    with h5py.File(wide, "w") as f:
        f.create_dataset("davis/left/events", data=[[3, 4, T0, 1], [300, 200, T0 + 0.5, -1], [5, 6, T0 + 1, 1]])
    whole = read_recording(wide)
    part = read_recording(wide, t_start_us=0, t_end_us=100_000, relative=True)
    assert whole.sensor_size == part.sensor_size == (301, 201) and len(part.events) == 1


def test_time_ranges_equal_slices(tmp_path):
    path = _mvsec(tmp_path / "r.hdf5")
    full = read_recording(path)
    t0 = full.t_start_us
    for lo, hi in [(t0 + 30_000, t0 + 90_000), (None, t0 + 41_000), (t0 + 150_000, None), (t0 - 5, t0 + 1_001)]:
        want = full.slice(t0 if lo is None else lo, full.t_end_us + 1 if hi is None else hi)
        assert_same_recording(read_recording(path, t_start_us=lo, t_end_us=hi), want, metadata=False)
    got = read_recording(path, t_start_us=40_000, t_end_us=120_000, relative=True)
    assert_same_recording(got, full.slice(t0 + 40_000, t0 + 120_000), metadata=False)
    assert len(got.frames) == 2


def test_bad_files(tmp_path):
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_dataset("davis/left/events", data=np.zeros((5, 3)))
    with pytest.raises(CorruptFileError, match=r"bad.hdf5: .*expected \[N, 4\]"):
        read_recording(bad)
    frac = tmp_path / "frac.hdf5"
    with h5py.File(frac, "w") as f:
        f.create_dataset("davis/left/events", data=np.array([[1.5, 2, T0, 1], [3, 4, T0 + 1e-3, -1]]))
    with pytest.raises(CorruptFileError, match="whole non-negative pixel"):
        read_recording(frac)
