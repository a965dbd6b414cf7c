"""Tests of the `moebius` command-line tool, run as a subprocess.

The binary is MOEBIUS_CLI if set, else <repo>/build/bin/moebius. Most inputs are small planar
grids, UV spheres and cubes written into tmp_path; the real meshes come from <repo>/../shared.
"""

import json
import math
import os
import subprocess
from collections import deque
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
CLI = Path(os.environ.get("MOEBIUS_CLI", REPO / "build" / "bin" / "moebius"))
SHARED = REPO.parent / "shared"
WOODY = SHARED / "meshes" / "woody.obj"
WOODY_PULL = SHARED / "cases" / "woody_pull.csv"
SPOT = SHARED / "meshes" / "spot.obj"
SPOT_PULL = SHARED / "cases" / "spot_pull.csv"

if not CLI.is_file():
    pytest.skip(
        f"moebius CLI not found at {CLI}: build it (cmake --build build) or set MOEBIUS_CLI",
        allow_module_level=True,
    )

needs_shared = pytest.mark.skipif(
    not (WOODY.is_file() and WOODY_PULL.is_file()),
    reason=f"shared test data not found under {SHARED}",
)

needs_spot = pytest.mark.skipif(
    not (SPOT.is_file() and SPOT_PULL.is_file()),
    reason=f"spot.obj or spot_pull.csv not found under {SHARED}",
)

GRID_CELLS = 6
GRID_SIDE = GRID_CELLS + 1
GRID_VERTICES = GRID_SIDE * GRID_SIDE
GRID_FACES = 2 * GRID_CELLS * GRID_CELLS


def run(*args, timeout=300):
    """Runs the CLI with `args` (paths are converted to strings)."""
    return subprocess.run(
        [str(CLI), *map(str, args)], check=False, capture_output=True, text=True, timeout=timeout
    )


def grid_vertices():
    """Vertices of the GRID_CELLS x GRID_CELLS grid in z = 0, row by row."""
    return [(float(i), float(j), 0.0) for j in range(GRID_SIDE) for i in range(GRID_SIDE)]


def grid_triangles():
    """Counter-clockwise triangles (0-based) of the grid, two per cell."""
    triangles = []
    for j in range(GRID_CELLS):
        for i in range(GRID_CELLS):
            a = j * GRID_SIDE + i
            b, c, d = a + 1, a + GRID_SIDE + 1, a + GRID_SIDE
            triangles += [(a, b, c), (a, c, d)]
    return triangles


