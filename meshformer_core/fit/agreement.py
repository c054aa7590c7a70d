"""Agreement between the views' depth maps: which of each view's candidate maps the first round
takes.

In the first round each view's normals are integrated with several anchor weights, and each map
is placed along its rays twice (depth.py): by the silhouette search and by touching the visual
hull from behind. The silhouettes cannot judge these candidates: a front surface pushed back
stays inside the other views' cones until it leaves through the far side, so the search's misfit
is flat on the deep side (orthographic elevation-0 views: maps 5-10 fine voxels too deep), and the
hull touch misplaces a view into a concavity or a plate seen edge-on. What does tell them apart is
that two views that see the same surface must put it at the same place. Each candidate's points
whose normal faces another view are projected into it and compared with that view's candidate
there, the squared difference truncated at a tolerance (occluded points and contours cost at most
one), and the choice of one candidate per view minimises the mean over all pairs of views by
iterated conditional modes (docs/decisions.md, "Ninth session").
"""

import numpy as np

from meshformer_core.geometry.cameras import (
    camera_rays,
    camera_to_world,
    directions_to_camera,
    project,
)


def map_points(depth, pixels, camera):
    """World points (s, 3) float64 of a depth map (h, w) at pixels (s, 2) (row, col)."""
    origins, rays = (r[pixels[:, 0], pixels[:, 1]] for r in camera_rays(camera))
    return camera_to_world(origins + rays * depth[pixels[:, 0], pixels[:, 1], None], camera.c2w)


def facing_pixels(points, normals, camera, min_facing):
    """Where a camera sees points (s, 3) world with unit world normals (s, 3) (None: all count):
    pixel row (s,) and col (s,) int64 (0 where unused), depth z (s,) and use (s,) bool: in the
    image, in front of the camera and with the normal facing it (cosine > min_facing)."""
    xy, z = project(points, camera)
    col, row = np.floor(xy[:, 0]).astype(np.int64), np.floor(xy[:, 1]).astype(np.int64)
    use = (col >= 0) & (col < camera.w) & (row >= 0) & (row < camera.h) & (z > 0)
    if normals is not None:
        use &= np.einsum("ij,ij->i", normals, directions_to_camera(points, camera)) > min_facing
    return np.where(use, row, 0), np.where(use, col, 0), z, use


def depth_misfit(z, seen, use, tolerance):
    """Depths z (s,) against a map's depths seen (..., s) at the same pixels (inf: none), where
    use (s,): misfit (..., s) float64, the squared difference over tolerance^2 (metres), at most 1
    (occlusions and contours), 0 where not compared, and compared (..., s) bool."""
    compared = use & np.isfinite(seen)
    misfit = np.minimum(((z - np.where(compared, seen, 0.0)) / tolerance) ** 2, 1.0)
    return np.where(compared, misfit, 0.0), compared


def disagreement(points, normals, other_maps, camera, tolerance, min_facing):
    """How far points (s, 3) world, with unit world normals (s, 3) (None: all count), lie from
    each of another view's depth maps (m, h, w) in that view (camera): misfit (m, s) and
    compared (m, s) of `depth_misfit`, for the points that `facing_pixels` lets the view see."""
    row, col, z, use = facing_pixels(points, normals, camera, min_facing)
    return depth_misfit(z, other_maps[:, row, col], use, tolerance)


def pair_costs(views, candidates, pixels, tolerance, min_facing):
    """Symmetric disagreement between every two views' candidates: cost and count (n, m, n, m),
    [k, a, j, b] the summed misfit and the points compared of view k's candidate a and view j's
    candidate b, both ways (zero on k = j and for missing candidates). candidates: per view a
    list of up to m depth maps (h, w); pixels: per view the (s, 2) (row, col) pixels its
    candidates are judged at."""
    n, m = views.n, max(len(c) for c in candidates)
    cost, count = np.zeros((n, m, n, m)), np.zeros((n, m, n, m))
    stacked = [np.stack(c) for c in candidates]
    for k in range(n):
        normals = normals_at(views, k, pixels[k])
        for a, depth in enumerate(candidates[k]):
            points = map_points(depth, pixels[k], views.camera(k))
            for j in range(n):
                if j != k:
                    misfit, compared = disagreement(points, normals, stacked[j], views.camera(j),
                                                    tolerance, min_facing)
                    cost[k, a, j, :len(misfit)] = misfit.sum(axis=1)
                    count[k, a, j, :len(misfit)] = compared.sum(axis=1)
    return cost + cost.transpose(2, 3, 0, 1), count + count.transpose(2, 3, 0, 1)


def normals_at(views, k, pixels):
    """View k's world normals (s, 3) at pixels (s, 2), or None if it has no normal map."""
    return views.normal[k][pixels[:, 0], pixels[:, 1]] if views.has_normal[k] else None


def _pairs_total(table, choice):
    """Sum over the pairs of views k < j of table[k, choice[k], j, choice[j]]."""
    n = len(choice)
    picked = table[np.arange(n)[:, None], choice[:, None], np.arange(n)[None, :], choice[None, :]]
    return np.triu(picked, 1).sum()


def _mean_cost(cost, count, choice):
    return _pairs_total(cost, choice) / max(_pairs_total(count, choice), 1.0)


def _descend(cost, count, sizes, choice, sweeps):
    """Iterated conditional modes: each view in turn takes the candidate that lowers the mean
    pair cost most, until a sweep changes nothing (or after `sweeps`)."""
    choice = np.array(choice, dtype=np.int64)
    n = len(choice)
    for _ in range(sweeps):
        changed = False
        for k in range(n):
            others = np.array([j for j in range(n) if j != k], dtype=np.int64)
            total_cost, total_count = _pairs_total(cost, choice), _pairs_total(count, choice)
            rest_cost = total_cost - cost[k, choice[k], others, choice[others]].sum()
            rest_count = total_count - count[k, choice[k], others, choice[others]].sum()
            mean = (rest_cost + cost[k][:, others, choice[others]].sum(axis=1)) / np.maximum(
                rest_count + count[k][:, others, choice[others]].sum(axis=1), 1.0)
            mean[sizes[k]:] = np.inf
            best = int(np.argmin(mean))
            if mean[best] < mean[choice[k]]:
                choice[k], changed = best, True
        if not changed:
            break
    return choice


def choose_maps(views, candidates, pixels, start, tolerance, min_facing, sweeps=8):
    """Index (n,) int64 of the candidate map each view takes: the choice of least mean pair
    disagreement (`pair_costs`) that iterated conditional modes reach from `start` (n,) (a first
    guess) or from each candidate index for every view (clipped to a view's candidates), the
    best of these. candidates, pixels as in pair_costs; tolerance in metres."""
    cost, count = pair_costs(views, candidates, pixels, tolerance, min_facing)
    sizes = np.array([len(c) for c in candidates])
    starts = [np.asarray(start)] + [np.minimum(a, sizes - 1) for a in range(sizes.max())]
    ends = [_descend(cost, count, sizes, s, sweeps) for s in starts]
    return min(ends, key=lambda choice: _mean_cost(cost, count, choice))

