"""Pieces of the first round's depth maps, each moved along its rays on its own.

A view into an opening (an open box seen through its missing side, a room through its door)
sees surfaces that the visual hull covers with a closure over the opening. The first round
anchors the view's map to the hull, and the silhouettes cannot move it off the closure: pushed
back to the inner walls, the map stays inside every cone. Where the view looks into the opening
obliquely, its map also joins the inside to the outer walls across the rim that hides part of
it, and no single offset places both (docs/decisions.md, "Eleventh session").

So each view's normals are integrated once more, with the neighbour pairs across creases cut too
(`depth.integrate_pieces`): every face of a box, and the inside beside the rim, becomes a piece
whose shape the normals fix. Each piece of at least config.piece_min_share of the image is
aligned to where the chosen map puts it, and moved by the offset (whole fine voxels, within
config.piece_search_voxels, among those that keep it inside the other views' silhouettes) at
which it agrees best with the other views' maps: its `support`, the comparisons that agree minus
their misfits. It moves only where that support beats its support in place by config.piece_gain
(and at least config.piece_min_support): the first round places the maps of closed shapes well,
and there nothing moves. A piece that moved once may move again as the others move.

Frames: world (Z up); depth is -Z camera (geometry/cameras.py).
"""

import numpy as np

from meshformer_core.fit.agreement import (
    depth_misfit,
    disagreement,
    facing_pixels,
    map_points,
    normals_at,
)
from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.fit.depth import (
    depth_unit,
    integrate_pieces,
    moved_points,
    sample_pixels,
    shift_depth,
    silhouette_misfits,
)
from meshformer_core.geometry.raster import rasterize


def support(views, k, depth, pixels, maps, offsets, tolerance, min_facing):
    """How well view k's depth map depth (h, w) (inf off the part judged), moved along its rays
    by each of offsets (o,) (`depth.shift_depth`), agrees with the other views' maps (n, h, w),
    both ways: its points at pixels[k] (s, 2) against their maps, and their points at pixels[j]
    against it (agreement.disagreement, to tolerance metres, points compared only where their
    normals face the other view). Returns (o,) float64, the comparisons made minus their summed
    misfits: occlusions and contours (misfit 1) count for nothing."""
    camera = views.camera(k)
    moved = moved_points(depth, pixels[k], offsets, camera).reshape(-1, 3)
    normals = normals_at(views, k, pixels[k])
    normals = None if normals is None else np.tile(normals, (len(offsets), 1))
    total = np.zeros(len(offsets))
    for j in range(views.n):
        if j == k:
            continue
        other = views.camera(j)
        misfit, compared = disagreement(moved, normals, maps[j][None], other, tolerance,
                                        min_facing)
        total += (compared.astype(np.float64) - misfit).reshape(len(offsets), -1).sum(axis=1)
        row, col, z, use = facing_pixels(map_points(maps[j], pixels[j], other),
                                         normals_at(views, j, pixels[j]), camera, min_facing)
        misfit, compared = depth_misfit(z, shift_depth(depth[row, col][None], offsets[:, None],
                                                       camera), use, tolerance)
        total += (compared.astype(np.float64) - misfit).sum(axis=1)
    return total


def _offsets(depths, camera, voxel_size, config: FitConfig):
    """Offsets (o,) (`depth.shift_depth`) that move a piece of depths (s,) by whole fine voxels
    (voxel_size metres), -config.piece_search_voxels to +, at its median depth (perspective: by
    at most half of it towards the camera)."""
    steps = voxel_size * np.arange(-config.piece_search_voxels, config.piece_search_voxels + 1)
    if camera.orthographic:
        return steps / depth_unit(camera)
    median = np.median(depths)
    return np.log1p(steps[steps > -0.5 * median] / median)


def _aligned(piece_depth, current, inside, camera):
    """A piece's own map piece_depth (h, w) moved to where the current map (h, w) puts it (the
    median offset over the piece's pixels inside (h, w) bool), inf off the piece."""
    if camera.orthographic:
        offset = np.median(current[inside] - piece_depth[inside]) / depth_unit(camera)
    else:
        offset = np.median(np.log(current[inside]) - np.log(piece_depth[inside]))
    return np.where(inside, shift_depth(piece_depth, offset, camera), np.inf)


def place_pieces(views, depths, vertices, faces, distances, voxel_size,
                 config: FitConfig = DEFAULT):
    """The first round's depth maps (n, h, w), each view's pieces moved on their own (module
    docstring). vertices (v, 3), faces (f, 3): the visual hull the maps were anchored to;
    distances (n, h, w) from silhouette_distance; voxel_size the fine voxels' size, metres.
    Views without normal maps are left as they are. Returns the maps (n, h, w) float64."""
    maps = depths.copy()
    tolerance = config.agreement_voxels * voxel_size
    rng = np.random.default_rng(config.sample_seed)
    samples = [sample_pixels(mask, config.scale_samples, rng) for mask in views.mask]
    shapes, labels = {}, {}
    for k in np.flatnonzero(views.has_normal):
        camera = views.camera(k)
        anchor = rasterize(vertices, faces, camera).depth.astype(np.float64)
        shapes[k], labels[k] = integrate_pieces(views.normal[k] @ views.c2w[k][:3, :3],
                                                views.mask[k], anchor, camera,
                                                config.anchor_first[-1], config)
    moved = set()
    smallest = config.piece_min_share * views.h * views.w
    for _ in range(config.piece_sweeps):
        for k in shapes:
            camera = views.camera(k)
            ids, sizes = np.unique(labels[k][labels[k] >= 0], return_counts=True)
            for piece in ids[sizes >= smallest]:
                inside = labels[k] == piece
                pixels = sample_pixels(inside, config.piece_samples, rng)
                judged = list(samples)
                judged[k] = pixels
                offsets = _offsets(maps[k][pixels[:, 0], pixels[:, 1]], camera, voxel_size,
                                   config)
                shaped = _aligned(shapes[k], maps[k], inside, camera)
                _, outside = silhouette_misfits(views, k, shaped, distances, pixels, offsets,
                                                config)
                here = support(views, k, np.where(inside, maps[k], np.inf), judged, maps,
                               np.zeros(1), tolerance, config.agreement_facing)[0]
                feasible = outside <= outside.min() + config.piece_outside
                there = np.full(len(offsets), -np.inf)
                there[feasible] = support(views, k, shaped, judged, maps, offsets[feasible],
                                          tolerance, config.agreement_facing)
                best = int(np.argmax(there))
                gain = 1.0 if (k, piece) in moved else config.piece_gain
                if there[best] > here and there[best] >= gain * max(here, config.piece_min_support):
                    maps[k][inside] = shift_depth(shaped[inside], offsets[best], camera)
                    moved.add((k, piece))
    return maps
