"""Reconstruct every mesh file and .blend in a folder, headless.

    blender -b --python scripts/batch.py -- --input DIR --out DIR [--shard K/N] [options]
    python scripts/batch.py --input DIR --out DIR ...          (with the `bpy` module installed)

Each input FILE gets OUT/FILE/ with the core's outputs (mesh.glb, mesh.obj, albedo.png,
normal.png, report.json). An input whose OUT/FILE/mesh.glb exists is skipped, so a rerun resumes
where the last one stopped (the core writes its folder atomically). A failure is logged to
OUT/failures.log and the batch goes on; the exit status is 1 when any input failed. `--shard K/N`
(0 <= K < N) takes every N-th input of the sorted list starting at the K-th, so N machines of a
render farm or a job array split one folder. A summary table ends the run.

The add-on is loaded from this checkout; the core runs with --python, $MESHFORMER_CORE_PYTHON or
the checkout's .venv.
"""

import argparse
import importlib.util
import os
import sys
import time
import traceback

import bpy

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MESH_IMPORTERS = {
    ".obj": lambda path: bpy.ops.wm.obj_import(filepath=path),
    ".ply": lambda path: bpy.ops.wm.ply_import(filepath=path),
    ".stl": lambda path: bpy.ops.wm.stl_import(filepath=path),
    ".glb": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".gltf": lambda path: bpy.ops.import_scene.gltf(filepath=path),
    ".fbx": lambda path: bpy.ops.import_scene.fbx(filepath=path),
}
INPUT_EXTENSIONS = tuple(MESH_IMPORTERS) + (".blend",)


def load_addon_api():
    """The add-on's API module, loaded from this checkout as package `meshformer`."""
    if "meshformer" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "meshformer", os.path.join(REPO_ROOT, "__init__.py"),
            submodule_search_locations=[REPO_ROOT])
        package = importlib.util.module_from_spec(spec)
        sys.modules["meshformer"] = package
        spec.loader.exec_module(package)
    from meshformer.addon import api

    return api


def parse_shard(text):
    try:
        k, n = (int(part) for part in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bad shard {text!r}: write it as K/N, e.g. 0/4")
    if not 0 <= k < n:
        raise argparse.ArgumentTypeError(f"bad shard {text!r}: need 0 <= K < N")
    return k, n


def parse_args(argv):
    parser = argparse.ArgumentParser(prog="batch.py", description=__doc__.splitlines()[0])
    parser.add_argument("--input", required=True, help="folder of mesh files and .blend files")
    parser.add_argument("--out", required=True, help="output folder (one subfolder per input)")
    parser.add_argument("--shard", type=parse_shard, default=(0, 1), metavar="K/N")
    parser.add_argument("--preset", default="default", choices=("fast", "default", "high"))
    parser.add_argument("--resolution", type=int, default=320)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--lighting", default="FLAT", choices=("FLAT", "SCENE"))
    parser.add_argument("--texture-size", type=int, default=1024)
    parser.add_argument("--no-enhance", action="store_true")
    parser.add_argument("--enhance-strength", type=float, default=0.9)
    parser.add_argument("--python", default="", help="the core's interpreter")
    parser.add_argument("--threads", type=int, default=0, help="core CPU threads (0: all)")
    return parser.parse_args(argv)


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


def load_objects(path):
    """Open `path` in a fresh empty scene; returns its visible mesh objects."""
    if path.lower().endswith(".blend"):
        bpy.ops.wm.open_mainfile(filepath=path, load_ui=False)
    else:
        bpy.ops.wm.read_homefile(use_empty=True)
        MESH_IMPORTERS[os.path.splitext(path)[1].lower()](path)
    objects = [obj for obj in bpy.context.scene.objects
               if obj.type == 'MESH' and obj.visible_get() and len(obj.data.polygons) > 0]
    if not objects:
        raise ValueError(f"no mesh with faces could be read from {path}")
    return objects


def stage_printer(name):
    last = {"stage": None}

    def report(progress):
        if progress.stage != last["stage"]:
            last["stage"] = progress.stage
            print(f"[{name}] {progress.stage} ({progress.fraction * 100:.0f}%)", flush=True)
    return report


def reconstruct_one(api, path, out_dir, args):
    objects = load_objects(path)
    return api.reconstruct(
        objects, out_dir, report=stage_printer(os.path.basename(path)), preset=args.preset,
        resolution=args.resolution, samples=args.samples, lighting=args.lighting,
        texture_size=args.texture_size, enhance=not args.no_enhance,
        enhance_strength=args.enhance_strength, python=args.python, threads=args.threads)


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


def main(argv):
    args = parse_args(argv)
    api = load_addon_api()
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
            result = reconstruct_one(api, os.path.join(os.path.abspath(args.input), name),
                                     out_dir, args)
        except (api.JobError, ValueError, RuntimeError) as error:  # bad input, failed import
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


if __name__ == "__main__":
    status = main(script_arguments())
    if bpy.app.version < (4, 3, 0):  # bpy 4.2 may crash while the interpreter shuts down
        sys.stdout.flush()
        os._exit(status)
    sys.exit(status)
