"""Detector: interval streaming, channel time stamps, NMS modes, sub-pixel refinement, ablations."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from conftest import SHARED, make_recording
from fedetr.detect import (Detector, channel_times, corner_isotropy, local_maxima, nms_mask, refine_on_frame,
                           refine_subpixel, threshold_calibration)
from fedetr.errors import FedetrError
from fedetr.events import event_image, voxel_grid
from fedetr.nn import FeDeTr


class Scripted(FeDeTr):
    """A FeDeTr whose forward records its inputs and returns a fixed logit map (no network run)."""

    def __init__(self, logits):
        super().__init__()
        self.logits, self.calls, self.resets = logits, [], 0

    def forward(self, frame, voxel):
        self.calls.append((frame.clone(), voxel.clone()))
        return self.logits[None]

    def reset_state(self, mask=None):
        self.resets += 1


def _blob(h, w, peaks, sigma=1.5, n=10):
    """Logits [n, H, W]: Gaussian bumps of height 12 at (y, x) peaks on a -10 floor, same on every channel."""
    yy, xx = np.mgrid[0:h, 0:w]
    out = np.full((h, w), -10.0)
    for y, x, amp in peaks:
        out = np.maximum(out, -10 + amp * np.exp(-((yy - y) ** 2 + (xx - x) ** 2) / (2 * sigma ** 2)))
    return torch.from_numpy(np.repeat(out[None], n, 0).astype(np.float32))


def test_channel_times():
    np.testing.assert_array_equal(channel_times(1000, 11_000, 10), np.arange(2000, 11_001, 1000))
    t = channel_times(0, 25_091, 10)
    assert t[-1] == 25_091 and t[0] == 25_091 - round(9 * 2509.1) and np.all(np.diff(t) > 0)


def test_block_nms_reproduces_the_release_masks():
    ref = np.load(SHARED / "reference" / "official_io_120x160.npz")
    mask = nms_mask(torch.from_numpy(ref["logits"]), 0.95, "block", 9).numpy()
    assert (mask == ref["keypoint_mask"].astype(bool)).mean() >= 0.999
    assert not mask[..., 117:, :].any() and not mask[..., :, 153:].any()  # past the last whole 9x9 tile


def test_local_nms_keeps_true_maxima_only():
    logits = _blob(40, 50, [(10, 10, 20), (10, 14, 18), (30, 40, 20), (30, 20, 12.5)], n=1)[0]
    # (10, 14) is 4 px from a higher peak: suppressed; (30, 20) peaks at heat sigmoid(2.5) < 0.95.
    ys, xs = torch.nonzero(nms_mask(logits, 0.95, "local", 9), as_tuple=True)
    assert sorted(zip(ys.tolist(), xs.tolist())) == [(10, 10), (30, 40)]
    ys, xs = torch.nonzero(nms_mask(logits, 0.95, "local", 3), as_tuple=True)
    assert (10, 14) in set(zip(ys.tolist(), xs.tolist()))


@pytest.mark.parametrize("limit", [-10.0, 0.0, 2.0, 3.5, 100.0], ids=["all", "half", "sparse", "few", "none"])
@pytest.mark.parametrize("size", [3, 9])
def test_local_maxima_equal_a_stride_one_max_pool(limit, size):
    g = torch.Generator().manual_seed(size)
    x = torch.randn(4, 1, 37, 53, generator=g)
    x[1] = torch.round(x[1] * 2) / 2  # plateaus: every tie with the window's maximum is kept
    x[2, 0, :, :5] = 5.0  # a border strip of equal maxima
    expected = (x == torch.nn.functional.max_pool2d(x, size, stride=1, padding=size // 2)) & (x > limit)
    assert torch.equal(local_maxima(x, size, limit), expected)


def test_parabola_refinement_finds_the_vertex():
    yy, xx = np.mgrid[0:30, 0:30]
    logits = torch.from_numpy((8 - ((yy - 12.3) ** 2 + (xx - 17.6) ** 2) / 4).astype(np.float32))
    dy, dx = refine_subpixel(logits, torch.tensor([12]), torch.tensor([18]), "parabola")
    assert abs(12 + dy.item() - 12.3) < 1e-3 and abs(18 + dx.item() - 17.6) < 1e-3
    dy, dx = refine_subpixel(logits, torch.tensor([0]), torch.tensor([18]), "parabola")  # border row: no y
    assert dy.item() == 0


def test_centroid_refinement_is_the_heat_centroid():
    # heat splatted bilinearly around (12.3, 17.6): its centroid is exactly that point
    heat = np.full((30, 30), 1e-12)
    for (y, x), w in {(12, 17): 0.7 * 0.4, (12, 18): 0.7 * 0.6, (13, 17): 0.3 * 0.4, (13, 18): 0.3 * 0.6}.items():
        heat[y, x] = w
    logits = torch.from_numpy(np.log(heat / (1 - heat)))
    dy, dx = refine_subpixel(logits, torch.tensor([12]), torch.tensor([18]))
    assert abs(12 + dy.item() - 12.3) < 1e-6 and abs(18 + dx.item() - 17.6) < 1e-6
    # a peak in the corner: the window reaches outside the image, which counts as zero heat
    heat = np.full((30, 30), 1e-12)
    heat[0, 0], heat[0, 1] = 0.5, 0.25
    dy, dx = refine_subpixel(torch.from_numpy(np.log(heat / (1 - heat))), torch.tensor([0]), torch.tensor([0]))
    assert abs(dy.item()) < 1e-6 and abs(dx.item() - 1 / 3) < 1e-6
    with pytest.raises(FedetrError, match="sub-pixel mode"):
        refine_subpixel(logits, torch.tensor([12]), torch.tensor([18]), "gaussian")


def test_detector_streams_keypoints_in_time_order():
    rec = make_recording(4000, width=50, height=40, n_frames=4, frame_interval_us=10_000)
    model = Scripted(_blob(40, 50, [(10.4, 20.2, 20), (30, 40, 20)]))
    kps = list(Detector(model, subpixel="centroid").detect(rec))
    assert model.resets == 1 and len(model.calls) == 3 and len(kps) == 30
    times = [k.time_us for k in kps]
    assert np.all(np.diff(times) > 0) and times[9] == rec.frames.exposure_end_us[1]
    for k in kps:
        assert len(k) == 2 and k.x.dtype == np.float32 and k.t.dtype == np.int64
        assert np.all(k.t == k.time_us) and np.all(k.score > 0.95)
        np.testing.assert_allclose(sorted(k.y), [10.4, 30], atol=0.05)
    assert [k.interval for k in kps[::10]] == [1, 2, 3]
    assert set(kps[0].channel) == {0} and set(kps[9].channel) == {9}
    # Inputs: frame k / 255 and the voxel grid of the events between exposure ends, released convention.
    frame, voxel = model.calls[0]
    np.testing.assert_array_equal(frame[0, 0].numpy(), rec.frames.images[1] / np.float32(255))
    t0, t1 = rec.frames.exposure_end_us[:2]
    expected = voxel_grid(rec.events_between(t0, t1), t0, t1, 10, height=40, width=50, convention="released")
    np.testing.assert_array_equal(voxel[0].numpy(), expected)
    assert voxel.abs().sum() > 0


def test_ablations_and_event_only_recordings():
    rec = make_recording(3000, width=50, height=40, n_frames=3)
    logits = _blob(40, 50, [(20, 20, 20)])
    for ablation, zero_frame, zero_voxel in [("events-only", True, False), ("frames-only", False, True)]:
        model = Scripted(logits)
        list(Detector(model, ablation=ablation).detect(rec))
        frame, voxel = model.calls[0]
        assert (frame.abs().sum() == 0) == zero_frame and (voxel.abs().sum() == 0) == zero_voxel
    model = Scripted(logits)
    list(Detector(model, ablation="event-image").detect(rec))
    frame, voxel = model.calls[0]
    np.testing.assert_array_equal(frame[0, 0].numpy(), event_image(voxel[0].numpy()))
    assert frame.max() == 1.0


def test_blank_frames_are_replaced_by_the_event_image():
    """A frame clipped white all over carries nothing: the default pipeline feeds the event image
    instead (as for recordings without frames); a textured frame, the ablations and
    ``blank_frame_std=None`` keep the frame."""
    rec = make_recording(3000, width=50, height=40, n_frames=4)
    rec.frames.images[2] = 255  # the second interval's frame
    rec.frames.images[3] = 254 + (np.arange(50) % 2)  # std 0.5 DN: blank too
    logits = _blob(40, 50, [(20, 20, 20)])
    model = Scripted(logits)
    list(Detector(model).detect(rec))
    assert len(model.calls) == 3
    frame, voxel = model.calls[0]
    np.testing.assert_allclose(frame[0, 0].numpy(), rec.frames.images[1] / 255.0, rtol=1e-6)
    for frame, voxel in model.calls[1:]:
        np.testing.assert_array_equal(frame[0, 0].numpy(), event_image(voxel[0].numpy()))
    for options in ({"blank_frame_std": None}, {"ablation": "frames-only"}):
        model = Scripted(logits)
        list(Detector(model, **options).detect(rec))
        np.testing.assert_array_equal(model.calls[1][0][0, 0].numpy(), np.ones((40, 50), np.float32))
    assert Detector(Scripted(logits), blank_frame_std=0.4).is_blank(rec.frames.images[3]) is False


def test_recordings_without_frames_get_event_images_and_event_count_windows():
    events_only = make_recording(3000, width=50, height=40, n_frames=0, frame_interval_us=50_000)
    model = Scripted(_blob(40, 50, [(20, 20, 20)]))
    kps = list(Detector(model, interval_us=10_000).detect(events_only))
    assert len(model.calls) == 5 and len(kps) == 50
    assert kps[9].time_us == events_only.events["t"][0] + 10_000
    for frame, voxel in model.calls:
        np.testing.assert_array_equal(frame[0, 0].numpy(), event_image(voxel[0].numpy()))
    detector = Detector(Scripted(_blob(40, 50, [])))
    # 0.5 x 50 x 40 events, at most 200 ms
    assert detector.event_windows(events_only) == {"events_per_interval": 1000, "max_interval_us": 200_000}
    steps = list(detector.heatmaps(events_only))
    assert len(steps) == 3  # 3000 events in windows of 1000
    with_frames = make_recording(300, width=50, height=40, n_frames=3)
    assert detector.event_windows(with_frames) == {"interval_us": None, "events_per_interval": None}
    model = Scripted(_blob(40, 50, []))
    list(Detector(model, ablation="events-only").detect(events_only))  # the ablation keeps zero frames
    assert all(f.abs().sum() == 0 for f, _ in model.calls)


def test_keypoints_on_isolated_events_of_an_event_image_are_dropped():
    """Where the network gets the event image, a keypoint needs ``min_event_pixels`` (5 for our weights) pixels
    with events in its 5x5 window: of two peaks, the one on an L of events stays, the one on a lone
    event goes; ``min_event_pixels=0`` keeps both, and so does a frame the network saw."""
    from conftest import make_events

    t0 = 1_000_000
    xs = np.r_[np.arange(20, 31), np.full(10, 20), 40]  # an L with its corner at (20, 15), a lone event at (40, 30)
    ys = np.r_[np.full(11, 15), np.arange(16, 26), 30]
    n = len(xs)
    events = make_events(t0 + np.arange(n) * 100, xs, ys, np.ones(n, int))
    rec = replace(make_recording(0, width=50, height=40, n_frames=0), events=events)
    logits = _blob(40, 50, [(15, 20, 20), (30, 40, 20)])

    def kept(recording, **options):
        window = {} if recording.frames is not None else {"interval_us": 10_000}
        detector = Detector(Scripted(logits), hot_pixels=None, **window, **options)
        hms = list(detector.heatmaps(recording))
        last = detector.keypoints(hms[0])[9]
        return sorted(zip(np.rint(last.x).astype(int).tolist(), np.rint(last.y).astype(int).tolist())), hms[0]

    points, hm = kept(rec)
    assert points == [(20, 15)]
    assert hm.event_pixels[15, 20] == 5 and hm.event_pixels[30, 40] == 1  # the L's 3 + 2 pixels within 2 px
    assert kept(rec, min_event_pixels=0)[0] == [(20, 15), (40, 30)]
    assert kept(rec, min_event_pixels=6)[0] == []
    frames = make_recording(10, width=50, height=40, n_frames=2, t0_us=t0 - 10_000).frames  # ending at t0, t0 + 10 ms
    with_frame = replace(rec, frames=frames)
    points, hm = kept(with_frame)
    assert hm.event_pixels is None and points == [(20, 15), (40, 30)]
    for bad in (-1, 26, 2.5, "on"):
        with pytest.raises(FedetrError, match="min_event_pixels"):
            Detector(Scripted(logits), min_event_pixels=bad)


def test_the_released_weights_keep_keypoints_on_isolated_events_by_default():
    """``min_event_pixels="auto"``: 5 for our weights (they fire on lone events), 0 for the release's."""
    assert Detector(None).min_event_pixels == 5
    assert Detector(SHARED / "weights" / "fedetr_official.ckpt").min_event_pixels == 0
    assert Detector(SHARED / "weights" / "fedetr_official.ckpt", min_event_pixels=5).min_event_pixels == 5


