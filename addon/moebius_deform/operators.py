"""Operators `bpy.ops.moebius.*`: read data in bulk, call core, write back, report."""

from __future__ import annotations

import traceback

import bpy
import numpy as np
from mathutils import Vector

from . import blender_data, core
from ._library import moebius


class _MeshOperator:
    """Runs `run` on the active mesh object in Object Mode and reports its outcome.

    A setup problem or a library error is reported as an error and cancels before anything is
    written, so a failed operator changes nothing; so is an unexpected error (its traceback goes
    to the console).
    """

    bl_options = {"REGISTER", "UNDO"}
    needs_object_mode = True
    # Adds shape keys or vertex groups, which Edit Mode's undo steps do not hold (Blender's own
    # Add Shape Key is Object Mode only): from Edit Mode it leaves it, so one undo reverts it.
    leaves_edit_mode = False
    # Solves or measures shapes, in the mesh's own coordinates: warns of a non-uniform scale.
    shapes_in_object_space = False

    @classmethod
    def poll(cls, context):
        obj = context.object
        if obj is None or obj.type != "MESH" or obj.mode not in {"OBJECT", "EDIT"}:
            cls.poll_message_set("Select a mesh object in Object or Edit Mode")
            return False
        return True

    def execute(self, context):
        obj = context.object
        leaving = self.leaves_edit_mode and obj.mode == "EDIT"
        try:
            if leaving:
                bpy.ops.object.mode_set(mode="OBJECT")
                message = self.run(context, obj) + " (in Object Mode now: one undo reverts it)"
            elif self.needs_object_mode:
                with blender_data.object_mode(obj):
                    message = self.run(context, obj)
            else:
                message = self.run(context, obj)
        except (core.AddonError, moebius.MoebiusError) as exc:
            self._back_to_edit_mode(obj, leaving)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except Exception as exc:
            traceback.print_exc()
            self._back_to_edit_mode(obj, leaving)
            self.report({"ERROR"}, f"{self.bl_label} failed ({type(exc).__name__}: {exc})")
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        warning = self.shapes_in_object_space and core.shape_distortion_warning(
            obj.matrix_world, lambda: blender_data.all_shapes(obj.data)
        )
        if warning:
            self.report({"WARNING"}, warning)
        return {"FINISHED"}

    @staticmethod
    def _back_to_edit_mode(obj, left):
        """A failed operator changes nothing, the mode included."""
        if left and obj.mode != "EDIT":
            bpy.ops.object.mode_set(mode="EDIT")

    def run(self, context, obj) -> str:
        raise NotImplementedError


class MOEBIUS_OT_pin_group_add(_MeshOperator, bpy.types.Operator):
    """Add the active vertex group to the pin groups"""

    bl_idname = "moebius.pin_group_add"
    bl_label = "Add Pin Group"
    needs_object_mode = False

    def run(self, context, obj):
        group = obj.vertex_groups.active
        if group is None:
            raise core.AddonError(f"'{obj.name}' has no active vertex group to add")
        settings = obj.moebius
        if group.name in settings.pin_groups:
            raise core.AddonError(f"'{group.name}' is already a pin group")
        item = settings.pin_groups.add()
        item.name = group.name
        settings.active_pin_group = len(settings.pin_groups) - 1
        return f"Pinned the vertices of '{group.name}'"


class MOEBIUS_OT_pin_group_new(_MeshOperator, bpy.types.Operator):
    """Make a vertex group of the selected vertices and add it to the pin groups"""

    bl_idname = "moebius.pin_group_new"
    bl_label = "New Pin Group From Selection"
    leaves_edit_mode = True

    def run(self, context, obj):
        selected = blender_data.selected_vertices(obj.data)
        if selected.size == 0:
            raise core.AddonError("no vertex is selected: select the vertices to pin")
        group = obj.vertex_groups.new(name="Pins")
        group.add(selected.tolist(), 1.0, "REPLACE")
        obj.vertex_groups.active_index = group.index
        settings = obj.moebius
        item = settings.pin_groups.add()
        item.name = group.name
        settings.active_pin_group = len(settings.pin_groups) - 1
        return f"Pinned {selected.size} vertices as '{group.name}'"


