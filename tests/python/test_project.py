"""Tests of soft pins (`pin_weights`), weighted pin files and `moebius.project`."""

from __future__ import annotations

import math
import threading

import moebius
import numpy as np
import pytest


def _invert(points, centre, radius):
    d = points - centre
    return centre + radius * radius * d / np.sum(d * d, axis=1, keepdims=True)


def _space_moebius(points):
    """A Möbius map of space: two inversions, a scale and a shift."""
    once = _invert(points, np.array([2.1, 0.4, -0.3]), 1.7)
    return 0.8 * _invert(once, np.array([-0.5, 2.4, 0.9]), 2.2) + [0.1, 0.2, -0.4]


def _planar_moebius(points):
    """z -> (a z + b) / (c z + d) in the xy-plane."""
    z = points[:, 0] + 1j * points[:, 1]
    w = ((1.1 + 0.2j) * z + 0.1) / ((0.15 - 0.1j) * z + 1.0)
    return np.column_stack([w.real, w.imag, np.zeros(len(z))])


def _size(points):
    return float(np.linalg.norm(np.ptp(points, axis=0)))


@pytest.fixture(scope="module")
def sphere():
    return moebius.generate.uv_sphere(10, 16)


@pytest.fixture(scope="module")
def disc():
    return moebius.generate.disc(6)


# --- projection --------------------------------------------------------------------------------


@pytest.mark.parametrize("system", ["ed", "cv"])
def test_a_space_moebius_image_is_its_own_projection(sphere, system):
    vertices, faces = sphere
    image = _space_moebius(vertices)
    result = moebius.project(vertices, image, faces, system=system)
    assert result.converged and result.dimension == "3d" and result.system == system
    assert np.abs(result.vertices - image).max() < 1e-8 * _size(image)
    assert result.max_soft_pin_error < 1e-8 * _size(image)
    assert result.rms_soft_pin_error <= result.max_soft_pin_error


def test_a_planar_moebius_image_is_its_own_projection(disc):
    vertices, faces = disc
    image = _planar_moebius(vertices)
    for mode in ("amap", "mc", "iap"):
        result = moebius.project(vertices, image, faces, mode=mode)
        assert result.converged and result.dimension == "2d", mode
        assert np.abs(result.vertices - image).max() < 1e-8 * _size(image), mode


def test_a_stretched_sphere_becomes_metric_conformal(sphere):
    vertices, faces = sphere
    stretched = vertices * [1.5, 1.0, 1.0]
    before = moebius.measure(vertices, stretched, faces)
    result = moebius.project(vertices, stretched, faces, mode="mc")
    assert result.converged and result.mode == "mc"
    after = moebius.measure(vertices, result.vertices, faces)
    assert after["mc_max"] < 1e-7, after["mc_max"]
    assert after["quasiconformal_max"] < before["quasiconformal_max"]
    assert after["quasiconformal_mean"] < before["quasiconformal_mean"]
    distances = np.linalg.norm(result.vertices - stretched, axis=1)
    assert result.max_soft_pin_error == pytest.approx(distances.max(), rel=1e-9)
    assert result.rms_soft_pin_error == pytest.approx(np.sqrt(np.mean(distances**2)), rel=1e-9)
    assert 0 < result.rms_soft_pin_error <= result.max_soft_pin_error
    assert result.max_pin_error == 0.0
    assert result.report["max_soft_pin_error"] == result.max_soft_pin_error
    assert result.report["rms_soft_pin_error"] == result.rms_soft_pin_error


def test_noisy_circular_quads_become_circular_again():
    vertices, faces = moebius.generate.circular_quad_band(5, 16)
    noisy = vertices + np.random.default_rng(3).normal(0.0, 0.01, vertices.shape)
    assert moebius.measure(vertices, noisy, faces)["concyclicity_max"] > 1e-3
    result = moebius.project(vertices, noisy, faces)
    assert moebius.measure(vertices, result.vertices, faces)["concyclicity_max"] < 1e-8
    assert result.max_soft_pin_error < 0.1 * _size(vertices)


def test_a_larger_projection_weight_stays_closer_to_the_shape(sphere):
    vertices, faces = sphere
    stretched = vertices * [1.0, 1.0, 1.4]
    distances = [
        moebius.project(vertices, stretched, faces, weight=w).rms_soft_pin_error
        for w in (0.1, 1.0, 10.0, 100.0)
    ]
    assert distances == sorted(distances, reverse=True), distances


