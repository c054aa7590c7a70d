"""The panel's Generator Output input (issue 14): a multi-view generator's own files, read in
its layout by the core. The files are a known mesh (the striped torus) rendered by the core's
renderer in the generator's convention by tests/layout_files.py, run with the core's
interpreter (the bpy environments lack the core's dependencies)."""

import importlib
import os
import subprocess

import bpy
import numpy as np
import pytest

from conftest import PACKAGE, jobs_left

TESTS = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The torus of layout_files.py (demo.striped_torus): major radius 0.32, minor 0.13, its hole
# along world Y; so it spans +-0.45 in X and Z and +-0.13 in Y.
TORUS_HALF_EXTENT = np.array([0.45, 0.13, 0.45])


def _write_layout(name, folder):
    preferences = importlib.import_module(f"{PACKAGE}.addon.preferences")
    runner = importlib.import_module(f"{PACKAGE}.addon.runner")
    done = subprocess.run([preferences.core_python(), os.path.join(TESTS, "layout_files.py"),
                           name, str(folder)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, env=runner.core_environment(), cwd=TESTS, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def _generate(settings):
    settings.preset, settings.texture_size = "fast", "256"
    return bpy.ops.meshformer.generate()


def test_wonder3d_output_generates_the_object_in_place(addon, job_folder, tmp_path):
    folder = tmp_path / "owl"
    _write_layout("wonder3d", folder)
    settings = bpy.context.scene.meshformer
    settings.input_source, settings.generator_layout = 'GENERATOR', "wonder3d"
    settings.generator_folder = str(folder)
    assert _generate(settings) == {'FINISHED'}

    result = bpy.data.objects["owl_meshformer"]
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    vertices, _ = exchange.world_triangles(result)
    # Where the generator's cameras saw it: centred on the origin, upright, at its size.
    assert np.abs(vertices.min(axis=0) + TORUS_HALF_EXTENT).max() < 0.03, vertices.min(axis=0)
    assert np.abs(vertices.max(axis=0) - TORUS_HALF_EXTENT).max() < 0.03, vertices.max(axis=0)
    shader = result.active_material.node_tree.get_output_node('ALL').inputs["Surface"] \
        .links[0].from_node
    assert shader.inputs["Base Color"].is_linked and shader.inputs["Normal"].is_linked
    assert jobs_left(job_folder) == []


def test_the_panel_s_picks_become_the_core_s_layout_arguments(addon, tmp_path):
    """Grid layouts read the colour grid [and the normal grid]; Ortho Scale overrides the view
    width of orthographic layouts only (the core's tests measure its effect)."""
    settings = bpy.context.scene.meshformer
    settings.generator_colour = str(tmp_path / "rgb.png")
    settings.generator_normals = str(tmp_path / "normal.png")
    settings.generator_ortho_scale = 1.2
    settings.generator_layout = "unique3d"
    assert settings.generator_input().args() == [
        str(tmp_path / "rgb.png"), str(tmp_path / "normal.png"), "--layout", "unique3d",
        "--ortho-scale", "1.2"]
    settings.generator_layout = "mv-adapter"  # colour only: the normal grid is not passed
    assert settings.generator_input().args() == [
        str(tmp_path / "rgb.png"), "--layout", "mv-adapter", "--ortho-scale", "1.2"]
    settings.generator_layout = "zero123pp"  # perspective: no ortho scale
    assert settings.generator_input().args() == [
        str(tmp_path / "rgb.png"), str(tmp_path / "normal.png"), "--layout", "zero123pp"]


@pytest.mark.parametrize("layout, picks, message", [
    ("wonder3d", {}, r"Wonder3D output needs its scene folder"),
    ("zero123pp", {"generator_colour": "grid.png"},
     r"Zero123\+\+ v1\.2 output needs the colour grid image and the normal grid image"),
    ("era3d", {"generator_folder": "missing"}, r"Era3D output: .*missing is not a folder"),
])
def test_missing_generator_files_are_reported_before_anything_runs(
        addon, job_folder, tmp_path, layout, picks, message):
    (tmp_path / "grid.png").write_bytes(b"")
    settings = bpy.context.scene.meshformer
    settings.input_source, settings.generator_layout = 'GENERATOR', layout
    for name, path in picks.items():
        setattr(settings, name, str(tmp_path / path))
    with pytest.raises(RuntimeError, match=message):
        bpy.ops.meshformer.generate()
    assert jobs_left(job_folder) == []
    assert not [obj for obj in bpy.data.objects if obj.name.endswith("_meshformer")]


def test_files_of_another_layout_are_the_core_s_clear_error(addon, job_folder, tmp_path):
    """A Wonder3D folder read as Era3D: the core refuses it (exit 2) and its message and fix
    are the report."""
    _write_layout("wonder3d", tmp_path / "owl")
    settings = bpy.context.scene.meshformer
    settings.input_source, settings.generator_layout = 'GENERATOR', "era3d"
    settings.generator_folder = str(tmp_path / "owl")
    with pytest.raises(RuntimeError, match=r"has no color_front_masked\.png.*--layout"):
        _generate(settings)
    assert jobs_left(job_folder) == []
