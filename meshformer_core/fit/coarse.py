"""The coarse occupancy of the object (its visual hull) from the views' masks.

Grid convention: voxel (i, j, k) of a `Grid` is the cube ``origin + voxel_size * ([i, i+1) x
[j, j+1) x [k, k+1))``, its centre at ``origin + voxel_size * (i + 0.5, ...)``; the voxel corners are
the lattice points ``origin + voxel_size * (i, j, k)``, 0 <= i <= resolution (the lattice that
`extract` samples SDFs on).
"""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.geometry.cameras import (camera_to_screen, pixels_to_metres,
                                              scene_bounds, world_to_camera)
from meshformer_core.geometry.sampling import sample_bilinear_xy
from meshformer_core.shared.errors import InputError


@dataclass
class Grid:
    """A cubic voxel grid: origin (3,) float64 world position of its lowest corner, voxel_size in
    metres, resolution voxels per side, and bounds, the box (low (3,), high (3,)) world that holds
    the object (None: the whole grid)."""

    origin: np.ndarray
    voxel_size: float
    resolution: int
    bounds: tuple = None

    def outside_bounds(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (n,) metres of world points (n, 3) to the bounds box, positive
        outside; -inf everywhere without bounds. The box closes a hull that the cones leave
        open: with one view (or views along one axis) the silhouette cone is unbounded in
        depth, and the first cube (grid_for_views) is all that bounds it."""
        if self.bounds is None:
            return np.full(len(points), -np.inf)
        low, high = self.bounds
        q = np.abs(points - (low + high) / 2.0) - (high - low) / 2.0
        return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)

    def centres(self) -> np.ndarray:
        """(R, R, R, 3) float64 world positions of the voxel centres."""
        axis = (np.arange(self.resolution) + 0.5) * self.voxel_size
        return self.origin + np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1)


def silhouette_distance(mask: np.ndarray) -> np.ndarray:
    """(h, w) float64 signed distance in pixels to the mask's outline, negative inside, from the
    pixel centres (so that it is ~0 half-way between a mask pixel and a background pixel)."""
    inside = ndimage.distance_transform_edt(mask) - 0.5
    outside = ndimage.distance_transform_edt(~mask) - 0.5
    return np.where(mask, -inside, outside)


def silhouette_pixels(distance: np.ndarray, camera, points: np.ndarray):
    """Signed pixel distance (n,) of world points' (n, 3) projections into `camera` to a mask's
    outline, distance (h, w) from silhouette_distance (bilinear; a projection outside the image
    is as far outside as it is from the border pixels' centres), and the points' depth (n,)
    (-Z camera; <= 0 behind it, where the distance means nothing)."""
    x, y, depth = camera_to_screen(world_to_camera(points, camera.c2w), camera)
    cx = np.minimum(np.maximum(x, 0.5), camera.w - 0.5)
    cy = np.minimum(np.maximum(y, 0.5), camera.h - 0.5)
    pixels = sample_bilinear_xy(distance, cx, cy)
    # Most points project inside the image: the distance beyond its border is theirs alone.
    off = np.flatnonzero((cx != x) | (cy != y))
    pixels[off] += np.sqrt((x[off] - cx[off]) ** 2 + (y[off] - cy[off]) ** 2)
    return pixels, depth


def silhouette_sdf(views, points: np.ndarray, distances=None) -> np.ndarray:
    """Approximate SDF (n,) in metres of the visual hull at world points (n, 3), negative inside.

    Each view bounds the hull by its silhouette cone: the signed pixel distance of the point's
    projection to the mask outline (`silhouette_pixels`) in metres at this depth
    (cameras.pixels_to_metres: times depth / focal length, or the orthographic pixel size, whose
    cone is a cylinder), is that cone's distance at this depth. The hull is the intersection of
    the cones, so its SDF is the largest of them. Points behind every camera get +inf.
    `distances` (n_views, h, w) caches `silhouette_distance` of each mask.
    """
    if distances is None:
        distances = np.stack([silhouette_distance(m) for m in views.mask])
    sdf = np.full(len(points), -np.inf)
    for k in range(views.n):
        camera = views.camera(k)
        pixels, depth = silhouette_pixels(distances[k], camera, points)
        cone = np.where(depth > 0, pixels_to_metres(pixels, np.maximum(depth, 1e-9), camera),
                        np.inf)
        sdf = np.maximum(sdf, cone)
    return sdf


def _check_masks(views) -> None:
    empty = [name for name, m in zip(views.names, views.mask) if not m.any()]
    if empty:
        raise InputError(f"the object mask is empty in {', '.join(empty[:3])}",
                         "every view must show the object (check the alpha channel or mask_path)")


def _hull_or_raise(occupancy: np.ndarray) -> np.ndarray:
    if not occupancy.any():
        raise InputError("the views' masks do not agree on any point in space (empty visual hull)",
                         "check that the cameras in transforms.json match the images and that the "
                         "object is inside every view")
    return occupancy


def visual_hull(views, grid: Grid, distances=None) -> np.ndarray:
    """Occupancy (R, R, R) bool: voxels whose centre's silhouette SDF is below half the voxel's
    diagonal, i.e. voxels that overlap the intersection of the silhouette cones (conservative: the
    hull of an object never loses the voxels that contain its surface). Raises InputError when the
    hull is empty (masks inconsistent with the cameras, or the object outside every view)."""
    _check_masks(views)
    centres = grid.centres().reshape(-1, 3)
    sdf = np.maximum(silhouette_sdf(views, centres, distances), grid.outside_bounds(centres))
    occupancy = (sdf <= 0.5 * np.sqrt(3) * grid.voxel_size).reshape((grid.resolution,) * 3)
    return _hull_or_raise(occupancy)


def _cube_around(low: np.ndarray, high: np.ndarray, resolution: int, margin: int) -> Grid:
    """The cubic grid of `resolution` voxels centred on the box [low, high] that holds it with
    `margin` voxels to spare on its longest side."""
    side = float(np.max(high - low))
    voxel = side / (resolution - 2 * margin)
    centre = (low + high) / 2.0
    return Grid(centre - voxel * resolution / 2.0, voxel, resolution, (low, high))


def grid_for_views(views, config: FitConfig = DEFAULT, distances=None) -> Grid:
    """The coarse grid of a view set: a cube of config.coarse_resolution voxels around the
    object's visual hull.

    The cameras' scene bounds (cameras.scene_bounds: the meeting point of the optical axes, radius
    = a quarter of the camera distance, or half an orthographic view's width) give a first cube
    of config.first_cube_radii half-side; the hull found in it is then boxed and the grid
    tightened to that box plus config.margin_voxels, so that all the resolution is spent on the
    object; the box stays the grid's bounds (Grid.outside_bounds).
    """
    _check_masks(views)
    resolution = config.coarse_resolution
    centre, radius = scene_bounds(views.cameras())
    half = config.first_cube_radii * radius
    first = Grid(centre - half, 2.0 * half / resolution, resolution)
    occupied = np.argwhere(visual_hull(views, first, distances))
    low = first.origin + occupied.min(axis=0) * first.voxel_size
    high = first.origin + (occupied.max(axis=0) + 1) * first.voxel_size
    return _cube_around(low, high, resolution, config.margin_voxels)
