"""Overlay pictures, H.264 videos and trajectory plots (fedetr.viz)."""

from __future__ import annotations

import cv2
import imageio_ffmpeg
import numpy as np
import pytest
from conftest import make_recording

from fedetr import viz
from fedetr.errors import FedetrError
from fedetr.recording import make_events
from fedetr.track import Tracks

TRACK_DTYPE = [("x", "<f8"), ("y", "<f8"), ("t", "<i8"), ("id", "<i8")]


def make_tracks(n_ids: int = 4, n_rows: int = 10, t0_us: int = 1_000_000, step_us: int = 5_000) -> np.ndarray:
    """Straight tracks: id k starts at (8 + 10k, 10) and moves +1 px in x and +0.5 px in y per row."""
    rows = np.zeros(n_ids * n_rows, dtype=TRACK_DTYPE)
    k = np.repeat(np.arange(n_ids), n_rows)
    j = np.tile(np.arange(n_rows), n_ids)
    rows["id"], rows["t"] = k, t0_us + j * step_us
    rows["x"], rows["y"] = 8 + 10 * k + j, 10 + 0.5 * j
    return rows


def read_video(path):
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    return meta, frames


def test_video_is_h264_with_every_frame_and_even_size(tmp_path):
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, (37, 51, 3), dtype=np.uint8) for _ in range(7)]
    path = tmp_path / "out.mp4"
    assert viz.write_overlay_video(path, frames, fps=12) == 7
    meta, back = read_video(path)
    assert meta["codec"] == "h264" and meta["pix_fmt"].startswith("yuv420p")
    assert meta["size"] == (52, 38)  # odd sizes padded to even
    assert meta["fps"] == 12
    assert len(back) == 7


def test_video_content_survives_encoding(tmp_path):
    frames = [np.full((40, 60, 3), v, np.uint8) for v in (20, 200, 120)]
    path = tmp_path / "grey.mp4"
    viz.write_overlay_video(path, frames, fps=5, quality=9)
    _, back = read_video(path)
    assert [int(np.median(f)) for f in back] == pytest.approx([20, 200, 120], abs=4)


def test_video_bytes_are_reproducible(tmp_path):
    frames = [viz.render_panel(None, make_events([0], [3], [4], [1]), make_tracks(), sensor_size=(64, 48),
                               t_start_us=1_000_000 + 5_000 * k, t_end_us=1_000_000 + 5_000 * k, title="x")
              for k in range(5)]
    a, b = tmp_path / "a.mp4", tmp_path / "b.mp4"
    viz.write_overlay_video(a, frames)
    viz.write_overlay_video(b, frames)
    assert a.read_bytes() == b.read_bytes()


def test_failed_video_leaves_no_file(tmp_path):
    def frames():
        yield np.zeros((32, 32, 3), np.uint8)
        yield np.zeros((32, 32, 3), np.uint8)
        raise RuntimeError("renderer crashed")

    with pytest.raises(RuntimeError, match="renderer crashed"):
        viz.write_overlay_video(tmp_path / "crash.mp4", frames())
    with pytest.raises(viz.VideoError, match="frame 1 has shape"):
        viz.write_overlay_video(tmp_path / "sizes.mp4", [np.zeros((32, 32, 3), np.uint8), np.zeros((16, 32, 3), np.uint8)])
    with pytest.raises(viz.VideoError, match="no frames"):
        viz.write_overlay_video(tmp_path / "empty.mp4", [])
    assert list(tmp_path.iterdir()) == []


def test_still_is_a_small_png_of_the_picture(tmp_path):
    picture = viz.render_panel(np.full((48, 64), 90, np.uint8), make_events([0], [3], [4], [1]), make_tracks(),
                               sensor_size=(64, 48), t_start_us=1_040_000, t_end_us=1_045_000, title="still")
    path = viz.write_still(tmp_path / "s.png", picture)
    back = cv2.imread(str(path))[:, :, ::-1]
    assert back.shape == picture.shape
    error = np.abs(back.astype(int) - picture)
    assert error.max() <= 24 and error.mean() < 4  # a palette of 128 colours, no dithering
    with pytest.raises(FedetrError, match="RGB"):
        viz.write_still(tmp_path / "bad.png", np.zeros((4, 4)))
    assert [p.name for p in tmp_path.iterdir()] == ["s.png"]


