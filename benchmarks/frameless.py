"""FE-DeTr on recordings without frames: frame input and event window, scored with ground truth.

An event-only camera (DVXplorer, Prophesee) gives the network no frame. This drops the frames of
the synthetic Extreme Corner sequences (their homographies stay, so ground truth still scores the
tracks) and runs the pipelines of ``--pipelines`` (default ``fedetr refined``: the network's keypoints tracked by
the nearest-neighbour tracker alone, and the default ``fedetr-refined``, which without frames carries its tracks
by Lucas-Kanade flow between event surfaces, :func:`fedetr.baselines.fedetr.carry_over_surface`), with:

* frame input ``zeros`` (the paper's events-only ablation) or ``event image`` (the default:
  :func:`fedetr.events.event_image` of the window's voxel grid);
* detector steps of 25 ms (the former default) or of a fixed event count, 0.25 / 0.5 (the
  default, ``fedetr.recording.EVENTS_PER_PIXEL``) / 1 event per sensor pixel (0.1 and 2 were
  worse still on the held-out set), each at most 200 ms (``MAX_EVENT_WINDOW_US``), or 100 / 50 ms,
  or without a longest window.

Cells: ground-truth median error (px) at δt = 100 ms / share within 3 px / tracks longer than
0.1 s, per condition. The default was chosen on ``--set heldout`` (patterns and seed the
benchmark does not contain). ``--recording FILE`` instead counts, on a real recording without
frames, the keypoints per detector step and the tracks for both frame inputs. Usage::

    .venv/bin/python benchmarks/frameless.py --weights ../shared/weights/fedetr_official.ckpt [--set heldout]
    .venv/bin/python benchmarks/frameless.py --weights ../shared/weights/fedetr_official.ckpt \
        --recording ../shared/data/dvxplorer_events_only.aedat4
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import torch

from fedetr.baselines.fedetr import track_fedetr_pipelines
from fedetr.cli import parse_size
from fedetr.cli.simulate import MIN_SIZE
from fedetr.detect import Detector
from fedetr.io import read_recording
from fedetr.recording import MAX_EVENT_WINDOW_US
from fedetr.simulate.benchmark import load_sequence
from sweep_postprocessing import gt_cells, sequence_set  # benchmarks/ is on sys.path when run as a script

CONFIGS = [("zeros, 25 ms", "events-only", dict(interval_us=25_000)),
           ("zeros, 0.5 ev/px", "events-only", dict(events_per_pixel=0.5)),
           ("event image, 25 ms", None, dict(interval_us=25_000)),
           ("event image, 0.25 ev/px", None, dict(events_per_pixel=0.25)),
           ("event image, 0.5 ev/px, at most 200 ms (default)", None, dict(events_per_pixel=0.5)),
           ("event image, 1 ev/px", None, dict(events_per_pixel=1.0)),
           ("event image, 0.5 ev/px, no longest window", None, dict(events_per_pixel=0.5, max_ms=None)),
           ("event image, 0.5 ev/px, at most 100 ms", None, dict(events_per_pixel=0.5, max_ms=100)),
           ("event image, 0.5 ev/px, at most 50 ms", None, dict(events_per_pixel=0.5, max_ms=50))]
"""(label, ablation, window) per table row."""


def real_recording(path: str, weights: str | None, pipelines: list[str]) -> None:
    """Keypoints per detector step (threshold 0.8, as the default pipeline keeps) and tracks, per frame input
    and pipeline."""
    rec = read_recording(path)
    for label, ablation in (("zeros", "events-only"), ("event image (default)", None)):
        detector = Detector(weights, threshold=0.8, ablation=ablation)
        counts = [sum(len(k) for k in detector.keypoints(hm)) for hm in detector.heatmaps(rec)]
        window = detector.event_windows(rec)
        print(f"{label}: windows of {window['events_per_interval']} events, at most "
              f"{window['max_interval_us'] / 1e3:g} ms; keypoints per window {counts}")
        for p, tracks in track_fedetr_pipelines(rec, pipelines, weights=weights, ablation=ablation).items():
            _, life = tracks.lifetimes_us()
            print(f"  {p}: {tracks.n_tracks} tracks, mean life {life.mean() / 1e3 if len(life) else 0:.0f} ms")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--set", choices=("mini", "heldout"), default="heldout", dest="sequences")
    ap.add_argument("--size", default="160x120", help="WIDTHxHEIGHT of the sequences")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--recording", help="a real recording without frames (see the module docstring)")
    ap.add_argument("--pipelines", nargs="+", default=["fedetr", "refined"], choices=("fedetr", "refined"),
                    help="the pipelines to score, from one network pass per row (default: both)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.recording:
        real_recording(args.recording, args.weights, args.pipelines)
        return
    size = parse_size(args.size, minimum=MIN_SIZE)
    runs = [(spec.condition, replace(load_sequence(spec), frames=None)) for spec in sequence_set(args.sequences, size)]
    conditions = list(dict.fromkeys(c for c, _ in runs))
    print(f"{args.sequences} set without frames, {len(runs)} sequences at {args.size}; cells: GT median px @100 ms / "
          "within 3 px / tracks > 0.1 s")
    print("| frame input, window | pipeline | " + " | ".join(conditions) + " | s |")
    print("|---|---|" + "---|" * (len(conditions) + 1))
    for label, ablation, window in CONFIGS:
        t0 = time.perf_counter()
        scored = {p: [] for p in args.pipelines}
        for condition, rec in runs:
            per_pixel = window.get("events_per_pixel")
            max_ms = window.get("max_ms", MAX_EVENT_WINDOW_US / 1000)
            options = (dict(events_per_interval=round(per_pixel * rec.width * rec.height),
                            max_interval_us=None if max_ms is None else round(1000 * max_ms)) if per_pixel
                       else dict(interval_us=window["interval_us"]))
            tracks = track_fedetr_pipelines(rec, args.pipelines, weights=args.weights, ablation=ablation, **options)
            for p in args.pipelines:
                scored[p].append((condition, rec, tracks[p]))
        seconds = time.perf_counter() - t0
        for p in args.pipelines:
            print(f"| {label} | {p} | " + " | ".join(gt_cells(scored[p])) + f" | {seconds:.0f} |", flush=True)


if __name__ == "__main__":
    main()
