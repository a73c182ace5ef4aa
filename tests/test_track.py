"""Tracker behaviour: identities kept, gaps, crossings, modes, streaming, options."""

import numpy as np
import pytest

from fedetr.errors import ConfigError, FedetrError
from fedetr.track import TRACK_DTYPE, Tracker, Tracks, track_keypoints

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
