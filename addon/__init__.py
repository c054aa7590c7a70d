"""MeshFormer for Blender: the add-on (everything that imports bpy). The heavy core runs in a
separate interpreter; see workflow.py for how a run goes and api.py for scripting."""

import bpy

from . import operators, panel, preferences, previews, settings

CLASSES = preferences.CLASSES + settings.CLASSES + operators.CLASSES + panel.CLASSES


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    settings.register_properties()
    operators.register()


def unregister():
    operators.unregister()
    previews.unregister()
    settings.unregister_properties()
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
