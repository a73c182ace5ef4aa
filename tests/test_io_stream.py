"""RecordingStream: a recording read piece by piece gives the detector steps of the whole."""

import numpy as np
import pytest

from conftest import make_recording
from fedetr.errors import ConfigError, EmptyWindowError
from fedetr.io import read_recording, write_recording
from fedetr.io.stream import RecordingStream, stream_recording
from fedetr.recording import Recording, make_events


def _reads(rec: Recording):
    """``read(lo, hi)`` over ``rec`` in memory, and the list of ranges read."""
    calls = []

    def read(lo, hi):
        calls.append((lo, hi))
        return rec.slice(lo, hi)
    return read, calls


def _assert_same_steps(got, want):
    got, want = list(got), list(want)
    assert len(got) == len(want) > 0
    for a, b in zip(got, want):
        assert (a.t_start_us, a.t_end_us, a.index, a.frame_time_us) == (b.t_start_us, b.t_end_us, b.index,
                                                                         b.frame_time_us)
        np.testing.assert_array_equal(a.events, b.events)
        if b.frame is None:
            assert a.frame is None
        else:
            np.testing.assert_array_equal(a.frame, b.frame)


def test_frame_steps_equal_those_of_the_whole_recording():
    rec = make_recording(n_events=20_000, n_frames=40, frame_interval_us=10_000, exposure_us=3_000)
    read, calls = _reads(rec)
    stream = RecordingStream(read, rec.t_start_us, piece_us=35_000)  # 3 to 4 frames a piece
    assert stream.steps_follow_frames and stream.sensor_size == rec.sensor_size
    assert stream.first_frame_interval_us() == rec.first_frame_interval_us() == 10_000
    _assert_same_steps(stream.intervals(), rec.intervals())
    # never the whole recording: the reads past its end (which tell that it ended) hold nothing more
    assert len(calls) > 10 and max(min(hi, rec.t_end_us + 1) - lo for lo, hi in calls) <= 70_000
    with pytest.raises(ConfigError, match="detector steps follow them"):
        stream.intervals(interval_us=5_000)


@pytest.mark.parametrize("piece_us", [30_000, 500_000])
def test_hot_pixels_of_a_stream_are_those_of_the_whole_recording(piece_us):
    """The first piece holds the span (500 ms) or not (30 ms: a read of the span)."""
    rec = make_recording(n_events=20_000, n_frames=0, frame_interval_us=200_000)
    from_start = make_events(np.arange(rec.t_start_us, rec.t_start_us + 200_000, 1000), np.full(200, 3),
                             np.full(200, 4), np.ones(200))  # hot from the start
    later = make_events(np.arange(rec.t_start_us + 120_000, rec.t_start_us + 200_000, 400), np.full(200, 40),
                        np.full(200, 30), np.ones(200))  # hot after 120 ms only
    both = np.concatenate([rec.events, from_start, later])
    from dataclasses import replace

    rec = replace(rec, events=both[np.argsort(both["t"], kind="stable")])
    read, calls = _reads(rec)
    stream = RecordingStream(read, rec.t_start_us, piece_us=piece_us)
    for span in (100_000, None):
        np.testing.assert_array_equal(stream.hot_pixels(span), rec.hot_pixels(span))
    assert np.argwhere(rec.hot_pixels(100_000)).tolist() == [[4, 3]]
    assert np.argwhere(rec.hot_pixels()).tolist() == [[4, 3], [30, 40]]  # the default span: 2 s


def test_frame_steps_across_a_gap_between_frames_and_up_to_a_range_end():
    rec = make_recording(n_events=20_000, n_frames=30, frame_interval_us=10_000, exposure_us=3_000)
    keep = np.r_[0:10, 18:30]  # 80 ms without frames: pieces of 30 ms grow to hold the next one
    rec.frames = rec.frames.take(keep)
    read, _ = _reads(rec)
    end = rec.t_start_us + 255_000
    _assert_same_steps(RecordingStream(read, rec.t_start_us, end, piece_us=30_000).intervals(),
                       rec.slice(rec.t_start_us, end).intervals())


def _event_only(gap_at=None, gap_us=0):
    rec = make_recording(n_events=30_000, n_frames=0, frame_interval_us=400_000, n_imu=0)
    t = rec.events["t"].copy()
    t[::7] = t[::7] // 1000 * 1000  # many events share a time stamp
    t = np.sort(t)
    if gap_at is not None:
        t[t >= gap_at] += gap_us
    rec.events = make_events(t, rec.events["x"], rec.events["y"], rec.events["p"] > 0)
    return rec


