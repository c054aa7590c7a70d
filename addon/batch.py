"""Reconstruct every mesh file and .blend in a folder, headless (ships inside the extension).

    blender -b --python EXTENSION/addon/batch.py -- --input DIR --out DIR [options]
    blender -b --python-expr "from bl_ext.user_default.meshformer.addon import batch; batch.run()" -- --input DIR --out DIR [options]
    python EXTENSION/addon/batch.py --input DIR --out DIR ...   (with the `bpy` module installed)

(EXTENSION: the installed extension's folder, e.g. ~/.config/blender/4.2/extensions/user_default/
meshformer, or a checkout.) Each input FILE gets OUT/FILE/ with the core's outputs (mesh.glb,
mesh.obj, albedo.png, normal.png, report.json). An input whose OUT/FILE/mesh.glb exists is
skipped, so a rerun resumes where the last one stopped (the core writes its folder atomically).
A failure is logged to OUT/failures.log and the batch goes on; the exit status is 1 when any
input failed, 2 for bad arguments. `--shard K/N` (0 <= K < N) takes every N-th input of the
sorted list starting at the K-th, so N machines of a render farm or a job array split one folder.
For a .blend, `--objects A,B` or `--collection NAME` choose what is reconstructed (default: every
visible object with a surface, instances included). A summary table ends the run.
"""

import argparse
import importlib.util
import os
import sys
import time
import traceback

import bpy

MESH_IMPORTERS = {
    ".obj": lambda path: bpy.ops.wm.obj_import(filepath=path),
    ".ply": lambda path: bpy.ops.wm.ply_import(filepath=path),
    ".stl": lambda path: bpy.ops.wm.stl_import(filepath=path),
    ".glb": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".gltf": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".fbx": lambda path: bpy.ops.import_scene.fbx(filepath=path),
}
INPUT_EXTENSIONS = tuple(MESH_IMPORTERS) + (".blend",)
EXIT_BAD_ARGUMENTS = 2


class InputProblem(ValueError):
    """An input that cannot be reconstructed as asked (logged; the batch goes on)."""


def parse_shard(text):
    try:
        k, n = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad shard {text!r}: write it as K/N, e.g. 0/4")
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f"bad shard {text!r}: need 0 <= K < N")
    return k, n


def build_parser():
    from ..meshformer_core.shared import layout
    from . import render, workflow

    parser = argparse.ArgumentParser(prog="batch.py", description=__doc__.splitlines()[0])
    parser.add_argument("--input", required=True, help="folder of mesh files and .blend files")
    parser.add_argument("--out", required=True, help="output folder (one subfolder per input)")
    parser.add_argument("--shard", type=parse_shard, default=(0, 1), metavar="K/N")
    parser.add_argument("--objects", default="",
                        help="for .blend inputs: comma-separated object names to reconstruct")
    parser.add_argument("--collection", default="",
                        help="for .blend inputs: reconstruct the objects of this collection")
    parser.add_argument("--preset", default="default", choices=workflow.PRESETS)
    parser.add_argument("--engine", default="fit", choices=workflow.ENGINES)
    parser.add_argument("--weights", default="", help="checkpoint of the network engines")
    parser.add_argument("--views", type=int, default=6, choices=layout.VIEW_COUNTS,
                        help="rendered views per input")
    parser.add_argument("--camera", default="PERSPECTIVE", choices=render.CAMERA_MODELS,
                        help="projection of the rendered views")
    parser.add_argument("--resolution", type=int, default=320)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--lighting", default="FLAT", choices=render.LIGHTING)
    parser.add_argument("--device", default="CPU", choices=("CPU", "GPU"),
                        help="Cycles render device (GPU as set up in Cycles' preferences)")
    parser.add_argument("--texture-size", type=int, default=1024)
    parser.add_argument("--target-faces", type=int, default=0, metavar="N",
                        help="face count of the result (passed to the core's --target-faces; "
                             "refused when the core has no such option)")
    parser.add_argument("--no-enhance", action="store_true")
    parser.add_argument("--enhance-strength", type=float, default=0.9)
    parser.add_argument("--python", default="", help="the core's interpreter")
    parser.add_argument("--threads", type=int, default=0, help="core CPU threads (0: all)")
    return parser


def script_arguments():
    """The arguments meant for this script: after `--` under Blender, else all of them."""
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return sys.argv[1:] if sys.argv[0].endswith(".py") else []


def inputs_of_shard(folder, shard):
    names = sorted(name for name in os.listdir(folder)
                   if name.lower().endswith(INPUT_EXTENSIONS)
                   and os.path.isfile(os.path.join(folder, name)))
    k, n = shard
    return names[k::n]


def chosen_objects(scene, object_names=(), collection_name=""):
    """The objects of `scene` to reconstruct: the named ones, or a collection's (nested ones
    included), or every visible object with a surface; an `InputProblem` naming what is
    missing."""
    from .render import surface_sources

    if object_names:
        missing = [name for name in object_names if name not in scene.objects]
        if missing:
            raise InputProblem(f"no object {', '.join(missing)} in scene {scene.name} (it has "
                               f"{', '.join(sorted(scene.objects.keys())[:8])})")
        return [scene.objects[name] for name in object_names]
    if collection_name:
        collection = bpy.data.collections.get(collection_name)
        if collection is None:
            raise InputProblem(f"no collection {collection_name} (there are "
                               f"{', '.join(sorted(bpy.data.collections.keys())[:8])})")
        return [obj for obj in collection.all_objects if obj.name in scene.objects]
    visible = [obj for obj in scene.objects if obj.visible_get()]
    found = surface_sources(visible)
    return [obj for obj in visible if obj.name in found]


