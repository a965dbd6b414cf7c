"""The "Möbius" tab of the 3D viewport's sidebar."""

from __future__ import annotations

import bpy

from . import core


class MOEBIUS_UL_pin_groups(bpy.types.UIList):
    """The pin groups with their Hard toggle, and the weight of soft ones; a name that is no
    vertex group (any more) shows a warning icon."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        exists = item.name in data.id_data.vertex_groups
        row = layout.row(align=True)
        row.label(text=item.name, icon="GROUP_VERTEX" if exists else "ERROR")
        row.prop(item, "hard", text="Hard")
        if not item.hard:
            row.prop(item, "weight", text="")


class _Panel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "Möbius"

    @classmethod
    def poll(cls, context):
        return context.object is not None and context.object.type == "MESH"


class MOEBIUS_PT_deform(_Panel, bpy.types.Panel):
    bl_label = "Möbius Deform"

    def draw(self, context):
        layout = self.layout
        obj = context.object
        settings = obj.moebius

        layout.label(text="Pins")
        row = layout.row()
        row.template_list(
            "MOEBIUS_UL_pin_groups",
            "",
            settings,
            "pin_groups",
            settings,
            "active_pin_group",
            rows=3,
        )
        buttons = row.column(align=True)
        buttons.operator("moebius.pin_group_add", icon="ADD", text="")
        buttons.operator("moebius.pin_group_new", icon="RESTRICT_SELECT_OFF", text="")
        buttons.operator("moebius.pin_group_remove", icon="REMOVE", text="")
        layout.label(text=f"Pinned: weight {core.PIN_WEIGHT:g} or more", icon="INFO")
        if 0 <= settings.active_pin_group < len(settings.pin_groups):
            group = settings.pin_groups[settings.active_pin_group]
            row = layout.row(align=True)
            row.prop(group, "hard")
            sub = row.row(align=True)
            sub.active = not group.hard
            sub.prop(group, "weight")

        box = layout.box()
        key = obj.data.shape_keys
        if key is not None:
            box.label(text=f"Rest: {key.reference_key.name}", icon="SHAPEKEY_DATA")
            box.prop_search(settings, "target_key", key, "key_blocks", icon="SHAPEKEY_DATA")
            row = box.row(align=True)
            row.operator("moebius.add_target", text="Add", icon="ADD")
            row.operator("moebius.reset_target", text="Reset", icon="LOOP_BACK")
        elif core.REST_ATTRIBUTE in obj.data.attributes:
            box.label(text="Rest: stored, deforming in place", icon="MESH_DATA")
            row = box.row(align=True)
            row.operator("moebius.reset_target", text="Reset", icon="LOOP_BACK")
            row.operator("moebius.store_rest", text="Store Again")
            box.operator("moebius.add_target", text="Use Shape Keys", icon="SHAPEKEY_DATA")
        else:
            box.label(text="No rest shape yet", icon="INFO")
            row = box.row(align=True)
            row.operator("moebius.add_target", icon="SHAPEKEY_DATA")
            row.operator("moebius.store_rest", icon="MESH_DATA")

        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(settings, "mode")
        col.prop(settings, "dimension")
        col.prop(settings, "inversion")
        if settings.inversion == "CUSTOM":
            col.prop(settings, "alpha_inv")
        col.prop(settings, "region")
        if settings.region == "RINGS":
            col.prop(settings, "rings")
            if not core.region_supported():
                col.label(text="Not supported by this build", icon="ERROR")
        row = layout.row(align=True)
        row.operator("moebius.deform", icon="MOD_SIMPLEDEFORM")
        row.operator("moebius.drag_pins", icon="VIEW_PAN")


class MOEBIUS_PT_advanced(_Panel, bpy.types.Panel):
    bl_label = "Advanced"
    bl_parent_id = "MOEBIUS_PT_deform"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        settings = context.object.moebius
        col = self.layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(settings, "max_iters", text="Iterations")
        col.prop(settings, "tolerance_exponent", text="Tolerance 1e")
        col.prop(settings, "drag_preview")
        col.prop(settings, "drag_solve_ahead")


class MOEBIUS_PT_conformalize(_Panel, bpy.types.Panel):
    bl_label = "Möbius Conformalize"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = context.object
        settings = obj.moebius
        key = obj.data.shape_keys
        if key is None:
            layout.label(text="Needs shape keys: the Basis is the rest", icon="INFO")
            return
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop_search(settings, "conformal_key", key, "key_blocks", icon="SHAPEKEY_DATA")
        col.prop(settings, "conformal_mode")
        col.prop(settings, "conformal_weight")
        col.prop(settings, "conformal_use_pins")
        layout.operator("moebius.conformalize", icon="MOD_SMOOTH")


class MOEBIUS_PT_interpolate(_Panel, bpy.types.Panel):
    bl_label = "Möbius Interpolation"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        obj = context.object
        settings = obj.moebius
        key = obj.data.shape_keys
        if key is None:
            layout.label(text="Needs two shape keys", icon="INFO")
            return
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop_search(settings, "interp_from", key, "key_blocks", icon="SHAPEKEY_DATA")
        col.prop_search(settings, "interp_to", key, "key_blocks", icon="SHAPEKEY_DATA")
        col.prop(settings, "interp_steps")
        sub = col.column(align=True)
        sub.prop(settings, "interp_t0", text="t Start")
        sub.prop(settings, "interp_t1", text="End")
        col.prop(settings, "interp_exact_mc")
        sub = col.column(align=True)
        sub.prop(settings, "interp_frame_start", text="Frame Start")
        sub.prop(settings, "interp_frame_end", text="End")
        layout.operator("moebius.interpolate", icon="KEYFRAME")


class MOEBIUS_PT_analysis(_Panel, bpy.types.Panel):
    bl_label = "Möbius Analysis"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        settings = context.object.moebius
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(settings, "analysis_measure")
        col.prop(settings, "analysis_scale")
        layout.operator("moebius.analyze", icon="COLOR")


class MOEBIUS_MT_operators(bpy.types.Menu):
    """The operators, in the 3D viewport's Object and Mesh menus (where Blender 4's F3 finds
    them: its search lists menu entries)."""

    bl_label = "Möbius Deform"
    bl_idname = "MOEBIUS_MT_operators"

    def draw(self, context):
        layout = self.layout
        layout.operator("moebius.deform", icon="MOD_SIMPLEDEFORM")
        layout.operator("moebius.drag_pins", icon="VIEW_PAN")
        layout.operator("moebius.conformalize")
        layout.operator("moebius.interpolate", icon="KEYINGSET")
        layout.operator("moebius.analyze", icon="COLOR")


def _menu_entry(self, context):
    self.layout.menu(MOEBIUS_MT_operators.bl_idname)


# The viewport menus the operators appear in: Object (Object Mode) and Mesh (Edit Mode).
_MENUS = ("VIEW3D_MT_object", "VIEW3D_MT_edit_mesh")


def attach() -> None:
    """Adds the operators' menu to the viewport menus (after the classes are registered)."""
    for name in _MENUS:
        getattr(bpy.types, name).append(_menu_entry)


def detach() -> None:
    """Mirrors attach (before the classes are unregistered)."""
    for name in reversed(_MENUS):
        getattr(bpy.types, name).remove(_menu_entry)


CLASSES = (
    MOEBIUS_MT_operators,
    MOEBIUS_UL_pin_groups,
    MOEBIUS_PT_deform,
    MOEBIUS_PT_advanced,
    MOEBIUS_PT_conformalize,
    MOEBIUS_PT_interpolate,
    MOEBIUS_PT_analysis,
)
