"""Argument checks and conversions done before any call into the native module.

Every function raises a ValueError subclass whose message starts with the argument's name, and
returns arrays in the exact layout the native module maps without a copy (C order, float64 or
int64).
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import numpy as np

from ._errors import InvalidArgumentError, InvalidMeshError, InvalidPinsError

_REAL_KINDS = "fiu"
_INT_KINDS = "iu"
_INT64_MAX = np.iinfo(np.int64).max

MODES = ("amap", "mc", "iap")
SYSTEMS = ("auto", "cv", "ed")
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
    if isinstance(faces, (str, bytes)) or not isinstance(faces, Iterable):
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
    """Returns pins as a (k,) int64 array and targets as a (k, 3) float64 array."""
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
    return pin_array, target_array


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
