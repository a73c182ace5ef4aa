"""AEDAT4: the real DVXplorer file, and our writer's files read back identical."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import DVXPLORER_AEDAT4, make_recording
from fedetr.io import read_recording, write_recording
from fedetr.recording import EVENT_DTYPE, Recording, make_events

needs_shared = pytest.mark.skipif(not DVXPLORER_AEDAT4.exists(), reason="../shared data not available")


@needs_shared
def test_dvxplorer_file():
    rec = read_recording(DVXPLORER_AEDAT4)
    assert rec.sensor_size == (320, 240)
    assert len(rec.events) == 111_954
    ev = rec.events
    assert ev.dtype == EVENT_DTYPE
    assert np.all(np.diff(ev["t"]) >= 0)
    assert ev["x"].max() < 320 and ev["y"].max() < 240
    assert set(np.unique(ev["p"])) == {-1, 1}
    assert 0.55 < (ev["t"][-1] - ev["t"][0]) / 1e6 < 0.62  # 0.59 s
    assert ev["t"][0] == 1605537493718345  # absolute camera clock
    assert rec.frames is None
    assert rec.imu is not None and len(rec.imu) > 100
    assert np.all(np.diff(rec.imu["t"]) >= 0)
    assert abs(np.median(np.sqrt(rec.imu["ax"] ** 2 + rec.imu["ay"] ** 2 + rec.imu["az"] ** 2)) - 1.0) < 0.1  # ~1 g
    assert rec.metadata["camera"].startswith("DVXplorer")
    assert rec.source == str(DVXPLORER_AEDAT4)


@needs_shared
def test_dvxplorer_time_range():
    full = read_recording(DVXPLORER_AEDAT4)
    t0 = full.t_start_us + 100_000
    part = read_recording(DVXPLORER_AEDAT4, t_start_us=t0, t_end_us=t0 + 50_000)
    np.testing.assert_array_equal(part.events, full.events_between(t0, t0 + 50_000))
    assert part.imu["t"].min() >= t0 and part.imu["t"].max() < t0 + 50_000


def test_written_file_with_frames_reads_back_identical(tmp_path):
    rec = make_recording(n_events=30_000, width=346, height=260, n_frames=6, exposure_us=1234)
    path = write_recording(rec, tmp_path / "davis.aedat4")
    assert [p.name for p in tmp_path.iterdir()] == ["davis.aedat4"]
    back = read_recording(path)
    assert back.sensor_size == (346, 260)
    np.testing.assert_array_equal(back.events, rec.events)
    np.testing.assert_array_equal(back.frames.images, rec.frames.images)
    np.testing.assert_array_equal(back.frames.exposure_start_us, rec.frames.exposure_start_us)
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us)
    np.testing.assert_array_equal(back.imu, rec.imu)
    assert back.metadata["camera"] == "test"
    import dv_processing as dv  # the file is a normal DV file too

    reader = dv.io.MonoCameraRecording(str(path))
    assert reader.isFrameStreamAvailable() and reader.isImuStreamAvailable()
    assert reader.getEventResolution() == (346, 260)


def test_write_event_only_and_float_frames(tmp_path):
    rec = make_recording(n_frames=0, n_imu=0, homographies=False)
    back = read_recording(write_recording(rec, tmp_path / "ev.aedat4"))
    np.testing.assert_array_equal(back.events, rec.events)
    assert back.frames is None and back.imu is None
    rec = make_recording(frame_dtype=np.float32)
    back = read_recording(write_recording(rec, tmp_path / "f.aedat4"))
    np.testing.assert_array_equal(back.frames.images, np.rint(rec.frames.images).astype(np.uint8))


def test_empty_event_store(tmp_path):
    rec = Recording(events=make_events([], [], [], []), sensor_size=(32, 24))
    back = read_recording(write_recording(rec, tmp_path / "e.aedat4"))
    assert len(back.events) == 0 and back.sensor_size == (32, 24)


def _dv_reference(path):
    """Events and IMU exactly as dv-processing decodes them."""
    import dv_processing as dv

    from fedetr.io.aedat4 import _events_to_ours
    from fedetr.recording import IMU_DTYPE

    reader = dv.io.MonoCameraRecording(str(path))
    batches, rows = [], []
    while (b := reader.getNextEventBatch()) is not None:
        batches.append(b.numpy())
    while reader.isImuStreamAvailable() and (imu := reader.getNextImuBatch()) is not None:
        rows.extend((s.timestamp, s.accelerometerX, s.accelerometerY, s.accelerometerZ,
                     s.gyroscopeX, s.gyroscopeY, s.gyroscopeZ) for s in imu)
    return _events_to_ours(batches), np.array(rows, dtype=IMU_DTYPE)


def _event_store(events):
    """``events`` as a dv-processing EventStore."""
    import dv_processing as dv

    store = dv.EventStore()
    for tup in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(), (events["p"] > 0).tolist()):
        store.push_back(tup)
    return store


@pytest.mark.parametrize("compression", ["LZ4", "LZ4_HIGH", "NONE", "ZSTD"])
def test_native_decoding_equals_dv_processing(tmp_path, compression):
    """Events and IMU are decoded here for LZ4/uncompressed files; ZSTD goes through dv-processing."""
    import dv_processing as dv

    rec = make_recording(n_events=150_000, n_frames=3, n_imu=3000)
    rec.imu["gx"][::7] = 0.0  # flatbuffers leave default (zero) fields out: exercise that path
    cfg = dv.io.MonoCameraWriter.Config("c", getattr(dv.CompressionType, compression))
    cfg.addEventStream(rec.sensor_size)
    cfg.addImuStream()
    path = tmp_path / f"{compression}.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    writer.writeEvents(_event_store(rec.events))
    for s in rec.imu.tolist():
        writer.writeImu(dv.IMU(s[0], 0.0, *s[1:], 0.0, 0.0, 0.0))
    del writer
    back = read_recording(path)
    ev, imu = _dv_reference(path)
    np.testing.assert_array_equal(back.events, ev)
    np.testing.assert_array_equal(back.events, rec.events)
    np.testing.assert_array_equal(back.imu, imu)
    np.testing.assert_array_equal(back.imu, rec.imu)


@needs_shared
def test_native_decoding_of_the_real_file():
    ev, imu = _dv_reference(DVXPLORER_AEDAT4)
    rec = read_recording(DVXPLORER_AEDAT4)
    np.testing.assert_array_equal(rec.events, ev)
    np.testing.assert_array_equal(rec.imu, imu)


def test_streams_with_other_names(tmp_path):
    """Outputs of DV modules (e.g. "undistortedEvents") are read by type; dv's default name wins."""
    import dv_processing as dv

    rec = make_recording(n_events=3_000, width=346, height=260, n_frames=3, n_imu=20)
    cfg = dv.io.MonoCameraWriter.Config("DAVIS346_test")
    cfg.addEventStream(rec.sensor_size, "undistortedEvents")
    cfg.addEventStream(rec.sensor_size, "events")
    cfg.addFrameStream(rec.sensor_size, "accumulatedFrames")
    cfg.addImuStream("imuData")
    path = tmp_path / "named.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    for name, ev in (("undistortedEvents", rec.events[:100]), ("events", rec.events)):
        store = dv.EventStore()
        for tup in zip(ev["t"].tolist(), ev["x"].tolist(), ev["y"].tolist(), (ev["p"] > 0).tolist()):
            store.push_back(tup)
        writer.writeEvents(store, name)
    fr = rec.frames
    for k in range(len(fr)):
        start = int(fr.exposure_start_us[k])
        writer.writeFrame(dv.Frame(start, int(fr.exposure_end_us[k]) - start, 0, 0, fr.images[k], dv.FrameSource.SENSOR),
                          "accumulatedFrames")
    for s in rec.imu.tolist():
        writer.writeImu(dv.IMU(s[0], 0.0, *s[1:], 0.0, 0.0, 0.0), "imuData")
    del writer
    back = read_recording(path)
    np.testing.assert_array_equal(back.events, rec.events)  # "events", not the 100 undistorted ones
    np.testing.assert_array_equal(back.frames.images, rec.frames.images)
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us)
    np.testing.assert_array_equal(back.imu, rec.imu)
    assert back.t_start_us == rec.t_start_us


