"""Robustness table (issue 7): each hard case, what happened, the measured errors.

    MOEBIUS_BUILD_DIR=build python3 bench/robustness.py [--shared ../shared]

Prints a Markdown table for bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

root = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(os.environ.get("MOEBIUS_BUILD_DIR", root / "build")) / "python"))
import moebius  # noqa: E402
from moebius import generate  # noqa: E402


def size_of(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.ptp(points, axis=0)))


def outcome(*args, **kwargs) -> tuple[str, object]:
    """moebius.deform(*args, **kwargs, check=False): what happened, and the result."""
    start = time.perf_counter()
    try:
        result = moebius.deform(*args, check=False, **kwargs)
    except moebius.MoebiusError as error:
        return f"{type(error).__name__}: {error}", None
    finally:
        seconds = time.perf_counter() - start
    state = "converged" if result.converged else "not converged (exit 3)"
    return f"{state}, {result.iterations} it, {seconds:.2f} s", result


def scan_defects(vertices, faces, slivers, loose, planar):
    """Slivers of area 1e-12 x size^2 (a vertex next to an edge middle) and loose vertices."""
    size = size_of(vertices)
    points = [p for p in vertices]
    out = [list(f) for f in faces]
    touched: set[int] = set()
    stride = max(1, len(faces) // (slivers + 1))
    made = 0
    for f in range(stride // 2, len(faces), stride):
        if made == slivers:
            break
        a, b, c = out[f]
        if touched & {a, b, c}:
            continue
        touched |= {a, b, c}
        middle = 0.5 * (points[a] + points[b])
        along = (points[b] - points[a]) / np.linalg.norm(points[b] - points[a])
        towards = points[c] - middle
        towards -= towards.dot(along) * along
        towards /= np.linalg.norm(towards)
        height = 2e-12 * size * size / np.linalg.norm(points[b] - points[a])
        m = len(points)
        points.append(middle + height * towards)
        out[f] = [a, m, c]
        out += [[m, b, c], [a, b, m]]
        made += 1
    extra = np.random.default_rng(7).uniform(-0.5, 0.5, (loose, 3)) * size
    if planar:
        extra[:, 2] = 0.0
    return np.vstack([np.array(points), extra]), np.array(out)


def planar_moebius(points):
    z = points[:, 0] + 1j * points[:, 1]
    w = (1.2 * z + 0.1j) / (0.1 * z + 1.0)
    return np.column_stack([w.real, w.imag, points[:, 2]])


def space_moebius(points):
    def invert(p, centre, radius):
        d = p - centre
        return centre + radius * radius * d / np.sum(d * d, axis=1, keepdims=True)

    first = invert(points, np.array([2.1, 0.4, -0.3]), 1.7)
    return 0.8 * invert(first, np.array([-0.5, 2.4, 0.9]), 2.2) + [0.1, 0.2, -0.4]


def errors(vertices, faces, result, pins, targets, referenced):
    measures = moebius.measure(vertices, result.vertices, faces)
    mc = measures["mc_max"]
    pin = float(np.max(np.linalg.norm(result.vertices[pins] - targets, axis=1)))
    return (
        f"MC {mc:.1e}, IAP {measures['iap_max']:.1e} rad, "
        f"pins {pin / size_of(vertices[referenced]):.1e}"
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--shared", default=str(root.parent / "shared"))
    args = parser.parse_args()
    shared = Path(args.shared)
    rows = []

    def add(case, what, measured=""):
        rows.append((case, what, measured))

    def add_scaled(name, vertices, faces, pins, targets, mode, system):
        """Rows for the case's copies at 1e-6 and 1e6 against the unscaled result."""
        base = moebius.deform(vertices, faces, pins, targets, mode=mode, system=system)
        size = size_of(base.vertices)
        for scale in (1e-6, 1e6):
            what, result = outcome(
                vertices * scale, faces, pins, targets * scale, mode=mode, system=system
            )
            gap = np.abs(result.vertices / scale - base.vertices).max() / size
            add(f"{name} x{scale:g}", what, f"vs unscaled {gap:.1e} of size")

    if (shared / "meshes").is_dir():
        for mesh, case, mode, system in [
            ("woody", "woody_pull", "amap", "auto"),
            ("woody", "woody_pull", "mc", "auto"),
            ("woody", "woody_pull", "iap", "auto"),
            ("spot", "spot_pull", "amap", "ed"),
            ("spot", "spot_pull", "amap", "cv"),
            ("spot", "spot_pull", "mc", "ed"),
            ("spot", "spot_pull", "mc", "cv"),
            # Pinned triangles closing loops, targets rounded to 8 digits in the file.
            ("cow", "cow_twist", "mc", "ed"),
            ("cow", "cow_twist", "mc", "cv"),
        ]:
            obj = moebius.read_obj(shared / "meshes" / f"{mesh}.obj")
            pins = moebius.read_pins(shared / "cases" / f"{case}.csv")
            add_scaled(
                f"{mesh} {mode} {system}",
                np.asarray(obj.vertices),
                obj.faces,
                pins.pins,
                np.asarray(pins.targets),
                mode,
                system,
            )

    # CV MC on a pulled sphere: its one stage's path end moved by 6.4e-8 between these copies.
    pulled, pulled_faces = generate.uv_sphere(16, 32)
    n = len(pulled)
    pulled_pins = np.array([n // 4, n // 2, 3 * n // 4, n // 3])
    pulled_targets = pulled[pulled_pins].copy()
    pulled_targets[0] *= 1.3
    add_scaled(
        "uv_sphere(16, 32) pulled, mc cv",
        pulled,
        pulled_faces,
        pulled_pins,
        pulled_targets,
        "mc",
        "cv",
    )

    sphere, sphere_faces = generate.uv_sphere(12, 18)
    vertices, faces = scan_defects(sphere, sphere_faces, 20, 1113, planar=False)
    referenced = np.unique(faces)
    expected = space_moebius(vertices)
    pins = np.array([0, 9, 50, 111, 170])
    for system in ("ed", "cv"):
        what, result = outcome(vertices, faces, pins, expected[pins], alpha_inv=0.0, system=system)
        gap = np.abs(result.vertices[referenced] - expected[referenced]).max()
        loose_moved = np.abs(np.delete(result.vertices - vertices, referenced, 0)).max()
        add(
            f"sphere + 1113 loose + 20 slivers (1e-12), Möbius pins, {system}",
            what,
            f"off the Möbius map {gap / size_of(expected[referenced]):.1e}, loose moved "
            f"{loose_moved:.0e}",
        )
    pull = np.array([0, 1, 2, 3, 100])
    targets = vertices[pull].copy()
    targets[-1] += np.array([0.2, 0.1, 0.3]) * size_of(sphere)
    what, result = outcome(vertices, faces, pull, targets, mode="mc")
    add(
        "sphere + loose + slivers, MC pull",
        what,
        errors(vertices, faces, result, pull, targets, referenced) if result else "",
    )

    grid, grid_faces = generate.triangle_grid(14, 14)
    vertices, faces = scan_defects(grid, grid_faces, 16, 300, planar=True)
    referenced = np.unique(faces)
    pull = np.array([0, 1, 2, 15, 16, 224])
    targets = vertices[pull].copy()
    targets[-1] += np.array([0.15, 0.1, 0.0]) * size_of(grid)
    for mode in ("mc", "iap"):
        what, result = outcome(vertices, faces, pull, targets, mode=mode)
        measured = errors(vertices, faces, result, pull, targets, referenced)
        if result is not None:
            tri = result.vertices[faces]
            signed = 0.5 * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])[:, 2]
            rest = vertices[faces]
            rest_area = 0.5 * np.cross(rest[:, 1] - rest[:, 0], rest[:, 2] - rest[:, 0])[:, 2]
            slivers = rest_area < 1e-9 * size_of(grid) ** 2
            flipped = signed < 0
            sliver_area = np.abs(signed[slivers]).max() / size_of(grid) ** 2
            measured += (
                f", flipped {int(np.sum(flipped & ~slivers))} faces and "
                f"{int(np.sum(flipped & slivers))} slivers, largest sliver area "
                f"{sliver_area:.0e} of size^2"
            )
        add(f"planar grid + 300 loose + 16 slivers, {mode} pull", what, measured)

    for width in (1e-3, 1e-6):
        needle, needle_faces = generate.triangle_grid(12, 12)
        column = np.abs(needle[:, 0] - 0.5) < 1e-12
        needle[column, 0] = 5.0 / 12.0 + width / 12.0
        pull = np.array([0, 1, 13, 168])
        targets = needle[pull].copy()
        targets[-1] += [0.1, 0.2, 0.0]
        what, result = outcome(needle, needle_faces, pull, targets, mode="mc")
        add(
            f"needle column, aspect {width:g}, MC pull",
            what,
            f"constraint error {result.max_constraint_error:.1e}, "
            + errors(needle, needle_faces, result, pull, targets, np.unique(needle_faces)),
        )

    disc, disc_faces = generate.disc(6)
    for label, pins, targets in [
        ("single pin", [5], disc[[5]] + [0.3, -0.2, 0.0]),
        (
            "every vertex pinned, random targets",
            np.arange(len(disc)),
            disc + np.random.default_rng(3).uniform(-0.01, 0.01, disc.shape) * [1, 1, 0],
        ),
        ("two neighbours pinned to one point", [15, 16], disc[[15, 15]]),
        (
            "pins 1e6 sizes away and 1e-6 apart",
            [0, 5, 17],
            [[0, 0, 0], [1e6 * size_of(disc), 0, 0], [0, 1e-6 * size_of(disc), 0]],
        ),
    ]:
        for mode in ("amap", "mc"):
            what, result = outcome(disc, disc_faces, pins, targets, mode=mode)
            measured = ""
            if result is not None:
                finite = "finite" if np.isfinite(result.vertices).all() else "NaN"
                measured = (
                    f"{finite}, constraint error {result.max_constraint_error:.1e}, "
                    f"pin error {result.max_pin_error:.0e}"
                )
            add(f"disc, {label}, {mode}", what, measured)

    # Targets as Blender stores them (float32) on closed loops of pinned edges: a similarity of
    # the whole disc, and the Möbius image of two flaps; rounding contradicts the exact modes'
    # conditions on the loops by about 1e-8, which the solver must treat as round-off.
    turned = disc @ np.array([[0.8, 0.6, 0.0], [-0.6, 0.8, 0.0], [0.0, 0.0, 1.0]]).T * 1.3
    flaps = [
        int(v) for v in np.unique(disc_faces[[0, 1, len(disc_faces) - 2, len(disc_faces) - 1]])
    ]
    for label, pins, targets in [
        ("every vertex pinned, similarity targets in float32", np.arange(len(disc)), turned),
        (
            f"two flaps pinned ({len(flaps)} vertices), Möbius targets in float32",
            flaps,
            planar_moebius(disc)[flaps],
        ),
    ]:
        rounded = np.asarray(targets, np.float32).astype(float)
        for mode in ("mc", "iap"):
            what, result = outcome(disc, disc_faces, pins, rounded, mode=mode)
            measured = ""
            if result is not None:
                measured = f"constraint error {result.max_constraint_error:.1e}, " + errors(
                    disc, disc_faces, result, pins, rounded, np.arange(len(disc))
                )
            add(f"disc, {label}, {mode}", what, measured)

    # Blocks of four fully pinned quads, the second turned and moved rigidly, in float32: their
    # cross-ratios are the targets' alone, off by the rounding.
    grid, grid_faces = generate.quad_grid(12, 10, 1.2, 1.0)
    grid = np.asarray(grid, float)
    turn = np.array([[np.cos(0.3), -np.sin(0.3), 0.0], [np.sin(0.3), np.cos(0.3), 0.0], [0, 0, 1]])
    for label, lift, systems in [("planar", 0.0, [None]), ("bumpy", 0.05, ["cv", "ed"])]:
        points = grid.copy()
        if lift:
            points[:, 2] = 0.15 * np.sin(3 * points[:, 0]) * np.cos(2 * points[:, 1])
        first, second = points[5 * 13 + 2], points[5 * 13 + 10]
        near = [
            [v for v in range(len(points)) if np.all(np.abs(points[v, :2] - c[:2]) <= 0.105)]
            for c in (first, second)
        ]
        targets = np.vstack(
            [points[near[0]], (points[near[1]] - second) @ turn.T + second + [0, 0.1, lift]]
        )
        rounded = np.asarray(targets, np.float32).astype(float)
        for system in systems:
            kwargs = {"system": system} if system else {}
            pins = near[0] + near[1]
            what, result = outcome(points, grid_faces, pins, rounded, mode="amap", **kwargs)
            measured = ""
            if result is not None:
                measured = f"constraint error {result.max_constraint_error:.1e}"
            name = f"{label} quad grid, 8 fully pinned quads moved rigidly in float32, amap"
            add(name + (f" {system}" if system else ""), what, measured)

    for scale in (1e-160, 1e160):
        what, _ = outcome(disc * scale, disc_faces, [0, 7], disc[[0, 7]] * scale)
        add(f"disc x{scale:g}", what)

    print("| case | what happened | measured |")
    print("|---|---|---|")
    for case, what, measured in rows:
        print(f"| {case} | {what} | {measured} |")


if __name__ == "__main__":
    main()
