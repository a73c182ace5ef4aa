"""AEDAT 2.0 (jAER) reads: a DAVIS346 file with events, global-shutter APS frames and IMU samples,
read whole, in ranges (25 ms, 1 s, near the end) and piece by piece, with each read's peak memory.

    .venv/bin/python benchmarks/bench_aedat2.py [--seconds 10] [--events-per-s 1000000] [--fps 25] [--dir DIR]

The file is written here with numpy by the bit fields of the AEDAT 2.0 description (as
tests/test_io_aedat2.py writes its files): random events, frames of random 10-bit levels (two APS
reads per pixel), a 1 kHz IMU. Each read runs in a fresh process (its peak resident memory is that
process's, the interpreter and imports included); times are wall seconds of the read alone.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

W, H = 346, 260
HEADER = b"#!AER-DAT2.0\r\n# AEChip: eu.seebetter.ini.chips.davis.Davis346B\r\n# Timestamps tick is 1 us\r\n"


def write_file(path: Path, seconds: float, events_per_s: float, fps: float) -> int:
    """Write the benchmark file; returns its record count."""
    rng = np.random.default_rng(0)
    span = int(seconds * 1e6)
    n = int(seconds * events_per_s)
    t = [np.sort(rng.integers(0, span, n))]
    a = [((H - 1 - rng.integers(0, H, n)) << 22) | ((W - 1 - rng.integers(0, W, n)) << 12)
         | (rng.integers(0, 2, n) << 11)]
    cols, rows = np.meshgrid(np.arange(W - 1, -1, -1), np.arange(H - 1, -1, -1), indexing="ij")
    base = (1 << 31) | (rows.ravel() << 22) | (cols.ravel() << 12)
    for start in np.arange(0, span - 2 * W * H // 10, 1e6 / fps).astype(np.int64):
        level = rng.integers(0, 500, W * H)
        a.append(np.concatenate([base | 600, base | (1 << 10) | (600 - level)]))
        t.append(start + np.arange(2 * W * H) // 10)  # 10 reads per µs
    imu_t = np.arange(0, span, 1000)
    codes = np.arange(7)
    a.append(np.tile((1 << 31) | (codes << 28) | 0xC00 | (100 << 12), len(imu_t)))
    t.append(np.repeat(imu_t, 7))
    a, t = np.concatenate(a), np.concatenate(t)
    order = np.argsort(t, kind="stable")
    table = np.empty(len(t), dtype=[("a", ">u4"), ("t", ">i4")])
    table["a"], table["t"] = a[order], t[order]
    path.write_bytes(HEADER + table.tobytes())
    return len(table)


def _read(path: str, how: str) -> None:
    """One read in this process: prints ``{"seconds", "events", "frames", "peak_mib"}`` as JSON (the
    peak from ``VmHWM``: ``ru_maxrss`` would keep the writing parent's, from before the exec)."""
    from fedetr.io import read_recording
    from fedetr.io.stream import stream_recording

    started = time.perf_counter()
    if how == "whole":
        recs = [read_recording(path)]
    elif how == "pieces":
        recs = list(stream_recording(path).pieces())
    else:
        start, length = (float(v) for v in how.split(":"))
        recs = [read_recording(path, t_start_us=int(start * 1e6), t_end_us=int((start + length) * 1e6),
                               relative=True)]
    seconds = time.perf_counter() - started
    print(json.dumps({"seconds": round(seconds, 3), "events": sum(len(r.events) for r in recs),
                      "frames": sum(0 if r.frames is None else len(r.frames.images) for r in recs),
                      "peak_mib": round(_peak_kib() / 1024)}))


def _peak_kib() -> int:
    """This process's peak resident memory (KiB), from ``/proc/self/status``."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc/self/status")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--events-per-s", type=float, default=1e6)
    ap.add_argument("--fps", type=float, default=25.0)
    ap.add_argument("--dir", default=None)
    ap.add_argument("--read", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.read:
        _read(*args.read)
        return
    with tempfile.TemporaryDirectory(dir=args.dir) as folder:
        path = Path(folder) / "davis346.aedat"
        records = write_file(path, args.seconds, args.events_per_s, args.fps)
        print(f"{path.stat().st_size / 2**20:.0f} MiB, {records:,} records ({args.seconds:g} s, "
              f"{args.events_per_s:g} events/s, {args.fps:g} frames/s of 2 x {W * H} APS reads, 1 kHz IMU)")
        print("| read | seconds | events | frames | peak MiB |\n|---|---|---|---|---|")
        end = args.seconds - 0.5
        for label, how in (("whole file", "whole"), ("25 ms range at 5 s", "5:0.025"), ("1 s range at 5 s", "5:1"),
                           (f"25 ms range at {end:g} s", f"{end}:0.025"), ("stream_recording pieces", "pieces")):
            out = subprocess.run([sys.executable, __file__, "--read", str(path), how], capture_output=True, text=True,
                                 check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"| {label} | {r['seconds']} | {r['events']:,} | {r['frames']} | {r['peak_mib']} |")


if __name__ == "__main__":
    main()
