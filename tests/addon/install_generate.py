"""Install the built extension zip into a fresh Blender and generate a mesh from a primitive
through the add-on's API, as a new user would: nothing else installed, no MESHFORMER_CORE_PYTHON,
the core on Blender's own Python with the extension's wheels. Used by test_install.py and for
docs/BENCHMARKS.md's install and Generate timings:

    env -u MESHFORMER_CORE_PYTHON BLENDER_USER_RESOURCES=$(mktemp -d) \\
        .venv-bpy52/bin/python tests/addon/install_generate.py dist/meshformer-0.1.0-linux_x64.zip

Prints one line `RESULT {json}`: the install time, Generate's timings (render, core, import)
and the core's CPU time, the interpreter and where its packages came from, and the source's and the result's bounds.
"""

import importlib
import json
import os
import resource
import sys
import time

import bpy

PACKAGE = "bl_ext.user_default.meshformer"
# The primitive: an ico sphere off the origin (the result must land on it).
SPHERE_RADIUS = 0.5
SPHERE_LOCATION = (0.3, -0.2, 0.4)
# Generate's options for this check: the panel's defaults but the fast preset.
GENERATE_OPTIONS = {"preset": "fast"}


def bounds(obj):
    """(min corner, max corner) of `obj`'s world-space vertices."""
    points = [obj.matrix_world @ vertex.co for vertex in obj.data.vertices]
    return ([min(p[i] for p in points) for i in range(3)],
            [max(p[i] for p in points) for i in range(3)])


def main(zip_path):
    started = time.perf_counter()
    installed = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    install_seconds = time.perf_counter() - started
    assert installed == {'FINISHED'}, installed
    assert PACKAGE in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
    api = importlib.import_module(f"{PACKAGE}.addon.api")
    preferences = importlib.import_module(f"{PACKAGE}.addon.preferences")
    environment = importlib.import_module(f"{PACKAGE}.addon.environment")

    python = preferences.core_python()
    availability = preferences.engine_availability("fit", wait=True)
    report, output = environment.doctor_report(python)
    assert report is not None, output

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=SPHERE_RADIUS,
                                          location=SPHERE_LOCATION)
    sphere = bpy.context.active_object
    children_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = api.generate([sphere], report=lambda progress: None, **GENERATE_OPTIONS)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {
        "blender": bpy.app.version_string,
        "install_seconds": install_seconds,
        "timings": dict(result["meshformer_timings"]),
        # CPU seconds of the core's process (its only child during Generate): less sensitive
        # than wall time to a machine shared with other jobs.
        "core_cpu_seconds": (children.ru_utime + children.ru_stime
                             - children_before.ru_utime - children_before.ru_stime),
        "python": str(python),
        "executable": sys.executable,
        "paths": list(python.paths),
        "wheels_folder": preferences.wheels_folder(),
        "available": availability.ok,
        "origins": report["origins"],
        "versions": report["required"],
        "source_bounds": bounds(sphere),
        "result_bounds": bounds(result),
        "result_faces": len(result.data.polygons),
        "result_material": bool(result.active_material),
    }


if __name__ == "__main__":
    print("RESULT " + json.dumps(main(os.path.abspath(sys.argv[1]))), flush=True)
    # bpy 4.2 can crash while Python shuts down after a render (docs/ADDON.md): end here.
    os._exit(0)
