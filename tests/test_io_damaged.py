"""Damaged files of every writable format: reading one gives a Recording or one FedetrError naming
the file, never another exception (seeded byte flips, zeroed runs and truncations of small files;
benchmarks/damaged_files.py reads more copies of more kinds, hangs and crashes counted)."""

from __future__ import annotations

import random
import shutil
import warnings

import pytest

from conftest import make_recording
from fedetr.errors import FedetrError, RepairedDataWarning
from fedetr.io import read_recording, write_recording
from fedetr.io.stream import stream_recording
from fedetr.recording import Recording

MUTANTS = 150
"""Damaged copies per format (each bug mended with this test showed within 150 of a seeded run)."""


def damaged_copy(data: bytes, rng: random.Random) -> bytes:
    """``data`` truncated, with 1-32 flipped bits, or with a run of 64 zero bytes."""
    out = bytearray(data)
    mode = rng.choice(("truncate", "flip", "zero"))
    if mode == "truncate":
        return bytes(out[:rng.randrange(1, len(out))])
    if mode == "flip":
        for _ in range(rng.choice((1, 4, 32))):
            i = rng.randrange(len(out))
            out[i] ^= 1 << rng.randrange(8)
    else:
        i = rng.randrange(len(out))
        out[i:i + 64] = bytes(len(out[i:i + 64]))
    return bytes(out)


def _read_both_ways(path) -> None:
    """Read ``path`` whole and piece by piece; only FedetrErrors naming it may come out."""
    for read in (lambda: read_recording(path), lambda: list(stream_recording(path, piece_us=20_000).pieces())):
        try:
            got = read()
        except FedetrError as err:
            assert str(path) in str(err), str(err)
            continue
        assert isinstance(got, Recording) or all(isinstance(p, Recording) for p in got)


def read_damaged_copies(data: bytes, damaged, seed: str) -> None:
    """Write :data:`MUTANTS` seeded damaged copies of ``data`` to ``damaged`` in turn and read each
    both ways (:func:`_read_both_ways`)."""
    rng = random.Random(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RepairedDataWarning)
        for _ in range(MUTANTS):
            damaged.write_bytes(damaged_copy(data, rng))
            _read_both_ways(damaged)


@pytest.mark.parametrize("name", ["a.h5", "a.aedat4", "a.bag", "a.db3", "a.mcap"])
def test_damaged_files_give_a_recording_or_one_fedetr_error(tmp_path, name):
    source = write_recording(make_recording(n_events=3000), tmp_path / "source" / name)
    read_damaged_copies(source.read_bytes(), tmp_path / name, name)


def test_damaged_ec_event_text_gives_a_recording_or_one_fedetr_error(tmp_path):
    source = write_recording(make_recording(n_events=3000), tmp_path / "source")
    text = (source / "events.txt").read_bytes()
    rng = random.Random(0)
    for k in range(MUTANTS):
        folder = shutil.copytree(source, tmp_path / f"ec{k}")
        (folder / "events.txt").write_bytes(damaged_copy(text, rng))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RepairedDataWarning)
            _read_both_ways(folder)
