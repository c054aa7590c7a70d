"""The view-set format: the one input of the core (DESIGN.md, "View-set format").

A view set is a folder with ``transforms.json`` (NeRF/Blender convention: camera-to-world
matrices, camera looking down its local -Z with +Y up, world Z up) and per frame an RGBA image
(alpha = object mask), optionally a normal map (n*0.5+0.5, linear, alpha = mask; world or camera
space) and a mask image overriding the alpha. PNGs may be 8- or 16-bit: Pillow reads 16-bit colour
PNGs as 8-bit, so those are decoded here (`_decode_png16`). Every problem a user can fix raises
`InputError` naming the file.
"""

import json
import math
import os
import shutil
import struct
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image
from scipy import ndimage

from . import layout
from .errors import InputError

UNIT_TOLERANCE = 0.15  # largest accepted |median |n| - 1| of a decoded normal map over the mask
TILE = 320  # Zero123++ v1.2 tile size; its grid is 2 tiles wide and 3 tall
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@dataclass
class ViewSet:
    """Posed views of one object.

    rgb (n, h, w, 3) float32 [0, 1], sRGB-encoded colour as stored in the PNG; mask (n, h, w)
    bool, True on the object; normal (n, h, w, 3) float32 unit world-space normals (zeros where
    unknown); has_normal (n,) bool; c2w (n, 4, 4) float64 camera-to-world; fov_x radians (shared);
    names (n,) file names, for messages.
    """

    rgb: np.ndarray
    mask: np.ndarray
    normal: np.ndarray
    has_normal: np.ndarray
    c2w: np.ndarray
    fov_x: float
    names: list

    @property
    def n(self) -> int:
        return self.rgb.shape[0]

    @property
    def h(self) -> int:
        return self.rgb.shape[1]

    @property
    def w(self) -> int:
        return self.rgb.shape[2]


# --- PNG reading --------------------------------------------------------------------------------


def _unfilter(ftype: np.ndarray, data: np.ndarray) -> np.ndarray:
    """Undo PNG row filters.

    ftype (h,) uint8 filter type per row, data (h, w, bpp) uint8 filtered bytes -> (h, w, bpp)
    uint8. Each byte depends on its left, upper and upper-left neighbours, so all pixels of one
    anti-diagonal (row + col = t) are independent: h + w - 1 vectorised steps instead of a loop
    over every byte.
    """
    h, w, _ = data.shape
    out = np.zeros((h + 1, w + 1, data.shape[2]), dtype=np.int32)  # zero row and column pad
    x = data.astype(np.int32)
    for t in range(h + w - 1):
        r = np.arange(max(0, t - w + 1), min(h - 1, t) + 1)
        c = t - r
        a, b, ab = out[r + 1, c], out[r, c + 1], out[r, c]
        p = a + b - ab
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - ab)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, ab))
        ft = ftype[r][:, None]
        pred = np.select([ft == 1, ft == 2, ft == 3, ft == 4], [a, b, (a + b) >> 1, paeth], 0)
        out[r + 1, c + 1] = (x[r, c] + pred) & 255
    return out[1:, 1:].astype(np.uint8)


def _decode_png16(data: bytes) -> np.ndarray:
    """Decode a non-interlaced 16-bit grey / grey-alpha / RGB / RGBA PNG -> (h, w, c) float32
    in [0, 1]. Raises ValueError on anything malformed (the caller names the file)."""
    pos, idat, header = len(_PNG_SIGNATURE), [], None
    while pos + 8 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + length]
        pos += 12 + length
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        elif kind == b"IEND":
            break
    if header is None:
        raise ValueError("no IHDR chunk")
    w, h, depth, colour, _, _, interlace = header
    channels = {0: 1, 2: 3, 4: 2, 6: 4}.get(colour)
    if depth != 16 or channels is None or interlace:
        raise ValueError(f"unsupported 16-bit PNG (colour type {colour}, interlace {interlace})")
    raw = np.frombuffer(zlib.decompress(b"".join(idat)), dtype=np.uint8)
    rows = raw[:h * (1 + w * channels * 2)].reshape(h, 1 + w * channels * 2)
    if rows[:, 0].max() > 4:
        raise ValueError("bad filter type")
    pixels = _unfilter(rows[:, 0], rows[:, 1:].reshape(h, w, channels * 2))
    big_endian = pixels.reshape(h, w, channels, 2).astype(np.uint32)
    return ((big_endian[..., 0] << 8) | big_endian[..., 1]).astype(np.float32) / 65535.0


