"""How many frames of the synthetic Extreme Corner sequences are blank: grey-level standard
deviation below ``fedetr.detect.BLANK_FRAME_STD`` (2 DN), so that the default detector feeds the
event image in their place (README, "Where frames fail"). Sequences are simulated and cached on
first use, as by ``fedetr benchmark``.

    .venv/bin/python benchmarks/blank_frames.py [--conditions overexposure] [--mini]
"""

from __future__ import annotations

import argparse

import numpy as np

from fedetr.detect import BLANK_FRAME_STD
from fedetr.simulate.benchmark import CONDITIONS, extreme_corner_specs, load_sequence


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--conditions", nargs="+", choices=CONDITIONS, default=list(CONDITIONS))
    ap.add_argument("--mini", action="store_true", help="the mini benchmark's sequences")
    args = ap.parse_args()
    print(f"| sequence | frames | blank (std < {BLANK_FRAME_STD:g} DN) | lowest std (DN) |")
    print("|---|---|---|---|")
    for spec in extreme_corner_specs(mini=args.mini):
        if spec.condition not in args.conditions:
            continue
        images = load_sequence(spec, progress=True).frames.images
        std = images.reshape(len(images), -1).astype(np.float32).std(axis=1)
        print(f"| {spec.name} | {len(std)} | {int((std < BLANK_FRAME_STD).sum())} | {std.min():.1f} |", flush=True)


if __name__ == "__main__":
    main()
