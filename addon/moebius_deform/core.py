"""The add-on's logic without Blender: numpy arrays in, numpy arrays out.

Operators read mesh data in bulk, call these functions and write the results back; everything
here is unit-testable with plain Python (tests/blender/test_core.py). The maths is the `moebius`
library's; this module only chooses what to ask it and shapes the answers for Blender.
"""

from __future__ import annotations

import dataclasses
import hashlib
import inspect
import math
import re
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from ._library import moebius

PIN_WEIGHT = 0.5
"""A vertex is pinned when its weight in any pin group is at least this."""

REST_ATTRIBUTE = "moebius_rest"
"""Point-domain float-vector attribute holding the rest shape of a mesh without shape keys."""

MAX_STEPS = 999

_NAME_BYTES = 63
"""Longest shape-key name Blender keeps, in UTF-8 bytes."""
"""Most in-between steps (the keys are numbered with three digits)."""

HARD = math.inf
"""The weight of a hard pin (met exactly); a finite positive weight makes a pin soft."""

MODES = {"AMAP": "amap", "MC": "mc", "IAP": "iap"}
DIMENSIONS = {"AUTO": "auto", "PLANAR": "2d", "SURFACE": "3d"}

Interpolate = Callable[[np.ndarray, np.ndarray, Any, float, bool], np.ndarray]
"""(from positions, to positions, faces, t, exact MC) -> (n, 3) positions at t.

One that also has `sampler(from positions, to positions, faces, exact MC)`, returning a
t -> positions callable, lets `inbetween_shapes` prepare a pair of poses once for all samples
(`LibraryInterpolation` does: one extraction a plan)."""


class AddonError(Exception):
    """A setup problem the add-on finds itself; the message is written for the artist."""


def polygons(loop_vertices: Any, loop_starts: Any, loop_totals: Any) -> moebius.Polygons:
    """Faces in the library's flat form from Blender's loop arrays.

    Args:
        loop_vertices: (#loops,) vertex index of every loop (mesh.loops 'vertex_index').
        loop_starts: (#faces,) first loop of every face (mesh.polygons 'loop_start').
        loop_totals: (#faces,) loop count of every face (mesh.polygons 'loop_total').
    """
    loop_vertices = np.asarray(loop_vertices, dtype=np.int64)
    starts = np.asarray(loop_starts, dtype=np.int64)
    totals = np.asarray(loop_totals, dtype=np.int64)
    offsets = np.zeros(totals.size + 1, dtype=np.int64)
    np.cumsum(totals, out=offsets[1:])
    if np.array_equal(starts, offsets[:-1]):
        return moebius.Polygons(loop_vertices[: offsets[-1]], offsets)
    gather = np.repeat(starts - offsets[:-1], totals) + np.arange(offsets[-1])
    return moebius.Polygons(loop_vertices[gather], offsets)


def pinned_vertices(
    memberships: Mapping[str, tuple[Any, Any]], threshold: float = PIN_WEIGHT
) -> np.ndarray:
    """The pinned vertices: those with weight >= threshold in any of the pin groups.

    Args:
        memberships: group name -> (vertex indices, weights) of the group's members.
        threshold: the smallest weight that pins.

    Returns:
        Sorted (k,) int64 array of vertex indices.

    Raises:
        AddonError: no pin groups, or no vertex weighted enough in any of them.
    """
    return pin_set(memberships, threshold=threshold)[0]


