"""The exact stages end at the constrained minimiser (`end_at_minimiser`, issues 6 and 7).

Its KKT point is defined by equations, so the same case at another scale, or reached by a
warm start after a drag, ends at the same point to round-off; the penalty path alone ends where
round-off leaves it along a flat mode of the energy.
"""

from __future__ import annotations

import moebius
import numpy as np
import pytest


def _size(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max())


def _disc_pull():
    """A disc held at one side, a handle on the other turned and lifted: no Möbius map fits."""
    vertices, faces = moebius.generate.disc(12)
    left = np.argsort(vertices[:, 0])[:4]
    right = np.argsort(-vertices[:, 0])[:4]
    targets = vertices[np.concatenate([left, right])].copy()
    angle = np.radians(20.0)
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    centre = targets[4:, :2].mean(axis=0)
    targets[4:, :2] = (targets[4:, :2] - centre) @ rotation.T + centre + [0.0, 0.2]
    return vertices, faces, np.concatenate([left, right]), targets


def _sphere_pull():
    vertices, faces = moebius.generate.uv_sphere(10, 16)
    count = len(vertices)
    pins = np.array([0, count // 3, count // 2, count - 1])
    targets = vertices[pins].copy()
    targets[-1] += [0.3, 0.1, 0.4]
    return vertices, faces, pins, targets


SCENES = {"2d": _disc_pull, "3d": _sphere_pull}


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_copies_at_any_scale_end_at_one_minimiser(dim):
    vertices, faces, pins, targets = SCENES[dim]()
    base = moebius.deform(vertices, faces, pins, targets, mode="mc")
    assert any(h["kkt"] for h in base.history)
    assert not any(h["kkt_abandoned"] for h in base.history)
    size = _size(base.vertices)
    for scale in (1e-6, 1e6):
        scaled = moebius.deform(vertices * scale, faces, pins, targets * scale, mode="mc")
        assert _distance(scaled.vertices / scale, base.vertices) < 1e-12 * size
    path = moebius.deform(vertices, faces, pins, targets, mode="mc", end_at_minimiser=False)
    assert not any(h["kkt"] for h in path.history)
    # Both meet the constraints; the minimiser has the lower energy, up to what the path's
    # constraint error (1e-12 where the minimiser's is 1e-15) lets it gain to first order.
    assert path.max_constraint_error < 1e-10 and base.max_constraint_error < 1e-10
    assert base.energy <= path.energy * (1.0 + 1e-9)


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_a_release_after_a_drag_ends_where_a_cold_solve_ends(dim):
    vertices, faces, pins, targets = SCENES[dim]()
    deformer = moebius.Deformer(vertices, faces, pins, mode="mc")
    start = vertices[pins]
    for step in range(1, 9):
        deformer.solve(start + (targets - start) * step / 8, max_iters=1, exact=False, chord=True)
    released = deformer.solve(targets, check=True)
    cold = moebius.deform(vertices, faces, pins, targets, mode="mc")
    # The penalty path's end moves with the start by up to 1e-5 of the size; the KKT point not.
    assert _distance(released.vertices, cold.vertices) < 1e-11 * _size(cold.vertices)


def _band_pull(rings: int, segments: int):
    """A circular quad band, two corners held and the opposite two moved by 15 % of its size."""
    vertices, faces = moebius.generate.circular_quad_band(rings, segments)
    low, high = vertices.min(axis=0), vertices.max(axis=0)
    chosen: list[int] = []
    for at in (low, [high[0], low[1], low[2]], high, [low[0], high[1], high[2]]):
        distance = np.linalg.norm(vertices - np.asarray(at), axis=1)
        distance[chosen] = np.inf
        chosen.append(int(np.argmin(distance)))
    pins = np.array(chosen)
    targets = vertices[pins].copy()
    targets[2:] += 0.15 * _size(vertices) * np.array([0.6, 0.8, 0.0])
    return vertices, faces, pins, targets


def test_an_end_phase_whose_steps_stall_at_round_off_keeps_its_point():
    # Its steps fall quadratically from 2e-2 to 3e-11, 1.5e-9 of the first, and stall there:
    # counted as a wander, that threw the minimiser away for the path's end.
    vertices, faces, pins, targets = _band_pull(20, 80)
    result = moebius.deform(vertices, faces, pins, targets, mode="mc", system="ed")
    assert any(h["kkt"] for h in result.history)
    assert not any(h["kkt_abandoned"] for h in result.history)
    assert result.history[-1]["kkt"]
    assert result.max_constraint_error < 1e-12


def test_cv_amap_ends_at_its_minimiser_where_only_triangles_move():
    vertices, faces, pins, targets = _sphere_pull()
    minimiser = moebius.deform(vertices, faces, pins, targets, mode="amap", system="cv")
    assert minimiser.history[-1]["kkt"]
    assert not any(h["kkt_abandoned"] for h in minimiser.history)
    path = moebius.deform(
        vertices, faces, pins, targets, mode="amap", system="cv", end_at_minimiser=False
    )
    assert not any(h["kkt"] for h in path.history)
    assert minimiser.energy < path.energy
    # Circular quads: its curved matrices do not factorise, the path's end is the result.
    vertices, faces, pins, targets = _band_pull(6, 16)
    band = moebius.deform(vertices, faces, pins, targets, mode="amap", system="cv")
    assert band.converged
    assert not any(h["kkt"] for h in band.history)