def test_hard_pins_on_top_stay_exact(sphere):
    vertices, faces = sphere
    shape = vertices * [1.0, 1.0, 1.3]
    target = shape[5] + [0.1, 0.0, 0.0]
    result = moebius.project(vertices, shape, faces, pins=[5], targets=[target])
    assert np.array_equal(result.vertices[5], target)
    # Without targets the pins stay where the shape has them.
    held = moebius.project(vertices, shape, faces, pins=[5, 17])
    assert np.array_equal(held.vertices[[5, 17]], shape[[5, 17]])
    assert held.max_pin_error == 0.0


def test_soft_pins_on_top_pull_harder_than_the_shape(sphere):
    vertices, faces = sphere
    shape = vertices * [1.0, 1.0, 1.3]
    target = shape[5] + [0.2, 0.0, 0.0]
    distances = []
    for w in (1.0, 100.0, 10000.0):
        result = moebius.project(
            vertices, shape, faces, pins=[5], targets=[target], pin_weights=[w]
        )
        distances.append(float(np.linalg.norm(result.vertices[5] - target)))
        assert result.max_pin_error == 0.0
    assert distances == sorted(distances, reverse=True), distances


def test_project_reports_progress_and_can_be_cancelled(sphere):
    vertices, faces = sphere
    stretched = vertices * [1.5, 1.0, 1.0]
    seen = []
    result = moebius.project(vertices, stretched, faces, progress=seen.append)
    assert seen and seen[-1]["iteration"] == result.iterations
    with pytest.raises(moebius.CancelledError) as caught:
        moebius.project(vertices, stretched, faces, mode="mc", progress=lambda info: False)
    assert caught.value.result.cancelled
    with pytest.raises(ZeroDivisionError):
        moebius.project(vertices, stretched, faces, progress=lambda info: 1 / 0)


def test_unconverged_projection(sphere):
    vertices, faces = sphere
    stretched = vertices * [1.5, 1.0, 1.0]
    with pytest.raises(moebius.ConvergenceError, match="did not converge in 1 iteration") as err:
        moebius.project(vertices, stretched, faces, mode="mc", max_iters=1)
    assert err.value.result.iterations == 1 and not err.value.result.converged
    result = moebius.project(vertices, stretched, faces, mode="mc", max_iters=1, check=False)
    assert isinstance(result, moebius.DeformResult) and not result.converged


def test_project_releases_the_gil():
    vertices, faces = moebius.generate.uv_sphere(40, 60)
    stretched = vertices * [1.5, 1.0, 1.0]
    counter = [0]
    done = threading.Event()

    def count():
        while not done.is_set():
            counter[0] += 1

    worker = threading.Thread(target=count, daemon=True)
    worker.start()
    try:
        before = counter[0]
        moebius.project(vertices, stretched, faces, mode="mc")
        during = counter[0] - before
    finally:
        done.set()
        worker.join()
    assert during > 1000, during


@pytest.mark.parametrize(
    "change, error, match",
    [
        ({"shape_vertices": "short"}, moebius.InvalidMeshError, "shape_vertices has 145"),
        ({"shape_vertices": "nan"}, moebius.InvalidMeshError, "shape_vertices: vertex 3"),
        ({"shape_vertices": "flat"}, moebius.InvalidMeshError, r"\(n, 3\)"),
        ({"weight": 0.0}, moebius.InvalidArgumentError, "weight must be a finite number > 0"),
        ({"weight": -1.0}, moebius.InvalidArgumentError, "weight"),
        ({"weight": math.inf}, moebius.InvalidArgumentError, "weight"),
        ({"weight": math.nan}, moebius.InvalidArgumentError, "weight"),
        ({"weight": "1"}, moebius.InvalidArgumentError, "weight"),
        ({"targets": [[0, 0, 0]]}, moebius.InvalidPinsError, "targets were given without pins"),
        ({"pins": [400]}, moebius.InvalidPinsError, "pin 0: vertex 400 is out of range"),
        ({"pins": [1, -2]}, moebius.InvalidPinsError, "pin 1: vertex -2 is out of range"),
        ({"pins": [1], "pin_weights": [0.0]}, moebius.InvalidPinsError, r"pin_weights\[0\]"),
        ({"mode": "iap"}, moebius.InvalidArgumentError, "planar"),
        ({"mode": "arap"}, moebius.InvalidArgumentError, "mode"),
        ({"alpha_inv": -1}, moebius.InvalidArgumentError, "alpha_inv"),
        ({"progress": 3}, moebius.InvalidArgumentError, "progress"),
    ],
)
def test_project_rejects_bad_input(sphere, change, error, match):
    vertices, faces = sphere
    shapes = {
        "short": vertices[:-1],
        "nan": np.where(np.arange(len(vertices))[:, None] == 3, np.nan, vertices),
        "flat": vertices[:, :2],
    }
    arguments = {"shape_vertices": "stretched", **change}
    shape = shapes.get(arguments.pop("shape_vertices"), vertices * [1.2, 1.0, 1.0])
    with pytest.raises(error, match=match):
        moebius.project(vertices, shape, faces, **arguments)


