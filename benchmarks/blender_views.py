"""Render the benchmark view set of one mesh with Blender (the `bpy` module), the way the add-on
renders a user's selection: `.venv/bin/python benchmarks/blender_views.py GT.npz OUT_DIR`.

GT.npz (written by benchmarks/reconstruct.py) holds the normalised mesh exactly as it is scored:
vertices (n, 3) in Blender's Z-up world, faces, and either uv + albedo (a texture) or
vertex_colors (sRGB). The object is built from those arrays (no importer axis conventions in the
way) with a Principled BSDF fed by an Image Texture or a Color Attribute, and rendered by
the add-on's `render_views` at 320x320 (unlit base colour, world normals, alpha).
"""

import os
import sys

import bpy
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))

from batch import load_addon_api  # noqa: E402  (the checkout as the add-on package)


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


def main(gt_path: str, out_dir: str, resolution: int = 320, samples: int = 16) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    api = load_addon_api()
    with np.load(gt_path) as archive:
        data = {key: archive[key] for key in archive.files}
    obj = build_object(data)
    api.render_views([obj], out_dir, resolution=resolution, samples=samples, lighting="FLAT",
                     device="CPU")


if __name__ == "__main__":
    main(*sys.argv[1:3])
