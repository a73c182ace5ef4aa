"""Voxel grid (paper Eq. 1 and the released bin-centred variant) against a slow reference loop; hot pixels."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from fedetr.errors import EmptyWindowError, FedetrError
from fedetr.events import HotPixelFilter, event_image, event_surface, hot_pixels, voxel_grid, voxel_grid_torch
from fedetr.recording import make_events


def reference(events, t0, t1, bins, h, w, convention):
    """Straight from the definitions (spec/network.md (b)), one event at a time, in float64."""
    out = np.zeros((bins, h, w))
    dt = t1 - t0
    for t, x, y, p in zip(events["t"].tolist(), events["x"].tolist(), events["y"].tolist(), events["p"].tolist()):
        if not (t0 <= t < t1) or x >= w or y >= h:
            continue
        if convention == "released":
            ts = (t - t0) * bins / dt - 0.5
            left = min(max(math.floor(ts), 0), bins - 1)
            right = min(left + 1, bins - 1)
            wl = max(0.0, 1.0 - abs(left - ts))
            wr = 1.0 - wl
        else:
            ts = (t - t0) / dt * (bins - 1)
            left = math.floor(ts)
            right = min(left + 1, bins - 1)
            wl = 1.0 - (ts - left)
            wr = ts - left
        out[left, y, x] += p * wl
        out[right, y, x] += p * wr
    return out


def _random_events(n, t0, t1, w, h, seed=0, margin=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(t0 - margin, t1 + margin, n))
    return make_events(t, rng.integers(0, w, n), rng.integers(0, h, n), rng.integers(0, 2, n))


@pytest.mark.parametrize("convention", ["released", "paper"])
@pytest.mark.parametrize("bins", [2, 5, 10])
def test_matches_reference_loop(convention, bins):
    w, h, t0, t1 = 23, 17, 1_000_000, 1_025_091
    ev = _random_events(20_000, t0, t1, w, h, seed=bins, margin=3000)  # includes events outside
    got = voxel_grid(ev, t0, t1, bins, height=h, width=w, convention=convention)
    assert got.dtype == np.float32 and got.shape == (bins, h, w)
    np.testing.assert_allclose(got, reference(ev, t0, t1, bins, h, w, convention), atol=1e-5, rtol=0)


@pytest.mark.parametrize("convention", ["released", "paper"])
def test_total_weight_is_the_polarity_sum(convention):
    t0, t1 = 0, 10_000
    ev = _random_events(50_000, t0, t1, 40, 30, seed=1, margin=500)
    inside = ev[(ev["t"] >= t0) & (ev["t"] < t1)]
    grid = voxel_grid(ev, t0, t1, 10, height=30, width=40, convention=convention)
    assert grid.sum(dtype=np.float64) == pytest.approx(int(inside["p"].sum()), abs=1e-3)
    # positive and negative events separately: each contributes exactly +-1
    pos = inside[inside["p"] > 0]
    assert voxel_grid(pos, t0, t1, 10, height=30, width=40, convention=convention).sum(dtype=np.float64) \
        == pytest.approx(len(pos), abs=1e-3)


def _one(t, p=1, x=1, y=2):
    return make_events([t], [x], [y], [1 if p > 0 else 0])


def test_edge_bins_released():
    t0, t1, bins = 0, 1000, 10  # bin width 100 µs; bin k centred at 100 k + 50
    g = lambda t: voxel_grid(_one(t), t0, t1, bins, height=4, width=4, convention="released")[:, 2, 1]
    # first half bin: t* = -0.5 at t0 -> l = 0, w_l = 1 - 0.5 = 0.5, and 0.5 goes to bin 1
    np.testing.assert_allclose(g(0)[:2], [0.5, 0.5], atol=1e-6)
    np.testing.assert_allclose(g(25)[:2], [0.75, 0.25], atol=1e-6)
    np.testing.assert_allclose(g(50)[:2], [1.0, 0.0], atol=1e-6)   # bin centre
    np.testing.assert_allclose(g(100)[:2], [0.5, 0.5], atol=1e-6)  # between centres
    # last half bin: l = r = 9, the whole weight in bin 9
    for t in (950, 975, 999):
        v = g(t)
        assert v[9] == pytest.approx(1.0) and np.abs(v[:9]).sum() == 0
    v = g(925)
    np.testing.assert_allclose(v[8:], [0.25, 0.75], atol=1e-6)
    assert g(1000).sum() == 0  # t = t_end is excluded
    assert g(-1).sum() == 0    # before t_start is excluded


def test_edge_bins_paper():
    t0, t1, bins = 0, 900, 10  # t* = t / 100
    g = lambda t: voxel_grid(_one(t, p=-1), t0, t1, bins, height=4, width=4, convention="paper")[:, 2, 1]
    np.testing.assert_allclose(g(0)[:2], [-1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(g(150)[1:3], [-0.5, -0.5], atol=1e-6)
    np.testing.assert_allclose(g(875)[8:], [-0.25, -0.75], atol=1e-6)
    assert g(899).sum() == pytest.approx(-1.0)
    assert g(900).sum() == 0  # t = t_end excluded


def test_negative_polarity_is_negative():
    """tonic's bug: bool polarity counted as +1 for every event."""
    ev = make_events([10, 20], [0, 0], [0, 0], [0, 0])  # two OFF events
    grid = voxel_grid(ev, 0, 100, 5, height=1, width=1)
    assert grid.sum() == pytest.approx(-2.0) and (grid <= 0).all()


