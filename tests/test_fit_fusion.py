import numpy as np

from dataclasses import replace

from shape_helpers import ellipsoid, ellipsoid_error, facing_views, hemisphere_shell

from meshformer_core.fit.coarse import grid_for_views, silhouette_distance, silhouette_sdf, visual_hull
from meshformer_core.fit.config import DEFAULT
from meshformer_core.fit.fusion import (
    PointPixels,
    fuse,
    restore_coverage,
    seen_through,
    uncovered_points,
)
from meshformer_core.fit.grid import band_grid, extract_surface
from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

MIN = DEFAULT.min_component


def test_restore_coverage_grows_a_carved_part_back_inside_the_hull():
    axes = np.array([0.45, 0.3, 0.25])
    v, f = ellipsoid(4, axes=tuple(axes))
    views = render_view_set(Mesh(v, f), standard_rig(96))
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32), distances)
    sparse = band_grid(visual_hull(views, grid, distances), grid, factor=2, band=3)
    points = sparse.lattice()
    world = sparse.world(points)
    hull_sdf = silhouette_sdf(views, world, distances)
    q = world / axes
    exact = (np.linalg.norm(q, axis=1) - 1.0) / np.linalg.norm(q / axes / np.linalg.norm(
        q, axis=1, keepdims=True), axis=1)
    # Fusion gone wrong: the tip beyond x = 0.38 carved off by two voxels' worth of SDF.
    carved = np.where(world[:, 0] > 0.38, exact + 2 * sparse.grid.voxel_size, exact)
    carved = np.maximum(carved, hull_sdf)

    # The wrong map: view 0 puts the whole surface 10 voxels too deep, so it sees through the tip.
    depths = _depth_maps(views, v, f)
    depths[0] += 10 * sparse.grid.voxel_size

    def uncovered(sdf):
        vertices, faces = extract_surface(points, sdf, sparse, MIN)
        return uncovered_points(views, PointPixels(views, world), vertices, faces, distances,
                                hull_sdf, sparse.grid.voxel_size)[0].sum()

    restored, vertices, faces = restore_coverage(views, points, carved, hull_sdf, sparse,
                                                      distances, depths)
    assert uncovered(carved) > 100 and uncovered(restored) < 0.05 * uncovered(carved)
    # Had one view's word been enough to keep a point empty, the tip would stay carved.
    one_view = restore_coverage(views, points, carved, hull_sdf, sparse, distances, depths,
                                replace(DEFAULT, empty_views=1))[0]
    assert uncovered(one_view) > 0.5 * uncovered(carved)
    assert np.all(restored >= hull_sdf) and np.all(restored <= carved)
    error = ellipsoid_error(vertices)  # grown by whole voxels where a pixel asked for it
    assert error.max() < 2.5 * sparse.grid.voxel_size and error.mean() < 0.25 * sparse.grid.voxel_size


def _depth_maps(views, vertices, faces):
    """The exact depth maps (n, h, w) float64 of a mesh in the views, inf outside the masks."""
    depths = np.stack([rasterize(vertices, faces, views.camera(k)).depth
                       for k in range(views.n)]).astype(np.float64)
    return np.where(views.mask, depths, np.inf)


def test_seen_through_needs_two_views_inside_their_masks():
    v, f = ellipsoid(3)
    views = render_view_set(Mesh(v, f), standard_rig(64))
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    depths = _depth_maps(views, v, f)
    centre, margin = PointPixels(views, np.zeros((1, 3))), 0.05
    # The centre lies 0.25-0.45 behind every view's surface: no view sees through it.
    assert not seen_through(views, centre, depths, distances, margin, DEFAULT)[0]
    pushed = depths.copy()
    pushed[0] += 1.0  # view 0 alone would see through it
    assert not seen_through(views, centre, pushed, distances, margin, DEFAULT)[0]
    pushed[3] += 1.0
    assert seen_through(views, centre, pushed, distances, margin, DEFAULT)[0]
    # Views without normal maps (their maps are the mesh's own depth) have no say.
    no_normals = replace(views, has_normal=np.isin(np.arange(views.n), [1, 2, 4, 5]))
    assert not seen_through(no_normals, centre, pushed, distances, margin, DEFAULT)[0]
    # Nor do pixels within config.coverage_inset of the outline (here: the whole 64 px mask).
    assert not seen_through(views, centre, pushed, distances, margin,
                            replace(DEFAULT, coverage_inset=64.0))[0]


