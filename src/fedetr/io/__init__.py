"""Readers and writers for every recording format fedetr accepts, behind two functions.

=================  =========================  ====================================  ==========
format             path                       magic bytes checked                   write
=================  =========================  ====================================  ==========
fedetr HDF5        ``*.h5``, ``*.hdf5``        ``\\x89HDF\\r\\n\\x1a\\n``              yes
DSEC/EDS HDF5      ``*.h5``, ``*.hdf5``       as fedetr HDF5 (no ``format`` attr)   no
AEDAT4 (iniVation) ``*.aedat4``               ``#!AER-DAT4.0``                       yes
AEDAT 3.x (cAER)   ``*.aedat``                ``#!AER-DAT3``                         no
AEDAT 1.0 / 2.0    ``*.aedat``, ``*.aedat2``  ``#!AER-DAT1``, ``#!AER-DAT2``           no
EC dataset folder  a folder with events.txt   (text; every line parsed)             yes
EDS folder         a folder with events.h5    (as DSEC/EDS HDF5; PNG frames)        no
Prophesee RAW      ``*.raw`` (EVT2/2.1/3)      ``% `` header lines                    no
Prophesee DAT      ``*.dat``                  ``% `` header lines                    no
Event Stream       ``*.es`` (DVS, ATIS)        ``Event Stream``                       no
event list (text)  ``*.csv``, ``*.txt``       (text; every line parsed)             no
Metavision HDF5    ``*.hdf5``, ``*.h5``       as fedetr HDF5 (a ``/CD/events`` table) no
MVSEC data file    ``*.hdf5``, ``*.h5``       as fedetr HDF5 (``/davis/left/events``)  no
ROS 1 bag          ``*.bag``                  ``#ROSBAG V2.0``                       yes
ROS 2 bag          a folder, metadata.yaml    (as its ``.db3``/``.mcap`` files)     yes
ROS 2 storage file ``*.db3``, ``*.mcap``      ``SQLite format 3``, ``\\x89MCAP0``   yes
=================  =========================  ====================================  ==========

An HDF5 file without fedetr's ``format`` attribute that holds event columns (``events/x`` ...,
M3ED's ``prophesee/left/x`` ... or ``/x`` ...) is read as DSEC/EDS (:mod:`fedetr.io.dsec`); so is a
folder holding ``events.h5`` and no ``events.txt``, or deep_ev_tracker's EDS sub-sequence folder
(``events/<dt>/<representation>/events.h5``). A Metavision HDF5 event file (``/CD/events``) is read by
:func:`fedetr.io.prophesee.read_prophesee_hdf5` (ECF-compressed ones decoded by :mod:`fedetr.io.ecf`), an
MVSEC data file (``/davis/<camera>/events`` rows) by :func:`fedetr.io.mvsec.read_mvsec`, a ROS 1
or ROS 2 bag (rpg_dvs_ros or Prophesee event messages, images, IMU; a ROS 2 bag folder holds
``metadata.yaml``, and one of its ``.db3``/``.mcap`` files is read alone too) by
:func:`fedetr.io.rosbag.read_rosbag`.
Prophesee RAW/DAT and Event Stream files are decoded by faery. Every error is a
:class:`~fedetr.errors.FedetrError` whose message starts with the file's path. Writes are atomic.
:func:`fedetr.io.stream.stream_recording` reads a file as consecutive time ranges, for the detector
to run over a long recording with one piece in memory.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from fedetr.errors import CorruptFileError, FedetrError, UnknownFormatError
from fedetr.recording import Recording

FORMATS = {
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".aedat4": "aedat4",
    ".aedat": "aedat3",
    ".aedat2": "aedat2",
    ".raw": "prophesee",
    ".dat": "prophesee",
    ".es": "event-stream",
    ".csv": "text",
    ".txt": "text",
    ".bag": "rosbag",
    ".db3": "rosbag2",
    ".mcap": "rosbag2",
}
"""File extension (lower case) → format name. Folders are EC or EDS datasets; :func:`detect_format`
tells DSEC-layout HDF5 (``dsec``) from fedetr's, and a ``.aedat`` file's version (``aedat3`` or
jAER's ``aedat2``) from its first line. ``rosbag2``: ROS 2 storage files (a ROS 2 bag folder,
with ``metadata.yaml``, is one too)."""

MAGIC = {
    "hdf5": (b"\x89HDF\r\n\x1a\n",),
    "aedat4": (b"#!AER-DAT4.0",),
    "aedat3": (b"#!AER-DAT3",),
    "aedat2": (b"#!AER-DAT2", b"#!AER-DAT1"),
    "prophesee": (b"%",),
    "event-stream": (b"Event Stream",),
    "rosbag": (b"#ROSBAG V2.0",),
    "rosbag2": (b"SQLite format 3\x00", b"\x89MCAP0\r\n"),
}
_WRITERS = ("hdf5", "aedat4", "rosbag", "rosbag2", "ec")


def _sniff(head: bytes) -> str | None:
    for name, magics in MAGIC.items():
        if any(head.startswith(m) for m in magics):
            return name
    return None


LFS_POINTER = b"version https://git-lfs"
"""How a Git LFS pointer file begins: what a clone without ``git lfs`` leaves in place of the data."""


def _refuse_lfs_pointer(path: Path, head: bytes) -> None:
    if head.startswith(LFS_POINTER):
        raise UnknownFormatError(f"a Git LFS pointer ({path.stat().st_size} bytes), not the recording itself: "
                                 "fetch the data with `git lfs pull`", path)


def _hdf5_after_user_block(path: Path) -> bool:
    """Whether the HDF5 signature follows a user block (at byte 512, 1024, 2048, ...: HDF5's rule)."""
    signature, offset = MAGIC["hdf5"][0], 512
    with open(path, "rb") as fh:
        while True:
            fh.seek(offset)
            head = fh.read(len(signature))
            if len(head) < len(signature):
                return False
            if head == signature:
                return True
            offset *= 2


def detect_format(path: str | Path) -> str:
    """The format of ``path`` from its extension, confirmed by its first bytes.

    Raises:
        FedetrError: the path does not exist.
        UnknownFormatError: the extension is unknown or the magic bytes belong to another format.
        CorruptFileError: the file is empty.
    """
    path = Path(path)
    if not path.exists():
        raise FedetrError("no such file or folder", path)
    if path.is_dir():
        if (path / "metadata.yaml").is_file() or any(p.suffix in (".db3", ".mcap") for p in path.iterdir()):
            return "rosbag2"  # (without metadata.yaml: read_rosbag says so)
        for name in ("events.txt", "events.h5"):
            if (path / name).is_file():
                with open(path / name, "rb") as fh:
                    _refuse_lfs_pointer(path / name, fh.read(len(LFS_POINTER)))
        if (path / "events.txt").exists():
            return "ec"
        from fedetr.io.dsec import subsequence_events

        return "dsec" if (path / "events.h5").is_file() or subsequence_events(path) is not None else "ec"
    try:
        with open(path, "rb") as fh:
            head = fh.read(len(LFS_POINTER))
    except OSError as exc:
        raise FedetrError(f"cannot read: {exc.strerror or exc}", path) from None
    _refuse_lfs_pointer(path, head)
    if path.name == "events.txt":
        return "ec"
    fmt = FORMATS.get(path.suffix.lower())
    if not head:
        raise CorruptFileError("the file is empty", path)
    looks = _sniff(head)
    if fmt == "text":  # no magic bytes: the reader parses every line
        if looks is None:
            return fmt
        raise UnknownFormatError(f"expected an event list in text, but the file's first bytes look like {looks}",
                                 path)
    if fmt is None:
        hint = f" (its first bytes look like {looks})" if looks else ""
        raise UnknownFormatError(
            f"unknown recording format {path.suffix or '(no extension)'!r}{hint}; supported: "
            f"{', '.join(sorted(FORMATS))} files and EC, EDS or ROS 2 bag folders", path)
    if fmt == "aedat3" and looks == "aedat2":  # .aedat: cAER's 3.1 or jAER's 1.0 / 2.0
        fmt = looks
    if fmt == "hdf5" and looks is None and _hdf5_after_user_block(path):
        looks = fmt
    if looks != fmt:
        hint = f"; it looks like {looks}" if looks else ""
        raise UnknownFormatError(
            f"the file's first bytes {head[:12]!r} are not {fmt} magic bytes "
            f"{' or '.join(repr(m) for m in MAGIC[fmt])}{hint}", path)
    if fmt == "hdf5":
        from fedetr.io.dsec import is_dsec
        from fedetr.io.prophesee import is_prophesee_hdf5

        from fedetr.io.mvsec import is_mvsec

        if is_dsec(path):
            return "dsec"
        return "prophesee-hdf5" if is_prophesee_hdf5(path) else "mvsec" if is_mvsec(path) else fmt
    return fmt


CAMERA_FORMATS = ("aedat4", "dsec", "ec", "mvsec", "rosbag", "rosbag2")
"""Formats whose files may hold several cameras or views (``read_recording(camera=)``)."""


def read_recording(path: str | Path, *, t_start_us: int | None = None, t_end_us: int | None = None,
                   relative: bool = False, camera: str | None = None) -> Recording:
    """Read any supported recording into a :class:`~fedetr.recording.Recording`.

    Args:
        path: a file (``.h5``, ``.hdf5``, ``.aedat4``, ``.aedat``, ``.aedat2``, ``.raw``, ``.dat``, ``.es``,
            ``.csv``, ``.txt``, ``.bag``, ``.db3``, ``.mcap``), an EC or EDS dataset folder, or a ROS 2
            bag folder.
        t_start_us, t_end_us: keep only ``[t_start_us, t_end_us)`` (µs, on the file's own clock;
            None: unbounded), as :meth:`Recording.slice` of the whole file would. fedetr HDF5,
            DSEC/EDS, AEDAT4, ROS bags, Prophesee RAW/DAT and Event Stream files hold only that
            part in memory and stop reading after it; AEDAT 3.x and 2.0 files (memory-mapped)
            decode only the packets or chunks that reach into it; EC folders and Metavision HDF5 files read
            only that part where the sensor size is known without every event (EC: frames or
            ``sensor_size.txt``; Metavision: the attributes), otherwise they are read whole, then
            sliced; so are event lists in text.
        relative: the range counts from the recording's first time stamp
            (:attr:`Recording.t_start_us` of the whole file), e.g. ``t_start_us=2_000_000`` is 2 s in.
        camera: which camera of a file that holds several (:data:`CAMERA_FORMATS`): MVSEC
            ``"left"``/``"right"``, an M3ED file's ``"left"``/``"right"`` event camera, a ROS bag's
            topic namespace (``"/davis/right"``), an AEDAT4 file's camera name
            (``"DAVIS346_00000499"``, a stereo recording); None: the first. In an EC or EDS folder the
            view: ``"raw"`` (the sensor's files) or ``"corrected"`` (deep_ev_tracker's undistorted
            copies, :data:`fedetr.io.ec.VIEWS`, :data:`fedetr.io.dsec.EDS_VIEWS`); None: an EC folder's
            ``raw``, an EDS folder's ``corrected`` where it has one (its raw frames and events come from
            two cameras, not pixel-aligned).

    Raises:
        FedetrError: (a subclass naming the file) for an unknown format, a corrupt or truncated
            file, or data breaking the Recording invariants.
    """
    path = Path(path)
    fmt = detect_format(path)
    if t_start_us is not None and t_end_us is not None and t_end_us <= t_start_us:
        raise FedetrError(f"empty time range [{t_start_us}, {t_end_us}) µs requested", path)
    check_camera(fmt, camera, path)
    options = {} if camera is None else {"camera": camera}
    return _reader(fmt)(path, t_start_us=t_start_us, t_end_us=t_end_us, relative=relative, **options)


def check_camera(fmt: str, camera: str | None, path) -> None:
    """Raise :class:`FedetrError` when a ``camera`` is chosen in a file of format ``fmt`` that holds one."""
    if camera is not None and fmt not in CAMERA_FORMATS:
        raise FedetrError(f"a camera ({camera!r}) was chosen, but only AEDAT4, M3ED and MVSEC files and ROS bags "
                          "hold several cameras, EC and EDS folders views (raw, corrected); "
                          f"this is {fmt}", path)


_READERS = {
    "hdf5": ("fedetr.io.hdf5", "read_hdf5"),
    "dsec": ("fedetr.io.dsec", "read_dsec"),
    "aedat4": ("fedetr.io.aedat4", "read_aedat4"),
    "aedat3": ("fedetr.io.aedat3", "read_aedat3"),
    "aedat2": ("fedetr.io.aedat2", "read_aedat2"),
    "prophesee": ("fedetr.io.prophesee", "read_prophesee"),
    "event-stream": ("fedetr.io.prophesee", "read_prophesee"),
    "text": ("fedetr.io.text", "read_events_text"),
    "prophesee-hdf5": ("fedetr.io.prophesee", "read_prophesee_hdf5"),
    "mvsec": ("fedetr.io.mvsec", "read_mvsec"),
    "ec": ("fedetr.io.ec", "read_ec"),
    "rosbag": ("fedetr.io.rosbag", "read_rosbag"),
    "rosbag2": ("fedetr.io.rosbag", "read_rosbag"),
}
"""Format → (module, reader): ``reader(path, t_start_us=, t_end_us=, relative=)``, imported on first use."""


def _reader(fmt: str):
    module, name = _READERS[fmt]
    return getattr(importlib.import_module(module), name)


def write_recording(rec: Recording, path: str | Path) -> Path:
    """Write ``rec`` to ``path`` (format from the extension: ``.h5``/``.hdf5``, ``.aedat4``, ``.bag``,
    ``.db3``/``.mcap`` (one ROS 2 storage file); a path without extension, or ending in ``/``, writes an
    EC dataset folder; :func:`fedetr.io.rosbag.write_rosbag` writes ROS 2 bag folders).

    The write is atomic: on any failure nothing is left under ``path``.
    """
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower(), "ec" if path.suffix == "" else None)
    if fmt not in _WRITERS:
        raise UnknownFormatError(
            f"cannot write recordings as {path.suffix!r}; writable: .h5, .hdf5, .aedat4, .bag, .db3, .mcap, "
            f"or an EC folder (a path without extension)", path)
    if fmt == "hdf5":
        from fedetr.io.hdf5 import write_hdf5 as writer
    elif fmt == "aedat4":
        from fedetr.io.aedat4 import write_aedat4 as writer
    elif fmt in ("rosbag", "rosbag2"):
        from fedetr.io.rosbag import write_rosbag as writer
    else:
        from fedetr.io.ec import write_ec as writer
    try:
        return writer(rec, path)
    except OSError as exc:
        raise FedetrError(f"cannot write: {exc.strerror or exc}", path) from None


__all__ = ["CAMERA_FORMATS", "FORMATS", "check_camera", "detect_format", "read_recording", "write_recording"]
