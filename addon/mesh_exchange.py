"""Meshes to and from the core for Enhance Selected.

`prepare` picks the geometry to enhance and makes a temporary mesh of it for the views:
- modifiers "BASE": the object's own mesh, its modifiers left out of the views too (so that the
  views show the surface that is solved); with shape keys, the active key's shape alone (the
  basis when none is active);
- modifiers "EVALUATED": the modifiers' result (and the shape-key mix), which goes into a new
  object `<name>_enhanced`.
Only the vertices that faces use go to the core, as a world-space OBJ of triangles (their
winding reversed under a mirroring transform, so that the core sees outward normals); loose
vertices and edges stay out of the solve and untouched.

`write_back` compares the topology that came back with what was sent (the triangles themselves,
not their counts): when it is the same, only vertex positions are written (into the shape key
when there is one, and into the keys relative to it, as editing it in Edit Mode would), so UVs,
vertex groups, attributes, material indices, loose geometry and shape keys all survive; after a
subdivision the object gets a new mesh with the same materials. OBJ is Y up both ways, as the
core reads and writes it (shared/axes.py).
"""

from dataclasses import dataclass

import bpy
import numpy as np

from ..meshformer_core.shared.axes import WORLD_TO_Y_UP

_WORLD_TO_OBJ = np.array(WORLD_TO_Y_UP)  # file = _WORLD_TO_OBJ @ world
from .runner import JobError

MODIFIER_CHOICES = ("BASE", "EVALUATED")


@dataclass
class EnhanceInput:
    """What `prepare` made: the temporary mesh `mesh_name` (the geometry to enhance, in the
    object's local frame), the object's `matrix_world` (4x4 nested lists) and material names,
    `vertex_ids` (k,) of the vertices sent, `triangles` (t, 3) into them as sent (world winding),
    `shape_key` written back (None: the mesh's vertices), `evaluated` (the result goes to a new
    object carrying `mesh_name`)."""
    object_name: str
    mesh_name: str
    matrix_world: list
    materials: list
    vertex_ids: np.ndarray
    triangles: np.ndarray
    shape_key: str
    evaluated: bool


def _positions(items):
    co = np.empty(len(items) * 3)
    items.foreach_get("co", co)
    return co.reshape(-1, 3)


def target_shape_key(obj):
    """The shape key Enhance reads and writes on `obj` (the active one, else the basis), or
    None when the mesh has none."""
    keys = obj.data.shape_keys
    if keys is None or not keys.key_blocks:
        return None
    return obj.active_shape_key or keys.reference_key


def prepare(obj, modifiers="BASE", depsgraph=None):
    """The temporary mesh and the triangles to enhance for mesh object `obj` (see the module)."""
    if modifiers not in MODIFIER_CHOICES:
        raise JobError(f"Unknown modifier choice {modifiers!r}",
                       f"use one of {', '.join(MODIFIER_CHOICES)}")
    key = target_shape_key(obj) if modifiers == "BASE" else None
    if modifiers == "EVALUATED":
        depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
        mesh = bpy.data.meshes.new_from_object(obj.evaluated_get(depsgraph),
                                               preserve_all_data_layers=True,
                                               depsgraph=depsgraph)
    else:
        mesh = obj.data.copy()
        if mesh.shape_keys is not None:
            holder = bpy.data.objects.new("MeshFormer key holder", mesh)
            holder.shape_key_clear()
            bpy.data.objects.remove(holder)
        if key is not None:
            mesh.vertices.foreach_set("co", _positions(key.data).ravel())
    mesh.name = f"MeshFormer enhance {obj.name}"
    mesh.calc_loop_triangles()
    triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    triangles = triangles.reshape(-1, 3)
    vertex_ids, compact = np.unique(triangles, return_inverse=True)
    compact = compact.reshape(-1, 3)
    if np.linalg.det(np.array(obj.matrix_world)[:3, :3]) < 0:
        compact = compact[:, ::-1]
    return EnhanceInput(obj.name, mesh.name, [list(row) for row in obj.matrix_world],
                        [slot.material.name if slot.material else None
                         for slot in obj.material_slots],
                        vertex_ids, compact, key.name if key is not None else None,
                        modifiers == "EVALUATED")


def world_vertices(enhance_input):
    """(k, 3) world positions of the vertices sent to the core."""
    mesh = bpy.data.meshes[enhance_input.mesh_name]
    local = _positions(mesh.vertices)[enhance_input.vertex_ids]
    matrix = np.array(enhance_input.matrix_world)
    return local @ matrix[:3, :3].T + matrix[:3, 3]


def world_triangles(obj):
    """(vertices (n,3) world space, triangles (m,3)) of the object's own mesh."""
    mesh = obj.data
    vertices = _positions(mesh.vertices)
    mesh.calc_loop_triangles()
    triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    matrix = np.array(obj.matrix_world)
    world = vertices @ matrix[:3, :3].T + matrix[:3, 3]
    return world, triangles.reshape(-1, 3)


