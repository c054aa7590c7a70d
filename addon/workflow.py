"""Generate and Enhance as step generators: each yields `Progress` after every unit of work
(one rendered image, one batch of core events) and returns a `Result`, so the same code runs
blocking (the API, `blender -b`, the `bpy` module: `run_blocking`) and in a modal operator that
advances it from a timer. Closing a generator early (Cancel, Esc, Ctrl-C) kills the core's
process and removes the job folder; so does any failure.

Each `*_steps` function checks its inputs and the interpreter first and raises `JobError` before
anything starts, then returns the generator. Its `poll_timeout` is how long one step may wait for
the core's next event: 0 in a modal operator, so that a timer tick never blocks the UI."""

import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field

import bpy

from . import importer, mesh_exchange, preferences
from .render import RenderOptions, check_renderable, render_steps
from .runner import CoreProcess, JobError, Progress, resolve_interpreter

PRESETS = ("fast", "default", "high")
ENGINES = ("fit", "network", "network+fit")
# Shares of the progress bar.
GENERATE_SHARES = {"render": 0.15, "core": 0.8, "import": 0.05}
ENHANCE_SHARES = {"render": 0.4, "core": 0.55, "import": 0.05}


@dataclass
class GenerateOptions:
    resolution: int = 320
    samples: int = 16
    lighting: str = "FLAT"
    preset: str = "default"
    engine: str = "fit"
    texture_size: int = 1024
    enhance: bool = True
    enhance_strength: float = 0.9
    pack_images: bool = True
    threads: int = 0  # core CPU threads; 0: all
    python: str = ""  # empty: the add-on preferences' choice
    weights: str = ""  # empty: the add-on preferences' choice
    job_folder: str = ""  # empty: the add-on preferences' choice
    device: str = ""  # CPU or GPU; empty: the add-on preferences' choice


@dataclass
class EnhanceOptions:
    strength: float = 0.9  # weight of the normals; the core's position weight lam = 1 - strength
    iterations: int = 3
    subdivide: int = 0
    in_place: bool = True
    resolution: int = 320
    samples: int = 16
    threads: int = 0
    python: str = ""
    job_folder: str = ""
    device: str = ""


@dataclass
class Result:
    object: object  # the new (Generate) or enhanced (Enhance) bpy object; None for reconstruct
    outputs: dict  # the core's done event outputs
    timings: dict = field(default_factory=dict)  # seconds of render, core and import

    def timing_text(self):
        total = sum(self.timings.values())
        parts = ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in self.timings.items())
        return f"{total:.1f} s ({parts})"


def _new_job_folder(job_folder):
    root = job_folder or preferences.job_root()
    os.makedirs(root, exist_ok=True)
    return tempfile.mkdtemp(prefix=time.strftime("job-%Y%m%d-%H%M%S-"), dir=root)


def _render_options(options):
    return RenderOptions(resolution=options.resolution, samples=options.samples,
                         lighting=getattr(options, "lighting", "FLAT"),
                         device=options.device or preferences.render_device())


def _scaled(steps, stage, start, share):
    """Run the (fraction, message) generator `steps` as `Progress` in [start, start + share]."""
    while True:
        try:
            fraction, message = next(steps)
        except StopIteration as stop:
            return stop.value
        yield Progress(stage, start + share * fraction, message)


def _core_steps(process, start, share, poll_timeout):
    """Run the core: yields its progress in [start, start + share], returns its outputs."""
    process.start()
    try:
        while not process.finished:
            process.poll(poll_timeout)
            yield Progress(process.stage or "core", start + share * process.fraction,
                           process.message)
        return process.outputs()
    finally:
        process.cancel()


def _core_args(threads, command, *args):
    return (["--threads", str(threads)] if threads else []) + [command, *args, "--progress",
                                                               "jsonl"]


def _reconstruct_args(options, views_dir, out_dir, zero123pp):
    args = [views_dir] if views_dir else []
    args += ["-o", out_dir, "--preset", options.preset, "--engine", options.engine,
             "--texture-size", str(options.texture_size),
             "--enhance-strength", f"{options.enhance_strength:.4f}"]
    if zero123pp:
        args += ["--zero123pp", *zero123pp]
    if not options.enhance:
        args.append("--no-enhance")
    if options.engine != "fit":
        args += ["--weights", _weights(options)]
    return _core_args(options.threads, "reconstruct", *args)


def _weights(options):
    """The checkpoint a network engine runs from (JobError when there is none)."""
    weights = options.weights or preferences.weights_path()
    if not weights or not os.path.isfile(weights):
        raise JobError(f"The {options.engine} engine needs a weights file (got {weights or 'none'})",
                       "choose 'Network Weights' in the add-on preferences, or use the fit engine")
    return weights


def _check_options(options):
    """Refuse bad settings before anything is rendered."""
    if options.preset not in PRESETS:
        raise JobError(f"Unknown preset {options.preset!r}", f"use one of {', '.join(PRESETS)}")
    if options.engine not in ENGINES:
        raise JobError(f"Unknown engine {options.engine!r}", f"use one of {', '.join(ENGINES)}")
    if options.engine != "fit":
        _weights(options)


