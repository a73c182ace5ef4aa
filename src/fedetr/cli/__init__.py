"""The ``fedetr`` command line: one sub-command per module in this package.

Each sub-command module defines ``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``.
Modules import their heavy dependencies (torch, cv2) inside ``run`` so that ``--help`` stays fast.
A :class:`~fedetr.errors.FedetrError` is printed as one line on stderr and exits with status 2; a
:class:`~fedetr.errors.RepairedDataWarning` as one line too.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from fedetr import __version__
from fedetr.errors import FedetrError, RepairedDataWarning

DEFAULT_METHOD = "fedetr-refined"
"""What ``fedetr track`` and ``fedetr demo`` run: on recordings with frames it keeps more tracks than ``fedetr``,
which follow the scene better (README, "Frame refinement"); without frames the two give the same tracks."""

COMMANDS = ["demo", "info", "simulate", "track", "eval", "benchmark", "train", "export", "convert"]
"""Sub-command names; ``fedetr.cli.<name>`` implements each (``eval`` lives in ``evaluate``)."""

_MODULES = {"eval": "evaluate"}


def parse_size(text: str, *, minimum: int) -> tuple[int, int]:
    """Parse a ``--size WIDTHxHEIGHT`` option into ``(width, height)`` pixels, each >= ``minimum``.

    Raises :class:`~fedetr.errors.ConfigError` naming the option and the problem.
    """
    from fedetr.errors import ConfigError

    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--size must be WIDTHxHEIGHT (e.g. 346x260), got {text!r}") from None
    if w < minimum or h < minimum:
        raise ConfigError(f"--size {text} is too small (at least {minimum}x{minimum})")
    return w, h


def parse_threshold_pair(text: str, option: str) -> tuple[float, float]:
    """Parse ``KEEP/BIRTH`` heat thresholds (e.g. ``0.3/0.36``) into ``(keep, birth)``.

    Raises :class:`~fedetr.errors.ConfigError` naming ``option`` and the problem.
    """
    from fedetr.errors import ConfigError

    try:
        keep, birth = (float(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"{option} takes KEEP/BIRTH, e.g. 0.3/0.36, got {text!r}") from None
    return keep, birth


RECORDING_KINDS = (".aedat4, .aedat (AEDAT 3.x, jAER 1.0 / 2.0), .aedat2, .bag (ROS 1), .db3/.mcap or a folder "
                   "(ROS 2), .h5/.hdf5 (fedetr, DSEC/EDS, Metavision or MVSEC), .raw/.dat (Prophesee), .es (Event "
                   "Stream), .csv/.txt (event lists), or an EC or EDS dataset folder")
"""What a command's recording argument may be (``fedetr.io.read_recording``'s formats), for help texts."""


def add_recording_argument(parser: argparse.ArgumentParser) -> None:
    """The positional ``input`` (a recording file or folder) and ``--camera``."""
    parser.add_argument("input", help=f"recording: {RECORDING_KINDS}")
    parser.add_argument("--camera", help="which camera of an MVSEC or M3ED file (left, right), a ROS bag (its "
                        "topic namespace, e.g. /davis/right) or a stereo AEDAT4 file (its camera name, e.g. "
                        "DAVIS346_00000499), default the first; of an EC or EDS folder its view: raw (the sensor's "
                        "files) or corrected (deep_ev_tracker's undistorted copies, in the EC/EDS ground truth's "
                        "pixels; an EDS folder's default where it has them)")


def add_time_range_arguments(parser: argparse.ArgumentParser, what: str = "process") -> None:
    """``--start`` and ``--duration`` (seconds, from the recording's first time stamp; see :func:`time_range`)."""
    parser.add_argument("--start", type=float, help="start time in seconds from the recording's beginning")
    parser.add_argument("--duration", type=float, help=f"length in seconds to {what}")


def time_range(args: argparse.Namespace) -> tuple[int | None, int | None]:
    """``(t_start_us, t_end_us)`` of ``--start`` / ``--duration``, counted from the recording's first
    time stamp (``relative=True`` reads; None: unbounded). Raises :class:`~fedetr.errors.ConfigError`
    for a duration that is not positive."""
    from fedetr.errors import ConfigError

    if args.duration is not None and args.duration <= 0:
        raise ConfigError("--duration must be positive")
    t0 = None if args.start is None else int(1e6 * args.start)
    t1 = None if args.duration is None else int(1e6 * (args.start or 0.0)) + int(1e6 * args.duration)
    return t0, t1


def add_device_argument(parser: argparse.ArgumentParser) -> None:
    """The ``--device`` option of the commands that run the FE-DeTr network (see :func:`parse_device`)."""
    parser.add_argument("--device", default="auto",
                        help="torch device of the FE-DeTr network: auto (a CUDA GPU if torch sees one, else the "
                             "CPU), cpu, cuda or cuda:N")


def parse_device(text: str, weights: str | None = None) -> str:
    """A ``--device`` value as a torch device name: ``auto`` is ``cuda`` where torch sees a CUDA GPU,
    else ``cpu`` (always ``cpu`` for ``weights`` that are an exported ``.onnx`` graph, which ONNX
    Runtime runs on the CPU here). Raises :class:`~fedetr.errors.ConfigError` for a name torch does
    not know, or a GPU that is not there."""
    import torch

    from fedetr.errors import ConfigError

    if text == "auto":
        onnx = str(weights or "").lower().endswith(".onnx")
        return "cuda" if torch.cuda.is_available() and not onnx else "cpu"
    try:
        device = torch.device(text)
    except RuntimeError:
        raise ConfigError(f"--device {text!r} is not a torch device (auto, cpu, cuda or cuda:N)") from None
    if device.type not in ("cpu", "cuda"):
        raise ConfigError(f"--device {text}: fedetr runs on cpu or cuda")
    if device.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if (device.index or 0) >= count:
            raise ConfigError(f"--device {text}: torch sees {count} CUDA GPU(s)")
    return str(device)


def _load(name: str):
    return importlib.import_module(f"fedetr.cli.{_MODULES.get(name, name)}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fedetr", description="Keypoint detection and tracking with frames and events.")
    parser.add_argument("--version", action="version", version=f"fedetr {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        module = _load(name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


_default_formatwarning = warnings.formatwarning


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """fedetr's own warnings (a file repaired on reading) as one line, without source lines."""
    if issubclass(category, RepairedDataWarning):
        return f"fedetr: warning: {message}\n"
    return _default_formatwarning(message, category, filename, lineno, line)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    warnings.formatwarning = _one_line_warning
    try:
        return int(args._run(args) or 0)
    except FedetrError as exc:
        print(f"fedetr {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"fedetr {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
