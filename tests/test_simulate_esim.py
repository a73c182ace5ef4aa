"""Event simulator: contrast-threshold accounting, timing, refractory period, noise, determinism."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from fedetr.errors import ConfigError
from fedetr.simulate.esim import EventParams, EventSimulator, release_params

W, H = 40, 30


def _smooth_sequence(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` images of moving smooth blobs (linear irradiance in [0.05, 1]) and irregular times (µs)."""
    rng = np.random.default_rng(seed)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    centres = rng.uniform(0, [W, H], (4, 2))
    velocity = rng.uniform(-30, 30, (4, 2))  # pixels per second
    times = np.cumsum(rng.integers(200, 2000, n)).astype(np.int64)
    imgs = np.empty((n, H, W), np.float32)
    for k, t in enumerate(times):
        c = centres + velocity * t * 1e-6
        img = sum(np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / 30.0) for cx, cy in c)
        imgs[k] = 0.05 + 0.95 * np.clip(img, 0, 1)
    return imgs, times


def _run(params: EventParams, imgs, times, chunk: int = 16, seed: int = 0):
    sim = EventSimulator(W, H, params, seed=seed)
    sim.reset(imgs[0], times[0])
    out = [sim.simulate(imgs[a:a + chunk], times[a:a + chunk]) for a in range(1, len(times), chunk)]
    return sim, out


def test_signed_count_times_threshold_follows_log_change():
    imgs, times = _smooth_sequence(120)
    params = EventParams(threshold_on=0.15, threshold_off=0.2, threshold_sigma=0.03, refractory_us=0.0)
    sim, out = _run(params, imgs, times)
    ev = np.concatenate(out)
    on = np.zeros((H, W)); off = np.zeros((H, W))
    np.add.at(on, (ev["y"][ev["p"] > 0], ev["x"][ev["p"] > 0]), 1)
    np.add.at(off, (ev["y"][ev["p"] < 0], ev["x"][ev["p"] < 0]), 1)
    dlog = np.log(imgs[-1] + params.log_eps) - np.log(imgs[0] + params.log_eps)
    estimate = on * sim.c_on - off * sim.c_off
    assert ev.size > 1000
    bound = np.maximum(sim.c_on, sim.c_off) + 1e-5
    assert np.all(np.abs(estimate - dlog) <= bound)
    assert not np.allclose(sim.c_on, sim.c_on.mean())  # per-pixel mismatch is really drawn


def test_timestamps_sorted_and_inside_their_window():
    imgs, times = _smooth_sequence(80, seed=1)
    _, out = _run(EventParams(threshold_on=0.1, threshold_off=0.1, shot_hz=50.0, leak_hz=5.0), imgs, times, chunk=7)
    starts = [times[0]] + [times[a - 1] for a in range(8, len(times), 7)]
    for ev, a, t0 in zip(out, range(1, len(times), 7), starts):
        t1 = times[min(a + 7, len(times)) - 1]
        assert ev.size and np.all(np.diff(ev["t"]) >= 0)
        assert ev["t"].min() >= t0 and ev["t"].max() <= t1
    assert np.all(np.diff(np.concatenate(out)["t"]) >= 0)


def test_refractory_period_holds_per_pixel():
    imgs, times = _smooth_sequence(150, seed=2)
    params = EventParams(threshold_on=0.05, threshold_off=0.05, refractory_us=3000.0, shot_hz=20.0,
                         hot_pixel_fraction=0.05, hot_pixel_hz=2000.0)
    _, out = _run(params, imgs, times)
    ev = np.concatenate(out)
    free = np.concatenate(_run(replace(params, refractory_us=0.0), imgs, times)[1])
    assert len(ev) < len(free)  # the period really suppresses events
    pix = ev["y"].astype(np.int64) * W + ev["x"]
    order = np.lexsort((ev["t"], pix))
    same = np.diff(pix[order]) == 0
    gaps = np.diff(ev["t"][order])[same]
    assert gaps.size > 100 and gaps.min() >= 3000