def test_side_by_side_layout():
    a = np.full((10, 4, 3), 50, np.uint8)
    b = np.full((6, 3, 3), 200, np.uint8)
    out = viz.side_by_side([a, b], gap=2)
    assert out.shape == (10, 4 + 2 + 3, 3)
    assert (out[:, :4] == 50).all()
    assert (out[:, 4:6] == 0).all()  # the gap
    assert (out[:6, 6:] == 200).all() and (out[6:, 6:] == 0).all()  # shorter panel padded below
    with pytest.raises(FedetrError):
        viz.side_by_side([])


def test_event_image_colours_net_polarity():
    events = make_events([0, 1, 2, 3, 4], [1, 2, 3, 3, 5], [1, 1, 1, 1, 0], [1, -1, 1, -1, 1])
    bg = np.full((3, 6, 3), 77, np.uint8)
    img = viz.event_image(events, (6, 3), bg)
    assert tuple(img[1, 1]) == viz.ON_COLOUR
    assert tuple(img[1, 2]) == viz.OFF_COLOUR
    assert tuple(img[1, 3]) == (77, 77, 77)  # +1 and -1 cancel
    assert tuple(img[0, 5]) == viz.ON_COLOUR
    assert (bg == 77).all()  # the background is not modified


def test_voxel_image_signs():
    voxel = np.zeros((3, 2, 2), np.float32)
    voxel[0, 0, 0] = 2.0
    voxel[2, 1, 1] = -2.0
    voxel[1, 0, 1] = 0.5
    img = viz.voxel_image(voxel)
    assert tuple(img[0, 0]) == viz.ON_COLOUR and tuple(img[1, 1]) == viz.OFF_COLOUR
    assert (img[1, 0] == 0).all()
    assert 0 < img[0, 1, 0] < viz.ON_COLOUR[0]  # weaker activity, dimmer
    with pytest.raises(FedetrError, match="bins, height, width"):
        viz.voxel_image(np.zeros((2, 2)))


def test_id_colours_are_fixed_and_distinct():
    c = viz.id_colours(np.arange(8))
    assert c.shape == (8, 3) and c.dtype == np.uint8
    assert np.array_equal(c, viz.id_colours(np.arange(8)))
    assert len({tuple(x) for x in c.tolist()}) == 8
    assert np.abs(c[1:].astype(int) - c[:-1]).sum(axis=1).min() > 60
    assert viz.id_colours([]).shape == (0, 3)


def test_empty_tracks_draw_and_plot(tmp_path):
    empty = np.zeros(0, dtype=TRACK_DTYPE)
    panel = viz.render_panel(None, make_events([], [], [], []), empty, sensor_size=(16, 8), title="none")
    assert (panel[viz.TITLE_BAR_PX:] == viz.NO_FRAME_GREY).all()
    viz.plot_trajectories(viz.TrajectoryScene("x", {"A": empty}, (16, 8)), tmp_path / "e.png")
    assert (tmp_path / "e.png").stat().st_size > 0


def test_panel_draws_only_tracks_alive_in_the_interval():
    tracks = make_tracks(n_ids=2, n_rows=10)
    tracks = tracks[~((tracks["id"] == 1) & (tracks["t"] > 1_020_000))]  # id 1 ends at row 4
    t_end = 1_000_000 + 9 * 5_000
    panel = viz.render_panel(np.zeros((48, 64), np.uint8), make_events([], [], [], []), tracks,
                             sensor_size=(64, 48), t_start_us=t_end - 5_000, t_end_us=t_end, tail_us=3 * 5_000)
    image = panel[viz.TITLE_BAR_PX:]
    assert image.shape == (48, 64, 3)
    c0, c1 = viz.id_colours([0, 1]).tolist()
    assert tuple(image[round(10 + 4.5), 8 + 9]) == tuple(c0)  # id 0's keypoint at its last row
    assert (image[:, 21:] == 0).all()  # id 1 (x 18..22) died before the interval: nothing drawn for it
    tail = image[10:16, 8:18]
    assert (tail == c0).all(axis=2).sum() > 4  # the tail joins the positions of the last 15 ms (4 rows)
    assert (image[:, :10] == 0).all()  # ... not the older ones


def test_panel_scale_and_event_only():
    panel = viz.render_panel(None, make_events([0], [5], [7], [-1]), None, sensor_size=(20, 10), scale=3)
    assert panel.shape == ((viz.TITLE_BAR_PX + 10) * 3, 60, 3)
    image = panel[viz.TITLE_BAR_PX * 3:]
    assert (image[21:24, 15:18] == viz.OFF_COLOUR).all()
    assert tuple(image[0, 0]) == (viz.NO_FRAME_GREY,) * 3
    with pytest.raises(FedetrError, match="scale"):
        viz.render_panel(None, make_events([], [], [], []), sensor_size=(4, 4), scale=0)