def test_hot_pixels_are_dropped_before_the_voxel_grid():
    """``hot_pixels="auto"`` (the default): the network sees the voxel grid of the recording without
    its hot pixels' events; None keeps them; a mask of the sensor's size is used as given."""
    from dataclasses import replace

    from fedetr.recording import make_events

    rec = make_recording(4000, width=50, height=40, n_frames=4, frame_interval_us=10_000)
    t = np.linspace(rec.t_start_us, rec.frames.exposure_end_us[-1] - 1, 300).astype(np.int64)
    hot = make_events(t, np.full(300, 7), np.full(300, 33), np.ones(300))  # 7 kHz at (7, 33)
    both = np.concatenate([rec.events, hot])
    noisy = replace(rec, events=both[np.argsort(both["t"], kind="stable")])
    assert np.argwhere(noisy.hot_pixels()).tolist() == [[33, 7]]

    def voxels(recording, **options):
        model = Scripted(_blob(40, 50, []))
        detector = Detector(model, **options)
        list(detector.heatmaps(recording))
        return [v for _, v in model.calls], detector.hot_pixel_mask

    at_hot = (rec.events["x"] == 7) & (rec.events["y"] == 33)
    clean, none_found = voxels(replace(rec, events=rec.events[~at_hot]))  # what the scene fired elsewhere
    assert len(clean) == 3 and not none_found.any()
    dropped, mask = voxels(noisy)
    assert mask.sum() == 1 and mask[33, 7]
    for a, b in zip(dropped, clean):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    kept, mask = voxels(noisy, hot_pixels=None)
    assert mask is None and all(v[0, :, 33, 7].sum() > 20 for v in kept)
    given = np.zeros((40, 50), bool)
    given[33, 7] = True
    for a, b in zip(voxels(noisy, hot_pixels=given)[0], clean):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    with pytest.raises(FedetrError, match="the hot-pixel mask is 40x50, the sensor 50x40"):
        voxels(noisy, hot_pixels=given.T.copy())


