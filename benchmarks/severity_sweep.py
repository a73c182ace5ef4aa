"""Where do frames fail? The Dark and Overexposure conditions made harsher step by step, with the
fused FE-DeTr network, its event-only ablation and Shi-Tomasi+LK on the same simulated sequences.

``--sweep dark`` lowers the scene light from the benchmark's Dark level (1 % of normal) while the
frame gain rises to keep the mean grey level (an auto-gain camera): the frames get fewer
photo-electrons, so more shot and read noise, and the event pixels a slower photoreceptor and more
shot noise (the simulator's light-dependent pixel model). ``--sweep overexposure`` raises the
frame gain from the benchmark's 8x, so more of the frame clips; the events are unchanged.

Prints, per level, the frame statistics and the ground-truth cells of each method: median error
at δt = 100 ms (px), share of pairs within 3 px, tracks longer than 0.1 s (pooled over the
sequences).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/severity_sweep.py --sweep dark \\
        --weights ../shared/weights/fedetr_official.ckpt [--size 160x120] [--duration 0.5]
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.cli import parse_size
from fedetr.cli.simulate import MIN_SIZE
from fedetr.harness import BENCHMARK_INTERVAL_US, run_methods
from fedetr.metrics import gt_metrics
from fedetr.simulate.sequence import CONDITIONS, simulate_recording

METHODS = ("fedetr", "fedetr-events-only", "shitomasi-lk")
DARK_LIGHT = (0.01, 0.003, 0.001, 0.0003, 0.0001)
"""Scene light of ``--sweep dark`` (a white surface's irradiance; the benchmark's Dark is 0.01)."""
OVEREXPOSURE_GAIN = (8.0, 10.0, 12.0, 14.0, 16.0)
"""Frame gains of ``--sweep overexposure`` (the benchmark's Overexposure is 8)."""


def levels(sweep: str):
    """(label, Condition) per level of the sweep, mildest (the benchmark's own condition) first."""
    if sweep == "dark":
        base = CONDITIONS["dark"]
        for light in DARK_LIGHT:
            frames = replace(base.frames, gain=base.frames.gain * base.brightness / light)
            yield f"light {light:g} (gain {frames.gain:g})", replace(base, brightness=light, frames=frames)
    else:
        base = CONDITIONS["overexposure"]
        for gain in OVEREXPOSURE_GAIN:
            yield f"gain {gain:g}", replace(base, frames=replace(base.frames, gain=gain))


def frame_stats(recs) -> str:
    """Mean grey level (DN), share of clipped pixels (255), and the spread (DN) of each pixel's
    difference to the mean of its 4 neighbours: noise plus texture edges, a rough quality figure."""
    images = np.concatenate([r.frames.images for r in recs]).astype(np.float32)
    blur = (images[:, :-2, 1:-1] + images[:, 2:, 1:-1] + images[:, 1:-1, :-2] + images[:, 1:-1, 2:]) / 4
    residual = images[:, 1:-1, 1:-1] - blur
    return (f"mean {images.mean():.0f} DN, clipped {100 * np.mean(images >= 255):.0f} %, "
            f"high-pass spread {residual.std():.1f} DN")


def gt_cell(tracks, recs) -> str:
    gt = gt_metrics(tracks, recs, interval_us=BENCHMARK_INTERVAL_US)
    at = gt["per_delta_t"][str(4 * BENCHMARK_INTERVAL_US)]
    if at["median_px"] is None:
        return f"– / – / {gt['n_tracks_longer']}"
    return f"{at['median_px']:.2f} / {100 * at['within_px']['3']:.1f} % / {gt['n_tracks_longer']}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sweep", choices=("dark", "overexposure"), default="dark")
    ap.add_argument("--weights", help="FE-DeTr checkpoint (default: the shipped weights)")
    ap.add_argument("--size", default="160x120", help="WIDTHxHEIGHT of the sequences")
    ap.add_argument("--duration", type=float, default=0.5, help="seconds per sequence")
    ap.add_argument("--patterns", nargs="+", default=["polygons", "checkerboard"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    size = parse_size(args.size, minimum=MIN_SIZE)
    print(f"--sweep {args.sweep}: {', '.join(args.patterns)}, seed {args.seed}, {args.duration} s at {args.size}; "
          "cells: GT median px @100 ms / within 3 px / tracks > 0.1 s")
    print("| level | frames | " + " | ".join(METHODS) + " |")
    print("|---|---|" + "---|" * len(METHODS))
    for label, cond in levels(args.sweep):
        recs = [simulate_recording(cond, p, args.duration, args.seed, size) for p in args.patterns]
        runs = [run_methods(METHODS, rec, weights=args.weights) for rec in recs]
        cells = [gt_cell([run[m][0] for run in runs], recs) for m in METHODS]
        print(f"| {label} | {frame_stats(recs)} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
