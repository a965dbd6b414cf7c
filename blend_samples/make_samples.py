"""Builds the sample scenes of Möbius Deform (run from a checkout after the build):

    blender -b --python-exit-code 1 -P blend_samples/make_samples.py -- OUTDIR

Every mesh is generated here. Each scene has its pin vertex groups in the object's Pins list
and a target shape key whose pinned vertices are moved (the rest still at the Basis), ready
for Deform:
- gingerbread.blend: planar figure "Gingerbread", pins on head, hands and feet, target "Wave".
- character.blend: closed surface "Blob" with ears and feet, target "Perk" (3D solve).
- circular_quads.blend: "Vase", the parallel/meridian quad net of a surface of revolution
  (every quad concyclic; 3D), pins on every fourth vertex of the end rings, target "Flare";
  and "PolarNet", the planar polar net, whose target "Squeeze" moves the pins by one Möbius
  map.
- poses.blend: planar "Strip" with poses "PoseA" and "PoseB" (bent both ways) set up for
  interpolation, and target "Lift".
Make them with Blender 3.4 so that every supported version opens them.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bmesh
import bpy
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "addon"))

from moebius_deform import batch  # noqa: E402

# --- building blocks -----------------------------------------------------------------------


def new_scene() -> None:
    bpy.ops.wm.read_homefile(use_empty=True)


def make_object(name: str, vertices: np.ndarray, faces) -> bpy.types.Object:
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices, dtype=float).tolist(), [], np.asarray(faces).tolist())
    mesh.validate()
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def add_pins(obj: bpy.types.Object, name: str, indices) -> np.ndarray:
    indices = np.flatnonzero(indices) if np.asarray(indices).dtype == bool else np.asarray(indices)
    if indices.size == 0:
        raise RuntimeError(f"{obj.name}: pin group {name} is empty")
    obj.vertex_groups.new(name=name).add(indices.tolist(), 1.0, "REPLACE")
    obj.moebius.pin_groups.add().name = name
    return indices


def add_key(obj: bpy.types.Object, name: str, positions: np.ndarray, value: float = 0.0) -> None:
    if obj.data.shape_keys is None:
        obj.shape_key_add(name="Basis", from_mix=False)
    block = obj.shape_key_add(name=name, from_mix=False)
    block.data.foreach_set("co", np.asarray(positions, dtype=np.float32).reshape(-1))
    block.value = value


def add_target(obj: bpy.types.Object, name: str, positions: np.ndarray) -> None:
    """The target key, shown (value 1) and chosen in the settings, as Add Target leaves it."""
    add_key(obj, name, positions, value=1.0)
    obj.moebius.target_key = name
    obj.active_shape_key_index = obj.data.shape_keys.key_blocks.find(name)


def rotate(points: np.ndarray, center, degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    rotation = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    out = points.copy()
    out[:, :2] = (points[:, :2] - center) @ rotation.T + center
    return out


def save(outdir: Path, name: str) -> None:
    path = outdir / name
    path.unlink(missing_ok=True)  # no name.blend1 backup next to it
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=True, check_existing=False)
    print(f"wrote {path} ({path.stat().st_size // 1024} KB)")


def check_manifold(faces: np.ndarray, count: int) -> None:
    """Every edge in at most two faces, every boundary vertex on exactly two boundary edges."""
    edges = np.sort(np.stack([faces, np.roll(faces, -1, axis=1)], axis=-1).reshape(-1, 2), axis=1)
    unique, uses = np.unique(edges, axis=0, return_counts=True)
    if uses.max() > 2:
        raise RuntimeError("an edge is shared by more than two faces")
    boundary = np.bincount(unique[uses == 1].ravel(), minlength=count)
    if np.any((boundary != 0) & (boundary != 2)):
        raise RuntimeError("a vertex is pinched (bow-tie)")


def largest_component(faces: np.ndarray, count: int) -> np.ndarray:
    """The faces of the largest vertex-connected component."""
    parent = np.arange(count)

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for face in faces:
        roots = [find(v) for v in face]
        for root in roots[1:]:
            parent[root] = roots[0]
    labels = np.array([find(v) for v in faces[:, 0]])
    values, sizes = np.unique(labels, return_counts=True)
    return faces[labels == values[np.argmax(sizes)]]


def compact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape)


# --- planar figure ---------------------------------------------------------------------------


def _capsule(points, a, b, radius):
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    t = np.clip(((points - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1) - radius


def _smooth_union(d1, d2, k=0.06):
    h = np.clip(0.5 + 0.5 * (d2 - d1) / k, 0.0, 1.0)
    return d2 * (1 - h) + d1 * h - k * h * (1 - h)


def gingerbread_sdf(points: np.ndarray) -> np.ndarray:
    parts = [
        np.linalg.norm(points - [0.0, 0.62], axis=1) - 0.26,
        _capsule(points, [0.0, 0.25], [0.0, -0.25], 0.3),
        _capsule(points, [0.0, 0.22], [-0.62, 0.32], 0.12),
        _capsule(points, [0.0, 0.22], [0.62, 0.32], 0.12),
        _capsule(points, [-0.1, -0.3], [-0.32, -0.85], 0.14),
        _capsule(points, [0.1, -0.3], [0.32, -0.85], 0.14),
    ]
    distance = parts[0]
    for part in parts[1:]:
        distance = _smooth_union(distance, part)
    return distance


def triangulate_sdf(sdf, lower, upper, spacing):
    """Equilateral-grid triangles inside sdf < 0, boundary vertices snapped onto sdf = 0."""
    row_height = spacing * math.sqrt(3) / 2
    columns = int((upper[0] - lower[0]) / spacing) + 2
    rows = int((upper[1] - lower[1]) / row_height) + 2
    j, i = np.mgrid[0:rows, 0:columns]
    x = lower[0] + i * spacing + (j % 2) * spacing / 2
    y = lower[1] + j * row_height
    points = np.stack([x.ravel(), y.ravel()], axis=1)

    def at(jj, ii):
        return jj * columns + ii

    triangles = []
    for jj in range(rows - 1):
        for ii in range(columns - 1):
            if jj % 2 == 0:
                triangles.append((at(jj, ii), at(jj, ii + 1), at(jj + 1, ii)))
                triangles.append((at(jj, ii + 1), at(jj + 1, ii + 1), at(jj + 1, ii)))
            else:
                triangles.append((at(jj, ii), at(jj, ii + 1), at(jj + 1, ii + 1)))
                triangles.append((at(jj, ii), at(jj + 1, ii + 1), at(jj + 1, ii)))
    triangles = np.array(triangles)
    inside = sdf(points) < 0
    triangles = triangles[inside[triangles].all(axis=1)]
    triangles = largest_component(triangles, len(points))
    points, triangles = compact(points, triangles)
    check_manifold(triangles, len(points))

    edges = np.sort(
        np.stack([triangles, np.roll(triangles, -1, axis=1)], axis=-1).reshape(-1, 2), axis=1
    )
    unique, uses = np.unique(edges, axis=0, return_counts=True)
    boundary = np.unique(unique[uses == 1])
    step = 1e-5
    for _ in range(3):
        p = points[boundary]
        d = sdf(p)
        gradient = np.stack(
            [
                (sdf(p + [step, 0]) - sdf(p - [step, 0])) / (2 * step),
                (sdf(p + [0, step]) - sdf(p - [0, step])) / (2 * step),
            ],
            axis=1,
        )
        gradient /= np.linalg.norm(gradient, axis=1, keepdims=True)
        points[boundary] = p - d[:, None] * gradient
    a, b, c = (points[triangles[:, k]] for k in range(3))
    areas = 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])
    if areas.min() <= 0.02 * spacing**2:
        raise RuntimeError("snapping the outline made a degenerate triangle")
    return np.column_stack([points, np.zeros(len(points))]), triangles


def make_gingerbread(outdir: Path) -> None:
    new_scene()
    vertices, faces = triangulate_sdf(gingerbread_sdf, (-0.8, -1.05), (0.8, 0.95), 0.05)
    obj = make_object("Gingerbread", vertices, faces)
    xy = vertices[:, :2]

    def tip(point):
        return np.argsort(np.linalg.norm(xy - point, axis=1))[:4]

    head = add_pins(obj, "Head", tip([0.0, 0.88]))
    left_hand = add_pins(obj, "LeftHand", tip([-0.74, 0.34]))
    right_hand = add_pins(obj, "RightHand", tip([0.74, 0.34]))
    add_pins(obj, "LeftFoot", tip([-0.38, -0.96]))
    add_pins(obj, "RightFoot", tip([0.38, -0.96]))

    wave = vertices.copy()
    wave[right_hand] = rotate(vertices[right_hand], [0.15, 0.25], 50.0)
    wave[left_hand] = rotate(vertices[left_hand], [-0.15, 0.25], -15.0)
    wave[head] = rotate(vertices[head], [0.0, 0.4], 12.0)
    add_target(obj, "Wave", wave)
    save(outdir, "gingerbread.blend")


# --- character-like surface ------------------------------------------------------------------


def _bump(directions: np.ndarray, center, width: float) -> np.ndarray:
    center = np.asarray(center, float) / np.linalg.norm(center)
    angle = np.arccos(np.clip(directions @ center, -1.0, 1.0))
    return np.exp(-((angle / width) ** 2))


def make_character(outdir: Path) -> None:
    new_scene()
    bm = bmesh.new()
    bmesh.ops.create_icosphere(bm, subdivisions=4, radius=1.0)
    vertices = np.array([v.co[:] for v in bm.verts])
    faces = np.array([[v.index for v in f.verts] for f in bm.faces])
    bm.free()
    directions = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    ears = [(-0.45, 0.0, 0.9), (0.45, 0.0, 0.9)]
    radius = (
        1.0
        + 0.5 * _bump(directions, ears[0], 0.3)
        + 0.5 * _bump(directions, ears[1], 0.3)
        + 0.25 * _bump(directions, (0.0, -1.0, 0.15), 0.2)
        + 0.25 * _bump(directions, (-1.0, 0.0, -0.2), 0.3)
        + 0.25 * _bump(directions, (1.0, 0.0, -0.2), 0.3)
    )
    shaped = directions * radius[:, None] * [1.0, 0.9, 1.1]
    shaped[:, 2] = np.maximum(shaped[:, 2], -0.95)
    obj = make_object("Blob", shaped, faces)

    ear_pins = []
    for index, center in enumerate(ears):
        ear_pins.append(_bump(directions, center, 0.3) > 0.7)
        add_pins(obj, ("LeftEar", "RightEar")[index], ear_pins[-1])
    add_pins(obj, "Feet", shaped[:, 2] < -0.9)
    perk = shaped.copy()
    for side, pins in zip((-1.0, 1.0), ear_pins, strict=True):
        perk[pins] += [0.2 * side, 0.0, 0.15]
    add_target(obj, "Perk", perk)
    save(outdir, "character.blend")


# --- circular quad nets ----------------------------------------------------------------------


def revolution_net(radii: np.ndarray, heights: np.ndarray, segments: int):
    """Quads between consecutive parallels and meridians: isosceles trapezoids, so concyclic."""
    angles = 2 * math.pi * np.arange(segments) / segments
    vertices = np.stack(
        [
            np.outer(radii, np.cos(angles)).ravel(),
            np.outer(radii, np.sin(angles)).ravel(),
            np.repeat(heights, segments),
        ],
        axis=1,
    )
    ring, step = np.mgrid[0 : len(radii) - 1, 0:segments]
    ring, step = ring.ravel(), step.ravel()
    following = (step + 1) % segments
    faces = np.stack(
        [
            ring * segments + step,
            ring * segments + following,
            (ring + 1) * segments + following,
            (ring + 1) * segments + step,
        ],
        axis=1,
    )
    return vertices, faces


def disc_moebius(points: np.ndarray, center: float, a: complex) -> np.ndarray:
    """The Möbius map z -> (z + a) / (1 + conj(a) z) around (center, 0) in the xy plane."""
    z = points[:, 0] - center + 1j * points[:, 1]
    w = (z + a) / (1 + np.conj(a) * z)
    return np.column_stack([w.real + center, w.imag, points[:, 2]])


def make_circular_quads(outdir: Path) -> None:
    new_scene()
    segments = 32
    heights = np.linspace(-1.0, 1.0, 17)
    vase, vase_faces = revolution_net(0.55 + 0.25 * np.cos(1.6 * heights), heights, segments)
    obj = make_object("Vase", vase, vase_faces)
    every_fourth = np.arange(0, segments, 4)
    top = add_pins(obj, "Top", (len(heights) - 1) * segments + every_fourth)
    add_pins(obj, "Bottom", every_fourth)
    flare = vase.copy()
    flare[top] *= [1.2, 1.2, 1.0]
    add_target(obj, "Flare", flare)

    rings = 8
    radii = 0.3 * np.exp(2 * math.pi * np.arange(rings + 1) / segments)
    net, net_faces = revolution_net(radii, np.zeros(rings + 1), segments)
    net[:, 0] += 3.0
    obj = make_object("PolarNet", net, net_faces)
    inner = add_pins(obj, "Inner", np.arange(0, segments, 4))
    outer = add_pins(obj, "Outer", rings * segments + np.arange(0, segments, 4))
    squeeze = net.copy()
    pins = np.concatenate([inner, outer])
    squeeze[pins] = disc_moebius(net[pins], center=3.0, a=0.15 + 0.05j)
    add_target(obj, "Squeeze", squeeze)
    save(outdir, "circular_quads.blend")


# --- a pair of poses -------------------------------------------------------------------------


def bend(vertices: np.ndarray, curvature: float) -> np.ndarray:
    """The conformal map z -> (exp(i k z) - 1) / (i k): the strip's x axis onto a circular arc."""
    z = vertices[:, 0] + 1j * vertices[:, 1]
    w = (np.exp(1j * curvature * z) - 1) / (1j * curvature)
    return np.column_stack([w.real, w.imag, np.zeros(len(w))])