def test_pixels_turning_hot_later_are_dropped_alike_whole_and_piece_by_piece():
    """A pixel that turns hot 3 s into an 8 s recording passes the first 2 s judgement; the
    detector drops its events from 4 s on (after the span [2, 4) s), read whole or in 0.7 s pieces."""
    from dataclasses import replace

    from fedetr.io.stream import RecordingStream
    from fedetr.recording import make_events

    rec = make_recording(40_000, width=50, height=40, n_frames=0, frame_interval_us=8_000_000, t0_us=0)
    t = np.arange(3_000_000, 8_000_000, 1000)
    hot = make_events(t, np.full(len(t), 7), np.full(len(t), 33), np.ones(len(t)))  # 1 kHz from 3 s
    both = np.concatenate([rec.events, hot])
    rec = replace(rec, events=both[np.argsort(both["t"], kind="stable")])
    assert not rec.hot_pixels().any()

    def voxels(recording):
        model = Scripted(_blob(40, 50, []))
        detector = Detector(model, interval_us=250_000)
        steps = [hm.t_us[-1] for hm in detector.heatmaps(recording)]
        return steps, [v[0, :, 33, 7].sum().item() for _, v in model.calls], detector.hot_pixel_mask

    ends, at_hot, mask = voxels(rec)
    stream = RecordingStream(lambda lo, hi: rec.slice(lo, hi), rec.t_start_us, piece_us=700_000)
    assert voxels(stream)[:2] == (ends, at_hot)
    late = np.array(ends) > ends[0] - 250_000 + 4_000_000  # spans from the first step's start
    assert all(v > 200 for v in np.array(at_hot)[~late & (np.array(ends) > 3_250_000)])
    assert not any(np.array(at_hot)[late]) and np.argwhere(mask).tolist() == [[33, 7]]


