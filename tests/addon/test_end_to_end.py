"""Generate on Suzanne through the real core subprocess (the fit engine, default preset: the
fast one stays near F-score 0.94 on Suzanne)."""

import importlib
import json
import os
import subprocess

import bpy

from conftest import PACKAGE, add_suzanne


def _linked_node(socket):
    assert socket.is_linked, f"{socket.name} is not linked"
    return socket.links[0].from_node


def _core_metrics(pred, gt, tmp_path):
    """DESIGN.md's metrics of the two objects' world-space meshes, by `meshformer evaluate`."""
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    preferences = importlib.import_module(f"{PACKAGE}.addon.preferences")
    environment = importlib.import_module(f"{PACKAGE}.addon.environment")
    paths = []
    for obj, name in ((pred, "pred.obj"), (gt, "gt.obj")):
        paths.append(str(tmp_path / name))
        exchange.write_obj(paths[-1], *exchange.world_triangles(obj))
    done = subprocess.run([preferences.core_python(), "-m", "meshformer_core", "evaluate",
                           *paths, "--samples", "20000", "--no-colour"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=environment.core_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def test_generate_suzanne_imports_an_aligned_textured_mesh(addon, job_folder, tmp_path):
    suzanne = add_suzanne(location=(0.4, -0.3, 0.6))
    suzanne.rotation_euler = (0.3, 0.0, 0.6)
    suzanne.scale = (0.8, 0.8, 0.8)
    settings = bpy.context.scene.meshformer
    settings.resolution, settings.samples = 128, 8
    settings.preset, settings.texture_size = "default", "512"
    assert bpy.ops.meshformer.generate() == {'FINISHED'}

    result = bpy.data.objects["Suzanne_meshformer"]
    assert [c.name for c in result.users_collection] == ["MeshFormer"]
    assert result.parent is None
    assert sorted(obj.name for obj in bpy.data.objects) == ["Suzanne", "Suzanne_meshformer"]
    assert bpy.context.view_layer.objects.active == result

    # The material: Principled BSDF, sRGB albedo on Base Color, Non-Color normal map through a
    # tangent-space Normal Map node on Normal, both images packed.
    material = result.active_material
    output = material.node_tree.get_output_node('ALL')
    shader = _linked_node(output.inputs["Surface"])
    assert shader.type == 'BSDF_PRINCIPLED'
    albedo = _linked_node(shader.inputs["Base Color"])
    assert albedo.type == 'TEX_IMAGE' and albedo.image.colorspace_settings.name == 'sRGB'
    normal_map = _linked_node(shader.inputs["Normal"])
    assert normal_map.type == 'NORMAL_MAP' and normal_map.space == 'TANGENT'
    assert normal_map.uv_map == result.data.uv_layers.active.name
    normal = _linked_node(normal_map.inputs["Color"])
    assert normal.type == 'TEX_IMAGE' and normal.image.colorspace_settings.name == 'Non-Color'
    for image in (albedo.image, normal.image):
        assert image.packed_file is not None and tuple(image.size) == (512, 512)
    assert os.listdir(job_folder) == []  # packed: the job folder is gone

    # Aligned with the source, in DESIGN.md's metrics (no alignment applied).
    scores = _core_metrics(result, suzanne, tmp_path)
    assert scores["fscore"] >= 0.95, scores

    timings = bpy.context.window_manager.meshformer_status.last_result
    print(f"Generate on Suzanne (128 px, 8 samples, default preset): {timings}; {scores}")
