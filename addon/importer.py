"""Bringing the core's result into the scene as an object an artist can use at once.

The core's `mesh.glb` (one mesh, one triangle primitive: POSITION, NORMAL, TEXCOORD_0, uint32
indices; export.py in the core) is read here directly rather than through Blender's glTF
importer, which is an operator: it switches the user to Object Mode, replaces the selection,
links into whatever scene is active, and keeps the vertices split along UV seams. Here:
- seams are welded: vertices that share a position become one (Blender keeps UVs per face corner,
  so a seam needs no split vertices), so a one-piece object comes back as one connected mesh;
- the object's origin is the source's bounding-box centre (the result's own when there is no
  source) and the mesh stays where it was in the world;
- the object goes into the `MeshFormer` collection of the scene the job started in, whatever scene
  is active now; in Object Mode it becomes the active, selected object (added to the
  selection), in any other mode the user's mode, selection and active object stay as they were.
The material is a Principled BSDF on the core's albedo.png (sRGB) and normal.png (Non-Color,
tangent space)."""

import json
import os
import struct

import bpy
import numpy as np
from mathutils import Matrix

from .runner import JobError

COLLECTION_NAME = "MeshFormer"
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942
_COMPONENTS = {5126: np.float32, 5125: np.uint32, 5123: np.uint16, 5121: np.uint8}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
# Blender (Z up) coordinates of a glTF (Y up) vector: (x, y, z) -> (x, -z, y).
GLTF_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def read_glb(path):
    """(positions (n, 3) float64 in Blender's world frame, triangles (m, 3) int64, uv (n, 2)
    float64 with v up, or None) of the single triangle primitive of the GLB at `path`."""
    with open(path, "rb") as stream:
        data = stream.read()
    not_ours = JobError(f"{path} is not a mesh written by the MeshFormer core",
                        "run 'meshformer reconstruct' again")
    if len(data) < 20 or struct.unpack_from("<I", data, 0)[0] != _GLB_MAGIC:
        raise not_ours
    json_length, json_type = struct.unpack_from("<II", data, 12)
    gltf = json.loads(data[20:20 + json_length])
    binary_start = 20 + json_length
    binary_length, _ = struct.unpack_from("<II", data, binary_start)
    binary = data[binary_start + 8:binary_start + 8 + binary_length]
    meshes = gltf.get("meshes", [])
    if json_type != _CHUNK_JSON or len(meshes) != 1 or len(meshes[0]["primitives"]) != 1:
        raise not_ours
    primitive = meshes[0]["primitives"][0]
    if primitive.get("mode", 4) != 4 or "indices" not in primitive:
        raise not_ours

    def accessor(index):
        spec = gltf["accessors"][index]
        view = gltf["bufferViews"][spec["bufferView"]]
        dtype, width = np.dtype(_COMPONENTS[spec["componentType"]]), _WIDTHS[spec["type"]]
        if view.get("byteStride", dtype.itemsize * width) != dtype.itemsize * width:
            raise not_ours
        offset = view.get("byteOffset", 0) + spec.get("byteOffset", 0)
        return np.frombuffer(binary, dtype, spec["count"] * width, offset).reshape(-1, width)

    attributes = primitive["attributes"]
    positions = accessor(attributes["POSITION"]).astype(np.float64) @ GLTF_TO_WORLD.T
    triangles = accessor(primitive["indices"]).astype(np.int64).reshape(-1, 3)
    uv = None
    if "TEXCOORD_0" in attributes:
        uv = accessor(attributes["TEXCOORD_0"]).astype(np.float64)
        uv[:, 1] = 1.0 - uv[:, 1]
    return positions, triangles, uv


def weld(positions, triangles):
    """(unique positions (k, 3), triangles (t, 3) into them, kept (t,) bool): vertices at the same
    position joined into one; triangles that the join collapses (two corners on one vertex) are
    dropped (`kept` says which of the input triangles remain)."""
    unique, inverse = np.unique(positions, axis=0, return_inverse=True)
    welded = inverse.reshape(-1)[triangles]
    kept = (welded[:, 0] != welded[:, 1]) & (welded[:, 1] != welded[:, 2]) \
        & (welded[:, 2] != welded[:, 0])
    return unique, welded[kept], kept


