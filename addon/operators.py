"""Generate, Enhance Selected, Cancel and Show Report: a thin layer over `workflow`'s step
generators.

In the UI the operators are modal: a timer advances the generator one step per tick (one
rendered image, or whatever events the core has written), the progress follows in the panel and
in the status bar, and Cancel (or Esc with the mouse over the MeshFormer sidebar or the status
bar; elsewhere Esc does what it always does) closes the generator, which kills the core and
removes the job folder. Blender calls `cancel()` when it ends a modal operator itself (the window
closes, a file is opened), and `load_pre` / `load_post` handlers stop any job still running, so
the add-on can never stay "running". Saving the file while the views render (`save_pre`) stops
the job, so that its temporary scene and materials are never saved. Ctrl+Z is held back while a
job runs (an undo would reload the data the job works on). In background (`blender -b`, the `bpy` module), where timers never fire,
`invoke` falls back to `execute`, which runs the same generator blocking and prints progress.
Both push one undo step on success.
"""

import json

import bpy
from bpy.app.handlers import persistent

from . import importer, preferences, previews, render, workflow
from .runner import JobError, Progress

TIMER_SECONDS = 0.1
REPORT_TEXT = "MeshFormer Report"
# The one job running in this Blender (the modal operator's generator and timer).
_active = {"steps": None, "timer": None, "window_manager": None}


def report_text(error):
    return f"{error.message}. {error.hint}" if error.hint else error.message


def _redraw(context):
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in ('VIEW_3D', 'STATUSBAR'):
                area.tag_redraw()


def point_in_rectangles(x, y, rectangles):
    """Whether window point (x, y) lies in one of `rectangles` (x, y, width, height)."""
    return any(rx <= x < rx + width and ry <= y < ry + height
               for rx, ry, width, height in rectangles)


def escape_rectangles(window):
    """The places where Esc cancels a job: the 3D Viewports' sidebars (the MeshFormer panel)
    and the status bar (its progress)."""
    rectangles = []
    for area in window.screen.areas:
        if area.type == 'STATUSBAR':
            rectangles.append((area.x, area.y, area.width, area.height))
        elif area.type == 'VIEW_3D':
            rectangles.extend((region.x, region.y, region.width, region.height)
                              for region in area.regions if region.type == 'UI'
                              and region.width > 1)
    return rectangles


def stop_active_job():
    """Close the running job's generator (killing the core, removing its folder), remove its
    timer and clear the running state. Safe to call when nothing runs."""
    steps, timer, window_manager = (_active["steps"], _active["timer"],
                                    _active["window_manager"])
    _active.update(steps=None, timer=None, window_manager=None)
    if steps is not None:
        steps.close()
    if timer is not None and window_manager is not None:
        try:
            window_manager.event_timer_remove(timer)
        except (ReferenceError, ValueError):
            pass
    for wm in bpy.data.window_managers:
        wm.meshformer_status.running = wm.meshformer_status.cancel_requested = False


@persistent
def _on_file_load(*_args):
    """load_pre: stop the job while its data is still the file it works on; load_post: clear
    the running state the loaded file's window manager may carry."""
    stop_active_job()


def keep_partial_results(before, label):
    """After a job that ended early (cancelled, or failed on a later object of a one-per-object
    run): the results it already imported (objects in a MeshFormer collection that are not in
    `before`, a set of object names) stay, and get an undo step of their own, so that Ctrl+Z
    takes back what the job imported since the artist's last step, and nothing of the artist's.
    Returns their names (sorted)."""
    kept = sorted(obj.name for obj in bpy.data.objects if obj.name not in before and any(
        importer.is_result_collection(collection.name) for collection in obj.users_collection))
    if kept:
        bpy.ops.ed.undo_push(message=f"{label} (stopped: {len(kept)} result(s) kept)")
    return kept


SAVED_MID_RENDER = ("Stopped: the file was saved while the job's views rendered (so that it was "
                    "saved as you left it); run it again")


@persistent
def _on_file_save(*_args):
    """save_pre: a job in its render stage has a temporary scene in the file (and Enhance the
    mesh's materials swapped for emission ones): stop it, which removes all of that, so that the
    file is saved exactly as the artist left it. Saving while the core runs keeps the job."""
    if _active["steps"] is None or not render.render_in_progress():
        return
    stop_active_job()
    for wm in bpy.data.window_managers:
        wm.meshformer_status.last_result = SAVED_MID_RENDER
    print(f"MeshFormer: {SAVED_MID_RENDER}")


