"""Simulated recordings: ground-truth consistency, conditions, determinism, benchmark cache, CLI."""

from __future__ import annotations

import hashlib
from dataclasses import replace

import cv2
import numpy as np
import pytest

from fedetr.cli import main
from fedetr.errors import ConfigError
from fedetr.io import read_recording, write_recording
from fedetr.simulate.benchmark import extreme_corner_specs, load_sequence, sequence_path
from fedetr.simulate.camera import FrameParams
from fedetr.simulate.sequence import CONDITIONS, simulate_recording

SIZE = (96, 72)


def _same_events(a: np.ndarray, b: np.ndarray) -> bool:
    """Field-wise equality (the aligned dtype's padding bytes carry no data)."""
    return len(a) == len(b) and all(np.array_equal(a[k], b[k]) for k in ("t", "x", "y", "p"))


def test_ground_truth_warp_reproduces_later_frames():
    snap = replace(CONDITIONS["normal"], frames=FrameParams(exposure_us=0, quantize=False))
    rec = simulate_recording(snap, "camera", 0.3, seed=4, size=SIZE, noise=False)
    f = rec.frames
    ys, xs = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    pts = np.stack([xs, ys, np.ones_like(xs)], -1).reshape(-1, 3).astype(float)
    checked = 0
    for i, j in [(0, 8), (3, 11), (1, 11)]:
        H = rec.homographies.between(f.exposure_end_us[i], f.exposure_end_us[j])
        warped = cv2.warpPerspective(f.images[i], H, SIZE, flags=cv2.INTER_LINEAR)
        src = pts @ np.linalg.inv(H).T
        src = (src[:, :2] / src[:, 2:]).reshape(SIZE[1], SIZE[0], 2)
        inside = np.all((src > 3) & (src < np.array(SIZE) - 4), axis=-1)
        inside[:3] = inside[-3:] = False
        inside[:, :3] = inside[:, -3:] = False
        moved = np.abs(f.images[i] - f.images[j])[inside].mean()
        err = np.abs(warped - f.images[j])[inside].mean()
        assert inside.sum() > 0.3 * inside.size
        assert err < 2.0 and moved > 5 * err  # in grey levels (0..255)
        checked += 1
    assert checked == 3


def test_conditions_change_frames_not_events_where_they_should():
    normal = simulate_recording("normal", "polygons", 0.2, seed=1, size=SIZE)
    over = simulate_recording("overexposure", "polygons", 0.2, seed=1, size=SIZE)
    # gain only changes frames: the event camera sees log intensity, so its output is identical
    assert _same_events(over.events, normal.events) and len(normal.events) > 1000
    assert (over.frames.images == 255).mean() > 0.5 > 0.01 > (normal.frames.images == 255).mean()

    hdr = simulate_recording("hdr", "polygons", 0.2, seed=1, size=SIZE)
    img = hdr.frames.images[-1]
    assert (img == 255).mean() > 0.05 and (img <= 2).mean() > 0.05
    window = hdr.events_between(int(hdr.frames.exposure_end_us[-2]), int(hdr.frames.exposure_end_us[-1]))
    saturated = img[window["y"], window["x"]] == 255
    dark = img[window["y"], window["x"]] <= 2
    assert saturated.sum() > 50 and dark.sum() > 50  # events keep seeing both ends of the range

    dark_rec = simulate_recording("dark", "polygons", 0.2, seed=1, size=SIZE)
    noise = lambda r: np.abs(np.diff(r.frames.images.astype(float), axis=2)).mean()  # noqa: E731
    assert noise(dark_rec) > 1.5 * noise(normal)

    blur = simulate_recording("blur", "polygons", 0.3, seed=1, size=SIZE)
    assert np.all(np.diff(blur.frames.exposure_end_us) == 100_000) and np.all(blur.frames.exposure_us == 80_000)
    sharp = lambda r: np.abs(np.diff(r.frames.images.astype(float), axis=1)).mean()  # noqa: E731
    assert sharp(blur) < sharp(normal)


def test_recording_covers_all_times_and_is_valid():
    rec = simulate_recording("normal", "checkerboard", 0.25, seed=2, size=SIZE)
    hom, fr = rec.homographies, rec.frames
    assert len(fr) == 10 and np.all(fr.exposure_end_us == 25_000 * np.arange(1, 11))
    assert hom.t_us[0] == 0 and hom.t_us[-1] == 250_000
    assert np.all(np.isin(fr.exposure_start_us, hom.t_us)) and np.all(np.isin(fr.exposure_end_us, hom.t_us))
    assert rec.events["t"].min() >= 0 and rec.events["t"].max() <= 250_000
    assert rec.metadata["condition"] == "normal" and rec.metadata["event_params"]["threshold_on"] == 0.3
    with pytest.raises(ConfigError, match="unknown condition"):
        simulate_recording("foggy", "checkerboard", 0.1, size=SIZE)
    with pytest.raises(ConfigError, match="shorter than one frame"):
        simulate_recording("blur", "checkerboard", 0.05, size=SIZE)


