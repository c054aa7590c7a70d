"""Add-on preferences: the core's Python interpreter, the network engine's install, the network
weights, the job folder, the render device; Check Environment, Install Network Engine and the
cached check that tells Generate whether the chosen engine can run."""

import os
import sys
import tempfile

import bpy

from . import environment
from .runner import CorePython, JobError, Progress, resolve_interpreter

# The extension's package (`bl_ext.<repo>.meshformer`): this module is `<package>.addon.preferences`.
ADDON_PACKAGE = __package__.rpartition(".")[0]
PREFERENCES_PLACE = "Edit > Preferences > Add-ons > MeshFormer"
TIMER_SECONDS = 0.25


def wheels_folder():
    """Where Blender's extension system installs extensions' wheels for this Python:
    EXTENSIONS/.local/lib/pythonX.Y/site-packages, the same layout on every platform."""
    return os.path.join(bpy.utils.user_resource('EXTENSIONS'), ".local", "lib",
                        "python{}.{}".format(*sys.version_info[:2]), "site-packages")


def user_folder(subfolder):
    """A folder of this extension's own user directory (`bpy.utils.extension_path_user`); a
    temporary folder when the add-on was loaded as a plain module rather than as an extension."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path=subfolder, create=True)
    except ValueError:
        path = os.path.join(tempfile.gettempdir(), "meshformer", subfolder)
        os.makedirs(path, exist_ok=True)
        return path


def network_folder():
    """Where Install Network Engine puts PyTorch (used only once complete)."""
    return os.path.join(user_folder(""), "network")


def blender_python():
    """Blender's own Python (`sys.executable` inside Blender; with the `bpy` module, the Python
    that imported it), with the extension's installed wheels and, once installed, the network
    engine on its path."""
    folders = [wheels_folder()]
    if environment.network_complete(network_folder()):
        folders.append(network_folder())
    return CorePython(sys.executable, [folder for folder in folders if os.path.isdir(folder)])


def get_preferences(context=None):
    """This add-on's preferences, or None when it is not enabled as an add-on (a script that
    imports the API directly)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def chosen_python(context=None):
    """(interpreter, where it was chosen) when the user chose one: the Core Python preference,
    else $MESHFORMER_CORE_PYTHON; ("", "") when the core runs on Blender's own Python."""
    prefs = get_preferences(context)
    if prefs and prefs.core_python:
        return bpy.path.abspath(prefs.core_python), "the Core Python preference"
    if os.environ.get("MESHFORMER_CORE_PYTHON"):
        return os.environ["MESHFORMER_CORE_PYTHON"], "$MESHFORMER_CORE_PYTHON"
    return "", ""


def core_python(context=None):
    """The core's interpreter: the one the user chose (`chosen_python`), with its own packages,
    else Blender's own Python with the extension's wheels (`blender_python`)."""
    chosen, _ = chosen_python(context)
    return CorePython(chosen) if chosen else blender_python()


def interpreter_source(context=None):
    """Where `core_python` came from, for the preferences."""
    return chosen_python(context)[1] or "Blender's own Python with the extension's packages"


def job_root(context=None):
    prefs = get_preferences(context)
    if prefs and prefs.job_folder:
        path = bpy.path.abspath(prefs.job_folder)
        os.makedirs(path, exist_ok=True)
        return path
    return user_folder("jobs")


def weights_path(context=None):
    prefs = get_preferences(context)
    return bpy.path.abspath(prefs.weights) if prefs and prefs.weights else ""


def render_device(context=None):
    prefs = get_preferences(context)
    return prefs.render_device if prefs else "CPU"


_AVAILABILITY = environment.AvailabilityCache()


def engine_availability(engine, context=None, wait=False):
    """Whether `engine` can run with the current preferences: an `environment.Availability`, or
    None while the check is still running (`wait`: block until it is known). Cached per
    interpreter, its paths, engine and weights, so a changed preference gets a fresh check."""
    python = core_python(context)
    weights = weights_path(context)
    stamp = os.path.getmtime(weights) if weights and os.path.isfile(weights) else None
    key = (str(python), python.paths, engine, weights, stamp)
    on_blender_python = not chosen_python(context)[0]

    def compute():  # on a worker thread: no bpy in here
        try:
            resolved = resolve_interpreter(python)
        except JobError as error:
            return environment.Availability(False, error.message, error.hint)
        return environment.availability(resolved, engine, weights, on_blender_python,
                                        PREFERENCES_PLACE)

    if wait:
        return _AVAILABILITY.wait(key, compute)
    started, _ = _AVAILABILITY.peek(key)
    answer = _AVAILABILITY.get(key, compute)
    if not started and answer is None and not bpy.app.background:
        bpy.app.timers.register(_redraw_when_known(key), first_interval=TIMER_SECONDS)
    return answer


