"""Read many seeded damaged copies of each file kind and count what comes out.

Each copy is truncated, has 1-32 flipped bits or a run of 64 zeroed bytes (the damage of
tests/test_io_damaged.py, more copies and more kinds: the shared real AEDAT4 and Prophesee files,
track files, weights, and the formats fedetr reads but does not write, made by the tests' writers:
an ECF-compressed Metavision HDF5 file, an Event Stream file, a CSV event list, an AEDAT 3.1 file,
an AEDAT 2.0 file, a Prophesee EVT 2.1 file). A reader may return data or raise one FedetrError
naming the file; anything else is a finding. The reads run in a worker process, so that a hang or a crash inside a C library
(libhdf5 can do both) is counted too: the worker is then restarted for the next copy.

    .venv/bin/python benchmarks/damaged_files.py --copies 200 [--kinds h5 bag ...] [--seed 0]
"""

from __future__ import annotations

import argparse
import random
import select
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))  # the test's recording and damage, one implementation

SHARED = HERE.parent.parent / "shared"
KINDS = {  # kind: (file name, how it is read)
    "h5": ("a.h5", "recording"), "aedat4": ("a.aedat4", "recording"), "bag": ("a.bag", "recording"),
    "db3": ("a.db3", "recording"), "mcap": ("a.mcap", "recording"),
    "dvxplorer-aedat4": ("dvxplorer_events_only.aedat4", "recording"),
    "prophesee-raw": ("prophesee_gen3_evt2.raw", "recording"),
    "tracks-h5": ("t.h5", "tracks"), "tracks-csv": ("t.csv", "tracks"), "tracks-txt": ("t.txt", "tracks"),
    "weights": ("fedetr_default.pt", "weights"),
    "metavision-ecf": ("a.hdf5", "recording"), "event-stream": ("a.es", "recording"),
    "csv": ("a.csv", "recording"), "aedat3": ("a.aedat", "recording"), "aedat2": ("b.aedat", "recording"),
    "evt21": ("a.raw", "recording"),
}


def _sources(folder: Path, kinds: list[str]) -> dict[str, Path]:
    """The undamaged file of each kind: written from the tests' small recording, or shared ones."""
    import numpy as np

    import fedetr
    from conftest import make_recording
    from fedetr.io import write_recording
    from fedetr.io.tracks import write_tracks
    from fedetr.track import Tracks

    rec = make_recording(n_events=3000)
    rng = np.random.default_rng(0)
    tracks = Tracks.from_columns(rng.random(300) * 60, rng.random(300) * 40, np.sort(rng.integers(0, 10**6, 300)),
                                 rng.integers(0, 20, 300), sensor_size=(64, 48))
    out = {}
    for kind in kinds:
        name, how = KINDS[kind]
        if kind in ("dvxplorer-aedat4", "prophesee-raw"):
            out[kind] = SHARED / "data" / name
        elif kind == "weights":
            out[kind] = Path(fedetr.__file__).parent / "weights" / name
        elif how == "tracks":
            out[kind] = write_tracks(tracks, folder / name)
        elif kind in _OTHER_SOURCES:  # formats fedetr reads but does not write: the tests' writers
            out[kind] = _OTHER_SOURCES[kind](folder / name)
        else:
            out[kind] = write_recording(rec, folder / name)
    return out


def _ecf_source(path: Path) -> Path:
    from test_io_ecf import MODES, _ecf_hdf5, _events

    ev = _events(3000, seed=5)
    ev["x"] %= 346
    ev["y"] %= 260
    return _ecf_hdf5(path, ev, 1024, MODES, raw_chunk=1, geometry="346x260")


def _event_stream_source(path: Path) -> Path:
    from test_io_prophesee import _event_stream

    _event_stream(path, n=3000)
    return path


def _csv_source(path: Path) -> Path:
    from test_io_text import dv_csv

    dv_csv(path)
    return path


def _aedat3_source(path: Path) -> Path:
    from test_io_aedat3 import _file

    _file(path, n=2000)
    return path


