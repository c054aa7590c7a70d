"""Per-view colour gain: a generator's views differ a few per cent in colour from view to view
(DESIGN.md); baked as they are, the texture shows a seam wherever the best view changes.

`estimate_gains` compares the views where they agree on a surface point: the mesh's vertices seen
squarely (away from the mask outlines, where colour mixes with the background, and where the
colour is flat, so that a pixel of misfit between surface and view changes nothing) in two or more
views give log-colour samples log c_k(x) = log g_k + log a(x) per channel; each pair of views
that shares enough points gives the median of their log ratios, log g_i - log g_j, and least
squares over the pairs (weighted by the root of the points shared) gives the gains, normalised to
a geometric mean of 1 over the views, so the object's overall colour is the views' consensus. `remove_gains` divides them out before baking.
"""

from dataclasses import replace

import numpy as np
from scipy import ndimage

from meshformer_core.geometry.cameras import directions_to_camera, project
from meshformer_core.geometry.mesh import vertex_normals
from meshformer_core.geometry.raster import rasterize

def _samples(vertices, faces, views, config):
    """(n_views, n_vertices, 3) colours of the vertices (nan where not usable) in each view."""
    normals = vertex_normals(vertices, faces)
    colours = np.full((views.n, len(vertices), 3), np.nan)
    for k in range(views.n):
        camera = views.camera(k)
        depth_buffer = rasterize(vertices, faces, camera).depth
        xy, depth = project(vertices, camera)
        col, row = np.floor(xy[:, 0]).astype(np.int64), np.floor(xy[:, 1]).astype(np.int64)
        inside = (col >= 0) & (col < views.w) & (row >= 0) & (row < views.h) & (depth > 0)
        col, row = np.where(inside, col, 0), np.where(inside, row, 0)
        interior = ndimage.distance_transform_edt(views.mask[k]) > config.gain_edge_pixels
        cos = np.sum(normals * directions_to_camera(vertices, camera), axis=1)
        seen = inside & interior[row, col] & (cos > config.gain_min_cos) & \
            (depth <= depth_buffer[row, col] * (1.0 + config.gain_depth_tolerance))
        # Only where the colour is flat: a surface a pixel off would compare different colours.
        logs = np.log(np.clip(views.rgb[k].astype(np.float64), config.gain_dark, 1.0))
        slope = np.max([ndimage.gaussian_gradient_magnitude(logs[..., c], 1.0)
                        for c in range(3)], axis=0)
        seen &= slope[row, col] < config.gain_flat
        colour = views.rgb[k][row[seen], col[seen]].astype(np.float64)
        colour[(colour < config.gain_dark) | (colour > 1.0 - config.gain_dark)] = np.nan
        colours[k, seen] = colour
    return colours


def estimate_gains(vertices, faces, views, config) -> np.ndarray:
    """(n_views, 3) colour gain of each view (see the module docstring); vertices (n, 3) and
    faces (m, 3) a surface close to the object's, in the views' (registered) frame; config a
    FitConfig (its gain_* fields). Views that share too few points with the others keep gain 1."""
    logs = np.log(_samples(np.asarray(vertices, np.float64), np.asarray(faces), views, config))
    rows, rhs, weights = [], [], []
    for i in range(views.n):
        for j in range(i + 1, views.n):
            for c in range(3):
                both = np.isfinite(logs[i, :, c]) & np.isfinite(logs[j, :, c])
                if both.sum() < config.gain_min_shared:
                    continue
                row = np.zeros(3 * views.n)
                row[3 * i + c], row[3 * j + c] = 1.0, -1.0
                rows.append(row)
                rhs.append(np.median(logs[i, both, c] - logs[j, both, c]))
                weights.append(np.sqrt(both.sum()))
    # The gauge: the log gains of each channel sum to 0 (firmly, beside the pairs).
    for c in range(3):
        row = np.zeros(3 * views.n)
        row[c::3] = 1.0
        rows.append(row)
        rhs.append(0.0)
        weights.append(np.sqrt(len(vertices)))
    w = np.asarray(weights)
    solution = np.linalg.lstsq(np.asarray(rows) * w[:, None], np.asarray(rhs) * w, rcond=None)[0]
    # Below config.gain_floor the estimate cannot tell a gain from its own bias: shrink by it.
    log_gain = solution.reshape(views.n, 3)
    return np.exp(np.sign(log_gain) * np.maximum(np.abs(log_gain) - config.gain_floor, 0.0))


def remove_gains(views, gains):
    """The ViewSet with each view's colour divided by its gain (n_views, 3), clipped to [0, 1]."""
    rgb = np.clip(views.rgb / gains[:, None, None, :].astype(np.float32), 0.0, 1.0)
    return replace(views, rgb=rgb.astype(np.float32))
