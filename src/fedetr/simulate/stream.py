"""Streaming training data: voxel grids, blurred frames and ground-truth homographies, per window.

The release trains on videos made of one still image moved by a random planar trajectory
(spec/training.md (e)). :class:`TrainingStream` reproduces that pipeline on the CPU:

* each video is one scene (drawn from ``scenes``) seen along a random trajectory, rendered at
  sub-frame times whose image motion stays <= 1 px; its length is ``L ~ U[min, max)`` sub-frames,
  a multiple of the window length ``R`` (drawn per video from ``raw_frames``);
* a window is ``R`` consecutive sub-frames; its events (from a streaming :class:`EventSimulator`
  whose state persists over the video) fill a ``[bins, H, W]`` voxel grid over
  ``[t_start, t_end)`` (``"released"`` convention; the first window starts at the first sub-frame);
* its frame is the mean of the last ``ceil(R * ratio)`` sub-frames (8-bit levels, as the
  release's uint8 frames), ``ratio ~ U(0.2, 0.6)`` per video: the exposure ends at ``t_end``;
* its ``homographies`` are the exact reference-to-image homographies at the ``num_heatmaps``
  instants ``t_end - (N - 1 - k) * (t_end - t_start) / N``, k = 0..N-1.

With ``corners`` set, each window also gets ``targets``: ``[N, H, W]`` ground-truth corner heatmaps
at the same instants (:mod:`fedetr.simulate.corners`), for fedetr's supervised pretraining.

Augmentations (per video, as the release): gamma ``I <- I ** gamma`` from :data:`GAMMAS` applied
to the texture (so events and frame both see it), pepper noise on the voxel grid with probability
0.5 (5e-4 of the empty cells get U(-1, 1)), and the release's event-noise randomisation
(:func:`~fedetr.simulate.esim.release_params`). fedetr adds one (off by default): with
``event_frame_probability``, a video's frames are replaced by the event image of each window's
voxel grid (:func:`~fedetr.events.event_image`), which is what the detector feeds in place of a
blank frame (clipped white or black all over) or of a recording without frames; and, with
``overexposure_probability``, a video's frames get a gain ``g ~ log-uniform(overexposure_gain)``
before their 8-bit clipping (an over-exposed frame camera; the events, which see log intensity,
are unchanged); and, with ``hot_pixel_probability``, a video's event camera has hot pixels (a
few in 10,000 pixels firing ON events at 50 Hz to 2 kHz, as real DVXplorers do; the detector drops
them at run time, see :func:`fedetr.events.hot_pixels`, but weights that ignore them need no
filter). The release trains on well-exposed frames only.

Everything is drawn from ``SeedSequence([seed, video])``: the stream is deterministic and video
``v`` is the same whatever came before it (give each data-loader worker its own seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from fedetr.errors import ConfigError
from fedetr.events import event_image, voxel_grid
from fedetr.recording import EVENT_DTYPE
from fedetr.simulate.corners import CornerParams, corner_heatmaps, texture_corners
from fedetr.simulate.esim import EventParams, EventSimulator, release_params
from fedetr.simulate.motion import MotionParams, random_trajectory, render
from fedetr.simulate.scenes import make_scene
from fedetr.simulate.sequence import ALBEDO_FLOOR

GAMMAS = (0.1, 0.5, 0.8, 0.85, 0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2, 2.0, 2.5, 4.0, 6.0)
"""The release's gamma augmentation values."""


