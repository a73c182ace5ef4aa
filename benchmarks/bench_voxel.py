"""Voxel grid throughput: 10 M random events at 346x260, 10 bins, one thread.

    .venv/bin/python benchmarks/bench_voxel.py [--events 10000000] [--repeats 5]

Prints M events/s (best of ``--repeats``) for the compiled numpy/numba kernel, the torch version
(CPU, one thread; CUDA too when available) and a plain numpy ``bincount`` formulation for
comparison, for both conventions, and for the event surface of the same events
(:func:`fedetr.events.event_surface`, what ``fedetr-refined`` carries its tracks over on blank frames; with
``--events 14000``, about one 346x260 interval of a benchmark sequence, its ms are the cost per interval). The first call (numba compilation / cache load) is not timed.
Both wall time and process CPU time are reported (best of the repeats each): on a machine shared
with other jobs the wall time is inflated, while one-thread CPU time bounds what an idle core takes.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from fedetr.events import event_surface, voxel_grid, voxel_grid_torch  # noqa: E402
from fedetr.recording import make_events  # noqa: E402

W, H, BINS = 346, 260, 10


def bincount_voxel(events, t0, t1, bins, h, w):
    """The usual vectorised numpy formulation (released convention), for comparison."""
    t = events["t"]
    keep = (t >= t0) & (t < t1)
    ev = events[keep]
    ts = (ev["t"] - t0) * (bins / (t1 - t0)) - 0.5
    left = np.clip(np.floor(ts).astype(np.int64), 0, bins - 1)
    right = np.minimum(left + 1, bins - 1)
    wl = np.maximum(0.0, 1.0 - np.abs(left - ts))
    pol = ev["p"].astype(np.float64)
    pix = ev["y"].astype(np.int64) * w + ev["x"]
    n = bins * h * w
    out = np.bincount(left * h * w + pix, pol * wl, n) + np.bincount(right * h * w + pix, pol * (1 - wl), n)
    return out.reshape(bins, h, w).astype(np.float32)


def best(fn, repeats):
    """(best wall seconds, best CPU seconds) over ``repeats`` calls after one warm-up call."""
    fn()  # warm up
    wall, cpu = [], []
    for _ in range(repeats):
        s, c = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - s)
        cpu.append(time.process_time() - c)
    return min(wall), min(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=10_000_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    n = args.events
    rng = np.random.default_rng(0)
    t0, t1 = 0, 1_000_000
    ev = make_events(np.sort(rng.integers(t0, t1, n)), rng.integers(0, W, n), rng.integers(0, H, n),
                     rng.integers(0, 2, n))
    cols = {k: torch.from_numpy(np.ascontiguousarray(ev[k]).astype(np.int64)) for k in ("t", "x", "y", "p")}
    print(f"{n:,} events, {W}x{H}, {BINS} bins, 1 thread ({os.cpu_count()} CPUs visible)")
    rows = []
    for conv in ("released", "paper"):
        rows.append((f"numba ({conv})", best(lambda: voxel_grid(ev, t0, t1, BINS, height=H, width=W,
                                                                 convention=conv), args.repeats)))
        rows.append((f"torch CPU ({conv})", best(lambda: voxel_grid_torch(
            cols["t"], cols["x"], cols["y"], cols["p"], t0, t1, BINS, height=H, width=W, convention=conv),
            args.repeats)))
    rows.append(("numpy bincount (released)", best(lambda: bincount_voxel(ev, t0, t1, BINS, H, W), args.repeats)))
    rows.append(("event surface", best(lambda: event_surface(ev, t1, (t1 - t0) / 4, (W, H)), args.repeats)))
    if torch.cuda.is_available():
        gpu = {k: v.cuda() for k, v in cols.items()}

        def cuda_run():  # CPU time is meaningless here (the host waits for the GPU)
            voxel_grid_torch(gpu["t"], gpu["x"], gpu["y"], gpu["p"], t0, t1, BINS, height=H, width=W)
            torch.cuda.synchronize()

        rows.append(("torch CUDA (released)", best(cuda_run, args.repeats)))
    print(f"{'':<28} {'wall':>17}   {'per CPU-second':>17}")
    for name, (sec, cpu) in rows:
        print(f"{name:<28} {n / sec / 1e6:8.1f} M events/s  {n / cpu / 1e6:8.1f} M events/s  "
              f"({sec * 1e3:6.1f} ms wall, {cpu * 1e3:6.1f} ms CPU)")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
