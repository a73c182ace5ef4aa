"""The fedetr error hierarchy.

Every error a user can cause (bad file, bad argument, bad checkpoint) is a ``FedetrError``; the CLI
prints its message on one line and exits with status 2. Messages name the file and the problem.
"""

from __future__ import annotations

from pathlib import Path


class FedetrError(Exception):
    """Base class of every user-facing fedetr error.

    Args:
        message: what is wrong, in one sentence.
        path: the file concerned, if any; it is prefixed to the message.
    """

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else Path(path)
        self.problem = message
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class UnknownFormatError(FedetrError):
    """The file's extension or magic bytes match no supported format."""


class CorruptFileError(FedetrError):
    """The file is truncated, or its content cannot be decoded."""


class InvalidRecordingError(FedetrError):
    """The data breaks a Recording invariant (unsorted time, coordinates outside the sensor, ...)."""


class EmptyWindowError(FedetrError):
    """A time window that must hold data (events, frames) holds none."""


class CheckpointError(FedetrError):
    """A weights file is not a checkpoint fedetr can load, or does not fit the network."""


class ModelInputError(FedetrError):
    """Tensors passed to the network have the wrong shape, channel count or non-finite values."""


class ConfigError(FedetrError):
    """A configuration file or command-line option is invalid."""


class RepairedDataWarning(UserWarning):
    """A file's data needed a repair on reading (events out of time order, frames left out); the message says what."""