class MOEBIUS_OT_pin_group_remove(_MeshOperator, bpy.types.Operator):
    """Remove the active pin group from the list (the vertex group stays)"""

    bl_idname = "moebius.pin_group_remove"
    bl_label = "Remove Pin Group"
    needs_object_mode = False

    def run(self, context, obj):
        settings = obj.moebius
        index = settings.active_pin_group
        if not 0 <= index < len(settings.pin_groups):
            raise core.AddonError("no pin group is selected in the list")
        name = settings.pin_groups[index].name
        settings.pin_groups.remove(index)
        settings.active_pin_group = min(index, len(settings.pin_groups) - 1)
        return f"'{name}' no longer pins"


class MOEBIUS_OT_add_target(_MeshOperator, bpy.types.Operator):
    """Add a target shape key to move the pins in (and the Basis rest shape if missing)"""

    bl_idname = "moebius.add_target"
    bl_label = "Add Target"
    leaves_edit_mode = True

    def run(self, context, obj):
        mesh = obj.data
        rest = None
        if mesh.shape_keys is None:
            stored = mesh.attributes.get(core.REST_ATTRIBUTE)
            if stored is not None:
                rest = blender_data.read_vectors(stored.data, "vector")
            obj.shape_key_add(name="Basis", from_mix=False)
        target = obj.shape_key_add(name="Target", from_mix=False)
        target.value = 1.0
        if rest is not None:
            # The stored rest becomes the Basis; the moved mesh becomes the target.
            blender_data.write_vectors(mesh.shape_keys.reference_key.data, rest)
            blender_data.write_vectors(mesh.vertices, rest)
            mesh.attributes.remove(mesh.attributes[core.REST_ATTRIBUTE])
        mesh.update()
        obj.active_shape_key_index = mesh.shape_keys.key_blocks.find(target.name)
        obj.moebius.target_key = target.name
        return f"Move the pins in shape key '{target.name}', then Deform"


class MOEBIUS_OT_store_rest(_MeshOperator, bpy.types.Operator):
    """Store the current shape as the rest shape of a mesh without shape keys"""

    bl_idname = "moebius.store_rest"
    bl_label = "Store Rest"

    def run(self, context, obj):
        mesh = obj.data
        if mesh.shape_keys is not None:
            raise core.AddonError(f"'{obj.name}' has shape keys: its rest shape is the Basis key")
        attribute = blender_data.replace_attribute(
            mesh, core.REST_ATTRIBUTE, "FLOAT_VECTOR", "POINT"
        )
        positions = blender_data.read_vectors(mesh.vertices)
        blender_data.write_vectors(attribute.data, positions, "vector")
        return f"Stored the rest shape of '{obj.name}': move the pins, then Deform"


class MOEBIUS_OT_reset_target(_MeshOperator, bpy.types.Operator):
    """Set the target (the target shape key, or the mesh) back to the rest shape"""

    bl_idname = "moebius.reset_target"
    bl_label = "Reset to Rest"

    def run(self, context, obj):
        shapes = blender_data.resolve_shapes(obj)
        shapes.write(shapes.rest)
        obj.data.update()
        return f"Reset {shapes.label} to the rest shape"


