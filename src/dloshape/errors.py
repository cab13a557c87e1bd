"""The package's error types: one base class and a few subclasses a caller may want to catch."""

from __future__ import annotations


class DloShapeError(Exception):
    """Base class of every error dloshape raises on purpose; its message is one readable sentence."""


class ConfigError(DloShapeError, ValueError):
    """A value given by the user (a field, an argument, a command) is invalid."""


class SimulationDivergedError(DloShapeError, RuntimeError):
    """The physics produced NaN or runaway energy; the episode cannot continue."""


class DataError(DloShapeError):
    """A dataset or checkpoint file is missing, truncated, corrupt or of another kind."""


def first_line(exc: BaseException, limit: int = 200) -> str:
    """The first non-empty line of ``exc``'s message (at most ``limit`` characters), or its type's name
    when the message is empty (``EOFError()`` from an empty file): for one-line error messages."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()[:limit]
    return type(exc).__name__
