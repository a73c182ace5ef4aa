"""Shared helpers of the frame baselines: 8-bit frames with their times, ids carried by matches."""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, Iterator

import numpy as np

from fedetr.errors import FedetrError
from fedetr.recording import Recording
from fedetr.track import TRACK_DTYPE, Tracks, concat_rows

if TYPE_CHECKING:
    from fedetr.io.stream import RecordingStream


def gray_frames(recording: Recording | RecordingStream, method: str) -> Iterator[tuple[int, np.ndarray, int]]:
    """Yield ``(index, [H, W] uint8 frame, frame time µs)`` (time = end of exposure).

    ``recording``: a :class:`Recording`, or a :class:`~fedetr.io.stream.RecordingStream`, whose
    frames are read piece by piece (:meth:`~fedetr.io.stream.RecordingStream.pieces`).
    Raises :class:`FedetrError` when the recording has no frames (event-only cameras).
    """
    pieces = [recording] if isinstance(recording, Recording) else recording.pieces()
    k = 0
    for piece in pieces:
        fr = piece.frames
        if fr is None:  # a file without a frame stream: its first piece says so
            break
        for j in range(len(fr)):
            img = fr.images[j]
            if img.dtype != np.uint8:
                img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
            yield k, img, int(fr.exposure_end_us[j])
            k += 1
    if not k:
        raise FedetrError(f"{method} needs intensity frames; the recording has none", recording.source)


def mutual_matches(desc0, desc1, min_cossim: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours by cosine similarity (XFeat's matcher).

    Args:
        desc0, desc1: ``[N0, D]`` and ``[N1, D]`` unit-norm descriptors (torch tensors, CPU).
        min_cossim: a pair is kept only if its cosine similarity exceeds this.

    Returns:
        ``(i0 [M], i1 [M])`` int64 indices: ``desc1[i1[m]]`` is the most similar to ``desc0[i0[m]]``
        and the other way round.
    """
    import torch

    sim = desc0 @ desc1.T
    best1 = sim.argmax(dim=1)
    best0 = sim.argmax(dim=0)
    i0 = torch.arange(len(desc0))
    keep = (best0[best1] == i0) & (sim[i0, best1] > min_cossim)
    return i0[keep].numpy(), best1[keep].numpy()


def chain_matches(recording: Recording, method: str, detect: Callable, *, min_cossim: float,
                  max_displacement_px: float, progress=None) -> Tracks:
    """Detect keypoints in every frame and carry track ids along frame-to-frame descriptor matches.

    Args:
        recording: a recording with frames; rows are stamped with each frame's exposure end (µs).
        method: the method's name, for messages and the tracks' metadata.
        detect: ``[H, W] uint8 frame -> (keypoints [N, 2] float64 (x, y) px, descriptors [N, D])``,
            descriptors unit-norm torch tensors on CPU.
        min_cossim: minimum descriptor cosine similarity of a match (:func:`mutual_matches`).
        max_displacement_px: matches moving farther between consecutive frames are rejected.
        progress: optional callable called once per frame.

    Returns:
        :class:`Tracks`: one row per keypoint per frame; a matched keypoint inherits the id of its
        match in the previous frame, the others start new tracks.
    """
    chunks, prev, next_id = [], None, 0
    for _, img, t in gray_frames(recording, method):
        kp, desc = detect(img)
        ids = np.full(len(kp), -1, np.int64)
        if prev is not None and len(kp) and len(prev[0]):
            i0, i1 = mutual_matches(prev[1], desc, min_cossim)
            near = np.linalg.norm(kp[i1] - prev[0][i0], axis=1) <= max_displacement_px
            ids[i1[near]] = prev[2][i0[near]]
        fresh = ids < 0
        ids[fresh] = next_id + np.arange(int(fresh.sum()))
        next_id += int(fresh.sum())
        rows = np.empty(len(kp), TRACK_DTYPE)
        rows["x"], rows["y"], rows["t"], rows["id"] = kp[:, 0], kp[:, 1], t, ids
        chunks.append(rows)
        prev = (kp, desc, ids)
        if progress is not None:
            progress()
    return Tracks(concat_rows(chunks), recording.sensor_size, {"method": method})
