"""bake: MikkTSpace tangents against Blender's, colour and normal maps baked from rendered views
and decoded back."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from meshformer_core import render
from meshformer_core.formats.viewset import ViewSet
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh, vertex_normals
from meshformer_core.shared import layout
from meshformer_core.texture import bake
from meshformer_core.texture.uv import unwrap

FOV = np.radians(layout.FOV_DEG)
CAMERAS = np.array(layout.standard_cameras())
VIEW_SIZE = 160


def _angles(a, b):
    """Degrees between unit rows of a and b."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)))


def _colour_field(points):
    """A smooth procedural colour (k, 3) in [0, 1] of world points (k, 3): the 'texture'."""
    wave = np.sin(np.array([4.0, 5.0, 3.0]) * points + [1.0, 2.0, 0.5])
    return np.clip(0.5 + 0.35 * wave * np.cos(3.0 * points[:, [1, 2, 0]]), 0.0, 1.0)


def _bumpy_sphere():
    """(directions (n, 3), faces, bumpy vertices, their normals): a radius-0.4 icosphere with
    bumps of 3 % of the radius."""
    ico = trimesh.creation.icosphere(4)
    d, faces = np.asarray(ico.vertices), np.asarray(ico.faces)
    bump = 0.03 * np.sin(6 * d[:, :1]) * np.sin(6 * d[:, 1:2]) * np.sin(6 * d[:, 2:])
    vertices = 0.4 * d * (1.0 + bump)
    return d, faces, vertices, vertex_normals(vertices, faces)


def test_tangents_match_blender_mikktspace():
    bpy = pytest.importorskip("bpy")
    sphere = trimesh.creation.icosphere(3)
    wobbly = sphere.vertices * (1.0 + 0.15 * np.sin(4.0 * sphere.vertices[:, :1]))
    vertices, faces, uv, _ = unwrap(wobbly * [1.0, 0.8, 0.6], sphere.faces)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    data = bpy.data.meshes.new("t")
    data.from_pydata(vertices.tolist(), [], faces.tolist())
    data.shade_smooth()
    layer = data.uv_layers.new(name="UVMap")
    loops = len(data.loops)
    vertex = np.zeros(loops, dtype=np.int32)
    data.loops.foreach_get("vertex_index", vertex)
    layer.data.foreach_set("uv", uv[vertex].ravel())
    data.calc_tangents(uvmap="UVMap")
    tangent, sign, normal = np.zeros(loops * 3), np.zeros(loops), np.zeros(loops * 3)
    data.loops.foreach_get("tangent", tangent)
    data.loops.foreach_get("bitangent_sign", sign)
    data.loops.foreach_get("normal", normal)
    # Blender's smooth normals are per vertex here (vertices are split at the seams).
    per_vertex_normal = np.zeros((len(vertices), 3))
    per_vertex_normal[vertex] = normal.reshape(-1, 3)
    ours = bake.tangents(vertices, faces, uv, per_vertex_normal)
    angle = _angles(tangent.reshape(-1, 3), ours[vertex, :3])
    print(f"tangent angle to Blender: mean {angle.mean():.4f} deg, max {angle.max():.4f} deg")
    assert angle.mean() < 0.05 and np.percentile(angle, 99) < 0.5
    assert np.mean(sign == ours[vertex, 3]) > 0.999


def test_tangent_frame_is_orthonormal_and_follows_uv():
    """The tangent points along +u and the bitangent along +v on a planar, mirrored chart."""
    vertices = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0.0]])
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    uv = np.array([[0, 0], [1, 0], [0, 1.0]])
    frame = bake.tangents(vertices, np.array([[0, 1, 2]]), uv, normals)
    np.testing.assert_allclose(frame, np.tile([1.0, 0, 0, 1], (3, 1)), atol=1e-12)
    mirrored = bake.tangents(vertices, np.array([[0, 1, 2]]), uv * [1, -1], normals)
    np.testing.assert_allclose(mirrored, np.tile([1.0, 0, 0, -1], (3, 1)), atol=1e-12)


def test_albedo_bake_of_a_textured_cube_reproduces_the_texture():
    box = trimesh.creation.box((0.6, 0.6, 0.6))
    vertices, faces, uv, _ = unwrap(box.vertices, box.faces)
    truth = Mesh(vertices, faces, uv=uv)
    surface = bake.texels(truth, 256)
    encoded = np.round(_colour_field(surface.points) * 255).astype(np.uint8)
    truth.albedo = bake.fill_outside(encoded, surface.rows, surface.cols, 256)
    views = render.render_view_set(truth, rig(CAMERAS, VIEW_SIZE, VIEW_SIZE, fov_x=FOV))
    # A different atlas: the cube subdivided and unwrapped again.
    finer = box.subdivide()
    vertices, faces, uv, _ = unwrap(finer.vertices, finer.faces)
    target = Mesh(vertices, faces, uv=uv)
    albedo = bake.bake_albedo(target, views, size=256)
    assert albedo.shape == (256, 256, 3) and albedo.dtype == np.uint8
    texels = bake.texels(target, 256)
    error = albedo[texels.rows, texels.cols] / 255.0 - _colour_field(texels.points)
    psnr = -10.0 * np.log10(np.mean(error ** 2))
    print(f"albedo PSNR {psnr:.2f} dB")
    assert psnr > 30.0


