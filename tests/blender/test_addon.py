"""The installed add-on's operators and panels on the sample scenes (Blender 3.4 and bpy 4.2+)."""

from __future__ import annotations

import contextlib
import unittest
from pathlib import Path

import bpy
import harness
import numpy as np
from harness import F32, Event, drag_probe

GINGERBREAD_PINS = ("Head", "LeftHand", "RightHand", "LeftFoot", "RightFoot")


def _gingerbread():
    return harness.open_sample("gingerbread.blend", "Gingerbread")


def _grid_object(name="Grid", cells=6):
    harness.new_scene()
    vertices, faces = harness.library().generate.triangle_grid(cells, cells)
    return harness.mesh_object(name, vertices, faces)


def _pin_group(obj, name, indices, weight=1.0):
    obj.vertex_groups.new(name=name).add([int(i) for i in indices], weight, "REPLACE")
    obj.moebius.pin_groups.add().name = name


def _solve_like_the_operator(obj):
    """The float64 solve the deform operator makes from the object's current data."""
    data = harness.addon().blender_data
    settings = obj.moebius
    shapes = data.resolve_shapes(obj)
    pins = harness.pins_of(obj)
    return harness.core().solve(
        shapes.rest,
        harness.faces_of(obj),
        pins,
        shapes.target[pins],
        mode=settings.mode,
        dimension=settings.dimension,
        max_iters=settings.max_iters,
        tolerance=settings.tolerance,
    )


# --- installation ------------------------------------------------------------------------------


def test_installed_from_the_zip_with_its_native_module():
    package = harness.addon()
    moebius = harness.library()
    if bpy.app.version >= (4, 2, 0):
        assert package.__name__.startswith("bl_ext."), package.__name__
        assert moebius.__name__ == "moebius"
        assert "extensions" in Path(moebius.__file__).parts
    else:
        assert package.__name__ == "moebius_deform"
        assert moebius.__name__ == "moebius_deform.moebius"
        assert Path(moebius.__file__).parent.parent == Path(package.__file__).parent
    assert harness.REPO not in Path(package.__file__).resolve().parents
    for idname in ("deform", "conformalize", "interpolate", "analyze", "add_target", "store_rest"):
        assert hasattr(bpy.types, f"MOEBIUS_OT_{idname}")
    assert hasattr(bpy.types, "MOEBIUS_PT_deform") and hasattr(bpy.types.Object, "moebius")


def test_disable_and_enable_mirror_each_other():
    module = harness.addon().__name__
    bpy.ops.preferences.addon_disable(module=module)
    try:
        assert not hasattr(bpy.types, "MOEBIUS_OT_deform")
        assert not hasattr(bpy.types, "MOEBIUS_PT_deform")
        assert not hasattr(bpy.types.Object, "moebius")
    finally:
        bpy.ops.preferences.addon_enable(module=module)
    assert hasattr(bpy.types, "MOEBIUS_OT_deform")
    obj = _gingerbread()
    assert [group.name for group in obj.moebius.pin_groups] == list(GINGERBREAD_PINS)


# --- deform ------------------------------------------------------------------------------------


def test_samples_are_set_up_for_deform():
    obj = _gingerbread()
    settings = obj.moebius
    assert settings.target_key == "Wave" and settings.mode == "AMAP"
    assert obj.active_shape_key.name == "Wave" and obj.active_shape_key.value == 1.0
    pins = harness.pins_of(obj)
    basis, wave = harness.key_co(obj, "Basis"), harness.key_co(obj, "Wave")
    moved = np.flatnonzero(np.abs(wave - basis).max(axis=1) > 0)
    assert set(moved) <= set(pins.tolist()) and moved.size > 0
    assert np.ptp(basis[:, 2]) == 0


def test_deform_meets_the_pins_and_keeps_the_basis_in_every_mode():
    for mode in ("AMAP", "MC", "IAP"):
        obj = _gingerbread()
        obj.moebius.mode = mode
        basis = harness.key_co(obj, "Basis")
        targets = harness.key_co(obj, "Wave")
        pins = harness.pins_of(obj)
        expected = _solve_like_the_operator(obj)
        assert bpy.ops.moebius.deform() == {"FINISHED"}
        result = harness.key_co(obj, "Wave")
        assert np.array_equal(harness.key_co(obj, "Basis"), basis), mode
        assert np.array_equal(harness.co(obj.data.vertices), basis), mode
        assert np.abs(result[pins] - targets[pins]).max() < F32, mode
        assert np.abs(result - expected.vertices).max() < F32, mode
        free = np.setdiff1d(np.arange(len(basis)), pins)
        assert np.abs(result[free] - targets[free]).max() > 0.01, mode
        measures = harness.library().measure(basis, expected.vertices, harness.faces_of(obj))
        if mode == "MC":
            assert measures["mc_max"] < 1e-7, measures["mc_max"]
        if mode == "IAP":
            assert measures["iap_max"] < 1e-7, measures["iap_max"]
        stored = harness.library().measure(basis, result, harness.faces_of(obj))
        assert stored["flipped_faces"] == 0


def test_deform_keeps_circular_quads_circular():
    obj = harness.open_sample("circular_quads.blend", "PolarNet")
    basis = harness.key_co(obj, "Basis")
    targets = harness.key_co(obj, "Squeeze")
    pins = harness.pins_of(obj)
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    result = harness.key_co(obj, "Squeeze")
    assert np.abs(result[pins] - targets[pins]).max() < F32
    faces = harness.faces_of(obj)
    assert np.diff(faces.offsets).max() == 4
    measures = harness.library().measure(basis, result, faces)
    assert measures["concyclicity_max"] < 1e-4, measures["concyclicity_max"]
    assert np.array_equal(harness.key_co(obj, "Basis"), basis)


def test_deform_in_edit_mode_restores_edit_mode():
    obj = _gingerbread()
    targets = harness.key_co(obj, "Wave")
    pins = harness.pins_of(obj)
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    assert obj.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    result = harness.key_co(obj, "Wave")
    assert np.abs(result[pins] - targets[pins]).max() < F32
    assert np.abs(result - targets).max() > 0.01


def test_deform_sees_pins_moved_in_edit_mode():
    import bmesh

    obj = _gingerbread()
    pin = int(harness.pins_of(obj)[0])
    target = harness.key_co(obj, "Wave")[pin] + [0.05, 0.0, 0.0]
    bpy.ops.object.mode_set(mode="EDIT")
    edit = bmesh.from_edit_mesh(obj.data)
    edit.verts.ensure_lookup_table()
    edit.verts[pin].co.x += 0.05
    bmesh.update_edit_mesh(obj.data)
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    bpy.ops.object.mode_set(mode="OBJECT")
    assert np.abs(harness.key_co(obj, "Wave")[pin] - target).max() < F32


def test_in_place_deform_keeps_the_stored_rest():
    obj = _grid_object()
    rest = harness.co(obj.data.vertices)
    _pin_group(obj, "Corners", [0, 6, 48])
    harness.expect_error(bpy.ops.moebius.deform, "no rest shape")
    assert bpy.ops.moebius.store_rest() == {"FINISHED"}
    moved = rest.copy()
    moved[48] += [0.3, 0.1, 0.0]
    harness.set_co(obj.data.vertices, moved)
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    first = harness.co(obj.data.vertices)
    stored = obj.data.attributes[harness.core().REST_ATTRIBUTE]
    buffer = np.empty(len(rest) * 3, dtype=np.float32)
    stored.data.foreach_get("vector", buffer)
    assert np.array_equal(buffer.reshape(-1, 3), rest.astype(np.float32))
    assert np.abs(first[[0, 6, 48]] - moved[[0, 6, 48]]).max() < F32
    assert np.abs(first - moved).max() > 0.01
    again = first.copy()
    again[48] += [0.1, 0.0, 0.0]
    harness.set_co(obj.data.vertices, again)
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    vertices, faces = harness.library().generate.triangle_grid(6, 6)
    fresh = harness.core().solve(rest, faces, np.array([0, 6, 48]), again[[0, 6, 48]])
    assert np.abs(harness.co(obj.data.vertices) - fresh.vertices).max() < 1e-5
    assert bpy.ops.moebius.reset_target() == {"FINISHED"}
    assert np.array_equal(harness.co(obj.data.vertices), rest)


