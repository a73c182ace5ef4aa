"""Frame camera: exposure (motion blur), gain, clipping, photon and read noise, gamma, 8-bit output.

The sensor sees the plane's irradiance ``E`` (linear, 1.0 = the white level at unit gain):

1. Exposure: ``E_exp = mean of E(t)`` over ``[exposure_start, exposure_end]``, the time integral
   of the rendered sub-frames by the trapezoid rule (so long exposures blur moving edges).
2. Photo-electrons ``N ~ Poisson(E_exp * electrons_at_white)`` (drawn as its Gaussian
   approximation) plus Gaussian read noise (``read_noise_e`` electrons rms): low light gives few
   electrons and a noisy frame.
3. Signal ``s = gain * N / electrons_at_white``, clipped to ``[0, 1]`` (over-exposure, and the
   bright part of HDR scenes), then gamma ``s ** gamma`` (the release's augmentation convention)
   and 8-bit quantisation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from fedetr.errors import ConfigError


@dataclass(frozen=True)
class FrameParams:
    """Frame camera settings.

    Attributes:
        frame_interval_us: time between frame ends (µs).
        exposure_us: exposure duration (µs, ``<= frame_interval_us``); 0 is an instantaneous snapshot.
        gain: multiplies the exposed irradiance before clipping.
        gamma: output ``s ** gamma``.
        electrons_at_white: expected photo-electrons at ``E = 1`` during the exposure; 0 disables
            all sensor noise (shot and read).
        read_noise_e: read-noise standard deviation (electrons).
        quantize: round to 8 bits (uint8 frames); otherwise float32 grey levels in ``[0, 255]``.
    """

    frame_interval_us: int = 25_000
    exposure_us: int = 5_000
    gain: float = 1.0
    gamma: float = 1.0
    electrons_at_white: float = 20_000.0
    read_noise_e: float = 3.0
    quantize: bool = True

    def __post_init__(self):
        if self.frame_interval_us <= 0:
            raise ConfigError(f"frame_interval_us must be positive, got {self.frame_interval_us}")
        if not 0 <= self.exposure_us <= self.frame_interval_us:
            raise ConfigError(f"exposure_us must lie in [0, frame_interval_us = {self.frame_interval_us}], "
                              f"got {self.exposure_us}")
        if self.gain <= 0 or self.gamma <= 0:
            raise ConfigError(f"gain and gamma must be positive, got {self.gain}, {self.gamma}")
        if self.electrons_at_white < 0 or self.read_noise_e < 0:
            raise ConfigError("electrons_at_white and read_noise_e must be >= 0")

    def noiseless(self) -> "FrameParams":
        """The same camera without shot and read noise."""
        return replace(self, electrons_at_white=0.0, read_noise_e=0.0)

    def to_dict(self) -> dict:
        return asdict(self)


def frame_windows(duration_us: int, params: FrameParams, t0_us: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Exposure windows of the frames of a recording over ``[t0_us, t0_us + duration_us]``.

    Frame ``k`` ends at ``t0_us + (k + 1) * frame_interval_us``.

    Returns:
        ``([M], [M])`` int64 exposure starts and ends (µs).
    """
    ends = t0_us + params.frame_interval_us * np.arange(1, duration_us // params.frame_interval_us + 1)
    return (ends - params.exposure_us).astype(np.int64), ends.astype(np.int64)


def exposure_weights(times_us: np.ndarray, start_us: int, end_us: int) -> np.ndarray:
    """Trapezoid weights ``[K]`` (sum 1) of the render times for the mean over ``[start_us, end_us]``.

    Both bounds must be render times; a zero-length exposure puts weight 1 on the render at ``end_us``.
    """
    times_us = np.asarray(times_us, dtype=np.int64)
    lo, hi = np.searchsorted(times_us, [start_us, end_us])
    if hi >= len(times_us) or times_us[lo] != start_us or times_us[hi] != end_us:
        raise ConfigError(f"exposure bounds {start_us}, {end_us} µs are not render times")
    w = np.zeros(len(times_us))
    if hi == lo:
        w[hi] = 1.0
        return w
    dt = np.diff(times_us[lo:hi + 1]).astype(np.float64)
    w[lo:hi] += dt / 2
    w[lo + 1:hi + 1] += dt / 2
    return w / dt.sum()


def sense(exposed: np.ndarray, params: FrameParams, rng: np.random.Generator | None = None) -> np.ndarray:
    """Turn exposed irradiance ``[H, W]`` (float, mean over the exposure) into a frame ``[H, W]``.

    Args:
        exposed: linear irradiance, 1.0 = white at unit gain.
        params: :class:`FrameParams`.
        rng: noise generator; required when the parameters have noise.

    Returns:
        uint8 grey levels (``params.quantize``) or float32 in ``[0, 255]``.
    """
    signal = np.maximum(np.asarray(exposed, dtype=np.float32), 0.0)
    ne = params.electrons_at_white
    if ne > 0:
        if rng is None:
            raise ConfigError("a noisy frame camera needs a random generator")
        # Photon shot noise (variance = mean, its Gaussian approximation: numpy's exact Poisson draw is
        # 50x slower) and read noise, in one normal draw.
        mean = signal * ne
        z = rng.standard_normal(signal.shape, dtype=np.float32)
        signal = np.maximum(mean + np.sqrt(mean + params.read_noise_e ** 2) * z, 0.0) / ne
    out = np.clip(params.gain * signal, 0.0, 1.0) ** params.gamma * 255.0
    if params.quantize:
        return np.round(out).astype(np.uint8)
    return out.astype(np.float32)
