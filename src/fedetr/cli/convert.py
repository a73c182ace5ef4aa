"""``fedetr convert``: a recording in any format fedetr reads, written in one it writes."""

from __future__ import annotations

import argparse

from fedetr.cli import add_recording_argument, add_time_range_arguments, time_range

HELP = "Convert a recording (any format fedetr reads) to fedetr HDF5, AEDAT4, a ROS bag or an EC folder."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_recording_argument(parser)
    parser.add_argument("-o", "--output", required=True,
                        help="output: .h5/.hdf5 (fedetr; keeps ground-truth homographies), .aedat4, .bag (ROS 1), "
                             ".db3/.mcap (one ROS 2 storage file), or a path without extension (an EC folder)")
    add_time_range_arguments(parser, "convert")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fedetr.errors import FedetrError
    from fedetr.io import read_recording, write_recording

    if Path(args.output).resolve() == Path(args.input).resolve():
        raise FedetrError("the output is the input file", args.output)
    t0, t1 = time_range(args)
    rec = read_recording(args.input, t_start_us=t0, t_end_us=t1, relative=True, camera=args.camera)
    path = write_recording(rec, args.output)  # atomic: nothing is left at the output on a failure
    frames = 0 if rec.frames is None else len(rec.frames)
    imu = 0 if rec.imu is None else len(rec.imu)
    print(f"{path}: {len(rec.events):,} events, {frames} frames, {imu} IMU samples ({rec.width}x{rec.height})")
    return 0
