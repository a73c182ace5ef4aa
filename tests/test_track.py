"""Tracker behaviour: identities kept, gaps, crossings, modes, streaming, options."""

import numpy as np
import pytest

from fedetr.errors import ConfigError, FedetrError
from fedetr.track import TRACK_DTYPE, Tracker, Tracks, follow_points, query_points, track_keypoints

STEP = 2509  # µs between heatmap instants (the release's 10 sub-steps of 25.09 ms)


def _kp(x, y, t, score=None):
    kp = np.empty(len(x), [("x", "f8"), ("y", "f8"), ("t", "i8"), ("score", "f4")])
    kp["x"], kp["y"], kp["t"] = x, y, t
    kp["score"] = 1.0 if score is None else score
    return kp


def _moving(n_steps=80, speeds=((100.0, 0.0), (-60.0, 40.0), (0.0, -80.0)), starts=((20, 20), (100, 30), (60, 90))):
    """Points moving at ``speeds`` px/s, one detection per instant each."""
    t = np.arange(n_steps) * STEP
    xs, ys, ts, truth = [], [], [], []
    for i, ((vx, vy), (x0, y0)) in enumerate(zip(speeds, starts)):
        xs.append(x0 + vx * t * 1e-6); ys.append(y0 + vy * t * 1e-6); ts.append(t); truth.append(np.full(len(t), i))
    kp = _kp(np.concatenate(xs), np.concatenate(ys), np.concatenate(ts))
    order = np.argsort(kp["t"], kind="stable")
    return kp[order], np.concatenate(truth)[order]


@pytest.mark.parametrize("mode", ["fedetr", "paper", "release"])
def test_moving_points_keep_one_id_each(mode):
    kp, truth = _moving()
    tracks = track_keypoints(kp, mode)
    assert tracks.n_tracks == 3
    if mode != "release":  # one row per detection, in input order within each instant
        assert len(tracks) == len(kp)
        for i in range(3):
            assert len(np.unique(tracks.rows["id"][truth == i])) == 1


@pytest.mark.parametrize("mode", ["fedetr", "paper"])
def test_gap_longer_than_window_starts_a_new_track(mode):
    tr = Tracker(mode)
    t = np.array([0, STEP, 2 * STEP])
    first = tr.update(np.full(3, 10.0), np.full(3, 10.0), t)
    resumed = tr.update([10.0], [10.0], [2 * STEP + tr.window_us + 1])
    assert len(np.unique(first["id"])) == 1
    assert resumed["id"][0] != first["id"][0]
    # within the window the track continues
    tr2 = Tracker(mode)
    a = tr2.update(np.full(3, 10.0), np.full(3, 10.0), t)
    b = tr2.update([10.0], [10.0], [2 * STEP + tr2.window_us])
    assert b["id"][0] == a["id"][0]


def test_crossing_points_keep_their_identity_with_prediction():
    # two points cross between two instants, 2 px per instant, 0.5 px apart vertically
    n = 40
    k = np.arange(n)
    t = k * STEP
    kp = _kp(np.concatenate([10.0 + 2 * k, 91.0 - 2 * k]), np.concatenate([np.full(n, 50.0), np.full(n, 50.5)]),
             np.concatenate([t, t]))
    order = np.argsort(kp["t"], kind="stable")
    truth = np.repeat([0, 1], n)[order]
    rows = track_keypoints(kp[order], "fedetr").rows
    assert len(np.unique(rows["id"][truth == 0])) == 1
    assert len(np.unique(rows["id"][truth == 1])) == 1
    assert rows["id"][truth == 0][0] != rows["id"][truth == 1][0]
    # without a motion model the nearest neighbour swaps the two at the crossing
    paper = track_keypoints(kp[order], "paper").rows
    assert len(np.unique(paper["id"][truth == 0])) > 1


def test_one_to_one_versus_greedy():
    tr_greedy = Tracker("paper")
    tr_greedy.update([10.0], [10.0], [0])
    g = tr_greedy.update([9.0, 11.5], [10.0, 10.0], [STEP, STEP])
    assert g["id"][0] == g["id"][1]  # both inherit the same id
    tr = Tracker("paper", one_to_one=True)
    tr.update([10.0], [10.0], [0])
    o = tr.update([9.0, 11.5], [10.0, 10.0], [STEP, STEP])
    assert o["id"][0] == 0 and o["id"][1] != 0  # the closest wins, the other starts a track