@dataclass(frozen=True)
class StreamConfig:
    """Settings of :class:`TrainingStream` (defaults: the release's, at its 240x180 size).

    Attributes:
        size: ``(width, height)`` of the sensor (pixels).
        bins: voxel-grid time bins.
        num_heatmaps: instants per window that get a homography.
        raw_frames: window lengths ``R`` in sub-frames; one is drawn per video.
        frames_per_video: ``[min, max)`` video length in sub-frames.
        blur_ratio: range of the exposure as a fraction of the window (per video).
        gammas: gamma values drawn per video (``(1.0,)`` disables the augmentation).
        pepper_probability: chance per video of pepper noise; pepper_fraction: its density.
        event_frame_probability: chance per video that its frames are the windows' event images.
        overexposure_probability: chance per video of an over-exposed frame camera;
            overexposure_gain: ``(lo, hi)`` range of its gain, drawn log-uniformly (1: no change).
        hot_pixel_probability: chance per video of an event camera with hot pixels, a share of
            its pixels drawn log-uniformly from ``hot_pixel_fraction`` (lo, hi), each firing ON
            events at a rate drawn log-uniformly from ``hot_pixel_hz`` (lo, hi) Hz.
        randomize_noise: draw the release's event-noise randomisation per video; else use ``events``.
        events: event camera when ``randomize_noise`` is False.
        motion: trajectory settings; max_flow_px: largest motion between sub-frames (pixels).
        corners: make ground-truth corner heatmaps with these settings (None: no targets).
    """

    size: tuple[int, int] = (240, 180)
    bins: int = 10
    num_heatmaps: int = 10
    raw_frames: tuple[int, ...] = (46,)
    frames_per_video: tuple[int, int] = (200, 6000)
    blur_ratio: tuple[float, float] = (0.2, 0.6)
    gammas: tuple[float, ...] = GAMMAS
    pepper_probability: float = 0.5
    pepper_fraction: float = 5e-4
    event_frame_probability: float = 0.0
    overexposure_probability: float = 0.0
    overexposure_gain: tuple[float, float] = (1.5, 12.0)
    hot_pixel_probability: float = 0.0
    hot_pixel_fraction: tuple[float, float] = (1e-4, 2e-3)
    hot_pixel_hz: tuple[float, float] = (50.0, 2000.0)
    randomize_noise: bool = True
    events: EventParams = field(default_factory=EventParams)
    motion: MotionParams = field(default_factory=MotionParams)
    max_flow_px: float = 1.0
    corners: CornerParams | None = None

    def __post_init__(self):
        if self.bins < 2 or self.num_heatmaps < 1:
            raise ConfigError(f"bins must be >= 2 and num_heatmaps >= 1, got {self.bins}, {self.num_heatmaps}")
        if not self.raw_frames or min(self.raw_frames) < 2:
            raise ConfigError(f"raw_frames must hold window lengths >= 2, got {self.raw_frames}")
        lo, hi = self.frames_per_video
        if not 0 < lo < hi:
            raise ConfigError(f"frames_per_video must be [min, max) with 0 < min < max, got {self.frames_per_video}")
        if not 0 < self.blur_ratio[0] <= self.blur_ratio[1] <= 1:
            raise ConfigError(f"blur_ratio must lie in (0, 1], got {self.blur_ratio}")
        if not 0 <= self.event_frame_probability <= 1:
            raise ConfigError(f"event_frame_probability must lie in [0, 1], got {self.event_frame_probability}")
        if not 0 <= self.overexposure_probability <= 1:
            raise ConfigError(f"overexposure_probability must lie in [0, 1], got {self.overexposure_probability}")
        if not 1 <= self.overexposure_gain[0] <= self.overexposure_gain[1]:
            raise ConfigError(f"overexposure_gain must be (lo, hi) with 1 <= lo <= hi, got {self.overexposure_gain}")
        if not (0 <= self.hot_pixel_probability <= 1 and 0 < self.hot_pixel_fraction[0] <= self.hot_pixel_fraction[1]
                <= 1 and 0 < self.hot_pixel_hz[0] <= self.hot_pixel_hz[1]):
            raise ConfigError(f"hot pixels need a probability in [0, 1], a fraction range (lo, hi) in (0, 1] and a "
                              f"rate range (lo, hi) > 0 Hz, got {self.hot_pixel_probability}, "
                              f"{self.hot_pixel_fraction}, {self.hot_pixel_hz}")


