"""Add-on preferences: the core's Python interpreter, the network weights, the job folder, the
render device; Check Environment (here) and Create Environment (operators.py, as it runs for
minutes)."""

import os
import shutil
import tempfile

import bpy

from . import environment
from .runner import EXTENSION_ROOT, JobError, resolve_interpreter

# The extension's package (`bl_ext.<repo>.meshformer`): this module is `<package>.addon.preferences`.
ADDON_PACKAGE = __package__.rpartition(".")[0]


def checkout_python(root=EXTENSION_ROOT):
    """The interpreter of the checkout's `.venv` when the add-on runs from a checkout, else None."""
    for relative in (("bin", "python"), ("Scripts", "python.exe")):
        candidate = os.path.join(root, ".venv", *relative)
        if os.path.isfile(candidate):
            return candidate
    return None


def default_python():
    """The interpreter used when the preference is empty: $MESHFORMER_CORE_PYTHON, else the
    environment made by Create Environment, else the checkout's `.venv`, else `python3`
    (`python` on Windows) on PATH."""
    if os.environ.get("MESHFORMER_CORE_PYTHON"):
        return os.environ["MESHFORMER_CORE_PYTHON"]
    created = environment.venv_python(environment_folder())
    if os.path.isfile(created):
        return created
    return checkout_python() or shutil.which("python3") or shutil.which("python") or "python3"


def user_folder(subfolder):
    """A folder of this extension's own user directory (`bpy.utils.extension_path_user`); a
    temporary folder when the add-on was loaded as a plain module rather than as an extension."""
    try:
        return bpy.utils.extension_path_user(ADDON_PACKAGE, path=subfolder, create=True)
    except ValueError:
        path = os.path.join(tempfile.gettempdir(), "meshformer", subfolder)
        os.makedirs(path, exist_ok=True)
        return path


def environment_folder():
    return os.path.join(user_folder(""), "venv")


def get_preferences(context=None):
    """This add-on's preferences, or None when it is not enabled as an add-on (a script that
    imports the API directly)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return addon.preferences if addon else None


def core_python(context=None):
    prefs = get_preferences(context)
    chosen = bpy.path.abspath(prefs.core_python) if prefs and prefs.core_python else ""
    return chosen or default_python()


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


class MESHFORMER_OT_check_environment(bpy.types.Operator):
    """Run `meshformer doctor` with the core's interpreter and show its answer"""

    bl_idname = "meshformer.check_environment"
    bl_label = "Check Environment"

    def execute(self, context):
        prefs = get_preferences(context)
        try:
            ok, text = environment.doctor(resolve_interpreter(core_python(context)))
        except JobError as error:
            ok, text = False, str(error)
        if prefs:
            prefs.environment_report = text
        self.report({'INFO'} if ok else {'WARNING'}, text.splitlines()[0] if text else "no answer")
        return {'FINISHED'}


class MeshFormerPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_PACKAGE

    core_python: bpy.props.StringProperty(
        name="Core Python",
        description="Python interpreter with the core's packages (torch, numpy<2, scipy, trimesh, "
                    "xatlas). Empty: the created environment, the checkout's .venv, or python3",
        subtype='FILE_PATH')
    weights: bpy.props.StringProperty(
        name="Network Weights", description="Checkpoint for the network engine",
        subtype='FILE_PATH')
    job_folder: bpy.props.StringProperty(
        name="Job Folder",
        description="Where views and results of each run are written. Empty: the extension's "
                    "user folder", subtype='DIR_PATH')
    render_device: bpy.props.EnumProperty(
        name="Render Device", items=(('CPU', "CPU", "Cycles on the CPU"),
                                     ('GPU', "GPU", "Cycles on the GPU set up in Cycles' "
                                                    "preferences")),
        default='CPU')
    environment_report: bpy.props.StringProperty(name="Environment", default="")

    def draw(self, context):
        layout = self.layout
        column = layout.column()
        column.prop(self, "core_python")
        if not self.core_python:
            column.label(text=f"Using: {default_python()}", icon='INFO')
        row = column.row()
        row.operator(MESHFORMER_OT_check_environment.bl_idname, icon='CHECKMARK')
        row.operator("meshformer.create_environment", icon='CONSOLE')
        for line in self.environment_report.splitlines():
            column.label(text=line)
        column.separator()
        column.prop(self, "weights")
        column.prop(self, "job_folder")
        if not self.job_folder:
            column.label(text=f"Using: {user_folder('jobs')}", icon='INFO')
        column.prop(self, "render_device")


CLASSES = (MESHFORMER_OT_check_environment, MeshFormerPreferences)
