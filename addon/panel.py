"""View3D > Sidebar > MeshFormer: input, render and reconstruction options, the buttons, the
progress of the running job and the last result."""

import bpy

from .operators import MESHFORMER_OT_cancel, MESHFORMER_OT_enhance_selected, \
    MESHFORMER_OT_generate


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
        elif settings.input_source == 'VIEW_SET':
            box.prop(settings, "view_set_folder")
        else:
            box.prop(settings, "zero123pp_rgb")
            box.prop(settings, "zero123pp_normal")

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

        box = layout.box()
        box.label(text="Enhance Selected")
        box.prop(settings, "enhance_iterations")
        box.prop(settings, "enhance_subdivide")
        box.prop(settings, "enhance_in_place")

        column = layout.column(align=True)
        column.scale_y = 1.4
        column.operator(MESHFORMER_OT_generate.bl_idname, icon='MESH_MONKEY')
        column.operator(MESHFORMER_OT_enhance_selected.bl_idname, icon='MOD_SMOOTH')
        if status.running:
            layout.progress(factor=status.progress, type='BAR',
                            text=f"{status.stage}: {status.message}"[:60])
            layout.operator(MESHFORMER_OT_cancel.bl_idname, icon='CANCEL')
        if status.last_result:
            layout.label(text=status.last_result, icon='TIME')


CLASSES = (MESHFORMER_PT_main,)
