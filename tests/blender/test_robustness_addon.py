"""Issue 7 in Blender: a failed, cancelled or unconverged solve leaves the mesh and its shape
keys bit for bit as they were (the operator cancels and reports an error), and a saved .blend
keeps every add-on setting. Blender 3.4 and bpy 4.5 / 5.0."""

from __future__ import annotations

import contextlib
import math

import bpy
import harness
import numpy as np
from harness import Event, drag_probe


def _gingerbread():
    """The sample with more than the solve needs, so that any stray write shows: a third shape
    key with its own value, slider range, vertex group and keyframes, made the active key while
    'Wave' is the target."""
    obj = harness.open_sample("gingerbread.blend", "Gingerbread")
    basis = harness.key_co(obj, "Basis")
    extra = obj.shape_key_add(name="Extra", from_mix=False)
    harness.set_co(extra.data, basis * [1.0, 1.25, 1.0])
    extra.slider_min, extra.slider_max = -0.5, 2.0
    extra.vertex_group = "Head"
    for frame, value in ((1, 0.0), (10, 0.75)):
        extra.value = value
        extra.keyframe_insert("value", frame=frame)
    extra.value = 0.3
    obj.moebius.target_key = "Wave"
    obj.moebius.conformal_key = "Wave"
    obj.moebius.interp_from, obj.moebius.interp_to = "Basis", "Wave"
    obj.moebius.interp_steps = 3
    obj.active_shape_key_index = obj.data.shape_keys.key_blocks.find("Extra")
    return obj


def _key(obj, name):
    return obj.data.shape_keys.key_blocks[name]


def _set_point(obj, key_name, vertex, values):
    block = _key(obj, key_name)
    co = harness.co(block.data)
    co[vertex] = values
    harness.set_co(block.data, co)


def _first_pin(obj):
    return int(harness.pins_of(obj)[0])


def _operators():
    return harness.addon().operators


def _expect_failure(obj, operator_name, fragment, label):
    """Runs the operator through bpy.ops (it must report an error containing `fragment`) and
    through a plain-Python probe of its class (it must return CANCELLED with an ERROR
    report); neither may change anything."""
    before = harness.exact_state(obj)
    harness.expect_error(getattr(bpy.ops.moebius, operator_name), fragment)
    harness.assert_same_state(before, harness.exact_state(obj), f"{label} (bpy.ops)")
    probe = harness.operator_probe(getattr(bpy.types, f"MOEBIUS_OT_{operator_name}"))
    assert probe.execute(bpy.context) == {"CANCELLED"}, label
    errors = [message for kinds, message in probe.reports if "ERROR" in kinds]
    assert errors and fragment in errors[0], (label, probe.reports)
    harness.assert_same_state(before, harness.exact_state(obj), f"{label} (execute)")


@contextlib.contextmanager
def _cancelling_progress(after=2):
    """blender_data.progress whose callback cancels the solve at iteration `after`."""
    data = harness.addon().blender_data

    @contextlib.contextmanager
    def cancelling(window_manager, total):
        yield lambda info: info["iteration"] < after

    with harness.patched(data, "progress", cancelling):
        yield


# --- (a) failed solves -------------------------------------------------------------------------


def _degenerate_rest(obj):
    """A mesh validation error: two vertices of a face coincide in the Basis (the rest)."""
    basis = harness.key_co(obj, "Basis")
    face = obj.data.polygons[0].vertices
    _set_point(obj, "Basis", face[1], basis[face[0]])
    # As Blender keeps them: the mesh's own coordinates are the Basis.
    harness.set_co(obj.data.vertices, harness.key_co(obj, "Basis"))
    return "zero length"


def _nan_target(obj):
    _set_point(obj, "Wave", _first_pin(obj), [math.nan, 0.0, 0.0])
    return "not finite"


def _lifted_target_in_the_plane(obj):
    obj.moebius.dimension = "PLANAR"
    co = harness.key_co(obj, "Wave")[_first_pin(obj)]
    _set_point(obj, "Wave", _first_pin(obj), co + [0.0, 0.0, 0.25])
    return "off the mesh plane"


def _iap_on_a_surface(obj):
    obj.moebius.mode = "IAP"
    obj.moebius.conformal_mode = "IAP"
    obj.moebius.dimension = "SURFACE"
    return "planar only"


