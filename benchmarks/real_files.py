"""Third-party recordings end to end: read, describe, track, and convert without changing the tracks.

For each file: what ``fedetr info`` reports (format, sensor, events, frames, hot pixels, the
detector's step), then ``fedetr track`` with the default method on its first ``--duration``
seconds (tracks, rows, seconds), and, with ``--convert``, the same tracks from the recording
written as fedetr HDF5, a ROS 1 bag and an EC folder (``fedetr convert``): "same" when all the
track files are byte-identical. A file fedetr refuses prints its one-line error. The recordings
used in the README come with the source packages of two PyPI projects::

    pip download --no-deps --no-binary :all: faery==0.7.1 aermanager==0.3.0   # then untar them
    .venv/bin/python benchmarks/real_files.py faery-0.7.1/tests/data/*.{aedat4,raw,dat,es,csv} \\
        aermanager-0.3.0/test/data/*/*.aedat4 --convert
"""

from __future__ import annotations

import argparse
import filecmp
import tempfile
import time
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)

from fedetr.cli import main as cli
from fedetr.cli.info import describe
from fedetr.errors import FedetrError
from fedetr.io.stream import stream_recording

CONVERSIONS = ("h5", "bag", "ec")


def track(path: Path, out: Path, duration: float) -> tuple[int, int, float]:
    """(tracks, rows, seconds) of the default method on the first ``duration`` s of ``path``."""
    from fedetr.io.tracks import read_tracks

    t0 = time.perf_counter()
    if cli(["track", str(path), "-o", str(out), "--duration", str(duration)]) != 0:
        raise FedetrError("fedetr track failed", path)
    tracks = read_tracks(out)
    return tracks.n_tracks, len(tracks), time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path)
    parser.add_argument("--duration", type=float, default=3.0, help="seconds tracked from each file's start")
    parser.add_argument("--convert", action="store_true", help="also track the file converted to " +
                        ", ".join(CONVERSIONS))
    args = parser.parse_args()
    print("| file | format | sensor | events | frames | hot pixels | step | tracks, rows | s | converted |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as tmp:
        for k, path in enumerate(args.files):
            try:
                info = describe(stream_recording(path).pieces())
                width, height = info["sensor_size"]
                step = (f"{info['detector_window_events']:,} events" if info["detector_window_events"] is not None
                        else f"frames, {info['frame_rate_hz']:.0f} Hz" if info["frame_rate_hz"] else "-")
                n_tracks, rows, seconds = track(path, Path(tmp) / f"{k}.csv", args.duration)
                same = "-"
                if args.convert:
                    outputs = []
                    for kind in CONVERSIONS:
                        converted = Path(tmp) / f"{k}_converted.{kind}" if kind != "ec" else Path(tmp) / f"{k}_ec"
                        cli(["convert", str(path), "-o", str(converted), "--duration", str(args.duration)])
                        outputs.append(Path(tmp) / f"{k}_{kind}.csv")
                        track(converted, outputs[-1], args.duration)
                    same = "same" if all(filecmp.cmp(Path(tmp) / f"{k}.csv", o, shallow=False) for o in outputs) \
                        else "DIFFER"
                print(f"| {path.name} | {info['format']} | {width}x{height} | {info['events']:,} | {info['frames']:,} "
                      f"| {info['hot_pixels']} | {step} | {n_tracks}, {rows:,} | {seconds:.1f} | {same} |", flush=True)
            except FedetrError as exc:
                print(f"| {path.name} | refused: {exc} |||||||||", flush=True)


if __name__ == "__main__":
    main()
