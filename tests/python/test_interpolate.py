"""Tests of moebius.Interpolator and moebius.interpolate: end poses, extrapolation, exact MC,
input validation, callbacks and threads.

Pose pairs are made with moebius.deform from generated meshes: a planar grid (2D) and a UV
sphere (3D), so the second pose is a piecewise Möbius image of the first.
"""

from __future__ import annotations

import gc
import threading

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

if not hasattr(moebius, "Interpolator"):
    pytest.skip("this build of moebius has no Interpolator", allow_module_level=True)

EXACT = 1e-8
"""End poses are reproduced to this fraction of the bounding-box diagonal."""


def size(vertices: np.ndarray) -> float:
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def assert_close(actual: np.ndarray, expected: np.ndarray, scale: float) -> None:
    error = float(np.abs(actual - expected).max())
    assert error <= EXACT * scale, f"max deviation {error:.3g} > {EXACT:g} of {scale:.3g}"


@pytest.fixture(scope="module")
def planar_pair():
    """A 12 x 6 triangle grid and its AMAP deformation with a dragged corner (the length
    cross-ratios change, so exact MC interpolation has something to blend)."""
    vertices, faces = moebius.generate.triangle_grid(12, 6, 2.0, 1.0)
    pins = [0, 12, 78, 90]
    targets = vertices[pins].copy()
    targets[3] += [0.3, 0.35, 0.0]
    moved = moebius.deform(vertices, faces, pins, targets).vertices
    return vertices, moved, faces


@pytest.fixture(scope="module")
def space_pair():
    """A UV sphere and its AMAP deformation with the north pole pulled."""
    vertices, faces = moebius.generate.uv_sphere(8, 12)
    pins = np.array([0, 40, 44, 48])
    targets = vertices[pins].copy()
    targets[0] += [0.2, 0.0, 0.3]
    moved = moebius.deform(vertices, faces, pins, targets).vertices
    return vertices, moved, faces


@pytest.fixture(params=["planar", "space"])
def pair(request, planar_pair, space_pair):
    return planar_pair if request.param == "planar" else space_pair


def triangle_flaps(faces: np.ndarray) -> list[tuple[int, int, int, int]]:
    """(i, j, k, l) of every interior edge ik of a triangle mesh: ijk and kli its two faces."""
    opposite = {}
    for a, b, c in np.asarray(faces):
        for i, k, j in ((a, b, c), (b, c, a), (c, a, b)):
            opposite[(int(i), int(k))] = int(j)
    flaps = []
    for (i, k), j in opposite.items():
        if i < k and (k, i) in opposite:
            flaps.append((i, j, k, opposite[(k, i)]))
    return flaps


def length_cross_ratios(vertices: np.ndarray, flaps) -> np.ndarray:
    """|v_i - v_j| |v_k - v_l| / (|v_j - v_k| |v_l - v_i|) of every flap."""
    index = np.array(flaps)
    vi, vj, vk, vl = (vertices[index[:, c]] for c in range(4))
    norm = np.linalg.norm
    return (
        norm(vi - vj, axis=1)
        * norm(vk - vl, axis=1)
        / (norm(vj - vk, axis=1) * norm(vl - vi, axis=1))
    )


# --- end poses, samples, extrapolation ----------------------------------------------------------


@pytest.mark.parametrize("mc", [False, True])
def test_end_poses_are_reproduced(pair, mc):
    vertices, moved, faces = pair
    interpolator = moebius.Interpolator(vertices, moved, faces, mc=mc)
    scale = size(vertices)
    start, end = interpolator.at(0.0), interpolator.at(1.0)
    assert start.converged and end.converged
    assert_close(start.vertices, vertices, scale)
    assert_close(end.vertices, moved, scale)
    assert_close(interpolator(1.0), moved, scale)


def test_dimension_follows_the_poses(planar_pair, space_pair):
    assert moebius.Interpolator(*planar_pair).dimension == "2d"
    assert moebius.Interpolator(*space_pair).dimension == "3d"
    assert moebius.Interpolator(*planar_pair, dim=2).dimension == "2d"


def test_planar_interpolation_stays_in_the_plane(planar_pair):
    vertices, moved, faces = planar_pair
    result = moebius.interpolate(vertices, moved, faces, 0.5)
    assert np.abs(result.vertices[:, 2]).max() <= EXACT * size(vertices)