@pytest.mark.parametrize("options, problem", [(dict(interval_us=5, events_per_interval=5), "not both"),
                                              (dict(events_per_interval=0), "positive")])
def test_event_window_errors(options, problem):
    with pytest.raises(FedetrError, match=problem):
        Detector(Scripted(_blob(8, 8, [])), **options)
    with pytest.raises(FedetrError, match="has frames"):
        list(Detector(Scripted(_blob(40, 50, [])), interval_us=5).heatmaps(make_recording(300, width=50, height=40)))


def test_block_mode_detector_gives_integer_positions():
    rec = make_recording(1000, width=50, height=40, n_frames=2)
    kps = list(Detector(Scripted(_blob(40, 50, [(10.4, 20.2, 20)])), nms="block", subpixel=None).detect(rec))
    assert [(float(k.y[0]), float(k.x[0])) for k in kps] == [(10.0, 20.0)] * 10


def test_detector_runs_the_released_network():
    rec = make_recording(6000, width=64, height=48, n_frames=3)
    detector = Detector(SHARED / "weights" / "fedetr_official.ckpt")
    maps = list(detector.heatmaps(rec))
    assert len(maps) == 2 and maps[0].logits.shape == (10, 48, 64)
    detector.model.reset_state()
    with torch.inference_mode():
        for interval, hm in zip(rec.intervals(), maps):
            frame = torch.from_numpy(interval.frame / np.float32(255))[None, None]
            voxel = torch.from_numpy(voxel_grid(interval.events, interval.t_start_us, interval.t_end_us, 10,
                                                height=48, width=64))[None]
            torch.testing.assert_close(hm.logits, detector.model(frame, voxel)[0])
    assert 0 <= hm.heat.min() and hm.heat.max() <= 1


