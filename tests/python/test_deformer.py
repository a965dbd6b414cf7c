"""Tests of `moebius.Deformer`: scripted drags, budgets, typed errors, threads and the GIL."""

from __future__ import annotations

import gc
import math
import re
import sys
import threading
import time

import moebius
import numpy as np
import pytest


def _size(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def _distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b, axis=1).max())


def _planar():
    vertices, faces = moebius.generate.disc(6)
    count = len(vertices)
    return vertices, faces, np.array([0, count - 10, count - 1]), np.array([0.35, 0.25, 0.0])


def _space():
    vertices, faces = moebius.generate.uv_sphere(10, 16)
    count = len(vertices)
    return vertices, faces, np.array([0, count // 2, count - 1]), np.array([0.3, 0.1, 0.4])


SCENES = {"2d": _planar, "3d": _space}


def _drag(vertices, pins, move, step, steps):
    """Targets of step `step` of a drag of the last pin, the others held at rest."""
    targets = vertices[pins].copy()
    targets[-1] += move * (step / steps)
    return targets


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_release_first_keeps_the_result_and_later_solves_end_at_the_cold_one(dim):
    vertices, faces, pins, move = SCENES[dim]()
    kept = moebius.Deformer(vertices, faces, pins, mode="mc")
    released = moebius.Deformer(vertices, faces, pins, mode="mc")
    first = _drag(vertices, pins, move, 1, 2)
    a = kept.solve(first, check=True)
    b = released.solve(first, check=True, release_first=True)
    assert a.iterations == b.iterations
    assert np.array_equal(a.vertices, b.vertices)
    # The AMAP stage factorises afresh for the previews and the next release.
    for step in (2, 3):
        preview = released.solve(
            _drag(vertices, pins, move, step, 4), max_iters=2, exact=False, chord=True
        )
        assert preview.max_pin_error < 1e-12
    last = _drag(vertices, pins, move, 2, 2)
    again = released.solve(last, check=True, release_first=True)
    cold = moebius.deform(vertices, faces, pins, last, mode="mc")
    assert _distance(again.vertices, cold.vertices) < 1e-8 * _size(cold.vertices)


@pytest.mark.parametrize("mode", ["amap", "mc"])
@pytest.mark.parametrize("dim", ["2d", "3d"])
@pytest.mark.parametrize("chord", [False, True])
def test_a_scripted_drag_then_release_equals_a_cold_deform(dim, mode, chord):
    vertices, faces, pins, move = SCENES[dim]()
    deformer = moebius.Deformer(vertices, faces, pins, mode=mode)
    steps = 12
    for step in range(1, steps + 1):
        targets = _drag(vertices, pins, move, step, steps)
        preview = deformer.solve(targets, max_iters=2, exact=False, chord=chord)
        assert preview.iterations <= 2
        assert preview.dimension == dim and preview.mode == mode
        assert preview.max_pin_error < 1e-12
        assert np.isfinite(preview.vertices).all()
    released = deformer.solve(targets, check=True)
    assert released.converged and not released.budget_exhausted
    cold = moebius.deform(vertices, faces, pins, targets, mode=mode)
    assert _distance(released.vertices, cold.vertices) < 1e-8 * _size(cold.vertices)
    if mode == "mc":
        measures = moebius.measure(vertices, released.vertices, faces)
        assert measures["mc_max"] < 1e-7


def test_release_with_the_current_targets_needs_no_targets():
    vertices, faces, pins, move = _planar()
    deformer = moebius.Deformer(vertices, faces, pins, mode="mc")
    targets = _drag(vertices, pins, move, 1, 1)
    deformer.solve(targets, max_iters=1, exact=False)
    assert np.array_equal(deformer.targets, targets)
    released = deformer.solve()
    assert released.converged
    cold = moebius.deform(vertices, faces, pins, targets, mode="mc")
    assert _distance(released.vertices, cold.vertices) < 1e-8 * _size(vertices)


def test_the_first_targets_default_to_the_rest_positions():
    vertices, faces, pins, _ = _space()
    deformer = moebius.Deformer(vertices, faces, pins)
    assert np.array_equal(deformer.targets, vertices[pins])
    assert np.array_equal(deformer.pins, pins)
    result = deformer.solve()
    assert result.converged
    assert _distance(result.vertices, vertices) < 1e-9 * _size(vertices)
    assert "moebius.Deformer" in repr(deformer)


def test_an_iteration_budget_stops_and_later_calls_continue():
    vertices, faces, pins, move = _space()
    deformer = moebius.Deformer(vertices, faces, pins)
    targets = _drag(vertices, pins, move, 1, 1)
    result = deformer.solve(targets, max_iters=1)
    assert result.budget_exhausted and not result.converged and not result.cancelled
    assert result.iterations == 1
    assert np.isfinite(result.vertices).all()
    assert "budget_exhausted=True" in repr(result)
    with pytest.raises(moebius.ConvergenceError) as raised:
        deformer.solve(max_iters=1, check=True)
    assert raised.value.result.budget_exhausted
    calls = 2
    while not result.converged and calls < 100:
        result = deformer.solve(max_iters=1)
        calls += 1
    assert result.converged and not result.budget_exhausted
    assert calls > 3
    cold = moebius.deform(vertices, faces, pins, targets)
    assert _distance(result.vertices, cold.vertices) < 1e-8 * _size(cold.vertices)


@pytest.mark.parametrize(
    "scene, mode, system", [("2d", "mc", "auto"), ("2d", "iap", "auto"), ("3d", "mc", "ed"),
                            ("3d", "amap", "cv")],
)  # fmt: skip
def test_budgets_in_constrained_stages_continue_to_the_cold_result(scene, mode, system):
    vertices, faces, pins, move = SCENES[scene]()
    targets = _drag(vertices, pins, move, 1, 1)
    cold = moebius.deform(vertices, faces, pins, targets, mode=mode, system=system)
    # Budgets of 1 end the AMAP stage on its converging iteration: the next call starts the
    # exact stage (and chord steps keep judging against the last call's step). A time budget
    # every iteration passes stops each call after one iteration too.
    for budget in (1, 2, None):
        deformer = moebius.Deformer(vertices, faces, pins, mode=mode, system=system)
        limits = {"max_iters": budget} if budget else {"max_seconds": 1e-9}
        result = deformer.solve(targets, **limits)
        calls, total = 1, result.iterations
        while not result.converged and calls < 300:
            assert result.iterations <= (budget or 1) and result.budget_exhausted
            result = deformer.solve(**limits)
            calls += 1
            total += result.iterations
        assert result.converged, f"not converged after {calls} calls of {budget} iterations"
        assert calls > 3 and total == cold.iterations
        assert _distance(result.vertices, cold.vertices) < 1e-8 * _size(cold.vertices)


def test_a_time_budget_keeps_the_iteration_that_passed_it():
    vertices, faces, pins, move = _space()
    deformer = moebius.Deformer(vertices, faces, pins)
    result = deformer.solve(_drag(vertices, pins, move, 1, 1), max_seconds=1e-9)
    assert result.budget_exhausted and not result.cancelled
    assert result.iterations == 1
    assert deformer.solve(max_seconds=60.0).converged


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_chord_updates_of_a_drag_reuse_the_first_factorisation(dim):
    vertices, faces, pins, move = SCENES[dim]()
    deformer = moebius.Deformer(vertices, faces, pins)
    steps = 40
    for step in range(1, 6):
        update = deformer.solve(_drag(vertices, pins, move, step, steps), max_iters=1, chord=True)
        assert [entry["factorized"] for entry in update.history] == [step == 1]


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_chord_previews_of_polygon_meshes_settle_on_their_constraints(dim):
    # Polygon faces make the preview constrained; with cheap factorisations its energy weight
    # carries over from update to update instead of restarting at 10 (bench/RESULTS.md).
    if dim == "2d":
        vertices, faces = moebius.generate.quad_grid(12, 12)
        move = np.array([0.3, 0.15, 0.0])
    else:
        vertices, faces = moebius.generate.circular_quad_band(8, 16)
        move = np.array([0.2, 0.1, 0.3])
    count = len(vertices)
    pins = np.array([0, count // 2 + 3, count - 1])
    deformer = moebius.Deformer(vertices, faces, pins)
    assert deformer.solve().converged
    steps = 30
    for step in range(1, steps + 1):
        targets = _drag(vertices, pins, move, step, steps)
        preview = deformer.solve(targets, max_iters=1, exact=False, chord=True)
    cold = moebius.deform(vertices, faces, pins, targets)
    size = _size(cold.vertices)
    assert preview.max_constraint_error < 1e-2
    assert _distance(preview.vertices, cold.vertices) < 1e-3 * size
    released = deformer.solve(targets, check=True)
    assert _distance(released.vertices, cold.vertices) < 1e-8 * size


@pytest.mark.parametrize("mode", ["amap", "mc"])
def test_relaxed_previews_leave_the_polygons_and_the_release_is_the_cold_solve(mode):
    vertices, faces = moebius.generate.circular_quad_band(8, 16)
    count = len(vertices)
    pins = np.array([0, 3, count // 2 + 3, count - 1])
    move = np.array([0.2, 0.1, 0.3])
    deformer = moebius.Deformer(vertices, faces, pins, mode=mode)
    steps = 10
    for step in range(1, steps + 1):
        targets = _drag(vertices, pins, move, step, steps)
        preview = deformer.solve(targets, max_iters=1, exact=False, chord=True, preview="relaxed")
        assert preview.relaxed_preview and preview.max_constraint_error == 0.0
        assert np.abs(preview.vertices[pins] - targets).max() < 1e-12
        assert "relaxed_preview=True" in repr(preview)
    # The preview's quads are not one Möbius map each; the release's are, and it is deform's.
    assert moebius.measure(vertices, preview.vertices, faces)["polygon_cross_ratio_max"] > 1e-3
    released = deformer.solve(check=True)
    assert not released.relaxed_preview
    cold = moebius.deform(vertices, faces, pins, targets, mode=mode)
    assert np.array_equal(released.vertices, cold.vertices)
    assert moebius.measure(vertices, released.vertices, faces)["polygon_cross_ratio_max"] < 1e-7
    # "auto" keeps this small mesh's previews on its constraints; triangles ignore "relaxed".
    assert not deformer.relaxes_previews() and deformer.relaxes_previews("relaxed")
    assert not deformer.solve(targets, max_iters=1, chord=True).relaxed_preview
    sphere, sphere_faces = moebius.generate.uv_sphere(6, 8)
    ends = np.array([0, len(sphere) - 1])
    triangles = moebius.Deformer(sphere, sphere_faces, ends)
    assert not triangles.relaxes_previews("relaxed")
    assert not triangles.solve(max_iters=1, chord=True, preview="relaxed").relaxed_preview
    with pytest.raises(moebius.InvalidArgumentError, match="preview must be"):
        triangles.relaxes_previews("fast")


def test_auto_previews_count_the_polygons_that_move():
    vertices, faces = moebius.generate.circular_quad_band(101, 80)  # 8000 quads
    count = len(vertices)
    pins = np.array([0, 3, count // 2 + 3, count - 1])
    assert moebius.Deformer(vertices, faces, pins).relaxes_previews()
    # Three rings of the pins move: a small mesh, whose previews keep the constraints.
    local = moebius.Deformer(vertices, faces, pins, region_rings=3)
    assert not local.relaxes_previews()
    assert not local.solve(max_iters=1, chord=True).relaxed_preview


def test_deform_results_report_no_budget():
    vertices, faces, pins, move = _planar()
    result = moebius.deform(vertices, faces, pins, _drag(vertices, pins, move, 1, 1))
    assert result.budget_exhausted is False


def test_soft_pins_and_regions_match_deform():
    vertices, faces, pins, move = _planar()
    weights = [math.inf, 2.0, None]
    targets = _drag(vertices, pins, move, 1, 1)
    options = {"pin_weights": weights, "region_rings": 3}
    deformer = moebius.Deformer(vertices, faces, pins, **options)
    deformer.solve(targets, max_iters=1, chord=True)
    released = deformer.solve(targets)
    cold = moebius.deform(vertices, faces, pins, targets, **options)
    assert released.converged and cold.converged
    assert released.max_soft_pin_error > 0
    assert _distance(released.vertices, cold.vertices) < 1e-8 * _size(vertices)


def test_wrong_targets_raise_typed_errors_and_leave_it_usable():
    vertices, faces, pins, move = _planar()
    deformer = moebius.Deformer(vertices, faces, pins)
    good = _drag(vertices, pins, move, 1, 1)
    cases = [
        (good[:2], "one row per pin (3 pins), got 2"),
        (good[:, :2], "shape (3, 2)"),
        (good.ravel(), "shape (9,)"),
        ([["a", "b", "c"]] * 3, "array of floats"),
        ([[0, 0], [0, 0, 0], [1, 1, 1]], "could not be read"),
    ]
    for targets, fragment in cases:
        with pytest.raises(moebius.InvalidPinsError, match=re.escape(fragment)):
            deformer.solve(targets)
    bad = good.copy()
    bad[1, 2] = math.nan
    with pytest.raises(moebius.InvalidPinsError, match=rf"targets\[1\] .*vertex {pins[1]}"):
        deformer.solve(bad)
    bad[1, 2] = math.inf
    with pytest.raises(moebius.InvalidPinsError, match=r"targets\[1\]"):
        deformer.solve(bad)
    off = good.copy()
    off[0, 2] = 0.5  # off the plane of a planar deformer
    with pytest.raises(moebius.InvalidPinsError, match="off the mesh plane"):
        deformer.solve(off)
    assert isinstance(moebius.InvalidPinsError("x"), ValueError)
    assert deformer.solve(good).converged


@pytest.mark.parametrize("dim", ["2d", "3d"])
def test_a_cold_solve_after_a_drag_is_deform_bit_for_bit(dim):
    vertices, faces, pins, move = SCENES[dim]()
    deformer = moebius.Deformer(vertices, faces, pins, mode="mc")
    for step in range(1, 6):
        deformer.solve(_drag(vertices, pins, move, step, 5), max_iters=2, exact=False, chord=True)
    targets = _drag(vertices, pins, move, 1, 1)
    cold = moebius.deform(vertices, faces, pins, targets, mode="mc", check=True)
    released = deformer.solve(targets, cold=True, check=True)
    assert np.array_equal(released.vertices, cold.vertices)
    assert released.iterations == cold.iterations
    # The deformer goes on from there: the next drag update warm-starts as before.
    preview = deformer.solve(_drag(vertices, pins, move, 4, 5), max_iters=2, exact=False)
    assert np.isfinite(preview.vertices).all() and preview.iterations <= 2


def test_the_slice_that_ends_the_allowance_fails_as_one_capped_call():
    vertices, faces, pins, move = _planar()
    targets = _drag(vertices, pins, move, 1, 1)
    with pytest.raises(moebius.ConvergenceError) as capped:
        moebius.deform(vertices, faces, pins, targets, mode="mc", max_iters=12)
    assert "worst at the edge of vertices" in str(capped.value)
    deformer = moebius.Deformer(vertices, faces, pins, mode="mc", max_iters=12)
    first = deformer.solve(targets, max_iters=4)
    second = deformer.solve(max_iters=4)
    # Budgets are not answers: no worst element while the allowance lasts.
    assert first.budget_exhausted and second.budget_exhausted
    assert first.worst_edge is None and second.worst_edge is None
    with pytest.raises(moebius.ConvergenceError) as last:
        deformer.solve(max_iters=4, ends_allowance=True, check=True)
    result = last.value.result
    assert result.worst_edge == capped.value.result.worst_edge
    assert result.worst_error == capped.value.result.worst_error
    assert np.array_equal(result.vertices, capped.value.result.vertices)
    assert str(last.value).replace("4 iterations", "12 iterations") == str(capped.value)


def test_wrong_budgets_and_options_raise_typed_errors():
    vertices, faces, pins, _ = _planar()
    deformer = moebius.Deformer(vertices, faces, pins)
    for kwargs, fragment in [
        ({"max_iters": 0}, "max_iters"),
        ({"max_iters": 1.5}, "max_iters"),
        ({"max_seconds": 0.0}, "max_seconds"),
        ({"max_seconds": math.nan}, "max_seconds"),
        ({"exact": 1}, "exact"),
        ({"chord": "yes"}, "chord"),
        ({"check": None}, "check"),
        ({"ends_allowance": 2}, "ends_allowance"),
        ({"cold": "no"}, "cold"),
        ({"release_first": 1}, "release_first"),
        ({"preview": "fast"}, "preview must be auto, full or relaxed"),
        ({"preview": None}, "preview"),
        ({"progress": 3}, "progress"),
    ]:
        with pytest.raises(moebius.InvalidArgumentError, match=fragment):
            deformer.solve(**kwargs)
    with pytest.raises(moebius.InvalidArgumentError, match="mode"):
        moebius.Deformer(vertices, faces, pins, mode="fast")
    with pytest.raises(moebius.InvalidArgumentError, match="planar only"):
        moebius.Deformer(*_space()[:3], mode="iap")
    with pytest.raises(moebius.InvalidPinsError, match="pin 1: vertex 99999 is out of range"):
        moebius.Deformer(vertices, faces, [0, 99999])
    with pytest.raises(moebius.InvalidPinsError, match="pin_weights"):
        moebius.Deformer(vertices, faces, pins, pin_weights=[1.0, 0.0, 1.0])
    with pytest.raises(moebius.InvalidMeshError, match="faces"):
        moebius.Deformer(vertices, faces[:, :2], pins)


def test_a_vertex_pinned_twice_takes_one_target():
    vertices, faces, pins, move = _planar()
    twice = np.append(pins, pins[0])
    deformer = moebius.Deformer(vertices, faces, twice)
    targets = np.vstack([_drag(vertices, pins, move, 1, 1), vertices[pins[0]]])
    assert deformer.solve(targets).converged
    targets[3, 0] += 0.1
    with pytest.raises(moebius.InvalidPinsError, match=f"pins 0 and 3 both pin vertex {pins[0]}"):
        deformer.solve(targets)


def test_progress_is_called_and_can_cancel():
    vertices, faces, pins, move = _space()
    deformer = moebius.Deformer(vertices, faces, pins)
    reports = []
    result = deformer.solve(_drag(vertices, pins, move, 1, 1), progress=reports.append)
    assert result.converged and len(reports) == result.iterations
    cancelled = deformer.solve(_drag(vertices, pins, -move, 1, 1), progress=lambda r: False)
    assert cancelled.cancelled and not cancelled.budget_exhausted
    with pytest.raises(moebius.CancelledError):
        deformer.solve(progress=lambda r: False, check=True)

    def boom(report):
        raise KeyError("from progress")

    with pytest.raises(KeyError, match="from progress"):
        deformer.solve(progress=boom)
    assert deformer.solve().converged


def test_the_deformer_keeps_its_mesh():
    vertices, faces, pins, move = _planar()
    deformer = moebius.Deformer(vertices.copy(), faces.copy(), pins.copy())
    gc.collect()
    targets = _drag(vertices, pins, move, 1, 1)
    cold = moebius.deform(vertices, faces, pins, targets)
    assert _distance(deformer.solve(targets).vertices, cold.vertices) < 1e-8 * _size(vertices)


def test_one_deformer_shared_by_threads():
    vertices, faces, pins, move = _space()
    deformer = moebius.Deformer(vertices, faces, pins)
    final = _drag(vertices, pins, move, 1, 1)
    errors = []

    def work(step):
        try:
            for _ in range(5):
                result = deformer.solve(_drag(vertices, pins, move, step, 8), max_iters=2)
                assert np.isfinite(result.vertices).all()
        except Exception as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(step,)) for step in range(1, 9)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    released = deformer.solve(final)
    cold = moebius.deform(vertices, faces, pins, final)
    assert _distance(released.vertices, cold.vertices) < 1e-8 * _size(vertices)


def test_gil_is_released_during_a_solve():
    vertices, faces = moebius.generate.triangle_grid(40, 40)
    pins = np.array([0, 40, len(vertices) - 1])
    deformer = moebius.Deformer(vertices, faces, pins)
    targets = vertices[pins] + [[0, 0, 0], [0, 0, 0], [0.3, 0.2, 0]]
    counter = [0]
    running = threading.Event()
    stop = threading.Event()

    def count() -> None:
        running.set()
        while not stop.is_set():
            counter[0] += 1
            time.sleep(0)

    # With a huge switch interval the counter only advances while the solve has released the
    # GIL (as in test_api.py).
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    worker = threading.Thread(target=count, daemon=True)
    try:
        worker.start()
        running.wait()
        before = counter[0]
        deformer.solve(targets)
        during = counter[0] - before
    finally:
        stop.set()
        worker.join()
        sys.setswitchinterval(interval)
    assert during > 0
