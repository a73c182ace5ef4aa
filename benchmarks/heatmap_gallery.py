"""Side-by-side heatmaps of several weights on one mini-benchmark sequence (docs/images/heatmaps_dark.png).

One channel of one interval per weights file, grey = sigmoid heat, red dots = keypoints above
``--threshold`` after local-maximum NMS; panels left to right in ``--weights`` order ("shipped" =
the packaged weights).

    .venv/bin/python benchmarks/heatmap_gallery.py --weights ../shared/weights/fedetr_official.ckpt \\
        runs/cpu_128x96_700/fedetr.pt runs/cpu_128x96/fedetr.pt shipped --out docs/images/heatmaps_dark.png

(the 700-step weights: the same run stopped with ``--max-steps 700``).
"""

from __future__ import annotations

import argparse
import itertools

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import cv2
import numpy as np

from fedetr.atomic import atomic_output
from fedetr.detect import Detector
from fedetr.nn.checkpoint import load_model
from fedetr.simulate.benchmark import extreme_corner_specs, load_sequence


def panel(weights: str | None, recording, interval: int, channel: int, threshold: float) -> np.ndarray:
    """``[H, W, 3]`` uint8 BGR: the heat of ``channel`` at ``interval`` with its keypoints in red."""
    detector = Detector(load_model(weights), threshold=threshold)
    heatmaps = next(itertools.islice(detector.heatmaps(recording), interval, None))
    keypoints = detector.keypoints(heatmaps)[channel]
    image = cv2.cvtColor((heatmaps.heat[channel] * 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for x, y in zip(keypoints.x, keypoints.y):
        cv2.circle(image, (int(round(float(x))), int(round(float(y)))), 2, (0, 0, 255), -1)
    return image


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", nargs="+", required=True, help="checkpoint paths, or 'shipped'")
    ap.add_argument("--condition", default="dark")
    ap.add_argument("--interval", type=int, default=10)
    ap.add_argument("--channel", type=int, default=9)
    ap.add_argument("--threshold", type=float, default=0.8)
    ap.add_argument("--out", required=True, help="output .png")
    args = ap.parse_args()
    spec = next(s for s in extreme_corner_specs(mini=True) if s.condition == args.condition)
    recording = load_sequence(spec)
    panels = [panel(None if w == "shipped" else w, recording, args.interval, args.channel, args.threshold)
              for w in args.weights]
    gap = np.full((recording.height, 4, 3), 255, np.uint8)
    strip = np.concatenate([p for pair in zip(panels, [gap] * len(panels)) for p in pair][:-1], axis=1)
    strip = cv2.resize(strip, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    with atomic_output(args.out) as tmp:
        cv2.imwrite(str(tmp), strip)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
