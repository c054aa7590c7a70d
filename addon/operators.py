"""Generate, Enhance Selected, Create Environment and Cancel: a thin layer over step
generators (`workflow`'s and `environment.create_steps`).

In the UI the operators are modal: a timer advances the generator one step per tick (one
rendered image, or whatever events the core has written), the progress bar follows, and Esc or
Cancel closes the generator, which kills the core and removes the job folder. In background
(`blender -b`, the `bpy` module), where timers never fire, `invoke` falls back to `execute`,
which runs the same generator blocking and prints progress. Both push one undo step on success.
"""

import sys

import bpy

from . import environment, preferences, workflow
from .runner import JobError, Progress

TIMER_SECONDS = 0.1


def report_text(error):
    return f"{error.message}. {error.hint}" if error.hint else error.message


def _redraw(context):
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == 'VIEW_3D':
                area.tag_redraw()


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
            self._steps = self.make_steps(context, poll_timeout=0.0)
        except JobError as error:
            self.report({'ERROR'}, report_text(error))
            return {'CANCELLED'}
        status.running, status.cancel_requested = True, False
        status.show(Progress("start", 0.0, ""))
        self._timer = context.window_manager.event_timer_add(TIMER_SECONDS, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        status = context.window_manager.meshformer_status
        if event.type == 'ESC' or status.cancel_requested:
            self._steps.close()
            self._stop(context)
            self.report({'WARNING'}, "MeshFormer: cancelled")
            return {'CANCELLED'}
        if event.type != 'TIMER':
            return {'PASS_THROUGH'}
        try:
            status.show(next(self._steps))
        except StopIteration as stop:
            self._stop(context)
            return self._succeeded(context, stop.value)
        except JobError as error:
            self._stop(context)
            self.report({'ERROR'}, report_text(error))
            return {'CANCELLED'}
        except Exception as error:  # a bug: the job is dropped, Blender goes on
            self._steps.close()
            self._stop(context)
            self.report({'ERROR'}, f"MeshFormer failed: {type(error).__name__}: {error}")
            raise
        _redraw(context)
        return {'RUNNING_MODAL'}

    def _stop(self, context):
        context.window_manager.event_timer_remove(self._timer)
        status = context.window_manager.meshformer_status
        status.running = status.cancel_requested = False
        _redraw(context)

    def _succeeded(self, context, result):
        message = self.finish(context, result)
        context.window_manager.meshformer_status.show(Progress("done", 1.0, ""))
        self.report({'INFO'}, f"MeshFormer: {message}")
        return {'FINISHED'}


def _show_result(context, result):
    status = context.window_manager.meshformer_status
    status.last_result = f"{result.object.name}: {result.timing_text()}"
    return status.last_result


class MESHFORMER_OT_generate(_RunsSteps, bpy.types.Operator):
    """Reconstruct a textured mesh from six views of the selection (or from the chosen view set or
    Zero123++ images) and import it into collection MeshFormer"""

    bl_idname = "meshformer.generate"
    bl_label = "Generate"

    def make_steps(self, context, poll_timeout):
        settings = context.scene.meshformer
        source = settings.input_source
        views = bpy.path.abspath(settings.view_set_folder) if source == 'VIEW_SET' else None
        zero123pp = (bpy.path.abspath(settings.zero123pp_rgb),
                     bpy.path.abspath(settings.zero123pp_normal)) if source == 'ZERO123PP' else None
        if source == 'VIEW_SET' and not settings.view_set_folder:
            raise JobError("No view-set folder is chosen", "pick the folder in the panel")
        if source == 'ZERO123PP' and not (settings.zero123pp_rgb and settings.zero123pp_normal):
            raise JobError("Zero123++ input needs both grid images",
                           "pick the RGB grid and the normal grid in the panel")
        objects = list(context.selected_objects) if source == 'SELECTED' else None
        return workflow.generate_steps(objects, settings.generate_options(), views, zero123pp,
                                       poll_timeout)

    def finish(self, context, result):
        return _show_result(context, result)


class MESHFORMER_OT_enhance_selected(_RunsSteps, bpy.types.Operator):
    """Sharpen the active mesh's geometry with the normals of its six views (its normal maps
    and modifiers included), in place or as a copy"""

    bl_idname = "meshformer.enhance_selected"
    bl_label = "Enhance Selected"

    def make_steps(self, context, poll_timeout):
        return workflow.enhance_steps(context.active_object,
                                      context.scene.meshformer.enhance_options(), poll_timeout)

    def finish(self, context, result):
        return _show_result(context, result)


class MESHFORMER_OT_create_environment(_RunsSteps, bpy.types.Operator):
    """Create a Python environment for the core in this extension's user folder and install the
    core's packages into it with pip (needs online access; takes minutes)"""

    bl_idname = "meshformer.create_environment"
    bl_label = "Create Environment"
    bl_options = {'REGISTER'}

    @classmethod
    def poll(cls, context):
        if not bpy.app.online_access:
            cls.poll_message_set("Online access is disabled (Preferences > System > Network)")
            return False
        return super().poll(context)

    def make_steps(self, context, poll_timeout):
        return environment.create_steps(sys.executable, preferences.environment_folder(),
                                        poll_timeout)

    def finish(self, context, python):
        prefs = preferences.get_preferences(context)
        if prefs:
            prefs.core_python = ""
            prefs.environment_report = f"Environment created: {python}"
        return f"environment created: {python}"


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


CLASSES = (MESHFORMER_OT_generate, MESHFORMER_OT_enhance_selected,
           MESHFORMER_OT_create_environment, MESHFORMER_OT_cancel)
