"""``fedetr benchmark``: every method on the synthetic Extreme Corner benchmark → Table I."""

from __future__ import annotations

import argparse

from fedetr.cli import add_device_argument, parse_device

HELP = "Run the methods on the synthetic Extreme Corner benchmark; write Table I (Markdown, CSV, plot)."

_DEFAULT = ("fedetr", "fedetr-paper", "fedetr-release", "fedetr-events-only", "fedetr-frames-only", "shitomasi-lk")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output folder: table.md, table.csv, sequences.csv (per sequence), results.json, table.png, "
                                                     "and runs/ (every run's tracks, for --resume)")
    parser.add_argument("--mini", action="store_true", help="the 4 short 160x120 CI sequences instead of all 32")
    parser.add_argument("--methods", nargs="+", default=list(_DEFAULT),
                        help=f"methods to run (default: {' '.join(_DEFAULT)}; also: xfeat, superpoint)")
    parser.add_argument("--weights", help="FE-DeTr checkpoint for the fedetr methods")
    parser.add_argument("--superpoint-weights", metavar="PATH",
                        help="your own SuperPoint superpoint_v1.pth for the superpoint method "
                             "(fedetr ships and downloads none)")
    parser.add_argument("--conditions", nargs="+", help="only these conditions (overexposure dark hdr blur)")
    parser.add_argument("--limit", type=int, help="at most this many sequences per condition")
    parser.add_argument("--seeds", type=int, nargs="+", metavar="N",
                        help="simulation seeds of the sequences instead of the benchmark's (0 1; --mini: 0): new "
                             "sequences of the same conditions and patterns, e.g. to check a choice made on those")
    parser.add_argument("--duration", type=float,
                        help="override the sequences' length (s): a documented shorter subset")
    parser.add_argument("--size", help="override the sensor size WIDTHxHEIGHT (e.g. 160x120)")
    parser.add_argument("--save-tracks", action="store_true", help="also write every track file under OUT/tracks")
    parser.add_argument("--shard", metavar="K/N",
                        help="run only every N-th sequence, starting at the K-th (0 <= K < N): N processes or "
                             "machines sharing OUT, then one --resume run over all writes the whole table")
    add_device_argument(parser)
    parser.add_argument("--resume", action="store_true",
                        help="reuse the finished runs kept in OUT/runs (same sequences, weights and fedetr "
                             "version and code) and run only the others: a long benchmark survives an interruption")


def _parse_shard(text: str) -> tuple[int, int]:
    from fedetr.errors import ConfigError

    k, sep, n = text.partition("/")
    if not (sep and k.isdigit() and n.isdigit() and int(k) < int(n)):
        raise ConfigError(f"--shard wants K/N with 0 <= K < N, got {text!r}")
    return int(k), int(n)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fedetr.errors import ConfigError
    from fedetr.harness import check_weights, run_benchmark, write_tables
    from fedetr.simulate.benchmark import extreme_corner_specs

    if args.superpoint_weights and "superpoint" not in args.methods:
        raise ConfigError("--superpoint-weights is for the superpoint method, which is not in --methods")
    check_weights(args.methods, args.weights, superpoint_weights=args.superpoint_weights)
    specs = extreme_corner_specs(mini=args.mini, seeds=args.seeds)
    if args.conditions:
        unknown = sorted(set(args.conditions) - {s.condition for s in specs})
        if unknown:
            raise ConfigError(f"unknown condition(s) {', '.join(unknown)}")
        specs = [s for s in specs if s.condition in args.conditions]
    if args.limit is not None:
        kept, count = [], {}
        for s in specs:
            count[s.condition] = count.get(s.condition, 0) + 1
            if count[s.condition] <= args.limit:
                kept.append(s)
        specs = kept
    if args.shard:
        k, n = _parse_shard(args.shard)
        specs = specs[k::n]
    if args.duration is not None or args.size:
        from dataclasses import replace

        from fedetr.cli import parse_size
        from fedetr.cli.simulate import MIN_SIZE

        if args.duration is not None and args.duration <= 0:
            raise ConfigError("--duration must be positive")
        changes = {}
        if args.duration is not None:
            changes["duration_s"] = args.duration
        if args.size:
            changes["size"] = parse_size(args.size, minimum=MIN_SIZE)
        specs = [replace(s, **changes) for s in specs]
    device = parse_device(args.device, args.weights)
    out = Path(args.out)
    res = run_benchmark(specs, args.methods, weights=args.weights, superpoint_weights=args.superpoint_weights,
                        progress=True, track_dir=out / "tracks" if args.save_tracks else None,
                        run_dir=out / "runs", resume=args.resume, device=device)
    paths = write_tables(res, out)
    print((out / "table.md").read_text())
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