def test_released_network_on_white_frames_and_the_fallback():
    """Why the fallback exists: on a simulated Overexposure sequence whose frames are clipped white
    all over (gain 16), the released network fires almost nothing; with the event image it fires."""
    from dataclasses import replace

    from fedetr.simulate.sequence import CONDITIONS, simulate_recording

    base = CONDITIONS["overexposure"]
    rec = simulate_recording(replace(base, frames=replace(base.frames, gain=16.0)), "polygons", 0.2, 0, (96, 72))
    assert rec.frames.images.min() == 255
    counts = {}
    for std in (None, 2.0):
        detector = Detector(SHARED / "weights" / "fedetr_official.ckpt", threshold=0.8, blank_frame_std=std)
        counts[std] = sum(len(k) for k in detector.detect(rec))
    assert counts[None] <= 5 and counts[2.0] >= 100, counts


def test_input_scale_resizes_the_inputs_and_maps_keypoints_back():
    rec = make_recording(3000, width=50, height=40, n_frames=2)
    # logits at the 2x network size with a peak at network pixel (20.8 + 0.5, 40.4 + 0.5) - 0.5 ...
    model = Scripted(_blob(80, 100, [(21.3, 40.9, 20)]))
    kps = list(Detector(model, input_scale=2.0).detect(rec))
    frame, voxel = model.calls[0]
    assert frame.shape == (1, 1, 80, 100) and voxel.shape == (1, 10, 80, 100)
    plain = Scripted(_blob(40, 50, [(10, 10, 20)]))
    list(Detector(plain).detect(rec))
    frame1, voxel1 = plain.calls[0]
    torch.testing.assert_close(frame, torch.nn.functional.interpolate(frame1, size=(80, 100), mode="bilinear"))
    torch.testing.assert_close(voxel, voxel1.repeat_interleave(2, dim=2).repeat_interleave(2, dim=3))
    # ... is sensor pixel (10.4, 20.2): (y + 0.5) / 2 - 0.5
    assert len(kps) == 10 and all(len(k) == 1 for k in kps)
    np.testing.assert_allclose([kps[0].y[0], kps[0].x[0]], [10.4, 20.2], atol=0.05)
    # a non-integer scale rounds the network size and maps with the exact per-axis ratio
    model = Scripted(_blob(60, 75, [(29.8, 37, 20)]))
    kps = list(Detector(model, input_scale=1.5).detect(rec))
    assert model.calls[0][0].shape[-2:] == (60, 75)
    np.testing.assert_allclose([kps[0].y[0], kps[0].x[0]], [30.3 * 40 / 60 - 0.5, 37.5 * 50 / 75 - 0.5], atol=0.05)


def _checker_corner(h, w, cx, cy, supersample=16):
    """``[H, W]`` uint8 frame: a checkerboard X-corner (60 / 200 DN) at sub-pixel ``(cx, cy)``, area-sampled."""
    n = supersample
    yy, xx = np.mgrid[0:h * n, 0:w * n]
    xs, ys = (xx + 0.5) / n - 0.5, (yy + 0.5) / n - 0.5  # pixel centres are integers
    fine = np.where((xs < cx) == (ys < cy), 200.0, 60.0)
    return np.rint(fine.reshape(h, n, w, n).mean(axis=(1, 3))).astype(np.uint8)


