"""Per-condition statistics of the simulator (events/s, clipped pixels, frame SNR) and sample images.

For each condition and each benchmark pattern (seed 0, 346x260), a recording is simulated twice:
with noise, and without (same seed: same trajectory and scene). Frame SNR compares the two frame
stacks: ``10 log10(sum clean^2 / sum (noisy - clean)^2)`` in dB (clipping is not counted as
noise). Clipped = frame pixels at 255 (white) / at 0 (black). Prints a Markdown table, and saves
``docs/images/sim_<condition>.png`` (frame | events of the last frame interval, ON red, OFF blue).

    .venv/bin/python benchmarks/simulator_stats.py [--duration 1.0] [--images docs/images]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def event_image(events, width: int, height: int):
    """``[H, W, 3]`` uint8 RGB: white background, ON events red, OFF events blue (more events, stronger)."""
    import numpy as np

    on = np.zeros((height, width)); off = np.zeros((height, width))
    np.add.at(on, (events["y"][events["p"] > 0], events["x"][events["p"] > 0]), 1)
    np.add.at(off, (events["y"][events["p"] < 0], events["x"][events["p"] < 0]), 1)
    on, off = np.minimum(on / 3, 1), np.minimum(off / 3, 1)
    img = np.ones((height, width, 3))
    img[..., 1] -= np.maximum(on, off)
    img[..., 2] -= on
    img[..., 0] -= off
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=1.0, help="seconds per recording (default 1)")
    parser.add_argument("--images", default=str(ROOT / "docs" / "images"), help="where sample PNGs go")
    args = parser.parse_args()

    import cv2
    import numpy as np

    from fedetr.simulate.benchmark import PATTERNS
    from fedetr.simulate.sequence import CONDITIONS, simulate_recording

    out = Path(args.images)
    out.mkdir(parents=True, exist_ok=True)
    print("| condition | frame interval / exposure | events/s (M) | clipped white | clipped black | frame SNR (dB) |")
    print("|---|---|---|---|---|---|")
    for name, cond in CONDITIONS.items():
        rates, white, black, signal, noise = [], [], [], 0.0, 0.0
        for pattern in PATTERNS:
            rec = simulate_recording(name, pattern, args.duration, seed=0)
            clean = simulate_recording(name, pattern, args.duration, seed=0, noise=False)
            frames = rec.frames.images.astype(np.float64)
            ref = clean.frames.images.astype(np.float64)
            rates.append(len(rec.events) / args.duration / 1e6)
            white.append((rec.frames.images == 255).mean())
            black.append((rec.frames.images == 0).mean())
            signal += (ref ** 2).sum()
            noise += ((frames - ref) ** 2).sum()
            if pattern == "polygons":
                k = len(rec.frames) - 1
                t0, t1 = int(rec.frames.exposure_end_us[k - 1]), int(rec.frames.exposure_end_us[k])
                events = event_image(rec.events_between(t0, t1), rec.width, rec.height)
                frame = cv2.cvtColor(rec.frames.images[k], cv2.COLOR_GRAY2RGB)
                panel = np.concatenate([frame, np.full((rec.height, 4, 3), 255, np.uint8), events], axis=1)
                cv2.imwrite(str(out / f"sim_{name}.png"), cv2.cvtColor(panel, cv2.COLOR_RGB2BGR))
        fp = cond.frames
        print(f"| {name} | {fp.frame_interval_us / 1000:g} ms / {fp.exposure_us / 1000:g} ms | {np.mean(rates):.2f} | "
              f"{np.mean(white):.1%} | {np.mean(black):.1%} | {10 * np.log10(signal / max(noise, 1e-12)):.1f} |",
              flush=True)
    print(f"\n{len(PATTERNS)} patterns x {args.duration:g} s per condition, 346x260, seed 0; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
