"""Projection maths against hand-computed pixels."""

import math

import numpy as np
import pytest

from meshformer_core.geometry import cameras
from meshformer_core.geometry.cameras import Camera, camera_rays
from meshformer_core.shared import layout


def test_focal_length_of_a_90_degree_camera_is_half_the_width():
    assert cameras.focal_length(math.pi / 2, 320) == pytest.approx(160.0)


def test_project_with_the_identity_camera():
    # f = 160 (90 degrees over 320 px); image 320 x 240, centre (160, 120).
    pts = np.array([[0.0, 0.0, -2.0], [1.0, 0.5, -2.0], [-0.5, -1.0, -4.0]])
    xy, depth = cameras.project(pts, Camera(np.eye(4), 320, 240, fov_x=math.pi / 2))
    np.testing.assert_allclose(xy, [[160, 120], [240, 80], [140, 160]])
    np.testing.assert_allclose(depth, [2, 2, 4])


def test_project_with_an_orbit_camera():
    # Camera on +X at distance 2 looking at the origin, world Z up = image up.
    c2w = np.array(layout.look_at((2.0, 0.0, 0.0)))
    f = cameras.focal_length(math.radians(30), 320)
    xy, depth = cameras.project([[0, 0, 0], [0, 0, 0.5], [0, 0.5, 0], [1, 0, 0]],
                                Camera(c2w, 320, 320, fov_x=math.radians(30)))
    # World +Y is on the camera's right seen from +X.
    np.testing.assert_allclose(xy, [[160, 160], [160, 160 - f * 0.25], [160 + f * 0.25, 160],
                                    [160, 160]], atol=1e-9)
    np.testing.assert_allclose(depth, [2, 2, 2, 1])


def test_points_behind_the_camera_have_negative_depth():
    _, depth = cameras.project([[0, 0, 3.0]], Camera(np.eye(4), 10, 10, fov_x=1.0))
    assert depth[0] == -3.0


