"""``fedetr info``: what a recording holds (sizes, counts, time span, frame rate, exposures)."""

from __future__ import annotations

import argparse

HELP = ("Describe a recording (.aedat4, .h5 (fedetr, DSEC/EDS, Metavision), .raw/.dat, EC or EDS folder): "
        "sensor size, counts, time span, rates.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", help="recording: .aedat4, .h5/.hdf5 (fedetr, DSEC/EDS or Metavision), "
                        ".raw/.dat (Prophesee), or an EC or EDS dataset folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")


def describe(rec) -> dict:
    """Summary of a :class:`~fedetr.recording.Recording` as a JSON-ready dict.

    Keys: ``source``, ``format``, ``sensor_size`` ([width, height]), ``sensor_size_from`` (where the
    DSEC/EDS or Metavision reader took the size from: ``frames``, ``events`` ...; else None), ``events``,
    ``frames``, ``imu``, ``homographies`` (samples), ``t_start_us``, ``t_end_us``, ``duration_s``,
    ``event_rate_hz`` (events per second over the event span), ``positive_events``,
    ``frame_rate_hz`` (from the exposure ends), ``exposure_us`` ({min, median, max}) and
    ``camera``, and ``detector_window_events`` (the FE-DeTr detector's default step of a recording
    without frames; None with frames). Time fields are None for an empty recording; frame fields
    are None without frames.
    """
    import numpy as np

    n_ev = len(rec.events)
    frames = rec.frames
    n_fr = 0 if frames is None else len(frames)
    n_imu = 0 if rec.imu is None else len(rec.imu)
    empty = n_ev == 0 and n_fr == 0 and n_imu == 0
    t0 = None if empty else rec.t_start_us
    t1 = None if empty else rec.t_end_us
    out = {
        "source": None if rec.source is None else str(rec.source),
        "format": rec.metadata.get("format"),
        "camera": rec.metadata.get("camera"),
        "sensor_size": [rec.width, rec.height],
        "sensor_size_from": rec.metadata.get("sensor_size_from"),
        "event_repair": rec.metadata.get("event_repair"),
        "events": n_ev,
        "frames": n_fr,
        "imu": n_imu,
        "homographies": 0 if rec.homographies is None else len(rec.homographies.t_us),
        "t_start_us": t0,
        "t_end_us": t1,
        "duration_s": None if empty else (t1 - t0) / 1e6,
        "event_rate_hz": None,
        "positive_events": int(np.count_nonzero(rec.events["p"] > 0)),
        "frame_rate_hz": None,
        "exposure_us": None,
        "detector_window_events": None if rec.steps_follow_frames else rec.default_event_window(),
    }
    if n_ev >= 2:
        span = int(rec.events["t"][-1] - rec.events["t"][0])
        out["event_rate_hz"] = n_ev / (span / 1e6) if span > 0 else None
    if n_fr:
        ends = frames.exposure_end_us
        if n_fr >= 2:
            out["frame_rate_hz"] = (n_fr - 1) / ((int(ends[-1]) - int(ends[0])) / 1e6)
        exp = frames.exposure_us
        out["exposure_us"] = {"min": int(exp.min()), "median": float(np.median(exp)), "max": int(exp.max())}
    return out


def _table(info: dict) -> str:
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
    if info["event_repair"]:
        r = info["event_repair"]
        rows.append(("event order", f"repaired on reading: time went back at {r['time_breaks']:,} places (sorted), "
                                    f"{r['dropped']:,} events more than {r['tolerance_us']:,} µs off dropped"))
    if info["frames"]:
        rows.append(("frame rate", "-" if info["frame_rate_hz"] is None else f"{info['frame_rate_hz']:.3f} Hz"))
        e = info["exposure_us"]
        rows.append(("exposure", f"min {e['min']} / median {e['median']:g} / max {e['max']} µs"))
    if info["detector_window_events"] is not None:
        n, rate = info["detector_window_events"], info["event_rate_hz"]
        span = f", about {1e3 * n / rate:.0f} ms at this event rate" if rate else ""
        rows.append(("detector step", f"{n:,} events (no frames; fedetr track --window-events / --window-ms){span}"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def run(args: argparse.Namespace) -> int:
    import json

    from fedetr.io import read_recording

    info = describe(read_recording(args.input))
    print(json.dumps(info, indent=2) if args.json else _table(info))
    return 0
