"""Recording: invariants, O(log n) slicing by views, detector-step windows."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import make_recording
from fedetr.errors import ConfigError, EmptyWindowError, InvalidRecordingError, RepairedDataWarning
from fedetr.recording import (EVENT_DTYPE, IMU_DTYPE, REORDER_TOLERANCE_US, Frames, Homographies, Recording,
                              frames_in_order, make_events, time_ordered, widened_range)


def test_event_dtype_and_make_events():
    assert EVENT_DTYPE.itemsize == 16 and EVENT_DTYPE["t"] == np.int64 and EVENT_DTYPE["p"] == np.int8
    ev = make_events([1, 2, 3], [0, 1, 2], [3, 4, 5], [True, False, True])
    np.testing.assert_array_equal(ev["p"], [1, -1, 1])
    np.testing.assert_array_equal(make_events([1, 2], [0, 0], [0, 0], [-1, 1])["p"], [-1, 1])
    np.testing.assert_array_equal(make_events([1, 2], [0, 0], [0, 0], [0, 1])["p"], [-1, 1])


def test_events_between_is_a_view_found_by_binary_search(monkeypatch):
    rec = make_recording(n_events=100_000)
    t = rec.events["t"]
    t0, t1 = int(t[1000]), int(t[90_000])
    calls = []
    real = np.searchsorted
    monkeypatch.setattr(np, "searchsorted", lambda *a, **k: calls.append(1) or real(*a, **k))
    part = rec.events_between(t0, t1)
    assert calls  # binary search, not a mask over all events
    assert np.shares_memory(part, rec.events) and part.base is not None
    mask = (t >= t0) & (t < t1)
    np.testing.assert_array_equal(part, rec.events[mask])
    assert len(rec.events_between(t1, t0)) == 0


def test_slice_keeps_every_stream_consistent():
    rec = make_recording()
    part = rec.slice(1_015_000, 1_035_000)
    assert np.all((part.events["t"] >= 1_015_000) & (part.events["t"] < 1_035_000))
    assert np.shares_memory(part.events, rec.events)
    np.testing.assert_array_equal(part.frames.exposure_end_us, [1_020_000, 1_030_000])
    assert np.all((part.imu["t"] >= 1_015_000) & (part.imu["t"] < 1_035_000))
    # homographies keep one sample beyond each side, so interpolation inside stays exact
    assert part.homographies.t_us[0] <= 1_015_000 and part.homographies.t_us[-1] >= 1_035_000
    np.testing.assert_allclose(part.homographies.at(1_020_000), rec.homographies.at(1_020_000))
    assert part.metadata == rec.metadata and part.metadata is not rec.metadata


def test_intervals_with_frames_use_the_release_window():
    """Window k: from the end of exposure k-1 to the end of exposure k, paired with frame k."""
    rec = make_recording(n_frames=5, frame_interval_us=10_000, exposure_us=3_000)
    steps = list(rec.intervals())
    assert [s.index for s in steps] == [1, 2, 3, 4]
    ends = rec.frames.exposure_end_us
    for s in steps:
        assert s.t_start_us == ends[s.index - 1] and s.t_end_us == ends[s.index]
        np.testing.assert_array_equal(s.frame, rec.frames.images[s.index])
        np.testing.assert_array_equal(s.events, rec.events_between(s.t_start_us, s.t_end_us))
        assert np.shares_memory(s.events, rec.events) or len(s.events) == 0
    # consecutive windows tile time without gaps or overlaps
    assert all(a.t_end_us == b.t_start_us for a, b in zip(steps, steps[1:]))
    assert sum(len(s.events) for s in steps) == len(rec.events_between(ends[0], ends[-1]))


def test_intervals_without_frames():
    rec = make_recording(n_frames=0, n_events=3000, frame_interval_us=100_000)
    steps = list(rec.intervals(interval_us=30_000))
    t0 = int(rec.events["t"][0])
    assert steps[0].t_start_us == t0 and all(s.frame is None for s in steps)
    assert all(s.t_end_us - s.t_start_us == 30_000 for s in steps)
    assert sum(len(s.events) for s in steps) == len(rec.events)
    assert steps[-1].t_start_us <= rec.events["t"][-1] < steps[-1].t_end_us
    default = list(rec.intervals())
    assert default[0].t_end_us - default[0].t_start_us == 25_000


def test_intervals_of_fixed_event_count():
    t = np.array([0, 1, 2, 2, 2, 5, 6, 9, 9, 20])  # the 4th event ties with the 3rd and 5th
    rec = Recording(events=make_events(t + 1000, np.zeros(10), np.zeros(10), np.ones(10)), sensor_size=(4, 4))
    steps = list(rec.intervals(events_per_interval=3))
    assert [len(s.events) for s in steps] == [2, 4, 3, 1]  # ties stay in one window; the rest is last
    assert [(s.t_start_us - 1000, s.t_end_us - 1000) for s in steps] == [(0, 2), (2, 6), (6, 20), (20, 21)]
    assert [s.index for s in steps] == [0, 1, 2, 3] and all(s.frame is None for s in steps)


def test_windows_of_events_cut_at_the_longest_window():
    t = np.array([0, 1, 2, 3, 30, 31, 32, 33, 34])
    rec = Recording(events=make_events(t + 1000, np.zeros(9), np.zeros(9), np.ones(9)), sensor_size=(4, 4))
    steps = list(rec.intervals(events_per_interval=2, max_interval_us=10))
    # 2 events, then 10 µs twice where events are slow (the second window empty), then 2 events again
    assert [(s.t_start_us - 1000, s.t_end_us - 1000) for s in steps] == [(0, 2), (2, 12), (12, 22), (22, 32),
                                                                          (32, 34), (34, 35)]
    assert [len(s.events) for s in steps] == [2, 2, 0, 2, 2, 1]
    # a longest window no window reaches changes nothing
    dense = Recording(events=make_events(np.arange(0, 5000, 3), np.zeros(1667), np.zeros(1667), np.ones(1667)),
                      sensor_size=(4, 4))
    for n in (1, 7, 100):
        plain = [(s.t_start_us, s.t_end_us) for s in dense.intervals(events_per_interval=n)]
        assert plain == [(s.t_start_us, s.t_end_us) for s in dense.intervals(events_per_interval=n,
                                                                             max_interval_us=3 * n)]
        assert [(s.t_start_us, s.t_end_us) for s in dense.intervals(events_per_interval=n, max_interval_us=3 * n - 1)
                ] != plain


@pytest.mark.parametrize("options, problem", [(dict(interval_us=10, events_per_interval=5), "not both"),
                                              (dict(interval_us=0), "positive"),
                                              (dict(events_per_interval=-1), "positive"),
                                              (dict(max_interval_us=10), "give that too"),
                                              (dict(events_per_interval=5, max_interval_us=0), "positive")])
def test_interval_options_errors(options, problem):
    rec = make_recording(n_frames=0, n_events=100)
    with pytest.raises(ConfigError, match=problem):
        next(rec.intervals(**options))


def test_event_windows_are_refused_with_frames():
    rec = make_recording(n_frames=3, n_events=100)
    with pytest.raises(ConfigError, match="has frames"):
        next(rec.intervals(events_per_interval=10))


def test_empty_recording():
    rec = Recording(events=make_events([], [], [], []), sensor_size=(10, 10), metadata={"source": "e.h5"})
    with pytest.raises(EmptyWindowError, match="e.h5"):
        rec.t_start_us
    with pytest.raises(EmptyWindowError):
        list(rec.intervals())


def _bad(**kw):
    base = dict(events=make_events([1, 2], [0, 1], [0, 1], [1, 0]), sensor_size=(4, 4),
                metadata={"source": "cam.aedat4"})
    base.update(kw)
    with pytest.raises(InvalidRecordingError) as info:
        Recording(**base)
    assert "cam.aedat4" in str(info.value)
    return str(info.value)


def test_validation_errors():
    assert "not sorted" in _bad(events=make_events([2, 1], [0, 0], [0, 0], [1, 1]))
    assert "outside the 4x4 sensor" in _bad(events=make_events([1], [4], [0], [1]))
    assert "outside" in _bad(events=make_events([1], [0], [9], [1]))
    ev = make_events([1], [0], [0], [1])
    ev["p"] = 0
    assert "polarities" in _bad(events=ev)
    assert "dtype" in _bad(events=np.zeros(2, dtype=[("t", "<i8")]))
    assert "sensor size" in _bad(sensor_size=(0, 4))
    assert "frames have shape" in _bad(frames=Frames(np.zeros((2, 3, 4), np.uint8), [0, 10], [5, 15]))
    assert "ends before it starts" in _bad(frames=Frames(np.zeros((1, 4, 4), np.uint8), [10], [5]))
    assert "strictly increasing" in _bad(frames=Frames(np.zeros((2, 4, 4), np.uint8), [0, 0], [5, 5]))
    assert "counts differ" in _bad(frames=Frames(np.zeros((2, 4, 4), np.uint8), [0], [5]))
    imu = np.zeros(2, IMU_DTYPE)
    imu["t"] = [5, 1]
    assert "IMU" in _bad(imu=imu)


def _clock(n=4000, step_us=25):
    """``n`` events 25 µs apart, x = index (mod 4096), so that each event can be told apart."""
    idx = np.arange(n)
    return make_events(1_000_000 + idx * step_us, idx % 4096, idx // 4096, np.where(idx % 3, 1, -1))


def test_frames_in_order_sorts_and_drops_repeated_frames(recwarn):
    images = np.arange(6, dtype=np.uint8)[:, None, None] * np.ones((1, 3, 4), np.uint8)
    ends = np.array([100, 200, 200, 400, 300, 500])  # frame 2 repeats frame 1's time, 4 comes late
    frames = Frames(images, ends - 10, ends)
    with pytest.warns(RepairedDataWarning, match=r"^cam.bag: frame times went back at 1 place\(s\) and were sorted; 1 "
                                                 r"frame\(s\) ending at the same µs as an earlier one were dropped$"):
        out, repair = frames_in_order(frames, "cam.bag")
    assert repair == {"time_breaks": 1, "dropped": 1}
    np.testing.assert_array_equal(out.exposure_end_us, [100, 200, 300, 400, 500])
    np.testing.assert_array_equal(out.exposure_start_us, [90, 190, 290, 390, 490])
    np.testing.assert_array_equal(out.images[:, 0, 0], [0, 1, 4, 3, 5])  # the first of the two at 200 µs kept
    recwarn.clear()
    ordered = out.take(slice(None))
    again, repair = frames_in_order(ordered, "cam.bag")
    assert again is ordered and repair == {} and not recwarn.list


def test_time_ordered_leaves_sorted_events_alone(recwarn):
    ev = _clock()
    out, repair = time_ordered(ev, "cam.aedat4", 1_010_000, 1_020_000)
    assert repair == {} and not recwarn.list
    assert np.shares_memory(out, ev) and out["t"].min() >= 1_010_000 and out["t"].max() < 1_020_000


def test_time_ordered_sorts_late_packets_and_drops_clock_glitches():
    ev = _clock()
    shuffled = np.concatenate([ev[:1000], ev[1400:2000], ev[1000:1400], ev[2000:]])  # a packet 10 ms late
    shuffled["t"][2500] -= 900_000  # one event's clock jumped back (rpg_dvs_ros#57)
    shuffled["t"][3000] += 700_000  # one jumped forward
    with pytest.warns(RepairedDataWarning, match=r"cam\.aedat4: event times went back at 1 place\(s\) .*; 2 event\(s\) more"):
        out, repair = time_ordered(shuffled, "cam.aedat4")
    assert repair == {"time_breaks": 1, "dropped": 2, "tolerance_us": REORDER_TOLERANCE_US}
    np.testing.assert_array_equal(out, np.delete(ev, [2500, 3000]))
    with pytest.warns(RepairedDataWarning):
        part, _ = time_ordered(shuffled, "cam.aedat4", 1_024_000, 1_036_000)
    whole = np.delete(ev, [2500, 3000])
    np.testing.assert_array_equal(part, whole[(whole["t"] >= 1_024_000) & (whole["t"] < 1_036_000)])


def test_time_ordered_drops_stale_events_before_the_clock_starts():
    ev = _clock(10_000)  # up to 0.1 % may be dropped: 10
    stale = ev.copy()
    stale["t"][:5] += 5_000_000  # left in the camera's buffer from the run before
    with pytest.warns(RepairedDataWarning):
        out, repair = time_ordered(stale, "cam.aedat4")
    assert repair["dropped"] == 5
    np.testing.assert_array_equal(out, ev[5:])


def test_time_ordered_refuses_a_clock_reset():
    ev = _clock()
    ev["t"][2000:] -= 40_000  # 40 ms back: as late as a packet can be
    with pytest.warns(RepairedDataWarning):
        assert time_ordered(ev, "cam.aedat4")[1]["dropped"] == 0
    ev = _clock()
    ev["t"][2000:] -= 2_000_000  # a clock reset halfway
    with pytest.raises(InvalidRecordingError, match=r"cam\.aedat4: \d+ events lie more than 50000 µs off .*reset"):
        time_ordered(ev, "cam.aedat4")


def test_widened_range():
    assert widened_range(None, None) == (None, None)
    assert widened_range(100_000, None, 10) == (99_990, None)
    assert widened_range(None, 5, 10) == (None, 15)


def test_homographies_interpolate_and_compose():
    t = np.array([0, 100, 200], np.int64)
    H = np.tile(np.eye(3), (3, 1, 1))
    H[:, 0, 2] = [0.0, 10.0, 20.0]
    hom = Homographies(t, H)
    assert hom.at(50)[0, 2] == pytest.approx(5.0)
    assert hom.at([50, 150]).shape == (2, 3, 3)
    assert hom.between(50, 150)[0, 2] == pytest.approx(10.0)


@pytest.mark.parametrize("pattern", ["RGGB", "BGGR", "GRBG", "GBRG", None])
def test_a_mosaic_of_one_colour_gives_its_grey_level(pattern):
    """Red 180, green 120, blue 72 through each mosaic (its top-left 2x2 block read row by row):
    OpenCV's grey, 0.299 R + 0.587 G + 0.114 B = 132, at every pixel; without a pattern the
    binomial average R / 4 + G / 2 + B / 4 = 123."""
    from fedetr.recording import mosaic_to_grey

    value = {"R": 180, "G": 120, "B": 72}
    block = np.array([[value[c] for c in (pattern or "RGGB")[:2]], [value[c] for c in (pattern or "RGGB")[2:]]])
    mosaic = np.tile(block, (12, 16)).astype(np.uint8)
    grey = mosaic_to_grey(mosaic, pattern)
    assert grey.dtype == np.uint8 and grey.shape == (24, 32)
    np.testing.assert_array_equal(grey[2:-2, 2:-2], 132 if pattern else 123)
    wide = mosaic_to_grey(mosaic.astype(np.uint16) << 8, pattern)
    assert wide.dtype == np.uint16 and abs(int(wide[10, 10]) - (132 if pattern else 123) * 256) < 256