def test_pixel_rays_project_back_to_pixel_centres():
    c2w = np.array(layout.standard_cameras()[1])
    camera = Camera(c2w, 8, 6, fov_x=0.7)
    origin, dirs = cameras.pixel_rays(camera)
    assert dirs.shape == (6, 8, 3) and origin.shape == (6, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    np.testing.assert_allclose(origin, np.broadcast_to(c2w[:3, 3], (6, 8, 3)))
    xy, depth = cameras.project((origin + 3.0 * dirs).reshape(-1, 3), camera)
    cols, rows = np.meshgrid(np.arange(8) + 0.5, np.arange(6) + 0.5)
    np.testing.assert_allclose(xy, np.stack([cols.ravel(), rows.ravel()], axis=1), atol=1e-9)
    assert np.all(depth > 0) and np.all(depth <= 3.0)


def test_scene_bounds_of_the_standard_layout():
    rig = np.array(layout.standard_cameras(distance=3.0, center=(0.1, -0.2, 0.3)))
    center, radius = cameras.scene_bounds(cameras.rig(rig, 64, 64, fov_x=0.5))
    np.testing.assert_allclose(center, [0.1, -0.2, 0.3], atol=1e-9)
    assert radius == pytest.approx(0.75)


def test_scene_bounds_of_one_camera_is_the_axis_point_nearest_the_origin():
    c2w = np.eye(4)
    c2w[:3, 3] = [1.0, 0.0, 5.0]  # looking down -Z along the line x = 1, y = 0
    center, radius = cameras.scene_bounds(cameras.rig(c2w, 64, 64, fov_x=0.5))
    np.testing.assert_allclose(center, [1.0, 0.0, 0.0], atol=1e-9)
    assert radius == pytest.approx(5.0 / 4)


# --- orthographic cameras ----------------------------------------------------------------------

def test_orthographic_projection_is_affine_and_ignores_depth():
    # 2 world units across 320 px: 160 px per unit; image 320 x 240, centre (160, 120).
    camera = Camera(np.eye(4), 320, 240, ortho_scale=2.0)
    assert camera.model == cameras.ORTHOGRAPHIC and camera.orthographic
    pts = np.array([[0.0, 0.0, -2.0], [0.5, 0.25, -2.0], [0.5, 0.25, -7.0], [-0.5, -0.5, 1.0]])
    xy, depth = cameras.project(pts, camera)
    np.testing.assert_allclose(xy, [[160, 120], [240, 80], [240, 80], [80, 200]])
    np.testing.assert_allclose(depth, [2, 2, 7, -1])
    np.testing.assert_allclose(cameras.pixels_to_metres(1.0, [1.0, 5.0], camera), [2.0 / 320] * 2)
    # Foreshortened: a direction at sine 0.5 to the ray needs twice the metres per pixel.
    np.testing.assert_allclose(cameras.pixels_to_metres(3.0, 5.0, camera, 0.5), 2 * 3 * 2.0 / 320)
    pinhole = Camera(np.eye(4), 320, 240, fov_x=np.radians(90.0))  # f = 160 pixels
    np.testing.assert_allclose(cameras.pixels_to_metres([1.0, 2.0], 4.0, pinhole, 0.5),
                               [4.0 / 80, 8.0 / 80])


def test_orthographic_pixel_rays_are_parallel_and_start_on_the_image_plane():
    c2w = np.array(layout.look_at((0.0, -3.0, 0.0)))  # on -Y looking at the origin
    camera = Camera(c2w, 8, 6, ortho_scale=1.6)
    origins, dirs = cameras.pixel_rays(camera)
    assert origins.shape == dirs.shape == (6, 8, 3)
    np.testing.assert_allclose(dirs, np.broadcast_to([0.0, 1.0, 0.0], (6, 8, 3)), atol=1e-12)
    np.testing.assert_allclose(origins[..., 1], -3.0)  # all on the camera's image plane
    xy, depth = cameras.project((origins + 2.5 * dirs).reshape(-1, 3), camera)
    cols, rows = np.meshgrid(np.arange(8) + 0.5, np.arange(6) + 0.5)
    np.testing.assert_allclose(xy, np.stack([cols.ravel(), rows.ravel()], axis=1), atol=1e-9)
    np.testing.assert_allclose(depth, 2.5)
    # Pixel (0, 0) is top left: world -X is on the left seen from -Y, world +Z up.
    np.testing.assert_allclose(origins[0, 0, [0, 2]], [-0.7, 0.5])
    np.testing.assert_allclose(cameras.directions_to_camera(np.zeros((2, 3)), camera),
                               [[0, -1, 0]] * 2, atol=1e-12)


def test_a_camera_needs_exactly_one_intrinsic():
    with pytest.raises(ValueError):
        Camera(np.eye(4), 4, 4)
    with pytest.raises(ValueError):
        Camera(np.eye(4), 4, 4, fov_x=0.5, ortho_scale=1.0)


def test_scene_bounds_of_orthographic_cameras_is_half_the_view_width():
    c2w = layout.orbit_cameras([0.0, 90.0, 180.0], [0.0, 0.0, 0.0], 2.0, (0.2, 0.0, 0.1))
    center, radius = cameras.scene_bounds(cameras.rig(c2w, 64, 64, ortho_scale=1.35))
    np.testing.assert_allclose(center, [0.2, 0.0, 0.1], atol=1e-9)
    assert radius == pytest.approx(0.675)


def test_camera_rays_are_made_once_per_lens_and_cannot_be_written():
    c2w = np.eye(4)
    a = camera_rays(Camera(c2w, 8, 6, fov_x=np.radians(50)))
    moved = c2w.copy()
    moved[:3, 3] = [1.0, 2.0, 3.0]
    assert camera_rays(Camera(moved, 8, 6, fov_x=np.radians(50)))[1] is a[1]  # c2w plays no part
    wider = camera_rays(Camera(c2w, 8, 6, fov_x=np.radians(70)))
    assert np.abs(wider[1][..., :2]).max() > np.abs(a[1][..., :2]).max()
    ortho = camera_rays(Camera(c2w, 8, 6, ortho_scale=2.0))
    assert np.allclose(ortho[1], [0.0, 0.0, -1.0]) and np.isclose(ortho[0][0, 0, 0], -0.875)
    for rays in (a, ortho):
        for r in rays:
            with pytest.raises(ValueError):
                r[0, 0, 0] = 1.0