class MOEBIUS_OT_deform(_MeshOperator, bpy.types.Operator):
    """Solve the deformation that takes the pinned vertices to their target positions"""

    bl_idname = "moebius.deform"
    bl_label = "Deform"
    shapes_in_object_space = True

    def run(self, context, obj):
        settings = obj.moebius
        pins, weights = blender_data.pins(obj)
        shapes = blender_data.resolve_shapes(obj)
        faces = blender_data.mesh_faces(obj.data)
        with blender_data.progress(context.window_manager, settings.max_iters) as callback:
            result = core.solve(
                shapes.rest,
                faces,
                pins,
                shapes.target[pins],
                mode=settings.mode,
                dimension=settings.dimension,
                alpha_inv=settings.alpha_inv if settings.inversion == "CUSTOM" else None,
                max_iters=settings.max_iters,
                tolerance=settings.tolerance,
                rings=settings.rings if settings.region == "RINGS" else None,
                progress=callback,
                pin_weights=weights,
            )
        shapes.write(shapes.result(result.vertices))
        obj.data.update()
        soft = np.count_nonzero(np.isfinite(weights))
        return (
            f"Deformed {shapes.label} of '{obj.name}' ({result.mode.upper()}, "
            f"{result.dimension}): {result.iterations} iterations, "
            f"max pin error {result.max_pin_error:.2g}"
            + (f", soft pins within {result.max_soft_pin_error:.2g}" if soft else "")
        )


class MOEBIUS_OT_conformalize(_MeshOperator, bpy.types.Operator):
    """Project a shape key onto the conformal (piecewise Möbius) deformations of the Basis and
    write the result into a new shape key"""

    bl_idname = "moebius.conformalize"
    bl_label = "Conformalize"
    shapes_in_object_space = True
    leaves_edit_mode = True

    def run(self, context, obj):
        settings = obj.moebius
        mesh = obj.data
        key = mesh.shape_keys
        if key is None or not key.key_blocks:
            raise core.AddonError(
                f"'{obj.name}' has no shape keys: Conformalize projects a shape key onto the "
                "conformal deformations of the Basis"
            )
        if not key.use_relative:
            raise core.AddonError("the shape keys are absolute: turn on Relative to conformalize")
        name = settings.conformal_key or (obj.active_shape_key.name if obj.active_shape_key else "")
        source = key.key_blocks.get(name)
        if source is None:
            raise core.AddonError(
                f"the shape key '{name}' to conformalize does not exist on '{obj.name}'"
            )
        basis = key.reference_key
        if source == basis:
            raise core.AddonError(
                f"the shape key to conformalize is the Basis '{basis.name}', the rest shape: "
                "choose a shape key made from it (sculpted, posed, ...)"
            )
        pins, weights = (
            blender_data.pins(obj, required=False)
            if settings.conformal_use_pins
            else core.pin_set({}, required=False)
        )
        shape = blender_data.read_vectors(source.data)
        with blender_data.progress(context.window_manager, settings.max_iters) as callback:
            result = core.conformalize(
                blender_data.read_vectors(basis.data),
                shape,
                blender_data.mesh_faces(mesh),
                pins,
                weights,
                mode=settings.conformal_mode,
                dimension=settings.dimension,
                weight=settings.conformal_weight,
                max_iters=settings.max_iters,
                tolerance=settings.tolerance,
                progress=callback,
            )
        # Only now, with the solve done, does anything change: a new key, the source's slider.
        block = obj.shape_key_add(name=core.conformal_name(source.name), from_mix=False)
        block.relative_key = basis
        # No face moves a loose vertex: it stays where the shape key has it.
        vertices = blender_data.keep_loose(
            result.vertices, shape, blender_data.loose_vertices(mesh)
        )
        blender_data.write_vectors(block.data, vertices)
        block.value = 1.0
        source.value = 0.0
        obj.active_shape_key_index = key.key_blocks.find(block.name)
        mesh.update()
        return (
            f"Conformalized shape key '{source.name}' into '{block.name}' "
            f"({result.mode.upper()}, {result.dimension}): {result.iterations} iterations, "
            f"distance to the shape max {result.max_soft_pin_error:.3g}, "
            f"rms {result.rms_soft_pin_error:.3g}"
        )