def reconstruct_steps(objects=None, out_dir=None, options=None, views=None, zero123pp=None,
                      poll_timeout=0.25):
    """Render `objects` (or take the view-set folder `views`, or the Zero123++ grid images
    `zero123pp` = (rgb, normal)) and run `meshformer reconstruct` into `out_dir`. Returns the
    step generator; its result is a `Result` with object None."""
    options = options or GenerateOptions()
    _check_options(options)
    if views is None and zero123pp is None:
        objects = check_renderable(objects)
    process_python = resolve_interpreter(options.python or preferences.core_python())
    out_dir = os.path.abspath(out_dir)

    def steps():
        timings = {}
        views_dir = views
        work = None
        try:
            if objects and views is None and zero123pp is None:
                work = tempfile.mkdtemp(prefix="views-", dir=os.path.dirname(out_dir) or None)
                views_dir = os.path.join(work, "views")
                started = time.perf_counter()
                yield from _scaled(render_steps(objects, views_dir, _render_options(options)),
                                   "render", 0.0, GENERATE_SHARES["render"])
                timings["render"] = time.perf_counter() - started
            process = CoreProcess(process_python,
                                  _reconstruct_args(options, views_dir, out_dir, zero123pp))
            started = time.perf_counter()
            outputs = yield from _core_steps(process, GENERATE_SHARES["render"],
                                             GENERATE_SHARES["core"], poll_timeout)
            timings["core"] = time.perf_counter() - started
        finally:
            if work:
                shutil.rmtree(work, ignore_errors=True)
        return Result(None, outputs, timings)

    return steps()


def result_name(objects, views=None, zero123pp=None):
    if objects:
        active = bpy.context.view_layer.objects.active
        source = active if active in objects else objects[0]
        return f"{source.name}_meshformer"
    folder = views or zero123pp[0]
    return f"{os.path.splitext(os.path.basename(os.path.normpath(folder)))[0]}_meshformer"


def generate_steps(objects=None, options=None, views=None, zero123pp=None, poll_timeout=0.25):
    """Generate: reconstruct into a new job folder, then import the result. Returns the step
    generator; its `Result.object` is the imported object. The job folder is removed at the end
    unless the images stay external (then they live in its `out` folder)."""
    options = options or GenerateOptions()
    if views is None and zero123pp is None:
        objects = check_renderable(objects)
    name = result_name(objects, views, zero123pp)
    job = _new_job_folder(options.job_folder)
    out_dir = os.path.join(job, "out")
    try:
        reconstruct = reconstruct_steps(objects, out_dir, options, views, zero123pp,
                                        poll_timeout)
    except JobError:
        shutil.rmtree(job, ignore_errors=True)
        raise

    def steps():
        succeeded = False
        try:
            result = yield from reconstruct
            yield Progress("import", 1.0 - GENERATE_SHARES["import"], "importing the mesh")
            started = time.perf_counter()
            result.object = importer.import_result(out_dir, name, options.pack_images)
            result.timings["import"] = time.perf_counter() - started
            succeeded = True
            return result
        finally:
            if not (succeeded and not options.pack_images):
                shutil.rmtree(job, ignore_errors=True)

    return steps()


def enhance_steps(obj, options=None, poll_timeout=0.25):
    """Enhance Selected: render the six views of mesh object `obj`, run `meshformer enhance` on
    its own mesh with their normals as targets, and write the result back (in place or as a
    copy). Returns the step generator; its `Result.object` carries the enhanced geometry."""
    options = options or EnhanceOptions()
    if obj is None or obj.type != 'MESH':
        raise JobError("Enhance needs a mesh object: select one and make it active",
                       "curves and text can be converted with Object > Convert > Mesh first")
    if len(obj.data.polygons) == 0:
        raise JobError(f"{obj.name} has no faces to enhance", "select a mesh with faces")
    process_python = resolve_interpreter(options.python or preferences.core_python())
    lam = min(0.99, max(0.01, 1.0 - options.strength))
    job = _new_job_folder(options.job_folder)

    def steps():
        timings = {}
        try:
            source_path = os.path.join(job, "input.obj")
            enhanced_path = os.path.join(job, "enhanced.obj")
            views_dir = os.path.join(job, "views")
            mesh_exchange.write_obj(source_path, *mesh_exchange.world_triangles(obj))
            started = time.perf_counter()
            yield from _scaled(render_steps([obj], views_dir, _render_options(options)),
                               "render", 0.0, ENHANCE_SHARES["render"])
            timings["render"] = time.perf_counter() - started
            process = CoreProcess(process_python, _core_args(
                options.threads, "enhance", source_path, "-o", enhanced_path,
                "--views", views_dir, "--lam", f"{lam:.4f}",
                "--iterations", str(options.iterations), "--subdivide", str(options.subdivide)))
            started = time.perf_counter()
            outputs = yield from _core_steps(process, ENHANCE_SHARES["render"],
                                             ENHANCE_SHARES["core"], poll_timeout)
            timings["core"] = time.perf_counter() - started
            yield Progress("import", 1.0 - ENHANCE_SHARES["import"], "writing the geometry back")
            started = time.perf_counter()
            target = mesh_exchange.apply_enhanced(obj, *mesh_exchange.read_obj(enhanced_path),
                                                  in_place=options.in_place)
            timings["import"] = time.perf_counter() - started
            return Result(target, outputs, timings)
        finally:
            shutil.rmtree(job, ignore_errors=True)

    return steps()


def console_progress(progress, stream=sys.stdout):
    """The blocking path's progress line."""
    stream.write(f"meshformer: {progress.fraction * 100:5.1f}% {progress.stage:<8} "
                 f"{progress.message}\n")
    stream.flush()


def run_blocking(steps, report=console_progress):
    """Drive a step generator to its end, reporting each `Progress`; returns its result. An
    exception (Ctrl-C included) closes it, which kills the core and removes the job folder."""
    try:
        while True:
            report(next(steps))
    except StopIteration as stop:
        return stop.value
    finally:
        steps.close()