def test_keep_and_birth_thresholds():
    tr = Tracker("fedetr", keep_score=0.5, birth_score=0.9)
    a = tr.update([10.0, 40.0, 70.0], [10.0, 10.0, 10.0], [0, 0, 0], score=[0.95, 0.6, 0.3])
    assert len(a) == 1  # only the strong one is born
    b = tr.update([10.5, 40.0], [10.0, 10.0], [STEP, STEP], score=[0.6, 0.6])
    assert len(b) == 1 and b["id"][0] == a["id"][0]  # weak detection continues, cannot start
    with pytest.raises(ConfigError):
        Tracker("fedetr", keep_score=0.9, birth_score=0.5)


def test_per_keypoint_birth_scores_and_batches_with_nothing_kept():
    tr = Tracker("fedetr", keep_score=0.5, birth_score=0.95)
    a = tr.update([10.0, 40.0, 70.0], [10.0, 10.0, 10.0], [0, 0, 0], score=[0.9, 0.9, 0.9],
                  birth_score=[0.85, 0.95, 0.9])
    assert a["x"].tolist() == [10.0, 70.0]  # each keypoint against its own birth score
    # a batch whose keypoints all score below keep_score emits nothing and leaves the tracks as they were
    assert len(tr.update([10.0], [10.0], [STEP], score=[0.1])) == 0
    b = tr.update([10.2, 70.1], [10.0, 10.0], [2 * STEP, 2 * STEP], score=[0.6, 0.6])
    assert b["id"].tolist() == a["id"].tolist()
    assert len(tr.update([40.0], [40.0], [3 * STEP], score=[0.9], birth_score=0.9)) == 1  # a scalar for all
    with pytest.raises(FedetrError, match="differ in length"):
        tr.update([1.0, 2.0], [1.0, 2.0], [4 * STEP, 4 * STEP], score=[0.9, 0.9], birth_score=[0.9])
    with pytest.raises(ConfigError, match="no birth score"):
        Tracker("release").update([1.0], [1.0], [0], birth_score=[0.9])


def test_a_window_per_update_bridges_a_longer_gap_for_that_update_only():
    """The default 60 ms memory ends a track after a 70 ms gap; ``window_us=90 ms`` on the update
    after the gap continues it, and a later update without one uses the tracker's memory again."""
    def gap_then(window_us):
        tr = Tracker("fedetr")
        first = tr.update([10.0], [10.0], [0], score=[0.99])
        after = tr.update([10.1], [10.0], [70_000], score=[0.99], window_us=window_us)
        return tr, first["id"][0], after
    tr, first, after = gap_then(None)
    assert len(after) == 1 and after["id"][0] != first  # a new track
    tr, first, after = gap_then(90_000)
    assert after["id"].tolist() == [first]
    assert tr.update([10.2], [10.0], [140_000], score=[0.99])["id"][0] != first  # 70 ms again, default memory
    with pytest.raises(ConfigError, match="window"):
        Tracker("release").update([1.0], [1.0], [0], window_us=10_000)
    with pytest.raises(ConfigError, match="positive"):
        Tracker("fedetr").update([1.0], [1.0], [0], window_us=0)


def test_raw_rows_keep_the_detected_position_and_the_filtered_state():
    """A track at rest, then a detection 0.5 px off: the 8 ms filter emits a row between the two, ``raw``
    emits it where it was detected; either way the track's state is the same, so the next rows agree."""
    def rows(raw):
        tr = Tracker("fedetr")
        for k in range(4):
            tr.update([10.0], [10.0], [k * 2_000], score=[0.99])
        offset = tr.update([10.5, 30.0], [10.0, 30.0], [8_000, 8_000], score=[0.99, 0.99], raw=raw)
        return offset, tr.update([10.5], [10.0], [10_000], score=[0.99])
    (filtered, after), (raw, raw_after) = rows(None), rows([True, False])
    assert 10.0 < filtered["x"][0] < 10.4 and raw["x"][0] == pytest.approx(10.5)
    assert raw["x"][1] == filtered["x"][1] == 30.0  # a new track's first row is its detection either way
    assert raw_after["x"][0] == pytest.approx(after["x"][0]) and raw_after["id"][0] == after["id"][0]
    with pytest.raises(ConfigError, match="raw"):
        Tracker("release").update([1.0], [1.0], [0], raw=[True])
    with pytest.raises(FedetrError, match="differ in length"):
        Tracker("fedetr").update([1.0], [1.0], [0], raw=[True, False])