def _dv_frames_file(path, rec, frames):
    """An AEDAT4 file (dv-processing's writer, camera "DAVIS346_test") of ``rec``'s events and the
    dv frames ``frames``: ``(k, image, x, y)``, frame k's exposure with ``image`` at position (x, y)."""
    import dv_processing as dv

    cfg = dv.io.MonoCameraWriter.Config("DAVIS346_test")
    cfg.addEventStream(rec.sensor_size)
    cfg.addFrameStream(rec.sensor_size)
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    store = dv.EventStore()
    for tup in zip(*(rec.events[k].tolist() for k in "txy"), (rec.events["p"] > 0).tolist()):
        store.push_back(tup)
    writer.writeEvents(store)
    fr = rec.frames
    for k, image, x, y in frames:
        start = int(fr.exposure_start_us[k])
        writer.writeFrame(dv.Frame(start, int(fr.exposure_end_us[k]) - start, x, y, image, dv.FrameSource.SENSOR))
    del writer
    return path


def test_region_of_interest_frames_are_left_out_with_a_warning(tmp_path):
    """A frame smaller than the sensor (a DAVIS region of interest) is left out and counted, not an error."""
    from fedetr.errors import RepairedDataWarning

    rec = make_recording(n_events=2_000, width=346, height=260, n_frames=4, n_imu=0)
    images = rec.frames.images
    frames = [(k, images[k][20:120, 30:230].copy(), 30, 20) if k in (1, 2) else (k, images[k], 0, 0) for k in range(4)]
    path = _dv_frames_file(tmp_path / "roi.aedat4", rec, frames)
    with pytest.warns(RepairedDataWarning, match=r"2 frame\(s\) left out \(2 of 200x100\), not the sensor's 346x260"):
        back = read_recording(path)
    assert back.metadata["frames_left_out"] == 2
    np.testing.assert_array_equal(back.frames.images, rec.frames.images[[0, 3]])
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us[[0, 3]])
    np.testing.assert_array_equal(back.events, rec.events)