def read_png(path: Path) -> np.ndarray:
    """Read an 8- or 16-bit PNG -> (h, w, c) float32 in [0, 1], c = 1 (grey), 2 (grey, alpha),
    3 (RGB) or 4 (RGBA). Raises InputError naming the file when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"image file {path} not found",
                         "check the file_path / normal_path / mask_path entries of transforms.json")
    try:
        data = path.read_bytes()
        if data[:8] == _PNG_SIGNATURE and data[24] == 16:  # IHDR bit depth
            return _decode_png16(data)
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("L", "LA", "RGB", "RGBA"):
                im = im.convert("RGBA" if "transparency" in im.info else "RGB")
            arr = np.asarray(im, dtype=np.float32) / 255.0
    except (OSError, ValueError, IndexError, zlib.error, struct.error, SyntaxError) as exc:
        raise InputError(f"cannot read image {path}: {exc}",
                         "re-save it as a PNG (8 or 16 bit, not interlaced)") from exc
    return arr.reshape(arr.shape[0], arr.shape[1], -1)


# --- loading a view set -------------------------------------------------------------------------


def _read_transforms(path: Path) -> dict:
    """Parse transforms.json -> dict, with InputErrors naming it."""
    if not path.is_file():
        raise InputError(f"{path} not found",
                         "a view set is a folder with transforms.json (NeRF/Blender convention)")
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot parse {path}: {exc}", "fix the JSON syntax") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("frames"), list) or not meta["frames"]:
        raise InputError(f"{path} has no frames", "add at least one entry to its \"frames\" list")
    return meta


def _field_of_view(meta: dict, path: Path) -> float:
    """camera_angle_x of transforms.json, checked to be an angle in (0, pi) radians."""
    try:
        fov = float(meta["camera_angle_x"])
    except (KeyError, TypeError, ValueError):
        fov = float("nan")
    if not 0.0 < fov < math.pi:
        raise InputError(f"{path}: camera_angle_x missing or not in (0, pi)",
                         "set camera_angle_x to the horizontal field of view in radians")
    return fov


def _camera_matrix(value, where: str) -> np.ndarray:
    """A transform_matrix -> (4, 4) float64 rigid camera-to-world.

    Blender cameras may carry object scale, which does not change what they see: the rotation part
    is replaced by its nearest rotation (polar decomposition), the translation kept.
    """
    hint = "transform_matrix must be a finite, invertible 4x4 camera-to-world matrix"
    try:
        m = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        m = np.zeros(0)
    if m.shape != (4, 4):
        raise InputError(f"{where}: transform_matrix is not 4x4", hint)
    if not np.all(np.isfinite(m)):
        raise InputError(f"{where}: transform_matrix has NaN or infinite entries", hint)
    u, s, vt = np.linalg.svd(m[:3, :3])
    if s[-1] < 1e-8 * max(s[0], 1e-300):
        raise InputError(f"{where}: transform_matrix is singular", hint)
    out = np.eye(4)
    out[:3, :3] = u @ vt
    out[:3, 3] = m[:3, 3]
    return out


def _resolve_image(folder: Path, name: str) -> Path:
    """Path of a frame's image; NeRF files often omit the .png extension."""
    path = folder / name
    if not path.suffix and not path.exists() and path.with_suffix(".png").exists():
        return path.with_suffix(".png")
    return path