def test_coordinates_outside_grid_are_ignored():
    ev = make_events([10, 20, 30], [0, 5, 1], [0, 0, 9], [1, 1, 1])
    grid = voxel_grid(ev, 0, 100, 4, height=3, width=3)
    assert grid.sum() == pytest.approx(1.0)


def test_empty_input():
    ev = make_events([], [], [], [])
    grid = voxel_grid(ev, 0, 100, 10, height=5, width=7)
    assert grid.shape == (10, 5, 7) and grid.dtype == np.float32 and not grid.any()
    none_inside = make_events([500], [1], [1], [1])
    assert not voxel_grid(none_inside, 0, 100, 10, height=5, width=7).any()
    t = torch.zeros(0, dtype=torch.int64)
    out = voxel_grid_torch(t, t, t, t, 0, 100, 10, height=5, width=7)
    assert out.shape == (10, 5, 7) and out.dtype == torch.float32 and not out.any()


def test_invalid_arguments():
    ev = make_events([1], [0], [0], [1])
    with pytest.raises(EmptyWindowError, match="empty time window"):
        voxel_grid(ev, 100, 100, height=2, width=2)
    with pytest.raises(FedetrError, match="at least 2 bins"):
        voxel_grid(ev, 0, 100, 1, height=2, width=2)
    with pytest.raises(FedetrError, match="unknown voxel convention"):
        voxel_grid(ev, 0, 100, height=2, width=2, convention="tonic")


@pytest.mark.parametrize("convention", ["released", "paper"])
def test_torch_equals_numpy(convention):
    w, h, t0, t1 = 31, 19, 5_000, 30_000
    ev = _random_events(30_000, t0, t1, w, h, seed=7, margin=2000)
    ref = voxel_grid(ev, t0, t1, 10, height=h, width=w, convention=convention)
    tt = lambda f: torch.from_numpy(np.ascontiguousarray(ev[f]).astype(np.int64))
    out = voxel_grid_torch(tt("t"), tt("x"), tt("y"), tt("p"), t0, t1, 10, height=h, width=w,
                           convention=convention)
    assert out.dtype == torch.float32 and out.shape == (10, h, w)
    np.testing.assert_allclose(out.numpy(), ref, atol=1e-5, rtol=0)


