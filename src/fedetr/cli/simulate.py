"""``fedetr simulate``: a synthetic planar-scene recording with ground truth, or the synthetic benchmark."""

from __future__ import annotations

import argparse

from fedetr.cli import parse_size

HELP = "Simulate a planar scene (events, frames, ground-truth homographies) to an HDF5 file."

_CONDITIONS = ("normal", "overexposure", "dark", "hdr", "blur")

MIN_SIZE = 8
"""Smallest sensor side (pixels) the simulator accepts."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--condition", choices=_CONDITIONS, default="normal",
                        help="lighting / exposure situation (default: normal)")
    parser.add_argument("--pattern", default="checkerboard",
                        help="scene: checkerboard, polygons, blobs, lines, a scikit-image photograph "
                             "(camera, astronaut, ...) or an image file (default: checkerboard)")
    parser.add_argument("--duration", type=float, default=2.0, help="length in seconds (default: 2)")
    parser.add_argument("--seed", type=int, default=0, help="random seed: same seed, same file (default: 0)")
    parser.add_argument("--size", default="346x260", help="sensor WIDTHxHEIGHT in pixels (default: 346x260)")
    parser.add_argument("--no-noise", action="store_true",
                        help="no event noise, threshold mismatch, refractory period or frame noise")
    parser.add_argument("-o", "--output", help="output recording: .h5 (with the ground truth), or .aedat4, .bag, "
                        "an EC folder (without it)")
    parser.add_argument("--gt-tracks", metavar="TRACKS",
                        help="also write EC-style ground-truth tracks (.txt id t x y, .csv or .h5): Shi-Tomasi "
                             "corners of the frame a quarter of the way in, moved by the true homography to every "
                             "later frame (for fedetr track --points and fedetr eval --gt-tracks)")
    parser.add_argument("--benchmark", choices=("full", "mini"),
                        help="instead: generate the synthetic Extreme Corner benchmark into the cache "
                             "($FEDETR_CACHE, default ~/.cache/fedetr)")


def run(args: argparse.Namespace) -> int:
    import sys

    from fedetr.errors import ConfigError

    if args.benchmark:
        from tqdm import tqdm

        from fedetr.simulate.benchmark import extreme_corner_specs, load_sequence, sequence_path

        specs = extreme_corner_specs(mini=args.benchmark == "mini")
        for spec in tqdm(specs, desc="benchmark", unit="seq", disable=None):
            load_sequence(spec, progress=True)
        print(f"{len(specs)} sequences in {sequence_path(specs[0]).parent}")
        return 0
    if not args.output:
        raise ConfigError("give -o/--output FILE.h5 (or --benchmark)")
    if args.gt_tracks:
        from fedetr.io.tracks import track_format

        track_format(args.gt_tracks)  # a bad extension fails before the simulation
    if args.duration <= 0:
        raise ConfigError(f"--duration must be positive, got {args.duration}")
    from fedetr.io import write_recording
    from fedetr.io.stream import file_homographies
    from fedetr.simulate.sequence import simulate_recording

    rec = simulate_recording(args.condition, args.pattern, args.duration, args.seed, parse_size(args.size, minimum=MIN_SIZE),
                             noise=not args.no_noise, progress=sys.stderr.isatty())
    path = write_recording(rec, args.output)
    truth = (f"{len(rec.homographies.t_us)} ground-truth homographies" if file_homographies(path) is not None
             else "no ground truth (only .h5 files hold it)")
    print(f"{path}: {len(rec.events)} events, {len(rec.frames)} frames, {truth} over {args.duration:g} s")
    if args.gt_tracks:
        from fedetr.io.tracks import write_tracks
        from fedetr.metrics import frame_corner_tracks

        gt = frame_corner_tracks(rec)
        print(f"{write_tracks(gt, args.gt_tracks)}: {gt.n_tracks} ground-truth tracks, {len(gt)} rows")
    return 0
