"""Views with a 2D generator's faults (DESIGN.md; meshformer_core/data/faults.py): the engine's
estimates recover the injected faults, and the reconstruction from faulty views stays near the
clean one."""

from dataclasses import replace

import numpy as np
import pytest

from shape_helpers import ellipsoid, ellipsoid_error

from meshformer_core.data.faults import Faults, apply_faults
from meshformer_core.fit import appearance, coarse, config, engine, register
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.meshops import shading_normals
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout
from meshformer_core.geometry.cameras import rig, standard_rig
from meshformer_core.texture import bake, uv


def _blobs():
    """Four overlapping ellipsoids: outlines with notches, which pin a view's offset."""
    parts = [((0.3, 0.2, 0.2), (0, 0, 0)), ((0.12, 0.12, 0.25), (0.25, 0.1, 0.15)),
             ((0.1, 0.25, 0.1), (-0.2, 0.1, -0.1)), ((0.15, 0.1, 0.1), (0.0, -0.25, 0.1))]
    vertices, faces, count = [], [], 0
    for axes, centre in parts:
        v, f = ellipsoid(3, axes)
        vertices.append(v + centre)
        faces.append(f + count)
        count += len(v)
    return np.vstack(vertices), np.vstack(faces)


def _registered(views):
    distances = np.stack([coarse.silhouette_distance(m) for m in views.mask])
    grid = coarse.grid_for_views(views, config.DEFAULT, distances)
    return register.register_views(views, distances, grid, config.DEFAULT)


@pytest.mark.parametrize("orthographic", [False, True])
def test_corrected_camera_moves_the_image_as_injected(orthographic):
    v, f = _blobs()
    cameras = rig(layout.standard_cameras(), 128, 128, ortho_scale=1.2) if orthographic else \
        standard_rig(128)
    views = render_view_set(Mesh(v, f), cameras)
    faulty, injected = apply_faults(views, Faults(drift_px=3.0, roll_deg=2.0, mask_px=0, seed=3))
    for k in (1, 2):
        moved = register.corrected_camera(views.camera(k), injected.shift[k],
                                          np.radians(injected.roll[k]))
        def silhouette(c2w):
            return rasterize(v, f, replace(views.camera(k), c2w=c2w)).face_id >= 0
        assert (silhouette(moved) ^ faulty.mask[k]).sum() < \
            0.15 * (silhouette(views.c2w[k]) ^ faulty.mask[k]).sum()


def test_registration_reduces_the_drift_and_leaves_clean_views_alone():
    v, f = _blobs()
    views = render_view_set(Mesh(v, f), standard_rig(160))
    errors = []
    for seed in (3, 4, 5, 6):
        # Every fault: drift, roll, fat/thin masks, blur; view 0 stays where it is (the frame).
        faulty, injected = apply_faults(views, Faults(first_exact=True, seed=seed))
        _, found = _registered(faulty)
        errors.append(np.linalg.norm(found.offset - injected.shift, axis=1)[1:].mean())
        assert np.all(found.misfit <= found.misfit_as_given)
    # Measured 1.37, 1.11, 1.05, 1.25 px left of the 1.5 px drift (docs/decisions.md, "Tenth
    # session": from the silhouettes alone the outlines pin only part of it).
    assert np.mean(errors) < 0.9 * 1.5 and max(errors) < 1.5, errors
    _, clean = _registered(views)
    assert np.all(clean.offset == 0) and np.all(clean.roll == 0)


def test_matting_bias_is_read_from_the_outlines_and_undone():
    # Each view's mask one pixel fat or thin (the fault model's matting alone): the pairwise
    # misfits of the outlines give each view's bias up to their mean (measured within 0.35 px of
    # the injected one less the mean, on four seeds; clean views within 0.1 px).
    v, f = _blobs()
    views = render_view_set(Mesh(v, f), standard_rig(96))
    distances = np.stack([coarse.silhouette_distance(m) for m in views.mask])
    grid = coarse.grid_for_views(views, config.DEFAULT, distances)
    clean, residual = register.matting_bias(views, distances, grid, config.DEFAULT)
    assert np.abs(clean).max() < 0.2 and residual < 0.3
    only_matting = Faults(normal_error_deg=0.0, colour_blur_px=0.0, normal_blur_px=0.0,
                          drift_px=0.0, roll_deg=0.0, gain_sigma=0.0)
    for seed in (2, 3, 4, 5):
        faulty, injected = apply_faults(views, replace(only_matting, seed=seed))
        faulty_distances = np.stack([coarse.silhouette_distance(m) for m in faulty.mask])
        bias, residual = register.matting_bias(faulty, faulty_distances, grid, config.DEFAULT)
        truth = np.where(injected.fat, 1.0, -1.0)
        assert np.abs(bias - (truth - truth.mean())).max() < 0.5 and residual < 0.3, (seed, bias)
        fixed, moved = register.correct_matting(faulty, faulty_distances, bias)
        np.testing.assert_array_equal(fixed.mask, moved < 0)
        grown = fixed.mask & ~faulty.mask
        assert np.all(np.linalg.norm(fixed.normal[grown], axis=-1) > 0.99)
        if truth.mean() == 0:
            # As many fat masks as thin (seed 2): undone, they are the true ones but for a few
            # pixels (measured 12 of the 1093 that the matting changed).
            assert grown.any()
            assert (fixed.mask ^ views.mask).sum() < 0.05 * (faulty.mask ^ views.mask).sum()


