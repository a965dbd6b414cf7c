"""Shared helpers of the add-on tests, for both runners.

The same test modules run in Blender 3.4 (`blender -b -P run_blender.py`, a small runner) and in
PyPI's bpy (pytest, conftest.py). Tests are plain functions that assert and raise
unittest.SkipTest to skip, so they need no pytest features.

Paths: the build is $MOEBIUS_BUILD_DIR (else <repo>/build); the zips are in its dist/.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import unittest
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
BUILD_DIR = Path(os.environ.get("MOEBIUS_BUILD_DIR", REPO / "build")).resolve()
DIST_DIR = BUILD_DIR / "dist"
SAMPLES = REPO / "blend_samples"
ADDON_SOURCE = REPO / "addon"

F32 = 2e-6
"""Absolute tolerance for positions stored in Blender (float32, coordinates of size ~1)."""


def have_bpy() -> bool:
    try:
        import bpy  # noqa: F401
    except ImportError:
        return False
    return True


def legacy_zip() -> Path:
    path = DIST_DIR / "moebius_deform.zip"
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: build the project first")
    return path


def extension_zip() -> Path:
    found = sorted(DIST_DIR.glob("moebius_deform-*-*.zip"))
    if len(found) != 1:
        raise FileNotFoundError(f"expected one extension zip in {DIST_DIR}, found {found}")
    return found[0]


def install_addon() -> None:
    """Installs and enables the add-on from the build's zip: the extension in Blender 4.2+,
    the legacy add-on before."""
    import bpy

    if bpy.app.version >= (4, 2, 0):
        bpy.ops.extensions.package_install_files(
            filepath=str(extension_zip()), repo="user_default", enable_on_install=True
        )
    else:
        bpy.ops.preferences.addon_install(filepath=str(legacy_zip()), overwrite=True)
        bpy.ops.preferences.addon_enable(module="moebius_deform")
    if not hasattr(bpy.types, "MOEBIUS_OT_deform"):
        raise RuntimeError("the add-on did not register its operators")


def addon():
    """The installed add-on's package module."""
    import bpy

    return sys.modules[bpy.types.MOEBIUS_OT_deform.__module__.rpartition(".")[0]]


def core():
    """The add-on's core module: the installed one under Blender, else the checkout's."""
    if have_bpy():
        return addon().core
    for path in (BUILD_DIR / "python", ADDON_SOURCE):
        if str(path) not in sys.path:
            sys.path.insert(0, str(path))
    from moebius_deform import core as checkout_core

    return checkout_core


def library():
    """The `moebius` package the add-on runs on."""
    return core().moebius


@contextlib.contextmanager
def patched(owner, name: str, value):
    original = getattr(owner, name)
    setattr(owner, name, value)
    try:
        yield
    finally:
        setattr(owner, name, original)


def linear_blend(from_co, to_co, faces, t, exact_mc):
    """Test-only stand-in for the library's interpolation."""
    return (1.0 - t) * np.asarray(from_co) + t * np.asarray(to_co)


def stand_in(**settings):
    """Replaces core.library_interpolator in tests: the linear blend, whatever the settings."""
    return linear_blend


def skip_unless_3d() -> None:
    """Skips when the library cannot solve 3D yet (UnsupportedError on a small sphere)."""
    moebius = library()
    vertices, faces = moebius.generate.uv_sphere(4, 6)
    try:
        moebius.deform(vertices, faces, [0], vertices[:1])
    except moebius.UnsupportedError as exc:
        raise unittest.SkipTest(f"the library raises UnsupportedError: {exc}") from None


def temp_dir() -> Path:
    return Path(tempfile.mkdtemp(prefix="moebius-addon-test-"))


# --- Blender data ------------------------------------------------------------------------------


def open_sample(name: str, obj_name: str):
    """Opens blend_samples/NAME and makes OBJ_NAME the only selected, active object."""
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(SAMPLES / name))
    return activate(bpy.data.objects[obj_name])


def activate(obj):
    import bpy

    if bpy.context.object is not None and bpy.context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    for other in bpy.context.view_layer.objects:
        other.select_set(False)
    bpy.context.view_layer.objects.active = obj
    obj.select_set(True)
    return obj


def new_scene() -> None:
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)


