"""Hard pin sets and extreme coordinates (issue 7), through Python and the CLI.

Each case ends with a result whose errors are reported, a typed error, or (CLI) exit 3 with a
message that says what went wrong; never a NaN, a hang or a crash.
"""

import json
import os
import subprocess
from pathlib import Path

import moebius
import numpy as np
import pytest
from moebius import generate

REPO = Path(__file__).resolve().parents[2]
CLI = Path(os.environ.get("MOEBIUS_CLI", REPO / "build" / "bin" / "moebius"))


def run_cli(*args):
    return subprocess.run(
        [str(CLI), *map(str, args)], check=False, capture_output=True, text=True, timeout=300
    )


@pytest.fixture
def disc():
    return generate.disc(6)


def test_neighbours_pinned_to_one_point_name_the_collapsed_pair(disc):
    vertices, faces = disc
    pins = [15, 16, 0]
    targets = vertices[[15, 15, 0]]
    result = moebius.deform(vertices, faces, pins, targets, check=False)
    assert result.degenerate and not result.converged
    assert np.isfinite(result.vertices).all()
    assert result.collapsed_vertices is not None
    assert result.report["degenerate"] is True
    with pytest.raises(moebius.ConvergenceError, match=r"degenerate .* vertices \d+ and \d+"):
        moebius.deform(vertices, faces, pins, targets)


def test_a_regular_result_is_not_degenerate(disc):
    vertices, faces = disc
    result = moebius.deform(vertices, faces, [0, 5], vertices[[0, 5]] + [[0.1, 0, 0], [0, 0, 0]])
    assert not result.degenerate and result.collapsed_vertices is None


@pytest.mark.parametrize("mode", ["amap", "mc", "iap"])
def test_a_single_pin_translates(disc, mode):
    vertices, faces = disc
    shift = np.array([0.3, -0.2, 0.0])
    result = moebius.deform(vertices, faces, [5], vertices[[5]] + shift, mode=mode)
    np.testing.assert_allclose(result.vertices, vertices + shift, rtol=0, atol=1e-12)


@pytest.mark.parametrize("mode", ["amap", "mc"])
def test_pins_far_away_end_finite_within_the_limit(disc, mode):
    vertices, faces = disc
    targets = [[0, 0, 0], [1e6, 0, 0], [0, 1e-6, 0]]
    result = moebius.deform(
        vertices, faces, [0, 5, 17], targets, mode=mode, max_iters=50, check=False
    )
    assert np.isfinite(result.vertices).all()
    assert result.iterations <= 50
    assert result.max_pin_error == 0.0


@pytest.mark.parametrize("scale", [1e-160, 1e160])
def test_coordinates_out_of_range_say_scale(disc, scale):
    vertices, faces = disc
    with pytest.raises(moebius.InvalidMeshError, match="scale the input"):
        moebius.deform(vertices * scale, faces, [0, 7], vertices[[0, 7]] * scale)


def test_a_target_out_of_range_names_the_pin(disc):
    vertices, faces = disc
    with pytest.raises(moebius.InvalidPinsError, match="pin 1"):
        moebius.deform(vertices, faces, [0, 7], [vertices[0], [1e200, 0, 0]])


needs_cli = pytest.mark.skipif(not CLI.is_file(), reason=f"moebius CLI not found at {CLI}")


@needs_cli
def test_cli_exit_3_says_degenerate_and_writes_only_the_report(disc, tmp_path):
    vertices, faces = disc
    moebius.write_obj(tmp_path / "disc.obj", vertices, faces)
    (tmp_path / "pins.csv").write_text(
        "".join(
            f"{i} {float(vertices[j, 0])!r} {float(vertices[j, 1])!r} 0\n"
            for i, j in [(15, 15), (16, 15), (0, 0)]
        )
    )
    out, report = tmp_path / "out.obj", tmp_path / "report.json"
    done = run_cli(
        "deform", tmp_path / "disc.obj", tmp_path / "pins.csv", "-o", out, "--report", report
    )
    assert done.returncode == 3
    assert "degenerate" in done.stderr and "vertices 15 and 16" in done.stderr
    assert not out.exists()
    assert json.loads(report.read_text())["degenerate"] is True


