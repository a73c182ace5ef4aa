"""Metrics: the released δt-homography protocol, ground-truth errors and EC/EDS feature age."""


import numpy as np
import pytest

from conftest import DATA
from fedetr.io.tracks import read_tracks
from fedetr.metrics import (aggregate_feature_age, delta_ts_us, ec_benchmark, ec_feature_age, evaluate_pair,
                            feature_age, gt_metrics, gt_pair_vectors, homography_metrics, release_window_us,
                            track_time_s)
from fedetr.errors import FedetrError
from fedetr.recording import Homographies, Recording, make_events
from fedetr.track import Tracks

STEP = 2509
EC_GT = sorted((DATA / "ec_gt_tracks").glob("*.gt.txt"))


def _homographies(duration_us):
    t = np.arange(0, duration_us + 10_000, 1000)
    s = t * 1e-6
    a = 0.1 * np.sin(s)
    H = np.zeros((len(t), 3, 3))
    H[:, 0, 0] = np.cos(a) * (1 + 0.05 * np.sin(s)); H[:, 0, 1] = -np.sin(a); H[:, 0, 2] = 40 * np.sin(0.7 * s)
    H[:, 1, 0] = np.sin(a); H[:, 1, 1] = np.cos(a); H[:, 1, 2] = 20 * np.cos(0.5 * s)
    H[:, 2, 0] = 1e-5 * np.sin(s); H[:, 2, 2] = 1
    return Homographies(t, H / H[:, 2:3, 2:3])


def _planar_tracks(hom, n=150, duration_us=2_000_000, seed=0, static=False):
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration_us, STEP)
    p0 = rng.uniform(60, 280, (n, 2))
    H = np.repeat(np.eye(3)[None], len(t), 0) if static else hom.at(t)
    q = np.einsum("tij,nj->tni", H, np.c_[p0, np.ones(n)])
    q = q[..., :2] / q[..., 2:]
    return Tracks.from_columns(q[..., 0].ravel(), q[..., 1].ravel(), np.repeat(t, n), np.tile(np.arange(n), len(t)))


@pytest.fixture(scope="module")
def hom():
    return _homographies(2_000_000)


def test_parameters_follow_the_release():
    assert delta_ts_us() == [25091, 50182, 100364, 150546, 200728]
    assert release_window_us(25091) == 2509 and release_window_us(25000) == 10_000


def test_perfect_planar_tracks_hit_the_integer_floor(hom):
    m = homography_metrics(_planar_tracks(hom))
    for d in delta_ts_us():
        assert 0.4 < m.rpe_px[d] < 0.6  # int() truncation floor
        # the only failure allowed is the trailing pair whose second window lies past the file end
        assert m.rfm[d] * m.n_pairs[d] <= 1
    assert not m.degenerate
    exact = homography_metrics(_planar_tracks(hom), integer_coords=False)
    assert max(exact.rpe_px.values()) < 1e-3


def test_static_tracks_give_zero_error_and_are_flagged(hom):
    m = homography_metrics(_planar_tracks(hom, static=True))
    assert max(m.rpe_px.values()) < 1e-9
    assert m.degenerate
    assert m.to_dict()["degenerate"] is True


def test_fewer_than_six_common_ids_fail():
    src = np.random.default_rng(1).uniform(0, 100, (5, 2))
    assert evaluate_pair(src, src + 1) == (0, -1.0)
    n, err = evaluate_pair(np.vstack([src, [[50, 50]]]), np.vstack([src, [[50, 50]]]) + 1)
    assert n == 6 and err < 1e-4
    few = _planar_tracks(_homographies(500_000), n=5, duration_us=500_000)
    m = homography_metrics(few)
    assert all(v == 1.0 for v in m.rfm.values()) and all(np.isnan(v) for v in m.rpe_px.values())
    assert m.to_dict()["rpe_px"]["25091"] is None