def test_project_checks_the_faces_against_the_rest(sphere):
    vertices, faces = sphere
    with pytest.raises(moebius.InvalidMeshError, match="face 0 refers to vertex 900"):
        moebius.project(vertices, vertices, np.array([[0, 1, 900]]))


# --- soft pins in deform -----------------------------------------------------------------------


def _soft_pull(mesh, weight):
    vertices, faces = mesh
    last = len(vertices) - 1
    shift = [0.3, 0.2, 0.4] if np.ptp(vertices[:, 2]) > 0 else [0.4, 0.2, 0.0]
    pins = [0, len(vertices) // 2, last]
    targets = vertices[pins] + [[0, 0, 0], [0, 0, 0], shift]
    return moebius.deform(
        vertices, faces, pins, targets, pin_weights=[math.inf, None, weight]
    ), targets


@pytest.mark.parametrize("mesh", ["disc", "sphere"])
def test_a_larger_weight_never_moves_a_soft_pin_further(mesh, request):
    mesh = request.getfixturevalue(mesh)
    previous = math.inf
    for weight in (0.01, 0.1, 1.0, 10.0, 100.0, 1e4):
        result, targets = _soft_pull(mesh, weight)
        assert result.converged, weight
        assert result.max_pin_error < 1e-12, weight
        distance = float(np.linalg.norm(result.vertices[-1] - targets[-1]))
        assert result.max_soft_pin_error == pytest.approx(distance, rel=1e-9, abs=1e-15)
        assert result.rms_soft_pin_error == pytest.approx(distance, rel=1e-9, abs=1e-15)
        assert result.max_soft_pin_error <= previous * (1 + 1e-9), weight
        previous = result.max_soft_pin_error
    assert previous < 0.05 * np.linalg.norm(targets[-1] - mesh[0][-1])


def test_hard_weights_equal_no_weights(disc):
    vertices, faces = disc
    pins = [0, 10, len(vertices) - 1]
    targets = vertices[pins] + [[0, 0, 0], [0, 0, 0], [0.3, 0.1, 0]]
    plain = moebius.deform(vertices, faces, pins, targets)
    for weights in ([math.inf] * 3, np.full(3, np.inf), [None, None, None]):
        weighted = moebius.deform(vertices, faces, pins, targets, pin_weights=weights)
        assert np.array_equal(plain.vertices, weighted.vertices)
        assert weighted.max_soft_pin_error == 0.0 and weighted.rms_soft_pin_error == 0.0


def test_only_soft_pins_are_a_least_squares_fit(disc):
    vertices, faces = disc
    pins = [0, len(vertices) - 1]
    targets = vertices[pins] + [0.2, 0.0, 0.0]
    result = moebius.deform(vertices, faces, pins, targets, pin_weights=[1.0, 1.0])
    assert result.converged and result.max_pin_error == 0.0
    assert result.max_soft_pin_error < 1e-6  # a translation meets both


@pytest.mark.parametrize(
    "weights, match",
    [
        ([1.0, 0.0, 1.0], r"pin_weights\[1\] \(vertex 10\) is 0; a weight must be positive"),
        ([1.0, 1.0, -2.0], r"pin_weights\[2\] \(vertex 60\) is -2"),
        ([math.nan, 1.0, 1.0], r"pin_weights\[0\] \(vertex 0\) is nan"),
        ([-math.inf, 1.0, 1.0], r"pin_weights\[0\] \(vertex 0\) is -inf"),
        ([1.0, 1.0], "one weight a pin"),
        ([[1.0, 1.0, 1.0]], "1-D"),
        (["a", "b", "c"], "must be numbers"),
        (np.array([True, True, True]), "must be numbers"),
        ("1,1,1", "sequence of numbers"),
    ],
)
def test_bad_weights_name_the_pin(disc, weights, match):
    vertices, faces = disc
    pins = [0, 10, 60]
    with pytest.raises(moebius.InvalidPinsError, match=match):
        moebius.deform(vertices, faces, pins, vertices[pins], pin_weights=weights)


def test_a_vertex_pinned_twice_with_different_weights(disc):
    vertices, faces = disc
    with pytest.raises(moebius.InvalidPinsError, match="different targets or weights"):
        moebius.deform(vertices, faces, [3, 3], vertices[[3, 3]], pin_weights=[1.0, 2.0])
    merged = moebius.validate_pins(vertices, faces, [3, 3], vertices[[3, 3]], [2.0, 2.0])
    assert merged.pins.tolist() == [3] and merged.weights.tolist() == [2.0]


def test_native_weights_are_checked_too(disc):
    vertices, faces = disc
    mesh = moebius._native.Mesh(vertices, *moebius._validate.as_faces(faces))
    with pytest.raises(moebius.InvalidArgumentError, match="one weight a pin"):
        moebius._native.deform(mesh, np.array([0]), vertices[:1], pin_weights=np.ones(2))
    with pytest.raises(moebius.InvalidPinsError, match="not positive"):
        moebius._native.deform(mesh, np.array([0]), vertices[:1], pin_weights=np.zeros(1))


# --- pin files with weights --------------------------------------------------------------------


def test_parse_pins_keeps_the_two_value_unpacking():
    data = moebius.parse_pins("# index x y z [weight]\n0 1 2 3 2.5\n1 0 0 0 hard\n2 4 5 6\n")
    pins, targets = data
    assert pins.tolist() == [0, 1, 2] and targets.shape == (3, 3)
    assert isinstance(data, tuple) and len(data) == 2
    assert data.pins is pins and data.targets is targets
    assert data.weights.dtype == np.float64
    assert data.weights.tolist() == [2.5, math.inf, math.inf]
    assert data.hard.tolist() == [False, True, True]
    assert "1 soft" in repr(data)


def test_read_pins_and_deform_with_the_file_weights(tmp_path, disc):
    vertices, faces = disc
    last = len(vertices) - 1
    path = tmp_path / "pins.csv"
    target = vertices[last] + [0.3, 0.1, 0.0]
    rows = [(0, vertices[0], ""), (last, target, " 5"), (10, vertices[10], " hard")]
    path.write_text("".join(f"{i} {p[0]:.17g} {p[1]:.17g} 0{w}\n" for i, p, w in rows))
    data = moebius.read_pins(path)
    assert data.weights.tolist() == [math.inf, 5.0, math.inf]
    result = moebius.deform(vertices, faces, *data, pin_weights=data.weights)
    assert result.max_pin_error < 1e-12
    assert 0 < result.max_soft_pin_error < 0.3
    hard = moebius.deform(vertices, faces, *data)
    assert np.abs(hard.vertices[last] - target).max() < 1e-12


@pytest.mark.parametrize(
    "line, match",
    [
        ("0 1 2 3 0", "pins.csv:2: weight '0' is not a positive number"),
        ("0 1 2 3 -1", "pins.csv:2: weight '-1'"),
        ("0 1 2 3 soft", "pins.csv:2: weight 'soft'"),
        ("0 1 2 3 inf", "pins.csv:2: weight 'inf'"),
        ("0 1 2 3 1 1", r"pins.csv:2: expected 'index x y z \[weight\]', found 6 fields"),
    ],
)
def test_bad_weights_in_pin_files(line, match):
    with pytest.raises(moebius.ParseError, match=match):
        moebius.parse_pins(f"# pins\n{line}\n", "pins.csv")