def test_refine_on_frame_finds_the_corner_and_keeps_far_or_flat_points():
    frame = _checker_corner(40, 50, 20.3, 15.6)
    x, y = refine_on_frame(frame, np.array([21.0, 19.6]), np.array([15.0, 16.4]))
    # within 0.1 px: the gradient estimate's pixel-locking bias on an area-sampled step (0.08 px here)
    np.testing.assert_allclose(x, 20.3, atol=0.1)
    np.testing.assert_allclose(y, 15.6, atol=0.1)
    np.testing.assert_allclose(x[0], x[1], atol=0.01)
    assert x.dtype == y.dtype == np.float32
    # a point farther than max_shift_px from the corner, and a frame without texture: unchanged
    x, y = refine_on_frame(frame, np.array([21.5]), np.array([15.0]), max_shift_px=0.5)
    assert (x[0], y[0]) == (21.5, 15.0)
    x, y = refine_on_frame(np.full((40, 50), 128, np.uint8), np.array([21.0]), np.array([15.0]))
    assert (x[0], y[0]) == (21.0, 15.0)


def test_frame_refinement_shifts_each_instant_by_its_anchor_correction():
    """``"shift"``: the frame-instant peak (channel 9) is 0.7 px from the frame's corner: channel 9
    moves onto it, and channel 0, 2 px behind (the scene moved), keeps its 2 px with the same correction."""
    rec = make_recording(3000, width=50, height=40, n_frames=2)
    rec.frames.images[1] = _checker_corner(40, 50, 20.3, 15.6)
    logits = _blob(40, 50, [(15.0, 21.0, 20)])
    logits[0] = _blob(40, 50, [(15.0, 19.0, 20)], n=1)[0]
    plain = Detector(Scripted(logits)).keypoints(next(Detector(Scripted(logits)).heatmaps(rec)))
    refined = list(Detector(Scripted(logits), frame_refinement="shift").detect(rec))
    np.testing.assert_allclose([plain[9].x[0], plain[9].y[0], plain[0].x[0]], [21.0, 15.0, 19.0], atol=1e-4)
    np.testing.assert_allclose([refined[9].x[0], refined[9].y[0]], [20.3, 15.6], atol=0.1)
    np.testing.assert_allclose([refined[0].x[0] - refined[9].x[0], refined[0].y[0] - refined[9].y[0]],
                               [-2.0, 0.0], atol=1e-4)
    # a network input twice the sensor size: the anchor is found in network pixels, refined in sensor pixels
    big = _blob(80, 100, [(30.5, 42.5, 20)])  # sensor (21.0, 15.0)
    scaled = list(Detector(Scripted(big), input_scale=2.0, frame_refinement="shift").detect(rec))
    np.testing.assert_allclose([scaled[9].x[0], scaled[9].y[0]], [refined[9].x[0], refined[9].y[0]], atol=1e-3)
    # no frame to refine on: a blank frame goes to the network as the event image, and stays unrefined
    rec.frames.images[1] = 255
    for mode in ("shift", "snap"):
        hm = next(Detector(Scripted(logits), frame_refinement=mode).heatmaps(rec))
        assert hm.frame is None
        blank = Detector(Scripted(logits), frame_refinement=mode).keypoints(hm)
        assert (blank[9].x[0], blank[9].y[0], blank[0].x[0]) == (plain[9].x[0], plain[9].y[0], plain[0].x[0])


def test_frame_refinement_snaps_each_instant_to_the_frame_corner():
    """``"snap"`` (also ``True``): channel 9, 0.7 px from the frame's corner, and channel 0, 1.4 px from it,
    both move onto the corner; a keypoint farther than ``frame_max_shift_px`` stays where it is."""
    rec = make_recording(3000, width=50, height=40, n_frames=2)
    rec.frames.images[1] = _checker_corner(40, 50, 20.3, 15.6)
    logits = _blob(40, 50, [(15.0, 21.0, 20)])
    logits[0] = _blob(40, 50, [(15.0, 19.0, 20)], n=1)[0]
    for mode in ("snap", True):
        refined = list(Detector(Scripted(logits), frame_refinement=mode).detect(rec))
        for k in (0, 9):
            np.testing.assert_allclose([refined[k].x[0], refined[k].y[0]], [20.3, 15.6], atol=0.1)
            assert refined[k].on_frame_corner.tolist() == [True]
    near = list(Detector(Scripted(logits), frame_refinement="snap", frame_max_shift_px=1.0).detect(rec))
    np.testing.assert_allclose([near[9].x[0], near[9].y[0]], [20.3, 15.6], atol=0.1)
    assert (near[0].x[0], near[0].y[0]) == (19.0, 15.0)
    assert near[9].on_frame_corner.tolist() == [True] and near[0].on_frame_corner.tolist() == [False]
    plain = list(Detector(Scripted(logits)).detect(rec))
    assert not any(k.on_frame_corner.any() for k in plain) and plain[0].on_frame_corner.dtype == bool


