"""Build the installable extension zip into dist/ with Blender's own extension tool (validating
the manifest first). Runs with any Python that has the `bpy` module:

    .venv/bin/python scripts/build_extension.py [--output-dir dist]
"""

import argparse
import os
import subprocess
import sys
import tomllib

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def extension_tool():
    """The path of Blender's `blender_ext.py` inside the installed bpy module."""
    import bpy

    return os.path.join(bpy.utils.resource_path("LOCAL"), "scripts", "addons_core", "bl_pkg",
                        "cli", "blender_ext.py")


def run_tool(*args):
    return subprocess.run([sys.executable, extension_tool(), *args], cwd=REPO_ROOT,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def validate():
    """(ok, output) of `blender_ext.py validate` on the repository root."""
    done = run_tool("validate", REPO_ROOT)
    return done.returncode == 0, done.stdout


def build(output_dir):
    """Validate and build; returns the zip's path (raises SystemExit with the tool's output)."""
    ok, output = validate()
    if not ok:
        raise SystemExit(f"manifest invalid:\n{output}")
    os.makedirs(output_dir, exist_ok=True)
    done = run_tool("build", "--source-dir", REPO_ROOT, "--output-dir", output_dir)
    if done.returncode != 0:
        raise SystemExit(f"build failed:\n{done.stdout}")
    with open(os.path.join(REPO_ROOT, "blender_manifest.toml"), "rb") as stream:
        manifest = tomllib.load(stream)
    return os.path.join(output_dir, f"{manifest['id']}-{manifest['version']}.zip")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", default=os.path.join(REPO_ROOT, "dist"))
    args = parser.parse_args(argv)
    print(build(os.path.abspath(args.output_dir)))


if __name__ == "__main__":
    main()
