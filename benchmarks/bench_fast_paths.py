"""What each compiled path of the fast model saves, measured in one process against its torch layers.

    .venv/bin/python benchmarks/bench_fast_paths.py [--size 260x346] [--pairs 25] [--checkpoint PATH]

A fused model (:meth:`fedetr.nn.model.FeDeTr.fuse`) hands five parts of its forward to compiled
kernels, each behind a flag: the ConvLSTM update, the CMT block's norms, the IRFFN (one pass),
the output head's tail and the offset predictors' grouped conv. For each, the module that holds it runs on its own input (recorded from one
network step on seeded inputs, released weights) with the flag on and off, interleaved ``--pairs``
times, so that a noisy host slows both alike. Prints the median and fastest ms of each and in how
many pairs the compiled path was faster. 2 threads.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

import fedetr

CHECKPOINT = Path(__file__).resolve().parents[2] / "shared" / "weights" / "fedetr_official.ckpt"
PATHS = [  # (label, module timed, module holding the flag, flag)
    ("ConvLSTM update", "head.recurrent", "head.recurrent", "compiled_update"),
    ("CMT norms and sums", "fusion.transformer", "fusion.transformer", "compiled_norms"),
    ("IRFFN in one pass", "fusion.transformer.ffn", "fusion.transformer.ffn", "compiled"),
    ("output head tail (with SE scale and residual)", "head.output", "head.output", "compiled_tail"),
    ("offset predictors' grouped conv (planar)", "head.offsets", "head.offsets", "compiled_conv"),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="260x346", help="HxW")
    parser.add_argument("--pairs", type=int, default=25)
    parser.add_argument("--checkpoint", type=Path, default=CHECKPOINT)
    args = parser.parse_args()
    torch.set_num_threads(2)
    h, w = (int(v) for v in args.size.split("x"))
    model = fedetr.load_model(args.checkpoint, fast=True)
    modules = dict(model.named_modules())
    g = torch.Generator().manual_seed(0)
    frame, voxel = torch.rand(1, 1, h, w, generator=g), torch.randn(1, 10, h, w, generator=g) * 0.3
    inputs = {}
    hooks = [modules[name].register_forward_pre_hook(lambda m, a, name=name: inputs.setdefault(name, a))
             for _, name, _, _ in PATHS]
    with torch.no_grad():
        model(frame, voxel)  # records each module's input (and compiles the kernels)
        for hook in hooks:
            hook.remove()
        print(f"{w}x{h}, 2 threads, {args.pairs} interleaved pairs")
        print("| compiled path | module | compiled: median / fastest ms | torch: median / fastest ms "
              "| compiled faster in |")
        print("|---|---|---|---|---|")
        for label, name, owner, flag in PATHS:
            module, holder = modules[name], modules[owner]
            state = model.recurrent_state
            times = {True: [], False: []}
            for _ in range(args.pairs):
                for on in (True, False):
                    setattr(holder, flag, on)
                    model.recurrent_state = state  # the ConvLSTM steps from the same state each time
                    start = time.perf_counter()
                    module(*inputs[name])
                    times[on].append((time.perf_counter() - start) * 1e3)
            setattr(holder, flag, True)
            wins = sum(a < b for a, b in zip(times[True], times[False]))
            on, off = times[True], times[False]
            print(f"| {label} | `{name}` | {statistics.median(on):.1f} / {min(on):.1f} "
                  f"| {statistics.median(off):.1f} / {min(off):.1f} | {wins} of {args.pairs} |")


if __name__ == "__main__":
    main()
