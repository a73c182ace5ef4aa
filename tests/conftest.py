"""Shared test fixtures.

``SHARED`` is the read-only reference folder (``../shared`` from the project root; override with
``FEDETR_SHARED``). :func:`make_recording` builds a small, valid synthetic :class:`Recording`
(sorted random events, frames with exposures, IMU, homographies) that any test may import::

    from conftest import SHARED, make_recording
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from fedetr.recording import IMU_DTYPE, Frames, Homographies, Recording, make_events

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("FEDETR_SHARED", ROOT.parent / "shared"))
DATA = SHARED / "data"
DVXPLORER_AEDAT4 = DATA / "dvxplorer_events_only.aedat4"
PROPHESEE_EVT2 = DATA / "prophesee_gen3_evt2.raw"


def pytest_sessionstart(session):
    """In CI (``CI`` set) the reference folder must exist: tests that need it may not skip there."""
    if os.environ.get("CI") and not SHARED.is_dir():
        raise pytest.UsageError(f"CI is set but the reference folder {SHARED} does not exist")


def make_recording(n_events: int = 5000, *, width: int = 64, height: int = 48, n_frames: int = 5,
                   frame_interval_us: int = 10_000, exposure_us: int = 2_000, n_imu: int = 50,
                   homographies: bool = True, t0_us: int = 1_000_000, seed: int = 0,
                   frame_dtype=np.uint8, metadata: dict | None = None) -> Recording:
    """A small valid synthetic recording spanning ``n_frames * frame_interval_us`` µs from ``t0_us``.

    Frame k's exposure ends at ``t0_us + (k + 1) * frame_interval_us``; events and IMU samples are
    uniform over ``[t0_us, t0_us + n_frames * frame_interval_us)``. ``n_frames=0`` gives an
    event-only recording; ``n_imu=0`` and ``homographies=False`` leave those streams out.
    """
    rng = np.random.default_rng(seed)
    span = max(n_frames, 1) * frame_interval_us
    t = np.sort(rng.integers(t0_us, t0_us + span, n_events))
    events = make_events(t, rng.integers(0, width, n_events), rng.integers(0, height, n_events),
                         rng.integers(0, 2, n_events))
    frames = None
    if n_frames:
        ends = t0_us + frame_interval_us * np.arange(1, n_frames + 1)
        if np.dtype(frame_dtype) == np.uint8:
            images = rng.integers(0, 256, (n_frames, height, width), dtype=np.uint8)
        else:
            images = (rng.random((n_frames, height, width)) * 255).astype(frame_dtype)
        frames = Frames(images, ends - exposure_us, ends)
    imu = None
    if n_imu:
        imu = np.zeros(n_imu, dtype=IMU_DTYPE)
        imu["t"] = np.linspace(t0_us, t0_us + span, n_imu, endpoint=False).astype(np.int64)
        for name in ("ax", "ay", "az", "gx", "gy", "gz"):
            imu[name] = rng.normal(size=n_imu).astype(np.float32)
    hom = None
    if homographies:
        k = 21
        ht = np.linspace(t0_us, t0_us + span, k).astype(np.int64)
        H = np.tile(np.eye(3), (k, 1, 1))
        H[:, 0, 2] = np.linspace(0, 5, k)
        H[:, 1, 2] = np.linspace(0, -3, k)
        H[:, 0, 1] = np.linspace(0, 0.01, k)
        hom = Homographies(ht, H)
    meta = {"source": "synthetic", "camera": "test", "settings": {"seed": seed, "ratio": 0.5}}
    if metadata:
        meta.update(metadata)
    return Recording(events=events, sensor_size=(width, height), frames=frames, imu=imu,
                     homographies=hom, metadata=meta)


@pytest.fixture
def recording() -> Recording:
    """A fresh :func:`make_recording` with default arguments."""
    return make_recording()


def assert_same_recording(a: Recording, b: Recording, *, metadata: bool = True) -> None:
    """Assert two recordings hold identical streams (and metadata, ignoring ``source`` keys)."""
    assert a.sensor_size == b.sensor_size
    np.testing.assert_array_equal(a.events, b.events)
    assert (a.frames is None) == (b.frames is None)
    if a.frames is not None:
        np.testing.assert_array_equal(a.frames.images, b.frames.images)
        assert a.frames.images.dtype == b.frames.images.dtype
        np.testing.assert_array_equal(a.frames.exposure_start_us, b.frames.exposure_start_us)
        np.testing.assert_array_equal(a.frames.exposure_end_us, b.frames.exposure_end_us)
    assert (a.imu is None) == (b.imu is None)
    if a.imu is not None:
        np.testing.assert_array_equal(a.imu, b.imu)
    assert (a.homographies is None) == (b.homographies is None)
    if a.homographies is not None:
        np.testing.assert_array_equal(a.homographies.t_us, b.homographies.t_us)
        np.testing.assert_array_equal(a.homographies.H, b.homographies.H)
    if metadata:
        strip = lambda m: {k: v for k, v in m.items() if k not in ("source", "original_source")}
        assert strip(a.metadata) == strip(b.metadata)
