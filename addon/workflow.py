"""Generate and Enhance as step generators: each yields `Progress` after every unit of work
(one rendered image, one batch of core events) and returns a `Result`, so the same code runs
blocking (the API, `blender -b`, the `bpy` module: `run_blocking`) and in a modal operator that
advances it from a timer. Closing a generator early (Cancel, Esc, Ctrl-C) kills the core's
process and removes the job folder; so does any failure.

Each `*_steps` function checks its inputs, the job folder and the interpreter first and raises
`JobError` before anything starts, then returns the generator. Its `poll_timeout` is how long one
step may wait for the core's next event: 0 in a modal operator, so that a timer tick never blocks
the UI. Between two steps the UI runs (and may undo), so the generators hold objects, scenes and
meshes by name and look them up again after each step.

Job folders: `<job root>/job-<time>-<random>/`, with an `owner.pid` file naming the Blender
process that runs it. A folder whose owner no longer runs (Blender crashed or was killed) is
removed when the next job starts. The core's log goes to `<job root>/logs/`, the last
`LOGS_KEPT` of them kept, so that a failed run's log outlives its job folder.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

import bpy

from ..meshformer_core.shared import protocol
from ..meshformer_core.shared import options as defaults
from . import importer, mesh_exchange, preferences, previews
from .render import FrozenSource, RenderOptions, check_renderable, render_steps
from .runner import (
    CoreProcess,
    JobError,
    Progress,
    core_environment,
    resolve_interpreter,
)

PRESETS = defaults.PRESETS
ENGINES = defaults.ENGINES
# Shares of the progress bar.
GENERATE_SHARES = {"render": 0.15, "core": 0.8, "import": 0.05}
ENHANCE_SHARES = {"render": 0.4, "core": 0.55, "import": 0.05}
OWNER_FILE = "owner.pid"
LOGS_FOLDER = "logs"
LOGS_KEPT = 20  # core logs kept in the job root's logs folder (the newest)


@dataclass
class GenerateOptions:
    resolution: int = defaults.RESOLUTION
    samples: int = defaults.SAMPLES
    lighting: str = "FLAT"
    view_count: int = 6  # rendered views for object input: one of layout.VIEW_COUNTS
    camera: str = "PERSPECTIVE"  # rendered views' projection: PERSPECTIVE or ORTHOGRAPHIC
    preset: str = defaults.DEFAULT_PRESET
    engine: str = defaults.DEFAULT_ENGINE
    texture_size: int = defaults.TEXTURE_SIZE
    enhance: bool = True
    enhance_strength: float = defaults.ENHANCE_STRENGTH
    target_faces: int = 0  # the core's --target-faces: a face budget (0: none)
    pack_images: bool = True
    hide_source: bool = True  # hide the source objects once the result is in (same undo step)
    preview: bool = False  # make a turntable picture of the result for the panel (2-3 s more)
    threads: int = 0  # core CPU threads; 0: all
    python: str = ""  # empty: the add-on preferences' choice
    weights: str = ""  # empty: the add-on preferences' choice
    job_folder: str = ""  # empty: the add-on preferences' choice
    device: str = ""  # CPU or GPU; empty: the add-on preferences' choice


@dataclass
class EnhanceOptions:
    strength: float = defaults.ENHANCE_STRENGTH  # weight of the normals; core's lam = 1 - strength
    iterations: int = 3
    subdivide: int = 0
    in_place: bool = True
    modifiers: str = "BASE"  # mesh_exchange.MODIFIER_CHOICES
    resolution: int = defaults.RESOLUTION
    samples: int = defaults.SAMPLES
    view_count: int = 6
    threads: int = 0
    python: str = ""
    job_folder: str = ""
    device: str = ""


@dataclass(frozen=True)
class GeneratorInput:
    """A multi-view generator's own output files, read by the core's `--layout` import.

    layout: one of `defaults.LAYOUTS`; sources: absolute paths, the scene folder (folder
    layouts) or the colour grid image [and the normal grid image]; ortho_scale: world units
    across a view, overriding the layout's (orthographic layouts; 0: the layout's own)."""
    layout: str
    sources: tuple
    ortho_scale: float = 0.0

    @classmethod
    def of(cls, value):
        """A GeneratorInput from itself or from a tuple (layout, source, [normal grid])."""
        if value is None or isinstance(value, cls):
            return value
        layout_name, *sources = value
        return cls(layout_name, tuple(os.path.abspath(source) for source in sources))

    def check(self):
        """JobError unless the layout is known and its files are there."""
        files = defaults.LAYOUT_FILES.get(self.layout)
        if files is None:
            raise JobError(f"Unknown generator layout {self.layout!r}",
                           f"use one of {', '.join(defaults.LAYOUTS)}")
        if files.folder:
            wanted, what = (1,), "its scene folder"
        elif files.normals == "required":
            wanted, what = (2,), "the colour grid image and the normal grid image"
        elif files.normals == "optional":
            wanted, what = (1, 2), "the colour grid image (the normal grid image is optional)"
        else:
            wanted, what = (1,), "its colour image"
        if len(self.sources) not in wanted:
            raise JobError(f"{files.title} output needs {what} (got {len(self.sources)} path(s))",
                           "pick them in the panel")
        for source in self.sources:
            exists = os.path.isdir(source) if files.folder else os.path.isfile(source)
            if not exists:
                raise JobError(f"{files.title} output: {source} is not "
                               f"{'a folder' if files.folder else 'a file'}",
                               "pick the generator's own output "
                               f"{'folder' if files.folder else 'images'}")
        if self.ortho_scale < 0 or (self.ortho_scale and not files.orthographic):
            raise JobError(f"Ortho scale {self.ortho_scale} does not apply to {files.title}",
                           "set it to 0 (the layout's own), or a positive width for an "
                           "orthographic layout")

    def args(self):
        """The core's reconstruct arguments that read these files."""
        scale = ["--ortho-scale", f"{self.ortho_scale:g}"] if self.ortho_scale else []
        return [*self.sources, "--layout", self.layout, *scale]


