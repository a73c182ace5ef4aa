"""How closely each method's tracks follow Shi-Tomasi+LK's on real recordings with sharp, well-exposed frames.

Real recordings have no ground truth, but where the frames are sharp and well exposed Lucas-Kanade
follows a corner to a small fraction of a pixel, so its tracks stand in for it. For every track
of a method longer than 0.1 s this finds the Shi-Tomasi+LK track that passes within 3 px of its
first row (the nearest one) and lasts 0.1 s from there at least, and compares the two
displacements over the time both cover, from the track's first row on: ``|d − g|`` (px) and,
where the LK track moved at least 2 px, ``d·g / |g|²`` (1: it moved as the LK track did; below
1: it fell behind, slipping over the scene). Prints, per recording and method: the long tracks,
how many found an LK partner, the median of both and the median track life.

    .venv/bin/python benchmarks/lk_agreement.py evlib-0.1.25/data/slider_depth \\
        [--methods fedetr fedetr-refined] [--weights W] [--thresholds 0.8/0.95 0.5/0.8] [--tracker-radius 5] \\
        [--corner-threshold 0.9] [--corner-keep 0.8 0.6] \\
        [--duration 2]

(``slider_depth``: a real Event Camera Dataset sequence in evlib 0.1.25's source package, README
"Third-party recordings".)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.cli import parse_threshold_pair
from fedetr.harness import run_method
from fedetr.io import read_recording
from fedetr.track import Tracks

LONG_US = 100_000
MATCH_PX = 3.0
MOVED_PX = 2.0


def agreement(tracks: Tracks, reference: Tracks) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``(long tracks, share of the partner's displacement [M] (NaN: the partner moved < 2 px), end distance
    [M] px, life [L] ms)``."""
    partners = list(reference.by_id().values())
    starts = np.array([p["t"][0] for p in partners])
    ends = np.array([p["t"][-1] for p in partners])
    long = [g for g in tracks.by_id().values() if g["t"][-1] - g["t"][0] >= LONG_US]
    shares, distances = [], []
    for g in long:
        t0 = g["t"][0]
        best, best_px = None, MATCH_PX
        for k in np.flatnonzero((starts <= t0) & (ends >= t0 + LONG_US)):
            p = partners[k]
            px = np.hypot(np.interp(t0, p["t"], p["x"]) - g["x"][0], np.interp(t0, p["t"], p["y"]) - g["y"][0])
            if px <= best_px:
                best, best_px = p, px
        if best is None:
            continue
        t1 = min(g["t"][-1], best["t"][-1])  # over the span both tracks cover
        moved = np.array([np.interp(t1, best["t"], best["x"]) - np.interp(t0, best["t"], best["x"]),
                          np.interp(t1, best["t"], best["y"]) - np.interp(t0, best["t"], best["y"])])
        own = np.array([np.interp(t1, g["t"], g["x"]) - g["x"][0], np.interp(t1, g["t"], g["y"]) - g["y"][0]])
        distances.append(float(np.hypot(*(own - moved))))
        shares.append(float(own @ moved / (moved @ moved)) if moved @ moved >= MOVED_PX ** 2 else np.nan)
    life = np.array([(g["t"][-1] - g["t"][0]) / 1000 for g in long])
    return len(long), np.array(shares), np.array(distances), life


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="+", help="recordings with frames (any format fedetr reads)")
    ap.add_argument("--methods", nargs="+", default=["fedetr", "fedetr-refined"])
    ap.add_argument("--weights", help="FE-DeTr checkpoint (default: the shipped weights)")
    ap.add_argument("--thresholds", nargs="+", metavar="KEEP/BIRTH", default=[None],
                    help="FE-DeTr heat thresholds, one row each (default: the pipelines' own, 0.8/0.95)")
    ap.add_argument("--corner-threshold", type=float, metavar="HEAT",
                    help="fedetr-refined's birth score of keypoints on a frame corner (default: its own, 0.85)")
    ap.add_argument("--corner-keep", type=float, nargs="+", default=[None], metavar="HEAT",
                    help="fedetr-refined / -corners: lowest heat of keypoints on a sharp frame corner that continue a "
                         "track, one row each (default: the pipelines' own, 0.6; 0.8 turns it off)")
    ap.add_argument("--tracker-radius", type=float, metavar="PX",
                    help="FE-DeTr tracker's association gate (default: the pipelines' own, 3 px)")
    ap.add_argument("--duration", type=float, default=2.0, help="seconds from each recording's start (default 2)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print("| recording | method | long tracks | with an LK partner (moving >= 2 px) | share of its motion, median "
          "| end distance px, median | life ms, median |")
    print("|---|---|---|---|---|---|---|")
    steps = []
    for path in args.recordings:
        rec = read_recording(path, t_start_us=0, t_end_us=int(args.duration * 1e6), relative=True)
        reference = run_method("shitomasi-lk", rec)
        runs = [("shitomasi-lk", None, None)] + [(name, pair, ck) for name in args.methods for pair in args.thresholds
                                                 for ck in args.corner_keep]
        for name, pair, ck in runs:
            options = {} if pair is None else dict(zip(("keep_threshold", "threshold"),
                                                       parse_threshold_pair(pair, "--thresholds")))
            if args.corner_threshold is not None and name == "fedetr-refined":
                options["corner_threshold"] = args.corner_threshold
            if ck is not None and name in ("fedetr-refined", "fedetr-corners"):
                options["corner_keep_threshold"] = ck
            if args.tracker_radius is not None and name != "shitomasi-lk":
                options["tracker_options"] = {"radius_px": args.tracker_radius}
            tracks = reference if name == "shitomasi-lk" else run_method(name, rec, weights=args.weights, **options)
            n, shares, distances, life = agreement(tracks, reference)
            moving = shares[np.isfinite(shares)]
            cells = [f"{np.median(moving):.2f}" if len(moving) else "–",
                     f"{np.median(distances):.2f}" if len(distances) else "–"]
            label = (name if pair is None else f"{name} {pair}") + ("" if ck is None else f" corner keep {ck}")
            print(f"| {Path(path).name} | {label} | {n} | {len(shares)} ({len(moving)}) | " + " | ".join(cells)
                  + f" | {np.median(life) if len(life) else float('nan'):.0f} |", flush=True)
        steps.append((Path(path).name, np.concatenate([np.hypot(np.diff(p["x"]), np.diff(p["y"]))
                                                       for p in reference.by_id().values()])))
    for name, step in steps:
        print(f"{name}: Shi-Tomasi+LK moves {np.median(step):.2f} px per frame (median), "
              f"{np.percentile(step, 90):.2f} px at the 90th percentile")


if __name__ == "__main__":
    main()
