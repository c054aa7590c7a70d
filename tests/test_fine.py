import numpy as np
import pytest

from meshformer_core import fine, layout
from meshformer_core.coarse import (Grid, grid_for_views, silhouette_distance, silhouette_sdf,
                                     visual_hull)
from meshformer_core.demo import striped_torus
from meshformer_core.enhance import subdivide as midpoint_subdivide
from meshformer_core.errors import InputError
from meshformer_core.mesh import Mesh, face_normals
from meshformer_core.render import rasterize, render_view_set

OCTAHEDRON_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCTAHEDRON_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                         [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def ellipsoid(times=4, axes=(0.45, 0.3, 0.25)):
    """A closed ellipsoid mesh (outward faces) and its exact distance-ish residual function."""
    v, f = midpoint_subdivide(OCTAHEDRON_V, OCTAHEDRON_F, times)
    return np.asarray(axes) * v / np.linalg.norm(v, axis=1, keepdims=True), f


def ellipsoid_error(points, axes=(0.45, 0.3, 0.25)):
    """Approximate distance of points to the ellipsoid surface (first-order, accurate near it)."""
    q = points / np.asarray(axes)
    value = np.linalg.norm(q, axis=1) - 1.0
    grad = q / np.asarray(axes) / np.linalg.norm(q, axis=1, keepdims=True)
    return np.abs(value) / np.linalg.norm(grad, axis=1)


def ellipsoid_view(size=96):
    """One standard view of the ellipsoid: true depth (h, w), mask (h, w), camera-space normals
    (h, w, 3) and the field of view."""
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), layout.standard_cameras()[:1], np.radians(30), size, size)
    truth = rasterize(v, f, views.c2w[0], views.fov_x, size, size).depth.astype(float)
    return truth, views.mask[0], views.normal[0] @ views.c2w[0][:3, :3], views.fov_x


def test_subdivide_keeps_a_band_around_the_hull_surface():
    occupancy = np.zeros((10, 10, 10), dtype=bool)
    occupancy[2:8, 2:8, 2:8] = True  # a 6^3 block: its inner 2^3 core is deeper than band 2
    sparse = fine.subdivide(occupancy, Grid(np.zeros(3), 0.1, 10), factor=2, band=2)
    coarse = np.unique(sparse.coords // 2, axis=0)
    selected = np.zeros_like(occupancy)
    selected[tuple(coarse.T)] = True
    assert not selected[4:6, 4:6, 4:6].any() and selected[2:8, 2:8, 2].all()
    assert selected[1, 2:8, 2:8].all() and not selected[0].any()
    assert len(sparse.coords) == 8 * selected.sum()
    assert sparse.grid.voxel_size == pytest.approx(0.05) and sparse.grid.resolution == 20
    assert len(sparse.lattice()) == len(np.unique((sparse.coords[:, None] + fine.CORNERS).reshape(-1, 3), axis=0))


def test_normal_integration_recovers_shape_and_corrects_a_biased_anchor():
    truth, mask, normals_cam, fov_x = ellipsoid_view()
    bumpy = truth * (1.0 + 0.03 * np.sin(np.arange(96) / 3.0))[None, :]  # a wavy anchor
    depth, conf = fine.integrate_normals(normals_cam, mask, bumpy, fov_x, 1e-3)
    error = np.log(depth[mask]) - np.log(truth[mask])
    assert np.abs(error - np.median(error)).mean() < 0.2 * np.abs(np.log(bumpy[mask] / truth[mask])).mean()
    assert np.all(np.isinf(depth[~mask])) and conf[mask].max() <= 1 and conf[~mask].max() == 0


def test_free_normal_integration_takes_only_the_offset_from_a_bulging_anchor():
    # The hull bulges towards the camera over a broad region (its phantom volume): a firm
    # anchor keeps the bulge, the all-but-free one of the first round takes only its offset.
    truth, mask, normals_cam, fov_x = ellipsoid_view()
    rows, cols = np.mgrid[:96, :96]
    bulging = truth * (1.0 - 0.06 * np.exp(-((rows - 40) ** 2 + (cols - 50) ** 2) / (2 * 25.0 ** 2)))

    def shape_error(weight):
        depth, _ = fine.integrate_normals(normals_cam, mask, bulging, fov_x, weight)
        error = np.log(depth[mask] / truth[mask])
        return np.abs(error - np.median(error)).mean()

    anchor_error = np.log(bulging[mask] / truth[mask])
    bulge = np.abs(anchor_error - np.median(anchor_error)).mean()
    firm, free = fine.ANCHOR_FIRST
    assert shape_error(free) < 0.1 * bulge < shape_error(firm)


def test_first_round_depths_see_through_the_hull_of_a_torus():
    # Six views leave a web of phantom volume in the torus's hole in the visual hull. The view
    # that looks up through the hole keeps it when its map is held to the hull; of the two
    # first-round integrations, the silhouettes pick the free one, which sees the real surface.
    torus = striped_torus(rings=64, sides=32)
    views = render_view_set(torus, layout.standard_cameras(), np.radians(30), 128, 128)
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, 32, distances)
    sparse = fine.subdivide(visual_hull(views, grid, distances), grid, factor=2, band=4)
    points = sparse.lattice()
    hull_v, hull_f = fine._extract(points, silhouette_sdf(views, sparse.world(points), distances), sparse)
    up = 1  # azimuth 90, elevation -10: through the hole
    truth = rasterize(torus.vertices, torus.faces, views.c2w[up], views.fov_x, 128, 128).depth
    seen = views.mask[up] & np.isfinite(truth)

    def error(weights):
        depths, _ = fine.view_depths(views, hull_v, hull_f, weights, distances)
        return np.abs(depths[up][seen] - truth[seen]).mean()

    assert error(fine.ANCHOR_FIRST) < 0.01 < 0.03 < error(fine.ANCHOR_FIRST[:1])  # 0.003, 0.044


