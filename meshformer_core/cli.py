"""The `meshformer` command (also `python -m meshformer_core`).

Each subcommand is a thin handler over library functions. Bad input raises `InputError` anywhere
below; `main` turns it into one message (and an ``error`` event with ``--progress jsonl``) and exit
code 2. Heavy modules are imported inside the handlers so that `doctor` and argument errors stay
fast and never fail on a broken torch.
"""

import argparse
import ctypes
import json
import os
import sys
import traceback

from meshformer_core.shared import options as defaults
from meshformer_core.shared import protocol
from meshformer_core.shared.errors import InputError


def _add_progress(parser):
    parser.add_argument("--progress", choices=("jsonl", "bar", "quiet"), default="bar",
                        help="jsonl: protocol events on stdout (the add-on); bar: a progress bar "
                             "on stderr (default); quiet: nothing")


def _strength(text):
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError("must be between 0 and 1")
    return value


def _face_budget(text):
    value = int(text)
    if value != 0 and value < defaults.MIN_TARGET_FACES:
        raise argparse.ArgumentTypeError(f"must be 0 (off) or at least {defaults.MIN_TARGET_FACES}")
    return value


def _add_layout(parser, required=False):
    parser.add_argument("--layout", choices=defaults.LAYOUTS, required=required,
                        help="read a generator's own output files (docs/ARCHITECTURE.md, "
                             "'Generator layouts') instead of a view set")
    parser.add_argument("--ortho-scale", type=float, metavar="S",
                        help="with --layout: the views' width in world units, overriding the "
                             "layout's (e.g. 256 / crop_size for Wonder3D)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="meshformer", description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=0,
                        help="CPU threads for torch and numpy (default: all cores)")
    parser.add_argument("--parent-pid", type=int, default=0, metavar="PID",
                        help="exit when process PID ends (the add-on passes Blender's pid); "
                             "with --progress jsonl the parent process is watched anyway")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("reconstruct", help="view set -> enhanced, UV-textured mesh")
    p.add_argument("views", nargs="*", metavar="VIEWS",
                   help="view-set folder (transforms.json), or with --layout the generator's "
                        "files (SOURCE [NORMALS])")
    p.add_argument("-o", "--out", required=True, help="output folder (replaced on success)")
    p.add_argument("--zero123pp", nargs=2, metavar=("RGB_GRID", "NORMAL_GRID"),
                   help="read Zero123++ v1.2 grid images (= --layout zero123pp RGB NORMAL)")
    _add_layout(p)
    p.add_argument("--preset", choices=defaults.PRESETS, default=defaults.DEFAULT_PRESET)
    p.add_argument("--engine", choices=defaults.ENGINES, default=defaults.DEFAULT_ENGINE)
    p.add_argument("--weights", help="network checkpoint (engine network / network+fit)")
    p.add_argument("--texture-size", type=int, default=defaults.TEXTURE_SIZE)
    p.add_argument("--no-enhance", action="store_true", help="skip the geometry enhancement")
    p.add_argument("--enhance-strength", type=_strength, default=defaults.ENHANCE_STRENGTH,
                   help="0..1, the weight of the normal term (position weight = 1 - strength)")
    p.add_argument("--target-faces", type=_face_budget, default=0, metavar="N",
                   help="face budget: decimate the mesh to about N faces before UV and baking, "
                        "its detail kept in the normal map (default 0: every face)")
    _add_progress(p)
    p.set_defaults(handler=cmd_reconstruct)

    p = sub.add_parser("views", help="view-set tools")
    views_sub = p.add_subparsers(dest="views_command", required=True)
    q = views_sub.add_parser("import", help="a generator's output files -> a view set")
    q.add_argument("sources", nargs="+", metavar="SOURCE",
                   help="the generator's scene folder, or its colour grid [and normal grid]")
    q.add_argument("-o", "--out", required=True, help="view-set folder to write")
    _add_layout(q, required=True)
    q.set_defaults(handler=cmd_views_import)

    p = sub.add_parser("enhance", help="Nehab geometry enhancement of any mesh")
    p.add_argument("mesh")
    p.add_argument("-o", "--out", required=True, help="output mesh (.glb, .obj or .ply)")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--views", help="target normals from this view set")
    source.add_argument("--normal-map", action="store_true",
                        help="target normals from the mesh's own normal map, via its UVs")
    source.add_argument("--vertex-normals", action="store_true",
                        help="target normals stored in the file (e.g. PLY nx/ny/nz)")
    p.add_argument("--lam", type=float, default=0.1, help="position weight in (0, 1)")
    p.add_argument("--iterations", type=int, default=3,
                   help="most solves (the move directions are updated between them; it stops "
                        "earlier once they hold still)")
    p.add_argument("--subdivide", type=int, default=0, help="midpoint subdivisions first")
    _add_progress(p)
    p.set_defaults(handler=cmd_enhance)

    p = sub.add_parser("render", help="render a view set of a mesh (standard layout)")
    p.add_argument("mesh")
    p.add_argument("-o", "--out", required=True, help="view-set folder to write")
    p.add_argument("--resolution", type=int, default=defaults.RESOLUTION)
    p.add_argument("--distance", type=float, default=2.0)
    p.add_argument("--normalize", action="store_true",
                   help="first fit the mesh into a sphere of radius 0.5 at the origin")
    p.add_argument("--camera-normals", action="store_true",
                   help="write camera-space normal maps (normal_space: camera)")
    p.add_argument("--ortho-scale", type=float, metavar="S",
                   help="orthographic cameras S world units wide (Blender's ortho_scale) "
                        "instead of the 30 degree perspective ones")
    p.set_defaults(handler=cmd_render)

    p = sub.add_parser("preview", help="turntable contact sheet of a mesh")
    p.add_argument("mesh")
    p.add_argument("-o", "--out", required=True, help="PNG to write")
    p.add_argument("--views", type=int, default=8)
    p.add_argument("--size", type=int, default=256)
    p.set_defaults(handler=cmd_preview)

    p = sub.add_parser("evaluate", help="DESIGN.md's metrics of PRED against GT, as JSON")
    p.add_argument("pred")
    p.add_argument("gt")
    p.add_argument("--samples", type=int, default=100_000)
    p.add_argument("--no-colour", action="store_true")
    p.set_defaults(handler=cmd_evaluate)

    p = sub.add_parser("doctor", help="versions, threads, weights and optional pieces")
    p.add_argument("--json", action="store_true")
    p.add_argument("--weights", help="a checkpoint to check")
    p.set_defaults(handler=cmd_doctor)

    from meshformer_core.train import cli as train_cli
    train_cli.register(sub)
    return parser


