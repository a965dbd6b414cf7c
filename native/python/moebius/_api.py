"""The deform, measure and file functions of the moebius package."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from . import _native
from ._errors import (
    CancelledError,
    ConvergenceError,
    InvalidArgumentError,
    InvalidMeshError,
    InvalidPinsError,
)
from ._validate import (
    as_bool,
    as_dim,
    as_faces,
    as_finite_positions,
    as_int,
    as_path,
    as_pin_indices,
    as_pin_targets,
    as_pin_weights,
    as_pins,
    as_pose_pair,
    as_preview,
    as_progress,
    as_real,
    as_region_options,
    as_solve_options,
    as_texcoords,
    as_text,
    as_time,
    as_times,
    check_face_indices,
    check_pins_in_range,
    faces_from_flat,
)

ProgressCallback = Callable[[dict], Any]


class Mesh:
    """A validated polygon mesh, for reading its topology (interior edges, components, ...).

    Args:
        vertices: (n, 3) float array (float32 or float64, any memory order).
        faces: (m, 3) or (m, 4) integer array, a sequence of polygons or a `Polygons` pair.

    Raises:
        InvalidMeshError: the mesh is unusable; the message names the face, edge or vertex.
    """

    def __init__(self, vertices: Any, faces: Any) -> None:
        positions = as_finite_positions(vertices, "vertices")
        indices, offsets = as_faces(faces)
        self._native = _native.Mesh(positions, indices, offsets)

    @property
    def num_vertices(self) -> int:
        """Number of vertices, referenced or not."""
        return self._native.num_vertices

    @property
    def num_faces(self) -> int:
        """Number of faces."""
        return self._native.num_faces

    @property
    def num_edges(self) -> int:
        """Number of edges (each unordered vertex pair of a face side once)."""
        return self._native.num_edges

    @property
    def num_components(self) -> int:
        """Number of face-connected components."""
        return self._native.num_components

    @property
    def is_triangle_mesh(self) -> bool:
        """True when every face is a triangle."""
        return self._native.is_triangle_mesh

    @property
    def bounding_box_diagonal(self) -> float:
        """Length of the bounding-box diagonal of the referenced vertices."""
        return self._native.bounding_box_diagonal

    @property
    def vertices(self) -> np.ndarray:
        """(n, 3) float64 copy of the vertex positions."""
        return self._native.positions

    @property
    def faces(self) -> np.ndarray | list[np.ndarray]:
        """(m, k) int64 array when every face has k vertices, else a list of int64 arrays."""
        return faces_from_flat(*self._native.faces)

    @property
    def vertex_fans(self) -> np.ndarray:
        """(n,) int64 face fans around each vertex: 1 manifold, more pinched, 0 unreferenced."""
        return self._native.vertex_fans

    @property
    def interior_edges(self) -> np.ndarray:
        """(#I, 2) int64 array of the (i, k) vertex pairs of the interior edges."""
        return self._native.interior_edges

    def is_planar(self) -> bool:
        """True when every referenced vertex lies in one plane."""
        return self._native.is_planar()

    def __repr__(self) -> str:
        return f"<moebius.Mesh with {self.num_vertices} vertices and {self.num_faces} faces>"


@dataclasses.dataclass(repr=False)
class DeformResult:
    """Outcome of `deform` and `project`.

    Attributes:
        vertices: (n, 3) float64 deformed positions (unreferenced vertices unchanged).
        converged: the constraints were met to the tolerance.
        cancelled: the progress callback stopped the solve.
        iterations: solver iterations over all stages.
        seconds: wall time of the native solve.
        energy: AMAP energy of the result (normalised units).
        max_constraint_error: largest relative constraint residual.
        max_pin_error: largest distance of a hard pin to its target, in the input's units.
        dimension: "2d" (complex-plane solve) or "3d" (quaternionic solve).
        mode: "amap", "mc" or "iap".
        history: one dict a iteration: iteration, energy, constraint_error, alpha, eta,
            energy_linf, merit, step, factorized (False: a chord step on the kept
            factorisation), kkt (an SQP step of the end phase, which ends the exact stage,
            or CV's "amap" on triangles, at the constrained minimiser), kkt_abandoned (that
            phase gave up here and the iterate went back to where it began).
        system: the unknowns of a 3D solve, "cv" (corner variables) or "ed" (edge
            deviations); None for a 2D solve.
        max_soft_pin_error: largest distance of a soft pin to its target (0 without soft
            pins); for `project`, how far the result is from the shape it projected.
        rms_soft_pin_error: root mean square of the soft pins' distances to their targets.
        budget_exhausted: (`Deformer.solve`) the iteration or time budget ran out before
            convergence; the next solve continues from this iterate. False when the solve
            stalled or failed (no budget helps), and for `deform` and `project`.
        relaxed_preview: (`Deformer.solve` with chord steps) the vertices are a relaxed
            preview's (see `Deformer.solve`'s `preview`): `converged`, `energy` and
            `max_constraint_error` (0: it has no constraints) are that problem's, and the
            polygons are not yet one Möbius map each.
        degenerate: an edge or face diagonal collapsed to (relatively) zero length, so the
            result does not count as converged even where the constraints hold.
        collapsed_vertices: (i, k) of the first collapsed pair when degenerate, else None.
        worst_edge: (i, k), the interior edge furthest from the mode's exact condition (MC,
            IAP) when the solve did not converge with its whole iteration allowance, else None.
        worst_face: the same for a polygon's cross-ratios (AMAP and MC on polygon meshes).
        worst_error: the error at worst_edge or worst_face (0 when both are None).
    """

    vertices: np.ndarray
    converged: bool
    cancelled: bool
    iterations: int
    seconds: float
    energy: float
    max_constraint_error: float
    max_pin_error: float
    dimension: str
    mode: str
    history: list[dict] = dataclasses.field(default_factory=list)
    system: str | None = None
    max_soft_pin_error: float = 0.0
    rms_soft_pin_error: float = 0.0
    budget_exhausted: bool = False
    relaxed_preview: bool = False
    degenerate: bool = False
    collapsed_vertices: tuple[int, int] | None = None
    worst_edge: tuple[int, int] | None = None
    worst_face: int | None = None
    worst_error: float = 0.0

    @property
    def report(self) -> dict:
        """The solve summary with the keys of the CLI's REPORT.json."""
        return {
            "iterations": self.iterations,
            "seconds": self.seconds,
            "converged": self.converged,
            "cancelled": self.cancelled,
            "energy": self.energy,
            "max_constraint_error": self.max_constraint_error,
            "max_pin_error": self.max_pin_error,
            "max_soft_pin_error": self.max_soft_pin_error,
            "rms_soft_pin_error": self.rms_soft_pin_error,
            "degenerate": self.degenerate,
            "mode": self.mode,
            "dimension": self.dimension,
            "system": self.system,
        }

    def __repr__(self) -> str:
        return (
            f"DeformResult(converged={self.converged}, cancelled={self.cancelled}, "
            f"iterations={self.iterations}, max_constraint_error={self.max_constraint_error:.3g}, "
            f"max_pin_error={self.max_pin_error:.3g}, "
            f"max_soft_pin_error={self.max_soft_pin_error:.3g}, dimension={self.dimension!r}, "
            f"system={self.system!r}, mode={self.mode!r}, "
            + ("budget_exhausted=True, " if self.budget_exhausted else "")
            + ("relaxed_preview=True, " if self.relaxed_preview else "")
            + f"vertices=<{self.vertices.shape[0]} x 3>)"
        )


def deform(
    vertices: Any,
    faces: Any,
    pins: Any,
    targets: Any,
    mode: str = "amap",
    dim: str | int = "auto",
    alpha_inv: float | None = None,
    max_iters: int = 200,
    tolerance: float = 1e-10,
    progress: ProgressCallback | None = None,
    check: bool = True,
    system: str = "auto",
    region_rings: int | None = None,
    region: Any = None,
    pin_weights: Any = None,
    end_at_minimiser: bool = True,
) -> DeformResult:
    """Deforms a mesh with piecewise Möbius transformations so that the pins reach the targets.

    Args:
        vertices: (n, 3) float array of rest positions (float32 accepted, any memory order).
        faces: (m, 3) or (m, 4) integer array, a sequence of polygons (mixed sizes) or a
            `Polygons` pair of flat (indices, offsets).
        pins: (k,) integer array-like of pinned vertex indices.
        targets: (k, 3) float array-like of target positions, one per pin.
        mode: "amap" (as-Möbius-as-possible), "mc" (exact metric-conformal) or "iap" (exact
            intersection-angle preserving, planar only).
        dim: "auto" (planar meshes in the complex plane, others with quaternions), "2d"/2 or
            "3d"/3.
        alpha_inv: inversion-control weight >= 0; None picks the paper's default (0.1 planar,
            0.5 space).
        max_iters: iteration limit (>= 1).
        tolerance: relative constraint tolerance (> 0).
        progress: called after every iteration with a dict (iteration, energy,
            constraint_error, alpha, eta, ...); returning False (any false value but None)
            cancels, an exception it raises cancels and propagates.
        check: raise on a failed or cancelled solve; False returns the result instead.
        system: unknowns of a 3D solve (2D solves ignore it): "ed" (a quaternion per vertex,
            fast on triangle meshes; larger faces keep their cross-ratios as constraints, less
            robust than cv for large pin moves), "cv" (a quaternion per face corner, any
            polygons) or "auto" (ed for triangle meshes, else cv).
        region_rings: only vertices within this many edge rings (>= 0) of a pin move; the
            others stay exactly at rest. None: the whole mesh may move.
        region: (r,) integer array-like of the vertices that may move; with region_rings
            too, a vertex moves when either allows it. A pin outside the region must keep
            its rest position. None: no restriction.
        pin_weights: (k,) weights, one a pin: infinity (or None) is a hard pin, met exactly;
            a positive number makes the pin soft, a least-squares pull of that weight times
            the vertex's share of the mesh area (so a weight means the same on any mesh
            size or resolution). None: every pin is hard.
        end_at_minimiser: the exact stage ("mc", "iap"), and CV's "amap" where the faces that
            move are all triangles, ends at the constrained minimiser of the energy, the same
            point (to round-off) at any scale of the input and from any start; False ends it
            where its penalty path freezes the energy, up to 1e-6 of the size away
            (bench/RESULTS.md). Where the minimiser is not within reach of its steps the
            path's end is the result either way.

    Returns:
        DeformResult with (n, 3) float64 `vertices`.

    Raises:
        InvalidMeshError, InvalidPinsError, InvalidArgumentError: bad input (all ValueError),
            also mode="iap" in 3D, a region vertex out of range, a pin outside the region that
            has to move and a weight that is not positive (InvalidPinsError naming the pin).
        UnsupportedError: the library cannot solve this input yet.
        ConvergenceError: not converged (check=True); the result is in `.result`.
        CancelledError: the callback cancelled (check=True); the result is in `.result`.
    """
    positions = as_finite_positions(vertices, "vertices")
    indices, offsets = as_faces(faces)
    pin_array, target_array = as_pins(pins, targets)
    weight_array = as_pin_weights(pin_weights, pin_array)
    options = as_solve_options(mode, dim, alpha_inv, max_iters, tolerance, system)
    rings, region_array = as_region_options(region_rings, region)
    callback = as_progress(progress)
    checked = as_bool(check, "check")
    minimiser = as_bool(end_at_minimiser, "end_at_minimiser")

    mesh = _native.Mesh(positions, indices, offsets)
    raw = _native.deform(
        mesh,
        pin_array,
        target_array,
        options.mode,
        options.dimension,
        options.alpha_inv,
        options.max_iters,
        options.tolerance,
        callback,
        system=options.system,
        region_rings=rings,
        region=region_array,
        pin_weights=weight_array,
        end_at_minimiser=minimiser,
    )
    return _checked(raw, options.mode, checked)


def _checked(raw: dict, mode: str, check: bool) -> DeformResult:
    """The result of a native solve, or (check=True) the error of a failed one."""
    # The native library words the failure, as for the command-line tool's exit-3 message.
    failure = raw.pop("failure")
    result = DeformResult(mode=mode, **raw)
    if check and result.cancelled:
        raise CancelledError(failure, result)
    if check and failure:
        raise ConvergenceError(failure, result)
    return result


def project(
    rest_vertices: Any,
    shape_vertices: Any,
    faces: Any,
    pins: Any = None,
    targets: Any = None,
    pin_weights: Any = None,
    weight: float = 1.0,
    mode: str = "amap",
    dim: str | int = "auto",
    alpha_inv: float | None = None,
    max_iters: int = 200,
    tolerance: float = 1e-10,
    system: str = "auto",
    progress: ProgressCallback | None = None,
    check: bool = True,
) -> DeformResult:
    """The piecewise-Möbius deformation of the rest shape nearest to another shape.

    Projection (paper section 9): takes a shape made by any means (sculpting, a pose, a scan
    registered to the mesh) and returns the AMAP (or exact MC, or planar IAP) deformation of
    the rest shape closest to it. The solve starts from `shape_vertices`, and every vertex is a
    soft pin of weight `weight` towards its position there, except the vertices in `pins`. A
    Möbius image of the rest shape is its own projection.

    Args:
        rest_vertices: (n, 3) float array of the rest shape.
        shape_vertices: (n, 3) float array of the shape to project (same vertices, same
            faces).
        faces: as for `deform`.
        pins: (k,) integer array-like of vertices pinned on top (None: none).
        targets: (k, 3) targets of the pins; None pins them where `shape_vertices` has them.
        pin_weights: (k,) weights of the pins as for `deform` (None: all hard).
        weight: the pull of every other vertex towards the shape, a finite number > 0; larger
            stays closer to the shape, smaller is smoother.
        mode, dim, max_iters, tolerance, system, progress, check: as for `deform`.
        alpha_inv: inversion-control weight >= 0; None picks 0 (so a Möbius image projects
            onto itself).

    Returns:
        DeformResult; `max_soft_pin_error` and `rms_soft_pin_error` say how far the result is
        from the shape (and the soft pins from their targets).

    Raises:
        InvalidMeshError: a bad mesh, or shape_vertices of another size or not finite.
        InvalidPinsError, InvalidArgumentError: bad pins, weights or options.
        UnsupportedError, ConvergenceError, CancelledError: as for `deform`.
    """
    rest, shape = as_pose_pair(rest_vertices, shape_vertices, "rest_vertices", "shape_vertices")
    indices, offsets = as_faces(faces)
    if pins is None:
        if targets is not None:
            raise InvalidPinsError("targets were given without pins")
        pins = np.zeros(0, dtype=np.int64)
    pin_array, target_array = _pins_with_targets(pins, targets, shape)
    weight_array = as_pin_weights(pin_weights, pin_array)
    pull = as_real(weight, "weight", strict=True)
    options = as_solve_options(mode, dim, alpha_inv, max_iters, tolerance, system)
    callback = as_progress(progress)
    checked = as_bool(check, "check")

    mesh = _native.Mesh(rest, indices, offsets)
    raw = _native.project(
        mesh,
        shape,
        pin_array,
        target_array,
        weight_array,
        pull,
        options.mode,
        options.dimension,
        options.alpha_inv,
        options.max_iters,
        options.tolerance,
        callback,
        options.system,
    )
    return _checked(raw, options.mode, checked)


def _pins_with_targets(
    pins: Any, targets: Any, positions: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pins and targets as `as_pins` returns them; targets None pins them at `positions`."""
    if targets is not None:
        return as_pins(pins, targets)
    # The indices must be usable before the library checks them.
    pin_array = as_pin_indices(pins)
    check_pins_in_range(pin_array, positions.shape[0])
    return pin_array, np.ascontiguousarray(positions[pin_array])


class Deformer:
    """A deformation kept between solves, for interactive dragging of pins.

    Holds the mesh, the roles of its vertices, the assembled systems with their analysed
    sparsity and the last iterate. Each `solve` with new targets warm-starts from the last
    solution; a budget (iterations or seconds) returns the best iterate so far and the next
    call continues. A solve that converges equals a cold `deform` with the same targets, to
    the tolerances (`cold=True`: bit for bit; the exact stages end at the constrained
    minimiser, the same from any start, except where that end phase gives up (large random
    pulls), and there their path's end moves with the start (up to 1e-5 of the size on woody
    IAP before its phase converged); system "ed" on polygon meshes ends its AMAP stage up to
    1e-2 of the size away with the drag's path). The
    pinned vertices and their weights are fixed for the object's life; only the targets
    change. An object is safe to share between threads (its calls run one at a time) and
    releases the GIL while it solves.

    Args:
        vertices, faces, pins, pin_weights, mode, dim, alpha_inv, max_iters, tolerance,
        system, region_rings, region, end_at_minimiser: as for `deform`; max_iters is the
            limit of a solve without an iteration budget.
        targets: (k, 3) first targets, one per pin; None: the pins' rest positions.

    Raises:
        What `deform` raises for bad input (InvalidMeshError, InvalidPinsError,
        InvalidArgumentError, UnsupportedError); also InvalidPinsError when a vertex is
        pinned twice with different targets.
    """

    def __init__(
        self,
        vertices: Any,
        faces: Any,
        pins: Any,
        targets: Any = None,
        pin_weights: Any = None,
        mode: str = "amap",
        dim: str | int = "auto",
        alpha_inv: float | None = None,
        max_iters: int = 200,
        tolerance: float = 1e-10,
        system: str = "auto",
        region_rings: int | None = None,
        region: Any = None,
        end_at_minimiser: bool = True,
    ) -> None:
        positions = as_finite_positions(vertices, "vertices")
        indices, offsets = as_faces(faces)
        pin_array, target_array = _pins_with_targets(pins, targets, positions)
        weight_array = as_pin_weights(pin_weights, pin_array)
        options = as_solve_options(mode, dim, alpha_inv, max_iters, tolerance, system)
        rings, region_array = as_region_options(region_rings, region)
        self._mode = options.mode
        self._pins = pin_array
        self._check_duplicates(target_array)
        self._mesh = _native.Mesh(positions, indices, offsets)
        self._native = _native.Deformer(
            self._mesh,
            pin_array,
            target_array,
            weight_array,
            options.mode,
            options.dimension,
            options.alpha_inv,
            options.max_iters,
            options.tolerance,
            options.system,
            rings,
            region_array,
            as_bool(end_at_minimiser, "end_at_minimiser"),
        )
        self._no_targets = np.zeros((0, 3), dtype=np.float64)

    def _check_duplicates(self, targets: np.ndarray) -> None:
        """A vertex pinned twice must get the same target both times."""
        if self._pins.size < 2:
            return
        order = np.argsort(self._pins, kind="stable")
        same = self._pins[order[1:]] == self._pins[order[:-1]]
        differ = same & np.any(targets[order[1:]] != targets[order[:-1]], axis=1)
        if differ.any():
            at = int(np.flatnonzero(differ)[0])
            first, second = sorted((int(order[at]), int(order[at + 1])))
            raise InvalidPinsError(
                f"pins {first} and {second} both pin vertex {int(self._pins[first])} but get "
                "different targets"
            )

    def _targets(self, targets: Any) -> np.ndarray:
        array = as_pin_targets(targets, self._pins)
        self._check_duplicates(array)
        return array

    def solve(
        self,
        targets: Any = None,
        max_iters: int | None = None,
        max_seconds: float | None = None,
        exact: bool = True,
        chord: bool = False,
        progress: ProgressCallback | None = None,
        check: bool = False,
        ends_allowance: bool = False,
        cold: bool = False,
        release_first: bool = False,
        preview: str = "auto",
    ) -> DeformResult:
        """Moves the pins to new targets and solves from the last iterate, within a budget.

        Args:
            targets: (k, 3) float array-like, one target per pin in the order given to the
                constructor; None continues with the current targets (e.g. after a budget
                ran out).
            max_iters: at most this many iterations (>= 1); None: the constructor's limit.
            max_seconds: stop after the iteration that passes this many seconds (> 0); None:
                no time limit.
            exact: run the exact stage of mode "mc" or "iap"; False previews with AMAP (for
                drags; the exact stage is left for the release). Ignored by "amap" in ED
                and the plane; 3D corner-variable solves have no separate AMAP stage, and
                False only keeps them at the path's end (no end phase to the constrained
                minimiser of "mc", or of "amap" where the moving faces are triangles).
            chord: reuse the last factorisation while its steps stay good (much cheaper
                updates for small moves of the targets); where a factorisation takes under
                0.1 s, constrained previews (polygon meshes) also keep their energy weight
                from call to call, so they settle on the constraints as the drag goes (each
                update then refactorises); a call without chord restarts the weight.
            progress: called after every iteration as for `deform`; False cancels.
            check: raise ConvergenceError (or CancelledError) unless the solve converged;
                False (the default: budgets are the point) returns the result.
            ends_allowance: max_iters are the last iterations the caller allows (a solve
                run in slices, reaching its cap): running out of them is a final answer
                whose error names the worst element, as a call without a budget does.
            cold: start from where `deform` starts with these targets, the solver rebuilt
                (a setup's cost): the solve then ends where `deform` ends, bit for bit;
                a warm start ends there only to the tolerances (the exact stages' end point
                moves with the start, by up to 1e-5 of the size on some meshes).
            release_first: free the AMAP stage's factorisation once it converged, before
                the exact stage factorises (lower peak memory; `deform` does it). This
                call's result does not change; a later call factorises the AMAP stage
                afresh instead of reusing it (chord steps), ending there to the tolerances.
            preview: what chord-step solves of a 3D polygon mesh solve. "full": the mode's
                problem (its first stage), so every polygon stays one Möbius map during the
                drag. "relaxed": AMAP over the edges and face diagonals without the polygons'
                constraints (nearly the shape of a drag on the triangulated mesh), at about a
                triangle mesh's cost (beast's median update: 32 ms against 321); the next call
                without chord steps solves the mode's problem from where a cold solve starts,
                so it ends where `deform` ends. "auto": relaxed on meshes of at least 8000
                moving faces with four or more corners, else full (`relaxes_previews` says
                which). Planar and triangle meshes ignore it. With `release_first` the release
                also frees the previews' factorisation.

        Returns:
            DeformResult; `budget_exhausted` says a budget stopped it before convergence,
            `relaxed_preview` that the vertices are a relaxed preview's.

        Raises:
            InvalidPinsError: targets of the wrong shape, a non-finite target (the message
                names the pin and vertex), a vertex pinned twice given two targets, or (2D)
                a target off the mesh plane. The object stays usable.
            InvalidArgumentError: a budget out of range.
            ConvergenceError, CancelledError: check=True and the solve did not converge.
        """
        moved = self._no_targets if targets is None else self._targets(targets)
        iterations = -1 if max_iters is None else as_int(max_iters, "max_iters")
        seconds = -1.0 if max_seconds is None else as_real(max_seconds, "max_seconds", strict=True)
        exact_stage = as_bool(exact, "exact")
        chord_steps = as_bool(chord, "chord")
        checked = as_bool(check, "check")
        final = as_bool(ends_allowance, "ends_allowance")
        restart = as_bool(cold, "cold")
        release = as_bool(release_first, "release_first")
        problem = as_preview(preview)
        callback = as_progress(progress)
        raw = self._native.solve(
            moved,
            targets is not None,
            iterations,
            seconds,
            exact_stage,
            chord_steps,
            callback,
            final,
            restart,
            release,
            problem,
        )
        return _checked(raw, self._mode, checked)

    def relaxes_previews(self, preview: str = "auto") -> bool:
        """Whether `solve(chord=True, preview=preview)` solves the relaxed problem: a 3D
        polygon mesh with preview "relaxed", or "auto" and at least 8000 moving faces of four or
        more corners (faces outside a region solve do not count).

        Raises:
            InvalidArgumentError: a preview other than "auto", "full" or "relaxed".
        """
        return bool(self._native.relaxes_previews(as_preview(preview)))

    @property
    def mode(self) -> str:
        """ "amap", "mc" or "iap"."""
        return self._mode

    @property
    def pins(self) -> np.ndarray:
        """(k,) int64 pinned vertices, in the order given to the constructor."""
        return self._pins.copy()

    @property
    def targets(self) -> np.ndarray:
        """(k, 3) float64 current targets, one per pin in the order given."""
        vertices, targets, _ = self._native.pins
        slot = {int(v): p for p, v in enumerate(vertices)}
        return targets[[slot[int(v)] for v in self._pins]]

    @property
    def num_vertices(self) -> int:
        return self._mesh.num_vertices

    def __repr__(self) -> str:
        return (
            f"<moebius.Deformer of {self._mesh.num_vertices} vertices, {self._pins.size} pins, "
            f"mode={self._mode!r}>"
        )


@dataclasses.dataclass(repr=False)
class InterpolationResult:
    """One pose of `Interpolator.at` or `interpolate`.

    Attributes:
        vertices: (n, 3) float64 positions at t (unreferenced vertices blend linearly).
        t: the interpolation parameter (0: from_vertices, 1: to_vertices).
        converged: the reconstruction met its constraints to the tolerance.
        iterations: Gauss-Newton iterations of the reconstruction.
        seconds: wall time of the reconstruction (the extraction is not included).
        energy: prescription energy of the result (normalised units).
        max_constraint_error: largest relative constraint residual.
        cancelled: the progress callback stopped the solve.
        dimension: "2d" (complex plane) or "3d" (quaternions).
        mc: exact metric-conformal interpolation.
    """

    vertices: np.ndarray
    t: float
    converged: bool
    iterations: int
    seconds: float
    energy: float
    max_constraint_error: float
    cancelled: bool = False
    dimension: str = "auto"
    mc: bool = False

    @property
    def report(self) -> dict:
        """The solve summary with the keys of the CLI's interpolate REPORT.json."""
        return {
            "t": self.t,
            "iterations": self.iterations,
            "seconds": self.seconds,
            "converged": self.converged,
            "cancelled": self.cancelled,
            "energy": self.energy,
            "max_constraint_error": self.max_constraint_error,
            "mc": self.mc,
            "dimension": self.dimension,
        }

    def __repr__(self) -> str:
        return (
            f"InterpolationResult(t={self.t:g}, converged={self.converged}, "
            f"cancelled={self.cancelled}, iterations={self.iterations}, "
            f"max_constraint_error={self.max_constraint_error:.3g}, "
            f"dimension={self.dimension!r}, mc={self.mc}, vertices=<{self.vertices.shape[0]} x 3>)"
        )


class Interpolator:
    """Interpolation and extrapolation between two poses of one mesh (paper section 7).

    The Möbius errors taking the first pose to the second are extracted once, here; every
    `at(t)` then costs one reconstruction solve, so many t share one extraction. An object is
    safe to share between threads (calls on it run one at a time) and releases the GIL while
    it solves.

    Args:
        from_vertices: (n, 3) float array of the pose at t = 0.
        to_vertices: (n, 3) float array of the pose at t = 1 (same vertices, same faces).
        faces: as for `deform`.
        mc: exact metric-conformal interpolation: the length cross-ratio of every interior
            edge blends geometrically and exactly, lcr_t / lcr_0 = (lcr_1 / lcr_0) ** t.
        dim: "auto" (planar when both poses lie in the plane of the first), "2d"/2 or "3d"/3.
        max_iters: iteration limit of each solve (>= 1).
        tolerance: relative constraint tolerance (> 0).

    Raises:
        InvalidMeshError: a pose is not an (n, 3) array of finite floats, the poses differ in
            size, or the mesh is unusable.
        IncompatibleMeshesError: the poses are not related by a piecewise Möbius map (a
            polygon face whose cross-ratios differ, a collapsed face, ...); the message names
            the face, edge or vertex. It is an InvalidMeshError.
        InvalidArgumentError: an option out of its range.
    """

    def __init__(
        self,
        from_vertices: Any,
        to_vertices: Any,
        faces: Any,
        mc: bool = False,
        dim: str | int = "auto",
        max_iters: int = 200,
        tolerance: float = 1e-10,
    ) -> None:
        source, target = as_pose_pair(from_vertices, to_vertices, "from_vertices", "to_vertices")
        indices, offsets = as_faces(faces)
        self._mc = as_bool(mc, "mc")
        dimension = as_dim(dim)
        iterations = as_int(max_iters, "max_iters")
        self._tolerance = as_real(tolerance, "tolerance", strict=True)
        self._mesh = _native.Mesh(source, indices, offsets)
        self._native = _native.Interpolator(
            self._mesh, target, self._mc, dimension, iterations, self._tolerance
        )

    def at(
        self, t: float, progress: ProgressCallback | None = None, check: bool = True
    ) -> InterpolationResult:
        """The pose at t: 0 gives from_vertices, 1 to_vertices, t < 0 or t > 1 extrapolate.

        Args:
            t: a finite number.
            progress: called after every iteration of the solve with a dict as for `deform`;
                returning False (any false value but None) cancels, an exception it raises
                cancels and propagates.
            check: raise on a failed or cancelled solve; False returns the result instead.

        Raises:
            InvalidArgumentError: t is not a finite number.
            ConvergenceError: not converged (check=True); the result is in `.result`.
            CancelledError: the callback cancelled (check=True); the result is in `.result`.
        """
        time = as_time(t)
        callback = as_progress(progress)
        checked = as_bool(check, "check")
        raw = self._native.at(time, callback)
        return _checked_interpolation(raw, self.dimension, self._mc, checked)

    def __call__(self, t: float) -> np.ndarray:
        """The (n, 3) float64 positions at t (`at(t).vertices`)."""
        return self.at(t).vertices

    @property
    def dimension(self) -> str:
        """ "2d" (complex-plane interpolation) or "3d" (quaternionic)."""
        return self._native.dimension

    @property
    def mc(self) -> bool:
        """True for exact metric-conformal interpolation."""
        return self._mc

    @property
    def interior_edges(self) -> np.ndarray:
        """(#I, 2) int64 (i, k) vertex pairs of the interior edges: the order of the errors."""
        return self._mesh.interior_edges

    @property
    def error_modulus(self) -> np.ndarray:
        """(#I,) modulus |Gamma| of the Möbius error per interior edge (log: the MC error)."""
        return self._native.error_modulus

    @property
    def error_angle(self) -> np.ndarray:
        """(#I,) angle arg(Gamma) in [0, pi] per interior edge (intersection-angle change)."""
        return self._native.error_angle

    @property
    def extraction_seconds(self) -> float:
        """Wall time of the extraction."""
        return self._native.extraction_seconds

    @property
    def extraction_iterations(self) -> int:
        """Iterations of the extraction (0 in 2D, where it is closed-form)."""
        return self._native.extraction_iterations

    def __repr__(self) -> str:
        return (
            f"<moebius.Interpolator of {self._mesh.num_vertices} vertices, "
            f"{self.dimension}, mc={self._mc}>"
        )


def _checked_interpolation(raw: dict, dimension: str, mc: bool, check: bool) -> InterpolationResult:
    """The pose of a native reconstruction, or (check=True) the error of a failed one."""
    # Worded natively, as the command-line tool's exit-3 message is.
    failure = raw.pop("failure")
    result = InterpolationResult(dimension=dimension, mc=mc, **raw)
    if check and result.cancelled:
        raise CancelledError(failure, result)
    if check and failure:
        raise ConvergenceError(failure, result)
    return result


def interpolate(
    from_vertices: Any,
    to_vertices: Any,
    faces: Any,
    t: Any,
    mc: bool = False,
    dim: str | int = "auto",
    max_iters: int = 200,
    tolerance: float = 1e-10,
    check: bool = True,
    progress: ProgressCallback | None = None,
) -> InterpolationResult | list[InterpolationResult]:
    """The pose at t between two poses of one mesh, with bounded conformal error.

    Args:
        from_vertices, to_vertices, faces, mc, dim, max_iters, tolerance: as for
            `Interpolator`.
        t: a finite number (t < 0 and t > 1 extrapolate), or a sequence of them: the
            extraction is then done once for all.
        check: raise on a failed solve; False returns the result(s) instead.
        progress: as for `Interpolator.at`, called for every solve.

    Returns:
        An InterpolationResult for a number t, a list of them (in the order of t) for a
        sequence.

    Raises:
        What `Interpolator` and `Interpolator.at` raise.
    """
    times, scalar = as_times(t)
    callback = as_progress(progress)
    checked = as_bool(check, "check")
    interpolator = Interpolator(
        from_vertices, to_vertices, faces, mc=mc, dim=dim, max_iters=max_iters, tolerance=tolerance
    )
    results = [interpolator.at(time, progress=callback, check=checked) for time in times]
    return results[0] if scalar else results


def _summary(values: np.ndarray, empty: float) -> tuple[float, float]:
    if values.size == 0:
        return empty, empty
    return float(np.max(values)), float(np.mean(values))


def measure(rest_vertices: Any, deformed_vertices: Any, faces: Any) -> dict:
    """Discrete conformal measures of a deformation (all invariant to a global similarity).

    Args:
        rest_vertices: (n, 3) float array of the rest shape.
        deformed_vertices: (n, 3) float array of the deformed shape.
        faces: as for `deform`.

    Returns:
        dict of
        quasiconformal: (#F,) ratio of singular values of each face's affine map (1 = similar);
        mc_error: (#I,) |lcr_w / lcr_z - 1| per interior edge;
        iap_error: (#I,) change of the circumcircle intersection angle per interior edge;
        concyclicity: (#F,) of the deformed faces (0 = circular; 0 for triangles);
        polygon_cross_ratio: (#F,) largest change of a face cross-ratio (0 for triangles);
        interior_edges: (#I, 2) int64 (i, k) vertex pairs, the order of mc_error and iap_error;
        flipped_faces: faces whose orientation reversed (planar shapes only, else None);
        and the floats quasiconformal_max, quasiconformal_mean, mc_max, mc_mean, iap_max,
        iap_mean, concyclicity_max, polygon_cross_ratio_max.
    """
    rest, deformed = as_pose_pair(
        rest_vertices, deformed_vertices, "rest_vertices", "deformed_vertices"
    )
    indices, offsets = as_faces(faces)
    mesh = _native.Mesh(rest, indices, offsets)
    measures = _native.measure(mesh, deformed)
    measures["interior_edges"] = mesh.interior_edges
    measures["quasiconformal_max"], measures["quasiconformal_mean"] = _summary(
        measures["quasiconformal"], 1.0
    )
    measures["mc_max"], measures["mc_mean"] = _summary(measures["mc_error"], 0.0)
    measures["iap_max"], measures["iap_mean"] = _summary(measures["iap_error"], 0.0)
    measures["concyclicity_max"] = _summary(measures["concyclicity"], 0.0)[0]
    measures["polygon_cross_ratio_max"] = _summary(measures["polygon_cross_ratio"], 0.0)[0]
    return measures


def is_planar(vertices: Any, faces: Any) -> bool:
    """True when every referenced vertex of the mesh lies in one plane (what dim="auto" uses).

    Args:
        vertices: (n, 3) float array.
        faces: as for `deform`.
    """
    return Mesh(vertices, faces).is_planar()


def max_pin_error(vertices: Any, pins: Any, targets: Any) -> float:
    """Largest distance between a pinned vertex and its target.

    Args:
        vertices: (n, 3) float array.
        pins: (k,) integer array-like of vertex indices.
        targets: (k, 3) float array-like.
    """
    positions = as_finite_positions(vertices, "vertices")
    pin_array, target_array = as_pins(pins, targets)
    check_pins_in_range(pin_array, positions.shape[0])
    return float(_native.max_pin_error(positions, pin_array, target_array))


class ObjData(NamedTuple):
    """Contents of an OBJ file, unpackable as (vertices, faces, texcoords, face_texcoords)."""

    vertices: np.ndarray
    """(n, 3) float64 positions in file order."""
    faces: np.ndarray | list[np.ndarray]
    """(m, k) int64 array when every face has k vertices, else a list of int64 arrays."""
    texcoords: np.ndarray
    """(t, 2) float64 texture coordinates (t may be 0)."""
    face_texcoords: np.ndarray | list[np.ndarray] | None
    """Texture-coordinate indices laid out like `faces`, or None when the file has none."""


def _obj_data(raw: dict) -> ObjData:
    face_texcoords = raw["face_texcoords"]
    return ObjData(
        vertices=raw["positions"],
        faces=faces_from_flat(*raw["faces"]),
        texcoords=raw["texcoords"],
        face_texcoords=None if face_texcoords is None else faces_from_flat(*face_texcoords),
    )


def read_obj(path: str | os.PathLike) -> ObjData:
    """Reads a Wavefront OBJ file (v, vt, f; normals and groups are ignored).

    Raises:
        ParseError: "FILE:LINE: what is wrong".
    """
    return _obj_data(_native.read_obj(as_path(path)))


def parse_obj(text: str, name: str = "<string>") -> ObjData:
    """Parses OBJ text; `name` stands for the file in error messages."""
    return _obj_data(_native.parse_obj(as_text(text, "text"), as_text(name, "name")))


def write_obj(
    path: str | os.PathLike,
    vertices: Any,
    faces: Any,
    texcoords: Any = None,
    face_texcoords: Any = None,
) -> None:
    """Writes an OBJ file (atomically: a failure leaves no partial file).

    Args:
        path: output file.
        vertices: (n, 3) float array.
        faces: as for `deform`.
        texcoords: (t, 2) float array or None.
        face_texcoords: texture-coordinate indices laid out like `faces`, or None.

    Raises:
        InvalidMeshError: bad faces (an index outside the vertices) or face_texcoords (another
            layout than faces, an index outside texcoords); a non-finite vertex.
        InvalidArgumentError: a bad path or texcoords (not (t, 2) finite floats).
        MoebiusError: the file cannot be written (the message names it).
    """
    file_path = as_path(path)
    positions = as_finite_positions(vertices, "vertices")
    indices, offsets = as_faces(faces)
    check_face_indices(indices, offsets, positions.shape[0])
    if texcoords is None and face_texcoords is not None:
        raise InvalidArgumentError("texcoords is None but face_texcoords is given: give both")
    if face_texcoords is None and texcoords is not None:
        raise InvalidArgumentError("face_texcoords is None but texcoords is given: give both")
    if texcoords is None:
        uv = np.zeros((0, 2))
        uv_indices, uv_offsets = np.zeros(0, dtype=np.int64), np.zeros(1, dtype=np.int64)
    else:
        uv = as_texcoords(texcoords)
        uv_indices, uv_offsets = as_faces(face_texcoords, "face_texcoords")
        if not np.array_equal(uv_offsets, offsets):
            raise InvalidMeshError(
                "face_texcoords must have the same layout as faces (one texture coordinate "
                "index a face corner)"
            )
        check_face_indices(
            uv_indices,
            uv_offsets,
            uv.shape[0],
            "face_texcoords",
            "texture coordinate",
            "texcoords has {count} rows",
        )
    _native.write_obj(file_path, positions, indices, offsets, uv, uv_indices, uv_offsets)


class PinData(tuple):
    """Pins read from a pin file: unpacks as (pins, targets), like before weights existed.

    Attributes:
        pins: (k,) int64 vertex indices.
        targets: (k, 3) float64 target positions.
        weights: (k,) float64 weight of every pin, infinity for a hard pin (pass it to
            `deform` as pin_weights).
    """

    def __new__(cls, pins: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> PinData:
        self = super().__new__(cls, (pins, targets))
        self.weights = weights
        return self

    def __getnewargs__(self) -> tuple:
        return (self[0], self[1], self.weights)

    @property
    def pins(self) -> np.ndarray:
        """(k,) int64 vertex indices."""
        return self[0]

    @property
    def targets(self) -> np.ndarray:
        """(k, 3) float64 target positions."""
        return self[1]

    @property
    def hard(self) -> np.ndarray:
        """(k,) bool: the pin is hard (its weight is infinite)."""
        return np.isinf(self.weights)

    def __repr__(self) -> str:
        soft = int(np.count_nonzero(~self.hard))
        return f"<moebius.PinData of {len(self[0])} pins, {soft} soft>"


def read_pins(path: str | os.PathLike) -> PinData:
    """Reads a pin file (`index x y z [weight]` a line, `#` comments).

    The weight column is optional: a positive number makes the pin soft, `hard` or no weight
    makes it hard.

    Returns:
        PinData: unpacks as ((k,) int64 vertex indices, (k, 3) float64 targets); `.weights`
        holds the (k,) float64 weights, infinity for a hard pin.

    Raises:
        ParseError: "FILE:LINE: what is wrong".
    """
    return PinData(*_native.read_pins(as_path(path)))


def parse_pins(text: str, name: str = "<string>") -> PinData:
    """Parses pin-file text as `read_pins` reads a file; `name` stands for the file in errors."""
    return PinData(*_native.parse_pins(as_text(text, "text"), as_text(name, "name")))


def validate_pins(
    vertices: Any, faces: Any, pins: Any, targets: Any, pin_weights: Any = None
) -> PinData:
    """Checks pins against a mesh as `deform` does, without solving.

    Returns:
        PinData of the (k',) int64 pins and (k', 3) float64 targets with exact duplicates
        merged (unpacks as (pins, targets)); `.weights` their weights.

    Raises:
        InvalidPinsError: a pin is out of range, unreferenced, not finite, pinned twice or
            has a weight that is not positive.
    """
    mesh = Mesh(vertices, faces)
    pin_array, target_array = as_pins(pins, targets)
    weight_array = as_pin_weights(pin_weights, pin_array)
    return PinData(*_native.validate_pins(mesh._native, pin_array, target_array, weight_array))


__all__ = [
    "DeformResult",
    "InterpolationResult",
    "Interpolator",
    "Mesh",
    "ObjData",
    "PinData",
    "deform",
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