def test_chunking_and_seed_determinism():
    imgs, times = _smooth_sequence(60, seed=3)
    params = EventParams(shot_hz=100.0, leak_hz=2.0, hot_pixel_fraction=0.02, cutoff_hz=200.0)
    a = np.concatenate(_run(params, imgs, times, chunk=1, seed=5)[1])
    b = np.concatenate(_run(params, imgs, times, chunk=59, seed=5)[1])
    c = np.concatenate(_run(params, imgs, times, chunk=59, seed=6)[1])
    def columns(e):  # field-wise, in a canonical order (the dtype's padding bytes carry no data)
        e = e[np.lexsort((e["p"], e["x"], e["y"], e["t"]))]
        return np.stack([e[k].astype(np.int64) for k in ("t", "x", "y", "p")])

    assert len(a) > 100
    assert len(a) != len(c) or not np.array_equal(columns(a), columns(c))  # another seed, other events
    assert np.array_equal(columns(a), columns(b))


def test_leak_fires_on_events_at_its_rate():
    img = np.full((H, W), 0.5, np.float32)
    times = np.arange(0, 1_000_001, 1000, dtype=np.int64)
    params = EventParams(threshold_sigma=0.0, leak_hz=20.0, refractory_us=0.0)
    sim, out = _run(params, np.repeat(img[None], len(times), 0), times, chunk=250)
    ev = np.concatenate(out)
    assert np.all(ev["p"] == 1) and np.all(np.diff(ev["t"]) >= 0)  # few events over long chunks: argsort path
    per_pixel = len(ev) / (W * H)
    assert 19 <= per_pixel <= 20  # one ON event per 1 / leak_hz seconds


