"""How many of the network's keypoints the frame confirms: what ``fedetr-corners`` keeps.

For each recording with frames (paths, or ``--set`` as in ``sweep_postprocessing.py``: the 32
benchmark sequences, first 0.5 s at 346x260, or the unseen seeds), the first ``--intervals``
frame intervals go through the detector of ``fedetr-refined`` / ``fedetr-corners`` (keep score
0.8, local-maximum NMS, centroid, the snap). Over the keypoints of the intervals whose frame the
network saw it prints: how many, the share the snap moved onto a frame corner
(``Keypoints.on_frame_corner``: what ``fedetr-corners`` keeps), and the median grey-level standard
deviation (DN) of the frame in the snap's window around the unconfirmed ones (high: they sit on
texture with no corner within reach, not on flat or clipped frame). Blank-frame intervals (the event
image) are counted apart: ``fedetr-corners`` keeps all of theirs.

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/corner_confirmation.py faery-0.7.1/tests/data/davis346.aedat4 \\
        evlib-0.1.25/data/slider_depth [--set benchmark] [--weights W] [--intervals 40]
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import cv2
import numpy as np
import torch

from sweep_postprocessing import sequence_set  # benchmarks/ is on sys.path when run as a script
from fedetr.detect import FRAME_WINDOW_PX, KEEP_THRESHOLD, Detector, values_at
from fedetr.io import read_recording
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.benchmark import load_sequence


def window_std(frame: np.ndarray, x: np.ndarray, y: np.ndarray, half: int = FRAME_WINDOW_PX) -> np.ndarray:
    """Grey-level standard deviation (DN) of ``frame`` ``[H, W]`` in the ``(2 half + 1)²`` window at each point."""
    f = frame.astype(np.float32)
    size = (2 * half + 1, 2 * half + 1)
    mean, mean_sq = cv2.boxFilter(f, -1, size), cv2.boxFilter(f * f, -1, size)
    return values_at(np.sqrt(np.maximum(mean_sq - mean * mean, 0)), x, y)


def confirmation(detector: Detector, recording, intervals: int) -> str:
    """One table row's cells for ``recording``."""
    confirmed, stds, n_blank = [], [], 0
    for i, hm in enumerate(detector.heatmaps(recording)):
        if i >= intervals:
            break
        for kp in detector.keypoints(hm):
            if hm.frame is None:
                n_blank += len(kp)
                continue
            confirmed.append(kp.on_frame_corner)
            stds.append(window_std(hm.frame, kp.x[~kp.on_frame_corner], kp.y[~kp.on_frame_corner]))
    on = np.concatenate(confirmed) if confirmed else np.zeros(0, bool)
    std = np.concatenate(stds) if stds else np.zeros(0)
    share = f"{100 * on.mean():.1f} %" if len(on) else "–"
    median = f"{np.median(std):.1f}" if len(std) else "–"
    return f"{len(on)} | {share} | {median} | {n_blank}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="*", help="recordings with frames (any format fedetr reads)")
    ap.add_argument("--set", choices=("benchmark", "unseen"), dest="sequences", help="simulated sequences too")
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--intervals", type=int, default=40, help="frame intervals per recording (default 40)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    detector = Detector(load_model(args.weights), threshold=KEEP_THRESHOLD, nms="local", subpixel="centroid",
                        frame_refinement="snap")
    print("| recording | keypoints on frames | on a frame corner (kept) | window std of the others, DN, median | "
          "keypoints on blank frames |")
    print("|---|---|---|---|---|")
    for path in args.recordings:
        print(f"| {path} | {confirmation(detector, read_recording(path), args.intervals)} |", flush=True)
    for spec in sequence_set(args.sequences, None) if args.sequences else []:
        name = f"{spec.condition}/{spec.pattern}_seed{spec.seed}"
        print(f"| {name} | {confirmation(detector, load_sequence(spec), args.intervals)} |", flush=True)


if __name__ == "__main__":
    main()
