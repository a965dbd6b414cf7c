"""Interactive drag benchmark of the Python API: moebius.Deformer follows a scripted drag.

A drag starts as Drag Pins starts one: an AMAP solve for the pins as they are, budgeted 1 s
(`warm_s`; chord steps where the previews are relaxed). --preview says what the previews of a 3D
polygon mesh solve (Deformer.solve's `preview`: auto, full or relaxed; a * after the name marks
relaxed ones). One handle then moves in `--steps` small moves (one budgeted solve each with
chord steps, as the Blender operator does per mouse move; `--seconds 0.03` adds the operator's
time budget per update), then the release solve runs to convergence; prints the latency per
update (median, p90, max, measured around the Python call), the release time, a cold
moebius.deform with the same targets and the distance between the two (relative to the mesh
size; in mode mc the release starts cold, as Drag Pins' confirm does, so that distance is 0
unless --warm-release starts it from the drag's iterate; AMAP and CV solves go on from the drag,
but after relaxed previews from where a cold solve starts). With --slices S the release runs as
the Blender operator's confirm does, in time-budgeted solves of S seconds that each resume the
last (the viewport stays responsive in between): `slices` counts them and `max_slice_ms` is the
longest. With --rest R the mouse rests R seconds before the release, and the time goes where
Drag Pins spends it: refining the preview until it settles, then (mode mc) solving the exact
stage ahead in slices (of --slices S, default 0.1 s) until it converges; `ahead_s` is the time
so spent and `release_s` what is left for the release. Meshes: a 10k-face disc and a 10k-face
sphere (moebius.generate), spot and beast from ../shared/meshes (skipped with a message when
absent).

    python3 bench/drag.py [--build build] [--shared ../shared] [--only disc,sphere,spot,beast]
                          [--steps 60] [--iterations 1] [--seconds 0.03] [--mode amap|mc]
                          [--no-chord] [--path-end] [--preview auto|full|relaxed]
                          [--slices 0.1] [--rest 1.0] [--warm-release]

The package comes from --build (default $MOEBIUS_BUILD_DIR, else <repo>/build)/python.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
WARM_SECONDS = 1.0  # the add-on's DRAG_WARM_SECONDS
SCENES = ("disc", "sphere", "spot", "beast")


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _anchored(name, vertices, faces, direction):
    """Anchors at the three lowest vertices along y, the handle the highest, moved by 15% of
    the size (the scenes of bench_drag.cpp)."""
    order = np.lexsort((np.arange(len(vertices)), vertices[:, 1]))
    pins = np.append(order[:3], order[-1])
    size = float(np.linalg.norm(np.ptp(vertices, axis=0)))
    move = 0.15 * size * np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    return name, vertices, faces, pins, move


def _scenes(moebius, shared: Path, only: list[str]):
    for name in only:
        if name == "disc":
            vertices, faces = moebius.generate.disc(41)  # about 10k triangles
            yield _anchored("disc_10k", vertices, faces, [1.0, 0.5, 0.0])
        elif name == "sphere":
            vertices, faces = moebius.generate.uv_sphere(50, 100)  # 10k triangles
            yield _anchored("sphere_10k", vertices, faces, [1.0, 0.3, 0.5])
        else:
            path = shared / "meshes" / f"{name}.obj"
            if not path.is_file():
                print(f"{name}: skipped, {path} not found", flush=True)
                continue
            mesh = moebius.read_obj(str(path))
            yield _anchored(name, mesh.vertices, mesh.faces, [1.0, 0.2, 0.4])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--build", default=os.environ.get("MOEBIUS_BUILD_DIR", REPO / "build"))
    parser.add_argument("--shared", default=REPO / ".." / "shared")
    parser.add_argument("--only", default=",".join(SCENES))
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--iterations", type=int, default=1, help="per update")
    parser.add_argument("--seconds", type=float, default=None, help="time budget per update")
    parser.add_argument("--mode", choices=("amap", "mc"), default="amap")
    parser.add_argument("--no-chord", action="store_true")
    parser.add_argument("--preview", choices=("auto", "full", "relaxed"), default="auto")
    parser.add_argument(
        "--path-end",
        action="store_true",
        help="end_at_minimiser=False (exact stage ends on its path)",
    )
    parser.add_argument("--slices", type=float, default=None, help="release in slices of S s")
    parser.add_argument("--rest", type=float, default=None, help="rest R s before the release")
    parser.add_argument(
        "--warm-release",
        action="store_true",
        help="release from the drag's iterate (not cold, as Drag Pins confirms)",
    )
    args = parser.parse_args()
    only = [name for name in args.only.split(",") if name]
    unknown = sorted(set(only) - set(SCENES))
    if unknown:
        parser.error(f"unknown scene {unknown[0]!r}: choose from {', '.join(SCENES)}")
    if args.steps < 1 or args.iterations < 1:
        parser.error("--steps and --iterations must be at least 1")
    if args.seconds is not None and not args.seconds > 0:
        parser.error("--seconds must be positive")
    if args.slices is not None and not args.slices > 0:
        parser.error("--slices must be positive")
    if args.rest is not None and not args.rest >= 0:
        parser.error("--rest must not be negative")
    if args.rest is not None and args.slices is None:
        args.slices = 0.1

    package = Path(args.build).resolve() / "python"
    sys.path.insert(0, str(package))
    try:
        import moebius
    except ImportError as exc:
        print(f"drag.py: cannot import moebius from {package}: build first ({exc})")
        return 2

    chord = not args.no_chord
    print(f"cpu: {_cpu()}")
    print(
        f"python {platform.python_version()}, moebius from {package}\n"
        f"steps {args.steps}, {args.iterations} iteration(s) per update"
        + (" (chord steps)" if chord else "")
        + f", mode {args.mode}"
        + (" (AMAP preview, exact on release)" if args.mode == "mc" else "")
    )
    header = (
        f"{'mesh':<11} {'faces':>7} {'setup_s':>8} {'warm_s':>7} {'median_ms':>9} {'p90_ms':>8} "
        f"{'max_ms':>8} {'native_ms':>9} {'release_s':>9} {'cold_s':>8} {'release-cold':>12}"
        + (f" {'slices':>6} {'max_slice_ms':>12}" if args.slices else "")
        + (f" {'ahead_s':>7}" if args.rest is not None else "")
    )
    print(header, flush=True)
    for name, vertices, faces, pins, move in _scenes(moebius, Path(args.shared), only):
        start = time.perf_counter()
        minimiser = not args.path_end
        deformer = moebius.Deformer(
            vertices, faces, pins, mode=args.mode, end_at_minimiser=minimiser
        )
        setup = time.perf_counter() - start
        start = time.perf_counter()
        relaxed = chord and deformer.relaxes_previews(args.preview)
        deformer.solve(exact=False, chord=relaxed, max_seconds=WARM_SECONDS, preview=args.preview)
        warm = time.perf_counter() - start
        targets = vertices[pins].copy()
        handle = targets[-1].copy()
        latencies, native = [], []
        for step in range(1, args.steps + 1):
            targets[-1] = handle + move * (step / args.steps)
            start = time.perf_counter()
            preview = deformer.solve(
                targets,
                max_iters=args.iterations,
                max_seconds=args.seconds,
                exact=False,
                chord=chord,
                preview=args.preview,
            )
            latencies.append(1e3 * (time.perf_counter() - start))
            native.append(1e3 * preview.seconds)
        # As Drag Pins: an exact stage after AMAP starts cold; AMAP and CV go on from the drag.
        cold = args.mode != "amap" and preview.system != "cv" and not args.warm_release
        released = None
        ahead_seconds = 0.0
        if args.rest is not None:
            released, ahead_seconds = _rest(deformer, targets, preview, args, chord, cold)
        start = time.perf_counter()
        slices = []
        if args.slices:  # (a solve finished ahead leaves nothing to do)
            while released is None or (not released.converged and released.budget_exhausted):
                begin = time.perf_counter()
                released = deformer.solve(
                    targets if released is None else None,
                    max_seconds=args.slices,
                    cold=cold and released is None,
                    release_first=preview.relaxed_preview,  # as Drag Pins' confirm
                )
                slices.append(1e3 * (time.perf_counter() - begin))
        else:
            released = deformer.solve(targets, cold=cold, release_first=preview.relaxed_preview)
        release = time.perf_counter() - start
        start = time.perf_counter()
        cold = moebius.deform(
            vertices,
            faces,
            pins,
            targets,
            mode=args.mode,
            check=False,
            end_at_minimiser=minimiser,
        )
        cold_seconds = time.perf_counter() - start
        size = float(np.linalg.norm(np.ptp(cold.vertices, axis=0)))
        distance = float(np.linalg.norm(released.vertices - cold.vertices, axis=1).max()) / size
        note = "" if released.converged and cold.converged else "  (not converged)"
        label = name + ("*" if preview.relaxed_preview else "")
        print(
            f"{label:<11} {len(faces):>7} {setup:>8.3f} {warm:>7.3f} {np.median(latencies):>9.1f} "
            f"{np.percentile(latencies, 90):>8.1f} {max(latencies):>8.1f} "
            f"{np.median(native):>9.1f} {release:>9.3f} {cold_seconds:>8.3f} "
            f"{distance:>12.2e}"
            + (f" {len(slices):>6} {max(slices, default=0.0):>12.1f}" if args.slices else "")
            + (f" {ahead_seconds:>7.3f}" if args.rest is not None else "")
            + note,
            flush=True,
        )
    return 0


def _rest(deformer, targets, preview, args, chord, cold):
    """The mouse at rest for args.rest seconds, as Drag Pins spends it: the preview refined
    until settled, then (exact modes) the full solve ahead in slices of args.slices; returns
    the last full-solve result (None when none ran) and the seconds the solve ahead took."""
    start = time.perf_counter()
    while not preview.converged and time.perf_counter() - start < args.rest:
        preview = deformer.solve(
            max_iters=args.iterations, exact=False, chord=chord, preview=args.preview
        )
    ahead_start = time.perf_counter()
    ahead = None
    while args.mode != "amap" and time.perf_counter() - start < args.rest:
        ahead = deformer.solve(
            targets if ahead is None else None,
            max_seconds=args.slices,
            cold=cold and ahead is None,
        )
        if ahead.converged or not ahead.budget_exhausted:
            break
    return ahead, (time.perf_counter() - ahead_start if ahead is not None else 0.0)


if __name__ == "__main__":
    sys.exit(main())