def test_add_target_makes_the_basis_and_keeps_a_stored_rest():
    obj = _grid_object()
    rest = harness.co(obj.data.vertices)
    assert bpy.ops.moebius.store_rest() == {"FINISHED"}
    moved = rest.copy()
    moved[48] += [0.2, 0.0, 0.0]
    harness.set_co(obj.data.vertices, moved)
    assert bpy.ops.moebius.add_target() == {"FINISHED"}
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Target"]
    assert obj.moebius.target_key == "Target" and obj.active_shape_key.name == "Target"
    assert keys["Target"].value == 1.0
    assert np.array_equal(harness.key_co(obj, "Basis"), rest)
    assert np.array_equal(harness.key_co(obj, "Target"), moved.astype(np.float32))
    assert harness.core().REST_ATTRIBUTE not in obj.data.attributes
    harness.expect_error(bpy.ops.moebius.store_rest, "has shape keys")
    assert bpy.ops.moebius.add_target() == {"FINISHED"}
    assert len(keys) == 3 and obj.moebius.target_key == keys[2].name


def test_pin_group_operators():
    obj = _grid_object()
    obj.vertex_groups.new(name="Left")
    assert bpy.ops.moebius.pin_group_add() == {"FINISHED"}
    harness.expect_error(bpy.ops.moebius.pin_group_add, "already a pin group")
    mesh = obj.data
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="DESELECT")
    bpy.ops.object.mode_set(mode="OBJECT")
    selection = np.zeros(len(mesh.vertices), dtype=bool)
    harness.expect_error(bpy.ops.moebius.pin_group_new, "no vertex is selected")
    selection[[3, 4]] = True
    mesh.vertices.foreach_set("select", selection)
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.moebius.pin_group_new() == {"FINISHED"}
    assert obj.mode == "OBJECT"  # a new vertex group: one undo reverts it from Object Mode
    names = [group.name for group in obj.moebius.pin_groups]
    assert names == ["Left", "Pins"]
    assert harness.pins_of(obj).tolist() == [3, 4]
    obj.moebius.active_pin_group = 0
    assert bpy.ops.moebius.pin_group_remove() == {"FINISHED"}
    assert [group.name for group in obj.moebius.pin_groups] == ["Pins"]
    assert "Left" in obj.vertex_groups


def test_weights_below_one_half_do_not_pin():
    obj = _grid_object()
    _pin_group(obj, "Strong", [0, 48], weight=0.5)
    _pin_group(obj, "Weak", [6, 42], weight=0.49)
    assert harness.pins_of(obj).tolist() == [0, 48]


def test_bad_setups_report_an_error_and_change_nothing():
    def clear_pins(obj):
        obj.moebius.pin_groups.clear()

    def missing_group(obj):
        obj.moebius.pin_groups.add().name = "Nowhere"

    def weak_pins(obj):
        clear_pins(obj)
        _pin_group(obj, "Weak", [0, 1], weight=0.2)

    def basis_target(obj):
        obj.moebius.target_key = "Basis"

    def missing_target(obj):
        obj.moebius.target_key = "Gone"

    def no_convergence(obj):
        obj.moebius.mode = "MC"
        obj.moebius.max_iters = 2

    def rings(obj):
        obj.moebius.region = "RINGS"

    def lifted_pin(obj):
        block = obj.data.shape_keys.key_blocks["Wave"]
        block.data[int(harness.pins_of(obj)[0])].co.z += 0.1

    cases = [
        (clear_pins, "no pin groups"),
        (missing_group, "'Nowhere' is not a vertex group"),
        (weak_pins, "no pinned vertices"),
        (basis_target, "is the Basis"),
        (missing_target, "'Gone' does not exist"),
        (no_convergence, "did not converge"),
    ]
    if not harness.core().region_supported():
        cases.append((rings, "not supported by this build"))
    try:
        harness.skip_unless_3d()
    except unittest.SkipTest:
        cases.append((lifted_pin, "3D not supported yet"))
    for setup, fragment in cases:
        for mode in ("OBJECT", "EDIT"):
            obj = _gingerbread()
            setup(obj)
            bpy.ops.object.mode_set(mode=mode)
            before = harness.snapshot(obj)
            harness.expect_error(bpy.ops.moebius.deform, fragment)
            assert obj.mode == mode
            harness.assert_unchanged(before, harness.snapshot(obj))
            bpy.ops.object.mode_set(mode="OBJECT")


def test_non_manifold_and_keyless_meshes_are_refused():
    harness.new_scene()
    vertices = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0), (-1, 0.5, 0)]
    obj = harness.mesh_object("Fan", vertices, [(0, 1, 2), (0, 3, 1), (0, 1, 4)])
    _pin_group(obj, "Pins", [2, 3])
    before = harness.snapshot(obj)
    harness.expect_error(bpy.ops.moebius.deform, "no rest shape")
    harness.assert_unchanged(before, harness.snapshot(obj))
    harness.expect_error(bpy.ops.moebius.reset_target, "no rest shape")
    assert bpy.ops.moebius.add_target() == {"FINISHED"}
    before = harness.snapshot(obj)
    harness.expect_error(bpy.ops.moebius.deform, "non-manifold")
    harness.expect_error(bpy.ops.moebius.analyze, "non-manifold")
    harness.assert_unchanged(before, harness.snapshot(obj))


def test_operators_poll_for_a_mesh_in_object_or_edit_mode():
    harness.new_scene()
    assert not bpy.ops.moebius.deform.poll()
    empty = bpy.data.objects.new("Empty", None)
    bpy.context.scene.collection.objects.link(empty)
    harness.activate(empty)
    assert not bpy.ops.moebius.deform.poll() and not bpy.ops.moebius.analyze.poll()
    obj = _grid_object()
    assert bpy.ops.moebius.deform.poll()
    bpy.ops.object.mode_set(mode="SCULPT")
    assert not bpy.ops.moebius.deform.poll()
    bpy.ops.object.mode_set(mode="OBJECT")
    assert obj.mode == "OBJECT"


def test_surface_samples_deform_when_the_library_solves_3d():
    harness.skip_unless_3d()
    for sample, name, key in (
        ("character.blend", "Blob", "Perk"),
        ("circular_quads.blend", "Vase", "Flare"),
    ):
        obj = harness.open_sample(sample, name)
        basis = harness.key_co(obj, "Basis")
        targets = harness.key_co(obj, key)
        pins = harness.pins_of(obj)
        assert bpy.ops.moebius.deform() == {"FINISHED"}
        result = harness.key_co(obj, key)
        assert np.abs(result[pins] - targets[pins]).max() < F32 * 10
        assert np.array_equal(harness.key_co(obj, "Basis"), basis)


def test_undo_restores_the_target_in_one_step():
    obj = _gingerbread()
    before = harness.key_co(obj, "Wave")
    bpy.ops.ed.undo_push(message="before deform")
    assert bpy.ops.moebius.deform("EXEC_DEFAULT", True) == {"FINISHED"}
    obj = bpy.data.objects["Gingerbread"]
    assert np.abs(harness.key_co(obj, "Wave") - before).max() > 0.01
    bpy.ops.ed.undo()
    obj = bpy.data.objects["Gingerbread"]
    assert np.array_equal(harness.key_co(obj, "Wave"), before)


def test_progress_is_fed_by_the_solver():
    data = harness.addon().blender_data
    updates = []
    original = data.progress

    @contextlib.contextmanager
    def recording(window_manager, total):
        with original(window_manager, total) as callback:

            def record(info):
                updates.append((total, info["iteration"]))
                return callback(info)

            yield record

    _gingerbread()
    with harness.patched(data, "progress", recording):
        assert bpy.ops.moebius.deform() == {"FINISHED"}
    assert updates and updates[0] == (200, 1)
    assert [iteration for _, iteration in updates] == list(range(1, len(updates) + 1))


# --- pin weights -------------------------------------------------------------------------------


def test_pin_groups_are_hard_by_default_and_soft_with_a_weight():
    obj = _gingerbread()
    groups = obj.moebius.pin_groups
    assert all(group.hard and group.weight == 1.0 for group in groups)
    data = harness.addon().blender_data
    pins, weights = data.pins(obj)
    assert np.array_equal(pins, harness.pins_of(obj)) and np.isinf(weights).all()
    groups["Head"].hard = False
    groups["Head"].weight = 0.5
    pins, weights = data.pins(obj)
    memberships = data.group_memberships(obj, ["Head"])
    head = harness.core().pinned_vertices(memberships)
    assert np.all(weights[np.isin(pins, head)] == 0.5)
    assert np.isinf(weights[~np.isin(pins, head)]).all()
    basis = harness.key_co(obj, "Basis")
    targets = harness.key_co(obj, "Wave")
    # Pull the head further than the wave does, so the soft pull shows.
    targets[head] += [0.3, 0.2, 0.0]
    harness.set_co(obj.data.shape_keys.key_blocks["Wave"].data, targets)
    targets = harness.key_co(obj, "Wave")
    expected = harness.library().deform(basis, harness.faces_of(obj), pins, targets[pins],
                                        pin_weights=weights)  # fmt: skip
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    result = harness.key_co(obj, "Wave")
    hard = pins[np.isinf(weights)]
    assert np.abs(result[hard] - targets[hard]).max() < F32
    assert np.abs(result[head] - targets[head]).max() > 0.01
    assert np.abs(result - expected.vertices).max() < F32
    assert np.array_equal(harness.key_co(obj, "Basis"), basis)


