"""The sparse fine grid: the near-surface voxels of the visual hull, subdivided, whose lattice
points carry the fitted SDF, and the surface extracted from an SDF on it.

Lattice point (i, j, k) of the fine grid is at ``grid.origin + grid.voxel_size * (i, j, k)``
(coarse.py's convention); the fine grid shares the coarse one's origin.
"""

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage

from meshformer_core.fit.coarse import Grid
from meshformer_core.geometry.extract import CORNERS, LatticeTopology, sparse_dual_marching_cubes
from meshformer_core.geometry.meshops import drop_small_components
from meshformer_core.shared.errors import InputError


@dataclass
class SparseGrid:
    """The fine voxels near the hull's surface: coords (k, 3) int64 fine voxel indices, grid the
    fine Grid (same origin as the coarse one, voxel_size / factor), factor the subdivision."""

    coords: np.ndarray
    grid: Grid
    factor: int

    @cached_property
    def topology(self) -> LatticeTopology:
        """The lattice's connectivity for dual marching cubes (built once: every round extracts)."""
        return LatticeTopology(self.lattice())

    def lattice(self) -> np.ndarray:
        """(p, 3) int64 unique lattice points: the corners of the fine voxels."""
        size = self.grid.resolution + 1
        corners = (self.coords[:, None, :] + CORNERS[None]).reshape(-1, 3)
        flat = np.unique(np.ravel_multi_index(corners.T, (size,) * 3))
        return np.stack(np.unravel_index(flat, (size,) * 3), axis=1).astype(np.int64)

    def world(self, points: np.ndarray) -> np.ndarray:
        """World positions (p, 3) of lattice points (p, 3)."""
        return self.grid.origin + self.grid.voxel_size * points


def band_grid(occupancy: np.ndarray, grid: Grid, factor: int, band: int) -> SparseGrid:
    """The sparse fine grid of a coarse occupancy (R, R, R) bool on `grid`: the occupied coarse
    voxels within `band` voxels (Chebyshev) of a free one, and the free voxels touching an
    occupied one, each cut into factor^3 fine voxels."""
    cube = np.ones((3, 3, 3), dtype=bool)
    free = ~occupancy
    near_inside = occupancy & ndimage.binary_dilation(free, cube, iterations=band, border_value=1)
    near_outside = free & ndimage.binary_dilation(occupancy, cube)
    coarse = np.argwhere(near_inside | near_outside)
    offsets = np.stack(np.meshgrid(*[np.arange(factor)] * 3, indexing="ij"), -1).reshape(-1, 3)
    coords = (coarse[:, None, :] * factor + offsets[None]).reshape(-1, 3).astype(np.int64)
    fine = Grid(np.asarray(grid.origin, dtype=np.float64), grid.voxel_size / factor,
                grid.resolution * factor, grid.bounds)
    return SparseGrid(coords, fine, factor)


def deep_inside(points: np.ndarray, occupancy: np.ndarray, sparse: SparseGrid) -> np.ndarray:
    """(p,) bool: lattice points (p, 3) on the inner border of the band, i.e. corners of an
    occupied coarse voxel that the band left out. They must stay inside, or the surface would
    open there."""
    selected = np.zeros_like(occupancy)
    selected[tuple((sparse.coords // sparse.factor).T)] = True  # repeats set it again
    interior = occupancy & ~selected
    cells = (points[:, None, :] - CORNERS[None]) // sparse.factor  # the 8 voxels around a point
    cells = np.clip(cells, 0, occupancy.shape[0] - 1)
    return interior[cells[..., 0], cells[..., 1], cells[..., 2]].any(axis=1)


def extract_surface(points, sdf, sparse: SparseGrid, min_share: float):
    """The surface (vertices (n, 3), faces (m, 3)) of the SDF (p,) at the sparse grid's lattice
    points (p, 3), by dual marching cubes, without the components under `min_share` of the faces.
    Raises InputError when it is empty."""
    vertices, faces = sparse_dual_marching_cubes(points, sdf, sparse.grid.origin,
                                                 sparse.grid.voxel_size, sparse.topology)
    if len(faces) == 0:
        raise InputError("the fitted surface is empty", "check the masks and the cameras")
    return drop_small_components(vertices, faces, min_share)
