"""Memory and time of the detector's steps over a long file: read whole, or piece by piece
(:func:`fedetr.io.stream.stream_recording`, what ``fedetr track`` and ``fedetr info`` do).

    .venv/bin/python benchmarks/bench_stream.py [--events 40000000] [--seconds 40] [--pieces 10 2] [--dir DIR]
        [--task steps|info] [--formats h5 aedat4 bag]

Random events (346x260, time-sorted) with 25 fps frames and 1 kHz IMU are written as fedetr HDF5
and AEDAT4 (LZ4) by default, or as any of ``--formats h5 aedat4 bag`` (bag: a ROS 1 bag). Each run is a fresh Python process that makes every detector step and its
10-bin voxel grid (the network's input; no network, so the reading shows), or with ``--task info``
the summary of ``fedetr info`` (:func:`fedetr.cli.info.describe`), then prints its peak
resident memory (VmHWM, which also counts the pages of the file that the reader touched: they are
reclaimable), its peak anonymous memory (sampled every 5 ms), its wall time, and the steps' count
and event total, which must equal those of the whole-file run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

from bench_io import synthetic

from fedetr.io import write_recording

_RUN = """
import sys, threading, time
anon = [0]
def sample():  # peak anonymous memory: VmHWM also counts the file's pages the reader touched (reclaimable)
    while True:
        anon[0] = max(anon[0], int([l for l in open('/proc/self/status') if l.startswith('RssAnon')][0].split()[1]))
        time.sleep(0.005)
threading.Thread(target=sample, daemon=True).start()
from fedetr.cli.info import describe
from fedetr.events import voxel_grid
from fedetr.io import read_recording
from fedetr.io.stream import stream_recording
path, piece, task = sys.argv[1], float(sys.argv[2]), sys.argv[3]
t = time.perf_counter()
rec = read_recording(path) if piece == 0 else stream_recording(path, piece_us=round(piece * 1e6))
steps = events = 0
if task == "info":
    info = describe(rec if piece == 0 else rec.pieces())
    steps, events = info["frames"], info["events"]
else:
    for step in rec.intervals():
        voxel_grid(step.events, step.t_start_us, step.t_end_us, 10, height=rec.height, width=rec.width)
        steps, events = steps + 1, events + len(step.events)
wall = time.perf_counter() - t
peak = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]
print(steps, events, wall, int(peak) / 1024, anon[0] / 1024)
"""


def run(path: Path, piece_s: float, task: str) -> tuple[int, int, float, float, float]:
    """(steps (frames with ``task`` info), events in them, wall s, peak MiB, peak anonymous MiB) of a
    fresh process; ``piece_s`` 0: the whole file."""
    out = subprocess.run([sys.executable, "-c", _RUN, str(path), str(piece_s), task], check=True, capture_output=True,
                         text=True).stdout.split()
    return int(out[0]), int(out[1]), float(out[2]), float(out[3]), float(out[4])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=40_000_000)
    ap.add_argument("--seconds", type=float, default=40.0)
    ap.add_argument("--pieces", type=float, nargs="+", default=[10.0, 2.0], help="piece lengths (s) to run")
    ap.add_argument("--dir", help="folder for the files (default: a temporary folder)")
    ap.add_argument("--task", choices=["steps", "info"], default="steps",
                    help="detector steps and voxel grids, or fedetr info's summary")
    ap.add_argument("--formats", nargs="+", choices=["h5", "aedat4", "bag"], default=["h5", "aedat4"],
                    help="files to write and read (default: h5 aedat4)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        rec = synthetic(args.events, args.seconds)
        paths = [write_recording(rec, Path(tmp) / f"r.{ext}") for ext in args.formats]
        del rec
        print(f"{args.events / 1e6:.0f} M events over {args.seconds:g} s, 346x260, 25 fps frames")
        print(f"task: {args.task}")
        print(f"| file | read | {'frames' if args.task == 'info' else 'steps'} | wall s | peak MiB (VmHWM) | "
              "peak anonymous MiB |")
        print("|---|---|---|---|---|---|")
        for path in paths:
            whole = run(path, 0, args.task)
            print(f"| {path.suffix} | whole | {whole[0]} | {whole[2]:.1f} | {whole[3]:.0f} | {whole[4]:.0f} |")
            for piece in args.pieces:
                got = run(path, piece, args.task)
                assert got[:2] == whole[:2], f"{path.suffix}, {piece} s pieces: {got[:2]} steps/events, whole {whole[:2]}"
                print(f"| {path.suffix} | {piece:g} s pieces | {got[0]} | {got[2]:.1f} | {got[3]:.0f} | {got[4]:.0f} |")


if __name__ == "__main__":
    main()
