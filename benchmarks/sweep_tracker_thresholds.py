"""How the default pipeline's ground-truth scores depend on its keep / birth thresholds (mini benchmark).

The network runs once per sequence; each (keep, birth) pair then re-runs NMS and the tracker on the
same heatmaps. Prints, per condition, the GT median error at δt = 100 ms (px) and the number of
tracks longer than 0.1 s.

    .venv/bin/python benchmarks/sweep_tracker_thresholds.py --weights ../shared/weights/fedetr_official.ckpt
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import torch

from fedetr.detect import Detector
from fedetr.metrics import gt_metrics
from fedetr.nn.checkpoint import load_model
from fedetr.harness import BENCHMARK_INTERVAL_US
from fedetr.simulate.benchmark import extreme_corner_specs, load_sequence
from fedetr.track import Tracker, Tracks, concat_rows

PAIRS = [(0.8, 0.95), (0.8, 0.9), (0.6, 0.85), (0.5, 0.95), (0.5, 0.8), (0.3, 0.9)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    model = load_model(args.weights)
    sequences = []
    for spec in extreme_corner_specs(mini=True):
        rec = load_sequence(spec)
        det = Detector(model, threshold=min(k for k, _ in PAIRS), nms="local", subpixel="centroid")
        sequences.append((spec.condition, rec, det, list(det.heatmaps(rec))))
    print("| keep | birth | " + " | ".join(f"{c} median px / tracks > 0.1 s" for c, *_ in sequences) + " |")
    print("|---|---|" + "---|" * len(sequences))
    for keep, birth in PAIRS:
        cells = []
        for _, rec, det, heatmaps in sequences:
            det.threshold = keep
            tracker = Tracker("fedetr", keep_score=keep, birth_score=birth)
            rows = [tracker.update(kp.x, kp.y, kp.t, kp.score) for hm in heatmaps for kp in det.keypoints(hm)]
            gt = gt_metrics([Tracks(concat_rows(rows), rec.sensor_size)], [rec], interval_us=BENCHMARK_INTERVAL_US)
            median = gt["per_delta_t"][str(4 * BENCHMARK_INTERVAL_US)]["median_px"]
            cells.append(("–" if median is None else f"{median:.2f}") + f" / {gt['n_tracks_longer']}")
        print(f"| {keep} | {birth} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
