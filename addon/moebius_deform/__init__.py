"""Möbius Deform: conformal mesh deformation with piecewise Möbius maps.

A legacy add-on (Blender 3.4+, `bl_info`) and an extension (Blender 4.2+,
blender_manifest.toml). The Blender modules are imported in `register`, so that the package and
its bpy-free `core` import without Blender (for unit tests and tools).
"""

bl_info = {
    "name": "Möbius Deform",
    "author": "Möbius Deform developers",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "View3D > Sidebar > Möbius",
    "description": "Deform meshes conformally with piecewise Möbius transformations",
    "category": "Mesh",
}


def _classes():
    from . import operators, props, ui

    return (*props.CLASSES, *operators.CLASSES, *ui.CLASSES)


def register():
    import bpy

    from . import props, ui

    for cls in _classes():
        bpy.utils.register_class(cls)
    props.attach()
    ui.attach()


def unregister():
    import bpy

    from . import props, ui

    ui.detach()
    props.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
