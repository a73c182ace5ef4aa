"""Smooth random 6-DoF camera motion over a plane, as a continuous-time homography H(t).

The model is Metavision's planar-motion generator (spec/simulator.md §3.3): six smooth signals
(rotation vector, translation), each a sum of 10 sinusoids times a slow envelope, optionally frozen
for a pause; camera matrix ``K = [[W/2, 0, W/2], [0, H/2, H/2], [0, 0, 1]]`` of the texture size,
plane normal ``n = (0, 0, 1)`` at depth ``d``, and

    H(t) = K (R(t)^T - t(t) n^T / d) K^-1,   normalised so that H[2, 2] = 1,

which maps reference-image (texture) pixels to sensor pixels at time ``t``: the image at ``t`` is
``cv2.warpPerspective(texture, H(t))`` (:func:`render`). Unlike the reference, which samples key
poses and interpolates them, the signals are evaluated at any time directly, so H(t) is exact and
continuous everywhere; :meth:`PlanarTrajectory.subframe_times` picks the render times so that no
image point moves more than ``max_flow_px`` between consecutive ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from fedetr.errors import ConfigError
from fedetr.recording import Homographies

_BASES = 10


@dataclass(frozen=True)
class MotionParams:
    """Random-trajectory settings. Defaults are the reference generator's (FE-DeTr settings).

    Attributes:
        key_dt_us: range of the duration of one key frame (µs); signals advance by 1 per key frame.
        min_speed, max_speed: range of the sinusoid frequencies (rad per key frame).
        rotation_scale: rotation vector amplitude (rad) at signal value 1.
        translation_scale: translation amplitude (plane-depth units) at signal value 1.
        depth: range of the plane depth ``d``.
        pause_probability: chance of a pause (pose frozen) in a trajectory.
        pause_fraction: pause length as a fraction of the trajectory.
        speed_scale: multiplies all frequencies (``> 1``: faster motion, e.g. for blur).
    """

    key_dt_us: tuple[int, int] = (10_000, 20_000)
    min_speed: float = 1e-4
    max_speed: float = 0.1
    rotation_scale: float = 1.0
    translation_scale: float = 1.0
    depth: tuple[float, float] = (1.0, 2.0)
    pause_probability: float = 0.5
    pause_fraction: float = 0.3
    speed_scale: float = 1.0


def camera_matrix(size: tuple[int, int]) -> np.ndarray:
    """The reference camera matrix ``[3, 3]`` of a ``(width, height)`` texture."""
    w, h = float(size[0]), float(size[1])
    return np.array([[w / 2, 0.0, w / 2], [0.0, h / 2, h / 2], [0.0, 0.0, 1.0]])


def render(texture: np.ndarray, H: np.ndarray, size: tuple[int, int] | None = None) -> np.ndarray:
    """The sensor image of the plane under homography ``H`` (reference pixel -> sensor pixel).

    Args:
        texture: ``[h, w]`` float32 reference image of the plane.
        H: ``[3, 3]`` homography.
        size: sensor ``(width, height)``; default the texture's size.

    Returns:
        ``[height, width]`` image, bilinear, the plane mirrored beyond its borders (as the reference).
    """
    size = (texture.shape[1], texture.shape[0]) if size is None else (int(size[0]), int(size[1]))
    return cv2.warpPerspective(texture, np.asarray(H, dtype=np.float64), size, flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REFLECT_101)


@dataclass(frozen=True)
class PlanarTrajectory:
    """A continuous-time camera trajectory over a plane.

    Attributes:
        size: ``(width, height)`` of the texture and sensor (pixels).
        K: ``[3, 3]`` camera matrix.
        depth: plane depth ``d``.
        key_dt_us: duration of one key frame (µs).
        frequencies, phases: ``[6, 10]`` sinusoid frequencies (rad per key frame) and phases.
        envelope: ``[6]`` envelope frequencies (rad per key frame).
        scale: ``[6]`` amplitudes of the rotation vector (rad) and translation (depth units).
        pause_start, pause_length: frozen span in key frames (length 0: no pause).
    """

    size: tuple[int, int]
    K: np.ndarray
    depth: float
    key_dt_us: float
    frequencies: np.ndarray
    phases: np.ndarray
    envelope: np.ndarray
    scale: np.ndarray
    pause_start: float = 0.0
    pause_length: float = 0.0

    def _signal_time(self, t_us) -> np.ndarray:
        s = np.asarray(t_us, dtype=np.float64) / self.key_dt_us
        return np.where(s < self.pause_start, s, np.maximum(s - self.pause_length, self.pause_start))

    def pose(self, t_us) -> tuple[np.ndarray, np.ndarray]:
        """Rotation vectors and translations ``([N, 3], [N, 3])`` at times ``t_us`` (``[N]``, µs)."""
        s = np.atleast_1d(self._signal_time(t_us))[:, None, None]
        sig = np.sin(self.frequencies * s + self.phases).mean(axis=-1)  # [N, 6]
        sig = sig * (np.sin(self.envelope * s[..., 0]) + 1.0) / 2.0 * self.scale
        return sig[:, :3], sig[:, 3:]

    def homography(self, t_us) -> np.ndarray:
        """Reference-to-sensor homographies ``[N, 3, 3]`` (``H[:, 2, 2] == 1``) at times ``t_us`` (``[N]``, µs)."""
        rvec, tvec = self.pose(t_us)
        R = Rotation.from_rotvec(rvec).as_matrix()
        n = np.array([0.0, 0.0, 1.0])
        M = np.transpose(R, (0, 2, 1)) - tvec[:, :, None] * n[None, None, :] / self.depth
        G = self.K @ M @ np.linalg.inv(self.K)
        return G / G[:, 2:3, 2:3]

    def max_flow(self, t0_us, t1_us) -> np.ndarray:
        """Largest image displacement (pixels) of the probe points (corners, edge midpoints, centre) between times."""
        pts = _probe_points(self.size)
        a = _apply(self.homography(t0_us), pts)
        b = _apply(self.homography(t1_us), pts)
        return np.linalg.norm(b - a, axis=-1).max(axis=-1)

    def subframe_times(self, t_start_us: int, t_end_us: int, max_flow_px: float = 1.0,
                       include=()) -> np.ndarray:
        """Render times in ``[t_start_us, t_end_us]`` with image motion <= ``max_flow_px`` between neighbours.

        The span is cut into steps of at most 5 ms; each step is subdivided uniformly by the ratio of
        its largest probe-point motion to ``max_flow_px`` (plus a 10 % margin for curvature).

        The pause bounds (where the motion stops and restarts) are render times too, so that linear
        interpolation between render times stays exact there.

        Args:
            include: extra times (µs) that must be render times too (frame exposure bounds).

        Returns:
            ``[K]`` int64 strictly increasing times (µs), including both ends.
        """
        if t_end_us <= t_start_us:
            raise ConfigError(f"empty time span [{t_start_us}, {t_end_us}] µs")
        if max_flow_px <= 0:
            raise ConfigError(f"max_flow_px must be positive, got {max_flow_px}")
        coarse = np.unique(np.concatenate([np.arange(t_start_us, t_end_us, 5000.0), [t_end_us]]))
        flow = self.max_flow(coarse[:-1], coarse[1:])
        n = np.maximum(1, np.ceil(flow * 1.1 / max_flow_px)).astype(np.int64)
        offsets = np.concatenate([np.arange(k) / k for k in n])
        starts = np.repeat(coarse[:-1], n)
        widths = np.repeat(np.diff(coarse), n)
        times = np.round(starts + offsets * widths).astype(np.int64)
        kinks = np.round(np.array([self.pause_start, self.pause_start + self.pause_length]) * self.key_dt_us)
        extra = np.concatenate([np.asarray(include, dtype=np.int64), kinks.astype(np.int64)])
        extra = extra[(extra >= t_start_us) & (extra <= t_end_us)]
        return np.unique(np.concatenate([times, [np.int64(t_end_us)], extra]))

    def homographies(self, t_us) -> Homographies:
        """Ground truth sampled at ``t_us`` (``[K]`` strictly increasing µs) as :class:`Homographies`."""
        t_us = np.asarray(t_us, dtype=np.int64)
        return Homographies(t_us=t_us, H=self.homography(t_us))


def random_trajectory(seed: int | np.random.Generator, size: tuple[int, int],
                      duration_us: int, params: MotionParams = MotionParams()) -> PlanarTrajectory:
    """Draw a trajectory (seeded) lasting ``duration_us``; the pause, if any, lies inside it.

    Draws are repeated (from the same generator) until the plane stays in front of the camera over
    the whole image at every millisecond, so the homography never degenerates.
    """
    rng = np.random.default_rng(seed)
    size = (int(size[0]), int(size[1]))
    scale = np.array([params.rotation_scale] * 3 + [params.translation_scale] * 3)
    for _ in range(100):
        key_dt = float(rng.integers(params.key_dt_us[0], params.key_dt_us[1] + 1))
        lo, hi = params.min_speed * params.speed_scale, params.max_speed * params.speed_scale
        freq = rng.uniform(lo, hi, (6, _BASES))
        phase = rng.uniform(np.pi, 10 * np.pi, (6, _BASES))
        env = rng.uniform(lo, hi, 6)
        depth = float(rng.uniform(*params.depth))
        n_keys = duration_us / key_dt
        pause_start = pause_length = 0.0
        if rng.uniform() < params.pause_probability:
            pause_length = params.pause_fraction * n_keys
            pause_start = float(rng.uniform(0.1 * n_keys, max(0.1, 1.0 - 0.1 - params.pause_fraction) * n_keys))
        traj = PlanarTrajectory(size, camera_matrix(size), depth, key_dt, freq, phase, env, scale,
                                pause_start, pause_length)
        if _in_front(traj, duration_us):
            return traj
    raise ConfigError("could not draw a non-degenerate trajectory in 100 tries; reduce the motion scales")


def _probe_points(size: tuple[int, int]) -> np.ndarray:
    w, h = size[0] - 1.0, size[1] - 1.0
    xs, ys = np.meshgrid([0.0, w / 2, w], [0.0, h / 2, h])
    return np.stack([xs.ravel(), ys.ravel()], -1)


def _apply(H: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """``[N, 3, 3]`` homographies applied to ``[P, 2]`` points: ``[N, P, 2]``."""
    hom = np.concatenate([pts, np.ones((len(pts), 1))], -1) @ np.transpose(H, (0, 2, 1))
    return hom[..., :2] / hom[..., 2:]


def _in_front(traj: PlanarTrajectory, duration_us: int) -> bool:
    """No horizon inside the image (w keeps its sign) and a bounded zoom ratio across it (factor 5)."""
    t = np.arange(0, duration_us + 1000, 1000.0)
    Hinv = np.linalg.inv(traj.homography(t))
    pts = _probe_points(traj.size)
    w = (np.concatenate([pts, np.ones((len(pts), 1))], -1) @ np.transpose(Hinv, (0, 2, 1)))[..., 2]
    same_side = (np.sign(w) == np.sign(w[:, :1])).all()
    return bool(same_side and (np.abs(w).min(axis=1) > 0.2 * np.abs(w).max(axis=1)).all())
