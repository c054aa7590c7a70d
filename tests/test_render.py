"""The rasteriser against analytic images, and the renders built on it."""

import math
import time

import numpy as np
import pytest
import trimesh
from scipy import ndimage

from meshformer_core import render
from meshformer_core.geometry import cameras, raster
from meshformer_core.geometry.cameras import Camera
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared import layout

FOV90 = math.pi / 2  # f = w / 2


def _quad(half=1.0, z=0.0):
    """A square [-half, half]^2 in the plane Z = z, counter-clockwise seen from +Z,
    with UVs (0, 0) at its (-x, -y) corner."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]]), uv


def _camera_above(height=2.0):
    """Camera at (0, 0, height) looking down -Z, image up = world +Y."""
    c2w = np.eye(4)
    c2w[2, 3] = height
    return c2w


def _sphere(subdivisions, radius=0.5):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_unit_quad_covers_exactly_its_pixels_at_exact_depth():
    # w = 200, f = 100, depth 2: the quad spans x in [50, 150], so columns 50..149.
    v, f, _ = _quad()
    r = raster.rasterize(v, f, Camera(_camera_above(), 200, 200, fov_x=FOV90))
    hit = r.face_id >= 0
    assert hit.sum() == 100 * 100
    assert hit[50:150, 50:150].all()
    np.testing.assert_allclose(r.depth[hit], 2.0, rtol=1e-6)
    assert np.isinf(r.depth[~hit]).all() and (r.bary[~hit] == 0).all()
    np.testing.assert_allclose(r.bary[hit].sum(axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("intrinsics", [{"fov_x": math.radians(30)}, {"ortho_scale": 1.35}])
def test_sphere_silhouette_and_depth_match_ray_sphere_intersection(intrinsics):
    v, f = _sphere(5)
    c2w = np.array(layout.standard_cameras()[0])
    n = 160
    camera = Camera(c2w, n, n, **intrinsics)
    r = raster.rasterize(v, f, camera)
    origin, dirs = cameras.pixel_rays(camera)
    # |o + t d| = 0.5: t = -o.d - sqrt((o.d)^2 - |o|^2 + 0.25)
    od = np.einsum("ijk,ijk->ij", dirs, origin)
    disc = od ** 2 - np.einsum("ijk,ijk->ij", origin, origin) + 0.25
    analytic = disc > 0
    t = -od - np.sqrt(np.maximum(disc, 0))
    depth = (origin + t[..., None] * dirs - camera.eye) @ camera.axis
    hit = r.face_id >= 0
    # The inscribed icosphere differs only along the silhouette ring.
    assert (hit & ~analytic).sum() == 0
    assert (analytic & ~hit).sum() < 0.01 * analytic.sum()
    # Away from the silhouette (where rays graze the facets) depth is within the chord error.
    inner = ndimage.binary_erosion(hit & analytic, iterations=4)
    np.testing.assert_allclose(r.depth[inner], depth[inner], atol=2e-3)


@pytest.mark.parametrize("intrinsics", [{"fov_x": 0.6}, {"ortho_scale": 1.2}])
def test_interpolated_positions_project_to_pixel_centres(intrinsics):
    # Perspective-correct (orthographic: affine) barycentrics put the interpolated 3D point on
    # the pixel's ray.
    v, f = _sphere(3)
    camera = Camera(np.array(layout.standard_cameras()[2]), 64, 48, **intrinsics)
    r = raster.rasterize(v, f, camera)
    pos = raster.interpolate(r, f, v)
    assert pos.shape == (48, 64, 3)
    rows, cols = np.nonzero(r.face_id >= 0)
    assert len(rows) > 300
    xy, depth = cameras.project(pos[rows, cols], camera)
    np.testing.assert_allclose(xy, np.stack([cols + 0.5, rows + 0.5], axis=1), atol=1e-3)
    np.testing.assert_allclose(depth, r.depth[rows, cols], rtol=1e-5)


def test_nearer_triangle_wins_whatever_the_face_order():
    near_v, near_f, _ = _quad(half=0.3, z=0.5)
    far_v, far_f, _ = _quad(half=0.6, z=0.0)
    v = np.concatenate([far_v, near_v])
    for faces, near_ids in ((np.concatenate([far_f, near_f + 4]), {2, 3}),
                            (np.concatenate([near_f + 4, far_f]), {0, 1})):
        r = raster.rasterize(v, faces, Camera(_camera_above(), 100, 100, fov_x=FOV90))
        assert set(np.unique(r.face_id[50, 45:55])) <= near_ids
        # f = 50: the near quad spans columns 40..59 at depth 1.5, the far one 35..64 at 2.
        np.testing.assert_allclose(r.depth[50, 50], 1.5, rtol=1e-6)
        np.testing.assert_allclose(r.depth[50, 37], 2.0, rtol=1e-6)
        assert r.face_id[50, 37] not in near_ids and r.face_id[50, 34] == -1


def test_triangles_behind_or_through_the_camera_and_degenerate_ones_are_dropped():
    v = np.array([[-1, -1, 3.0], [1, -1, 3.0], [0, 1, 3.0],      # behind the camera
                  [-1, -1, 1.0], [1, -1, 1.0], [0, 1, 3.0],      # through the camera plane
                  [0, 0, 0.0], [0.1, 0.1, 0.0], [0.2, 0.2, 0.0]])  # zero area
    f = np.array([[0, 1, 2], [3, 4, 5], [6, 7, 8]])
    r = raster.rasterize(v, f, Camera(_camera_above(), 50, 50, fov_x=FOV90))
    assert (r.face_id == -1).all()


def test_huge_triangles_are_chunked_without_changing_the_image(monkeypatch):
    v, f, _ = _quad(half=50.0)
    full = raster.rasterize(v, f, Camera(_camera_above(), 80, 60, fov_x=FOV90))
    assert (full.face_id >= 0).all()
    monkeypatch.setattr(raster, "CHUNK", 1000)
    chunked = raster.rasterize(v, f, Camera(_camera_above(), 80, 60, fov_x=FOV90))
    np.testing.assert_array_equal(chunked.face_id, full.face_id)
    np.testing.assert_array_equal(chunked.bary, full.bary)


@pytest.mark.parametrize("subdivisions", [2, 5])
def test_whole_boxes_and_scanline_spans_give_the_same_image(monkeypatch, subdivisions):
    # Small triangles test their whole bounding box, large ones their spans: the split point
    # must not change a pixel (every triangle by spans, then every triangle by its box).
    v, f = _sphere(subdivisions)
    c2w = np.array(layout.standard_cameras()[1])
    default = raster.rasterize(v, f, Camera(c2w, 160, 120, fov_x=math.radians(30)))
    assert (default.face_id >= 0).sum() > 5000
    for small_box in (0, 10 ** 9):
        monkeypatch.setattr(raster, "SMALL_BOX", small_box)
        other = raster.rasterize(v, f, Camera(c2w, 160, 120, fov_x=math.radians(30)))
        np.testing.assert_array_equal(other.face_id, default.face_id)
        np.testing.assert_array_equal(other.bary, default.bary)


@pytest.mark.parametrize("orthographic", [False, True])
def test_coverage_is_the_rasters_hit_mask(orthographic):
    # A torus seen at a slant: its hole, its outline and the pixels where it covers itself.
    torus = trimesh.creation.torus(major_radius=0.35, minor_radius=0.12, major_sections=48,
                                   minor_sections=24)
    c2w = np.array(layout.standard_cameras()[0])
    camera = Camera(c2w, 96, 80, ortho_scale=1.2) if orthographic else \
        Camera(c2w, 96, 80, fov_x=math.radians(30))
    covered = raster.coverage(torus.vertices, torus.faces, camera)
    hit = raster.rasterize(torus.vertices, torus.faces, camera).face_id >= 0
    assert 1000 < hit.sum() < hit.size - 1000  # outline and background both in the image
    np.testing.assert_array_equal(covered, hit)


def test_100k_faces_at_320_pixels_rasterise_in_under_half_a_second():
    s = trimesh.creation.uv_sphere(radius=0.5, count=[158, 158])  # ~100k faces
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    assert 95_000 < len(f) < 105_000
    c2w = np.array(layout.standard_cameras()[0])
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        r = raster.rasterize(v, f, Camera(c2w, 320, 320, fov_x=math.radians(30)))
        best = min(best, time.perf_counter() - start)
    assert (r.face_id >= 0).sum() > 70_000
    assert best < 0.5




def test_render_mesh_base_colour_from_albedo_and_face_normals():
    v, f, uv = _quad()
    tex = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
    out = render.render_mesh(Mesh(v, f, uv=uv, albedo=tex),
                             Camera(_camera_above(), 200, 200, fov_x=FOV90))
    # Image top-left = world (-x, +y) = the red texel. Pixel (75, 75) sits at uv (0.255, 0.745),
    # 0.01 texel right of and below the red texel's centre: 0.99^2 red + 0.99 * 0.01 green + ...
    np.testing.assert_allclose(out["rgb"][75, 75], [0.9802, 0.01, 0.01], atol=1e-6)
    # Pixel (125, 125), uv (0.755, 0.245): 0.01 texel past the white one, wrapping around.
    np.testing.assert_allclose(out["rgb"][125, 125], [0.9802, 0.99, 0.99], atol=1e-6)
    assert out["mask"].sum() == 100 * 100
    np.testing.assert_allclose(out["normal"][out["mask"]], [[0, 0, 1]] * 10000, atol=1e-6)
    assert (out["normal"][~out["mask"]] == 0).all() and (out["rgb"][~out["mask"]] == 0).all()


def test_render_mesh_vertex_colours_and_constant_grey():
    v, f, _ = _quad()
    coloured = Mesh(v, f, vertex_colors=np.tile([0.2, 0.4, 0.6], (4, 1)))
    out = render.render_mesh(coloured, Camera(_camera_above(), 40, 40, fov_x=FOV90))
    np.testing.assert_allclose(out["rgb"][20, 20], [0.2, 0.4, 0.6], atol=1e-6)
    plain = render.render_mesh(Mesh(v, f), Camera(_camera_above(), 40, 40, fov_x=FOV90))
    np.testing.assert_allclose(plain["rgb"][20, 20], [render.GREY] * 3)


def test_supersampling_gives_fractional_coverage_on_edges():
    # f = 50 at depth 2: the right edge X = 1.01 sits at x = 100 + 50 * 1.01 = 150.5, mid-pixel
    # of column 150; the left edge (X = -2.03) is out of the image.
    v, f, _ = _quad(half=1.52)
    v = v - [0.51, 0.0, 0.0]
    out = render.render_mesh(Mesh(v, f), Camera(_camera_above(), 200, 100, fov_x=FOV90),
                             supersample=2)
    assert out["alpha"].shape == (100, 200)
    np.testing.assert_allclose(out["alpha"][50, [149, 150, 151]], [1.0, 0.5, 0.0])
    assert out["mask"][50, 150] and not out["mask"][50, 151]
    np.testing.assert_allclose(out["rgb"][50, 150], [render.GREY] * 3, atol=1e-6)
    np.testing.assert_allclose(out["depth"][50, 150], 2.0, rtol=1e-6)


def test_render_view_set_of_a_sphere():
    v, f = _sphere(4, radius=0.4)
    rig = np.array(layout.standard_cameras())
    views = render.render_view_set(Mesh(v, f), cameras.rig(rig, 64, 48, fov_x=math.radians(30)))
    assert (views.n, views.h, views.w) == (6, 48, 64) and views.has_normal.all()
    assert views.names[0] == "view_00"
    np.testing.assert_array_equal(views.c2w, rig)
    assert (views.rgb[~views.mask] == 1.0).all() and (views.normal[~views.mask] == 0).all()
    # The centre pixel sees the point of the sphere facing the camera: normal = camera +Z, up to
    # the facet's tilt (flat face normals, facets ~3 degrees wide).
    for k in range(6):
        np.testing.assert_allclose(views.normal[k, 24, 32], rig[k, :3, 2], atol=0.05)