@dataclass
class Result:
    object: object  # the new (Generate) or enhanced (Enhance) bpy object; None for reconstruct
    outputs: dict  # the core's done event outputs
    timings: dict = field(default_factory=dict)  # seconds of render, core and import
    objects: list = field(default_factory=list)  # every result of a one-per-object Generate
    report: dict = field(default_factory=dict)  # the core's report.json (Generate)

    def timing_text(self):
        total = sum(self.timings.values())
        parts = ", ".join(f"{stage} {seconds:.1f} s" for stage, seconds in self.timings.items())
        return f"{total:.1f} s ({parts})"


def job_root(job_folder=""):
    """The folder that holds the job folders: `job_folder`, else the preferences' Job Folder,
    else the extension's user folder; a `JobError` with the fix when it cannot be used."""
    prefs = preferences.get_preferences()
    chosen = job_folder or (prefs.job_folder if prefs else "")
    if not chosen:
        return preferences.user_folder("jobs")
    if chosen.startswith("//") and not bpy.data.filepath:
        raise JobError(f"The job folder {chosen} is relative to the .blend file, which is not "
                       "saved yet",
                       "save the file first, or set an absolute 'Job Folder' in Edit > "
                       "Preferences > Add-ons > MeshFormer")
    root = os.path.abspath(bpy.path.abspath(chosen))
    try:
        os.makedirs(root, exist_ok=True)
        probe = tempfile.mkdtemp(prefix=".write-test-", dir=root)
        os.rmdir(probe)
    except OSError as error:
        raise JobError(f"The job folder {root} cannot be written: {error.strerror}",
                       "choose a folder you can write to as 'Job Folder' in Edit > Preferences "
                       "> Add-ons > MeshFormer") from error
    return root


def remove_stale_jobs(root):
    """Remove the job folders in `root` whose owning Blender process no longer runs; returns
    their names."""
    removed = []
    for name in sorted(os.listdir(root)):
        owner = os.path.join(root, name, OWNER_FILE)
        if not name.startswith("job-") or not os.path.isfile(owner):
            continue
        try:
            with open(owner) as stream:
                pid = int(stream.read().strip() or 0)
        except (OSError, ValueError):
            pid = 0
        if pid != os.getpid() and not protocol.pid_alive(pid):
            shutil.rmtree(os.path.join(root, name), ignore_errors=True)
            removed.append(name)
    return removed


def _new_job_folder(job_folder):
    """A new job folder (owned by this process) in the job root; stale ones are removed first.
    Returns (job folder, core log path)."""
    root = job_root(job_folder)
    remove_stale_jobs(root)
    job = tempfile.mkdtemp(prefix=time.strftime("job-%Y%m%d-%H%M%S-"), dir=root)
    with open(os.path.join(job, OWNER_FILE), "w") as stream:
        stream.write(str(os.getpid()))
    logs = os.path.join(root, LOGS_FOLDER)
    os.makedirs(logs, exist_ok=True)
    for old in sorted(os.listdir(logs))[:-LOGS_KEPT]:
        os.remove(os.path.join(logs, old))
    return job, os.path.join(logs, os.path.basename(job) + ".log")


