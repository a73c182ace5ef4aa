"""``fedetr train``: self-supervised training of the detector on simulated streams."""

from __future__ import annotations

import argparse

from fedetr.errors import ConfigError

HELP = "train the detector from a YAML config (self-supervised, simulated data; resumable, multi-GPU)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", default="default",
                        help="YAML config file, or a packaged config name: default, cpu, tiny (default: default)")
    parser.add_argument("--out", default="runs/fedetr", help="output folder for checkpoints, logs and weights")
    parser.add_argument("--resume", nargs="?", const=True, default=False, metavar="CKPT",
                        help="continue from OUT/checkpoints/last.ckpt, or from the Lightning checkpoint CKPT")
    parser.add_argument("--weights", help="where to export the final weights (default OUT/fedetr.pt)")
    parser.add_argument("--accelerator", help="cpu, gpu, auto, ... (overrides trainer.accelerator)")
    parser.add_argument("--devices", help="devices per node: a count, 'auto' or a list like 0,1")
    parser.add_argument("--num-nodes", type=int, help="number of nodes for multi-node DDP")
    parser.add_argument("--strategy", help="Lightning strategy: auto, ddp, ddp_spawn, ...")
    parser.add_argument("--precision", help="32-true, 16-mixed, bf16-mixed, ...")
    parser.add_argument("--max-steps", type=int, help="stop after this many optimiser steps (all epochs together)")
    parser.add_argument("--threads", type=int, help="torch CPU threads per process (0: torch's default)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (for logs and batch jobs)")
    parser.add_argument("--export-only", action="store_true",
                        help="do not train: export OUT/checkpoints/last.ckpt (or --resume CKPT, also a fedetr weights file to "
                             "re-calibrate) to --weights")
    parser.add_argument("--calibrate", metavar="KEEP/BIRTH",
                        help="with --export-only: rescale the logits so that the detector's default thresholds (keep "
                             "0.8, birth 0.95) select what heat KEEP / BIRTH selected, e.g. 0.35/0.42")


def _devices(value: str | None):
    if value is None or value == "auto":
        return value
    if value.isdigit() or (value.startswith("-") and value[1:].isdigit()):
        return int(value)
    return value


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fedetr.cli import parse_threshold_pair
    from fedetr.train.config import load_config
    from fedetr.train.run import LAST_CHECKPOINT, export_weights, train, with_trainer_overrides

    if args.calibrate is not None and not args.export_only:
        raise ConfigError("--calibrate needs --export-only")
    if args.export_only:
        ckpt = Path(args.resume) if isinstance(args.resume, str) else Path(args.out) / LAST_CHECKPOINT
        pair = None if args.calibrate is None else parse_threshold_pair(args.calibrate, "--calibrate")
        path = export_weights(ckpt, args.weights or Path(args.out) / "fedetr.pt", pair)
        print(f"exported {ckpt} to {path}")
        return 0

    config = with_trainer_overrides(load_config(args.config), accelerator=args.accelerator,
                                    devices=_devices(args.devices), num_nodes=args.num_nodes, strategy=args.strategy,
                                    precision=args.precision, max_steps=args.max_steps, threads=args.threads,
                                    progress_bar=False if args.no_progress else None)
    result = train(config, args.out, resume=args.resume, weights=args.weights)
    if result.weights is not None:  # process 0 of a multi-process run
        print(f"trained {result.global_step} steps in {result.seconds:.0f} s; weights: {result.weights}; "
              f"resume point: {result.checkpoint}")
    return 0
