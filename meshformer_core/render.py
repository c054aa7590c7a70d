"""The core's own renderer: unlit base colour, world normals, mask and depth of a mesh through
the rasteriser (geometry/raster.py), and view sets rendered from it (tests, data, benchmarks).

Conventions are those of geometry/cameras.py: camera-to-world (4, 4) matrices, camera looking down
-Z, pixel (i, j) sampled at its centre (j + 0.5, i + 0.5), depth = -Z camera; PERSPECTIVE and
ORTHOGRAPHIC cameras alike.
"""

import numpy as np

from meshformer_core.formats.viewset import ViewSet
from meshformer_core.geometry.cameras import Camera
from meshformer_core.geometry.mesh import Mesh, face_normals
from meshformer_core.geometry.raster import Raster, interpolate, rasterize
from meshformer_core.geometry.sampling import sample_texture, unit

GREY = 0.7  # base colour of a mesh with neither texture nor vertex colours


def _base_colour(mesh: Mesh, raster: Raster) -> np.ndarray:
    """Unlit base colour (h, w, 3) float32 sRGB of the visible surface (zeros on background):
    the albedo texture through the UVs, else the vertex colours, else constant GREY."""
    hit = raster.face_id >= 0
    if mesh.albedo is not None and mesh.uv is not None:
        colour = sample_texture(mesh.albedo, interpolate(raster, mesh.faces, mesh.uv))[..., :3]
    elif mesh.vertex_colors is not None:
        colour = interpolate(raster, mesh.faces, mesh.vertex_colors)
    else:
        colour = np.full(hit.shape + (3,), GREY, dtype=np.float32)
    return np.where(hit[..., None], colour, 0.0).astype(np.float32)


def _world_normals(mesh: Mesh, raster: Raster) -> np.ndarray:
    """Unit world normals (h, w, 3) float32 of the visible surface (zeros on background):
    the file's vertex normals interpolated when the mesh has them, else the face normals (the
    geometry itself: no smoothing is invented)."""
    hit = raster.face_id >= 0
    if mesh.vertex_normals is not None:
        n = interpolate(raster, mesh.faces, mesh.vertex_normals)
    else:
        n = np.zeros(hit.shape + (3,), dtype=np.float32)
        n[hit] = face_normals(mesh.vertices, mesh.faces)[raster.face_id[hit]]
    return unit(n).astype(np.float32)


def _blocks(image: np.ndarray, k: int, reduce) -> np.ndarray:
    """Reduce k x k pixel blocks, (k h, k w, ...) -> (h, w, ...), with a binary ufunc
    (np.add, np.minimum) over the k^2 strided sub-images (much faster than a reduction over
    reshaped block axes)."""
    out = image[::k, ::k].copy()
    for di in range(k):
        for dj in range(k):
            if di or dj:
                reduce(out, image[di::k, dj::k], out=out)
    return out


def _box(image: np.ndarray, k: int) -> np.ndarray:
    """Mean over k x k pixel blocks: (k h, k w, ...) -> (h, w, ...)."""
    return _blocks(image, k, np.add) / (k * k) if k > 1 else image


def render_mesh(mesh: Mesh, camera: Camera, supersample=1) -> dict:
    """Render a mesh's unlit base colour, world normals, mask and depth in a camera's w x h image.

    Returns rgb (h, w, 3) float32 [0, 1] (not premultiplied: the mean colour of the covered
    subsamples, zeros where nothing is covered), alpha (h, w) float32 coverage, mask (h, w) bool
    (alpha >= 0.5), normal (h, w, 3) float32 world unit (zeros on background), depth (h, w)
    float32 (nearest subsample, inf on background). supersample=k renders k w x k h pixels and
    box-filters them (anti-aliasing); composite with rgb * alpha + background * (1 - alpha).
    """
    k = int(supersample)
    fine = Camera(camera.c2w, k * camera.w, k * camera.h, camera.fov_x, camera.ortho_scale)
    raster = rasterize(mesh.vertices, mesh.faces, fine)
    hit = (raster.face_id >= 0).astype(np.float32)
    alpha = _box(hit, k)
    covered = np.maximum(alpha, 1e-12)[..., None]
    rgb = _box(_base_colour(mesh, raster), k) / covered
    normal = unit(_box(_world_normals(mesh, raster), k)).astype(np.float32)
    depth = _blocks(raster.depth, k, np.minimum)
    return {"rgb": rgb.astype(np.float32), "alpha": alpha.astype(np.float32),
            "mask": alpha >= 0.5, "normal": normal, "depth": depth}


def render_view_set(mesh: Mesh, cameras) -> ViewSet:
    """Render a ViewSet of the mesh seen by cameras (list of Camera, one image size, any models),
    one sample per pixel (the mask is exactly the pixel centres the surface covers). rgb is the
    base colour on the object and white elsewhere; normals are world unit on the object, zeros
    elsewhere; has_normal True."""
    renders = [render_mesh(mesh, camera) for camera in cameras]
    mask = np.stack([r["mask"] for r in renders])
    rgb = np.stack([np.where(r["mask"][..., None], r["rgb"], 1.0) for r in renders])
    normal = np.stack([r["normal"] * r["mask"][..., None] for r in renders])
    return ViewSet.from_cameras(rgb.astype(np.float32), mask, normal.astype(np.float32),
                                np.ones(len(cameras), dtype=bool), cameras,
                                [f"view_{i:02d}" for i in range(len(cameras))])
