"""Planar motion: homography convention, sub-frame spacing, interpolation accuracy, scenes."""

from __future__ import annotations

import numpy as np
import pytest

from fedetr.errors import ConfigError
from fedetr.simulate.motion import MotionParams, random_trajectory, render
from fedetr.simulate.scenes import PROCEDURAL, hdr_illumination, image_folder, make_scene, scene_names

SIZE = (80, 64)


def _project(H, pts):
    hom = np.c_[pts, np.ones(len(pts))] @ H.T
    return hom[:, :2] / hom[:, 2:]


def test_homography_maps_reference_pixels_to_rendered_pixels():
    traj = random_trajectory(3, SIZE, 2_000_000, MotionParams(rotation_scale=0.3, translation_scale=0.3))
    texture = np.zeros(SIZE[::-1], np.float32)
    texture[30, 40] = 1.0  # a bright dot at reference pixel (x=40, y=30)
    for t in (0, 700_000, 1_500_000):
        H = traj.homography([t])[0]
        img = render(texture, H)
        centroid = np.array([(img.sum(0) * np.arange(SIZE[0])).sum(), (img.sum(1) * np.arange(SIZE[1])).sum()])
        expected = _project(H, np.array([[40.0, 30.0]]))[0]
        if np.all((expected > 2) & (expected < np.array(SIZE) - 3)):
            assert np.linalg.norm(centroid / img.sum() - expected) < 0.5


def test_subframes_move_at_most_one_pixel_and_interpolation_is_exact():
    traj = random_trajectory(0, SIZE, 3_000_000)
    times = traj.subframe_times(0, 3_000_000, 1.0, include=[123_457])
    assert times[0] == 0 and times[-1] == 3_000_000 and 123_457 in times and np.all(np.diff(times) > 0)
    ys, xs = np.mgrid[0:SIZE[1]:7, 0:SIZE[0]:7]
    pts = np.c_[xs.ravel(), ys.ravel()].astype(float)
    Hs = traj.homography(times)
    flows = [np.linalg.norm(_project(b, pts) - _project(a, pts), axis=1).max() for a, b in zip(Hs[:-1], Hs[1:])]
    assert max(flows) <= 1.0
    assert np.mean(flows) > 0.2  # not absurdly oversampled
    gt = traj.homographies(times)
    mid = (times[:-1] + times[1:]) // 2
    err = [np.linalg.norm(_project(a, pts) - _project(b, pts), axis=1).max()
           for a, b in zip(gt.at(mid), traj.homography(mid))]
    assert max(err) < 0.1


def test_trajectories_are_seeded_and_pause_freezes_the_pose():
    a = random_trajectory(11, SIZE, 1_000_000, MotionParams(pause_probability=1.0))
    b = random_trajectory(11, SIZE, 1_000_000, MotionParams(pause_probability=1.0))
    c = random_trajectory(12, SIZE, 1_000_000, MotionParams(pause_probability=1.0))
    t = np.linspace(0, 1_000_000, 50)
    assert np.array_equal(a.homography(t), b.homography(t))
    assert not np.allclose(a.homography(t), c.homography(t))
    p0 = a.pause_start * a.key_dt_us
    frozen = a.homography(np.linspace(p0 + 1, p0 + a.pause_length * a.key_dt_us - 1, 5))
    assert 0.25e6 < a.pause_length * a.key_dt_us < 0.35e6
    assert np.allclose(frozen, frozen[0])
    assert not np.allclose(a.homography([p0 - 50_000])[0], frozen[0])
    with pytest.raises(ConfigError):
        a.subframe_times(10, 10)


def test_scenes_are_seeded_and_cover_photos_and_files(tmp_path):
    for name in PROCEDURAL:
        x = make_scene(name, 1, SIZE)
        assert x.shape == SIZE[::-1] and x.dtype == np.float32 and 0 <= x.min() and x.max() <= 1
        assert x.std() > 0.1
        assert np.array_equal(x, make_scene(name, 1, SIZE)) and not np.array_equal(x, make_scene(name, 2, SIZE))
    assert "camera" in scene_names()
    assert make_scene("camera", 0, SIZE).std() > 0.1
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.tile(np.arange(0, 256, 4, dtype=np.uint8), (40, 1)))
    (tmp_path / "notes.txt").write_text("not an image")
    files = image_folder(tmp_path)
    assert files == [tmp_path / "a.png"]
    img = make_scene(files[0], 0, SIZE)
    # a 64x40 ramp centre-cropped to the 80:64 aspect ratio (columns 7..56 of 64), then resized
    assert img[:, 0].mean() == pytest.approx(28 / 255, abs=0.02) and img[:, -1].mean() == pytest.approx(224 / 255, abs=0.03)
    assert np.all(np.diff(img.mean(0)) > 0)
    with pytest.raises(ConfigError, match="unknown scene"):
        make_scene("no-such-scene", 0, SIZE)
    with pytest.raises(ConfigError, match="no image"):
        image_folder(tmp_path / "empty" if (tmp_path / "empty").mkdir() is None else tmp_path)


def test_hdr_illumination_spans_four_decades():
    light = hdr_illumination(SIZE, 0, 4.0)
    assert np.log10(light.max() / light.min()) == pytest.approx(4.0, abs=0.01)
    assert light.max() > 1.0  # a part brighter than white: clipped in frames
