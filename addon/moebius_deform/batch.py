"""Headless Möbius Deform: the panel's operators from the command line.

    blender -b SCENE.blend --python-exit-code 1 -P addon/moebius_deform/batch.py -- deform \\
        --object NAME --pins GROUP[:WEIGHT][,GROUP...] --key KEY [--mode amap|mc|iap] \\
        [--alpha-inv A] [--dim auto|2d|3d] [--max-iters N] [--rings K] --save OUT.blend
    blender -b SCENE.blend --python-exit-code 1 -P addon/moebius_deform/batch.py -- project \\
        --object NAME --key KEY [--mode amap|mc|iap] [--weight W] \\
        [--pins GROUP[:WEIGHT][,GROUP...] | --no-pins] [--dim auto|2d|3d] [--max-iters N] \\
        --save OUT.blend
    blender -b SCENE.blend --python-exit-code 1 -P addon/moebius_deform/batch.py -- interpolate \\
        --object NAME --from KEY0 --to KEY1 --steps N [--t0 A --t1 B] [--mc] \\
        [--frames START:END] --save OUT.blend

deform: rest = the Basis, targets = the pinned vertices' positions in KEY, result into KEY.
A pin group is hard unless a weight follows its name (`Head:2.5`: a soft pull of 2.5; `:hard`
spells out the default).
project: Conformalize, the piecewise-Möbius deformation of the Basis nearest to KEY, written
into a new shape key (KEY stays as it is); the pin groups (the object's own, or --pins) hold
their vertices where KEY has them.
interpolate: STEPS + 1 in-between shape keys from KEY0 (t0) to KEY1 (t1), keyframed over the
frames.

Runs from a checkout after the build with no install step: the build's python/ folder
($MOEBIUS_BUILD_DIR/python, else <repo>/build/python) and the folder holding this package go on
sys.path and the add-on is registered unless it already is (an installed copy is then used).
Exit status 0 when the file was saved; on bad input or a failed solve the message goes to stderr,
nothing is saved and the status is 1 (2 for unreadable arguments).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

_DIMENSIONS = {"auto": "AUTO", "2d": "PLANAR", "3d": "SURFACE"}


class BatchError(Exception):
    """Bad input found before an operator runs."""


def prepare_paths() -> None:
    """Puts the build's python/ folder and this package's parent folder first on sys.path."""
    package_parent = Path(__file__).resolve().parent.parent
    build = os.environ.get("MOEBIUS_BUILD_DIR")
    python_dir = Path(build) / "python" if build else package_parent.parent / "build" / "python"
    for path in (python_dir, package_parent):
        if path.is_dir() and str(path) not in sys.path:
            sys.path.insert(0, str(path))


def ensure_registered():
    """Registers the add-on from sys.path unless a copy of it is registered already.

    Returns:
        The package it registered (to unregister when done), or None.
    """
    import bpy

    if hasattr(bpy.types, "MOEBIUS_OT_deform"):
        return None
    import moebius_deform

    moebius_deform.register()
    return moebius_deform


def parser() -> argparse.ArgumentParser:
    main_parser = argparse.ArgumentParser(
        prog="batch.py", description="Run Möbius Deform on a .blend file."
    )
    commands = main_parser.add_subparsers(dest="command", required=True)

    deform = commands.add_parser("deform", help="deform a target shape key")
    deform.add_argument("--object", required=True, help="mesh object name")
    deform.add_argument("--pins", required=True, help="comma-separated pin vertex groups")
    deform.add_argument("--key", required=True, help="target shape key")
    deform.add_argument("--mode", choices=("amap", "mc", "iap"), default="amap")
    deform.add_argument("--alpha-inv", type=float, help="inversion-control weight")
    deform.add_argument("--dim", choices=tuple(_DIMENSIONS), default="auto")
    deform.add_argument("--max-iters", type=int, help="iteration limit")
    deform.add_argument("--rings", type=int, help="deform only K face rings around the pins")
    deform.add_argument("--save", required=True, help="output .blend file")

    project = commands.add_parser(
        "project", help="conformalize a shape key into a new shape key (Conformalize)"
    )
    project.add_argument("--object", required=True, help="mesh object name")
    project.add_argument("--key", required=True, help="shape key to conformalize")
    project.add_argument("--mode", choices=("amap", "mc", "iap"), default="amap")
    project.add_argument("--weight", type=float, help="pull towards the shape key (> 0)")
    pins = project.add_mutually_exclusive_group()
    pins.add_argument(
        "--pins", help="comma-separated pin vertex groups (default: the object's pin groups)"
    )
    pins.add_argument("--no-pins", action="store_true", help="hold no vertices")
    project.add_argument("--dim", choices=tuple(_DIMENSIONS), default="auto")
    project.add_argument("--max-iters", type=int, help="iteration limit")
    project.add_argument("--save", required=True, help="output .blend file")

    interpolate = commands.add_parser("interpolate", help="make keyframed in-between keys")
    interpolate.add_argument("--object", required=True, help="mesh object name")
    interpolate.add_argument("--from", dest="from_key", required=True, help="shape key at t0")
    interpolate.add_argument("--to", dest="to_key", required=True, help="shape key at t1")
    interpolate.add_argument("--steps", type=int, required=True, help="in-between intervals")
    interpolate.add_argument("--t0", type=float, default=0.0)
    interpolate.add_argument("--t1", type=float, default=1.0)
    interpolate.add_argument("--mc", action="store_true", help="exact MC interpolation")
    interpolate.add_argument("--frames", help="START:END (default: the object's setting)")
    interpolate.add_argument("--save", required=True, help="output .blend file")
    return main_parser


def _mesh_object(name: str):
    import bpy

    obj = bpy.data.objects.get(name)
    if obj is None or obj.type != "MESH":
        meshes = ", ".join(sorted(o.name for o in bpy.data.objects if o.type == "MESH"))
        raise BatchError(f"no mesh object '{name}' in the file (mesh objects: {meshes or 'none'})")
    view_layer = bpy.context.view_layer
    if view_layer.objects.get(obj.name) is None:
        raise BatchError(f"'{name}' is not in the view layer '{view_layer.name}'")
    view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def _frames(text: str) -> tuple[int, int]:
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return int(start), int(end)
    except ValueError:
        raise BatchError(f"--frames must be START:END with integer frames, got {text!r}") from None


def _pin_groups(text: str) -> list[tuple[str, float | None]]:
    """GROUP[:WEIGHT] items of a --pins list: (name, soft weight or None for hard).

    A suffix that is no number (and not `hard`) belongs to the name, so group names with a
    colon still work.
    """
    groups = []
    for part in filter(None, (item.strip() for item in text.split(","))):
        name, colon, suffix = part.rpartition(":")
        if not colon:
            groups.append((part, None))
            continue
        if suffix.strip().lower() == "hard":
            groups.append((name, None))
            continue
        try:
            weight = float(suffix)
        except ValueError:
            groups.append((part, None))
            continue
        if not (weight > 0 and math.isfinite(weight)):
            raise BatchError(
                f"--pins: the weight of '{name}' must be a positive number (or 'hard'), "
                f"got {suffix!r}"
            )
        groups.append((name, weight))
    return groups


def _assign(settings, name: str, value, option: str) -> None:
    """Sets a numeric setting; a value outside its range is an error, as Blender would clamp it."""
    rna = settings.bl_rna.properties[name]
    if isinstance(value, float) and not math.isfinite(value):
        raise BatchError(f"{option} must be a finite number, got {value}")
    low, high = rna.hard_min, rna.hard_max
    if not low <= value <= high:
        # Unset bounds are the type's limits (the int32 range, or float's).
        above, below = high < 2**31 - 1 and high < 1e38, low > -(2**31) and low > -1e38

        def shown(bound):
            return str(int(bound)) if rna.type == "INT" else f"{bound:.9g}"

        if above and below:
            bounds = f"between {shown(low)} and {shown(high)}"
        elif value < low:
            bounds = f"at least {shown(low)}"
        else:
            bounds = f"at most {shown(high)}"
        raise BatchError(f"{option} must be {bounds}, got {value}")
    setattr(settings, name, value)


def _set_pin_groups(settings, text: str) -> None:
    groups = _pin_groups(text)
    settings.pin_groups.clear()
    for name, weight in groups:
        item = settings.pin_groups.add()
        item.name = name
        item.hard = weight is None
        if weight is not None:
            item.weight = weight


def _configure_deform(obj, args) -> None:
    settings = obj.moebius
    _set_pin_groups(settings, args.pins)
    settings.target_key = args.key
    settings.mode = args.mode.upper()
    settings.dimension = _DIMENSIONS[args.dim]
    if args.alpha_inv is not None:
        settings.inversion = "CUSTOM"
        _assign(settings, "alpha_inv", args.alpha_inv, "--alpha-inv")
    if args.max_iters is not None:
        _assign(settings, "max_iters", args.max_iters, "--max-iters")
    if args.rings is not None:
        settings.region = "RINGS"
        _assign(settings, "rings", args.rings, "--rings")


def _configure_project(obj, args) -> None:
    settings = obj.moebius
    if args.pins is not None:
        _set_pin_groups(settings, args.pins)
    settings.conformal_use_pins = not args.no_pins
    settings.conformal_key = args.key
    settings.conformal_mode = args.mode.upper()
    settings.dimension = _DIMENSIONS[args.dim]
    if args.weight is not None:
        if not (args.weight > 0 and math.isfinite(args.weight)):
            raise BatchError(f"--weight must be a positive number, got {args.weight:g}")
        _assign(settings, "conformal_weight", args.weight, "--weight")
    if args.max_iters is not None:
        _assign(settings, "max_iters", args.max_iters, "--max-iters")


def _configure_interpolate(obj, args) -> None:
    settings = obj.moebius
    settings.interp_from = args.from_key
    settings.interp_to = args.to_key
    _assign(settings, "interp_steps", args.steps, "--steps")
    _assign(settings, "interp_t0", args.t0, "--t0")
    _assign(settings, "interp_t1", args.t1, "--t1")
    settings.interp_exact_mc = args.mc
    if args.frames is not None:
        start, end = _frames(args.frames)
        _assign(settings, "interp_frame_start", start, "--frames")
        _assign(settings, "interp_frame_end", end, "--frames")


def run(argv: list[str]) -> None:
    """Runs one command on the open file and saves it.

    Raises:
        BatchError: bad input found before the operator runs.
        RuntimeError: the operator reported an error (its message).
        SystemExit: unreadable arguments (argparse).
    """
    import bpy

    args = parser().parse_args(argv)
    obj = _mesh_object(args.object)
    if args.command == "deform":
        _configure_deform(obj, args)
        bpy.ops.moebius.deform()
    elif args.command == "project":
        _configure_project(obj, args)
        bpy.ops.moebius.conformalize()
    else:
        _configure_interpolate(obj, args)
        bpy.ops.moebius.interpolate()
    output = os.path.abspath(args.save)
    if not os.path.isdir(os.path.dirname(output)):
        raise BatchError(f"the folder of --save {output} does not exist")
    bpy.ops.wm.save_as_mainfile(filepath=output, check_existing=False)
    print(f"batch.py: saved {output}")


def main(argv: list[str]) -> int:
    """run() with errors printed to stderr; returns the exit status."""
    try:
        run(argv)
    except (BatchError, RuntimeError, ValueError, TypeError) as exc:
        # Operator errors arrive as RuntimeError("Error: <the reported message>").
        message = str(exc).strip().removeprefix("Error: ")
        print(f"batch.py: error: {message}", file=sys.stderr)
        return 1
    return 0


def _script_arguments() -> list[str]:
    return sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else []


if __name__ == "__main__":
    prepare_paths()
    registered = ensure_registered()
    try:
        status = main(_script_arguments())
    finally:
        # Mirrors the registration: bpy 4.5 as a module hangs at exit with classes registered.
        if registered is not None:
            registered.unregister()
    if status:
        sys.exit(status)
