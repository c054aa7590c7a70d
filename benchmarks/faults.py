"""A seeded simulator of the faults of views that come from a 2D generator (DESIGN.md's fault
model), applied to a view-set folder; writes a new view-set folder and prints its parameters.

    .venv/bin/python benchmarks/faults.py VIEWS OUT [--seed 0]

Per view, in this order (each fault as DESIGN.md measures it):
- generator blur: Gaussian, sigma COLOUR_BLUR_PX on the colour, NORMAL_BLUR_PX on the normals
  (within the mask, so the background does not bleed in);
- smooth normal error: every normal turned about a smooth random axis field by a smooth angle
  field (Gaussian-filtered noise of NOISE_SCALE_PX correlation) scaled so that the mean angle over
  the mask is NORMAL_ERROR_DEG;
- colour gain: the colour times one factor 1 + N(0, GAIN_SIGMA) per view;
- registration: the whole image (colour, normals, mask) shifted DRIFT_PX pixels in a random
  direction and rolled by +/- ROLL_DEG about the image centre (the camera in transforms.json
  stays where it was);
- matting: the mask one pixel fat (dilated; the new rim takes the nearest normals and colours) or
  thin (eroded), chosen at random per view.
"""

import argparse
import os
import sys
from dataclasses import asdict, dataclass

import numpy as np
from scipy import ndimage

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from meshformer_core.formats import viewset as views_io  # noqa: E402
from meshformer_core.formats.viewset import ViewSet  # noqa: E402


@dataclass
class Faults:
    """The fault model's parameters (DESIGN.md, "Views that come from a 2D generator")."""

    normal_error_deg: float = 11.0   # mean angle of the smooth normal error over the mask
    noise_scale_px: float = 24.0     # correlation length of that error's fields, pixels at 320
    colour_blur_px: float = 0.7      # Gaussian sigma, pixels
    normal_blur_px: float = 1.2      # Gaussian sigma, pixels
    drift_px: float = 1.5            # image shift per view, pixels, random direction
    roll_deg: float = 0.5            # image roll per view, degrees, random sign
    mask_px: int = 1                 # mask dilated or eroded by this many pixels per view
    gain_sigma: float = 0.04         # standard deviation of the per-view colour gain
    seed: int = 0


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
    """Normals (h, w, 3) turned by a smooth field of mean angle faults.normal_error_deg."""
    axis = _smooth_field(rng, mask.shape, scale, 3)
    axis -= np.sum(axis * normal, axis=2, keepdims=True) * normal  # turn within the tangent plane
    axis /= np.maximum(np.linalg.norm(axis, axis=2, keepdims=True), 1e-12)
    angle = np.abs(_smooth_field(rng, mask.shape, scale, 1)[..., 0]) + 0.5
    if mask.any():
        angle *= np.radians(faults.normal_error_deg) / angle[mask].mean()
    cos, sin = np.cos(angle)[..., None], np.sin(angle)[..., None]
    # Rodrigues with the axis perpendicular to n: n cos + (axis x n) sin.
    turned = normal * cos + np.cross(axis, normal) * sin
    return np.where(mask[..., None], turned, normal)


def _warp(image: np.ndarray, shift, roll_rad: float, order: int) -> np.ndarray:
    """image (h, w, c) rolled by roll_rad about its centre and shifted by shift (dx, dy) pixels."""
    h, w = image.shape[:2]
    c, s = np.cos(roll_rad), np.sin(roll_rad)
    rotation = np.array([[c, -s], [s, c]])  # in (row, col)
    centre = np.array([(h - 1) / 2.0, (w - 1) / 2.0])
    # output p = R (q - centre) + centre + shift  ->  q = R^T (p - centre - shift) + centre
    offset = centre - rotation.T @ (centre + np.array([shift[1], shift[0]]))
    return np.stack([ndimage.affine_transform(image[..., k], rotation.T, offset=offset,
                                              order=order, mode="nearest")
                     for k in range(image.shape[2])], axis=2)


def apply_faults(views: ViewSet, faults: Faults):
    """The view set with the faults applied, and a list with each view's drawn values."""
    rng = np.random.default_rng(faults.seed)
    scale = faults.noise_scale_px * views.h / 320.0
    rgb, normal, mask = views.rgb.copy(), views.normal.copy(), views.mask.copy()
    drawn = []
    for i in range(views.n):
        m = views.mask[i]
        colour = _masked_blur(views.rgb[i].astype(np.float64), m, faults.colour_blur_px)
        n = views.normal[i].astype(np.float64)
        if views.has_normal[i]:
            n = _masked_blur(n, m, faults.normal_blur_px)
            n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
            n = _turn_normals(n, m, rng, faults, scale)
        gain = 1.0 + rng.normal(0.0, faults.gain_sigma)
        colour = np.where(m[..., None], np.clip(colour * gain, 0.0, 1.0), colour)
        direction = rng.uniform(0.0, 2.0 * np.pi)
        shift = faults.drift_px * np.array([np.cos(direction), np.sin(direction)])
        roll = np.radians(faults.roll_deg) * rng.choice([-1.0, 1.0])
        stack = np.concatenate([colour, n, m[..., None].astype(np.float64)], axis=2)
        warped = _warp(stack, shift, roll, order=1)
        colour, n, m = warped[..., :3], warped[..., 3:6], warped[..., 6] >= 0.5
        fat = bool(rng.integers(2))
        grown = ndimage.binary_dilation(m, iterations=faults.mask_px) if fat else \
            ndimage.binary_erosion(m, iterations=faults.mask_px)
        if fat and m.any():  # the new rim takes the nearest object pixel's colour and normal
            nearest = ndimage.distance_transform_edt(~m, return_distances=False,
                                                     return_indices=True)
            rim = grown & ~m
            colour[rim] = colour[nearest[0][rim], nearest[1][rim]]
            n[rim] = n[nearest[0][rim], nearest[1][rim]]
        n /= np.maximum(np.linalg.norm(n, axis=2, keepdims=True), 1e-12)
        rgb[i], normal[i], mask[i] = colour, np.where(grown[..., None], n, 0.0), grown
        drawn.append({"view": views.names[i], "gain": round(float(gain), 4),
                      "shift_px": [round(float(x), 3) for x in shift],
                      "roll_deg": round(float(np.degrees(roll)), 3),
                      "mask": "fat" if fat else "thin"})
    return ViewSet(rgb.astype(np.float32), mask, normal.astype(np.float32), views.has_normal,
                   views.c2w, views.fov_x, views.names, views.ortho_scale), drawn


def describe(faults: Faults) -> str:
    """One line with the fault model's parameters."""
    return ("faults: " + ", ".join(f"{k} {v}" for k, v in asdict(faults).items()))


def fault_view_set(views_dir: str, out_dir: str, faults: Faults) -> list:
    """Read a view-set folder, apply the faults, write out_dir; returns the drawn values."""
    faulty, drawn = apply_faults(views_io.load_view_set(views_dir), faults)
    views_io.write_view_set(faulty, out_dir)
    return drawn


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("views")
    parser.add_argument("out")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    faults = Faults(seed=args.seed)
    print(describe(faults))
    for values in fault_view_set(args.views, args.out, faults):
        print(values)
    return 0


if __name__ == "__main__":
    sys.exit(main())