def test_shot_noise_is_stronger_in_the_dark_and_hot_pixels_fire():
    times = np.arange(0, 500_001, 1000, dtype=np.int64)
    img = np.concatenate([np.full((H // 2, W), 0.01), np.full((H - H // 2, W), 1.0)]).astype(np.float32)
    params = EventParams(shot_hz=40.0, refractory_us=0.0, threshold_on=0.3, threshold_off=0.3)
    ev = np.concatenate(_run(params, np.repeat(img[None], len(times), 0), times, chunk=100)[1])
    dark = (ev["y"] < H // 2).sum()
    bright = (ev["y"] >= H // 2).sum()
    expected_dark = 40.0 * 0.5 * (1 - 0.75 * 0.01) * (H // 2) * W  # both polarities, 0.5 s
    assert 0.7 * expected_dark < dark < 1.3 * expected_dark
    assert bright < 0.4 * dark  # (1 - 0.75 E) = 0.25 at white
    hot = EventParams(hot_pixel_fraction=0.1, hot_pixel_hz=100.0, refractory_us=0.0)
    sim, out = _run(hot, np.repeat(img[None], len(times), 0), times, chunk=100)
    ev = np.concatenate(out)
    assert np.all(sim.hot_rate[ev["y"], ev["x"]] > 0) and np.all(ev["p"] == 1)
    assert abs(len(ev) / (sim.hot_rate > 0).sum() - 50) <= 1


def test_photoreceptor_low_pass_delays_dark_pixels_more():
    times = np.arange(0, 100_001, 200, dtype=np.int64)
    base = np.concatenate([np.full((H // 2, W), 0.02), np.full((H - H // 2, W), 0.8)]).astype(np.float32)
    imgs = np.repeat(base[None], len(times), 0)
    imgs[1:] *= 3.0  # a step up at the first interval
    params = EventParams(threshold_sigma=0.0, refractory_us=0.0, cutoff_hz=100.0)
    ev = np.concatenate(_run(params, imgs, times, chunk=100)[1])
    dark_t = np.median(ev["t"][ev["y"] < H // 2])
    bright_t = np.median(ev["t"][ev["y"] >= H // 2])
    instant = np.concatenate(_run(params.noiseless(), imgs, times, chunk=100)[1])
    assert instant["t"].max() <= times[1]  # without the filter all events come at the step
    assert dark_t > 2 * bright_t > 2 * times[1]


def test_release_preset_ranges():
    draws = [release_params(np.random.default_rng(s)) for s in range(200)]
    mu = np.array([[d.threshold_on, d.threshold_off] for d in draws])
    assert mu.min() >= 0.3 and mu.max() <= 0.4
    assert all(0.01 <= d.threshold_sigma <= 0.08 and 10 <= d.refractory_us <= 200 for d in draws)
    frac = np.mean([[d.cutoff_hz == 70, d.leak_hz == 0.1, d.shot_hz == 10] for d in draws], axis=0)
    assert np.all((frac > 0.03) & (frac < 0.2))


def test_bad_input_raises():
    sim = EventSimulator(W, H)
    with pytest.raises(ConfigError, match="before reset"):
        sim.simulate(np.ones((1, H, W), np.float32), [10])
    sim.reset(np.ones((H, W), np.float32), 100)
    with pytest.raises(ConfigError, match="increase"):
        sim.simulate(np.ones((2, H, W), np.float32), [100, 200])
    with pytest.raises(ConfigError, match="do not fit"):
        sim.simulate(np.ones((1, H + 1, W), np.float32), [300])
    with pytest.raises(ConfigError, match="positive"):
        EventParams(threshold_on=0.0)


def test_simulating_keeps_torchs_thread_count():
    # numba's OpenMP pool and torch share one runtime: the first launch of the simulator's parallel
    # kernel, after torch had started its own pool, set torch's thread count to numba's (every core),
    # e.g. 1 -> 2 threads. A fresh interpreter, since only the pool's first launch did it.
    code = """
import numpy as np, torch
from fedetr.simulate.esim import EventSimulator
torch.set_num_threads(1)
torch.ones(1 << 16).sum()  # torch has started its pool (as before any real use of the simulator)
rng = np.random.default_rng(0)
sim = EventSimulator(48, 32, seed=0)
sim.reset(rng.uniform(0, 1, (32, 48)).astype(np.float32), 0)
events = sim.simulate(rng.uniform(0, 1, (3, 32, 48)).astype(np.float32), np.array([1000, 2000, 3000]))
print(len(events), torch.get_num_threads())
"""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS")}
    env["NUMBA_NUM_THREADS"] = "2"   # numba's pool larger than torch's, as on any multi-core machine
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
    n_events, threads = map(int, out.split())
    assert n_events > 0 and threads == 1


def test_a_given_hot_pixel_map_replaces_the_drawn_one():
    from fedetr.errors import ConfigError

    times = np.arange(0, 500_001, 1000, dtype=np.int64)
    imgs = np.full((len(times), H, W), 0.5, np.float32)
    rates = np.zeros((H, W), np.float32)
    rates[3, 5], rates[7, 2] = 200.0, 40.0
    params = EventParams(hot_pixel_fraction=0.1, hot_pixel_hz=100.0, refractory_us=0.0)
    sim = EventSimulator(W, H, params, seed=0, hot_rate=rates)
    sim.reset(imgs[0], times[0])
    ev = np.concatenate([sim.simulate(imgs[a:a + 100], times[a:a + 100]) for a in range(1, len(times), 100)])
    assert set(zip(ev["y"].tolist(), ev["x"].tolist())) == {(3, 5), (7, 2)} and np.all(ev["p"] == 1)
    assert abs(np.count_nonzero((ev["y"] == 3) & (ev["x"] == 5)) - 100) <= 1  # 200 Hz over 0.5 s
    assert abs(np.count_nonzero((ev["y"] == 7) & (ev["x"] == 2)) - 20) <= 1
    drawn = EventSimulator(W, H, params, seed=0)
    np.testing.assert_array_equal(drawn.c_on, sim.c_on)  # the seed's other draws are the same
    with pytest.raises(ConfigError, match="hot_rate must be a"):
        EventSimulator(W, H, params, hot_rate=np.zeros((H + 1, W)))
