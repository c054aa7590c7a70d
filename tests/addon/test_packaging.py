import importlib.util
import os
import shutil
import subprocess
import sys
import tomllib

from conftest import PACKAGE, REPO_ROOT


def build_script():
    """scripts/build_extension.py as a module."""
    spec = importlib.util.spec_from_file_location(
        "build_extension", os.path.join(REPO_ROOT, "scripts", "build_extension.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_manifest_passes_blenders_rules():
    ok, output = build_script().validate()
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
    tool = build_script().extension_tool()
    done = subprocess.run([sys.executable, tool, "validate", str(tmp_path)],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert done.returncode != 0 and "tagline" in done.stdout


def _pyproject():
    with open(os.path.join(REPO_ROOT, "pyproject.toml"), "rb") as stream:
        return tomllib.load(stream)["project"]


def _requirement_lines(name):
    with open(os.path.join(REPO_ROOT, name)) as stream:
        return [line.strip() for line in stream if line.strip() and not line.startswith("#")]


def test_the_wheels_are_the_core_dependencies_but_numpy():
    """requirements-wheels.txt pins exactly pyproject's dependencies, less numpy (Blender's own),
    each within pyproject's range."""
    from packaging.requirements import Requirement

    core = {Requirement(line).name: Requirement(line) for line in _pyproject()["dependencies"]}
    pinned = [Requirement(line) for line in _requirement_lines("requirements-wheels.txt")]
    assert sorted(r.name for r in pinned) == sorted(set(core) - {"numpy"})
    for requirement in pinned:
        (version,) = [spec.version for spec in requirement.specifier if spec.operator == "=="]
        assert core[requirement.name].specifier.contains(version), requirement
    assert core["numpy"].specifier.contains("1.26.4") and core["numpy"].specifier.contains("2.5.5")
    assert not [name for name in core if name == "torch"]


def test_network_requirements_match_pyproject(addon):
    environment = importlib.import_module(f"{PACKAGE}.addon.environment")
    assert list(environment.NETWORK_REQUIREMENTS) == _pyproject()["optional-dependencies"]["network"]
