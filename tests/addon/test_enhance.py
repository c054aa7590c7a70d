"""Enhance Selected on a noisy sphere whose shading normals are the true ones (as a scan with
measured normals, or a mesh with a baked normal layer): the geometry moves towards them."""

import bpy
import numpy as np

NOISE = 0.012  # of a radius-0.5 sphere


def _noisy_sphere():
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=0.5, location=(0.2, 0.1, 0.3))
    sphere = bpy.context.active_object
    mesh = sphere.data
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    radial = co / np.linalg.norm(co, axis=1, keepdims=True)
    co += radial * np.random.default_rng(0).normal(0.0, NOISE, len(co))[:, None]
    mesh.vertices.foreach_set("co", co.ravel())
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.update()
    mesh.normals_split_custom_set_from_vertices(radial.tolist())
    return sphere


def _positions(obj):
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    return co.reshape(-1, 3)


def normal_error_degrees(obj):
    """Mean angle between the faces' geometric normals and the sphere's true normal there."""
    co = _positions(obj)
    faces = np.array([p.vertices[:] for p in obj.data.polygons])
    a, b, c = co[faces[:, 0]], co[faces[:, 1]], co[faces[:, 2]]
    normals = np.cross(b - a, c - a)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    centres = (a + b + c) / 3
    true = centres / np.linalg.norm(centres, axis=1, keepdims=True)
    return float(np.degrees(np.arccos(np.clip((normals * true).sum(axis=1), -1, 1))).mean())


def _small_settings():
    settings = bpy.context.scene.meshformer
    settings.resolution, settings.samples = 128, 4
    settings.enhance_strength, settings.enhance_iterations = 0.9, 3


def test_enhance_in_place_lowers_the_normal_error_and_undo_restores_it(addon, job_folder):
    sphere = _noisy_sphere()
    name = sphere.name
    noisy = _positions(sphere)
    error_before = normal_error_degrees(sphere)
    _small_settings()
    bpy.ops.ed.undo_push(message="before enhance")
    assert bpy.ops.meshformer.enhance_selected() == {'FINISHED'}
    # In the UI Blender pushes one undo step when an operator with the UNDO flag finishes; in
    # background it does not, so the test pushes that step itself.
    assert 'UNDO' in bpy.types.MESHFORMER_OT_enhance_selected.bl_options
    bpy.ops.ed.undo_push(message="Enhance Selected")
    sphere = bpy.data.objects[name]
    enhanced = _positions(sphere)
    error_after = normal_error_degrees(sphere)
    assert error_after < 0.25 * error_before, (error_before, error_after)
    assert len(bpy.data.objects) == 1
    # The enhancement moved the vertices a little, not the sphere.
    assert np.abs(enhanced - noisy).max() < 0.1
    assert list(job_folder.iterdir()) == []

    bpy.ops.ed.undo()
    assert np.allclose(_positions(bpy.data.objects[name]), noisy)
    bpy.ops.ed.redo()
    assert np.allclose(_positions(bpy.data.objects[name]), enhanced)


def test_enhance_as_copy_keeps_the_original(api, job_folder):
    sphere = _noisy_sphere()
    noisy = _positions(sphere)
    copy = api.enhance(sphere, in_place=False, resolution=128, samples=4)
    assert copy.name == f"{sphere.name}_enhanced" and copy.data is not sphere.data
    assert np.allclose(_positions(sphere), noisy)
    assert normal_error_degrees(copy) < 0.25 * normal_error_degrees(sphere)
    assert np.allclose(np.array(copy.matrix_world), np.array(sphere.matrix_world))
