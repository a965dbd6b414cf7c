"""Generated meshes for tests, benchmarks and demos.

Every function returns (vertices, faces): an (n, 3) float64 array and an (m, k) int64 array
(k = 3 for triangles, 4 for quads). Planar meshes lie in z = 0, counter-clockwise seen from +z.
"""

from __future__ import annotations

import numpy as np

from . import _native
from ._validate import as_int, as_real, faces_from_flat

__all__ = [
    "circular_quad_band",
    "disc",
    "quad_grid",
    "random_delaunay",
    "triangle_grid",
    "uv_sphere",
]

_MAX_CELLS = 2**31 - 1


def _mesh(raw: tuple[np.ndarray, np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    positions, indices, offsets = raw
    return positions, faces_from_flat(indices, offsets)


def triangle_grid(
    nx: int, ny: int, width: float = 1.0, height: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated rectangle [0, width] x [0, height] with nx by ny cells.

    Returns:
        ((nx + 1) (ny + 1), 3) float64 vertices and (2 nx ny, 3) int64 faces.
    """
    return _mesh(
        _native.triangle_grid(
            as_int(nx, "nx", maximum=_MAX_CELLS),
            as_int(ny, "ny", maximum=_MAX_CELLS),
            as_real(width, "width", strict=True),
            as_real(height, "height", strict=True),
        )
    )


def quad_grid(
    nx: int, ny: int, width: float = 1.0, height: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Quad grid [0, width] x [0, height] with nx by ny cells.

    Returns:
        ((nx + 1) (ny + 1), 3) float64 vertices and (nx ny, 4) int64 faces.
    """
    return _mesh(
        _native.quad_grid(
            as_int(nx, "nx", maximum=_MAX_CELLS),
            as_int(ny, "ny", maximum=_MAX_CELLS),
            as_real(width, "width", strict=True),
            as_real(height, "height", strict=True),
        )
    )


def disc(rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated unit disc from `rings` concentric rings (ring r has 6 r vertices).

    Returns:
        (n, 3) float64 vertices and (m, 3) int64 faces.
    """
    return _mesh(_native.disc(as_int(rings, "rings", maximum=_MAX_CELLS)))


def random_delaunay(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Delaunay triangulation of `count` random points in the unit square plus its corners.

    Deterministic for a seed.

    Returns:
        (count + 4, 3) float64 vertices and (m, 3) int64 faces.
    """
    return _mesh(
        _native.random_delaunay(
            as_int(count, "count", maximum=_MAX_CELLS),
            as_int(seed, "seed", minimum=0, maximum=2**64 - 1),
        )
    )


def uv_sphere(stacks: int, slices: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed triangulated UV sphere of radius 1 with `stacks` (>= 2) by `slices` (>= 3) cells.

    Returns:
        (n, 3) float64 vertices and (m, 3) int64 faces.
    """
    return _mesh(
        _native.uv_sphere(
            as_int(stacks, "stacks", minimum=2, maximum=_MAX_CELLS),
            as_int(slices, "slices", minimum=3, maximum=_MAX_CELLS),
        )
    )


def circular_quad_band(rings: int, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """Open band of a surface of revolution whose quads are all concyclic (rings >= 2,
    segments >= 3).

    Returns:
        (n, 3) float64 vertices and ((rings) (segments), 4) int64 faces.
    """
    return _mesh(
        _native.circular_quad_band(
            as_int(rings, "rings", minimum=2, maximum=_MAX_CELLS),
            as_int(segments, "segments", minimum=3, maximum=_MAX_CELLS),
        )
    )