def _unexpected_library_error(obj):
    """Not a MoebiusError: what an operator must still report and cancel cleanly."""
    return "ZeroDivisionError"


@contextlib.contextmanager
def _failing(name, function):
    core = harness.core()
    if function is _unexpected_library_error:

        def broken(*args, **kwargs):
            raise ZeroDivisionError("a stand-in for an unexpected failure")

        with harness.patched(core, name, broken):
            yield
    else:
        yield


def test_failed_deform_changes_nothing():
    for setup in (
        _degenerate_rest,
        _nan_target,
        _lifted_target_in_the_plane,
        _iap_on_a_surface,
        _unexpected_library_error,
    ):
        for mode in ("OBJECT", "EDIT"):
            obj = _gingerbread()
            fragment = setup(obj)
            bpy.ops.object.mode_set(mode=mode)
            with _failing("solve", setup):
                _expect_failure(obj, "deform", fragment, f"{setup.__name__} in {mode}")
            assert obj.mode == mode
            bpy.ops.object.mode_set(mode="OBJECT")


def test_failed_deform_of_an_unusable_pin_group_changes_nothing():
    # Pins on loose vertices alone (no face uses them; with others they are left out).
    harness.new_scene()
    vertices, faces = harness.library().generate.triangle_grid(4, 4)
    vertices = np.vstack([vertices, [[2.0, 2.0, 0.0], [2.5, 2.0, 0.0]]])
    obj = harness.mesh_object("Grid", vertices, faces)
    assert bpy.ops.moebius.add_target() == {"FINISHED"}
    loose = [len(vertices) - 2, len(vertices) - 1]
    obj.vertex_groups.new(name="Pins").add(loose, 1.0, "REPLACE")
    obj.moebius.pin_groups.add().name = "Pins"
    _expect_failure(obj, "deform", "only loose vertices", "loose pinned vertices")


def test_failed_conformalize_changes_nothing():
    for setup in (_degenerate_rest, _iap_on_a_surface, _unexpected_library_error):
        obj = _gingerbread()
        fragment = setup(obj)
        with _failing("conformalize", setup):
            _expect_failure(obj, "conformalize", fragment, setup.__name__)
    obj = _gingerbread()
    _set_point(obj, "Wave", 3, [math.nan, 0.0, 0.0])
    _expect_failure(obj, "conformalize", "shape_vertices: vertex 3", "NaN in the shape")


def test_failed_interpolation_changes_nothing():
    obj = _gingerbread()
    fragment = _degenerate_rest(obj)
    _expect_failure(obj, "interpolate", fragment, "degenerate From")
    obj = _gingerbread()
    _set_point(obj, "Wave", 3, [0.0, math.inf, 0.0])
    _expect_failure(obj, "interpolate", "to_vertices: vertex 3", "inf in To")
    obj = _gingerbread()
    with harness.patched(harness.core(), "inbetween_shapes", _raise_zero_division):
        _expect_failure(obj, "interpolate", "ZeroDivisionError", "unexpected")


def _raise_zero_division(*args, **kwargs):
    raise ZeroDivisionError("a stand-in for an unexpected failure")


def test_failed_drag_changes_nothing():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    _degenerate_rest(obj)
    before = harness.exact_state(obj)
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any("ERROR" in kinds and "zero length" in m for kinds, m in operator.reports)
    harness.assert_same_state(before, harness.exact_state(obj), "drag of a degenerate mesh")

    # A failure in the middle of the drag: the previews written so far go back.
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    before = harness.exact_state(obj)
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    assert operator.modal(bpy.context, Event("MOUSEMOVE", x=8, y=4)) == {"RUNNING_MODAL"}
    assert harness.exact_state(obj) != before
    with harness.patched(operator._session, "update", _raise_zero_division):
        assert operator.modal(bpy.context, Event("MOUSEMOVE", x=9, y=5)) == {"CANCELLED"}
    assert any("ERROR" in kinds and "ZeroDivisionError" in m for kinds, m in operator.reports)
    harness.assert_same_state(before, harness.exact_state(obj), "drag failing mid-way")


# --- (b) cancelled solves ----------------------------------------------------------------------


