"""Time to generate the synthetic Extreme Corner benchmark (32 sequences of 10 s at 346x260).

By default one sequence per condition is generated and written (HDF5) to a temporary folder;
the total is extrapolated from the measured seconds per render time (sub-frame) of each condition
and the exact number of render times of all 32 sequences (cheap to compute from their
trajectories). ``--all`` generates every sequence instead.

    .venv/bin/python benchmarks/bench_extreme_generation.py [--all] [--cache DIR] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--all", action="store_true", help="generate all 32 sequences (no extrapolation)")
    parser.add_argument("--cache", help="cache folder to fill (default: a temporary folder, removed)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    import cv2
    import numba

    numba.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["FEDETR_CACHE"] = args.cache or tmp
        run(args.all)


def _render_times(spec) -> int:
    from fedetr.simulate.sequence import plan_recording

    return len(plan_recording(spec.condition, spec.pattern, spec.duration_s, spec.seed, spec.size)[3])


def run(generate_all: bool) -> None:
    from fedetr.simulate.benchmark import extreme_corner_specs, load_sequence, sequence_path

    specs = extreme_corner_specs()
    chosen = specs if generate_all else [next(s for s in specs if s.condition == c)
                                         for c in dict.fromkeys(s.condition for s in specs)]
    per_render = defaultdict(list)
    measured = 0.0
    print("| sequence | render times | events | Mev/s | file MB | seconds |")
    print("|---|---|---|---|---|---|")
    for spec in chosen:
        t0 = time.perf_counter()
        rec = load_sequence(spec)
        dt = time.perf_counter() - t0
        measured += dt
        n = len(rec.homographies.t_us)
        per_render[spec.condition].append(dt / n)
        size = sequence_path(spec).stat().st_size / 1e6
        print(f"| {spec.name} | {n} | {len(rec.events)} | {len(rec.events) / spec.duration_s / 1e6:.2f} | "
              f"{size:.0f} | {dt:.1f} |", flush=True)
        del rec
    if generate_all:
        total = measured
        note = "measured"
    else:
        counts = defaultdict(int)
        for spec in specs:
            counts[spec.condition] += _render_times(spec)
        total = sum(counts[c] * sum(v) / len(v) for c, v in per_render.items())
        note = f"extrapolated from {len(chosen)} sequences ({measured:.0f} s) by render-time counts"
    print(f"\nwhole benchmark (32 sequences): {total / 60:.1f} min ({note}); "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