def test_taubin_smoothing_removes_noise_without_shrinking_and_floaters_are_dropped():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    noisy = v * (1 + np.random.default_rng(0).normal(0, 0.01, (len(v), 1)))
    smooth = fine.taubin_smooth(noisy, f, 10)
    radius = np.linalg.norm(smooth, axis=1)
    assert np.abs(radius - 0.4).std() < 0.5 * np.abs(np.linalg.norm(noisy, axis=1) - 0.4).std()
    assert abs(radius.mean() - 0.4) < 0.004
    tiny_v, tiny_f = ellipsoid(1, axes=(0.01, 0.01, 0.01))
    both_v = np.concatenate([v, tiny_v + 1.0])
    both_f = np.concatenate([f, tiny_f + len(v)])
    kept_v, kept_f = fine.drop_small_components(both_v, both_f)
    assert len(kept_v) == len(v) and np.array_equal(kept_f, f)


def test_tangential_relaxation_evens_out_triangles_and_keeps_the_shape():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    jitter = np.random.default_rng(1).normal(0, 0.006, v.shape)
    jitter -= np.einsum("ij,ij->i", jitter, v / 0.4)[:, None] * v / 0.4  # tangential only
    distorted = 0.4 * (v + jitter) / np.linalg.norm(v + jitter, axis=1, keepdims=True)
    relaxed = fine.tangential_relax(distorted, f)

    def edge_spread(x):
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        lengths = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
        return lengths.std() / lengths.mean()

    assert edge_spread(relaxed) < 0.8 * edge_spread(distorted)  # measured 0.71
    assert np.abs(np.linalg.norm(relaxed, axis=1) - 0.4).max() < 0.004


def test_undo_folds_takes_back_only_the_steps_that_flip_triangles():
    # A flat grid; one vertex's step carries it across its neighbours (folding its fan over),
    # the others move smoothly up. The fold is taken back, the rest of the step stays.
    n = 9
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    before = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a, b, c, d = (i * n + j).ravel(), ((i + 1) * n + j).ravel(), ((i + 1) * n + j + 1).ravel(), \
        (i * n + j + 1).ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    after = before + [0.0, 0.0, 0.1] * np.exp(-((before[:, :2] - 4) ** 2).sum(1) / 8)[:, None]
    centre = 4 * n + 4
    after[centre, :2] += 1.7  # past the diagonal neighbour: its fan folds
    assert (np.einsum("ij,ij->i", face_normals(after, faces),
                      face_normals(before, faces)) < 0).any()
    out = fine.undo_folds(before, after, faces)
    normals = face_normals(out, faces)
    assert (normals[:, 2] > 0).all()
    untouched = np.linalg.norm(before[:, :2] - 4, axis=1) > 2
    np.testing.assert_allclose(out[untouched], after[untouched])
    assert np.linalg.norm(out[centre] - before[centre]) < 0.5 * np.linalg.norm(after[centre] - before[centre])


