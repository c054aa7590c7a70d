"""Projection maths against hand-computed pixels."""

import math

import numpy as np
import pytest

from meshformer_core import cameras, layout


def test_focal_length_of_a_90_degree_camera_is_half_the_width():
    assert cameras.focal_length(math.pi / 2, 320) == pytest.approx(160.0)


def test_project_with_the_identity_camera():
    # f = 160 (90 degrees over 320 px); image 320 x 240, centre (160, 120).
    pts = np.array([[0.0, 0.0, -2.0], [1.0, 0.5, -2.0], [-0.5, -1.0, -4.0]])
    xy, depth = cameras.project(pts, np.eye(4), math.pi / 2, 320, 240)
    np.testing.assert_allclose(xy, [[160, 120], [240, 80], [140, 160]])
    np.testing.assert_allclose(depth, [2, 2, 4])


def test_project_with_an_orbit_camera():
    # Camera on +X at distance 2 looking at the origin, world Z up = image up.
    c2w = np.array(layout.look_at((2.0, 0.0, 0.0)))
    f = cameras.focal_length(math.radians(30), 320)
    xy, depth = cameras.project([[0, 0, 0], [0, 0, 0.5], [0, 0.5, 0], [1, 0, 0]], c2w,
                                math.radians(30), 320, 320)
    # World +Y is on the camera's right seen from +X.
    np.testing.assert_allclose(xy, [[160, 160], [160, 160 - f * 0.25], [160 + f * 0.25, 160],
                                    [160, 160]], atol=1e-9)
    np.testing.assert_allclose(depth, [2, 2, 2, 1])


def test_points_behind_the_camera_have_negative_depth():
    _, depth = cameras.project([[0, 0, 3.0]], np.eye(4), 1.0, 10, 10)
    assert depth[0] == -3.0


def test_pixel_rays_project_back_to_pixel_centres():
    c2w = np.array(layout.standard_cameras()[1])
    origin, dirs = cameras.pixel_rays(c2w, 0.7, 8, 6)
    assert dirs.shape == (6, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    np.testing.assert_allclose(origin, c2w[:3, 3])
    xy, depth = cameras.project(origin + 3.0 * dirs.reshape(-1, 3), c2w, 0.7, 8, 6)
    cols, rows = np.meshgrid(np.arange(8) + 0.5, np.arange(6) + 0.5)
    np.testing.assert_allclose(xy, np.stack([cols.ravel(), rows.ravel()], axis=1), atol=1e-9)
    assert np.all(depth > 0) and np.all(depth <= 3.0)


def test_scene_bounds_of_the_standard_layout():
    rig = np.array(layout.standard_cameras(distance=3.0, center=(0.1, -0.2, 0.3)))
    center, radius = cameras.scene_bounds(rig)
    np.testing.assert_allclose(center, [0.1, -0.2, 0.3], atol=1e-9)
    assert radius == pytest.approx(0.75)


def test_scene_bounds_of_one_camera_is_the_axis_point_nearest_the_origin():
    c2w = np.eye(4)
    c2w[:3, 3] = [1.0, 0.0, 5.0]  # looking down -Z along the line x = 1, y = 0
    center, radius = cameras.scene_bounds(c2w[None])
    np.testing.assert_allclose(center, [1.0, 0.0, 0.0], atol=1e-9)
    assert radius == pytest.approx(5.0 / 4)
