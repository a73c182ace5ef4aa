"""fedetr HDF5: round trip of every stream, time-range reads that load only the range."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import assert_same_recording, make_recording
from fedetr.io import read_recording, write_recording
from fedetr.io import hdf5 as h5mod
from fedetr.recording import Recording, make_events


def test_round_trip_all_streams(tmp_path):
    rec = make_recording()
    out = write_recording(rec, tmp_path / "rec.h5")
    assert out == tmp_path / "rec.h5"
    back = read_recording(out)
    assert_same_recording(rec, back)
    assert back.metadata["source"] == str(out)
    assert back.metadata["original_source"] == "synthetic"
    assert back.metadata["settings"] == {"seed": 0, "ratio": 0.5}
    assert back.events.dtype == rec.events.dtype
    assert [p.name for p in tmp_path.iterdir()] == ["rec.h5"]  # no temporary left behind


def test_round_trip_float_frames_no_optional_streams(tmp_path):
    rec = make_recording(frame_dtype=np.float32, n_imu=0, homographies=False)
    back = read_recording(write_recording(rec, tmp_path / "rec.hdf5"))
    assert_same_recording(rec, back)
    assert back.imu is None and back.homographies is None


def test_round_trip_event_only_and_empty(tmp_path):
    rec = make_recording(n_frames=0, n_imu=0, homographies=False)
    assert_same_recording(rec, read_recording(write_recording(rec, tmp_path / "a.h5")))
    empty = Recording(events=make_events([], [], [], []), sensor_size=(8, 4))
    back = read_recording(write_recording(empty, tmp_path / "b.h5"))
    assert len(back.events) == 0 and back.sensor_size == (8, 4) and back.frames is None


def test_numpy_metadata_values_are_stored(tmp_path):
    rec = make_recording(metadata={"arr": np.arange(3), "f": np.float32(0.25), "path": tmp_path})
    back = read_recording(write_recording(rec, tmp_path / "m.h5"))
    assert back.metadata["arr"] == [0, 1, 2] and back.metadata["f"] == 0.25
    assert back.metadata["path"] == str(tmp_path)


def test_large_metadata_goes_to_a_dataset(tmp_path):
    rec = make_recording(metadata={"big": "x" * 100_000})
    back = read_recording(write_recording(rec, tmp_path / "big.h5"))
    assert back.metadata["big"] == "x" * 100_000


@pytest.mark.parametrize("bounds", [(None, None), (1_000_000, 1_050_000), (1_012_345, 1_033_333),
                                    (0, 1_020_000), (1_040_000, None), (None, 1_000_001),
                                    (2_000_000, 3_000_000), (1_025_000, 1_025_001)])
def test_time_range_reads_equal_slicing(tmp_path, monkeypatch, bounds):
    monkeypatch.setattr(h5mod, "EVENT_CHUNK", 1000)  # many blocks, so bounds fall inside blocks
    rec = make_recording(n_events=20_000)
    # duplicate time stamps straddling block boundaries
    rec.events["t"][995:1010] = rec.events["t"][995]
    path = write_recording(rec, tmp_path / "r.h5")
    t0, t1 = bounds
    part = read_recording(path, t_start_us=t0, t_end_us=t1)
    lo = rec.t_start_us if t0 is None else t0
    hi = rec.t_end_us + 1 if t1 is None else t1
    ref = rec.slice(lo, hi)
    np.testing.assert_array_equal(part.events, ref.events)
    np.testing.assert_array_equal(part.frames.exposure_end_us, ref.frames.exposure_end_us)
    np.testing.assert_array_equal(part.frames.images, ref.frames.images)
    np.testing.assert_array_equal(part.imu, ref.imu)
    if t0 is None and t1 is None:
        np.testing.assert_array_equal(part.homographies.t_us, rec.homographies.t_us)
    else:
        np.testing.assert_array_equal(part.homographies.t_us, ref.homographies.t_us)


def test_time_range_read_touches_only_a_few_chunks(tmp_path, monkeypatch):
    """A 1 ms read of a 2 M-event file reads a handful of `t` chunks, not the whole column."""
    rng = np.random.default_rng(1)
    n = 2_000_000
    t = np.sort(rng.integers(0, 10_000_000, n))
    rec = Recording(events=make_events(t, rng.integers(0, 100, n), rng.integers(0, 100, n),
                                       rng.integers(0, 2, n)), sensor_size=(100, 100))
    path = write_recording(rec, tmp_path / "big.h5")
    reads = []
    orig = h5py.Dataset.__getitem__

    def spy(self, key):
        out = orig(self, key)
        if self.name == "/events/t":
            reads.append(np.asarray(out).size)
        return out

    monkeypatch.setattr(h5py.Dataset, "__getitem__", spy)
    part = read_recording(path, t_start_us=5_000_000, t_end_us=5_001_000)
    assert sum(reads) <= 3 * h5mod.EVENT_CHUNK + len(part.events)
    np.testing.assert_array_equal(part.events, rec.events_between(5_000_000, 5_001_000))


def test_file_layout_is_chunked_compressed_and_versioned(tmp_path):
    path = write_recording(make_recording(n_events=200_000), tmp_path / "r.h5")
    with h5py.File(path) as f:
        assert f.attrs["format"] == b"fedetr-recording" and f.attrs["format_version"] == 1
        # no string in the global heap (libhdf5 spins on a damaged entry); checksummed 1.8 objects
        for name in ("format", "metadata"):
            kind = f.attrs.get_id(name).get_type()
            assert not kind.is_variable_str() and kind.get_cset() == h5py.h5t.CSET_UTF8
        assert f.id.get_create_plist().get_version()[0] == 2  # the superblock of libver v108
        assert list(f.attrs["sensor_size"]) == [64, 48]
        for name in "txyp":
            ds = f["events"][name]
            assert ds.chunks is not None and ds.compression == "gzip"
        assert f["frames/images"].chunks == (1, 48, 64)
        assert f["homographies/H"].shape == (21, 3, 3)


def test_recording_and_track_files_store_no_time_stamps(tmp_path):
    """No object of our HDF5 files records when it was written, so the same content gives the same
    bytes at any time (h5py 3.9 with HDF5 1.12 stamps groups unless told not to)."""
    from fedetr.io.tracks import write_tracks
    from fedetr.track import TRACK_DTYPE, Tracks

    rec_path = write_recording(make_recording(n_events=2000), tmp_path / "r.h5")
    tracks_path = write_tracks(Tracks(np.zeros(3, TRACK_DTYPE), (64, 48)), tmp_path / "t.h5")
    for path in (rec_path, tracks_path):
        with h5py.File(path) as f:
            objects = [f["/"]]
            f.visititems(lambda name, obj: objects.append(obj))
            assert len(objects) > 4
            for obj in objects:
                assert not obj.id.get_create_plist().get_obj_track_times(), (path.name, obj.name)


def test_recordings_of_earlier_versions_with_variable_length_strings_read_the_same(tmp_path):
    rec = make_recording(metadata={"camera": "DAVIS346", "note": "ünïcode"})
    path = write_recording(rec, tmp_path / "r.h5")
    new = read_recording(path)
    with h5py.File(path, "r+") as f:
        for name in ("format", "metadata"):
            f.attrs[name] = f.attrs[name].decode()
        assert f.attrs.get_id("metadata").get_type().is_variable_str()
    old = read_recording(path)
    np.testing.assert_array_equal(old.events, new.events)
    assert old.metadata == new.metadata and new.metadata["note"] == "ünïcode"
