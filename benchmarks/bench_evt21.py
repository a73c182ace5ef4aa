"""Read speed of a Prophesee EVT 2.1 file (fedetr's own decoder, :mod:`fedetr.io.evt21`).

Writes a synthetic 1280x720 EVT 2.1 file (2 M CD words of random 32-pixel masks, about 16 M events
over 10 s, with its TIME_HIGH words) into a temporary folder and times ``read_recording`` of it
after one warm-up read (numba's compilation). Usage::

    .venv/bin/python benchmarks/bench_evt21.py [--words 2000000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fedetr.io import read_recording


def synthetic_words(n: int, seed: int = 0) -> np.ndarray:
    """``n`` CD words (uint64) in time order over 10 s, a TIME_HIGH word before each new high part."""
    rng = np.random.default_rng(seed)
    u = np.uint64
    t = np.sort(rng.integers(0, 10_000_000, n)).astype(u)
    mask = rng.integers(0, 1 << 32, n, dtype=u) & rng.integers(0, 1 << 32, n, dtype=u)
    mask[mask == 0] = 1
    cd = (rng.integers(0, 2, n).astype(u) << u(60)) | ((t & u(63)) << u(54)) \
        | (rng.integers(0, 1248, n).astype(u) << u(43)) | (rng.integers(0, 720, n).astype(u) << u(32)) | mask
    high = t >> u(6)
    new = np.r_[True, high[1:] != high[:-1]]
    words = np.empty(n + int(new.sum()), u)
    at = np.arange(n) + np.cumsum(new)
    words[at] = cd
    words[at[new] - 1] = (u(8) << u(60)) | (high[new] << u(32))
    return words


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--words", type=int, default=2_000_000)
    args = parser.parse_args()
    path = Path(tempfile.mkdtemp()) / "synthetic.raw"
    path.write_bytes(b"% evt 2.1\n% format EVT21;height=720;width=1280\n% end\n"
                     + synthetic_words(args.words).astype("<u8").tobytes())
    read_recording(path, t_end_us=1000)  # compiles the decoder
    t0 = time.perf_counter()
    rec = read_recording(path)
    seconds = time.perf_counter() - t0
    print(f"{len(rec.events):,} events ({path.stat().st_size / 1e6:.1f} MB) read in {seconds:.2f} s: "
          f"{len(rec.events) / seconds / 1e6:.1f} M events/s")


if __name__ == "__main__":
    main()
