"""Beast's drag on its triangulation with the ED system, against CV on its quads (issue 6).

    MOEBIUS_BUILD_DIR=build python3 bench/triangulated_drag.py [--shared ../shared] [--no-cv]

Splits each polygon of beast.obj into a fan of triangles from a corner whose diagonals are no
edge yet, then drags it as bench_drag does (anchors at the three lowest vertices along y, the
highest moved by 15 % of the size along (1, 0.2, 0.4) in 60 moves, one chord-step iteration
each), releases (the full AMAP solve), and solves cold. Unless --no-cv, it also solves the quads
cold with CV (about 100 s) and prints how far the triangulated release lies from that shape and
the quads' cross-ratio error there.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

root = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(os.environ.get("MOEBIUS_BUILD_DIR", root / "build")) / "python"))
import moebius  # noqa: E402

STEPS = 60


def triangulate(faces):
    """Fans from a corner whose diagonals are no edge yet (beast has quads sharing a diagonal)."""
    polygons = [list(face) for face in faces]
    edges = {frozenset((f[k], f[(k + 1) % len(f)])) for f in polygons for k in range(len(f))}
    triangles = []
    for face in polygons:
        n = len(face)
        for start in range(n):
            turned = face[start:] + face[:start]
            diagonals = [frozenset((turned[0], turned[k])) for k in range(2, n - 1)]
            if not any(diagonal in edges for diagonal in diagonals):
                break
        edges.update(diagonals)
        triangles += [[turned[0], turned[k], turned[k + 1]] for k in range(1, n - 1)]
    return np.array(triangles)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", default=str(root.parent / "shared"))
    parser.add_argument("--no-cv", action="store_true", help="skip the CV cold solve of the quads")
    args = parser.parse_args()
    mesh = moebius.read_obj(str(Path(args.shared) / "meshes" / "beast.obj"))
    vertices = mesh.vertices
    triangles = triangulate(mesh.faces)
    order = np.lexsort((np.arange(len(vertices)), vertices[:, 1]))
    pins = np.append(order[:3], order[-1])
    size = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    direction = np.array([1.0, 0.2, 0.4])
    move = 0.15 * size * direction / np.linalg.norm(direction)
    print(f"beast: {len(triangles)} triangles, {len(vertices)} vertices", flush=True)

    start = time.perf_counter()
    deformer = moebius.Deformer(vertices, triangles, pins, vertices[pins], system="ed")
    setup = time.perf_counter() - start
    start = time.perf_counter()
    deformer.solve(vertices[pins], max_seconds=1.0, chord=True, exact=False)
    warm = time.perf_counter() - start
    print(f"setup {setup:.2f} s, warm {warm:.2f} s", flush=True)
    latencies = []
    for step in range(1, STEPS + 1):
        targets = vertices[pins].copy()
        targets[-1] += move * step / STEPS
        start = time.perf_counter()
        deformer.solve(targets, max_iters=1, chord=True, exact=False)
        latencies.append(1000 * (time.perf_counter() - start))
    latencies = np.array(latencies)
    print(
        f"updates: median {np.median(latencies):.1f} ms, p90 {np.percentile(latencies, 90):.1f}, "
        f"max {latencies.max():.1f}, sum {latencies.sum() / 1000:.2f} s"
    )
    start = time.perf_counter()
    release = deformer.solve(targets)
    print(f"release {time.perf_counter() - start:.2f} s, {release.iterations} iterations")
    start = time.perf_counter()
    cold = moebius.deform(vertices, triangles, pins, targets, system="ed")
    apart = np.abs(cold.vertices - release.vertices).max() / size
    print(
        f"cold {time.perf_counter() - start:.2f} s, {cold.iterations} iterations; "
        f"release - cold {apart:.2e}"
    )
    if args.no_cv:
        return
    start = time.perf_counter()
    quads = moebius.deform(vertices, mesh.faces, pins, targets)
    print(
        f"CV cold on the quads {time.perf_counter() - start:.1f} s, {quads.iterations} iterations"
    )
    off = np.linalg.norm(quads.vertices - release.vertices, axis=1) / size
    print(f"triangulated release against CV: max {off.max():.2e}, median {np.median(off):.2e}")
    cross = moebius.measure(vertices, release.vertices, mesh.faces)["polygon_cross_ratio_max"]
    print(f"quads' cross-ratio error of the triangulated release: {cross:.2e}")


if __name__ == "__main__":
    main()