def make_poses(outdir: Path) -> None:
    new_scene()
    columns, rows, length, width = 40, 5, 4.0, 0.5
    j, i = np.mgrid[0 : rows + 1, 0 : columns + 1]
    vertices = np.column_stack(
        [(i * length / columns).ravel(), (j * width / rows).ravel(), np.zeros(i.size)]
    )
    faces = []
    for jj in range(rows):
        for ii in range(columns):
            a, b = jj * (columns + 1) + ii, jj * (columns + 1) + ii + 1
            c, d = b + columns + 1, a + columns + 1
            faces += [(a, b, c), (a, c, d)] if (ii + jj) % 2 else [(a, b, d), (b, c, d)]
    obj = make_object("Strip", vertices, np.array(faces))
    add_pins(obj, "LeftEnd", vertices[:, 0] < 1e-6)
    right = add_pins(obj, "RightEnd", vertices[:, 0] > length - 1e-6)
    add_key(obj, "PoseA", bend(vertices, -math.pi / 6))
    add_key(obj, "PoseB", bend(vertices, math.pi / 6))
    lift = vertices.copy()
    lift[right] = rotate(vertices[right], [length, 0.0], 30.0) + [-0.3, 0.8, 0.0]
    add_target(obj, "Lift", lift)
    settings = obj.moebius
    settings.interp_from = "PoseA"
    settings.interp_to = "PoseB"
    settings.interp_steps = 8
    settings.interp_frame_start = 1
    settings.interp_frame_end = 49
    save(outdir, "poses.blend")


def main() -> None:
    arguments = sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []
    if len(arguments) != 1:
        raise SystemExit("usage: blender -b -P blend_samples/make_samples.py -- OUTDIR")
    outdir = Path(arguments[0]).resolve()
    outdir.mkdir(parents=True, exist_ok=True)
    batch.prepare_paths()
    batch.ensure_registered()
    make_gingerbread(outdir)
    make_character(outdir)
    make_circular_quads(outdir)
    make_poses(outdir)


main()
