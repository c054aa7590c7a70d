"""A minimal seeded injector of a 2D generator's faults (DESIGN.md, "Views that come from a 2D
generator") into a ViewSet, for the tests and the measurements in docs/decisions.md ("Sixth
session: generator faults"). The benchmark's own simulator is benchmarks/faults.py (issue 11);
this one stays small: every fault is a documented parameter, and what was injected is returned
so that a test can check that the engine's estimates recover it.
"""

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from meshformer_core.formats.viewset import ViewSet


@dataclass(frozen=True)
class Faults:
    """The fault model; pixels are pixels of the view, angles degrees."""

    colour_blur: float = 0.7       # Gaussian sigma of the generator's colour blur, px
    normal_blur: float = 1.2       # ... of its normal blur, px
    normal_error: float = 11.0     # mean angle of the smooth normal error, deg
    normal_scale: float = 0.15     # correlation length of that error, share of the image side
    drift: float = 1.5             # image offset of each view, px (random direction)
    roll: float = 0.5              # image roll of each view about its centre, deg (random sign)
    mask_pixels: int = 1           # masks this many pixels fat or thin (random per view)
    gain: float = 0.04             # sd of the per-view, per-channel colour gain
    first_exact: bool = True       # view 0 keeps its pose and gain (the frame the rest agree on)


@dataclass
class Injected:
    """What was injected per view: offset (n, 2) px (x right, y down: where the content moved
    to), roll (n,) deg, mask_grow (n,) px (+ fat, - thin), gain (n, 3)."""

    offset: np.ndarray
    roll: np.ndarray
    mask_grow: np.ndarray
    gain: np.ndarray
    faults: Faults = field(default_factory=Faults)


def _warp(image, offset, roll_deg, order):
    """image (h, w[, c]) moved by offset (2,) px and rolled by roll_deg about its centre: the
    output pixel p takes the input at R^-1 (p - c - offset) + c."""
    h, w = image.shape[:2]
    a = np.radians(roll_deg)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])  # (x, y) frame
    inv = rot.T
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    # ndimage works in (row, col): swap the axes of the 2x2 map and the offsets.
    matrix = inv[::-1, ::-1]
    shift = centre[::-1] - matrix @ (centre[::-1] + np.asarray(offset)[::-1])
    if image.ndim == 2:
        return ndimage.affine_transform(image, matrix, shift, order=order, mode="nearest")
    return np.stack([ndimage.affine_transform(image[..., c], matrix, shift, order=order,
                                              mode="nearest") for c in range(image.shape[2])],
                    axis=-1)


def _smooth_rotations(rng, h, w, faults: Faults):
    """(h, w, 3) axis-angle vectors (radians), smooth over faults.normal_scale of the image,
    scaled so that their mean length is faults.normal_error degrees."""
    sigma = faults.normal_scale * max(h, w)
    field_ = np.stack([ndimage.gaussian_filter(rng.standard_normal((h, w)), sigma)
                       for _ in range(3)], axis=-1)
    length = np.linalg.norm(field_, axis=-1).mean()
    return field_ * np.radians(faults.normal_error) / max(length, 1e-12)


def _rotate(normals, rotvec):
    """Rodrigues: normals (..., 3) rotated by axis-angle rotvec (..., 3)."""
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    axis = rotvec / np.maximum(angle, 1e-12)
    cos, sin = np.cos(angle), np.sin(angle)
    return normals * cos + np.cross(axis, normals) * sin + \
        axis * np.sum(axis * normals, axis=-1, keepdims=True) * (1 - cos)


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def inject(views: ViewSet, seed: int = 0, faults: Faults = Faults()):
    """(faulty ViewSet, Injected) from a clean ViewSet; the same seed gives the same faults."""
    rng = np.random.default_rng(seed)
    n, h, w = views.n, views.h, views.w
    angle = rng.uniform(0, 2 * np.pi, n)
    offset = faults.drift * np.column_stack([np.cos(angle), np.sin(angle)])
    roll = faults.roll * rng.choice([-1.0, 1.0], n)
    grow = faults.mask_pixels * rng.choice([-1, 1], n)
    gain = 1.0 + faults.gain * rng.standard_normal((n, 3))
    if faults.first_exact:
        offset[0], roll[0], gain[0] = 0.0, 0.0, 1.0
    rgb, mask, normal = [], [], []
    for k in range(n):
        m = views.mask[k]
        # Fill the background with the nearest object pixel before blurring and warping, so
        # that the object's values (not the background's) move with it.
        nearest = ndimage.distance_transform_edt(~m, return_distances=False, return_indices=True)
        colour = ndimage.gaussian_filter(views.rgb[k][nearest[0], nearest[1]],
                                         (faults.colour_blur, faults.colour_blur, 0))
        nrm = views.normal[k][nearest[0], nearest[1]]
        nrm = _unit(ndimage.gaussian_filter(nrm, (faults.normal_blur, faults.normal_blur, 0)))
        nrm = _unit(_rotate(nrm, _smooth_rotations(rng, h, w, faults)))
        colour = np.clip(colour * gain[k], 0.0, 1.0)
        moved = _warp(m.astype(np.float64), offset[k], roll[k], 1) > 0.5
        if grow[k]:
            structure = ndimage.generate_binary_structure(2, 1)
            moved = ndimage.binary_dilation(moved, structure, abs(grow[k])) if grow[k] > 0 else \
                ndimage.binary_erosion(moved, structure, abs(grow[k]))
        rgb.append(np.where(moved[..., None], _warp(colour, offset[k], roll[k], 1), 1.0))
        warped = _unit(_warp(nrm, offset[k], roll[k], 1))
        normal.append(np.where(moved[..., None] & views.has_normal[k], warped, 0.0))
        mask.append(moved)
    faulty = ViewSet(np.stack(rgb).astype(np.float32), np.stack(mask),
                     np.stack(normal).astype(np.float32), views.has_normal.copy(),
                     views.c2w.copy(), views.fov_x.copy(), list(views.names),
                     views.ortho_scale.copy())
    return faulty, Injected(offset, roll, grow, gain, faults)