def test_a_heavier_soft_group_pulls_closer():
    distances = []
    for weight in (0.1, 10.0, 1000.0):
        obj = _gingerbread()
        group = obj.moebius.pin_groups["Head"]
        group.hard, group.weight = False, weight
        head = harness.core().pinned_vertices(
            harness.addon().blender_data.group_memberships(obj, ["Head"])
        )
        targets = harness.key_co(obj, "Wave")
        targets[head] += [0.3, 0.2, 0.0]
        harness.set_co(obj.data.shape_keys.key_blocks["Wave"].data, targets)
        assert bpy.ops.moebius.deform() == {"FINISHED"}
        distances.append(np.abs(harness.key_co(obj, "Wave")[head] - targets[head]).max())
    assert distances == sorted(distances, reverse=True), distances


def test_pin_weights_are_saved_in_the_blend():
    obj = _gingerbread()
    group = obj.moebius.pin_groups["LeftHand"]
    group.hard, group.weight = False, 2.5
    path = harness.temp_dir() / "weights.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    group = bpy.data.objects["Gingerbread"].moebius.pin_groups["LeftHand"]
    assert not group.hard and group.weight == 2.5 and group.pin_weight == 2.5
    assert bpy.data.objects["Gingerbread"].moebius.pin_groups["Head"].pin_weight == float("inf")


# --- conformalize ------------------------------------------------------------------------------


def _with_stretch(obj, factor=(1.5, 1.0, 1.0), name="Stretch"):
    """Adds a shape key `name`: the Basis scaled by `factor` (not conformal), made active."""
    block = obj.shape_key_add(name=name, from_mix=False)
    harness.set_co(block.data, harness.key_co(obj, "Basis") * factor)
    block.value = 1.0
    obj.active_shape_key_index = obj.data.shape_keys.key_blocks.find(name)
    return block


def _conformalize_like_the_operator(obj, source):
    settings = obj.moebius
    data = harness.addon().blender_data
    pins, weights = data.pins(obj, required=False) if settings.conformal_use_pins else (None, None)
    return harness.core().conformalize(
        harness.key_co(obj, "Basis"),
        harness.key_co(obj, source),
        harness.faces_of(obj),
        pins,
        weights,
        mode=settings.conformal_mode,
        dimension=settings.dimension,
        weight=settings.conformal_weight,
        max_iters=settings.max_iters,
        tolerance=settings.tolerance,
    )


def test_conformalize_writes_a_new_key_and_leaves_the_original():
    for mode in ("AMAP", "MC", "IAP"):
        obj = _gingerbread()
        _with_stretch(obj)
        settings = obj.moebius
        settings.conformal_mode = mode
        settings.conformal_use_pins = False
        before = harness.snapshot(obj)
        expected = _conformalize_like_the_operator(obj, "Stretch")
        assert bpy.ops.moebius.conformalize() == {"FINISHED"}
        keys = obj.data.shape_keys.key_blocks
        assert [k.name for k in keys] == ["Basis", "Wave", "Stretch", "Stretch Conformal"]
        new = keys["Stretch Conformal"]
        assert new.relative_key == keys["Basis"] and new.value == 1.0
        assert obj.active_shape_key.name == "Stretch Conformal"
        assert keys["Stretch"].value == 0.0
        for name, _, co in before["keys"]:
            assert np.array_equal(harness.key_co(obj, name), co), (mode, name)
        assert np.array_equal(harness.co(obj.data.vertices), before["mesh"])
        result = harness.key_co(obj, "Stretch Conformal")
        assert np.abs(result - expected.vertices).max() < F32, mode
        basis, stretch = harness.key_co(obj, "Basis"), harness.key_co(obj, "Stretch")
        measures = harness.library().measure(basis, expected.vertices, harness.faces_of(obj))
        original = harness.library().measure(basis, stretch, harness.faces_of(obj))
        assert measures["quasiconformal_max"] < original["quasiconformal_max"], mode
        if mode == "MC":
            assert measures["mc_max"] < 1e-7, measures["mc_max"]
        if mode == "IAP":
            assert measures["iap_max"] < 1e-7, measures["iap_max"]
        # Again: a second key, the first one stays.
        first = harness.key_co(obj, "Stretch Conformal")
        settings.conformal_key = "Stretch"
        assert bpy.ops.moebius.conformalize() == {"FINISHED"}
        assert obj.active_shape_key.name == "Stretch Conformal.001"
        assert np.array_equal(harness.key_co(obj, "Stretch Conformal"), first)


def test_conformalize_holds_the_pin_groups():
    obj = _gingerbread()
    _with_stretch(obj)
    obj.moebius.pin_groups["Head"].hard = False
    obj.moebius.pin_groups["Head"].weight = 1000.0
    pins, weights = harness.addon().blender_data.pins(obj)
    assert bpy.ops.moebius.conformalize() == {"FINISHED"}
    stretch = harness.key_co(obj, "Stretch")
    held = harness.key_co(obj, "Stretch Conformal")
    hard = pins[np.isinf(weights)]
    assert np.abs(held[hard] - stretch[hard]).max() < F32
    soft = pins[np.isfinite(weights)]
    assert np.abs(held[soft] - stretch[soft]).max() > 0
    expected = _conformalize_like_the_operator(obj, "Stretch")
    assert np.abs(held - expected.vertices).max() < F32
    obj.moebius.conformal_use_pins = False
    obj.moebius.conformal_key = "Stretch"
    assert bpy.ops.moebius.conformalize() == {"FINISHED"}
    free = harness.key_co(obj, "Stretch Conformal.001")
    assert np.abs(free[hard] - stretch[hard]).max() > 0.01


def test_conformalize_a_surface_in_edit_mode():
    harness.skip_unless_3d()
    obj = harness.open_sample("character.blend", "Blob")
    _with_stretch(obj, (1.0, 1.0, 1.4), name="Tall")
    obj.moebius.conformal_mode = "MC"
    # Exact MC needs freedom: the sample's pinned patches would over-constrain it.
    obj.moebius.conformal_use_pins = False
    tall = harness.key_co(obj, "Tall")
    bpy.ops.object.mode_set(mode="EDIT")
    assert bpy.ops.moebius.conformalize() == {"FINISHED"}
    assert obj.mode == "OBJECT"  # a new shape key: one undo reverts it from Object Mode
    result = harness.key_co(obj, "Tall Conformal")
    basis = harness.key_co(obj, "Basis")
    measures = harness.library().measure(basis, result, harness.faces_of(obj))
    assert measures["mc_max"] < 1e-4, measures["mc_max"]  # float32 storage
    assert np.array_equal(harness.key_co(obj, "Tall"), tall)
    before = harness.library().measure(basis, tall, harness.faces_of(obj))
    assert measures["quasiconformal_max"] < before["quasiconformal_max"]


def test_conformalize_bad_setups_change_nothing():
    def no_keys():
        obj = _grid_object()
        obj.moebius.conformal_use_pins = False
        return obj, "has no shape keys"

    def the_basis():
        obj = _gingerbread()
        obj.active_shape_key_index = 0
        obj.moebius.conformal_key = ""
        return obj, "is the Basis"

    def missing_key():
        obj = _gingerbread()
        obj.moebius.conformal_key = "Nope"
        return obj, "'Nope' to conformalize does not exist"

    def absolute_keys():
        obj = _gingerbread()
        obj.data.shape_keys.use_relative = False
        return obj, "absolute"

    def missing_group():
        obj = _gingerbread()
        _with_stretch(obj)
        obj.moebius.pin_groups.add().name = "Tail"
        return obj, "'Tail' is not a vertex group"

    def unconverged():
        obj = _gingerbread()
        _with_stretch(obj)
        obj.moebius.conformal_mode = "MC"
        obj.moebius.max_iters = 1
        return obj, "did not converge"

    def iap_in_space():
        obj = harness.open_sample("character.blend", "Blob")
        _with_stretch(obj)
        obj.moebius.conformal_mode = "IAP"
        return obj, "planar"

    def non_manifold():
        harness.new_scene()
        vertices = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, -1, 0), (-1, 0.5, 0)]
        obj = harness.mesh_object("Fan", vertices, [(0, 1, 2), (0, 3, 1), (0, 1, 4)])
        obj.shape_key_add(name="Basis", from_mix=False)
        _with_stretch(obj)
        return obj, "non-manifold"

    setups = (no_keys, the_basis, missing_key, absolute_keys, missing_group, unconverged)
    for setup in (*setups, iap_in_space, non_manifold):
        obj, fragment = setup()
        before = harness.snapshot(obj)
        harness.expect_error(bpy.ops.moebius.conformalize, fragment)
        harness.assert_unchanged(before, harness.snapshot(obj))


