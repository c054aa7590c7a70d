"""The triangle mesh type shared by every stage, and its basic differential quantities."""

from dataclasses import dataclass, replace
from typing import Optional

import numpy as np


@dataclass
class Mesh:
    """A triangle mesh in the world frame (Z up, metres).

    vertices (n, 3) float64; faces (m, 3) int64, counter-clockwise seen from outside.
    uv (n, 2) float64 per vertex (seams duplicate vertices), v up; albedo (H, W, 3) uint8 sRGB
    and normal_map (H, W, 3) uint8 tangent space (n*0.5+0.5), row 0 at v = 1.
    vertex_normals (n, 3) float64 and vertex_colors (n, 3) float32 sRGB [0, 1] when a file had them.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: Optional[np.ndarray] = None
    albedo: Optional[np.ndarray] = None
    normal_map: Optional[np.ndarray] = None
    vertex_normals: Optional[np.ndarray] = None
    vertex_colors: Optional[np.ndarray] = None

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)

    def copy(self, **changes) -> "Mesh":
        """A shallow copy with some fields replaced."""
        return replace(self, **changes)


def face_normals(vertices: np.ndarray, faces: np.ndarray, unit: bool = True) -> np.ndarray:
    """(m, 3) face normals; with unit=False their length is twice the face area."""
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    if unit:
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    return n


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(n, 3) unit vertex normals, the area-weighted mean of the adjacent face normals."""
    fn = face_normals(vertices, faces, unit=False)
    flat = faces.ravel()
    vn = np.stack([np.bincount(flat, weights=np.repeat(fn[:, c], 3), minlength=len(vertices))
                   for c in range(3)], axis=1)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-20)


def normalized_to_sphere(mesh: Mesh, radius: float = 0.5) -> Mesh:
    """A copy of `mesh` moved and scaled uniformly so that it fits in a sphere of `radius` around
    the origin, centred on its bounding-box centre (how the benchmarks place a user's object)."""
    center = 0.5 * (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0))
    extent = np.linalg.norm(mesh.vertices - center, axis=1).max()
    return mesh.copy(vertices=(mesh.vertices - center) * (radius / max(extent, 1e-12)))
