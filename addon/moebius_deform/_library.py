"""Imports the native `moebius` package the add-on runs on.

The legacy add-on zip vendors it as `moebius_deform/moebius/`; the extension installs it as a
wheel (a top-level `moebius`); a checkout puts the build's python/ folder on sys.path (batch.py).
The vendored copy wins when present, so an installed zip never picks up a stray `moebius`.
"""

from __future__ import annotations

import os
import sys

if os.path.isdir(os.path.join(os.path.dirname(__file__), "moebius")):
    try:
        from . import moebius
    except ImportError as exc:
        raise ImportError(
            "the moebius package inside Möbius Deform does not load in this Blender's Python "
            f"{sys.version.split()[0]}: install the zip built for it ({exc})"
        ) from exc
else:
    try:
        import moebius
    except ImportError as exc:
        raise ImportError(
            "Möbius Deform needs the native `moebius` package: install the add-on from "
            "build/dist/moebius_deform.zip (or the extension zip), or put the build's python/ "
            f"folder on sys.path ({exc})"
        ) from exc

__all__ = ["moebius"]