def test_large_window_and_absolute_times():
    """Absolute camera clocks (~1.6e15 µs) keep full precision: times are made relative in int64."""
    t0 = 1_605_537_493_718_345
    ev = _random_events(5000, t0, t0 + 25_000, 8, 8, seed=3)
    ref = reference(ev, t0, t0 + 25_000, 10, 8, 8, "released")
    np.testing.assert_allclose(voxel_grid(ev, t0, t0 + 25_000, 10, height=8, width=8), ref, atol=1e-5)


def test_event_image_counts_normalised_by_the_percentile():
    voxel = np.zeros((3, 4, 5), np.float32)
    voxel[0, 1, 1], voxel[1, 1, 1] = 1.0, -1.0  # two events of opposite sign: count 2, not 0
    voxel[2, 2, 3] = 0.5
    voxel[:, 0, 0] = 10.0  # a hot pixel above the percentile: clipped
    img = event_image(voxel, percentile=95.0)
    scale = np.percentile(np.abs(voxel).sum(0), 95.0)
    assert img.dtype == np.float32 and img.shape == (4, 5) and img.max() == 1.0 and img[0, 0] == 1.0
    np.testing.assert_allclose([img[1, 1], img[2, 3]], [2.0 / scale, 0.5 / scale], rtol=1e-6)
    np.testing.assert_array_equal(event_image(np.zeros((2, 3, 3), np.float32)), 0.0)
    sparse = np.zeros((1, 10, 10), np.float32)
    sparse[0, 0, 0] = 0.5  # 99th percentile below one event: the scale is one event
    assert event_image(sparse)[0, 0] == 0.5


def test_event_surface_weighs_recent_events_and_shows_the_edge_where_it_is_now():
    """An edge sweeping right, one column per ms: the surface at t is brightest on the column the edge
    crosses at t, decays with the time since (exp(-dt / tau)) and is dark before ``4 tau``; events after t
    do not count; no events give a black surface."""
    height, width = 6, 40
    yy, xx = np.mgrid[0:height, 0:width]
    events = make_events((xx * 1000).ravel()[np.argsort(xx.ravel(), kind="stable")],
                         np.sort(xx.ravel(), kind="stable"), yy.T.ravel(), np.ones(xx.size))
    surface = event_surface(events, 30_000, 2_000.0, (width, height), blur_px=0, percentile=100.0)
    row = surface[3].astype(float)
    assert surface.dtype == np.uint8 and surface.shape == (height, width)
    assert row.argmax() == 30 and row[30] == 255 and row[31:].max() == 0 and row[:22].max() == 0
    np.testing.assert_allclose(row[26:31] / 255, np.exp(-np.arange(4, -1, -1) / 2.0), atol=1 / 255)
    blurred = event_surface(events, 30_000, 2_000.0, (width, height))
    assert blurred[3].argmax() in (29, 30) and blurred[3, 31] > 0  # the blur spreads it, the peak stays
    assert event_surface(events, -1, 2_000.0, (width, height)).max() == 0


