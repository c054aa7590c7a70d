"""Add-on tests under the `bpy` module (run once per bpy version, each in its own environment).

Blender's user folders go to a temporary directory (set before bpy is imported), and the checkout
is enabled as a real extension: a local extension repository whose only entry links to the
repository root, so `__package__` is `bl_ext.mftests.meshformer` exactly as when installed.
The core runs in the checkout's `.venv` (or $MESHFORMER_CORE_PYTHON).
"""

import importlib
import os
import shutil
import sys
import tempfile

TEST_HOME = tempfile.mkdtemp(prefix="meshformer-addon-tests-")
os.environ["BLENDER_USER_RESOURCES"] = os.path.join(TEST_HOME, "blender")

import bpy  # noqa: E402  (after BLENDER_USER_RESOURCES)
import addon_utils  # noqa: E402  (importable once bpy is)
import pytest  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
EXTENSION_REPO = "mftests"
PACKAGE = f"bl_ext.{EXTENSION_REPO}.meshformer"
TESTS_DIR = os.path.dirname(os.path.abspath(__file__))


def _enable_checkout_as_extension():
    repo_dir = os.path.join(TEST_HOME, "extensions")
    os.makedirs(repo_dir)
    os.symlink(REPO_ROOT, os.path.join(repo_dir, "meshformer"))
    bpy.context.preferences.extensions.repos.new(
        name=EXTENSION_REPO, module=EXTENSION_REPO, custom_directory=repo_dir, source='USER')
    module = addon_utils.enable(PACKAGE, default_set=True, handle_error=None)
    assert module is not None, "the add-on did not enable"
    return module


ADDON_MODULE = _enable_checkout_as_extension()


@pytest.fixture(scope="session")
def addon():
    """The enabled add-on's root module (`bl_ext.mftests.meshformer`)."""
    return ADDON_MODULE


@pytest.fixture
def api(addon):
    return importlib.import_module(f"{PACKAGE}.addon.api")


@pytest.fixture(autouse=True)
def empty_scene():
    """Each test starts from an empty file."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield


@pytest.fixture
def job_folder(tmp_path, addon):
    """The add-on's job folder for this test."""
    folder = tmp_path / "jobs"
    folder.mkdir()
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    prefs.job_folder = str(folder)
    yield folder
    prefs.job_folder = ""


@pytest.fixture
def fake_core(tmp_path):
    """fake_core(mode) -> an executable that stands in for the core's interpreter
    (see fake_core.py for the modes)."""
    def make(mode):
        path = tmp_path / f"fake-python-{mode}"
        path.write_text(f'#!/bin/sh\nexec "{sys.executable}" "{TESTS_DIR}/fake_core.py" '
                        f'{mode} "$@"\n')
        path.chmod(0o755)
        return str(path)
    return make


def add_suzanne(location=(0.3, -0.2, 0.5), smooth=True):
    bpy.ops.mesh.primitive_monkey_add(location=location)
    obj = bpy.context.active_object
    if smooth:
        for polygon in obj.data.polygons:
            polygon.use_smooth = True
    return obj


_session_status = {}


def pytest_sessionfinish(session, exitstatus):
    _session_status["exit"] = int(exitstatus)
    shutil.rmtree(TEST_HOME, ignore_errors=True)


def pytest_unconfigure(config):
    # bpy 4.2 can crash while the interpreter shuts down after a passing session; end the process
    # here, after pytest has reported, with pytest's own exit status.
    if bpy.app.version < (4, 3, 0) and "exit" in _session_status:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_session_status["exit"])


def jobs_left(folder):
    """The job folders left in job root `folder` (its logs folder aside)."""
    return sorted(name for name in os.listdir(folder) if name != "logs")
