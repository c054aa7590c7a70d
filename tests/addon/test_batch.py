"""scripts/batch.py over a folder of three meshes, one of them broken."""

import os
import subprocess
import sys

import bpy

from conftest import REPO_ROOT, add_suzanne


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


def _batch(*args):
    return subprocess.run([sys.executable, os.path.join(REPO_ROOT, "scripts", "batch.py"), *args],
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