def _aedat2_source(path: Path) -> Path:
    from test_io_aedat2 import _davis_file

    _davis_file(path, n=1000)
    return path


def _evt21_source(path: Path) -> Path:
    from test_io_prophesee import _evt21_file

    _evt21_file(path, [(5000 + 37 * i, (11 * i) % 600, (7 * i) % 480, bool(i % 3)) for i in range(3000)], True)
    return path


_OTHER_SOURCES = {"metavision-ecf": _ecf_source, "event-stream": _event_stream_source, "csv": _csv_source,
                  "aedat3": _aedat3_source, "aedat2": _aedat2_source, "evt21": _evt21_source}


def _worker() -> None:
    """Read ``how path`` lines from stdin; answer ``ok``, ``fedetr`` or ``other TYPE: message`` per line."""
    import fedetr
    from fedetr.errors import FedetrError, RepairedDataWarning
    from fedetr.io import read_recording
    from fedetr.io.stream import stream_recording
    from fedetr.io.tracks import read_tracks

    warnings.simplefilter("ignore", RepairedDataWarning)
    reads = {"recording": [read_recording, lambda p: list(stream_recording(p, piece_us=20_000).pieces())],
             "tracks": [read_tracks], "weights": [fedetr.load_model]}
    for line in sys.stdin:
        how, path = line.rstrip("\n").split(" ", 1)
        answer = "ok"
        for read in reads[how]:
            try:
                read(path)
            except FedetrError as err:
                if path not in str(err):
                    answer = f"other FedetrError without the path: {err}"
                    break
                answer = "fedetr"
            except Exception as err:  # noqa: BLE001 - counting them is the point
                answer = f"other {type(err).__name__}: {str(err)[:120]}"
                break
        print(answer, flush=True)


class _Reader:
    """A worker process, restarted after a hang or a crash."""

    def __init__(self):
        self.proc = None

    def ask(self, how: str, path: Path, timeout_s: float) -> str:
        if self.proc is None or self.proc.poll() is not None:
            self.proc = subprocess.Popen([sys.executable, __file__, "--worker"], stdin=subprocess.PIPE,
                                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        self.proc.stdin.write(f"{how} {path}\n")
        self.proc.stdin.flush()
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not ready:
            self.proc.kill()
            self.proc.wait()
            return "hang"
        line = self.proc.stdout.readline()
        if not line:
            code = self.proc.wait()
            return f"crash (exit {code})"
        return line.rstrip("\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=200, help="damaged copies per kind")
    ap.add_argument("--kinds", nargs="+", choices=list(KINDS), default=list(KINDS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a read counts as a hang")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return _worker()
    from test_io_damaged import damaged_copy

    reader = _Reader()
    print(f"{args.copies} damaged copies per kind, seed {args.seed}")
    print("| kind | read | FedetrError | other exception | hang | crash |")
    print("|---|---|---|---|---|---|")
    details = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for kind, source in _sources(folder, args.kinds).items():
            data, how = source.read_bytes(), KINDS[kind][1]
            rng = random.Random(f"{args.seed}/{kind}")
            counts = dict.fromkeys(("ok", "fedetr", "other", "hang", "crash"), 0)
            damaged = folder / f"damaged_{source.name}"
            for copy in range(args.copies):
                damaged.write_bytes(damaged_copy(data, rng))
                answer = reader.ask(how, damaged, args.timeout)
                key = answer.split(" ", 1)[0]
                counts[key] += 1
                if key not in ("ok", "fedetr"):
                    details.append(f"{kind} copy {copy}: {answer}")
            print(f"| {kind} | {counts['ok']} | {counts['fedetr']} | {counts['other']} | {counts['hang']} | "
                  f"{counts['crash']} |", flush=True)
    if reader.proc is not None and reader.proc.poll() is None:
        reader.proc.stdin.close()
        reader.proc.wait()
    print("\n".join(details) or "no findings")


if __name__ == "__main__":
    main()
