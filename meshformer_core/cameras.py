"""Projection maths of the pinhole cameras of a view set.

Conventions (docs/ARCHITECTURE.md): matrices are camera-to-world (4, 4) float64; a camera looks
down its local -Z with +Y up; square pixels, principal point at the image centre; pixel (row i,
col j) has its centre at image coordinates (x, y) = (j + 0.5, i + 0.5), row 0 at the top;
"depth" is -Z in camera space (positive in front), not the distance along the ray.
"""

import numpy as np


def focal_length(fov_x: float, w: int) -> float:
    """Focal length in pixels of a camera `w` pixels wide with horizontal field of view
    `fov_x` (radians)."""
    return (w / 2.0) / np.tan(fov_x / 2.0)


def world_to_camera(points: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """(n, 3) float64 world points -> (n, 3) float64 camera-space points."""
    c2w = np.asarray(c2w, dtype=np.float64)
    rot, eye = c2w[:3, :3], c2w[:3, 3]
    # Rows of (p - eye) times R equal R^T (p - eye): the inverse of a rigid transform.
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - eye) @ rot


def project(points: np.ndarray, c2w: np.ndarray, fov_x: float, w: int, h: int):
    """Project world points into the image of a camera.

    points (n, 3) float64 world -> xy (n, 2) float64 image coordinates (x right, y down, in
    pixels, pixel centres at half integers) and depth (n,) float64 (= -Z camera; points behind
    the camera get depth <= 0 and meaningless xy).
    """
    cam = world_to_camera(points, c2w)
    depth = -cam[:, 2]
    f = focal_length(fov_x, w)
    # Guard the division only; callers decide what to do with depth <= 0.
    safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
    x = w / 2.0 + f * cam[:, 0] / safe
    y = h / 2.0 - f * cam[:, 1] / safe
    return np.stack([x, y], axis=1), depth


def pixel_rays(c2w: np.ndarray, fov_x: float, w: int, h: int):
    """Rays through the pixel centres of a camera.

    Returns origin (3,) float64 (the camera centre, world) and dirs (h, w, 3) float64 unit world
    directions.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    f = focal_length(fov_x, w)
    x = (np.arange(w) + 0.5 - w / 2.0) / f
    y = (h / 2.0 - (np.arange(h) + 0.5)) / f
    cam = np.stack(np.broadcast_arrays(x[None, :], y[:, None], -np.ones((h, w))), axis=-1)
    dirs = cam @ c2w[:3, :3].T
    return c2w[:3, 3].copy(), dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def scene_bounds(c2w: np.ndarray):
    """Centre and radius of the object the cameras look at.

    c2w (k, 4, 4) -> center (3,) float64, the least-squares meeting point of the optical axes
    (the point minimising the summed squared distances to the k axes), and radius: median camera
    distance to that centre / 4, the standard framing (radius 0.5 at distance 2.0). With parallel
    axes (or one camera) the system is singular and the minimum-norm solution is taken, i.e. the
    point of the axes nearest the world origin.
    """
    c2w = np.asarray(c2w, dtype=np.float64).reshape(-1, 4, 4)
    eyes = c2w[:, :3, 3]
    axes = -c2w[:, :3, 2]
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    # Projector onto the plane orthogonal to each axis: I - d d^T.
    proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    lhs = proj.sum(axis=0)
    rhs = np.einsum("kij,kj->i", proj, eyes)
    center = np.linalg.lstsq(lhs, rhs, rcond=1e-9)[0]
    radius = float(np.median(np.linalg.norm(eyes - center, axis=1))) / 4.0
    return center, radius
