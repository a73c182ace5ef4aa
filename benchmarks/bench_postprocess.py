"""The detector's post-processing per interval: NMS and keypoint extraction on real heatmaps.

Usage::

    .venv/bin/python benchmarks/bench_postprocess.py [--weights CKPT] [--size 346x260] [--threads 2]

Runs the network (by default the released weights from ``../shared``) over the first intervals of
a simulated checkerboard recording (normal condition, seed 0), keeps its heatmaps, then times per
interval (best of ``--repeats``, ms): the true local-maximum NMS (:func:`fedetr.detect.local_maxima`,
only the pixels above the threshold compare their windows) against the stride-1
``F.max_pool2d`` it replaces, the release's block NMS, and the whole ``Detector.keypoints``
(NMS, centroid refinement, sensor coordinates), also with the frame refinement of ``fedetr-refined``
(``frame_refinement="snap"``: ``cornerSubPix`` and the carry). It checks that both local NMS give the same mask.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import torch
import torch.nn.functional as F

from bench_kernels import best_ms  # this folder is on sys.path when a script of it runs
from fedetr.detect import Detector, local_maxima, nms_mask
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.sequence import simulate_recording

CKPT = Path(__file__).resolve().parents[1].parent / "shared" / "weights" / "fedetr_official.ckpt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default=str(CKPT))
    ap.add_argument("--size", default="346x260", help="sensor WIDTHxHEIGHT")
    ap.add_argument("--intervals", type=int, default=4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    width, height = (int(v) for v in args.size.split("x"))
    recording = simulate_recording("normal", "checkerboard", (args.intervals + 1) * 0.025, seed=0, size=(width, height))
    detector = Detector(load_model(args.weights))
    maps = [h for _, h in zip(range(args.intervals), detector.heatmaps(recording))]
    limit = math.log(detector.threshold / (1 - detector.threshold))
    rows = {"local NMS, ours": [], "local NMS, stride-1 max_pool2d": [], "block NMS (release)": [],
            "Detector.keypoints (all of it)": [], "Detector.keypoints, frame refinement (snap)": []}
    snapping = Detector(detector.model, frame_refinement="snap")
    for h in maps:
        x = h.logits.reshape(-1, 1, *h.logits.shape[-2:])
        reference = (x == F.max_pool2d(x, 9, stride=1, padding=4)) & (x > limit)
        assert torch.equal(local_maxima(x, 9, limit), reference)
        rows["local NMS, ours"].append(best_ms(lambda: local_maxima(x, 9, limit), args.repeats))
        rows["local NMS, stride-1 max_pool2d"].append(best_ms(
            lambda: (x == F.max_pool2d(x, 9, stride=1, padding=4)) & (x > limit), args.repeats))
        rows["block NMS (release)"].append(best_ms(lambda: nms_mask(h.logits, 0.95, "block", 9), args.repeats))
        rows["Detector.keypoints (all of it)"].append(best_ms(lambda: detector.keypoints(h), args.repeats))
        rows["Detector.keypoints, frame refinement (snap)"].append(best_ms(lambda: snapping.keypoints(h), args.repeats))
    above = sum(int((m.logits > limit).sum()) for m in maps) / len(maps)
    print(f"{width}x{height}, {len(maps)} intervals of 10 heatmaps, {args.threads} threads; "
          f"{above:.0f} pixels per interval above the threshold {detector.threshold}")
    print("| step | ms per interval (median over intervals) |")
    print("|---|---|")
    for name, values in rows.items():
        print(f"| {name} | {sorted(values)[len(values) // 2]:.2f} |")


if __name__ == "__main__":
    main()