@pytest.mark.parametrize("window", [{"interval_us": 7_000}, {"events_per_interval": 997},
                                    {"events_per_interval": 50}, {},
                                    {"events_per_interval": 997, "max_interval_us": 9_000},
                                    {"events_per_interval": 5000, "max_interval_us": 25_000}])
def test_event_windows_equal_those_of_the_whole_recording(window):
    rec = _event_only(gap_at=1_150_000, gap_us=60_000)  # 60 ms without events, across a piece boundary
    read, calls = _reads(rec)
    stream = RecordingStream(read, rec.t_start_us - 500, piece_us=40_000)
    assert not stream.steps_follow_frames and stream.default_event_window() == rec.default_event_window()
    if not window:  # the detector's default: 0.5 events per pixel
        window = {"events_per_interval": stream.default_event_window()}
    got = list(stream.intervals(**window))
    _assert_same_steps(got, rec.intervals(**window))
    if "interval_us" in window or "max_interval_us" in window:
        assert any(not len(step.events) for step in got)  # the gap's empty windows are kept
    if "max_interval_us" in window:
        lengths = [step.t_end_us - step.t_start_us for step in got]
        assert max(lengths) == window["max_interval_us"] and min(lengths) < window["max_interval_us"]
    assert max(min(hi, rec.t_end_us + 1) - lo for lo, hi in calls) <= 160_000


def test_ties_at_a_piece_boundary_split_as_in_the_whole_recording():
    t = np.repeat(np.arange(1_000_000, 1_200_000, 1_000), 13)  # 13 events per time stamp
    rec = Recording(make_events(t, t % 64, t % 48, t % 2 == 0), (64, 48))
    for n, cap in ((5, None), (13, None), (20, None), (64, None), (64, 3_000), (20, 2_000), (200, 7_000)):
        read, _ = _reads(rec)
        _assert_same_steps(RecordingStream(read, 1_000_000, piece_us=9_500).intervals(events_per_interval=n,
                                                                                     max_interval_us=cap),
                           rec.intervals(events_per_interval=n, max_interval_us=cap))


def test_an_empty_stream_and_the_end_of_a_recording():
    rec = make_recording(n_events=0, n_frames=0, n_imu=5)
    read, _ = _reads(rec)
    with pytest.raises(EmptyWindowError):
        RecordingStream(read, rec.t_start_us, piece_us=10_000).intervals()
    rec = _event_only()
    read, calls = _reads(rec)
    list(RecordingStream(read, rec.t_start_us, piece_us=100_000).intervals(interval_us=10_000))
    lo, hi = calls[-1]  # after the last event: reads of doubling length, until one of 20 s finds 10 s empty
    last_reads = [c for c in calls if c[0] == lo]
    assert [h - lo for _, h in last_reads] == [100_000 * 2 ** k for k in range(9)] and lo > rec.t_end_us - 10_000
    # a gap of 3 s (longer than the pieces, shorter than END_GAP_US) is read across, not taken for the end
    gap = _event_only(gap_at=1_200_000, gap_us=3_000_000)
    read, _ = _reads(gap)
    for window in ({"interval_us": 10_000}, {"events_per_interval": 500}, {"events_per_interval": 500,
                                                                             "max_interval_us": 40_000}):
        _assert_same_steps(RecordingStream(read, gap.t_start_us, piece_us=100_000).intervals(**window),
                           gap.intervals(**window))


@pytest.mark.parametrize("kind", [".aedat4", ".h5", ".bag", "ec", "ec without frames or size"])
def test_stream_of_a_file_with_a_relative_range(tmp_path, kind):
    rec = make_recording(n_events=30_000, n_frames=24, frame_interval_us=12_500, exposure_us=3_000)
    if kind == "ec without frames or size":  # the size then needs every event: the folder is read once, whole
        rec.frames = None
    path = write_recording(rec, tmp_path / (f"r{kind}" if kind.startswith(".") else "ec"))
    if kind == "ec without frames or size":
        (path / "sensor_size.txt").unlink()
        assert read_recording(path).metadata["sensor_size_from"] == "default"
    stream = stream_recording(path, t_start_us=20_000, t_end_us=260_000, relative=True, piece_us=40_000)
    assert stream.source == str(path)
    _assert_same_steps(stream.intervals(),
                       read_recording(path, t_start_us=20_000, t_end_us=260_000, relative=True).intervals())
    _assert_same_steps(stream_recording(path, piece_us=40_000).intervals(), read_recording(path).intervals())


def test_stream_of_a_prophesee_raw_file_decodes_it_once(tmp_path, monkeypatch):
    import fedetr.io.prophesee as prophesee
    from test_io_time_range import _evt3

    path = _evt3(tmp_path / "r.raw", n=400_000)  # 0.2 s
    whole = read_recording(path)
    opened = []
    packets = prophesee._packets
    monkeypatch.setattr(prophesee, "_packets", lambda *a: opened.append(1) or packets(*a))
    stream = stream_recording(path, piece_us=30_000)
    assert len(opened) == 2  # the probe for the start, and the stream's reader
    _assert_same_steps(stream.intervals(interval_us=5_000), whole.intervals(interval_us=5_000))
    assert len(opened) == 2  # 7 pieces or more, no decoding again