def load_objects(path, object_names=(), collection_name=""):
    """Open `path` (a .blend, or a mesh file into an empty scene); returns what to reconstruct."""
    if path.lower().endswith(".blend"):
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
        objects = chosen_objects(bpy.context.scene, object_names, collection_name)
    else:
        bpy.ops.wm.read_homefile(use_empty=True)
        MESH_IMPORTERS[os.path.splitext(path)[1].lower()](path)
        objects = chosen_objects(bpy.context.scene)
    if not objects:
        raise InputProblem(f"nothing with faces could be read from {path}")
    return objects


def stage_printer(name):
    last = {"stage": None}

    def report(progress):
        if progress.stage != last["stage"]:
            last["stage"] = progress.stage
            print(f"[{name}] {progress.stage} ({progress.fraction * 100:.0f}%)", flush=True)
    return report


def reconstruct_one(path, out_dir, args):
    from . import api

    object_names = [name.strip() for name in args.objects.split(",") if name.strip()]
    objects = load_objects(path, object_names, args.collection)
    return api.reconstruct(
        objects, out_dir, report=stage_printer(os.path.basename(path)), preset=args.preset,
        engine=args.engine, weights=args.weights, view_count=args.views, camera=args.camera,
        resolution=args.resolution, samples=args.samples, lighting=args.lighting,
        device=args.device, texture_size=args.texture_size, target_faces=args.target_faces,
        enhance=not args.no_enhance, enhance_strength=args.enhance_strength,
        python=args.python, threads=args.threads)


def log_failure(out_root, name, error, with_traceback):
    """Append the failure to OUT/failures.log; returns its one-line description."""
    detail = str(error) or type(error).__name__
    with open(os.path.join(out_root, "failures.log"), "a") as stream:
        stream.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {name}: {detail}\n")
        if with_traceback:
            stream.write("".join(traceback.format_exception(error)))
    return detail


def summary_table(rows):
    header = ("input", "status", "seconds", "detail")
    widths = [max(len(str(row[i])) for row in rows + [header]) for i in range(3)]
    lines = ["  ".join(str(value).ljust(width) for value, width in zip(header, widths))
             + "  " + header[3]]
    lines.append("-" * len(lines[0]))
    for row in rows:
        lines.append("  ".join(str(value).ljust(width) for value, width in zip(row, widths))
                     + "  " + str(row[3]))
    return "\n".join(lines)


def _check_arguments(parser, args):
    """Problems that would fail every input: one message and exit 2, before anything runs."""
    from . import preferences, workflow
    from .runner import JobError, resolve_interpreter

    if not os.path.isdir(args.input):
        parser.error(f"--input {args.input} is not a folder")
    if args.objects and args.collection:
        parser.error("give --objects or --collection, not both")
    try:
        python = resolve_interpreter(args.python or preferences.core_python())
        workflow.check_options(workflow.GenerateOptions(
            preset=args.preset, engine=args.engine, weights=args.weights,
            target_faces=args.target_faces), python)
    except JobError as error:
        parser.error(f"{error.message} ({error.hint})")


def main(argv=None):
    from .runner import JobError

    parser = build_parser()
    args = parser.parse_args(script_arguments() if argv is None else argv)
    _check_arguments(parser, args)
    out_root = os.path.abspath(args.out)
    os.makedirs(out_root, exist_ok=True)
    rows = []
    names = inputs_of_shard(args.input, args.shard)
    print(f"meshformer batch: {len(names)} input(s) in shard {args.shard[0]}/{args.shard[1]}",
          flush=True)
    for name in names:
        out_dir = os.path.join(out_root, name)
        if os.path.isfile(os.path.join(out_dir, "mesh.glb")):
            rows.append((name, "skipped", "-", "already done"))
            continue
        started = time.perf_counter()
        try:
            result = reconstruct_one(os.path.join(os.path.abspath(args.input), name), out_dir,
                                     args)
        except (JobError, InputProblem, RuntimeError) as error:  # bad input, failed import
            failure = log_failure(out_root, name, error, with_traceback=False)
        except Exception as error:  # anything else: log it with its traceback and go on
            failure = log_failure(out_root, name, error, with_traceback=True)
        else:
            failure = None
        seconds = f"{time.perf_counter() - started:.1f}"
        if failure is not None:
            rows.append((name, "failed", seconds, failure))
            continue
        rows.append((name, "done", seconds, result.timing_text()))
    print(summary_table(rows) if rows else "nothing to do", flush=True)
    return 1 if any(row[1] == "failed" for row in rows) else 0


def run(argv=None):
    """`main`, then end the process with its status (argparse's exit 2 included). bpy 4.2 may
    crash while the interpreter shuts down after a render, so there the process ends at once."""
    try:
        status = main(argv)
    except SystemExit as stop:
        status = stop.code if isinstance(stop.code, int) else EXIT_BAD_ARGUMENTS
    sys.stdout.flush()
    sys.stderr.flush()
    if bpy.app.version < (4, 3, 0):
        os._exit(status)
    sys.exit(status)


def load_as_package(root):
    """This extension (the folder `root` holding addon/ and meshformer_core/) imported as
    package `meshformer`, for a run of this file as a script; returns its `addon.batch`."""
    if "meshformer" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "meshformer", os.path.join(root, "__init__.py"), submodule_search_locations=[root])
        package = importlib.util.module_from_spec(spec)
        sys.modules["meshformer"] = package
        spec.loader.exec_module(package)
    return importlib.import_module("meshformer.addon.batch")


if __name__ == "__main__":
    load_as_package(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))).run()
