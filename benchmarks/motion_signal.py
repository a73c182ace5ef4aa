"""What the frame-instant warp loss sees on 128x96 training windows (docs/MODEL_CARD.md, "Fine-tuning the motion path").

For simulated training windows (``configs`` data settings below, seed 11) it prints the scene's
motion between a window's first and last (frame) instant, and per weights file: each instant's
highest heat (mean over windows) and :func:`fedetr.train.losses.frame_instant_warp_loss` of the
network's own heatmaps against that of its frame-instant heat copied to every instant (a network
that holds its keypoints still), on the raw heat and at a logit calibration, and how much of the true
motion the deformable steps' mean tap offsets carry (``Σ o·f / Σ |f|²`` over steps and pixels, 1 when
they sample along the motion, 0 when not) with :func:`fedetr.train.losses.offset_flow_loss`.

    .venv/bin/python benchmarks/motion_signal.py [--weights W ...] [--calibrate 0.375/0.45] [--batches 8]

The losses see the trained logits: a fedetr file's own calibration is undone (as
``initialise_from`` does for fine-tuning), then ``--calibrate`` maps them for the calibrated columns.
The released checkpoint's logits already are at the detector's scale: read its raw columns.
"""

from __future__ import annotations

import argparse

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.detect import threshold_calibration
from fedetr.nn import FeDeTr, FeDeTrConfig
from fedetr.nn.checkpoint import DEFAULT_WEIGHTS, load_model, read_checkpoint
from fedetr.train.config import DataConfig
from fedetr.train.data import StreamLoader
from fedetr.train.losses import deformable_step_motion, frame_instant_warp_loss, mean_tap_offsets, offset_flow_loss
from fedetr.train.module import initialise_from


def raw_network(path: str) -> FeDeTr:
    """The weights' trained logits: fedetr files with their calibration undone, the release as it is."""
    if read_checkpoint(path)[2]:
        return load_model(path, fast=False)
    model = FeDeTr(FeDeTrConfig())
    initialise_from(model, path)
    return model.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", nargs="+", default=[str(DEFAULT_WEIGHTS)])
    ap.add_argument("--calibrate", default="0.375/0.45", help="KEEP/BIRTH of the calibrated losses")
    ap.add_argument("--batches", type=int, default=8)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    calibration = threshold_calibration(*(float(v) for v in args.calibrate.split("/")))
    data = DataConfig(height=96, width=128, batch_size=2, steps=4, batches_per_epoch=args.batches,
                      frames_per_video=[200, 3000], num_workers=0, max_flow_px=0.2)

    def windows():
        return StreamLoader(data, seed=11, epoch=1, raw_frames=46, rank=0, world_size=1, start=0)

    corners = np.array([[x, y, 1.0] for x in (0, 127) for y in (0, 95)] + [[64, 48, 1.0]])
    motion = []
    for batch in windows():
        for a in batch["homography"].flatten(0, 1).numpy():  # [N, 3, 3] per window
            p = corners @ (a[0] @ np.linalg.inv(a[-1])).T
            motion.append(np.hypot(*(p[:, :2] / p[:, 2:] - corners[:, :2]).T).mean())
    print(f"motion from the first to the frame instant: median {np.median(motion):.2f} px, "
          f"90th percentile {np.percentile(motion, 90):.2f} px ({len(motion)} windows)")
    print("| weights | highest heat per instant (calibrated) | warp loss raw: network / held | calibrated: network / held "
          "| offsets: share of the motion, offset_flow_loss (px) |")
    print("|---|---|---|---|---|")
    for path in args.weights:
        model = raw_network(path)
        captured = []
        model.head.offsets.register_forward_hook(lambda module, inputs, out: captured.append(out))
        peaks, losses = torch.zeros(10), {key: [] for key in ("raw", "raw held", "cal", "cal held", "flow")}
        count, along, squared = 0, 0.0, 0.0
        with torch.no_grad():
            for batch in windows():
                model.reset_state()
                for t in range(batch["first"].shape[1]):
                    if bool(batch["first"][:, t].any()):
                        model.reset_state(batch["first"][:, t])
                    captured.clear()
                    logits = model(batch["frame"][:, t], batch["voxel"][:, t])
                    if t == 0:  # the recurrent state's first window
                        continue
                    a = batch["homography"][:, t]
                    losses["flow"].append(float(offset_flow_loss(captured[0], a)))
                    for offset, flow in zip(captured[0], deformable_step_motion(a, *logits.shape[-2:])):
                        along += float((mean_tap_offsets(offset) * flow).sum())
                        squared += float(flow.square().sum())
                    held = logits[:, -1:].expand_as(logits)
                    h = batch["homography"][:, t:t + 1]
                    for key, l in (("raw", logits), ("raw held", held)):
                        losses[key].append(float(frame_instant_warp_loss(l, h)))
                        losses[key.replace("raw", "cal")].append(float(frame_instant_warp_loss(l, h, calibration)))
                    peaks += torch.sigmoid(logits * calibration[0] + calibration[1]).amax(dim=(2, 3)).sum(0)
                    count += logits.shape[0]
        mean = {k: np.mean(v) for k, v in losses.items()}
        heat = " ".join(f"{float(v) / count:.2f}" for v in peaks)
        print(f"| {path} | {heat} | {mean['raw']:.3f} / {mean['raw held']:.3f} | {mean['cal']:.3f} / {mean['cal held']:.3f} "
              f"| {along / squared:.2f}, {mean['flow']:.3f} |")


if __name__ == "__main__":
    main()
