"""Silhouette fitting: the mesh's outlines pushed onto the masks' in every view, to the pixel.

Fusion and Nehab leave the surface inside the silhouettes near its contour generators (fandisk:
11% of the mask uncovered), which the novel views' PSNR pays for. Per round, each vertex on a
rendered outline gets the correction that puts it onto the mask's outline (`contour_shifts`),
the mean over its views, spread to its neighbours by a screened Laplacian solve, and moves along
its normal.
"""

import numpy as np
import scipy.sparse as sp

from meshformer_core.fit.coarse import silhouette_distance
from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.geometry.cameras import directions_to_camera, pixels_to_metres, project
from meshformer_core.geometry.linalg import solve_spd
from meshformer_core.geometry.mesh import vertex_normals
from meshformer_core.geometry.meshops import graph_laplacian
from meshformer_core.geometry.raster import coverage
from meshformer_core.geometry.sampling import sample_bilinear


def contour_shifts(vertices, faces, normals, views, k, mask_distance, config: FitConfig = DEFAULT):
    """View k's outline corrections: displacements (n,) in metres along the vertex normals (n, 3)
    that put the vertices on the mesh's rendered outline onto the mask's outline (mask_distance
    (h, w) from silhouette_distance), and on (n,) bool, the vertices they apply to."""
    camera = views.camera(k)
    covered = coverage(vertices, faces, camera)
    xy, depth = project(vertices, camera)
    mesh_px = sample_bilinear(silhouette_distance(covered), xy)
    mask_px = sample_bilinear(mask_distance, xy)
    to_camera = directions_to_camera(vertices, camera)
    sine = np.sqrt(np.clip(1.0 - np.einsum("ij,ij->i", normals, to_camera) ** 2, 0.0, 1.0))
    on_screen = (xy[:, 0] >= 0) & (xy[:, 0] < views.w) & (xy[:, 1] >= 0) & (xy[:, 1] < views.h)
    on = on_screen & (depth > 0) & (np.abs(mesh_px) < config.contour_pixels) & \
        (sine > config.contour_sine)
    # A step t along the normal moves the vertex t * sine across its ray (cameras.pixels_to_metres).
    pixels = np.clip(mesh_px - mask_px, -config.silhouette_max_pixels, config.silhouette_max_pixels)
    shift = pixels_to_metres(pixels, depth, camera, np.maximum(sine, config.contour_sine))
    return np.where(on, shift, 0.0), on


def fit_silhouettes(vertices, faces, views, distances, config: FitConfig = DEFAULT):
    """Push the mesh's outlines onto the masks' in every view (module docstring),
    config.silhouette_iterations rounds. vertices (n, 3), faces (m, 3), distances
    (n_views, h, w) from silhouette_distance. Returns vertices (n, 3) float64."""
    laplacian = graph_laplacian(faces, len(vertices))
    v = np.array(vertices, dtype=np.float64)
    for _ in range(config.silhouette_iterations):
        normals = vertex_normals(v, faces)
        total, count = np.zeros(len(v)), np.zeros(len(v))
        for k in range(views.n):
            shift, on = contour_shifts(v, faces, normals, views, k, distances[k], config)
            total += shift
            count += on
        seen = (count > 0).astype(np.float64)
        lhs = (sp.diags(seen + config.silhouette_screen) +
               config.silhouette_spread * laplacian).tocsr()
        d, _ = solve_spd(lhs, total / np.maximum(count, 1), maxiter=500)
        v = v + d[:, None] * normals
    return v
