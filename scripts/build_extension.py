"""Build the installable extension zips into dist/, one per platform, with Blender's own extension
tool (`blender_ext.py build --split-platforms`), validating the manifest first. Each zip holds the
add-on, the core and the fit engine's packages as wheels (requirements-wheels.txt) for the Pythons
of Blender 4.2-5.2, so that the core runs on Blender's own Python with nothing to install.

The wheels are fetched from PyPI with `pip download --only-binary=:all:` at build time (never at
run time) into build/wheels/, a cache kept between builds. Runs with any Python that has the `bpy`
module (for the extension tool) and pip:

    .venv/bin/python scripts/build_extension.py [--output-dir dist] [--platform linux-x64 ...]
"""

import argparse
import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WHEEL_REQUIREMENTS = os.path.join(REPO_ROOT, "requirements-wheels.txt")
WHEEL_CACHE = os.path.join(REPO_ROOT, "build", "wheels")

# Blender's platform names -> pip's `--platform` tags. pip also accepts older releases of each tag
# (macosx_12_0 takes macosx_11_0 and 10_x wheels, manylinux_2_28 takes manylinux_2_17 when it is
# listed). Blender 4.2+ needs glibc 2.28 on Linux; scipy's arm64 wheels need macOS 12.
PLATFORMS = {
    "linux-x64": ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64"),
    "windows-x64": ("win_amd64",),
    "macos-arm64": ("macosx_12_0_arm64",),
    "macos-x64": ("macosx_12_0_x86_64",),
}
# The Pythons of the Blender releases the extension supports: 3.11 (Blender 4.2-5.0) and 3.13
# (Blender 5.1+).
PYTHON_VERSIONS = ("3.11", "3.13")
# The source paths the stage copies (the manifest's [build] rules then filter them once more).
SOURCES = ("__init__.py", "addon", "meshformer_core")


def extension_tool():
    """The path of Blender's `blender_ext.py` inside the installed bpy module."""
    import bpy

    return os.path.join(bpy.utils.resource_path("LOCAL"), "scripts", "addons_core", "bl_pkg",
                        "cli", "blender_ext.py")


def run_tool(*args):
    return subprocess.run([sys.executable, extension_tool(), *args], cwd=REPO_ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def validate(folder=REPO_ROOT):
    """(ok, output) of `blender_ext.py validate` on `folder` (default: the repository root)."""
    done = run_tool("validate", folder)
    return done.returncode == 0, done.stdout


def fetch_wheels(platform, cache=WHEEL_CACHE):
    """The wheel files of requirements-wheels.txt for Blender platform `platform` and every
    Python of PYTHON_VERSIONS, downloaded with pip into `cache/<platform>-<python>/` unless a
    previous build fetched them for the same requirements. Raises SystemExit with pip's output
    when a wheel is missing on PyPI."""
    with open(WHEEL_REQUIREMENTS, "rb") as stream:
        want = hashlib.sha256(stream.read()).hexdigest()
    wheels = []
    for python in PYTHON_VERSIONS:
        folder = os.path.join(cache, f"{platform}-{python}")
        stamp = os.path.join(folder, ".requirements.sha")
        if not (os.path.isfile(stamp) and open(stamp).read() == want):
            shutil.rmtree(folder, ignore_errors=True)
            command = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check",
                       "--quiet", "--no-deps", "--only-binary=:all:", "--implementation", "cp",
                       "--python-version", python, "--dest", folder, "-r", WHEEL_REQUIREMENTS]
            for tag in PLATFORMS[platform]:
                command += ["--platform", tag]
            print(f"fetching the wheels for {platform}, Python {python}", file=sys.stderr)
            done = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True)
            if done.returncode != 0:
                raise SystemExit(f"pip could not fetch the wheels for {platform}, Python "
                                 f"{python}:\n{done.stdout}")
            with open(stamp, "w") as stream:
                stream.write(want)
        wheels += sorted(os.path.join(folder, name) for name in os.listdir(folder)
                         if name.endswith(".whl"))
    return wheels


def staged_manifest(platforms, wheel_names):
    """The repository's manifest text with `platforms` and `wheels` (paths under ./wheels/) added
    as top-level keys, before its first table."""
    with open(os.path.join(REPO_ROOT, "blender_manifest.toml")) as stream:
        text = stream.read()
    keys = ("platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]\n"
            "wheels = [\n" + "".join(f'  "./wheels/{name}",\n' for name in wheel_names) + "]\n\n")
    first_table = re.search(r"^\[", text, re.MULTILINE).start()
    return text[:first_table] + keys + text[first_table:]


def build(output_dir, platforms=tuple(PLATFORMS), cache=WHEEL_CACHE):
    """Validate, fetch the wheels and build one zip per platform; returns {platform: zip path}
    (raises SystemExit with the tool's or pip's output)."""
    ok, output = validate()
    if not ok:
        raise SystemExit(f"manifest invalid:\n{output}")
    unknown = sorted(set(platforms) - set(PLATFORMS))
    if unknown:
        raise SystemExit(f"unknown platform(s) {', '.join(unknown)}: use {', '.join(PLATFORMS)}")
    os.makedirs(output_dir, exist_ok=True)
    os.makedirs(os.path.dirname(cache), exist_ok=True)
    stage = tempfile.mkdtemp(prefix="stage-", dir=os.path.dirname(cache))
    try:
        os.makedirs(os.path.join(stage, "wheels"))
        names = set()
        for platform in platforms:
            for wheel in fetch_wheels(platform, cache):
                names.add(os.path.basename(wheel))
                target = os.path.join(stage, "wheels", os.path.basename(wheel))
                if not os.path.exists(target):
                    shutil.copyfile(wheel, target)
        for source in SOURCES:
            path = os.path.join(REPO_ROOT, source)
            if os.path.isdir(path):
                shutil.copytree(path, os.path.join(stage, source),
                                ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            else:
                shutil.copyfile(path, os.path.join(stage, source))
        with open(os.path.join(stage, "blender_manifest.toml"), "w") as stream:
            stream.write(staged_manifest(platforms, sorted(names)))
        done = run_tool("build", "--source-dir", stage, "--output-dir", output_dir,
                        "--split-platforms")
        if done.returncode != 0:
            raise SystemExit(f"build failed:\n{done.stdout}")
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    with open(os.path.join(REPO_ROOT, "blender_manifest.toml"), "rb") as stream:
        manifest = tomllib.load(stream)
    return {platform: os.path.join(output_dir, f"{manifest['id']}-{manifest['version']}-"
                                               f"{platform.replace('-', '_')}.zip")
            for platform in platforms}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default=os.path.join(REPO_ROOT, "dist"))
    parser.add_argument("--platform", action="append", choices=sorted(PLATFORMS),
                        help="build only this platform's zip (repeatable; default: all)")
    args = parser.parse_args(argv)
    zips = build(os.path.abspath(args.output_dir), tuple(args.platform or PLATFORMS))
    for platform, path in zips.items():
        print(f"{path}  ({os.path.getsize(path) / 1e6:.1f} MB, {platform})")


if __name__ == "__main__":
    main()