@pytest.mark.parametrize("kind", ["aedat4", "ec"])
def test_stream_opens_a_file_once_not_per_piece(tmp_path, monkeypatch, kind):
    """AEDAT4: the packet walk; EC: the parse of imu.txt and images.txt."""
    import fedetr.io.aedat4 as aedat4
    import fedetr.io.ec as ec

    rec = make_recording(n_events=30_000, n_frames=24, frame_interval_us=12_500, exposure_us=3_000, n_imu=300)
    path = write_recording(rec, tmp_path / ("r.aedat4" if kind == "aedat4" else "ec"))
    whole = read_recording(path)
    module, name = (aedat4, "scan_container") if kind == "aedat4" else (ec, "_open_folder")
    opens, open_file = [], getattr(module, name)
    monkeypatch.setattr(module, name, lambda *a, **k: opens.append(1) or open_file(*a, **k))
    stream = stream_recording(path, piece_us=30_000)
    opened = len(opens)  # the probes for the start and the size, and the stream's reader
    _assert_same_steps(stream.intervals(), whole.intervals())
    assert len(opens) == opened <= 3


def test_a_dsec_file_without_size_attributes_keeps_one_size_for_the_stream(tmp_path):
    from test_io_dsec import _columns, _dsec

    cols = _columns(n=20_000, span_us=400_000)
    cols["x"] %= 39
    cols["y"] %= 29
    cols["x"][-1], cols["y"][-1] = 39, 29  # only the last event reaches the far corner
    path = _dsec(tmp_path / "events.h5", cols)
    whole = read_recording(path)
    assert whole.metadata["sensor_size_from"] == "events" and whole.sensor_size == (40, 30)
    stream = stream_recording(path, piece_us=50_000)
    assert stream.sensor_size == (40, 30)  # a first piece alone would say less
    _assert_same_steps(stream.intervals(interval_us=10_000), whole.intervals(interval_us=10_000))


@pytest.mark.parametrize("n_frames", [0, 5])
def test_an_mvsec_file_streams_with_one_read_where_only_events_tell_its_size(tmp_path, monkeypatch, n_frames):
    import fedetr.io.mvsec as mvsec
    from test_io_mvsec import _mvsec

    path = _mvsec(tmp_path / "s_data.hdf5", n=20_000, n_frames=n_frames)
    whole = read_recording(path)
    assert whole.metadata["sensor_size_from"] == ("frames" if n_frames else "events")
    reads, read = [], mvsec.read_mvsec
    monkeypatch.setattr(mvsec, "read_mvsec", lambda *a, **k: reads.append(k) or read(*a, **k))
    stream = stream_recording(path, piece_us=20_000)
    _assert_same_steps(stream.intervals(interval_us=5_000) if not n_frames else stream.intervals(),
                       whole.intervals(interval_us=5_000) if not n_frames else whole.intervals())
    # without frames: the probes for the start and the size, then one whole read, not one per piece
    assert len(reads) <= 3 if not n_frames else len(reads) > 5


def test_the_right_camera_of_an_mvsec_file_streams(tmp_path):
    from test_io_mvsec import _mvsec

    path = _mvsec(tmp_path / "s_data.hdf5", n=20_000, cameras=("left", "right"))
    right = read_recording(path, camera="right")
    assert right.metadata["camera"] == "davis/right"
    assert not np.array_equal(right.events, read_recording(path).events)
    _assert_same_steps(stream_recording(path, piece_us=40_000, camera="right").intervals(), right.intervals())


def test_ground_truth_equals_the_whole_files(tmp_path):
    """`fedetr eval --recording` reads one piece and the homographies: those of the whole file."""
    from fedetr.io.stream import read_ground_truth
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "polygons", 0.3, seed=2, size=(64, 48))
    path = write_recording(rec, tmp_path / "r.h5")
    whole = read_recording(path)
    gt = read_ground_truth(path)
    assert len(gt.events) == 0 and gt.frames is None and gt.imu is None
    assert gt.sensor_size == whole.sensor_size and gt.source == whole.source
    np.testing.assert_array_equal(gt.homographies.t_us, whole.homographies.t_us)  # also those beyond the data
    np.testing.assert_array_equal(gt.homographies.H, whole.homographies.H)
    whole.homographies = None
    assert read_ground_truth(write_recording(whole, tmp_path / "none.h5")).homographies is None
