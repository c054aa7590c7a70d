"""View3D > Sidebar > MeshFormer: input, render and reconstruction options, the buttons, the
progress of the running job with thumbnails of its views, and the last result and report."""

import bpy

from ..meshformer_core.shared import options as defaults
from . import mesh_exchange, preferences, previews
from .operators import (
    MESHFORMER_OT_cancel,
    MESHFORMER_OT_enhance_selected,
    MESHFORMER_OT_generate,
    MESHFORMER_OT_show_report,
)


def _enhance_note(obj):
    """What Enhance Selected would work on, in a few words (or why it cannot)."""
    if obj is None or obj.type != 'MESH':
        return "Enhance: make a mesh active", 'INFO'
    if obj.mode != 'OBJECT':
        return "Enhance: needs Object Mode", 'ERROR'
    key = mesh_exchange.target_shape_key(obj)
    if key is not None:
        return f"Enhance: shape key '{key.name}'", 'SHAPEKEY_DATA'
    return f"Enhance: {obj.name}", 'MESH_DATA'


class MESHFORMER_PT_main(bpy.types.Panel):
    bl_label = "MeshFormer"
    bl_space_type = 'VIEW_3D'
    bl_region_type = 'UI'
    bl_category = "MeshFormer"

    def draw(self, context):
        settings = context.scene.meshformer
        status = context.window_manager.meshformer_status
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False

        box = layout.box()
        box.prop(settings, "input_source")
        if settings.input_source == 'SELECTED':
            box.label(text=f"{len(context.selected_objects)} object(s) selected")
            box.prop(settings, "views")
            box.prop(settings, "one_per_object")
            box.prop(settings, "camera")
        elif settings.input_source == 'VIEW_SET':
            box.prop(settings, "view_set_folder")
        else:
            box.prop(settings, "generator_layout")
            files = defaults.LAYOUT_FILES[settings.generator_layout]
            if files.folder:
                box.prop(settings, "generator_folder")
            else:
                box.prop(settings, "generator_colour")
                if files.normals != "none":
                    box.prop(settings, "generator_normals", text="Normal Grid"
                             + (" (optional)" if files.normals == "optional" else ""))
            if files.orthographic:
                box.prop(settings, "generator_ortho_scale")

        box = layout.box()
        box.label(text="Render")
        box.prop(settings, "resolution")
        box.prop(settings, "samples")
        box.prop(settings, "lighting")

        box = layout.box()
        box.label(text="Reconstruction")
        box.prop(settings, "preset")
        box.prop(settings, "engine")
        box.prop(settings, "texture_size")
        box.prop(settings, "enhance")
        row = box.row()
        row.enabled = settings.enhance
        row.prop(settings, "enhance_strength")
        box.prop(settings, "pack_images")
        box.prop(settings, "hide_source")

        box = layout.box()
        box.label(text="Enhance Selected")
        box.prop(settings, "enhance_iterations")
        box.prop(settings, "enhance_subdivide")
        box.prop(settings, "enhance_in_place")
        box.prop(settings, "enhance_modifiers")
        text, icon = _enhance_note(context.active_object)
        box.label(text=text, icon=icon)

        column = layout.column(align=True)
        column.scale_y = 1.4
        column.operator(MESHFORMER_OT_generate.bl_idname, text="Generate", icon='MESH_MONKEY')
        column.operator(MESHFORMER_OT_enhance_selected.bl_idname, text="Enhance Selected",
                        icon='MOD_SMOOTH')
        answer = preferences.engine_availability(settings.engine, context)
        if answer is not None and not answer.ok:  # Generate is greyed out: say why and the fix
            layout.label(text=answer.reason, icon='ERROR')
            layout.label(text=f"Fix: {answer.fix}")
        if status.running:
            layout.progress(factor=status.progress, type='BAR',
                            text=f"{status.stage}: {status.message}"[:60])
            layout.operator(MESHFORMER_OT_cancel.bl_idname, icon='CANCEL')
            icons = previews.view_icons()
            if icons:
                grid = layout.grid_flow(columns=3, even_columns=True, align=True)
                for icon_id in icons:
                    grid.template_icon(icon_value=icon_id, scale=3.0)
        if status.last_result:
            row = layout.row()
            row.label(text=status.last_result, icon='TIME')
            row.operator(MESHFORMER_OT_show_report.bl_idname, text="", icon='TEXT')
            if not status.running and previews.result_icon() is not None:
                layout.template_icon(icon_value=previews.result_icon(), scale=6.0)


CLASSES = (MESHFORMER_PT_main,)