def test_release_mode_reemits_stale_corners_until_expiry():
    tr = Tracker("release", window_us=10 * STEP)
    tr.update([10.0, 50.0], [10.0, 10.0], [0, 0])
    rows = tr.update([10.5, 80.0], [10.0, 10.0], [STEP, STEP])
    # (10.5) inherits id 0; (80) is unmatched: its nearest stored corner (50) is kept and re-emitted
    assert sorted(rows["id"].tolist()) == [0, 1, 2]
    assert (rows["t"] == STEP).all()
    stale = rows[rows["id"] == 1]
    assert stale["x"][0] == 50.0
    late = tr.update([200.0], [10.0], [12 * STEP])  # everything expired
    assert late["id"].tolist() == [3]
    with pytest.raises(ConfigError):
        Tracker("release", predict=True)


@pytest.mark.parametrize("mode", ["fedetr", "paper", "release"])
def test_streaming_equals_batch(mode):
    kp, _ = _moving()
    whole = track_keypoints(kp, mode).rows
    tr = Tracker(mode)
    pieces = np.split(kp, np.searchsorted(kp["t"], [10 * STEP, 37 * STEP]))  # cut at instant boundaries
    streamed = np.concatenate([tr.update(p["x"], p["y"], p["t"], p["score"]) for p in pieces])
    np.testing.assert_array_equal(streamed, whole)


def test_many_tracks_grow_the_state_and_unknown_mode_fails():
    rng = np.random.default_rng(0)
    n = 2000
    x, y = rng.uniform(0, 1000, n), rng.uniform(0, 1000, n)
    kp = _kp(np.concatenate([x, x + 0.1]), np.concatenate([y, y]), np.repeat([0, STEP], n))
    rows = track_keypoints(kp, "fedetr").rows
    assert rows.dtype == TRACK_DTYPE
    first, second = rows[:n], rows[n:]
    assert (np.sort(first["id"]) == np.sort(second["id"])).mean() > 0.99
    with pytest.raises(ConfigError):
        Tracker("kalman")
    tr = Tracker("paper")
    tr.update([1.0], [1.0], [STEP])
    with pytest.raises(FedetrError, match="before the previous"):
        tr.update([1.0], [1.0], [0])


