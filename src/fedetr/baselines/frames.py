"""Shared helpers of the frame baselines: 8-bit frames with their times, ids carried by matches."""

from __future__ import annotations

import numpy as np

from fedetr.errors import FedetrError
from fedetr.recording import Recording


def gray_frames(recording: Recording, method: str):
    """Yield ``(index, [H, W] uint8 frame, frame time µs)`` (time = end of exposure).

    Raises :class:`FedetrError` when the recording has no frames (event-only cameras).
    """
    fr = recording.frames
    if fr is None or len(fr) == 0:
        raise FedetrError(f"{method} needs intensity frames; the recording has none", recording.source)
    for k in range(len(fr)):
        img = fr.images[k]
        if img.dtype != np.uint8:
            img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
        yield k, img, int(fr.exposure_end_us[k])