def _redraw_when_known(key):
    """A timer that redraws the panels once the check for `key` has answered."""
    def tick():
        started, answer = _AVAILABILITY.peek(key)
        if started and answer is None:
            return TIMER_SECONDS
        _redraw_all()
        return None
    return tick


def _redraw_all():
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            area.tag_redraw()


def generate_poll(operator_class, context):
    """Generate's poll: False, with the reason and the fix as the poll message, while the chosen
    engine cannot run (or is still being checked). In background (scripts, `blender -b`) no
    button is drawn, so the run itself reports what is wrong."""
    if bpy.app.background:
        return True
    answer = engine_availability(context.scene.meshformer.engine, context)
    if answer is None:
        operator_class.poll_message_set("Checking the core's Python...")
        return False
    if not answer.ok:
        operator_class.poll_message_set(f"{answer.reason}. Fix: {answer.fix}")
    return answer.ok


class MESHFORMER_OT_check_environment(bpy.types.Operator):
    """Run `meshformer doctor` with the core's interpreter and show its answer"""

    bl_idname = "meshformer.check_environment"
    bl_label = "Check Environment"

    def execute(self, context):
        prefs = get_preferences(context)
        _AVAILABILITY.clear()
        try:
            ok, text = environment.doctor(resolve_interpreter(core_python(context)))
        except JobError as error:
            ok, text = False, str(error)
        if prefs:
            prefs.environment_report = text
        self.report({'INFO'} if ok else {'WARNING'}, text.splitlines()[0] if text else "no answer")
        return {'FINISHED'}


class NetworkInstall:
    """The state of the running network-engine install, drawn by the preferences."""
    running = False
    cancel_requested = False
    progress = Progress("network", 0.0, "")


