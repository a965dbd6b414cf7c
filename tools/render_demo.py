"""Renders shape keys of one mesh side by side into one PNG (the demo's before/after picture):

    blender -b SCENE.blend --python-exit-code 1 -P tools/render_demo.py -- \\
        --object NAME --key Basis --key KEY [--key ...] --out OUT.png \\
        [--width 480] [--height 270] [--samples 12]

Each key is shown alone (the object's shape key pinned to it) and rendered with Cycles on the
CPU (Workbench and EEVEE need a display), seen from above by an orthographic camera framing
every key; the panels are joined left to right, in the order given. The scene file is not saved.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import bpy
import numpy as np
from mathutils import Vector


def parse(argv):
    parser = argparse.ArgumentParser(prog="render_demo.py", description=__doc__.splitlines()[0])
    parser.add_argument("--object", required=True, help="mesh object name")
    parser.add_argument("--key", action="append", required=True, help="shape key (repeat)")
    parser.add_argument("--out", required=True, help="output .png")
    parser.add_argument("--width", type=int, default=480)
    parser.add_argument("--height", type=int, default=270)
    parser.add_argument("--samples", type=int, default=12)
    return parser.parse_args(argv)


def key_positions(obj, name: str) -> np.ndarray:
    blocks = obj.data.shape_keys.key_blocks
    if name not in blocks:
        raise SystemExit(f"render_demo.py: {obj.name} has no shape key {name!r}: {blocks.keys()}")
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float32)
    blocks[name].data.foreach_get("co", co)
    points = co.reshape(-1, 3)
    matrix = np.array(obj.matrix_world)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def set_up_scene(scene, obj, points: np.ndarray, args) -> None:
    for other in scene.objects:
        other.hide_render = other is not obj
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = args.samples
    scene.cycles.use_denoising = False
    scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    scene.render.image_settings.file_format = "PNG"
    scene.render.image_settings.color_mode = "RGBA"

    world = scene.world or bpy.data.worlds.new("DemoWorld")
    scene.world = world
    world.use_nodes = True
    background = world.node_tree.nodes.get("Background")
    background.inputs["Color"].default_value = (0.08, 0.09, 0.12, 1.0)
    background.inputs["Strength"].default_value = 1.0

    sun = bpy.data.objects.new("DemoSun", bpy.data.lights.new("DemoSun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (0.3, 0.2, 0.0)
    scene.collection.objects.link(sun)

    material = bpy.data.materials.new("DemoMaterial")
    material.use_nodes = True
    principled = material.node_tree.nodes.get("Principled BSDF")
    principled.inputs["Base Color"].default_value = (0.9, 0.45, 0.1, 1.0)
    obj.data.materials.clear()
    obj.data.materials.append(material)

    # Orthographic camera from above, framing every key with a margin.
    low, high = points.min(axis=0), points.max(axis=0)
    center, size = (low + high) / 2, high - low
    camera = bpy.data.objects.new("DemoCamera", bpy.data.cameras.new("DemoCamera"))
    camera.data.type = "ORTHO"
    aspect = args.width / args.height
    camera.data.ortho_scale = 1.15 * max(size[0], size[1] * aspect, 1e-3)
    camera.location = Vector((center[0], center[1], high[2] + max(size) + 1.0))
    camera.data.clip_end = 10 * (max(size) + 1.0) + 100
    scene.collection.objects.link(camera)
    scene.camera = camera


def render_panel(scene, obj, key: str, path: Path) -> np.ndarray:
    obj.show_only_shape_key = True
    obj.active_shape_key_index = obj.data.shape_keys.key_blocks.find(key)
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(path))
    pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    panel = pixels.reshape(image.size[1], image.size[0], 4)
    bpy.data.images.remove(image)
    return panel


def main() -> None:
    args = parse(sys.argv[sys.argv.index("--") + 1 :] if "--" in sys.argv else [])
    obj = bpy.data.objects.get(args.object)
    if obj is None or obj.type != "MESH" or obj.data.shape_keys is None:
        raise SystemExit(f"render_demo.py: no mesh object {args.object!r} with shape keys")
    scene = bpy.context.scene
    points = np.vstack([key_positions(obj, key) for key in args.key])
    set_up_scene(scene, obj, points, args)

    with tempfile.TemporaryDirectory() as scratch:
        panels = [
            render_panel(scene, obj, key, Path(scratch) / f"panel{i}.png")
            for i, key in enumerate(args.key)
        ]
    divider = np.ones((panels[0].shape[0], 2, 4), dtype=np.float32)
    row = [panels[0]]
    for panel in panels[1:]:
        row += [divider, panel]
    picture = np.concatenate(row, axis=1)

    out = Path(args.out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    image = bpy.data.images.new("DemoPicture", picture.shape[1], picture.shape[0], alpha=True)
    image.pixels.foreach_set(picture.reshape(-1))
    image.filepath_raw = str(out)
    image.file_format = "PNG"
    image.save()
    print(
        f"render_demo.py: wrote {out} ({picture.shape[1]}x{picture.shape[0]}: "
        + " | ".join(args.key)
        + ")"
    )


if __name__ == "__main__":
    main()
