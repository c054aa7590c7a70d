"""The Python API, for scripts, `blender -b` and the `bpy` module (all calls block and print
progress). Options not given come from the add-on preferences where it is enabled, else from the
defaults of `GenerateOptions` / `EnhanceOptions` (docs/ADDON.md lists them):

    from bl_ext.user_default.meshformer.addon import api
    new_object = api.generate(bpy.context.selected_objects, preset="fast")
    api.enhance(bpy.context.active_object, strength=0.9, iterations=3)
    api.render_views(bpy.context.selected_objects, "/tmp/views")

Failures raise `JobError` (`.message`, `.hint`).
"""

from . import preferences, render, workflow
from .runner import JobError
from .workflow import EnhanceOptions, GenerateOptions

__all__ = ("generate", "enhance", "reconstruct", "render_views", "JobError", "GenerateOptions",
           "EnhanceOptions")


def generate(objects=None, views=None, generator=None, zero123pp=None,
             report=workflow.console_progress, one_per_object=False, **options):
    """Reconstruct `objects` (or the view-set folder `views`, or a multi-view generator's output
    `generator=(layout, source[, normal_grid])`, e.g. `("wonder3d", "outputs/owl")`;
    `zero123pp=(rgb_path, normal_path)` is `generator=("zero123pp", rgb_path, normal_path)`) and
    import the result into the `MeshFormer` collection of the current scene. Returns the new
    object (with `one_per_object`: the list of them, one per object with a surface); timings
    are in `object["meshformer_timings"]`."""
    generator = ("zero123pp", *zero123pp) if zero123pp else generator
    if one_per_object:
        steps = workflow.generate_each_steps(objects, GenerateOptions(**options))
    else:
        steps = workflow.generate_steps(objects, GenerateOptions(**options), views, generator)
    result = workflow.run_blocking(steps, report)
    for obj in result.objects:
        obj["meshformer_timings"] = result.timings
    return result.objects if one_per_object else result.object


def reconstruct(objects, out_dir, views=None, generator=None, report=workflow.console_progress,
                **options):
    """Like `generate` but only writes the core's files (mesh.glb, mesh.obj, textures,
    report.json) into `out_dir`; nothing is imported. Returns the `Result` (outputs, timings)."""
    steps = workflow.reconstruct_steps(objects, out_dir, GenerateOptions(**options), views,
                                       generator)
    return workflow.run_blocking(steps, report)


def enhance(obj, report=workflow.console_progress, **options):
    """Enhance mesh object `obj` (Object Mode) against the normals of its own views; returns the
    object carrying the result (`obj` itself with in_place=True and modifiers="BASE", else the
    new `<name>_enhanced`)."""
    steps = workflow.enhance_steps(obj, EnhanceOptions(**options))
    return workflow.run_blocking(steps, report).object


def render_views(objects, folder, **options):
    """Write the view set of `objects` into `folder` (resolution, samples, lighting, device,
    view_count); returns the transforms dict."""
    options.setdefault("device", preferences.render_device())
    return render.render_views(objects, folder, **options)
