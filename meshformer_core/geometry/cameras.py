"""Projection maths of the cameras of a view set: pinhole (PERSPECTIVE) and ORTHOGRAPHIC.

Conventions (docs/ARCHITECTURE.md): matrices are camera-to-world (4, 4) float64; a camera looks
down its local -Z with +Y up; square pixels, principal point at the image centre; pixel (row i,
col j) has its centre at image coordinates (x, y) = (j + 0.5, i + 0.5), row 0 at the top;
"depth" is -Z in camera space (positive in front), not the distance along the ray.

A perspective camera of horizontal field of view fov_x has the focal length f = (w / 2) /
tan(fov_x / 2) pixels and maps camera point (X, Y, Z) to x = w/2 + f X / (-Z), y = h/2 - f Y / (-Z).
An orthographic camera (Blender's ORTHO) of `ortho_scale` world units across the image width has
pixels of s = ortho_scale / w world units and maps it to x = w/2 + X / s, y = h/2 - Y / s: its
rays are parallel, leaving the image plane (Z = 0 of the camera) along -Z.
"""

import functools
from dataclasses import dataclass

import numpy as np

from meshformer_core.shared import layout

PERSPECTIVE = "PERSPECTIVE"
ORTHOGRAPHIC = "ORTHOGRAPHIC"
MODELS = (PERSPECTIVE, ORTHOGRAPHIC)

NEAR = 1e-4
"""metres: points nearer the camera plane than this (or behind it) are not seen by the camera;
the rasteriser drops triangles with such a vertex."""


@dataclass(frozen=True, eq=False)
class Camera:
    """One camera: c2w (4, 4) float64 camera-to-world, image w x h pixels, and exactly one of
    fov_x (radians, horizontal field of view: PERSPECTIVE) and ortho_scale (world units across
    the image width: ORTHOGRAPHIC)."""

    c2w: np.ndarray
    w: int
    h: int
    fov_x: float | None = None
    ortho_scale: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "c2w", np.asarray(self.c2w, dtype=np.float64).reshape(4, 4))
        if (self.fov_x is None) == (self.ortho_scale is None):
            raise ValueError("a Camera needs exactly one of fov_x and ortho_scale")

    @property
    def model(self) -> str:
        """PERSPECTIVE or ORTHOGRAPHIC."""
        return PERSPECTIVE if self.fov_x is not None else ORTHOGRAPHIC

    @property
    def orthographic(self) -> bool:
        return self.ortho_scale is not None

    @property
    def eye(self) -> np.ndarray:
        """(3,) world position of the camera (for ORTHOGRAPHIC: the centre of its image plane)."""
        return self.c2w[:3, 3]

    @property
    def axis(self) -> np.ndarray:
        """(3,) unit world direction the camera looks along (its local -Z)."""
        return -self.c2w[:3, 2]


def rig(c2w, w: int, h: int, fov_x: float | None = None,
        ortho_scale: float | None = None) -> list:
    """Cameras sharing one model and image size: c2w (k, 4, 4) -> list of k Camera."""
    return [Camera(m, w, h, fov_x=fov_x, ortho_scale=ortho_scale)
            for m in np.asarray(c2w, dtype=np.float64).reshape(-1, 4, 4)]


def standard_rig(size: int, distance: float = layout.DISTANCE) -> list:
    """The six perspective cameras of the standard layout (layout.standard_cameras, 30 degree
    field of view) with size x size images."""
    return rig(layout.standard_cameras(distance), size, size, fov_x=np.radians(layout.FOV_DEG))


def focal_length(fov_x: float, w: int) -> float:
    """Focal length in pixels of a camera `w` pixels wide with horizontal field of view
    `fov_x` (radians)."""
    return (w / 2.0) / np.tan(fov_x / 2.0)


def pixels_to_metres(pixels, depth, camera: Camera, foreshortening=1.0):
    """Image lengths in pixels (array or scalar) at depth (-Z camera, broadcastable) -> float64
    metres on the plane facing the camera at that depth, divided by `foreshortening` (the sine
    between a direction and the ray, broadcastable: a step of t metres along that direction moves
    across the ray t * foreshortening): pixels * depth / (f * foreshortening) (PERSPECTIVE),
    pixels * (ortho_scale / w) / foreshortening at every depth (ORTHOGRAPHIC)."""
    depth = np.asarray(depth, dtype=np.float64)
    if camera.orthographic:
        metres = pixels * (camera.ortho_scale / camera.w) / foreshortening
        return np.broadcast_to(metres, np.broadcast(metres, depth).shape).copy()
    return pixels * depth / (focal_length(camera.fov_x, camera.w) * foreshortening)


def world_to_camera(points: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """(n, 3) float64 world points -> (n, 3) float64 camera-space points."""
    c2w = np.asarray(c2w, dtype=np.float64)
    rot, eye = c2w[:3, :3], c2w[:3, 3]
    # Rows of (p - eye) times R equal R^T (p - eye): the inverse of a rigid transform.
    return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - eye) @ rot


def camera_to_world(points_cam: np.ndarray, c2w: np.ndarray) -> np.ndarray:
    """(..., 3) camera-space points -> (..., 3) float64 world points."""
    c2w = np.asarray(c2w, dtype=np.float64)
    return c2w[:3, 3] + np.asarray(points_cam, dtype=np.float64) @ c2w[:3, :3].T


