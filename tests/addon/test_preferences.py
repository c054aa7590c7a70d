import importlib
import os

import bpy
import pytest

from conftest import PACKAGE, REPO_ROOT


@pytest.fixture
def preferences(addon):
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    yield prefs
    prefs.core_python = prefs.environment_report = ""


def test_check_environment_shows_the_doctors_answer(preferences):
    assert bpy.ops.meshformer.check_environment() == {'FINISHED'}
    lines = preferences.environment_report.splitlines()
    assert lines[0].startswith("meshformer_core") and lines[-1] == "ok"
    assert any(line.split()[:1] == ["torch"] for line in lines)


def test_check_environment_with_a_missing_interpreter_says_how_to_fix_it(preferences):
    preferences.core_python = "/nonexistent/python3"
    bpy.ops.meshformer.check_environment()
    assert "not found: /nonexistent/python3" in preferences.environment_report
    assert "Create Environment" in preferences.environment_report


def test_default_interpreter_order(addon, monkeypatch):
    module = importlib.import_module(f"{PACKAGE}.addon.preferences")
    monkeypatch.setenv("MESHFORMER_CORE_PYTHON", "/opt/core/bin/python")
    assert module.default_python() == "/opt/core/bin/python"
    monkeypatch.delenv("MESHFORMER_CORE_PYTHON")
    # Running from a checkout: its .venv (through the extension's link to the checkout).
    chosen = module.default_python()
    assert os.path.basename(chosen) == "python"
    assert os.path.realpath(os.path.dirname(chosen)) == os.path.join(REPO_ROOT, ".venv", "bin")
    # The job folder is the extension's user folder.
    assert module.job_root() == bpy.utils.extension_path_user(PACKAGE, path="jobs")