def _scene_with_hot_pixels(width=64, height=48, seed=0):
    """Events of an edge sweeping right over the sensor (every pixel fires 4 times, its neighbours
    as often) and of three hot pixels (a corner, a border and an inner one, 200 events each)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    x = np.repeat(xx.ravel(), 4)
    y = np.repeat(yy.ravel(), 4)
    t = x * 10_000 + rng.integers(0, 10_000, len(x))  # the edge crosses column x at x * 10 ms
    hot = [(0, 0), (width - 1, 20), (30, 17)]
    hx = np.repeat([h[0] for h in hot], 200)
    hy = np.repeat([h[1] for h in hot], 200)
    ht = rng.integers(0, width * 10_000, len(hx))
    order = np.argsort(np.r_[t, ht], kind="stable")
    events = make_events(np.r_[t, ht][order], np.r_[x, hx][order], np.r_[y, hy][order], np.ones(len(order)))
    return events, hot


def test_hot_pixels_stand_out_from_their_neighbours():
    events, hot = _scene_with_hot_pixels()
    mask = hot_pixels(events, (64, 48))
    assert mask.shape == (48, 64) and mask.dtype == bool
    assert sorted(map(tuple, np.argwhere(mask)[:, ::-1])) == sorted(hot)
    scene = events[~mask[events["y"], events["x"]]]
    assert not hot_pixels(scene, (64, 48)).any()  # an edge sweeping over every pixel is no hot pixel
    assert not hot_pixels(events[:0], (64, 48)).any()
    lone = make_events(np.arange(11), np.full(11, 5), np.full(11, 6), np.ones(11))  # 11 events, silent neighbours
    assert np.argwhere(hot_pixels(lone, (64, 48))).tolist() == [[6, 5]]
    assert not hot_pixels(lone[:10], (64, 48)).any()  # not more than 10 x (0 + 1)


def _pixel_events(x, y, t_from_us, t_to_us, hz):
    t = np.arange(t_from_us, t_to_us, 1_000_000 // hz)
    return make_events(t, np.full(len(t), x), np.full(len(t), y), np.ones(len(t)))


def test_hot_pixel_filter_catches_pixels_that_turn_hot_later():
    """Spans of 2 s: a pixel hot from 3 s is dropped from the window after the span [2, 4) s on; one
    hot only during [2, 4) s (a flash) is dropped during [4, 6) s and let through again from 6 s;
    one of the initial mask stays dropped after it cools down; a fixed mask is never re-judged."""
    rng = np.random.default_rng(1)
    n = 40_000  # the scene: 40,000 events over 8 s on a 64x48 sensor, about 1.6 Hz a pixel
    scene = make_events(np.sort(rng.integers(0, 8_000_000, n)), rng.integers(0, 64, n), rng.integers(0, 48, n),
                        np.ones(n))
    scene = scene[~np.isin(scene["x"], [10, 20, 30]) | (scene["x"] != scene["y"])]  # the three pixels fire alone
    late = _pixel_events(10, 10, 3_000_000, 8_000_000, 1000)
    flash = np.concatenate([_pixel_events(20, 20, 0, 2_000_000, 2), _pixel_events(20, 20, 2_000_000, 4_000_000, 500),
                            _pixel_events(20, 20, 4_000_000, 8_000_000, 2)])
    cooled = _pixel_events(30, 30, 0, 8_000_000, 2)
    both = np.concatenate([scene, late, flash, cooled])
    events = both[np.argsort(both["t"], kind="stable")]
    initial = np.zeros((48, 64), bool)
    initial[30, 30] = True

    def kept_per_window(f):
        out = []
        for lo in range(0, 8_000_000, 100_000):  # windows of 100 ms
            window = events[(events["t"] >= lo) & (events["t"] < lo + 100_000)]
            kept = f(window, lo, lo + 100_000)
            out.append({p: int(((kept["x"] == p) & (kept["y"] == p)).sum()) for p in (10, 20, 30)})
        return out

    f = HotPixelFilter((64, 48), initial)
    got = kept_per_window(f)
    assert all(w[10] == 0 for w in got[40:]) and sum(w[10] for w in got[30:40]) == 1000
    assert sum(w[20] for w in got[:40]) == 4 + 1000 and sum(w[20] for w in got[40:60]) == 0
    assert sum(w[20] for w in got[60:]) == 4
    assert sum(w[30] for w in got) == 0
    assert sorted(map(tuple, np.argwhere(f.ever_hot))) == [(10, 10), (20, 20), (30, 30)]
    fixed = HotPixelFilter((64, 48), initial, span_us=None)
    got = kept_per_window(fixed)
    assert sum(w[10] for w in got) == 5000 and sum(w[30] for w in got) == 0
    assert np.argwhere(fixed.ever_hot).tolist() == [[30, 30]]