class MOEBIUS_OT_interpolate(_MeshOperator, bpy.types.Operator):
    """Make in-between shape keys from one shape key to another and keyframe them"""

    bl_idname = "moebius.interpolate"
    bl_label = "Interpolate"
    leaves_edit_mode = True
    shapes_in_object_space = True

    def run(self, context, obj):
        settings = obj.moebius
        interpolate = core.library_interpolator(
            dimension=settings.dimension,
            max_iters=settings.max_iters,
            tolerance=settings.tolerance,
        )
        key = obj.data.shape_keys
        if key is None:
            raise core.AddonError(f"'{obj.name}' has no shape keys to interpolate between")
        if not key.use_relative:
            raise core.AddonError("the shape keys are absolute: turn on Relative to interpolate")
        ends = []
        for label, name in (("From", settings.interp_from), ("To", settings.interp_to)):
            block = key.key_blocks.get(name)
            if block is None:
                raise core.AddonError(f"the {label} shape key '{name}' does not exist")
            ends.append(block)
        if ends[0] == ends[1]:
            raise core.AddonError("From and To are the same shape key")
        plan = core.sample_plan(
            settings.interp_steps,
            settings.interp_t0,
            settings.interp_t1,
            settings.interp_frame_start,
            settings.interp_frame_end,
        )
        window_manager = context.window_manager
        window_manager.progress_begin(0, len(plan))
        try:
            # One extraction for the pair, then one solve per sample.
            shapes = core.inbetween_shapes(
                blender_data.read_vectors(ends[0].data),
                blender_data.read_vectors(ends[1].data),
                blender_data.mesh_faces(obj.data),
                plan,
                settings.interp_exact_mc,
                interpolate,
                done=window_manager.progress_update,
            )
        finally:
            window_manager.progress_end()
        names = self.write_keys(obj, ends[0].name, ends[1].name, shapes)
        self.keyframe(key, names, plan)
        return (
            f"Made {len(names)} in-between shape keys '{names[0]}' to '{names[-1]}' over frames "
            f"{settings.interp_frame_start} to {settings.interp_frame_end}"
        )

    @staticmethod
    def write_keys(obj, from_name, to_name, shapes):
        """Replaces the pair's earlier in-betweens with new keys; other keys' values go to 0."""
        key = obj.data.shape_keys
        active = obj.active_shape_key.name if obj.active_shape_key else ""
        curves = blender_data.fcurves(key)
        for block in [b for b in key.key_blocks if core.is_inbetween(b.name, from_name, to_name)]:
            if curves is not None:
                curve = curves.find(blender_data.key_value_path(block))
                if curve is not None:
                    curves.remove(curve)
            obj.shape_key_remove(block)
        for block in key.key_blocks:
            block.value = 0.0
        names = []
        for index, shape in enumerate(shapes):
            block = obj.shape_key_add(
                name=core.inbetween_name(from_name, to_name, index), from_mix=False
            )
            block.relative_key = key.reference_key
            blender_data.write_vectors(block.data, shape)
            names.append(block.name)
        obj.active_shape_key_index = max(key.key_blocks.find(active), 0)
        obj.data.update()
        return names

    @staticmethod
    def keyframe(key, names, plan):
        """Keys the new in-betweens; other pairs' animated ones make room (merged_keyframes)."""
        curves = blender_data.fcurves(key)
        others = {}
        for block in key.key_blocks if curves is not None else ():
            if block.name in names or not core.looks_like_inbetween(block.name):
                continue
            curve = curves.find(blender_data.key_value_path(block))
            frame = None if curve is None else _own_frame(curve)
            if frame is not None:
                others[block.name] = frame
        points, other_points = core.merged_keyframes(plan, others)
        for name, keys in other_points.items():
            block = key.key_blocks[name]
            curve = curves.find(blender_data.key_value_path(block))
            if not keys:
                # Inside the new range: the new pair shows there instead.
                curves.remove(curve)
                block.value = 0.0
            else:
                # In place, so a curve keeps what the user set on it (modifiers, mute, the
                # handles of keyframes that stay); one whose keyframes stay is not touched.
                _rekey(curve, keys)
        for name, keys in zip(names, points, strict=True):
            block = key.key_blocks[name]
            for frame, value in keys:
                block.value = value
                block.keyframe_insert("value", frame=frame)
        curves = blender_data.fcurves(key)
        for name in names:
            curve = curves.find(blender_data.key_value_path(key.key_blocks[name]))
            for point in curve.keyframe_points:
                point.interpolation = "LINEAR"


