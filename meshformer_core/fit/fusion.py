"""Fusion: the views' depth maps into a truncated SDF on the lattice, and the surface grown back
where it leaves mask pixels uncovered.

Points no view observes keep the hull's SDF, and the result is intersected with the hull, so that
everything outside a mask is carved; `restore_coverage` then grows the fused surface back, voxel
by voxel and inside the hull, wherever it leaves a mask pixel uncovered (from the deepest part of
the hull along the pixel's ray): wrong depth maps carve thin parts away. It never grows a point
that two views see through to their depth maps (`seen_through`): the hull's deepest part can be
empty space, the inside of a bowl or under a roof.
"""

import numpy as np

from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.fit.grid import SparseGrid, extract_surface
from meshformer_core.geometry.cameras import project
from meshformer_core.geometry.raster import coverage


class PointPixels:
    """World points (p, 3) seen by every view of a view set: each view's projection is computed
    on first use and kept, since the fit projects the same lattice points in every round (into
    the fusion, the see-through test and each step of the coverage growth)."""

    def __init__(self, views, world_points: np.ndarray):
        self.views = views
        self.world_points = world_points
        self._cache = {}

    def __len__(self) -> int:
        return len(self.world_points)

    def __call__(self, k: int):
        """View k's pixel of every point as a flat index (p,) int64 into its h * w pixels
        (clipped to the image), the points' depth (p,) float64 and inside (p,) bool: in front of
        the camera and within the image."""
        if k not in self._cache:
            views = self.views
            xy, depth = project(self.world_points, views.camera(k))
            col = np.floor(xy[:, 0]).astype(np.int64)
            row = np.floor(xy[:, 1]).astype(np.int64)
            inside = (col >= 0) & (col < views.w) & (row >= 0) & (row < views.h) & (depth > 0)
            flat = np.clip(row, 0, views.h - 1) * views.w + np.clip(col, 0, views.w - 1)
            self._cache[k] = (flat, depth, inside)
        return self._cache[k]


def fuse(views, projected: PointPixels, depths, conf, hull_sdf, truncation,
         config: FitConfig = DEFAULT):
    """Truncated SDF (p,) of the depth maps (n, h, w) with confidences (n, h, w) at the points
    of `projected` (p of them), negative inside.

    Per view, a point in the mask whose depth is within `truncation` (metres) behind the map's,
    or anywhere in front, observes the clipped difference (map - point depth) with the pixel's
    confidence. The hull's SDF (p,) joins with config.hull_prior_weight (it alone decides where no
    view observes), and the result is intersected with the hull (max), which carves everything
    outside the masks.

    A thin shell (a zero-thickness wall seen from both sides) puts every point near it in front
    of one side's maps and behind the other's, and their mean is noise around zero (holes). Where
    the views that put a point in front and those that put it behind, all within `truncation`,
    observed opposite normals (the summed normals of the two groups point apart), the point takes
    the thin solid's SDF instead: its least distance to a map, minus config.thin_voxels / 2 fine
    voxels (the wall becomes a slab that thick). Views of one side of a thick surface agree on
    the normal, and noise that splits them keeps the mean.
    """
    total = config.hull_prior_weight * np.clip(hull_sdf, -truncation, truncation)
    weight = np.full(len(projected), config.hull_prior_weight)
    nearest = np.full(len(projected), np.inf)
    normal_front = np.zeros((len(projected), 3))
    normal_behind = np.zeros((len(projected), 3))
    for k in range(views.n):
        pixel, d, inside = projected(k)
        observed = depths[k].reshape(-1)[pixel]
        sd = observed - d
        use = inside & np.isfinite(observed) & (sd > -truncation)
        w = np.where(use, conf[k].reshape(-1)[pixel], 0.0)
        total += w * np.clip(np.where(use, sd, 0.0), -truncation, truncation)
        weight += w
        near = use & (sd < truncation)
        nearest = np.where(near, np.minimum(nearest, np.abs(sd)), nearest)
        weighted_normal = (w * near)[:, None] * views.normal[k].reshape(-1, 3)[pixel]
        normal_front += np.where((sd > 0)[:, None], weighted_normal, 0.0)
        normal_behind += np.where((sd <= 0)[:, None], weighted_normal, 0.0)
    thin = (np.einsum("ij,ij->i", normal_front, normal_behind) < 0.0) & (config.thin_voxels > 0)
    half_thickness = 0.5 * config.thin_voxels * truncation / config.truncation_voxels
    sdf = np.where(thin, nearest - half_thickness, total / weight)
    return np.maximum(sdf, hull_sdf)