def _check_size(image: np.ndarray, size, path: Path):
    """Raise InputError unless image (h, w, c) is size (h, w)."""
    if image.shape[:2] != tuple(size):
        raise InputError(
            f"{path} is {image.shape[1]}x{image.shape[0]}, expected {size[1]}x{size[0]}",
            "all images of a view set must share the size w x h of transforms.json")


def _mask_of(rgba: np.ndarray, mask_image, normal_image, path: Path) -> np.ndarray:
    """Object mask (h, w) bool: the mask image (its alpha if it has one, else its grey/red
    value) if given, else the alpha of the colour image, else the alpha of the normal map."""
    if mask_image is not None:
        return mask_image[..., -1 if mask_image.shape[2] in (2, 4) else 0] > 0.5
    for image in (rgba, normal_image):
        if image is not None and image.shape[2] in (2, 4):
            return image[..., -1] > 0.5
    raise InputError(f"{path} has no alpha channel and the frame no mask_path",
                     "save the image as RGBA with alpha = object mask, or add a mask_path")


def decode_normals(encoded: np.ndarray, mask: np.ndarray, rotation: np.ndarray,
                   name: str) -> np.ndarray:
    """Normal map pixels (h, w, 3) float in [0, 1] (n*0.5+0.5) -> (h, w, 3) float32 unit
    normals, rotated by rotation (3, 3) (identity for world-space maps, the camera's c2w rotation
    for camera-space ones), zeros outside mask (h, w) bool.

    Raises InputError naming `name` when the decoded vectors are not unit over the mask (median
    length off by more than UNIT_TOLERANCE), the sign of a map that is not n*0.5+0.5 encoded.
    """
    n = encoded[..., :3].astype(np.float64) * 2.0 - 1.0
    length = np.linalg.norm(n, axis=-1)
    median = float(np.median(length[mask])) if mask.any() else 0.0
    if abs(median - 1.0) > UNIT_TOLERANCE:
        raise InputError(
            f"{name}: normals are not unit vectors (median length {median:.2f} over the mask)",
            "normal maps must store n*0.5+0.5 in linear (not sRGB) colour")
    unit = n / np.maximum(length, 1e-6)[..., None]
    world = unit @ np.asarray(rotation, dtype=np.float64).T
    return np.where(mask[..., None], world, 0.0).astype(np.float32)


def _load_frame(folder: Path, frame, index: int, space: str, size, tj: Path):
    """One entry of the frames list -> (rgb (h,w,3), mask (h,w), normal (h,w,3), has_normal,
    c2w (4,4), name); size (h, w) or None to take the colour image's."""
    where = f"{tj} frame {index}"
    if not isinstance(frame, dict) or not isinstance(frame.get("file_path"), str):
        raise InputError(f"{where} has no file_path",
                         "each frame needs a file_path to its RGBA image")
    c2w = _camera_matrix(frame.get("transform_matrix"), where)
    images = {}
    for key in ("file_path", "normal_path", "mask_path"):
        if isinstance(frame.get(key), str):
            path = _resolve_image(folder, frame[key])
            images[key] = (path, read_png(path))
    rgb_path, rgba = images["file_path"]
    size = rgba.shape[:2] if size is None else size
    for path, image in images.values():
        _check_size(image, size, path)
    normal_path, normal_image = images.get("normal_path", (None, None))
    mask = _mask_of(rgba, images.get("mask_path", (None, None))[1], normal_image, rgb_path)
    mask_source = images.get("mask_path", (rgb_path,))[0]
    if not mask.any():
        raise InputError(f"{mask_source}: the mask is empty (no object pixels)",
                         "the alpha (or mask image) must be opaque on the object")
    rgb = np.repeat(rgba[..., :1], 3, axis=2) if rgba.shape[2] < 3 else rgba[..., :3]
    if normal_image is None:
        normal = np.zeros(rgb.shape, dtype=np.float32)
    else:
        rotation = c2w[:3, :3] if space == "camera" else np.eye(3)
        normal = decode_normals(normal_image, mask, rotation, str(normal_path))
    return rgb, mask, normal, normal_image is not None, c2w, frame["file_path"]


