"""Robustness of the `moebius` Python API (issue 7).

Every public entry point, every argument, every kind of bad value: the call raises the package's
ValueError subclass for that argument, and the message names the argument (or, for what the
native library finds, the pin, face or region element). Memory layouts and dtypes that can be
converted (Fortran order, strides, negative strides, float32, integer lists) give bit-for-bit
the result of the canonical C-ordered float64 / int64 input.
"""

from __future__ import annotations

import inspect
import math
import re
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

try:
    import moebius
except ImportError as error:
    pytest.skip(
        f"the moebius Python module is not built ({error}); build the _native target "
        "(cmake --build build --target _native) or point MOEBIUS_BUILD_DIR at a build",
        allow_module_level=True,
    )

# ---------------------------------------------------------------------------------------------
# the canonical inputs

# Integer coordinates: exact in float32 and as Python int lists, so those inputs must give the
# canonical result bit for bit.
VERTICES, FACES = moebius.generate.triangle_grid(6, 6, 6.0, 6.0)
PINS = np.array([0, 6, 42, 48], dtype=np.int64)
TARGETS = VERTICES[PINS] + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [1.0, 1.0, 0.0]]
WEIGHTS = np.array([math.inf, math.inf, math.inf, 2.0])
REGION = np.arange(0, 49, dtype=np.int64)
POSE = moebius.deform(VERTICES, FACES, PINS, TARGETS).vertices
TEXCOORDS = VERTICES[:, :2] / 6.0
NUM_VERTICES, NUM_PINS = VERTICES.shape[0], PINS.shape[0]

OUT_FILE = object()
"""Stands for a path in pytest's tmp_path (write_obj's output)."""


def _deformer(**arguments: Any) -> moebius.Deformer:
    return moebius.Deformer(
        **{"vertices": VERTICES, "faces": FACES, "pins": PINS, "targets": TARGETS, **arguments}
    )


def _deformer_solve(**arguments: Any) -> moebius.DeformResult:
    return _deformer().solve(**arguments)


def _interpolator_at(**arguments: Any) -> moebius.InterpolationResult:
    return moebius.Interpolator(VERTICES, POSE, FACES).at(**arguments)


def _interpolator_call(t: Any) -> np.ndarray:
    return moebius.Interpolator(VERTICES, POSE, FACES)(t)


def _read_obj(path: Any) -> moebius.ObjData:
    return moebius.read_obj(path)


def _read_pins(path: Any) -> moebius.PinData:
    return moebius.read_pins(path)


