"""Tracker throughput (keypoints/s) per mode on a synthetic 346x260 keypoint stream.

The stream: ``--points`` planar points moving along a smooth homography, seen at 10 heatmap
instants per 25 ms frame with 0.3 px detection noise, 10 % missed detections and 5 % clutter.
Goal: >= 2 M keypoints/s for the default mode. Run:
``.venv/bin/python benchmarks/bench_tracker.py [--points 200] [--seconds 10]``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from fedetr.track import Tracker


def keypoint_stream(points: int, seconds: float, seed: int = 0, step_us: int = 2509):
    """Columns ``x, y, t, score`` (px, px, µs, [0, 1]) sorted by time."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, int(seconds * 1e6), step_us)
    p0 = rng.uniform([0, 0], [346, 260], (points, 2))
    s = t[:, None] * 1e-6
    x = p0[None, :, 0] + 30 * np.sin(1.3 * s) + 0.05 * (p0[None, :, 1] - 130) * np.sin(0.7 * s)
    y = p0[None, :, 1] + 20 * np.cos(0.9 * s)
    x = x + rng.normal(0, 0.3, x.shape)
    y = y + rng.normal(0, 0.3, y.shape)
    keep = rng.random(x.shape) > 0.1
    tt = np.broadcast_to(t[:, None], x.shape)
    n_clutter = int(0.05 * keep.sum())
    cx = rng.uniform(0, 346, n_clutter)
    cy = rng.uniform(0, 260, n_clutter)
    ct = rng.choice(t, n_clutter)
    X = np.concatenate([x[keep], cx]); Y = np.concatenate([y[keep], cy]); T = np.concatenate([tt[keep], ct])
    S = np.concatenate([rng.uniform(0.9, 1, keep.sum()), rng.uniform(0.5, 1, n_clutter)])
    order = np.argsort(T, kind="stable")
    return X[order], Y[order], T[order], S[order]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    x, y, t, s = keypoint_stream(args.points, args.seconds)
    print(f"{len(x)} keypoints, {len(np.unique(t))} instants, {args.points} points/instant; "
          f"load average {os.getloadavg()[0]:.2f}")
    Tracker("fedetr").update(x[:2000], y[:2000], t[:2000], s[:2000])  # compile
    Tracker("paper").update(x[:2000], y[:2000], t[:2000], s[:2000])
    for mode in ("fedetr", "paper", "release"):
        best = np.inf
        for _ in range(args.repeat if mode != "release" else 1):
            tr = Tracker(mode)
            t0 = time.perf_counter()
            rows = tr.update(x, y, t, s)
            best = min(best, time.perf_counter() - t0)
        print(f"{mode:8s} {len(x) / best / 1e6:6.2f} M keypoints/s   ({best * 1e3:.0f} ms, {tr.next_id} ids, "
              f"{len(rows)} rows)")


if __name__ == "__main__":
    main()
