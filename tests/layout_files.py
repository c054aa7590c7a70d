"""A known mesh written in each generator's own output layout, for the layout tests of the core
(tests/test_layouts.py) and of the add-on (tests/addon/test_generator_input.py, which runs this
file with the core's interpreter: `python tests/layout_files.py LAYOUT FOLDER`).

The conventions are restated here from the generators' repositories (docs/ARCHITECTURE.md,
"Generator layouts"), independently of formats/layouts.py: our azimuth 0 is the front (input)
view, a camera on +X; "front-frame" normals are the front camera's (+X right = world +Y, +Y up =
world +Z, +Z towards the viewer = world +X), so a world normal (x, y, z) is stored as (y, z, x).
"""

import sys
from pathlib import Path

import numpy as np
from PIL import Image

from meshformer_core import render
from meshformer_core.demo import striped_torus
from meshformer_core.geometry.cameras import rig
from meshformer_core.shared import layout

SIX_NAMES = ("front", "front_right", "right", "back", "left", "front_left")
SIX_AZIMUTHS = (0.0, 45.0, 90.0, 180.0, 270.0, 315.0)
WHITE, GREY = (1.0, 1.0, 1.0), (0.5, 0.5, 0.5)


def truth_views(mesh, azimuths, size, ortho_scale=None, elevations=None, fov_x=None):
    elevations = elevations or [0.0] * len(azimuths)
    c2w = layout.orbit_cameras(azimuths, elevations, layout.DISTANCE)
    if ortho_scale is None:
        return render.render_view_set(mesh, rig(c2w, size, size, fov_x=fov_x))
    return render.render_view_set(mesh, rig(c2w, size, size, ortho_scale=ortho_scale))


def front_frame(normal):
    """World normals (..., 3) -> the front camera's frame, as Wonder3D / Era3D / Unique3D store
    them."""
    return normal[..., [1, 2, 0]]


def png(path, pixels, mask=None, background=None):
    """Save (h, w, 3) [0, 1] pixels as 8-bit RGB (background colour off the mask) or, with no
    background, RGBA with alpha = mask."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if background is not None:
        pixels = np.where(mask[..., None], pixels, background)
    else:
        pixels = np.concatenate([pixels, mask[..., None]], axis=-1)
    Image.fromarray(np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8)).save(path)


def grid(tiles, rows, cols):
    """(rows * cols, t, t, c) -> (rows t, cols t, c), row-major."""
    _, t, _, c = tiles.shape
    return tiles.reshape(rows, cols, t, t, c).transpose(0, 2, 1, 3, 4).reshape(rows * t, cols * t, c)


def write_wonder3d(truth, folder):
    """Wonder3D's raw files: rgb_000_<view>.png and normals/normals_000_<view>.png, RGB on white."""
    for k, name in enumerate(SIX_NAMES):
        png(folder / f"rgb_000_{name}.png", truth.rgb[k], truth.mask[k], WHITE)
        png(folder / "normals" / f"normals_000_{name}.png",
             front_frame(truth.normal[k]) * 0.5 + 0.5, truth.mask[k], WHITE)


def write_era3d(truth, folder):
    """Era3D's save_mode rgba: color_<view>_masked.png, normals_<view>_masked.png (RGBA)."""
    for k, name in enumerate(SIX_NAMES):
        png(folder / f"color_{name}_masked.png", truth.rgb[k], truth.mask[k])
        png(folder / f"normals_{name}_masked.png", front_frame(truth.normal[k]) * 0.5 + 0.5,
             truth.mask[k])


def write_unique3d(truth, folder):
    """Unique3D's 2x2 grids [front, right; back, left]: colour on white, front-frame normals
    black with alpha 0 off the object."""
    rgb = np.where(truth.mask[..., None], truth.rgb, 1.0)
    normal = np.where(truth.mask[..., None], front_frame(truth.normal) * 0.5 + 0.5, 0.0)
    folder.mkdir(parents=True, exist_ok=True)
    png(folder / "rgb.png", grid(rgb, 2, 2), grid(truth.mask[..., None], 2, 2)[..., 0], WHITE)
    png(folder / "normal.png", grid(normal, 2, 2), grid(truth.mask[..., None], 2, 2)[..., 0])
    return [folder / "rgb.png", folder / "normal.png"]


def write_mv_adapter(truth, folder):
    """MV-Adapter's output.png: one row of the six colour views on grey 0.5."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.where(truth.mask[..., None], truth.rgb, 0.5)
    png(folder / "output.png", grid(rgb, 1, 6), grid(truth.mask[..., None], 1, 6)[..., 0], GREY)
    return [folder / "output.png"]


def main(argv):
    """Write the striped torus (rings 64, sides 32) in layout argv[0] into folder argv[1]."""
    name, folder = argv[0], Path(argv[1])
    torus = striped_torus(rings=64, sides=32)
    if name == "wonder3d":
        write_wonder3d(truth_views(torus, SIX_AZIMUTHS, 256, ortho_scale=256 / 192), folder)
    elif name == "unique3d":
        write_unique3d(truth_views(torus, (0.0, 90.0, 180.0, 270.0), 256, ortho_scale=1.0), folder)
    else:
        raise SystemExit(f"layout_files.py writes wonder3d or unique3d, not {name}")


if __name__ == "__main__":
    main(sys.argv[1:])