def _rekey(curve, keys) -> None:
    """Makes the curve's keyframes `keys` ((frame, value), linear where new)."""

    def at(point, frame):  # keyframes store float32 frames
        return abs(point.co[0] - frame) <= 1e-4

    current = list(curve.keyframe_points)
    if len(current) == len(keys) and all(
        at(point, frame) and point.co[1] == value
        for point, (frame, value) in zip(current, keys, strict=True)
    ):
        return
    # A kept point already has its value: the key stays 1 at its own frame and 0 at the others.
    for point in reversed(current):
        if not any(at(point, frame) for frame, _ in keys):
            curve.keyframe_points.remove(point)
    for frame, value in keys:
        if not any(at(point, frame) for point in curve.keyframe_points):
            curve.keyframe_points.insert(frame, value).interpolation = "LINEAR"
    curve.update()


def _own_frame(curve) -> float | None:
    """The frame where an in-between's curve is 1 (it is 0 at every other keyframe), else None:
    a curve that is not keyed the way Interpolate keys its in-betweens."""
    ones = [point.co[0] for point in curve.keyframe_points if point.co[1] == 1.0]
    values = {point.co[1] for point in curve.keyframe_points}
    return ones[0] if len(ones) == 1 and values <= {0.0, 1.0} else None


class MOEBIUS_OT_analyze(_MeshOperator, bpy.types.Operator):
    """Write the conformal errors of the target against the rest as color attributes"""

    bl_idname = "moebius.analyze"
    bl_label = "Analyze"
    shapes_in_object_space = True

    ATTRIBUTES = {
        "QUASICONFORMAL": ("moebius_quasiconformal", "FACE", "CORNER"),
        "MC": ("moebius_mc_error", "POINT", "POINT"),
        "IAP": ("moebius_iap_error", "POINT", "POINT"),
    }

    def run(self, context, obj):
        settings = obj.moebius
        mesh = obj.data
        shapes = blender_data.resolve_shapes(obj)
        faces = blender_data.mesh_faces(mesh)
        analysis = core.analyze(shapes.rest, shapes.target, faces)
        values = {
            "QUASICONFORMAL": analysis.quasiconformal,
            "MC": analysis.mc_error,
            "IAP": analysis.iap_error,
        }
        colors = {
            measure: core.heat_colors(
                core.face_to_corners(data, faces) if measure == "QUASICONFORMAL" else data,
                settings.analysis_scale,
            )
            for measure, data in values.items()
        }
        for measure, (name, domain, color_domain) in self.ATTRIBUTES.items():
            raw = blender_data.replace_attribute(mesh, name, "FLOAT", domain)
            raw.data.foreach_set("value", values[measure].astype(np.float32))
            color = blender_data.replace_attribute(
                mesh, f"{name}_color", "FLOAT_COLOR", color_domain
            )
            color.data.foreach_set("color", colors[measure].reshape(-1))
        shown = mesh.color_attributes[f"{self.ATTRIBUTES[settings.analysis_measure][0]}_color"]
        mesh.color_attributes.active_color = shown
        mesh.update()
        for window in context.window_manager.windows:
            for area in window.screen.areas:
                for space in area.spaces:
                    if space.type == "VIEW_3D":
                        # Shown as "Attribute" in the viewport's shading popover.
                        space.shading.color_type = "VERTEX"
        peaks = {measure: np.max(data, initial=0.0) for measure, data in values.items()}
        return (
            f"Analysis of {shapes.label}: quasiconformal max {1 + peaks['QUASICONFORMAL']:.4g}, "
            f"MC max {peaks['MC']:.3g}, IAP max {peaks['IAP']:.3g}"
        )


