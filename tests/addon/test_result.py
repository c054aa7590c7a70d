"""The result usable as it lands: seams welded into one connected, manifold piece, origin at the
source's centre, in the job's scene and collection, the user's mode and selection respected, the
source hidden in the same undo step; one result per object; the last report one click away; and
the failures that must be reports (job folders, crashes, stranded runs)."""

import importlib
import os
import subprocess
import sys

import bpy
import numpy as np
import pytest

import scene_util
from conftest import PACKAGE, jobs_left

CENTRE = np.array([1.0, 2.0, 0.5])


def _module(name):
    return importlib.import_module(f"{PACKAGE}.addon.{name}")


def _sphere(location=tuple(CENTRE), name=None):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.5, location=location)
    obj = bpy.context.active_object
    if name:
        obj.name = name
    return obj


@pytest.fixture(scope="module")
def sphere_result(tmp_path_factory, addon):
    """A real core's output folder for a sphere of radius 0.5 at CENTRE (fast preset)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    api = _module("api")
    out = tmp_path_factory.mktemp("sphere") / "out"
    api.reconstruct([_sphere()], str(out), resolution=128, samples=4, preset="fast",
                    texture_size=256)
    return str(out)


@pytest.fixture
def replay_core(fake_core, sphere_result, monkeypatch):
    """A core that hands back `sphere_result` at once (the import path without the minutes)."""
    monkeypatch.setenv("MESHFORMER_FAKE_RESULT", sphere_result)
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    prefs.core_python = fake_core("replay")
    yield
    prefs.core_python = ""


def _world_vertices(obj):
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    matrix = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3]


def test_the_imported_sphere_is_one_welded_manifold_piece_centred_on_the_source(sphere_result):
    importer = _module("importer")
    positions, triangles, uv = importer.read_glb(os.path.join(sphere_result, "mesh.glb"))
    result = importer.import_result(sphere_result, "welded", centre=tuple(CENTRE))
    mesh = result.data
    # The GLB splits vertices along UV seams; the import joins them and keeps UVs per corner.
    assert len(np.unique(positions, axis=0)) < len(positions)
    assert len(mesh.vertices) == len(np.unique(positions, axis=0))
    assert scene_util.connected_components(mesh) == 1
    assert scene_util.is_manifold(mesh)
    assert len(mesh.uv_layers.active.data) == len(mesh.loops) == 3 * len(mesh.polygons)
    # Origin at the source's centre; the mesh where the sphere was.
    assert np.allclose(np.array(result.matrix_world.translation), CENTRE)
    world = _world_vertices(result)
    assert np.allclose((world.min(axis=0) + world.max(axis=0)) / 2, CENTRE, atol=0.03)
    assert np.abs(np.linalg.norm(world - CENTRE, axis=1) - 0.5).max() < 0.05


def test_import_keeps_the_users_mode_and_selection_and_uses_the_jobs_scene(sphere_result):
    importer = _module("importer")
    job_scene = bpy.context.scene.name
    bpy.ops.mesh.primitive_cube_add(location=(4, 0, 0))
    cube = bpy.context.active_object
    bpy.ops.object.mode_set(mode='EDIT')
    result = importer.import_result(sphere_result, "in_edit_mode", scene_name=job_scene)
    assert bpy.context.mode == 'EDIT_MESH'
    assert bpy.context.view_layer.objects.active == cube
    assert [obj.name for obj in bpy.context.selected_objects] == [cube.name]
    assert [c.name for c in result.users_collection] == ["MeshFormer"]
    bpy.ops.object.mode_set(mode='OBJECT')

    other = bpy.data.scenes.new("Other")
    result = importer.import_result(sphere_result, "elsewhere", scene_name=other.name)
    assert result.name in other.objects and result.name not in bpy.context.scene.objects


def test_generate_hides_the_source_and_one_undo_brings_it_back(addon, job_folder, replay_core):
    source = _sphere(name="Ball")
    bpy.ops.mesh.primitive_cube_add(location=(-3, 0, 0))
    bystander = bpy.context.active_object
    bystander.select_set(False)
    source.select_set(True)
    bpy.context.view_layer.objects.active = source
    bpy.context.scene.meshformer.resolution = 32
    bpy.context.scene.meshformer.samples = 1
    bpy.ops.ed.undo_push(message="before Generate")
    assert bpy.ops.meshformer.generate() == {'FINISHED'}
    result = bpy.data.objects["Ball_meshformer"]
    assert bpy.data.objects["Ball"].hide_get() and not bystander.hide_get()
    assert np.allclose(np.array(result.matrix_world.translation), CENTRE, atol=1e-5)
    assert bpy.context.view_layer.objects.active == result
    assert jobs_left(job_folder) == []
    # The report is one click away.
    status = bpy.context.window_manager.meshformer_status
    assert bpy.ops.meshformer.show_report() == {'FINISHED'}
    text = bpy.data.texts["MeshFormer Report"].as_string()
    assert text.strip() == status.last_report.strip()
    assert '"timings_s"' in text and '"warnings"' in text and "add-on timings" in text
    bpy.ops.ed.undo_push(message="Generate")
    bpy.ops.ed.undo()
    assert "Ball_meshformer" not in bpy.data.objects
    assert not bpy.data.objects["Ball"].hide_get()


def test_one_result_per_object(addon, job_folder, replay_core):
    first, second = _sphere(name="First"), _sphere(location=(-2, 0, 0), name="Second")
    first.select_set(True)
    settings = bpy.context.scene.meshformer
    settings.resolution, settings.samples, settings.one_per_object = 32, 1, True
    try:
        assert bpy.ops.meshformer.generate() == {'FINISHED'}
    finally:
        settings.one_per_object = False
    assert {"First_meshformer", "Second_meshformer"} <= set(bpy.data.objects.keys())
    assert bpy.context.window_manager.meshformer_status.last_result.startswith(
        "First_meshformer, Second_meshformer: ")
    assert second.hide_get() and first.hide_get()


def test_a_one_per_object_run_stopped_midway_keeps_its_results_in_one_undo_step(
        addon, job_folder, replay_core):
    """Cancel (or a failure) on the second object of a one-per-object run: the first result
    stays, with an undo step of its own that takes it back and nothing else."""
    workflow, operators = _module("workflow"), _module("operators")
    first, second = _sphere(name="First"), _sphere(location=(-2, 0, 0), name="Second")
    bpy.ops.ed.undo_push(message="before Generate")
    before = set(bpy.data.objects.keys())
    bpy.ops.mesh.primitive_cube_add(location=(5, 0, 0))  # the artist's own step before the run
    bpy.ops.ed.undo_push(message="Add Cube")  # (the UI pushes it; background Blender does not)
    steps = workflow.generate_each_steps(
        [first, second], workflow.GenerateOptions(resolution=32, samples=1), poll_timeout=0.0)
    while not next(steps).message.startswith("Second:"):
        pass
    steps.close()  # what Cancel does
    assert operators.keep_partial_results(before, "MeshFormer Generate") == ["First_meshformer"]
    assert "Second_meshformer" not in bpy.data.objects
    bpy.ops.ed.undo()
    assert "First_meshformer" not in bpy.data.objects
    assert {"First", "Second", "Cube"} <= set(bpy.data.objects.keys())
    assert operators.keep_partial_results(set(bpy.data.objects.keys()), "MeshFormer Generate") == []


def test_thumbnails_of_the_rendered_views_and_a_picture_of_the_result(addon, job_folder, replay_core):
    previews = _module("previews")
    _sphere().select_set(True)
    bpy.context.scene.meshformer.resolution, bpy.context.scene.meshformer.samples = 32, 1
    bpy.context.scene.meshformer.views = '12'
    try:
        assert bpy.ops.meshformer.generate() == {'FINISHED'}
    finally:
        bpy.context.scene.meshformer.views = '6'
    assert len(previews.view_icons()) == previews.THUMBNAILS
    assert previews.result_icon() is not None  # the result's picture, for the panel


def test_stale_job_folders_are_removed_at_the_next_start(addon, job_folder, fake_core):
    workflow = _module("workflow")
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    for name, pid in (("job-crashed", dead.pid), ("job-alive", os.getppid())):
        (job_folder / name).mkdir()
        (job_folder / name / workflow.OWNER_FILE).write_text(str(pid))
    (job_folder / "job-kept-images").mkdir()  # a finished run whose textures stay external
    _sphere().select_set(True)
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    prefs.core_python = fake_core("fail")
    try:
        with pytest.raises(RuntimeError, match="frame 3 has no image"):
            bpy.ops.meshformer.generate()
    finally:
        prefs.core_python = ""
    assert jobs_left(job_folder) == ["job-alive", "job-kept-images"]


def test_a_stranded_run_is_stopped_when_a_file_is_loaded(addon, job_folder, fake_core):
    """What closing the window or opening a file does to a modal run: `cancel()` / load_post
    stop the core, remove its job folder and clear the running state."""
    workflow, operators = _module("workflow"), _module("operators")
    steps = workflow.generate_steps([_sphere()], workflow.GenerateOptions(
        resolution=32, samples=1, python=fake_core("slow")), poll_timeout=0.0)
    while next(steps).stage != "fine":
        pass
    operators._active.update(steps=steps)
    bpy.context.window_manager.meshformer_status.running = True
    assert len(jobs_left(job_folder)) == 1
    bpy.ops.wm.read_homefile(use_empty=True)
    assert operators._active["steps"] is None
    assert not bpy.context.window_manager.meshformer_status.running
    assert jobs_left(job_folder) == []


def test_saving_while_the_views_render_stops_the_job_and_saves_the_file_as_it_was(
        addon, job_folder, tmp_path):
    """Ctrl+S between two rendered images: the job stops (its temporary scene, cameras and
    materials removed first) and says so; the saved file holds only the artist's data."""
    workflow, operators = _module("workflow"), _module("operators")
    _sphere(name="Ball")
    scenes = [scene.name for scene in bpy.data.scenes]
    steps = workflow.generate_steps([bpy.data.objects["Ball"]], workflow.GenerateOptions(
        resolution=32, samples=1), poll_timeout=0.0)
    assert next(steps).stage == "render"
    assert len(bpy.data.scenes) == len(scenes) + 1  # the render's own scene
    operators._active.update(steps=steps)
    status = bpy.context.window_manager.meshformer_status
    status.running = True
    path = str(tmp_path / "saved.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path, copy=True)
    assert operators._active["steps"] is None and not status.running
    assert status.last_result.startswith("Stopped: the file was saved while")
    assert [scene.name for scene in bpy.data.scenes] == scenes
    assert jobs_left(job_folder) == []
    with bpy.data.libraries.load(path) as (saved, _):
        assert list(saved.scenes) == scenes
        assert not [name for name in saved.cameras if name.startswith("MeshFormer")]
        assert not [name for name in saved.materials if name.startswith("MeshFormer")]


def test_escape_cancels_only_over_the_panel_or_the_status_bar(addon):
    operators = _module("operators")
    sidebar, status_bar = (1500, 100, 300, 800), (0, 0, 1800, 24)
    assert operators.point_in_rectangles(1600, 500, [sidebar, status_bar])
    assert operators.point_in_rectangles(10, 10, [sidebar, status_bar])
    assert not operators.point_in_rectangles(700, 500, [sidebar, status_bar])


def test_a_job_folder_that_cannot_be_written_is_a_report_with_the_fix(addon, tmp_path):
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    blocker = tmp_path / "a file"
    blocker.write_text("")
    prefs.job_folder = str(blocker / "jobs")
    _sphere().select_set(True)
    try:
        with pytest.raises(RuntimeError, match=r"job folder .*jobs cannot be written: Not a "
                                               r"directory.*'Job Folder' in Edit > Preferences"):
            bpy.ops.meshformer.generate()
    finally:
        prefs.job_folder = ""


def test_a_blend_relative_job_folder_in_an_unsaved_file_is_a_report(api):
    with pytest.raises(api.JobError, match=r"relative to the \.blend file, which is not saved "
                                           r"yet") as error:
        api.generate([_sphere()], job_folder="//jobs")
    assert "save the file first" in error.value.hint


def test_a_core_crash_names_its_log(addon, job_folder, fake_core):
    _sphere().select_set(True)
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    prefs.core_python = fake_core("crash")
    bpy.context.scene.meshformer.resolution, bpy.context.scene.meshformer.samples = 32, 1
    try:
        with pytest.raises(RuntimeError, match=r"No module named 'torch'.*its log: (\S+\.log)") \
                as error:
            bpy.ops.meshformer.generate()
    finally:
        prefs.core_python = ""
    log = str(error.value).split("its log: ")[1].split(")")[0]
    assert log.startswith(str(job_folder / "logs")) and "ModuleNotFoundError" in open(log).read()
