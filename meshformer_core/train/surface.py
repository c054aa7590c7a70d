"""Differentiable surface rendering of the predicted SDF (Sec. 3.2).

The surface is extracted by the core's dual marching cubes (extract.sparse_dual_marching_cubes:
vertex positions carry gradients to the SDF values), its visibility comes from the core's z-buffer
rasteriser (render.rasterize, discrete), and each covered pixel's surface point is recomputed in
torch as the intersection of the pixel's ray with the visible triangle, so that the point, and the
colour and normal the MLPs give there, are differentiable w.r.t. the vertex positions.
"""

from dataclasses import dataclass

import numpy as np
import torch

from meshformer_core.geometry.cameras import Camera, pixel_rays
from meshformer_core.geometry.extract import sparse_dual_marching_cubes
from meshformer_core.geometry.raster import rasterize


@dataclass
class SurfaceHits:
    """Covered pixels of one view: pixel (k,) int64 flat indices into h*w, points (k, 3) world
    (differentiable in the vertices)."""

    pixel: torch.Tensor
    points: torch.Tensor


def extract_surface(lattice: torch.Tensor, sdf: torch.Tensor, origin, voxel_size: float):
    """Mesh of the zero level set of SDF values sdf (K,) at lattice points (K, 3) int64.

    Returns vertices (n, 3) float32 torch (differentiable in sdf) and faces (m, 3) int64 numpy."""
    vertices, faces = sparse_dual_marching_cubes(lattice.cpu().numpy(), sdf.float(), origin,
                                                 voxel_size)
    return vertices, faces.cpu().numpy() if torch.is_tensor(faces) else faces


def ray_triangle_points(origin: torch.Tensor, dirs: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Points where rays origin (3,) or (k, 3) + t dirs (k, 3) meet the planes of triangles
    tri (k, 3, 3) (Moeller-Trumbore's t); differentiable in tri."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    normal = torch.cross(e1, e2, dim=1)
    denom = (dirs * normal).sum(1)
    denom = torch.where(denom.abs() < 1e-12, torch.full_like(denom, 1e-12), denom)
    t = ((tri[:, 0] - origin) * normal).sum(1) / denom
    return origin + t[:, None] * dirs


def surface_hits(vertices: torch.Tensor, faces: np.ndarray, c2w: np.ndarray, fov_x: float,
                 w: int, h: int) -> SurfaceHits:
    """Visible surface points of the mesh in one camera (c2w (4, 4) numpy)."""
    camera = Camera(c2w, w, h, fov_x=fov_x)
    raster = rasterize(vertices.detach().double().cpu().numpy(), faces, camera)
    hit = raster.face_id.reshape(-1) >= 0
    pixel = np.flatnonzero(hit)
    eye, dirs = pixel_rays(camera)
    device, dtype = vertices.device, vertices.dtype
    tri = vertices[torch.from_numpy(faces[raster.face_id.reshape(-1)[pixel]]).to(device)]
    points = ray_triangle_points(torch.as_tensor(eye.reshape(-1, 3)[pixel], dtype=dtype,
                                                 device=device),
                                 torch.as_tensor(dirs.reshape(-1, 3)[pixel], dtype=dtype,
                                                 device=device), tri)
    return SurfaceHits(torch.from_numpy(pixel).to(device), points)


def paint(hits: SurfaceHits, values: torch.Tensor, background, h: int, w: int) -> torch.Tensor:
    """Image (c, h, w) with values (k, c) at the hit pixels and `background` (c,) elsewhere."""
    c = values.shape[1]
    image = torch.as_tensor(background, dtype=values.dtype, device=values.device).view(1, c)
    image = image.expand(h * w, c).clone()
    image = image.index_put((hits.pixel,), values)
    return image.t().reshape(c, h, w)