def test_snapped_keypoints_move_with_the_frame_corners_within_an_interval(monkeypatch):
    """A corner 2 px further right in each next frame (10 ms apart, 2 ms exposures): from the second
    interval on, every snapped instant is carried from the frame's mid-exposure to its own time at
    0.2 px/ms; the first interval has no earlier frame, and a corner farther than
    FRAME_MOTION_RADIUS_PX from the previous frame's is not carried."""
    from fedetr import detect

    rec = make_recording(3000, width=50, height=40, n_frames=3)
    rec.frames.images[1] = _checker_corner(40, 50, 20.3, 15.6)
    rec.frames.images[2] = _checker_corner(40, 50, 22.3, 15.6)
    logits = _blob(40, 50, [(15.0, 21.0, 20)])
    detector = Detector(Scripted(logits), frame_refinement="snap")
    first, second = [detector.keypoints(hm) for hm in detector.heatmaps(rec)]
    assert first[0].x[0] == first[9].x[0] and abs(first[9].x[0] - 20.3) < 0.1
    # channel k at t_end - (9 - k) ms, the frame at t_end - 1 ms: x = 22.3 + 0.2 * (k - 8)
    np.testing.assert_allclose([second[0].x[0], second[8].x[0], second[9].x[0]], [20.7, 22.3, 22.5], atol=0.1)
    np.testing.assert_allclose(second[0].y[0], second[9].y[0], atol=1e-3)
    hm = list(detector.heatmaps(rec))[1]
    assert hm.frame_time_us == rec.frames.exposure_end_us[2] - 1000
    detector.keypoints(list(detector.heatmaps(rec))[0])
    again = [detector.keypoints(hm)[0].x[0] for _ in range(2)]  # the same heatmaps twice: the same keypoints
    assert again[0] == again[1] == second[0].x[0]
    monkeypatch.setattr(detect, "FRAME_MOTION_RADIUS_PX", 1.5)
    near = Detector(Scripted(logits), frame_refinement="snap")
    near_second = [near.keypoints(hm) for hm in near.heatmaps(rec)][1]
    assert near_second[0].x[0] == near_second[9].x[0]


def test_snapped_corners_filtered_with_the_flow_from_the_previous_frame_jitter_less(monkeypatch):
    """A checkerboard corner 0.7 px further right in each next frame, each frame with noise of 12 DN: the snapped
    corner filtered with the Lucas-Kanade flow from the previous frame (``frame_corner_weight`` 0.25, the default)
    lies nearer the true corner than ``cornerSubPix``'s estimate alone (weight 1), and still moves with it; a flow
    that must agree with the corner to 0 px (``FRAME_FLOW_GATE_PX``) never counts."""
    from fedetr import detect

    n = 12
    rec = make_recording(3000, width=50, height=40, n_frames=n)
    rng = np.random.default_rng(1)
    truth = 18.0 + 0.7 * np.arange(n)
    for k in range(n):
        noisy = _checker_corner(40, 50, truth[k], 15.6) + rng.normal(0, 12, (40, 50))
        rec.frames.images[k] = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    logits = _blob(40, 50, [(15.0, 21.0, 20)])
    rms = {}
    for weight in (1.0, None, "gate 0"):
        if weight == "gate 0":
            monkeypatch.setattr(detect, "FRAME_FLOW_GATE_PX", 0.0)
        options = {"frame_corner_weight": weight} if isinstance(weight, float) else {}
        detector = Detector(Scripted(logits), frame_refinement="snap", frame_max_shift_px=6.0, **options)
        # channel 8 is the frame's time (mid-exposure, 1 ms before the interval's end); interval i ends at frame i + 1
        at_frame = [detector.keypoints(hm)[8] for hm in detector.heatmaps(rec)][1:]
        assert all(len(k) == 1 and k.on_frame_corner.all() for k in at_frame)
        error = np.stack([[k.x[0] for k in at_frame] - truth[2:], [k.y[0] - 15.6 for k in at_frame]], axis=1)
        assert np.abs(error).max() < 0.25
        rms[weight] = np.sqrt((error ** 2).sum(axis=1).mean())
    assert rms[None] < 0.75 * rms[1.0] and rms["gate 0"] == rms[1.0], rms


def test_corner_isotropy_is_high_at_a_corner_and_low_on_an_edge_or_flat_frame():
    corner = corner_isotropy(_checker_corner(40, 50, 20.3, 15.6))
    edge = corner_isotropy(np.where(np.arange(50) < 25, 60, 200).astype(np.uint8)[None].repeat(40, 0))
    assert corner.shape == (40, 50) and corner.dtype == np.float32
    assert corner[16, 20] > 0.9 and edge[20, 25] < 0.01 and corner[5, 5] == 0.0  # flat: no gradient at all