def test_a_cancelled_conformalize_changes_nothing():
    data = harness.addon().blender_data

    @contextlib.contextmanager
    def cancelling(window_manager, total):
        yield lambda info: False

    obj = _gingerbread()
    _with_stretch(obj)
    obj.moebius.conformal_mode = "MC"
    before = harness.snapshot(obj)
    with harness.patched(data, "progress", cancelling):
        harness.expect_error(bpy.ops.moebius.conformalize, "cancelled")
    harness.assert_unchanged(before, harness.snapshot(obj))


def test_conformalize_is_one_undo_step():
    obj = _gingerbread()
    _with_stretch(obj)
    bpy.ops.ed.undo_push(message="before conformalize")
    assert bpy.ops.moebius.conformalize("EXEC_DEFAULT", True) == {"FINISHED"}
    keys = bpy.data.objects["Gingerbread"].data.shape_keys.key_blocks
    assert "Stretch Conformal" in keys and keys["Stretch"].value == 0.0
    bpy.ops.ed.undo()
    obj = bpy.data.objects["Gingerbread"]
    keys = obj.data.shape_keys.key_blocks
    assert [k.name for k in keys] == ["Basis", "Wave", "Stretch"]
    assert keys["Stretch"].value == 1.0


def test_operators_adding_keys_or_groups_in_edit_mode_are_one_undo_step():
    # Edit Mode's undo steps hold the mesh, not its shape-key list or vertex groups: these
    # operators leave Edit Mode, so one undo takes the object back to before, in Edit Mode.
    def added_key(obj):
        return [k.name for k in obj.data.shape_keys.key_blocks]

    def added_group(obj):
        return [g.name for g in obj.vertex_groups], [p.name for p in obj.moebius.pin_groups]

    def animated(obj):
        curves = harness.addon().blender_data.fcurves(obj.data.shape_keys)
        points = {c.data_path: [tuple(p.co) for p in c.keyframe_points] for c in curves or ()}
        return added_key(obj), points

    def second_interpolation(obj):
        # Its keys already animated: Edit Mode's undo would keep the action as it is.
        settings = obj.moebius
        settings.interp_steps = 2
        settings.interp_from, settings.interp_to = "Basis", "Wave"
        settings.interp_frame_start, settings.interp_frame_end = 1, 9
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}
        settings.interp_from, settings.interp_to = "Wave", "Stretch"
        settings.interp_frame_start, settings.interp_frame_end = 9, 17

    cases = [
        ("conformalize", lambda obj: setattr(obj.moebius, "conformal_key", "Stretch"), added_key),
        ("add_target", lambda obj: None, added_key),
        ("pin_group_new", lambda obj: setattr(obj.data.vertices[3], "select", True), added_group),
        ("interpolate", second_interpolation, animated),
    ]
    for name, prepare, state in cases:
        obj = _gingerbread()
        _with_stretch(obj)
        for vertex in obj.data.vertices:
            vertex.select = False
        prepare(obj)
        before = state(obj)
        bpy.ops.object.mode_set(mode="EDIT")
        bpy.ops.ed.undo_push(message=f"before {name}")
        assert getattr(bpy.ops.moebius, name)("EXEC_DEFAULT", True) == {"FINISHED"}, name
        obj = bpy.data.objects["Gingerbread"]
        assert obj.mode == "OBJECT" and state(obj) != before, name
        bpy.ops.ed.undo()
        obj = bpy.data.objects["Gingerbread"]
        assert obj.mode == "EDIT" and state(obj) == before, name
        bpy.ops.object.mode_set(mode="OBJECT")
    # A failed one leaves the mode as it was too.
    obj = _gingerbread()
    obj.moebius.conformal_key = "Nope"
    bpy.ops.object.mode_set(mode="EDIT")
    harness.expect_error(bpy.ops.moebius.conformalize, "'Nope'")
    assert obj.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")


# --- interpolation -----------------------------------------------------------------------------


def _poses():
    return harness.open_sample("poses.blend", "Strip")


def test_chained_interpolations_play_one_after_the_other():
    # PoseA -> PoseB over 1..9, then PoseB -> Lift over 9..17: every frame shows one pair's
    # blend (the in-betweens' values sum to 1), not both pairs' shapes added.
    obj = _poses()
    settings = obj.moebius
    settings.interp_steps = 4
    core = harness.core()
    with harness.patched(core, "library_interpolator", harness.stand_in):
        for pair, frames in ((("PoseA", "PoseB"), (1, 9)), (("PoseB", "Lift"), (9, 17))):
            settings.interp_from, settings.interp_to = pair
            settings.interp_frame_start, settings.interp_frame_end = frames
            assert bpy.ops.moebius.interpolate() == {"FINISHED"}
    keys = obj.data.shape_keys.key_blocks
    for frame, name in ((1, "PoseA>PoseB 000"), (5, "PoseA>PoseB 002"), (9, "PoseB>Lift 000")):
        bpy.context.scene.frame_set(frame)
        assert np.abs(harness.evaluated_co(obj) - harness.key_co(obj, name)).max() < F32 * 5
    for frame, name in ((13, "PoseB>Lift 002"), (17, "PoseB>Lift 004"), (30, "PoseB>Lift 004")):
        bpy.context.scene.frame_set(frame)
        assert np.abs(harness.evaluated_co(obj) - harness.key_co(obj, name)).max() < F32 * 5
        assert abs(sum(k.value for k in keys if core.looks_like_inbetween(k.name)) - 1) < 1e-6


def test_interpolation_leaves_other_pairs_curves_it_need_not_change():
    # Curves whose keyframes the new pair does not move keep what the user set on them
    # (interpolation, modifiers, mute), and a pair far from the new range keeps its keyframes.
    obj = _poses()
    settings = obj.moebius
    settings.interp_steps = 4
    core = harness.core()
    data = harness.addon().blender_data
    keys = obj.data.shape_keys

    def interpolate(pair, frames):
        settings.interp_from, settings.interp_to = pair
        settings.interp_frame_start, settings.interp_frame_end = frames
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}

    def curve(name):
        return data.fcurves(keys).find(data.key_value_path(keys.key_blocks[name]))

    with harness.patched(core, "library_interpolator", harness.stand_in):
        interpolate(("PoseA", "PoseB"), (1, 9))
        edited = curve("PoseA>PoseB 001")
        for point in edited.keyframe_points:
            point.interpolation = "CONSTANT"
        edited.modifiers.new("NOISE")
        curve("PoseA>PoseB 002").mute = True
        interpolate(("PoseB", "Lift"), (9, 17))
        edited = curve("PoseA>PoseB 001")
        assert {p.interpolation for p in edited.keyframe_points} == {"CONSTANT"}
        assert len(edited.modifiers) == 1 and curve("PoseA>PoseB 002").mute
        interpolate(("PoseA", "Lift"), (1, 9))
        shared = {n: [tuple(p.co) for p in curve(n).keyframe_points] for n in ("PoseB>Lift 002",)}
        interpolate(("Lift", "PoseA"), (40, 48))
        assert [tuple(p.co) for p in curve("PoseB>Lift 002").keyframe_points] == shared[
            "PoseB>Lift 002"
        ]


