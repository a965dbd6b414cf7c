"""Tests of the `moebius` Python API: input validation, exact oracles, threads and callbacks."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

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
# helpers


def bbox_diagonal(vertices: np.ndarray) -> float:
    return float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))


def complex_of(vertices: np.ndarray) -> np.ndarray:
    return vertices[:, 0] + 1j * vertices[:, 1]


def planar_points(z: np.ndarray) -> np.ndarray:
    return np.stack([z.real, z.imag, np.zeros_like(z.real)], axis=1)


def to_zero_one_infinity(p: np.ndarray) -> np.ndarray:
    """Matrix of the Möbius map sending p[0], p[1], p[2] to 0, 1, infinity."""
    return np.array(
        [[p[1] - p[2], -p[0] * (p[1] - p[2])], [p[1] - p[0], -p[2] * (p[1] - p[0])]],
        dtype=complex,
    )


def moebius_through(z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The unique Möbius map [[a, b], [c, d]] sending z[0..2] to w[0..2]."""
    return np.linalg.inv(to_zero_one_infinity(w)) @ to_zero_one_infinity(z)


def apply_moebius(matrix: np.ndarray, z: np.ndarray) -> np.ndarray:
    (a, b), (c, d) = matrix
    return (a * z + b) / (c * z + d)


def similarity_2d(vertices: np.ndarray) -> np.ndarray:
    """A fixed rotation + scale + translation of planar points."""
    return planar_points(1.3 * np.exp(0.4j) * complex_of(vertices) + (0.5 - 0.2j))


def similarity_3d(vertices: np.ndarray) -> np.ndarray:
    """A fixed rotation (0.7 rad about (1, 2, 2) / 3), scale 0.8 and translation in space."""
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    angle = 0.7
    rotation = np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross
    return 0.8 * vertices @ rotation.T + [0.3, -1.0, 2.0]


def cube() -> tuple[np.ndarray, list[list[int]]]:
    """Unit cube: 8 vertices, 6 outward quads."""
    vertices = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
    quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]
    return vertices, quads


def ring_distances(vertex_count: int, faces: np.ndarray, sources) -> np.ndarray:
    """Fewest face-neighbour steps from any source to each vertex (-1: unreachable)."""
    neighbours = [set() for _ in range(vertex_count)]
    for face in faces:
        for v in face:
            neighbours[v].update(int(u) for u in face if u != v)
    distance = np.full(vertex_count, -1)
    frontier = sorted(set(int(v) for v in sources))
    distance[frontier] = 0
    while frontier:
        following = []
        for v in frontier:
            for u in neighbours[v]:
                if distance[u] < 0:
                    distance[u] = distance[v] + 1
                    following.append(u)
        frontier = following
    return distance


@pytest.fixture()
def grid():
    return moebius.generate.triangle_grid(6, 5, 2.0, 1.0)


@pytest.fixture()
def grid_pins(grid):
    vertices, _ = grid
    pins = np.array([0, 6, len(vertices) - 1])
    return pins, similarity_2d(vertices)[pins]


@pytest.fixture()
def sphere():
    return moebius.generate.uv_sphere(8, 12)


@pytest.fixture()
def sphere_pull(sphere):
    """The north pole (vertex 0) pulled sideways and up, three equator vertices held."""
    vertices, _ = sphere
    pins = np.array([0, 40, 44, 48])
    targets = vertices[pins].copy()
    targets[0] += [0.2, 0.0, 0.3]
    return pins, targets


@pytest.fixture(scope="module")
def woody(shared_dir):
    return moebius.read_obj(shared_dir / "meshes" / "woody.obj")


@pytest.fixture(scope="module")
def woody_pull(shared_dir):
    return moebius.read_pins(shared_dir / "cases" / "woody_pull.csv")


# ---------------------------------------------------------------------------------------------
# package


def test_version_and_error_hierarchy():
    assert moebius.__version__ == "0.1.0"
    for cls in (moebius.InvalidMeshError, moebius.InvalidPinsError, moebius.ParseError):
        assert issubclass(cls, moebius.MoebiusError)
        assert issubclass(cls, ValueError)
    assert issubclass(moebius.InvalidArgumentError, ValueError)
    assert issubclass(moebius.UnsupportedError, NotImplementedError)
    assert issubclass(moebius.ConvergenceError, RuntimeError)
    assert issubclass(moebius.CancelledError, moebius.ConvergenceError)
    error = moebius.ConvergenceError("no", result=42)
    assert error.result == 42 and str(error) == "no"


# ---------------------------------------------------------------------------------------------
# input validation: every bad input raises a ValueError naming the argument


