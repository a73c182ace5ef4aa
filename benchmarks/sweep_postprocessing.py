"""How the ``fedetr`` pipeline's ground-truth scores depend on its post-processing: keep / birth
thresholds, the sub-pixel refinement, the frame refinement (``fedetr-refined``) with its corner
births, its sharp-corner continuation and its raw rows on frame corners, ``fedetr-corners`` with
other tracker settings on blank-frame intervals, how both carry their tracks over event surfaces on
blank-frame intervals (``--sweep carry``), how the frame refinement filters its corners with the flow
from the previous frame (``--sweep corner-weight``), the tracker's gate and memory, or the offline track
smoother (``Tracks.smoothed``, also applied to Shi-Tomasi+LK's tracks for comparison). The network
runs once per sequence; each setting then re-runs NMS, refinement and the tracker on the same heatmaps.
Prints, per condition, the GT median error at δt = 100 ms (px), the share of pairs within 3 px and the
number of tracks longer than 0.1 s.

Sequence sets: ``mini`` (the CI benchmark: polygons, seed 0) or ``heldout`` (the three other
patterns with seed 1, which no default was chosen on), 0.5 s each, at ``--size`` (160x120); or
``benchmark``: all 32 sequences of the Extreme Corner benchmark, their first 0.5 s at its own
346x260 (the sequences of ``fedetr benchmark --duration 0.5``; about 2.5 GB of heatmaps in memory);
or ``unseen``: the same conditions and patterns with seeds 2 and 3 (the benchmark's are 0 and 1),
kept for confirming a choice made on the others.

    .venv/bin/python benchmarks/sweep_postprocessing.py --weights ../shared/weights/fedetr_official.ckpt \\
        --sweep subpixel --set heldout
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Iterable

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np
import torch

from fedetr.baselines.fedetr import (CORNER_KEEP_THRESHOLD, CORNER_THRESHOLD, CORNERS_WINDOW_US, birth_scores,
                                     carry_over_surface, tracked_keypoints)
from fedetr.baselines.klt import track_shitomasi_lk
from fedetr.cli import parse_size, parse_threshold_pair
from fedetr.cli.simulate import MIN_SIZE
from fedetr.detect import SURFACE_BLUR_PX, SURFACE_TAU_SHARE, Detector, Heatmaps
from fedetr.events import event_surface
from fedetr.harness import BENCHMARK_INTERVAL_US
from fedetr.metrics import gt_metrics
from fedetr.nn.checkpoint import load_model
from fedetr.recording import Recording
from fedetr.simulate.benchmark import CONDITIONS, PATTERNS, SequenceSpec, extreme_corner_specs, load_sequence
from fedetr.track import Tracker, Tracks, concat_rows

THRESHOLDS = [(0.8, 0.95), (0.8, 0.9), (0.6, 0.85), (0.5, 0.95), (0.5, 0.8), (0.3, 0.9)]
"""(keep, birth) pairs of ``--sweep thresholds``."""
SUBPIXEL = [("none", None, 3), ("parabola", "parabola", 3), ("centroid 5x5", "centroid", 2),
            ("centroid 7x7 (default)", "centroid", 3), ("centroid 9x9", "centroid", 4)]
"""(label, mode, centroid radius) of ``--sweep subpixel``; the radius matters for the centroid only."""
FRAME = [("off (fedetr)", None, 7, 2.0), ("snap, window 5 px, shift <= 1.5 px", "snap", 5, 1.5),
         ("snap, window 7 px, shift <= 2 px", "snap", 7, 2.0),
         ("snap, window 9 px, shift <= 2.5 px (fedetr-refined's)", "snap", 9, 2.5),
         ("snap, window 11 px, shift <= 3 px", "snap", 11, 3.0),
         ("shift, window 9 px, shift <= 2.5 px", "shift", 9, 2.5)]
"""(label, frame refinement mode, ``cornerSubPix`` window half-size px, largest shift px) of ``--sweep frame``
(every keypoint with birth 0.95)."""
BIRTHS = [("fedetr, birth 0.95", None, 0.95, None), ("snap, birth 0.95", "snap", 0.95, None),
          ("snap, birth 0.9 for every keypoint", "snap", 0.9, None), ("snap, corner births 0.9", "snap", 0.95, 0.9),
          ("snap, corner births 0.85 (fedetr-refined)", "snap", 0.95, 0.85),
          ("snap, corner births 0.8", "snap", 0.95, 0.8)]
"""(label, frame refinement, birth, birth of keypoints on a frame corner) of ``--sweep births`` (keep 0.8)."""
CORNER_KEEP = [("corner keep off (0.8)", None, {}), ("corner keep 0.7", 0.7, {}),
               ("corner keep 0.6 (fedetr-refined's)", 0.6, {}), ("corner keep 0.5", 0.5, {}),
               ("corner keep 0.6, isotropy >= 0.5", 0.6, {"SHARP_CORNER_ISOTROPY": 0.5}),
               ("corner keep 0.6, no isotropy gate", 0.6, {"SHARP_CORNER_ISOTROPY": 0.0}),
               ("corner keep 0.6, no blur gate", 0.6, {"SHARP_CORNER_MAX_BLUR_PX": np.inf}),
               ("corner keep 0.6, no gates", 0.6, {"SHARP_CORNER_ISOTROPY": 0.0, "SHARP_CORNER_MAX_BLUR_PX": np.inf})]
"""(label, lowest heat of keypoints on a sharp frame corner that continue a track, :mod:`fedetr.detect` constants
set for the row) of ``--sweep corner-keep``: ``fedetr-refined`` (snap, keep 0.8, corner births 0.85) and, with
``--corners``, ``fedetr-corners``."""
TRACKER = [("3 px / 60 ms (default)", {}), ("2.5 px", {"radius_px": 2.5}), ("2 px", {"radius_px": 2.0}),
           ("40 ms", {"window_us": 40_000}), ("30 ms", {"window_us": 30_000}),
           ("2 px / 30 ms", {"radius_px": 2.0, "window_us": 30_000})]
"""(label, :class:`~fedetr.track.Tracker` options) of ``--sweep tracker``: gate radius and memory."""
BLANK = [("fedetr-corners, nearest-neighbour tracker on blank frames", {}),
         ("blank: memory 10 ms", {"window_us": 10_000}),
         ("blank: memory 15 ms", {"window_us": 15_000}), ("blank: memory 30 ms", {"window_us": 30_000}),
         ("blank: memory 90 ms (as on frames)", {"window_us": 90_000}),
         ("blank: keep 0.9 / birth 0.98", {"keep": 0.9, "birth": 0.98}),
         ("blank: keep 0.85 / birth 0.97", {"keep": 0.85, "birth": 0.97}),
         ("blank: gate 2 px", {"radius_px": 2.0}), ("blank: gate 1.5 px", {"radius_px": 1.5})]
"""(label, settings on blank-frame intervals) of ``--sweep blank``: ``fedetr-corners`` (corner births 0.85, only
keypoints on a frame corner where the network saw a frame, 90 ms memory there) tracking the intervals whose frame was
blank (the event image) with the nearest-neighbour tracker, as it did before it carried its tracks over event
surfaces there (``--sweep carry``), with another tracker memory (µs), gate (px) or keep / birth score there; their
defaults are 60 ms, 3 px, 0.8 / 0.95."""
CARRY = [("nearest-neighbour tracker (no carry)", None, {}), ("carried over event surfaces (default)", {}, {}),
         ("carried, surfaces recomputed as the default",
          {"tau_share": SURFACE_TAU_SHARE, "blur_px": SURFACE_BLUR_PX}, {}),
         ("carried, tau 0.1 of the interval", {"tau_share": 0.1, "blur_px": SURFACE_BLUR_PX}, {}),
         ("carried, tau 0.2 of the interval", {"tau_share": 0.2, "blur_px": SURFACE_BLUR_PX}, {}),
         ("carried, tau 0.4 of the interval", {"tau_share": 0.4, "blur_px": SURFACE_BLUR_PX}, {}),
         ("carried, tau 1.5 of the interval", {"tau_share": 1.5, "blur_px": SURFACE_BLUR_PX}, {}),
         ("carried, blur 0.7 px", {"tau_share": SURFACE_TAU_SHARE, "blur_px": 0.7}, {}),
         ("carried, blur 1.5 px", {"tau_share": SURFACE_TAU_SHARE, "blur_px": 1.5}, {}),
         ("carried, window 15 px", {}, {"window_px": 15}), ("carried, window 31 px", {}, {"window_px": 31}),
         ("carried, forward-backward 0.5 px", {}, {"fb_threshold_px": 0.5}),
         ("carried, forward-backward 2 px", {}, {"fb_threshold_px": 2.0})]
"""(label, event surface settings, :func:`~fedetr.baselines.fedetr.carry_over_surface` options) of ``--sweep carry``:
``fedetr-refined`` and ``fedetr-corners`` on the intervals whose frame is blank. Surface settings None: not carried
(the nearest-neighbour tracker there, as before); empty: the detector's own surfaces; else recomputed from the
interval's events without the pixels the detector found hot, with that time constant (share of the interval) and
blur (px)."""
CORNER_ROWS = [("filtered rows (the tracker's 8 ms)", False, {}), ("raw rows on frame corners (default)", True, {}),
               ("filtered, 4 ms", False, {"smoothing_us": 4_000.0}),
               ("filtered, none (0 ms)", False, {"smoothing_us": 0.0})]
"""(label, rows of keypoints on a frame corner where they are, :class:`~fedetr.track.Tracker` options) of
``--sweep corner-rows``, each for ``fedetr-refined`` (snap, keep 0.8, corner births 0.85, corner keep 0.6) and
``fedetr-corners``."""
CORNER_WEIGHTS = [("corner weight 1 (cornerSubPix alone, before)", 1.0, 1.0), ("corner weight 0.5", 0.5, 1.0),
                  ("corner weight 0.25, gate 1 px (default)", 0.25, 1.0), ("corner weight 0.1", 0.1, 1.0),
                  ("corner weight 0.25, gate 0.5 px", 0.25, 0.5), ("corner weight 0.25, gate 2 px", 0.25, 2.0),
                  ("corner weight 0.25, no gate", 0.25, np.inf)]
"""(label, ``Detector.frame_corner_weight``, :data:`fedetr.detect.FRAME_FLOW_GATE_PX`) of ``--sweep corner-weight``:
how much of a snapped frame corner's position is its own against the previous frame's corner carried by Lucas-Kanade
flow, and how far apart the two may lie for the flow to count, for ``fedetr-refined`` and ``fedetr-corners``."""
SMOOTHING = [("online filter only (default)", 0.0, 2), ("+ offline 10 ms", 10_000.0, 2), ("+ offline 20 ms", 20_000.0, 2),
             ("+ offline 40 ms", 40_000.0, 2), ("+ offline 40 ms, linear", 40_000.0, 1)]
"""(label, σ µs, degree) of ``--sweep smoothing``: :meth:`~fedetr.track.Tracks.smoothed` after the tracker."""


def sequence_set(name: str, size: tuple[int, int] | None) -> list[SequenceSpec]:
    if name in ("benchmark", "unseen"):
        seeds = None if name == "benchmark" else (2, 3)
        return [replace(spec, duration_s=0.5, **({} if size is None else {"size": size}))
                for spec in extreme_corner_specs(seeds=seeds)]
    size = size or (160, 120)
    patterns, seed = (["polygons"], 0) if name == "mini" else ([p for p in PATTERNS if p != "polygons"], 1)
    return [SequenceSpec(c, p, seed, duration_s=0.5, size=size) for c in CONDITIONS for p in patterns]


def score(detector: Detector, runs, keep: float, birth: float, smooth_us: float = 0.0, degree: int = 2,
          corner: float | None = None, corners_only: bool = False, blank: dict | None = None,
          corner_keep: float | None = None, raw_corners: bool = True, carry: dict | None = None,
          **tracker_options) -> list[str]:
    """One table row: GT cells per condition for ``detector`` + ``Tracker("fedetr", keep, birth, **options)``
    (``corner``: the birth score of keypoints on a frame corner; ``corners_only``: on frames, only those, as
    ``fedetr-corners``; ``blank``: the settings of ``BLANK`` on blank-frame intervals; ``corner_keep``: the
    lowest score of keypoints on a sharp frame corner that continue a track; ``raw_corners``: rows of keypoints on a
    frame corner where they are, not filtered, as the pipelines emit them; ``carry``: with the frame refinement,
    the options of :func:`~fedetr.baselines.fedetr.carry_over_surface` on intervals whose frame input was the event
    image, as the pipelines track them (default ``{}``), or False: the nearest-neighbour tracker there), then
    ``Tracks.smoothed(smooth_us, degree)``."""
    scored = []
    for condition, rec, heatmaps in runs:
        tracker = Tracker("fedetr", keep_score=keep if corner_keep is None else min(keep, corner_keep),
                          birth_score=birth, **tracker_options)
        radius_px = tracker.radius_px
        rows = []
        for previous, hm in zip([None] + heatmaps[:-1], heatmaps):
            if detector.frame_refinement and hm.event_pixels is not None and carry is not False:
                kps = [tracked_keypoints(kp, keep) for kp in detector.keypoints(hm)]
                rows.append(carry_over_surface(tracker, previous, hm, kps, birth, **(carry or {})))
                continue
            confirming = corners_only and hm.frame is not None
            settings = {"keep": keep, "birth": birth, "radius_px": radius_px,
                        "window_us": CORNERS_WINDOW_US if confirming else None,
                        **((blank or {}) if hm.frame is None else {})}
            tracker.radius_px = float(settings["radius_px"])  # the gate has no per-update argument
            for kp in detector.keypoints(hm):
                kp = tracked_keypoints(kp, settings["keep"], corner_keep, confirming)
                births = birth_scores(kp, settings["birth"], corner)
                raw = kp.on_frame_corner if raw_corners and detector.frame_refinement else None
                rows.append(tracker.update(kp.x, kp.y, kp.t, kp.score, births, settings["window_us"], raw))
        scored.append((condition, rec, Tracks(concat_rows(rows), rec.sensor_size).smoothed(smooth_us, degree)))
    return gt_cells(scored)


def recomputed_surfaces(rec: Recording, heatmaps: list[Heatmaps], hot: np.ndarray | None, tau_share: float,
                        blur_px: float) -> list[Heatmaps]:
    """``heatmaps`` with every event surface recomputed from the interval's events (those of the ``hot`` ``[H, W]``
    pixels dropped) at time constant ``tau_share`` of the interval and ``blur_px``."""
    events = rec.events if hot is None else rec.events[~hot[rec.events["y"], rec.events["x"]]]
    out = []
    for hm in heatmaps:
        n = len(hm.t_us)
        t_end = int(hm.t_us[-1])
        interval_us = (t_end - int(hm.t_us[0])) * n / (n - 1)
        inside = events[np.searchsorted(events["t"], t_end - interval_us):]
        out.append(replace(hm, event_surface=event_surface(inside, t_end, tau_share * interval_us, rec.sensor_size,
                                                           blur_px=blur_px)))
    return out


def gt_cells(scored: Iterable[tuple[str, Recording, Tracks]]) -> list[str]:
    """``median px @100 ms / within 3 px / tracks > 0.1 s`` per condition (in first-seen order), pooling
    the ``(condition, recording, tracks)`` of its sequences."""
    by_condition: dict[str, tuple[list, list]] = {}
    for condition, rec, tracks in scored:
        pooled = by_condition.setdefault(condition, ([], []))
        pooled[0].append(tracks)
        pooled[1].append(rec)
    cells = []
    for tracks, recs in by_condition.values():
        gt = gt_metrics(tracks, recs, interval_us=BENCHMARK_INTERVAL_US)
        at = gt["per_delta_t"][str(4 * BENCHMARK_INTERVAL_US)]
        median, within = at["median_px"], at["within_px"]["3"]
        cells.append("–" if median is None else f"{median:.2f} / {100 * within:.1f} % / {gt['n_tracks_longer']}")
    return cells


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="checkpoint (default: the shipped weights)")
    ap.add_argument("--sweep", choices=("thresholds", "subpixel", "frame", "births", "corner-keep", "corner-rows",
                                        "blank", "carry", "corner-weight", "tracker", "smoothing"),
                    default="thresholds")
    ap.add_argument("--set", choices=("mini", "heldout", "benchmark", "unseen"), default="mini", dest="sequences")
    ap.add_argument("--size", help="WIDTHxHEIGHT of the sequences (default: 160x120; the benchmark set's own 346x260)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, help="only these conditions (default: all)")
    ap.add_argument("--pairs", nargs="+", metavar="KEEP/BIRTH",
                    help="(keep, birth) pairs of --sweep thresholds, e.g. 0.3/0.4 (default: the built-in list)")
    ap.add_argument("--corners", action="store_true",
                    help="--sweep corner-keep: score fedetr-corners instead")
    args = ap.parse_args()
    pairs = THRESHOLDS if not args.pairs else [parse_threshold_pair(p, "--pairs") for p in args.pairs]
    torch.set_num_threads(args.threads)
    size = None if args.size is None else parse_size(args.size, minimum=MIN_SIZE)
    model = load_model(args.weights)
    lowest = min(k for k, _ in pairs) if args.sweep == "thresholds" else 0.8
    if args.sweep == "corner-keep":
        lowest = min(ck for _, ck, _ in CORNER_KEEP if ck is not None)
    if args.sweep in ("corner-rows", "carry", "corner-weight"):
        lowest = CORNER_KEEP_THRESHOLD
    detector = Detector(model, threshold=lowest, nms="local", event_surfaces=True)
    runs, hot = [], []
    for spec in sequence_set(args.sequences, size):
        if args.conditions and spec.condition not in args.conditions:
            continue
        rec = load_sequence(spec)
        runs.append((spec.condition, rec, list(detector.heatmaps(rec))))
        hot.append(None if detector.hot_pixel_mask is None else detector.hot_pixel_mask.copy())
    conditions = list(dict.fromkeys(c for c, *_ in runs))
    width, height = runs[0][1].sensor_size
    print(f"{args.sequences} set, {len(runs)} sequences at {width}x{height}; cells: GT median px @100 ms / within 3 px / "
          "tracks > 0.1 s")
    print("| setting | " + " | ".join(conditions) + " |")
    print("|---|" + "---|" * len(conditions))
    if args.sweep == "thresholds":
        detector.subpixel = "centroid"
        for keep, birth in pairs:
            detector.threshold = keep
            print(f"| keep {keep} / birth {birth} | " + " | ".join(score(detector, runs, keep, birth)) + " |")
        return
    if args.sweep == "corner-keep":
        import fedetr.detect

        detector.frame_refinement = "snap"
        defaults = {name: getattr(fedetr.detect, name) for _, _, gates in CORNER_KEEP for name in gates}
        for label, corner_keep, gates in CORNER_KEEP:
            for name, value in {**defaults, **gates}.items():
                setattr(fedetr.detect, name, value)  # read by Detector._snap_to_frame at each call
            cells = score(detector, runs, 0.8, 0.95, corner=0.85, corners_only=args.corners, corner_keep=corner_keep)
            print(f"| {label} | " + " | ".join(cells) + " |")
        return
    if args.sweep == "corner-rows":
        detector.frame_refinement = "snap"
        for pipeline, corners_only in (("fedetr-refined", False), ("fedetr-corners", True)):
            for label, raw, options in CORNER_ROWS:
                cells = score(detector, runs, 0.8, 0.95, corner=CORNER_THRESHOLD, corners_only=corners_only,
                              corner_keep=CORNER_KEEP_THRESHOLD, raw_corners=raw, **options)
                print(f"| {pipeline}, {label} | " + " | ".join(cells) + " |", flush=True)
        return
    if args.sweep == "carry":
        detector.frame_refinement = "snap"
        for pipeline, corners_only in (("fedetr-refined", False), ("fedetr-corners", True)):
            for label, surface, options in CARRY:
                scored = runs if not surface else [(c, rec, recomputed_surfaces(rec, heatmaps, mask, **surface))
                                                   for (c, rec, heatmaps), mask in zip(runs, hot)]
                cells = score(detector, scored, 0.8, 0.95, corner=CORNER_THRESHOLD, corners_only=corners_only,
                              corner_keep=CORNER_KEEP_THRESHOLD, carry=False if surface is None else options)
                print(f"| {pipeline}, {label} | " + " | ".join(cells) + " |", flush=True)
        return
    if args.sweep == "corner-weight":
        import fedetr.detect

        detector.frame_refinement = "snap"
        for pipeline, corners_only in (("fedetr-refined", False), ("fedetr-corners", True)):
            for label, weight, gate in CORNER_WEIGHTS:
                detector.frame_corner_weight = weight
                fedetr.detect.FRAME_FLOW_GATE_PX = gate  # read by Detector._snap_to_frame at each call
                cells = score(detector, runs, 0.8, 0.95, corner=CORNER_THRESHOLD, corners_only=corners_only,
                              corner_keep=CORNER_KEEP_THRESHOLD)
                print(f"| {pipeline}, {label} | " + " | ".join(cells) + " |", flush=True)
        lk = gt_cells((condition, rec, track_shitomasi_lk(rec)) for condition, rec, _ in runs)
        print("| Shi-Tomasi+LK | " + " | ".join(lk) + " |")
        return
    detector.threshold = 0.8
    if args.sweep == "births":
        for label, mode, birth, corner in BIRTHS:
            detector.frame_refinement = mode
            print(f"| {label} | " + " | ".join(score(detector, runs, 0.8, birth, corner=corner)) + " |")
        return
    if args.sweep == "blank":
        detector.frame_refinement = "snap"
        cells = score(detector, runs, 0.8, 0.95, corner=0.85, corners_only=True)
        print("| fedetr-corners (carried over event surfaces on blank frames) | " + " | ".join(cells) + " |")
        for label, blank in BLANK:
            cells = score(detector, runs, 0.8, 0.95, corner=0.85, corners_only=True, blank=blank, carry=False)
            print(f"| {label} | " + " | ".join(cells) + " |")
        return
    if args.sweep == "tracker":
        for label, options in TRACKER:
            print(f"| {label} | " + " | ".join(score(detector, runs, 0.8, 0.95, **options)) + " |")
        return
    if args.sweep == "frame":
        for label, mode, window, shift in FRAME:
            detector.frame_refinement, detector.frame_window_px, detector.frame_max_shift_px = mode, window, shift
            print(f"| {label} | " + " | ".join(score(detector, runs, 0.8, 0.95)) + " |")
        lk = gt_cells((condition, rec, track_shitomasi_lk(rec)) for condition, rec, _ in runs)
        print("| Shi-Tomasi+LK | " + " | ".join(lk) + " |")
        return
    if args.sweep == "smoothing":
        for label, sigma_us, degree in SMOOTHING:
            print(f"| {label} | " + " | ".join(score(detector, runs, 0.8, 0.95, sigma_us, degree)) + " |")
        lk = [(condition, rec, track_shitomasi_lk(rec)) for condition, rec, _ in runs]
        for label, sigma_us, degree in SMOOTHING:
            cells = gt_cells((condition, rec, tracks.smoothed(sigma_us, degree)) for condition, rec, tracks in lk)
            print(f"| Shi-Tomasi+LK{f' {label}' if sigma_us else ''} | " + " | ".join(cells) + " |")
        return
    for label, mode, radius in SUBPIXEL:
        detector.subpixel, detector.subpixel_radius = mode, radius
        print(f"| {label} | " + " | ".join(score(detector, runs, 0.8, 0.95)) + " |")


if __name__ == "__main__":
    main()
