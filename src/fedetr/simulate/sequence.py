"""Synthetic recordings with ground truth: a planar scene, a camera trajectory, events and frames.

:func:`simulate_recording` renders the plane's irradiance along a random trajectory at render
times whose image motion stays <= 1 px, feeds them to the event simulator (streaming, in chunks)
and averages them over each frame's exposure for the frame camera. The result is a
:class:`~fedetr.recording.Recording` whose ``homographies`` hold the exact ground truth at every
render time (frame exposure bounds included); ``homographies.at(t)`` interpolates between them for
any event time to well below 0.1 px.

Conditions (:data:`CONDITIONS`) reproduce the Extreme Corner situations: ``normal``;
``overexposure`` (frame gain x8: the frame clips, events are unaffected since they see log
intensity); ``dark`` (1 % light: few photo-electrons, read noise, high gain; slower photoreceptor
and more shot noise on the event side); ``hdr`` (illumination over 4 decades across the plane);
``blur`` (100 ms frames, 80 ms exposure, twice as fast motion: the reference generator's speed).
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fedetr.errors import ConfigError
from fedetr.recording import EVENT_DTYPE, Frames, Recording
from fedetr.simulate.camera import FrameParams, exposure_weights, frame_windows, sense
from fedetr.simulate.esim import EventParams, EventSimulator
from fedetr.simulate.motion import MotionParams, random_trajectory, render
from fedetr.simulate.scenes import hdr_illumination, make_scene

SIMULATOR_VERSION = 2
"""Bumped whenever the output for a given seed changes (cache keys depend on it)."""

ALBEDO_FLOOR = 0.03
"""Darkest reflectance of a texture (nothing printed is perfectly black): ``albedo = 0.03 + 0.97 * texture``."""


@dataclass(frozen=True)
class Condition:
    """A recording situation: scene light, frame camera, event camera and motion.

    Attributes:
        name: condition name.
        brightness: irradiance of a white surface (1.0: white at unit gain).
        hdr_decades: span of the illumination map in decades (0: uniform light).
        frames: :class:`FrameParams`; events: :class:`EventParams`; motion: :class:`MotionParams`.
        max_flow_px: largest image motion between render times (pixels).
    """

    name: str
    brightness: float
    hdr_decades: float
    frames: FrameParams
    events: EventParams
    motion: MotionParams = MotionParams()
    max_flow_px: float = 1.0


DAVIS_EVENTS = EventParams(threshold_on=0.3, threshold_off=0.3, threshold_sigma=0.03, refractory_us=100.0,
                           leak_hz=0.05, shot_hz=0.1, hot_pixel_fraction=1e-4, hot_pixel_hz=100.0)
"""A DAVIS346-like event camera in good light (thresholds in the middle of the release's training range)."""

HANDHELD = MotionParams(speed_scale=0.5)
"""Half the reference generator's speed: a median image speed of about 150 px/s at 346x260."""

CONDITIONS = {
    "normal": Condition("normal", 0.8, 0.0, FrameParams(exposure_us=5_000), DAVIS_EVENTS, HANDHELD),
    "overexposure": Condition("overexposure", 0.8, 0.0, FrameParams(exposure_us=5_000, gain=8.0), DAVIS_EVENTS,
                              HANDHELD),
    "dark": Condition("dark", 0.01, 0.0,
                      FrameParams(exposure_us=20_000, gain=60.0, electrons_at_white=20_000.0, read_noise_e=3.0),
                      replace(DAVIS_EVENTS, cutoff_hz=300.0, shot_hz=1.0), HANDHELD),
    "hdr": Condition("hdr", 1.0, 4.0, FrameParams(exposure_us=5_000), DAVIS_EVENTS, HANDHELD),
    "blur": Condition("blur", 0.8, 0.0, FrameParams(frame_interval_us=100_000, exposure_us=80_000), DAVIS_EVENTS,
                      MotionParams()),
}
"""The synthetic Extreme Corner conditions (plus ``normal``)."""


def condition(name: str | Condition) -> Condition:
    """The :class:`Condition` called ``name`` (a Condition passes through)."""
    if isinstance(name, Condition):
        return name
    if name not in CONDITIONS:
        raise ConfigError(f"unknown condition {name!r}; choose one of {', '.join(CONDITIONS)}")
    return CONDITIONS[name]


def scene_irradiance(cond: Condition, pattern: str | Path, seed: int, size: tuple[int, int]) -> np.ndarray:
    """The plane's irradiance ``[H, W]`` float32 (linear) for a condition: albedo x light."""
    seeds = _seeds(seed, pattern)
    texture = make_scene(pattern, int(seeds["texture"].generate_state(1)[0]), size)
    irr = cond.brightness * (ALBEDO_FLOOR + (1.0 - ALBEDO_FLOOR) * texture)
    if cond.hdr_decades > 0:
        irr = irr * hdr_illumination(size, int(seeds["light"].generate_state(1)[0]), cond.hdr_decades)
    return irr.astype(np.float32)


def simulate_recording(condition_name: str | Condition, pattern: str | Path, duration_s: float, seed: int = 0,
                       size: tuple[int, int] = (346, 260), *, noise: bool = True, chunk: int = 64,
                       progress: bool = False) -> Recording:
    """Simulate a recording of a planar scene with ground-truth homographies.

    Args:
        condition_name: a name of :data:`CONDITIONS` or a :class:`Condition`.
        pattern: scene name (:func:`~fedetr.simulate.scenes.scene_names`) or image path.
        duration_s: length (s); events span ``[0, duration]``, frame ``k`` ends at ``(k + 1) x interval``.
        seed: seeds everything (texture, light, motion, thresholds, noise): same seed, same arrays.
        size: sensor ``(width, height)`` in pixels.
        noise: ``False`` removes event noise, threshold mismatch, refractory period, photoreceptor
            low-pass and frame sensor noise (frames stay 8-bit): ground-truth checks.
        chunk: render times per event-simulator call.
        progress: show a tqdm bar on stderr.

    Returns:
        :class:`Recording` with events, uint8 frames, ``homographies`` at every render time and
        ``metadata`` (condition, pattern, seed, all parameters).
    """
    cond = condition(condition_name)
    size = (int(size[0]), int(size[1]))
    fparams, eparams = cond.frames, cond.events
    if not noise:
        fparams, eparams = fparams.noiseless(), eparams.noiseless()
    seeds = _seeds(seed, pattern)
    irr = scene_irradiance(cond, pattern, seed, size)
    traj, starts, ends, times = plan_recording(cond, pattern, duration_s, seed, size)
    homographies = traj.homographies(times)
    sim = EventSimulator(size[0], size[1], eparams, seed=int(seeds["events"].generate_state(1)[0]))
    frame_rng = np.random.default_rng(seeds["frames"])

    weights = [exposure_weights(times, s, e) for s, e in zip(starts, ends)]
    bounds = [(int(np.flatnonzero(w)[0]), int(np.flatnonzero(w)[-1])) for w in weights]
    exposed = [None] * len(ends)
    images = np.empty((len(ends), size[1], size[0]), dtype=np.uint8 if fparams.quantize else np.float32)
    chunks = []
    from tqdm import tqdm

    for a in tqdm(range(0, len(times), chunk), desc=f"simulate {cond.name}/{Path(str(pattern)).name}",
                  unit="chunk", disable=not progress, leave=False):
        b = min(a + chunk, len(times))
        imgs = np.stack([render(irr, h) for h in homographies.H[a:b]])
        if a == 0:
            sim.reset(imgs[0], int(times[0]))
            chunks.append(sim.simulate(imgs[1:], times[1:b]))
        else:
            chunks.append(sim.simulate(imgs, times[a:b]))
        for j in _accumulate(exposed, weights, bounds, imgs, a):
            images[j] = sense(exposed[j], fparams, frame_rng)
            exposed[j] = None
    events = np.concatenate(chunks) if chunks else np.empty(0, dtype=EVENT_DTYPE)
    metadata = {
        "source": f"simulated:{cond.name}/{Path(str(pattern)).name}/seed{seed}",
        "simulator": f"fedetr.simulate v{SIMULATOR_VERSION}",
        "condition": cond.name, "pattern": str(pattern), "seed": int(seed), "noise": bool(noise),
        "brightness": cond.brightness, "hdr_decades": cond.hdr_decades,
        "event_params": eparams.to_dict(), "frame_params": fparams.to_dict(),
        "motion": {"depth": traj.depth, "key_dt_us": traj.key_dt_us, "pause_start_us": traj.pause_start * traj.key_dt_us,
                   "pause_us": traj.pause_length * traj.key_dt_us, "speed_scale": cond.motion.speed_scale},
    }
    return Recording(events=events, sensor_size=size, frames=Frames(images, starts, ends),
                     homographies=homographies, metadata=metadata)


def plan_recording(condition_name: str | Condition, pattern: str | Path, duration_s: float, seed: int = 0,
                   size: tuple[int, int] = (346, 260)):
    """The trajectory and time grid :func:`simulate_recording` uses, without rendering anything (cheap).

    Returns:
        ``(trajectory, exposure_starts [M], exposure_ends [M], render_times [K])``, times in µs.
    """
    cond = condition(condition_name)
    size = (int(size[0]), int(size[1]))
    duration_us = int(round(float(duration_s) * 1e6))
    if duration_us < cond.frames.frame_interval_us:
        raise ConfigError(f"duration {duration_s} s is shorter than one frame interval "
                          f"({cond.frames.frame_interval_us} µs)")
    traj = random_trajectory(_seeds(seed, pattern)["motion"], size, duration_us, cond.motion)
    starts, ends = frame_windows(duration_us, cond.frames)
    times = traj.subframe_times(0, duration_us, cond.max_flow_px, include=np.concatenate([starts, ends]))
    return traj, starts, ends, times


def _accumulate(exposed: list, weights: list, bounds: list, imgs: np.ndarray, a: int) -> list[int]:
    """Add renders ``a .. a + len(imgs) - 1`` into the exposures they fall in; return the frames completed."""
    b = a + len(imgs) - 1
    done = []
    for j, (lo, hi) in enumerate(bounds):
        if hi < a or lo > b:
            continue
        i0, i1 = max(lo, a), min(hi, b) + 1
        part = np.tensordot(weights[j][i0:i1].astype(np.float32), imgs[i0 - a:i1 - a], axes=1)
        exposed[j] = part if exposed[j] is None else exposed[j] + part
        if hi <= b:
            done.append(j)
    return done


def _seeds(seed: int, pattern: str | Path) -> dict[str, np.random.SeedSequence]:
    """Independent seed streams per purpose; the pattern name is mixed in (crc32: stable across runs)."""
    key = zlib.crc32(Path(str(pattern)).name.encode())
    names = ("texture", "light", "motion", "events", "frames")
    return dict(zip(names, np.random.SeedSequence([int(seed), key]).spawn(len(names))))
