"""Keypoints on isolated events: ``Detector(min_event_pixels=K)`` swept and scored with ground truth,
and what it drops on real recordings without frames.

Where the network's frame input is the event image (blank frames, recordings without frames), a
lone noise event or a hot pixel is a bright dot, and our shipped weights fire on it; the tracker
then chains such keypoints into tracks that do not move with the scene. By default fedetr's
pipelines keep a keypoint of an event image only if at least 5 pixels of its 5x5 window had events
in the interval (:data:`fedetr.detect.MIN_EVENT_PIXELS`: an edge crossing the window has 5). For
every K of ``--min-event-pixels`` (0: off) this prints one row of GT cells per pipeline (median px
@ 100 ms / within 3 px / tracks > 0.1 s, per condition; sets as in ``sweep_postprocessing.py``,
``--frameless`` drops the sequences' frames, as an event camera gives none), or, with
``--recordings``, per file: the keypoints of its first ``--steps`` detector steps (heat 0.8), the
share with fewer than K pixels with events, and the ``fedetr`` pipeline's tracks (all, > 0.1 s).

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/isolated_events.py --set heldout --frameless
    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/isolated_events.py --set benchmark --conditions overexposure \\
        --pipelines refined corners [--set unseen]
    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/isolated_events.py --recordings \\
        ../shared/data/dvxplorer_events_only.aedat4 ../shared/data/prophesee_gen3_evt2.raw
"""

from __future__ import annotations

import argparse
import itertools
import time
from dataclasses import replace

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.baselines.fedetr import OURS, track_fedetr_pipelines
from fedetr.detect import KEEP_THRESHOLD, Detector
from fedetr.io import read_recording
from fedetr.simulate.benchmark import CONDITIONS, load_sequence
from sweep_postprocessing import gt_cells, sequence_set  # benchmarks/ is on sys.path when run as a script


def real_recordings(paths: list[str], ks: list[int], steps: int, weights: str | None) -> None:
    print(f"| recording | keypoints (first {steps} steps) | " + " | ".join(f"K={k}: dropped, tracks" for k in ks)
          + " |")
    print("|---|---|" + "---|" * len(ks))
    for path in paths:
        rec = read_recording(path)
        detector = Detector(weights, threshold=KEEP_THRESHOLD, min_event_pixels=None)
        support = []
        for hm in itertools.islice(detector.heatmaps(rec), steps):
            if hm.event_pixels is None:
                continue  # the network saw this step's frame
            support += [hm.event_pixels_at(kp.x, kp.y) for kp in detector.keypoints(hm)]
        support = np.concatenate(support) if support else np.zeros(0, np.uint8)
        cells = []
        for k in ks:
            tracks = track_fedetr_pipelines(rec, ("fedetr",), weights=weights, min_event_pixels=k)["fedetr"]
            lives = tracks.lifetimes_us()[1]
            cells.append(f"{100 * np.mean(support < k) if len(support) else 0:.1f} %, {tracks.n_tracks} / "
                         f"{int((lives > 100_000).sum())}")
        print(f"| {path} | {len(support)} | " + " | ".join(cells) + " |", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--set", choices=("mini", "heldout", "benchmark", "unseen"), default="heldout", dest="sequences")
    ap.add_argument("--frameless", action="store_true", help="drop the sequences' frames")
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    ap.add_argument("--pipelines", nargs="+", choices=OURS, default=["fedetr"])
    ap.add_argument("--min-event-pixels", nargs="+", type=int, default=[0, 3, 5, 8], dest="ks")
    ap.add_argument("--recordings", nargs="+", help="real recordings without frames (see the module docstring)")
    ap.add_argument("--steps", type=int, default=20, help="--recordings: detector steps whose keypoints are counted")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.recordings:
        real_recordings(args.recordings, args.ks, args.steps, args.weights)
        return
    specs = [s for s in sequence_set(args.sequences, None) if s.condition in args.conditions]
    runs = [(s.condition, replace(load_sequence(s), frames=None) if args.frameless else load_sequence(s))
            for s in specs]
    conditions = list(dict.fromkeys(c for c, _ in runs))
    print(f"{args.sequences} set{' without frames' if args.frameless else ''}, {len(runs)} sequences; cells: GT median "
          "px @100 ms / within 3 px / tracks > 0.1 s")
    print("| pipeline, min_event_pixels | " + " | ".join(conditions) + " | s |")
    print("|---|" + "---|" * (len(conditions) + 1))
    for k in args.ks:
        t0 = time.perf_counter()
        scored = {p: [] for p in args.pipelines}
        for condition, rec in runs:
            out = track_fedetr_pipelines(rec, args.pipelines, weights=args.weights, min_event_pixels=k)
            for p in args.pipelines:
                scored[p].append((condition, rec, out[p]))
        seconds = time.perf_counter() - t0
        for p in args.pipelines:
            print(f"| {p}, {k} | " + " | ".join(gt_cells(scored[p])) + f" | {seconds:.0f} |", flush=True)


if __name__ == "__main__":
    main()