# name -> (callable taking keyword arguments, good arguments, argument -> kind of value)
ENTRY_POINTS: dict[str, tuple[Callable[..., Any], dict[str, Any], dict[str, str]]] = {
    "deform": (
        moebius.deform,
        {"vertices": VERTICES, "faces": FACES, "pins": PINS, "targets": TARGETS},
        {
            "vertices": "positions",
            "faces": "faces",
            "pins": "pins",
            "targets": "targets",
            "pin_weights": "weights",
            "region": "region",
            "mode": "mode",
            "dim": "dim",
            "alpha_inv": "optional_nonnegative",
            "max_iters": "count",
            "tolerance": "positive",
            "progress": "callback",
            "check": "flag",
            "system": "system",
            "region_rings": "optional_rings",
            "end_at_minimiser": "flag",
        },
    ),
    "project": (
        moebius.project,
        {
            "rest_vertices": VERTICES,
            "shape_vertices": POSE,
            "faces": FACES,
            "pins": PINS,
            "targets": TARGETS,
            "pin_weights": WEIGHTS,
        },
        {
            "rest_vertices": "positions",
            "shape_vertices": "second_positions",
            "faces": "faces",
            "pins": "pins",
            "targets": "targets",
            "pin_weights": "weights",
            "weight": "positive",
            "mode": "mode",
            "dim": "dim",
            "alpha_inv": "optional_nonnegative",
            "max_iters": "count",
            "tolerance": "positive",
            "system": "system",
            "progress": "callback",
            "check": "flag",
        },
    ),
    "Deformer": (
        _deformer,
        {},
        {
            "vertices": "positions",
            "faces": "faces",
            "pins": "pins",
            "targets": "targets",
            "pin_weights": "weights",
            "region": "region",
            "mode": "mode",
            "dim": "dim",
            "alpha_inv": "optional_nonnegative",
            "max_iters": "count",
            "tolerance": "positive",
            "system": "system",
            "region_rings": "optional_rings",
            "end_at_minimiser": "flag",
        },
    ),
    "Deformer.solve": (
        _deformer_solve,
        {"targets": TARGETS},
        {
            "targets": "targets",
            "max_iters": "optional_count",
            "max_seconds": "optional_positive",
            "exact": "flag",
            "chord": "flag",
            "progress": "callback",
            "check": "flag",
            "ends_allowance": "flag",
            "cold": "flag",
            "release_first": "flag",
            "preview": "preview",
        },
    ),
    "Interpolator": (
        moebius.Interpolator,
        {"from_vertices": VERTICES, "to_vertices": POSE, "faces": FACES},
        {
            "from_vertices": "positions",
            "to_vertices": "second_positions",
            "faces": "faces",
            "mc": "flag",
            "dim": "dim",
            "max_iters": "count",
            "tolerance": "positive",
        },
    ),
    "Interpolator.at": (
        _interpolator_at,
        {"t": 0.5},
        {"t": "time", "progress": "callback", "check": "flag"},
    ),
    "Interpolator()": (_interpolator_call, {"t": 0.5}, {"t": "time"}),
    "interpolate": (
        moebius.interpolate,
        {"from_vertices": VERTICES, "to_vertices": POSE, "faces": FACES, "t": 0.5},
        {
            "from_vertices": "positions",
            "to_vertices": "second_positions",
            "faces": "faces",
            "t": "times",
            "mc": "flag",
            "dim": "dim",
            "max_iters": "count",
            "tolerance": "positive",
            "check": "flag",
            "progress": "callback",
        },
    ),
    "measure": (
        moebius.measure,
        {"rest_vertices": VERTICES, "deformed_vertices": POSE, "faces": FACES},
        {"rest_vertices": "positions", "deformed_vertices": "second_positions", "faces": "faces"},
    ),
    "Mesh": (
        moebius.Mesh,
        {"vertices": VERTICES, "faces": FACES},
        {"vertices": "positions", "faces": "faces"},
    ),
    "is_planar": (
        moebius.is_planar,
        {"vertices": VERTICES, "faces": FACES},
        {"vertices": "positions", "faces": "faces"},
    ),
    "max_pin_error": (
        moebius.max_pin_error,
        {"vertices": VERTICES, "pins": PINS, "targets": TARGETS},
        {"vertices": "positions", "pins": "pins", "targets": "targets"},
    ),
    "validate_pins": (
        moebius.validate_pins,
        {"vertices": VERTICES, "faces": FACES, "pins": PINS, "targets": TARGETS},
        {
            "vertices": "positions",
            "faces": "faces",
            "pins": "pins",
            "targets": "targets",
            "pin_weights": "weights",
        },
    ),
    "write_obj": (
        moebius.write_obj,
        {
            "path": OUT_FILE,
            "vertices": VERTICES,
            "faces": FACES,
            "texcoords": TEXCOORDS,
            "face_texcoords": FACES,
        },
        {
            "path": "path",
            "vertices": "positions",
            "faces": "faces",
            "texcoords": "texcoords",
            "face_texcoords": "face_texcoords",
        },
    ),
    "read_obj": (_read_obj, {}, {"path": "path"}),
    "read_pins": (_read_pins, {}, {"path": "path"}),
    "parse_obj": (
        moebius.parse_obj,
        {"text": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"},
        {"text": "text", "name": "text"},
    ),
    "parse_pins": (moebius.parse_pins, {"text": "0 1 2 3\n"}, {"text": "text", "name": "text"}),
    "generate.triangle_grid": (
        moebius.generate.triangle_grid,
        {"nx": 2, "ny": 2},
        {"nx": "cells", "ny": "cells", "width": "size", "height": "size"},
    ),
    "generate.quad_grid": (
        moebius.generate.quad_grid,
        {"nx": 2, "ny": 2},
        {"nx": "cells", "ny": "cells", "width": "size", "height": "size"},
    ),
    "generate.disc": (moebius.generate.disc, {"rings": 2}, {"rings": "cells"}),
    "generate.random_delaunay": (
        moebius.generate.random_delaunay,
        {"count": 5},
        {"count": "cells", "seed": "seed"},
    ),
    "generate.uv_sphere": (
        moebius.generate.uv_sphere,
        {"stacks": 3, "slices": 4},
        {"stacks": "cells", "slices": "cells"},
    ),
    "generate.circular_quad_band": (
        moebius.generate.circular_quad_band,
        {"rings": 3, "segments": 4},
        {"rings": "cells", "segments": "cells"},
    ),
}


DOCUMENTED: dict[str, Callable[..., Any]] = {
    "deform": moebius.deform,
    "project": moebius.project,
    "Deformer": moebius.Deformer,
    "Deformer.solve": moebius.Deformer.solve,
    "Interpolator": moebius.Interpolator,
    "Interpolator.at": moebius.Interpolator.at,
    "Interpolator()": moebius.Interpolator.__call__,
    "interpolate": moebius.interpolate,
    "measure": moebius.measure,
    "Mesh": moebius.Mesh,
    "is_planar": moebius.is_planar,
    "max_pin_error": moebius.max_pin_error,
    "validate_pins": moebius.validate_pins,
    "write_obj": moebius.write_obj,
    "read_obj": moebius.read_obj,
    "read_pins": moebius.read_pins,
    "parse_obj": moebius.parse_obj,
    "parse_pins": moebius.parse_pins,
    **{f"generate.{name}": getattr(moebius.generate, name) for name in moebius.generate.__all__},
}
"""The public function behind each entry point, for its signature."""


def _accepts_none(entry: str, argument: str) -> bool:
    parameter = inspect.signature(DOCUMENTED[entry]).parameters[argument]
    return parameter.default is None


def _with(array: np.ndarray, row: int, column: int, value: float) -> np.ndarray:
    changed = np.array(array, dtype=np.float64)
    changed[row, column] = value
    return changed


def _positions_values(rows: int, good: np.ndarray) -> list[tuple[str, Any]]:
    return [
        ("complex", np.zeros((rows, 3), dtype=complex)),
        ("bool", np.zeros((rows, 3), dtype=bool)),
        ("object", [[0.0, 0.0, None]] * rows),
        ("strings", [["a", "b", "c"]] * rows),
        ("ragged", [[0.0, 0.0, 0.0], [1.0, 0.0]]),
        ("two columns", good[:, :2]),
        ("flat", good.ravel()),
        ("three axes", good[:, :, None]),
        ("scalar", 1.0),
        ("None", None),
        ("an object", object()),
        ("nan", _with(good, 1, 0, math.nan)),
        ("inf", _with(good, rows - 1, 2, math.inf)),
        ("-inf", _with(good, 0, 1, -math.inf)),
    ]


def _index_values(good: np.ndarray) -> list[tuple[str, Any]]:
    big = good.astype(np.uint64)
    big[-1] = np.uint64(2**63 + 5)
    return [
        ("float", good.astype(np.float64)),
        ("complex", good.astype(complex)),
        ("bool", np.ones(good.shape, dtype=bool)),
        ("object", [*good[:-1].tolist(), None]),
        ("strings", [str(i) for i in good]),
        ("huge int", [*good[:-1].tolist(), 2**70]),
        ("uint64 beyond int64", big),
        ("two axes", good[None, :]),
        ("scalar", 7),
        ("an object", object()),
        ("negative", [*good[:-1].tolist(), -1]),
        ("out of range", [*good[:-1].tolist(), NUM_VERTICES]),
    ]


def _bad_values(kind: str) -> list[tuple[str, Any]]:
    """(label, value) of every bad value of a kind of argument."""
    if kind in ("positions", "second_positions"):
        values = _positions_values(NUM_VERTICES, VERTICES)
        if kind == "second_positions":
            values.append(("one vertex short", VERTICES[:-1]))
        return values
    if kind == "targets":
        return [
            *_positions_values(NUM_PINS, TARGETS),
            ("one row short", TARGETS[:-1]),
            ("empty", []),
        ]
    if kind == "pins":
        return [*_index_values(PINS), ("one pin short", PINS[:-1]), ("None", None)]
    if kind == "region":
        return [*_index_values(REGION), ("empty", [])]
    if kind == "faces":
        big = FACES.astype(np.uint64)
        big[0, 0] = np.uint64(2**63 + 5)
        return [
            ("float", FACES.astype(np.float64)),
            ("complex", FACES.astype(complex)),
            ("bool", FACES.astype(bool)),
            ("object", [[0, 1, None]]),
            ("strings", [["0", "1", "7"]]),
            ("huge int", [[0, 1, 2**70]]),
            ("uint64 beyond int64", big),
            ("two columns", FACES[:, :2]),
            ("three axes", FACES[None]),
            ("scalar", 7),
            ("a string", "faces"),
            ("None", None),
            ("an object", object()),
            ("a dict", {0: [0, 1, 7]}),
            ("a set polygon", [[0, 1, 7], {1, 8, 7}]),
            ("a short polygon", [[0, 1, 7], [1, 8]]),
            ("a nested polygon", [[0, 1, 7], [[1, 8, 7]]]),
            ("vertex out of range", np.vstack([FACES, [[0, 1, NUM_VERTICES]]])),
            ("negative vertex", np.vstack([FACES, [[0, 1, -1]]])),
            ("no faces", np.zeros((0, 3), dtype=np.int64)),
            ("falling offsets", moebius.Polygons(FACES.ravel(), [0, 6, 3, FACES.size])),
            ("float indices", moebius.Polygons(FACES.ravel() * 1.0, np.arange(0, 217, 3))),
            ("offsets past the end", moebius.Polygons(FACES.ravel(), [0, 3, FACES.size + 3])),
        ]
    if kind == "face_texcoords":
        return [
            ("float", FACES.astype(np.float64)),
            ("two columns", FACES[:, :2]),
            ("None", None),
            ("other layout", FACES[:-1]),
            ("index out of range", np.vstack([FACES[:-1], [[0, 1, NUM_VERTICES]]])),
            ("negative index", np.vstack([FACES[:-1], [[0, 1, -1]]])),
        ]
    if kind == "texcoords":
        return [
            ("complex", TEXCOORDS.astype(complex)),
            ("strings", [["a", "b"]] * NUM_VERTICES),
            ("ragged", [[0.0, 0.0], [1.0]]),
            ("three columns", VERTICES),
            ("flat", TEXCOORDS.ravel()),
            ("None", None),
            ("nan", _with(TEXCOORDS, 3, 1, math.nan)),
        ]
    if kind == "weights":
        return [
            ("complex", WEIGHTS.astype(complex)),
            ("bool", np.ones(NUM_PINS, dtype=bool)),
            ("strings", ["hard"] * NUM_PINS),
            ("a string", "hard"),
            ("object", [math.inf, math.inf, object(), 1.0]),
            ("two axes", WEIGHTS[None, :]),
            ("scalar", 2.0),
            ("one weight short", WEIGHTS[:-1]),
            ("zero", [math.inf, math.inf, math.inf, 0.0]),
            ("negative", [math.inf, -1.0, math.inf, 1.0]),
            ("nan", [math.inf, math.inf, math.nan, 1.0]),
            ("-inf", [math.inf, math.inf, -math.inf, 1.0]),
        ]
    numbers_ = {
        "count": [0, -1, 1.5, True, "10", None, 2**31, math.nan, 1j],
        "optional_count": [0, -3, 2.5, False, "1", 2**40],
        "optional_rings": [-1, 1.5, True, "2", 2**31],
        "optional_nonnegative": [-0.5, math.nan, math.inf, "0.1", True, 1j],
        "positive": [0.0, -1.0, math.nan, math.inf, "1e-3", True, None, 1j],
        "optional_positive": [0.0, -1.0, math.nan, math.inf, "1", True, 1j],
        "flag": ["yes", 1, 0, None, 1.0],
        "mode": ["amp", "AMAP MC", 3, None, b"mc"],
        "dim": ["4d", 4, 2.0, True, None],
        "system": ["fast", 3, None, b"ed"],
        "preview": ["fast", "Relaxed", 3, None, b"full"],
        "callback": [5, "print", object()],
        "time": ["0.5", math.nan, math.inf, None, 1j, True, [0.5]],
        "times": ["0.5", math.nan, None, 1j, [0.5, math.nan], [0.5, "1"], [[0.5]]],
        "path": [None, 3, object(), "bad\0name.obj", b"bad\0name.obj"],
        "text": [None, 3, ["v 0 0 0"]],
        "cells": [0, -1, 2.0, "3", True, None],
        "size": [0.0, -1.0, math.nan, math.inf, "1", None],
        "seed": [-1, 1.5, "0", None, 2**64],
    }
    return [(repr(value), value) for value in numbers_[kind]]


ERRORS = {
    "positions": moebius.InvalidMeshError,
    "second_positions": moebius.InvalidMeshError,
    "faces": moebius.InvalidMeshError,
    "face_texcoords": moebius.InvalidMeshError,
    "pins": moebius.InvalidPinsError,
    "targets": moebius.InvalidPinsError,
    "weights": moebius.InvalidPinsError,
}
"""The exception of each kind of argument; the others raise InvalidArgumentError."""

# What the library finds itself is named by its element: "pin 3: ...", "face 72 refers to ...".
ELEMENT_NAMES = {
    "pins": r"^pin \d+: |^pins and targets ",
    "targets": r"^pins and targets ",
    "faces": r"^face \d+ refers to vertex |^the mesh has no faces$",
    "region": r"^region vertex \d+ ",
}


VALID_HERE = {("write_obj", "faces", "no faces")}
"""Bad elsewhere, fine here: an OBJ file may hold vertices only."""


def _bad_cases() -> list[Any]:
    cases = []
    for entry, (_, _, kinds) in ENTRY_POINTS.items():
        for argument, kind in kinds.items():
            for label, value in _bad_values(kind):
                if value is None and _accepts_none(entry, argument):
                    continue
                if (entry, argument, label) in VALID_HERE:
                    continue
                cases.append(
                    pytest.param(entry, argument, kind, value, id=f"{entry}-{argument}-{label}")
                )
    return cases


def _arguments(entry: str, tmp_path: Any, **changes: Any) -> dict[str, Any]:
    _, good, _ = ENTRY_POINTS[entry]
    arguments = {**good, **changes}
    return {k: tmp_path / "out.obj" if v is OUT_FILE else v for k, v in arguments.items()}


def names_the_argument(message: str, argument: str, kind: str) -> bool:
    """The message starts with the argument's name (`name`, `name[i]`, `name.part`, `name:`)
    or, for what the library finds, the element it is about."""
    if re.match(rf"{re.escape(argument)}(?![\w])", message):
        return True
    element = ELEMENT_NAMES.get(kind) or ELEMENT_NAMES.get(argument)
    return element is not None and re.search(element, message) is not None


# ---------------------------------------------------------------------------------------------
# bad input


@pytest.mark.parametrize("entry, argument, kind, value", _bad_cases())
def test_bad_argument_raises_a_value_error_naming_it(tmp_path, entry, argument, kind, value):
    function = ENTRY_POINTS[entry][0]
    expected = ERRORS.get(kind, moebius.InvalidArgumentError)
    with pytest.raises(ValueError) as raised:
        function(**_arguments(entry, tmp_path, **{argument: value}))
    error = raised.value
    assert isinstance(error, moebius.MoebiusError), repr(error)
    assert type(error) is expected or isinstance(error, expected), (
        f"{entry}({argument}=...) raised {type(error).__name__}, not {expected.__name__}: {error}"
    )
    assert names_the_argument(str(error), argument, kind), (
        f"{entry}: the message does not name {argument!r}: {error}"
    )
    assert not (tmp_path / "out.obj").exists()


def test_every_public_function_and_class_is_covered():
    """A new public entry point needs its rows in ENTRY_POINTS."""
    skipped = {
        # Exceptions, result types and constants: nothing to validate.
        *(name for name in moebius.__all__ if name.endswith("Error")),
        "DeformResult",
        "InterpolationResult",
        "ObjData",
        "PinData",
        "Polygons",
        "MODES",
        "SYSTEMS",
        "__version__",
        "generate",
    }
    covered = {entry.split(".")[0].rstrip("()") for entry in ENTRY_POINTS}
    assert set(moebius.__all__) - skipped <= covered, set(moebius.__all__) - skipped - covered
    generators = {f"generate.{name}" for name in moebius.generate.__all__}
    assert generators <= set(ENTRY_POINTS), generators - set(ENTRY_POINTS)


def test_every_argument_of_every_entry_point_is_covered():
    """Each parameter of each entry point has its kind of bad values."""
    for entry, function in DOCUMENTED.items():
        parameters = set(inspect.signature(function).parameters) - {"self"}
        assert parameters == set(ENTRY_POINTS[entry][2]), (entry, parameters)


def test_progress_that_is_not_called_still_has_to_be_callable():
    with pytest.raises(moebius.InvalidArgumentError, match=r"^progress must be callable"):
        moebius.deform(VERTICES, FACES, [], [], progress=1)


def test_empty_inputs():
    # No pins: nothing moves (a component without a pin stays where it is).
    for targets in ([], np.zeros((0, 3)), np.zeros(0)):
        result = moebius.deform(VERTICES, FACES, [], targets)
        np.testing.assert_array_equal(result.vertices, VERTICES)
    with pytest.raises(moebius.InvalidMeshError, match=r"^face 0 refers to vertex 0, but"):
        moebius.deform(np.zeros((0, 3)), FACES, [], [])
    with pytest.raises(moebius.InvalidMeshError, match=r"no faces"):
        moebius.Mesh(np.zeros((0, 3)), [])
    assert moebius.interpolate(VERTICES, POSE, FACES, []) == []
    assert moebius.max_pin_error(VERTICES, [], []) == 0.0


def test_a_rejected_solve_leaves_the_deformer_as_it_was():
    untouched, rejected = _deformer(), _deformer()
    moved = TARGETS + [0.0, 0.5, 0.0]
    untouched.solve(moved)
    rejected.solve(moved)
    for bad in (TARGETS[:-1], _with(TARGETS, 2, 0, math.nan), TARGETS.astype(complex)):
        with pytest.raises(moebius.InvalidPinsError, match=r"^targets"):
            rejected.solve(bad)
    with pytest.raises(moebius.InvalidArgumentError, match=r"^max_iters"):
        rejected.solve(TARGETS, max_iters=0)
    # The warm start of the next solve is the same iterate in both.
    expected = untouched.solve(TARGETS).vertices
    np.testing.assert_array_equal(rejected.solve(TARGETS).vertices, expected)


def test_unwritable_file_raises_a_moebius_error_naming_it(tmp_path):
    path = tmp_path / "missing" / "out.obj"
    with pytest.raises(moebius.MoebiusError, match=re.escape(str(path))):
        moebius.write_obj(path, VERTICES, FACES)
    with pytest.raises(moebius.ParseError, match=re.escape(str(path))):
        moebius.read_obj(path)


# ---------------------------------------------------------------------------------------------
# layouts and dtypes that convert: the same result as the canonical input


def _fortran(value: np.ndarray) -> Any:
    converted = np.asfortranarray(value)
    assert value.ndim < 2 or not converted.flags.c_contiguous
    return converted


def _negative_strides(value: np.ndarray) -> Any:
    reversed_view = np.ascontiguousarray(value[::-1])[::-1]
    assert reversed_view.strides[0] < 0
    return reversed_view


def _strided(value: np.ndarray) -> Any:
    wide = np.repeat(value, 2, axis=-1)
    view = wide[..., ::2]
    assert not view.flags.c_contiguous
    return view


def _float32(value: np.ndarray) -> Any:
    assert np.array_equal(value.astype(np.float32), value), "not exact in float32"
    return value.astype(np.float32)


def _int_list(value: np.ndarray) -> Any:
    assert np.array_equal(np.round(value), value), "not integral"
    return value.astype(np.int64).tolist()


def _list(value: np.ndarray) -> Any:
    return value.tolist()


def _tuples(value: np.ndarray) -> Any:
    return [tuple(row) for row in value.tolist()]


def _int32(value: np.ndarray) -> Any:
    return value.astype(np.int32)


def _uint8(value: np.ndarray) -> Any:
    return value.astype(np.uint8)


def _polygons(value: np.ndarray) -> Any:
    flat = _strided(value.reshape(1, -1))[0]
    offsets = np.arange(0, value.size + 1, value.shape[1], dtype=np.int32)
    return moebius.Polygons(flat, offsets[::-1][::-1])


def _arrays_of_rows(value: np.ndarray) -> Any:
    return tuple(np.array(row) for row in value)


def _hard_as_none(value: np.ndarray) -> Any:
    return [None if math.isinf(w) else float(w) for w in value]


POSITION_LAYOUTS = (_fortran, _negative_strides, _strided, _list, _tuples)
INTEGRAL_POSITION_LAYOUTS = (*POSITION_LAYOUTS, _float32, _int_list)
FACE_LAYOUTS = (
    _fortran,
    _negative_strides,
    _strided,
    _list,
    _tuples,
    _int32,
    _uint8,
    _polygons,
    _arrays_of_rows,
)
INDEX_LAYOUTS = (_negative_strides, _strided, _list, _int32, _uint8, tuple)
WEIGHT_LAYOUTS = (_negative_strides, _strided, _list, _float32, _hard_as_none)

# name -> (callable, canonical arguments, argument -> layouts that must give the same result)
LAYOUT_ENTRIES: dict[str, tuple[Callable[..., Any], dict[str, Any], dict[str, tuple]]] = {
    "deform": (
        moebius.deform,
        {
            "vertices": VERTICES,
            "faces": FACES,
            "pins": PINS,
            "targets": TARGETS,
            "pin_weights": WEIGHTS,
            "region": REGION,
        },
        {
            "vertices": INTEGRAL_POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
            "pins": INDEX_LAYOUTS,
            "targets": INTEGRAL_POSITION_LAYOUTS,
            "pin_weights": WEIGHT_LAYOUTS,
            "region": INDEX_LAYOUTS,
        },
    ),
    "project": (
        moebius.project,
        {
            "rest_vertices": VERTICES,
            "shape_vertices": POSE,
            "faces": FACES,
            "pins": PINS,
            "targets": TARGETS,
            "pin_weights": WEIGHTS,
        },
        {
            "rest_vertices": INTEGRAL_POSITION_LAYOUTS,
            "shape_vertices": POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
            "pins": INDEX_LAYOUTS,
            "targets": INTEGRAL_POSITION_LAYOUTS,
            "pin_weights": WEIGHT_LAYOUTS,
        },
    ),
    "Deformer": (
        lambda **arguments: moebius.Deformer(**arguments).solve(TARGETS + [0.0, 0.25, 0.0]),
        {"vertices": VERTICES, "faces": FACES, "pins": PINS, "targets": TARGETS},
        {
            "vertices": INTEGRAL_POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
            "pins": INDEX_LAYOUTS,
            "targets": INTEGRAL_POSITION_LAYOUTS,
        },
    ),
    "Deformer.solve": (
        _deformer_solve,
        {"targets": TARGETS},
        {"targets": INTEGRAL_POSITION_LAYOUTS},
    ),
    "interpolate": (
        moebius.interpolate,
        {
            "from_vertices": VERTICES,
            "to_vertices": POSE,
            "faces": FACES,
            "t": np.array([0.25, 0.5]),
        },
        {
            "from_vertices": INTEGRAL_POSITION_LAYOUTS,
            "to_vertices": POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
            "t": (_list, tuple, _float32, _negative_strides),
        },
    ),
    "measure": (
        moebius.measure,
        {"rest_vertices": VERTICES, "deformed_vertices": POSE, "faces": FACES},
        {
            "rest_vertices": INTEGRAL_POSITION_LAYOUTS,
            "deformed_vertices": POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
        },
    ),
    "Mesh": (
        lambda **arguments: _mesh_summary(moebius.Mesh(**arguments)),
        {"vertices": VERTICES, "faces": FACES},
        {"vertices": INTEGRAL_POSITION_LAYOUTS, "faces": FACE_LAYOUTS},
    ),
    "max_pin_error": (
        moebius.max_pin_error,
        {"vertices": POSE, "pins": PINS, "targets": TARGETS},
        {
            "vertices": POSITION_LAYOUTS,
            "pins": INDEX_LAYOUTS,
            "targets": INTEGRAL_POSITION_LAYOUTS,
        },
    ),
    "validate_pins": (
        moebius.validate_pins,
        {
            "vertices": VERTICES,
            "faces": FACES,
            "pins": PINS,
            "targets": TARGETS,
            "pin_weights": WEIGHTS,
        },
        {
            "vertices": INTEGRAL_POSITION_LAYOUTS,
            "faces": FACE_LAYOUTS,
            "pins": INDEX_LAYOUTS,
            "targets": INTEGRAL_POSITION_LAYOUTS,
            "pin_weights": WEIGHT_LAYOUTS,
        },
    ),
}


def _mesh_summary(mesh: moebius.Mesh) -> tuple:
    return mesh.vertices, mesh.faces, mesh.interior_edges, mesh.num_components, mesh.is_planar()


def _comparable(result: Any) -> Any:
    """The parts of a result that must match exactly (not the timings)."""
    if isinstance(result, moebius.DeformResult):
        return (result.vertices, result.iterations, result.converged, result.energy)
    if isinstance(result, moebius.InterpolationResult):
        return (result.vertices, result.iterations, result.converged)
    if isinstance(result, moebius.PinData):
        return (result.pins, result.targets, result.weights)
    if isinstance(result, dict):
        return {key: _comparable(value) for key, value in result.items()}
    if isinstance(result, (list, tuple)):
        return [_comparable(value) for value in result]
    return result


def _assert_identical(actual: Any, expected: Any) -> None:
    if isinstance(expected, dict):
        assert actual.keys() == expected.keys()
        for key in expected:
            _assert_identical(actual[key], expected[key])
    elif isinstance(expected, (list, tuple)):
        assert len(actual) == len(expected)
        for a, e in zip(actual, expected, strict=True):
            _assert_identical(a, e)
    elif isinstance(expected, np.ndarray):
        assert actual.dtype == expected.dtype and actual.shape == expected.shape
        np.testing.assert_array_equal(actual, expected)
    else:
        assert actual == expected or (actual is None and expected is None)


def _layout_cases() -> list[Any]:
    cases = []
    for entry, (_, _, layouts) in LAYOUT_ENTRIES.items():
        for argument, variants in layouts.items():
            for variant in variants:
                label = getattr(variant, "__name__", str(variant)).lstrip("_")
                cases.append(
                    pytest.param(entry, argument, variant, id=f"{entry}-{argument}-{label}")
                )
    return cases


_CANONICAL: dict[str, Any] = {}


def _canonical(entry: str) -> Any:
    if entry not in _CANONICAL:
        function, arguments, _ = LAYOUT_ENTRIES[entry]
        _CANONICAL[entry] = _comparable(function(**arguments))
    return _CANONICAL[entry]


@pytest.mark.parametrize("entry, argument, variant", _layout_cases())
def test_convertible_layouts_give_the_canonical_result(entry, argument, variant):
    function, arguments, _ = LAYOUT_ENTRIES[entry]
    changed = variant(arguments[argument])
    result = _comparable(function(**{**arguments, argument: changed}))
    _assert_identical(result, _canonical(entry))


def test_float32_positions_give_float64_results():
    result = moebius.deform(VERTICES.astype(np.float32), FACES, PINS, TARGETS.astype(np.float32))
    assert result.vertices.dtype == np.float64 and result.vertices.flags.c_contiguous
    expected = moebius.deform(VERTICES, FACES, PINS, TARGETS).vertices
    np.testing.assert_array_equal(result.vertices, expected)


def test_write_obj_layouts_write_the_same_file(tmp_path):
    canonical = tmp_path / "canonical.obj"
    moebius.write_obj(canonical, VERTICES, FACES, TEXCOORDS, FACES)
    variants = [
        (_fortran(VERTICES), _polygons(FACES), _negative_strides(TEXCOORDS), _int32(FACES)),
        (_int_list(VERTICES), _list(FACES), _list(TEXCOORDS), _tuples(FACES)),
        (_float32(VERTICES), _uint8(FACES), _strided(TEXCOORDS), _negative_strides(FACES)),
    ]
    for index, (vertices, faces, texcoords, face_texcoords) in enumerate(variants):
        path = tmp_path / f"variant{index}.obj"
        moebius.write_obj(str(path).encode(), vertices, faces, texcoords, face_texcoords)
        assert path.read_bytes() == canonical.read_bytes(), index


def test_interpolation_times_as_numpy_scalars():
    expected = moebius.interpolate(VERTICES, POSE, FACES, 0.5).vertices
    for t in (np.float32(0.5), np.float64(0.5), np.array(0.5), 0.5):
        pose = moebius.interpolate(VERTICES, POSE, FACES, t)
        assert isinstance(pose, moebius.InterpolationResult)
        np.testing.assert_array_equal(pose.vertices, expected)
