"""Per-view colour gain: a generator's views differ a few per cent in colour from view to view
(DESIGN.md); baked as they are, the texture shows a seam wherever the best view changes.

`estimate_gains` compares the views where they agree on a surface point: the mesh's vertices seen
squarely (away from the mask outlines, where colour mixes with the background, and where the
colour is flat, so that a pixel of misfit between surface and view changes nothing) in two or more
views give log-colour samples log c_k(x) = log g_k + log a(x) per channel; each pair of views
that shares enough points gives the median of their log ratios, log g_i - log g_j, and least
squares over the pairs gives the gains, normalised to a geometric mean of 1 over the views, so
the object's overall colour is the views' consensus. Each pair is weighted by the inverse
standard error of its median: a pair whose ratios spread widely compares different surface
points (the surface a pixel off on a colour gradient, a thin shell's two sides), and weighted by
its count alone one such pair pulled a clean view's gain by 10% (shell_house). `remove_gains`
divides the gains out before baking.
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


def _pair_log_ratio(logs_i, logs_j, config):
    """The log gain ratio of two views from their log colours (v,) of one channel at the
    vertices (nan where not usable): the median over the vertices both use, and its weight, the
    inverse of the median's standard error (1.2533 sigma / sqrt(count), sigma the ratios'
    robust spread 1.4826 MAD, at least config.gain_min_spread). None under
    config.gain_min_shared vertices."""
    both = np.isfinite(logs_i) & np.isfinite(logs_j)
    count = int(both.sum())
    if count < config.gain_min_shared:
        return None
    ratios = logs_i[both] - logs_j[both]
    median = float(np.median(ratios))
    spread = max(1.4826 * float(np.median(np.abs(ratios - median))), config.gain_min_spread)
    return median, np.sqrt(count) / (1.2533 * spread)


def estimate_gains(vertices, faces, views, config) -> np.ndarray:
    """(n_views, 3) colour gain of each view (see the module docstring); vertices (n, 3) and
    faces (m, 3) a surface close to the object's, in the views' (registered) frame; config a
    FitConfig (its gain_* fields). Views that share too few points with the others keep gain 1."""
    colours = _samples(np.asarray(vertices, np.float64), np.asarray(faces), views, config)
    return solve_gains(np.log(colours), config)


def solve_gains(logs, config) -> np.ndarray:
    """(n_views, 3) gains from log colours logs (n_views, n_points, 3) of the same surface
    points in each view (nan where a view does not use a point): the pairs' log ratios
    (`_pair_log_ratio`) by weighted least squares, shrunk by config.gain_floor."""
    count = logs.shape[0]
    rows, rhs, weights = [], [], []
    for i in range(count):
        for j in range(i + 1, count):
            for c in range(3):
                pair = _pair_log_ratio(logs[i, :, c], logs[j, :, c], config)
                if pair is None:
                    continue
                row = np.zeros(3 * count)
                row[3 * i + c], row[3 * j + c] = 1.0, -1.0
                rows.append(row)
                rhs.append(pair[0])
                weights.append(pair[1])
    if not rows:
        return np.ones((count, 3))
    # The pairs fix the gains up to one factor per channel and set of views that share points:
    # the minimum-norm solution gives each such set a geometric mean of 1 (a view that shares
    # nothing keeps 1).
    w = np.asarray(weights)
    solution = np.linalg.lstsq(np.asarray(rows) * w[:, None], np.asarray(rhs) * w, rcond=None)[0]
    # Below config.gain_floor the estimate cannot tell a gain from its own bias: shrink by it.
    log_gain = solution.reshape(count, 3)
    return np.exp(np.sign(log_gain) * np.maximum(np.abs(log_gain) - config.gain_floor, 0.0))


def remove_gains(views, gains):
    """The ViewSet with each view's colour divided by its gain (n_views, 3), clipped to [0, 1]."""
    rgb = np.clip(views.rgb / gains[:, None, None, :].astype(np.float32), 0.0, 1.0)
    return replace(views, rgb=rgb.astype(np.float32))
