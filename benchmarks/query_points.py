"""The EC/EDS feature-tracking protocol on simulated planar scenes: query points, feature age.

The protocol (deep_ev_tracker's, ``../shared/spec/evaluation.md`` §4) starts every method at the
ground truth's points and scores how long each stays within τ = 1..31 px (FA, EFA). Here the
ground truth is made from the simulator's true homography: Shi-Tomasi corners of one frame, moved
to every later frame's time, written as an EC track file. Each method runs as ``fedetr track REC
--points GT.txt --method M`` and is scored by ``fedetr eval --tracks PRED --gt-tracks GT`` (the
protocol's integer coordinates); "still" is the points left where they start, the floor any
method must clear. Usage::

    .venv/bin/python benchmarks/query_points.py [--methods fedetr shitomasi-lk] [--conditions normal dark]
        [--patterns checkerboard polygons] [--duration 1.0] [--size 240x180] [--weights W] [--radius PX]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np

from fedetr.cli import main as cli
from fedetr.io import write_recording
from fedetr.io.tracks import read_tracks, write_tracks
from fedetr.metrics import ec_feature_age, frame_corner_tracks, still_point_tracks
from fedetr.simulate import simulate_recording


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--methods", nargs="+", default=["fedetr", "shitomasi-lk"])
    parser.add_argument("--conditions", nargs="+", default=["normal", "dark", "overexposure", "hdr"])
    parser.add_argument("--patterns", nargs="+", default=["checkerboard", "polygons"])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--size", default="240x180", help="WxH")
    parser.add_argument("--weights", help="FE-DeTr weights (default: the shipped ones)")
    parser.add_argument("--radius", type=float, help="fedetr track --points-radius (default 12 px)")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    folder = Path(tempfile.mkdtemp())
    scores = {m: [] for m in ["still", *args.methods]}
    print("| sequence | points | " + " | ".join(scores) + " |")
    print("|---|---|" + "---|" * len(scores))
    for condition in args.conditions:
        for pattern in args.patterns:
            rec = simulate_recording(condition, pattern, args.duration, seed=args.seed, size=size)
            rec_path = write_recording(rec, folder / f"{condition}_{pattern}.h5")
            gt = frame_corner_tracks(rec)
            gt_path = write_tracks(gt, folder / f"{condition}_{pattern}.gt.txt")
            gt = read_tracks(gt_path)  # as the protocol's files hold it
            cells = {"still": ec_feature_age(still_point_tracks(gt), gt)}
            for method in args.methods:
                pred = folder / f"{condition}_{pattern}.{method}.txt"
                extra = ["--weights", args.weights] if args.weights and method.startswith("fedetr") else []
                if args.radius is not None and method != "shitomasi-lk":
                    extra += ["--points-radius", str(args.radius)]
                cli(["track", str(rec_path), "--points", str(gt_path), "--method", method, "-o", str(pred), *extra])
                cells[method] = ec_feature_age(read_tracks(pred), gt)
            for m, c in cells.items():
                scores[m].append((c["fa"], c["efa"]))
            print(f"| {condition} {pattern} | {gt.n_tracks} | "
                  + " | ".join(f"{c['fa']:.3f} / {c['efa']:.3f}" for c in cells.values()) + " |", flush=True)
    print("| mean | | " + " | ".join(f"{np.mean([s[0] for s in v]):.3f} / {np.mean([s[1] for s in v]):.3f}"
                                      for v in scores.values()) + " |")


if __name__ == "__main__":
    main()