def test_a_repeated_frame_is_dropped_with_a_warning(tmp_path):
    from fedetr.errors import RepairedDataWarning

    rec = make_recording(n_events=2_000, width=64, height=48, n_frames=3, n_imu=0)
    path = _dv_frames_file(tmp_path / "repeat.aedat4", rec, [(k, rec.frames.images[k], 0, 0) for k in (0, 1, 1, 2)])
    with pytest.warns(RepairedDataWarning, match=r"1 frame\(s\) ending at the same µs as an earlier one were dropped"):
        back = read_recording(path)
    assert back.metadata["frame_repair"] == {"time_breaks": 0, "dropped": 1}
    np.testing.assert_array_equal(back.frames.images, rec.frames.images)
    np.testing.assert_array_equal(back.frames.exposure_end_us, rec.frames.exposure_end_us)
    from fedetr.cli.info import describe
    from fedetr.io.stream import stream_recording

    with pytest.warns(RepairedDataWarning):  # fedetr info: the pieces' repairs add up
        info = describe(stream_recording(path, piece_us=15_000).pieces())
    assert info["frame_repair"] == {"time_breaks": 0, "dropped": 1} and info["frames"] == 3


def test_packet_walk_of_a_file_with_thousands_of_packets(tmp_path):
    """The compiled packet walk: more packets than its first table holds (1024), every payload
    chained to the next header, decoded-size bounds at least the true sizes, and a range read
    equal to the slice of the whole file."""
    import dv_processing as dv

    from fedetr.io.aedat4 import _CHECK, _NO_OUTPUT, _lz4_frames, scan_container

    rec = make_recording(n_events=30_000, n_frames=4)
    cfg = dv.io.MonoCameraWriter.Config("c", dv.CompressionType.LZ4)
    cfg.addEventStream(rec.sensor_size)
    cfg.addFrameStream(rec.sensor_size)
    path = tmp_path / "many_packets.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    ev = rec.events
    for lo in range(0, len(ev), 20):  # one packet per call: 1500 event packets
        store = dv.EventStore()
        for tup in zip(ev["t"][lo:lo + 20].tolist(), ev["x"][lo:lo + 20].tolist(), ev["y"][lo:lo + 20].tolist(),
                       (ev["p"][lo:lo + 20] > 0).tolist()):
            store.push_back(tup)
        writer.writeEvents(store)
    fr = rec.frames
    for k in range(len(fr)):
        writer.writeFrame(dv.Frame(int(fr.exposure_start_us[k]), int(fr.exposure_end_us[k] - fr.exposure_start_us[k]),
                                   0, 0, fr.images[k], dv.FrameSource.SENSOR))
    del writer

    fast, full = scan_container(path, skip_native=True), scan_container(path)
    assert len(fast.start) == len(full.start) > 1500
    np.testing.assert_array_equal(fast.start[1:], fast.end[:-1] + 8)
    np.testing.assert_array_equal(fast.stream, full.stream)
    true_size = [_lz4_frames(full.buf, int(a), int(b), _NO_OUTPUT, 0, _CHECK) for a, b in zip(full.start, full.end)]
    np.testing.assert_array_equal(full.size, true_size)
    assert np.all(fast.size >= full.size)
    whole = read_recording(path)
    np.testing.assert_array_equal(whole.events, rec.events)
    t0, t1 = int(ev["t"][7000]), int(ev["t"][21000])
    part = read_recording(path, t_start_us=t0, t_end_us=t1)
    np.testing.assert_array_equal(part.events, whole.slice(t0, t1).events)