def write_obj(path, vertices, faces):
    """Write world-space vertices (n, 3) and triangles (m, 3) as an OBJ, Y up."""
    with open(path, "w") as stream:
        stream.write("# MeshFormer for Blender: mesh to enhance (world space, Y up)\n")
        np.savetxt(stream, vertices @ _WORLD_TO_OBJ.T, fmt="v %.9g %.9g %.9g")
        np.savetxt(stream, faces + 1, fmt="f %d %d %d")


def read_obj(path):
    """(world vertices (n,3), faces (m,3)) of a Y-up OBJ's `v` and `f` lines (polygons fanned
    into triangles; texture and normal indices ignored)."""
    vertices, faces = [], []
    with open(path) as stream:
        for line in stream:
            parts = line.split()
            if not parts:
                continue
            if parts[0] == "v":
                vertices.append([float(value) for value in parts[1:4]])
            elif parts[0] == "f":
                corners = [int(corner.split("/")[0]) for corner in parts[1:]]
                corners = [c - 1 if c > 0 else len(vertices) + c for c in corners]
                faces.extend([corners[0], corners[i], corners[i + 1]]
                             for i in range(1, len(corners) - 1))
    return np.array(vertices, dtype=np.float64).reshape(-1, 3) @ _WORLD_TO_OBJ, \
        np.array(faces, dtype=np.int64).reshape(-1, 3)


def _to_local(matrix_world, world_vertices):
    inverse = np.linalg.inv(np.array(matrix_world))
    return world_vertices @ inverse[:3, :3].T + inverse[:3, 3]


def _write_positions(mesh, key_name, vertex_ids, local):
    """Move `mesh`'s vertices `vertex_ids` to `local` (k, 3): in shape key `key_name` (and, by
    the same offsets, in the keys relative to it) or, without a key, in the mesh itself."""
    if key_name is None:
        co = _positions(mesh.vertices)
        co[vertex_ids] = local
        mesh.vertices.foreach_set("co", co.ravel())
        mesh.update()
        return
    blocks = mesh.shape_keys.key_blocks
    target = blocks[key_name]
    co = _positions(target.data)
    offset = np.zeros_like(co)
    offset[vertex_ids] = local - co[vertex_ids]
    target.data.foreach_set("co", (co + offset).ravel())
    for block in blocks:
        if block != target and block.relative_key == target:
            block.data.foreach_set("co", (_positions(block.data) + offset).ravel())
    if target == mesh.shape_keys.reference_key:
        mesh.vertices.foreach_set("co", (_positions(mesh.vertices) + offset).ravel())
    mesh.update()


def _new_object_beside(obj, name, mesh):
    target = bpy.data.objects.new(name, mesh)
    target.matrix_world = obj.matrix_world.copy()
    for collection in obj.users_collection:
        collection.objects.link(target)
    return target


def write_back(enhance_input, world_vertices, faces, in_place=True):
    """Put the enhanced geometry (world (n, 3), triangles (m, 3) as the core returned them)
    where it belongs (see the module); returns the object that carries it. The temporary mesh
    is used up (or removed)."""
    obj = bpy.data.objects.get(enhance_input.object_name)
    temporary = bpy.data.meshes.get(enhance_input.mesh_name)
    if obj is None or temporary is None:
        raise JobError(f"{enhance_input.object_name} was removed during the run (by Undo?)",
                       "run Enhance Selected again")
    local = _to_local(enhance_input.matrix_world, world_vertices)
    same = len(local) == len(enhance_input.vertex_ids) and \
        np.array_equal(faces, enhance_input.triangles)
    name = f"{obj.name}_enhanced"
    if enhance_input.evaluated:
        target = _new_object_beside(obj, name, temporary)
        temporary.name = name
        if same:
            _write_positions(temporary, None, enhance_input.vertex_ids, local)
            return target
    else:
        bpy.data.meshes.remove(temporary)
        target = obj
        if not in_place:
            target = _new_object_beside(obj, name, obj.data)
            if same:
                target.data = obj.data.copy()
                target.data.name = name
        if same:
            _write_positions(target.data, enhance_input.shape_key, enhance_input.vertex_ids,
                             local)
            return target
    if np.linalg.det(np.array(enhance_input.matrix_world)[:3, :3]) < 0:
        faces = faces[:, ::-1]
    old = target.data
    mesh = bpy.data.meshes.new(name if target is not obj else old.name)
    mesh.from_pydata(local, [], faces)
    for material in old.materials:
        mesh.materials.append(material)
    mesh.update()
    target.data = mesh
    if old.users == 0:
        bpy.data.meshes.remove(old)
    return target