def _release_job_folder(job, keep):
    """At the end of a job: remove its folder, or (`keep`) keep it, no longer owned."""
    if keep:
        os.remove(os.path.join(job, OWNER_FILE))
    else:
        shutil.rmtree(job, ignore_errors=True)


def _render_options(options):
    return RenderOptions(resolution=options.resolution, samples=options.samples,
                         lighting=getattr(options, "lighting", "FLAT"),
                         device=options.device or preferences.render_device(),
                         view_count=options.view_count,
                         camera=getattr(options, "camera", "PERSPECTIVE"))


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


def _reconstruct_args(options, views_dir, out_dir, generator):
    args = [views_dir] if views_dir else generator.args()
    args += ["-o", out_dir, "--preset", options.preset, "--engine", options.engine,
             "--texture-size", str(options.texture_size),
             "--enhance-strength", f"{options.enhance_strength:.4f}"]
    if not options.enhance:
        args.append("--no-enhance")
    if options.engine != "fit":
        args += ["--weights", _weights(options)]
    if options.target_faces:
        args += ["--target-faces", str(options.target_faces)]
    return _core_args(options.threads, "reconstruct", *args)


def _weights(options):
    """The checkpoint a network engine runs from (JobError when there is none)."""
    weights = options.weights or preferences.weights_path()
    if not weights or not os.path.isfile(weights):
        raise JobError(f"The {options.engine} engine needs a weights file (got {weights or 'none'})",
                       "choose 'Network Weights' in the add-on preferences, or use the fit engine")
    return weights


def check_options(options, python):
    """Refuse bad settings before anything is rendered."""
    if options.preset not in PRESETS:
        raise JobError(f"Unknown preset {options.preset!r}", f"use one of {', '.join(PRESETS)}")
    if options.engine not in ENGINES:
        raise JobError(f"Unknown engine {options.engine!r}", f"use one of {', '.join(ENGINES)}")
    if options.engine != "fit":
        _weights(options)
    if 0 < options.target_faces < defaults.MIN_TARGET_FACES:
        raise JobError(f"Target faces must be 0 (no budget) or at least "
                       f"{defaults.MIN_TARGET_FACES} (got {options.target_faces})",
                       f"set it to 0 or to {defaults.MIN_TARGET_FACES} or more")


def reconstruct_steps(objects=None, out_dir=None, options=None, views=None, generator=None,
                      poll_timeout=0.25, log_path=None):
    """Render `objects` (or take the view-set folder `views`, or a generator's output files
    `generator`: a GeneratorInput or a tuple (layout, source, [normal grid])) and run
    `meshformer reconstruct` into `out_dir`. Returns the step generator; its result is a
    `Result` with object None and, when views were rendered, `outputs["source_centre"]`, the
    world bounding-box centre of what was rendered."""
    options = options or GenerateOptions()
    generator = GeneratorInput.of(generator)
    process_python = resolve_interpreter(options.python or preferences.core_python())
    check_options(options, process_python)
    names = None
    if generator is not None:
        generator.check()
    elif views is None:
        names = [obj.name for obj in check_renderable(objects)]
        render_options = _render_options(options)
    out_dir = os.path.abspath(out_dir)

    def steps():
        timings = {}
        views_dir = views
        work = None
        centre = None
        try:
            if names:
                parent = os.path.dirname(out_dir)
                try:
                    os.makedirs(parent, exist_ok=True)
                    work = tempfile.mkdtemp(prefix="views-", dir=parent)
                except OSError as error:
                    raise JobError(f"The output folder {out_dir} cannot be written: "
                                   f"{error.strerror}", "choose a folder you can write to") \
                        from error
                views_dir = os.path.join(work, "views")
                started = time.perf_counter()
                rendered = yield from _scaled(
                    render_steps([bpy.data.objects.get(name) for name in names], views_dir,
                                 render_options),
                    "render", 0.0, GENERATE_SHARES["render"])
                centre = rendered.centre
                timings["render"] = time.perf_counter() - started
                previews.show_views(views_dir, rendered.transforms)
            process = CoreProcess(process_python,
                                  _reconstruct_args(options, views_dir, out_dir, generator),
                                  log_path)
            started = time.perf_counter()
            outputs = yield from _core_steps(process, GENERATE_SHARES["render"],
                                             GENERATE_SHARES["core"], poll_timeout)
            timings["core"] = time.perf_counter() - started
        finally:
            if work:
                shutil.rmtree(work, ignore_errors=True)
        if centre is not None:
            outputs["source_centre"] = centre
        return Result(None, outputs, timings)

    return steps()