def seen_through(views, projected: PointPixels, depths, distances, margin,
                 config: FitConfig = DEFAULT):
    """Points (p,) bool that at least config.empty_views views with normal maps see through:
    the point projects more than config.coverage_inset pixels inside the view's mask outline
    (distances (n, h, w) from silhouette_distance) and lies more than `margin` metres in front of
    its depth map (depths (n, h, w), inf where none) there. projected: the points (p of them)."""
    empty = np.zeros(len(projected), dtype=np.int64)
    for k in range(views.n):
        if not views.has_normal[k]:
            continue
        pixel, d, inside = projected(k)
        observed = depths[k].reshape(-1)[pixel]
        empty += inside & np.isfinite(observed) & (observed - d > margin) \
            & (distances[k].reshape(-1)[pixel] < -config.coverage_inset)
    return empty >= config.empty_views


def uncovered_points(views, projected: PointPixels, vertices, faces, distances, hull_sdf,
                     depth_band, indices=None, config: FitConfig = DEFAULT):
    """The points of `projected` to grow back: in one of the views `indices` (None: all), those
    that project into a mask pixel that the surface (vertices, faces) does not cover, more than
    config.coverage_inset pixels inside the mask outline (distances (n, h, w) from
    silhouette_distance), and that lie in the deepest part of the hull along their ray: hull_sdf
    (p,) within `depth_band` metres of its minimum over the points of the same
    coverage_block x coverage_block pixel block. An uncovered ray misses the surface, so what it
    lost is somewhere inside the hull along it; growing every point of the ray would also
    inflate surfaces it passes near (ridges along the edges of the uncovered region), growing
    its deepest part restores the lost part from its core. Returns lost (p,) bool and the views
    (list of ints) that have such pixels."""
    lost = np.zeros(len(projected), dtype=bool)
    open_views = []
    block_size = config.coverage_block
    blocks_x = -(-views.w // block_size)
    for k in range(views.n) if indices is None else indices:
        covered = coverage(vertices, faces, views.camera(k))
        uncovered = views.mask[k] & ~covered & (distances[k] < -config.coverage_inset)
        if not uncovered.any():
            continue
        open_views.append(k)
        pixel, depth, _ = projected(k)
        on_ray = np.flatnonzero(uncovered.reshape(-1)[pixel] & (depth > 0))
        row, col = np.divmod(pixel[on_ray], views.w)
        block = (row // block_size) * blocks_x + col // block_size
        deepest = np.full(blocks_x * (-(-views.h // block_size)), np.inf)
        np.minimum.at(deepest, block, hull_sdf[on_ray])
        lost[on_ray[hull_sdf[on_ray] <= deepest[block] + depth_band]] = True
    return lost, open_views


def restore_coverage(views, points, sdf, hull_sdf, sparse: SparseGrid, distances, depths,
                     config: FitConfig = DEFAULT, projected=None):
    """The fused SDF (p,) grown back, one fine voxel at a time (at most config.grow_steps) and
    never beyond the hull (hull_sdf (p,)), where its surface leaves mask pixels uncovered. Every
    ray through a mask hits the object, so an uncovered pixel was carved by wrong depth maps: thin
    parts (legs, ears, handles) and outlines, where the integrated depths are least reliable.
    Growing locally rather than putting the hull back keeps the hull's phantom volume (seen
    edge-on, a flat face's hull is a wedge) out. But the hull's deepest part along a ray can be
    empty space (inside a bowl, under a roof): points that config.empty_views views see through
    to their depth maps (depths (n, h, w), `seen_through`) are never grown. points (p, 3) int64
    lattice points of `sparse`; projected, their PointPixels (None: made here). Returns
    (sdf (p,), vertices, faces) with the surface extracted from the result."""
    if projected is None:
        projected = PointPixels(views, sparse.world(points))
    vertices, faces = extract_surface(points, sdf, sparse, config.min_component)
    open_views = None
    empty = seen_through(views, projected, depths, distances,
                         config.empty_margin_voxels * sparse.grid.voxel_size, config) \
        if config.empty_margin_voxels > 0 else np.zeros(len(projected), dtype=bool)
    for _ in range(config.grow_steps):
        # Growing only adds surface: a view once covered stays covered.
        lost, open_views = uncovered_points(views, projected, vertices, faces, distances,
                                            hull_sdf, sparse.grid.voxel_size, open_views, config)
        lost &= ~empty
        if not lost.any():
            break
        sdf = np.where(lost, np.maximum(sdf - sparse.grid.voxel_size, hull_sdf), sdf)
        vertices, faces = extract_surface(points, sdf, sparse, config.min_component)
    return sdf, vertices, faces