def mesh_object(name: str, vertices, faces):
    """A new mesh object in the current scene, active and selected."""
    import bpy

    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(np.asarray(vertices).tolist(), [], np.asarray(faces).tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return activate(obj)


def co(collection) -> np.ndarray:
    """(n, 3) float64 positions of vertices or shape-key points."""
    buffer = np.empty(len(collection) * 3, dtype=np.float32)
    collection.foreach_get("co", buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def set_co(collection, values) -> None:
    collection.foreach_set("co", np.asarray(values, dtype=np.float32).reshape(-1))


def key_co(obj, name: str) -> np.ndarray:
    return co(obj.data.shape_keys.key_blocks[name].data)


def faces_of(obj):
    return addon().blender_data.mesh_faces(obj.data)


def pins_of(obj) -> np.ndarray:
    data = addon().blender_data
    names = [group.name for group in obj.moebius.pin_groups]
    return core().pinned_vertices(data.group_memberships(obj, names))


def evaluated_co(obj) -> np.ndarray:
    import bpy

    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = evaluated.to_mesh()
    try:
        return co(mesh.vertices)
    finally:
        evaluated.to_mesh_clear()


def snapshot(obj) -> dict:
    """Everything an operator could change on an object, to compare before and after."""
    mesh = obj.data
    state = {
        "mesh": co(mesh.vertices),
        "attributes": sorted(a.name for a in mesh.attributes if not a.name.startswith(".")),
        "vertex_groups": [group.name for group in obj.vertex_groups],
        "pin_groups": [group.name for group in obj.moebius.pin_groups],
        "mode": obj.mode,
        "keys": None,
    }
    if mesh.shape_keys is not None:
        state["keys"] = [
            (block.name, block.value, co(block.data)) for block in mesh.shape_keys.key_blocks
        ]
        state["animated"] = mesh.shape_keys.animation_data is not None
    return state


def assert_unchanged(before: dict, after: dict) -> None:
    assert before.keys() == after.keys(), (before.keys(), after.keys())
    for name in before:
        if name == "keys" and before[name] is not None:
            assert [k[:2] for k in before[name]] == [k[:2] for k in after[name]]
            for (key, _, a), (_, _, b) in zip(before[name], after[name], strict=True):
                assert np.array_equal(a, b), f"shape key {key} changed"
        elif isinstance(before[name], np.ndarray):
            assert np.array_equal(before[name], after[name]), f"{name} changed"
        else:
            assert before[name] == after[name], (name, before[name], after[name])


def expect_error(operator, fragment: str, *args, **kwargs) -> str:
    """Runs a bpy.ops operator that must report an error containing `fragment`."""
    try:
        operator(*args, **kwargs)
    except RuntimeError as exc:
        message = str(exc)
        assert fragment in message, f"expected {fragment!r} in {message!r}"
        return message
    raise AssertionError(f"{operator} did not report an error (expected {fragment!r})")


def exact_state(obj) -> dict:
    """What a failed or cancelled operator must leave bit for bit: the mesh's coordinates (raw
    float32 bytes), every shape key with its settings and coordinates, the active key, the
    keys' animation, the attributes and the vertex groups."""
    mesh = obj.data
    state = {
        "mode": obj.mode,
        "mesh": _raw_co(mesh.vertices),
        "attributes": sorted(a.name for a in mesh.attributes if not a.name.startswith(".")),
        "vertex_groups": [group.name for group in obj.vertex_groups],
        "active_shape_key_index": obj.active_shape_key_index,
        "show_only_shape_key": obj.show_only_shape_key,
        "keys": None,
    }
    key = mesh.shape_keys
    if key is not None:
        state["use_relative"] = key.use_relative
        state["reference_key"] = key.reference_key.name
        state["keys"] = [
            {
                "name": block.name,
                "value": block.value,
                "slider": (block.slider_min, block.slider_max),
                "mute": block.mute,
                "relative_key": block.relative_key.name,
                "vertex_group": block.vertex_group,
                "interpolation": block.interpolation,
                "co": _raw_co(block.data),
            }
            for block in key.key_blocks
        ]
        curves = addon().blender_data.fcurves(key)
        state["fcurves"] = (
            None
            if curves is None
            else sorted(
                (curve.data_path, tuple(tuple(p.co) for p in curve.keyframe_points))
                for curve in curves
            )
        )
    return state


def _raw_co(collection) -> bytes:
    buffer = np.empty(len(collection) * 3, dtype=np.float32)
    collection.foreach_get("co", buffer)
    return buffer.tobytes()


def assert_same_state(before: dict, after: dict, label: str = "") -> None:
    assert before.keys() == after.keys(), (label, before.keys(), after.keys())
    for name in before:
        if name == "keys" and before[name] is not None:
            names = [block["name"] for block in before[name]]
            assert names == [block["name"] for block in after[name]], (label, names)
            for old, new in zip(before[name], after[name], strict=True):
                for field in old:
                    assert old[field] == new[field], f"{label}: shape key {old['name']} {field}"
        else:
            assert before[name] == after[name], f"{label}: {name} changed"


class Event:
    """A stand-in for bpy.types.Event: what DragPinsModal reads."""

    def __init__(self, kind, value="NOTHING", x=0, y=0):
        self.type, self.value = kind, value
        self.mouse_x, self.mouse_y = x, y
        self.mouse_region_x, self.mouse_region_y = x, y


PIXEL = 0.01
"""Object-space length of one pixel of the stand-in top view of drag_probe."""


def drag_probe(preview_iterations=None, confirm_slice_iterations=10**9, ahead_delay=None):
    """The Drag Pins logic with a stand-in top view: pixel (x, y) is PIXEL * (x, y) in the
    view plane through the handles, looking down -z; no real modal handler. Updates take
    `preview_iterations` (None: the operator's default). The confirm
    runs in slices of `confirm_slice_iterations` (the default: one slice, not timed);
    the exact stage is solved ahead after `ahead_delay` seconds of rest (None: never, so
    timer events only refine whatever the machine's speed)."""

    class Probe(addon().operators.DragPinsModal):
        def __init__(self):
            self.preview_iterations = (
                addon().core.DRAG_PREVIEW_ITERATIONS
                if preview_iterations is None
                else preview_iterations
            )
            self.confirm_slice_iterations = confirm_slice_iterations
            self.ahead_delay = ahead_delay
            self.reports = []
            self.handled = False

        def report(self, kinds, message):
            self.reports.append((set(kinds), message))

        def viewport_ray(self, context, obj, anchor):
            def ray(event):
                point = np.array([event.mouse_x * PIXEL, event.mouse_y * PIXEL, anchor[2] + 1.0])
                return point, np.array([0.0, 0.0, -1.0])

            return ray

        def add_handler(self, context):
            self.handled = True

    return Probe()


def operator_probe(operator_class):
    """A plain-Python stand-in for a registered _MeshOperator class, so that a test sees what
    `execute` returns and reports (bpy.ops only shows the reports, as an exception)."""
    operators = addon().operators

    class Probe(operators._MeshOperator):
        def __init__(self):
            self.reports = []

        def report(self, kinds, message):
            self.reports.append((set(kinds), message))

    for name, value in vars(operator_class).items():
        if not name.startswith("__") and name != "bl_rna":
            setattr(Probe, name, value)
    return Probe()