def result_name(objects, views=None, generator=None):
    if objects:
        active = bpy.context.view_layer.objects.active
        source = active if active in objects else objects[0]
        return f"{source.name}_meshformer"
    folder = views or generator.sources[0]
    return f"{os.path.splitext(os.path.basename(os.path.normpath(folder)))[0]}_meshformer"


PREVIEW_VIEWS, PREVIEW_SIZE = 4, 128  # the result's turntable picture: views, pixels each


def _preview_steps(python, glb, png, poll_timeout):
    """`meshformer preview` of the result into `png`, yielding while it runs; returns the path,
    or None when it failed (a missing picture is no reason to fail the job)."""
    command = [python, "-m", "meshformer_core", "--parent-pid", str(os.getpid()), "preview", glb,
               "-o", png, "--views", str(PREVIEW_VIEWS), "--size", str(PREVIEW_SIZE)]
    try:
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, env=core_environment())
    except OSError:
        return None
    try:
        while process.poll() is None:
            time.sleep(poll_timeout)
            yield Progress("preview", 1.0 - GENERATE_SHARES["import"], "picturing the result")
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    return png if process.returncode == 0 and os.path.isfile(png) else None


def hide_objects(names, scene_name):
    """Hide the objects `names` in the viewport of scene `scene_name` (in the active view layer
    when that scene is the active one, else in its first)."""
    scene = bpy.data.scenes.get(scene_name)
    if scene is None:
        return
    view_layer = bpy.context.view_layer if bpy.context.scene == scene else scene.view_layers[0]
    for name in names:
        obj = bpy.data.objects.get(name)
        if obj is not None and obj.name in view_layer.objects:
            obj.hide_set(True, view_layer=view_layer)


def generate_steps(objects=None, options=None, views=None, generator=None, poll_timeout=0.25):
    """Generate: reconstruct into a new job folder, then import the result into the scene that
    was active when it started (whatever is active when it ends), its origin at the source's
    bounding-box centre, and hide the source (option `hide_source`). Returns the step
    generator; its `Result.object` is the imported object and `Result.report` the core's
    report.json. The job folder is removed at the end unless the images stay external (then
    they live in its `out` folder)."""
    options = options or GenerateOptions()
    generator = GeneratorInput.of(generator)
    rendered = views is None and generator is None
    if rendered:
        objects = check_renderable(objects)
    sources = [obj.name for obj in objects or []] if rendered else []
    scene_name = bpy.context.scene.name
    python = resolve_interpreter(options.python or preferences.core_python())
    job, log_path = _new_job_folder(options.job_folder)
    out_dir = os.path.join(job, "out")
    try:
        reconstruct = reconstruct_steps(objects, out_dir, options, views, generator,
                                        poll_timeout, log_path)
    except JobError:
        shutil.rmtree(job, ignore_errors=True)
        raise
    name = result_name(objects if rendered else None, views, generator)  # inputs checked now

    def steps():
        succeeded = False
        try:
            result = yield from reconstruct
            picture = None
            if options.preview:  # before the import: a cancel now leaves nothing in the scene
                picture = yield from _preview_steps(
                    python, os.path.join(out_dir, "mesh.glb"),
                    os.path.join(preferences.user_folder("previews"), "result.png"), poll_timeout)
            yield Progress("import", 1.0 - GENERATE_SHARES["import"], "importing the mesh")
            started = time.perf_counter()
            result.object = importer.import_result(out_dir, name, options.pack_images,
                                                   scene_name,
                                                   result.outputs.get("source_centre"))
            if options.hide_source:
                hide_objects(sources, scene_name)
            result.timings["import"] = time.perf_counter() - started
            result.objects = [result.object]
            with open(os.path.join(out_dir, "report.json")) as stream:
                result.report = json.load(stream)
            if picture:
                previews.show_result(picture)
            succeeded = True
            return result
        finally:
            _release_job_folder(job, keep=succeeded and not options.pack_images)

    return steps()