def test_same_seed_same_bytes(tmp_path):
    digests = []
    for name in ("a.h5", "b.h5", "c.h5"):
        rec = simulate_recording("dark", "blobs", 0.1, seed=7 if name != "c.h5" else 8, size=SIZE)
        write_recording(rec, tmp_path / name)
        digests.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    assert digests[0] == digests[1] != digests[2]


def test_benchmark_specs_and_cache(tmp_path, monkeypatch):
    full = extreme_corner_specs()
    assert len(full) == 32 and len({s.filename for s in full}) == 32
    assert {s.condition for s in full} == {"overexposure", "dark", "hdr", "blur"}
    assert all(s.size == (346, 260) and s.duration_s == 10.0 for s in full)
    other = extreme_corner_specs(seeds=(2, 3))  # new sequences of the same conditions and patterns
    assert [(s.condition, s.pattern, s.seed + 2) for s in full] == [(s.condition, s.pattern, s.seed) for s in other]
    assert not {s.filename for s in full} & {s.filename for s in other}
    assert [s.seed for s in extreme_corner_specs(mini=True, seeds=(5,))] == [5] * 4
    monkeypatch.setenv("FEDETR_CACHE", str(tmp_path))
    spec = replace(extreme_corner_specs(mini=True)[0], duration_s=0.1, size=(64, 48))
    path = sequence_path(spec)
    assert path.parent.parent == tmp_path and not path.exists()
    first = load_sequence(spec)
    assert path.exists()
    mtime = path.stat().st_mtime_ns
    again = load_sequence(spec)
    assert path.stat().st_mtime_ns == mtime  # read from the cache, not regenerated
    assert _same_events(again.events, first.events)
    assert np.array_equal(again.homographies.H, first.homographies.H)
    path.write_bytes(b"garbage")  # a foreign file under the cache name is regenerated
    assert _same_events(load_sequence(spec).events, first.events)


def test_cli_writes_a_recording(tmp_path, capsys):
    out = tmp_path / "sim.h5"
    assert main(["simulate", "--condition", "hdr", "--pattern", "lines", "--duration", "0.1", "--seed", "3",
                 "--size", "64x48", "-o", str(out)]) == 0
    rec = read_recording(out)
    assert rec.sensor_size == (64, 48) and len(rec.frames) == 4 and rec.metadata["condition"] == "hdr"
    assert rec.homographies is not None and len(rec.events) > 0
    assert "ground-truth homographies over 0.1 s" in capsys.readouterr().out
    bag = tmp_path / "sim.bag"  # a ROS bag, for ROS tools: the same data, without the ground truth
    assert main(["simulate", "--condition", "hdr", "--pattern", "lines", "--duration", "0.1", "--seed", "3",
                 "--size", "64x48", "-o", str(bag)]) == 0
    assert "no ground truth (only .h5 files hold it)" in capsys.readouterr().out
    np.testing.assert_array_equal(read_recording(bag).events, rec.events)
    assert main(["simulate", "--size", "64", "-o", str(tmp_path / "x.h5")]) == 2
    assert "WIDTHxHEIGHT" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()


def test_cli_writes_ec_style_ground_truth_tracks(tmp_path, capsys):
    """`--gt-tracks`: Shi-Tomasi corners of the frame a quarter of the way in, at every later frame's
    time where the true homography takes them; a bad extension fails before anything is written."""
    from fedetr.io.tracks import read_tracks

    out, gt_path = tmp_path / "sim.h5", tmp_path / "gt.txt"
    assert main(["simulate", "--pattern", "checkerboard", "--duration", "0.4", "--size", "96x72", "-o", str(out),
                 "--gt-tracks", str(gt_path)]) == 0
    rec, gt = read_recording(out), read_tracks(gt_path)
    ends = rec.frames.exposure_end_us
    assert gt.n_tracks >= 5 and f"{gt.n_tracks} ground-truth tracks" in capsys.readouterr().out
    assert set(np.unique(gt.rows["t"]).tolist()) <= set(ends[len(ends) // 4:].tolist())
    first = gt.rows[gt.rows["t"] == ends[len(ends) // 4]]
    later = gt.rows[gt.rows["t"] == ends[-1]]
    for track_id in later["id"]:  # every one where the homography takes its start (3 decimals in the file)
        p, q = first[first["id"] == track_id][0], later[later["id"] == track_id][0]
        h = rec.homographies.between(np.array([ends[len(ends) // 4]]), np.array([ends[-1]]))[0] @ [p["x"], p["y"], 1]
        assert abs(h[0] / h[2] - q["x"]) < 2e-3 and abs(h[1] / h[2] - q["y"]) < 2e-3
    assert main(["simulate", "--duration", "0.1", "-o", str(tmp_path / "y.h5"), "--gt-tracks", "gt.json"]) == 2
    assert "unknown track file extension" in capsys.readouterr().err and not (tmp_path / "y.h5").exists()
