"""Zero123++ v1.2 output grids -> ViewSet.

A grid is one 640x960 image of 3 rows x 2 columns of 320x320 tiles, row-major, on a flat grey
background: the six cameras of the standard layout (shared/layout.py, DESIGN.md); the normal grid
holds camera-space normals encoded n*0.5+0.5.
"""

import math
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from meshformer_core.formats import png
from meshformer_core.formats.viewset import ViewSet, decode_normals
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

TILE = 320  # Zero123++ v1.2 tile size; its grid is 2 tiles wide and 3 tall


def _grid_pixels(grid, role: str):
    """A grid given as a path or an array -> ((960, 640, 3) float32 [0, 1], name)."""
    if isinstance(grid, (str, os.PathLike)):
        name, image = str(grid), png.read_image(Path(grid))
    else:
        name, image = f"<{role} grid array>", np.asarray(grid)
        if image.dtype == np.uint8:
            image = image / 255.0
        elif image.dtype == np.uint16:
            image = image / 65535.0
        image = image.reshape(image.shape[0], image.shape[1], -1)
    if image.shape[:2] != (3 * TILE, 2 * TILE):
        raise InputError(f"{name} is {image.shape[1]}x{image.shape[0]}, expected 640x960",
                         "pass the Zero123++ v1.2 output grid: 2 x 3 tiles of 320x320")
    if image.shape[2] < 3:
        image = np.repeat(image[..., :1], 3, axis=2)
    return image[..., :3].astype(np.float32), name


def _tiles(grid: np.ndarray) -> np.ndarray:
    """(960, 640, c) grid -> (6, 320, 320, c) tiles in row-major order."""
    c = grid.shape[2]
    return grid.reshape(3, TILE, 2, TILE, c).transpose(0, 2, 1, 3, 4).reshape(6, TILE, TILE, c)


def _foreground(tiles: np.ndarray) -> np.ndarray:
    """Pixels (6, t, t) bool that differ from the background colour, estimated as the median
    of the tiles' 2-pixel borders; the threshold grows with the borders' own spread (noise)."""
    border = np.concatenate([tiles[:, :2].reshape(-1, 3), tiles[:, -2:].reshape(-1, 3),
                             tiles[:, :, :2].reshape(-1, 3), tiles[:, :, -2:].reshape(-1, 3)])
    background = np.median(border, axis=0)
    spread = float(np.median(np.linalg.norm(border - background, axis=1)))
    return np.linalg.norm(tiles - background, axis=-1) > 0.06 + 3.0 * spread


def _clean_mask(mask: np.ndarray, min_pixels: int) -> np.ndarray:
    """Remove foreground specks and fill background holes smaller than min_pixels in a (t, t)
    bool mask; holes touching the tile border are background, whatever their size."""
    def small_components(binary):
        labels, count = ndimage.label(binary)
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        return (sizes < min_pixels)[labels] & binary

    mask = mask & ~small_components(mask)
    holes = ~mask & ~_border_seeds(mask)
    return mask | small_components(holes)


def _border_seeds(mask: np.ndarray) -> np.ndarray:
    """Background pixels (t, t) bool connected to the tile border."""
    labels, _ = ndimage.label(~mask)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    return np.isin(labels, edge[edge > 0])


def load_zero123pp(rgb_grid, normal_grid, distance=2.0, elevation_deg=0.0) -> ViewSet:
    """Turn Zero123++ v1.2 output grids into a ViewSet.

    rgb_grid, normal_grid: paths of PNGs or (960, 640, 3|4) arrays (uint8, uint16 or float [0, 1]),
    3 rows x 2 columns of 320x320 tiles, row-major = the six cameras of
    `layout.standard_cameras(distance)`: azimuths 30..330 degrees relative to the input view,
    which sits at azimuth 0 (camera on +X looking at the origin), elevations +20 / -10 degrees
    plus `elevation_deg` (0 for v1.2, whose elevations are absolute; the input view's elevation
    for variants with relative elevations), 30 degree field of view.

    Conventions chosen: normals are camera-space (x right, y up, z towards the viewer) encoded
    n*0.5+0.5, rotated to world with each tile's camera. Both grids sit on a flat grey background;
    a pixel is object where either grid differs from its background colour (estimated from the
    tile borders), so grey parts of the object are still found through their normals; then specks
    and pinholes under 0.1% of a tile are removed. rgb keeps the grid's colours (grey background).
    """
    rgb, rgb_name = _grid_pixels(rgb_grid, "rgb")
    nrm, nrm_name = _grid_pixels(normal_grid, "normal")
    rgb_tiles, nrm_tiles = _tiles(rgb), _tiles(nrm)
    raw = _foreground(rgb_tiles) | _foreground(nrm_tiles)
    min_pixels = max(4, TILE * TILE // 1000)
    mask = np.stack([_clean_mask(m, min_pixels) for m in raw])
    elevations = [e + elevation_deg for e in layout.ELEVATIONS_DEG]
    c2w = np.array(layout.orbit_cameras(layout.AZIMUTHS_DEG, elevations, distance))
    for k in range(6):
        if not mask[k].any():
            raise InputError(f"{rgb_name}: tile {k} shows no object",
                             "the grids must show the object on a flat grey background")
    normal = np.stack([decode_normals(nrm_tiles[k], mask[k], c2w[k, :3, :3], f"{nrm_name} tile {k}")
                       for k in range(6)])
    return ViewSet(rgb_tiles, mask, normal, np.ones(6, dtype=bool), c2w,
                   math.radians(layout.FOV_DEG), [f"{rgb_name} tile {k}" for k in range(6)])