def load_view_set(folder) -> ViewSet:
    """Read a view-set folder (DESIGN.md format) -> ViewSet, validating everything a user can
    get wrong (InputError naming the file). Camera-space normal maps (x right, y up, z towards
    the viewer) are turned into world space with each frame's rotation."""
    folder = Path(folder)
    tj = folder / "transforms.json"
    meta = _read_transforms(tj)
    fov = _field_of_view(meta, tj)
    space = meta.get("normal_space", "world")
    if space not in ("world", "camera"):
        raise InputError(f"{tj}: normal_space {space!r} is neither \"world\" nor \"camera\"",
                         "set normal_space to world or camera")
    try:
        size = (int(meta["h"]), int(meta["w"])) if "w" in meta and "h" in meta else None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{tj}: w and h must be integers",
                         "set w and h to the image size in pixels") from exc
    frames = []
    for index, frame in enumerate(meta["frames"]):
        frames.append(_load_frame(folder, frame, index, space, size, tj))
        size = frames[0][0].shape[:2]  # without w/h in the file, the first image sets the size
    rgb, mask, normal, has_normal, c2w, names = zip(*frames)
    return ViewSet(np.stack(rgb).astype(np.float32), np.stack(mask), np.stack(normal),
                   np.array(has_normal, dtype=bool), np.stack(c2w), fov, list(names))


# --- writing a view set -------------------------------------------------------------------------


def _rgba8(rgb: np.ndarray, mask: np.ndarray) -> Image.Image:
    """(h, w, 3) float [0, 1] and (h, w) bool -> 8-bit RGBA image, alpha = mask."""
    rgba = np.concatenate([np.clip(rgb, 0.0, 1.0), mask[..., None]], axis=2)
    return Image.fromarray(np.round(rgba * 255.0).astype(np.uint8), "RGBA")


def _replace_dir(tmp: Path, folder: Path):
    """Move the finished folder `tmp` to `folder`, replacing any previous one."""
    if folder.exists():
        old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
        os.replace(folder, old)
        os.replace(tmp, folder)
        shutil.rmtree(old)
    else:
        os.replace(tmp, folder)


def write_view_set(views: ViewSet, folder, normal_space="world"):
    """Write `views` as a view-set folder: rgb_XX.png (8-bit RGBA, alpha = mask), normal_XX.png
    (normals n*0.5+0.5, alpha = mask; world space, or each frame's camera space with
    normal_space="camera") for the frames that have one, transforms.json. Written to a temporary
    sibling folder and renamed into place: no half-written view set."""
    if normal_space not in ("world", "camera"):
        raise ValueError(f"normal_space must be world or camera, not {normal_space!r}")
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        frames = []
        for i in range(views.n):
            frame = {"file_path": f"rgb_{i:02d}.png", "transform_matrix": views.c2w[i].tolist()}
            _rgba8(views.rgb[i], views.mask[i]).save(tmp / frame["file_path"])
            if views.has_normal[i]:
                frame["normal_path"] = f"normal_{i:02d}.png"
                # Rows times R = R^T n: world to camera.
                n = views.normal[i] @ views.c2w[i, :3, :3] if normal_space == "camera" \
                    else views.normal[i]
                _rgba8(n * 0.5 + 0.5, views.mask[i]).save(tmp / frame["normal_path"])
            frames.append(frame)
        meta = {"camera_angle_x": float(views.fov_x), "w": views.w, "h": views.h,
                "normal_space": normal_space, "normal_encoding": "n*0.5+0.5", "frames": frames}
        (tmp / "transforms.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
        _replace_dir(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# --- Zero123++ grids ----------------------------------------------------------------------------


def _grid_pixels(grid, role: str):
    """A grid given as a path or an array -> ((960, 640, 3) float32 [0, 1], name)."""
    if isinstance(grid, (str, os.PathLike)):
        name, image = str(grid), read_png(Path(grid))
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