def _check_inbetweens(obj, interpolate):
    """In-between keys, their keyframes and the played mesh match the interpolation."""
    core = harness.core()
    settings = obj.moebius
    plan = core.sample_plan(
        settings.interp_steps,
        settings.interp_t0,
        settings.interp_t1,
        settings.interp_frame_start,
        settings.interp_frame_end,
    )
    keys = obj.data.shape_keys
    names = [k.name for k in keys.key_blocks if core.is_inbetween(k.name, "PoseA", "PoseB")]
    assert names == [core.inbetween_name("PoseA", "PoseB", s.index) for s in plan]
    pose_a, pose_b = harness.key_co(obj, "PoseA"), harness.key_co(obj, "PoseB")
    faces = harness.faces_of(obj)
    curves = harness.addon().blender_data.fcurves(keys)
    for name, sample, points in zip(names, plan, core.keyframes(plan), strict=True):
        block = keys.key_blocks[name]
        assert block.relative_key == keys.reference_key
        expected = interpolate(pose_a, pose_b, faces, sample.t, settings.interp_exact_mc)
        assert np.abs(harness.co(block.data) - expected).max() < F32 * 5
        curve = curves.find(f'key_blocks["{name}"].value')
        assert curve is not None, name
        assert [tuple(p.co) for p in curve.keyframe_points] == points
        assert {p.interpolation for p in curve.keyframe_points} == {"LINEAR"}
    for other in ("PoseA", "PoseB", "Lift"):
        assert keys.key_blocks[other].value == 0.0
    middle = plan[len(plan) // 2]
    assert middle.frame == int(middle.frame)
    bpy.context.scene.frame_set(int(middle.frame))
    expected = interpolate(pose_a, pose_b, faces, middle.t, settings.interp_exact_mc)
    assert np.abs(harness.evaluated_co(obj) - expected).max() < F32 * 5
    return plan, names


def test_interpolation_keys_and_keyframes_with_a_stand_in():
    core = harness.core()
    obj = _poses()
    settings = obj.moebius
    with harness.patched(core, "library_interpolator", harness.stand_in):
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}
        plan, names = _check_inbetweens(obj, harness.linear_blend)
        assert len(names) == 9 and plan[4].frame == 25 and plan[4].t == 0.5
        between = (plan[4].frame + plan[5].frame) / 2
        bpy.context.scene.frame_set(int(between))
        t = (plan[4].t + plan[5].t) / 2
        expected = harness.linear_blend(
            harness.key_co(obj, "PoseA"), harness.key_co(obj, "PoseB"), None, t, False
        )
        assert np.abs(harness.evaluated_co(obj) - expected).max() < F32 * 5
        settings.interp_steps = 4
        settings.interp_t0, settings.interp_t1 = -0.5, 1.5
        settings.interp_frame_start, settings.interp_frame_end = 11, 51
        bpy.ops.object.mode_set(mode="EDIT")
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}
        assert obj.mode == "OBJECT"  # new shape keys: one undo reverts them from Object Mode
        bpy.ops.object.mode_set(mode="OBJECT")
        plan, names = _check_inbetweens(obj, harness.linear_blend)
        assert len(names) == 5 and [s.t for s in plan] == [-0.5, 0.0, 0.5, 1.0, 1.5]
        curves = harness.addon().blender_data.fcurves(obj.data.shape_keys)
        assert len(curves) == 5


def test_interpolation_bad_setups_change_nothing():
    core = harness.core()

    def missing_from(settings):
        settings.interp_from = "Nope"

    def same_keys(settings):
        settings.interp_to = settings.interp_from

    def empty_range(settings):
        settings.interp_t1 = settings.interp_t0

    def backwards_frames(settings):
        settings.interp_frame_end = settings.interp_frame_start

    cases = [
        (missing_from, "'Nope' does not exist"),
        (same_keys, "same shape key"),
        (empty_range, "t range"),
        (backwards_frames, "frame range"),
    ]
    with harness.patched(core, "library_interpolator", harness.stand_in):
        for setup, fragment in cases:
            obj = _poses()
            setup(obj.moebius)
            before = harness.snapshot(obj)
            harness.expect_error(bpy.ops.moebius.interpolate, fragment)
            harness.assert_unchanged(before, harness.snapshot(obj))
        harness.new_scene()
        obj = harness.mesh_object("Plain", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
        harness.expect_error(bpy.ops.moebius.interpolate, "has no shape keys")


def _library_interpolation(settings):
    """The interpolation the operator makes for these settings."""
    return harness.core().library_interpolator(
        dimension=settings.dimension, max_iters=settings.max_iters, tolerance=settings.tolerance
    )


def test_interpolation_with_the_library():
    core = harness.core()
    for exact_mc in (False, True):
        obj = _poses()
        settings = obj.moebius
        settings.interp_exact_mc = exact_mc
        settings.interp_t0, settings.interp_t1 = -0.25, 1.25
        settings.interp_steps = 6
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}
        plan, names = _check_inbetweens(obj, _library_interpolation(settings))
        assert [s.t for s in plan] == [-0.25, 0.0, 0.25, 0.5, 0.75, 1.0, 1.25]
        # t = 0 and t = 1 give the end keys back; the extrapolated ends are new shapes.
        pose_a, pose_b = harness.key_co(obj, "PoseA"), harness.key_co(obj, "PoseB")
        assert np.abs(harness.key_co(obj, names[1]) - pose_a).max() < F32 * 5
        assert np.abs(harness.key_co(obj, names[5]) - pose_b).max() < F32 * 5
        for name in (names[0], names[-1]):
            shape = harness.key_co(obj, name)
            assert np.isfinite(shape).all()
            assert np.abs(shape - pose_a).max() > 0.01 and np.abs(shape - pose_b).max() > 0.01
        keys = obj.data.shape_keys.key_blocks
        assert sum(core.is_inbetween(k.name, "PoseA", "PoseB") for k in keys) == 7


def test_interpolation_extracts_once_for_all_samples():
    moebius = harness.library()
    made = []
    original = moebius.Interpolator

    def counting(*args, **kwargs):
        made.append(kwargs)
        return original(*args, **kwargs)

    obj = _poses()
    with harness.patched(moebius, "Interpolator", counting):
        assert bpy.ops.moebius.interpolate() == {"FINISHED"}
    assert len(made) == 1, made
    assert made[0]["mc"] is False and made[0]["max_iters"] == obj.moebius.max_iters
    _check_inbetweens(obj, _library_interpolation(obj.moebius))


def test_interpolation_of_incompatible_poses_changes_nothing():
    obj = _poses()
    keys = obj.data.shape_keys.key_blocks
    pose_b = harness.key_co(obj, "PoseB")
    face = list(obj.data.polygons[0].vertices)
    pose_b[face] = pose_b[face[0]]
    harness.set_co(keys["PoseB"].data, pose_b)
    before = harness.snapshot(obj)
    harness.expect_error(bpy.ops.moebius.interpolate, "face")
    harness.assert_unchanged(before, harness.snapshot(obj))


# --- analysis ----------------------------------------------------------------------------------


def test_analysis_writes_color_attributes():
    obj = _gingerbread()
    obj.moebius.mode = "MC"
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    obj.moebius.analysis_measure = "MC"
    assert bpy.ops.moebius.analyze() == {"FINISHED"}
    mesh = obj.data
    expected = {
        "moebius_quasiconformal": ("FACE", "FLOAT", len(mesh.polygons)),
        "moebius_mc_error": ("POINT", "FLOAT", len(mesh.vertices)),
        "moebius_iap_error": ("POINT", "FLOAT", len(mesh.vertices)),
        "moebius_quasiconformal_color": ("CORNER", "FLOAT_COLOR", len(mesh.loops)),
        "moebius_mc_error_color": ("POINT", "FLOAT_COLOR", len(mesh.vertices)),
        "moebius_iap_error_color": ("POINT", "FLOAT_COLOR", len(mesh.vertices)),
    }
    values = {}
    for name, (domain, data_type, count) in expected.items():
        attribute = mesh.attributes[name]
        assert (attribute.domain, attribute.data_type, len(attribute.data)) == (
            domain,
            data_type,
            count,
        ), name
        width = 4 if data_type == "FLOAT_COLOR" else 1
        buffer = np.empty(count * width, dtype=np.float32)
        attribute.data.foreach_get("color" if width == 4 else "value", buffer)
        values[name] = buffer.reshape(count, width)
    assert mesh.color_attributes.active_color.name == "moebius_mc_error_color"
    assert values["moebius_mc_error"].max() < 1e-4
    assert values["moebius_iap_error"].max() > 1e-3
    assert values["moebius_quasiconformal"].min() >= -1e-6
    assert values["moebius_quasiconformal"].max() > 0.01
    for name in expected:
        if name.endswith("_color"):
            assert values[name].min() >= 0 and values[name].max() <= 1
    corners = harness.core().face_to_corners(
        values["moebius_quasiconformal"][:, 0], harness.faces_of(obj)
    )
    colors = harness.core().heat_colors(corners, obj.moebius.analysis_scale)
    assert np.abs(values["moebius_quasiconformal_color"] - colors).max() < 1e-6
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    assert space.shading.color_type == "VERTEX"
    obj.moebius.analysis_measure = "IAP"
    assert bpy.ops.moebius.analyze() == {"FINISHED"}
    assert mesh.color_attributes.active_color.name == "moebius_iap_error_color"
    assert len([a for a in mesh.attributes if a.name.startswith("moebius_")]) == 6


# --- panels ------------------------------------------------------------------------------------


