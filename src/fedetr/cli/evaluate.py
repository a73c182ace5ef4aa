"""``fedetr eval``: the released δt-homography metrics of track files, GT metrics, EC/EDS feature age."""

from __future__ import annotations

import argparse

HELP = "Evaluate track files: δt-homography RPE / RFM / Track Time, ground truth, EC/EDS feature age."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--tracks", nargs="+", required=True,
                        help="track file(s) (.csv, .txt, .h5); several are pooled like the release's multi-sequence eval")
    parser.add_argument("--recording", nargs="+",
                        help="the recording(s) the tracks come from; with ground-truth homographies "
                             "(fedetr simulate) the ground-truth metrics are added")
    parser.add_argument("--gt-tracks", nargs="+",
                        help="EC/EDS ground-truth track file(s) (id t x y): compute feature age "
                             "(FA, EFA) instead, one GT file per --tracks file")
    parser.add_argument("--interval-us", type=int, default=25091,
                        help="frame interval I; δt = I x {1,2,4,6,8} (default 25091, the release's; 25000 for Blur)")
    parser.add_argument("--window-us", type=int, help="pairing window (default: the release's I/10)")
    parser.add_argument("--no-integer", action="store_true",
                        help="do not truncate coordinates to integers first (the release's metrics and the "
                             "EC/EDS protocol's track files do)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _num(v, spec: str = ".3f") -> str:
    return "–" if v is None else format(v, spec)


def _table(res: dict) -> str:
    lines = ["δt (ms)    RPE (px)   RFM     matched   static"]
    for d in res["rpe_px"]:
        lines.append(f"{int(d) / 1000:8.2f}   {_num(res['rpe_px'][d]):>8}   {_num(res['rfm'][d])}   "
                     f"{_num(res['matched_features'][d], '7.1f')}   {_num(res['static_fraction'][d], '.2f')}")
    lines.append(f"Track Time: {res['track_time_s']:.3f} s" if res["track_time_s"] is not None else "Track Time: –")
    if res["degenerate"]:
        lines.append("WARNING: most matched points did not move: RPE and Track Time say nothing about accuracy")
    gt = res.get("gt")
    if gt:
        lines.append("ground truth: δt (ms)   median px   mean px   ≤1 px   ≤3 px   ≤5 px   pairs")
        for d, v in gt["per_delta_t"].items():
            if v["n_pairs"] == 0:
                lines.append(f"              {int(d) / 1000:8.2f}   (no pairs)")
                continue
            w = v["within_px"]
            lines.append(f"              {int(d) / 1000:8.2f}   {v['median_px']:9.3f}   {v['mean_px']:7.3f}   "
                         f"{w['1']:.3f}   {w['3']:.3f}   {w['5']:.3f}   {v['n_pairs']}")
        fa = gt["feature_age"]
        lines.append(f"tracks: {gt['n_tracks']}, longer than {gt['min_track_s']:g} s: {gt['n_tracks_longer']}; "
                     f"GT feature age FA {fa['fa']:.3f}, EFA {fa['efa']:.3f}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import json

    from fedetr.errors import ConfigError
    from fedetr.io.tracks import read_tracks

    for name in ("gt_tracks", "recording"):
        given = getattr(args, name)
        if given and len(given) != len(args.tracks):
            raise ConfigError(f"{len(args.tracks)} --tracks files but {len(given)} --{name.replace('_', '-')} files")
    preds = [read_tracks(p) for p in args.tracks]
    if args.gt_tracks:
        from fedetr.metrics import ec_benchmark

        res = ec_benchmark(preds, [read_tracks(p) for p in args.gt_tracks], integer_coords=not args.no_integer)
        if args.json:
            print(json.dumps(res, indent=1))
        else:
            for s in res["sequences"]:
                print(f"{s['source']}: FA {s['fa']:.3f}  EFA {s['efa']:.3f}  ({s['n_tracks']} tracks)")
            print(f"mean over {len(res['sequences'])} sequences: FA {res['fa']:.3f}  EFA {res['efa']:.3f}")
        return 0
    recs = None
    if args.recording:
        from fedetr.io.stream import read_ground_truth

        recs = [read_ground_truth(p) for p in args.recording]  # no events: a long file fits
    from fedetr.harness import evaluate

    res = evaluate(preds, recs, interval_us=args.interval_us, window_us=args.window_us,
                   integer_coords=not args.no_integer)
    if recs is not None and "gt" not in res:
        res["gt_note"] = "the recording has no ground-truth homographies"
    print(json.dumps(res, indent=1) if args.json else _table(res))
    return 0