def test_result_fields(planar_pair):
    vertices, moved, faces = planar_pair
    result = moebius.interpolate(vertices, moved, faces, 0.25, mc=True)
    assert isinstance(result, moebius.InterpolationResult)
    assert result.vertices.shape == vertices.shape and result.vertices.dtype == np.float64
    assert result.t == 0.25 and result.converged and not result.cancelled
    assert isinstance(result.iterations, int) and result.iterations >= 0
    assert result.seconds >= 0 and np.isfinite(result.energy)
    assert 0 <= result.max_constraint_error <= 1e-10
    assert result.dimension == "2d" and result.mc
    report = result.report
    for key in ("t", "iterations", "seconds", "converged", "energy", "max_constraint_error"):
        assert key in report
    assert "t=0.25" in repr(result)


def test_middle_pose_lies_between_the_ends(pair):
    vertices, moved, faces = pair
    middle = moebius.interpolate(vertices, moved, faces, 0.5).vertices
    assert np.isfinite(middle).all()
    # Neither end, and closer to the linear blend than the ends are to each other.
    gap = float(np.abs(moved - vertices).max())
    assert float(np.abs(middle - 0.5 * (vertices + moved)).max()) < gap
    assert float(np.abs(middle - vertices).max()) > 0.1 * gap
    assert float(np.abs(middle - moved).max()) > 0.1 * gap


def test_a_list_of_times_shares_one_extraction(pair):
    vertices, moved, faces = pair
    times = [0.0, 0.25, 0.5, 0.75, 1.0]
    results = moebius.interpolate(vertices, moved, faces, times)
    assert isinstance(results, list) and [r.t for r in results] == times
    interpolator = moebius.Interpolator(vertices, moved, faces)
    for result in results:
        assert result.converged
        assert np.allclose(result.vertices, interpolator(result.t), rtol=0, atol=1e-9)
    scale = size(vertices)
    assert_close(results[0].vertices, vertices, scale)
    assert_close(results[-1].vertices, moved, scale)
    array = moebius.interpolate(vertices, moved, faces, np.array([0.5, 1.0]))
    assert [r.t for r in array] == [0.5, 1.0]
    assert moebius.interpolate(vertices, moved, faces, []) == []
    scalar = moebius.interpolate(vertices, moved, faces, np.float32(0.5))
    assert isinstance(scalar, moebius.InterpolationResult)


@pytest.mark.parametrize("t", [-0.5, 1.5])
def test_extrapolation_gives_finite_new_poses(pair, t):
    vertices, moved, faces = pair
    result = moebius.interpolate(vertices, moved, faces, t)
    assert result.converged and result.t == t
    assert np.isfinite(result.vertices).all()
    gap = float(np.abs(moved - vertices).max())
    assert float(np.abs(result.vertices - vertices).max()) > 0.1 * gap
    assert float(np.abs(result.vertices - moved).max()) > 0.1 * gap


def test_identical_poses_stay_put(planar_pair):
    vertices, _, faces = planar_pair
    interpolator = moebius.Interpolator(vertices, vertices, faces)
    assert np.allclose(interpolator.error_modulus, 1.0, atol=1e-12)
    assert np.allclose(interpolator.error_angle, 0.0, atol=1e-12)
    for t in (-0.5, 0.5, 2.0):
        assert_close(interpolator(t), vertices, size(vertices))


def test_exact_mc_blends_length_cross_ratios_geometrically(planar_pair):
    vertices, moved, faces = planar_pair
    flaps = triangle_flaps(faces)
    lcr0 = length_cross_ratios(vertices, flaps)
    lcr1 = length_cross_ratios(moved, flaps)
    assert np.abs(lcr1 / lcr0 - 1).max() > 1e-3
    interpolator = moebius.Interpolator(vertices, moved, faces, mc=True)
    for t in (0.3, 0.5, 1.4):
        lcr = length_cross_ratios(interpolator(t), flaps)
        expected = lcr0 * (lcr1 / lcr0) ** t
        assert np.abs(lcr / expected - 1).max() < 1e-6, t


def test_errors_and_extraction_facts(pair):
    vertices, moved, faces = pair
    interpolator = moebius.Interpolator(vertices, moved, faces)
    edges = moebius.Mesh(vertices, faces).interior_edges
    assert np.array_equal(interpolator.interior_edges, edges)
    for values in (interpolator.error_modulus, interpolator.error_angle):
        assert isinstance(values, np.ndarray) and values.shape == (len(edges),)
        assert np.isfinite(values).all()
    assert (interpolator.error_modulus > 0).all()
    assert (interpolator.error_angle >= 0).all() and (interpolator.error_angle <= np.pi).all()
    assert interpolator.extraction_seconds >= 0
    assert isinstance(interpolator.extraction_iterations, int)
    if interpolator.dimension == "2d":
        assert interpolator.extraction_iterations == 0
    assert "Interpolator" in repr(interpolator)