def _show_finished(context, result):
    status = context.window_manager.meshformer_status
    names = ", ".join(obj.name for obj in result.objects) or result.object.name
    status.last_result = f"{names}: {result.timing_text()}"
    report = dict(result.report) or {"core outputs": result.outputs}
    report["add-on timings (s)"] = {stage: round(seconds, 2)
                                    for stage, seconds in result.timings.items()}
    status.last_report = json.dumps(report, indent=2, default=str)
    return status.last_result


class _RunsSteps:
    """Shared by the operators that run step generators: subclasses give `make_steps(context,
    poll_timeout)` and `finish(context, result)`, which returns the success message."""

    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        return not context.window_manager.meshformer_status.running

    def execute(self, context):
        status = context.window_manager.meshformer_status
        try:
            steps = self.make_steps(context, poll_timeout=0.25)
            status.running = True
            result = workflow.run_blocking(steps)
        except JobError as error:
            self.report({'ERROR'}, report_text(error))
            return {'CANCELLED'}
        finally:
            status.running = False
        return self._succeeded(context, result)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        status = context.window_manager.meshformer_status
        try:
            steps = self.make_steps(context, poll_timeout=0.0)
        except JobError as error:
            self.report({'ERROR'}, report_text(error))
            return {'CANCELLED'}
        stop_active_job()
        previews.clear()
        self._objects_before = set(bpy.data.objects.keys())
        timer = context.window_manager.event_timer_add(TIMER_SECONDS, window=context.window)
        _active.update(steps=steps, timer=timer, window_manager=context.window_manager)
        status.running, status.cancel_requested = True, False
        status.show(Progress("start", 0.0, ""))
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        status = context.window_manager.meshformer_status
        if _active["steps"] is None:  # stopped from outside (a file was loaded)
            return {'CANCELLED'}
        escape = event.type == 'ESC' and event.value == 'PRESS' and point_in_rectangles(
            event.mouse_x, event.mouse_y, escape_rectangles(context.window))
        if escape or status.cancel_requested:
            stop_active_job()
            _redraw(context)
            self.report({'WARNING'}, "MeshFormer: cancelled" + self._kept_note())
            return {'CANCELLED'}
        if event.type == 'Z' and (event.ctrl or event.oskey) and event.value == 'PRESS':
            self.report({'WARNING'}, "MeshFormer: Undo waits until the job ends (or Cancel it)")
            return {'RUNNING_MODAL'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            status.show(next(_active["steps"]))
        except StopIteration as stop:
            _active["steps"] = None
            stop_active_job()
            return self._succeeded(context, stop.value)
        except JobError as error:
            _active["steps"] = None
            stop_active_job()
            self.report({'ERROR'}, report_text(error) + self._kept_note())
            return {'CANCELLED'}
        except Exception as error:  # a bug: the job is dropped, Blender goes on
            stop_active_job()
            self.report({'ERROR'}, f"MeshFormer failed: {type(error).__name__}: {error}")
            raise
        _redraw(context)
        return {'RUNNING_MODAL'}

    def _kept_note(self):
        kept = keep_partial_results(self._objects_before, self.bl_label)
        return f" ({len(kept)} finished result(s) kept: {', '.join(kept)})" if kept else ""

    def cancel(self, context):
        """Blender ends the operator (window closed, file loaded): stop the job."""
        stop_active_job()

    def _succeeded(self, context, result):
        message = self.finish(context, result)
        context.window_manager.meshformer_status.show(Progress("done", 1.0, ""))
        self.report({'INFO'}, f"MeshFormer: {message}")
        return {'FINISHED'}

    def finish(self, context, result):
        return _show_finished(context, result)


class MESHFORMER_OT_generate(_RunsSteps, bpy.types.Operator):
    """Reconstruct a textured mesh from views of the selection (or from the chosen view set or
    generator output) and import it into collection MeshFormer"""

    bl_idname = "meshformer.generate"
    bl_label = "MeshFormer Generate"

    @classmethod
    def poll(cls, context):
        return super().poll(context) and preferences.generate_poll(cls, context)

    def make_steps(self, context, poll_timeout):
        settings = context.scene.meshformer
        source = settings.input_source
        views = bpy.path.abspath(settings.view_set_folder) if source == 'VIEW_SET' else None
        generator = settings.generator_input() if source == 'GENERATOR' else None
        if source == 'VIEW_SET' and not settings.view_set_folder:
            raise JobError("No view-set folder is chosen", "pick the folder in the panel")
        objects = list(context.selected_objects) if source == 'SELECTED' else None
        if source == 'SELECTED' and settings.one_per_object:
            return workflow.generate_each_steps(objects, settings.generate_options(),
                                                poll_timeout)
        return workflow.generate_steps(objects, settings.generate_options(), views, generator,
                                       poll_timeout)


class MESHFORMER_OT_enhance_selected(_RunsSteps, bpy.types.Operator):
    """Sharpen the active mesh's geometry with the normals of its own views (its normal maps
    included), in place or as a copy (Object Mode)"""

    bl_idname = "meshformer.enhance_selected"
    bl_label = "MeshFormer Enhance Selected"

    def make_steps(self, context, poll_timeout):
        return workflow.enhance_steps(context.active_object,
                                      context.scene.meshformer.enhance_options(), poll_timeout)


class MESHFORMER_OT_cancel(bpy.types.Operator):
    """Stop the running MeshFormer job (its process is killed and its job folder removed)"""

    bl_idname = "meshformer.cancel"
    bl_label = "Cancel"

    @classmethod
    def poll(cls, context):
        return context.window_manager.meshformer_status.running

    def execute(self, context):
        context.window_manager.meshformer_status.cancel_requested = True
        return {'FINISHED'}


class MESHFORMER_OT_show_report(bpy.types.Operator):
    """Show the last run's report (timings, warnings, counts) in the Text Editor's text
    "MeshFormer Report"""

    bl_idname = "meshformer.show_report"
    bl_label = "Show Last Report"

    @classmethod
    def poll(cls, context):
        return bool(context.window_manager.meshformer_status.last_report)

    def execute(self, context):
        text = bpy.data.texts.get(REPORT_TEXT) or bpy.data.texts.new(REPORT_TEXT)
        text.from_string(context.window_manager.meshformer_status.last_report)
        self.report({'INFO'}, f"MeshFormer: the last report is in text '{REPORT_TEXT}'")
        return {'FINISHED'}

    def invoke(self, context, event):
        self.execute(context)
        return context.window_manager.invoke_popup(self, width=480)

    def draw(self, context):
        for line in context.window_manager.meshformer_status.last_report.splitlines()[:60]:
            self.layout.label(text=line)


def draw_status_bar(self, context):
    """The running job's stage and per cent in the status bar, with a Cancel button."""
    status = context.window_manager.meshformer_status
    if not status.running:
        return
    row = self.layout.row(align=True)
    row.progress(factor=status.progress, type='BAR',
                 text=f"MeshFormer {status.stage} {status.progress * 100:.0f}%")
    row.operator(MESHFORMER_OT_cancel.bl_idname, text="", icon='CANCEL')


def draw_object_menu(self, context):
    """Object menu entries (so F3 search finds them too)."""
    self.layout.separator()
    self.layout.operator(MESHFORMER_OT_generate.bl_idname, icon='MESH_MONKEY')
    self.layout.operator(MESHFORMER_OT_enhance_selected.bl_idname, icon='MOD_SMOOTH')


CLASSES = (MESHFORMER_OT_generate, MESHFORMER_OT_enhance_selected, MESHFORMER_OT_cancel,
           MESHFORMER_OT_show_report)


def register():
    bpy.app.handlers.load_pre.append(_on_file_load)
    bpy.app.handlers.load_post.append(_on_file_load)
    bpy.app.handlers.save_pre.append(_on_file_save)
    bpy.types.STATUSBAR_HT_header.append(draw_status_bar)
    bpy.types.VIEW3D_MT_object.append(draw_object_menu)


def unregister():
    stop_active_job()
    bpy.types.VIEW3D_MT_object.remove(draw_object_menu)
    bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
    for handlers, handler in ((bpy.app.handlers.load_pre, _on_file_load),
                              (bpy.app.handlers.load_post, _on_file_load),
                              (bpy.app.handlers.save_pre, _on_file_save)):
        if handler in handlers:
            handlers.remove(handler)