def pin_set(
    memberships: Mapping[str, tuple[Any, Any]],
    group_weights: Mapping[str, float] | None = None,
    threshold: float = PIN_WEIGHT,
    required: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """The pinned vertices and the pin weight of each.

    A vertex is pinned when its vertex-group weight is at least `threshold` in any pin group.
    Its pin weight is its group's: HARD (infinity, met exactly) or a positive number (a soft
    pull). A vertex in several pin groups takes the strongest: hard when any of them is, else
    the largest weight.

    Args:
        memberships: group name -> (vertex indices, vertex-group weights) of its members.
        group_weights: group name -> pin weight (HARD or > 0); missing groups are hard.
        threshold: the smallest vertex-group weight that pins.
        required: raise when nothing is pinned; False returns empty arrays instead.

    Returns:
        (sorted (k,) int64 vertex indices, (k,) float64 pin weights).

    Raises:
        AddonError: (required) no pin groups, or no vertex weighted enough in any of them; a
            pin weight that is not positive.
    """
    group_weights = group_weights or {}
    if not memberships:
        if required:
            raise AddonError("no pin groups: add a vertex group to the Pins list")
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
    chosen, weights = [], []
    for name, (vertices, members) in memberships.items():
        weight = float(group_weights.get(name, HARD))
        if not weight > 0.0:
            raise AddonError(
                f"the pin group '{name}' has the weight {weight:g}: use a positive weight, or "
                "make it hard"
            )
        picked = np.asarray(vertices, dtype=np.int64)[
            np.asarray(members, dtype=np.float64) >= threshold
        ]
        chosen.append(picked)
        weights.append(np.full(picked.size, weight))
    every = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
    pins = np.unique(every)
    if pins.size == 0 and required:
        names = ", ".join(f"'{name}'" for name in memberships)
        raise AddonError(
            f"no pinned vertices: no vertex of the pin groups {names} has a weight of at least "
            f"{threshold:g}"
        )
    strongest = np.zeros(pins.size, dtype=np.float64)
    if every.size:
        np.maximum.at(strongest, np.searchsorted(pins, every), np.concatenate(weights))
    return pins, strongest


def ring_mask(num_vertices: int, faces: moebius.Polygons, seeds: Any, rings: int) -> np.ndarray:
    """The vertices at most `rings` edges away from the seed vertices.

    Returns:
        (num_vertices,) bool array.
    """
    indices = np.asarray(faces.indices, dtype=np.int64)
    offsets = np.asarray(faces.offsets, dtype=np.int64)
    following = np.arange(1, indices.size + 1)
    following[offsets[1:] - 1] = offsets[:-1]
    ends = indices[following]
    mask = np.zeros(num_vertices, dtype=bool)
    mask[np.asarray(seeds, dtype=np.int64)] = True
    for _ in range(rings):
        grown = mask.copy()
        grown[ends[mask[indices]]] = True
        grown[indices[mask[ends]]] = True
        if np.array_equal(grown, mask):
            break
        mask = grown
    return mask


def region_option(num_vertices: int, faces: moebius.Polygons, pins: Any, rings: int) -> dict:
    """The moebius.deform keyword that limits a solve to `rings` edge rings around the pins.

    A library that takes `region_rings` gets the ring count; one that only takes `region` gets
    the vertices of `ring_mask`.

    Raises:
        AddonError: the library's deform takes neither.
    """
    parameters = inspect.signature(moebius.deform).parameters
    if "region_rings" in parameters:
        return {"region_rings": rings}
    if "region" in parameters:
        return {"region": np.flatnonzero(ring_mask(num_vertices, faces, pins, rings))}
    raise AddonError(
        "deforming only rings around the pins is not supported by this build of the moebius "
        "library: set Region to Whole Mesh"
    )


def region_supported() -> bool:
    """True when moebius.deform can limit a solve to a region."""
    parameters = inspect.signature(moebius.deform).parameters
    return "region_rings" in parameters or "region" in parameters


def solve(
    rest: np.ndarray,
    faces: Any,
    pins: np.ndarray,
    targets: np.ndarray,
    *,
    mode: str = "AMAP",
    dimension: str = "AUTO",
    alpha_inv: float | None = None,
    max_iters: int = 200,
    tolerance: float = 1e-10,
    rings: int | None = None,
    progress: Callable[[dict], Any] | None = None,
    pin_weights: Any = None,
) -> moebius.DeformResult:
    """Solves a deformation with the add-on's setting names.

    Args:
        rest: (n, 3) rest positions.
        faces: faces as moebius.deform takes them (e.g. from `polygons`).
        pins: (k,) pinned vertex indices.
        targets: (k, 3) their target positions.
        mode: "AMAP", "MC" or "IAP".
        dimension: "AUTO", "PLANAR" or "SURFACE".
        alpha_inv: inversion-control weight, None for the library's default.
        max_iters: iteration limit.
        tolerance: relative constraint tolerance.
        rings: None deforms the whole mesh; k deforms only the vertices within k edge rings
            of a pin (see `region_option`).
        progress: the library's per-iteration callback.
        pin_weights: (k,) pin weights (HARD or > 0, see `pin_set`); None: every pin hard.

    Raises:
        AddonError: a region is asked for and the library cannot take one.
        moebius.MoebiusError: whatever the library rejects (bad mesh, no convergence, ...).
    """
    options = {} if rings is None else region_option(len(rest), faces, pins, rings)
    if pin_weights is not None and not np.all(np.isinf(pin_weights)):
        options["pin_weights"] = pin_weights
    return moebius.deform(
        rest,
        faces,
        pins,
        targets,
        mode=MODES[mode],
        dim=DIMENSIONS[dimension],
        alpha_inv=alpha_inv,
        max_iters=max_iters,
        tolerance=tolerance,
        progress=progress,
        **options,
    )


def conformalize(
    rest: np.ndarray,
    shape: np.ndarray,
    faces: Any,
    pins: Any = None,
    pin_weights: Any = None,
    *,
    mode: str = "AMAP",
    dimension: str = "AUTO",
    weight: float = 1.0,
    max_iters: int = 200,
    tolerance: float = 1e-10,
    progress: Callable[[dict], Any] | None = None,
) -> moebius.DeformResult:
    """The piecewise-Möbius deformation of `rest` nearest to `shape` (moebius.project).

    Args:
        rest: (n, 3) rest positions (the Basis).
        shape: (n, 3) the shape to conformalize (a sculpted or posed shape key).
        faces: faces as moebius.project takes them.
        pins: (k,) vertices held at their `shape` positions on top (None: none).
        pin_weights: (k,) their weights (HARD or > 0); None: all hard.
        mode: "AMAP", "MC" or "IAP".
        dimension: "AUTO", "PLANAR" or "SURFACE".
        weight: pull of every other vertex towards `shape` (> 0).
        max_iters: iteration limit.
        tolerance: relative constraint tolerance.
        progress: the library's per-iteration callback.

    Raises:
        moebius.MoebiusError: whatever the library rejects (bad mesh, no convergence, ...).
    """
    pins = np.zeros(0, dtype=np.int64) if pins is None else np.asarray(pins, dtype=np.int64)
    return moebius.project(
        rest,
        shape,
        faces,
        pins=pins,
        pin_weights=pin_weights,
        weight=weight,
        mode=MODES[mode],
        dim=DIMENSIONS[dimension],
        max_iters=max_iters,
        tolerance=tolerance,
        progress=progress,
    )


def conformal_name(source: str) -> str:
    """The name of the shape key Conformalize writes for `source` (fits 63 bytes; Blender
    appends .001 and so on when it is taken)."""
    suffix = " Conformal"
    while len((source + suffix).encode()) > _NAME_BYTES - 4:
        source = source[:-1]
    return source + suffix


@dataclasses.dataclass
class Analysis:
    """Conformal errors of a deformation, laid out for Blender attributes."""

    quasiconformal: np.ndarray
    """(#faces,) singular-value ratio of each face's affine map minus 1 (0 = similar)."""
    mc_error: np.ndarray
    """(#vertices,) largest |lcr_w / lcr_z - 1| over the interior edges at each vertex."""
    iap_error: np.ndarray
    """(#vertices,) largest intersection-angle change over the interior edges at each vertex."""


def edge_max_to_vertices(num_vertices: int, edges: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Per-vertex maximum of per-edge values (0 where a vertex has no edge)."""
    out = np.zeros(num_vertices, dtype=np.float64)
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    np.maximum.at(out, edges[:, 0], values)
    np.maximum.at(out, edges[:, 1], values)
    return out


def analyze(rest: np.ndarray, deformed: np.ndarray, faces: Any) -> Analysis:
    """Measures a deformation with moebius.measure.

    Raises:
        moebius.MoebiusError: the mesh is unusable.
    """
    measures = moebius.measure(rest, deformed, faces)
    edges = measures["interior_edges"]
    count = len(rest)
    return Analysis(
        quasiconformal=np.asarray(measures["quasiconformal"], dtype=np.float64) - 1.0,
        mc_error=edge_max_to_vertices(count, edges, measures["mc_error"]),
        iap_error=edge_max_to_vertices(count, edges, measures["iap_error"]),
    )


def face_to_corners(values: np.ndarray, faces: moebius.Polygons) -> np.ndarray:
    """Repeats per-face values over each face's corners (loops), in loop order."""
    return np.repeat(np.asarray(values), np.diff(np.asarray(faces.offsets)))


_HEAT_STOPS = np.array([0.0, 0.5, 1.0])
_HEAT_COLORS = np.array([[0.05, 0.15, 0.8], [0.95, 0.85, 0.1], [0.85, 0.05, 0.05]])


def heat_colors(values: np.ndarray, full_scale: float) -> np.ndarray:
    """RGBA colours, blue at 0 through yellow to red at `full_scale` and above.

    Returns:
        (len(values), 4) float32 array, alpha 1.
    """
    if not (full_scale > 0 and math.isfinite(full_scale)):
        raise AddonError(f"the full-scale error must be a positive number, got {full_scale!r}")
    ratio = np.asarray(values, dtype=np.float64) / full_scale
    scaled = np.clip(np.nan_to_num(ratio, nan=1.0), 0.0, 1.0)
    colors = np.ones((scaled.size, 4), dtype=np.float32)
    for channel in range(3):
        colors[:, channel] = np.interp(scaled, _HEAT_STOPS, _HEAT_COLORS[:, channel])
    return colors


class LibraryInterpolation:
    """The library's interpolation of two poses, an `Interpolate` with a `sampler`.

    Calling it interpolates one t; `sampler` builds one moebius.Interpolator (the extraction)
    that every t of a plan then reuses.
    """

    def __init__(
        self, dimension: str = "AUTO", max_iters: int = 200, tolerance: float = 1e-10
    ) -> None:
        self.dimension = dimension
        self.max_iters = max_iters
        self.tolerance = tolerance

    def sampler(
        self, from_co: np.ndarray, to_co: np.ndarray, faces: Any, exact_mc: bool
    ) -> Callable[[float], np.ndarray]:
        """The (n, 3) positions at any t (t may lie outside [0, 1]) of this pair of poses.

        Raises:
            moebius.MoebiusError: the library rejects the poses (IncompatibleMeshesError when
                they are not related by a piecewise Möbius map) or a solve fails.
        """
        interpolator = moebius.Interpolator(
            from_co,
            to_co,
            faces,
            mc=bool(exact_mc),
            dim=DIMENSIONS[self.dimension],
            max_iters=self.max_iters,
            tolerance=self.tolerance,
        )
        return lambda t: np.asarray(interpolator(t), dtype=np.float64)

    def __call__(
        self, from_co: np.ndarray, to_co: np.ndarray, faces: Any, t: float, exact_mc: bool
    ) -> np.ndarray:
        return self.sampler(from_co, to_co, faces, exact_mc)(t)


def library_interpolator(
    dimension: str = "AUTO", max_iters: int = 200, tolerance: float = 1e-10
) -> LibraryInterpolation:
    """The library's interpolation with the add-on's setting names.

    Args:
        dimension: "AUTO", "PLANAR" or "SURFACE".
        max_iters: iteration limit of each solve.
        tolerance: relative constraint tolerance.
    """
    return LibraryInterpolation(dimension, max_iters, tolerance)


@dataclasses.dataclass(frozen=True)
class Sample:
    """One in-between shape: its number, its interpolation parameter and its frame."""

    index: int
    t: float
    frame: float


MIN_FRAME_SPACING = 0.02
"""Closest in-between samples in frames: Blender merges keyframes within 0.01 of a frame."""


def sample_plan(
    steps: int, t0: float, t1: float, frame_start: float, frame_end: float
) -> list[Sample]:
    """steps + 1 evenly spaced samples from (t0, frame_start) to (t1, frame_end).

    Raises:
        AddonError: steps outside [1, MAX_STEPS], an empty or non-finite t range, or a frame range
            whose end is not after its start.
    """
    if not 1 <= steps <= MAX_STEPS:
        raise AddonError(f"the number of steps must be from 1 to {MAX_STEPS}, got {steps}")
    if not (math.isfinite(t0) and math.isfinite(t1)) or t0 == t1:
        raise AddonError(f"the t range must hold two different numbers, got {t0:g} to {t1:g}")
    if not frame_end > frame_start:
        raise AddonError(
            f"the frame range must end after it starts, got {frame_start:g} to {frame_end:g}"
        )
    if (frame_end - frame_start) / steps < MIN_FRAME_SPACING:
        raise AddonError(
            f"{steps} steps over frames {frame_start:g} to {frame_end:g} put keyframes closer "
            f"than {MIN_FRAME_SPACING:g} frames, which Blender merges: use fewer steps or more "
            "frames"
        )
    return [
        Sample(
            index=j,
            t=t0 + (t1 - t0) * j / steps,
            frame=frame_start + (frame_end - frame_start) * j / steps,
        )
        for j in range(steps + 1)
    ]


def inbetween_shapes(
    from_co: np.ndarray,
    to_co: np.ndarray,
    faces: Any,
    plan: list[Sample],
    exact_mc: bool,
    interpolate: Interpolate,
    done: Callable[[int], Any] | None = None,
) -> list[np.ndarray]:
    """The shape at every sample of the plan, from `interpolate` (e.g. library_interpolator()).

    An `interpolate` with a `sampler` prepares the pair once (the library's extraction), and
    every sample reuses it.

    Args:
        done: called with the number of shapes made so far after each one (progress).

    Raises:
        moebius.MoebiusError: the interpolation rejects the input or a solve fails.
    """
    sampler = getattr(interpolate, "sampler", None)
    if sampler is not None:
        at = sampler(from_co, to_co, faces, exact_mc)
    else:

        def at(t: float) -> np.ndarray:
            return interpolate(from_co, to_co, faces, t, exact_mc)

    shapes = []
    for sample in plan:
        shapes.append(np.asarray(at(sample.t), dtype=np.float64))
        if done is not None:
            done(len(shapes))
    return shapes


def keyframes(plan: list[Sample]) -> list[list[tuple[float, float]]]:
    """(frame, value) keyframes of each in-between key's value, in frame order.

    Key j is 1 at its own frame and 0 at its neighbours' frames, so with linear keyframes the
    blend between two consecutive frames sums to 1 and every sample frame shows its shape alone.
    Before the first and after the last frame the end shapes hold.
    """
    return merged_keyframes(plan, {})[0]


def merged_keyframes(
    plan: list[Sample], others: Mapping[str, float]
) -> tuple[list[list[tuple[float, float]]], dict[str, list[tuple[float, float]]]]:
    """keyframes() for a plan among other pairs' animated in-betweens, on one timeline.

    Args:
        others: name -> its own frame (where its value is 1) of the other in-between keys.

    Returns:
        (the plan's keyframes, name -> the other key's new keyframes). The plan owns its frame
        range: other keys whose frames fall in it drop out (no keyframes: their value stays 0).
        The rest and the plan's samples, in frame order, are each 1 at their own frame and 0 at
        their neighbours', so every frame shows one blend of two neighbouring shapes (a chain
        A -> B, B -> C plays as one) and the ends of the whole timeline hold. Other keys on one
        frame (pairs keyed over the same frames) share it: they keep adding up as they did.
    """
    start, end = plan[0].frame, plan[-1].frame
    entries: dict[float, list[tuple[str, int | str]]] = {s.frame: [("plan", s.index)] for s in plan}
    for name, frame in others.items():
        if not start <= frame <= end:
            entries.setdefault(frame, []).append(("other", name))
    frames = sorted(entries)
    points: dict[tuple[str, int | str], list[tuple[float, float]]] = {}
    for i, frame in enumerate(frames):
        keys = [(frame, 1.0)]
        if i > 0:
            keys.insert(0, (frames[i - 1], 0.0))
        if i < len(frames) - 1:
            keys.append((frames[i + 1], 0.0))
        for member in entries[frame]:
            points[member] = keys
    return (
        [points[("plan", s.index)] for s in plan],
        {name: points.get(("other", name), []) for name in others},
    )


_INBETWEEN_NAME = re.compile(r".*(>.*|~[0-9a-f]{8}) \d{3}")


def looks_like_inbetween(name: str) -> bool:
    """True for a name inbetween_name() makes, of any pair."""
    return _INBETWEEN_NAME.fullmatch(name) is not None


def inbetween_prefix(from_name: str, to_name: str) -> str:
    """The name prefix of the in-between keys of one pair of shape keys.

    A pair too long for Blender's names is cut and tagged with a hash of both full names, so
    two long pairs that begin alike keep apart (making one pair's keys never deletes another's).
    """
    pair = f"{from_name}>{to_name}"
    if len(pair.encode()) + 1 <= _NAME_BYTES - 3:
        return f"{pair} "
    tag = "~" + hashlib.sha1(f"{from_name}\0{to_name}".encode()).hexdigest()[:8] + " "
    while len((pair + tag).encode()) > _NAME_BYTES - 3:
        pair = pair[:-1]
    return pair + tag


def inbetween_name(from_name: str, to_name: str, index: int) -> str:
    """The shape-key name of in-between number `index` (fits Blender's 63-byte names)."""
    return f"{inbetween_prefix(from_name, to_name)}{index:03d}"


def is_inbetween(name: str, from_name: str, to_name: str) -> bool:
    """True when `name` is one of the in-between keys of from_name -> to_name."""
    prefix = inbetween_prefix(from_name, to_name)
    suffix = name[len(prefix) :]
    return name.startswith(prefix) and len(suffix) == 3 and suffix.isdigit()


# --- Drag Pins ---------------------------------------------------------------------------------

DRAG_STATUS = "Confirm: Left Click / Enter    Cancel: Right Click / Esc    Move the mouse to drag"
"""The status-bar text of the Drag Pins operator."""

DRAG_PREVIEW_ITERATIONS = 1
"""Solver iterations per mouse move while dragging (chord steps, AMAP preview), at most; the
timer refines while the mouse rests. One: a second iteration in each update feeds the modes in
which chord steps on a kept factor diverge, so conjugate gradients and refactorisations come
sooner (sphere_10k's longest update 194-204 ms with two, 24-25 ms with one; bench/RESULTS.md,
"One iteration per mouse move")."""

DRAG_PREVIEW_SECONDS = 0.03
"""An update stops after the iteration that passes this (one iteration at least): cheap chord
iterations take all DRAG_PREVIEW_ITERATIONS, while an iteration that factorised (every update
on small polygon meshes, whose previews keep the energy weight low; beast's updates) does not
take a second one that doubles the update's latency."""


DRAG_WARM_SECONDS = 1.0
"""Time budget of the solve for the target as it is when a drag starts."""

DRAG_CONFIRM_SECONDS = 0.1
"""Time slice of the confirming solve per timer event, so that Blender stays responsive and
Esc can cancel a long exact solve (the slice ends with the iteration that passes it)."""

DRAG_AHEAD_DELAY = 0.3
"""Seconds the mouse must rest, the AMAP preview settled, before a drag in MC or IAP solves
the exact stage ahead (in slices of DRAG_CONFIRM_SECONDS), so that the confirm only finishes
what is left."""


def drag_handles(
    pins: Any, selected: Any, active_group: Any = None, prefer_selection: bool = True
) -> np.ndarray:
    """The pinned vertices that follow the mouse in Drag Pins.

    The selected pinned vertices, or the pinned vertices of the active pin group; with
    `prefer_selection` False (Object Mode, where the selection is not shown) the active
    group comes first.

    Args:
        pins: (k,) the pinned vertices.
        selected: the selected vertices.
        active_group: the vertices of the active pin group (None: no active group).
        prefer_selection: take the selection first.

    Returns:
        Sorted int64 vertex indices, all pinned.

    Raises:
        AddonError: neither choice holds a pinned vertex.
    """
    pins = np.asarray(pins, dtype=np.int64)
    chosen = [np.intersect1d(pins, np.asarray(selected, dtype=np.int64))]
    group = np.zeros(0, dtype=np.int64)
    if active_group is not None:
        group = np.intersect1d(pins, np.asarray(active_group, dtype=np.int64))
    chosen.insert(0 if not prefer_selection else 1, group)
    for handles in chosen:
        if handles.size:
            return handles
    raise AddonError(
        "nothing to drag: select pinned vertices (in Edit Mode) or make a pin group with "
        "pinned vertices active in the Pins list"
    )


def shape_distortion_warning(matrix: Any, positions: Callable[[], Any] | None = None) -> str | None:
    """A warning when the object's world matrix (4 x 4) is no similarity, else None.

    The solves and measures work on the mesh's own coordinates, where conformal is conformal
    as shown only if the object's transform scales uniformly (as Blender's UV unwrap warns).
    When every shape of the solve lies in one plane (positions(): the rest and the result, or
    every shape key, stacked, n by 3; called only for a transform that is no similarity), only
    the transform of that plane counts.
    """
    linear = np.asarray(matrix, dtype=np.float64).reshape(4, 4)[:3, :3]
    if _is_similarity(linear):
        return None
    shapes = None if positions is None else np.asarray(positions(), dtype=np.float64)
    if shapes is not None and len(shapes) >= 3:
        centred = shapes - shapes.mean(axis=0)
        spread, directions = np.linalg.eigh(centred.T @ centred)
        # Flat to float32's round-off: the spreads are squares, so (1e-6)^2.
        if spread[2] > 0.0 and spread[0] <= 1e-12 * spread[2]:
            if _is_similarity(linear @ directions[:, 1:]):
                return None
    return (
        "the object's scale is not uniform: the result is conformal in its own coordinates, "
        "not as shown; apply the scale (Ctrl A) first"
    )


def _is_similarity(linear: np.ndarray) -> bool:
    """Whether a 3 x k linear map (k = 3, or 2 on a plane's basis) scales every direction alike."""
    gram = linear.T @ linear
    scale = np.trace(gram) / len(gram)
    return bool(scale > 0.0 and np.abs(gram - scale * np.eye(len(gram))).max() <= 1e-6 * scale)


def world_to_local(matrix: Any, point: Any, direction: Any) -> tuple[np.ndarray, np.ndarray]:
    """A point and a direction from world space into the object space of `matrix`.

    Args:
        matrix: the object's 4 x 4 world matrix (anything numpy reads as one).
        point: a world-space point.
        direction: a world-space direction (not normalised).

    Raises:
        AddonError: the matrix is singular (an object scaled to zero).
    """
    matrix = np.asarray(matrix, dtype=np.float64).reshape(4, 4)
    try:
        inverse = np.linalg.inv(matrix)
    except np.linalg.LinAlgError:
        raise AddonError("the object is scaled to zero: its pins cannot be dragged") from None
    local = inverse @ np.append(np.asarray(point, dtype=np.float64), 1.0)
    return local[:3] / local[3], inverse[:3, :3] @ np.asarray(direction, dtype=np.float64)


def _iterations(count: int) -> str:
    return f"{count} iteration" + ("" if count == 1 else "s")


def _referenced(num_vertices: int, faces: Any) -> np.ndarray:
    if isinstance(faces, moebius.Polygons):
        indices = np.asarray(faces.indices, dtype=np.int64)
    elif isinstance(faces, np.ndarray):
        indices = faces.astype(np.int64).ravel()
    else:
        indices = np.concatenate([np.asarray(face, dtype=np.int64) for face in faces])
    mask = np.zeros(num_vertices, dtype=bool)
    mask[indices] = True
    return mask


@dataclasses.dataclass
class DragStep:
    """One solve of a drag: the positions to show and what the header says about them."""

    positions: np.ndarray
    """(n, 3) float64 positions of the target shape."""
    iterations: int
    """Iterations of this solve."""
    total_iterations: int
    """Iterations since the drag began."""
    error: float
    """Largest relative constraint residual of the solve."""
    converged: bool
    offset: np.ndarray
    """The handles' offset from where they were at the start, object space."""
    relaxed: bool = False
    """A relaxed preview's (moebius.Deformer.solve's `preview`): its polygons are only nearly
    one Möbius map each, and it has no constraint error to show."""


class DragSession:
    """The state of one Drag Pins run, without Blender: a moebius.Deformer and the targets.

    The handles (a subset of the pins) move by one offset from their start positions; the other
    pins stay where they were. Every mouse move is one budgeted solve (`update`: chord steps,
    AMAP preview, up to `preview_iters` iterations and DRAG_PREVIEW_SECONDS) that warm-starts
    from the last (on polygon meshes of 8000 moving faces of four or more corners a relaxed
    preview, without the polygons' constraints: moebius.Deformer.solve's `preview`); `refine`
    keeps
    going while the mouse rests; `confirm` solves fully (with the exact stage of MC and IAP)
    and equals a cold solve with the same targets (bit for bit for an exact stage after AMAP,
    which the confirm starts cold; to the tolerances where it goes on from the drag: AMAP and
    CV), and `confirm_slice` does the same solve in time slices (each resumes where the last
    stopped, so the result is the same). Once the preview settled and the mouse rested
    `ahead_delay` seconds, `solve_ahead` runs slices of that full solve while the preview
    stays on show, so a confirm after a rest only finishes it; a move abandons it. Planar
    solves keep the handles in the mesh plane (`view_offset`).

    Args:
        rest: (n, 3) the rest shape (the Basis, or the stored rest).
        start: (n, 3) the target shape at the start of the drag; its pinned vertices give the
            first targets.
        faces: as moebius.deform takes them.
        pins: (k,) pinned vertices; pin_weights: (k,) their weights (None: all hard).
        handles: the pinned vertices that follow the mouse.
        mode, dimension, alpha_inv, max_iters, tolerance, rings: as for `solve`.
        preview_iters: iterations per update at most (>= 1; one at least, the later ones while
            the update is within DRAG_PREVIEW_SECONDS).
        ahead_delay: seconds of rest before `solve_ahead` starts (None: never solve ahead).
        preview: what the previews of a 3D polygon mesh solve, as moebius.Deformer.solve's
            `preview` ("auto", "full" or "relaxed").

    Raises:
        AddonError: a handle that is not pinned, no handle.
        moebius.MoebiusError: whatever the library rejects.
    """

    def __init__(
        self,
        rest: np.ndarray,
        start: np.ndarray,
        faces: Any,
        pins: Any,
        handles: Any,
        pin_weights: Any = None,
        *,
        mode: str = "AMAP",
        dimension: str = "AUTO",
        alpha_inv: float | None = None,
        max_iters: int = 200,
        tolerance: float = 1e-10,
        rings: int | None = None,
        preview_iters: int = DRAG_PREVIEW_ITERATIONS,
        ahead_delay: float | None = DRAG_AHEAD_DELAY,
        preview: str = "auto",
    ) -> None:
        self.rest = np.asarray(rest, dtype=np.float64)
        self.preview = preview
        self.start = np.array(start, dtype=np.float64)
        self.pins = np.asarray(pins, dtype=np.int64)
        self.handles = np.asarray(handles, dtype=np.int64)
        if self.handles.size == 0:
            raise AddonError("no pinned vertex to drag")
        moving = np.isin(self.pins, self.handles)
        if np.count_nonzero(moving) != np.unique(self.handles).size:
            loose = np.setdiff1d(self.handles, self.pins)
            raise AddonError(f"vertex {int(loose[0])} is dragged but not pinned")
        if not 1 <= preview_iters <= 1000:
            raise AddonError(
                f"the iterations per update must be from 1 to 1000, not {preview_iters}"
            )
        self.moving = moving
        self.mode = mode
        self.max_iters = int(max_iters)
        self.preview_iters = int(preview_iters)
        self.ahead_delay = ahead_delay
        self.confirm_iterations: int | None = None
        """Iterations of the full solve for the current targets so far (solved ahead or
        confirming); None before it starts."""
        self.confirming = False
        """True from the first `confirm_slice`: the mouse no longer moves the pins."""
        self.solved: moebius.DeformResult | None = None
        """The converged full solve for the current targets, once solved ahead or confirmed."""
        self._ahead_failure: moebius.MoebiusError | None = None
        self._moved_at = time.monotonic()
        self.first_targets = self.start[self.pins].copy()
        self.offset = np.zeros(3)
        options = {}
        if rings is not None:
            options["region_rings"] = rings
        if pin_weights is not None and not np.all(np.isinf(pin_weights)):
            options["pin_weights"] = pin_weights

        def make_deformer(targets: np.ndarray) -> moebius.Deformer:
            return moebius.Deformer(
                self.rest,
                faces,
                self.pins,
                targets=targets,
                mode=MODES[mode],
                dim=DIMENSIONS[dimension],
                alpha_inv=alpha_inv,
                max_iters=max_iters,
                tolerance=tolerance,
                **options,
            )

        self._make_deformer = make_deformer
        self.deformer = make_deformer(self.first_targets)
        # With cold_confirm the full solves run on their own deformer, built at the first:
        # the drag's keeps its iterate and factorisation for the moves after a rest.
        self._full_deformer: moebius.Deformer | None = None
        # The drag starts from the solution for the targets as they are (AMAP; cheap when the
        # pins are still at rest), so that the first updates are previews of a settled shape.
        # On a large mesh far from it the time budget hands over to the updates and `refine`.
        # A relaxed drag starts with its first preview, which factorises the relaxed problem for
        # the updates (beast: not CV's 7 s factorisation); other drags start from the solution
        # for the targets as they are (a CV chord-step solve stops short of it: 7e-3 of the
        # size on suzanne with its pins moved).
        self.relaxed_previews = self.deformer.relaxes_previews(preview)
        warm = self.deformer.solve(
            exact=False,
            chord=self.relaxed_previews,
            max_seconds=DRAG_WARM_SECONDS,
            preview=preview,
        )
        self.dimension = warm.dimension
        # An exact stage after AMAP ends where its start puts it (to 1e-5 of the size on some
        # meshes): such a confirm starts cold, where Deform starts. AMAP and CV solves (one
        # stage, which the drag has been converging) end near a cold solve from any start
        # (bench/RESULTS.md) and a cold start would redo them: they go on from the drag.
        self.cold_confirm = self.exact and warm.system != "cv"
        self.total_iterations = warm.iterations
        self.last = DragStep(
            warm.vertices,
            warm.iterations,
            self.total_iterations,
            warm.max_constraint_error,
            warm.converged,
            self.offset.copy(),
            warm.relaxed_preview,
        )
        self.anchor = self.first_targets[self.moving].mean(axis=0)
        self.normal = None
        if self.dimension == "2d":
            referenced = _referenced(len(self.rest), faces)
            points = self.rest[referenced]
            # The mesh plane: its normal is the direction of least spread.
            self.normal = np.linalg.svd(points - points.mean(axis=0))[2][2]

    @property
    def exact(self) -> bool:
        """True when the confirming solve has an exact stage (MC, IAP)."""
        return self.mode in ("MC", "IAP")

    def view_offset(
        self, start_point: Any, start_direction: Any, point: Any, direction: Any
    ) -> np.ndarray:
        """The handles' offset for a mouse move, in object space.

        Each mouse position comes as a point in the view plane through the handles and the
        view direction there (both object space). A surface drag moves in the view plane
        (point - start_point); a planar one moves to where the view rays meet the mesh plane,
        so the handles stay under the mouse and in their plane.
        """
        start_point = np.asarray(start_point, dtype=np.float64)
        point = np.asarray(point, dtype=np.float64)
        if self.normal is None:
            return point - start_point
        offset = self._on_plane(point, direction) - self._on_plane(start_point, start_direction)
        # Exactly in the plane, whatever the round-off (planar solves refuse other targets).
        return offset - self.normal * float(offset @ self.normal)

    def _on_plane(self, point: np.ndarray, direction: Any) -> np.ndarray:
        direction = np.asarray(direction, dtype=np.float64)
        across = float(direction @ self.normal)
        length = float(np.linalg.norm(direction))
        if abs(across) <= 1e-6 * length:  # looking along the plane: project instead
            return point
        return point + direction * (float((self.anchor - point) @ self.normal) / across)

    def targets_for(self, offset: Any) -> np.ndarray:
        """(k, 3) targets of the pins with the handles moved by `offset`."""
        targets = self.first_targets.copy()
        targets[self.moving] += np.asarray(offset, dtype=np.float64)
        return targets

    def _step(self, result: moebius.DeformResult, counted: bool = False) -> DragStep:
        """`last` from a result; `counted`: its iterations are in total_iterations already
        (the full solve's slices count as they run, shown or not)."""
        if not counted:
            self.total_iterations += result.iterations
        self.last = DragStep(
            result.vertices,
            result.iterations,
            self.total_iterations,
            result.max_constraint_error,
            result.converged,
            self.offset.copy(),
            result.relaxed_preview,
        )
        return self.last

    def update(self, offset: Any) -> DragStep:
        """One budgeted preview solve with the handles moved by `offset` (object space).

        Raises:
            moebius.MoebiusError: a target the library refuses (e.g. a non-finite offset).
        """
        offset = np.asarray(offset, dtype=np.float64).reshape(3)
        targets = self.targets_for(offset)
        result = self._preview(targets)
        self.offset = offset
        # New targets: a full solve in progress (ahead or confirming) is abandoned.
        self.confirm_iterations = None
        self.confirming = False
        self.solved = None
        self._ahead_failure = None
        self._moved_at = time.monotonic()
        return self._step(result)

    def refine(self) -> DragStep | None:
        """Another budgeted preview solve with the same targets; None when settled (or while
        confirming: the confirm's slices refine)."""
        if self.last.converged or self.confirm_iterations is not None:
            return None
        return self._step(self._preview(None))

    def _preview(self, targets: np.ndarray | None) -> moebius.DeformResult:
        """One preview solve (chord steps, AMAP) with new targets, or None: go on."""
        return self.deformer.solve(
            targets,
            max_iters=self.preview_iters,
            max_seconds=DRAG_PREVIEW_SECONDS,
            exact=False,
            chord=True,
            preview=self.preview,
        )

    def solve_ahead(
        self, max_seconds: float | None = DRAG_CONFIRM_SECONDS, max_iters: int | None = None
    ) -> bool:
        """One slice of the full solve for the current targets while the mouse rests.

        Runs only in MC and IAP, once the AMAP preview settled and the mouse has rested
        `ahead_delay` seconds, until the solve converged (`solved`) or failed; the preview
        stays on show (`last` does not change). A failure does not end the drag: the
        confirm raises it. Slices as for `confirm_slice`.

        Returns:
            True when it ran a slice.
        """
        if (
            not self.exact
            or self.ahead_delay is None
            or self.confirming
            or self.solved is not None
            or self._ahead_failure is not None
            or not self.last.converged
            or time.monotonic() - self._moved_at < self.ahead_delay
        ):
            return False
        try:
            result = self._full_slice(max_seconds, max_iters)
        except moebius.MoebiusError as exc:
            self._ahead_failure = exc
            return True
        if result.converged:
            self.solved = result
        return True

    def confirm(self) -> moebius.DeformResult:
        """The full solve for the current targets (with the exact stage of MC and IAP) in one
        call: `confirm_slice` without a time limit.

        Raises:
            moebius.ConvergenceError: it did not converge.
        """
        return self.confirm_slice(max_seconds=None)

    def confirm_slice(
        self, max_seconds: float | None = DRAG_CONFIRM_SECONDS, max_iters: int | None = None
    ) -> moebius.DeformResult | None:
        """One slice of the full solve for the current targets, as `confirm` does it.

        The first call starts the confirm; each call runs until the iteration that passes
        `max_seconds` (or for `max_iters` iterations) and continues where the last stopped
        (`solve_ahead`'s slices included: a solve it finished returns at once), so the slices
        end where one `confirm` ends, within the session's `max_iters` over all of them.
        `last` shows the iterate between slices; an `update` abandons the confirm.

        Returns:
            The result once the solve converged; None while it goes on.

        Raises:
            moebius.ConvergenceError: it did not converge within the session's max_iters
                (counted over all slices), or stopped short of its budget.
            moebius.MoebiusError: what the library raised while solving ahead.
        """
        self.confirming = True
        if self._ahead_failure is not None:
            raise self._ahead_failure
        if self.solved is not None:
            self._step(self.solved, counted=True)
            return self.solved
        result = self._full_slice(max_seconds, max_iters)
        self._step(result, counted=True)
        if not result.converged:
            return None
        self.solved = result
        return result

    def _full_slice(self, max_seconds: float | None, max_iters: int | None) -> moebius.DeformResult:
        """One slice of the full solve, counted in `confirm_iterations`; its result, which
        has not converged when the budget stopped it.

        Raises:
            moebius.ConvergenceError: as `confirm_slice`.
        """
        starting = self.confirm_iterations is None
        done = 0 if starting else self.confirm_iterations
        remaining = self.max_iters - done
        budget = remaining if max_iters is None else min(int(max_iters), remaining)
        targets = self.targets_for(self.offset) if starting else None
        solver, cold = self.deformer, False
        if self.cold_confirm:
            # Started where Deform starts (a new deformer, or its own restarted cold): the
            # confirm ends where Deform ends, bit for bit, whatever the drag did.
            if self._full_deformer is None:
                self._full_deformer = self._make_deformer(targets)
                targets = None
            else:
                cold = starting
            solver = self._full_deformer
        try:
            # The slice that may reach the cap is the confirm's last: its failure names the
            # worst element, as one confirm's does.
            result = solver.solve(
                targets,
                max_iters=budget,
                max_seconds=max_seconds,
                exact=True,
                check=True,
                ends_allowance=budget == remaining,
                cold=cold,
                # Its own deformer's AMAP stage never serves the drag: the exact stage may
                # have that factorisation's memory; so may the confirm, a relaxed preview's.
                release_first=self.cold_confirm or (self.confirming and self.relaxed_previews),
            )
            failure = None
        except moebius.ConvergenceError as exc:
            result, failure = exc.result, exc
        self.total_iterations += result.iterations
        self.confirm_iterations = done + result.iterations
        if failure is None or (
            result.budget_exhausted and self.confirm_iterations < self.max_iters
        ):
            return result
        # The library counts this slice's iterations; the confirm has made more.
        message = str(failure).replace(
            _iterations(result.iterations), _iterations(self.confirm_iterations), 1
        )
        raise type(failure)(message, result) from None

    def header(self, step: DragStep | None = None) -> str:
        """The area header while dragging (mode, iteration and error) or confirming."""
        step = self.last if step is None else step
        if self.confirming:
            return (
                f"Drag Pins: confirming {self.mode}, {self.dimension} | "
                f"iteration {step.total_iterations} | error {step.error:.2e} | Esc cancels"
            )
        preview = " (AMAP preview)" if self.exact else ""
        if step.relaxed:
            preview = " (relaxed AMAP preview)" if self.exact else " (relaxed preview)"
        state = "settled" if step.converged else "solving"
        ahead = ""
        if self.solved is not None:
            ahead = f" | {self.mode} solved ahead"
        elif self._ahead_failure is not None:
            ahead = f" | {self.mode} failed ahead: see the confirm"
        elif self.confirm_iterations is not None:
            ahead = f" | {self.mode} ahead: iteration {self.confirm_iterations}"
        return (
            f"Drag Pins: {self.mode}{preview}, {self.dimension}, "
            f"{self.handles.size} pin{'s' if self.handles.size != 1 else ''} | "
            f"iteration {step.total_iterations} ({state}) | "
            + ("" if step.relaxed else f"error {step.error:.2e} | ")
            + f"offset {float(np.linalg.norm(step.offset)):.4g}{ahead}"
        )
