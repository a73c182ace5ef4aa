"""Training throughput: optimiser steps per second of `fedetr train` (the real Lightning step).

Default: the shipped weights' setting (configs/cpu.yaml: 128x96, 2 streams, 1 window per step) on
the CPU, for 1 and 2 torch threads. On a GPU: ``--accelerator gpu --config default``.

    .venv/bin/python benchmarks/bench_train.py [--config cpu] [--steps 6] [--threads 1 2] [--accelerator cpu]

Simulation is excluded (the batches are made first); the first step (warm-up) is not timed.
"""

from __future__ import annotations

import argparse
import os
import time
from itertools import islice

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import lightning as L
import torch
from torch.utils.data import DataLoader

from fedetr.train.config import load_config
from fedetr.train.data import StreamLoader
from fedetr.train.module import FedetrTrainModule


class _Timer(L.Callback):
    def __init__(self):
        self.starts = []

    def on_train_batch_start(self, trainer, *args):
        if trainer.strategy.root_device.type == "cuda":
            torch.cuda.synchronize()
        self.starts.append(time.perf_counter())


def steps_per_second(config, batches, accelerator: str, threads: int) -> float:
    torch.set_num_threads(threads)
    L.seed_everything(0, verbose=False)
    timer = _Timer()
    trainer = L.Trainer(accelerator=accelerator, devices=1, max_epochs=1, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, callbacks=[timer],
                        precision=config.trainer.precision)
    trainer.fit(FedetrTrainModule(config), train_dataloaders=DataLoader(batches, batch_size=None))
    if trainer.strategy.root_device.type == "cuda":
        torch.cuda.synchronize()
    end = time.perf_counter()
    times = timer.starts[1:] + [end]
    return (len(times) - 1) / (times[-1] - times[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="cpu")
    parser.add_argument("--steps", type=int, default=6, help="timed steps (plus one warm-up)")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--accelerator", default="cpu")
    args = parser.parse_args()
    config = load_config(args.config)
    d = config.data
    corners = config.pretrain.corners if config.in_pretrain(0) else None
    batches = list(islice(StreamLoader(d, seed=0, epoch=0, raw_frames=config.raw_frames(0), corners=corners),
                          args.steps + 1))
    batches = (batches * (args.steps + 1))[: args.steps + 1]
    print(f"config {args.config}: {d.width}x{d.height}, batch {d.batch_size} streams x {d.steps} windows, "
          f"accelerator {args.accelerator}, load average {os.getloadavg()[0]:.1f}")
    for threads in args.threads:
        rate = steps_per_second(config, batches, args.accelerator, threads)
        windows = rate * d.batch_size * d.steps
        print(f"threads {threads}: {rate:.3f} steps/s ({1 / rate:.1f} s/step, {windows:.2f} windows/s)")


if __name__ == "__main__":
    main()
