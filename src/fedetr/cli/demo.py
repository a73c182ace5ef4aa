"""``fedetr demo``: FE-DeTr against a frame-only tracker where frames fail, with no data or weights file.

Simulates short Dark, Overexposure and Blur sequences of a moving planar target (with ground-truth
homographies), tracks keypoints with FE-DeTr (the shipped weights, or ``--weights``) and with
Shi-Tomasi + Lucas-Kanade, and writes into ``--out``:

* ``results.md``: the comparison table (δt-homography RPE and RFM, Track Time, ground-truth error),
  also printed;
* ``demo_<condition>.mp4``: H.264 video per condition, frame + events in colour + keypoints and
  track tails, one panel per method side by side, and ``demo_<condition>.png``, a still of it;
* ``trajectories.png``: the longest tracks of each method with their true paths (dashed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from fedetr.cli import DEFAULT_METHOD, add_device_argument, parse_device, parse_size
from fedetr.errors import ConfigError

HELP = "Simulate Dark/Overexposure/Blur sequences, compare FE-DeTr with Shi-Tomasi+LK, write videos and a table."

CONDITIONS = ("dark", "overexposure", "blur")
"""Simulated conditions, in the order they are run and reported."""

CONDITION_LABELS = {"dark": "Dark", "overexposure": "Overexposure", "blur": "Blur"}

DEFAULT_SIZE = (200, 150)
"""Simulated sensor (width, height). The network is most of the demo's time (about 2.8 CPU-seconds per
240x180 interval in this release); 200x150 x 1 s per condition keeps the whole demo near 2.5 CPU-minutes."""

STILL_AT = 0.6
"""Where in each video (fraction of its length) the still ``demo_<condition>.png`` is taken."""

PATTERN = "polygons"
"""The simulated planar target (a procedural pattern: corners everywhere, like printed targets)."""


def _size(text: str) -> tuple[int, int]:
    try:
        return parse_size(text, minimum=32)
    except ConfigError as exc:  # an argparse type: reported as a usage error
        raise argparse.ArgumentTypeError(exc.problem) from None


MIN_DURATION_S = 0.2
"""Two frames of the slowest condition (Blur: 100 ms frames), the least that makes one detector step."""


def _duration(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"duration must be a number of seconds, got {text!r}") from None
    if not value >= MIN_DURATION_S:
        raise argparse.ArgumentTypeError(f"duration must be at least {MIN_DURATION_S} s (two Blur frames), got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("fedetr_demo"), metavar="DIR",
                        help="output folder (default: ./fedetr_demo)")
    parser.add_argument("--weights", type=Path, default=None, metavar="PATH",
                        help="FE-DeTr checkpoint: ours or the authors' released .ckpt (default: the shipped weights)")
    parser.add_argument("--duration", type=_duration, default=1.0, metavar="S",
                        help=f"seconds simulated per condition, at least {MIN_DURATION_S} (default: 1.0)")
    parser.add_argument("--seed", type=int, default=0, metavar="N", help="simulation seed (default: 0)")
    add_device_argument(parser)
    # hidden: other sensor sizes (tiny ones for smoke tests) and panel scaling
    parser.add_argument("--size", type=_size, default=DEFAULT_SIZE, help=argparse.SUPPRESS)
    parser.add_argument("--scale", type=int, default=None, help=argparse.SUPPRESS)


def _video_fps(frame_interval_us: float) -> float:
    """Quarter real-time speed (slow motion, so tracks can be followed), 4..30 fps."""
    return float(min(max(0.25e6 / frame_interval_us, 4.0), 30.0))


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    import numpy as np
    from tqdm import tqdm

    from fedetr import harness, viz
    from fedetr.atomic import atomic_output
    from fedetr.errors import ConfigError
    from fedetr.nn.export import load_network
    from fedetr.simulate import simulate_recording

    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise ConfigError("--out must be a folder, but this is a file", out)
    device = parse_device(args.device, args.weights)
    load_network(args.weights)  # fail before any work: no shipped weights, or a bad --weights file
    out.mkdir(parents=True, exist_ok=True)
    scale = args.scale or (2 if args.size[0] <= 320 else 1)
    methods = {"FE-DeTr": DEFAULT_METHOD, "Shi-Tomasi+LK": "shitomasi-lk"}
    results = {"interval_us": harness.BENCHMARK_INTERVAL_US, "methods": list(methods), "conditions": {}}
    scenes, written = [], []
    for cond in CONDITIONS:
        label = CONDITION_LABELS[cond]
        rec = simulate_recording(cond, PATTERN, args.duration, seed=args.seed, size=args.size, progress=True)
        tracks, per_method = {}, {}
        for display, name in methods.items():
            t0 = time.perf_counter()
            with tqdm(total=len(rec.frames), desc=f"{label}: {display}", unit="frame", leave=False,
                      file=sys.stderr) as bar:
                options = {"device": device} if harness.METHODS[name].pipeline else {}
                tracks[display] = harness.run_method(name, rec, weights=args.weights, progress=bar.update, **options)
            seconds = time.perf_counter() - t0
            per_method[display] = dict(harness.evaluate(tracks[display], rec, interval_us=results["interval_us"]),
                                       seconds=seconds)
        results["conditions"][label] = per_method
        video = out / f"demo_{cond}.mp4"
        fps = _video_fps(float(np.median(np.diff(rec.frames.exposure_end_us))))
        still_at = int(STILL_AT * (len(rec.frames) - 1))
        kept = {}

        def keep_still(pictures):
            for i, picture in enumerate(pictures):
                if i == still_at:
                    kept["still"] = picture
                yield picture

        pictures = viz.overlay_frames(rec, tracks, scale=scale, label=label, progress=True)
        viz.write_overlay_video(video, keep_still(pictures), fps)
        written += [video, viz.write_still(out / f"demo_{cond}.png", kept["still"])]
        scenes.append(viz.TrajectoryScene(label, tracks, rec.sensor_size, rec.homographies, rec.frames.images[0]))
    written.append(viz.plot_trajectories(scenes, out / "trajectories.png",
                                         title="Longest tracks per method; dashed: ground truth"))
    table = harness.markdown_table(results)
    weights = args.weights or "the shipped default weights"
    header = (f"# fedetr demo\n\nPlanar target `{PATTERN}`, {args.size[0]}x{args.size[1]} px, {args.duration:g} s per "
              f"condition, seed {args.seed}; FE-DeTr weights: {weights}.\n"
              f"RPE (RFM): the released protocol's δt-homography reprojection error in px (ratio of failed "
              f"matches); GT: error against the true homography.\n\n")
    with atomic_output(out / "results.md") as tmp:
        tmp.write_text(header + table, encoding="utf-8")
    written.insert(0, out / "results.md")
    print(table)
    for path in written:
        print(f"wrote {path}")
    return 0