def test_restore_coverage_does_not_grow_where_views_see_through():
    # A single-sided hemisphere shell opening towards +x, seen at elevation 0 from azimuths 0,
    # 45 and 315 into it: its exact maps fuse with holes (the wall's two sides cancel), and the
    # hull's deepest part along the rays through them is the cavity, which those views see through.
    # (The thin-shell model is off here: it is what keeps the holes out since the eleventh
    # session, and this test is about what restoration does with them.)
    v, f = hemisphere_shell(4)
    views = facing_views(Mesh(v, f), layout.orbit_cameras([0, 45, 90, 180, 270, 315], [0] * 6),
                         64)
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32), distances)
    sparse = band_grid(visual_hull(views, grid, distances), grid, factor=2, band=3)
    points = sparse.lattice()
    world = sparse.world(points)
    voxel = sparse.grid.voxel_size
    hull_sdf = silhouette_sdf(views, world, distances)
    depths = _depth_maps(views, v, f)
    fused = fuse(views, PointPixels(views, world), depths, views.mask.astype(np.float64),
                 hull_sdf, DEFAULT.truncation_voxels * voxel, replace(DEFAULT, thin_voxels=0.0))

    def shell_error(config):
        """Fine voxels from the restored surface's vertices (n,) to the shell."""
        vertices = restore_coverage(views, points, fused, hull_sdf, sparse, distances, depths,
                                    config)[1]
        radius = np.linalg.norm(vertices, axis=1)
        to_rim = np.hypot(np.hypot(vertices[:, 1], vertices[:, 2]) - 0.4, vertices[:, 0])
        return np.where(vertices[:, 0] < 0, np.abs(radius - 0.4), to_rim) / voxel

    grown_anywhere = shell_error(replace(DEFAULT, empty_margin_voxels=0.0))
    grown_where_unseen = shell_error(DEFAULT)
    assert grown_anywhere.max() > 8 and np.mean(grown_anywhere > 2) > 0.4
    assert grown_where_unseen.max() < 5 and np.mean(grown_where_unseen > 2) < 0.25


def _two_sided_plane_views(size=48):
    """A zero-thickness square z = 0 (|x|, |y| < 0.3) seen from above and below (normals facing
    each camera): ViewSet and its exact depth maps (2, h, w)."""
    v = np.array([[-0.3, -0.3, 0], [0.3, -0.3, 0], [0.3, 0.3, 0], [-0.3, 0.3, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    views = facing_views(Mesh(v, f), layout.orbit_cameras([0, 0], [89.0, -89.0]), size)
    depths = [rasterize(v, f, views.camera(k)).depth for k in range(2)]
    return views, np.stack(depths).astype(np.float64)


def test_fuse_makes_a_wall_seen_from_both_sides_a_thin_slab():
    views, depths = _two_sided_plane_views()
    conf = np.where(np.isfinite(depths), 1.0, 0.0)
    voxel = 0.01
    z = voxel * np.arange(-3, 4)
    points = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    hull_sdf = np.full(len(points), -1.0)
    thin = replace(DEFAULT, thin_voxels=2.0)
    projected = PointPixels(views, points)
    sdf = fuse(views, projected, depths, conf, hull_sdf, 3 * voxel, thin)
    half = 0.5 * thin.thin_voxels * voxel
    # Inside the slab (|z| < half its thickness), outside beyond, on both sides alike.
    near = np.abs(z) < 2.5 * voxel
    np.testing.assert_allclose(sdf[near], np.abs(z[near]) - half, atol=1e-3)
    assert np.all(sdf[~near] > 0)
    # Without the thin model the two sides cancel: near the wall the SDF is only the prior's tilt.
    flat = fuse(views, projected, depths, conf, hull_sdf, 3 * voxel, replace(DEFAULT, thin_voxels=0))
    assert np.all(np.abs(flat[near]) < 0.2 * half)
