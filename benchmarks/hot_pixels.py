"""Hot pixels on real recordings: how many tracks sit on them, with the detector's filter and without.

A hot pixel fires far more events than the pixels around it (a DVXplorer's at about 1 kHz, their
neighbours at a few Hz). On a recording without frames the network's frame input is the event
image, where a hot pixel is a bright dot. For each recording and weights file this prints the hot
pixels :meth:`fedetr.recording.Recording.hot_pixels` finds, then runs the default ``fedetr``
pipeline with the filter (the default) and without it (``hot_pixels=None``, ``fedetr track
--keep-hot-pixels``): tracks, rows, and tracks whose mean position lies within 2 px of a hot
pixel. Usage::

    .venv/bin/python benchmarks/hot_pixels.py ../shared/data/*.aedat4 ../shared/data/*.raw \
        --weights default ../shared/weights/fedetr_official.ckpt
"""

from __future__ import annotations

import argparse
import time

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.baselines.fedetr import track_fedetr
from fedetr.io import read_recording

NEAR_PX = 2.0


def on_hot_pixels(tracks, hot_xy: np.ndarray) -> int:
    """Tracks whose mean position lies within :data:`NEAR_PX` of one of ``hot_xy`` ``[K, 2]`` (x, y)."""
    rows = tracks.rows
    if not len(hot_xy):
        return 0
    near = 0
    for track_id in np.unique(rows["id"]):
        mine = rows[rows["id"] == track_id]
        near += np.hypot(*(hot_xy - (mine["x"].mean(), mine["y"].mean())).T).min() < NEAR_PX
    return int(near)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+")
    parser.add_argument("--weights", nargs="+", default=["default"],
                        help="checkpoints; 'default' is the shipped weights")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    read_recording(args.recordings[0]).hot_pixels()  # OpenCV's first call loads it: not timed
    print("| recording | weights | hot pixels | filter | tracks | rows | tracks on hot pixels | s |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.recordings:
        rec = read_recording(path)
        t0 = time.perf_counter()
        mask = rec.hot_pixels()
        found_s = time.perf_counter() - t0
        hot_xy = np.argwhere(mask)[:, ::-1]
        for weights in args.weights:
            for label, option in (("on (default)", "auto"), ("off", None)):
                t0 = time.perf_counter()
                tracks = track_fedetr(rec, weights=None if weights == "default" else weights, hot_pixels=option)
                print(f"| {path.split('/')[-1]} | {weights.split('/')[-1]} | {len(hot_xy)} "
                      f"(found in {found_s * 1e3:.1f} ms) | {label} | {tracks.n_tracks} | {len(tracks)} | "
                      f"{on_hot_pixels(tracks, hot_xy)} | {time.perf_counter() - t0:.1f} |", flush=True)


if __name__ == "__main__":
    main()