class DragPinsModal:
    """The Drag Pins modal operator's logic (the operator class adds bpy.types.Operator).

    Invoke builds one core.DragSession (one moebius.Deformer) from the object's rest, target,
    faces and pins; every mouse move is one budgeted preview solve written into the target
    (the target shape key, or the mesh with a stored rest: never the rest shape); a timer keeps
    refining while the mouse rests and, in MC and IAP once the preview settled, solves the
    exact stage ahead in slices (the setting drag_solve_ahead), so a confirm after a rest has
    little or nothing left to do (the preview stays on show; the header says how far it got).
    Left click or Enter confirms with the full solve, exact for MC and IAP, as one undo step:
    the solve runs in time slices on the timer events, so Blender stays responsive, the header
    shows its iteration and error, and Esc still cancels. Right click or Esc writes back the
    target's coordinates saved at invoke and cancels. Any error is reported and cancels the
    same way. Tests drive `modal` with stand-in events through a subclass that replaces
    `viewport_ray` and `add_handler`.
    """

    CONFIRM = frozenset({"LEFTMOUSE", "RET", "NUMPAD_ENTER"})
    CANCEL = frozenset({"RIGHTMOUSE", "ESC"})
    MOVES = frozenset({"MOUSEMOVE", "INBETWEEN_MOUSEMOVE"})
    REFINE_SECONDS = 0.05
    # None: each confirming slice (and each slice solved ahead) runs for
    # core.DRAG_CONFIRM_SECONDS; tests set a count.
    confirm_slice_iterations = None
    # Rest before the exact stage is solved ahead (None: never); tests set their own.
    ahead_delay = core.DRAG_AHEAD_DELAY

    @classmethod
    def poll(cls, context):
        obj = context.object
        if obj is None or obj.type != "MESH" or obj.mode not in {"OBJECT", "EDIT"}:
            cls.poll_message_set("Select a mesh object in Object or Edit Mode")
            return False
        return True

    # --- the viewport (replaced by the tests) --------------------------------------------------

    def viewport_ray(self, context, obj, anchor):
        """A function event -> (point, direction) in object space: the point under the mouse
        in the view plane through `anchor` (object space) and the view direction there.

        Raises:
            core.AddonError: not run from a 3D viewport, or the anchor behind the view.
        """
        from bpy_extras import view3d_utils

        area = context.area
        if area is None or area.type != "VIEW_3D":
            raise core.AddonError("Drag Pins runs in a 3D Viewport (its sidebar or F3 search)")
        region = next((r for r in area.regions if r.type == "WINDOW"), None)
        rv3d = area.spaces.active.region_3d
        if region is None or rv3d is None:
            raise core.AddonError("Drag Pins needs the 3D Viewport's main region")
        matrix = np.array(obj.matrix_world, dtype=np.float64)
        world_anchor = obj.matrix_world @ Vector(anchor)
        if view3d_utils.location_3d_to_region_2d(region, rv3d, world_anchor) is None:
            raise core.AddonError("the pins to drag are behind the view: turn the view first")

        def ray(event):
            # Window coordinates: the operator may start from the sidebar, another region.
            coord = (event.mouse_x - region.x, event.mouse_y - region.y)
            point = view3d_utils.region_2d_to_location_3d(region, rv3d, coord, world_anchor)
            direction = view3d_utils.region_2d_to_vector_3d(region, rv3d, coord)
            return core.world_to_local(matrix, point, direction)

        return ray

    def add_handler(self, context):
        window_manager = context.window_manager
        self._timer = None
        if context.window is not None:
            self._timer = window_manager.event_timer_add(self.REFINE_SECONDS, window=context.window)
        window_manager.modal_handler_add(self)

    def remove_handler(self, context):
        if getattr(self, "_timer", None) is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None

    # --- the operator ----------------------------------------------------------------------

    def execute(self, context):
        self.report(
            {"ERROR"},
            "Drag Pins is interactive: start it in a 3D Viewport (the Möbius sidebar or F3) and "
            "drag with the mouse; scripts use Deform",
        )
        return {"CANCELLED"}

    def invoke(self, context, event):
        obj = context.object
        self._obj = obj
        self._edit = obj.mode == "EDIT"
        self._started = False
        self._display = None
        try:
            if self._edit:
                bpy.ops.object.mode_set(mode="OBJECT")  # flushes edits and the selection
            self._begin(context, obj, event)
        except (core.AddonError, moebius.MoebiusError) as exc:
            self._finish(context, restore=False)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except Exception as exc:
            # Not expected: nothing was written yet; the mode goes back before the error shows.
            traceback.print_exc()
            self._finish(context, restore=False)
            self.report({"ERROR"}, f"Drag Pins failed ({type(exc).__name__}: {exc})")
            return {"CANCELLED"}
        self._started = True
        self.add_handler(context)
        self._show(context)
        # A planar drag stays in the mesh's plane; in 3D the result may leave it.
        rest = self._shapes.rest
        warning = core.shape_distortion_warning(
            obj.matrix_world, (lambda: rest) if self._session.dimension == "2d" else None
        )
        if warning:
            self.report({"WARNING"}, warning)
        return {"RUNNING_MODAL"}

    def _begin(self, context, obj, event):
        settings = obj.moebius
        pins, weights = blender_data.pins(obj)
        shapes = blender_data.resolve_shapes(obj)
        active = None
        if 0 <= settings.active_pin_group < len(settings.pin_groups):
            group = settings.pin_groups[settings.active_pin_group]
            memberships = blender_data.group_memberships(obj, [group.name])
            active = core.pin_set(memberships, required=False)[0]
        handles = core.drag_handles(
            pins,
            blender_data.selected_vertices(obj.data),
            active,
            prefer_selection=self._edit,
        )
        self._shapes = shapes
        # float32 -> float64 is exact, so writing this back restores the target bit for bit.
        self._original = shapes.target.copy()
        self._session = core.DragSession(
            shapes.rest,
            shapes.target,
            blender_data.mesh_faces(obj.data),
            pins,
            handles,
            weights,
            mode=settings.mode,
            dimension=settings.dimension,
            alpha_inv=settings.alpha_inv if settings.inversion == "CUSTOM" else None,
            max_iters=settings.max_iters,
            tolerance=settings.tolerance,
            rings=settings.rings if settings.region == "RINGS" else None,
            preview_iters=getattr(self, "preview_iterations", core.DRAG_PREVIEW_ITERATIONS),
            ahead_delay=self.ahead_delay if settings.drag_solve_ahead else None,
            preview=settings.drag_preview.lower(),
        )
        self._ray = self.viewport_ray(context, obj, self._session.anchor)
        self._start = self._ray(event)
        if shapes.key_index is not None:
            # The target key alone on show while dragging: at value 0, or under other keys'
            # mix, the preview written into it would not be seen.
            self._display = (obj.show_only_shape_key, obj.active_shape_key_index)
            obj.show_only_shape_key = True
            obj.active_shape_key_index = shapes.key_index

    def modal(self, context, event):
        try:
            if self._session.confirming:
                return self._confirming(context, event)
            if event.type in self.MOVES:
                self._write(context, self._session.update(self._offset(event)))
            elif event.type == "TIMER":
                step = self._session.refine()
                if step is not None:
                    self._write(context, step)
                elif self._session.solve_ahead(*self._slice()):
                    self._show(context)  # the preview stays; the header shows the progress
            elif event.type in self.CONFIRM and event.value == "PRESS":
                return self._confirm(context)
            elif event.type in self.CANCEL and event.value == "PRESS":
                self._finish(context, restore=True)
                self.report({"INFO"}, "Drag Pins cancelled: the shape is as it was")
                return {"CANCELLED"}
        except (core.AddonError, moebius.MoebiusError) as exc:
            self._finish(context, restore=True)
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        except Exception as exc:
            # Not expected; the shape still goes back before the error is shown.
            traceback.print_exc()
            self._finish(context, restore=True)
            self.report({"ERROR"}, f"Drag Pins failed ({type(exc).__name__}: {exc})")
            return {"CANCELLED"}
        return {"RUNNING_MODAL"}

    def cancel(self, context):
        """Blender ends the drag itself (a file loaded, the window closed): the shape goes back."""
        try:
            self._finish(context, restore=True)
        except (ReferenceError, RuntimeError):
            # The mesh went with the file it belonged to, or the mode can no longer change.
            self.remove_handler(context)

    def _offset(self, event):
        point, direction = self._ray(event)
        return self._session.view_offset(*self._start, point, direction)

    def _write(self, context, step):
        self._shapes.write(self._shapes.result(step.positions))
        self._obj.data.update()
        self._show(context)

    def _show(self, context):
        if context.area is not None:
            context.area.header_text_set(self._session.header())
            context.area.tag_redraw()
        if context.workspace is not None:
            context.workspace.status_text_set(core.DRAG_STATUS)

    def _confirming(self, context, event):
        """While the confirm solves: timer events run its slices; Esc cancels; the mouse
        no longer moves the pins."""
        if event.type in self.CANCEL and event.value == "PRESS":
            self._finish(context, restore=True)
            self.report({"INFO"}, "Drag Pins cancelled while confirming: the shape is as it was")
            return {"CANCELLED"}
        if event.type == "TIMER":
            return self._confirm(context)
        return {"RUNNING_MODAL"}

    def _confirm(self, context):
        session = self._session
        result = session.confirm_slice(*self._slice())
        if result is None:
            self._write(context, session.last)
            return {"RUNNING_MODAL"}
        self._shapes.write(self._shapes.result(result.vertices))
        self._finish(context, restore=False)
        self.report(
            {"INFO"},
            f"Dragged {session.handles.size} pins of '{self._obj.name}' in "
            f"{self._shapes.label} ({result.mode.upper()}, {result.dimension}): "
            f"{session.confirm_iterations} iterations to confirm, max pin error "
            f"{result.max_pin_error:.2g}",
        )
        return {"FINISHED"}

    def _slice(self):
        """(max_seconds, max_iters) of one slice of the full solve."""
        if self.confirm_slice_iterations is None:
            return core.DRAG_CONFIRM_SECONDS, None
        return None, self.confirm_slice_iterations

    def _finish(self, context, restore):
        """Ends the run: the saved target back (restore), header, status bar, timer, mode."""
        if restore and getattr(self, "_original", None) is not None:
            self._shapes.write(self._original)
        if getattr(self, "_display", None) is not None:
            self._obj.show_only_shape_key, self._obj.active_shape_key_index = self._display
            self._display = None
        if getattr(self, "_obj", None) is not None:
            self._obj.data.update()
        self.remove_handler(context)
        if context.area is not None:
            context.area.header_text_set(None)
            context.area.tag_redraw()
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        if getattr(self, "_edit", False) and self._obj.mode != "EDIT":
            bpy.ops.object.mode_set(mode="EDIT")


