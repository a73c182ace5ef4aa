"""The synthetic Extreme Corner benchmark: 4 conditions x 4 planar patterns x 2 seeds, with ground truth.

The paper's Extreme Corner recordings (DAVIS346; Normal / Blur / Dark / Over) cannot be
downloaded and have no ground truth. This benchmark re-creates their situations with the
simulator (:data:`~fedetr.simulate.sequence.CONDITIONS`): 32 sequences of 10 s at 346x260, 25 ms
frames (100 ms for ``blur``), deterministic by seed, each with the exact homography at every
render time. Sequences are generated on first use and cached as fedetr HDF5 files in
``$FEDETR_CACHE/extreme_corner_synthetic`` (default ``~/.cache/fedetr``); the file name carries a
hash of the spec and of :data:`~fedetr.simulate.sequence.SIMULATOR_VERSION`, so a changed
simulator never reads a stale file. ``mini`` is the CI variant: 4 conditions x 1 pattern x 1 seed,
0.5 s at 160x120.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

from fedetr.errors import FedetrError
from fedetr.recording import Recording
from fedetr.simulate.sequence import SIMULATOR_VERSION, simulate_recording

CONDITIONS = ("overexposure", "dark", "hdr", "blur")
PATTERNS = ("checkerboard", "polygons", "blobs", "lines")
SEEDS = (0, 1)


@dataclass(frozen=True)
class SequenceSpec:
    """One benchmark sequence.

    Attributes:
        condition: a condition name; pattern: a scene name; seed: the simulation seed.
        duration_s: length (s); size: sensor ``(width, height)`` (pixels).
    """

    condition: str
    pattern: str
    seed: int
    duration_s: float = 10.0
    size: tuple[int, int] = (346, 260)

    @property
    def name(self) -> str:
        """``condition/pattern_seedN``: the sequence's name in results tables."""
        return f"{self.condition}/{self.pattern}_seed{self.seed}"

    @property
    def filename(self) -> str:
        """Cache file name: readable part plus a hash of the spec and the simulator version."""
        key = json.dumps({**asdict(self), "simulator": SIMULATOR_VERSION}, sort_keys=True)
        digest = hashlib.sha256(key.encode()).hexdigest()[:10]
        w, h = self.size
        return f"{self.condition}_{self.pattern}_seed{self.seed}_{w}x{h}_{self.duration_s:g}s_{digest}.h5"


def extreme_corner_specs(mini: bool = False, seeds: Sequence[int] | None = None) -> list[SequenceSpec]:
    """The benchmark's sequences: 32 (4 conditions x 4 patterns x 2 seeds, 10 s, 346x260) or the 4 of ``mini``.

    ``seeds`` replaces the simulation seeds (default :data:`SEEDS`, ``(0,)`` for ``mini``): other
    seeds give new sequences of the same conditions and patterns, for checking a choice made on these.
    """
    if mini:
        return [SequenceSpec(c, "polygons", s, duration_s=0.5, size=(160, 120)) for c in CONDITIONS for s in seeds or (0,)]
    return [SequenceSpec(c, p, s) for c in CONDITIONS for p in PATTERNS for s in seeds or SEEDS]


def cache_dir() -> Path:
    """Where sequences are cached: ``$FEDETR_CACHE/extreme_corner_synthetic`` (default ``~/.cache/fedetr``)."""
    root = os.environ.get("FEDETR_CACHE") or Path.home() / ".cache" / "fedetr"
    return Path(root) / "extreme_corner_synthetic"


def sequence_path(spec: SequenceSpec) -> Path:
    """The cache file of ``spec`` (it may not exist yet)."""
    return cache_dir() / spec.filename


def load_sequence(spec: SequenceSpec, *, progress: bool = False) -> Recording:
    """The recording of ``spec``: read from the cache, or simulated and cached first.

    A cache file that cannot be read (truncated by a crash outside our atomic writes, foreign
    content) is regenerated.
    """
    from fedetr.io import read_recording, write_recording

    path = sequence_path(spec)
    if path.exists():
        try:
            return read_recording(path)
        except FedetrError:
            path.unlink()
    rec = simulate_recording(spec.condition, spec.pattern, spec.duration_s, spec.seed, spec.size, progress=progress)
    rec.metadata["benchmark"] = spec.name
    write_recording(rec, path)
    rec.metadata["source"] = str(path)
    return rec
