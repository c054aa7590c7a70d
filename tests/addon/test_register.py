import addon_utils
import bpy

from conftest import PACKAGE

REGISTERED_TYPES = ("MESHFORMER_OT_generate", "MESHFORMER_OT_enhance_selected",
                    "MESHFORMER_OT_cancel", "MESHFORMER_OT_check_environment",
                    "MESHFORMER_OT_create_environment", "MESHFORMER_PT_main")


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
