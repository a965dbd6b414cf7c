"""Bulk reads and writes of Blender data for the operators (foreach_get / foreach_set)."""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable, Iterator, Sequence

import bpy
import numpy as np

from . import core


def read_vectors(collection, attribute: str = "co") -> np.ndarray:
    """(len(collection), 3) float64 array of a 3-vector property of every item."""
    buffer = np.empty(len(collection) * 3, dtype=np.float32)
    collection.foreach_get(attribute, buffer)
    return buffer.reshape(-1, 3).astype(np.float64)


def write_vectors(collection, values: np.ndarray, attribute: str = "co") -> None:
    """Sets a 3-vector property of every item from an (n, 3) array."""
    collection.foreach_set(attribute, np.ascontiguousarray(values, dtype=np.float32).reshape(-1))


def read_ints(collection, attribute: str) -> np.ndarray:
    buffer = np.empty(len(collection), dtype=np.int32)
    collection.foreach_get(attribute, buffer)
    return buffer


def mesh_faces(mesh: bpy.types.Mesh):
    """The mesh's faces as a moebius.Polygons pair."""
    return core.polygons(
        read_ints(mesh.loops, "vertex_index"),
        read_ints(mesh.polygons, "loop_start"),
        read_ints(mesh.polygons, "loop_total"),
    )


def selected_vertices(mesh: bpy.types.Mesh) -> np.ndarray:
    """Indices of the selected vertices (object-mode data)."""
    selected = np.zeros(len(mesh.vertices), dtype=bool)
    mesh.vertices.foreach_get("select", selected)
    return np.flatnonzero(selected)


def group_memberships(obj: bpy.types.Object, names: Sequence[str]) -> dict:
    """Vertex indices and weights of the members of each named vertex group.

    Raises:
        core.AddonError: a named group does not exist on the object.
    """
    missing = [name for name in names if name not in obj.vertex_groups]
    if missing:
        raise core.AddonError(
            f"the pin group '{missing[0]}' is not a vertex group of '{obj.name}': "
            "remove it from the Pins list or add the vertex group"
        )
    wanted = {obj.vertex_groups[name].index: name for name in names}
    members: dict[str, tuple[list[int], list[float]]] = {name: ([], []) for name in names}
    for vertex in obj.data.vertices:
        for element in vertex.groups:
            name = wanted.get(element.group)
            if name is not None:
                members[name][0].append(vertex.index)
                members[name][1].append(element.weight)
    return members


