"""Axis conventions (meshformer_core/formats/__init__.py's table) against Blender's own importers
and exporters at their defaults, per format: a file the core writes imports where the object was,
and a file Blender exports reads back in place in the core (`load_mesh`, in the core's process)."""

import importlib
import subprocess

import bpy
import numpy as np
import pytest

from conftest import PACKAGE, add_suzanne

TOLERANCE = 1e-5  # world units; files store at least single precision

# What the core does, run in its own interpreter: save_mesh of a world-space mesh (.npz) to a
# file, or load_mesh of a file into a world-space .npz.
_CORE_SCRIPT = """
import sys
import numpy as np
from meshformer_core.formats.mesh_io import load_mesh, save_mesh
from meshformer_core.geometry.mesh import Mesh
action, source, target = sys.argv[1:4]
if action == "save":
    arrays = np.load(source)
    save_mesh(Mesh(arrays["vertices"], arrays["faces"]), target)
else:
    mesh = load_mesh(source)
    np.savez(target, vertices=mesh.vertices, faces=mesh.faces)
"""

# format -> (Blender's importer, its exporter) at their defaults; None where the core does not
# write the format (STL), or Blender lacks the operator.
OPERATORS = {
    ".glb": ("import_scene.gltf", "export_scene.gltf"),
    ".obj": ("wm.obj_import", "wm.obj_export"),
    ".ply": ("wm.ply_import", "wm.ply_export"),
    ".stl": ("wm.stl_import", "wm.stl_export"),
}
CORE_WRITES = (".glb", ".obj", ".ply")


def _operator(name):
    """bpy.ops.<name>, or skip when this Blender has no such operator."""
    group, op = name.split(".")
    if op not in dir(getattr(bpy.ops, group)):
        pytest.skip(f"bpy {bpy.app.version_string} has no {name}")
    return getattr(getattr(bpy.ops, group), op)


def _core(action, source, target):
    preferences = importlib.import_module(f"{PACKAGE}.addon.preferences")
    runner = importlib.import_module(f"{PACKAGE}.addon.runner")
    done = subprocess.run([preferences.core_python(), "-c", _CORE_SCRIPT, action, str(source),
                           str(target)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, env=runner.core_environment(), timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


def _world_vertices():
    """(n, 3) world positions of the vertices of every mesh object in the scene."""
    blocks = []
    for obj in bpy.context.scene.objects:
        if obj.type != "MESH":
            continue
        local = np.empty(len(obj.data.vertices) * 3)
        obj.data.vertices.foreach_get("co", local)
        matrix = np.array(obj.matrix_world)
        blocks.append(local.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3])
    return np.concatenate(blocks)


def _assert_same_points(got, expected):
    """Every point of each set lies within TOLERANCE of the other set (importers may split or
    merge vertices, so the sets are compared, not the arrays)."""
    gap = np.linalg.norm(got[:, None] - expected[None], axis=-1)
    assert gap.min(axis=1).max() < TOLERANCE and gap.min(axis=0).max() < TOLERANCE, \
        f"off by {max(gap.min(axis=1).max(), gap.min(axis=0).max()):.3g}"


def _suzanne():
    """An asymmetrically placed, rotated Suzanne: any axis swap moves its vertices."""
    suzanne = add_suzanne(location=(0.4, -0.3, 0.6), smooth=False)
    suzanne.rotation_euler = (0.3, 0.2, 0.6)
    bpy.context.view_layer.update()
    return suzanne


@pytest.mark.parametrize("ext", CORE_WRITES)
def test_a_file_the_core_writes_imports_in_place(addon, tmp_path, ext):
    _suzanne()
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    obj = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    vertices, faces = exchange.world_triangles(obj)
    np.savez(tmp_path / "mesh.npz", vertices=vertices, faces=faces)
    _core("save", tmp_path / "mesh.npz", tmp_path / f"mesh{ext}")
    importer = _operator(OPERATORS[ext][0])
    bpy.ops.wm.read_homefile(use_empty=True)
    importer(filepath=str(tmp_path / f"mesh{ext}"))
    _assert_same_points(_world_vertices(), vertices)


@pytest.mark.parametrize("ext", list(OPERATORS))
def test_a_file_blender_exports_reads_back_in_place(addon, tmp_path, ext):
    _suzanne()
    expected = _world_vertices()
    exporter = _operator(OPERATORS[ext][1])
    exporter(filepath=str(tmp_path / f"mesh{ext}"))
    _core("load", tmp_path / f"mesh{ext}", tmp_path / "loaded.npz")
    _assert_same_points(np.load(tmp_path / "loaded.npz")["vertices"], expected)


def test_the_cores_obj_lands_where_its_glb_lands(addon, tmp_path):
    _suzanne()
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    obj = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    vertices, faces = exchange.world_triangles(obj)
    np.savez(tmp_path / "mesh.npz", vertices=vertices, faces=faces)
    landed = []
    for ext in (".glb", ".obj"):
        _core("save", tmp_path / "mesh.npz", tmp_path / f"mesh{ext}")
        bpy.ops.wm.read_homefile(use_empty=True)
        _operator(OPERATORS[ext][0])(filepath=str(tmp_path / f"mesh{ext}"))
        landed.append(_world_vertices())
    _assert_same_points(*landed)


def test_enhance_selected_exchange_round_trips_through_the_core(addon, tmp_path):
    """The add-on's own OBJ exchange (Enhance Selected) is read and written by the core in the
    same convention: written by the add-on, read and re-saved by the core, read back in place."""
    exchange = importlib.import_module(f"{PACKAGE}.addon.mesh_exchange")
    vertices, faces = exchange.world_triangles(_suzanne())
    exchange.write_obj(str(tmp_path / "input.obj"), vertices, faces)
    _core("load", tmp_path / "input.obj", tmp_path / "loaded.npz")
    np.testing.assert_allclose(np.load(tmp_path / "loaded.npz")["vertices"], vertices, atol=1e-7)
    _core("save", tmp_path / "loaded.npz", tmp_path / "enhanced.obj")
    back, back_faces = exchange.read_obj(str(tmp_path / "enhanced.obj"))
    np.testing.assert_allclose(back, vertices, atol=1e-7)
    np.testing.assert_array_equal(back_faces, faces)

