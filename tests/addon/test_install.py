"""The built zip, installed as a new user would (install_generate.py): into a fresh Blender user
folder, with no other interpreter and no MESHFORMER_CORE_PYTHON, and a mesh generated from a
primitive on Blender's own Python with the extension's wheels. `./run tests` runs this under
every supported Blender (bpy 4.2, 4.5, 5.0 and 5.2)."""

import json
import os
import subprocess
import sys
import zipfile

import pytest

from conftest import TESTS_DIR
from test_packaging import build_script

PLATFORM = "linux-x64"  # the platform these tests run on


@pytest.fixture(scope="session")
def built_zip(tmp_path_factory):
    """This platform's zip: $MESHFORMER_TEST_ZIP (`./run tests` builds it once for all Blender
    versions), else built now (the wheels come from build/wheels/ or PyPI)."""
    given = os.environ.get("MESHFORMER_TEST_ZIP")
    if given:
        return given
    return build_script().build(str(tmp_path_factory.mktemp("dist")), (PLATFORM,))[PLATFORM]


def test_zip_ships_the_addon_the_core_and_this_platforms_wheels_only(built_zip):
    archive = zipfile.ZipFile(built_zip)
    names = archive.namelist()
    assert {"blender_manifest.toml", "__init__.py", "addon/__init__.py", "addon/render.py",
            "addon/batch.py", "meshformer_core/shared/protocol.py",
            "meshformer_core/pipeline.py"} <= set(names)
    assert not [name for name in names if name.startswith(("tests/", "benchmarks/", "scripts/",
                                                           ".venv", "docs/", "build/"))]
    assert not [name for name in names if "__pycache__" in name]
    wheels = sorted(os.path.basename(name) for name in names if name.startswith("wheels/"))
    packages = {(name.split("-")[0].lower(), name.split("-")[2]) for name in wheels}
    for package in ("scipy", "pillow", "xatlas"):  # compiled: one wheel per Python
        assert {(package, "cp311"), (package, "cp313")} <= packages, wheels
    assert ("trimesh", "py3") in packages and not [n for n in wheels if n.startswith("numpy")]
    assert not [name for name in wheels if "win_" in name or "macosx" in name]
    manifest = archive.read("blender_manifest.toml").decode()
    assert 'platforms = ["linux-x64"]' in manifest and all(name in manifest for name in wheels)


def test_zip_installs_into_a_fresh_blender_and_generates_from_a_primitive(built_zip, tmp_path):
    env = {key: value for key, value in os.environ.items()
           if key not in ("MESHFORMER_CORE_PYTHON", "PYTHONPATH")}
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender")
    done = subprocess.run([sys.executable, os.path.join(TESTS_DIR, "install_generate.py"),
                           built_zip], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=900)
    lines = [line for line in done.stdout.splitlines() if line.startswith("RESULT ")]
    assert lines, done.stdout[-4000:]
    result = json.loads(lines[-1][len("RESULT "):])
    if os.environ.get("MESHFORMER_TIMINGS_FILE"):  # `./run tests` lists them at the end
        with open(os.environ["MESHFORMER_TIMINGS_FILE"], "a") as stream:
            stream.write(f"Blender {result['blender']}: install {result['install_seconds']:.1f} s, "
                         "Generate " + ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds
                                                 in result["timings"].items()) + "\n")
    # The core ran on Blender's own Python, its packages from the wheels Blender installed.
    wheels = str(tmp_path / "blender" / "extensions" / ".local")
    assert result["python"] == result["executable"] == sys.executable
    assert result["available"] and result["paths"] == [result["wheels_folder"]]
    assert result["wheels_folder"].startswith(wheels)
    for module in ("scipy", "PIL", "trimesh", "xatlas"):
        assert result["origins"][module] == result["wheels_folder"], module
    assert not result["origins"]["numpy"].startswith(wheels)  # Blender's own numpy
    # A textured mesh sitting on the sphere.
    assert result["result_faces"] > 1000 and result["result_material"]
    for low, high, source_low, source_high in zip(*result["result_bounds"],
                                                  *result["source_bounds"]):
        assert abs(low - source_low) < 0.03 and abs(high - source_high) < 0.03
