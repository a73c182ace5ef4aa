"""Event-simulator throughput at 346x260: sub-frames per second.

Wall time is what a shared machine gave; "per CPU-second" divides by the process's CPU time over
all threads, so with T threads an idle machine reaches up to T times that figure.

Measures (1) the event simulator alone on pre-rendered sub-frames (the figure the issue's goal of
>= 1000 sub-frames/s on 2 cores refers to), (2) rendering alone (OpenCV warps), (3) the whole
``simulate_recording`` pipeline (render + events + frame exposure/sensor), per sub-frame, and (4)
the training stream at 160x120 (windows of 46 sub-frames, per second).

    .venv/bin/python benchmarks/bench_simulator.py [--threads 2] [--seconds 2] [--pattern polygons]
"""

from __future__ import annotations

import argparse
import os
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2, help="numba and OpenCV threads (default 2)")
    parser.add_argument("--seconds", type=float, default=2.0, help="simulated seconds (default 2)")
    parser.add_argument("--pattern", default="polygons")
    parser.add_argument("--condition", default="normal")
    args = parser.parse_args()

    import cv2
    import numba
    import numpy as np

    from fedetr.simulate.esim import EventSimulator
    from fedetr.simulate.motion import random_trajectory, render
    from fedetr.simulate.sequence import condition, scene_irradiance, simulate_recording
    from fedetr.simulate.stream import StreamConfig, TrainingStream

    numba.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    size = (346, 260)
    cond = condition(args.condition)
    duration = int(args.seconds * 1e6)
    irr = scene_irradiance(cond, args.pattern, 0, size)
    traj = random_trajectory(0, size, duration, cond.motion)
    times = traj.subframe_times(0, duration)
    Hs = traj.homography(times)

    t0 = time.perf_counter()
    imgs = np.stack([render(irr, h) for h in Hs])
    t_render = time.perf_counter() - t0

    sim = EventSimulator(*size, cond.events, seed=0)
    sim.reset(imgs[0], times[0])
    sim.simulate(imgs[1:3], times[1:3])  # compile / load the cached kernel
    sim.reset(imgs[0], times[0])
    n_events = 0
    t0, c0 = time.perf_counter(), time.process_time()
    for a in range(1, len(times), 64):
        n_events += len(sim.simulate(imgs[a:a + 64], times[a:a + 64]))
    t_esim, c_esim = time.perf_counter() - t0, time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    rec = simulate_recording(cond, args.pattern, args.seconds, 0, size)
    t_full, c_full = time.perf_counter() - t0, time.process_time() - c0
    k = len(times) - 1
    print(f"machine: {os.cpu_count()} CPUs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"threads {args.threads}")
    print(f"scene {args.pattern}/{args.condition} 346x260, {args.seconds:g} s: {k} sub-frames, "
          f"{n_events} events ({n_events / args.seconds / 1e6:.2f} Mev/s)")
    stream = TrainingStream([args.pattern], StreamConfig(size=(160, 120), frames_per_video=(460, 461)), seed=0,
                            num_videos=2)
    t0, c0 = time.perf_counter(), time.process_time()
    n_windows = sum(1 for _ in stream)
    t_stream, c_stream = time.perf_counter() - t0, time.process_time() - c0

    n_full = len(rec.homographies.t_us)
    print(f"event simulator alone : {k / t_esim:8.0f} sub-frames/s wall, {k / c_esim:8.0f} per CPU-second")
    print(f"rendering alone       : {len(times) / t_render:8.0f} sub-frames/s wall")
    print(f"simulate_recording    : {n_full / t_full:8.0f} sub-frames/s wall, {n_full / c_full:8.0f} per CPU-second "
          f"({t_full:.1f} s for {args.seconds:g} s of recording, {len(rec.frames)} frames)")
    print(f"training stream 160x120: {n_windows / t_stream:6.1f} windows/s wall, {n_windows / c_stream:6.1f} per "
          f"CPU-second (R = 46 sub-frames per window, release noise randomisation)")


if __name__ == "__main__":
    main()