@dataclass
class TrainingWindow:
    """One training step of one video.

    Attributes:
        voxels: ``[bins, H, W]`` float32 voxel grid of the events in ``[t_start_us, t_end_us)``.
        frame: ``[H, W]`` float32 blurred frame in ``[0, 1]``, exposure ending at ``t_end_us`` (or
            the event image of ``voxels``, see ``StreamConfig.event_frame_probability``).
        homographies: ``[N, 3, 3]`` float64 reference-image-to-sensor homographies at ``heatmap_times_us``.
        heatmap_times_us: ``[N]`` int64 instants ``t_end - (N-1-k) * (t_end - t_start) / N`` (µs).
        t_start_us, t_end_us: the window (µs, from the video's start).
        first: True for the first window of a video (reset the recurrent state).
        video: video index in the stream; window: window index in the video.
        scene: the scene name or image path.
        num_events: events in the window (before pepper noise).
        targets: ``[N, H, W]`` float32 corner heatmaps at ``heatmap_times_us``, or None (see ``StreamConfig.corners``).
    """

    voxels: np.ndarray
    frame: np.ndarray
    homographies: np.ndarray
    heatmap_times_us: np.ndarray
    t_start_us: int
    t_end_us: int
    first: bool
    video: int
    window: int
    scene: str
    num_events: int
    targets: np.ndarray | None = None


