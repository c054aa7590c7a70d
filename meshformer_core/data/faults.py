"""The faults of views that come from a 2D generator (DESIGN.md's fault model), seeded: the one
simulator behind benchmarks/faults.py, the benchmark's faulty runs and the tests of the fit
engine's robustness to them.

Per view, in this order (each fault as DESIGN.md measures it):
- generator blur: Gaussian, sigma `colour_blur_px` on the colour and `normal_blur_px` on the
  normals, within the mask (the background does not bleed in);
- smooth normal error: every normal turned in its tangent plane about a smooth random axis field
  by a smooth angle field (Gaussian-filtered noise of `noise_scale_px` correlation at 320 px),
  scaled so that the mean angle over the mask is `normal_error_deg`;
- colour gain: the colour times one factor 1 + N(0, gain_sigma) per view;
- registration: the whole image (colour, normals, mask) shifted `drift_px` pixels in a random
  direction and rolled by +/- `roll_deg` about the image centre (the camera stays where it was);
- matting: the mask `mask_px` pixels fat (dilated; the new rim takes the nearest object pixel's
  normal and colour) or thin (eroded), chosen at random per view.

Image frame: x right, y down (pixels); a positive roll turns the content from +x towards +y.
"""

from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

from meshformer_core.formats.viewset import ViewSet


@dataclass(frozen=True)
class Faults:
    """The fault model's parameters (DESIGN.md, "Views that come from a 2D generator")."""

    normal_error_deg: float = 11.0
    """mean angle of the smooth normal error over the mask, degrees."""
    noise_scale_px: float = 24.0
    """correlation length of that error's fields, pixels of a 320 px view (scaled with the size)."""
    colour_blur_px: float = 0.7
    """Gaussian sigma of the generator's colour blur, pixels."""
    normal_blur_px: float = 1.2
    """Gaussian sigma of its normal blur, pixels."""
    drift_px: float = 1.5
    """image shift per view, pixels, in a random direction."""
    roll_deg: float = 0.5
    """image roll per view about its centre, degrees, of random sign."""
    mask_px: int = 1
    """pixels by which each view's mask is dilated or eroded (at random)."""
    gain_sigma: float = 0.04
    """standard deviation of the per-view colour gain."""
    first_exact: bool = False
    """view 0 keeps its place and gain (the frame the others are measured against; its blur,
    normal error and matting stay). Off for the benchmark: a generator has no exact view."""
    seed: int = 0
    """seed of every random draw: the same seed gives the same faults."""


@dataclass
class Injected:
    """What was drawn per view: gain (n,), shift (n, 2) pixels (x right, y down: where the
    content moved to), roll (n,) degrees (image frame), fat (n,) bool (mask dilated; else eroded,
    or left as it was with mask_px 0)."""

    gain: np.ndarray
    shift: np.ndarray
    roll: np.ndarray
    fat: np.ndarray

    def rows(self, names) -> list:
        """One dict per view (name, gain, shift_px, roll_deg, mask) for printing."""
        return [{"view": name, "gain": round(float(g), 4),
                 "shift_px": [round(float(x), 3) for x in s], "roll_deg": round(float(r), 3),
                 "mask": "fat" if f else "thin"}
                for name, g, s, r, f in zip(names, self.gain, self.shift, self.roll, self.fat)]


def describe(faults: Faults) -> str:
    """One line with the fault model's parameters."""
    return "faults: " + ", ".join(f"{k} {v}" for k, v in asdict(faults).items())