def cmd_reconstruct(args) -> int:
    from meshformer_core import pipeline
    from meshformer_core.formats import layouts
    from meshformer_core.formats import viewset as views_io

    reporter = args.reporter
    reporter.progress("load", 0.0, "reading views")
    if args.zero123pp or args.layout:
        if args.zero123pp and (args.views or args.layout not in (None, "zero123pp")):
            raise InputError("--zero123pp takes the two grids and nothing else",
                             "use either --zero123pp RGB_GRID NORMAL_GRID or --layout NAME SOURCE")
        views = layouts.import_layout(args.layout or "zero123pp", args.zero123pp or args.views,
                                      args.ortho_scale)
    elif args.ortho_scale is not None:
        raise InputError("--ortho-scale applies only with --layout",
                         "a view set's transforms.json carries its own ortho_scale")
    elif len(args.views) == 1:
        views = views_io.load_view_set(args.views[0])
    else:
        raise InputError("give one view-set folder, or --layout NAME SOURCE",
                         "e.g. meshformer reconstruct my_views -o out, or meshformer reconstruct "
                         "--layout wonder3d outputs/cropsize-192-cfg1.0/owl -o out")
    options = pipeline.Options(preset=args.preset, engine=args.engine, weights=args.weights,
                               texture_size=args.texture_size, enhance=not args.no_enhance,
                               enhance_strength=args.enhance_strength,
                               target_faces=args.target_faces)
    outputs = pipeline.reconstruct(views, args.out, options, reporter)
    reporter.done(outputs)
    return protocol.EXIT_OK


def cmd_views_import(args) -> int:
    from meshformer_core.formats import layouts
    from meshformer_core.formats import viewset as views_io

    views = layouts.import_layout(args.layout, args.sources, args.ortho_scale)
    views_io.write_view_set(views, args.out)
    print(os.path.abspath(args.out))
    return protocol.EXIT_OK


def cmd_enhance(args) -> int:
    from meshformer_core import pipeline

    outputs = pipeline.enhance_file(args.mesh, args.out, views_dir=args.views,
                                    normal_map=args.normal_map,
                                    vertex_normals=args.vertex_normals, lam=args.lam,
                                    iterations=args.iterations, subdivide=args.subdivide,
                                    reporter=args.reporter)
    args.reporter.done(outputs)
    return protocol.EXIT_OK


def cmd_render(args) -> int:
    import numpy as np

    from meshformer_core import render
    from meshformer_core.formats import mesh_io
    from meshformer_core.formats import viewset as views_io
    from meshformer_core.geometry.cameras import rig
    from meshformer_core.geometry.mesh import normalized_to_sphere
    from meshformer_core.shared import layout

    if args.ortho_scale is not None and not args.ortho_scale > 0:
        raise InputError(f"--ortho-scale {args.ortho_scale} is not positive",
                         "give the width of the orthographic view in world units, e.g. 1.35")
    mesh = mesh_io.load_mesh(args.mesh)
    if args.normalize:
        mesh = normalized_to_sphere(mesh)
    c2w = layout.standard_cameras(distance=args.distance)
    intrinsics = {"ortho_scale": args.ortho_scale} if args.ortho_scale is not None \
        else {"fov_x": np.radians(layout.FOV_DEG)}
    views = render.render_view_set(mesh, rig(c2w, args.resolution, args.resolution, **intrinsics))
    views_io.write_view_set(views, args.out,
                            normal_space="camera" if args.camera_normals else "world")
    print(os.path.abspath(args.out))
    return protocol.EXIT_OK


