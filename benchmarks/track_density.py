"""Why a method keeps as many long tracks as it does: detection density and track life, read from
the run store of ``fedetr benchmark`` (``OUT/runs/<method>/<sequence>.h5``; nothing is re-run).

Per condition and method, pooled over the stored sequences, prints:

* ``pts/instant``: mean number of track rows per time instant that has rows (FE-DeTr: keypoints
  per heatmap that joined or started a track; frame methods: live tracks per frame);
* ``tracks`` and how many lived longer than 0.1 s and 1 s; the mean track life (s);
* ``reborn``: the share of tracks that die more than 0.2 s before the sequence ends and are
  followed, within ``--gap-ms`` (60 ms), by a new track born within ``--radius-px`` (5 px) of the
  dead track's position extrapolated with its last velocity. A high share means the association
  loses tracks that the detector still sees; a low one, that the detections themselves stopped.

    .venv/bin/python benchmarks/track_density.py results/extreme/runs [--methods fedetr shitomasi-lk]
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from fedetr.io.tracks import read_tracks
from fedetr.simulate.benchmark import CONDITIONS
from fedetr.track import Tracks

TAIL_US = 200_000
"""Deaths this close to the sequence's last row are not counted as deaths (µs)."""


def track_stats(tracks: Tracks, gap_us: int, radius_px: float) -> dict[str, float]:
    """Counts of one track set: rows, instants, tracks, long tracks, summed life (s), deaths, rebirths."""
    rows = tracks.rows[np.lexsort((tracks.rows["t"], tracks.rows["id"]))]
    _, first = np.unique(rows["id"], return_index=True)
    last = np.r_[first[1:] - 1, len(rows) - 1]
    t, x, y = rows["t"], rows["x"].astype(np.float64), rows["y"].astype(np.float64)
    life_s = (t[last] - t[first]) / 1e6
    # velocity over the last <= 8 rows of each track (px/µs)
    back = np.maximum(first, last - 8)
    span = np.maximum(t[last] - t[back], 1)
    vx, vy = (x[last] - x[back]) / span, (y[last] - y[back]) / span
    births = np.argsort(t[first], kind="stable")
    birth_t = t[first][births]
    dying = np.flatnonzero(t[last] < t.max() - TAIL_US)
    reborn = 0
    for i in dying:
        lo, hi = np.searchsorted(birth_t, [t[last[i]] + 1, t[last[i]] + gap_us + 1])
        cand = first[births[lo:hi]]
        if len(cand):
            dt = t[cand] - t[last[i]]
            d = np.hypot(x[cand] - x[last[i]] - vx[i] * dt, y[cand] - y[last[i]] - vy[i] * dt)
            reborn += bool((d < radius_px).any())
    return dict(rows=len(rows), instants=len(np.unique(t)), tracks=len(first), long=int((life_s > 0.1).sum()),
                very_long=int((life_s > 1.0).sum()), life_s=float(life_s.sum()), deaths=len(dying), reborn=reborn)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path, help="a benchmark's OUT/runs folder")
    ap.add_argument("--methods", nargs="+", help="default: every method folder in run_dir")
    ap.add_argument("--gap-ms", type=float, default=60.0)
    ap.add_argument("--radius-px", type=float, default=5.0)
    args = ap.parse_args()
    methods = args.methods or sorted(p.name for p in args.run_dir.iterdir() if p.is_dir())
    print(f"{'condition':13s} {'method':15s} {'seqs':>4s} {'pts/instant':>11s} {'tracks':>7s} {'>0.1 s':>7s} "
          f"{'>1 s':>6s} {'life s':>6s} {'reborn':>6s}")
    for condition in CONDITIONS:
        for method in methods:
            total: dict[str, float] = defaultdict(float)
            files = sorted((args.run_dir / method).glob(f"{condition}_*.h5"))
            for path in files:
                for key, value in track_stats(read_tracks(path), int(args.gap_ms * 1000), args.radius_px).items():
                    total[key] += value
            if not files:
                continue
            print(f"{condition:13s} {method:15s} {len(files):4d} {total['rows'] / total['instants']:11.1f} "
                  f"{int(total['tracks']):7d} {int(total['long']):7d} {int(total['very_long']):6d} "
                  f"{total['life_s'] / total['tracks']:6.2f} {total['reborn'] / max(total['deaths'], 1):6.2f}")


if __name__ == "__main__":
    main()
