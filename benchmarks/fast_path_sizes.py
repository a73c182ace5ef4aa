"""The fast path against the release's computation at the sensor sizes users have, on simulated recordings.

Usage::

    .venv/bin/python benchmarks/fast_path_sizes.py [--sizes 346x260 640x480 1280x720] [--steps 2]

For each sensor size (WxH: DAVIS346, DVXplorer, Prophesee HD by default) a short simulated
recording (normal condition, polygons, seed 3) goes through the released weights twice, step by
step from a zero state: the fast path (``load_model(ckpt, fast=True)``) and the reference, the
faithful path (torchvision's ``deform_conv2d``, nothing fused) with torch's memory-efficient
``scaled_dot_product_attention`` instead of the explicit ``[L, S]`` attention matrix (11.8 GB at
640x480). Prints per step the largest heatmap and logit differences, the keypoints of the true
local-maximum NMS at 0.95 on both and the share of equal mask pixels, and both step times. The
test suite checks 346x260 (``tests/test_nn_checkpoint.py``); the larger sizes take minutes.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr import load_model
from fedetr.detect import nms_mask
from fedetr.events import voxel_grid
from fedetr.simulate import simulate_recording

CKPT = Path(__file__).resolve().parents[1].parent / "shared" / "weights" / "fedetr_official.ckpt"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=CKPT)
    parser.add_argument("--sizes", nargs="+", default=["346x260", "640x480", "1280x720"], help="WxH")
    parser.add_argument("--steps", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print("| size (WxH) | step | heat diff | logit diff | keypoints (fast / reference) | equal mask pixels "
          "| fast s | reference s |\n|---|---|---|---|---|---|---|---|")
    for size in args.sizes:
        width, height = map(int, size.split("x"))
        fast, reference = load_model(args.checkpoint, fast=True), load_model(args.checkpoint, fast=False)
        reference.fusion.transformer.attn.impl = "sdpa"
        rec = simulate_recording("normal", "polygons", 0.05 * (args.steps + 1), seed=3, size=(width, height))
        with torch.inference_mode():
            for step, interval in enumerate(list(rec.intervals())[:args.steps]):
                cfg = fast.config
                frame = torch.from_numpy(np.asarray(interval.frame, np.float32) / cfg.frame_scale)[None, None]
                voxel = torch.from_numpy(voxel_grid(interval.events, interval.t_start_us, interval.t_end_us,
                                                    cfg.event_bins, height=height, width=width,
                                                    convention=cfg.voxel_convention))[None]
                t0 = time.perf_counter()
                expected = reference(frame, voxel)[0]
                t1 = time.perf_counter()
                got = fast(frame, voxel)[0]
                t2 = time.perf_counter()
                masks = nms_mask(got, 0.95, "local", 9), nms_mask(expected, 0.95, "local", 9)
                heat = (torch.sigmoid(got) - torch.sigmoid(expected)).abs().max().item()
                equal = (masks[0] == masks[1]).float().mean().item()
                print(f"| {size} | {step} | {heat:.1e} | {(got - expected).abs().max().item():.1e} | "
                      f"{int(masks[0].sum())} / {int(masks[1].sum())} | {equal:.4%} | {t2 - t1:.2f} | {t1 - t0:.1f} |",
                      flush=True)


if __name__ == "__main__":
    main()