def test_track_time_counts_seconds_and_top_ids():
    t = np.arange(0, 1_000_001, 10_000)
    one = Tracks.from_columns(np.zeros(len(t)), np.zeros(len(t)), t, np.zeros(len(t), int))
    assert track_time_s(one) == pytest.approx(1.0)
    # 150 ids: 100 long-lived (many records) and 50 with 2 records spanning 2 s
    long_t = np.repeat(t, 100); long_id = np.tile(np.arange(100), len(t))
    short_t = np.tile([0, 2_000_000], 50); short_id = np.repeat(np.arange(100, 150), 2)
    many = Tracks.from_columns(np.zeros(len(long_t) + 100), np.zeros(len(long_t) + 100),
                               np.concatenate([long_t, short_t]), np.concatenate([long_id, short_id]))
    assert track_time_s(many) == pytest.approx(1.0)  # top 100 by record count, not by duration


def test_metrics_pool_over_sequences(hom):
    a, b = _planar_tracks(hom, seed=1), _planar_tracks(hom, seed=2, duration_us=1_000_000)
    pooled = homography_metrics([a, b])
    ma, mb = homography_metrics(a), homography_metrics(b)
    d = 25091
    assert pooled.n_pairs[d] == ma.n_pairs[d] + mb.n_pairs[d]
    assert min(ma.rpe_px[d], mb.rpe_px[d]) <= pooled.rpe_px[d] <= max(ma.rpe_px[d], mb.rpe_px[d])
    assert pooled.track_time_s == pytest.approx((ma.track_time_s + mb.track_time_s) / 2)


def test_gt_metrics_perfect_versus_static(hom):
    rec = Recording(make_events([0], [0], [0], [1]), (346, 260), homographies=hom)
    perfect = gt_metrics(_planar_tracks(hom, n=40), rec)
    static = gt_metrics(_planar_tracks(hom, n=40, static=True), rec)
    pooled = gt_metrics([_planar_tracks(hom, n=40), _planar_tracks(hom, n=40, static=True)], [rec, rec])
    assert pooled["n_tracks"] == 80
    assert pooled["per_delta_t"]["25091"]["n_pairs"] == 2 * perfect["per_delta_t"]["25091"]["n_pairs"]
    with pytest.raises(FedetrError, match="ground-truth homographies"):
        gt_metrics(_planar_tracks(hom, n=40), Recording(rec.events, (346, 260)))
    for d in ("25091", "100364"):
        assert perfect["per_delta_t"][d]["median_px"] < 1e-6
        assert perfect["per_delta_t"][d]["within_px"]["1"] == 1.0
    assert static["per_delta_t"]["200728"]["median_px"] > 1.0
    assert perfect["n_tracks_longer"] == 40
    assert perfect["feature_age"]["fa"] == pytest.approx(1.0)
    assert static["feature_age"]["fa"] < 0.8


def test_gt_pair_vectors_point_from_the_true_position_to_the_track():
    hom = _homographies(300_000)
    tracks = _planar_tracks(hom, n=5, duration_us=300_000)
    err, src, dst = gt_pair_vectors(tracks, hom, 100_000, 2_000)
    assert len(err) and np.abs(err).max() < 1e-6
    rows = tracks.rows
    assert np.all(rows["id"][src] == rows["id"][dst])
    assert np.all(np.abs(rows["t"][dst] - rows["t"][src] - 100_000) <= 2_000)
    shifted = rows.copy()
    shifted["x"][shifted["t"] >= 150_000] += 1.0  # every track one pixel right from 150 ms on
    err, src, dst = gt_pair_vectors(Tracks(shifted), hom, 100_000, 2_000)
    crossing = (rows["t"][src] < 150_000) & (rows["t"][dst] >= 150_000)
    assert crossing.any() and (~crossing).any()
    np.testing.assert_allclose(err[crossing], np.tile([1.0, 0.0], (crossing.sum(), 1)), atol=1e-6)
    np.testing.assert_allclose(err[rows["t"][dst] < 150_000], 0.0, atol=1e-6)
    both = rows["t"][src] >= 150_000  # both ends shifted: only the homography's non-translation part remains
    assert both.any() and np.abs(err[both]).max() < 0.05
    empty = gt_pair_vectors(Tracks(rows[:0]), hom, 100_000, 2_000)
    assert empty[0].shape == (0, 2) and len(empty[1]) == len(empty[2]) == 0