def test_float32_and_lists_are_accepted(planar_pair):
    vertices, moved, faces = planar_pair
    result = moebius.interpolate(
        vertices.astype(np.float32), moved.astype(np.float32).tolist(), faces.tolist(), 1.0
    )
    assert np.abs(result.vertices - moved).max() < 1e-5


# --- bad input ----------------------------------------------------------------------------------


def test_incompatible_meshes_error_is_an_invalid_mesh_error():
    assert issubclass(moebius.IncompatibleMeshesError, moebius.InvalidMeshError)
    assert issubclass(moebius.IncompatibleMeshesError, ValueError)
    assert moebius.IncompatibleMeshesError.__module__ == "moebius"


def test_vertex_counts_must_match(planar_pair):
    vertices, moved, faces = planar_pair
    with pytest.raises(moebius.InvalidMeshError, match=r"to_vertices has 90 vertices.* 91"):
        moebius.Interpolator(vertices, moved[:-1], faces)
    with pytest.raises(moebius.InvalidMeshError, match=r"^to_vertices must be an \(n, 3\)"):
        moebius.interpolate(vertices, moved[:, :2], faces, 0.5)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("which", ["from_vertices", "to_vertices"])
def test_non_finite_positions_are_named(planar_pair, value, which):
    vertices, moved, faces = planar_pair
    poses = {"from_vertices": vertices.copy(), "to_vertices": moved.copy()}
    poses[which][7, 1] = value
    with pytest.raises(moebius.InvalidMeshError, match=rf"^{which}: vertex 7 .*non-finite"):
        moebius.interpolate(poses["from_vertices"], poses["to_vertices"], faces, 0.5)


def test_bad_faces_are_named(planar_pair):
    vertices, moved, faces = planar_pair
    bad = faces.copy()
    bad[3, 1] = len(vertices) + 5
    with pytest.raises(moebius.InvalidMeshError, match="face 3"):
        moebius.Interpolator(vertices, moved, bad)
    with pytest.raises(moebius.InvalidMeshError, match=r"faces\[1\]"):
        moebius.Interpolator(vertices, moved, [[0, 1, 13], [0, 1]])


def test_collapsed_face_is_incompatible(planar_pair):
    vertices, moved, faces = planar_pair
    collapsed = moved.copy()
    collapsed[faces[10]] = collapsed[faces[10][0]]
    with pytest.raises(moebius.InvalidMeshError) as raised:
        moebius.Interpolator(vertices, collapsed, faces)
    assert any(word in str(raised.value) for word in ("face", "edge", "vertex")), raised.value


def test_polygon_faces_with_different_cross_ratios_are_incompatible():
    vertices, faces = moebius.generate.quad_grid(3, 3)
    moved = vertices.copy()
    moved[5] += [0.12, 0.07, 0.0]  # an inner vertex: its four quads are no Möbius images
    with pytest.raises(moebius.IncompatibleMeshesError, match="face"):
        moebius.Interpolator(vertices, moved, faces)


@pytest.mark.parametrize("t", [np.nan, np.inf, "0.5", None, True, [0.5, np.nan], [[0.5]]])
def test_bad_times(planar_pair, t):
    vertices, moved, faces = planar_pair
    with pytest.raises(moebius.InvalidArgumentError, match=r"^t"):
        moebius.interpolate(vertices, moved, faces, t)


def test_bad_at_arguments(planar_pair):
    interpolator = moebius.Interpolator(*planar_pair)
    with pytest.raises(moebius.InvalidArgumentError, match="^t must be a finite number"):
        interpolator.at(float("nan"))
    with pytest.raises(moebius.InvalidArgumentError, match="^progress must be callable"):
        interpolator.at(0.5, progress=3)


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        ({"mc": 1}, "^mc must be True or False"),
        ({"dim": "4d"}, "^dim must be one of"),
        ({"max_iters": 0}, "^max_iters"),
        ({"max_iters": 2.5}, "^max_iters"),
        ({"tolerance": 0.0}, "^tolerance"),
        ({"tolerance": float("nan")}, "^tolerance"),
    ],
)
def test_bad_options(planar_pair, options, fragment):
    with pytest.raises(moebius.InvalidArgumentError, match=fragment):
        moebius.Interpolator(*planar_pair, **options)


def test_planar_dimension_needs_planar_poses(space_pair):
    with pytest.raises(ValueError):
        moebius.Interpolator(*space_pair, dim="2d")


