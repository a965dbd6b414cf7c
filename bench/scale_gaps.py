"""The worst scale gaps a scan of 295 cases found (bench/RESULTS.md, "Scale gaps left").

    MOEBIUS_BUILD_DIR=build python3 bench/scale_gaps.py [--shared ../shared]

Each line: a case solved at scale 1, then on the input scaled by 1e-6, 1e6 and 2 (the result
divided back): its largest vertex distance from the unscaled result, relative to the size
(issue 7 asks for 1e-8), iterations and convergence. Scaling by 2 is exact in floating point, so
its gap is 0: the others come from the last bit the scaling rounds, which these solves amplify.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

root = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(os.environ.get("MOEBIUS_BUILD_DIR", root / "build")) / "python"))
import moebius  # noqa: E402

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--shared", type=Path, default=root.parent / "shared")
shared = parser.parse_args().shared

G = moebius.generate


def diag(p):
    return float(np.linalg.norm(p.max(0) - p.min(0)))


def spread_pins(v, k=4):  # farthest-point sampling from the smallest-x vertex
    c = [int(np.lexsort((v[:, 1], v[:, 0]))[0])]
    d = np.linalg.norm(v - v[c[0]], axis=1)
    for _ in range(k - 1):
        c.append(int(np.argmax(d)))
        d = np.minimum(d, np.linalg.norm(v - v[c[-1]], axis=1))
    return np.array(c)


def moved(v, pins, two=False, frac=0.2):  # 3D moves (last pin 20 %, second-last 30 %)
    t = v[pins].copy()
    s = diag(v)
    t[-1] += frac * s * np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    if two:
        t[-2] += 0.3 * s * np.array([-0.7, 0.2, -0.4]) / np.linalg.norm([-0.7, 0.2, -0.4])
    return t


def report(name, solve):
    base = solve(1.0)
    line = [name, f"it={base[2]} conv={base[1]}"]
    for s in (1e-6, 1e6, 2.0):
        x, c, it = solve(s)
        gap = np.linalg.norm(x / s - base[0], axis=1).max() / diag(base[0])
        line.append(f"s={s:g}: gap={gap:.2e} it={it} conv={c}")
    print(" | ".join(line), flush=True)


band_v, band_f = G.circular_quad_band(6, 16)
bp = spread_pins(band_v)  # [40, 48, 36, 44]


# 1. Deformer warm start, band, ED MC: gap 7e-3 before session 24's alpha rule, 6e-9 after
def deformer_band(s, mode):
    d = moebius.Deformer(
        band_v * s,
        band_f,
        bp,
        targets=moved(band_v, bp, frac=0.1) * s,
        mode=mode,
        dim=3,
        system="ed",
    )
    d.solve()
    r = d.solve(moved(band_v, bp, two=True) * s)
    return r.vertices, r.converged, r.iterations


report("Deformer band6x16 ed mc warm", lambda s: deformer_band(s, "mc"))


# 2. plain deform, band: ED and CV MC, ED AMAP (gaps 7e-7 to 2e-3 before, 1e-15 to 1e-7 after)
def deform_band(s, mode, system, two):
    r = moebius.deform(
        band_v * s,
        band_f,
        bp,
        moved(band_v, bp, two=two) * s,
        mode=mode,
        dim=3,
        system=system,
        check=False,
    )
    return r.vertices, r.converged, r.iterations


report("deform band6x16 ed mc two-moved", lambda s: deform_band(s, "mc", "ed", True))
report("deform band6x16 ed mc one-moved", lambda s: deform_band(s, "mc", "ed", False))
report("deform band6x16 ed amap one-moved", lambda s: deform_band(s, "amap", "ed", False))
report("deform band6x16 cv mc two-moved", lambda s: deform_band(s, "mc", "cv", True))

# 3. the Deformer of 1 with AMAP (no exact stage at all): 1.6e-4 before, 2.4e-7 after
report("Deformer band6x16 ed amap warm", lambda s: deformer_band(s, "amap"))

# 4. interpolation on the band (3D, CV-deformed MC pose), t = 1.5: gap 3e-3 before, 6e-5 after
src = moebius.deform(
    band_v, band_f, bp, moved(band_v, bp, two=True), mode="mc", dim=3, system="cv", check=False
).vertices


def interp_band(s):
    r = moebius.Interpolator(band_v * s, src * s, band_f).at(1.5, check=False)
    return r.vertices, r.converged, r.iterations


report("interp band6x16 from-mc t=1.5", interp_band)

# 5. spot (shared mesh) ED MC, 4 spread pins, last moved 15 %: gap 1.6e-4 before, 1.3e-4 after
if not (shared / "meshes").is_dir():
    sys.exit(f"no shared meshes at {shared}: the spot cases are skipped")
spot = moebius.read_obj(shared / "meshes" / "spot.obj")
sv, sf = spot.vertices, spot.faces
sp = spread_pins(sv)
st = moved(sv, sp, frac=0.15)


def spot_mc(s):
    r = moebius.deform(sv * s, sf, sp, st * s, mode="mc", dim=3, system="ed", check=False)
    return r.vertices, r.converged, r.iterations


report("deform spot ed mc pins4", spot_mc)

# 6. spot_pull with region_rings=6 (ED MC): gap 1.6e-4 before, 1.7e-4 after
pp, pt = moebius.read_pins(shared / "cases" / "spot_pull.csv")


def spot_region(s):
    r = moebius.deform(
        sv * s, sf, pp, pt * s, mode="mc", dim=3, system="ed", region_rings=6, check=False
    )
    return r.vertices, r.converged, r.iterations


report("deform spot spot_pull ed mc region_rings=6", spot_region)
