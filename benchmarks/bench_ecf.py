"""Reading an ECF-compressed Metavision HDF5 file without Prophesee's plugin (:mod:`fedetr.io.ecf`).

    .venv/bin/python benchmarks/bench_ecf.py [--events 10000000] [--chunk 16384] [--repeats 3] [--evlib SO]

Writes a 1280x720 Metavision event file of ``--events`` events over 10 s in chunks of ``--chunk``
events (ECF blocks from the test's encoder, the three (y, x, p) layouts in turn, each block's
first time stamp shifted per chunk), then times ``read_recording`` of the whole file and of a
25 ms and a 1 s range (best of ``--repeats``; wall and process CPU), and prints the file size in
bytes per event.

``--evlib SO``: also decode each layout's block with evlib's Rust ECF decoder
(``formats.test_prophesee_ecf_decode`` of the wheel's ``_evlib*.so``, an implementation
independent of ours) and print whether its events equal the block's source events.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))  # the test's ECF encoder, one implementation
from test_io_ecf import MODES, _ecf_hdf5_blocks, ecf_encode  # noqa: E402

from fedetr.io import read_recording  # noqa: E402
from fedetr.io.ecf import CD_DTYPE  # noqa: E402


def block_events(n: int, span_us: int, seed: int) -> np.ndarray:
    """``n`` random 1280x720 events over ``span_us`` µs, sorted, starting at t = 0."""
    rng = np.random.default_rng(seed)
    ev = np.zeros(n, CD_DTYPE)
    ev["t"] = np.sort(rng.integers(0, span_us, n))
    ev["t"] -= ev["t"][0]
    ev["y"], ev["x"], ev["p"] = rng.integers(0, 720, n), rng.integers(0, 1280, n), rng.integers(0, 2, n)
    return ev


def timed(fn, repeats: int):
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        out = fn()
        best_wall, best_cpu = min(best_wall, time.perf_counter() - wall), min(best_cpu, time.process_time() - cpu)
    return out, best_wall, best_cpu


def evlib_check(so: Path, blocks: dict[str, tuple[np.ndarray, bytes]]) -> None:
    import importlib.util

    spec = importlib.util.spec_from_file_location("_evlib", so)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for mode, (ev, data) in blocks.items():
        theirs = np.array(module.formats.test_prophesee_ecf_decode(data, False), dtype=np.int64)  # x, y, p +-1, t
        same = (len(theirs) == len(ev) and all(np.array_equal(theirs[:, i], ev[k]) for i, k in ((0, "x"), (1, "y"),
                                                                                            (3, "t")))
                and np.array_equal(theirs[:, 2] > 0, ev["p"] > 0))
        print(f"evlib's decoder, {mode} block of {len(ev)} events: {'equal' if same else 'DIFFERENT'}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=10_000_000)
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--evlib", type=Path, help="evlib's _evlib*.so, to cross-check the blocks")
    args = ap.parse_args()
    chunks = -(-args.events // args.chunk)
    chunk_span = 10_000_000 // chunks
    blocks = {}
    for k, mode in enumerate(MODES):
        ev = block_events(args.chunk, chunk_span, k)
        blocks[mode] = ev, ecf_encode(ev, mode)
    if args.evlib:
        evlib_check(args.evlib, blocks)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rec.hdf5"
        start = time.perf_counter()
        t0s = 1_000_000 + np.arange(chunks, dtype=np.int64) * chunk_span
        _ecf_hdf5_blocks(path, chunks * args.chunk, args.chunk,
                         [blocks[MODES[k % 3]][1] for k in range(chunks)], t0s, geometry="1280x720")
        size = path.stat().st_size
        print(f"{chunks * args.chunk} events in {chunks} chunks: written in {time.perf_counter() - start:.1f} s, "
              f"{size / (chunks * args.chunk):.2f} bytes per event")
        rec, wall, cpu = timed(lambda: read_recording(path), args.repeats)
        print(f"read whole: {wall:.2f} s wall / {cpu:.2f} s CPU ({len(rec.events) / wall / 1e6:.1f} M events/s)")
        for seconds in (0.025, 1.0):
            lo = 5_000_000
            part, wall, cpu = timed(lambda: read_recording(path, t_start_us=lo, t_end_us=lo + int(seconds * 1e6)),
                                    args.repeats)
            print(f"read a {seconds * 1e3:g} ms range: {wall:.3f} s wall / {cpu:.3f} s CPU ({len(part.events)} events)")


if __name__ == "__main__":
    main()
