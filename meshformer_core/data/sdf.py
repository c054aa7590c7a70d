"""Ground truth volumes of a mesh: the SDF on a lattice and the near-surface occupancy.

The SDF of an arbitrary (Objaverse-style, not necessarily watertight) mesh: the unsigned distance
to dense surface samples (a KD-tree), and the sign from a flood fill from the box border over the
lattice points farther than a voxel from the surface (so holes smaller than a voxel do not leak),
with the points next to the surface signed by the side of the nearest sample's face normal.
Beyond three voxels from the surface the distance is the lattice's Euclidean distance transform
(training truncates the SDF at one coarse voxel, so only the near values need to be exact).
"""

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from meshformer_core.geometry.mesh import Mesh, face_normals


def lattice_points(resolution: int, center, half: float) -> np.ndarray:
    """World positions ((R+1)^3, 3) of the lattice of R cells per side over center +- half,
    x-major (point (i, j, k) at center - half + (i, j, k) * 2 half / R)."""
    axis = np.linspace(-half, half, resolution + 1)
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return grid + np.asarray(center, dtype=np.float64)


def surface_samples(mesh: Mesh, count: int, rng: np.random.Generator):
    """Area-uniform points (count, 3) on the mesh and the unit normals (count, 3) of their faces."""
    tri = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(face_normals(mesh.vertices, mesh.faces, unit=False), axis=1)
    face = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return points, face_normals(mesh.vertices, mesh.faces)[face]


def mesh_sdf(mesh: Mesh, resolution: int, center=(0.0, 0.0, 0.0), half: float = 0.5,
             samples: int = 200_000, seed: int = 0) -> np.ndarray:
    """SDF (R+1, R+1, R+1) float32 in world units (negative inside) on `lattice_points`."""
    rng = np.random.default_rng(seed)
    points, normals = surface_samples(mesh, samples, rng)
    grid = lattice_points(resolution, center, half)
    voxel = 2 * half / resolution
    shape = (resolution + 1,) * 3
    # Exact-ish distances near the surface; farther points get the lattice distance transform.
    dist, nearest = cKDTree(points).query(grid, distance_upper_bound=3 * voxel, workers=1)
    far = ~np.isfinite(dist)
    nearest[far] = 0
    wall = (dist < voxel).reshape(shape)
    dist[far] = (ndimage.distance_transform_edt(~wall) * voxel).reshape(-1)[far]
    labels, _ = ndimage.label(~wall)
    border = np.unique(np.concatenate([labels[[0, -1]].ravel(), labels[:, [0, -1]].ravel(),
                                       labels[:, :, [0, -1]].ravel()]))
    outside = np.isin(labels, border[border > 0]).reshape(-1)
    side = np.einsum("ij,ij->i", grid - points[nearest], normals[nearest]) >= 0
    sign = np.where(wall.reshape(-1), np.where(side, 1.0, -1.0), np.where(outside, 1.0, -1.0))
    return (sign * dist).reshape(shape).astype(np.float32)


def occupancy_from_sdf(sdf: np.ndarray, resolution: int, half: float = 0.5) -> np.ndarray:
    """Near-surface occupancy (r, r, r) bool from an SDF lattice (R+1)^3 over a box of half-side
    `half` (R a multiple of r): a voxel is occupied when the zero level set passes through one of
    its fine cells (both signs among the cell's corners) or one of its lattice points lies within
    half a voxel diagonal of the surface."""
    cells = sdf.shape[0] - 1
    k = cells // resolution
    inside = sdf < 0
    corners = [inside[dx:dx + cells, dy:dy + cells, dz:dz + cells]
               for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
    mixed = np.logical_or.reduce(corners) & ~np.logical_and.reduce(corners)
    mixed = mixed.reshape(resolution, k, resolution, k, resolution, k).any(axis=(1, 3, 5))
    # min |sdf| over each voxel's (k+1)^3 lattice points
    near_points = np.abs(sdf) <= 0.5 * np.sqrt(3) * (2 * half / resolution)
    near = np.zeros((resolution,) * 3, dtype=bool)
    for dx in (0, k):
        for dy in (0, k):
            for dz in (0, k):
                near |= near_points[dx::k, dy::k, dz::k][:resolution, :resolution, :resolution]
    return mixed | near
