"""Generate on Suzanne through the real core subprocess (the fit engine, default preset: the
fast one stays near F-score 0.94 on Suzanne)."""

import importlib
import json
import os
import subprocess

import bpy

from conftest import PACKAGE, add_suzanne, jobs_left


def _linked_node(socket):
    assert socket.is_linked, f"{socket.name} is not linked"
    return socket.links[0].from_node


def _core_metrics(pred, gt, tmp_path):
    """DESIGN.md's metrics of the two objects' world-space meshes, by `meshformer evaluate`."""
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    preferences = importlib.import_module(f"{PACKAGE}.addon.preferences")
    runner = importlib.import_module(f"{PACKAGE}.addon.runner")
    paths = []
    for obj, name in ((pred, "pred.obj"), (gt, "gt.obj")):
        paths.append(str(tmp_path / name))
        exchange.write_obj(paths[-1], *exchange.world_triangles(obj))
    done = subprocess.run([preferences.core_python(), "-m", "meshformer_core", "evaluate",
                           *paths, "--samples", "20000", "--no-colour"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          env=runner.core_environment(), timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout)


def test_generate_suzanne_imports_an_aligned_textured_mesh(addon, job_folder, tmp_path):
    suzanne = add_suzanne(location=(0.4, -0.3, 0.6))
    suzanne.rotation_euler = (0.3, 0.0, 0.6)
    suzanne.scale = (0.8, 0.8, 0.8)
    settings = bpy.context.scene.meshformer
    settings.resolution, settings.samples = 128, 8
    settings.preset, settings.texture_size = "default", "512"
    bpy.ops.ed.undo_push(message="before Generate")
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
    assert jobs_left(job_folder) == []  # packed: the job folder is gone

    # Aligned with the source, in DESIGN.md's metrics (no alignment applied).
    scores = _core_metrics(result, suzanne, tmp_path)
    assert scores["fscore"] >= 0.95, scores

    timings = bpy.context.window_manager.meshformer_status.last_result
    print(f"Generate on Suzanne (128 px, 8 samples, default preset): {timings}; {scores}")

    # One undo step removes the whole result (the UI pushes it when the operator finishes; in
    # background Blender does not, so the test does).
    bpy.ops.ed.undo_push(message="Generate")
    bpy.ops.ed.undo()
    assert sorted(obj.name for obj in bpy.data.objects) == ["Suzanne"]
    assert "MeshFormer" not in bpy.data.collections
    assert not [image for image in bpy.data.images if image.name.startswith("Suzanne_meshformer")]


def test_generate_from_a_view_set_folder(api, job_folder, tmp_path):
    """The panel's View Set input: the result lands where the rendered object was."""
    suzanne = add_suzanne(location=(1.0, 2.0, -0.5))
    views = tmp_path / "chair_views"
    api.render_views([suzanne], str(views), resolution=96, samples=4)
    settings = bpy.context.scene.meshformer
    settings.input_source, settings.view_set_folder = 'VIEW_SET', str(views)
    settings.preset, settings.texture_size, settings.pack_images = "fast", "256", False
    assert bpy.ops.meshformer.generate() == {'FINISHED'}
    result = bpy.data.objects["chair_views_meshformer"]
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    source_vertices, _ = exchange.world_triangles(suzanne)
    result_vertices, _ = exchange.world_triangles(result)
    source_box = source_vertices.min(axis=0), source_vertices.max(axis=0)
    result_box = result_vertices.min(axis=0), result_vertices.max(axis=0)
    # Within 5% of the size (thin ear tips come out a little short at 96 px, fast preset); the
    # source sits 2.3 m from the origin.
    for source_corner, result_corner in zip(source_box, result_box):
        assert abs(source_corner - result_corner).max() < 0.12
    # External images: they stay as files in the run's output folder.
    albedo = result.active_material.node_tree.nodes["Image Texture"].image
    assert albedo.packed_file is None and os.path.isfile(bpy.path.abspath(albedo.filepath))
    assert str(job_folder) in bpy.path.abspath(albedo.filepath)
