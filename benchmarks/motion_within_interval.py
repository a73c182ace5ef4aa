"""Whether a network's keypoints follow the motion inside a frame interval, or only from frame to frame.

FE-DeTr gives N heatmaps per frame interval so that keypoints move with the events between frames.
For each condition this tracks the default pipeline's keypoints (raw detections, no position
filter) on synthetic sequences and compares, for each pair of consecutive detections of a track,
the detected displacement ``d`` with the true one ``g`` of the same point (the ground-truth
homography between the two instants). It prints ``Σ d·g / Σ |g|²``: 1 when the keypoints move with
the scene, 0 when they stay put; separately for pairs inside one interval and pairs across an
interval boundary (where a network that stays put within intervals catches up, above 1), and the
median true displacement of the steps inside an interval (px).

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/motion_within_interval.py --threads 2 [--weights PATH] \\
        [--set benchmark] [--conditions overexposure hdr] [--frame-refinement snap|shift]

Sequence sets as in ``sweep_postprocessing.py`` (default ``benchmark``: the 32 sequences of the
Extreme Corner benchmark, their first 0.5 s at 346x260).
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from sweep_postprocessing import sequence_set  # benchmarks/ is on sys.path when run as a script
from fedetr.detect import FRAME_REFINEMENTS, Detector
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.benchmark import CONDITIONS, load_sequence
from fedetr.track import Tracker, concat_rows


def followed_motion(detector: Detector, recording) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """``({"within" | "across": [Σ d·g, Σ |g|², steps]}, |g| of the steps within an interval [S] px)``
    over consecutive detections of each track (px², px)."""
    tracker = Tracker("fedetr", keep_score=0.8, birth_score=0.95, smoothing_us=0.0)
    rows, interval_of = [], {}
    for hm in detector.heatmaps(recording):
        for kp in detector.keypoints(hm):
            interval_of[kp.time_us] = kp.interval
            rows.append(tracker.update(kp.x, kp.y, kp.t, kp.score))
    r = concat_rows(rows)
    r = r[np.lexsort((r["t"], r["id"]))]
    same = r["id"][1:] == r["id"][:-1]
    a, b = r[:-1][same], r[1:][same]
    H = recording.homographies.between(a["t"], b["t"])
    q = np.einsum("nij,nj->ni", H, np.stack([a["x"], a["y"], np.ones(len(a))], -1))
    g = q[:, :2] / q[:, 2:] - np.stack([a["x"], a["y"]], -1)
    d = np.stack([b["x"] - a["x"], b["y"] - a["y"]], -1)
    ia = np.array([interval_of[t] for t in a["t"]])
    ib = np.array([interval_of[t] for t in b["t"]])
    out = {}
    for name, pick in (("within", ia == ib), ("across", ib == ia + 1)):
        out[name] = np.array([(d[pick] * g[pick]).sum(), (g[pick] ** 2).sum(), pick.sum()], dtype=float)
    return out, np.hypot(*g[ia == ib].T)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--set", choices=("mini", "heldout", "benchmark", "unseen"), default="benchmark", dest="sequences")
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frame-refinement", choices=FRAME_REFINEMENTS,
                    help="correct the keypoints on the frame (fedetr-refined: snap) before measuring")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    detector = Detector(load_model(args.weights), threshold=0.8, nms="local", frame_refinement=args.frame_refinement)
    sums: dict[str, dict[str, np.ndarray]] = {}
    steps: dict[str, list[np.ndarray]] = {}
    for spec in sequence_set(args.sequences, None):
        if spec.condition not in args.conditions:
            continue
        cells, step_px = followed_motion(detector, load_sequence(spec))
        for name, cell in cells.items():
            sums.setdefault(spec.condition, {}).setdefault(name, np.zeros(3))
            sums[spec.condition][name] += cell
        steps.setdefault(spec.condition, []).append(step_px)
    print(f"{args.sequences} set; share of the true motion followed by consecutive detections (steps)")
    print("| condition | within an interval | across an interval boundary | median true step within (px) |")
    print("|---|---|---|---|")
    for condition, cells in sums.items():
        text = [f"{num / den:.2f} ({int(n)})" if den > 0 else "–" for num, den, n in
                (cells["within"], cells["across"])]
        step_px = np.concatenate(steps[condition])
        text.append(f"{np.median(step_px):.3f}" if len(step_px) else "–")
        print(f"| {condition} | " + " | ".join(text) + " |")


if __name__ == "__main__":
    main()
