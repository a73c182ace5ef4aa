"""``fedetr track``: detect and track keypoints in a recording, write a track file (and a video)."""

from __future__ import annotations

import argparse

from fedetr.cli import (DEFAULT_METHOD, add_device_argument, add_recording_argument, add_time_range_arguments,
                        parse_device, time_range)

HELP = "Track keypoints in a recording and write a track file (.csv x,y,t,id / .txt id t x y / .h5)."

_METHODS = ("fedetr", "fedetr-refined", "fedetr-corners", "fedetr-paper", "fedetr-release", "fedetr-x2",
            "fedetr-events-only", "fedetr-frames-only", "fedetr-event-image", "shitomasi-lk", "xfeat", "superpoint")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_recording_argument(parser)
    parser.add_argument("-o", "--output", required=True, help="track file; format by extension (.csv, .txt, .h5)")
    parser.add_argument("--method", choices=_METHODS, default=DEFAULT_METHOD,
                        help=f"tracking method (default: {DEFAULT_METHOD})")
    parser.add_argument("--weights", help="fedetr methods: FE-DeTr checkpoint (the released .ckpt or ours) or a graph from "
                                          "fedetr export (.onnx, ONNX Runtime); "
                                          "superpoint: your own SuperPoint superpoint_v1.pth (required; "
                                          "fedetr ships and downloads none)")
    parser.add_argument("--input-scale", type=float, help="fedetr methods: resize the network input by this factor "
                                                           "(0.25 to 4; default 1, fedetr-x2: 2); keypoints stay in "
                                                           "sensor pixels, the compute grows with its square")
    parser.add_argument("--thresholds", metavar="KEEP/BIRTH",
                        help="fedetr methods: heat a keypoint needs to continue / to start a track (default 0.8/0.95; "
                             "lower for more, less precise tracks; fedetr-refined, fedetr-corners: a keypoint on a "
                             "frame corner starts one from min(0.85, BIRTH), one on a sharp frame corner continues "
                             "one from min(0.6, KEEP)); the paper's and the release's pipelines use BIRTH")
    parser.add_argument("--keep-hot-pixels", action="store_true",
                        help="fedetr methods: let the network see every pixel's events (default: events of pixels "
                             "that fire over 10x their neighbours' rate in the first 2 s, or in any later 2 s from "
                             "the next 2 s on, are dropped)")
    parser.add_argument("--min-event-pixels", type=int, metavar="N",
                        help="fedetr methods, where the network gets the event image (recordings without frames, "
                             "blank frames): drop keypoints with fewer than N pixels with events in their 5x5 window, "
                             "lone noise events (default 5, with the released weights 0; 0: keep them all)")
    add_device_argument(parser)
    window = parser.add_mutually_exclusive_group()
    window.add_argument("--window-events", type=int, metavar="N",
                        help="fedetr methods, recordings without frames: N events per detector step "
                             "(default: 0.5 per sensor pixel)")
    window.add_argument("--window-ms", type=float, metavar="MS",
                        help="fedetr methods, recordings without frames: detector steps of MS milliseconds")
    parser.add_argument("--window-max-ms", type=float, metavar="MS",
                        help="fedetr methods, recordings without frames: a step of events ends after MS milliseconds "
                             "at most (default 200; 0: never)")
    parser.add_argument("--smooth-ms", type=float, default=0.0, metavar="MS",
                        help="smooth every track offline (a local quadratic fit, Gaussian time weights of sigma MS, "
                             "rows before and after each one: for recordings processed after the fact; default 0: off)")
    parser.add_argument("--points", metavar="TRACKS",
                        help="track these query points instead: the first row of each id of this track file (e.g. "
                             "EC/EDS ground-truth tracks, id t x y), keeping its id (the FE-DeTr methods, xfeat and "
                             "superpoint: each point moves as the track passing nearest to it; shitomasi-lk: "
                             "Lucas-Kanade on the points themselves); without --start/--duration only the file's "
                             "time span is read, from 1 s before its first point")
    parser.add_argument("--points-radius", type=float, metavar="PX",
                        help="--points, all methods but shitomasi-lk: how far a track may pass from a point to carry "
                             "it (default 12 px: the nearest one does, the point's own corner or a neighbour's)")
    parser.add_argument("--undistort", metavar="CALIB",
                        help="write the tracks in the pixels of the undistorted image of this EC calib.txt (fx fy cx "
                             "cy k1 k2 p1 p2 [k3]), where the EC/EDS ground truth lies; --points are taken there too")
    parser.add_argument("--video", help="also write an overlay video of the tracks (.mp4)")
    parser.add_argument("--video-substeps", type=int, default=1, metavar="N",
                        help="video pictures per frame interval (10: every heatmap instant of FE-DeTr; default 1)")
    add_time_range_arguments(parser)
    parser.add_argument("--piece", type=float, default=10.0, metavar="S",
                        help="read the recording S seconds at a time, so that memory holds one piece, not the "
                             "whole file (default 10)")