def test_albedo_has_no_holes_where_no_view_looks():
    """Views from above only: the unseen bottom takes the diffused colour, not black."""
    sphere = trimesh.creation.icosphere(3)
    vertices, faces, uv, _ = unwrap(sphere.vertices * 0.4, sphere.faces)
    colours = np.tile([0.8, 0.3, 0.1], (len(vertices), 1)).astype(np.float32)
    views = render.render_view_set(Mesh(vertices, faces, vertex_colors=colours),
                                   rig(layout.orbit_cameras([0, 120, 240], [60, 60, 60]), 96, 96,
                                       fov_x=FOV))
    albedo = bake.bake_albedo(Mesh(vertices, faces, uv=uv), views, size=128)
    np.testing.assert_allclose(albedo.reshape(-1, 3) / 255.0,
                               np.tile([0.8, 0.3, 0.1], (128 * 128, 1)), atol=2 / 255)


def test_both_maps_from_one_view_texels_are_the_maps_baked_alone():
    """The pipeline makes the texels and the views' visibility once for both maps; a stale or
    mismatched share would show here as a different map."""
    directions, faces, bumpy, bumpy_normals = _bumpy_sphere()
    colours = _colour_field(bumpy).astype(np.float32)
    views = render.render_view_set(Mesh(bumpy, faces, vertex_colors=colours,
                                        vertex_normals=bumpy_normals),
                                   rig(CAMERAS, 96, 96, fov_x=FOV))
    vertices, new_faces, uv, _ = unwrap(0.4 * directions, faces)
    smooth = Mesh(vertices, new_faces, uv=uv)
    viewed = bake.view_texels(smooth, views, 128)
    assert all(len(seen.index) > 0 for seen in viewed.sightings)
    np.testing.assert_array_equal(bake.bake_albedo(smooth, views, size=128, viewed=viewed),
                                  bake.bake_albedo(smooth, views, size=128))
    np.testing.assert_array_equal(bake.bake_normal_map(smooth, views, size=128, viewed=viewed),
                                  bake.bake_normal_map(smooth, views, size=128))


def test_normal_map_from_views_carries_the_bumps_onto_the_smooth_sphere():
    directions, faces, bumpy, bumpy_normals = _bumpy_sphere()
    views = render.render_view_set(Mesh(bumpy, faces, vertex_normals=bumpy_normals),
                                   rig(CAMERAS, VIEW_SIZE, VIEW_SIZE, fov_x=FOV))
    vertices, new_faces, uv, source = unwrap(0.4 * directions, faces)
    smooth = Mesh(vertices, new_faces, uv=uv)
    smooth.normal_map = bake.bake_normal_map(smooth, views, size=256)
    decoded = bake.decode_normal_map(smooth)
    seen = np.abs(directions[source, 2]) < 0.3  # the six views see the equator well
    decoded_error = _angles(decoded, bumpy_normals[source])[seen].mean()
    smooth_error = _angles(bake.shading_normals(smooth), bumpy_normals[source])[seen].mean()
    print(f"normal error: decoded {decoded_error:.2f} deg, smooth mesh {smooth_error:.2f} deg")
    assert decoded_error < 0.25 * smooth_error


def test_normal_map_from_a_normal_field_and_flat_where_unseen():
    directions, faces, _, bumpy_normals = _bumpy_sphere()
    vertices, new_faces, uv, source = unwrap(0.4 * directions, faces)
    smooth = Mesh(vertices, new_faces, uv=uv)
    nearest = cKDTree(directions)

    def field(points):  # the bumpy normal of the nearest direction: what an MLP would give
        return bumpy_normals[nearest.query(points / np.linalg.norm(points, axis=1)[:, None])[1]]

    smooth.normal_map = bake.bake_normal_map(smooth, normal_fn=field, size=256)
    assert _angles(bake.decode_normal_map(smooth), bumpy_normals[source]).mean() < 0.5
    # Views without normal maps: nothing to carry, the map is flat everywhere.
    blind = ViewSet(np.ones((1, 8, 8, 3), np.float32), np.ones((1, 8, 8), bool),
                    np.zeros((1, 8, 8, 3), np.float32), np.zeros(1, bool), CAMERAS[:1], FOV,
                    ["blind"])
    flat = bake.bake_normal_map(smooth, blind, size=64).reshape(-1, 3).astype(int)
    assert np.abs(flat - [128, 128, 255]).max() <= 1


def test_baking_needs_uvs():
    with pytest.raises(ValueError, match="UVs"):
        bake.bake_albedo(Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]]), None)
