import numpy as np
import pytest

from dataclasses import replace

from shape_helpers import OCTAHEDRON_F, OCTAHEDRON_V

from meshformer_core.fit.coarse import (Grid, grid_for_views, silhouette_distance,
                                        silhouette_pixels, silhouette_sdf, visual_hull)
from meshformer_core.fit.config import DEFAULT
from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.meshops import subdivide_midpoint
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.render import render_view_set
from meshformer_core.shared.errors import InputError

def sphere_views(radius=0.3, center=(0.1, 0.0, -0.05), size=80):
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, 4)
    v = radius * v / np.linalg.norm(v, axis=1, keepdims=True) + center
    return render_view_set(Mesh(v, f), standard_rig(size))


def test_grid_is_tightened_around_the_object():
    views = sphere_views()
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32))
    assert grid.resolution == 32
    centre = grid.origin + grid.voxel_size * 16
    assert np.allclose(centre, [0.1, 0.0, -0.05], atol=0.05)
    # The sphere's diameter spans the grid minus its margins (hull slack of the 6 views allowed).
    assert 0.6 / 26 <= grid.voxel_size <= 0.8 / 26


def test_hull_contains_the_sphere_and_is_not_much_larger():
    views = sphere_views()
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32))
    occupancy = visual_hull(views, grid)
    dist = np.linalg.norm(grid.centres() - [0.1, 0.0, -0.05], axis=-1)
    assert occupancy[dist < 0.3].all()
    assert not occupancy[dist > 0.45].any()
    volume = occupancy.sum() * grid.voxel_size ** 3
    assert 4 / 3 * np.pi * 0.3 ** 3 < volume < 1.6 * 4 / 3 * np.pi * 0.3 ** 3
    sdf = silhouette_sdf(views, np.array([[0.1, 0.0, -0.05], [0.1, 0.0, 0.25], [0.9, 0, 0]]))
    assert sdf[0] == pytest.approx(-0.3, abs=0.03) and abs(sdf[1]) < 0.05 and sdf[2] > 0.4


def test_inconsistent_masks_or_missing_object_raise_input_error():
    views = sphere_views(radius=0.15, center=(0.0, 0.0, 0.0))
    views.mask[3] = np.roll(views.mask[3], 30, axis=1)  # one view's object moved sideways
    views.mask[0] = np.roll(views.mask[0], 30, axis=1)  # opposite cameras: opposite ways
    with pytest.raises(InputError, match="empty visual hull"):
        grid_for_views(views)
    views.mask[2] = False
    with pytest.raises(InputError, match="view_02"):
        visual_hull(views, Grid(np.full(3, -0.5), 1 / 16, 16))


def test_silhouette_pixels_beyond_the_image_add_the_distance_from_its_border():
    views = sphere_views(size=40)
    camera = views.camera(0)
    distance = silhouette_distance(views.mask[0])
    # Camera-space points at depth 2 projecting to pixel centres, then beyond the right border.
    f = 40 / (2 * np.tan(camera.fov_x / 2))
    xs = np.array([20.5, 39.5, 42.5, 49.5])
    cam = np.stack([(xs - 20) * 2 / f, np.full(4, (20 - 10.5) * 2 / f), np.full(4, -2.0)], 1)
    world = cam @ camera.c2w[:3, :3].T + camera.c2w[:3, 3]
    pixels, depth = silhouette_pixels(distance, camera, world)
    assert np.allclose(depth, 2.0)
    assert np.allclose(pixels[:2], [distance[10, 20], distance[10, 39]])
    assert np.allclose(pixels[2:], distance[10, 39] + np.array([3.0, 10.0]))
