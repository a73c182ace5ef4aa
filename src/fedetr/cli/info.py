"""``fedetr info``: what a recording holds (sizes, counts, time span, frame rate, exposures)."""

from __future__ import annotations

import argparse

from fedetr.cli import add_recording_argument

HELP = "Describe a recording (sensor size, counts, time span, rates)."


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_recording_argument(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def describe(recording, homographies: int | None = None) -> dict:
    """Summary of a recording as a JSON-ready dict.

    ``recording``: a :class:`~fedetr.recording.Recording`, or consecutive disjoint pieces of one in
    time order (:meth:`fedetr.io.stream.RecordingStream.pieces`), summed one at a time so that a long
    file never sits in memory whole. ``homographies``: the file's ground-truth sample count, which
    pieces cannot tell (each holds the samples of its range and one beyond each end); None: those
    of ``recording`` (a whole one; 0 for pieces).

    Keys: ``source``, ``format``, ``sensor_size`` ([width, height]), ``sensor_size_from`` (where the
    DSEC/EDS or Metavision reader took the size from: ``frames``, ``events`` ...; else None), ``events``,
    ``frames``, ``imu``, ``homographies`` (samples), ``t_start_us``, ``t_end_us``, ``duration_s``,
    ``event_rate_hz`` (events per second over the event span), ``positive_events``,
    ``frame_rate_hz`` (from the exposure ends), ``exposure_us`` ({min, median, max}) and
    ``camera``, ``event_repair`` and ``frame_repair`` (summed over the pieces, each repaired on its own read), and
    ``hot_pixels`` (how many :meth:`Recording.hot_pixels <fedetr.recording.Recording.hot_pixels>`
    finds in the first 2 s, whose events the FE-DeTr detector drops), ``detector_window_events``
    (the FE-DeTr detector's default step of a recording without frames;
    None with frames). Time fields are None for an empty recording; frame fields are None without frames.
    """
    import numpy as np

    from fedetr.events import HOT_PIXEL_SPAN_US, hot_pixels
    from fedetr.recording import Recording

    whole_homographies = (len(recording.homographies.t_us) if isinstance(recording, Recording)
                          and recording.homographies is not None else 0)
    n_ev = n_pos = n_imu = 0
    ev_t, t0, t1, frame_t, repair, frame_repair, out, window = [], None, None, [], {}, {}, None, None
    head_events = []  # the events of the first HOT_PIXEL_SPAN_US, as Recording.hot_pixels judges them
    for rec in [recording] if isinstance(recording, Recording) else recording:
        if out is None:  # what the first piece tells of the whole
            out = {"source": None if rec.source is None else str(rec.source), "format": rec.metadata.get("format"),
                   "camera": rec.metadata.get("camera"), "sensor_size": [rec.width, rec.height],
                   "sensor_size_from": rec.metadata.get("sensor_size_from")}
            window = rec.default_event_window()
        n_ev += len(rec.events)
        n_pos += int(np.count_nonzero(rec.events["p"] > 0))
        n_imu += 0 if rec.imu is None else len(rec.imu)
        if len(rec.events):
            ev_t = [ev_t[0] if ev_t else int(rec.events["t"][0]), int(rec.events["t"][-1])]
        if rec.frames is not None and len(rec.frames):
            frame_t.append((rec.frames.exposure_end_us.copy(), rec.frames.exposure_us.copy()))  # not views of the piece
        if rec.sample_count():
            t0 = rec.t_start_us if t0 is None else min(t0, rec.t_start_us)
            t1 = rec.t_end_us if t1 is None else max(t1, rec.t_end_us)
            head_events.append(rec.events_between(t0, t0 + HOT_PIXEL_SPAN_US).copy())
        for key, value in rec.metadata.get("event_repair", {}).items():
            repair[key] = value if key == "tolerance_us" else repair.get(key, 0) + value
        for key, value in rec.metadata.get("frame_repair", {}).items():
            frame_repair[key] = frame_repair.get(key, 0) + value
        del rec  # before the next piece is read: one in memory at a time
    ends = np.concatenate([e for e, _ in frame_t]) if frame_t else np.zeros(0, np.int64)
    n_fr = len(ends)
    out.update({
        "event_repair": repair or None,
        "frame_repair": frame_repair or None,
        "hot_pixels": int(hot_pixels(np.concatenate(head_events), out["sensor_size"]).sum()) if head_events else 0,
        "events": n_ev,
        "frames": n_fr,
        "imu": n_imu,
        "homographies": homographies if homographies is not None else whole_homographies,
        "t_start_us": t0,
        "t_end_us": t1,
        "duration_s": None if t0 is None else (t1 - t0) / 1e6,
        "event_rate_hz": None,
        "positive_events": n_pos,
        "frame_rate_hz": None,
        "exposure_us": None,
        "detector_window_events": None if n_fr >= 2 else window,
    })
    if n_ev >= 2:
        span = ev_t[1] - ev_t[0]
        out["event_rate_hz"] = n_ev / (span / 1e6) if span > 0 else None
    if n_fr:
        if n_fr >= 2:
            out["frame_rate_hz"] = (n_fr - 1) / ((int(ends[-1]) - int(ends[0])) / 1e6)
        exp = np.concatenate([x for _, x in frame_t])
        out["exposure_us"] = {"min": int(exp.min()), "median": float(np.median(exp)), "max": int(exp.max())}
    return out


def _table(info: dict) -> str:
    from fedetr.events import HOT_PIXEL_RATIO, HOT_PIXEL_SPAN_US
    from fedetr.recording import MAX_EVENT_WINDOW_US

    def fmt_rate(v, unit):
        if v is None:
            return "-"
        return f"{v / 1e6:.3f} M{unit}" if v >= 1e6 else f"{v:,.1f} {unit}"

    rows = [("source", info["source"] or "-"), ("format", info["format"] or "-")]
    if info["camera"]:
        rows.append(("camera", info["camera"]))
    w, h = info["sensor_size"]
    size_from = f", from {info['sensor_size_from']}" if info["sensor_size_from"] else ""
    rows += [("sensor size", f"{w} x {h} (width x height{size_from})"),
             ("events", f"{info['events']:,}"
              + (f" ({info['positive_events'] / info['events']:.1%} positive)" if info["events"] else "")),
             ("frames", f"{info['frames']:,}"),
             ("IMU samples", f"{info['imu']:,}")]
    if info["homographies"]:
        rows.append(("homographies", f"{info['homographies']:,} ground-truth samples"))
    if info["t_start_us"] is None:
        rows.append(("time span", "- (empty recording)"))
    else:
        rows.append(("time span", f"{info['t_start_us']} .. {info['t_end_us']} µs ({info['duration_s']:.6f} s)"))
    rows.append(("event rate", fmt_rate(info["event_rate_hz"], "ev/s")))
    if info["hot_pixels"]:
        rows.append(("hot pixels", f"{info['hot_pixels']:,} (over {HOT_PIXEL_RATIO:g}x their neighbours' event "
                                   f"count in the first {HOT_PIXEL_SPAN_US / 1e6:g} s; the FE-DeTr methods drop "
                                   "their events)"))
    if info["event_repair"]:
        r = info["event_repair"]
        rows.append(("event order", f"repaired on reading: time went back at {r['time_breaks']:,} places (sorted), "
                                    f"{r['dropped']:,} events more than {r['tolerance_us']:,} µs off dropped"))
    if info["frame_repair"]:
        r = info["frame_repair"]
        rows.append(("frame order", f"repaired on reading: time went back at {r['time_breaks']:,} places (sorted), "
                                    f"{r['dropped']:,} frames ending at an earlier frame's time dropped"))
    if info["frames"]:
        rows.append(("frame rate", "-" if info["frame_rate_hz"] is None else f"{info['frame_rate_hz']:.3f} Hz"))
        e = info["exposure_us"]
        rows.append(("exposure", f"min {e['min']} / median {e['median']:g} / max {e['max']} µs"))
    if info["detector_window_events"] is not None:
        n, rate, cap_ms = info["detector_window_events"], info["event_rate_hz"], MAX_EVENT_WINDOW_US / 1e3
        span = f", about {1e3 * n / rate:.0f} ms at this event rate" if rate else ""
        rows.append(("detector step", f"{n:,} events, at most {cap_ms:g} ms (no frames; fedetr track --window-events "
                                      f"/ --window-ms / --window-max-ms){span}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def _counted(pieces, bar):
    """``pieces``, advancing ``bar`` by each one's events."""
    for piece in pieces:
        n = len(piece.events)
        yield piece
        del piece  # before the next is read
        bar.update(n)


def run(args: argparse.Namespace) -> int:
    import json
    import sys

    from tqdm import tqdm

    from fedetr.io.stream import file_homographies, recording_pieces

    hom = file_homographies(args.input)
    with tqdm(desc="info: reading", unit=" events", unit_scale=True, disable=None, file=sys.stderr,
              leave=False) as bar:  # piece by piece: a long recording never sits in memory whole
        pieces = recording_pieces(args.input, camera=args.camera)
        info = describe(_counted(pieces, bar), 0 if hom is None else len(hom.t_us))
    print(json.dumps(info, indent=2) if args.json else _table(info))
    return 0
