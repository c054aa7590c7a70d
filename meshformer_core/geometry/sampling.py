"""Image sampling and vector helpers every stage shares (enhance, fit, bake, render).

Image coordinates are those of geometry/cameras.py: xy (n, 2), x right, y down, in pixels, pixel
(row i, col j) centred at (j + 0.5, i + 0.5). Texture coordinates are glTF's: uv (..., 2), v up,
row 0 of a texture at v = 1, texel centres at half-integers.
"""

import numpy as np
from scipy import ndimage

def agreement(total: np.ndarray, weight: np.ndarray, half_deg: float) -> np.ndarray:
    """Confidence (k,) in [0, 1] of a weighted mean of unit vectors from its sum total (k, 3) and
    summed weights (k,): 1 / (1 + (spread / half_deg)^2), the spread sqrt(2 (1 - R)) (degrees)
    being the circular deviation of the mean resultant length R = |total| / weight (0 where
    unseen). One vector agrees with itself."""
    resultant = np.linalg.norm(total, axis=1) / np.maximum(weight, 1e-12)
    spread = np.degrees(np.sqrt(2.0 * np.clip(1.0 - resultant, 0.0, 1.0)))
    return np.where(weight > 0, 1.0 / (1.0 + (spread / half_deg) ** 2), 0.0)


def unit(v: np.ndarray) -> np.ndarray:
    """Normalise (..., 3) vectors; zero vectors stay zero (same dtype as v for floats)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-20)


def sample_bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear sampling of image (h, w) or (h, w, c) at image coordinates xy (n, 2), clamped to
    the border pixels -> (n,) or (n, c) float64."""
    return sample_bilinear_xy(image, xy[:, 0], xy[:, 1])


def sample_bilinear_xy(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """`sample_bilinear` at image coordinates given apart, x (n,) and y (n,): no (n, 2) array
    to build where the caller has them apart.

    One channel goes to scipy's map_coordinates (in C). Several share the four neighbours'
    weights and read each channel with flat 1-D takes: 2-3x faster than map_coordinates per
    channel (docs/decisions.md, "Fifteenth session")."""
    image = np.asarray(image, dtype=np.float64)
    if image.ndim == 2:
        return ndimage.map_coordinates(image, np.stack([y - 0.5, x - 0.5]), order=1,
                                       mode="nearest")
    h, w = image.shape[:2]
    u = np.clip(x - 0.5, 0.0, w - 1.0)
    v = np.clip(y - 0.5, 0.0, h - 1.0)
    u0, v0 = u.astype(np.int64), v.astype(np.int64)
    fu, fv = u - u0, v - v0
    top_left = v0 * w + u0
    # The right and lower neighbours; on the last column and row, the pixel itself.
    right = top_left + (u0 < w - 1)
    below = top_left + np.where(v0 < h - 1, w, 0)
    below_right = below + (right - top_left)
    planes = np.ascontiguousarray(image.reshape(h * w, -1).T)  # (c, h * w)
    out = np.empty((len(u), len(planes)))
    for c, plane in enumerate(planes):
        a, b = plane.take(top_left), plane.take(right)
        d, e = plane.take(below), plane.take(below_right)
        upper = a + fu * (b - a)
        out[:, c] = upper + fv * (d + fu * (e - d) - upper)
    return out


def sample_masked(image: np.ndarray, mask: np.ndarray, xy: np.ndarray):
    """Bilinear sampling of an image at sub-pixel positions, over masked pixels only.

    image (h, w, k), mask (h, w) bool, xy (n, 2) image coordinates. Returns values (n, k) float64
    (the mask-weighted bilinear mean, zeros where no masked pixel contributes) and coverage (n,)
    in [0, 1], the bilinear weight of masked pixels.
    """
    h, w = mask.shape
    u, v = xy[:, 0] - 0.5, xy[:, 1] - 0.5
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fu, fv = u - u0, v - v0
    values = np.zeros((len(xy), image.shape[-1]))
    coverage = np.zeros(len(xy))
    for du, dv, wt in ((0, 0, (1 - fu) * (1 - fv)), (1, 0, fu * (1 - fv)),
                       (0, 1, (1 - fu) * fv), (1, 1, fu * fv)):
        cu, cv = u0 + du, v0 + dv
        inside = (cu >= 0) & (cu < w) & (cv >= 0) & (cv < h)
        cu, cv = np.clip(cu, 0, w - 1), np.clip(cv, 0, h - 1)
        wt = np.where(inside & mask[cv, cu], wt, 0.0)
        values += wt[:, None] * image[cv, cu]
        coverage += wt
    return values / np.maximum(coverage, 1e-12)[:, None], coverage


def sample_texture(texture, uv) -> np.ndarray:
    """Bilinear lookup of texture (H, W, c) uint8 at uv (..., 2) -> (..., c) float32 [0, 1].

    Texture coordinates (module docstring); they wrap (glTF's default REPEAT).
    """
    tex = np.asarray(texture, dtype=np.float32) / 255.0
    tex = tex.reshape(tex.shape[0], tex.shape[1], -1)
    th, tw = tex.shape[:2]
    x = np.asarray(uv[..., 0], dtype=np.float64) * tw - 0.5
    y = (1.0 - np.asarray(uv[..., 1], dtype=np.float64)) * th - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    c0, r0 = x0.astype(np.int64) % tw, y0.astype(np.int64) % th
    c1, r1 = (c0 + 1) % tw, (r0 + 1) % th
    top = tex[r0, c0] * (1 - fx) + tex[r0, c1] * fx
    bottom = tex[r1, c0] * (1 - fx) + tex[r1, c1] * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)
