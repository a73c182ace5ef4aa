"""The EC / EDS feature-tracking benchmark (deep_ev_tracker's protocol) over your copies of the data.

For each ground-truth file ``<sequence>_<first>_<last>.gt.txt`` (``../shared/data/ec_gt_tracks``
holds the 9) the sequence folder ``<sequence>`` is looked up under the ``--data`` folders (an EC
sequence: ``events.txt``, ``images.txt``, ``images/``, ``calib.txt``; an EDS one: ``events.h5``,
``images/``, ``images_timestamps.txt``; or, for EDS, deep_ev_tracker's sub-sequence folder
``<sequence>_<first>_<last>``, preferred where it is found), each method tracks the ground truth's starting points
(``fedetr track SEQ --points GT --method M [--undistort SEQ/calib.txt]``, the EC folders'
``calib.txt`` taking the tracks into the undistorted pixels the ground truth lies in; an EDS folder
is read in deep_ev_tracker's corrected view, ``events_corrected.h5`` and ``images_corrected/``, the
one pixel-aligned pair of its two cameras and the ground truth's pixels: ``--camera corrected``), and
``fedetr eval --gt-tracks`` scores them: FA and EFA per sequence, and their unweighted means over
EC and over EDS (the protocol's dataset values). Sequences whose folder is not found, and EDS
folders without the corrected view (run deep_ev_tracker's ``eds_rectify_events_and_frames.py``
first), are listed and left out. Usage::

    .venv/bin/python benchmarks/ec_eds.py --data ~/data/ec ~/data/eds --out results/ec_eds \\
        [--gt ../shared/data/ec_gt_tracks] [--methods fedetr shitomasi-lk] [--weights W]
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import numpy as np

from fedetr.cli import main as cli
from fedetr.io.dsec import EDS_VIEWS, subsequence_events
from fedetr.io.ec import missing_view_files
from fedetr.io.tracks import read_tracks
from fedetr.metrics import ec_feature_age

EC_SEQUENCES = ("shapes_translation", "shapes_rotation", "shapes_6dof", "boxes_translation", "boxes_rotation")
"""The EC sequences of the benchmark (the rest of the 9 are EDS's)."""


def sequence_name(gt: Path) -> str:
    """``shapes_6dof_485_565.gt.txt`` → ``shapes_6dof``."""
    m = re.fullmatch(r"(.+)_\d+_\d+\.gt\.txt", gt.name)
    if not m:
        raise SystemExit(f"{gt}: not a <sequence>_<first>_<last>.gt.txt ground-truth file")
    return m.group(1)


def find_sequence(gt: Path, roots: list[Path]) -> Path | None:
    """The folder to track for ground-truth file ``gt``: for an EDS sequence deep_ev_tracker's
    sub-sequence folder ``root/<sequence>_<first>_<last>`` where one holds its events, else the first
    ``root/<sequence>`` folder that exists (EC's sub-sequence folders hold time surfaces only)."""
    name, stem = sequence_name(gt), gt.name[:-len(".gt.txt")]
    if name not in EC_SEQUENCES:
        sub = next((root / stem for root in roots if subsequence_events(root / stem) is not None), None)
        if sub is not None:
            return sub
    return next((root / name for root in roots if (root / name).is_dir()), None)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", nargs="+", type=Path, required=True, help="folders holding the sequence folders")
    parser.add_argument("--gt", type=Path, default=Path(__file__).parents[2] / "shared" / "data" / "ec_gt_tracks",
                        help="folder of the *.gt.txt files (default ../shared/data/ec_gt_tracks)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the predicted track files")
    parser.add_argument("--methods", nargs="+", default=["fedetr", "shitomasi-lk"])
    parser.add_argument("--weights", help="FE-DeTr weights for the fedetr methods (default: the shipped ones)")
    args = parser.parse_args()
    gts = sorted(args.gt.glob("*.gt.txt"))
    if not gts:
        raise SystemExit(f"no *.gt.txt files in {args.gt}")
    args.out.mkdir(parents=True, exist_ok=True)
    scores: dict[str, dict[str, list]] = {m: {"EC": [], "EDS": []} for m in args.methods}
    print("| sequence | set | " + " | ".join(f"{m} FA / EFA" for m in args.methods) + " |")
    print("|---|---|" + "---|" * len(args.methods))
    missing, unrectified = [], []
    for gt_path in gts:
        name = sequence_name(gt_path)
        folder = find_sequence(gt_path, args.data)
        if folder is None:
            missing.append(name)
            continue
        dataset = "EC" if name in EC_SEQUENCES else "EDS"
        if dataset == "EDS" and subsequence_events(folder) is None and missing_view_files(folder,
                                                                                       EDS_VIEWS["corrected"]):
            unrectified.append(name)
            continue
        gt = read_tracks(gt_path)
        cells = []
        for method in args.methods:
            pred = args.out / method / f"{gt_path.name[:-len('.gt.txt')]}.txt"
            pred.parent.mkdir(exist_ok=True)
            argv = ["track", str(folder), "--points", str(gt_path), "--method", method, "-o", str(pred)]
            if dataset == "EDS":
                argv += ["--camera", "corrected"]
            elif (folder / "calib.txt").is_file():
                argv += ["--undistort", str(folder / "calib.txt")]
            if args.weights and method.startswith("fedetr"):
                argv += ["--weights", args.weights]
            if cli(argv) != 0:
                raise SystemExit(f"fedetr {' '.join(argv)} failed")
            res = ec_feature_age(read_tracks(pred), gt)
            scores[method][dataset].append((res["fa"], res["efa"]))
            cells.append(f"{res['fa']:.3f} / {res['efa']:.3f}")
        print(f"| {gt_path.name[:-len('.gt.txt')]} | {dataset} | " + " | ".join(cells) + " |", flush=True)
    for dataset in ("EC", "EDS"):
        if any(scores[m][dataset] for m in args.methods):
            means = [np.mean(scores[m][dataset], axis=0) for m in args.methods]
            print(f"| mean | {dataset} | " + " | ".join(f"{fa:.3f} / {efa:.3f}" for fa, efa in means) + " |")
    if missing:
        print(f"not found under {', '.join(map(str, args.data))}: {', '.join(missing)}")
    if unrectified:
        print(f"EDS folders without events_corrected.h5 and images_corrected/ (left out: their frames and events "
              f"are not pixel-aligned, nor in the ground truth's pixels): {', '.join(unrectified)}")


if __name__ == "__main__":
    main()
