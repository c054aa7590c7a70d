"""Meshes to and from the core for Enhance Selected: the object's own mesh (not its modifiers'
result) written as a world-space OBJ (positions and triangles only, in vertex order), and the
enhanced OBJ written back onto the object in place or onto a copy."""

import bpy
import numpy as np


def world_triangles(obj):
    """(vertices (n,3) world space, triangles (m,3)) of the object's own mesh."""
    mesh = obj.data
    vertices = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", vertices)
    mesh.calc_loop_triangles()
    triangles = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", triangles)
    matrix = np.array(obj.matrix_world)
    world = vertices.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]
    return world, triangles.reshape(-1, 3)


def write_obj(path, vertices, faces):
    with open(path, "w") as stream:
        stream.write("# MeshFormer for Blender: mesh to enhance (world space, Z up)\n")
        np.savetxt(stream, vertices, fmt="v %.9g %.9g %.9g")
        np.savetxt(stream, faces + 1, fmt="f %d %d %d")


def read_obj(path):
    """(vertices (n,3), faces (m,3)) of an OBJ's `v` and `f` lines (polygons fanned into
    triangles; texture and normal indices ignored)."""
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
    return np.array(vertices, dtype=np.float64).reshape(-1, 3), \
        np.array(faces, dtype=np.int64).reshape(-1, 3)


def _to_local(obj, world_vertices):
    inverse = np.linalg.inv(np.array(obj.matrix_world))
    return world_vertices @ inverse[:3, :3].T + inverse[:3, 3]


def _mesh_from_arrays(name, vertices, faces, materials):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices.tolist(), [], faces.tolist())
    for material in materials:
        mesh.materials.append(material)
    mesh.update()
    return mesh


def apply_enhanced(obj, world_vertices, faces, in_place=True):
    """Put the enhanced geometry on `obj` (in place) or on a new object beside it named
    `<name>_enhanced`; returns the object that carries it. When the topology is unchanged the
    mesh keeps its UVs, materials and attributes and only its vertices move; after a subdivision
    the object gets a new mesh with the same materials."""
    local = _to_local(obj, world_vertices)
    same_topology = len(local) == len(obj.data.vertices)
    target = obj
    if not in_place:
        target = obj.copy()
        target.name = f"{obj.name}_enhanced"
        for collection in obj.users_collection:
            collection.objects.link(target)
        if same_topology:
            target.data = obj.data.copy()
            target.data.name = target.name
    if same_topology:
        target.data.vertices.foreach_set("co", local.ravel())
        target.data.update()
    else:
        old = target.data
        target.data = _mesh_from_arrays(f"{obj.name}_enhanced" if not in_place else old.name,
                                        local, faces, list(old.materials))
        if old.users == 0:
            bpy.data.meshes.remove(old)
    return target
