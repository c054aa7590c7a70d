"""A turntable contact sheet of a mesh, to see a result at a glance without Blender."""

import math
from pathlib import Path

import numpy as np
from PIL import Image

from meshformer_core.formats import atomic
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.cameras import Camera
from meshformer_core.render import render_mesh
from meshformer_core.shared import layout

ELEVATION_DEG = 20.0
AMBIENT = 0.25  # share of the base colour lit whatever the normal, so no side goes black
BACKGROUND = 1.0
COLUMNS = 4


def turntable_cameras(mesh: Mesh, views: int) -> np.ndarray:
    """(views, 4, 4) c2w orbiting the mesh's bounding-box centre at ELEVATION_DEG, from
    azimuth 0 in equal steps, at the distance that frames its bounding sphere like the standard
    layout frames a radius-0.5 object."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    center, radius = (lo + hi) / 2.0, max(float(np.linalg.norm(hi - lo)) / 2.0, 1e-9)
    azimuths = [360.0 * k / views for k in range(views)]
    return np.array(layout.orbit_cameras(azimuths, [ELEVATION_DEG] * views,
                                         layout.framing(radius), tuple(center)))


def shaded_view(mesh: Mesh, c2w: np.ndarray, size: int) -> np.ndarray:
    """(size, size, 3) float32 [0, 1]: base colour times a headlight Lambert term
    (AMBIENT + (1 - AMBIENT) |n . towards camera|; |.| so that inside-out faces read too),
    anti-aliased, on a white background."""
    camera = Camera(c2w, size, size, fov_x=math.radians(layout.FOV_DEG))
    out = render_mesh(mesh, camera, supersample=2)
    lambert = np.abs(out["normal"] @ c2w[:3, 2])[..., None]
    lit = out["rgb"] * (AMBIENT + (1.0 - AMBIENT) * lambert)
    alpha = out["alpha"][..., None]
    return (lit * alpha + BACKGROUND * (1.0 - alpha)).astype(np.float32)


def contact_sheet(images: list) -> np.ndarray:
    """Tile equally sized (s, s, 3) images row-major, COLUMNS per row (fewer when there are
    fewer images), padding the last row with background -> (rows s, cols s, 3)."""
    cols = min(COLUMNS, len(images))
    rows = math.ceil(len(images) / cols)
    s = images[0].shape[0]
    sheet = np.full((rows * s, cols * s, 3), BACKGROUND, dtype=np.float32)
    for k, image in enumerate(images):
        r, c = divmod(k, cols)
        sheet[r * s:(r + 1) * s, c * s:(c + 1) * s] = image
    return sheet


def preview(mesh: Mesh, path, views=8, size=256) -> Path:
    """Write a turntable contact sheet PNG of `views` shaded size x size views of `mesh` to
    `path` (atomic.replaced_file: a complete file or none) and return the path."""
    path = Path(path)
    images = [shaded_view(mesh, c2w, size) for c2w in turntable_cameras(mesh, views)]
    pixels = np.round(np.clip(contact_sheet(images), 0, 1) * 255).astype(np.uint8)
    with atomic.replaced_file(path) as staged:
        Image.fromarray(pixels, "RGB").save(staged, format="PNG")
    return path
