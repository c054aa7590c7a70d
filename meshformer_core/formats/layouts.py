"""Importers for the output layouts of multi-view generators: Wonder3D, Era3D, Unique3D,
MV-Adapter and the Zero123++ v1.2 grid (`meshformer views import --layout NAME SOURCE`).

Each generator writes its views in a convention of its own; one `Layout` per generator records
it (the files each fact comes from are in docs/ARCHITECTURE.md, "Generator layouts"): the views
and their order, their azimuths and elevations, the camera (orthographic width or field of view),
the image size, the background of the raw images, and the frame of the normal maps. Importing
turns the files into a ViewSet in our frame (DESIGN.md): azimuth 0 is the generator's input
(front) view, a camera on +X looking along -X, azimuths turn from +X towards +Y (towards the
front camera's right, as all five generators turn), the cameras sit at layout.DISTANCE from the
origin.

Normal frames: "view", each map in its own camera's frame (Zero123++); "front", every map in the
front camera's frame (Wonder3D, Era3D, Unique3D's rotated maps), +X right, +Y up, +Z towards the
front viewer, i.e. world (n_z, n_x, n_y) here; "none", no normal maps (MV-Adapter). Masks come
from the images' alpha where they have one (the generators' rembg copies), else from where the
colour or the normal image differs from its flat background (as for Zero123++ grids).

Every file that does not match its layout's convention (missing views, sizes, tiling, a
background of the wrong colour) raises InputError saying which layout expects what.
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from meshformer_core.formats.png import read_image
from meshformer_core.formats.viewset import ViewSet, decode_normals
from meshformer_core.formats.zero123pp import _clean_mask, _foreground, load_zero123pp
from meshformer_core.geometry.cameras import rig
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

WHITE = (1.0, 1.0, 1.0)
GREY = (0.5, 0.5, 0.5)
BACKGROUND_TOLERANCE = 0.2  # largest |measured - expected| background colour (sRGB, per channel)
SPECK_SHARE = 1e-3  # mask specks and pinholes under this share of a view are removed
SIX = ("front", "front_right", "right", "back", "left", "front_left")


@dataclass(frozen=True)
class Layout:
    """One generator's output convention.

    views: the views' names in the generator's order; azimuths_deg / elevations_deg: each
    view's camera in our frame (degrees); ortho_scale: world units across a view (orthographic)
    or None, then fov_deg the horizontal field of view (perspective); sizes: accepted view sizes
    in pixels (square views), () for any; background: sRGB [0, 1] colour of the raw images'
    background; normals: "front", "view" or "none" (module docstring); grid: (rows, cols) of
    views in one image, row-major, or None for one file per view; colour / normal: file names
    of a view inside the SOURCE folder, candidates in order of preference, "{view}" replaced by
    the view's name (folder layouts); summary: one line for --help.
    """

    name: str
    views: tuple
    azimuths_deg: tuple
    elevations_deg: tuple
    ortho_scale: float | None
    fov_deg: float | None
    sizes: tuple
    background: tuple
    normals: str
    grid: tuple | None = None
    colour: tuple = ()
    normal: tuple = ()
    summary: str = ""

    def cameras(self, size: int, ortho_scale: float | None = None) -> list:
        """The views' Cameras (list of Camera, size x size images); ortho_scale overrides the
        layout's."""
        c2w = layout.orbit_cameras(self.azimuths_deg, self.elevations_deg, layout.DISTANCE)
        if self.ortho_scale is None:
            return rig(c2w, size, size, fov_x=math.radians(self.fov_deg))
        return rig(c2w, size, size, ortho_scale=ortho_scale or self.ortho_scale)