def test_tracks_container():
    t = Tracks.from_columns([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [30, 10, 20], [1, 0, 1])
    assert t.rows["t"].tolist() == [10, 20, 30]
    ids, life = t.lifetimes_us()
    assert ids.tolist() == [0, 1] and life.tolist() == [0, 10]
    assert t.shifted(5).rows["t"].tolist() == [15, 25, 35]
    per_track = t.by_id()
    assert list(per_track) == [0, 1] and per_track[1]["t"].tolist() == [20, 30]
    assert per_track[1]["x"].tolist() == [3.0, 1.0]
    assert Tracks(t.rows[:0]).by_id() == {}


def test_closest_first_equals_the_sorted_greedy_assignment():
    from fedetr.track import _closest_first

    rng = np.random.default_rng(0)
    for _ in range(100):
        nk, nt, n = int(rng.integers(1, 20)), int(rng.integers(1, 20)), int(rng.integers(0, 60))
        pk, pj = rng.integers(0, nk, n), rng.integers(0, nt, n)
        _, first = np.unique(pk * 1000 + pj, return_index=True)
        keep = np.sort(first)
        pk, pj, pd = pk[keep], pj[keep], rng.integers(0, 4, len(keep)).astype(float)  # many ties
        expect, taken = np.full(nk, -1), np.zeros(nt, bool)
        for q in np.argsort(pd, kind="stable"):
            if expect[pk[q]] < 0 and not taken[pj[q]]:
                expect[pk[q]], taken[pj[q]] = pj[q], True
        np.testing.assert_array_equal(_closest_first(pk, pj, pd, nk, nt), expect)


def test_offline_smoothing_averages_noise_along_each_track_only():
    rng = np.random.default_rng(3)
    t = np.sort(rng.choice(np.arange(0, 400_000, 2500), 120, replace=False))  # irregular sampling
    s = t * 1e-6
    true_x, true_y = 20 + 80 * s - 150 * s ** 2, 40 + 30 * s + 200 * s ** 2  # accelerating, px
    # a second track on the same instants, 50 px away, with other noise: the fits must not mix
    noise = rng.normal(0.0, 0.3, (4, len(t)))
    tracks = Tracks.from_columns(np.r_[true_x + noise[0], true_x + 50 + noise[2]], np.r_[true_y + noise[1], true_y + noise[3]],
                                 np.r_[t, t], np.r_[np.zeros(len(t), int), np.ones(len(t), int)], sensor_size=(200, 100))
    smooth = tracks.smoothed(20_000)
    assert np.array_equal(smooth.rows["t"], tracks.rows["t"]) and np.array_equal(smooth.rows["id"], tracks.rows["id"])
    assert smooth.sensor_size == (200, 100) and smooth.metadata["smoothing"] == {"sigma_us": 20_000.0, "degree": 2}
    for i, dx in ((0, 0.0), (1, 50.0)):
        r, raw = smooth.rows[smooth.rows["id"] == i], tracks.rows[tracks.rows["id"] == i]
        err = lambda rows: np.hypot(rows["x"] - dx - true_x, rows["y"] - true_y).mean()  # noqa: E731
        assert err(r) < 0.5 * err(raw)
    # noise-free: a quadratic path is kept exactly by degree 2, a straight one by degree 1
    exact = Tracks.from_columns(true_x, true_y, t, np.zeros(len(t), int))
    assert np.abs(exact.smoothed(30_000).rows["x"] - true_x).max() < 1e-9
    line = Tracks.from_columns(20 + 80 * s, 40 + 30 * s, t, np.zeros(len(t), int))
    assert np.abs(line.smoothed(30_000, degree=1).rows["y"] - (40 + 30 * s)).max() < 1e-9


def test_offline_smoothing_falls_back_to_what_few_rows_allow():
    # one row: unchanged; two rows: a line through both (degree 2 falls back to 1), or their mean at degree 0
    tracks = Tracks.from_columns([5.0, 10.0, 12.0], [1.0, 2.0, 4.0], [0, 1000, 3000], [7, 8, 8])
    assert np.array_equal(tracks.smoothed(5000).rows["x"], tracks.rows["x"])
    mean = tracks.smoothed(1e9, degree=0).rows
    assert mean["x"][0] == 5.0 and np.allclose(mean["x"][1:], 11.0) and np.allclose(mean["y"][1:], 3.0)
    # rows out of reach (beyond 3 sigma) are not used
    assert np.array_equal(tracks.smoothed(500, degree=0).rows["x"], tracks.rows["x"])
    assert np.array_equal(tracks.smoothed(0).rows, tracks.rows) and len(Tracks(np.empty(0, TRACK_DTYPE)).smoothed(1e4)) == 0
    for bad in ({"sigma_us": -1.0}, {"sigma_us": float("nan")}, {"sigma_us": 1e4, "degree": 3}):
        with pytest.raises(ConfigError, match="smoothing"):
            tracks.smoothed(**bad)


def test_query_points_move_as_the_track_beside_them():
    """A point 1.5 px beside a corner's track takes its motion (its own offset kept), from the row
    nearest its time on; where the track breaks (a missed detection, a new id) the track that
    starts next to its end carries on; a nearer track wins; a point no track passes keeps its row."""
    t = np.arange(0, 200_000, 10_000)
    x, y = 50 + t / 10_000.0, np.full(len(t), 31.0)  # 1 px right per 10 ms
    ids = np.where(t < 100_000, 7, 9)
    seen = t != 100_000
    other = Tracks.from_columns(np.full(len(t), 47.0), y, t, np.full(len(t), 5))  # a still corner 4.7 px away
    tracks = Tracks(np.concatenate([Tracks.from_columns(x[seen], y[seen], t[seen], ids[seen]).rows, other.rows]))
    points = Tracks.from_columns([51.5, 10.0, 51.5], [29.5, 10.0, 29.5], [10_000, 10_000, 150_000], [3, 4, 3])
    np.testing.assert_array_equal(query_points(points)["id"], [3, 4])  # the first row of each id
    got = follow_points(tracks, points)
    three = got.rows[got.rows["id"] == 3]
    np.testing.assert_array_equal(three["t"], t[seen & (t >= 10_000)])
    np.testing.assert_allclose(three["x"] - 51.5, (three["t"] - 10_000) / 10_000.0)  # the corner's motion
    np.testing.assert_allclose(three["y"], 29.5)
    four = got.rows[got.rows["id"] == 4]
    assert len(four) == 1 and four["x"][0] == 10.0
    assert got.metadata["query_points"]["points"] == 2
    tight = follow_points(tracks, points, radius_px=1.0)  # 2.1 px from the corner's track: too far
    assert len(tight) == 2
    unchained = follow_points(tracks, points, chain_radius_px=1.0)  # the re-found corner starts 2 px on
    assert unchained.rows[unchained.rows["id"] == 3]["t"].max() == 90_000
    for bad in ({"radius_px": 0}, {"chain_radius_px": -1.0}, {"window_us": 0}):
        with pytest.raises(ConfigError, match="radius_px > 0"):
            follow_points(tracks, points, **bad)


def test_undistortion_round_trips_and_moves_points_outwards():
    """An EC DAVIS240C calibration (barrel distortion): a corner pixel moves outwards when undistorted,
    the principal point stays; distorting gives the sensor pixels back; tracks keep their times and ids."""
    from fedetr.track import distort_points, undistort_points, undistort_tracks

    K = np.array([[199.09, 0, 132.19], [0, 198.83, 110.71], [0, 0, 1.0]])
    D = np.array([-0.368, 0.151, -0.0003, -0.0008, 0.0])
    x, y = np.array([5.0, 132.19, 230.0]), np.array([5.0, 110.71, 170.0])
    ux, uy = undistort_points(x, y, K, D)
    assert ux[0] < -20 and uy[0] < -20 and ux[2] > 240  # away from the centre
    np.testing.assert_allclose([ux[1], uy[1]], [132.19, 110.71], atol=1e-9)
    np.testing.assert_allclose(distort_points(ux, uy, K, D), [x, y], atol=1e-6)
    tracks = Tracks.from_columns(x, y, [0, 10, 20], [1, 2, 3])
    out = undistort_tracks(tracks, K, D)
    np.testing.assert_allclose(out.rows["x"], ux)
    assert out.rows["id"].tolist() == [1, 2, 3] and "undistorted" in out.metadata
    back = undistort_tracks(out, K, D, inverse=True)
    np.testing.assert_allclose(back.rows["x"], x, atol=1e-6)
    assert "undistorted" not in back.metadata


def test_carry_moves_the_named_tracks_and_ends_the_others():
    """Two tracks at rest: ``live`` names both at their (predicted) positions; ``carry`` moves one 2 px
    in 10 ms, emits its raw row and ends the other; the velocity follows (the next prediction moves on),
    and a keypoint beside the ended track starts a new id."""
    tr = Tracker("fedetr")
    for k in range(3):
        tr.update([10.0, 40.0], [10.0, 40.0], [k * 5_000] * 2, score=[0.99, 0.99])
    ids, x, y = tr.live(10_000)
    assert sorted(ids) == [0, 1] and np.allclose(sorted(x), [10.0, 40.0]) and np.allclose(sorted(y), [10.0, 40.0])
    rows = tr.carry([0], [12.0], [10.0], 20_000)
    assert rows.tolist() == [(12.0, 10.0, 20_000, 0)]
    ids, x, y = tr.live(25_000)
    assert ids.tolist() == [0] and 12.0 < x[0] < 13.0  # moving on at a share of 2 px / 10 ms
    after = tr.update([40.0, x[0]], [40.0, 10.0], [25_000] * 2, score=[0.99, 0.99])
    assert sorted(after["id"].tolist()) == [0, 2]
    assert len(tr.live(25_000 + tr.window_us + 1)[0]) == 0  # past the memory nothing is live


def test_carry_checks_its_input():
    tr = Tracker("fedetr")
    tr.update([10.0], [10.0], [5_000], score=[0.99])
    with pytest.raises(FedetrError, match="at most once"):
        tr.carry([7], [1.0], [1.0], 6_000)
    with pytest.raises(FedetrError, match="at most once"):
        tr.carry([0, 0], [1.0, 1.0], [1.0, 1.0], 6_000)
    with pytest.raises(FedetrError, match="differ in length"):
        tr.carry([0], [1.0, 2.0], [1.0], 6_000)
    with pytest.raises(FedetrError, match="finite"):
        tr.carry([0], [np.nan], [1.0], 6_000)
    with pytest.raises(FedetrError, match="before"):
        tr.carry([0], [1.0], [1.0], 4_000)
    with pytest.raises(ConfigError, match="carry"):
        Tracker("release").live(0)
    with pytest.raises(ConfigError, match="carry"):
        Tracker("release").carry([], [], [], 0)
    assert len(tr.carry([], [], [], 6_000)) == 0 and len(tr.live(6_000)[0]) == 0


def test_carry_takes_a_track_live_at_the_previous_surface_even_if_its_memory_ends_before_the_next():
    """A track last detected 50 ms before the previous surface (memory 60 ms) is live there; carried to a
    surface 25 ms later (75 ms after its detection) it goes on under its id."""
    tr = Tracker("fedetr")
    tr.update([10.0], [10.0], [0], score=[0.99])
    ids, _, _ = tr.live(50_000)
    assert tr.carry(ids, [11.0], [10.0], 75_000)["id"].tolist() == [0]
    assert tr.live(80_000)[0].tolist() == [0]