POINTS_LEAD_US = 1_000_000
"""``--points`` without ``--start``: the read starts this long before the first query point (µs), so that
the network's recurrent state has settled and the frame methods have a frame before it."""


def _points_and_lens(args: argparse.Namespace, options: dict):
    """``(query point tracks or None, (camera matrix, distortion) or None)`` of ``--points`` and
    ``--undistort``; Lucas-Kanade's points go into ``options`` (distorted onto the sensor)."""
    from fedetr.errors import ConfigError

    lens = None
    if args.undistort:
        from fedetr.io.ec import read_ec_calibration

        lens = read_ec_calibration(args.undistort)
    if not args.points:
        if args.points_radius is not None:
            raise ConfigError("--points-radius needs --points")
        return None, lens
    from fedetr.io.tracks import read_tracks
    from fedetr.track import distort_points, query_points

    points = read_tracks(args.points)
    if not len(points):
        raise ConfigError("the query point file holds no rows", args.points)
    if args.method == "shitomasi-lk":
        if args.points_radius is not None:
            raise ConfigError("--points-radius is for the methods whose tracks carry the points, not shitomasi-lk "
                              "(it tracks the points themselves)")
        seeds = query_points(points)
        if lens is not None:  # Lucas-Kanade runs on the sensor's own pixels
            seeds["x"], seeds["y"] = distort_points(seeds["x"], seeds["y"], *lens)
        options["points"] = seeds
    return points, lens


