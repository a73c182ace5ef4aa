"""Would bfloat16 speed up the network on this CPU without changing its heatmaps?

CPUs with AVX512-BF16 (Zen 4/5, Sapphire Rapids) run oneDNN's bfloat16 convolutions about twice as
fast as float32. This script prints (1) float32 against bfloat16 time of convolutions of the
network's shapes at 346x260, channels-last, and (2) how far the released network's heatmaps move
on the reference input (5 recurrent steps, 120x160) when every convolution, linear layer and
matrix product runs in bfloat16 (``torch.autocast``; the deformable convolution stays float32, as
torchvision has no bfloat16 kernel for it), against the issue's tolerance of 1e-3, and (3) the
same with one module at a time in bfloat16 (the top two levels of the module tree).

    .venv/bin/python benchmarks/bf16_check.py [--threads 2] [--weights ../shared/weights/fedetr_official.ckpt]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch
import torchvision

from fedetr import load_model
from fedetr.detect import nms_mask

SHARED = Path(__file__).resolve().parents[2] / "shared"
CONVS = [(16, 64, 3, 1), (36, 63, 3, 1), (32, 32, 3, 1), (64, 64, 3, 1), (140, 70, 1, 10), (70, 70, 3, 10)]
"""(in channels, out channels, kernel, groups) of the timed convolutions."""


def median_ms(fn, repeats: int = 20) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def conv_speeds(height: int = 260, width: int = 346) -> None:
    print(f"convolutions at {width}x{height}, channels-last (median ms; GFLOP/s):")
    for cin, cout, k, groups in CONVS:
        conv = torch.nn.Conv2d(cin, cout, k, padding=k // 2, groups=groups).eval().to(memory_format=torch.channels_last)
        half = torch.nn.Conv2d(cin, cout, k, padding=k // 2, groups=groups).eval()
        half.load_state_dict(conv.state_dict())
        half = half.to(torch.bfloat16).to(memory_format=torch.channels_last)
        x = torch.randn(1, cin, height, width).contiguous(memory_format=torch.channels_last)
        xb = x.to(torch.bfloat16)
        with torch.inference_mode():
            t32, t16 = median_ms(lambda: conv(x)), median_ms(lambda: half(xb))
            ref = conv(x)
            err = float((half(xb).float() - ref).abs().max() / ref.abs().max())
        gflop = 2 * cin // groups * cout * k * k * height * width / 1e9
        print(f"  {cin:3d}->{cout:3d} {k}x{k} groups {groups:2d}: float32 {t32:6.2f} ms ({gflop / t32 * 1e3:4.0f}), "
              f"bfloat16 {t16:6.2f} ms ({gflop / t16 * 1e3:4.0f}), {t32 / t16:.1f}x; largest error / largest output "
              f"{err:.1e}")


DEFORM_CONV2D = torchvision.ops.deform_conv2d


def float32_deform_conv2d(x, offset, weight, bias=None, **kwargs):
    with torch.autocast("cpu", enabled=False):
        return DEFORM_CONV2D(x.float(), offset.float(), weight.float(), None if bias is None else bias.float(),
                             **kwargs)


def heat_differences(model, ref: dict) -> list[np.ndarray]:
    """``[H, W]`` heatmap differences from the reference, step by step, from a zero state."""
    model.reset_state()
    out = []
    with torch.inference_mode():
        for step in range(len(ref["frames"])):
            logits = model(torch.from_numpy(ref["frames"][step]), torch.from_numpy(ref["voxels"][step]))[0].float()
            out.append((torch.sigmoid(logits).numpy(), logits))
    return [(np.abs(heat - ref["heatmaps"][step]), logits) for step, (heat, logits) in enumerate(out)]


def in_bfloat16(module: torch.nn.Module):
    """Wrap ``module.forward`` in bfloat16 autocast (float32 out); returns the original forward."""
    forward = module.forward

    def wrapped(*args, **kwargs):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = forward(*args, **kwargs)
        return torch.utils._pytree.tree_map(lambda v: v.float() if torch.is_tensor(v) else v, out)
    module.forward = wrapped
    return forward


def reference_drift(weights: Path) -> None:
    ref = dict(np.load(SHARED / "reference" / "official_io_120x160.npz"))
    model = load_model(weights, fast=False)
    torchvision.ops.deform_conv2d = float32_deform_conv2d
    print("released network in bfloat16 autocast on the reference input (heatmaps against the release's):")
    forward = in_bfloat16(model)
    for step, (diff, logits) in enumerate(heat_differences(model, ref)):
        same = (nms_mask(logits, 0.95, "block", 9).numpy() == ref["keypoint_mask"][step].astype(bool)).mean()
        print(f"  step {step}: largest heat difference {diff.max():.3f}, {100 * (diff > 1e-3).mean():.1f} % of "
              f"pixels beyond 1e-3, block-NMS mask {100 * same:.3f} % equal")
    model.forward = forward
    print("one module at a time in bfloat16 (largest heat difference over the 5 steps):")
    for name, module in model.named_modules():
        if name and name.count(".") <= 1:
            forward = in_bfloat16(module)
            print(f"  {name:28s} {max(d.max() for d, _ in heat_differences(model, ref)):.2e}")
            module.forward = forward
    torchvision.ops.deform_conv2d = DEFORM_CONV2D


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", type=Path, default=SHARED / "weights" / "fedetr_official.ckpt")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    conv_speeds()
    reference_drift(args.weights)


if __name__ == "__main__":
    main()
