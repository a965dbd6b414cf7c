"""Argument checks and conversions done before any call into the native module.

Every function raises a ValueError subclass whose message starts with the argument's name (the
range checks that run before the library would, check_pins_in_range and check_face_indices, use
its words: "pin 3: ...", "face 7 refers to ..."), and returns arrays in the exact layout the
native module maps without a copy (C order, float64 or int64).
"""

from __future__ import annotations

import itertools
import math
import numbers
import os
from collections.abc import Callable, Iterable, Mapping, Sequence, Set
from typing import Any, NamedTuple

import numpy as np

from ._errors import InvalidArgumentError, InvalidMeshError, InvalidPinsError

_REAL_KINDS = "fiu"
_INT_KINDS = "iu"
_INT64_MAX = np.iinfo(np.int64).max
_POLYGON_TYPES = (Sequence, np.ndarray)
"""What a polygon of a face list may be: ordered (a set's order is no polygon's)."""

MODES = ("amap", "mc", "iap")
SYSTEMS = ("auto", "cv", "ed")
PREVIEWS = ("auto", "full", "relaxed")
_DIMS = {"auto": "auto", "2d": "2d", "3d": "3d", "2": "2d", "3": "3d", 2: "2d", 3: "3d"}


class Polygons(NamedTuple):
    """Faces in flat form: face f is indices[offsets[f]:offsets[f + 1]].

    Pass one as `faces` to skip building per-face sequences (e.g. from Blender's loops).
    """

    indices: Any
    offsets: Any


def _as_array(value: Any, name: str, error: type[ValueError]) -> np.ndarray:
    """np.asarray that reports ragged or unconvertible input as `error` naming `name`."""
    try:
        return np.asarray(value)
    except (ValueError, TypeError, OverflowError) as exc:
        raise error(f"{name} could not be read as an array: {exc}") from None