class _Layout:
    """Stands in for UILayout: checks every property, operator and icon a panel names."""

    icons = set(bpy.types.UILayout.bl_rna.functions["prop"].parameters["icon"].enum_items.keys())

    def __init__(self, calls):
        self.calls = calls

    def _icon(self, kwargs):
        assert kwargs.get("icon", "NONE") in self.icons, kwargs["icon"]

    def row(self, **kwargs):
        return _Layout(self.calls)

    column = box = row

    def label(self, text="", **kwargs):
        self._icon(kwargs)
        self.calls.append(("label", text))

    def prop(self, data, name, **kwargs):
        self._icon(kwargs)
        assert name in data.bl_rna.properties, name
        self.calls.append(("prop", name))

    def prop_search(self, data, name, search_data, search_name, **kwargs):
        self._icon(kwargs)
        assert name in data.bl_rna.properties and search_name in search_data.bl_rna.properties
        self.calls.append(("prop", name))

    def operator(self, idname, **kwargs):
        self._icon(kwargs)
        group, _, name = idname.partition(".")
        assert hasattr(bpy.types, f"{group.upper()}_OT_{name}"), idname
        self.calls.append(("operator", idname))

    def template_list(self, list_type, list_id, data, name, active_data, active_name, **kwargs):
        assert hasattr(bpy.types, list_type)
        assert name in data.bl_rna.properties and active_name in active_data.bl_rna.properties
        self.calls.append(("list", name))


def _draw(panel):
    calls = []
    panel.draw(type("Panel", (), {"layout": _Layout(calls)})(), bpy.context)
    return calls


def test_the_operators_menu_is_in_the_viewport_menus():
    # Blender 4's F3 search lists menu entries: Drag Pins and the others need a menu.
    calls = _draw(bpy.types.MOEBIUS_MT_operators)
    for name in ("deform", "drag_pins", "conformalize", "interpolate", "analyze"):
        assert ("operator", f"moebius.{name}") in calls, name
    ui = harness.addon().ui
    for menu in (bpy.types.VIEW3D_MT_object, bpy.types.VIEW3D_MT_edit_mesh):
        assert ui._menu_entry in getattr(menu.draw, "_draw_funcs", []), menu


def test_panels_draw_for_every_setup():
    panels = [bpy.types.MOEBIUS_PT_deform, bpy.types.MOEBIUS_PT_advanced]
    panels += [bpy.types.MOEBIUS_PT_conformalize]
    panels += [bpy.types.MOEBIUS_PT_interpolate, bpy.types.MOEBIUS_PT_analysis]
    for panel in panels:
        assert panel.bl_category == "Möbius" and panel.bl_region_type == "UI"
    obj = _gingerbread()
    obj.moebius.inversion = "CUSTOM"
    obj.moebius.region = "RINGS"
    calls = [call for panel in panels for call in _draw(panel)]
    assert ("list", "pin_groups") in calls and ("operator", "moebius.deform") in calls
    assert ("prop", "alpha_inv") in calls and ("prop", "rings") in calls
    assert ("operator", "moebius.interpolate") in calls and ("operator", "moebius.analyze") in calls
    assert ("operator", "moebius.conformalize") in calls and ("prop", "conformal_key") in calls
    assert ("prop", "conformal_weight") in calls and ("prop", "conformal_mode") in calls
    assert ("prop", "hard") in calls and ("prop", "weight") in calls
    pin_list = bpy.types.MOEBIUS_UL_pin_groups
    for hard in (True, False):
        item = obj.moebius.pin_groups["Head"]
        item.hard = hard
        row = []
        pin_list.draw_item(None, bpy.context, _Layout(row), obj.moebius, item, 0, None, "", 0)
        assert ("label", "Head") in row and ("prop", "hard") in row
        assert (("prop", "weight") in row) is not hard
    _grid_object()
    calls = _draw(bpy.types.MOEBIUS_PT_deform) + _draw(bpy.types.MOEBIUS_PT_interpolate)
    assert ("label", "Needs shape keys: the Basis is the rest") in _draw(
        bpy.types.MOEBIUS_PT_conformalize
    )
    assert ("operator", "moebius.store_rest") in calls
    assert bpy.ops.moebius.store_rest() == {"FINISHED"}
    assert ("operator", "moebius.reset_target") in _draw(bpy.types.MOEBIUS_PT_deform)


# --- Drag Pins (the modal operator, driven with stand-in events) -------------------------------


def _drag(operator, moves, finish):
    """Invokes at pixel (0, 0), moves through `moves`, then sends `finish` (an Event)."""
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    assert operator.handled
    assert operator.modal(bpy.context, Event("LEFTMOUSE", "RELEASE")) == {"RUNNING_MODAL"}
    for x, y in moves:
        assert operator.modal(bpy.context, Event("MOUSEMOVE", x=x, y=y)) == {"RUNNING_MODAL"}
    return operator.modal(bpy.context, finish)


def _group_pins(obj, name):
    data = harness.addon().blender_data
    return harness.core().pinned_vertices(data.group_memberships(obj, [name]))


def _expected_drag(obj, key, handles, offset):
    """The cold solve for the target key's pins with the handles moved by offset."""
    shapes = harness.addon().blender_data.resolve_shapes(obj)
    pins = harness.pins_of(obj)
    targets = harness.key_co(obj, key)[pins] if key else harness.co(obj.data.vertices)[pins]
    targets[np.isin(pins, handles)] += offset
    settings = obj.moebius
    return (
        harness.core()
        .solve(shapes.rest, harness.faces_of(obj), pins, targets, mode=settings.mode)
        .vertices
    )


def test_drag_pins_is_registered_with_one_undo_step():
    operators = harness.addon().operators
    assert hasattr(bpy.types, "MOEBIUS_OT_drag_pins")
    cls = operators.MOEBIUS_OT_drag_pins
    assert cls.bl_idname == "moebius.drag_pins" and "UNDO" in cls.bl_options
    assert cls.modal is operators.DragPinsModal.modal
    assert cls.invoke is operators.DragPinsModal.invoke
    _gingerbread()
    assert bpy.ops.moebius.drag_pins.poll()


def test_drag_pins_confirm_writes_one_solved_shape():
    for mode, finish in (("AMAP", "LEFTMOUSE"), ("MC", "RET")):
        obj = _gingerbread()
        obj.moebius.mode = mode
        obj.moebius.active_pin_group = GINGERBREAD_PINS.index("RightHand")
        handles = _group_pins(obj, "RightHand")
        expected = _expected_drag(obj, "Wave", handles, [0.12, 0.05, 0.0])
        before = harness.snapshot(obj)
        operator = drag_probe()
        shown = []
        moves = [(2, 1), (6, 2), (12, 5)]
        assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
        for x, y in moves:
            assert operator.modal(bpy.context, Event("MOUSEMOVE", x=x, y=y)) == {"RUNNING_MODAL"}
            shown.append(harness.key_co(obj, "Wave"))
            assert np.abs(shown[-1][handles] - before["keys"][1][2][handles]).max() > 0
        assert operator.modal(bpy.context, Event(finish, "PRESS")) == {"FINISHED"}, mode
        result = harness.key_co(obj, "Wave")
        assert np.abs(result - expected).max() < F32, mode
        # Only the target changed: the Basis, the mesh, keys, groups and mode are as they were.
        after = harness.snapshot(obj)
        before["keys"][1] = (before["keys"][1][0], before["keys"][1][1], result)
        harness.assert_unchanged(before, after)
        assert any("Dragged" in message for _, message in operator.reports)
        if mode == "MC":
            basis = harness.key_co(obj, "Basis")
            faces = harness.faces_of(obj)
            assert harness.library().measure(basis, expected, faces)["mc_max"] < 1e-7


def test_drag_pins_confirms_in_slices_on_the_timer_and_esc_still_cancels():
    area = _Area()
    view = type("Context", (), {"area": area, "workspace": _Workspace()})()
    for finish in ("ESC", "TIMER"):
        obj = _gingerbread()
        obj.moebius.mode = "MC"
        obj.moebius.active_pin_group = GINGERBREAD_PINS.index("RightHand")
        handles = _group_pins(obj, "RightHand")
        expected = _expected_drag(obj, "Wave", handles, [0.12, 0.05, 0.0])
        before = harness.snapshot(obj)
        operator = drag_probe(confirm_slice_iterations=1)
        assert _drag(operator, [(2, 1), (12, 5)], Event("RET", "PRESS")) == {"RUNNING_MODAL"}
        session = operator._session
        assert session.confirm_iterations == 1
        # While confirming the mouse no longer moves the pins, and the header says so.
        shown = harness.key_co(obj, "Wave")
        assert operator.modal(view, Event("MOUSEMOVE", x=40, y=40)) == {"RUNNING_MODAL"}
        assert np.array_equal(harness.key_co(obj, "Wave"), shown)
        assert operator.modal(view, Event("TIMER")) == {"RUNNING_MODAL"}
        assert area.header.startswith("Drag Pins: confirming MC, 2d | iteration ")
        assert "Esc cancels" in area.header and session.confirm_iterations == 2
        if finish == "ESC":
            assert operator.modal(view, Event("ESC", "PRESS")) == {"CANCELLED"}
            assert area.header is None
            harness.assert_unchanged(before, harness.snapshot(obj))
            continue
        slices = 3  # Enter, the timer event above and the one that finishes
        while (state := operator.modal(view, Event("TIMER"))) == {"RUNNING_MODAL"}:
            slices += 1
            assert slices < obj.moebius.max_iters
        assert state == {"FINISHED"} and slices == session.confirm_iterations > 3
        assert np.abs(harness.key_co(obj, "Wave") - expected).max() < F32
        assert any("Dragged" in message for _, message in operator.reports)