def cmd_preview(args) -> int:
    from meshformer_core import preview
    from meshformer_core.formats import mesh_io

    preview.preview(mesh_io.load_mesh(args.mesh), args.out, views=args.views, size=args.size)
    print(os.path.abspath(args.out))
    return protocol.EXIT_OK


def cmd_evaluate(args) -> int:
    from meshformer_core import metrics
    from meshformer_core.formats import mesh_io

    scores = metrics.evaluate(mesh_io.load_mesh(args.pred), mesh_io.load_mesh(args.gt),
                              samples=args.samples, colour=not args.no_colour)
    print(json.dumps(scores, indent=2))
    return protocol.EXIT_OK


def cmd_doctor(args) -> int:
    from meshformer_core import doctor

    report = doctor.check(weights=args.weights)
    print(json.dumps(report, indent=2) if args.json else doctor.format_report(report))
    return protocol.EXIT_OK if report["ok"] else protocol.EXIT_INTERNAL


def _set_threads(threads: int) -> None:
    if threads > 0:
        for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
            os.environ[name] = str(threads)
        # A torch imported later reads OMP_NUM_THREADS; only one already loaded needs telling
        # (importing it here would cost the fit engine a second it never needs).
        torch = sys.modules.get("torch")
        if torch is not None:
            torch.set_num_threads(threads)


def _keep_freed_memory() -> None:
    """Under glibc, keep freed memory for the next arrays instead of handing it back to the
    kernel: the engines make and drop arrays of megabytes by the thousand, and by default each
    comes back as fresh pages whose first touch faults. Measured on a cow fit (docs/decisions.md,
    "Fifteenth session"): minor page faults 320k -> 20k, system time 1.0-1.5 -> 0.2-0.3 s. Peak
    memory is what the arrays need plus at most the trim threshold."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # another C library (musl): nothing to tune
        return
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's malloc.h
    libc.mallopt(m_mmap_threshold, 256 << 20)  # only arrays above 256 MB get pages of their own
    libc.mallopt(m_trim_threshold, 512 << 20)  # freed memory is returned above 512 MB


def _watch_parent(args) -> None:
    """With --parent-pid, or under a caller reading --progress jsonl (on POSIX, where a dead
    parent shows as a changed parent pid), exit once that parent is gone."""
    if args.parent_pid:
        protocol.exit_when_parent_dies(args.parent_pid)
    elif getattr(args, "progress", None) == "jsonl" and os.name == "posix" and os.getppid() > 1:
        protocol.exit_when_parent_dies(os.getppid())


def _progress_mode(argv) -> str:
    """The --progress value in argv, read before the parser exists (to report a broken setup in
    the protocol the caller asked for)."""
    for i, arg in enumerate(argv):
        if arg == "--progress" and i + 1 < len(argv):
            return argv[i + 1] if argv[i + 1] in ("jsonl", "bar", "quiet") else "bar"
        if arg.startswith("--progress="):
            return _progress_mode(["--progress", arg.split("=", 1)[1]])
    return "bar"


def _wrong_interpreter(reporter, error) -> int:
    reporter.error(f"this Python ({sys.executable}) cannot run the core: {error}",
                   "install the core's packages into it (pip install -r requirements.txt in the "
                   "checkout, or ./run demo, which makes .venv), or choose the checkout's "
                   ".venv/bin/python")
    return protocol.EXIT_BAD_INPUT


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    reporter = protocol.Reporter(_progress_mode(argv))
    try:
        parser = build_parser()  # the training subcommands' flags need torch
    except ImportError as error:
        return _wrong_interpreter(reporter, error)
    args = parser.parse_args(argv)
    _set_threads(args.threads)
    _keep_freed_memory()
    _watch_parent(args)
    args.reporter = reporter
    try:
        return args.handler(args)
    except InputError as error:
        reporter.error(error.message, error.hint)
        return protocol.EXIT_BAD_INPUT
    except ImportError as error:  # a missing package: a setup problem the user can fix
        return _wrong_interpreter(reporter, error)
    except KeyboardInterrupt:
        reporter.error("cancelled")
        return 130
    except Exception as error:  # an internal failure: the traceback is for the log, not the user
        traceback.print_exc(file=sys.stderr)
        reporter.error(f"internal error: {type(error).__name__}: {error}",
                       "this is a bug; the log above has the details")
        return protocol.EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
