"""Enhance Selected on a noisy sphere whose shading normals are the true ones (as a scan with
measured normals, or a mesh with a baked normal layer): the geometry moves towards them."""

import bpy
import numpy as np
import pytest

from conftest import jobs_left

NOISE = 0.012  # of a radius-0.5 sphere
LOOSE = 3  # loose vertices added by _noisy_sphere(loose=True), the last of them on an edge


def _noisy_sphere(loose=False):
    """A noisy ico sphere whose custom normals are the true sphere's; with `loose`, LOOSE loose
    vertices (two of them joined by a loose edge) outside it."""
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=0.5, location=(0.2, 0.1, 0.3))
    sphere = bpy.context.active_object
    mesh = sphere.data
    if loose:
        first = len(mesh.vertices)
        mesh.vertices.add(LOOSE)
        mesh.vertices.foreach_set("co", np.concatenate([
            _positions(sphere)[:first].ravel(),
            [0.9, 0.0, 0.0, 0.0, 0.9, 0.0, 0.0, 0.0, 0.9]]))
        mesh.edges.add(1)
        mesh.edges[-1].vertices = (first + 1, first + 2)
        mesh.update()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    radial = co / np.linalg.norm(co, axis=1, keepdims=True)
    co += radial * np.random.default_rng(0).normal(0.0, NOISE, len(co))[:, None] \
        * (np.arange(len(co)) < len(co) - (LOOSE if loose else 0))[:, None]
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


def normal_error_degrees(obj, co=None, faces=None):
    """Mean angle between the faces' geometric normals and the sphere's true normal there (of
    `obj`'s mesh, or of positions `co` (n, 3) with its faces or `faces` (m, 3))."""
    co = _positions(obj) if co is None else co
    faces = np.array([p.vertices[:] for p in obj.data.polygons]) if faces is None else faces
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
    assert jobs_left(job_folder) == []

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


def test_enhance_refuses_edit_mode(addon, job_folder):
    _noisy_sphere()
    bpy.ops.object.mode_set(mode='EDIT')
    with pytest.raises(RuntimeError, match=r"works in Object Mode.*Edit Mode.*Tab"):
        bpy.ops.meshformer.enhance_selected()
    bpy.ops.object.mode_set(mode='OBJECT')
    assert jobs_left(job_folder) == []


def _key_positions(key):
    co = np.empty(len(key.data) * 3)
    key.data.foreach_get("co", co)
    return co.reshape(-1, 3)


def test_enhance_writes_the_active_shape_key(addon, job_folder):
    """The active key's shape is what is rendered and solved, and only it moves."""
    sphere = _noisy_sphere()
    noisy = _positions(sphere)
    radial = noisy / np.linalg.norm(noisy - [0, 0, 0], axis=1, keepdims=True)
    basis = sphere.shape_key_add(name="Basis")
    basis.data.foreach_set("co", (0.45 * radial).ravel())  # a smaller, clean sphere
    sphere.data.vertices.foreach_set("co", (0.45 * radial).ravel())
    key = sphere.shape_key_add(name="Noisy", from_mix=False)
    key.data.foreach_set("co", noisy.ravel())
    key.value = 1.0
    sphere.active_shape_key_index = 1
    error_before = normal_error_degrees(sphere, noisy)
    _small_settings()
    assert bpy.ops.meshformer.enhance_selected() == {'FINISHED'}
    keys = sphere.data.shape_keys.key_blocks
    assert normal_error_degrees(sphere, _key_positions(keys["Noisy"])) < 0.25 * error_before
    assert np.allclose(_key_positions(keys["Basis"]), 0.45 * radial)
    assert np.allclose(_positions(sphere), 0.45 * radial)


def test_enhance_keeps_loose_geometry_and_attributes_of_a_mirrored_mesh(addon, job_folder):
    sphere = _noisy_sphere(loose=True)
    sphere.scale = (-1.0, 1.0, 1.0)
    mesh = sphere.data
    group = sphere.vertex_groups.new(name="Top")
    group.add([v.index for v in mesh.vertices if v.co.z > 0.2], 0.7, 'REPLACE')
    for name in ("Red", "Blue"):
        mesh.materials.append(bpy.data.materials.new(name))
    indices = (np.arange(len(mesh.polygons)) % 2).astype(np.int32)
    mesh.polygons.foreach_set("material_index", indices)
    heat = mesh.attributes.new("heat", 'FLOAT', 'POINT')
    heat.data.foreach_set("value", np.linspace(0, 1, len(mesh.vertices)))

    def state():
        uv = np.empty(len(mesh.loops) * 2)
        mesh.uv_layers.active.data.foreach_get("uv", uv)
        values = np.empty(len(mesh.vertices))
        mesh.attributes["heat"].data.foreach_get("value", values)
        material = np.empty(len(mesh.polygons), dtype=np.int32)
        mesh.polygons.foreach_get("material_index", material)
        weights = [(v.index, g.weight) for v in mesh.vertices for g in v.groups]
        return (len(mesh.vertices), len(mesh.edges), len(mesh.polygons), uv.tolist(),
                values.tolist(), material.tolist(), weights, mesh.name)

    before, loose_before = state(), _positions(sphere)[-LOOSE:]
    error_before = normal_error_degrees(sphere)
    _small_settings()
    assert bpy.ops.meshformer.enhance_selected() == {'FINISHED'}
    sphere = bpy.data.objects[sphere.name]
    mesh = sphere.data
    assert state() == before
    assert np.array_equal(_positions(sphere)[-LOOSE:], loose_before)
    assert normal_error_degrees(sphere) < 0.25 * error_before


def test_enhance_the_modifier_result_into_a_new_object(api, job_folder):
    sphere = _noisy_sphere()
    array = sphere.modifiers.new("Array", 'ARRAY')
    array.relative_offset_displace = (1.3, 0.0, 0.0)
    noisy = _positions(sphere)
    result = api.enhance(sphere, modifiers="EVALUATED", resolution=128, samples=4)
    assert result.name == f"{sphere.name}_enhanced" and not result.modifiers
    assert len(result.data.polygons) == 2 * len(sphere.data.polygons)
    assert np.allclose(_positions(sphere), noisy) and sphere.modifiers[0].name == "Array"
    first_copy = _positions(result)[:len(noisy)]
    assert np.abs(first_copy - noisy).max() < 0.1  # in place, not moved
    faces = np.array([p.vertices[:] for p in result.data.polygons])[:len(sphere.data.polygons)]
    assert normal_error_degrees(result, first_copy, faces) < 0.35 * normal_error_degrees(sphere)


def test_enhance_the_base_mesh_under_its_modifiers(api, job_folder):
    sphere = _noisy_sphere()
    sphere.modifiers.new("Array", 'ARRAY').relative_offset_displace = (1.3, 0.0, 0.0)
    error_before = normal_error_degrees(sphere)
    result = api.enhance(sphere, resolution=128, samples=4)
    assert result == sphere and sphere.modifiers[0].name == "Array"
    assert normal_error_degrees(sphere) < 0.25 * error_before