def test_gains_are_recovered_from_the_views_overlaps():
    v, f = ellipsoid(4)
    views = render_view_set(Mesh(v, f), standard_rig(128))
    faulty, injected = apply_faults(views, Faults(drift_px=0.0, roll_deg=0.0, mask_px=0, seed=3))
    found = appearance.estimate_gains(v, f, faulty, replace(config.DEFAULT, gain_floor=0.0))
    truth = (injected.gain / np.exp(np.log(injected.gain).mean()))[:, None]
    assert np.abs(found / truth - 1).max() < 0.005 < np.abs(truth - 1).max()
    # The default floor shrinks every gain towards 1 by its width, and leaves clean views alone.
    shrunk = appearance.estimate_gains(v, f, faulty, config.DEFAULT)
    floor = config.DEFAULT.gain_floor
    assert np.all(np.abs(np.log(shrunk)) <= np.maximum(np.abs(np.log(found)) - floor, 0) + 1e-9)
    assert np.all(appearance.estimate_gains(v, f, views, config.DEFAULT) == 1.0)
    corrected = appearance.remove_gains(faulty, found)
    spread = [np.ptp([np.median(r[m], axis=0)[c] for r, m in zip(vs.rgb, vs.mask)])
              for vs in (faulty, corrected) for c in range(3)]
    assert max(spread[3:]) < 0.25 * max(spread[:3])



def test_a_pair_that_compares_different_points_does_not_pull_the_gains():
    # Four views; view k uses surface points 400 k to 400 k + 999, so neighbours share 600,
    # whose colours agree up to the views' gains (and 1% noise). Views 0 and 2 also compare
    # 1,500 points that are not the same surface point in both (a surface a pixel off on a
    # colour gradient): their log ratios spread by 0.2 about 0.1. Weighted by its count alone,
    # that pair pulls a gain by 0.036 (measured; weighted by its standard error, 0.0015).
    rng = np.random.default_rng(0)
    truth = np.log([1.05, 0.97, 1.02, 0.96])
    truth -= truth.mean()
    albedo = np.log(rng.uniform(0.2, 0.8, 3700))
    logs = np.full((4, 3700, 3), np.nan)
    for k in range(4):
        share = slice(400 * k, 400 * k + 1000)
        logs[k, share] = (albedo[share] + truth[k])[:, None] + rng.normal(0, 0.01, (1000, 3))
    wrong = slice(2200, 3700)
    logs[2, wrong] = (albedo[wrong] + truth[2])[:, None]
    logs[0, wrong] = logs[2, wrong] + truth[0] - truth[2] + rng.normal(0.1, 0.2, (1500, 3))
    found = np.log(appearance.solve_gains(logs, replace(config.DEFAULT, gain_floor=0.0)))
    assert np.abs(found - truth[:, None]).max() < 0.005
    assert np.all(appearance.solve_gains(np.full((3, 10, 3), np.nan), config.DEFAULT) == 1.0)


def _map_error(mesh, normal_map, truth_fn):
    """Mean angle (degrees) between the decoded map's normals and the true ones at the
    vertices."""
    decoded = bake.decode_normal_map(mesh.copy(normal_map=normal_map))
    return np.degrees(np.arccos(np.clip(np.sum(decoded * truth_fn(mesh.vertices), 1), -1, 1))
                      ).mean()


def test_normal_map_only_adds_where_views_disagree(monkeypatch):
    axes = np.array((0.45, 0.3, 0.25))
    v, f = ellipsoid(4, axes)
    views = render_view_set(Mesh(*ellipsoid(6, axes)), standard_rig(128))
    faulty, _ = apply_faults(views, Faults(drift_px=0.0, roll_deg=0.0, mask_px=0, seed=1))
    vertices, faces, uvs, _ = uv.unwrap(v, f)
    mesh = Mesh(vertices, faces, uv=uvs)

    def truth(p):
        g = p / axes ** 2
        return g / np.linalg.norm(g, axis=1, keepdims=True)

    own = np.degrees(np.arccos(np.clip(np.sum(shading_normals(mesh) * truth(mesh.vertices), 1),
                                       -1, 1))).mean()
    clean = _map_error(mesh, bake.bake_normal_map(mesh, views, size=256), truth)
    generated = _map_error(mesh, bake.bake_normal_map(mesh, faulty, size=256), truth)
    assert clean < own  # clean views agree: the map adds their detail
    # Disagreeing views (11 degrees of smooth error each): where two or more see a texel, the
    # map keeps more of the geometry's normal than trusting the views would.
    monkeypatch.setattr(bake, "MAP_AGREEMENT_DEG", np.inf)
    trusting = _map_error(mesh, bake.bake_normal_map(mesh, faulty, size=256), truth)
    assert generated < 0.85 * trusting


def test_reconstruction_with_faults_stays_near_the_clean_one():
    # 160 px: the faults are a generator's at 320 px but for the pixels (1.5 px drift, 1 px
    # masks), on every view as the benchmark applies them; the 11 degrees of smooth normal
    # error then bend the ellipsoid by ~0.007 (its clean fit is within 0.0002, its hulls
    # 0.008-0.011). Three fault seeds, since one seed's error moves by 0.0015 with small changes
    # to the fit: measured 0.0066, 0.0068, 0.0069 (hulls 0.0083, 0.0109, 0.0112).
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), standard_rig(160))
    clean_error = ellipsoid_error(engine.fit_geometry(views, config.FAST).vertices).mean()
    assert clean_error < 0.001
    errors, hull_errors = [], []
    for seed in (2, 3, 4):
        faulty, _ = apply_faults(views, Faults(seed=seed))
        result = engine.fit_geometry(faulty, config.FAST)
        hull_errors.append(ellipsoid_error(engine.hull_surface(faulty, config.FAST)[0]).mean())
        errors.append(ellipsoid_error(result.vertices).mean())
        assert result.views is not None and result.views.n == views.n
    assert np.mean(errors) < min(clean_error + 0.0075, 0.9 * np.mean(hull_errors)), \
        (errors, hull_errors)
