"""Möbius Deform: deform meshes with piecewise Möbius transformations.

    import moebius
    result = moebius.deform(vertices, faces, pins, targets, mode="amap")
    result.vertices  # (n, 3) float64
    moebius.project(vertices, sculpted, faces, mode="mc").vertices  # nearest conformal shape
    drag = moebius.Deformer(vertices, faces, pins)  # warm-started solves for dragging pins
    drag.solve(targets, max_iters=2, chord=True, exact=False).vertices
    moebius.interpolate(vertices, result.vertices, faces, 0.5).vertices  # the pose half way

Inputs are numpy arrays or sequences: vertices (n, 3) floats (float32 accepted), faces an
(m, 3) / (m, 4) integer array or a sequence of polygons, pins (k,) integers, targets (k, 3)
floats. Bad input raises a ValueError subclass naming the argument; errors found by the native
library carry the same messages as the command-line tool.
"""

from __future__ import annotations

from . import generate
from ._api import (
    Deformer,
    DeformResult,
    InterpolationResult,
    Interpolator,
    Mesh,
    ObjData,
    PinData,
    deform,
    interpolate,
    is_planar,
    max_pin_error,
    measure,
    parse_obj,
    parse_pins,
    project,
    read_obj,
    read_pins,
    validate_pins,
    write_obj,
)
from ._errors import (
    CancelledError,
    ConvergenceError,
    IncompatibleMeshesError,
    InvalidArgumentError,
    InvalidMeshError,
    InvalidPinsError,
    MoebiusError,
    ParseError,
    UnsupportedError,
)
from ._validate import MODES, SYSTEMS, Polygons

__version__ = "0.1.0"

__all__ = [
    "MODES",
    "CancelledError",
    "ConvergenceError",
    "DeformResult",
    "Deformer",
    "IncompatibleMeshesError",
    "InterpolationResult",
    "Interpolator",
    "InvalidArgumentError",
    "InvalidMeshError",
    "InvalidPinsError",
    "Mesh",
    "MoebiusError",
    "ObjData",
    "ParseError",
    "PinData",
    "Polygons",
    "SYSTEMS",
    "UnsupportedError",
    "__version__",
    "deform",
    "generate",
    "interpolate",
    "is_planar",
    "max_pin_error",
    "measure",
    "parse_obj",
    "parse_pins",
    "project",
    "read_obj",
    "read_pins",
    "validate_pins",
    "write_obj",
]