def pins(obj: bpy.types.Object, required: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The pinned vertices of the object's pin groups and their weights (core.pin_set).

    Raises:
        core.AddonError: a pin group is no vertex group, or (required) nothing is pinned.
    """
    groups = obj.moebius.pin_groups
    if not required and len(groups) == 0:
        return core.pin_set({}, required=False)
    memberships = group_memberships(obj, [group.name for group in groups])
    weights = {group.name: group.pin_weight for group in groups}
    pinned, pin_weights = core.pin_set(memberships, weights, required=required)
    # No face moves a loose vertex, so pinning one asks nothing of the solve.
    on_faces = ~loose_vertices(obj.data)[pinned]
    if required and not on_faces.any():
        raise core.AddonError(
            "the pin groups hold only loose vertices (no face uses them): pin vertices of faces"
        )
    return pinned[on_faces], pin_weights[on_faces]


def all_shapes(mesh: bpy.types.Mesh) -> np.ndarray:
    """The mesh's vertices and every shape key's, stacked (n by 3): all the shapes a solve
    reads or writes."""
    shapes = [read_vectors(mesh.vertices)]
    if mesh.shape_keys is not None:
        shapes += [read_vectors(block.data) for block in mesh.shape_keys.key_blocks]
    return np.vstack(shapes)


def loose_vertices(mesh: bpy.types.Mesh) -> np.ndarray:
    """#V booleans: True for a vertex that no face uses."""
    corners = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    loose = np.ones(len(mesh.vertices), dtype=bool)
    loose[corners] = False
    return loose


@dataclasses.dataclass
class Shapes:
    """The rest shape and the target shape of a solve, and where the result goes."""

    rest: np.ndarray
    target: np.ndarray
    label: str
    write: Callable[[np.ndarray], None]
    loose: np.ndarray  # #V booleans: no face uses the vertex
    key_index: int | None = None  # the target shape key's index (None: the mesh itself)

    def result(self, vertices: np.ndarray) -> np.ndarray:
        """A solve's vertices with the target's loose vertices, which no face moves, kept."""
        return keep_loose(vertices, self.target, self.loose)


def keep_loose(vertices: np.ndarray, shape: np.ndarray, loose: np.ndarray) -> np.ndarray:
    """A solve's vertices (#V by 3) with the loose ones (#V booleans) where `shape` has them."""
    if not loose.any():
        return vertices
    kept = np.array(vertices, dtype=np.float64)
    kept[loose] = shape[loose]
    return kept


def resolve_shapes(obj: bpy.types.Object) -> Shapes:
    """Rest = the Basis key and target = the target key; without shape keys, rest = the stored
    rest attribute and target = the mesh itself.

    Raises:
        core.AddonError: no rest shape or no usable target key.
    """
    mesh = obj.data
    key = mesh.shape_keys
    if key is None or not key.key_blocks:
        rest = mesh.attributes.get(core.REST_ATTRIBUTE)
        if rest is None:
            raise core.AddonError(
                "no rest shape: add a target shape key (Add Target) or store the rest shape "
                "(Store Rest) before moving the pins"
            )
        if rest.domain != "POINT" or rest.data_type != "FLOAT_VECTOR":
            raise core.AddonError(
                f"the attribute '{core.REST_ATTRIBUTE}' must be a point vector attribute; "
                "remove it and store the rest shape again"
            )
        return Shapes(
            rest=read_vectors(rest.data, "vector"),
            target=read_vectors(mesh.vertices),
            label="the mesh",
            write=lambda values: write_vectors(mesh.vertices, values),
            loose=loose_vertices(mesh),
        )
    basis = key.reference_key
    name = obj.moebius.target_key or (obj.active_shape_key.name if obj.active_shape_key else "")
    target = key.key_blocks.get(name)
    if target is None:
        raise core.AddonError(f"the target shape key '{name}' does not exist on '{obj.name}'")
    if target == basis:
        raise core.AddonError(
            f"the target shape key is the Basis '{basis.name}', the rest shape: add a target key "
            "(Add Target) and move the pins there"
        )
    return Shapes(
        rest=read_vectors(basis.data),
        target=read_vectors(target.data),
        label=f"shape key '{target.name}'",
        write=lambda values: write_vectors(target.data, values),
        loose=loose_vertices(mesh),
        key_index=key.key_blocks.find(target.name),
    )


def replace_attribute(mesh: bpy.types.Mesh, name: str, data_type: str, domain: str):
    """The attribute `name` with this type and domain, made anew if it differs."""
    existing = mesh.attributes.get(name)
    if existing is not None:
        if existing.data_type == data_type and existing.domain == domain:
            return existing
        mesh.attributes.remove(existing)
    return mesh.attributes.new(name, data_type, domain)


def fcurves(id_data: bpy.types.ID):
    """The F-curves animating an ID (None without animation), in Blender 3.4 to 5.x."""
    animation = id_data.animation_data
    if animation is None or animation.action is None:
        return None
    try:
        from bpy_extras.anim_utils import action_get_channelbag_for_slot
    except ImportError:
        return animation.action.fcurves
    channelbag = action_get_channelbag_for_slot(animation.action, animation.action_slot)
    return None if channelbag is None else channelbag.fcurves


def key_value_path(key_block: bpy.types.ShapeKey) -> str:
    return f'key_blocks["{bpy.utils.escape_identifier(key_block.name)}"].value'


@contextlib.contextmanager
def object_mode(obj: bpy.types.Object) -> Iterator[None]:
    """Object Mode for the duration (edit-mode changes flushed), then the mode it was in."""
    mode = obj.mode
    if mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    try:
        yield
    finally:
        if mode != "OBJECT":
            bpy.ops.object.mode_set(mode=mode)


@contextlib.contextmanager
def progress(window_manager, total: int) -> Iterator[Callable[[dict], None]]:
    """The window manager's progress indicator, fed by a moebius progress callback."""
    window_manager.progress_begin(0, total)
    try:
        yield lambda info: window_manager.progress_update(min(int(info["iteration"]), total))
    finally:
        window_manager.progress_end()