class MOEBIUS_OT_drag_pins(DragPinsModal, bpy.types.Operator):
    """Drag the selected pinned vertices (or the active pin group) with the mouse in the view
    plane; the mesh follows live. Left click or Enter confirms, right click or Esc cancels"""

    bl_idname = "moebius.drag_pins"
    bl_label = "Drag Pins"
    # No REGISTER: a redo panel would re-run it as execute, which needs the mouse.
    bl_options = {"UNDO", "BLOCKING"}

    preview_iterations: bpy.props.IntProperty(
        name="Iterations per Update",
        description=(
            "Solver iterations per mouse move while dragging, at most (more only while the "
            "update is under 30 ms; the preview refines while the mouse rests, and the confirm "
            "solves fully)"
        ),
        min=1,
        max=20,
        default=core.DRAG_PREVIEW_ITERATIONS,
    )


CLASSES = (
    MOEBIUS_OT_pin_group_add,
    MOEBIUS_OT_pin_group_new,
    MOEBIUS_OT_pin_group_remove,
    MOEBIUS_OT_add_target,
    MOEBIUS_OT_store_rest,
    MOEBIUS_OT_reset_target,
    MOEBIUS_OT_deform,
    MOEBIUS_OT_conformalize,
    MOEBIUS_OT_interpolate,
    MOEBIUS_OT_analyze,
    MOEBIUS_OT_drag_pins,
)