@pytest.mark.parametrize(
    "vertices, match",
    [
        (np.array([["a", "b", "c"]] * 30), r"^vertices must be an \(n, 3\) array of floats, got"),
        (np.zeros((30, 3), dtype=complex), r"^vertices .*complex128"),
        (np.zeros((30, 3), dtype=bool), r"^vertices .*bool"),
        ([[0.0, 0.0, 0.0], [1.0, 0.0]], r"^vertices"),
        ([[0.0, 0.0, None]] * 30, r"^vertices .*object"),
        (np.zeros((30, 2)), r"^vertices must be an \(n, 3\) array of floats, got shape \(30, 2\)"),
        (np.zeros(90), r"^vertices .*shape \(90,\)"),
        (np.zeros((30, 3, 1)), r"^vertices .*shape \(30, 3, 1\)"),
        ("vertices", r"^vertices"),
    ],
)
def test_bad_vertices(grid, grid_pins, vertices, match):
    _, faces = grid
    with pytest.raises(ValueError, match=match):
        moebius.deform(vertices, faces, *grid_pins)


@pytest.mark.parametrize(
    "pins, targets, cls, match",
    [
        ([0.0, 6.0, 41.0], None, moebius.InvalidPinsError, r"^pins must be integers, got float64"),
        (["0", "6", "41"], None, moebius.InvalidPinsError, r"^pins must be integers"),
        ([[0, 6, 41]], None, moebius.InvalidPinsError, r"^pins .*shape \(1, 3\)"),
        (7, None, moebius.InvalidPinsError, r"^pins .*shape \(\)"),
        ([True, False, True], None, moebius.InvalidPinsError, r"^pins must be integers, got bool"),
        (None, np.zeros((3, 2)), moebius.InvalidPinsError, r"^targets .*shape \(3, 2\)"),
        (None, np.zeros(3), moebius.InvalidPinsError, r"^targets .*shape \(3,\)"),
        (None, np.zeros((3, 3), dtype=complex), moebius.InvalidPinsError, r"^targets .*complex"),
        (None, [["x", "y", "z"]] * 3, moebius.InvalidPinsError, r"^targets"),
        (
            [0, 6],
            None,
            moebius.InvalidPinsError,
            r"^pins and targets must have the same length \(2 vs 3\)",
        ),
    ],
)
def test_bad_pins_and_targets(grid, grid_pins, pins, targets, cls, match):
    vertices, faces = grid
    good_pins, good_targets = grid_pins
    pins = good_pins if pins is None else pins
    targets = good_targets if targets is None else targets
    with pytest.raises(cls, match=match):
        moebius.deform(vertices, faces, pins, targets)


@pytest.mark.parametrize(
    "faces, match",
    [
        (np.zeros((4, 3)), r"^faces must be integers, got float64"),
        (np.zeros((4, 2), dtype=int), r"^faces\[0\] has 2 vertices; a face needs at least 3"),
        (np.zeros((2, 2, 3), dtype=int), r"^faces .*shape \(2, 2, 3\)"),
        ("faces", r"^faces"),
        (None, r"^faces"),
        (12, r"^faces"),
        ([[0, 1, 7], [1, 8, 7], [2, 3, 9], [3, 4]], r"^faces\[3\] has 2 vertices; a face needs"),
        ([[0, 1, 7], [1.0, 8.0, 7.0]], r"^faces\[1\] must be integers, got float64"),
        ([[0, 1, 7], 5], r"^faces\[1\]"),
        ([[0, 1, 7], "abc"], r"^faces\[1\]"),
        ([[0, 1, 7], [[1, 8, 7]]], r"^faces\[1\] .*shape \(1, 3\)"),
    ],
)
def test_bad_faces(grid, grid_pins, faces, match):
    vertices, _ = grid
    with pytest.raises(moebius.InvalidMeshError, match=match):
        moebius.deform(vertices, faces, *grid_pins)


@pytest.mark.parametrize(
    "option, value, match",
    [
        ("mode", "amp", r"^mode must be one of 'amap', 'mc', 'iap'"),
        ("mode", 3, r"^mode must be one of"),
        ("dim", "4d", r"^dim must be one of 'auto', '2d', '3d'"),
        ("dim", 4, r"^dim"),
        ("dim", True, r"^dim"),
        ("alpha_inv", -0.5, r"^alpha_inv"),
        ("alpha_inv", float("nan"), r"^alpha_inv"),
        ("alpha_inv", "0.1", r"^alpha_inv"),
        ("max_iters", 0, r"^max_iters"),
        ("max_iters", 2.5, r"^max_iters"),
        ("max_iters", True, r"^max_iters"),
        ("tolerance", 0.0, r"^tolerance"),
        ("tolerance", float("inf"), r"^tolerance"),
        ("progress", 5, r"^progress must be callable"),
        ("system", "fast", r"^system must be one of 'auto', 'cv', 'ed', got 'fast'"),
        ("system", 3, r"^system must be one of"),
        ("system", None, r"^system must be one of"),
        ("region_rings", -1, r"^region_rings must be an integer in \[0, "),
        ("region_rings", -5, r"^region_rings"),
        ("region_rings", 1.5, r"^region_rings must be an integer"),
        ("region_rings", True, r"^region_rings"),
        ("region_rings", "2", r"^region_rings"),
        ("region", [1.5, 2.0], r"^region must be integers, got float64"),
        ("region", [True, False], r"^region must be integers, got bool"),
        ("region", ["0", "1"], r"^region must be integers"),
        ("region", [[0, 1]], r"^region must be a 1-D sequence .*shape \(1, 2\)"),
        ("region", 5, r"^region must be a 1-D sequence .*shape \(\)"),
        ("region", [0, 1, 2, 3, 4, 5, 6, -1], r"^region\[7\] is -1; vertex indices must be >= 0"),
        ("region", [0, 1, 2, 3, 4, 5, 6, 1000], r"^region vertex 7 \(1000\) is out of range"),
        ("region", [], r"^region is empty"),
    ],
)
def test_bad_options(grid, grid_pins, option, value, match):
    vertices, faces = grid
    with pytest.raises(moebius.InvalidArgumentError, match=match):
        moebius.deform(vertices, faces, *grid_pins, **{option: value})