def as_positions(
    value: Any, name: str, rows: str = "n", error: type[ValueError] = InvalidMeshError
) -> np.ndarray:
    """Returns `value` as a C-contiguous (rows, 3) float64 array; float32 and ints are converted."""
    array = _as_array(value, name, error)
    if array.dtype.kind not in _REAL_KINDS:
        raise error(f"{name} must be an ({rows}, 3) array of floats, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise error(f"{name} must be an ({rows}, 3) array of floats, got shape {array.shape}")
    return np.ascontiguousarray(array, dtype=np.float64)


def as_finite_positions(
    value: Any, name: str, error: type[ValueError] = InvalidMeshError
) -> np.ndarray:
    """as_positions, and every value finite (the message names the first bad vertex)."""
    array = as_positions(value, name, error=error)
    bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
    if bad.size:
        vertex = int(bad[0])
        coordinate = next(float(c) for c in array[vertex] if not math.isfinite(c))
        kind = "nan" if math.isnan(coordinate) else ("inf" if coordinate > 0 else "-inf")
        raise error(f"{name}: vertex {vertex} has a non-finite coordinate ({kind})")
    return array


def as_pose_pair(
    first: Any, second: Any, first_name: str, second_name: str
) -> tuple[np.ndarray, np.ndarray]:
    """Two poses of one mesh as finite (n, 3) float64 arrays with the same n."""
    source = as_finite_positions(first, first_name)
    target = as_finite_positions(second, second_name)
    if target.shape != source.shape:
        raise InvalidMeshError(
            f"{second_name} has {target.shape[0]} vertices but {first_name} has "
            f"{source.shape[0]}; both shapes must have the same vertices in the same order"
        )
    return source, target


def as_texcoords(value: Any, name: str = "texcoords") -> np.ndarray:
    """Returns texture coordinates as a C-contiguous finite (t, 2) float64 array."""
    array = _as_array(value, name, InvalidArgumentError)
    if array.dtype.kind not in _REAL_KINDS or array.ndim != 2 or array.shape[1] != 2:
        raise InvalidArgumentError(
            f"{name} must be a (t, 2) array of floats, got {array.dtype} of shape {array.shape}"
        )
    array = np.ascontiguousarray(array, dtype=np.float64)
    bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
    if bad.size:
        raise InvalidArgumentError(f"{name}[{int(bad[0])}] is not finite: {array[bad[0]].tolist()}")
    return array


def _as_indices(array: np.ndarray, name: str, error: type[ValueError]) -> np.ndarray:
    """Converts an integer array to C-contiguous int64, rejecting values int64 cannot hold."""
    if array.dtype.kind not in _INT_KINDS:
        raise error(f"{name} must be integers, got {array.dtype}")
    if array.dtype == np.uint64 and array.size and int(array.max()) > _INT64_MAX:
        raise error(f"{name} holds an index too large for int64: {int(array.max())}")
    return np.ascontiguousarray(array, dtype=np.int64)


def as_faces(faces: Any, name: str = "faces") -> tuple[np.ndarray, np.ndarray]:
    """Returns faces as flat (indices, offsets) int64 arrays.

    Accepts an (m, k) integer array (k >= 3), a sequence of polygons (sequences of vertex
    indices, mixed sizes allowed) or a `Polygons` pair.
    """
    if isinstance(faces, Polygons):
        return _flat_faces(faces, name)
    if isinstance(faces, np.ndarray) and faces.dtype != object:
        return _array_faces(faces, name)
    if isinstance(faces, (str, bytes, Mapping, Set)) or not isinstance(faces, Iterable):
        raise InvalidMeshError(
            f"{name} must be an (m, 3) or (m, 4) integer array or a sequence of polygons, "
            f"got {type(faces).__name__}"
        )
    polygons = faces if isinstance(faces, Sequence) else list(faces)
    fast = _fast_polygon_faces(polygons)
    if fast is not None:
        return fast
    return _checked_polygon_faces(polygons, name)


def _array_faces(faces: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    if faces.ndim != 2:
        raise InvalidMeshError(
            f"{name} must be an (m, 3) or (m, 4) integer array or a sequence of polygons, "
            f"got shape {faces.shape}"
        )
    count, degree = faces.shape
    indices = _as_indices(faces, name, InvalidMeshError).reshape(-1)
    if count and degree < 3:
        raise InvalidMeshError(f"{name}[0] has {degree} vertices; a face needs at least 3")
    offsets = np.arange(count + 1, dtype=np.int64) * degree
    return indices, offsets


def _flat_faces(faces: Polygons, name: str) -> tuple[np.ndarray, np.ndarray]:
    indices = _as_array(faces.indices, f"{name}.indices", InvalidMeshError)
    offsets = _as_array(faces.offsets, f"{name}.offsets", InvalidMeshError)
    if indices.size == 0:
        indices = indices.astype(np.int64).reshape(0)
    if indices.ndim != 1 or offsets.ndim != 1:
        raise InvalidMeshError(f"{name}.indices and {name}.offsets must be 1-D integer arrays")
    indices = _as_indices(indices, f"{name}.indices", InvalidMeshError)
    offsets = _as_indices(offsets, f"{name}.offsets", InvalidMeshError)
    if offsets.size == 0 or offsets[0] != 0 or offsets[-1] != indices.size:
        raise InvalidMeshError(
            f"{name}.offsets must start at 0 and end at len({name}.indices) = {indices.size}"
        )
    degrees = np.diff(offsets)
    short = np.flatnonzero(degrees < 3)
    if short.size:
        face = int(short[0])
        raise InvalidMeshError(
            f"{name}[{face}] has {int(degrees[face])} vertices; a face needs at least 3"
        )
    return indices, offsets


def _fast_polygon_faces(polygons: Sequence[Any]) -> tuple[np.ndarray, np.ndarray] | None:
    """Flattens well-formed polygon lists in one numpy call; None sends the input to the checks."""
    if not all(isinstance(face, _POLYGON_TYPES) for face in polygons):
        return None
    try:
        degrees = np.fromiter((len(face) for face in polygons), dtype=np.int64, count=len(polygons))
        flat = np.array(list(itertools.chain.from_iterable(polygons)))
    except (TypeError, ValueError, OverflowError):
        return None
    if polygons and (degrees.min() < 3 or flat.ndim != 1 or flat.dtype.kind not in _INT_KINDS):
        return None
    if flat.dtype == np.uint64 and flat.size and int(flat.max()) > _INT64_MAX:
        return None
    offsets = np.zeros(len(polygons) + 1, dtype=np.int64)
    np.cumsum(degrees, out=offsets[1:])
    return np.ascontiguousarray(flat.reshape(-1), dtype=np.int64), offsets


def _checked_polygon_faces(polygons: Sequence[Any], name: str) -> tuple[np.ndarray, np.ndarray]:
    """Face-by-face conversion that names the first bad face."""
    parts = []
    for f, face in enumerate(polygons):
        label = f"{name}[{f}]"
        if isinstance(face, (str, bytes)):
            raise InvalidMeshError(f"{label} must be a sequence of vertex indices, got a string")
        if not isinstance(face, _POLYGON_TYPES):
            raise InvalidMeshError(
                f"{label} must be a sequence of vertex indices, got {type(face).__name__}"
            )
        array = _as_array(face, label, InvalidMeshError)
        if array.ndim != 1:
            raise InvalidMeshError(
                f"{label} must be a sequence of vertex indices, got shape {array.shape}"
            )
        if array.size < 3:
            raise InvalidMeshError(f"{label} has {array.size} vertices; a face needs at least 3")
        parts.append(_as_indices(array, label, InvalidMeshError))
    degrees = np.array([part.size for part in parts], dtype=np.int64)
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    np.cumsum(degrees, out=offsets[1:])
    indices = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
    return indices, offsets


def check_face_indices(
    indices: np.ndarray,
    offsets: np.ndarray,
    count: int,
    name: str = "faces",
    what: str = "vertex",
    limit: str = "the mesh has {count} vertices",
) -> None:
    """Raises InvalidMeshError, in the library's words, for the first index outside [0, count)."""
    outside = np.flatnonzero((indices < 0) | (indices >= count))
    if outside.size:
        position = int(outside[0])
        face = int(np.searchsorted(offsets, position, side="right")) - 1
        prefix = "" if name == "faces" else f"{name}: "
        raise InvalidMeshError(
            f"{prefix}face {face} refers to {what} {int(indices[position])}, but "
            + limit.format(count=count)
        )


def faces_from_flat(indices: np.ndarray, offsets: np.ndarray) -> np.ndarray | list[np.ndarray]:
    """(m, k) int64 array when every face has k vertices, else a list of 1-D int64 arrays."""
    degrees = np.diff(offsets)
    if degrees.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    if np.all(degrees == degrees[0]):
        return indices.reshape(-1, int(degrees[0]))
    return np.split(indices, offsets[1:-1])


def as_pin_indices(pins: Any) -> np.ndarray:
    """Returns pins as a (k,) int64 array (ranges are checked by the library)."""
    pin_array = _as_array(pins, "pins", InvalidPinsError)
    if pin_array.ndim != 1:
        raise InvalidPinsError(
            f"pins must be a 1-D sequence of vertex indices, got shape {pin_array.shape}"
        )
    if pin_array.size == 0:
        pin_array = pin_array.astype(np.int64)
    return _as_indices(pin_array, "pins", InvalidPinsError)


def as_pins(pins: Any, targets: Any) -> tuple[np.ndarray, np.ndarray]:
    """Returns pins as a (k,) int64 array and targets as a (k, 3) finite float64 array."""
    pin_array = as_pin_indices(pins)
    target_array = _as_array(targets, "targets", InvalidPinsError)
    if target_array.size == 0 and target_array.ndim == 1:
        target_array = target_array.reshape(0, 3)
    target_array = as_positions(target_array, "targets", rows="k", error=InvalidPinsError)
    if pin_array.shape[0] != target_array.shape[0]:
        raise InvalidPinsError(
            "pins and targets must have the same length "
            f"({pin_array.shape[0]} vs {target_array.shape[0]})"
        )
    check_finite_targets(target_array, pin_array)
    return pin_array, target_array


def as_pin_targets(targets: Any, pins: np.ndarray) -> np.ndarray:
    """Returns new targets of fixed pins as a (k, 3) finite float64 array, one row a pin."""
    count = pins.shape[0]
    array = as_positions(targets, "targets", rows=str(count), error=InvalidPinsError)
    if array.shape[0] != count:
        raise InvalidPinsError(
            f"targets must have one row per pin ({count} pins), got {array.shape[0]} rows"
        )
    check_finite_targets(array, pins)
    return array


def check_finite_targets(targets: np.ndarray, pins: np.ndarray) -> None:
    """Raises InvalidPinsError naming the first target row with a NaN or infinity."""
    bad = np.flatnonzero(~np.isfinite(targets).all(axis=1))
    if bad.size:
        row = int(bad[0])
        raise InvalidPinsError(
            f"targets[{row}] (pin {row}, vertex {int(pins[row])}) is not finite: "
            f"{targets[row].tolist()}"
        )


def check_pins_in_range(pins: np.ndarray, num_vertices: int) -> None:
    """Raises InvalidPinsError, in the library's words, for the first pin outside the mesh."""
    outside = np.flatnonzero((pins < 0) | (pins >= num_vertices))
    if outside.size:
        first = int(outside[0])
        raise InvalidPinsError(
            f"pin {first}: vertex {int(pins[first])} is out of range (the mesh has "
            f"{num_vertices} vertices)"
        )


def as_pin_weights(weights: Any, pins: np.ndarray) -> np.ndarray:
    """Returns one float64 weight a pin: positive, infinity (or None) for a hard pin.

    None gives every pin the weight infinity; a sequence may hold None for a hard pin. The
    messages name the pin's position in `pins` and its vertex.
    """
    count = pins.shape[0]
    if weights is None:
        return np.full(count, math.inf)
    if isinstance(weights, (str, bytes)):
        raise InvalidPinsError(f"pin_weights must be a 1-D sequence of numbers, got {weights!r}")
    if not isinstance(weights, np.ndarray) and isinstance(weights, Iterable):
        weights = [math.inf if w is None else w for w in weights]
    array = _as_array(weights, "pin_weights", InvalidPinsError)
    if array.ndim != 1:
        raise InvalidPinsError(
            f"pin_weights must be a 1-D sequence with one weight a pin, got shape {array.shape}"
        )
    if array.size == 0:
        array = array.astype(np.float64)
    if array.shape[0] != count:
        raise InvalidPinsError(
            f"pin_weights must have one weight a pin ({count} pins), got {array.shape[0]}"
        )
    if array.dtype.kind not in _REAL_KINDS:
        raise InvalidPinsError(
            f"pin_weights must be numbers (infinity or None for a hard pin), got {array.dtype}"
        )
    array = np.ascontiguousarray(array, dtype=np.float64)
    bad = np.flatnonzero(~(array > 0.0))
    if bad.size:
        first = int(bad[0])
        value = float(array[first])
        what = "nan" if math.isnan(value) else f"{value:g}"
        raise InvalidPinsError(
            f"pin_weights[{first}] (vertex {int(pins[first])}) is {what}; a weight must be "
            "positive (infinity or None for a hard pin)"
        )
    return array


def as_mode(mode: Any) -> str:
    """Returns the solve mode 'amap', 'mc' or 'iap'."""
    if not isinstance(mode, str) or mode.lower() not in MODES:
        raise InvalidArgumentError(f"mode must be one of 'amap', 'mc', 'iap', got {mode!r}")
    return mode.lower()


def as_dim(dim: Any) -> str:
    """Returns the dimension 'auto', '2d' or '3d' (2 and 3 are accepted as ints)."""
    key = dim.lower() if isinstance(dim, str) else dim
    if isinstance(dim, bool) or not isinstance(key, (str, numbers.Integral)) or key not in _DIMS:
        raise InvalidArgumentError(f"dim must be one of 'auto', '2d', '3d', 2, 3, got {dim!r}")
    return _DIMS[key]


def as_system(system: Any) -> str:
    """Returns the space-solve system 'auto', 'cv' or 'ed'."""
    if not isinstance(system, str) or system.lower() not in SYSTEMS:
        raise InvalidArgumentError(f"system must be one of 'auto', 'cv', 'ed', got {system!r}")
    return system.lower()


def as_preview(preview: Any) -> str:
    """Returns the drag-preview problem 'auto', 'full' or 'relaxed' (lower case only)."""
    if not isinstance(preview, str) or preview not in PREVIEWS:
        raise InvalidArgumentError(f"preview must be auto, full or relaxed, got {preview!r}")
    return preview


def as_region(region: Any, region_rings: int) -> np.ndarray:
    """Returns region vertex indices as a (r,) int64 array (empty for None: no restriction).

    An empty region restricts nothing, so it is refused unless `region_rings` (>= 0) defines the
    region: an empty selection must not silently let the whole mesh move.
    """
    if region is None:
        return np.zeros(0, dtype=np.int64)
    array = _as_array(region, "region", InvalidArgumentError)
    if array.ndim != 1:
        raise InvalidArgumentError(
            f"region must be a 1-D sequence of vertex indices, got shape {array.shape}"
        )
    if array.size == 0:
        if region_rings < 0:
            raise InvalidArgumentError(
                "region is empty, so nothing could move; give at least one vertex index, "
                "region_rings, or None for the whole mesh"
            )
        return np.zeros(0, dtype=np.int64)
    indices = _as_indices(array, "region", InvalidArgumentError)
    negative = np.flatnonzero(indices < 0)
    if negative.size:
        first = int(negative[0])
        raise InvalidArgumentError(
            f"region[{first}] is {int(indices[first])}; vertex indices must be >= 0"
        )
    return indices


def as_real(value: Any, name: str, minimum: float = 0.0, strict: bool = False) -> float:
    """Returns a finite float >= minimum (> minimum when strict)."""
    bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidArgumentError(f"{name} must be a finite number {bound}, got {value!r}")
    number = float(value)
    if not math.isfinite(number) or number < minimum or (strict and number == minimum):
        raise InvalidArgumentError(f"{name} must be a finite number {bound}, got {value!r}")
    return number


def as_time(value: Any, name: str = "t") -> float:
    """Returns an interpolation parameter: any finite number (numpy scalars accepted)."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value.item()
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidArgumentError(f"{name} must be a finite number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InvalidArgumentError(f"{name} must be a finite number, got {value!r}")
    return number


def as_bool(value: Any, name: str) -> bool:
    """Returns a flag given as a bool (numpy bools accepted, numbers and strings not)."""
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidArgumentError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def as_int(value: Any, name: str, minimum: int = 1, maximum: int = 2**31 - 1) -> int:
    """Returns an int in [minimum, maximum] (numpy integers accepted, bools and floats not)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidArgumentError(f"{name} must be an integer >= {minimum}, got {value!r}")
    number = int(value)
    if number < minimum or number > maximum:
        raise InvalidArgumentError(
            f"{name} must be an integer in [{minimum}, {maximum}], got {number}"
        )
    return number


def as_progress(progress: Any) -> Callable[[dict], Any] | None:
    """Returns the progress callback, which must be callable or None."""
    if progress is not None and not callable(progress):
        raise InvalidArgumentError(
            f"progress must be callable or None, got {type(progress).__name__}"
        )
    return progress


class SolveOptions(NamedTuple):
    """The solver options shared by deform, project and Deformer, validated."""

    mode: str
    dimension: str
    alpha_inv: float
    """-1 lets the library pick its default."""
    max_iters: int
    tolerance: float
    system: str


def as_solve_options(
    mode: Any, dim: Any, alpha_inv: Any, max_iters: Any, tolerance: Any, system: Any
) -> SolveOptions:
    """Validates the options every solve takes (alpha_inv None: the library's default)."""
    return SolveOptions(
        mode=as_mode(mode),
        dimension=as_dim(dim),
        alpha_inv=-1.0 if alpha_inv is None else as_real(alpha_inv, "alpha_inv"),
        max_iters=as_int(max_iters, "max_iters"),
        tolerance=as_real(tolerance, "tolerance", strict=True),
        system=as_system(system),
    )


def as_region_options(region_rings: Any, region: Any) -> tuple[int, np.ndarray]:
    """Returns (rings, region vertices): -1 rings and no vertices restrict nothing."""
    rings = -1 if region_rings is None else as_int(region_rings, "region_rings", minimum=0)
    return rings, as_region(region, rings)


def as_times(t: Any) -> tuple[list[float], bool]:
    """Returns interpolation times and whether `t` was one number (else a sequence)."""
    if isinstance(t, numbers.Real) or (isinstance(t, np.ndarray) and t.ndim == 0):
        return [as_time(t)], True
    if isinstance(t, (str, bytes)):
        raise InvalidArgumentError(f"t must be a finite number or a sequence of them, got {t!r}")
    try:
        values = list(t)
    except TypeError:
        raise InvalidArgumentError(
            f"t must be a finite number or a sequence of them, got {type(t).__name__}"
        ) from None
    return [as_time(value, f"t[{i}]") for i, value in enumerate(values)], False


def as_path(value: Any, name: str = "path") -> str | bytes:
    """Returns a file path (str, bytes or os.PathLike) without NUL characters."""
    try:
        path = os.fspath(value)
    except TypeError:
        raise InvalidArgumentError(
            f"{name} must be a str, bytes or os.PathLike file path, got {type(value).__name__}"
        ) from None
    if ("\0" if isinstance(path, str) else b"\0") in path:
        raise InvalidArgumentError(f"{name} contains a NUL character: {path!r}")
    return path


def as_text(value: Any, name: str) -> str | bytes:
    """Returns file contents given as str (bytes pass through, as the library reads bytes)."""
    if not isinstance(value, (str, bytes)):
        raise InvalidArgumentError(f"{name} must be a str, got {type(value).__name__}")
    return value
