"""Bringing the core's result into the scene: the GLB through Blender's glTF importer (which
converts glTF's Y up back to Blender's Z up, so the mesh lands in the world frame of the views),
then the add-on's own material on the core's albedo and normal maps, in collection `MeshFormer`."""

import os

import bpy

from .runner import JobError

COLLECTION_NAME = "MeshFormer"


def result_collection(scene):
    """The `MeshFormer` collection, made and linked to `scene` when missing."""
    collection = bpy.data.collections.get(COLLECTION_NAME)
    if collection is None:
        collection = bpy.data.collections.new(COLLECTION_NAME)
    if collection.name not in scene.collection.children:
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


def import_result(out_dir, name, pack_images=True, context=None):
    """Import `out_dir/mesh.glb` as one mesh object `name` in collection `MeshFormer`, with the
    material of `textured_material` on `out_dir`'s albedo.png and normal.png."""
    context = context or bpy.context
    paths = {key: os.path.join(out_dir, file) for key, file in
             (("glb", "mesh.glb"), ("albedo", "albedo.png"), ("normal", "normal.png"))}
    for path in paths.values():
        if not os.path.isfile(path):
            raise JobError(f"The core's result is incomplete: {path} is missing",
                           "run 'meshformer reconstruct' on the views by hand to see why")
    before = {kind: set(getattr(bpy.data, kind)) for kind in ("objects", "materials", "images")}
    bpy.ops.import_scene.gltf(filepath=paths["glb"])
    created = {kind: [item for item in getattr(bpy.data, kind) if item not in before[kind]]
               for kind in before}
    meshes = [obj for obj in created["objects"] if obj.type == 'MESH']
    if len(meshes) != 1:
        for obj in created["objects"]:
            bpy.data.objects.remove(obj)
        raise JobError(f"Expected one mesh in {paths['glb']}, found {len(meshes)}",
                       "the file was not written by the MeshFormer core")
    result = meshes[0]
    world = result.matrix_world.copy()
    result.parent = None
    result.matrix_world = world
    for obj in created["objects"]:
        if obj is not result:
            bpy.data.objects.remove(obj)
    result.data.materials.clear()
    for material in created["materials"]:
        bpy.data.materials.remove(material)
    for image in created["images"]:
        bpy.data.images.remove(image)

    result.name = name
    result.data.name = name
    uv_layer = result.data.uv_layers.active
    result.data.materials.append(textured_material(
        name, paths["albedo"], paths["normal"], uv_layer.name if uv_layer else "",
        pack_images))
    collection = result_collection(context.scene)
    for owner in list(result.users_collection):
        owner.objects.unlink(result)
    collection.objects.link(result)
    for obj in context.view_layer.objects.selected:
        obj.select_set(False)
    result.select_set(True)
    context.view_layer.objects.active = result
    return result