@pytest.mark.parametrize("dim", ["auto", "2d", 2, "2", "AUTO"])
def test_dim_spellings(grid, grid_pins, dim):
    vertices, faces = grid
    assert moebius.deform(vertices, faces, *grid_pins, dim=dim).dimension == "2d"


def test_memory_layouts_give_the_same_result(grid, grid_pins):
    vertices, faces = grid
    pins, targets = grid_pins
    expected = moebius.deform(vertices, faces, pins, targets).vertices

    fortran = np.asfortranarray(vertices)
    assert not fortran.flags.c_contiguous
    strided = np.repeat(vertices, 2, axis=1)[:, ::2]
    assert not strided.flags.c_contiguous and np.array_equal(strided, vertices)
    strided_faces = np.repeat(faces, 2, axis=0)[::2]
    strided_pins = np.repeat(pins, 2)[::2]
    fortran_targets = np.asfortranarray(targets)
    tolerance = 1e-12 * bbox_diagonal(vertices)
    for args in [
        (fortran, faces, pins, targets),
        (strided, np.asfortranarray(faces), strided_pins, fortran_targets),
        (vertices, strided_faces, pins.astype(np.int32), targets),
        (vertices.tolist(), faces.tolist(), pins.tolist(), targets.tolist()),
    ]:
        result = moebius.deform(*args).vertices
        assert result.dtype == np.float64 and result.flags.c_contiguous
        np.testing.assert_allclose(result, expected, rtol=0, atol=tolerance)


def test_float32_input_gives_float64_output(grid, grid_pins):
    vertices, faces = grid
    pins, targets = grid_pins
    expected = moebius.deform(vertices, faces, pins, targets).vertices
    result = moebius.deform(vertices.astype(np.float32), faces, pins, targets.astype(np.float32))
    assert result.vertices.dtype == np.float64
    assert result.vertices.shape == vertices.shape
    np.testing.assert_allclose(result.vertices, expected, rtol=0, atol=1e-5)


def test_polygon_list_faces_equal_array_faces():
    vertices, quads = moebius.generate.quad_grid(4, 3)
    pins = np.array([0, 4, len(vertices) - 1])
    targets = similarity_2d(vertices)[pins]
    expected = moebius.deform(vertices, quads, pins, targets).vertices
    offsets = np.arange(len(quads) + 1) * 4
    for faces in (
        [list(face) for face in quads],
        [tuple(face) for face in quads],
        (np.array(face) for face in quads),
        moebius.Polygons(quads.reshape(-1), offsets),
    ):
        result = moebius.deform(vertices, faces, pins, targets).vertices
        np.testing.assert_allclose(result, expected, rtol=0, atol=1e-12)


def test_mixed_polygon_faces_are_accepted():
    vertices = planar_points(np.array([0, 1, 2, 2 + 1j, 1 + 1j, 1j, 1.5 + 2j]))
    faces = [[0, 1, 4, 5], [1, 2, 3, 4], [4, 3, 6]]
    pins = [0, 2, 6]
    targets = similarity_2d(vertices)[pins]
    result = moebius.deform(vertices, faces, pins, targets)
    np.testing.assert_allclose(result.vertices, similarity_2d(vertices), rtol=0, atol=1e-8)


@pytest.mark.parametrize("pin", [42, 1000, -1])
def test_pin_out_of_range(grid, grid_pins, pin):
    vertices, faces = grid
    pins, targets = grid_pins
    with pytest.raises(moebius.InvalidPinsError, match=rf"pin 2\b.*{pin}"):
        moebius.deform(vertices, faces, [pins[0], pins[1], pin], targets)


def test_duplicate_pins(grid, grid_pins):
    vertices, faces = grid
    pins, targets = grid_pins
    same = moebius.deform(
        vertices, faces, np.append(pins, pins[0]), np.vstack([targets, targets[0]])
    )
    assert same.converged
    with pytest.raises(moebius.InvalidPinsError, match=rf"\b{pins[0]}\b"):
        moebius.deform(vertices, faces, np.append(pins, pins[0]), np.vstack([targets, [9, 9, 0]]))


