"""What kind of error a pipeline's tracks make, sequence by sequence: jitter, lag or slip.

For every sequence (sets as in ``sweep_postprocessing.py``, default ``benchmark``: the first 0.5 s
of the 32 Extreme Corner sequences at 346x260) this runs one FE-DeTr pipeline (``fedetr`` or
``refined``) or Shi-Tomasi+LK (``shitomasi-lk``) and splits its ground-truth errors at δt = 100 ms:

* along / across: the median size of the error's component along the true motion of the point
  over the pair's δt and across it (px), and the mean along it (negative: the tracks move less than the scene),
  of the pairs whose point moved at least 1 px (the share in brackets);
* slipping tracks: the share of tracks longer than 0.1 s whose end-to-end displacement covers less
  than half of the true displacement of their first point (over at least 2 px): tracks that are
  not attached to one point of the scene;
* the median error after offline smoothing (``Tracks.smoothed``, σ = 40 ms; if jitter dominated,
  it would fall a lot) and after cutting every track where it has no row for over 15 ms, or 1.5x
  the median time between a track's rows if that is longer (a frame method's frame interval; our
  tracker bridges up to 60 ms), with the long tracks left;
* blank: the share of the sequence's frames the detector replaces by the event image.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/error_anatomy.py --threads 2 --conditions overexposure \\
        [--pipeline refined] [--weights PATH] [--set unseen]
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from sweep_postprocessing import sequence_set  # benchmarks/ is on sys.path when run as a script
from fedetr.baselines.fedetr import OURS, track_fedetr
from fedetr.baselines.klt import track_shitomasi_lk
from fedetr.detect import Detector
from fedetr.harness import BENCHMARK_INTERVAL_US
from fedetr.metrics import gt_pair_vectors
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.benchmark import CONDITIONS, load_sequence
from fedetr.track import Tracks

DELTA_T_US = 4 * BENCHMARK_INTERVAL_US
TOLERANCE_US = BENCHMARK_INTERVAL_US // 5
SMOOTHING_US = 40_000
GAP_US = 15_000
LONG_US = 100_000
MIN_MOTION_PX = 1.0


def pair_errors(tracks: Tracks, recording) -> tuple[np.ndarray, np.ndarray]:
    """``(|error| [P] px, (along, across) [P, 2] px)``: errors at δt split by the true motion's direction
    (NaN where the point moved less than :data:`MIN_MOTION_PX`)."""
    err, src, dst = gt_pair_vectors(tracks, recording.homographies, DELTA_T_US, TOLERANCE_US)
    a, b = tracks.rows[src], tracks.rows[dst]
    motion = np.stack([b["x"] - a["x"], b["y"] - a["y"]], axis=-1) - err  # the true motion of the pair's point
    size = np.hypot(motion[:, 0], motion[:, 1])
    unit = np.where((size >= MIN_MOTION_PX)[:, None], motion / np.maximum(size, 1e-12)[:, None], np.nan)
    along = (err * unit).sum(axis=1)
    across = err[:, 1] * unit[:, 0] - err[:, 0] * unit[:, 1]
    return np.hypot(err[:, 0], err[:, 1]), np.stack([along, across], axis=1)


def slipping_share(tracks: Tracks, recording) -> float:
    """Share of the tracks longer than 0.1 s (moving >= 2 px) that cover < 1/2 of their true motion."""
    per_track = [g for g in tracks.by_id().values() if g["t"][-1] - g["t"][0] >= LONG_US]
    if not per_track:
        return float("nan")
    a = np.concatenate([g[:1] for g in per_track])
    b = np.concatenate([g[-1:] for g in per_track])
    H = recording.homographies.between(a["t"], b["t"])
    q = np.einsum("nij,nj->ni", H, np.stack([a["x"], a["y"], np.ones(len(a))], axis=-1))
    true = q[:, :2] / q[:, 2:] - np.stack([a["x"], a["y"]], axis=-1)
    got = np.stack([b["x"] - a["x"], b["y"] - a["y"]], axis=-1)
    moving = (true ** 2).sum(axis=1) >= 4.0
    if not moving.any():
        return float("nan")
    ratio = (got * true).sum(axis=1)[moving] / (true ** 2).sum(axis=1)[moving]
    return float((ratio < 0.5).mean())


def split_at_gaps(tracks: Tracks, gap_us: int) -> Tracks:
    """The tracks with a new id wherever a track has no row for more than ``gap_us`` or 1.5x the
    median time between its rows, whichever is longer."""
    r = tracks.rows[np.lexsort((tracks.rows["t"], tracks.rows["id"]))].copy()
    same = r["id"][1:] == r["id"][:-1]
    step = np.diff(r["t"])
    gap_us = max(gap_us, 1.5 * float(np.median(step[same]))) if same.any() else gap_us
    new = np.r_[True, ~same | (step > gap_us)]
    r["id"] = np.cumsum(new)
    return Tracks(r, tracks.sensor_size)


def long_tracks(tracks: Tracks) -> int:
    return int((tracks.lifetimes_us()[1] >= LONG_US).sum())


def _along_across(parts: np.ndarray) -> str:
    """``median |along| / median |across| (share of pairs that moved) | mean along`` of the pairs that moved."""
    moved = parts[np.isfinite(parts[:, 0])]
    if not len(moved):
        return "– | –"
    return (f"{np.median(np.abs(moved[:, 0])):.2f} / {np.median(np.abs(moved[:, 1])):.2f} "
            f"({100 * len(moved) / len(parts):.0f} %) | {moved[:, 0].mean():+.2f}")


def median_text(errors: np.ndarray) -> str:
    return f"{np.median(errors):.2f}" if len(errors) else "–"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--pipeline", choices=OURS + ("shitomasi-lk",), default="fedetr")
    ap.add_argument("--set", choices=("mini", "heldout", "benchmark", "unseen"), default="benchmark", dest="sequences")
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    blank = Detector(load_model(args.weights)).is_blank
    print(f"{args.sequences} set, pipeline {args.pipeline}; GT errors at δt = {DELTA_T_US // 1000} ms")
    print("| sequence | blank frames | long tracks | pairs | median px | within 3 px | along / across, median |·| px "
          f"| along, mean px | slipping tracks | smoothed {SMOOTHING_US // 1000} ms "
          f"| cut at gaps > {GAP_US // 1000} ms "
          "(median px / long tracks) |")
    print("|---|" + "---|" * 10)
    for spec in sequence_set(args.sequences, None):
        if spec.condition not in args.conditions:
            continue
        rec = load_sequence(spec)
        tracks = (track_shitomasi_lk(rec) if args.pipeline == "shitomasi-lk"
                  else track_fedetr(rec, pipeline=args.pipeline, weights=args.weights))
        errors, parts = pair_errors(tracks, rec)
        if not len(errors):
            print(f"| {spec.name} | – | {long_tracks(tracks)} | 0 |" + " – |" * 7)
            continue
        share_blank = np.mean([blank(image) for image in rec.frames.images])
        smoothed, _ = pair_errors(tracks.smoothed(SMOOTHING_US), rec)
        cut = split_at_gaps(tracks, GAP_US)
        cut_errors, _ = pair_errors(cut, rec)
        print(f"| {spec.name} | {100 * share_blank:.0f} % | {long_tracks(tracks)} | {len(errors)} "
              f"| {np.median(errors):.2f} "
              f"| {100 * np.mean(errors <= 3):.1f} % | {_along_across(parts)} | "
              f"{100 * slipping_share(tracks, rec):.0f} % | {median_text(smoothed)} | "
              f"{median_text(cut_errors)} / {long_tracks(cut)} |", flush=True)


if __name__ == "__main__":
    main()