def _masked_blur(image: np.ndarray, mask: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of image (h, w, c) over the mask (h, w) only (normalised convolution)."""
    weight = ndimage.gaussian_filter(mask.astype(np.float64), sigma)
    blurred = np.stack([ndimage.gaussian_filter(image[..., c] * mask, sigma)
                        for c in range(image.shape[2])], axis=2)
    return np.where(mask[..., None], blurred / np.maximum(weight, 1e-6)[..., None], image)


def _smooth_field(rng, shape, scale: float, channels: int) -> np.ndarray:
    """(h, w, channels) smooth noise of unit standard deviation per channel."""
    field = np.stack([ndimage.gaussian_filter(rng.normal(size=shape), scale, mode="wrap")
                      for _ in range(channels)], axis=2)
    return field / np.maximum(field.std(axis=(0, 1)), 1e-12)


def _turn_normals(normal, mask, rng, faults: Faults, scale: float) -> np.ndarray:
    """Unit normals (h, w, 3) turned by a smooth field of mean angle faults.normal_error_deg."""
    axis = _smooth_field(rng, mask.shape, scale, 3)
    axis -= np.sum(axis * normal, axis=2, keepdims=True) * normal  # within the tangent plane
    axis /= np.maximum(np.linalg.norm(axis, axis=2, keepdims=True), 1e-12)
    angle = np.abs(_smooth_field(rng, mask.shape, scale, 1)[..., 0]) + 0.5
    if mask.any():
        angle *= np.radians(faults.normal_error_deg) / angle[mask].mean()
    cos, sin = np.cos(angle)[..., None], np.sin(angle)[..., None]
    # Rodrigues with the axis perpendicular to n: n cos + (axis x n) sin.
    turned = normal * cos + np.cross(axis, normal) * sin
    return np.where(mask[..., None], turned, normal)


def _warp(image: np.ndarray, shift, roll_rad: float, order: int) -> np.ndarray:
    """image (h, w, c) rolled by roll_rad (image frame) about its centre, then shifted by shift
    (2,) (x, y) pixels: output pixel p takes the input at R^-1 (p - centre - shift) + centre."""
    h, w = image.shape[:2]
    # In (row, col) coordinates a turn from +x towards +y is one by -roll_rad.
    c, s = np.cos(-roll_rad), np.sin(-roll_rad)
    rotation = np.array([[c, -s], [s, c]])
    centre = np.array([(h - 1) / 2.0, (w - 1) / 2.0])
    offset = centre - rotation.T @ (centre + np.array([shift[1], shift[0]]))
    return np.stack([ndimage.affine_transform(image[..., k], rotation.T, offset=offset,
                                              order=order, mode="nearest")
                     for k in range(image.shape[2])], axis=2)


def _matted(mask: np.ndarray, pixels: int, fat: bool) -> np.ndarray:
    """The mask (h, w) bool dilated (fat) or eroded by `pixels` (0: as it is; scipy would
    repeat a dilation of 0 iterations until nothing changes)."""
    if pixels == 0:
        return mask
    grow = ndimage.binary_dilation if fat else ndimage.binary_erosion
    return grow(mask, iterations=pixels)


def apply_faults(views: ViewSet, faults: Faults = Faults()):
    """The view set (ViewSet, same cameras) with the faults applied, and what was drawn
    (Injected)."""
    rng = np.random.default_rng(faults.seed)
    scale = faults.noise_scale_px * views.h / 320.0
    rgb, normal, mask = views.rgb.copy(), views.normal.copy(), views.mask.copy()
    gains, shifts, rolls, fats = [], [], [], []
    for i in range(views.n):
        m = views.mask[i]
        colour = _masked_blur(views.rgb[i].astype(np.float64), m, faults.colour_blur_px)
        n = views.normal[i].astype(np.float64)
        if views.has_normal[i]:
            n = _masked_blur(n, m, faults.normal_blur_px)
            n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
            n = _turn_normals(n, m, rng, faults, scale)
        gain = 1.0 + rng.normal(0.0, faults.gain_sigma)
        direction = rng.uniform(0.0, 2.0 * np.pi)
        shift = faults.drift_px * np.array([np.cos(direction), np.sin(direction)])
        roll = -np.radians(faults.roll_deg) * rng.choice([-1.0, 1.0])
        fat = bool(rng.integers(2))
        exact = faults.first_exact and i == 0
        if exact:
            gain, shift, roll = 1.0, np.zeros(2), 0.0
        colour = np.where(m[..., None], np.clip(colour * gain, 0.0, 1.0), colour)
        stack = np.concatenate([colour, n, m[..., None].astype(np.float64)], axis=2)
        stack = _warp(stack, shift, roll, order=1)  # no shift, no roll: the identity
        colour, n, m = stack[..., :3], stack[..., 3:6], stack[..., 6] >= 0.5
        fat = fat and faults.mask_px > 0
        grown = _matted(m, faults.mask_px, fat)
        if fat and m.any():  # the new rim takes the nearest object pixel's values
            nearest = ndimage.distance_transform_edt(~m, return_distances=False,
                                                     return_indices=True)
            rim = grown & ~m
            colour[rim] = colour[nearest[0][rim], nearest[1][rim]]
            n[rim] = n[nearest[0][rim], nearest[1][rim]]
        n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
        rgb[i], normal[i], mask[i] = colour, np.where(grown[..., None], n, 0.0), grown
        gains.append(gain)
        shifts.append(shift)
        rolls.append(np.degrees(roll))
        fats.append(fat)
    faulty = ViewSet(rgb.astype(np.float32), mask, normal.astype(np.float32), views.has_normal,
                     views.c2w, views.fov_x, views.names, views.ortho_scale)
    return faulty, Injected(np.array(gains), np.array(shifts), np.array(rolls), np.array(fats))