def _quadrant_corner(h, w, cx, cy, smear_px=1):
    """``[H, W]`` uint8 frame: the corner of a bright quadrant (200 DN right of ``cx`` and below ``cy``, 60 DN
    elsewhere), area-sampled, smeared along x by a ``smear_px`` box as by motion blur."""
    import cv2

    n = 16
    yy, xx = np.mgrid[0:h * n, 0:w * n]
    xs, ys = (xx + 0.5) / n - 0.5, (yy + 0.5) / n - 0.5
    fine = np.where((xs > cx) & (ys > cy), 200.0, 60.0)
    return cv2.blur(np.rint(fine.reshape(h, n, w, n).mean(axis=(1, 3))).astype(np.uint8), (smear_px, 1))


def test_snapped_keypoints_on_a_sharp_corner():
    """``on_sharp_corner``: a corner 2 px further right in each next frame (0.2 px/ms) is sharp from the second
    interval on with 2 ms exposures (0.4 px of motion during one), not with 8 ms (1.6 px), not smeared along
    x (its gradients then mostly point one way), not in the first interval (no earlier frame: speed
    unknown), and never without the ``"snap"`` refinement; the snap moves it onto the corner in every case."""
    def intervals(exposure_us=2000, smear_px=1, refinement="snap"):
        rec = make_recording(3000, width=50, height=40, n_frames=3, exposure_us=exposure_us)
        rec.frames.images[1] = _quadrant_corner(40, 50, 20.3, 15.6, smear_px)
        rec.frames.images[2] = _quadrant_corner(40, 50, 22.3, 15.6, smear_px)
        detector = Detector(Scripted(_blob(40, 50, [(15.0, 21.0, 20)])), frame_refinement=refinement)
        return [detector.keypoints(hm) for hm in detector.heatmaps(rec)]

    first, second = intervals()
    assert [k.on_sharp_corner.tolist() for k in first + second] == [[False]] * 10 + [[True]] * 10
    for case in (intervals(exposure_us=8000), intervals(smear_px=15), intervals(refinement="shift")):
        assert case[1][9].on_frame_corner.tolist() == [True]
        assert not any(k.on_sharp_corner.any() for k in case[0] + case[1])
    assert first[0].on_sharp_corner.dtype == bool


@pytest.mark.parametrize("kwargs, message", [
    ({"nms": "soft"}, "unknown NMS mode"), ({"ablation": "none"}, "unknown ablation"),
    ({"blank_frame_std": -1.0}, "blank_frame_std"), ({"frame_refinement": "nearest"}, "unknown frame refinement"),
    ({"threshold": 1.5}, "threshold"), ({"nms_size": 4}, "nms_size"), ({"input_scale": 8}, "input_scale"),
    ({"subpixel": True}, "sub-pixel mode"), ({"subpixel_radius": 0}, "subpixel_radius"),
    ({"frame_window_px": 0}, "frame refinement"), ({"frame_max_shift_px": 0.0}, "frame refinement"),
    ({"frame_corner_weight": 0.0}, "frame_corner_weight"), ({"frame_corner_weight": 1.5}, "frame_corner_weight"),
    ({"hot_pixels": "on"}, "hot_pixels"), ({"hot_pixels": np.zeros((4, 4))}, "hot_pixels"),
    ({"max_interval_us": 0}, "max_interval_us"),
])
def test_bad_options(kwargs, message):
    with pytest.raises(FedetrError, match=message):
        Detector(Scripted(torch.zeros(10, 20, 20)), **kwargs)


def test_threshold_calibration_maps_the_pair_onto_the_default_thresholds():
    scale, shift = threshold_calibration(0.3, 0.36)
    heat = torch.sigmoid(scale * torch.logit(torch.tensor([0.3, 0.36, 0.5], dtype=torch.float64)) + shift)
    assert heat[:2].tolist() == pytest.approx([0.8, 0.95], abs=1e-12)
    assert heat[2] > 0.95  # monotonic: what was above birth stays above
    assert threshold_calibration(0.8, 0.95) == pytest.approx((1.0, 0.0), abs=1e-12)
    for keep, birth in ((0.4, 0.3), (0.0, 0.5), (0.5, 1.0)):
        with pytest.raises(FedetrError, match="0 < keep < birth < 1"):
            threshold_calibration(keep, birth)
    with pytest.raises(FedetrError, match="0 < to_keep < to_birth < 1"):
        threshold_calibration(0.3, 0.36, to_keep=0.95, to_birth=0.8)
