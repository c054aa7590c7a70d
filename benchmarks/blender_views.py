"""Render the benchmark view set of one mesh with Blender (the `bpy` module), the way the add-on
renders a user's selection: `.venv/bin/python benchmarks/blender_views.py GT.npz OUT_DIR
[--orthographic]`.

GT.npz (written by benchmarks/reconstruct.py) holds the normalised mesh exactly as it is scored:
vertices (n, 3) in Blender's Z-up world, faces, and either uv + albedo (a texture) or
vertex_colors (sRGB). The object is built from those arrays (no importer axis conventions in the
way) with a Principled BSDF fed by an Image Texture or a Color Attribute, and rendered by
the add-on's `render_views` at 320x320 (unlit base colour, world normals, alpha).

With --orthographic, the views of an orthographic generator instead (issue 14): six Blender
cameras of type 'ORTHO', ortho_scale layout.ORTHO_SCALE, elevation 0, azimuths ORTHO_AZIMUTHS_DEG,
camera-space normals (Cycles' Vector Transform to camera space, whose +Z looks away from the
viewer: Z flipped into Blender's camera frame), rendered by Cycles as emission passes of the
object's base colour and normal (unlit, no compositor).
"""

import argparse
import importlib
import json
import os
import sys

import bpy
import numpy as np
from mathutils import Matrix

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
sys.path.insert(0, ROOT)

from batch import checkout_batch  # noqa: E402  (scripts/batch.py: the checkout as the add-on)

from meshformer_core.shared import layout  # noqa: E402  (stdlib only)

ORTHO_AZIMUTHS_DEG = (0.0, 45.0, 90.0, 180.0, 270.0, 315.0)


def _srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def build_object(data) -> "bpy.types.Object":
    vertices, faces = data["vertices"], data["faces"]
    mesh = bpy.data.meshes.new("benchmark")
    mesh.from_pydata(vertices.tolist(), [], faces.tolist())
    material = bpy.data.materials.new("benchmark")
    material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = next(n for n in nodes if n.type == 'BSDF_PRINCIPLED')
    loops = faces.reshape(-1)
    if "albedo" in data:
        layer = mesh.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", data["uv"][loops].astype(np.float32).ravel())
        albedo = data["albedo"]
        image = bpy.data.images.new("albedo", albedo.shape[1], albedo.shape[0], alpha=True)
        rgba = np.concatenate([albedo[::-1] / 255.0, np.ones(albedo.shape[:2] + (1,))], axis=2)
        image.pixels.foreach_set(rgba.astype(np.float32).ravel())
        texture = nodes.new("ShaderNodeTexImage")
        texture.image = image
        texture.interpolation = 'Linear'
        links.new(texture.outputs["Color"], bsdf.inputs["Base Color"])
    else:
        attribute = mesh.color_attributes.new("Col", 'FLOAT_COLOR', 'POINT')
        linear = _srgb_to_linear(data["vertex_colors"].astype(np.float64))
        rgba = np.concatenate([linear, np.ones((len(linear), 1))], axis=1)
        attribute.data.foreach_set("color", rgba.astype(np.float32).ravel())
        node = nodes.new("ShaderNodeVertexColor")
        node.layer_name = "Col"
        links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    mesh.materials.append(material)
    mesh.update()
    obj = bpy.data.objects.new("benchmark", mesh)
    bpy.context.scene.collection.objects.link(obj)
    bpy.context.view_layer.update()
    return obj