class MESHFORMER_OT_install_network(bpy.types.Operator):
    """Install PyTorch for the network engines beside the extension with pip (needs online
    access). The fit engine needs none of it"""

    bl_idname = "meshformer.install_network"
    bl_label = "Install Network Engine"

    @classmethod
    def poll(cls, context):
        if not bpy.app.online_access:
            cls.poll_message_set("Online access is disabled (Preferences > System > Network)")
            return False
        return not NetworkInstall.running

    def _steps(self, context, poll_timeout):
        prefs = get_preferences(context)
        build = prefs.network_build if prefs else "CPU"
        return environment.network_install_steps(sys.executable, network_folder(), build,
                                                 poll_timeout=poll_timeout)

    def _finished(self, folder):
        NetworkInstall.running = False
        _AVAILABILITY.clear()
        self.report({'INFO'}, f"MeshFormer: network engine installed in {folder}")
        return {'FINISHED'}

    def _failed(self, error):
        NetworkInstall.running = False
        self.report({'ERROR'}, f"{error.message}. {error.hint}")
        return {'CANCELLED'}

    def execute(self, context):
        from .workflow import run_blocking

        NetworkInstall.running = True
        try:
            folder = run_blocking(self._steps(context, poll_timeout=0.25))
        except JobError as error:
            return self._failed(error)
        finally:
            NetworkInstall.running = False
        return self._finished(folder)

    def invoke(self, context, event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        self._generator = self._steps(context, poll_timeout=0.0)
        NetworkInstall.running, NetworkInstall.cancel_requested = True, False
        NetworkInstall.progress = Progress("network", 0.0, "starting pip")
        self._timer = context.window_manager.event_timer_add(TIMER_SECONDS, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {'RUNNING_MODAL'}

    def modal(self, context, event):
        if event.type != 'TIMER' and not NetworkInstall.cancel_requested:
            return {'PASS_THROUGH'}
        try:
            if NetworkInstall.cancel_requested:
                self._generator.close()
                self.report({'WARNING'}, "MeshFormer: network engine install cancelled")
                NetworkInstall.running = False
                return {'CANCELLED'}
            NetworkInstall.progress = next(self._generator)
        except StopIteration as stop:
            return self._finished(stop.value)
        except JobError as error:
            return self._failed(error)
        except Exception:  # a bug: pip is stopped, Blender goes on
            self._generator.close()
            NetworkInstall.running = False
            raise
        finally:
            if not NetworkInstall.running:
                context.window_manager.event_timer_remove(self._timer)
            _redraw_all()
        return {'RUNNING_MODAL'}


class MESHFORMER_OT_cancel_network_install(bpy.types.Operator):
    """Stop the network engine's install (pip is killed, nothing half-installed is kept)"""

    bl_idname = "meshformer.cancel_network_install"
    bl_label = "Cancel Install"

    @classmethod
    def poll(cls, context):
        return NetworkInstall.running

    def execute(self, context):
        NetworkInstall.cancel_requested = True
        return {'FINISHED'}


def _preferences_changed(self, context):
    _AVAILABILITY.clear()


class MeshFormerPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    core_python: bpy.props.StringProperty(
        name="Core Python",
        description="A Python 3.11-3.13 interpreter with the core's packages (numpy, scipy, "
                    "pillow, trimesh, xatlas; torch for the network engine). Empty: "
                    "$MESHFORMER_CORE_PYTHON, else Blender's own Python with the extension's "
                    "packages", subtype='FILE_PATH', update=_preferences_changed)
    network_build: bpy.props.EnumProperty(
        name="PyTorch Build",
        description="Which PyTorch 'Install Network Engine' installs: the CPU build (small, "
                    "any machine) or the CUDA build (large, NVIDIA GPUs)",
        items=[(key, build.label, f"{build.description} ({build.size})")
               for key, build in environment.NETWORK_BUILDS.items()],
        default="CPU")
    weights: bpy.props.StringProperty(
        name="Network Weights", description="Checkpoint for the network engine",
        subtype='FILE_PATH', update=_preferences_changed)
    job_folder: bpy.props.StringProperty(
        name="Job Folder",
        description="Where views and results of each run are written. Empty: the extension's "
                    "user folder", subtype='DIR_PATH')
    render_device: bpy.props.EnumProperty(
        name="Render Device", items=(('CPU', "CPU", "Cycles on the CPU"),
                                     ('GPU', "GPU", "Cycles on the GPU set up in Cycles' "
                                                    "preferences")),
        default='CPU', description="Where Cycles renders the views of the selection")
    environment_report: bpy.props.StringProperty(
        name="Environment", default="", description="The last Check Environment answer")

    def draw(self, context):
        layout = self.layout
        column = layout.column()
        column.prop(self, "core_python")
        column.label(text=f"Using: {core_python(context)} ({interpreter_source(context)})",
                     icon='INFO')
        column.operator(MESHFORMER_OT_check_environment.bl_idname, icon='CHECKMARK')
        for line in self.environment_report.splitlines():
            column.label(text=line)

        box = layout.box()
        box.label(text="Network engine (optional; the fit engine needs nothing more)")
        box.prop(self, "network_build")
        build = environment.NETWORK_BUILDS[self.network_build]
        box.label(text=f"{build.label}: {build.size}; {build.description}")
        if NetworkInstall.running:
            progress = NetworkInstall.progress
            box.progress(factor=progress.fraction, type='BAR', text=progress.message)
            box.operator(MESHFORMER_OT_cancel_network_install.bl_idname, icon='CANCEL')
        else:
            installed = environment.network_complete(network_folder())
            box.label(text=f"Installed in {network_folder()}" if installed else "Not installed",
                      icon='CHECKMARK' if installed else 'DOT')
            box.operator(MESHFORMER_OT_install_network.bl_idname, icon='IMPORT',
                         text="Reinstall Network Engine" if installed else
                         MESHFORMER_OT_install_network.bl_label)
        box.prop(self, "weights")

        column = layout.column()
        column.prop(self, "job_folder")
        if not self.job_folder:
            column.label(text=f"Using: {user_folder('jobs')}", icon='INFO')
        column.prop(self, "render_device")


CLASSES = (MESHFORMER_OT_check_environment, MESHFORMER_OT_install_network,
           MESHFORMER_OT_cancel_network_install, MeshFormerPreferences)
