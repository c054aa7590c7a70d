"""The view-set format: the one input of the core (DESIGN.md, "View-set format").

A view set is a folder with ``transforms.json`` (NeRF/Blender convention: camera-to-world
matrices, camera looking down its local -Z with +Y up, world Z up) and per frame an RGBA image
(alpha = object mask), optionally a normal map (n*0.5+0.5, linear, alpha = mask; world or camera
space) and a mask image overriding the alpha. Images are read by `png.read_image` (8- and 16-bit
PNGs, anything Pillow reads).

The folder is untrusted input. Every problem a user can fix raises `InputError` naming the file
(and the frame): every image path must resolve, symlinks followed, inside the folder; every
image's header must give the size w x h of transforms.json (or of the first image) and at most
png.MAX_SIDE a side, checked before any pixel is decoded. Camera layouts that cannot show the
whole object (one view, fewer than MIN_POSITIONS distinct positions, duplicated cameras) load,
with warnings from `camera_warnings`.

Settings a frame may override (DESIGN.md: camera_model, ortho_scale, camera_angle_x,
normal_space) are resolved per frame by `_frame_camera` into a `FrameCamera`; the file-level value
is the default, so one set may mix PERSPECTIVE and ORTHOGRAPHIC frames and fields of view (the
ViewSet holds per-frame intrinsics).
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from meshformer_core.formats import atomic, png
from meshformer_core.geometry.cameras import MODELS, ORTHOGRAPHIC, PERSPECTIVE, Camera
from meshformer_core.shared.errors import InputError

UNIT_TOLERANCE = 0.15  # largest accepted |median |n| - 1| of a decoded normal map over the mask
MIN_POSITIONS = 3  # fewer distinct camera positions than this leave sides unseen: a warning
# Two cameras are the same position when closer than this share of the cameras' spread (their
# largest distance from the origin or from each other), the same camera when their viewing
# directions also agree within DUPLICATE_ANGLE_DEG.
POSITION_TOLERANCE = 1e-3
DUPLICATE_ANGLE_DEG = 0.1
IMAGE_KEYS = ("file_path", "normal_path", "mask_path")
NORMAL_SPACES = ("world", "camera")
CAMERA_MODELS = MODELS  # PERSPECTIVE, ORTHOGRAPHIC


@dataclass
class ViewSet:
    """Posed views of one object.

    rgb (n, h, w, 3) float32 [0, 1], sRGB-encoded colour as stored in the PNG; mask (n, h, w)
    bool, True on the object; normal (n, h, w, 3) float32 unit world-space normals (zeros where
    unknown); has_normal (n,) bool; c2w (n, 4, 4) float64 camera-to-world; per-frame intrinsics
    fov_x (n,) float64 radians (nan for ORTHOGRAPHIC frames) and ortho_scale (n,) float64 world
    units across the image width (nan for PERSPECTIVE frames; None = all perspective); names (n,)
    file names, for messages. A scalar fov_x is shared by every frame.
    """

    rgb: np.ndarray
    mask: np.ndarray
    normal: np.ndarray
    has_normal: np.ndarray
    c2w: np.ndarray
    fov_x: np.ndarray
    names: list
    ortho_scale: np.ndarray = None

    def __post_init__(self):
        n = len(self.c2w)
        self.fov_x = np.broadcast_to(np.asarray(self.fov_x, dtype=np.float64), (n,)).copy()
        scale = np.nan if self.ortho_scale is None else self.ortho_scale
        self.ortho_scale = np.broadcast_to(np.asarray(scale, dtype=np.float64), (n,)).copy()
        if not np.all(np.isnan(self.fov_x) ^ np.isnan(self.ortho_scale)):
            raise ValueError("every frame needs exactly one of fov_x and ortho_scale")

    @classmethod
    def from_cameras(cls, rgb, mask, normal, has_normal, cameras, names):
        """A ViewSet whose frames are seen by `cameras` (list of n Camera, of the images' size)."""
        nan = float("nan")
        return cls(rgb, mask, normal, has_normal, np.stack([c.c2w for c in cameras]),
                   np.array([nan if c.orthographic else c.fov_x for c in cameras]), names,
                   np.array([c.ortho_scale if c.orthographic else nan for c in cameras]))

    @property
    def n(self) -> int:
        return self.rgb.shape[0]

    @property
    def h(self) -> int:
        return self.rgb.shape[1]

    @property
    def w(self) -> int:
        return self.rgb.shape[2]

    def camera(self, k: int) -> Camera:
        """The Camera of frame k."""
        if np.isnan(self.ortho_scale[k]):
            return Camera(self.c2w[k], self.w, self.h, fov_x=float(self.fov_x[k]))
        return Camera(self.c2w[k], self.w, self.h, ortho_scale=float(self.ortho_scale[k]))

    def cameras(self) -> list:
        """The Cameras of all frames (list of n)."""
        return [self.camera(k) for k in range(self.n)]

    def subset(self, index) -> "ViewSet":
        """The ViewSet of the frames in `index` (list of ints)."""
        return ViewSet(self.rgb[index], self.mask[index], self.normal[index],
                       self.has_normal[index], self.c2w[index], self.fov_x[index],
                       [self.names[j] for j in index], self.ortho_scale[index])


# --- loading a view set -------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameCamera:
    """One frame's camera as transforms.json gives it (frame keys overriding the file's).

    c2w (4, 4) float64 rigid camera-to-world; model one of CAMERA_MODELS; fov_x radians
    (PERSPECTIVE, else None); ortho_scale world units across the image (ORTHOGRAPHIC, else
    None); normal_space "world" or "camera" (the frame its normal map is stored in).
    """

    c2w: np.ndarray
    model: str
    fov_x: float | None
    ortho_scale: float | None
    normal_space: str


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


def _number_in(value, low: float, high: float, problem: str, hint: str) -> float:
    """`value` as a float in the open interval (low, high), else InputError(problem, hint)."""
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = float("nan")
    if not low < number < high:
        raise InputError(problem, hint)
    return number


def _field_of_view(value, where: str) -> float:
    """A camera_angle_x value, checked to be an angle in (0, pi) radians."""
    return _number_in(value, 0.0, math.pi, f"{where}: camera_angle_x missing or not in (0, pi)",
                      "set camera_angle_x to the horizontal field of view in radians, or "
                      "camera_model to ORTHOGRAPHIC with an ortho_scale")


def _ortho_scale(value, where: str) -> float:
    """An ortho_scale value, checked to be a positive finite width in world units."""
    return _number_in(value, 0.0, math.inf,
                      f"{where}: ORTHOGRAPHIC camera without a positive ortho_scale",
                      "set ortho_scale to the width of the view in world units (Blender's "
                      "camera ortho_scale)")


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


def _frame_camera(frame: dict, meta: dict, where: str) -> FrameCamera:
    """The camera of one frame: its transform_matrix, and camera_model, camera_angle_x or
    ortho_scale, and normal_space from the frame where it has them, else from the file
    (DESIGN.md). Raises InputError naming `where` on an unknown camera_model or normal_space, a
    PERSPECTIVE frame without camera_angle_x in (0, pi), an ORTHOGRAPHIC one without a positive
    ortho_scale."""
    def setting(key, default=None):
        return frame.get(key, meta.get(key, default))

    model = setting("camera_model", PERSPECTIVE)
    if model not in CAMERA_MODELS:
        raise InputError(f"{where}: camera_model {model!r} is neither PERSPECTIVE nor ORTHOGRAPHIC",
                         "set camera_model to \"PERSPECTIVE\" (with camera_angle_x) or "
                         "\"ORTHOGRAPHIC\" (with ortho_scale)")
    space = setting("normal_space", "world")
    if space not in NORMAL_SPACES:
        raise InputError(f"{where}: normal_space {space!r} is neither \"world\" nor \"camera\"",
                         "set normal_space to world or camera (Blender's camera frame: +X right, "
                         "+Y up, +Z towards the viewer)")
    orthographic = model == ORTHOGRAPHIC
    return FrameCamera(_camera_matrix(frame.get("transform_matrix"), where), model,
                       None if orthographic else _field_of_view(setting("camera_angle_x"), where),
                       _ortho_scale(setting("ortho_scale"), where) if orthographic else None,
                       space)


def _image_path(folder: Path, frame: dict, key: str, where: str) -> Path:
    """The path of a frame's image `key` (file_path, normal_path, mask_path), which must resolve
    (symlinks followed) inside the view-set folder; NeRF files often omit the .png extension."""
    name = frame[key]
    path = folder / name
    if not path.suffix and not path.exists() and path.with_suffix(".png").exists():
        path = path.with_suffix(".png")
    resolved, root = path.resolve(), folder.resolve()
    if not resolved.is_relative_to(root):
        raise InputError(f"{where}: {key} {name!r} resolves to {resolved}, outside the view-set "
                         f"folder {root}",
                         "keep every image inside the view-set folder (no absolute paths, '..' "
                         "or symlinks leading out of it)")
    return path


def _checked_size(path: Path, size) -> tuple:
    """(h, w) of the image at `path` from its header alone, checked against png.MAX_SIDE and,
    when `size` (h, w) is given, against it."""
    w, h = png.image_size(path)
    if size is not None and (h, w) != tuple(size):
        raise InputError(f"{path} is {w}x{h}, expected {size[1]}x{size[0]}",
                         "all images of a view set must share the size w x h of transforms.json")
    png.check_side((w, h), path)
    return h, w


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


def _load_frame(folder: Path, frame: dict, camera: FrameCamera, size, where: str):
    """One entry of the frames list -> (rgb (h,w,3), mask (h,w), normal (h,w,3), has_normal,
    name). Every image's path and header size are checked (size (h, w): transforms.json's w x h,
    or the first image's) before any image is decoded."""
    paths = {key: _image_path(folder, frame, key, where)
             for key in IMAGE_KEYS if isinstance(frame.get(key), str)}
    for path in paths.values():
        _checked_size(path, size)
    images = {key: png.read_image(path) for key, path in paths.items()}
    rgb_path, rgba = paths["file_path"], images["file_path"]
    normal_image = images.get("normal_path")
    mask = _mask_of(rgba, images.get("mask_path"), normal_image, rgb_path)
    if not mask.any():
        raise InputError(f"{paths.get('mask_path', rgb_path)}: the mask is empty (no object "
                         "pixels)", "the alpha (or mask image) must be opaque on the object")
    rgb = np.repeat(rgba[..., :1], 3, axis=2) if rgba.shape[2] < 3 else rgba[..., :3]
    if normal_image is None:
        normal = np.zeros(rgb.shape, dtype=np.float32)
    else:
        rotation = camera.c2w[:3, :3] if camera.normal_space == "camera" else np.eye(3)
        normal = decode_normals(normal_image, mask, rotation, str(paths["normal_path"]))
    return rgb, mask, normal, normal_image is not None, frame["file_path"]


def _file_size(meta: dict, tj: Path):
    """(h, w) from transforms.json's w and h, or None when it has not both."""
    if "w" not in meta or "h" not in meta:
        return None
    try:
        return int(meta["h"]), int(meta["w"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"{tj}: w and h must be integers",
                         "set w and h to the image size in pixels") from exc


def load_view_set(folder) -> ViewSet:
    """Read a view-set folder (DESIGN.md format) -> ViewSet, validating everything a user can
    get wrong (InputError naming the file and frame; module docstring). The camera keys
    (camera_model, ortho_scale, camera_angle_x, normal_space) are read per frame, a frame's own
    overriding the file's, so one set may mix PERSPECTIVE and ORTHOGRAPHIC frames. Camera-space
    normal maps (Blender's camera frame: x right, y up, z towards the viewer, for both models)
    are turned into world space with each frame's rotation."""
    folder = Path(folder)
    tj = folder / "transforms.json"
    meta = _read_transforms(tj)
    size = _file_size(meta, tj)
    if size is not None:
        png.check_side(size[::-1], tj)
    frames, cameras = [], []
    for index, frame in enumerate(meta["frames"]):
        where = f"{tj} frame {index}"
        if not isinstance(frame, dict) or not isinstance(frame.get("file_path"), str):
            raise InputError(f"{where} has no file_path",
                             "each frame needs a file_path to its RGBA image")
        camera = _frame_camera(frame, meta, where)
        frames.append(_load_frame(folder, frame, camera, size, where))
        cameras.append(camera)
        size = frames[0][0].shape[:2]  # without w/h in the file, the first image sets the size
    rgb, mask, normal, has_normal, names = zip(*frames)
    nan = float("nan")
    return ViewSet(np.stack(rgb).astype(np.float32), np.stack(mask), np.stack(normal),
                   np.array(has_normal, dtype=bool), np.stack([c.c2w for c in cameras]),
                   np.array([nan if c.fov_x is None else c.fov_x for c in cameras]), list(names),
                   np.array([nan if c.ortho_scale is None else c.ortho_scale for c in cameras]))


def camera_warnings(views: ViewSet) -> list:
    """Warnings (strings) about cameras that cannot show the whole object: duplicated cameras
    (same position within POSITION_TOLERANCE of the spread, same direction within
    DUPLICATE_ANGLE_DEG), and fewer than MIN_POSITIONS distinct positions (the sides no camera
    sees, the back of a single view, are a guess)."""
    positions = views.c2w[:, :3, 3]
    forward = -views.c2w[:, :3, 2]
    spread = max(float(np.abs(positions).max()),
                 float(np.linalg.norm(positions[:, None] - positions[None], axis=-1).max()), 1e-12)
    near = np.linalg.norm(positions[:, None] - positions[None], axis=-1) <= POSITION_TOLERANCE * spread
    aligned = forward @ forward.T >= math.cos(math.radians(DUPLICATE_ANGLE_DEG))
    warnings = []
    pairs = list(zip(*np.nonzero(np.triu(near & aligned, 1))))
    if pairs:
        shown = ", ".join(f"{i} = {j}" for i, j in pairs[:3])
        warnings.append(f"{len(pairs)} pair(s) of frames have the same camera (frames {shown}"
                        f"{', ...' if len(pairs) > 3 else ''}): a copy of a view adds nothing")
    distinct = len({int(np.argmax(row)) for row in near})  # first position each one is near
    if views.n == 1:
        warnings.append("one view only: the back of the object, which no camera sees, is a guess")
    elif distinct < MIN_POSITIONS:
        warnings.append(f"only {distinct} distinct camera position(s) among {views.n} frames: the "
                        "sides no camera sees (for one position, the back) are a guess; use "
                        f"{MIN_POSITIONS} or more cameras around the object")
    return warnings


# --- writing a view set -------------------------------------------------------------------------


def _rgba8(rgb: np.ndarray, mask: np.ndarray) -> Image.Image:
    """(h, w, 3) float [0, 1] and (h, w) bool -> 8-bit RGBA image, alpha = mask."""
    rgba = np.concatenate([np.clip(rgb, 0.0, 1.0), mask[..., None]], axis=2)
    return Image.fromarray(np.round(rgba * 255.0).astype(np.uint8), "RGBA")


def _camera_entries(views: ViewSet, k: int) -> dict:
    """The camera keys of frame k for transforms.json: camera_model and its intrinsic."""
    if np.isnan(views.ortho_scale[k]):
        return {"camera_model": PERSPECTIVE, "camera_angle_x": float(views.fov_x[k])}
    return {"camera_model": ORTHOGRAPHIC, "ortho_scale": float(views.ortho_scale[k])}


def write_view_set(views: ViewSet, folder, normal_space="world"):
    """Write `views` as a view-set folder: rgb_XX.png (8-bit RGBA, alpha = mask), normal_XX.png
    (normals n*0.5+0.5, alpha = mask; world space, or each frame's camera space with
    normal_space="camera") for the frames that have one, transforms.json. The camera keys go at
    the top of the file when all frames share them, else into each frame. Written through
    atomic.replaced_folder: the folder is replaced whole or not at all."""
    if normal_space not in NORMAL_SPACES:
        raise ValueError(f"normal_space must be world or camera, not {normal_space!r}")
    with atomic.replaced_folder(folder) as tmp:
        frames = []
        entries = [_camera_entries(views, i) for i in range(views.n)]
        shared = entries[0] if all(e == entries[0] for e in entries) else {}
        for i in range(views.n):
            frame = {"file_path": f"rgb_{i:02d}.png", "transform_matrix": views.c2w[i].tolist()}
            if not shared:
                frame.update(entries[i])
            _rgba8(views.rgb[i], views.mask[i]).save(tmp / frame["file_path"])
            if views.has_normal[i]:
                frame["normal_path"] = f"normal_{i:02d}.png"
                # Rows times R = R^T n: world to camera.
                n = views.normal[i] @ views.c2w[i, :3, :3] if normal_space == "camera" \
                    else views.normal[i]
                _rgba8(n * 0.5 + 0.5, views.mask[i]).save(tmp / frame["normal_path"])
            frames.append(frame)
        meta = {**shared, "w": views.w, "h": views.h, "normal_space": normal_space,
                "normal_encoding": "n*0.5+0.5", "frames": frames}
        (tmp / "transforms.json").write_text(json.dumps(meta, indent=1), encoding="utf-8")