def test_overlay_frames_one_picture_per_step_with_a_panel_per_method():
    rec = make_recording(n_frames=5, n_events=2000)
    tracks = make_tracks(t0_us=rec.t_start_us)
    methods = {"A": Tracks(tracks, rec.sensor_size), "B": tracks[tracks["id"] < 2]}  # Tracks or plain rows
    pictures = list(viz.overlay_frames(rec, methods, scale=2, label="Dark"))
    assert len(pictures) == len(rec.frames) - 1
    assert {p.shape for p in pictures} == {((viz.TITLE_BAR_PX + 48) * 2, 2 * 64 * 2 + 4, 3)}


def test_track_rows_needs_the_four_fields():
    rows = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("t", "i8")])
    with pytest.raises(FedetrError, match="missing"):
        viz.track_rows(rows)
    sorted_rows = viz.track_rows(make_tracks()[::-1])
    assert np.all(np.diff(sorted_rows["id"]) >= 0)
    assert np.all(np.diff(sorted_rows["t"])[np.diff(sorted_rows["id"]) == 0] > 0)


def test_ground_truth_path_follows_the_homographies():
    rec = make_recording()
    hom = rec.homographies
    t = np.array([hom.t_us[0], hom.t_us[5], hom.t_us[-1]])
    path = viz.ground_truth_path(np.array([10.0, 20.0]), int(t[0]), t, hom)
    assert path[0] == pytest.approx([10.0, 20.0])
    expected = hom.between(t[0], t[-1]) @ np.array([10.0, 20.0, 1.0])
    assert path[-1] == pytest.approx(expected[:2] / expected[2])


def test_plot_trajectories_png(tmp_path):
    rec = make_recording()
    tracks = make_tracks(t0_us=rec.t_start_us, step_us=4_000)
    scenes = [viz.TrajectoryScene("Dark", {"FE-DeTr": tracks, "KLT": tracks[tracks["id"] == 0]}, rec.sensor_size,
                                  rec.homographies, rec.frames.images[0]),
              viz.TrajectoryScene("Blur", {"FE-DeTr": tracks}, rec.sensor_size)]
    path = viz.plot_trajectories(scenes, tmp_path / "p.png", title="test")
    image = cv2.imread(str(path))
    one = cv2.imread(str(viz.plot_trajectories(scenes[1], tmp_path / "one.png")))
    assert image is not None and one is not None
    assert image.shape[0] > 1.5 * one.shape[0] and image.shape[1] > 1.5 * one.shape[1]  # 2 rows x 2 columns
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.png", "p.png"]
    with pytest.raises(FedetrError):
        viz.plot_trajectories([], tmp_path / "none.png")
    with pytest.raises(FedetrError):
        viz.plot_trajectories(viz.TrajectoryScene("x", {}, (4, 4)), tmp_path / "none.png")


def test_overlay_substeps_split_the_events_and_keep_per_frame_tracks_drawn():
    rec = make_recording(n_frames=4, n_events=4000, n_imu=0)
    ends = rec.frames.exposure_end_us
    rows = np.zeros(len(ends), dtype=[("x", "f4"), ("y", "f4"), ("t", "i8"), ("id", "i8")])
    rows["x"], rows["y"], rows["t"], rows["id"] = 30.0, 20.0, ends, 7  # a frame method: one row per frame
    plain = list(viz.overlay_frames(rec, {"A": rows}))
    pictures = list(viz.overlay_frames(rec, {"A": rows}, substeps=4))
    assert len(pictures) == 4 * len(plain) == 4 * (len(rec.frames) - 1)
    colour = viz.id_colours([7])[0]
    for pic in pictures:  # the track stays drawn between its rows
        assert (pic[viz.TITLE_BAR_PX + 20, 30] == colour).all()
    # each of a step's four pictures shows a quarter of its events: fewer event pixels than the plain one
    no_tracks = list(viz.overlay_frames(rec, {"A": rows[:0]}, substeps=4))
    step = next(iter(rec.intervals()))
    base = viz.render_panel(step.frame, step.events[:0], rows[:0], sensor_size=rec.sensor_size)
    event_pixels = lambda pic: (pic[viz.TITLE_BAR_PX:] != base[viz.TITLE_BAR_PX:]).any(axis=2).sum()
    whole = event_pixels(list(viz.overlay_frames(rec, {"A": rows[:0]}))[0])
    quarters = [event_pixels(p) for p in no_tracks[:4]]
    assert all(0 < q < whole for q in quarters)
    with pytest.raises(FedetrError, match="substeps"):
        next(viz.overlay_frames(rec, {"A": rows}, substeps=0))