def camera_to_screen(cam: np.ndarray, camera: Camera):
    """Camera-space points (..., 3) -> image coordinates x, y (...) float64 (x right, y down,
    pixels, centres at half integers) and depth (...) = -Z. PERSPECTIVE points with depth <= 0
    get meaningless x, y (the division is guarded, not masked)."""
    depth = -cam[..., 2]
    if camera.orthographic:
        scale = camera.w / camera.ortho_scale
        return camera.w / 2.0 + cam[..., 0] * scale, camera.h / 2.0 - cam[..., 1] * scale, depth
    f = focal_length(camera.fov_x, camera.w)
    safe = np.where(np.abs(depth) > 1e-12, depth, 1e-12)
    return camera.w / 2.0 + f * cam[..., 0] / safe, camera.h / 2.0 - f * cam[..., 1] / safe, depth


def project(points: np.ndarray, camera: Camera):
    """Project world points into the image of a camera.

    points (n, 3) float64 world -> xy (n, 2) float64 image coordinates (x right, y down, in
    pixels, pixel centres at half integers) and depth (n,) float64 (= -Z camera; points behind
    the camera get depth <= 0, and under PERSPECTIVE meaningless xy).
    """
    x, y, depth = camera_to_screen(world_to_camera(points, camera.c2w), camera)
    return np.stack([x, y], axis=1), depth


def camera_rays(camera: Camera):
    """Rays through the pixel centres in camera space: origins (h, w, 3) and dirs (h, w, 3)
    float64 with dirs_z = -1, so that the camera-space point at depth d is origins + d * dirs.
    PERSPECTIVE: origins 0, dirs (x / f, y / f, -1); ORTHOGRAPHIC: origins on the image plane
    (x s, y s, 0), dirs (0, 0, -1). They depend on the image and the lens alone, so they are
    made once per lens and shared: read-only arrays."""
    return _lens_rays(camera.w, camera.h, camera.fov_x, camera.ortho_scale)


@functools.lru_cache(maxsize=8)
def _lens_rays(w: int, h: int, fov_x, ortho_scale):
    x = np.arange(w) + 0.5 - w / 2.0
    y = h / 2.0 - (np.arange(h) + 0.5)
    plane = np.stack(np.broadcast_arrays(x[None, :], y[:, None], np.zeros((h, w))), axis=-1)
    back = np.broadcast_to(np.array([0.0, 0.0, -1.0]), (h, w, 3))
    if ortho_scale is not None:
        rays = plane * (ortho_scale / w), back.copy()
    else:
        rays = np.zeros((h, w, 3)), plane / focal_length(fov_x, w) + back
    for r in rays:
        r.flags.writeable = False
    return rays


def pixel_rays(camera: Camera):
    """Rays through the pixel centres of a camera, in world space.

    Returns origins (h, w, 3) float64 (PERSPECTIVE: the camera centre at every pixel;
    ORTHOGRAPHIC: the pixel's point on the image plane) and dirs (h, w, 3) float64 unit world
    directions (ORTHOGRAPHIC: all the camera's axis).
    """
    origins, dirs = camera_rays(camera)
    rot = camera.c2w[:3, :3]
    dirs = dirs @ rot.T
    return origins @ rot.T + camera.eye, dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)


def directions_to_camera(points: np.ndarray, camera: Camera) -> np.ndarray:
    """(..., 3) float64 unit world directions from world points (..., 3) back along their rays
    to the camera: towards the camera centre (PERSPECTIVE; a point at the centre gets zeros),
    the camera's +Z axis (ORTHOGRAPHIC)."""
    points = np.asarray(points, dtype=np.float64)
    if camera.orthographic:
        return np.broadcast_to(-camera.axis, points.shape).copy()
    to_camera = camera.eye - points
    return to_camera / np.maximum(np.linalg.norm(to_camera, axis=-1, keepdims=True), 1e-20)


def scene_bounds(cameras):
    """Centre and radius of the object the cameras look at.

    cameras (list of k Camera) -> center (3,) float64, the least-squares meeting point of the
    optical axes (the point minimising the summed squared distances to the k axes), and radius,
    the median over the cameras of: a quarter of the camera's distance to that centre
    (PERSPECTIVE, the standard framing: radius 0.5 at distance 2.0), half the view's width
    (ORTHOGRAPHIC: whatever it shows lies within that of its axis). With parallel axes (or one
    camera) the system is singular and the minimum-norm solution is taken, i.e. the point of the
    axes nearest the world origin.
    """
    c2w = np.stack([c.c2w for c in cameras])
    eyes = c2w[:, :3, 3]
    axes = -c2w[:, :3, 2]
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    # Projector onto the plane orthogonal to each axis: I - d d^T.
    proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    lhs = proj.sum(axis=0)
    rhs = np.einsum("kij,kj->i", proj, eyes)
    center = np.linalg.lstsq(lhs, rhs, rcond=1e-9)[0]
    ortho = np.array([c.ortho_scale / 2.0 if c.orthographic else np.nan for c in cameras])
    radii = np.where(np.isnan(ortho), np.linalg.norm(eyes - center, axis=1) / 4.0, ortho)
    return center, float(np.median(radii))