@needs_cli
def test_cli_exit_2_for_coordinates_out_of_range(disc, tmp_path):
    vertices, faces = disc
    moebius.write_obj(tmp_path / "huge.obj", vertices * 1e160, faces)
    (tmp_path / "pins.csv").write_text("0 0 0 0\n")
    out = tmp_path / "out.obj"
    done = run_cli("deform", tmp_path / "huge.obj", tmp_path / "pins.csv", "-o", out)
    assert done.returncode == 2
    assert "scale the input" in done.stderr
    assert not out.exists()


def test_needles_that_stall_the_exact_stage_are_named():
    # A 12 x 12 grid whose middle column sits 1e-6 of a cell from its neighbour: exact MC
    # stalls there, and the error names an edge of those needles.
    vertices, faces = generate.triangle_grid(12, 12)
    column = np.abs(vertices[:, 0] - 0.5) < 1e-12
    needle_x = (5.0 + 1e-6) / 12.0
    vertices[column, 0] = needle_x
    pins = [0, 1, 13, 168]
    targets = vertices[pins].copy()
    targets[3] += [0.1, 0.2, 0.0]
    with pytest.raises(moebius.ConvergenceError) as caught:
        moebius.deform(vertices, faces, pins, targets, mode="mc")
    result = caught.value.result
    i, k = result.worst_edge
    assert abs(vertices[[i, k], 0] - needle_x).min() < 1e-12
    measured = moebius.measure(vertices, result.vertices, faces)
    assert result.worst_error == pytest.approx(measured["mc_max"], rel=1e-12)
    assert f"worst at the edge of vertices {i} and {k}" in str(caught.value)


@pytest.mark.parametrize(("system", "other"), [("cv", "ed"), ("ed", "cv")])
def test_a_space_solve_that_stops_short_suggests_the_other_system(system, other):
    vertices, faces = generate.uv_sphere(6, 10)
    pins = [0, 7, 20]
    targets = vertices[pins].copy()
    targets[1] += [0.3, 0.0, 0.2]
    with pytest.raises(moebius.ConvergenceError) as caught:
        moebius.deform(vertices, faces, pins, targets, mode="mc", system=system, max_iters=2)
    assert caught.value.result.system == system
    assert f"use amap or try system {other}" in str(caught.value)


def test_a_planar_solve_that_stops_short_suggests_no_system(disc):
    vertices, faces = disc
    pins = [0, len(vertices) // 2, len(vertices) - 1]
    targets = vertices[pins].copy()
    targets[1] += [0.3, 0.2, 0.0]
    with pytest.raises(moebius.ConvergenceError) as caught:
        moebius.deform(vertices, faces, pins, targets, mode="mc", max_iters=2)
    assert "or use amap" in str(caught.value)
    assert "try system" not in str(caught.value)


def _flap(faces, face):
    """The four vertices of `face` and a neighbour across one of its edges."""
    corners = set(faces[face].tolist())
    for other in range(len(faces)):
        if other != face and len(corners & set(faces[other].tolist())) == 2:
            return sorted(corners | set(faces[other].tolist()))
    raise AssertionError(f"face {face} has no neighbour")


@pytest.mark.parametrize("system", ["ed", "cv"])
def test_float32_targets_of_pinned_flaps_still_give_exact_mc(system):
    # Blender stores float32: two pinned flaps moved by a similarity close loops of pinned
    # edges whose MC conditions the rounding contradicts by ~1e-8; both systems must still
    # converge (check=True raises otherwise), meet the pins exactly and give the similarity.
    vertices, faces = generate.uv_sphere(12, 18)
    vertices = np.asarray(vertices, float) * [1.0, 0.7, 1.0]
    faces = np.asarray(faces)
    pins = _flap(faces, len(faces) // 3) + _flap(faces, 2 * len(faces) // 3)
    c, s = np.cos(0.4), np.sin(0.4)
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    expected = 1.3 * vertices @ turn.T + [0.2, -0.1, 0.3]
    targets = expected[pins].astype(np.float32).astype(float)
    result = moebius.deform(vertices, faces, pins, targets, mode="mc", system=system)
    assert result.converged
    np.testing.assert_array_equal(result.vertices[pins], targets)
    size = np.linalg.norm(np.ptp(expected, axis=0))
    assert np.abs(result.vertices - expected).max() < 1e-5 * size
