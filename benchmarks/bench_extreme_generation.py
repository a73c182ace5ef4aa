"""Time to generate the synthetic Extreme Corner benchmark (32 sequences of 10 s at 346x260).

By default one sequence per condition is generated and written (HDF5) to a temporary folder;
the total is extrapolated from the measured seconds per render time (sub-frame) of each condition
and the exact number of render times of all 32 sequences (cheap to compute from their
trajectories). ``--all`` generates every sequence instead. Both wall time and process CPU time
(all threads) are reported: on a machine shared with other jobs the wall time is inflated, while
the CPU time bounds what an idle machine would take (its wall time is at most its CPU time).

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
    per_render = defaultdict(list)  # condition -> [(wall s, cpu s) per render time]
    measured = [0.0, 0.0]
    print("| sequence | render times | events | Mev/s | file MB | wall s | CPU s |")
    print("|---|---|---|---|---|---|---|")
    for spec in chosen:
        t0, c0 = time.perf_counter(), time.process_time()
        rec = load_sequence(spec)
        dt, dc = time.perf_counter() - t0, time.process_time() - c0
        measured[0] += dt
        measured[1] += dc
        n = len(rec.homographies.t_us)
        per_render[spec.condition].append((dt / n, dc / n))
        size = sequence_path(spec).stat().st_size / 1e6
        print(f"| {spec.name} | {n} | {len(rec.events)} | {len(rec.events) / spec.duration_s / 1e6:.2f} | "
              f"{size:.0f} | {dt:.1f} | {dc:.1f} |", flush=True)
        del rec
    if generate_all:
        wall, cpu = measured
        note = "measured"
    else:
        counts = defaultdict(int)
        for spec in specs:
            counts[spec.condition] += _render_times(spec)
        wall = sum(counts[c] * sum(w for w, _ in v) / len(v) for c, v in per_render.items())
        cpu = sum(counts[c] * sum(u for _, u in v) / len(v) for c, v in per_render.items())
        note = f"extrapolated from {len(chosen)} sequences ({measured[0]:.0f} s) by render-time counts"
    print(f"\nwhole benchmark (32 sequences): {wall / 60:.1f} min wall, {cpu / 60:.1f} min CPU ({note}); "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
