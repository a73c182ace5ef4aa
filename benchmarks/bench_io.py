"""Recording I/O: write then read a 10 M-event AEDAT4 file (our reader vs dv-processing alone),
HDF5 write / full read / time-range read (with frames), and optionally an EC text folder (write,
read, a 25 ms range) and ROS bags: ROS 1, ROS 2 sqlite3 and ROS 2 MCAP (write, read, a 25 ms range; for
ROS 1 also rosbags' generic deserialiser on the event messages, timed on their first 20 and scaled to all). For AEDAT4 also 25 ms and 1 s range reads, the packet walk that opens
every read (the writer cuts 10 ms event packets, as DV's cameras do), the peak memory of a fresh
process reading the whole file or a 1 s range, and a 25 ms range near the end of a file with frames.

    .venv/bin/python benchmarks/bench_io.py [--events 10000000] [--repeats 3] [--ec] [--rosbag] [--dir DIR]

Events are random (346x260, time-sorted over 10 s) with 250 frames and 10 kHz IMU; files go to a
temporary folder (``--dir`` to choose; it must have about 1 GB free). Times are best of ``--repeats``
(writes once), as wall and process CPU time. The AEDAT4 file holds the events and IMU (no frames). "dv-processing alone" is the
minimal loop: getNextEventBatch until None, then one numpy concatenation; ``read_recording``
checks every packet, decodes events and IMU itself, converts polarity and checks the
Recording invariants (sorted time, coordinates, polarity).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fedetr.io import read_recording, write_recording
from fedetr.io.aedat4 import check_container, scan_container
from fedetr.recording import IMU_DTYPE, Frames, Recording, make_events

W, H = 346, 260


def synthetic(n_events: int, seconds: float = 10.0, fps: float = 25.0) -> Recording:
    rng = np.random.default_rng(0)
    span = int(seconds * 1e6)
    t0 = 1_700_000_000_000_000
    ev = make_events(np.sort(rng.integers(t0, t0 + span, n_events)), rng.integers(0, W, n_events),
                     rng.integers(0, H, n_events), rng.integers(0, 2, n_events))
    m = int(seconds * fps)
    ends = t0 + (np.arange(1, m + 1) * (1e6 / fps)).astype(np.int64)
    frames = Frames(rng.integers(0, 256, (m, H, W), dtype=np.uint8), ends - 5000, ends)
    imu = np.zeros(int(seconds * 1000), IMU_DTYPE)
    imu["t"] = t0 + np.arange(len(imu)) * 1000
    return Recording(events=ev, sensor_size=(W, H), frames=frames, imu=imu, metadata={"camera": "bench"})


def dv_alone(path: Path) -> np.ndarray:
    import dv_processing as dv

    reader = dv.io.MonoCameraRecording(str(path))
    batches = []
    while True:
        b = reader.getNextEventBatch()
        if b is None:
            break
        batches.append(b.numpy())
    return np.concatenate(batches)


def peak_rss_mib(path: Path, t_start_us=None, t_end_us=None) -> float:
    """Peak resident memory (MiB) of a fresh Python process that reads ``path`` (a time range if given)."""
    code = ("import sys, fedetr.io as io; a = [None if v == 'None' else int(v) for v in sys.argv[2:]]; "
            "io.read_recording(sys.argv[1], t_start_us=a[0], t_end_us=a[1]); "
            "print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])")
    out = subprocess.run([sys.executable, "-c", code, str(path), str(t_start_us), str(t_end_us)],
                         check=True, capture_output=True, text=True).stdout
    return int(out.split()[-1]) / 1024


def generic_deserialiser(path: Path, first: int = 20) -> tuple[float, float]:
    """(wall s, CPU s) that rosbags' own deserialiser would take on every event message of the bag
    at ``path``: timed on its ``first`` messages, scaled by the message count."""
    from rosbags.rosbag1 import Reader

    from fedetr.io.rosbag import _ros1_types

    store = _ros1_types()
    with Reader(path) as bag:
        conn = next(c for c in bag.connections if c.topic.endswith("/events"))
        raws = [raw for _, (_, _, raw) in zip(range(first), bag.messages([conn]))]
        (wall, cpu), _ = timed(lambda: [store.deserialize_ros1(raw, conn.msgtype) for raw in raws])
        return wall * conn.msgcount / len(raws), cpu * conn.msgcount / len(raws)


def timed(fn, repeats: int = 1):
    """((best wall s, best CPU s), last result) over ``repeats`` calls."""
    wall, cpu, out = float("inf"), float("inf"), None
    for _ in range(repeats):
        s, c = time.perf_counter(), time.process_time()
        out = fn()
        wall = min(wall, time.perf_counter() - s)
        cpu = min(cpu, time.process_time() - c)
    return (wall, cpu), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=10_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ec", action="store_true", help="also write and read an EC text folder")
    ap.add_argument("--rosbag", action="store_true", help="also write and read ROS 1 and ROS 2 (sqlite3, MCAP) bags")
    ap.add_argument("--dir", help="folder for the files (default: a temporary folder)")
    args = ap.parse_args()
    rec = synthetic(args.events)
    n = len(rec.events)
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        tmp = Path(tmp)
        rows = []
        # warm numba caches / imports on a tiny file so compile time is not counted
        small = rec.slice(rec.t_start_us, rec.t_start_us + 100_000)
        for ext in (".aedat4", ".h5"):
            read_recording(write_recording(small, tmp / f"warm{ext}"))

        ev_imu = Recording(events=rec.events, sensor_size=rec.sensor_size, imu=rec.imu, metadata=rec.metadata)
        sec, path = timed(lambda: write_recording(ev_imu, tmp / "bench.aedat4"))
        rows.append(("AEDAT4 write, events+IMU (dv-processing)", sec, path.stat().st_size))
        sec, raw = timed(lambda: dv_alone(path), args.repeats)
        assert len(raw) == n
        rows.append(("AEDAT4 read, dv-processing alone (events)", sec, None))
        sec, _ = timed(lambda: check_container(path), args.repeats)
        rows.append(("  fedetr's container/LZ4 check alone", sec, None))
        sec, cont = timed(lambda: scan_container(path, skip_native=True), args.repeats)
        rows.append((f"  the packet walk of every read ({len(cont.start):,} packets)", sec, None))
        del cont
        sec, back = timed(lambda: read_recording(path), args.repeats)
        assert np.array_equal(back.events, rec.events) and len(back.imu) == len(rec.imu)
        rows.append(("AEDAT4 read, fedetr read_recording (events+IMU)", sec, None))
        del back, raw
        mid = rec.t_start_us + (rec.t_end_us - rec.t_start_us) // 2
        sec, part = timed(lambda: read_recording(path, t_start_us=mid, t_end_us=mid + 25_000), args.repeats)
        assert np.array_equal(part.events, rec.events_between(mid, mid + 25_000))
        rows.append((f"AEDAT4 read 25 ms ({len(part.events):,} ev)", sec, None))
        sec, part = timed(lambda: read_recording(path, t_start_us=mid, t_end_us=mid + 1_000_000), args.repeats)
        rows.append((f"AEDAT4 read 1 s ({len(part.events):,} ev)", sec, None))
        del part
        peaks = (peak_rss_mib(path), peak_rss_mib(path, mid, mid + 1_000_000))
        late = rec.t_start_us + 9 * (rec.t_end_us - rec.t_start_us) // 10
        sec, path = timed(lambda: write_recording(rec, tmp / "bench_frames.aedat4"))
        rows.append(("AEDAT4 write, events+IMU+frames", sec, path.stat().st_size))
        sec, part = timed(lambda: read_recording(path, t_start_us=late, t_end_us=late + 25_000), args.repeats)
        assert np.array_equal(part.events, rec.events_between(late, late + 25_000))
        rows.append((f"AEDAT4+frames read 25 ms at 90 % ({len(part.frames)} frame)", sec, None))

        sec, path = timed(lambda: write_recording(rec, tmp / "bench.h5"))
        rows.append(("HDF5 write", sec, path.stat().st_size))
        sec, back = timed(lambda: read_recording(path), args.repeats)
        np.testing.assert_array_equal(back.events, rec.events)
        rows.append(("HDF5 read (all)", sec, None))
        del back
        sec, part = timed(lambda: read_recording(path, t_start_us=mid, t_end_us=mid + 25_000), args.repeats)
        rows.append((f"HDF5 read 25 ms ({len(part.events):,} ev, 1 frame)", sec, None))

        if args.ec:
            sec, path = timed(lambda: write_recording(rec, tmp / "bench_ec"))
            rows.append(("EC folder write", sec, sum(p.stat().st_size for p in path.rglob("*") if p.is_file())))
            sec, back = timed(lambda: read_recording(path), args.repeats)
            rows.append(("EC folder read", sec, None))
            del back
            sec, part = timed(lambda: read_recording(path, t_start_us=mid, t_end_us=mid + 25_000), args.repeats)
            assert np.array_equal(part.events, rec.events_between(mid, mid + 25_000))
            rows.append((f"EC read 25 ms ({len(part.events):,} ev, {len(part.frames)} frame)", sec, None))

        if args.rosbag:
            from fedetr.io.rosbag import write_rosbag

            bags = (("ROS bag", lambda: write_recording(rec, tmp / "bench.bag"), "LZ4"),
                    ("ROS 2 bag sqlite3", lambda: write_rosbag(rec, tmp / "bench_db3", storage="sqlite3"), "folder"),
                    ("ROS 2 bag MCAP", lambda: write_rosbag(rec, tmp / "bench_mcap", storage="mcap"), "folder"))
            for label, write, kind in bags:
                sec, path = timed(write)
                files = [p for p in path.rglob("*") if p.is_file()] if path.is_dir() else [path]
                rows.append((f"{label} write ({kind})", sec, sum(p.stat().st_size for p in files)))
                sec, back = timed(lambda: read_recording(path), args.repeats)
                assert np.array_equal(back.events, rec.events) and len(back.frames) == len(rec.frames)
                rows.append((f"{label} read (all)", sec, None))
                del back
                sec, part = timed(lambda: read_recording(path, t_start_us=mid, t_end_us=mid + 25_000), args.repeats)
                assert np.array_equal(part.events, rec.events_between(mid, mid + 25_000))
                rows.append((f"{label} read 25 ms ({len(part.events):,} ev, {len(part.frames)} frame)", sec, None))
                if label == "ROS bag":
                    rows.append(("  rosbags' generic deserialiser, events (scaled)", generic_deserialiser(path), None))

    print(f"{n:,} events, {len(rec.frames)} frames {W}x{H}, {len(rec.imu)} IMU samples")
    print(f"{'':<48} {'wall s':>8} {'CPU s':>8}  {'M ev/s (wall)':>13}")
    for name, (wall, cpu), size in rows:
        rate = f"{n / wall / 1e6:13.1f}" if not name.startswith(("HDF5 read 25", "AEDAT4 read 25", "AEDAT4 read 1 s", "AEDAT4+frames", "EC read 25",
                                                                 "ROS bag read 25", "ROS 2 bag sqlite3 read 25", "ROS 2 bag MCAP read 25", "  ")) \
            else " " * 13
        extra = f"  {size / 2**20:7.1f} MiB" if size else ""
        print(f"{name:<48} {wall:8.3f} {cpu:8.3f}  {rate}{extra}")
    print(f"peak resident memory of a process reading the AEDAT4 file: whole {peaks[0]:.0f} MiB, "
          f"a 1 s range {peaks[1]:.0f} MiB")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} CPUs; "
          f"dv-processing writes on a second thread, so write CPU time can exceed wall time")


if __name__ == "__main__":
    main()
