import importlib
import importlib.util
import os
import shutil
import sys

import bpy
import pytest

from conftest import PACKAGE


@pytest.fixture
def preferences(addon):
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    yield prefs
    prefs.core_python = prefs.environment_report = prefs.weights = ""


@pytest.fixture
def module(addon):
    return importlib.import_module(f"{PACKAGE}.addon.preferences")


@pytest.fixture
def workflow(addon):
    return importlib.import_module(f"{PACKAGE}.addon.workflow")


@pytest.fixture
def environment(addon):
    return importlib.import_module(f"{PACKAGE}.addon.environment")


def test_check_environment_shows_the_doctors_answer(preferences):
    assert bpy.ops.meshformer.check_environment() == {'FINISHED'}
    lines = preferences.environment_report.splitlines()
    assert lines[0].startswith("meshformer_core") and lines[-1] == "ok"
    assert any(line.split()[:1] == ["scipy"] for line in lines)


def test_check_environment_with_a_missing_interpreter_says_how_to_fix_it(preferences):
    preferences.core_python = "/nonexistent/python3"
    bpy.ops.meshformer.check_environment()
    assert "not found: /nonexistent/python3" in preferences.environment_report
    assert "Blender's own Python" in preferences.environment_report


def test_interpreter_order(preferences, module, monkeypatch):
    """The preference, else $MESHFORMER_CORE_PYTHON, else Blender's own Python with the
    extension's wheels (the folder Blender's extension system installs them into)."""
    monkeypatch.setenv("MESHFORMER_CORE_PYTHON", "/opt/core/bin/python")
    preferences.core_python = "/usr/local/bin/python3.12"
    assert (module.core_python(), module.core_python().paths) == ("/usr/local/bin/python3.12", ())
    preferences.core_python = ""
    assert (module.core_python(), module.core_python().paths) == ("/opt/core/bin/python", ())
    monkeypatch.delenv("MESHFORMER_CORE_PYTHON")
    wheels = module.wheels_folder()
    assert wheels == os.path.join(bpy.utils.user_resource('EXTENSIONS'), ".local", "lib",
                                  f"python{sys.version_info[0]}.{sys.version_info[1]}",
                                  "site-packages")
    os.makedirs(wheels, exist_ok=True)
    assert module.core_python() == sys.executable and module.core_python().paths == (wheels,)
    assert module.interpreter_source() == "Blender's own Python with the extension's packages"
    # The job folder is the extension's user folder.
    assert module.job_root() == bpy.utils.extension_path_user(PACKAGE, path="jobs")


def test_engine_check_says_what_is_wrong_and_how_to_fix_it(preferences, module, fake_core):
    assert module.engine_availability("fit", wait=True).ok  # the suite's core interpreter
    preferences.weights = ""
    answer = module.engine_availability("network", wait=True)
    assert not answer.ok and "needs trained weights" in answer.reason
    assert "Network Weights" in answer.fix
    preferences.core_python = fake_core("crash")
    answer = module.engine_availability("fit", wait=True)
    assert not answer.ok and "cannot run the core: ModuleNotFoundError" in answer.reason
    assert "leave Core Python empty" in answer.fix
    # Chosen as a preference, Blender's own Python runs without the extension's wheels.
    preferences.core_python = sys.executable
    answer = module.engine_availability("fit", wait=True)
    if importlib.util.find_spec("scipy") is None:  # the bpy environments (.venv has them all)
        assert not answer.ok and "lacks scipy, PIL, trimesh, xatlas" in answer.reason
        assert "reinstall" not in answer.fix  # a chosen interpreter: install into it
    else:
        assert answer.ok


def _network_stand_in(script):
    """A command standing in for pip: runs `script` with TARGET set to the install folder."""
    return lambda target: [sys.executable, "-c", f"TARGET = {target!r}\n{script}"]


FAKE_TORCH = ("import os\nos.makedirs(os.path.join(TARGET, 'torch'))\n"
              "open(os.path.join(TARGET, 'torch', '__init__.py'), 'w').write("
              "'__version__ = \"0.0-test\"')\nprint('Successfully installed torch-0.0')")


def test_network_install_becomes_part_of_blenders_python_only_once_complete(
        module, environment, workflow, monkeypatch):
    monkeypatch.delenv("MESHFORMER_CORE_PYTHON", raising=False)
    folder = module.network_folder()
    try:
        steps = environment.network_install_steps(sys.executable, folder, "CPU",
                                                  _network_stand_in(FAKE_TORCH), 0.05)
        assert workflow.run_blocking(steps, lambda progress: None) == folder
        assert environment.network_complete(folder) and not os.path.exists(folder + ".partial")
        assert folder in module.core_python().paths
        # A failing reinstall keeps the working install.
        steps = environment.network_install_steps(sys.executable, folder, "CPU",
                                                  _network_stand_in("raise SystemExit(3)"), 0.05)
        with pytest.raises(environment.JobError, match="Installing the network engine failed"):
            workflow.run_blocking(steps, lambda progress: None)
        assert environment.network_complete(folder) and not os.path.exists(folder + ".partial")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    assert folder not in module.core_python().paths


def test_cancelled_network_install_leaves_nothing(module, environment, monkeypatch):
    folder = module.network_folder()
    steps = environment.network_install_steps(
        sys.executable, folder, "CPU",
        _network_stand_in("import os, time\nos.makedirs(os.path.join(TARGET, 'torch'))\n"
                          "time.sleep(60)"), 0.05)
    for _ in range(20):
        next(steps)  # pip runs, half of torch is in the partial folder
    assert os.path.isdir(folder + ".partial")
    steps.close()  # what Cancel does
    assert not os.path.exists(folder + ".partial") and not os.path.exists(folder)
    assert folder not in module.core_python().paths


def test_network_install_command_takes_the_chosen_pytorch_build(environment):
    cpu = environment.network_install_command("/b/python", "/t", "CPU")
    cuda = environment.network_install_command("/b/python", "/t", "CUDA")
    assert cpu[:4] == ["/b/python", "-m", "pip", "install"] and "--target" in cpu
    assert "https://download.pytorch.org/whl/cpu" in cpu and cpu[-1] == "torch>=2.4"
    assert "https://download.pytorch.org/whl/cu128" in cuda
    for build in environment.NETWORK_BUILDS.values():
        assert "GB" in build.size