def test_nan_target(grid, grid_pins):
    vertices, faces = grid
    pins, targets = grid_pins
    targets = targets.copy()
    targets[1, 0] = np.nan
    with pytest.raises(moebius.InvalidPinsError, match=r"pin 1\b"):
        moebius.deform(vertices, faces, pins, targets)


def test_nan_vertex_is_named(grid, grid_pins):
    vertices, faces = grid
    vertices = vertices.copy()
    vertices[4, 1] = np.nan
    with pytest.raises(moebius.InvalidMeshError, match=r"vertex 4\b"):
        moebius.deform(vertices, faces, *grid_pins)


@pytest.mark.parametrize("index", [4, 99, -1])
def test_face_index_out_of_range(index):
    vertices = planar_points(np.array([0, 1, 1j, 1 + 1j]))
    with pytest.raises(moebius.InvalidMeshError, match=rf"{index}"):
        moebius.Mesh(vertices, [[0, 1, 2], [1, 3, index]])


def test_non_manifold_edge():
    vertices = planar_points(np.array([0, 1, 0.5 + 1j, 0.5 - 1j, 0.5 + 2j]))
    with pytest.raises(moebius.InvalidMeshError, match=r"edge"):
        moebius.Mesh(vertices, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])


@pytest.mark.parametrize("faces", [np.zeros((0, 3), dtype=int), [], ()])
def test_no_faces(faces):
    vertices = planar_points(np.array([0, 1, 1j]))
    with pytest.raises(moebius.InvalidMeshError, match=r"no faces"):
        moebius.deform(vertices, faces, [0], [[0, 0, 0]])


def write_case(directory, vertices, faces, pins, targets):
    """Writes an OBJ and a pin file for the CLI; returns their paths."""
    obj = directory / "mesh.obj"
    moebius.write_obj(obj, vertices, faces)
    csv = directory / "pins.csv"
    lines = [f"{p} {x!r} {y!r} {z!r}\n" for p, (x, y, z) in zip(pins, targets, strict=True)]
    csv.write_text("".join(lines))
    return obj, csv