def _pass_shaders(obj):
    """Emission shaders of the object's one material, for relinking into its output per pass:
    {"rgb": base colour (the BSDF's Base Color source), "normal": camera-space geometry normal
    encoded n*0.5+0.5} and the material output node."""
    tree = obj.data.materials[0].node_tree
    nodes, links = tree.nodes, tree.links
    output = next(n for n in nodes if n.type == 'OUTPUT_MATERIAL')
    bsdf = next(n for n in nodes if n.type == 'BSDF_PRINCIPLED')
    colour = nodes.new("ShaderNodeEmission")
    links.new(bsdf.inputs["Base Color"].links[0].from_socket, colour.inputs["Color"])
    geometry = nodes.new("ShaderNodeNewGeometry")
    to_camera = nodes.new("ShaderNodeVectorTransform")
    to_camera.vector_type = 'NORMAL'
    to_camera.convert_from, to_camera.convert_to = 'WORLD', 'CAMERA'
    links.new(geometry.outputs["Normal"], to_camera.inputs["Vector"])
    scale = nodes.new("ShaderNodeVectorMath")
    scale.operation = 'MULTIPLY_ADD'
    scale.inputs[1].default_value = (0.5, 0.5, -0.5)  # Cycles' camera +Z looks away: flip it
    scale.inputs[2].default_value = (0.5, 0.5, 0.5)
    links.new(to_camera.outputs["Vector"], scale.inputs[0])
    normal = nodes.new("ShaderNodeEmission")
    links.new(scale.outputs["Vector"], normal.inputs["Color"])
    return {"rgb": colour, "normal": normal}, output


def render_orthographic(obj, out_dir: str, resolution: int, samples: int) -> None:
    """The orthographic view set of `obj` (module docstring) into out_dir."""
    scene = bpy.context.scene
    scene.render.engine = 'CYCLES'
    scene.cycles.device, scene.cycles.samples, scene.cycles.use_denoising = 'CPU', samples, False
    scene.cycles.max_bounces = 0
    scene.render.resolution_x = scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True
    scene.render.image_settings.file_format = 'PNG'
    scene.render.image_settings.color_mode = 'RGBA'
    scene.view_settings.look, scene.view_settings.exposure = 'None', 0.0
    shaders, output = _pass_shaders(obj)
    links = obj.data.materials[0].node_tree.links
    cameras = []
    for c2w in layout.orbit_cameras(ORTHO_AZIMUTHS_DEG, [0.0] * len(ORTHO_AZIMUTHS_DEG)):
        data = bpy.data.cameras.new("ortho")
        data.type, data.ortho_scale, data.sensor_fit = 'ORTHO', layout.ORTHO_SCALE, 'HORIZONTAL'
        data.clip_start, data.clip_end = 0.1, 10.0
        camera = bpy.data.objects.new("ortho", data)
        camera.matrix_world = Matrix(c2w)
        scene.collection.objects.link(camera)
        cameras.append(camera)
    bpy.context.view_layer.update()
    os.makedirs(out_dir, exist_ok=True)
    for prefix, view_transform, depth in (("rgb", 'Standard', '8'), ("normal", 'Raw', '16')):
        links.new(shaders[prefix].outputs["Emission"], output.inputs["Surface"])
        scene.view_settings.view_transform = view_transform
        scene.render.image_settings.color_depth = depth
        for index, camera in enumerate(cameras):
            scene.camera = camera
            scene.render.filepath = os.path.join(out_dir, f"{prefix}_{index:02d}.png")
            bpy.ops.render.render(write_still=True)
    transforms = {
        "camera_model": "ORTHOGRAPHIC", "ortho_scale": layout.ORTHO_SCALE,
        "w": resolution, "h": resolution, "normal_space": "camera",
        "normal_encoding": "n*0.5+0.5",
        "frames": [{"file_path": f"rgb_{i:02d}.png", "normal_path": f"normal_{i:02d}.png",
                    "transform_matrix": [list(row) for row in camera.matrix_world]}
                   for i, camera in enumerate(cameras)],
    }
    with open(os.path.join(out_dir, "transforms.json"), "w") as stream:
        json.dump(transforms, stream, indent=2)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("gt_path")
    parser.add_argument("out_dir")
    parser.add_argument("--resolution", type=int, default=320)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--orthographic", action="store_true")
    args = parser.parse_args(argv)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    checkout_batch()
    api = importlib.import_module("meshformer.addon.api")
    with np.load(args.gt_path) as archive:
        data = {key: archive[key] for key in archive.files}
    obj = build_object(data)
    if args.orthographic:
        render_orthographic(obj, args.out_dir, args.resolution, args.samples)
    else:
        api.render_views([obj], args.out_dir, resolution=args.resolution, samples=args.samples,
                         lighting="FLAT", device="CPU")


if __name__ == "__main__":
    main()