def mesh_from_glb(path, name, centre=None):
    """A new mesh datablock `name` from the core's GLB, seams welded, with its UVs per corner and
    smooth shading, its vertices relative to `centre` (3,) world (None: the bounding-box centre
    of the mesh). Returns (mesh, centre used)."""
    positions, triangles, uv = read_glb(path)
    if len(triangles) == 0:
        raise JobError(f"{path} has no faces", "run 'meshformer reconstruct' again")
    vertices, faces, kept = weld(positions, triangles)
    if centre is None:
        centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    centre = np.asarray(centre, dtype=np.float64)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices - centre, [], faces)
    if uv is not None:
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[triangles[kept]].reshape(-1).astype(np.float32))
    mesh.polygons.foreach_set("use_smooth", np.ones(len(faces), dtype=bool))
    mesh.update()
    return mesh, centre


def is_result_collection(name):
    """Whether a collection called `name` is a scene's `MeshFormer` collection (or a copy that
    Blender renamed `MeshFormer.001`, ...)."""
    suffix = name[len(COLLECTION_NAME) + 1:]
    return name == COLLECTION_NAME or (name.startswith(COLLECTION_NAME + ".") and suffix.isdigit())


def result_collection(scene):
    """The scene's own `MeshFormer` collection (a child of its master collection named
    MeshFormer, or MeshFormer.001 and so on when another scene holds the first), made when
    missing, so that results never show up in a scene other than their job's."""
    for child in scene.collection.children:
        if is_result_collection(child.name):
            return child
    collection = bpy.data.collections.new(COLLECTION_NAME)
    scene.collection.children.link(collection)
    return collection


def _load_image(path, name, colourspace, pack):
    image = bpy.data.images.load(path, check_existing=False)
    image.name = name
    image.colorspace_settings.name = colourspace
    if pack:
        image.pack()
    return image


def textured_material(name, albedo_path, normal_path, uv_map, pack):
    """Material `name`: a Principled BSDF with the albedo (sRGB) on Base Color and the tangent-space normal map
    (Non-Color, through a Normal Map node on `uv_map`) on Normal."""
    material = bpy.data.materials.new(name)
    if material.node_tree is None:
        material.use_nodes = True
    tree = material.node_tree
    tree.nodes.clear()
    output = tree.nodes.new("ShaderNodeOutputMaterial")
    output.location = (400, 0)
    shader = tree.nodes.new("ShaderNodeBsdfPrincipled")
    tree.links.new(shader.outputs["BSDF"], output.inputs["Surface"])
    albedo = tree.nodes.new("ShaderNodeTexImage")
    albedo.image = _load_image(albedo_path, f"{name}_albedo", 'sRGB', pack)
    albedo.location = (-500, 200)
    tree.links.new(albedo.outputs["Color"], shader.inputs["Base Color"])
    normal = tree.nodes.new("ShaderNodeTexImage")
    normal.image = _load_image(normal_path, f"{name}_normal", 'Non-Color', pack)
    normal.location = (-500, -200)
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    normal_map.space = 'TANGENT'
    normal_map.uv_map = uv_map
    normal_map.location = (-200, -200)
    tree.links.new(normal.outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], shader.inputs["Normal"])
    return material


def import_result(out_dir, name, pack_images=True, scene_name=None, centre=None):
    """Import `out_dir/mesh.glb` as one mesh object `name` in collection `MeshFormer` of scene
    `scene_name` (None: the active scene), its origin at `centre` (3,) world (None: the result's
    bounding-box centre), with the material of `textured_material` on `out_dir`'s albedo.png and
    normal.png. See the module's note for what happens to the selection and the mode."""
    paths = {key: os.path.join(out_dir, file) for key, file in
             (("glb", "mesh.glb"), ("albedo", "albedo.png"), ("normal", "normal.png"))}
    for path in paths.values():
        if not os.path.isfile(path):
            raise JobError(f"The core's result is incomplete: {path} is missing",
                           "run 'meshformer reconstruct' on the views by hand to see why")
    scene = bpy.data.scenes.get(scene_name) if scene_name else bpy.context.scene
    if scene is None:
        raise JobError(f"The scene {scene_name!r} the job started in is gone",
                       "run it again in the scene that should hold the result")
    mesh, centre = mesh_from_glb(paths["glb"], name, centre)
    result = bpy.data.objects.new(name, mesh)
    result.matrix_world = Matrix.Translation(tuple(centre))
    uv_layer = mesh.uv_layers.active
    mesh.materials.append(textured_material(
        name, paths["albedo"], paths["normal"], uv_layer.name if uv_layer else "", pack_images))
    result_collection(scene).objects.link(result)
    context = bpy.context
    if context.scene == scene and context.mode == 'OBJECT':
        result.select_set(True)
        context.view_layer.objects.active = result
    return result