@pytest.mark.parametrize("case", ["pin out of range", "pinned twice", "non-manifold edge"])
def test_error_messages_match_the_cli(tmp_path, cli_path, case):
    vertices = planar_points(np.array([0, 1, 0.5 + 1j, 0.5 - 1j, 0.5 + 2j]))
    faces = [[0, 1, 2], [1, 0, 3]]
    pins, targets = [0, 2], vertices[[0, 2]].tolist()
    if case == "pin out of range":
        pins = [0, 7]
    elif case == "pinned twice":
        pins, targets = [0, 2, 0], [*targets, [5.0, 5.0, 0.0]]
    else:
        faces.append([0, 1, 4])
    with pytest.raises(ValueError) as raised:
        moebius.deform(vertices, faces, pins, targets)
    # write_obj checks indices but no topology, so the CLI reads the same bad input.
    obj, csv = write_case(tmp_path, vertices, faces, pins, targets)
    run = subprocess.run(
        [cli_path, "deform", obj, csv, "-o", tmp_path / "out.obj"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert str(raised.value) in run.stderr
    assert not (tmp_path / "out.obj").exists()


# ---------------------------------------------------------------------------------------------
# exact oracles


def test_similarity_oracle_on_a_grid():
    vertices, faces = moebius.generate.triangle_grid(12, 8, 3.0, 2.0)
    expected = similarity_2d(vertices)
    pins = np.array([0, 50, len(vertices) - 1])
    result = moebius.deform(vertices, faces, pins, expected[pins])
    assert result.converged and result.dimension == "2d"
    error = np.abs(result.vertices - expected).max()
    assert error < 1e-6 * bbox_diagonal(vertices)


@pytest.mark.parametrize("system", ["cv", "ed"])
def test_similarity_oracle_in_space(sphere, system):
    vertices, faces = sphere
    expected = similarity_3d(vertices)
    # Four pins no plane holds: both poles, a vertex of the second ring and one of the equator.
    pins = np.array([0, 20, 45, len(vertices) - 1])
    result = moebius.deform(vertices, faces, pins, expected[pins], system=system)
    assert result.converged and result.dimension == "3d"
    assert result.system == system and result.report["system"] == system
    error = np.abs(result.vertices - expected).max()
    assert error < 1e-6 * bbox_diagonal(vertices)


@pytest.mark.parametrize("system", ["auto", "cv", "ed"])
def test_similarity_oracle_on_a_quad_cube(system):
    vertices, quads = cube()
    expected = similarity_3d(vertices)
    pins = [0, 3, 5, 6]
    result = moebius.deform(vertices, quads, pins, expected[pins], system=system.upper())
    assert result.converged and result.dimension == "3d"
    assert result.system == ("cv" if system == "auto" else system)
    assert np.abs(result.vertices - expected).max() < 1e-6 * bbox_diagonal(vertices)


def test_auto_system_follows_the_faces(sphere, sphere_pull, grid, grid_pins):
    assert moebius.deform(*sphere, *sphere_pull).system == "ed"
    vertices, quads = cube()
    assert moebius.deform(vertices, quads, [0, 7], vertices[[0, 7]] * 1.5).system == "cv"
    planar = moebius.deform(*grid, *grid_pins, system="cv")
    assert planar.dimension == "2d" and planar.system is None


@pytest.mark.parametrize("system", ["cv", "ed"])
def test_space_metric_conformal_on_a_sphere(sphere, sphere_pull, system):
    vertices, faces = sphere
    pins, targets = sphere_pull
    result = moebius.deform(vertices, faces, pins, targets, mode="mc", system=system)
    assert result.converged and result.system == system
    assert moebius.measure(vertices, result.vertices, faces)["mc_max"] < 1e-7
    assert result.max_pin_error < 1e-9 * bbox_diagonal(vertices)


def test_mc_mode_on_spot(shared_dir):
    spot = shared_dir / "meshes" / "spot.obj"
    pull = shared_dir / "cases" / "spot_pull.csv"
    if not (spot.is_file() and pull.is_file()):
        pytest.skip("spot.obj or spot_pull.csv not found in ../shared")
    mesh = moebius.read_obj(spot)
    pins, targets = moebius.read_pins(pull)
    result = moebius.deform(mesh.vertices, mesh.faces, pins, targets, mode="mc")
    assert result.converged and result.dimension == "3d" and result.system == "ed"
    assert moebius.measure(mesh.vertices, result.vertices, mesh.faces)["mc_max"] < 1e-7


@pytest.mark.parametrize("mode", ["amap", "mc"])
def test_both_systems_keep_a_circular_quad_band_circular(mode):
    vertices, faces = moebius.generate.circular_quad_band(8, 24)
    lower, upper = vertices.min(axis=0), vertices.max(axis=0)
    diagonal = np.linalg.norm(upper - lower)

    def nearest(point):
        return int(np.argmin(np.linalg.norm(vertices - np.asarray(point), axis=1)))

    anchors = [nearest(lower), nearest([upper[0], lower[1], lower[2]])]
    handles = [nearest(upper), nearest([lower[0], upper[1], upper[2]])]
    move = 0.15 * diagonal * np.array([0.6, 0.8, 0.0])
    pins = anchors + handles
    targets = np.vstack([vertices[anchors], vertices[handles] + move])
    for system in ("ed", "cv"):
        result = moebius.deform(vertices, faces, pins, targets, mode=mode, system=system)
        assert result.converged and result.system == system
        measures = moebius.measure(vertices, result.vertices, faces)
        assert measures["concyclicity_max"] < 1e-8, system
        assert measures["polygon_cross_ratio_max"] < 1e-7, system
        if mode == "mc":
            assert measures["mc_max"] < 1e-7, system
        assert moebius.max_pin_error(result.vertices, pins, targets) < 1e-9 * diagonal


def test_intersection_angle_mode_is_planar_only(sphere, sphere_pull):
    with pytest.raises(moebius.InvalidArgumentError, match=r"planar only"):
        moebius.deform(*sphere, *sphere_pull, mode="iap")


def test_space_error_messages_match_the_cli(tmp_path, cli_path):
    vertices, faces = moebius.generate.uv_sphere(6, 8)
    pins, targets, options = [0, 9], (vertices[[0, 9]] * 1.2).tolist(), {"mode": "iap"}
    with pytest.raises(ValueError) as raised:
        moebius.deform(vertices, faces, pins, targets, **options)
    obj, csv = write_case(tmp_path, vertices, faces, pins, targets)
    flags = [f"--{name}={value}" for name, value in options.items()]
    run = subprocess.run(
        [cli_path, "deform", obj, csv, "-o", tmp_path / "out.obj", *flags],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert str(raised.value) in run.stderr
    assert not (tmp_path / "out.obj").exists()


# ---------------------------------------------------------------------------------------------
# region solves


@pytest.mark.parametrize("system", ["cv", "ed"])
def test_region_rings_leave_far_vertices_exactly_unchanged(sphere, sphere_pull, system):
    vertices, faces = sphere
    pins, targets = sphere_pull
    result = moebius.deform(vertices, faces, pins, targets, system=system, region_rings=2)
    distance = ring_distances(len(vertices), faces, pins)
    far, near = distance > 2, (distance > 0) & (distance <= 2)
    assert far.any() and near.any()
    assert np.array_equal(result.vertices[far], vertices[far])
    assert not np.array_equal(result.vertices[near], vertices[near])
    np.testing.assert_array_equal(result.vertices[pins], targets)


def test_region_vertices_limit_the_moving_vertices(sphere, sphere_pull):
    vertices, faces = sphere
    pins, targets = sphere_pull
    # The north pole and its first three rings; the held pins on the equator stay outside.
    cap = np.arange(1 + 3 * 12)
    result = moebius.deform(vertices, faces, pins, targets, region=cap)
    outside = np.setdiff1d(np.arange(len(vertices)), cap)
    assert np.array_equal(result.vertices[outside], vertices[outside])
    moved = np.setdiff1d(cap, pins)
    assert not np.array_equal(result.vertices[moved], vertices[moved])


def test_region_and_rings_combine(sphere, sphere_pull):
    vertices, faces = sphere
    pins, targets = sphere_pull
    extra = np.array([80, 81])
    result = moebius.deform(vertices, faces, pins, targets, region_rings=1, region=extra)
    moving = (ring_distances(len(vertices), faces, pins) <= 1) | np.isin(
        np.arange(len(vertices)), extra
    )
    assert np.array_equal(result.vertices[~moving], vertices[~moving])
    # An empty list adds nothing to the rings.
    rings_only = moebius.deform(vertices, faces, pins, targets, region_rings=1, region=[])
    ring_result = moebius.deform(vertices, faces, pins, targets, region_rings=1)
    np.testing.assert_array_equal(rings_only.vertices, ring_result.vertices)


def test_pin_outside_the_region_must_stay(sphere, sphere_pull):
    vertices, faces = sphere
    pins, targets = sphere_pull
    with pytest.raises(moebius.InvalidPinsError, match=r"pin 0: vertex 0 is outside the region"):
        moebius.deform(vertices, faces, pins, targets, region=[40, 41, 42])


def test_woody_moebius_oracle(shared_dir, woody):
    pins, targets = moebius.read_pins(shared_dir / "cases" / "woody_moebius.csv")
    assert len(pins) == 4
    rest = complex_of(woody.vertices)
    diagonal = bbox_diagonal(woody.vertices)
    matrix = moebius_through(rest[pins[:3]], complex_of(targets)[:3])
    # The fourth pin is the case's own check that one Möbius map explains all targets.
    assert abs(apply_moebius(matrix, rest[pins[3]]) - complex_of(targets)[3]) < 1e-6 * diagonal

    result = moebius.deform(woody.vertices, woody.faces, pins, targets, alpha_inv=0)
    assert result.converged and result.dimension == "2d"
    expected = planar_points(apply_moebius(matrix, rest))
    assert np.abs(result.vertices - expected).max() < 1e-6 * diagonal


def test_mc_mode_on_woody_pull(woody, woody_pull):
    pins, targets = woody_pull
    result = moebius.deform(woody.vertices, woody.faces, pins, targets, mode="mc")
    assert result.converged
    measures = moebius.measure(woody.vertices, result.vertices, woody.faces)
    assert measures["mc_max"] < 1e-7
    pin_error = np.linalg.norm(result.vertices[pins] - targets, axis=1).max()
    assert pin_error < 1e-9 * bbox_diagonal(woody.vertices)
    assert result.max_pin_error == pytest.approx(pin_error, abs=1e-12)


def test_iap_mode_on_woody_pull(woody, woody_pull):
    pins, targets = woody_pull
    result = moebius.deform(woody.vertices, woody.faces, pins, targets, mode="iap")
    assert result.converged
    measures = moebius.measure(woody.vertices, result.vertices, woody.faces)
    assert measures["iap_max"] < 1e-7
    pin_error = np.linalg.norm(result.vertices[pins] - targets, axis=1).max()
    assert pin_error < 1e-9 * bbox_diagonal(woody.vertices)


# ---------------------------------------------------------------------------------------------
# results, reports, threads and callbacks


def test_result_fields_and_report(grid, grid_pins):
    vertices, faces = grid
    result = moebius.deform(vertices, faces, *grid_pins, mode="AMAP")
    assert isinstance(result, moebius.DeformResult)
    assert result.converged and not result.cancelled
    assert result.mode == "amap" and result.dimension == "2d" and result.system is None
    assert result.iterations >= 1 and result.seconds >= 0
    assert result.max_constraint_error <= 1e-10 and result.max_pin_error < 1e-9
    assert set(result.report) == {
        "iterations",
        "seconds",
        "converged",
        "cancelled",
        "energy",
        "max_constraint_error",
        "max_pin_error",
        "max_soft_pin_error",
        "rms_soft_pin_error",
        "degenerate",
        "mode",
        "dimension",
        "system",
    }
    assert result.report["system"] is None
    assert result.max_soft_pin_error == result.rms_soft_pin_error == 0.0
    assert result.history
    for entry in result.history:
        assert {"iteration", "energy", "constraint_error", "alpha", "eta"} <= set(entry)
    assert "DeformResult(converged=True" in repr(result)


def test_gil_is_released_during_a_solve():
    vertices, faces = moebius.generate.triangle_grid(40, 40)
    pins = np.array([0, 40, len(vertices) - 1])
    targets = vertices[pins] + [[0, 0, 0], [0, 0, 0], [0.3, 0.2, 0]]
    counter = [0]
    running = threading.Event()
    stop = threading.Event()

    def count() -> None:
        running.set()
        while not stop.is_set():
            counter[0] += 1
            # Releases the GIL each round, so the main thread gets it back at once.
            time.sleep(0)

    # With a huge switch interval a thread only runs Python code while the other one has
    # released the GIL, so the counter can only advance while the native solve runs.
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    worker = threading.Thread(target=count, daemon=True)
    try:
        worker.start()
        running.wait()
        before = counter[0]
        moebius.deform(vertices, faces, pins, targets, check=False)
        during = counter[0] - before
    finally:
        stop.set()
        worker.join()
        sys.setswitchinterval(interval)
    assert during > 0


def test_progress_callback_is_called(grid, grid_pins):
    vertices, faces = grid
    reports = []
    result = moebius.deform(vertices, faces, *grid_pins, progress=reports.append)
    assert result.converged
    assert len(reports) >= 1
    assert [report["iteration"] for report in reports] == sorted(r["iteration"] for r in reports)
    for report in reports:
        assert {"iteration", "energy", "constraint_error", "alpha", "eta"} <= set(report)


def test_progress_returning_false_cancels(woody, woody_pull):
    pins, targets = woody_pull
    calls = []

    def cancel(report: dict) -> bool:
        calls.append(report)
        return False

    with pytest.raises(moebius.CancelledError) as raised:
        moebius.deform(woody.vertices, woody.faces, pins, targets, mode="mc", progress=cancel)
    assert len(calls) == 1
    result = raised.value.result
    assert isinstance(result, moebius.DeformResult)
    assert result.cancelled and not result.converged
    assert result.vertices.shape == woody.vertices.shape

    unchecked = moebius.deform(
        woody.vertices, woody.faces, pins, targets, mode="mc", progress=cancel, check=False
    )
    assert unchecked.cancelled


def test_progress_exception_propagates(grid, grid_pins):
    vertices, faces = grid

    class Stop(Exception):
        pass

    calls = []

    def fail(report: dict) -> None:
        calls.append(report)
        raise Stop("from the callback")

    with pytest.raises(Stop, match="from the callback"):
        moebius.deform(vertices, faces, *grid_pins, progress=fail)
    assert len(calls) == 1


def test_unconverged_result(woody, woody_pull):
    pins, targets = woody_pull
    result = moebius.deform(
        woody.vertices, woody.faces, pins, targets, mode="mc", max_iters=1, check=False
    )
    assert not result.converged and not result.cancelled
    assert result.iterations <= 1
    assert result.vertices.shape == woody.vertices.shape
    with pytest.raises(moebius.ConvergenceError, match="did not converge in 1 iteration") as raised:
        moebius.deform(woody.vertices, woody.faces, pins, targets, mode="mc", max_iters=1)
    assert not isinstance(raised.value, moebius.CancelledError)
    assert not raised.value.result.converged


# ---------------------------------------------------------------------------------------------
# measures, meshes, files and generators


def test_measure_identity_and_similarity(grid):
    vertices, faces = grid
    for deformed in (vertices, similarity_2d(vertices)):
        measures = moebius.measure(vertices, deformed, faces)
        assert measures["quasiconformal"].shape == (len(faces),)
        assert measures["concyclicity"].shape == (len(faces),)
        assert measures["polygon_cross_ratio"].shape == (len(faces),)
        edges = measures["interior_edges"]
        assert edges.ndim == 2 and edges.shape[1] == 2 and edges.dtype.kind == "i"
        assert measures["mc_error"].shape == measures["iap_error"].shape == (len(edges),)
        assert measures["quasiconformal_max"] == pytest.approx(1.0, abs=1e-9)
        assert measures["mc_max"] < 1e-9 and measures["iap_max"] < 1e-9
        assert measures["flipped_faces"] == 0


def test_measure_counts_flips_only_in_the_plane(grid):
    vertices, faces = grid
    mirrored = vertices * [1.0, -1.0, 1.0]
    assert moebius.measure(vertices, mirrored, faces)["flipped_faces"] == len(faces)
    sphere, sphere_faces = moebius.generate.uv_sphere(6, 8)
    assert moebius.measure(sphere, sphere, sphere_faces)["flipped_faces"] is None


def test_measure_checks_shapes(grid):
    vertices, faces = grid
    with pytest.raises(ValueError, match=r"^deformed_vertices"):
        moebius.measure(vertices, vertices[:-1], faces)
    with pytest.raises(ValueError, match=r"^rest_vertices"):
        moebius.measure(vertices[:, :2], vertices, faces)


def test_mesh_topology(grid):
    vertices, faces = grid
    mesh = moebius.Mesh(vertices, faces)
    assert mesh.num_vertices == len(vertices) and mesh.num_faces == len(faces)
    assert mesh.num_components == 1 and mesh.is_triangle_mesh and mesh.is_planar()
    assert np.array_equal(mesh.faces, faces)
    assert mesh.bounding_box_diagonal == pytest.approx(np.sqrt(5.0))
    # Euler: V - E + F = 1 for a disc; interior edges = E - boundary edges.
    assert mesh.num_vertices - mesh.num_edges + mesh.num_faces == 1
    assert len(mesh.interior_edges) == mesh.num_edges - 2 * (6 + 5)
    assert moebius.is_planar(vertices, faces)
    assert np.array_equal(mesh.vertex_fans, np.ones(len(vertices), dtype=np.int64))
    sphere, sphere_faces = moebius.generate.uv_sphere(6, 8)
    assert not moebius.is_planar(sphere, sphere_faces)


def test_vertex_fans_count_pinched_and_unused_vertices():
    # Two triangles touching at vertex 0 only; vertex 5 is used by no face.
    vertices = planar_points(np.array([0, 1, 1j, -1, -1j, 5]))
    mesh = moebius.Mesh(vertices, [[0, 1, 2], [0, 3, 4]])
    assert mesh.vertex_fans.tolist() == [2, 1, 1, 1, 1, 0]


def test_max_pin_error_and_validate_pins(grid, grid_pins):
    vertices, faces = grid
    pins, targets = grid_pins
    assert moebius.max_pin_error(vertices, pins, targets) > 0
    assert moebius.max_pin_error(vertices, pins, vertices[pins]) == 0.0
    merged_pins, merged_targets = moebius.validate_pins(
        vertices, faces, np.append(pins, pins[1]), np.vstack([targets, targets[1]])
    )
    assert np.array_equal(merged_pins, pins)
    assert np.array_equal(merged_targets, targets)


def test_read_obj_and_pins(shared_dir, woody, woody_pull):
    assert woody.vertices.shape == (694, 3) and woody.vertices.dtype == np.float64
    assert woody.faces.shape == (1267, 3) and woody.faces.dtype == np.int64
    vertices, faces, texcoords, face_texcoords = woody
    assert texcoords.shape == (0, 2) and face_texcoords is None
    pins, targets = woody_pull
    assert pins.dtype == np.int64 and targets.shape == (len(pins), 3)


def test_obj_round_trip_keeps_polygons_and_texcoords(tmp_path):
    text = (
        "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 2 1 0\nv 1 1 0\nv 0 1 0\nv 1.5 2 0\n"
        "vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
        "f 1/1 2/2 5/3 6/4\nf 2/1 3/2 4/3 5/4\nf 5/1 4/2 7/3\n"
    )
    obj = moebius.parse_obj(text, "square.obj")
    assert isinstance(obj.faces, list) and [len(face) for face in obj.faces] == [4, 4, 3]
    assert obj.texcoords.shape == (4, 2)
    assert [len(face) for face in obj.face_texcoords] == [4, 4, 3]
    path = tmp_path / "out.obj"
    moved = obj.vertices + [1.0, 2.0, 0.0]
    moebius.write_obj(path, moved, obj.faces, obj.texcoords, obj.face_texcoords)
    back = moebius.read_obj(path)
    np.testing.assert_allclose(back.vertices, moved, rtol=0, atol=1e-12)
    for got, want in zip(back.faces, obj.faces, strict=True):
        assert np.array_equal(got, want)
    for got, want in zip(back.face_texcoords, obj.face_texcoords, strict=True):
        assert np.array_equal(got, want)
    np.testing.assert_allclose(back.texcoords, obj.texcoords)


def test_parse_errors_name_file_and_line(tmp_path):
    with pytest.raises(moebius.ParseError, match=r"^bad\.obj:2: "):
        moebius.parse_obj("v 0 0 0\nv 1 2\n", "bad.obj")
    with pytest.raises(moebius.ParseError, match=r"^pins\.csv:2: "):
        moebius.parse_pins("# index x y z\n0 1 2\n", "pins.csv")
    missing = tmp_path / "missing.obj"
    with pytest.raises(moebius.ParseError, match="missing.obj"):
        moebius.read_obj(missing)


@pytest.mark.parametrize(
    "make, args, vertex_count, face_shape",
    [
        ("triangle_grid", (3, 2), 12, (12, 3)),
        ("quad_grid", (3, 2), 12, (6, 4)),
        ("disc", (2,), 19, None),
        ("random_delaunay", (20, 7), 24, None),
        ("uv_sphere", (4, 6), None, None),
        ("circular_quad_band", (3, 8), None, None),
    ],
)
def test_generators(make, args, vertex_count, face_shape):
    vertices, faces = getattr(moebius.generate, make)(*args)
    assert vertices.ndim == 2 and vertices.shape[1] == 3 and vertices.dtype == np.float64
    assert faces.ndim == 2 and faces.dtype == np.int64
    if vertex_count is not None:
        assert len(vertices) == vertex_count
    if face_shape is not None:
        assert faces.shape == face_shape
    moebius.Mesh(vertices, faces)


@pytest.mark.parametrize("nx, match", [(0, r"^nx"), (2.5, r"^nx"), ("3", r"^nx")])
def test_generator_arguments_are_checked(nx, match):
    with pytest.raises(moebius.InvalidArgumentError, match=match):
        moebius.generate.triangle_grid(nx, 2)
