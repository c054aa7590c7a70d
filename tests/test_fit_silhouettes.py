import numpy as np

from dataclasses import replace

from shape_helpers import ellipsoid

from meshformer_core.fit.coarse import silhouette_distance
from meshformer_core.fit.config import DEFAULT
from meshformer_core.fit.silhouettes import fit_silhouettes
from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set


def test_silhouette_fit_pushes_a_shrunken_mesh_out_to_the_masks():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    views = render_view_set(Mesh(v, f), standard_rig(96))
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    shrunk = 0.97 * v  # ~1 pixel inside every outline

    def uncovered(x):
        covered = [rasterize(x, f, camera).face_id >= 0 for camera in views.cameras()]
        return int((views.mask & ~np.stack(covered)).sum())

    fitted = fit_silhouettes(shrunk, f, views, distances, replace(DEFAULT, silhouette_iterations=2))
    assert uncovered(fitted) < 0.5 * uncovered(shrunk)
    radius = np.linalg.norm(fitted, axis=1)
    assert radius.max() < 0.41 and radius.min() > 0.97 * 0.4 - 1e-9  # only outwards, not past