def test_drag_pins_solves_ahead_while_the_mouse_rests():
    area = _Area()
    view = type("Context", (), {"area": area, "workspace": _Workspace()})()
    obj = _gingerbread()
    obj.moebius.mode = "MC"
    obj.moebius.active_pin_group = GINGERBREAD_PINS.index("RightHand")
    handles = _group_pins(obj, "RightHand")
    expected = _expected_drag(obj, "Wave", handles, [0.12, 0.05, 0.0])
    operator = drag_probe(confirm_slice_iterations=1, ahead_delay=0.0)
    assert _drag(operator, [(2, 1), (12, 5)], Event("TIMER")) == {"RUNNING_MODAL"}
    session = operator._session
    events = 1
    while session.solved is None:
        shown = harness.key_co(obj, "Wave")
        assert operator.modal(view, Event("TIMER")) == {"RUNNING_MODAL"}
        events += 1
        assert events < 2 * obj.moebius.max_iters
        if session.confirm_iterations is not None:
            # Solving ahead: the preview stays, the header counts the exact stage.
            assert np.array_equal(harness.key_co(obj, "Wave"), shown)
            assert " | MC ahead: iteration " in area.header or session.solved is not None
    assert area.header.endswith(" | MC solved ahead") and session.confirm_iterations > 3
    # The confirm has nothing left to solve: Enter finishes at once.
    assert operator.modal(view, Event("RET", "PRESS")) == {"FINISHED"}
    assert np.abs(harness.key_co(obj, "Wave") - expected).max() < F32
    assert any(
        f"{session.confirm_iterations} iterations to confirm" in message
        for _, message in operator.reports
    )
    # Switched off in the settings, the timer only refines the preview.
    obj = _gingerbread()
    obj.moebius.mode = "MC"
    obj.moebius.active_pin_group = GINGERBREAD_PINS.index("RightHand")
    obj.moebius.drag_solve_ahead = False
    operator = drag_probe(confirm_slice_iterations=1, ahead_delay=0.0)
    assert _drag(operator, [(2, 1), (12, 5)], Event("TIMER")) == {"RUNNING_MODAL"}
    for _ in range(40):
        assert operator.modal(view, Event("TIMER")) == {"RUNNING_MODAL"}
    session = operator._session
    assert session.last.converged and session.confirm_iterations is None
    assert "ahead" not in area.header


def test_drag_pins_cancel_restores_the_target_bit_for_bit():
    for cancel in ("RIGHTMOUSE", "ESC"):
        obj = _gingerbread()
        obj.moebius.active_pin_group = 0
        before = harness.snapshot(obj)
        operator = drag_probe()
        finished = _drag(operator, [(3, 4), (10, -6), (20, 2)], Event(cancel, "PRESS"))
        assert finished == {"CANCELLED"}, cancel
        harness.assert_unchanged(before, harness.snapshot(obj))


def test_a_non_uniform_object_scale_is_warned_of():
    # The solve works in the mesh's coordinates; scaled unevenly, conformal there is not
    # conformal as shown: Drag Pins (and the other shape operators) warn, and still run.
    obj = _gingerbread()
    obj.scale = (3.0, 1.0, 1.0)
    bpy.context.view_layer.update()
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    obj.moebius.active_pin_group = 0
    operator = drag_probe()
    assert _drag(operator, [(3, 4)], Event("ESC", "PRESS")) == {"CANCELLED"}
    assert any(
        kinds == {"WARNING"} and "scale is not uniform" in message
        for kinds, message in operator.reports
    )
    # A uniform scale, or (the gingerbread is flat, solved in its plane) a scale across the
    # plane alone, distorts nothing.
    for scale in ((2.0, 2.0, 2.0), (1.0, 1.0, 3.0)):
        obj.scale = scale
        bpy.context.view_layer.update()
        operator = drag_probe()
        assert _drag(operator, [(3, 4)], Event("ESC", "PRESS")) == {"CANCELLED"}
        assert not any(kinds == {"WARNING"} for kinds, _ in operator.reports), scale


def test_drag_pins_shows_the_target_key_while_dragging():
    # At value 0 (or under other keys' mix) the preview written into the target would not show:
    # the target key shows alone while dragging, and the display goes back after.
    for finish in ("ESC", "RET"):
        obj = _gingerbread()
        obj.moebius.active_pin_group = 0
        keys = obj.data.shape_keys.key_blocks
        keys["Wave"].value = 0.0
        obj.active_shape_key_index = 0
        operator = drag_probe()
        assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
        assert operator.modal(bpy.context, Event("MOUSEMOVE", x=4, y=3)) == {"RUNNING_MODAL"}
        assert obj.show_only_shape_key and obj.active_shape_key == keys["Wave"]
        bpy.context.view_layer.update()
        assert np.abs(harness.evaluated_co(obj) - harness.key_co(obj, "Wave")).max() < F32
        assert operator.modal(bpy.context, Event(finish, "PRESS")) in ({"CANCELLED"}, {"FINISHED"})
        assert not obj.show_only_shape_key and obj.active_shape_key_index == 0, finish
        assert keys["Wave"].value == 0.0


def test_drag_pins_ended_by_blender_restores_the_target():
    # Blender calls cancel() when it ends a modal operator itself (a file loaded, the window
    # closed): the preview must not stay in the target.
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    before = harness.snapshot(obj)
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    for x, y in [(3, 4), (10, -6)]:
        assert operator.modal(bpy.context, Event("MOUSEMOVE", x=x, y=y)) == {"RUNNING_MODAL"}
    assert not np.array_equal(harness.key_co(obj, "Wave"), before["keys"][1][2])
    operator.cancel(bpy.context)
    harness.assert_unchanged(before, harness.snapshot(obj))


def test_loose_vertices_keep_the_target_and_do_not_pin():
    # A loose vertex (no face uses it) in a pin group and moved in the target: no face moves it,
    # so Deform and Drag Pins leave it where the target has it and pin the faces' vertices alone.
    obj = _grid_object()
    mesh = obj.data
    mesh.vertices.add(1)
    loose = len(mesh.vertices) - 1
    mesh.vertices[loose].co = (0.5, 0.5, 0.0)
    mesh.update()
    _pin_group(obj, "Pins", [0, 6, 42, 48, loose])
    assert bpy.ops.moebius.add_target() == {"FINISHED"}
    target = harness.key_co(obj, "Target")
    target[48] += [0.1, 0.05, 0.0]
    target[loose] = [0.5, 0.5, 1.0]
    harness.set_co(obj.data.shape_keys.key_blocks["Target"].data, target)
    assert bpy.ops.moebius.deform() == {"FINISHED"}
    result = harness.key_co(obj, "Target")
    assert np.array_equal(result[loose], np.float32([0.5, 0.5, 1.0]))
    assert np.abs(result[48] - target[48]).max() < F32
    obj.moebius.active_pin_group = 0
    assert _drag(drag_probe(), [(4, 2)], Event("LEFTMOUSE", "PRESS")) == {"FINISHED"}
    assert np.array_equal(harness.key_co(obj, "Target")[loose], np.float32([0.5, 0.5, 1.0]))
    # Pins on loose vertices alone pin nothing: an error that says so.
    obj.moebius.pin_groups.clear()
    _pin_group(obj, "Loose", [loose])
    harness.expect_error(bpy.ops.moebius.deform, "only loose vertices")


