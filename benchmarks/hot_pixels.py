"""Hot pixels on real recordings: how many tracks sit on them, with the detector's filter and without.

A hot pixel fires far more events than the pixels around it (a DVXplorer's at about 1 kHz, their
neighbours at a few Hz). On a recording without frames the network's frame input is the event
image, where a hot pixel is a bright dot. For each recording and weights file this prints the hot
pixels :meth:`fedetr.recording.Recording.hot_pixels` finds, then runs the default ``fedetr``
pipeline with the filter (the default) and without it (``hot_pixels=None``, ``fedetr track
--keep-hot-pixels``): tracks, rows, and tracks whose mean position lies within 2 px of a hot
pixel. The default filter also re-judges every later 2 s (:class:`fedetr.events.HotPixelFilter`);
``first 2 s`` is the filter with the first judgement alone (a fixed mask). For recordings longer
than 2 s a second table lists each 2 s span's hot pixels and how many of them the first span
already had. Usage::

    .venv/bin/python benchmarks/hot_pixels.py ../shared/data/*.aedat4 ../shared/data/*.raw \
        --weights default ../shared/weights/fedetr_official.ckpt [--duration S]
"""

from __future__ import annotations

import argparse
import time

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.baselines.fedetr import track_fedetr
from fedetr.events import HOT_PIXEL_SPAN_US, hot_pixels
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


def span_masks(rec) -> list[np.ndarray]:
    """The hot pixels of each :data:`~fedetr.events.HOT_PIXEL_SPAN_US` of ``rec`` from its first event."""
    t = rec.events["t"]
    if not len(t):
        return []
    starts = range(int(t[0]), int(t[-1]) + 1, HOT_PIXEL_SPAN_US)
    return [hot_pixels(rec.events_between(lo, lo + HOT_PIXEL_SPAN_US), rec.sensor_size) for lo in starts]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+")
    parser.add_argument("--weights", nargs="+", default=["default"],
                        help="checkpoints; 'default' is the shipped weights")
    parser.add_argument("--duration", type=float, default=None, help="read only the first S seconds")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    read_recording(args.recordings[0]).hot_pixels()  # OpenCV's first call loads it: not timed
    spans = {}
    print("| recording | weights | hot pixels (first 2 s / any 2 s) | filter | tracks | rows | tracks on hot pixels "
          "| s |")
    print("|---|---|---|---|---|---|---|---|")
    for path in args.recordings:
        end = None if args.duration is None else round(args.duration * 1e6)
        rec = read_recording(path, t_start_us=0 if end else None, t_end_us=end, relative=True)
        t0 = time.perf_counter()
        mask = rec.hot_pixels()
        found_s = time.perf_counter() - t0
        spans[path] = span_masks(rec)
        hot_xy = np.argwhere(np.logical_or.reduce([mask, *spans[path]]))[:, ::-1]
        for weights in args.weights:
            for label, option in (("on (default)", "auto"), ("first 2 s", mask), ("off", None)):
                t0 = time.perf_counter()
                tracks = track_fedetr(rec, weights=None if weights == "default" else weights, hot_pixels=option)
                print(f"| {path.split('/')[-1]} | {weights.split('/')[-1]} | {mask.sum()} / {len(hot_xy)} "
                      f"(found in {found_s * 1e3:.1f} ms) | {label} | {tracks.n_tracks} | {len(tracks)} | "
                      f"{on_hot_pixels(tracks, hot_xy)} | {time.perf_counter() - t0:.1f} |", flush=True)
    print("\n| recording | 2 s span | hot pixels | of them hot in the first span |")
    print("|---|---|---|---|")
    for path, masks in spans.items():
        for k, m in enumerate(masks[1:], 1):
            print(f"| {path.split('/')[-1]} | {k} | {m.sum()} | {(m & masks[0]).sum()} |")


if __name__ == "__main__":
    main()
