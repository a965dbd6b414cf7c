"""Exception classes of the moebius package (the native module raises these too)."""

from __future__ import annotations

from typing import Any

__all__ = [
    "CancelledError",
    "ConvergenceError",
    "IncompatibleMeshesError",
    "InvalidArgumentError",
    "InvalidMeshError",
    "InvalidPinsError",
    "MoebiusError",
    "ParseError",
    "UnsupportedError",
]


class MoebiusError(Exception):
    """Base of every error the moebius package raises on purpose."""


class InvalidMeshError(MoebiusError, ValueError):
    """The mesh is unusable as given; the message names the face, edge or vertex."""


class IncompatibleMeshesError(InvalidMeshError):
    """Two poses are not related by a piecewise Möbius map (a polygon face whose cross-ratios
    differ, a collapsed face, an edge whose Möbius error sits on the branch cut near -1); the
    message names the face, edge or vertex."""


class InvalidPinsError(MoebiusError, ValueError):
    """A pin or target is unusable; the message names the pin and vertex."""


class InvalidArgumentError(MoebiusError, ValueError):
    """An argument or option is out of its range; the message names the argument."""


class ParseError(MoebiusError, ValueError):
    """A file could not be read or parsed; the message names the file and line."""


class UnsupportedError(MoebiusError, NotImplementedError):
    """The requested feature does not exist yet for this input."""


class ConvergenceError(MoebiusError, RuntimeError):
    """The solver stopped before meeting the constraints; `.result` holds what it reached."""

    def __init__(self, message: str, result: Any = None) -> None:
        super().__init__(message)
        self.result = result


class CancelledError(ConvergenceError):
    """The progress callback cancelled the solve; `.result` holds the last iterate."""


# Shown as moebius.InvalidMeshError in tracebacks, where users import them from.
for _cls in (
    MoebiusError,
    InvalidMeshError,
    IncompatibleMeshesError,
    InvalidPinsError,
    InvalidArgumentError,
    ParseError,
    UnsupportedError,
    ConvergenceError,
    CancelledError,
):
    _cls.__module__ = "moebius"
del _cls
