"""The first run's cost: numba compiles fedetr's kernels once, then loads them from its cache.

Times two CLI commands in fresh processes with an empty ``NUMBA_CACHE_DIR``, then again with the
cache filled: ``fedetr info`` on an AEDAT4 file (the AEDAT4 decoder) and ``fedetr track`` on a
short synthetic AEDAT4 recording with frames (voxel grid, network kernels, tracker; the decoder is
cached by then).

    .venv/bin/python benchmarks/bench_first_run.py [--aedat4 ../shared/data/dvxplorer_events_only.aedat4]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fedetr.io import write_recording
from fedetr.recording import Frames, Recording, make_events

FEDETR = [sys.executable, "-c", "import sys; from fedetr.cli import main; sys.exit(main())"]


def synthetic(path: Path) -> Path:
    """0.1 s at 64x48: 4 frames, 20,000 events."""
    rng = np.random.default_rng(0)
    t = np.sort(rng.integers(0, 100_000, 20_000))
    events = make_events(t, rng.integers(0, 64, t.size), rng.integers(0, 48, t.size), rng.integers(0, 2, t.size))
    ends = 25_000 * np.arange(1, 5)
    frames = Frames(rng.integers(0, 256, (4, 48, 64), dtype=np.uint8), ends - 5_000, ends)
    return write_recording(Recording(events=events, sensor_size=(64, 48), frames=frames), path)


def timed(args: list[str], env: dict) -> float:
    start = time.perf_counter()
    subprocess.run(FEDETR + args, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aedat4", type=Path, default=Path(__file__).parents[1] / "../shared/data/dvxplorer_events_only.aedat4")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rec = synthetic(tmp / "short.aedat4")
        env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "numba_cache"))
        commands = {"fedetr info FILE.aedat4": ["info", str(args.aedat4)],
                    "fedetr track short.aedat4 (shipped weights)": ["track", str(rec), "-o", str(tmp / "t.csv")]}
        print(f"{'command':<46} {'empty cache s':>14} {'filled cache s':>15}")
        for name, cmd in commands.items():
            cold, warm = timed(cmd, env), timed(cmd, env)
            print(f"{name:<46} {cold:14.1f} {warm:15.1f}")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
