"""How many frames of the synthetic Extreme Corner sequences are blank: grey-level standard
deviation below ``fedetr.detect.BLANK_FRAME_STD`` (2 DN), so that the default detector feeds the
event image in their place (README, "Where frames fail"). Sequences are simulated and cached on
first use, as by ``fedetr benchmark``.

    .venv/bin/python benchmarks/blank_frames.py [--conditions overexposure] [--mini] [--duration 0.5]

Per sequence: frames, how many are blank, the lowest and the median standard deviation (DN), and
the mean share of pixels clipped white (255).
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from fedetr.detect import BLANK_FRAME_STD
from fedetr.simulate.benchmark import CONDITIONS, extreme_corner_specs, load_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    ap.add_argument("--mini", action="store_true", help="the mini benchmark's sequences")
    ap.add_argument("--duration", type=float, help="the sequences' first S seconds (fedetr benchmark --duration)")
    args = ap.parse_args()
    print(f"| sequence | frames | blank (std < {BLANK_FRAME_STD:g} DN) | lowest / median std (DN) | clipped white |")
    print("|---|---|---|---|---|")
    for spec in extreme_corner_specs(mini=args.mini):
        if spec.condition not in args.conditions:
            continue
        if args.duration is not None:
            spec = replace(spec, duration_s=args.duration)
        images = load_sequence(spec, progress=True).frames.images.reshape(-1, spec.size[0] * spec.size[1])
        std = images.astype(np.float32).std(axis=1)
        clipped = float((images == 255).mean())
        print(f"| {spec.name} | {len(std)} | {int((std < BLANK_FRAME_STD).sum())} | {std.min():.1f} / "
              f"{np.median(std):.1f} | {100 * clipped:.0f} % |", flush=True)


if __name__ == "__main__":
    main()