def test_drag_pins_in_place_keeps_the_stored_rest():
    obj = _grid_object()
    rest = harness.co(obj.data.vertices)
    _pin_group(obj, "Corners", [0, 6, 42])
    _pin_group(obj, "Handle", [48])
    assert bpy.ops.moebius.store_rest() == {"FINISHED"}
    before = harness.snapshot(obj)
    assert _drag(drag_probe(), [(5, 5)], Event("ESC", "PRESS")) == {"CANCELLED"}
    harness.assert_unchanged(before, harness.snapshot(obj))
    obj.moebius.active_pin_group = 1
    expected = _expected_drag(obj, None, [48], [0.1, 0.2, 0.0])
    assert _drag(drag_probe(), [(4, 9), (10, 20)], Event("LEFTMOUSE", "PRESS")) == {"FINISHED"}
    assert np.abs(harness.co(obj.data.vertices) - expected).max() < F32
    stored = obj.data.attributes[harness.core().REST_ATTRIBUTE]
    buffer = np.empty(len(rest) * 3, dtype=np.float32)
    stored.data.foreach_get("vector", buffer)
    assert np.array_equal(buffer.reshape(-1, 3), rest.astype(np.float32))


def test_drag_pins_in_edit_mode_moves_the_selected_pins():
    import bmesh

    obj = _gingerbread()
    head = _group_pins(obj, "Head")
    bpy.ops.object.mode_set(mode="EDIT")
    edit = bmesh.from_edit_mesh(obj.data)
    for vertex in edit.verts:
        vertex.select = vertex.index in set(head[:2].tolist())
    edit.select_flush_mode()
    bmesh.update_edit_mesh(obj.data)
    bpy.ops.object.mode_set(mode="OBJECT")
    expected = _expected_drag(obj, "Wave", head[:2], [0.0, 0.08, 0.0])
    bpy.ops.object.mode_set(mode="EDIT")
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    assert obj.mode == "OBJECT"  # the drag writes object data
    operator.modal(bpy.context, Event("MOUSEMOVE", x=0, y=8))
    assert operator.modal(bpy.context, Event("NUMPAD_ENTER", "PRESS")) == {"FINISHED"}
    assert obj.mode == "EDIT"
    bpy.ops.object.mode_set(mode="OBJECT")
    assert np.abs(harness.key_co(obj, "Wave") - expected).max() < F32


def test_drag_pins_refines_while_the_mouse_rests():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    operator = drag_probe(preview_iterations=1)
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    operator.modal(bpy.context, Event("MOUSEMOVE", x=20, y=-10))
    session = operator._session
    first = session.total_iterations
    shown = harness.key_co(obj, "Wave")
    for _ in range(50):
        operator.modal(bpy.context, Event("TIMER"))
        if session.last.converged:
            break
    assert session.total_iterations > first and session.last.converged
    assert np.abs(harness.key_co(obj, "Wave") - shown).max() > 0
    assert operator.modal(bpy.context, Event("ESC", "PRESS")) == {"CANCELLED"}


class _Area:
    def __init__(self):
        self.header, self.redraws = "unset", 0

    def header_text_set(self, text):
        self.header = text

    def tag_redraw(self):
        self.redraws += 1


class _Workspace:
    status = "unset"

    def status_text_set(self, text):
        self.status = text


def test_drag_pins_shows_the_header_and_the_status_bar_and_clears_them():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    obj.moebius.mode = "MC"
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    area, workspace = _Area(), _Workspace()
    view = type("Context", (), {"area": area, "workspace": workspace})()
    assert operator.modal(view, Event("MOUSEMOVE", x=5, y=5)) == {"RUNNING_MODAL"}
    assert area.header.startswith("Drag Pins: MC (AMAP preview), 2d, 4 pins | iteration ")
    assert "error " in area.header and area.redraws > 0
    assert workspace.status == harness.core().DRAG_STATUS
    assert operator.modal(view, Event("RIGHTMOUSE", "PRESS")) == {"CANCELLED"}
    assert area.header is None and workspace.status is None


def test_drag_pins_previews_relaxed_on_request_and_confirms_the_cold_solve():
    harness.new_scene()
    vertices, faces = harness.library().generate.circular_quad_band(8, 16)
    obj = harness.mesh_object("Band", vertices, faces)
    obj.shape_key_add(name="Basis", from_mix=False)
    _with_stretch(obj, (1.0, 1.0, 1.0), "Target")
    count = len(vertices)
    _pin_group(obj, "Anchors", [0, 3, count // 2 + 3])
    _pin_group(obj, "Handle", [count - 1])
    obj.moebius.active_pin_group = 1
    expected = _expected_drag(obj, "Target", [count - 1], [0.05, 0.03, 0.0])
    assert obj.moebius.drag_preview == "AUTO"
    obj.moebius.drag_preview = "RELAXED"
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"RUNNING_MODAL"}
    area, workspace = _Area(), _Workspace()
    view = type("Context", (), {"area": area, "workspace": workspace})()
    for x, y in ((2, 1), (5, 3)):
        assert operator.modal(view, Event("MOUSEMOVE", x=x, y=y)) == {"RUNNING_MODAL"}
    assert area.header.startswith("Drag Pins: AMAP (relaxed preview), 3d, 1 pin | iteration ")
    assert "error " not in area.header
    preview = harness.key_co(obj, "Target")
    measure = harness.library().measure
    basis = harness.key_co(obj, "Basis")
    assert measure(basis, preview, faces)["polygon_cross_ratio_max"] > 1e-3
    assert operator.modal(view, Event("RET", "PRESS")) == {"FINISHED"}
    result = harness.key_co(obj, "Target")
    assert np.abs(result - expected).max() < F32
    assert measure(basis, expected, faces)["polygon_cross_ratio_max"] < 1e-7


def test_drag_pins_on_a_surface():
    harness.skip_unless_3d()
    obj = harness.open_sample("character.blend", "Blob")
    names = [group.name for group in obj.moebius.pin_groups]
    obj.moebius.active_pin_group = names.index("LeftEar")
    handles = _group_pins(obj, "LeftEar")
    expected = _expected_drag(obj, "Perk", handles, [-0.05, 0.1, 0.0])
    basis = harness.key_co(obj, "Basis")
    assert _drag(drag_probe(), [(-2, 4), (-5, 10)], Event("LEFTMOUSE", "PRESS")) == {"FINISHED"}
    assert np.abs(harness.key_co(obj, "Perk") - expected).max() < F32 * 10
    assert np.array_equal(harness.key_co(obj, "Basis"), basis)


def test_drag_pins_unexpected_error_at_the_start_is_reported_and_changes_nothing():
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.object.mode_set(mode="OBJECT")
    before = harness.snapshot(obj)
    bpy.ops.object.mode_set(mode="EDIT")

    def failing(*args, **kwargs):
        raise ZeroDivisionError("a stand-in for an unexpected failure")

    operator = drag_probe()
    with harness.patched(harness.core(), "DragSession", failing):
        assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any(
        kinds == {"ERROR"} and "ZeroDivisionError" in message for kinds, message in operator.reports
    )
    assert obj.mode == "EDIT" and not operator.handled
    bpy.ops.object.mode_set(mode="OBJECT")
    harness.assert_unchanged(before, harness.snapshot(obj))


def test_drag_pins_errors_are_reported_and_change_nothing():
    obj = _grid_object()
    before = harness.snapshot(obj)
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any("no pin groups" in message for kinds, message in operator.reports)
    assert not operator.handled
    harness.assert_unchanged(before, harness.snapshot(obj))

    # Nothing selected and no active pin group in Edit Mode: back in Edit Mode, unchanged.
    obj = _gingerbread()
    obj.moebius.active_pin_group = -1
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="DESELECT")
    operator = drag_probe()
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert obj.mode == "EDIT"
    assert any("nothing to drag" in message for _, message in operator.reports)
    bpy.ops.object.mode_set(mode="OBJECT")

    # A confirm that does not converge cancels and restores the target bit for bit.
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    obj.moebius.mode = "MC"
    obj.moebius.max_iters = 1
    before = harness.snapshot(obj)
    operator = drag_probe()
    assert _drag(operator, [(30, 20)], Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any("did not converge" in message for kinds, message in operator.reports)
    assert all("ERROR" in kinds for kinds, message in operator.reports if "converge" in message)
    harness.assert_unchanged(before, harness.snapshot(obj))

    # Called from a script (no mouse) the registered operator reports that it is interactive.
    obj = _gingerbread()
    obj.moebius.active_pin_group = 0
    before = harness.snapshot(obj)
    harness.expect_error(bpy.ops.moebius.drag_pins, "interactive")
    harness.assert_unchanged(before, harness.snapshot(obj))

    # Outside a 3D viewport the viewport ray is refused, and nothing changes.
    operators = harness.addon().operators
    operator = drag_probe()
    operator.viewport_ray = lambda context, obj, anchor: operators.DragPinsModal.viewport_ray(
        operator, context, obj, anchor
    )
    assert operator.invoke(bpy.context, Event("LEFTMOUSE", "PRESS")) == {"CANCELLED"}
    assert any("3D Viewport" in message for _, message in operator.reports)
    harness.assert_unchanged(before, harness.snapshot(obj))
