import math

import bpy
import numpy as np
import pytest

from conftest import add_suzanne
from views_util import load_view_set, pixel_view_directions, project, world_vertices

RESOLUTION = 96


def _scene_state():
    """What rendering must leave exactly as it was."""
    scene = bpy.context.scene
    render = scene.render
    return {
        "render": (render.engine, render.resolution_x, render.resolution_y,
                   render.resolution_percentage, render.film_transparent, render.filepath,
                   render.image_settings.file_format),
        "camera": scene.camera.name if scene.camera else None,
        "view": (scene.view_settings.view_transform, scene.view_settings.look,
                 scene.view_settings.exposure),
        "frame": scene.frame_current,
        "world": scene.world.name if scene.world else None,
        "selection": sorted(obj.name for obj in bpy.context.selected_objects),
        "active": bpy.context.view_layer.objects.active.name,
        "hidden": {obj.name: (obj.hide_get(), obj.hide_render, obj.hide_viewport)
                   for obj in scene.objects},
        "materials": {obj.name: [slot.material.name if slot.material else None
                                 for slot in obj.material_slots] for obj in scene.objects},
        "scene_objects": sorted(obj.name for obj in scene.objects),
        "datablocks": {kind: sorted(item.name for item in getattr(bpy.data, kind))
                       for kind in ("objects", "meshes", "materials", "cameras", "lights",
                                    "scenes", "worlds", "images", "node_groups", "collections")},
    }


def _user_scene():
    """Suzanne (with a material) beside a camera, a light, a hidden cube and non-default
    render settings."""
    scene = bpy.context.scene
    bpy.ops.object.camera_add(location=(0, -6, 1))
    scene.camera = bpy.context.active_object
    bpy.ops.object.light_add(type='SUN')
    bpy.ops.mesh.primitive_cube_add(location=(4, 0, 0))
    cube = bpy.context.active_object
    cube.hide_set(True)
    cube.hide_render = True
    suzanne = add_suzanne()
    material = bpy.data.materials.new("Clay")
    if material.node_tree is None:
        material.use_nodes = True
    shader = material.node_tree.nodes["Principled BSDF"]
    shader.inputs["Base Color"].default_value = (0.8, 0.3, 0.2, 1.0)
    suzanne.data.materials.append(material)
    scene.render.engine = 'BLENDER_WORKBENCH'
    scene.render.resolution_x, scene.render.resolution_y = 640, 480
    scene.render.resolution_percentage = 50
    scene.view_settings.view_transform = 'Filmic'
    scene.frame_set(7)
    return suzanne


@pytest.mark.parametrize("camera", ["PERSPECTIVE", "ORTHOGRAPHIC"])
def test_six_views_of_suzanne(api, tmp_path, camera):
    suzanne = _user_scene()
    before = _scene_state()
    folder = tmp_path / "views"
    api.render_views([suzanne], str(folder), resolution=RESOLUTION, samples=4, camera=camera)
    assert _scene_state() == before

    transforms, frames = load_view_set(str(folder))
    assert len(frames) == 6
    assert (transforms["w"], transforms["h"]) == (RESOLUTION, RESOLUTION)
    assert transforms["normal_space"] == "world"
    vertices = world_vertices(suzanne)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    radius = np.linalg.norm(vertices - centre, axis=1).max()
    if camera == "ORTHOGRAPHIC":
        # Framed as orthographic generators frame the radius-0.5 object: 1.35 units across.
        assert transforms["camera_model"] == "ORTHOGRAPHIC"
        assert math.isclose(transforms["ortho_scale"], 2.7 * radius, rel_tol=1e-5)
        assert "camera_angle_x" not in transforms
    else:
        assert "camera_model" not in transforms
        assert math.isclose(transforms["camera_angle_x"], math.radians(30.0), rel_tol=1e-6)
    for frame in frames:
        mask, c2w = frame["mask"], frame["c2w"]
        # Framed like the standard layout: distance 4 x the bounding sphere's radius.
        assert math.isclose(np.linalg.norm(c2w[:3, 3] - centre), 4 * radius, rel_tol=1e-5)
        # The mask covers the object and the matrices are the cameras': every vertex projects
        # inside the image, onto the mask (within one pixel).
        xy, depth = project(vertices, c2w, transforms)
        assert (depth > 0).all()
        assert ((xy > 0) & (xy < RESOLUTION)).all()
        grown = mask.copy()
        for axis in (0, 1):
            for shift in (-1, 1):
                grown |= np.roll(mask, shift, axis=axis)
        columns, rows = np.floor(xy).astype(int).T
        assert grown[rows, columns].mean() > 0.995
        assert 0.05 < mask.mean() < 0.6
        # Flat albedo: the material's base colour, unlit (0.8, 0.3, 0.2 linear, stored sRGB).
        inside = mask & (frame["normal_alpha"] > 0.99)
        assert np.allclose(np.median(frame["rgb"][inside], axis=0), [0.906, 0.584, 0.485],
                           atol=0.01)
        # World normals, written linear: unit length (but where the pixel filter averages across
        # a crease; sRGB encoding would be off by ~0.3), and facing the camera. The mean cosine to
        # the viewing direction is that of a curved object: over the image of a sphere it is
        # 2/3 (the mean of sqrt(1 - r^2) over a disc), for Suzanne a little more.
        normal = frame["normal"][inside]
        length_error = np.abs(np.linalg.norm(normal, axis=1) - 1)
        assert np.median(length_error) < 0.005 and np.quantile(length_error, 0.9) < 0.05
        towards_camera = -pixel_view_directions(c2w, transforms)[inside]
        cosine = (normal * towards_camera).sum(axis=1)
        assert 0.6 < cosine.mean() < 0.85
        assert (cosine > 0).mean() > 0.97
