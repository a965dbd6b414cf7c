"""Per-object settings, saved in the .blend: `object.moebius`."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from . import core

_MODE_ITEMS = (
    ("AMAP", "As-Möbius-As-Possible", "Smoothest piecewise Möbius deformation"),
    ("MC", "Metric Conformal", "Exactly preserve length cross-ratios (edge ratios)"),
    (
        "IAP",
        "Intersection-Angle Preserving",
        "Exactly preserve circumcircle intersection angles (planar meshes)",
    ),
)


class MOEBIUS_PG_pin_group(bpy.types.PropertyGroup):
    """A vertex group whose vertices are pinned; the item's `name` is the group's name.

    Hard (the default) pins reach their targets exactly; a soft group pulls its vertices
    towards them with `weight` (see `pin_weight`).
    """

    hard: BoolProperty(
        name="Hard",
        description="Pinned vertices reach their targets exactly (off: a soft pull by the weight)",
        default=True,
    )
    weight: FloatProperty(
        name="Weight",
        description=(
            "Strength of the soft pull towards the targets, per share of the mesh area (the "
            "same on any mesh size); larger pulls closer"
        ),
        min=1e-6,
        soft_min=0.01,
        soft_max=1000.0,
        default=1.0,
        precision=3,
    )

    @property
    def pin_weight(self) -> float:
        """The weight passed to the library: core.HARD (infinity) or the soft weight."""
        return core.HARD if self.hard else self.weight


class MOEBIUS_PG_settings(bpy.types.PropertyGroup):
    pin_groups: CollectionProperty(type=MOEBIUS_PG_pin_group)
    active_pin_group: IntProperty(name="Active Pin Group")
    target_key: StringProperty(
        name="Target",
        description=(
            "Shape key the pins are moved in and the solved shape is written to "
            "(empty: the active shape key)"
        ),
    )
    mode: EnumProperty(name="Mode", items=_MODE_ITEMS, default="AMAP")
    dimension: EnumProperty(
        name="Shape",
        items=(
            ("AUTO", "Auto", "Planar meshes in the plane, everything else as a surface"),
            ("PLANAR", "Planar", "Solve in the plane of the mesh"),
            ("SURFACE", "Surface", "Solve in space"),
        ),
        default="AUTO",
    )
    inversion: EnumProperty(
        name="Inversion",
        description="Control against local inversions (flipped or turned-over faces)",
        items=(
            ("DEFAULT", "Default", "The library's weight: 0.1 planar, 0.5 surface"),
            ("CUSTOM", "Custom", "Choose the weight against local inversions"),
        ),
        default="DEFAULT",
    )
    alpha_inv: FloatProperty(
        name="Inversion Weight",
        description="Weight of the inversion-control term (0: pure Möbius freedom)",
        min=0.0,
        soft_max=10.0,
        default=0.1,
    )
    max_iters: IntProperty(
        name="Iteration Limit",
        description="Most solver iterations",
        min=1,
        soft_max=2000,
        default=200,
    )
    tolerance_exponent: IntProperty(
        name="Tolerance (10^)",
        description="Relative constraint tolerance, as a power of ten",
        min=-15,
        max=-1,
        default=-10,
    )
    drag_preview: EnumProperty(
        name="Drag Preview",
        description="What Drag Pins' updates of a 3D polygon mesh solve",
        items=(
            ("AUTO", "Auto", "Relaxed where 8000 or more polygons (4+ corners) move, else Full"),
            (
                "FULL",
                "Full",
                "Every polygon stays one Möbius map while dragging (slow on big meshes)",
            ),
            (
                "RELAXED",
                "Relaxed",
                "Leave the polygons' constraints to the confirm: updates about as fast as on the "
                "triangulated mesh",
            ),
        ),
        default="AUTO",
    )
    drag_solve_ahead: BoolProperty(
        name="Solve Ahead",
        description=(
            "Drag Pins in MC or IAP: solve the exact stage while the mouse rests, so the confirm "
            "has little left to do (on big meshes a move then waits for one exact iteration)"
        ),
        default=True,
    )
    region: EnumProperty(
        name="Region",
        items=(
            ("ALL", "Whole Mesh", "Deform every vertex"),
            ("RINGS", "Rings Around Pins", "Deform only the vertices a few face rings from a pin"),
        ),
        default="ALL",
    )
    rings: IntProperty(name="Rings", description="Face rings around the pins", min=1, default=3)
    interp_from: StringProperty(name="From", description="Shape key at t = 0")
    interp_to: StringProperty(name="To", description="Shape key at t = 1")
    interp_steps: IntProperty(
        name="Steps",
        description="In-between intervals (steps + 1 shape keys)",
        min=1,
        max=core.MAX_STEPS,
        default=8,
    )
    interp_t0: FloatProperty(
        name="t Start",
        description="t of the first in-between (may be < 0)",
        default=0.0,
        soft_min=-1.0,
        soft_max=2.0,
    )
    interp_t1: FloatProperty(
        name="t End",
        description="t of the last in-between (may be > 1)",
        default=1.0,
        soft_min=-1.0,
        soft_max=2.0,
    )
    interp_exact_mc: BoolProperty(
        name="Exact MC", description="Exactly metric-conformal interpolation", default=False
    )
    interp_frame_start: IntProperty(name="Start Frame", default=1)
    interp_frame_end: IntProperty(name="End Frame", default=49)
    conformal_key: StringProperty(
        name="Shape",
        description=(
            "Shape key to conformalize, e.g. a sculpted or posed one (empty: the active shape "
            "key); the result goes into a new shape key"
        ),
    )
    conformal_mode: EnumProperty(
        name="Mode",
        description="What the conformalized shape keeps exactly",
        items=_MODE_ITEMS,
        default="AMAP",
    )
    conformal_weight: FloatProperty(
        name="Weight",
        description=(
            "Pull of every vertex towards the shape key: larger stays closer to it, smaller "
            "comes out smoother"
        ),
        min=1e-6,
        soft_min=0.01,
        soft_max=1000.0,
        default=1.0,
        precision=3,
    )
    conformal_use_pins: BoolProperty(
        name="Use Pins",
        description=(
            "Hold the pin groups' vertices where the shape key has them, hard or with their "
            "soft weight"
        ),
        default=True,
    )
    analysis_measure: EnumProperty(
        name="Show",
        items=(
            ("QUASICONFORMAL", "Quasiconformal", "Per face: singular-value ratio minus 1"),
            ("MC", "MC Error", "Per vertex: largest length cross-ratio change of its edges"),
            ("IAP", "IAP Error", "Per vertex: largest intersection-angle change of its edges"),
        ),
        default="QUASICONFORMAL",
    )
    analysis_scale: FloatProperty(
        name="Full Scale",
        description="Error shown in full red",
        min=1e-9,
        soft_max=1.0,
        default=0.1,
        precision=4,
    )

    @property
    def tolerance(self) -> float:
        return 10.0**self.tolerance_exponent


CLASSES = (MOEBIUS_PG_pin_group, MOEBIUS_PG_settings)


def attach() -> None:
    bpy.types.Object.moebius = PointerProperty(type=MOEBIUS_PG_settings)


def detach() -> None:
    del bpy.types.Object.moebius