# --- convergence, callbacks, threads ------------------------------------------------------------


def test_progress_is_called_and_can_cancel(space_pair):
    interpolator = moebius.Interpolator(*space_pair, mc=True)
    reports = []
    result = interpolator.at(0.5, progress=reports.append)
    assert result.converged
    assert [r["iteration"] for r in reports] == list(range(1, len(reports) + 1))
    if not reports:
        pytest.skip("this reconstruction finished without iterations to report")
    assert {"iteration", "energy", "constraint_error"} <= set(reports[0])
    with pytest.raises(
        moebius.CancelledError, match=r"^the solve at t = 0\.5 was cancelled after 1 iteration$"
    ) as raised:
        interpolator.at(0.5, progress=lambda report: False)
    assert raised.value.result.cancelled and not raised.value.result.converged
    unchecked = interpolator.at(0.5, progress=lambda report: False, check=False)
    assert unchecked.cancelled and not unchecked.converged
    # The interpolator still works after a cancelled solve.
    assert np.allclose(interpolator(0.5), result.vertices, rtol=0, atol=1e-9)


def test_progress_exception_propagates(space_pair):
    interpolator = moebius.Interpolator(*space_pair, mc=True)

    def fail(report):
        raise KeyError("stop here")

    if not interpolator.at(0.5).iterations:
        pytest.skip("this reconstruction finished without iterations to report")
    with pytest.raises(KeyError, match="stop here"):
        interpolator.at(0.5, progress=fail)


def test_not_converged_raises_convergence_error(space_pair):
    vertices, moved, faces = space_pair
    interpolator = moebius.Interpolator(vertices, moved, faces, mc=True, max_iters=1)
    result = interpolator.at(0.5, check=False)
    if result.converged:
        pytest.skip("one iteration was enough here")
    with pytest.raises(moebius.ConvergenceError) as raised:
        interpolator.at(0.5)
    assert str(raised.value).startswith(
        "the reconstruction at t = 0.5 did not converge in 1 iteration (max constraint error "
    )
    assert str(raised.value).endswith(", tolerance 1e-10)")
    assert not raised.value.result.converged
    assert raised.value.result.vertices.shape == vertices.shape
    with pytest.raises(moebius.ConvergenceError):
        moebius.interpolate(vertices, moved, faces, [0.5], mc=True, max_iters=1)
    unchecked = moebius.interpolate(
        vertices, moved, faces, [0.5], mc=True, max_iters=1, check=False
    )
    assert not unchecked[0].converged


def test_one_interpolator_shared_by_threads(space_pair):
    interpolator = moebius.Interpolator(*space_pair)
    times = [0.1, 0.4, 0.7, 1.3]
    expected = {t: interpolator(t) for t in times}
    got, errors = {}, []

    def work(t):
        try:
            got[t] = interpolator(t)
        except Exception as exc:  # noqa: BLE001 - reported by the main thread
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(t,)) for t in times * 2]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not errors
    for t in times:
        assert np.allclose(got[t], expected[t], rtol=0, atol=1e-9)


def test_the_interpolator_keeps_its_mesh(planar_pair):
    vertices, moved, faces = planar_pair
    interpolator = moebius.Interpolator(vertices.copy(), moved.copy(), faces.copy())
    gc.collect()
    assert_close(interpolator(1.0), moved, size(vertices))


def test_native_free_function_matches_the_class(planar_pair):
    vertices, moved, faces = planar_pair
    mesh = moebius._native.Mesh(vertices, *moebius._validate.as_faces(faces))
    raw = moebius._native.interpolate(mesh, moved, 0.5)
    assert raw["converged"]
    assert np.allclose(raw["vertices"], moebius.Interpolator(vertices, moved, faces)(0.5))


# --- shared meshes ------------------------------------------------------------------------------


def test_woody_pull_interpolation(shared_dir):
    woody = moebius.read_obj(shared_dir / "meshes" / "woody.obj")
    pins, targets = moebius.read_pins(shared_dir / "cases" / "woody_pull.csv")
    moved = moebius.deform(woody.vertices, woody.faces, pins, targets, mode="mc").vertices
    interpolator = moebius.Interpolator(woody.vertices, moved, woody.faces, mc=True)
    assert interpolator.dimension == "2d"
    scale = size(woody.vertices)
    results = [interpolator.at(t) for t in (0.0, 0.5, 1.0)]
    assert_close(results[0].vertices, woody.vertices, scale)
    assert_close(results[2].vertices, moved, scale)
    assert np.isfinite(results[1].vertices).all()