def test_feature_age_rule():
    t = np.arange(6.0)
    assert feature_age(t, np.zeros(6), [1.0])[0] == 1.0
    # first error above τ at error index 3 (GT sample 4): track ends at sample 2
    assert feature_age(t, [0, 0, 0, 0, 5, 0], [1.0])[0] == pytest.approx(2 / 5)
    assert feature_age(t, [0, 0, 5, 0, 0, 0], [1.0])[0] == 0.0  # fails at the second sample
    agg = aggregate_feature_age(np.array([[1.0, 0.5], [0.0, 0.5]]), [1, 2])
    assert agg["fa"] == pytest.approx((1.0 + 0.5) / 2)
    assert agg["efa"] == pytest.approx((0.5 * 1.0 + 1.0 * 0.5) / 2)


def test_ec_predictions_are_truncated_to_integers_as_the_protocol_writes_them():
    """A prediction 0.9 px right of an integer ground truth: truncated (the protocol's ``%i`` track
    files, the default) it is exact; kept as floats it fails a 0.5 px threshold from the start."""
    gt = Tracks.from_columns(np.full(5, 10.0), np.full(5, 20.0), np.arange(5) * 10_000, np.zeros(5))
    pred = Tracks.from_columns(np.full(5, 10.9), np.full(5, 20.0), np.arange(5) * 10_000, np.zeros(5))
    assert ec_feature_age(pred, gt, thresholds=[0.5])["fa"] == 1.0
    assert ec_feature_age(pred, gt, thresholds=[0.5], integer_coords=False)["fa"] == 0.0


@pytest.mark.skipif(not EC_GT, reason="../shared/data/ec_gt_tracks is not present")
def test_ec_ground_truth_against_itself_gives_one():
    gts = [read_tracks(p) for p in EC_GT]
    res = ec_benchmark(gts, gts)
    assert res["fa"] == pytest.approx(1.0) and res["efa"] == pytest.approx(1.0)
    noisy = gts[0].rows.copy()
    noisy["x"] += np.random.default_rng(0).normal(0, 2, len(noisy))
    noisy["y"] += np.random.default_rng(1).normal(0, 2, len(noisy))
    r = ec_feature_age(Tracks(noisy), gts[0])
    assert 0.6 < r["fa"] < 0.95


def test_ground_truth_point_tracks_follow_the_homography_until_the_border():
    """A shift of 1 px per ms to the right: a point 2.5 px from the right border leaves after 2 ms,
    one in the middle stays; times before the start are not used."""
    from fedetr.metrics import ground_truth_point_tracks

    t = np.arange(0, 10_000, 1000)
    H = np.tile(np.eye(3), (len(t), 1, 1))
    H[:, 0, 2] = t / 1000.0
    gt = ground_truth_point_tracks([37.5, 10.0], [5.0, 5.0], 2000, t, Homographies(t, H), (40, 30))
    first, second = gt.rows[gt.rows["id"] == 0], gt.rows[gt.rows["id"] == 1]
    np.testing.assert_array_equal(first["t"], [2000, 3000, 4000])  # 37.5, 38.5, 39.5; 40.5 is off the sensor
    np.testing.assert_allclose(first["x"], [37.5, 38.5, 39.5])
    np.testing.assert_array_equal(second["t"], t[2:])
    np.testing.assert_allclose(second["x"], 10.0 + (t[2:] - 2000) / 1000.0)


def test_still_point_tracks_keep_each_query_point_at_every_ground_truth_time():
    from fedetr.metrics import still_point_tracks

    gt = Tracks.from_columns(np.array([10.0, 11.0, 12.0, 50.0, 52.0]), np.array([5.0, 5.0, 6.0, 7.0, 9.0]),
                             np.array([100, 200, 300, 200, 300]), np.array([0, 0, 0, 1, 1]))
    still = still_point_tracks(gt)
    for track_id, x, y in ((0, 10.0, 5.0), (1, 50.0, 7.0)):
        rows = still.rows[still.rows["id"] == track_id]
        np.testing.assert_array_equal(rows["t"], [100, 200, 300])
        assert set(rows["x"]) == {x} and set(rows["y"]) == {y}
    assert ec_feature_age(still, gt)["fa"] < ec_feature_age(gt, gt)["fa"] == 1.0