def write_obj(path, vertices, faces, texcoords=None):
    """Writes an OBJ; with texcoords, vertex v uses texture coordinate v (`f a/a`)."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices]
    if texcoords is not None:
        lines += [f"vt {u!r} {v!r}" for u, v in texcoords]
    for face in faces:
        if texcoords is None:
            lines.append("f " + " ".join(str(v + 1) for v in face))
        else:
            lines.append("f " + " ".join(f"{v + 1}/{v + 1}" for v in face))
    path.write_text("\n".join(lines) + "\n")
    return path


def write_grid(path, texcoords=False):
    vertices = grid_vertices()
    uv = [(x / GRID_CELLS, y / GRID_CELLS) for x, y, _ in vertices] if texcoords else None
    return write_obj(path, vertices, grid_triangles(), uv)


def write_pins(path, pins):
    """Writes (index, (x, y, z)) pins in the `index x y z` format."""
    lines = ["# index x y z"] + [f"{index} {x!r} {y!r} {z!r}" for index, (x, y, z) in pins]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_obj(path):
    """Vertex positions, texture coordinates and faces (lists of `v/vt` token strings)."""
    vertices, texcoords, faces = [], [], []
    for line in Path(path).read_text().splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append(tuple(float(value) for value in fields[1:4]))
        elif fields[0] == "vt":
            texcoords.append(tuple(float(value) for value in fields[1:3]))
        elif fields[0] == "f":
            faces.append(fields[1:])
    return vertices, texcoords, faces


def face_indices(faces):
    """Faces as tuples of (vertex, texcoord or None), 1-based as in the file."""
    result = []
    for face in faces:
        corners = []
        for token in face:
            parts = token.split("/")
            texcoord = int(parts[1]) if len(parts) > 1 and parts[1] else None
            corners.append((int(parts[0]), texcoord))
        result.append(tuple(corners))
    return result


def uv_sphere(stacks, slices):
    """Unit sphere: vertex 0 the north pole, `stacks - 1` rings of `slices`, the south pole last.

    Returns (vertices, triangles) with outward, consistently oriented triangles.
    """
    vertices = [(0.0, 0.0, 1.0)]
    for ring in range(1, stacks):
        polar = math.pi * ring / stacks
        for step in range(slices):
            azimuth = 2 * math.pi * step / slices
            vertices.append(
                (
                    math.sin(polar) * math.cos(azimuth),
                    math.sin(polar) * math.sin(azimuth),
                    math.cos(polar),
                )
            )
    south = len(vertices)
    vertices.append((0.0, 0.0, -1.0))

    def ring_vertex(ring, step):
        return 1 + (ring - 1) * slices + step % slices

    triangles = [(0, ring_vertex(1, s), ring_vertex(1, s + 1)) for s in range(slices)]
    for ring in range(1, stacks - 1):
        for s in range(slices):
            a, b = ring_vertex(ring, s), ring_vertex(ring + 1, s)
            c, d = ring_vertex(ring + 1, s + 1), ring_vertex(ring, s + 1)
            triangles += [(a, b, c), (a, c, d)]
    last = stacks - 1
    triangles += [(ring_vertex(last, s + 1), ring_vertex(last, s), south) for s in range(slices)]
    return vertices, triangles


def cube():
    """Unit cube: 8 vertices, 6 outward quads."""
    vertices = [(float(x), float(y), float(z)) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return vertices, quads


def similarity_3d(point):
    """A fixed rotation (0.7 rad about (1, 2, 2) / 3), scale 1.3 and translation."""
    axis = (1 / 3, 2 / 3, 2 / 3)
    cos, sin = math.cos(0.7), math.sin(0.7)
    along = sum(a * p for a, p in zip(axis, point, strict=True))
    cross = (
        axis[1] * point[2] - axis[2] * point[1],
        axis[2] * point[0] - axis[0] * point[2],
        axis[0] * point[1] - axis[1] * point[0],
    )
    shift = (0.3, -1.0, 2.0)
    return tuple(
        1.3 * (p * cos + c * sin + a * along * (1 - cos)) + t
        for p, c, a, t in zip(point, cross, axis, shift, strict=True)
    )


def ring_distances(vertex_count, faces, sources):
    """Fewest face-neighbour steps from any source to each vertex (None: unreachable)."""
    neighbours = [set() for _ in range(vertex_count)]
    for face in faces:
        for v in face:
            neighbours[v].update(u for u in face if u != v)
    distance = [None] * vertex_count
    queue = deque(sources)
    for source in sources:
        distance[source] = 0
    while queue:
        v = queue.popleft()
        for u in neighbours[v]:
            if distance[u] is None:
                distance[u] = distance[v] + 1
                queue.append(u)
    return distance


SPHERE_STACKS, SPHERE_SLICES = 10, 16


@pytest.fixture
def sphere(tmp_path):
    return write_obj(tmp_path / "sphere.obj", *uv_sphere(SPHERE_STACKS, SPHERE_SLICES))


@pytest.fixture
def sphere_pull(tmp_path):
    """North pole pulled sideways and up, three equator vertices held."""
    vertices, _ = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    middle = 1 + (SPHERE_STACKS // 2 - 1) * SPHERE_SLICES
    held = [middle, middle + SPHERE_SLICES // 3, middle + 2 * SPHERE_SLICES // 3]
    pins = [(0, (0.2, 0.0, 1.3))] + [(v, vertices[v]) for v in held]
    return write_pins(tmp_path / "sphere_pins.csv", pins)


@pytest.fixture
def grid(tmp_path):
    return write_grid(tmp_path / "grid.obj")


@pytest.fixture
def grid_pins(tmp_path):
    """Three pins: two bottom corners fixed, the top-right corner pulled."""
    top_right = GRID_VERTICES - 1
    return write_pins(
        tmp_path / "pins.csv",
        [(0, (0.0, 0.0, 0.0)), (GRID_CELLS, (6.0, 0.0, 0.0)), (top_right, (7.0, 6.5, 0.0))],
    )


def assert_bad_input(result, *fragments, output=None):
    """Exit 2, an error on stderr naming every fragment, and no output file."""
    assert result.returncode == 2, result.stderr
    assert "error" in result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)
    assert "Traceback" not in result.stderr and "terminate" not in result.stderr
    if output is not None:
        assert not Path(output).exists()


# --- usage -------------------------------------------------------------------------------------


def test_help_exits_zero():
    for flag in ("--help", "-h"):
        result = run(flag)
        assert result.returncode == 0
        assert "moebius deform REST.obj PINS.csv -o OUT.obj" in result.stdout
        assert "moebius measure" in result.stdout


def test_help_documents_report_on_non_convergence():
    assert "written even when the solver does not converge" in run("--help").stdout


def test_command_help_exits_zero():
    result = run("deform", "--help")
    assert result.returncode == 0
    assert "--max-iters" in result.stdout


def test_help_documents_the_space_options():
    text = run("deform", "--help").stdout
    for fragment in ("--system auto|cv|ed", "--region-rings K", "--region FILE", "triangle"):
        assert fragment in text, fragment


def test_no_arguments_exits_two_with_usage():
    result = run()
    assert result.returncode == 2
    assert "usage" in result.stderr


def test_version():
    result = run("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == "moebius 0.1.0"


def test_unknown_command():
    assert_bad_input(run("frobnicate"), "frobnicate", "--help")


# --- bad input to deform -----------------------------------------------------------------------


def test_missing_rest_file(tmp_path, grid_pins):
    out = tmp_path / "out.obj"
    missing = tmp_path / "missing.obj"
    assert_bad_input(run("deform", missing, grid_pins, "-o", out), "missing.obj", output=out)


def test_missing_pins_file(tmp_path, grid):
    out = tmp_path / "out.obj"
    missing = tmp_path / "missing.csv"
    assert_bad_input(run("deform", grid, missing, "-o", out), "missing.csv", output=out)


def test_malformed_obj_line(tmp_path, grid_pins):
    lines = write_grid(tmp_path / "grid.obj").read_text().splitlines()
    lines[4] = "v 4.0 abc 0.0"
    broken = tmp_path / "broken.obj"
    broken.write_text("\n".join(lines) + "\n")
    out = tmp_path / "out.obj"
    # Line 5 (1-based) holds the bad vertex.
    assert_bad_input(run("deform", broken, grid_pins, "-o", out), "broken.obj:5", output=out)


def test_face_index_out_of_range(tmp_path, grid_pins):
    faces = grid_triangles()
    faces[3] = (faces[3][0], faces[3][1], 998)
    bad = write_obj(tmp_path / "badface.obj", grid_vertices(), faces)
    out = tmp_path / "out.obj"
    result = run("deform", bad, grid_pins, "-o", out)
    assert_bad_input(result, "badface.obj", output=out)
    # The message names the OBJ line of the face or the face itself.
    face_line = GRID_VERTICES + 4
    assert f"badface.obj:{face_line}" in result.stderr or "face 3" in result.stderr


def test_pin_index_out_of_range(tmp_path, grid):
    pins = write_pins(tmp_path / "pins.csv", [(0, (0.0, 0.0, 0.0)), (900, (1.0, 1.0, 0.0))])
    out = tmp_path / "out.obj"
    assert_bad_input(run("deform", grid, pins, "-o", out), "pins.csv", "pin 1", "900", output=out)


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_pin(tmp_path, grid, value):
    pins = tmp_path / "pins.csv"
    pins.write_text(f"# index x y z\n0 0 0 0\n12 {value} 1 0\n")
    out = tmp_path / "out.obj"
    result = run("deform", grid, pins, "-o", out)
    assert_bad_input(result, "pins.csv", output=out)
    # Either the parser names line 3 or the pin check names the pin and its vertex.
    assert "pins.csv:3" in result.stderr or ("pin 1" in result.stderr and "12" in result.stderr)


def test_vertex_pinned_twice_with_different_targets(tmp_path, grid):
    pins = write_pins(
        tmp_path / "pins.csv",
        [(0, (0.0, 0.0, 0.0)), (17, (3.0, 2.0, 0.0)), (17, (3.5, 2.0, 0.0))],
    )
    out = tmp_path / "out.obj"
    assert_bad_input(run("deform", grid, pins, "-o", out), "pins.csv", "17", output=out)


def test_malformed_pin_line(tmp_path, grid):
    pins = tmp_path / "pins.csv"
    pins.write_text("0 0 0 0\n\n# comment\n5 1 two 0\n")
    out = tmp_path / "out.obj"
    assert_bad_input(run("deform", grid, pins, "-o", out), "pins.csv:4", output=out)


def test_unknown_option(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    result = run("deform", grid, grid_pins, "-o", out, "--frobnicate")
    assert_bad_input(result, "--frobnicate", "--help", output=out)


def test_missing_output_option(tmp_path, grid, grid_pins):
    assert_bad_input(run("deform", grid, grid_pins), "-o")


def test_missing_option_value(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    assert_bad_input(run("deform", grid, grid_pins, "-o", out, "--mode"), "--mode", output=out)


def test_extra_positional_argument(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    assert_bad_input(run("deform", grid, grid_pins, "extra", "-o", out), "extra", output=out)


@pytest.mark.parametrize(
    ("option", "value"),
    [
        ("--mode", "fast"),
        ("--dim", "4"),
        ("--max-iters", "-1"),
        ("--max-iters", "0"),
        ("--max-iters", "2.5"),
        ("--max-iters", "many"),
        ("--tolerance", "abc"),
        ("--tolerance", "0"),
        ("--tolerance", "-1e-8"),
        ("--tolerance", "nan"),
        ("--alpha-inv", "-0.1"),
        ("--alpha-inv", "inf"),
        ("--alpha-inv", ""),
        ("--system", "fast"),
        ("--system", "ED"),
        ("--region-rings", "-1"),
        ("--region-rings", "1.5"),
        ("--region-rings", "two"),
        ("--region-rings", ""),
    ],
)
def test_bad_option_value(tmp_path, grid, grid_pins, option, value):
    out = tmp_path / "out.obj"
    result = run("deform", grid, grid_pins, "-o", out, option, value)
    assert_bad_input(result, option, output=out)
    assert f"'{value}'" in result.stderr


def test_non_planar_mesh_with_dim_2(tmp_path):
    # A closed octahedron: no plane holds its vertices.
    vertices = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
    faces = [
        (0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4),
        (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5),
    ]  # fmt: skip
    mesh = write_obj(tmp_path / "octahedron.obj", vertices, faces)
    pins = write_pins(tmp_path / "pins.csv", [(4, (0.0, 0.0, 1.5)), (5, (0.0, 0.0, -1.0))])
    out = tmp_path / "out.obj"
    result = run("deform", mesh, pins, "-o", out, "--dim", "2")
    assert_bad_input(result, "octahedron.obj", "planar", output=out)


def test_failure_keeps_existing_output(tmp_path, grid):
    pins = write_pins(tmp_path / "pins.csv", [(900, (1.0, 1.0, 0.0))])
    out = tmp_path / "out.obj"
    out.write_text("previous result\n")
    assert run("deform", grid, pins, "-o", out).returncode == 2
    assert out.read_text() == "previous result\n"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["grid.obj", "out.obj", "pins.csv"]


# --- successful deformations -------------------------------------------------------------------


def test_planar_grid_deform(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    result = run("deform", grid, grid_pins, "-o", out, "--dim", "2")
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"deformed {GRID_VERTICES} vertices (2D, amap)")
    vertices, _, faces = read_obj(out)
    _, _, rest_faces = read_obj(grid)
    assert len(vertices) == GRID_VERTICES
    assert face_indices(faces) == face_indices(rest_faces)
    assert all(math.isfinite(c) for vertex in vertices for c in vertex)
    assert vertices[GRID_VERTICES - 1] == pytest.approx((7.0, 6.5, 0.0), abs=1e-9)
    assert not list(tmp_path.glob("*.tmp*"))


def test_similarity_pins_give_the_similarity(tmp_path, grid):
    angle, scale, shift = 0.7, 1.5, (2.0, -3.0)
    cos, sin = math.cos(angle), math.sin(angle)

    def similarity(point):
        x, y, _ = point
        return (
            scale * (cos * x - sin * y) + shift[0],
            scale * (sin * x + cos * y) + shift[1],
            0.0,
        )

    rest = grid_vertices()
    pinned = [0, GRID_CELLS, GRID_VERTICES - 4]
    pins = write_pins(tmp_path / "pins.csv", [(v, similarity(rest[v])) for v in pinned])
    out = tmp_path / "out.obj"
    result = run("deform", grid, pins, "-o", out)
    assert result.returncode == 0, result.stderr
    vertices, _, _ = read_obj(out)
    for vertex, expected in zip(vertices, map(similarity, rest), strict=True):
        assert vertex == pytest.approx(expected, abs=1e-6)


def test_path_end_skips_the_end_phase_and_keeps_the_exactness(tmp_path, grid, grid_pins):
    phases = {}
    for flags in ((), ("--path-end",)):
        out = tmp_path / "out.obj"
        report_path = tmp_path / "report.json"
        result = run(
            "deform", grid, grid_pins, "-o", out, "--mode", "mc", "--report", report_path, *flags
        )
        assert result.returncode == 0, result.stderr
        report = json.loads(report_path.read_text())
        assert report["converged"] is True and report["max_constraint_error"] < 1e-10
        phases[flags] = [entry["kkt"] for entry in report["history"]]
    assert any(phases[()]) and not any(phases[("--path-end",)])
    assert "--path-end" in run("deform", "--help").stdout


def test_report_has_required_keys(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", grid, grid_pins, "-o", out, "--mode", "mc", "--report", report_path)
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    for key in (
        "iterations",
        "seconds",
        "converged",
        "energy",
        "max_constraint_error",
        "max_pin_error",
        "mode",
        "dimension",
        "vertices",
        "faces",
        "history",
    ):
        assert key in report, key
    assert report["converged"] is True
    assert report["mode"] == "mc"
    assert report["dimension"] == "2d"
    assert report["system"] is None
    assert report["region_rings"] is None
    assert report["worst_edge"] is None and report["worst_error"] is None
    assert report["vertices"] == GRID_VERTICES
    assert report["faces"] == GRID_FACES
    assert report["history"]
    for step in report["history"]:
        assert set(step) >= {"iteration", "energy", "constraint_error", "alpha", "eta"}
    assert report["max_pin_error"] < 1e-9


def test_texture_coordinates_survive(tmp_path, grid_pins):
    textured = write_grid(tmp_path / "textured.obj", texcoords=True)
    out = tmp_path / "out.obj"
    assert run("deform", textured, grid_pins, "-o", out).returncode == 0
    _, rest_texcoords, rest_faces = read_obj(textured)
    _, texcoords, faces = read_obj(out)
    assert texcoords == pytest.approx(rest_texcoords)
    assert all("/" in token for face in faces for token in face)
    assert face_indices(faces) == face_indices(rest_faces)


@needs_shared
def test_woody_metric_conformal(tmp_path):
    out = tmp_path / "woody_mc.obj"
    result = run("deform", WOODY, WOODY_PULL, "-o", out, "--mode", "mc")
    assert result.returncode == 0, result.stderr
    measured = run("measure", WOODY, out, "--json")
    assert measured.returncode == 0, measured.stderr
    measures = json.loads(measured.stdout)
    assert measures["mc_max"] < 1e-7
    assert measures["faces"] == 1267


@needs_shared
def test_not_converged_exits_three_and_writes_only_the_report(tmp_path):
    out = tmp_path / "woody_mc.obj"
    report_path = tmp_path / "report.json"
    result = run(
        "deform", WOODY, WOODY_PULL, "-o", out, "--mode", "mc", "--max-iters", "1",
        "--report", report_path,
    )  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert "did not converge" in result.stderr
    assert "constraint error" in result.stderr
    assert not out.exists()
    report = json.loads(report_path.read_text())
    assert report["converged"] is False
    assert report["iterations"] <= 1
    # The report and the message name the edge furthest from MC.
    i, k = report["worst_edge"]
    assert report["worst_face"] is None and report["worst_error"] > 1e-10
    assert f"worst at the edge of vertices {i} and {k}" in result.stderr


# --- space (3D) deformations -------------------------------------------------------------------


def similarity_pins(path, vertices, pinned):
    return write_pins(path, [(v, similarity_3d(vertices[v])) for v in pinned])


@pytest.mark.parametrize("system", ["cv", "ed"])
def test_space_similarity_pins_give_the_similarity(tmp_path, sphere, system):
    vertices, _ = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    # Both poles and two equator vertices a quarter turn apart: no plane holds them.
    equator = 1 + (SPHERE_STACKS // 2 - 1) * SPHERE_SLICES
    pinned = [0, len(vertices) - 1, equator, equator + SPHERE_SLICES // 4]
    pins = similarity_pins(tmp_path / "pins.csv", vertices, pinned)
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", sphere, pins, "-o", out, "--system", system, "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(
        f"deformed {len(vertices)} vertices (3D, amap, {system.upper()} system)"
    )
    report = json.loads(report_path.read_text())
    assert report["dimension"] == "3d" and report["system"] == system
    assert report["region_rings"] is None
    deformed, _, _ = read_obj(out)
    for vertex, expected in zip(deformed, map(similarity_3d, vertices), strict=True):
        assert vertex == pytest.approx(expected, abs=1e-6)


# auto and cv use corner variables on quads; ed solves them on request.
@pytest.mark.parametrize("system, used", [("auto", "cv"), ("cv", "cv"), ("ed", "ed")])
def test_quad_cube_is_solved_by_the_chosen_system(tmp_path, system, used):
    vertices, quads = cube()
    mesh = write_obj(tmp_path / "cube.obj", vertices, quads)
    pins = similarity_pins(tmp_path / "pins.csv", vertices, [0, 3, 5, 6])
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", mesh, pins, "-o", out, "--system", system, "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert f"(3D, amap, {used.upper()} system)" in result.stdout
    assert json.loads(report_path.read_text())["system"] == used
    deformed, _, faces = read_obj(out)
    assert [len(face) for face in faces] == [4] * 6
    for vertex, expected in zip(deformed, map(similarity_3d, vertices), strict=True):
        assert vertex == pytest.approx(expected, abs=1e-6)


def test_intersection_angle_mode_is_planar_only(tmp_path, sphere, sphere_pull):
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--mode", "iap")
    assert_bad_input(result, "sphere.obj", "planar only", output=out)


def test_system_is_ignored_by_planar_solves(tmp_path, grid, grid_pins):
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", grid, grid_pins, "-o", out, "--system", "cv", "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(f"deformed {GRID_VERTICES} vertices (2D, amap) in")
    assert json.loads(report_path.read_text())["system"] is None


@pytest.mark.parametrize("system", ["cv", "ed"])
def test_space_metric_conformal_on_a_sphere(tmp_path, sphere, sphere_pull, system):
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--mode", "mc", "--system", system)
    assert result.returncode == 0, result.stderr
    measures = json.loads(run("measure", sphere, out, "--json").stdout)
    assert measures["mc_max"] < 1e-7
    assert measures["flipped_faces"] is None


@needs_spot
def test_spot_metric_conformal(tmp_path):
    out = tmp_path / "spot_mc.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", SPOT, SPOT_PULL, "-o", out, "--mode", "mc", "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert "(3D, mc, ED system)" in result.stdout
    report = json.loads(report_path.read_text())
    assert report["dimension"] == "3d" and report["system"] == "ed"
    assert report["max_pin_error"] < 1e-9
    measured = run("measure", SPOT, out, "--json")
    assert measured.returncode == 0, measured.stderr
    assert json.loads(measured.stdout)["mc_max"] < 1e-7


# --- region solves -----------------------------------------------------------------------------


def test_region_rings_leave_far_vertices_exactly_unchanged(tmp_path, sphere, sphere_pull):
    rest, _, _ = read_obj(sphere)
    _, triangles = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    pinned = [int(line.split()[0]) for line in sphere_pull.read_text().splitlines()[1:]]
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("deform", sphere, sphere_pull, "-o", out, "--region-rings", "2",
                 "--report", report_path)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert json.loads(report_path.read_text())["region_rings"] == 2
    deformed, _, _ = read_obj(out)
    distance = ring_distances(len(rest), triangles, pinned)
    far = [v for v in range(len(rest)) if distance[v] > 2]
    near = [v for v in range(len(rest)) if 0 < distance[v] <= 2]
    assert far and near
    # Shortest round-trip printing both ways: an unmoved vertex reads back bit for bit.
    assert all(deformed[v] == rest[v] for v in far)
    assert any(deformed[v] != rest[v] for v in near)


def test_region_file_limits_the_moving_vertices(tmp_path, sphere, sphere_pull):
    rest, _, _ = read_obj(sphere)
    # The pole cap: the north pole and its first three rings, listed with comments.
    cap = list(range(1 + 3 * SPHERE_SLICES))
    pinned = [int(line.split()[0]) for line in sphere_pull.read_text().splitlines()[1:]]
    region = tmp_path / "region.txt"
    region.write_text(
        "# the moving cap\n"
        + "\n".join(" ".join(map(str, cap[i : i + 5])) for i in range(0, len(cap), 5))
        + "  # end of the cap\n"
    )
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--region", region)
    assert result.returncode == 0, result.stderr
    deformed, _, _ = read_obj(out)
    assert all(deformed[v] == rest[v] for v in range(len(rest)) if v not in cap)
    assert any(deformed[v] != rest[v] for v in cap if v not in pinned)


def test_pin_outside_the_region_must_stay(tmp_path, sphere, sphere_pull):
    region = tmp_path / "region.txt"
    region.write_text("40 41 42\n")
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--region", region)
    assert_bad_input(result, "sphere_pins.csv", "vertex 0", "outside the region", output=out)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("0 1 2\n# a comment\n3 x 5\n", "region.txt:3"),
        ("4\n-1\n", "region.txt:2"),
        ("0 1\n\n2 1.5\n", "region.txt:3"),
        ("0,1,2\n", "region.txt:1"),
        ("0\n1\n99999 # too large\n", "region.txt:3"),
        ("99999999999999999999999\n", "region.txt:1"),
        ("# only a comment\n\n", "no vertex index"),
    ],
)
def test_bad_region_file(tmp_path, sphere, sphere_pull, text, fragment):
    region = tmp_path / "region.txt"
    region.write_text(text)
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--region", region)
    assert_bad_input(result, fragment, output=out)


def test_missing_region_file(tmp_path, sphere, sphere_pull):
    out = tmp_path / "out.obj"
    result = run("deform", sphere, sphere_pull, "-o", out, "--region", tmp_path / "none.txt")
    assert_bad_input(result, "none.txt", output=out)


# --- measure -----------------------------------------------------------------------------------


def test_measure_identical_shapes(tmp_path, grid):
    result = run("measure", grid, grid, "--json")
    assert result.returncode == 0, result.stderr
    measures = json.loads(result.stdout)
    assert set(measures) >= {
        "quasiconformal_max",
        "quasiconformal_mean",
        "mc_max",
        "mc_mean",
        "iap_max",
        "iap_mean",
        "concyclicity_max",
        "polygon_cross_ratio_max",
        "flipped_faces",
        "interior_edges",
        "faces",
    }
    assert measures["quasiconformal_max"] == pytest.approx(1.0, abs=1e-9)
    assert measures["mc_max"] == pytest.approx(0.0, abs=1e-9)
    assert measures["iap_max"] == pytest.approx(0.0, abs=1e-9)
    assert measures["flipped_faces"] == 0
    assert measures["faces"] == GRID_FACES
    # Interior edges of the grid: all edges minus the 4 * GRID_CELLS on the boundary.
    edges = 2 * GRID_CELLS * GRID_SIDE + GRID_CELLS * GRID_CELLS
    assert measures["interior_edges"] == edges - 4 * GRID_CELLS


def test_measure_table(tmp_path, grid):
    result = run("measure", grid, grid)
    assert result.returncode == 0, result.stderr
    for name in (
        "quasiconformal",
        "metric_conformal",
        "intersection_angle",
        "concyclicity",
        "polygon_cross_ratio",
        "flipped_faces",
    ):
        assert name in result.stdout


def test_measure_different_vertex_count(tmp_path, grid):
    vertices = grid_vertices() + [(9.0, 9.0, 0.0)]
    other = write_obj(tmp_path / "other.obj", vertices, grid_triangles())
    assert_bad_input(run("measure", grid, other), "other.obj", "vertices")


def test_measure_different_face(tmp_path, grid):
    faces = grid_triangles()
    faces[5] = (faces[5][1], faces[5][2], faces[5][0])
    other = write_obj(tmp_path / "other.obj", grid_vertices(), faces)
    assert_bad_input(run("measure", grid, other), "other.obj", "face 5")


# --- interpolate -------------------------------------------------------------------------------


def bbox_diagonal(vertices):
    lows = [min(v[axis] for v in vertices) for axis in range(3)]
    highs = [max(v[axis] for v in vertices) for axis in range(3)]
    return math.dist(lows, highs)


def max_deviation(first, second):
    assert len(first) == len(second)
    return max(
        abs(a - b) for p, q in zip(first, second, strict=True) for a, b in zip(p, q, strict=True)
    )


@pytest.fixture
def grid_pair(tmp_path):
    """A textured grid and its deformation by the CLI (three corners held, one dragged)."""
    rest = write_grid(tmp_path / "a.obj", texcoords=True)
    top_right = GRID_VERTICES - 1
    pins = write_pins(
        tmp_path / "pair_pins.csv",
        [
            (0, (0.0, 0.0, 0.0)),
            (GRID_CELLS, (6.0, 0.0, 0.0)),
            (top_right - GRID_CELLS, (0.0, 6.0, 0.0)),
            (top_right, (7.0, 6.5, 0.0)),
        ],
    )
    moved = tmp_path / "b.obj"
    done = run("deform", rest, pins, "-o", moved)
    assert done.returncode == 0, done.stderr
    return rest, moved


@pytest.fixture
def sphere_pair(tmp_path, sphere, sphere_pull):
    moved = tmp_path / "sphere_b.obj"
    done = run("deform", sphere, sphere_pull, "-o", moved)
    assert done.returncode == 0, done.stderr
    return sphere, moved


@pytest.mark.parametrize("pair", ["grid_pair", "sphere_pair"])
def test_interpolate_reproduces_the_end_poses(tmp_path, pair, request):
    first, second = request.getfixturevalue(pair)
    a_vertices, a_texcoords, a_faces = read_obj(first)
    b_vertices = read_obj(second)[0]
    scale = bbox_diagonal(a_vertices)
    for t, expected in (("0", a_vertices), ("1", b_vertices)):
        for mc in ([], ["--mc"]):
            out = tmp_path / f"out_{t}.obj"
            done = run("interpolate", first, second, "-o", out, "--t", t, *mc)
            assert done.returncode == 0, done.stderr
            vertices, texcoords, faces = read_obj(out)
            assert max_deviation(vertices, expected) <= 1e-8 * scale, (t, mc)
            # A's vertex order, faces and texture coordinates.
            assert texcoords == a_texcoords and faces == a_faces


def test_interpolate_keeps_texture_coordinates(tmp_path, grid_pair):
    out = tmp_path / "half.obj"
    done = run("interpolate", *grid_pair, "-o", out, "--t", "0.5")
    assert done.returncode == 0, done.stderr
    assert "t = 0.5" in done.stdout and str(out) in done.stdout
    _, a_texcoords, a_faces = read_obj(grid_pair[0])
    vertices, texcoords, faces = read_obj(out)
    assert len(vertices) == GRID_VERTICES and len(texcoords) == GRID_VERTICES
    assert texcoords == a_texcoords
    assert face_indices(faces) == face_indices(a_faces)
    assert all(corner[1] is not None for face in face_indices(faces) for corner in face)


@pytest.mark.parametrize("t", ["-0.5", "1.5"])
def test_interpolate_extrapolates(tmp_path, grid_pair, t):
    out = tmp_path / "far.obj"
    done = run("interpolate", *grid_pair, "-o", out, "--t", t)
    assert done.returncode == 0, done.stderr
    vertices = read_obj(out)[0]
    assert len(vertices) == GRID_VERTICES
    assert all(math.isfinite(c) for v in vertices for c in v)
    for end in grid_pair:
        assert max_deviation(vertices, read_obj(end)[0]) > 0.01


def test_interpolate_several_times_share_one_run(tmp_path, grid_pair):
    done = run("interpolate", *grid_pair, "-o", tmp_path / "seq_{i}.obj", "--t", "0,0.25,1.5")
    assert done.returncode == 0, done.stderr
    for i, t in enumerate(("0", "0.25", "1.5")):
        single = tmp_path / f"single_{i}.obj"
        assert run("interpolate", *grid_pair, "-o", single, "--t", t).returncode == 0
        assert max_deviation(read_obj(tmp_path / f"seq_{i}.obj")[0], read_obj(single)[0]) < 1e-9
    done = run("interpolate", *grid_pair, "-o", tmp_path / "at_{t}.obj", "--t=-0.5,0.5")
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "at_-0.5.obj").is_file() and (tmp_path / "at_0.5.obj").is_file()


def test_interpolate_several_times_need_a_pattern(tmp_path, grid_pair):
    out = tmp_path / "out.obj"
    result = run("interpolate", *grid_pair, "-o", out, "--t", "0,1")
    assert_bad_input(result, "{t}", "{i}", output=out)
    result = run("interpolate", *grid_pair, "-o", tmp_path / "o_{t}.obj", "--t", "1,1.0")
    assert_bad_input(result, "o_1.obj", "{i}")
    assert not (tmp_path / "o_1.obj").exists()
    assert_bad_input(run("interpolate", *grid_pair, "-o", out, "--t", "0.5,"), "--t", output=out)


def test_interpolate_report(tmp_path, grid_pair):
    out, report = tmp_path / "half.obj", tmp_path / "report.json"
    done = run("interpolate", *grid_pair, "-o", out, "--t", "0.5", "--mc", "--report", report)
    assert done.returncode == 0, done.stderr
    data = json.loads(report.read_text())
    for key in ("iterations", "seconds", "converged", "energy", "max_constraint_error"):
        assert key in data, key
    assert "max_pin_error" in data and data["max_pin_error"] is None
    assert data["converged"] is True and data["t"] == 0.5 and data["mc"] is True
    assert data["dimension"] == "2d" and data["vertices"] == GRID_VERTICES
    assert data["faces"] == GRID_FACES and data["extraction_iterations"] == 0
    assert data["extraction_seconds"] >= 0 and data["max_constraint_error"] <= 1e-10
    assert data["from"] == str(grid_pair[0]) and data["to"] == str(grid_pair[1])
    assert data["error_log_modulus_max"] > 0 and data["error_angle_max"] >= 0
    (sample,) = data["samples"]
    assert sample["t"] == 0.5 and sample["output"] == str(out) and sample["converged"]
    assert sample["iterations"] == data["iterations"]
    several = tmp_path / "several.json"
    done = run(
        "interpolate", *grid_pair, "-o", tmp_path / "s{i}.obj", "--t", "0,1", "--report", several
    )
    assert done.returncode == 0, done.stderr
    data = json.loads(several.read_text())
    assert data["t"] == [0, 1] and [s["t"] for s in data["samples"]] == [0, 1]
    assert [s["output"] for s in data["samples"]] == [str(tmp_path / f"s{i}.obj") for i in (0, 1)]
    assert data["iterations"] == sum(s["iterations"] for s in data["samples"])


def test_interpolate_space_pair(tmp_path, sphere_pair):
    report = tmp_path / "report.json"
    out = tmp_path / "half.obj"
    done = run("interpolate", *sphere_pair, "-o", out, "--t", "0.5", "--report", report)
    assert done.returncode == 0, done.stderr
    assert json.loads(report.read_text())["dimension"] == "3d"
    assert "3D" in done.stdout
    result = run("interpolate", *sphere_pair, "-o", out, "--t", "0.5", "--dim", "2")
    assert result.returncode == 2 and "error" in result.stderr


def test_interpolate_not_converged_exits_three(tmp_path, sphere_pair):
    out, report = tmp_path / "out_{i}.obj", tmp_path / "report.json"
    arguments = ["--t", "0.25,0.5", "--mc", "--max-iters", "1", "--report", report]
    done = run("interpolate", *sphere_pair, "-o", out, *arguments)
    if done.returncode == 0:
        pytest.skip("one iteration was enough for this pair")
    assert done.returncode == 3, done.stderr
    # The wording of Python's ConvergenceError (the native failureMessage), then what was kept.
    assert "moebius: error: the reconstruction at t = " in done.stderr
    assert "did not converge in 1 iteration (max constraint error " in done.stderr
    assert ", tolerance 1e-10); none of the 2 output files was written" in done.stderr
    assert not list(tmp_path.glob("out_*.obj"))
    data = json.loads(report.read_text())
    assert data["converged"] is False
    assert not all(sample["converged"] for sample in data["samples"])


def test_interpolate_bad_time(tmp_path, grid):
    out = tmp_path / "out.obj"
    result = run("interpolate", grid, grid, "-o", out, "--t", "abc")
    assert_bad_input(result, "--t", "'abc'", output=out)


def test_interpolate_needs_time(tmp_path, grid):
    assert_bad_input(run("interpolate", grid, grid, "-o", tmp_path / "out.obj"), "--t")


def test_interpolate_checks_the_meshes(tmp_path, grid):
    other = write_obj(tmp_path / "other.obj", grid_vertices()[:-1], grid_triangles()[:-2])
    out = tmp_path / "out.obj"
    result = run("interpolate", grid, other, "-o", out, "--t", "0.5")
    assert_bad_input(result, "other.obj", "vertices", output=out)
    assert "not available" not in result.stderr


def test_interpolate_needs_the_same_faces(tmp_path, grid):
    faces = grid_triangles()
    faces[5] = (faces[5][0], faces[5][2], faces[5][1])
    other = write_obj(tmp_path / "other.obj", grid_vertices(), faces)
    out = tmp_path / "out.obj"
    assert_bad_input(
        run("interpolate", grid, other, "-o", out, "--t", "0.5"), "other.obj", "face 5", output=out
    )


@pytest.mark.parametrize("value", ["nan", "inf"])
def test_interpolate_rejects_non_finite_positions(tmp_path, grid, value):
    text = (tmp_path / "grid.obj").read_text().replace("v 1.0 0.0 0.0", f"v {value} 0.0 0.0", 1)
    other = tmp_path / "other.obj"
    other.write_text(text)
    out = tmp_path / "out.obj"
    assert_bad_input(
        run("interpolate", grid, other, "-o", out, "--t", "0.5"), "other.obj", output=out
    )


def test_interpolate_rejects_a_collapsed_face(tmp_path, grid):
    vertices = grid_vertices()
    a, b, c = grid_triangles()[8]
    vertices[b] = vertices[c] = vertices[a]
    other = write_obj(tmp_path / "other.obj", vertices, grid_triangles())
    out = tmp_path / "out.obj"
    result = run("interpolate", grid, other, "-o", out, "--t", "0.5")
    assert_bad_input(result, "other.obj", output=out)
    assert any(word in result.stderr for word in ("face", "edge", "vertex")), result.stderr


def test_interpolate_rejects_polygons_that_are_no_moebius_images(tmp_path):
    side = 4
    vertices = [(float(i), float(j), 0.0) for j in range(side) for i in range(side)]
    quads = [
        (j * side + i, j * side + i + 1, (j + 1) * side + i + 1, (j + 1) * side + i)
        for j in range(side - 1)
        for i in range(side - 1)
    ]
    first = write_obj(tmp_path / "a.obj", vertices, quads)
    moved = list(vertices)
    moved[5] = (1.12, 1.07, 0.0)
    second = write_obj(tmp_path / "b.obj", moved, quads)
    out = tmp_path / "out.obj"
    result = run("interpolate", first, second, "-o", out, "--t", "0.5")
    assert_bad_input(result, "a.obj", "b.obj", "face", output=out)


@pytest.mark.parametrize(
    ("option", "value"),
    [("--dim", "4"), ("--max-iters", "0"), ("--tolerance", "0"), ("--tolerance", "nan")],
)
def test_interpolate_bad_option_value(tmp_path, grid, option, value):
    out = tmp_path / "out.obj"
    result = run("interpolate", grid, grid, "-o", out, "--t", "0.5", option, value)
    assert_bad_input(result, option, output=out)


def test_interpolate_missing_output_directory(tmp_path, grid):
    out = tmp_path / "missing" / "out.obj"
    assert_bad_input(run("interpolate", grid, grid, "-o", out, "--t", "0.5"), "missing")


def test_help_documents_interpolate():
    text = run("--help").stdout
    for fragment in ("interpolate A.obj B.obj", "--t T[,T...]", "{t}", "{i}", "--mc", "T > 1"):
        assert fragment in text, fragment
    assert "not available" not in text


# --- weighted pins and project -----------------------------------------------------------------


def write_weighted_pins(path, pins):
    """Writes (index, (x, y, z), weight) pins; a weight of None leaves the column out."""
    lines = ["# index x y z [weight]"]
    for index, (x, y, z), weight in pins:
        lines.append(f"{index} {x!r} {y!r} {z!r}" + ("" if weight is None else f" {weight}"))
    path.write_text("\n".join(lines) + "\n")
    return path


def soft_corner_pins(path, weight):
    """Two bottom corners hard, the top-right corner pulled with `weight`."""
    top_right = GRID_VERTICES - 1
    return write_weighted_pins(
        path,
        [
            (0, (0.0, 0.0, 0.0), None),
            (GRID_CELLS, (6.0, 0.0, 0.0), "hard"),
            (top_right, (7.0, 6.5, 0.0), weight),
        ],
    )


def test_help_documents_weights_and_project():
    text = run("--help").stdout
    for fragment in (
        "'index x y z [weight]'",
        "moebius project REST.obj SHAPE.obj -o OUT.obj",
        "--weight W",
        "--pins PINS.csv",
        "max_soft_pin_error",
        "rms_soft_pin_error",
    ):
        assert fragment in text, fragment
    assert run("project", "--help").returncode == 0


def test_deform_with_soft_pins_reports_their_distance(tmp_path, grid):
    distances = []
    for weight in ("0.1", "10", "1000"):
        out = tmp_path / f"out_{weight}.obj"
        report_path = tmp_path / f"report_{weight}.json"
        pins = soft_corner_pins(tmp_path / f"pins_{weight}.csv", weight)
        result = run("deform", grid, pins, "-o", out, "--report", report_path)
        assert result.returncode == 0, result.stderr
        assert "max soft pin distance" in result.stdout
        report = json.loads(report_path.read_text())
        assert report["pin_count"] == 3 and report["soft_pin_count"] == 1
        assert report["max_pin_error"] < 1e-9
        vertices, _, _ = read_obj(out)
        distance = math.dist(vertices[GRID_VERTICES - 1], (7.0, 6.5, 0.0))
        assert report["max_soft_pin_error"] == pytest.approx(distance, rel=1e-6, abs=1e-9)
        assert report["rms_soft_pin_error"] == pytest.approx(distance, rel=1e-6, abs=1e-9)
        distances.append(distance)
    assert distances == sorted(distances, reverse=True) and distances[0] > distances[-1]


def test_deform_report_has_zero_soft_errors_without_soft_pins(tmp_path, grid, grid_pins):
    report_path = tmp_path / "report.json"
    out = tmp_path / "out.obj"
    result = run("deform", grid, grid_pins, "-o", out, "--report", report_path)
    assert result.returncode == 0, result.stderr
    report = json.loads(report_path.read_text())
    assert report["soft_pin_count"] == 0
    assert report["max_soft_pin_error"] == 0 and report["rms_soft_pin_error"] == 0
    assert "soft" not in result.stdout


@pytest.mark.parametrize(
    "weight, fragment",
    [
        ("0", "pins.csv:4: weight '0' is not a positive number"),
        ("-3", "weight '-3'"),
        ("nan", "weight 'nan'"),
        ("soft", "weight 'soft'"),
        ("1 2", "expected 'index x y z [weight]', found 6 fields"),
    ],
)
def test_bad_pin_weights_exit_two_naming_the_line(tmp_path, grid, weight, fragment):
    out = tmp_path / "out.obj"
    pins = soft_corner_pins(tmp_path / "pins.csv", weight)
    assert_bad_input(run("deform", grid, pins, "-o", out), fragment, output=out)


def stretched_sphere(tmp_path, factor=(1.5, 1.0, 1.0)):
    vertices, triangles = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    shape = [tuple(f * c for f, c in zip(factor, v, strict=True)) for v in vertices]
    return write_obj(tmp_path / "stretched.obj", shape, triangles), shape


def test_project_makes_a_stretched_sphere_metric_conformal(tmp_path, sphere):
    shape_path, shape = stretched_sphere(tmp_path)
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("project", sphere, shape_path, "-o", out, "--mode", "mc", "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert "projected 146 vertices (3D, mc, ED system)" in result.stdout
    measured = json.loads(run("measure", sphere, out, "--json").stdout)
    assert measured["mc_max"] < 1e-7
    before = json.loads(run("measure", sphere, shape_path, "--json").stdout)
    assert measured["quasiconformal_max"] < before["quasiconformal_max"]
    report = json.loads(report_path.read_text())
    for key in (
        "iterations",
        "seconds",
        "converged",
        "energy",
        "max_constraint_error",
        "max_pin_error",
        "max_soft_pin_error",
        "rms_soft_pin_error",
        "mode",
        "dimension",
        "system",
        "vertices",
        "faces",
        "history",
    ):
        assert key in report, key
    assert report["converged"] is True and report["mode"] == "mc"
    assert report["shape"] == str(shape_path) and report["pins"] is None
    assert report["weight"] == 1 and report["dimension"] == "3d"
    assert report["alpha_inversion"] is None
    vertices, _, _ = read_obj(out)
    distances = [math.dist(p, q) for p, q in zip(vertices, shape, strict=True)]
    assert report["max_soft_pin_error"] == pytest.approx(max(distances), rel=1e-6)
    rms = math.sqrt(sum(d * d for d in distances) / len(distances))
    assert report["rms_soft_pin_error"] == pytest.approx(rms, rel=1e-6)
    assert 0 < report["rms_soft_pin_error"] <= report["max_soft_pin_error"]


def test_project_of_a_moebius_image_returns_it(tmp_path, sphere):
    vertices, triangles = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    image = [similarity_3d(v) for v in vertices]
    shape = write_obj(tmp_path / "image.obj", image, triangles)
    out = tmp_path / "out.obj"
    result = run("project", sphere, shape, "-o", out)
    assert result.returncode == 0, result.stderr
    projected, _, _ = read_obj(out)
    assert max_deviation(projected, image) < 1e-8 * bbox_diagonal(image)


def test_project_keeps_texture_coordinates_and_planar_input(tmp_path):
    rest = write_grid(tmp_path / "rest.obj", texcoords=True)
    bent = [(x + 0.02 * y * y, 0.9 * y + 0.05 * x, 0.0) for x, y, _ in grid_vertices()]
    shape = write_obj(tmp_path / "bent.obj", bent, grid_triangles())
    out = tmp_path / "out.obj"
    result = run("project", rest, shape, "-o", out, "--mode", "iap", "--weight", "5")
    assert result.returncode == 0, result.stderr
    assert "(2D, iap)" in result.stdout
    _, texcoords, faces = read_obj(out)
    _, rest_texcoords, rest_faces = read_obj(rest)
    assert texcoords == pytest.approx(rest_texcoords)
    assert face_indices(faces) == face_indices(rest_faces)
    assert json.loads(run("measure", rest, out, "--json").stdout)["iap_max"] < 1e-7


def test_project_weight_and_pins(tmp_path, sphere):
    shape_path, shape = stretched_sphere(tmp_path, (1.0, 1.0, 1.3))
    distances = []
    for weight in ("0.1", "1", "10", "100"):
        report_path = tmp_path / f"report_{weight}.json"
        out = tmp_path / f"out_{weight}.obj"
        result = run("project", sphere, shape_path, "-o", out, "--weight", weight,
                     "--report", report_path)  # fmt: skip
        assert result.returncode == 0, result.stderr
        report = json.loads(report_path.read_text())
        assert report["weight"] == float(weight)
        distances.append(report["rms_soft_pin_error"])
    assert distances == sorted(distances, reverse=True), distances
    target = (shape[5][0] + 0.1, shape[5][1], shape[5][2])
    pins = write_weighted_pins(tmp_path / "pins.csv", [(5, target, "hard"), (7, shape[7], 50)])
    out = tmp_path / "pinned.obj"
    report_path = tmp_path / "pinned.json"
    result = run("project", sphere, shape_path, "-o", out, "--pins", pins, "--report", report_path)
    assert result.returncode == 0, result.stderr
    assert "soft pins' targets" in result.stdout
    report = json.loads(report_path.read_text())
    assert report["pins"] == str(pins)
    assert report["pin_count"] == 2 and report["soft_pin_count"] == 1
    assert report["max_pin_error"] < 1e-12
    vertices, _, _ = read_obj(out)
    assert vertices[5] == pytest.approx(target, abs=1e-12)


def test_project_needs_the_same_vertices_and_faces(tmp_path, sphere):
    vertices, triangles = uv_sphere(SPHERE_STACKS, SPHERE_SLICES)
    out = tmp_path / "out.obj"
    fewer = write_obj(tmp_path / "fewer.obj", vertices[:-1], triangles[:-16])
    assert_bad_input(run("project", sphere, fewer, "-o", out), "fewer.obj", "vertices", output=out)
    changed = list(triangles)
    changed[7] = (changed[7][1], changed[7][2], changed[7][0])
    other = write_obj(tmp_path / "other.obj", vertices, changed)
    assert_bad_input(
        run("project", sphere, other, "-o", out), "other.obj: face 7 differs", output=out
    )
    shorter = write_obj(tmp_path / "shorter.obj", vertices, triangles[:-1])
    assert_bad_input(
        run("project", sphere, shorter, "-o", out), f"face {len(triangles) - 1}", output=out
    )


def test_project_not_converged_exits_three(tmp_path, sphere):
    shape_path, _ = stretched_sphere(tmp_path)
    out = tmp_path / "out.obj"
    report_path = tmp_path / "report.json"
    result = run("project", sphere, shape_path, "-o", out, "--mode", "mc", "--max-iters", "1",
                 "--report", report_path)  # fmt: skip
    assert result.returncode == 3, result.stderr
    assert "did not converge" in result.stderr and "was not written" in result.stderr
    assert not out.exists()
    report = json.loads(report_path.read_text())
    assert report["converged"] is False and report["iterations"] == 1
    assert "max_soft_pin_error" in report and "rms_soft_pin_error" in report


@pytest.mark.parametrize(
    "arguments, fragment",
    [
        (["--weight", "0"], "--weight must be > 0"),
        (["--weight", "-1"], "--weight must be > 0"),
        (["--weight", "inf"], "--weight needs a finite number"),
        (["--weight", "x"], "--weight needs a finite number"),
        (["--mode", "arap"], "--mode"),
        (["--dim", "4"], "--dim"),
        (["--alpha-inv", "-1"], "--alpha-inv"),
        (["--max-iters", "0"], "--max-iters"),
        (["--tolerance", "0"], "--tolerance"),
        (["--mode", "iap"], "planar"),
        (["--pins", "missing.csv"], "missing.csv: no such file"),
        (["--region-rings", "2"], "unknown option '--region-rings'"),
    ],
)
def test_project_bad_options_exit_two(tmp_path, sphere, arguments, fragment):
    shape_path, _ = stretched_sphere(tmp_path)
    out = tmp_path / "out.obj"
    arguments = [str(tmp_path / a) if a.endswith(".csv") else a for a in arguments]
    assert_bad_input(
        run("project", sphere, shape_path, "-o", out, *arguments), fragment, output=out
    )


def test_project_bad_pins_name_the_file(tmp_path, sphere):
    shape_path, _ = stretched_sphere(tmp_path)
    out = tmp_path / "out.obj"
    pins = write_weighted_pins(tmp_path / "pins.csv", [(900, (0.0, 0.0, 0.0), None)])
    assert_bad_input(
        run("project", sphere, shape_path, "-o", out, "--pins", pins),
        "pins.csv: pin 0: vertex 900 is out of range",
        output=out,
    )
    weighted = write_weighted_pins(tmp_path / "weighted.csv", [(3, (0.0, 0.0, 0.0), "-1")])
    assert_bad_input(
        run("project", sphere, shape_path, "-o", out, "--pins", weighted),
        "weighted.csv:2: weight '-1'",
        output=out,
    )


def test_project_needs_its_arguments(tmp_path, sphere):
    out = tmp_path / "out.obj"
    assert_bad_input(run("project", sphere, "-o", out), "REST.obj and SHAPE.obj")
    assert_bad_input(run("project", sphere, sphere), "-o")
    assert_bad_input(run("project", sphere, tmp_path / "nope.obj", "-o", out), "nope.obj")
