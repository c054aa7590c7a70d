import importlib
import os
import re

import bpy
import pytest

from conftest import PACKAGE, add_suzanne, jobs_left


@pytest.fixture
def preferences(addon):
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    yield prefs
    prefs.core_python = ""


def _generate_small():
    settings = bpy.context.scene.meshformer
    settings.resolution, settings.samples = 64, 2
    return bpy.ops.meshformer.generate()


def _processes_running(marker):
    """Pids of live processes whose command line mentions `marker`."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as stream:
                if marker.encode() in stream.read():
                    found.append(pid)
        except OSError:
            pass
    return found


def test_missing_interpreter_says_how_to_fix_it(preferences, job_folder):
    add_suzanne()
    preferences.core_python = "/nonexistent/bin/python"
    with pytest.raises(RuntimeError, match=r"not found: /nonexistent/bin/python.*Preferences > "
                                           r"Add-ons > MeshFormer.*Blender's own Python"):
        _generate_small()
    assert jobs_left(job_folder) == []


def test_core_error_becomes_a_report_with_message_and_hint(preferences, job_folder, fake_core):
    add_suzanne()
    preferences.core_python = fake_core("fail")
    with pytest.raises(RuntimeError, match=r"frame 3 has no image\. render the views again"):
        _generate_small()
    assert jobs_left(job_folder) == []
    assert "Suzanne_meshformer" not in bpy.data.objects


def test_wrong_interpreter_reports_its_error_and_points_to_check_environment(
        preferences, job_folder, fake_core):
    add_suzanne()
    preferences.core_python = fake_core("crash")
    with pytest.raises(RuntimeError, match=r"No module named 'torch'.*Check Environment"):
        _generate_small()
    assert jobs_left(job_folder) == []


def test_empty_selection_is_refused_before_anything_starts(job_folder):
    add_suzanne().select_set(False)
    with pytest.raises(RuntimeError, match="Nothing to reconstruct: nothing is selected"):
        _generate_small()
    with pytest.raises(RuntimeError, match="Enhance needs a mesh object"):
        bpy.context.view_layer.objects.active = None
        bpy.ops.meshformer.enhance_selected()
    assert jobs_left(job_folder) == []


def test_cancel_mid_run_kills_the_core_and_removes_the_job_folder(addon, job_folder, fake_core):
    """What Esc and the Cancel button do in the modal operator: close the step generator."""
    workflow = importlib.import_module(f"{PACKAGE}.addon.workflow")
    suzanne = add_suzanne()
    python = fake_core("slow")
    steps = workflow.generate_steps(
        [suzanne], workflow.GenerateOptions(resolution=64, samples=2, python=python),
        poll_timeout=0.0)
    progress = next(steps)
    while progress.stage != "fine":
        progress = next(steps)
    assert progress.message.startswith("step")
    # The core's command line names its output folder, inside this test's job folder.
    assert len(_processes_running(str(job_folder))) == 1
    assert len(jobs_left(job_folder)) == 1
    steps.close()
    assert _processes_running(str(job_folder)) == []
    assert jobs_left(job_folder) == []
    assert not bpy.context.window_manager.meshformer_status.running


def test_network_engines_without_weights_are_refused_before_anything_starts(job_folder, capsys):
    add_suzanne()
    capsys.readouterr()
    settings = bpy.context.scene.meshformer
    for engine in ("network", "network+fit"):
        settings.engine = engine
        try:
            with pytest.raises(RuntimeError, match=re.escape(f"The {engine} engine needs a weights "
                                                             "file") + ".*Network Weights"):
                _generate_small()
        finally:
            settings.engine = 'fit'
    assert "render" not in capsys.readouterr().out  # refused before the views were rendered
    assert jobs_left(job_folder) == []
    assert "Suzanne_meshformer" not in bpy.data.objects
