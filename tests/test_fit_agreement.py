"""The first round's choice of each view's map by agreement between views (fit/agreement.py) and
the hull-touch placement (depth.hull_touch_offset), on known shapes in six orthographic views at
elevation 0, where the silhouette search alone leaves maps too deep."""

from dataclasses import replace

import numpy as np
import pytest

from shape_helpers import ellipsoid

from meshformer_core.demo import striped_torus
from meshformer_core.fit.agreement import choose_maps, disagreement, map_points
from meshformer_core.fit.coarse import grid_for_views, silhouette_distance, silhouette_sdf, visual_hull
from meshformer_core.fit.config import DEFAULT
from meshformer_core.fit.depth import hull_touch_offset, shift_depth, view_depths
from meshformer_core.fit.grid import band_grid, extract_surface
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

AZIMUTHS = (0.0, 45.0, 90.0, 180.0, 270.0, 315.0)


def _ortho_views(mesh, size):
    return render_view_set(mesh, rig(layout.orbit_cameras(AZIMUTHS, [0.0] * 6), size, size,
                                     ortho_scale=1.35))


def _truths(mesh, views):
    return [rasterize(mesh.vertices, mesh.faces, views.camera(k)).depth.astype(np.float64)
            for k in range(views.n)]


@pytest.fixture(scope="module")
def ellipsoid_views():
    mesh = Mesh(*ellipsoid(5))
    views = _ortho_views(mesh, 64)
    return mesh, views, _truths(mesh, views)


def test_agreement_takes_the_maps_that_put_the_surface_where_the_other_views_see_it(
        ellipsoid_views):
    # Each view's candidates: the true map moved too deep, the true map, the true map too near;
    # the first guess is the deep one everywhere. The right ones agree with each other.
    mesh, views, truths = ellipsoid_views
    rng = np.random.default_rng(1)
    candidates, pixels = [], []
    for k in range(views.n):
        deep, near = rng.uniform(0.03, 0.06, size=2)
        camera = views.camera(k)
        candidates.append([shift_depth(truths[k], deep, camera), truths[k],
                           shift_depth(truths[k], -near, camera)])
        pixels.append(np.argwhere(views.mask[k] & np.isfinite(truths[k])))
    choice = choose_maps(views, candidates, pixels, [0] * views.n, tolerance=0.02,
                         min_facing=DEFAULT.agreement_facing)
    assert list(choice) == [1] * views.n


def test_disagreement_compares_only_points_the_other_view_faces(ellipsoid_views):
    # Azimuths 0 and 180 look at opposite sides: no point of one faces the other. Azimuths 0 and
    # 45 share most of what they see, and the true maps agree there to a fraction of a voxel.
    mesh, views, truths = ellipsoid_views
    pixels = np.argwhere(views.mask[0] & np.isfinite(truths[0]))
    points = map_points(truths[0], pixels, views.camera(0))
    normals = views.normal[0][pixels[:, 0], pixels[:, 1]]
    def compare(depth, j):
        misfit, compared = disagreement(points, normals, depth[None], views.camera(j), 0.02, 0.5)
        return misfit[0].sum(), compared[0].sum()

    assert compare(truths[3], 3)[1] == 0
    cost, beside = compare(truths[1], 1)
    assert beside > 0.3 * len(pixels) and cost / beside < 0.05  # measured 0.01: pixel sampling
    far, _ = compare(shift_depth(truths[1], 0.05, views.camera(1)), 1)  # 0.06 m too deep
    assert far / beside > 0.9


def test_hull_touch_puts_a_map_against_the_hull_near_its_outline(ellipsoid_views):
    # A hull that meets the surface near the outline and bulges in front of it inside: the
    # touch offset puts a map too deep back on the surface; over all pixels it would stop short.
    mesh, views, truths = ellipsoid_views
    camera, truth, mask = views.camera(0), truths[0], views.mask[0]
    distance = silhouette_distance(mask)
    band = replace(DEFAULT, hull_touch_share=0.3)
    hull = np.where(distance < -band.hull_touch_band, truth - 0.05, truth)
    deep = shift_depth(truth, 0.04, camera)
    offset = hull_touch_offset(deep, hull, distance, camera, band)
    np.testing.assert_allclose(shift_depth(deep, offset, camera)[mask], truth[mask], atol=1e-9)
    everywhere = replace(band, hull_touch_band=1e9)
    short = shift_depth(deep, hull_touch_offset(deep, hull, distance, camera, everywhere), camera)
    assert np.median(truth[mask] - short[mask]) > 0.025  # metres in front of the surface


def test_first_round_maps_of_orthographic_views_lie_on_the_torus():
    # Measured median errors (fine voxels) per view: 0.29-0.40 from the silhouette search alone,
    # 0.02-0.10 with the hull-touch candidates chosen by agreement.
    torus = striped_torus(rings=64, sides=32)
    views = _ortho_views(torus, 128)
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32), distances)
    sparse = band_grid(visual_hull(views, grid, distances), grid, factor=2, band=4)
    points = sparse.lattice()
    hull_v, hull_f = extract_surface(points, silhouette_sdf(views, sparse.world(points), distances),
                                     sparse, DEFAULT.min_component)
    voxel = sparse.grid.voxel_size
    truths = _truths(torus, views)

    def errors(voxel_size):
        depths, _ = view_depths(views, hull_v, hull_f, DEFAULT.anchor_first, distances, DEFAULT,
                                voxel_size)
        seen = [views.mask[k] & np.isfinite(truths[k]) for k in range(views.n)]
        return np.array([np.median(np.abs(depths[k] - truths[k])[seen[k]]) / voxel
                         for k in range(views.n)])

    searched, agreed = errors(None), errors(voxel)
    assert searched.max() > 0.25 and agreed.max() < 0.15, (searched, agreed)