def test_cancelled_deform_and_conformalize_change_nothing():
    for operator_name in ("deform", "conformalize"):
        obj = _gingerbread()
        obj.moebius.mode = obj.moebius.conformal_mode = "MC"
        with _cancelling_progress():
            _expect_failure(obj, operator_name, "cancelled", f"cancelled {operator_name}")


def test_cancelled_interpolation_changes_nothing():
    """The library's CancelledError on the third in-between: no key is written."""
    moebius = harness.library()

    def cancelling_interpolator(**settings):
        calls = []

        def interpolate(from_co, to_co, faces, t, exact_mc):
            calls.append(t)
            if len(calls) == 3:
                raise moebius.CancelledError("the solve at t=0.667 was cancelled", None)
            return harness.linear_blend(from_co, to_co, faces, t, exact_mc)

        return interpolate

    obj = _gingerbread()
    with harness.patched(harness.core(), "library_interpolator", cancelling_interpolator):
        _expect_failure(obj, "interpolate", "cancelled", "cancelled interpolation")


def test_cancelled_drag_restores_everything_bit_for_bit():
    for cancel in ("ESC", "RIGHTMOUSE"):
        for mode in ("AMAP", "MC"):
            obj = _gingerbread()
            obj.moebius.active_pin_group = 1
            obj.moebius.mode = mode
            before = harness.exact_state(obj)
            operator = drag_probe()
            assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
            for x, y in ((4, 2), (15, -7), (22, 3)):
                operator.modal(bpy.context, Event("MOUSEMOVE", x=x, y=y))
            operator.modal(bpy.context, Event("TIMER"))
            assert harness.exact_state(obj) != before
            assert operator.modal(bpy.context, Event(cancel, "PRESS")) == {"CANCELLED"}
            harness.assert_same_state(before, harness.exact_state(obj), f"{cancel} {mode}")

    # Cancelled while confirming (Esc between the confirm's slices, which have written their
    # iterates): the same.
    for cancel in ("ESC", "RIGHTMOUSE"):
        obj = _gingerbread()
        obj.moebius.active_pin_group = 1
        obj.moebius.mode = "MC"
        before = harness.exact_state(obj)
        operator = drag_probe(confirm_slice_iterations=1)
        assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
        operator.modal(bpy.context, Event("MOUSEMOVE", x=12, y=6))
        assert operator.modal(bpy.context, Event("RET", "PRESS")) == {"RUNNING_MODAL"}
        for _ in range(3):
            assert operator.modal(bpy.context, Event("TIMER")) == {"RUNNING_MODAL"}
        assert operator.modal(bpy.context, Event(cancel, "PRESS")) == {"CANCELLED"}
        assert any("cancelled while confirming" in m for kinds, m in operator.reports)
        harness.assert_same_state(before, harness.exact_state(obj), f"confirm {cancel}")


# --- (c) unconverged solves --------------------------------------------------------------------


def test_unconverged_solves_change_nothing():
    for operator_name in ("deform", "conformalize"):
        obj = _gingerbread()
        obj.moebius.mode = obj.moebius.conformal_mode = "MC"
        obj.moebius.max_iters = 1
        _expect_failure(obj, operator_name, "did not converge", f"unconverged {operator_name}")
    obj = _gingerbread()
    obj.moebius.interp_exact_mc = True
    obj.moebius.max_iters = 1
    _expect_failure(obj, "interpolate", "did not converge", "unconverged interpolation")


