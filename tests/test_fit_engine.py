from dataclasses import replace

import numpy as np
import pytest

from shape_helpers import box, ellipsoid, ellipsoid_error, facing_views, hemisphere_shell

from meshformer_core import metrics
from meshformer_core.fit import config, engine
from meshformer_core.fit.coarse import silhouette_distance
from meshformer_core.geometry.cameras import rig, standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError


def test_fit_geometry_beats_the_hull_on_an_ellipsoid():
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), standard_rig(96))
    stages = []
    out = engine.fit_geometry(views, config.FAST, progress=lambda s, x, m="": stages.append(s))
    assert [s for i, s in enumerate(stages) if i == 0 or stages[i - 1] != s] == \
        ["coarse", "fine", "extract", "enhance"]
    fit_error = ellipsoid_error(out.vertices).mean()
    hull_error = ellipsoid_error(engine.hull_surface(views, config.FAST)[0]).mean()
    assert fit_error < 0.006 and fit_error < 0.8 * hull_error
    assert set(out.timings) == {"coarse", "fine", "extract", "enhance"}
    # Closed and outward: no edge has one face (no holes), the enclosed volume is positive. Dual
    # marching cubes may pinch two sheets at an edge (four faces): rare, and allowed.
    edges = np.sort(out.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    counts = np.unique(edges, axis=0, return_counts=True)[1]
    assert np.all(counts % 2 == 0) and np.mean(counts != 2) < 0.002
    tri = out.vertices[out.faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(4 / 3 * np.pi * 0.45 * 0.3 * 0.25, rel=0.1)
    assert out.warnings == [] and out.bake_albedo is None and out.bake_normal_map is None


def test_bad_preset_is_an_input_error():
    assert config.preset("fast") is config.FAST
    with pytest.raises(InputError, match="preset 'ultra'.*fast, default, high"):
        config.preset("ultra")


def _fscore(vertices, faces, truth: Mesh) -> float:
    return metrics.evaluate(Mesh(vertices, faces), truth, samples=20_000, colour=False)["fscore"]


def _uncovered_share(vertices, faces, views) -> float:
    """Share of the views' mask pixels, more than a pixel inside the outline, that the mesh's
    render leaves uncovered (holes)."""
    covered = np.stack([rasterize(vertices, faces, views.camera(k)).face_id >= 0
                        for k in range(views.n)])
    inner = np.stack([silhouette_distance(m) < -1.0 for m in views.mask])
    return float((inner & ~covered).sum() / inner.sum())


@pytest.mark.parametrize("name, shape", [
    ("single-sided hemisphere shell", hemisphere_shell(4)),
    ("thin plate", box((0.4, 0.3, 0.02))),
])
def test_thin_and_open_shapes_beat_the_hull_without_holes(name, shape):
    """With the thin-shell model on (FitConfig.thin_voxels, as in the presets)."""
    truth = Mesh(*shape)
    views = facing_views(truth, layout.standard_cameras(), 96)
    out = engine.fit_geometry(views, config.FAST)
    fit = _fscore(out.vertices, out.faces, truth)
    hull = _fscore(*engine.hull_surface(views, config.FAST), truth)
    # Measured: the shell 0.880 against its hull's 0.849, the plate 1.000 against 0.788. The
    # bars leave 0.005 for round-off: a solver change at 1e-11 moved the shell by 0.0002.
    assert fit >= hull + 0.025 and fit >= 0.875, name
    assert _uncovered_share(out.vertices, out.faces, views) < 0.01, name


def test_one_view_and_24_views():
    truth = Mesh(*ellipsoid(5))
    scores = {}
    for count, cameras in [(1, layout.standard_cameras()[:1]), (6, layout.standard_cameras()),
                           (24, [c for offset in (0, 15, 30, 45)
                                 for c in layout.standard_cameras(azimuth_offset_deg=offset)])]:
        views = render_view_set(truth, rig(cameras, 48, 48, fov_x=np.radians(30)))
        out = engine.fit_geometry(views, config.FAST)
        scores[count] = _fscore(out.vertices, out.faces, truth)
        assert _uncovered_share(out.vertices, out.faces, views) < 0.01, count
    # One view fixes only what it sees (the hull's box closes the back); more views never make
    # the result worse.
    assert scores[1] > 0.3 and scores[6] > 0.97
    assert scores[24] >= scores[6] - 0.005
