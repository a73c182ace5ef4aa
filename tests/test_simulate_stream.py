"""Training stream: shapes, window bookkeeping, ground truth at heatmap instants, determinism."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from fedetr.errors import ConfigError
from fedetr.simulate.esim import EventParams
from fedetr.simulate.stream import StreamConfig, TrainingStream

CFG = StreamConfig(size=(160, 120), raw_frames=(19, 46), frames_per_video=(60, 120))


def test_windows_shapes_bookkeeping_and_ground_truth():
    windows = list(TrainingStream(["checkerboard", "camera"], CFG, seed=3, num_videos=2))
    assert {w.video for w in windows} == {0, 1}
    for w in windows:
        assert w.voxels.shape == (10, 120, 160) and w.voxels.dtype == np.float32
        assert w.frame.shape == (120, 160) and 0 <= w.frame.min() and w.frame.max() <= 1
        assert w.homographies.shape == (10, 3, 3) and np.allclose(w.homographies[:, 2, 2], 1)
        assert w.t_end_us > w.t_start_us and w.heatmap_times_us[-1] == w.t_end_us
        step = (w.t_end_us - w.t_start_us) / 10
        assert np.allclose(np.diff(w.heatmap_times_us), step, atol=1)
    for v in (0, 1):
        vid = [w for w in windows if w.video == v]
        assert [w.first for w in vid] == [True] + [False] * (len(vid) - 1)
        assert vid[0].t_start_us == 0
        assert all(a.t_end_us == b.t_start_us for a, b in zip(vid[:-1], vid[1:]))  # contiguous windows
    assert sum(w.num_events for w in windows) > 1000


def test_voxels_hold_the_window_events_and_homographies_move():
    cfg = replace(CFG, randomize_noise=False, pepper_probability=0.0, gammas=(1.0,),
                  events=EventParams(threshold_on=0.2, threshold_off=0.2))
    w = next(iter(TrainingStream(["polygons"], cfg, seed=1, num_videos=1)))
    assert np.count_nonzero(w.voxels) > 100
    # total |polarity| >= |sum|, and the grid's absolute mass cannot exceed the number of events
    assert abs(w.voxels.sum()) <= np.abs(w.voxels).sum() <= w.num_events + 1e-3
    corners = np.array([[0, 0, 1], [159, 119, 1.0]])
    a = corners @ w.homographies[0].T
    b = corners @ w.homographies[-1].T
    assert np.abs(a[:, :2] / a[:, 2:] - b[:, :2] / b[:, 2:]).max() > 1.0  # the camera moved


def test_stream_is_deterministic_per_seed_and_video():
    a = list(TrainingStream(["blobs", "lines"], CFG, seed=5, num_videos=2))
    b = list(TrainingStream(["blobs", "lines"], CFG, seed=5, num_videos=2))
    c = list(TrainingStream(["blobs", "lines"], CFG, seed=6, num_videos=1))
    assert len(a) == len(b)
    assert all(np.array_equal(x.voxels, y.voxels) and np.array_equal(x.frame, y.frame)
               and np.array_equal(x.homographies, y.homographies) for x, y in zip(a, b))
    assert not np.array_equal(a[0].voxels, c[0].voxels) or a[0].scene != c[0].scene
    second = list(TrainingStream(["blobs", "lines"], CFG, seed=5).video(1))
    assert np.array_equal(second[0].voxels, [w for w in a if w.video == 1][0].voxels)


def test_pepper_noise_and_config_errors():
    cfg = replace(CFG, pepper_probability=1.0, pepper_fraction=0.05, randomize_noise=False,
                  events=EventParams(threshold_on=5.0, threshold_off=5.0, threshold_max=10.0, threshold_sigma=0.0))
    w = next(iter(TrainingStream(["checkerboard"], cfg, seed=0, num_videos=1)))
    assert w.num_events == 0  # thresholds too high for any event: what is left is pepper
    frac = np.count_nonzero(w.voxels) / w.voxels.size
    assert 0.04 < frac < 0.06 and np.abs(w.voxels).max() <= 1
    with pytest.raises(ConfigError):
        StreamConfig(raw_frames=(1,))
    with pytest.raises(ConfigError):
        TrainingStream([], CFG)


def test_event_frame_videos_feed_the_detectors_event_image():
    from fedetr.events import event_image
    plain = list(TrainingStream(["polygons"], CFG, seed=2, num_videos=1))
    swapped = list(TrainingStream(["polygons"], replace(CFG, event_frame_probability=1.0), seed=2, num_videos=1))
    untouched = list(TrainingStream(["polygons"], replace(CFG, event_frame_probability=0.0), seed=2, num_videos=1))
    assert all(np.array_equal(w.frame, event_image(w.voxels)) for w in swapped)
    assert not np.array_equal(swapped[0].frame, plain[0].frame)
    # the draw happens only when the augmentation is on: a stream without it keeps its data
    assert all(np.array_equal(a.frame, b.frame) and np.array_equal(a.voxels, b.voxels)
               for a, b in zip(plain, untouched))
    mixed = [next(iter(TrainingStream(["blobs"], replace(CFG, event_frame_probability=0.5), seed=2).video(v)))
             for v in range(12)]
    swaps = sum(np.array_equal(w.frame, event_image(w.voxels)) for w in mixed)
    assert 0 < swaps < 12
    with pytest.raises(ConfigError, match="event_frame_probability"):
        StreamConfig(event_frame_probability=1.5)


def test_overexposed_videos_clip_their_frames_and_keep_their_events():
    quiet = replace(CFG, pepper_probability=0.0)  # pepper draws come after the gain's: keep the voxels comparable
    plain = list(TrainingStream(["polygons"], quiet, seed=2, num_videos=1))
    over = list(TrainingStream(["polygons"], replace(quiet, overexposure_probability=1.0, overexposure_gain=(8.0, 8.0)),
                               seed=2, num_videos=1))
    unit = list(TrainingStream(["polygons"], replace(quiet, overexposure_probability=1.0, overexposure_gain=(1.0, 1.0)),
                               seed=2, num_videos=1))
    assert len(plain) == len(over) == len(unit)
    for a, b, c in zip(plain, over, unit):
        assert np.array_equal(a.voxels, b.voxels) and np.array_equal(a.homographies, b.homographies)
        assert np.array_equal(a.frame, c.frame)  # gain 1 changes nothing
        assert (b.frame >= a.frame).all() and (b.frame == 1.0).mean() > (a.frame == 1.0).mean() + 0.3
    mixed = [next(iter(TrainingStream(["blobs"], replace(quiet, overexposure_probability=0.5), seed=2).video(v)))
             for v in range(12)]
    reference = [next(iter(TrainingStream(["blobs"], quiet, seed=2).video(v))) for v in range(12)]
    brighter = sum(not np.array_equal(m.frame, r.frame) for m, r in zip(mixed, reference))
    assert 0 < brighter < 12
    for bad in ({"overexposure_probability": -0.1}, {"overexposure_gain": (0.5, 2.0)}, {"overexposure_gain": (4.0, 2.0)}):
        with pytest.raises(ConfigError, match="overexposure"):
            StreamConfig(**bad)


def test_hot_pixel_videos_add_on_events_at_a_few_pixels_only():
    quiet = replace(CFG, pepper_probability=0.0)  # pepper draws come after the hot pixels': keep the voxels comparable
    plain = list(TrainingStream(["polygons"], quiet, seed=2, num_videos=1))
    hot = list(TrainingStream(["polygons"], replace(quiet, hot_pixel_probability=1.0, hot_pixel_fraction=(2e-3, 2e-3),
                                                    hot_pixel_hz=(1000.0, 1000.0)), seed=2, num_videos=1))
    assert len(plain) == len(hot)
    for a, b in zip(plain, hot):
        assert np.array_equal(a.frame, b.frame) and np.array_equal(a.homographies, b.homographies)
        extra = (b.voxels - a.voxels).sum(axis=0)  # each hot pixel's ON events, nothing elsewhere
        changed = np.abs(b.voxels - a.voxels).sum(axis=0) > 0
        assert 15 < changed.sum() < 80 and (extra[changed] > 0).all()  # 2e-3 of 160x120 pixels: 38
        # up to 1 kHz each (the simulator stamps at most one hot event per pixel and sub-frame of 1.3 ms)
        most = changed.sum() * 1000 * (b.t_end_us - b.t_start_us) / 1e6
        assert 0.4 * most < b.num_events - a.num_events <= 1.05 * most
    mixed = [next(iter(TrainingStream(["blobs"], replace(quiet, hot_pixel_probability=0.5), seed=2).video(v)))
             for v in range(12)]
    reference = [next(iter(TrainingStream(["blobs"], quiet, seed=2).video(v))) for v in range(12)]
    with_hot = sum(not np.array_equal(m.voxels, r.voxels) for m, r in zip(mixed, reference))
    assert 0 < with_hot < 12
    for bad in ({"hot_pixel_probability": 2.0}, {"hot_pixel_fraction": (0.0, 1e-3)}, {"hot_pixel_hz": (100.0, 10.0)}):
        with pytest.raises(ConfigError, match="hot pixels"):
            StreamConfig(**bad)
