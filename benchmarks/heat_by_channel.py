"""How a network's heat depends on the heatmap channel (the instant inside the frame interval).

For each condition of the mini benchmark (polygons, seed 0, 0.5 s at 160x120), over intervals
4..14 (after the recurrent state has warmed up), prints per channel 0..N-1: the mean number of
pixels per heatmap above ``--threshold``, and the 90 % quantile of the logits at the 9x9 local
maxima. The paper's tracker (12 ms window) needs detections in most channels (2.5 ms apart at
25 ms frames); a network whose heat passes the threshold in a few channels only leaves gaps.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/heat_by_channel.py [--weights PATH] [--conditions dark ...]
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.detect import DETECTION_THRESHOLD, Detector, nms_mask
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.benchmark import CONDITIONS, extreme_corner_specs, load_sequence

FIRST, LAST = 4, 14
"""The intervals measured (inclusive)."""


def channel_stats(detector: Detector, recording, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """``(mean pixels above threshold [N], q90 of local-max logits [N])`` over intervals FIRST..LAST."""
    above, peaks = [], []
    for i, hm in enumerate(detector.heatmaps(recording)):
        if i < FIRST:
            continue
        logits = hm.logits
        above.append((torch.sigmoid(logits) > threshold).flatten(1).sum(1).numpy())
        mask = nms_mask(logits, threshold=1e-6, mode="local")   # every local maximum
        peaks.append([logits[k][mask[k]].numpy() for k in range(len(logits))])
        if i >= LAST:
            break
    levels = np.array([np.quantile(np.concatenate([p[k] for p in peaks]), 0.9) for k in range(len(peaks[0]))])
    return np.mean(above, axis=0), levels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--threshold", type=float, default=DETECTION_THRESHOLD)
    ap.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=CONDITIONS)
    args = ap.parse_args()
    model = load_model(args.weights)
    print(f"weights {args.weights or 'shipped'}; per channel 0..N-1, intervals {FIRST}..{LAST}")
    for spec in extreme_corner_specs(mini=True):
        if spec.condition not in args.conditions:
            continue
        above, levels = channel_stats(Detector(model), load_sequence(spec), args.threshold)
        print(f"{spec.condition:>12}  pixels > {args.threshold}: {' '.join(f'{v:5.0f}' for v in above)}")
        print(f"{'':>12}  q90 peak logit:  {' '.join(f'{v:5.2f}' for v in levels)}")


if __name__ == "__main__":
    main()