def test_unconverged_drag_restores_everything_bit_for_bit():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 2
    obj.moebius.mode = "MC"
    obj.moebius.max_iters = 1
    before = harness.exact_state(obj)
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    operator.modal(bpy.context, Event("MOUSEMOVE", x=-10, y=14))
    assert operator.modal(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any("ERROR" in kinds and "did not converge" in m for kinds, m in operator.reports)
    harness.assert_same_state(before, harness.exact_state(obj), "unconverged drag")


def test_a_drag_whose_solve_ahead_fails_goes_on_and_its_confirm_restores_everything():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 2
    obj.moebius.mode = "MC"
    obj.moebius.max_iters = 12
    before = harness.exact_state(obj)
    operator = drag_probe(preview_iterations=20, confirm_slice_iterations=1, ahead_delay=0.0)
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    operator.modal(bpy.context, Event("MOUSEMOVE", x=-10, y=14))
    session = operator._session
    for _ in range(40):
        assert operator.modal(bpy.context, Event("TIMER")) == {"RUNNING_MODAL"}
    # The failure ahead left the drag running: the mouse still moves the pins.
    assert session.confirm_iterations == 12 and session.solved is None
    shown = harness.exact_state(obj)
    assert operator.modal(bpy.context, Event("MOUSEMOVE", x=-12, y=15)) == {"RUNNING_MODAL"}
    assert session.confirm_iterations is None
    assert harness.exact_state(obj) != shown
    for _ in range(40):
        assert operator.modal(bpy.context, Event("TIMER")) == {"RUNNING_MODAL"}
    assert operator.modal(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any(
        "ERROR" in kinds and "did not converge in 12 iterations" in m
        for kinds, m in operator.reports
    )
    harness.assert_same_state(before, harness.exact_state(obj), "failed solve ahead")


# --- (d) settings saved in the .blend ----------------------------------------------------------


def _other_value(group, prop):
    """A value of `prop` other than its default, within its hard range."""
    kind = prop.type
    if kind == "BOOLEAN":
        return not prop.default
    if kind == "INT":
        return prop.default + 1 if prop.default + 1 <= prop.hard_max else prop.default - 1
    if kind == "FLOAT":
        step = 0.375  # exact in float32
        return prop.default + step if prop.default + step <= prop.hard_max else prop.default - step
    if kind == "ENUM":
        return next(item.identifier for item in prop.enum_items if item.identifier != prop.default)
    if kind == "STRING":
        return f"{group.bl_rna.identifier}.{prop.identifier} set"
    raise AssertionError(f"{prop.identifier}: no test value for a {kind} property")


def _set_every_property(group, seen):
    """Sets every property of a PropertyGroup (recursively) away from its default; records the
    PropertyGroup types met in `seen`."""
    seen.add(group.bl_rna.identifier)
    for prop in group.bl_rna.properties:
        name = prop.identifier
        if name == "rna_type":
            continue
        if prop.type == "COLLECTION":
            items = getattr(group, name)
            if len(items) == 0:
                items.add()
                items.add()
            for index, item in enumerate(items):
                _set_every_property(item, seen)
                item.name = f"{name} {index}"
        elif prop.type == "POINTER":
            _set_every_property(getattr(group, name), seen)
        elif not prop.is_readonly:
            value = _other_value(group, prop)
            setattr(group, name, value)
            assert getattr(group, name) != prop.default, (name, value)


def _values(group):
    """Every property of a PropertyGroup, recursively, as plain Python values."""
    values = {}
    for prop in group.bl_rna.properties:
        name = prop.identifier
        if name == "rna_type":
            continue
        value = getattr(group, name)
        if prop.type == "COLLECTION":
            values[name] = [_values(item) for item in value]
        elif prop.type == "POINTER":
            values[name] = _values(value)
        else:
            values[name] = value
    return values


def test_every_setting_survives_save_and_reopen():
    props = harness.addon().props
    groups = {cls.__name__ for cls in props.CLASSES if issubclass(cls, bpy.types.PropertyGroup)}
    obj = _gingerbread()
    assert len(obj.moebius.pin_groups) >= 2
    seen = set()
    _set_every_property(obj.moebius, seen)
    # Every PropertyGroup of the add-on hangs off the object (nothing runtime-only).
    assert seen == groups, (seen, groups)
    expected = _values(obj.moebius)
    assert len(expected) > 20 and len(expected["pin_groups"]) >= 2
    path = harness.temp_dir() / "settings.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "Gingerbread" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=str(path))
    reopened = _values(bpy.data.objects["Gingerbread"].moebius)
    for name, value in expected.items():
        assert reopened[name] == value, (name, value, reopened[name])
    assert reopened == expected


def test_settings_are_on_the_object_and_its_copies():
    """Settings belong to the object ID: a duplicate carries them, another object has its own."""
    obj = _gingerbread()
    obj.moebius.mode = "MC"
    obj.moebius.pin_groups["Head"].hard = False
    copy = obj.copy()
    bpy.context.scene.collection.objects.link(copy)
    assert copy.moebius.mode == "MC" and not copy.moebius.pin_groups["Head"].hard
    copy.moebius.mode = "IAP"
    assert obj.moebius.mode == "MC"
    assert "moebius" in bpy.types.Object.bl_rna.properties
