import numpy as np

from dataclasses import replace

from shape_helpers import ellipsoid, ellipsoid_view

from meshformer_core.demo import striped_torus
from meshformer_core.fit.coarse import grid_for_views, silhouette_distance, silhouette_sdf, visual_hull
from meshformer_core.fit.config import DEFAULT
from meshformer_core.fit.depth import depth_unit, integrate_normals, shift_depth, view_depths
from meshformer_core.fit.grid import band_grid, extract_surface
from meshformer_core.geometry.cameras import rig, standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

MIN = DEFAULT.min_component


def test_normal_integration_recovers_shape_and_corrects_a_biased_anchor():
    truth, mask, normals_cam, camera = ellipsoid_view()
    bumpy = truth * (1.0 + 0.03 * np.sin(np.arange(96) / 3.0))[None, :]  # a wavy anchor
    depth, conf = integrate_normals(normals_cam, mask, bumpy, camera, 1e-3)
    error = np.log(depth[mask]) - np.log(truth[mask])
    assert np.abs(error - np.median(error)).mean() < 0.2 * np.abs(np.log(bumpy[mask] / truth[mask])).mean()
    assert np.all(np.isinf(depth[~mask])) and conf[mask].max() <= 1 and conf[~mask].max() == 0


def test_orthographic_normal_integration_recovers_shape_and_shifts_along_the_axis():
    # Under orthographic projection the unknown is depth itself: a wavy anchor's waves go, and
    # a silhouette offset moves the map along the view axis by a share of depth_unit.
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), rig(layout.standard_cameras()[:1], 96, 96,
                                            ortho_scale=1.2))
    camera, mask = views.camera(0), views.mask[0]
    truth = rasterize(v, f, camera).depth.astype(float)
    wavy = truth + 0.03 * np.sin(np.arange(96) / 3.0)[None, :]
    depth, conf = integrate_normals(views.normal[0] @ views.c2w[0][:3, :3], mask, wavy,
                                    camera, 1e-3)
    error = depth[mask] - truth[mask]
    assert np.abs(error - np.median(error)).mean() < 0.1 * np.abs(wavy[mask] - truth[mask]).mean()
    assert np.all(np.isinf(depth[~mask])) and conf[mask].max() <= 1
    shifted = shift_depth(depth, 0.05, camera)
    np.testing.assert_allclose(shifted[mask] - depth[mask], 0.05 * depth_unit(camera))


def test_free_normal_integration_takes_only_the_offset_from_a_bulging_anchor():
    # The hull bulges towards the camera over a broad region (its phantom volume): a firm
    # anchor keeps the bulge, the all-but-free one of the first round takes only its offset.
    truth, mask, normals_cam, camera = ellipsoid_view()
    rows, cols = np.mgrid[:96, :96]
    bulging = truth * (1.0 - 0.06 * np.exp(-((rows - 40) ** 2 + (cols - 50) ** 2) / (2 * 25.0 ** 2)))

    def shape_error(weight):
        depth, _ = integrate_normals(normals_cam, mask, bulging, camera, weight)
        error = np.log(depth[mask] / truth[mask])
        return np.abs(error - np.median(error)).mean()

    anchor_error = np.log(bulging[mask] / truth[mask])
    bulge = np.abs(anchor_error - np.median(anchor_error)).mean()
    firm, free = DEFAULT.anchor_first
    assert shape_error(free) < 0.1 * bulge < shape_error(firm)


def test_first_round_depths_see_through_the_hull_of_a_torus():
    # Six views leave a web of phantom volume in the torus's hole in the visual hull. The view
    # that looks up through the hole keeps it when its map is held to the hull; of the two
    # first-round integrations, the silhouettes pick the free one, which sees the real surface.
    torus = striped_torus(rings=64, sides=32)
    views = render_view_set(torus, standard_rig(128))
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, replace(DEFAULT, coarse_resolution=32), distances)
    sparse = band_grid(visual_hull(views, grid, distances), grid, factor=2, band=4)
    points = sparse.lattice()
    hull_v, hull_f = extract_surface(points, silhouette_sdf(views, sparse.world(points), distances), sparse, MIN)
    up = 1  # azimuth 90, elevation -10: through the hole
    truth = rasterize(torus.vertices, torus.faces, views.camera(up)).depth
    seen = views.mask[up] & np.isfinite(truth)

    def error(weights):
        depths, _ = view_depths(views, hull_v, hull_f, weights, distances)
        return np.abs(depths[up][seen] - truth[seen]).mean()

    assert error(DEFAULT.anchor_first) < 0.01 < 0.03 < error(DEFAULT.anchor_first[:1])  # 0.003, 0.044


def test_the_depth_solve_is_the_least_squares_solution_with_a_weak_or_a_firm_anchor(monkeypatch):
    # A 30 x 30 pixel grid's neighbour differences with random steps and weights (some cut):
    # the firm anchor must be solved by the iterations alone, the weak one by the factorisation.
    import scipy.sparse as sp

    from meshformer_core.fit import depth

    rng = np.random.default_rng(3)
    index = np.arange(900).reshape(30, 30)
    a = np.concatenate([index[:, :-1].ravel(), index[:-1].ravel()])
    b = np.concatenate([index[:, 1:].ravel(), index[1:].ravel()])
    rows = np.arange(len(a))
    diff = sp.csr_matrix((np.r_[-np.ones(len(a)), np.ones(len(a))],
                          (np.r_[rows, rows], np.r_[a, b])), shape=(len(a), 900))
    weight = np.where(rng.random(len(a)) < 0.1, 0.0, rng.uniform(0.2, 1.0, len(a)))
    step, target = rng.normal(0, 0.01, len(a)), rng.normal(1.0, 0.05, 900)
    factorise = depth.splu
    for anchor in (1e-6, 2e-2):
        # Filled-in anchors (here one pixel in ten) are a hundred times weaker.
        mu = anchor * np.where(rng.random(900) < 0.1, 0.01, 1.0)
        dense = diff.T.toarray() @ np.diag(weight) @ diff.toarray() + np.diag(mu)
        exact = np.linalg.solve(dense, diff.T @ (weight * step) + mu * target)
        if anchor >= DEFAULT.iterative_anchor:
            monkeypatch.setattr(depth, "splu", None)  # no fallback
        else:
            monkeypatch.setattr(depth, "splu", factorise)
        np.testing.assert_allclose(depth._solve_depth(diff, weight, step, mu, target), exact,
                                   atol=1e-8)
