"""The synthetic Extreme Corner benchmark (Table I with ground-truth columns) for every method.

Full run (32 sequences of 10 s at 346x260, all methods, released weights)::

    .venv/bin/python benchmarks/extreme_benchmark.py --out results/extreme \\
        --weights ../shared/weights/fedetr_official.ckpt

A documented subset, e.g. the CI mini variant (4 x 0.5 s at 160x120)::

    .venv/bin/python benchmarks/extreme_benchmark.py --mini --out results/extreme_mini \\
        --weights ../shared/weights/fedetr_official.ckpt

Any ``fedetr benchmark`` option is accepted (``--conditions``, ``--limit``, ``--duration``,
``--size``, ``--methods``). The machine load is printed, since the timings depend on it.
"""

from __future__ import annotations

import os
import platform
import sys
import time

from fedetr.cli import main

if __name__ == "__main__":
    argv = sys.argv[1:]
    if not any(a == "--methods" for a in argv):
        argv += ["--methods", "fedetr", "fedetr-paper", "fedetr-release", "fedetr-events-only",
                 "fedetr-frames-only", "shitomasi-lk", "xfeat"]
    print(f"{platform.node()} {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}", flush=True)
    t0 = time.perf_counter()
    rc = main(["benchmark", *argv])
    print(f"wall time {time.perf_counter() - t0:.0f} s, load average "
          f"{' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    sys.exit(rc)
