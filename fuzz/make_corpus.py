#!/usr/bin/env python3
"""Writes the hand-made seeds of fuzz_mesh_solve (byte layout: the head of fuzz_mesh_solve.cpp).

    python3 fuzz/make_corpus.py     (rewrites fuzz/corpus/fuzz_mesh_solve/<seed>.bin)

The regression_*.bin inputs beside them are fuzzer finds, kept as found.
"""

import pathlib
import struct

MODES = {"amap": 0, "mc": 1, "iap": 2}
DIMENSIONS = {"auto": 0, "2d": 1, "3d": 2}
SYSTEMS = {"auto": 0, "cv": 1, "ed": 2}
HARD = 0


def signed_byte(value, scale):
    step = round(value * scale)
    assert -127 <= step <= 127, value
    return step & 0xFF


def coordinate(value):
    if isinstance(value, float) and (abs(value) > 15 or value != round(value * 8) / 8):
        return bytes([0x80]) + struct.pack("<d", value)
    return bytes([signed_byte(value, 8)])


def soft(weight):
    return 127 + round(weight * 8)


def encode(
    vertices,
    faces,
    pins,
    mode="amap",
    dimension="auto",
    system="auto",
    flat=False,
    region=False,
    iterations=3,
):
    out = bytearray(
        [
            MODES[mode],
            DIMENSIONS[dimension],
            SYSTEMS[system],
            (1 if flat else 0) | (2 if region else 0),
            iterations - 1,
        ]
    )
    out.append(len(vertices) - 3)
    for vertex in vertices:
        for value in vertex:
            out += coordinate(value)
    out.append(len(faces) - 1)
    for face in faces:
        out.append({3: 0, 4: 6, 5: 7}[len(face)])
        out += bytes(face)
    out.append(len(pins))
    for vertex, offset, weight in pins:
        out.append(vertex)
        out += bytes(signed_byte(value, 32) for value in offset)
        out.append(weight)
    return bytes(out)


def grid(columns, rows, z=lambda x, y: 0.0):
    vertices = [(x, y, z(x, y)) for y in range(rows + 1) for x in range(columns + 1)]
    faces = []
    for y in range(rows):
        for x in range(columns):
            a = y * (columns + 1) + x
            b, c, d = a + 1, a + columns + 2, a + columns + 1
            faces += [(a, b, c), (a, c, d)]
    return vertices, faces


def main():
    folder = pathlib.Path(__file__).resolve().parent / "corpus" / "fuzz_mesh_solve"
    folder.mkdir(parents=True, exist_ok=True)
    strip_v, strip_f = grid(3, 1)
    corners = [
        (0, (0, 0, 0), HARD),
        (3, (0.5, 0.25, 0), HARD),
        (4, (0, 0, 0), HARD),
        (7, (0.75, 0, 0), HARD),
    ]
    dome_v, dome_f = grid(2, 2, lambda x, y: 0.5 if (x, y) == (1, 1) else 0.0)
    cube_v = [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
    cube_f = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (1, 3, 7, 5), (3, 2, 6, 7), (2, 0, 4, 6)]
    pentagon_v = [(0, 0, 0), (2, 0, 0), (2.5, 1.5, 0), (1, 2.5, 0), (-0.5, 1.5, 0), (1, -1, 0)]
    pentagon_f = [(0, 1, 2, 3, 4), (0, 5, 1)]
    quads_v, _ = grid(2, 1)
    quads_f = [(0, 1, 4, 3), (1, 2, 5, 4)]
    seeds = {
        "strip_amap_2d": encode(strip_v, strip_f, corners, flat=True),
        "strip_mc_2d": encode(strip_v, strip_f, corners, mode="mc", dimension="2d", flat=True),
        "strip_iap_2d": encode(strip_v, strip_f, corners, mode="iap", flat=True),
        "strip_amap_3d": encode(strip_v, strip_f, corners, dimension="3d", system="cv"),
        "dome_ed_3d": encode(
            dome_v,
            dome_f,
            [
                (0, (0, 0, 0), HARD),
                (2, (0, 0, 0), HARD),
                (6, (0, 0, 0), HARD),
                (4, (0, 0, 1), HARD),
            ],
            system="ed",
        ),
        "dome_mc_soft_3d": encode(
            dome_v,
            dome_f,
            [(0, (0, 0, 0), HARD), (8, (0, 0, 0), HARD), (4, (0.5, 0, 0.5), soft(2.0))],
            mode="mc",
        ),
        "cube_quads_cv": encode(
            cube_v,
            cube_f,
            [(0, (0, 0, 0), HARD), (7, (0.5, 0.5, 0.5), HARD), (3, (0, 0, 0.25), soft(1.0))],
            system="cv",
        ),
        "pentagon_2d": encode(
            pentagon_v,
            pentagon_f,
            [(0, (0, 0, 0), HARD), (1, (0, 0, 0), HARD), (3, (0.5, 0.5, 0), HARD)],
            flat=True,
        ),
        "quads_region": encode(
            quads_v,
            quads_f,
            [(0, (0, 0, 0), HARD), (2, (1, 0, 0), HARD)],
            mode="mc",
            region=True,
            flat=True,
        ),
        "one_pin_unreferenced": encode(strip_v + [(3, 3, 3)], strip_f, [(1, (0.5, 0.5, 0), HARD)]),
        "bad_pins": encode(
            strip_v,
            strip_f,
            [
                (0, (0, 0, 0), HARD),
                (0, (1, 0, 0), HARD),
                (0xFF, (0, 0, 0), HARD),
                (2, (0, 0, 0), 253),
            ],
        ),
        "bad_faces": encode(strip_v, [(0, 1, 0xFE), (0, 1, 1), (0, 1, 5), (1, 0, 5)], []),
        "huge_coordinates": encode(
            [(0.0, 0.0, 0.0), (1e300, 0.0, 0.0), (0.0, 1e300, 0.0), (1e300, 1e300, 0.0)],
            [(0, 1, 3), (0, 3, 2)],
            [(0, (0, 0, 0), HARD), (3, (0.5, 0, 0), HARD)],
        ),
        "tiny_coordinates": encode(
            [(0.0, 0.0, 0.0), (1e-300, 0.0, 0.0), (0.0, 1e-300, 0.0), (1e-300, 1e-300, 1e-310)],
            [(0, 1, 3), (0, 3, 2)],
            [(0, (0, 0, 0), HARD), (3, (0.5, 0, 0), HARD)],
        ),
    }
    for name, data in seeds.items():
        (folder / (name + ".bin")).write_bytes(data)


if __name__ == "__main__":
    main()
