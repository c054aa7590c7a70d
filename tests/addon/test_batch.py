"""The batch entry point (addon/batch.py, shipped in the extension; scripts/batch.py runs it from a
checkout) over a folder of meshes, one of them broken, and over a .blend with a chosen object or
collection."""

import importlib
import json
import os
import subprocess
import sys

import bpy
import pytest

from conftest import PACKAGE, REPO_ROOT, add_suzanne


def _export_selected(path):
    if path.endswith(".obj"):
        bpy.ops.wm.obj_export(filepath=path, export_selected_objects=True,
                              export_materials=False)
    else:
        bpy.ops.wm.ply_export(filepath=path, export_selected_objects=True)


def _input_folder(folder):
    folder.mkdir()
    add_suzanne(smooth=False)
    _export_selected(str(folder / "suzanne.obj"))
    bpy.ops.object.select_all(action='DESELECT')
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=0.7)
    _export_selected(str(folder / "sphere.ply"))
    (folder / "broken.obj").write_text("this is not a mesh\nv 1 2\nf x y z\n")
    (folder / "notes.txt").write_text("not an input")


def _batch(*args, script=("scripts", "batch.py")):
    return subprocess.run([sys.executable, os.path.join(REPO_ROOT, *script), *args],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=900)


def test_batch_reconstructs_the_good_meshes_logs_the_broken_one_and_resumes(tmp_path):
    inputs, out = tmp_path / "in", tmp_path / "out"
    _input_folder(inputs)
    options = ["--input", str(inputs), "--out", str(out), "--preset", "fast",
               "--resolution", "96", "--samples", "4", "--texture-size", "256"]
    first = _batch(*options)
    assert first.returncode == 1, first.stdout[-3000:]
    for name in ("suzanne.obj", "sphere.ply"):
        assert (out / name / "mesh.glb").is_file(), first.stdout[-3000:]
        assert (out / name / "albedo.png").is_file()
    assert not (out / "broken.obj").exists()
    failures = (out / "failures.log").read_text()
    assert "broken.obj" in failures and "suzanne" not in failures and "sphere" not in failures
    table = first.stdout[first.stdout.index("input  "):]
    assert [line.split()[1] for line in table.splitlines()[2:]] == ["failed", "done", "done"]
    assert sorted(os.listdir(out)) == ["failures.log", "sphere.ply", "suzanne.obj"]

    again = _batch(*options)  # a rerun skips what is done and retries the failure
    table = again.stdout[again.stdout.index("input  "):]
    assert [line.split()[1] for line in table.splitlines()[2:]] == ["failed", "skipped",
                                                                    "skipped"]
    shard = _batch(*options, "--shard", "1/3")  # sorted: broken, sphere, suzanne
    assert "1 input(s) in shard 1/3" in shard.stdout
    assert shard.returncode == 0 and "sphere.ply  skipped" in shard.stdout


def _blend_with_a_floor(path):
    """A .blend with a floor plane, a prop (Suzanne) in collection Props, and a hidden cube."""
    bpy.ops.mesh.primitive_plane_add(size=10.0)
    bpy.context.active_object.name = "Floor"
    props = bpy.data.collections.new("Props")
    bpy.context.scene.collection.children.link(props)
    prop = add_suzanne(location=(0.0, 0.0, 1.0))
    for owner in list(prop.users_collection):
        owner.objects.unlink(prop)
    props.objects.link(prop)
    bpy.ops.mesh.primitive_cube_add(location=(3, 0, 0))
    bpy.context.active_object.hide_set(True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path))


def test_batch_from_the_shipped_file_takes_one_object_or_a_collection_of_a_blend(tmp_path,
                                                                                   addon):
    batch = importlib.import_module(f"{PACKAGE}.addon.batch")
    inputs = tmp_path / "in"
    inputs.mkdir()
    _blend_with_a_floor(inputs / "room.blend")
    bpy.ops.wm.open_mainfile(filepath=str(inputs / "room.blend"))
    scene = bpy.context.scene
    assert [o.name for o in batch.chosen_objects(scene)] == ["Floor", "Suzanne"]
    assert [o.name for o in batch.chosen_objects(scene, collection_name="Props")] == ["Suzanne"]
    assert [o.name for o in batch.chosen_objects(scene, ["Suzanne"])] == ["Suzanne"]
    with pytest.raises(batch.InputProblem, match="no object Chair in scene Scene"):
        batch.chosen_objects(scene, ["Chair"])

    out = tmp_path / "out"
    done = _batch("--input", str(inputs), "--out", str(out), "--collection", "Props",
                  "--preset", "fast", "--resolution", "96", "--samples", "4", "--views", "12",
                  "--texture-size", "256", "--device", "CPU", "--engine", "fit",
                  script=("addon", "batch.py"))
    assert done.returncode == 0, done.stdout[-3000:]
    report = json.loads((out / "room.blend" / "report.json").read_text())
    assert report["input"]["frames"] == 12
    vertices = _glb_positions(out / "room.blend" / "mesh.glb")
    # Suzanne alone (about 2.7 x 2 x 1.7 at z = 1), not the 10 m floor.
    extent = vertices.max(axis=0) - vertices.min(axis=0)
    assert extent.max() < 3.0 and vertices[:, 2].min() > 0.0, extent


def _glb_positions(path):
    importer = importlib.import_module(f"{PACKAGE}.addon.importer")
    return importer.read_glb(str(path))[0]


@pytest.mark.parametrize("args, message", [
    (["--target-faces", "50"], "Target faces must be 0 (no budget) or at least 100"),
    (["--engine", "network"], "The network engine needs a weights file"),
    (["--objects", "A", "--collection", "B"], "give --objects or --collection, not both"),
    (["--views", "7"], "invalid choice: 7"),
])
def test_batch_refuses_bad_arguments_before_anything_runs(tmp_path, args, message):
    (tmp_path / "in").mkdir()
    done = _batch("--input", str(tmp_path / "in"), "--out", str(tmp_path / "out"), *args,
                  script=("addon", "batch.py"))
    assert done.returncode == 2 and message in done.stdout, done.stdout[-2000:]
    assert "Traceback" not in done.stdout