LAYOUTS = {
    "wonder3d": Layout(
        "wonder3d", SIX, (0.0, 45.0, 90.0, 180.0, 270.0, 315.0), (0.0,) * 6,
        ortho_scale=256 / 192, fov_deg=None, sizes=(256,), background=WHITE, normals="front",
        colour=("masked_colors/rgb_000_{view}.png", "rgb_000_{view}.png"),
        normal=("normals_000_{view}.png", "normals/normals_000_{view}.png"),
        summary="a Wonder3D scene folder (rgb_000_front.png, normals_000_front.png, ...)"),
    "era3d": Layout(
        "era3d", SIX, (0.0, 45.0, 90.0, 180.0, 270.0, 315.0), (0.0,) * 6,
        ortho_scale=512 / 420, fov_deg=None, sizes=(512,), background=WHITE, normals="front",
        colour=("color_{view}_masked.png",), normal=("normals_{view}_masked.png",),
        summary="an Era3D scene folder (color_front_masked.png, normals_front_masked.png, ...)"),
    "unique3d": Layout(
        "unique3d", ("front", "right", "back", "left"), (0.0, 90.0, 180.0, 270.0), (0.0,) * 4,
        ortho_scale=1.0, fov_deg=None, sizes=(), background=WHITE, normals="front", grid=(2, 2),
        summary="Unique3D's 2x2 grid image [front, right; back, left] (+ its normal grid)"),
    "mv-adapter": Layout(
        "mv-adapter", SIX, (0.0, 45.0, 90.0, 180.0, 270.0, 315.0), (0.0,) * 6,
        ortho_scale=1.1, fov_deg=None, sizes=(768, 512), background=GREY, normals="none",
        grid=(1, 6), summary="MV-Adapter's output row of six views (output.png)"),
    "zero123pp": Layout(
        "zero123pp", tuple(f"tile {k}" for k in range(6)), layout.AZIMUTHS_DEG,
        layout.ELEVATIONS_DEG, ortho_scale=None, fov_deg=layout.FOV_DEG, sizes=(320,),
        background=GREY, normals="view", grid=(3, 2),
        summary="the Zero123++ v1.2 grids: RGB_GRID NORMAL_GRID (640x960, 3 rows x 2 columns)"),
}


def layout_named(name: str) -> Layout:
    """The Layout called `name` (InputError listing the known ones otherwise)."""
    if name not in LAYOUTS:
        raise InputError(f"unknown layout {name!r}", f"use one of {', '.join(LAYOUTS)}")
    return LAYOUTS[name]


def import_layout(name: str, sources, ortho_scale: float | None = None) -> ViewSet:
    """Read a generator's output in layout `name` -> ViewSet.

    sources: list of paths: the scene folder (folder layouts), or the colour grid image and
    optionally the normal grid image (grid layouts; Zero123++ needs both). ortho_scale
    overrides the layout's view width (e.g. for a Wonder3D run with another crop_size:
    256 / crop_size). Raises InputError on files that do not match the convention.
    """
    chosen = layout_named(name)
    sources = [Path(s) for s in sources]
    if ortho_scale is not None and not (chosen.ortho_scale and ortho_scale > 0):
        raise InputError(f"--ortho-scale {ortho_scale} does not apply to layout {name}",
                         "give a positive width, and only for orthographic layouts")
    if chosen.name == "zero123pp":
        if len(sources) != 2:
            raise InputError("layout zero123pp needs two files: RGB_GRID NORMAL_GRID",
                             "pass the colour grid and the normal grid of Zero123++ v1.2")
        return load_zero123pp(*sources)
    if chosen.grid is None:
        colour, normal = _folder_images(chosen, sources)
    else:
        colour, normal = _grid_images(chosen, sources)
    return _view_set(chosen, colour, normal, ortho_scale)


def _expect_sources(chosen: Layout, sources, counts):
    if len(sources) not in counts:
        raise InputError(f"layout {chosen.name} takes {' or '.join(map(str, counts))} input "
                         f"path(s), not {len(sources)}", f"pass {chosen.summary}")


def _folder_images(chosen: Layout, sources):
    """Per-view images of a folder layout -> (colour list of (h, w, c), normal list or None,
    names), each view's first existing candidate file."""
    _expect_sources(chosen, sources, (1,))
    folder = sources[0]
    if not folder.is_dir():
        raise InputError(f"{folder} is not a folder", f"layout {chosen.name} takes "
                         f"{chosen.summary}")

    def find(candidates, view):
        for pattern in candidates:
            path = folder / pattern.format(view=view)
            if path.is_file():
                return path
        raise InputError(f"{folder} has no {' or '.join(p.format(view=view) for p in candidates)}",
                         f"layout {chosen.name} expects {chosen.summary}; is this the right "
                         "--layout and the scene folder itself?")

    colour = [(str(p), read_image(p)) for p in (find(chosen.colour, v) for v in chosen.views)]
    normal = [(str(p), read_image(p)) for p in (find(chosen.normal, v) for v in chosen.views)]
    return colour, normal