def generate_each_steps(objects, options=None, poll_timeout=0.25):
    """Generate once per object of `objects` that has a surface (one result each, in turn).
    Returns the step generator; its `Result.objects` are the results, `.object` the last."""
    options = options or GenerateOptions()
    names = [obj.name for obj in check_renderable(objects)]
    resolve_interpreter(options.python or preferences.core_python())

    def steps():
        results = []
        for index, name in enumerate(names):
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise JobError(f"{name} was removed during the run (by Undo?)",
                               "run Generate again")
            for progress in _steps_in(generate_steps([obj], options, poll_timeout=poll_timeout),
                                      results):
                yield Progress(progress.stage, (index + progress.fraction) / len(names),
                               f"{name}: {progress.message}")
        total = Result(results[-1].object, results[-1].outputs,
                       objects=[result.object for result in results])
        for result in results:
            for stage, seconds in result.timings.items():
                total.timings[stage] = total.timings.get(stage, 0.0) + seconds
        return total

    return steps()


def _steps_in(steps, results):
    """Yield from the step generator `steps`, appending its result to `results`."""
    results.append((yield from steps))


def enhance_steps(obj, options=None, poll_timeout=0.25):
    """Enhance Selected: render the views of mesh object `obj` (the geometry that is solved, see
    mesh_exchange), run `meshformer enhance` on it with their normals as targets, and write the
    result back (in place or as a copy). Returns the step generator; its `Result.object`
    carries the enhanced geometry."""
    options = options or EnhanceOptions()
    if obj is None or obj.type != 'MESH':
        raise JobError("Enhance needs a mesh object: select one and make it active",
                       "curves and text can be converted with Object > Convert > Mesh first")
    if obj.mode != 'OBJECT':
        raise JobError(f"Enhance Selected works in Object Mode ({obj.name} is in "
                       f"{obj.mode.replace('_', ' ').title()} Mode)",
                       "press Tab (or use the mode menu) to go back to Object Mode")
    if len(obj.data.polygons) == 0:
        raise JobError(f"{obj.name} has no faces to enhance", "select a mesh with faces")
    if options.modifiers not in mesh_exchange.MODIFIER_CHOICES:
        raise JobError(f"Unknown modifier choice {options.modifiers!r}",
                       f"use one of {', '.join(mesh_exchange.MODIFIER_CHOICES)}")
    if options.subdivide and options.in_place and obj.data.shape_keys is not None \
            and options.modifiers == "BASE":
        raise JobError(f"Subdivide First would drop {obj.name}'s shape keys",
                       "turn off 'In Place' (the result goes to a copy) or set Subdivide First "
                       "to 0")
    process_python = resolve_interpreter(options.python or preferences.core_python())
    render_options = _render_options(options)
    lam = min(0.99, max(0.01, 1.0 - options.strength))
    job, log_path = _new_job_folder(options.job_folder)
    name = obj.name

    def steps():
        timings = {}
        prepared = None
        try:
            source = bpy.data.objects.get(name)
            if source is None:
                raise JobError(f"{name} was removed before Enhance started",
                               "run Enhance Selected again")
            prepared = mesh_exchange.prepare(source, options.modifiers)
            source_path = os.path.join(job, "input.obj")
            enhanced_path = os.path.join(job, "enhanced.obj")
            views_dir = os.path.join(job, "views")
            mesh_exchange.write_obj(source_path, mesh_exchange.world_vertices(prepared),
                                    prepared.triangles)
            started = time.perf_counter()
            yield from _scaled(render_steps(None, views_dir, render_options, [FrozenSource(
                prepared.mesh_name, prepared.matrix_world, prepared.materials)]),
                "render", 0.0, ENHANCE_SHARES["render"])
            timings["render"] = time.perf_counter() - started
            process = CoreProcess(process_python, _core_args(
                options.threads, "enhance", source_path, "-o", enhanced_path,
                "--views", views_dir, "--lam", f"{lam:.4f}",
                "--iterations", str(options.iterations), "--subdivide", str(options.subdivide)),
                log_path)
            started = time.perf_counter()
            outputs = yield from _core_steps(process, ENHANCE_SHARES["render"],
                                             ENHANCE_SHARES["core"], poll_timeout)
            timings["core"] = time.perf_counter() - started
            yield Progress("import", 1.0 - ENHANCE_SHARES["import"], "writing the geometry back")
            started = time.perf_counter()
            target = mesh_exchange.write_back(prepared, *mesh_exchange.read_obj(enhanced_path),
                                              in_place=options.in_place)
            prepared = None  # its mesh is used up
            timings["import"] = time.perf_counter() - started
            return Result(target, outputs, timings, objects=[target])
        finally:
            if prepared is not None and prepared.mesh_name in bpy.data.meshes:
                bpy.data.meshes.remove(bpy.data.meshes[prepared.mesh_name])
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