def test_silhouette_fit_pushes_a_shrunken_mesh_out_to_the_masks():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    views = render_view_set(Mesh(v, f), layout.standard_cameras(), np.radians(30), 96, 96)
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    shrunk = 0.97 * v  # ~1 pixel inside every outline

    def uncovered(x):
        covered = [rasterize(x, f, c2w, views.fov_x, 96, 96).face_id >= 0 for c2w in views.c2w]
        return int((views.mask & ~np.stack(covered)).sum())

    fitted = fine.fit_silhouettes(shrunk, f, views, distances, iterations=2)
    assert uncovered(fitted) < 0.5 * uncovered(shrunk)
    radius = np.linalg.norm(fitted, axis=1)
    assert radius.max() < 0.41 and radius.min() > 0.97 * 0.4 - 1e-9  # only outwards, not past


def test_restore_coverage_grows_a_carved_part_back_inside_the_hull():
    axes = np.array([0.45, 0.3, 0.25])
    v, f = ellipsoid(4, axes=tuple(axes))
    views = render_view_set(Mesh(v, f), layout.standard_cameras(), np.radians(30), 96, 96)
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, 32, distances)
    sparse = fine.subdivide(visual_hull(views, grid, distances), grid, factor=2, band=3)
    points = sparse.lattice()
    world = sparse.world(points)
    hull_sdf = silhouette_sdf(views, world, distances)
    q = world / axes
    exact = (np.linalg.norm(q, axis=1) - 1.0) / np.linalg.norm(q / axes / np.linalg.norm(
        q, axis=1, keepdims=True), axis=1)
    # Fusion gone wrong: the tip beyond x = 0.38 carved off by two voxels' worth of SDF.
    carved = np.where(world[:, 0] > 0.38, exact + 2 * sparse.grid.voxel_size, exact)
    carved = np.maximum(carved, hull_sdf)

    def uncovered(sdf):
        vertices, faces = fine._extract(points, sdf, sparse)
        return fine.uncovered_points(views, world, vertices, faces, distances, hull_sdf,
                                     sparse.grid.voxel_size)[0].sum()

    restored, vertices, faces = fine.restore_coverage(views, points, carved, hull_sdf, sparse,
                                                      distances)
    assert uncovered(carved) > 100 and uncovered(restored) < 0.05 * uncovered(carved)
    assert np.all(restored >= hull_sdf) and np.all(restored <= carved)
    error = ellipsoid_error(vertices)  # grown by whole voxels where a pixel asked for it
    assert error.max() < 2.5 * sparse.grid.voxel_size and error.mean() < 0.25 * sparse.grid.voxel_size


def test_fit_geometry_beats_the_hull_on_an_ellipsoid():
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), layout.standard_cameras(), np.radians(30), 96, 96)
    stages = []
    out = fine.fit_geometry(views, "fast", progress=lambda s, x, m="": stages.append(s))
    assert [s for i, s in enumerate(stages) if i == 0 or stages[i - 1] != s] == \
        ["coarse", "fine", "extract", "enhance"]
    fit_error = ellipsoid_error(out["vertices"]).mean()
    hull_error = ellipsoid_error(out["hull_vertices"]).mean()
    assert fit_error < 0.006 and fit_error < 0.8 * hull_error
    assert set(out["timings"]) == {"coarse", "fine", "extract", "enhance"}
    # Closed and outward: no edge has one face (no holes), the enclosed volume is positive. Dual
    # marching cubes may pinch two sheets at an edge (four faces): rare, and allowed.
    edges = np.sort(out["faces"][:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    counts = np.unique(edges, axis=0, return_counts=True)[1]
    assert np.all(counts % 2 == 0) and np.mean(counts != 2) < 0.002
    tri = out["vertices"][out["faces"]]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi * 0.45 * 0.3 * 0.25, rel=0.1)
    assert out["fields"].colour.shape == (len(out["fields"].points), 3)


def test_bad_preset_is_an_input_error():
    v, f = ellipsoid(2)
    views = render_view_set(Mesh(v, f), layout.standard_cameras(), np.radians(30), 32, 32)
    with pytest.raises(InputError, match="preset"):
        fine.fit_geometry(views, "ultra")