def _grid_images(chosen: Layout, sources):
    """The views of a grid layout's colour (and normal) grid images, split row-major ->
    (colour list of (name, (t, t, c))), normal list or None)."""
    _expect_sources(chosen, sources, (1, 2) if chosen.normals != "none" else (1,))
    rows, cols = chosen.grid
    out = []
    for path in sources:
        image = read_image(path)
        h, w = image.shape[:2]
        if h % rows or w % cols or h // rows != w // cols:
            raise InputError(f"{path} is {w}x{h}, not {cols} x {rows} square views",
                             f"layout {chosen.name} expects {chosen.summary}")
        t = h // rows
        tiles = image.reshape(rows, t, cols, t, -1).transpose(0, 2, 1, 3, 4)
        tiles = tiles.reshape(rows * cols, t, t, -1)
        out.append([(f"{path} view {chosen.views[k]}", tiles[k]) for k in range(rows * cols)])
    return out[0], out[1] if len(out) > 1 else None


def _check_views(chosen: Layout, images):
    """Raise InputError unless the views (list of (name, (h, w, c))) are square, of one size,
    and of a size the layout produces."""
    for name, image in images:
        size = image.shape[0]
        if image.shape[:2] != images[0][1].shape[:2] or image.shape[1] != size:
            raise InputError(f"{name} is {image.shape[1]}x{image.shape[0]}, the first view "
                             f"{images[0][1].shape[1]}x{images[0][1].shape[0]}",
                             f"layout {chosen.name}'s views are square and of one size")
        if chosen.sizes and size not in chosen.sizes:
            raise InputError(f"{name} is {size}x{size}; layout {chosen.name} writes "
                             f"{' or '.join(f'{s}x{s}' for s in chosen.sizes)}",
                             "pass the generator's own files (not resized), or check --layout")


def _masks(chosen: Layout, colour, normal) -> np.ndarray:
    """Object masks (n, t, t) bool: the colour images' alpha, else the normal maps', else where
    either image differs from its background (checked against the layout's)."""
    for images in (colour, normal or []):
        if images and all(image.shape[2] in (2, 4) for _, image in images):
            return np.stack([image[..., -1] > 0.5 for _, image in images])
    stack = np.stack([_rgb(image) for _, image in colour])
    border = np.concatenate([stack[:, :2].reshape(-1, 3), stack[:, -2:].reshape(-1, 3)])
    measured = np.median(border, axis=0)
    if np.abs(measured - chosen.background).max() > BACKGROUND_TOLERANCE:
        raise InputError(
            f"{colour[0][0]}: the background is {np.round(measured, 2).tolist()}, layout "
            f"{chosen.name}'s is {list(chosen.background)}",
            "check --layout, or pass the images with their alpha (the generator's rembg copies)")
    raw = _foreground(stack)
    if normal is not None:
        raw |= _foreground(np.stack([_rgb(image) for _, image in normal]))
    size = stack.shape[1]
    return np.stack([_clean_mask(m, max(4, int(SPECK_SHARE * size * size))) for m in raw])


def _rgb(image: np.ndarray) -> np.ndarray:
    """(h, w, c) -> (h, w, 3): grey repeated, alpha dropped."""
    return np.repeat(image[..., :1], 3, axis=2) if image.shape[2] < 3 else image[..., :3]


def _view_set(chosen: Layout, colour, normal, ortho_scale) -> ViewSet:
    """The ViewSet of a layout's views: colour, normal lists of (name, (t, t, c)) (normal may
    be None), normals rotated into world by the layout's frame."""
    _check_views(chosen, colour + (normal or []))
    mask = _masks(chosen, colour, normal)
    for (name, _), m in zip(colour, mask):
        if not m.any():
            raise InputError(f"{name} shows no object",
                             f"layout {chosen.name}'s views show the object on a flat background")
    cameras = chosen.cameras(mask.shape[1], ortho_scale)
    n = len(colour)
    if normal is None:
        normals = np.zeros(mask.shape + (3,), dtype=np.float32)
    else:
        front = cameras[0].c2w[:3, :3]
        normals = np.stack([
            decode_normals(normal[k][1], mask[k],
                           front if chosen.normals == "front" else cameras[k].c2w[:3, :3],
                           normal[k][0])
            for k in range(n)])
    rgb = np.stack([_rgb(image) for _, image in colour]).astype(np.float32)
    return ViewSet.from_cameras(rgb, mask, normals, np.full(n, normal is not None), cameras,
                                [name for name, _ in colour])
