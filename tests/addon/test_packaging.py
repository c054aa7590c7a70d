import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest

from conftest import PACKAGE, REPO_ROOT


def _build_script():
    spec = importlib.util.spec_from_file_location(
        "build_extension", os.path.join(REPO_ROOT, "scripts", "build_extension.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def built_zip(tmp_path_factory):
    return _build_script().build(str(tmp_path_factory.mktemp("dist")))


def test_manifest_passes_blenders_rules():
    ok, output = _build_script().validate()
    assert ok, output
    with open(os.path.join(REPO_ROOT, "blender_manifest.toml"), "rb") as stream:
        manifest = tomllib.load(stream)
    assert manifest["id"] == "meshformer" and manifest["blender_version_min"] == "4.2.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert "files" in manifest["permissions"]


def test_blenders_validator_rejects_a_broken_manifest(tmp_path):
    """The validation above is Blender's, not a formality: a too-long tagline fails it."""
    shutil.copy(os.path.join(REPO_ROOT, "__init__.py"), tmp_path)
    with open(os.path.join(REPO_ROOT, "blender_manifest.toml")) as stream:
        text = stream.read()
    text = text.replace('tagline = "', 'tagline = "' + "A very long tagline " * 4)
    (tmp_path / "blender_manifest.toml").write_text(text)
    tool = _build_script().extension_tool()
    done = subprocess.run([sys.executable, tool, "validate", str(tmp_path)],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert done.returncode != 0 and "tagline" in done.stdout


def test_zip_ships_the_addon_and_the_core_only(built_zip):
    names = zipfile.ZipFile(built_zip).namelist()
    assert {"blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/render.py",
            "meshformer_core/protocol.py", "meshformer_core/pipeline.py"} <= set(names)
    assert not [name for name in names if name.startswith(("tests/", "benchmarks/", "scripts/",
                                                           ".venv", "docs/"))]
    assert not [name for name in names if "__pycache__" in name]


def test_core_requirements_match_pyproject(addon):
    environment = importlib.import_module(f"{PACKAGE}.addon.environment")
    with open(os.path.join(REPO_ROOT, "pyproject.toml"), "rb") as stream:
        dependencies = tomllib.load(stream)["project"]["dependencies"]
    assert list(environment.CORE_REQUIREMENTS) == dependencies


INSTALL_SCRIPT = """
import sys
import bpy
result = bpy.ops.extensions.package_install_files(
    filepath=sys.argv[1], repo="user_default", enable_on_install=True)
package = "bl_ext.user_default.meshformer"
assert result == {"FINISHED"}, result
assert package in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
assert hasattr(bpy.types, "MESHFORMER_OT_generate") and hasattr(bpy.types.Scene, "meshformer")
prefs = bpy.context.preferences.addons[package].preferences
print("JOBS", bpy.utils.extension_path_user(package, path="jobs"))
print("INSTALLED OK")
"""


def test_built_zip_installs_into_a_fresh_blender(built_zip, tmp_path):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "blender"))
    done = subprocess.run([sys.executable, "-c", INSTALL_SCRIPT, built_zip], env=env,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=120)
    assert "INSTALLED OK" in done.stdout, done.stdout[-3000:]
    installed = tmp_path / "blender" / "extensions" / "user_default" / "meshformer"
    assert (installed / "addon" / "workflow.py").is_file()
    assert (installed / "meshformer_core" / "protocol.py").is_file()