def run(args: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from fedetr.baselines.fedetr import OURS
    from fedetr.cli import parse_threshold_pair
    from fedetr.errors import ConfigError
    from fedetr.harness import METHODS, check_weights, run_method
    from fedetr.io.stream import stream_recording
    from fedetr.io.tracks import track_format, write_tracks

    track_format(args.output)  # fail on a bad extension before any work
    if args.video and not args.video.lower().endswith(".mp4"):
        raise ConfigError(f"--video must be an .mp4 file, got {args.video!r}")
    if args.video_substeps < 1:
        raise ConfigError(f"--video-substeps must be at least 1, got {args.video_substeps}")
    method = METHODS[args.method]
    if args.weights and not (method.needs_weights or method.user_weights):
        raise ConfigError(f"--weights is for the FE-DeTr methods and superpoint, not {args.method}")
    check_weights([args.method], args.weights, superpoint_weights=args.weights)  # the chosen method's file
    options = {}
    if method.pipeline is not None:
        options["device"] = parse_device(args.device, args.weights)
    elif args.device != "auto":
        raise ConfigError(f"--device is for the FE-DeTr methods, not {args.method}")
    if args.input_scale is not None:  # its range is checked by the Detector
        if method.pipeline is None:
            raise ConfigError(f"--input-scale is for the FE-DeTr methods, not {args.method}")
        options["input_scale"] = args.input_scale
    if args.thresholds is not None:  # their order and range are checked by the pipeline
        if method.pipeline is None:
            raise ConfigError(f"--thresholds is for the FE-DeTr methods, not {args.method}")
        options["keep_threshold"], options["threshold"] = parse_threshold_pair(args.thresholds, "--thresholds")
    if args.keep_hot_pixels:
        if method.pipeline is None:
            raise ConfigError(f"--keep-hot-pixels is for the FE-DeTr methods, not {args.method}")
        options["hot_pixels"] = None
    if args.min_event_pixels is not None:  # its range is checked by the Detector
        if method.pipeline not in OURS:
            raise ConfigError(f"--min-event-pixels is for fedetr's own pipelines, not {args.method}")
        options["min_event_pixels"] = args.min_event_pixels
    window = {"events_per_interval": args.window_events,
              "interval_us": None if args.window_ms is None else round(1000 * args.window_ms)}
    if args.window_max_ms is not None:
        if args.window_ms is not None:
            raise ConfigError("--window-max-ms cuts steps of events; --window-ms already fixes their length")
        if not args.window_max_ms >= 0:
            raise ConfigError(f"--window-max-ms must be >= 0, got {args.window_max_ms}")
        window["max_interval_us"] = round(1000 * args.window_max_ms) or None
    if any(v is not None for v in window.values()) or "max_interval_us" in window:  # checked by Recording.intervals
        if method.pipeline is None:
            flag = next(f for f, v in (("--window-events", args.window_events), ("--window-ms", args.window_ms),
                                       ("--window-max-ms", args.window_max_ms)) if v is not None)
            raise ConfigError(f"{flag} is for the FE-DeTr methods, not {args.method}")
        options.update(window)
    if not args.smooth_ms >= 0:
        raise ConfigError(f"--smooth-ms must be >= 0, got {args.smooth_ms}")
    t0, t1 = time_range(args)  # only that part is read where the format allows
    points, lens = _points_and_lens(args, options)
    relative = True
    if points is not None and args.start is None and args.duration is None:  # the points' span, recording's clock
        relative, t0, t1 = False, int(points.rows["t"].min()) - POINTS_LEAD_US, int(points.rows["t"].max()) + 1
    if args.piece <= 0:
        raise ConfigError(f"--piece must be positive, got {args.piece}")
    # one piece in memory at a time: the network's steps, the frame baselines' frames, the video's pictures
    rec = stream_recording(args.input, t_start_us=t0, t_end_us=t1, relative=relative,
                           piece_us=max(1, round(1e6 * args.piece)), camera=args.camera)
    if not relative and rec.empty:
        raise ConfigError(f"{args.input} holds nothing from {t0 / 1e6:.6f} s to {t1 / 1e6:.6f} s, the query points' "
                          "time span (from 1 s before the first): their times must be on the recording's clock",
                          args.points)
    if args.window_max_ms is not None and rec.steps_follow_frames:
        raise ConfigError("the recording has frames, so its detector steps follow them; --window-max-ms is for "
                          "recordings without frames", args.input)
    with tqdm(desc=f"track {args.method}", unit="frame", disable=None, file=sys.stderr) as bar:
        tracks = run_method(args.method, rec, weights=args.weights, progress=bar.update, **options)
    if args.smooth_ms:
        tracks = tracks.smoothed(1000 * args.smooth_ms)
    if lens is not None:
        from fedetr.track import undistort_tracks

        tracks = undistort_tracks(tracks, *lens)
    if points is not None and args.method != "shitomasi-lk":
        from fedetr.track import follow_points

        tracks = follow_points(tracks, points, **({} if args.points_radius is None else
                                                   {"radius_px": args.points_radius}))
    path = write_tracks(tracks, args.output)
    print(f"{path}: {tracks.n_tracks} tracks, {len(tracks)} rows ({args.method})")
    if args.video:
        from fedetr.viz import overlay_frames, write_overlay_video

        shown = tracks if lens is None else undistort_tracks(tracks, *lens, inverse=True)  # on the frames' pixels
        pictures = overlay_frames(rec, {args.method: shown}, substeps=args.video_substeps, progress=True)
        n_frames = write_overlay_video(args.video, pictures)
        print(f"{args.video}: {n_frames} frames")
    return 0