def test_writer_cuts_event_packets_of_less_than_10_ms(tmp_path):
    """As DV's cameras do: a 50 ms recording becomes at least 5 event packets, none spanning 10 ms."""
    from dataclasses import replace

    from fedetr.io.aedat4 import decode_events, scan_container

    rec = make_recording(n_events=20_000, n_frames=5)  # 50 ms
    path = write_recording(rec, tmp_path / "packets.aedat4")
    cont = scan_container(path)
    sid = next(s for s, a in cont.streams().items() if a["typeIdentifier"] == "EVTS")
    spans = []
    for k in np.flatnonzero(cont.stream == sid):
        one = replace(cont, **{f: getattr(cont, f)[k:k + 1] for f in ("stream", "start", "end", "size")})
        t = decode_events(one, sid, path)["t"]
        spans.append(int(t[-1] - t[0]))
    assert len(spans) >= 5 and max(spans) < 10_000
    np.testing.assert_array_equal(read_recording(path).events, rec.events)


def test_a_frame_stream_without_frames_counts_as_none(tmp_path):
    """A DAVIS recorded with its frames off declares a frame stream and writes no packet to it: the
    recording has no frames (steps are event windows), and a stream reads it piece by piece."""
    import dv_processing as dv

    from fedetr.io.stream import stream_recording

    rec = make_recording(n_events=20_000, n_frames=0, frame_interval_us=400_000, n_imu=0)
    cfg = dv.io.MonoCameraWriter.Config("DAVIS346_frames_off")
    cfg.addEventStream(rec.sensor_size)
    cfg.addFrameStream(rec.sensor_size)
    path = tmp_path / "frames_off.aedat4"
    writer = dv.io.MonoCameraWriter(str(path), cfg)
    writer.writeEvents(_event_store(rec.events))
    del writer
    back = read_recording(path)
    assert back.frames is None and not back.steps_follow_frames
    np.testing.assert_array_equal(back.events, rec.events)
    reads = []
    stream = stream_recording(path, piece_us=50_000)
    # (the part of each read inside the recording: those past its end, which tell it ended, hold nothing)
    stream._read = lambda lo, hi, read=stream._read: reads.append(min(hi, back.t_end_us + 1) - lo) or read(lo, hi)
    steps = list(stream.intervals(interval_us=10_000))
    assert len(steps) == len(list(back.intervals(interval_us=10_000))) and max(reads) <= 100_000


def _stereo(path, n=3000):
    """A stereo AEDAT4 file (dv-processing's StereoCameraWriter): cameras LEFT and RIGHT, events,
    one frame and IMU each; RIGHT's events are shifted by 100 px and its frame is brighter."""
    import gc

    import dv_processing as dv

    writer = dv.io.StereoCameraWriter(str(path), dv.io.MonoCameraWriter.DAVISConfig("LEFT", (346, 260)),
                                      dv.io.MonoCameraWriter.DAVISConfig("RIGHT", (346, 260)))
    sides = {}
    for name, shift in (("left", 0), ("right", 100)):
        side = getattr(writer, name)
        t = 1_000_000 + np.arange(n, dtype=np.int64) * 20
        ev = make_events(t, (np.arange(n) + shift) % 346, (np.arange(n) * 7) % 260, np.arange(n) % 2)
        side.writeEvents(_event_store(ev))
        side.writeFrame(dv.Frame(1_000_000, np.full((260, 346), 60 + shift, np.uint8)))
        side.writeImu(dv.IMU(1_000_500, 20.0, 0.5 + shift, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        sides[name] = ev
        del side
    del writer
    gc.collect()
    return sides


def test_stereo_file_reads_the_chosen_camera(tmp_path, capsys):
    from fedetr.cli import main
    from fedetr.errors import FedetrError
    from fedetr.io.stream import stream_recording

    path = tmp_path / "stereo.aedat4"
    sides = _stereo(path)
    first = read_recording(path)
    assert first.metadata["camera"] == "LEFT"
    np.testing.assert_array_equal(first.events, sides["left"])
    assert first.frames.images.mean() == 60 and first.imu["ax"][0] == pytest.approx(0.5)
    right = read_recording(path, camera="RIGHT")
    assert right.metadata["camera"] == "RIGHT"
    np.testing.assert_array_equal(right.events, sides["right"])
    assert right.frames.images.mean() == 160 and right.imu["ax"][0] == pytest.approx(100.5)
    part = read_recording(path, camera="RIGHT", t_start_us=1_010_000, t_end_us=1_020_000)
    np.testing.assert_array_equal(part.events, right.slice(1_010_000, 1_020_000).events)
    pieces = list(stream_recording(path, piece_us=15_000, camera="RIGHT").pieces())
    np.testing.assert_array_equal(np.concatenate([p.events for p in pieces]), sides["right"])
    with pytest.raises(FedetrError, match="stereo.aedat4: no camera 'MIDDLE' in this AEDAT4 file "
                                          r"\(its cameras: LEFT, RIGHT\)"):
        read_recording(path, camera="MIDDLE")
    assert main(["info", str(path), "--camera", "RIGHT", "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["events"] == len(sides["right"])