class TrainingStream:
    """An iterable of :class:`TrainingWindow`, video after video.

    Args:
        scenes: scene names or image paths (e.g. :func:`~fedetr.simulate.scenes.image_folder` of COCO).
        config: :class:`StreamConfig`.
        seed: stream seed.
        num_videos: stop after this many videos (None: endless).

    Example::

        stream = TrainingStream(["camera", "checkerboard"], StreamConfig(size=(160, 120)), seed=0, num_videos=2)
        for w in stream:   # w.voxels [10, 120, 160], w.frame [120, 160], w.homographies [10, 3, 3]
            ...
    """

    def __init__(self, scenes: Sequence[str | Path], config: StreamConfig = StreamConfig(), seed: int = 0,
                 num_videos: int | None = None):
        if not scenes:
            raise ConfigError("a training stream needs at least one scene")
        self.scenes = [str(s) for s in scenes]
        self.config, self.seed, self.num_videos = config, int(seed), num_videos

    def __iter__(self) -> Iterator[TrainingWindow]:
        video = 0
        while self.num_videos is None or video < self.num_videos:
            yield from self.video(video)
            video += 1

    def video(self, index: int) -> Iterator[TrainingWindow]:
        """The windows of video ``index`` (deterministic in ``(seed, index)``)."""
        cfg = self.config
        width, height = cfg.size
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, int(index)]))
        scene = self.scenes[int(rng.integers(len(self.scenes)))]
        R = int(rng.choice(cfg.raw_frames))
        length = int(rng.integers(*cfg.frames_per_video))
        n_windows = max(1, length // R)
        gamma = float(rng.choice(cfg.gammas))
        ratio = float(rng.uniform(*cfg.blur_ratio))
        pepper = bool(rng.uniform() < cfg.pepper_probability)
        eparams = release_params(rng) if cfg.randomize_noise else cfg.events
        texture = make_scene(scene, int(rng.integers(2**31)), cfg.size)
        corners = None if cfg.corners is None else texture_corners(texture, cfg.corners)
        irr = ((ALBEDO_FLOOR + (1.0 - ALBEDO_FLOOR) * texture) ** gamma).astype(np.float32)
        times, traj = _times(rng, cfg, n_windows * R + 1)
        sim_seed = int(rng.integers(2**31))
        # drawn last and only when enabled, so that streams without them keep their data
        event_frames = cfg.event_frame_probability > 0 and bool(rng.uniform() < cfg.event_frame_probability)
        gain = _overexposure_gain(rng, cfg) if cfg.overexposure_probability > 0 else 1.0
        hot_rate = (_hot_pixel_rates(rng, cfg, (height, width))
                    if cfg.hot_pixel_probability > 0 and rng.uniform() < cfg.hot_pixel_probability else None)
        sim = EventSimulator(width, height, eparams, seed=sim_seed, hot_rate=hot_rate)
        sim.reset(render(irr, traj.homography(times[:1])[0]), int(times[0]))
        carry = np.empty(0, dtype=EVENT_DTYPE)
        n_blur = math.ceil(R * ratio)
        for w in range(n_windows):
            sub = times[1 + w * R:1 + (w + 1) * R]
            imgs = np.stack([render(irr, h) for h in traj.homography(sub)])
            events = np.concatenate([carry, sim.simulate(imgs, sub)])
            t_start, t_end = int(times[w * R]), int(sub[-1])
            cut = int(np.searchsorted(events["t"], t_end, "left"))
            events, carry = events[:cut], events[cut:]
            voxels = voxel_grid(events, t_start, t_end, cfg.bins, height=height, width=width, convention="released")
            if pepper:
                _pepper(voxels, rng, cfg.pepper_fraction)
            if event_frames:
                frame = event_image(voxels)
            else:
                frame = (np.round(np.clip(imgs[-n_blur:] * gain, 0.0, 1.0) * 255.0).mean(axis=0) / 255.0
                         ).astype(np.float32)
            k = np.arange(cfg.num_heatmaps)
            instants = np.round(t_end - (cfg.num_heatmaps - 1 - k) * (t_end - t_start) / cfg.num_heatmaps)
            instants = instants.astype(np.int64)
            homographies = traj.homography(instants)
            targets = None if corners is None else corner_heatmaps(corners, homographies, height, width, cfg.corners)
            yield TrainingWindow(voxels=voxels, frame=frame, homographies=homographies,
                                 heatmap_times_us=instants, t_start_us=t_start, t_end_us=t_end, first=w == 0,
                                 video=int(index), window=w, scene=scene, num_events=len(events), targets=targets)


def _overexposure_gain(rng: np.random.Generator, cfg: StreamConfig) -> float:
    """A video's frame gain: log-uniform in ``cfg.overexposure_gain`` with ``cfg.overexposure_probability``, else 1."""
    if rng.uniform() >= cfg.overexposure_probability:
        return 1.0
    return float(_log_uniform(rng, cfg.overexposure_gain))


def _log_uniform(rng: np.random.Generator, bounds: tuple[float, float], size=None):
    lo, hi = bounds
    return np.exp(rng.uniform(np.log(lo), np.log(hi), size))


def _hot_pixel_rates(rng: np.random.Generator, cfg: StreamConfig, shape: tuple[int, int]) -> np.ndarray:
    """``[H, W]`` float32 ON-event rates (Hz) of a camera with hot pixels: ``cfg.hot_pixel_fraction``
    and ``cfg.hot_pixel_hz`` drawn log-uniformly, 0 elsewhere (the simulator's ``hot_rate``)."""
    hot = rng.uniform(size=shape) < _log_uniform(rng, cfg.hot_pixel_fraction)
    return np.where(hot, _log_uniform(rng, cfg.hot_pixel_hz, shape), 0.0).astype(np.float32)


def _times(rng: np.random.Generator, cfg: StreamConfig, count: int):
    """A trajectory and its first ``count`` sub-frame times (µs), extending the span until enough exist."""
    span = max(count * 2_000, 100_000)  # first guess: 2 ms per sub-frame
    traj = random_trajectory(rng, cfg.size, span, cfg.motion)
    while True:
        times = traj.subframe_times(0, span, cfg.max_flow_px)
        if len(times) >= count:
            return times[:count], traj
        span = int(span * 1.5 * count / len(times))


def _pepper(voxels: np.ndarray, rng: np.random.Generator, fraction: float) -> None:
    """In place: each exactly-zero cell, with probability ``fraction``, gets U(-1, 1)."""
    hit = (voxels == 0) & (rng.uniform(size=voxels.shape) < fraction)
    voxels[hit] = rng.uniform(-1.0, 1.0, int(hit.sum())).astype(np.float32)
