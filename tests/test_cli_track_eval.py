"""`fedetr track`, `fedetr eval` and `fedetr benchmark` end to end."""

import json

import numpy as np
import pytest

from conftest import DATA, SHARED
from fedetr.cli import main
from fedetr.io import write_recording
from fedetr.io.tracks import read_tracks
from test_baselines import planar_recording, superpoint_weights


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory):
    return write_recording(planar_recording(), tmp_path_factory.mktemp("rec") / "planar.h5")


def test_track_then_eval_json(rec_path, tmp_path, capsys):
    out = tmp_path / "t.csv"
    assert main(["track", str(rec_path), "-o", str(out), "--method", "shitomasi-lk"]) == 0
    tracks = read_tracks(out)
    assert tracks.n_tracks > 20
    capsys.readouterr()
    assert main(["eval", "--tracks", str(out), "--recording", str(rec_path), "--interval-us", "25000", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert list(res["rpe_px"]) == ["25000", "50000", "100000", "150000", "200000"]
    assert set(res["rfm"]) == set(res["rpe_px"]) and res["track_time_s"] > 0.1
    assert res["gt"]["per_delta_t"]["100000"]["within_px"]["3"] > 0.9
    assert main(["eval", "--tracks", str(out)]) == 0
    assert "Track Time" in capsys.readouterr().out


def test_track_smooth_ms_smooths_the_tracks_offline(rec_path, tmp_path):
    raw, smooth = tmp_path / "raw.h5", tmp_path / "smooth.h5"
    assert main(["track", str(rec_path), "-o", str(raw), "--method", "shitomasi-lk"]) == 0
    assert main(["track", str(rec_path), "-o", str(smooth), "--method", "shitomasi-lk", "--smooth-ms", "30"]) == 0
    expected, got = read_tracks(raw).smoothed(30_000), read_tracks(smooth)
    assert np.array_equal(got.rows, expected.rows) and not np.array_equal(got.rows, read_tracks(raw).rows)
    assert got.metadata["smoothing"] == {"sigma_us": 30_000.0, "degree": 2}


def test_track_video_and_formats(rec_path, tmp_path, capsys):
    txt = tmp_path / "t.txt"
    assert main(["track", str(rec_path), "-o", str(txt), "--method", "shitomasi-lk", "--video",
                 str(tmp_path / "v.mp4"), "--duration", "0.2"]) == 0
    assert (tmp_path / "v.mp4").stat().st_size > 1000
    assert main(["track", str(rec_path), "-o", str(txt), "--method", "shitomasi-lk", "--video",
                 str(tmp_path / "v3.mp4"), "--duration", "0.2", "--video-substeps", "3"]) == 0
    counts = [int(line.split()[1]) for line in capsys.readouterr().out.splitlines() if ".mp4: " in line]
    assert len(counts) == 2 and counts[0] > 3 and counts[1] == 3 * counts[0]
    t = read_tracks(txt).rows["t"]
    assert t.max() - t.min() <= 200_000


@pytest.mark.parametrize("suffix", [".h5", ".aedat4"])
def test_track_start_and_duration_equal_the_sliced_recording(tmp_path, suffix):
    from fedetr.harness import run_method
    from fedetr.io import read_recording

    path = write_recording(planar_recording(), tmp_path / f"planar{suffix}")
    out = tmp_path / "t.csv"
    assert main(["track", str(path), "-o", str(out), "--method", "shitomasi-lk", "--start", "0.1",
                 "--duration", "0.15"]) == 0
    whole = read_recording(path)
    want = run_method("shitomasi-lk", whole.slice(whole.t_start_us + 100_000, whole.t_start_us + 250_000))
    _assert_csv_holds(out, want, min_tracks=10)


def _assert_csv_holds(path, want, min_tracks):
    """The track CSV at ``path`` holds the rows of ``want`` (and more than ``min_tracks`` tracks)."""
    got = read_tracks(path)
    assert got.n_tracks > min_tracks and len(got) == len(want)
    for col in ("t", "id"):
        np.testing.assert_array_equal(got.rows[col], want.rows[col])
    for col in ("x", "y"):  # the CSV keeps 3 decimals
        np.testing.assert_allclose(got.rows[col], want.rows[col], atol=5e-4)


def test_track_superpoint_with_user_weights(rec_path, tmp_path):
    out = tmp_path / "t.csv"
    weights = superpoint_weights(tmp_path / "superpoint_v1.pth")
    assert main(["track", str(rec_path), "-o", str(out), "--method", "superpoint", "--weights", str(weights),
                 "--duration", "0.08"]) == 0
    tracks = read_tracks(out)
    assert len(tracks) > 0 and len(np.unique(tracks.rows["t"])) >= 2


def test_eval_ec_feature_age(capsys):
    gt = sorted((DATA / "ec_gt_tracks").glob("*.gt.txt"))[:2]
    assert main(["eval", "--tracks", *map(str, gt), "--gt-tracks", *map(str, gt), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["fa"] == pytest.approx(1.0) and res["efa"] == pytest.approx(1.0) and len(res["sequences"]) == 2


@pytest.mark.parametrize("method, window", [("fedetr", []), ("fedetr", ["--window-ms", "20"]), ("shitomasi-lk", []),
                                            ("fedetr-refined", [])])  # its snap carries corners across pieces
def test_track_reads_pieces_and_equals_the_whole_recording(tmp_path, method, window):
    from fedetr.harness import run_method
    from fedetr.io import read_recording
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "polygons", 0.4, seed=1, size=(96, 72))
    if window:  # the same scene without its frames
        rec.frames = None
    path = write_recording(rec, tmp_path / "polygons.h5")
    out = tmp_path / "t.csv"
    assert main(["track", str(path), "-o", str(out), "--method", method, "--start", "0.05", "--duration", "0.3",
                 "--piece", "0.06", *window]) == 0
    whole = read_recording(path)
    options = {"interval_us": 20_000} if window else {}
    want = run_method(method, whole.slice(whole.t_start_us + 50_000, whole.t_start_us + 350_000), **options)
    _assert_csv_holds(out, want, min_tracks=5)


def test_track_thresholds_choose_the_operating_point(tmp_path):
    from fedetr.simulate import simulate_recording

    path = write_recording(simulate_recording("normal", "polygons", 0.3, seed=1, size=(96, 72)), tmp_path / "p.h5")
    rows = {}
    for pair in ("0.8/0.95", "0.5/0.6"):
        out = tmp_path / f"t{len(rows)}.h5"
        extra = [] if pair == "0.8/0.95" else ["--thresholds", pair]  # the default, then a lower pair
        assert main(["track", str(path), "-o", str(out), *extra]) == 0
        tracks = read_tracks(out)
        assert (tracks.metadata["keep_threshold"], tracks.metadata["threshold"]) == tuple(map(float, pair.split("/")))
        rows[pair] = len(tracks)
    assert rows["0.5/0.6"] > rows["0.8/0.95"] > 0


def test_track_video_from_pieces(tmp_path, capsys):
    from fedetr.io.stream import stream_recording
    from fedetr.simulate import simulate_recording
    from fedetr.viz import overlay_frames

    rec = simulate_recording("normal", "polygons", 0.3, seed=1, size=(96, 72))
    path = write_recording(rec, tmp_path / "polygons.h5")
    video = tmp_path / "v.mp4"
    assert main(["track", str(path), "-o", str(tmp_path / "t.csv"), "--piece", "0.05", "--video", str(video),
                 "--video-substeps", "2"]) == 0
    count = [int(line.split()[1]) for line in capsys.readouterr().out.splitlines() if ".mp4: " in line]
    assert count == [2 * (len(rec.frames) - 1)] and video.stat().st_size > 1000
    tracks = read_tracks(tmp_path / "t.csv")
    pieces = list(overlay_frames(stream_recording(path, piece_us=50_000), {"fedetr": tracks}, substeps=2))
    whole = list(overlay_frames(rec, {"fedetr": tracks}, substeps=2))
    assert len(pieces) == len(whole) and all(np.array_equal(a, b) for a, b in zip(pieces, whole))


def test_track_a_real_recording_without_frames(tmp_path, capsys):
    # DVXplorer, events only: windows of 9,600 events (0.125 per pixel), event images for frames
    out = tmp_path / "t.csv"
    argv = ["track", str(DATA / "dvxplorer_events_only.aedat4"), "-o", str(out), "--duration", "0.25",
            "--window-events", "9600", "--weights", str(SHARED / "weights" / "fedetr_official.ckpt")]
    assert main(argv) == 0
    tracks = read_tracks(out)
    printed = capsys.readouterr().out
    assert "tracks" in printed and "(fedetr-refined)" in printed  # the default method
    assert main(argv[:2] + ["-o", str(tmp_path / "plain.csv")] + argv[4:] + ["--method", "fedetr"]) == 0
    plain = read_tracks(tmp_path / "plain.csv")
    assert plain.n_tracks > 20 and len(np.unique(plain.rows["t"])) >= 40  # about 5 windows x 10 heatmaps
    # no frame to refine on: fedetr-refined carries its tracks over event surfaces, one row per window end
    windows = np.unique(tracks.rows["t"])
    assert tracks.n_tracks > 10 and 4 <= len(windows) <= 8 and np.isin(windows, plain.rows["t"]).all()
    assert max(len(rows) for rows in tracks.by_id().values()) >= 3


def test_hot_pixels_of_a_real_recording_give_no_tracks(tmp_path, capsys):
    """The DVXplorer's hot pixels (about 1 kHz each) look like corners to our shipped weights on the
    event image; by default the network does not see their events, and the keypoints left on a lone
    bright pixel of the event image are dropped too (``--min-event-pixels``). Shown on ``fedetr``'s
    tracks (one per keypoint chain); the default ``fedetr-refined`` shares the filters."""
    from fedetr.io import read_recording

    path = DATA / "dvxplorer_events_only.aedat4"
    hot = np.argwhere(read_recording(path).hot_pixels())[:, ::-1]  # (x, y)
    assert len(hot) > 50

    def on_hot_pixels(*extra, method="fedetr"):
        out = tmp_path / "t.h5"  # with the tracks' metadata
        assert main(["track", str(path), "-o", str(out), "--method", method, *extra]) == 0
        rows = read_tracks(out).rows
        ids = np.unique(rows["id"])
        centres = [(rows["x"][rows["id"] == i].mean(), rows["y"][rows["id"] == i].mean()) for i in ids]
        near = sum(np.hypot(*(hot - c).T).min() < 2 for c in centres)
        return near, len(ids)

    near, total = on_hot_pixels("--keep-hot-pixels", "--min-event-pixels", "0")
    assert near > 40 and near > total / 4  # many of the shipped weights' tracks sit on hot pixels
    assert read_tracks(tmp_path / "t.h5").metadata["min_event_pixels"] == 0
    alone, _ = on_hot_pixels("--keep-hot-pixels")
    assert alone < near / 2  # a hot pixel is mostly a lone bright pixel of the event image
    for extra, method in (((), "fedetr"), (("--min-event-pixels", "0"), "fedetr"), ((), "fedetr-refined")):
        near, total = on_hot_pixels(*extra, method=method)
        assert near <= 5 and total > 20  # (81 hot pixels: 1.3 % of the sensor lies within 2 px of one)
        assert read_tracks(tmp_path / "t.h5").metadata["hot_pixels"] == len(hot)


def test_track_offers_every_harness_method():
    from fedetr.cli.track import _METHODS
    from fedetr.harness import METHODS

    assert list(_METHODS) == list(METHODS)


@pytest.mark.parametrize("argv, needle", [
    (["track", "{rec}", "-o", "{tmp}/t.json", "--method", "shitomasi-lk"], "unknown track file extension"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--weights", "x.ckpt"], "--weights"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--keep-hot-pixels"], "--keep-hot-pixels"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "fedetr-release", "--min-event-pixels", "3"],
     "--min-event-pixels is for fedetr's own pipelines"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--min-event-pixels", "30"], "min_event_pixels must be"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--weights", "{tmp}/missing.ckpt"], "no such weights"),
    (["eval", "--tracks", "{tmp}/bad.csv"], "bad.csv"),
    (["eval", "--tracks", "{tmp}/bad.csv", "{tmp}/bad.csv", "--gt-tracks", "{tmp}/bad.csv"], "--gt-tracks"),
    (["benchmark", "--mini", "--methods", "sift", "--out", "{tmp}/b"], "unknown method"),
    (["benchmark", "--mini", "--shard", "2/2", "--out", "{tmp}/b"], "--shard wants K/N"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "superpoint"], "SuperPoint needs the path of your own"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "superpoint", "--weights", "{tmp}/sp.pth"], "no such"),
    (["benchmark", "--mini", "--methods", "superpoint", "--out", "{tmp}/b"], "--superpoint-weights PATH"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--input-scale", "2"], "--input-scale"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--input-scale", "0.1"], "input_scale must lie in"),
    (["benchmark", "--mini", "--superpoint-weights", "{tmp}/sp.pth", "--out", "{tmp}/b"], "--superpoint-weights"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--window-ms", "10"], "has frames"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--window-max-ms", "100"], "has frames"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--window-max-ms", "-1"], "--window-max-ms must be >= 0"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--window-ms", "5", "--window-max-ms", "9"], "already fixes"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--window-max-ms", "9"], "--window-max-ms"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--window-events", "100"], "--window-events"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--window-events", "0"], "must be positive"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--video", "{tmp}/v.mp4", "--video-substeps", "0"], "--video-substeps"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--duration", "-1"], "--duration must be positive"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--smooth-ms", "-5"], "--smooth-ms must be >= 0"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--thresholds", "0.5"], "--thresholds takes KEEP/BIRTH"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--thresholds", "0.9/0.8"], "keep_threshold <= threshold"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--thresholds", "0.5/0.6"], "--thresholds"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--points", "{tmp}/bad.csv"], "bad.csv"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--points", "{tmp}/empty.csv"],
     "empty.csv: the query point file holds no rows"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--points-radius", "8"], "--points-radius needs --points"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--method", "shitomasi-lk", "--points", "{tmp}/pts.csv", "--points-radius",
      "8"], "not shitomasi-lk"),
    (["track", "{rec}", "-o", "{tmp}/t.csv", "--points", "{tmp}/pts.csv", "--points-radius", "0"], "radius_px > 0"),
])
def test_bad_input_is_one_line_exit_2(rec_path, tmp_path, capsys, argv, needle):
    (tmp_path / "bad.csv").write_text("1,2,3\n")
    (tmp_path / "empty.csv").write_text("x,y,t,id\n")
    (tmp_path / "pts.csv").write_text("x,y,t,id\n40,30,5000,0\n")
    argv = [a.format(rec=rec_path, tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err


def test_device_option(monkeypatch, tmp_path, capsys):
    """--device: auto is a GPU only where torch sees one (never for an ONNX graph); a missing GPU or an
    unknown name is one error line; the frame baselines take no device; the network gets the device."""
    import torch

    import fedetr.baselines.fedetr as fedetr_baseline
    from fedetr.cli import parse_device
    from fedetr.errors import ConfigError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)
    assert parse_device("auto") == "cpu" and parse_device("cpu") == "cpu"
    with pytest.raises(ConfigError, match="torch sees 0 CUDA GPU"):
        parse_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert parse_device("auto") == "cuda" and parse_device("cuda:0") == "cuda:0"
    assert parse_device("auto", "net.onnx") == "cpu"  # ONNX Runtime runs on the CPU here
    with pytest.raises(ConfigError, match="torch sees 1 CUDA GPU"):
        parse_device("cuda:1")
    for bad in ("foo", "mps"):
        with pytest.raises(ConfigError, match="--device"):
            parse_device(bad)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    path = write_recording(planar_recording(n_frames=4), tmp_path / "planar.h5")
    assert main(["track", str(path), "-o", str(tmp_path / "t.csv"), "--method", "shitomasi-lk",
                 "--device", "cpu"]) == 2
    assert "--device is for the FE-DeTr methods" in capsys.readouterr().err
    devices, model = [], fedetr_baseline._model
    monkeypatch.setattr(fedetr_baseline, "_model", lambda w, d: devices.append(d) or model(w, d))
    assert main(["track", str(path), "-o", str(tmp_path / "t.csv"), "--device", "cpu"]) == 0
    assert devices == ["cpu"]


def test_query_points_give_the_ec_protocols_feature_age(tmp_path, capsys):
    """`fedetr track --points GT` tracks the ground truth's starting points under their ids (FE-DeTr:
    each follows the track beside it; Shi-Tomasi+LK: flow on the points themselves), and `fedetr
    eval --gt-tracks` scores them: both well above points that stay where they started. Points on
    another clock than the recording's are one clear error."""
    from fedetr.io.tracks import write_tracks
    from fedetr.metrics import ec_feature_age, frame_corner_tracks, still_point_tracks
    from fedetr.simulate import simulate_recording

    rec = simulate_recording("normal", "checkerboard", 0.6, seed=1, size=(160, 120))
    path = write_recording(rec, tmp_path / "sim.h5")

    gt = frame_corner_tracks(rec, first_frame=6, n=15)
    write_tracks(gt, tmp_path / "gt.txt")
    least_fa = ec_feature_age(still_point_tracks(gt), gt)["fa"] + 0.15  # 0.73 + 0.15: the slow scene moves a few px only
    for method in ("fedetr", "shitomasi-lk"):
        pred = tmp_path / f"{method}.txt"
        argv = ["track", str(path), "--points", str(tmp_path / "gt.txt"), "--method", method, "-o", str(pred)]
        assert main(argv) == 0
        got = read_tracks(pred)
        assert set(got.ids.tolist()) == set(gt.ids.tolist())
        capsys.readouterr()
        assert main(["eval", "--tracks", str(pred), "--gt-tracks", str(tmp_path / "gt.txt"), "--json"]) == 0
        res = json.loads(capsys.readouterr().out)
        assert res["fa"] >= max(least_fa, 0.9) and res["efa"] >= 0.85, (method, res)  # (0.99, 1.0; 0.99, 0.93)
    late = gt.shifted(100_000_000)
    write_tracks(late, tmp_path / "late.txt")
    assert main(["track", str(path), "--points", str(tmp_path / "late.txt"), "-o", str(tmp_path / "x.txt")]) == 2
    err = capsys.readouterr().err
    assert "late.txt: " in err and "the query points' time span" in err and not (tmp_path / "x.txt").exists()


def test_undistort_writes_tracks_in_the_undistorted_image(rec_path, tmp_path):
    """`--undistort calib.txt`: the tracks come out as `undistort_points` of the sensor's; query points
    are taken in the undistorted image (Lucas-Kanade gets them distorted to the sensor and its
    tracks undistorted back: each starts exactly at its point); a bad calibration is one error."""
    from fedetr.io.ec import read_ec_calibration
    from fedetr.io.tracks import write_tracks
    from fedetr.track import Tracks, undistort_tracks

    calib = tmp_path / "calib.txt"
    calib.write_text("150.0 151.0 80.5 60.2 -0.3 0.1 0.0005 -0.0004 0.0\n")
    raw, flat = tmp_path / "raw.h5", tmp_path / "flat.h5"
    assert main(["track", str(rec_path), "-o", str(raw), "--method", "shitomasi-lk"]) == 0
    assert main(["track", str(rec_path), "-o", str(flat), "--method", "shitomasi-lk", "--undistort", str(calib)]) == 0
    want = undistort_tracks(read_tracks(raw), *read_ec_calibration(calib))
    np.testing.assert_allclose(read_tracks(flat).rows["x"], want.rows["x"], atol=1e-9)
    pts = undistort_tracks(Tracks(read_tracks(raw).rows[:3]), *read_ec_calibration(calib))  # three first corners
    write_tracks(Tracks.from_columns(pts.rows["x"], pts.rows["y"], pts.rows["t"], [5, 6, 7]), tmp_path / "q.txt")
    out = tmp_path / "q_out.h5"
    assert main(["track", str(rec_path), "-o", str(out), "--method", "shitomasi-lk",
                 "--points", str(tmp_path / "q.txt"), "--undistort", str(calib)]) == 0
    got, given = read_tracks(out), read_tracks(tmp_path / "q.txt")  # (the text file's 3 decimals)
    for pid in [5, 6, 7]:
        mine, point = got.rows[got.rows["id"] == pid], given.rows[given.rows["id"] == pid]
        np.testing.assert_allclose([mine["x"][0], mine["y"][0]], [point["x"][0], point["y"][0]], atol=1e-4)
    calib.write_text("150 151 80\n")
    assert main(["track", str(rec_path), "-o", str(tmp_path / "x.txt"), "--undistort", str(calib)]) == 2
