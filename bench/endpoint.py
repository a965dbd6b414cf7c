"""How well defined the exact stages' end point is: scale and path (alpha decay) dependence.

    MOEBIUS_BUILD_DIR=build python3 bench/endpoint.py CASE MODE TAG [--shared ../shared]
        [--path-end]

CASE is disc (the 4.4k-face disc with bench_planar's handle pins), disc<R> (disc(R)), woody,
spot or cow; MODE mc or iap. Prints one JSON line: iterations, seconds, energy, constraint
error, the largest vertex distance (fraction of the bounding-box diagonal) between the unscaled
result and the 1e-6 / 1e6 copies (`gap`) and the result with alpha decay 0.25 (`decay_gap`,
needs a build with the MOEBIUS_DECAY override of commit b0c976b; otherwise 0), and with a TAG
other than "base", the distance to the "base" run saved before (`dist_base`). `--path-end`
solves with end_at_minimiser=False (the exact stage ends where its path freezes the energy);
`kkt_steps` counts the SQP steps of the end phase and `kkt_abandoned` whether it gave up.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

root = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(os.environ.get("MOEBIUS_BUILD_DIR", root / "build")) / "python"))
import moebius  # noqa: E402

CASES = {
    "woody": ("woody", "woody_pull"),
    "spot": ("spot", "spot_pull"),
    "cow": ("cow", "cow_twist"),
}


def disc_case(rings: int):
    """bench_planar's handle pins: 4 anchors at 10% of the width, 4 handles at 90% turned 20
    degrees about their centre and moved up by 20% of the height."""
    vertices, faces = moebius.generate.disc(rings)
    vertices = np.asarray(vertices, float)
    lo, hi = vertices.min(0), vertices.max(0)
    width, height = hi[0] - lo[0], hi[1] - lo[1]
    half = 0.03 * np.hypot(width, height)
    mid = lo[1] + 0.5 * height

    def corners(cx: float, cy: float) -> list[int]:
        chosen = []
        for dx, dy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            d = np.hypot(vertices[:, 0] - (cx + dx * half), vertices[:, 1] - (cy + dy * half))
            chosen.append(int(np.argmin(d)))
        return chosen

    anchors = corners(lo[0] + 0.1 * width, mid)
    handle = corners(lo[0] + 0.9 * width, mid)
    centre = vertices[handle].mean(0)
    c, s = np.cos(np.radians(20.0)), np.sin(np.radians(20.0))
    targets = [vertices[v] for v in anchors]
    for v in handle:
        d = vertices[v] - centre
        targets.append(
            np.array(
                [
                    centre[0] + c * d[0] - s * d[1],
                    centre[1] + 0.2 * height + s * d[0] + c * d[1],
                    vertices[v, 2],
                ]
            )
        )
    return vertices, np.asarray(faces), np.array(anchors + handle), np.array(targets)


def load_case(name: str, shared: Path):
    if name.startswith("disc"):
        return disc_case(int(name[4:] or 27))
    mesh, pins = CASES[name]
    obj = moebius.read_obj(shared / "meshes" / f"{mesh}.obj")
    pin_data = moebius.read_pins(shared / "cases" / f"{pins}.csv")
    return (
        np.asarray(obj.vertices, float),
        obj.faces,
        np.asarray(pin_data.pins),
        np.asarray(pin_data.targets, float),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case")
    parser.add_argument("mode", choices=["mc", "iap"])
    parser.add_argument("tag")
    parser.add_argument("--shared", type=Path, default=root.parent / "shared")
    parser.add_argument("--path-end", action="store_true")
    args = parser.parse_args()
    vertices, faces, pins, targets = load_case(args.case, args.shared)
    diagonal = float(np.linalg.norm(np.ptp(vertices, axis=0)))

    def run(scale: float = 1.0):
        start = time.perf_counter()
        result = moebius.deform(
            vertices * scale,
            faces,
            pins,
            targets * scale,
            mode=args.mode,
            check=False,
            end_at_minimiser=not args.path_end,
        )
        return np.asarray(result.vertices) / scale, result, time.perf_counter() - start

    def distance(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.abs(a - b).max() / diagonal)

    positions, result, seconds = run()
    last = result.history[-1] if result.history else {}
    out = {
        "iterations": result.iterations,
        "seconds": round(seconds, 2),
        "converged": result.converged,
        "kkt_steps": sum(1 for h in result.history if h["kkt"]),
        "kkt_abandoned": any(h["kkt_abandoned"] for h in result.history),
        "energy": last.get("energy"),
        "constraint_error": last.get("constraint_error"),
        "gap": max(distance(run(scale)[0], positions) for scale in (1e-6, 1e6)),
    }
    os.environ["MOEBIUS_DECAY"] = "0.25"
    decayed, decayed_result, _ = run()
    del os.environ["MOEBIUS_DECAY"]
    out["decay_gap"] = distance(decayed, positions)
    out["decay_iterations"] = decayed_result.iterations
    saved = Path(tempfile.gettempdir()) / f"moebius_endpoint_{args.case}_{args.mode}_base.npy"
    if args.tag == "base":
        np.save(saved, positions)
    elif saved.exists():
        out["dist_base"] = distance(positions, np.load(saved))
    print(args.case, args.mode, args.tag, json.dumps(out))


if __name__ == "__main__":
    main()
