"""Writes the demo's planar sample: a triangulated strip bent by four pins (demo/plate.obj, .csv).

Run by tools/demo.sh after the build, with the build's python directory on sys.path.
"""

import sys
from pathlib import Path

import moebius
import numpy as np


def main(out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    vertices, faces = moebius.generate.triangle_grid(24, 6, 4.0, 1.0)
    # Hold two vertices of the left end; lift and turn two of the right end.
    nearest = [
        int(np.argmin(np.linalg.norm(vertices[:, :2] - p, axis=1)))
        for p in ((0.0, 0.0), (0.0, 1.0), (4.0, 0.0), (4.0, 1.0))
    ]
    angle = 0.6
    turn = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    targets = vertices[nearest].copy()
    targets[2:, :2] = (targets[2:, :2] - (4.0, 0.5)) @ turn.T + (3.4, 1.6)
    mesh_path, pins_path = out_dir / "plate.obj", out_dir / "plate_pins.csv"
    moebius.write_obj(mesh_path, vertices, faces)
    with open(pins_path, "w") as pins:
        pins.write("# index x y z\n")
        for index, target in zip(nearest, targets, strict=True):
            pins.write(f"{index} {target[0]:.17g} {target[1]:.17g} {target[2]:.17g}\n")
    print(f"wrote {mesh_path} ({len(vertices)} vertices, {len(faces)} triangles) and {pins_path}")


if __name__ == "__main__":
    main(Path(sys.argv[1]))
