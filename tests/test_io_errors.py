"""Malformed inputs: each gives one clear FedetrError naming the file, and no partial output."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from conftest import DVXPLORER_AEDAT4, PROPHESEE_EVT2, make_recording
from fedetr.errors import (CorruptFileError, EmptyWindowError, FedetrError, InvalidRecordingError,
                           UnknownFormatError)
from fedetr.io import read_recording, write_recording

needs_shared = pytest.mark.skipif(not DVXPLORER_AEDAT4.exists(), reason="../shared data not available")


def _raises(cls, path, *args, reader=read_recording, **kwargs):
    """The message of the ``cls`` error ``reader(path, ...)`` raises: one line naming the file."""
    with pytest.raises(cls) as info:
        reader(path, *args, **kwargs)
    msg = str(info.value)
    assert str(path) in msg, msg
    assert "\n" not in msg, msg
    return msg


def _ec(folder, events="0.1 1 2 1\n0.2 3 4 0\n", **files):
    folder.mkdir()
    (folder / "events.txt").write_text(events)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


# ----------------------------------------------------------------------------- reading
def test_missing_path(tmp_path):
    _raises(FedetrError, tmp_path / "nope.h5")


def test_unknown_extension(tmp_path):
    p = tmp_path / "rec.xyz"
    p.write_bytes(b"hello")
    assert "unknown recording format '.xyz'" in _raises(UnknownFormatError, p)


def test_wrong_magic_bytes(tmp_path):
    h5 = write_recording(make_recording(), tmp_path / "real.h5")
    fake = tmp_path / "fake.aedat4"
    fake.write_bytes(h5.read_bytes())
    assert "looks like hdf5" in _raises(UnknownFormatError, fake)
    text = tmp_path / "notes.h5"
    text.write_text("just some text\n")
    _raises(UnknownFormatError, text)


def test_empty_file(tmp_path):
    p = tmp_path / "empty.aedat4"
    p.write_bytes(b"")
    assert "empty" in _raises(CorruptFileError, p)


LFS = "version https://git-lfs.github.com/spec/v1\noid sha256:{}\nsize 1191471\n".format("ab" * 32)


@pytest.mark.parametrize("name", ["sample.aedat4", "sample.raw", "sample.h5", "sample.csv", "sample.aedat",
                                  "events.txt", "seq/events.txt", "eds/events.h5"])
def test_git_lfs_pointer(tmp_path, name):
    """A clone without git-lfs leaves pointer files: said so, not a format or parse error."""
    p = tmp_path / name
    p.parent.mkdir(exist_ok=True)
    p.write_text(LFS)
    where = p.parent if "/" in name else p
    msg = _raises(UnknownFormatError, where)
    assert "Git LFS pointer (" + str(len(LFS)) + " bytes)" in msg and "git lfs pull" in msg, msg


@needs_shared
@pytest.mark.parametrize("n", [20, 5000, 500_000])
def test_truncated_aedat4(tmp_path, n):
    p = tmp_path / "cut.aedat4"
    p.write_bytes(DVXPLORER_AEDAT4.read_bytes()[:n])
    _raises(CorruptFileError, p)


@needs_shared
def test_corrupt_aedat4_header(tmp_path):
    data = bytearray(DVXPLORER_AEDAT4.read_bytes())
    for i in range(20, 60):
        data[i] ^= 0x5A
    p = tmp_path / "bad.aedat4"
    p.write_bytes(bytes(data))
    _raises(CorruptFileError, p)


def test_truncated_hdf5(tmp_path):
    full = write_recording(make_recording(n_events=100_000), tmp_path / "full.h5")
    for n in (100, 4000, len(full.read_bytes()) // 2):
        p = tmp_path / f"cut{n}.h5"
        p.write_bytes(full.read_bytes()[:n])
        _raises(CorruptFileError, p)


def test_foreign_or_future_hdf5(tmp_path):
    p = tmp_path / "other.h5"
    with h5py.File(p, "w") as f:
        f["data"] = np.arange(3)
    assert "not a fedetr recording" in _raises(UnknownFormatError, p)
    q = write_recording(make_recording(), tmp_path / "future.h5")
    with h5py.File(q, "a") as f:
        f.attrs["format_version"] = 99
    assert "version 99" in _raises(UnknownFormatError, q)
    r = write_recording(make_recording(), tmp_path / "noevents.h5")
    with h5py.File(r, "a") as f:
        del f["events/x"]
    _raises(CorruptFileError, r)


def test_hdf5_coordinates_outside_sensor(tmp_path):
    p = write_recording(make_recording(), tmp_path / "r.h5")
    with h5py.File(p, "a") as f:
        f.attrs["sensor_size"] = [10, 10]
    assert "outside the 10x10 sensor" in _raises(InvalidRecordingError, p)


def test_hdf5_frames_of_wrong_size(tmp_path):
    rec = make_recording()
    p = write_recording(rec, tmp_path / "r.h5")
    with h5py.File(p, "a") as f:
        del f["frames/images"]
        f["frames/images"] = np.zeros((len(rec.frames), 10, 10), np.uint8)
    assert "frames have shape" in _raises(InvalidRecordingError, p)


def test_timestamps_out_of_order_beyond_repair(tmp_path):
    """Events 50 ms late or less are sorted in (tests/test_io_time_range.py); a clock that jumps back
    for many events is an error."""
    folder = _ec(tmp_path / "seq", "0.2 1 2 1\n0.1 3 4 0\n")
    assert "2 events lie more than 50000 µs off the time order" in _raises(InvalidRecordingError, folder)


def test_ec_coordinates_outside_sensor(tmp_path):
    folder = _ec(tmp_path / "seq", "0.1 50 2 1\n", **{"sensor_size.txt": "32 24\n"})
    _raises(InvalidRecordingError, folder)


@pytest.mark.parametrize("line", ["0.1 1 2", "0.1 1 2 3", "abc 1 2 1", "0.1 -1 2 1", "0.1 1.5 2 1",
                                  "0.1 1 2 1 extra", "0.1,1,2,1", "1e-3 1 2 1"])
def test_bad_ec_lines(tmp_path, line):
    folder = _ec(tmp_path / "seq", f"0.05 1 1 1\n{line}\n0.3 1 1 1\n")
    msg = _raises(CorruptFileError, folder)
    assert "line 2" in msg and "events.txt" in msg


def test_missing_ec_files(tmp_path):
    (tmp_path / "empty_dir").mkdir()
    assert "events.txt is missing" in _raises(UnknownFormatError, tmp_path / "empty_dir")
    folder = _ec(tmp_path / "seq", **{"images.txt": "0.1 images/frame_0.png\n"})
    assert "images/frame_0.png" in _raises(FedetrError, folder)


def test_ec_frames_of_wrong_size(tmp_path):
    import cv2

    folder = _ec(tmp_path / "seq", **{"images.txt": "0.1 a.png\n0.2 b.png\n"})
    cv2.imwrite(str(folder / "a.png"), np.zeros((180, 240), np.uint8))
    cv2.imwrite(str(folder / "b.png"), np.zeros((100, 100), np.uint8))
    with pytest.raises(InvalidRecordingError, match="the first one is 240x180") as info:
        read_recording(folder)
    assert str(folder) in str(info.value)
    (folder / "b.png").write_bytes(b"not a png")
    with pytest.raises(CorruptFileError, match="cannot decode"):
        read_recording(folder)


def test_ec_bad_images_and_imu_lines(tmp_path):
    folder = _ec(tmp_path / "a", **{"images.txt": "zero images/x.png\n"})
    assert "line 1" in _raises(CorruptFileError, folder)
    folder = _ec(tmp_path / "b", **{"imu.txt": "0.1 1 2 3\n"})
    assert "imu.txt" in _raises(CorruptFileError, folder)


@pytest.mark.skipif(not PROPHESEE_EVT2.exists(), reason="../shared data not available")
def test_corrupt_prophesee(tmp_path):
    pytest.importorskip("faery")
    rng = np.random.default_rng(0)
    p = tmp_path / "bad.raw"
    p.write_bytes(PROPHESEE_EVT2.read_bytes()[:400] + rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes())
    _raises(CorruptFileError, p)


def test_empty_time_range(tmp_path):
    p = write_recording(make_recording(), tmp_path / "r.h5")
    assert "empty time range" in _raises(FedetrError, p, t_start_us=5, t_end_us=5)


def test_empty_window_in_recording():
    from fedetr.recording import Recording, make_events

    rec = Recording(events=make_events([], [], [], []), sensor_size=(4, 4), metadata={"source": "x.h5"})
    with pytest.raises(EmptyWindowError, match="x.h5"):
        list(rec.intervals())


# ----------------------------------------------------------------------------- writing
def test_unwritable_format_leaves_nothing(tmp_path):
    with pytest.raises(UnknownFormatError, match="cannot write"):
        write_recording(make_recording(), tmp_path / "out.raw")
    assert list(tmp_path.iterdir()) == []


def test_bad_metadata_leaves_nothing(tmp_path):
    rec = make_recording(metadata={"obj": object()})
    with pytest.raises(FedetrError, match="metadata") as info:
        write_recording(rec, tmp_path / "out.h5")
    assert "out.h5" in str(info.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["out.h5", "out.aedat4", "out.bag", "out_ec"])
def test_failure_mid_write_leaves_no_partial_output(tmp_path, monkeypatch, name):
    """A writer that dies after writing part of the data leaves neither the target nor a temp file."""
    import cv2
    import dv_processing as dv
    from rosbags.rosbag1 import Writer

    def boom(*a, **k):
        raise Boom("disk full")

    monkeypatch.setattr(h5py.Group, "create_dataset",
                        lambda self, n, *a, **k: boom() if n == "exposure_end_us" else orig_cd(self, n, *a, **k))
    monkeypatch.setattr(dv.io, "MonoCameraWriter", _failing_writer(dv.io.MonoCameraWriter))
    monkeypatch.setattr(cv2, "imwrite", lambda *a, **k: boom())
    write = Writer.write  # the bag's first frame: its events are written already
    monkeypatch.setattr(Writer, "write", lambda self, conn, t, data: boom() if conn.topic.endswith("image_raw")
                        else write(self, conn, t, data))
    with pytest.raises(Boom):
        write_recording(make_recording(), tmp_path / name)
    assert list(tmp_path.iterdir()) == []


orig_cd = h5py.Group.create_dataset


class Boom(Exception):
    pass


def _failing_writer(cls):
    class Failing:
        Config = cls.Config

        def __init__(self, path, cfg):
            self._w = cls(path, cfg)

        def writeEvents(self, store):
            self._w.writeEvents(store)

        def writeFrame(self, frame):
            raise Boom("disk full")

        def writeImu(self, imu):
            self._w.writeImu(imu)

    return Failing


def test_unwritable_location(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(FedetrError, match="cannot write") as info:
        write_recording(make_recording(), blocker / "out.h5")
    assert str(blocker / "out.h5") in str(info.value)


def test_existing_ec_folder_is_not_overwritten(tmp_path):
    (tmp_path / "seq").mkdir()
    (tmp_path / "seq" / "keep.txt").write_text("x")
    with pytest.raises(FedetrError, match="already exists"):
        write_recording(make_recording(), tmp_path / "seq")
    assert [p.name for p in (tmp_path / "seq").iterdir()] == ["keep.txt"]


@needs_shared
@pytest.mark.parametrize("damage", ["flip", "zeros"])
def test_corrupt_aedat4_packet_fails_instead_of_hanging(tmp_path, damage):
    """dv-processing spins forever on these two files; our container check rejects them first.

    Run in a subprocess with a timeout so that a regression fails the test rather than hanging CI."""
    import subprocess
    import sys

    data = bytearray(DVXPLORER_AEDAT4.read_bytes())
    if damage == "flip":
        for i in range(400_000, 400_100):
            data[i] ^= 0x5A
    else:
        data[300_000:310_000] = bytes(10_000)
    p = tmp_path / f"{damage}.aedat4"
    p.write_bytes(bytes(data))
    code = ("import sys\nfrom fedetr.io import read_recording\nfrom fedetr.errors import CorruptFileError\n"
            "try:\n    read_recording(sys.argv[1])\nexcept CorruptFileError as e:\n    print(e)\n")
    proc = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert str(p) in proc.stdout and "corrupt" in proc.stdout and "at byte" in proc.stdout


def test_container_check_accepts_every_dv_compression(tmp_path):
    import dv_processing as dv

    from fedetr.io.aedat4 import check_container

    for comp in (dv.CompressionType.LZ4, dv.CompressionType.LZ4_HIGH, dv.CompressionType.ZSTD,
                 dv.CompressionType.NONE):
        cfg = dv.io.MonoCameraWriter.Config("c", comp)
        cfg.addEventStream((64, 48))
        cfg.addFrameStream((64, 48))
        path = tmp_path / f"{comp.name}.aedat4"
        writer = dv.io.MonoCameraWriter(str(path), cfg)
        store = dv.EventStore()
        for i in range(70_000):  # > 64 KiB of events: several linked LZ4 blocks
            store.push_back(1000 + 2 * i, i % 64, (i // 64) % 48, bool(i % 2))
        writer.writeEvents(store)
        img = (np.arange(64 * 48).reshape(48, 64) % 251).astype(np.uint8)
        for k in range(3):
            writer.writeFrame(dv.Frame(1000 + 1000 * k, 100, 0, 0, img, dv.FrameSource.SENSOR))
        del writer
        check_container(path)
        rec = read_recording(path)
        assert len(rec.events) == 70_000 and len(rec.frames) == 3
