import importlib

import addon_utils
import bpy

from conftest import PACKAGE

REGISTERED_TYPES = ("MESHFORMER_OT_generate", "MESHFORMER_OT_enhance_selected",
                    "MESHFORMER_OT_cancel", "MESHFORMER_OT_check_environment",
                    "MESHFORMER_OT_install_network", "MESHFORMER_OT_cancel_network_install",
                    "MESHFORMER_OT_show_report",
                    "MESHFORMER_PT_main")


def _registered():
    return {
        "types": [name for name in REGISTERED_TYPES if hasattr(bpy.types, name)],
        "scene_settings": hasattr(bpy.types.Scene, "meshformer"),
        "status": hasattr(bpy.types.WindowManager, "meshformer_status"),
        "preferences": PACKAGE in bpy.context.preferences.addons,
    }


def test_register_and_unregister_twice_leave_nothing_behind(addon):
    everything = {"types": list(REGISTERED_TYPES), "scene_settings": True, "status": True,
                  "preferences": True}
    nothing = {"types": [], "scene_settings": False, "status": False, "preferences": False}
    assert _registered() == everything
    for _ in range(2):
        addon_utils.disable(PACKAGE, default_set=True)
        assert _registered() == nothing
        addon_utils.enable(PACKAGE, default_set=True)
        assert _registered() == everything
    assert bpy.context.scene.meshformer.resolution == 320
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    assert type(prefs).__name__ == "MeshFormerPreferences"
    assert (prefs.core_python, prefs.render_device) == ("", 'CPU')


def test_every_property_has_a_tooltip_and_the_operators_are_in_the_object_menu(addon):
    for struct in (bpy.types.Scene.bl_rna.properties["meshformer"].fixed_type,
                   bpy.types.WindowManager.bl_rna.properties["meshformer_status"].fixed_type,
                   type(bpy.context.preferences.addons[PACKAGE].preferences).bl_rna):
        missing = [prop.identifier for prop in struct.properties
                   if prop.identifier not in ("rna_type", "name", "bl_idname")
                   and not prop.description]
        assert missing == [], (struct.identifier, missing)
    for name in REGISTERED_TYPES[:-1]:
        assert getattr(bpy.types, name).__doc__, name  # the operator's tooltip
    menu_entries = [function.__name__ for function in bpy.types.VIEW3D_MT_object._dyn_ui_initialize()]
    assert "draw_object_menu" in menu_entries
    header_entries = [function.__name__
                      for function in bpy.types.STATUSBAR_HT_header._dyn_ui_initialize()]
    assert "draw_status_bar" in header_entries


def test_the_panels_view_counts_are_the_layouts(addon):
    layout = importlib.import_module(f"{PACKAGE}.meshformer_core.shared.layout")
    items = bpy.types.Scene.bl_rna.properties["meshformer"].fixed_type.properties["views"]
    assert [int(item.identifier) for item in items.enum_items] == list(layout.VIEW_COUNTS)
