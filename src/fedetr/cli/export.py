"""``fedetr export``: write one recurrent step of the network as an ONNX graph (fixed size)."""

from __future__ import annotations

import argparse

HELP = "Export the network (one recurrent step, state in and out) as an ONNX graph for a fixed image size."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("-o", "--output", required=True, help="output .onnx file")
    parser.add_argument("--weights", help="checkpoint (the released .ckpt or ours; default: the shipped weights)")
    parser.add_argument("--size", default="346x260", help="image size WIDTHxHEIGHT in pixels (default: 346x260)")
    parser.add_argument("--opset", type=int, default=18, help="ONNX opset, >= 16 (default: 18)")


def run(args: argparse.Namespace) -> int:
    from fedetr.cli import parse_size
    from fedetr.nn.checkpoint import load_model
    from fedetr.nn.export import export_onnx

    width, height = parse_size(args.size, minimum=16)
    model = load_model(args.weights)
    path = export_onnx(model, args.output, height, width, opset=args.opset)
    print(f"wrote {path} ({width}x{height}; inputs frame, voxel, h, c [1, {model.config.fused_channels}, "
          f"{height}, {width}]; outputs logits, h_next, c_next)")
    return 0
