"""Registration of each view against the others: the small image offset and roll of a
generator's views (DESIGN.md: a pixel or two of drift, a fraction of a degree of roll), found from
the silhouettes and applied to the cameras before fitting.

The other views' visual hull must hold every ray through view k's mask: a mask pixel whose ray
misses it is misplaced (or the mask is fat). `hull_image_distance` measures, for the pixels near
view k's outline, how far each ray passes outside the hull of the others (the least, along the
ray, of the largest silhouette distance in the other views, in their pixels: about pixels of view
k too, since the views are framed alike). `register_view` then searches the offset and roll of
view k's outline that keeps it inside that hull best (a one-sided, squared hinge: the others'
hull may be looser than the object, never tighter), with a small pull towards no correction.
A uniform fat or thin mask moves the whole outline out or in, which no offset undoes, so it does
not bias the offset. `register_views` sweeps the views (each against the current others) and
turns the offsets and rolls into camera rotations (`corrected_camera`): for a pinhole camera a
rotation about its centre (an orthographic one: a slide in its image plane) moves the image
rigidly, so colours, masks and normals are never resampled.

A view's mask may also be fat or thin (a generator's matting: a pixel or so), which no offset
undoes. Views' masks are compared pair by pair (`matting_bias`): where the outlines of views k
and j meet on the object (their frontier points), view k's outline rays graze j's silhouette
cone by b_k - b_j pixels (b > 0: fat), so the pair's two largest misfits, k's rays against j's
cone and j's against k's, give b_k - b_j with what they share (the object's and the pixels' own
misfit) cancelled; the biases are their least-squares solution, with no bias on average (a
uniform fat or thin is invisible from the silhouettes alone). `correct_matting` then shifts
each view's outline by its bias (its silhouette distance moved, its mask pixels taken from the
moved outline, a grown rim taking the nearest object pixel's colour and normal).

Frames: image coordinates of geometry/cameras.py (x right, y down, pixels); an offset is where
the view's content sits relative to where its camera puts it; a roll turns the content about the
image centre, positive from +x towards +y.
"""

from dataclasses import dataclass, replace

import numpy as np
from scipy import ndimage

from meshformer_core.fit.coarse import silhouette_pixels
from meshformer_core.geometry.cameras import focal_length, pixel_rays
from meshformer_core.geometry.sampling import sample_bilinear


@dataclass(frozen=True)
class Registration:
    """The offset (n, 2) px and roll (n,) radians of each view's content against its camera, as
    estimated (apply with `corrected_camera`), and the views' residual misfit (n,) px (root mean
    squared hinge over the outline) with the correction and as given (misfit_as_given)."""

    offset: np.ndarray
    roll: np.ndarray
    misfit: np.ndarray
    misfit_as_given: np.ndarray


def _outline_pixels(mask: np.ndarray, count: int) -> np.ndarray:
    """(k, 2) image coordinates of the mask's inner boundary pixels' centres, at most `count`
    of them, evenly picked along the boundary."""
    inner = mask & ~ndimage.binary_erosion(mask, ndimage.generate_binary_structure(2, 1),
                                           border_value=1)
    rows, cols = np.nonzero(inner)
    outline = np.column_stack([cols + 0.5, rows + 0.5])
    if len(outline) > count:
        outline = outline[np.linspace(0, len(outline) - 1, count).astype(np.int64)]
    return outline


def hull_image_distance(views, k: int, distances, pixels_xy, depth_range, config,
                        others=None) -> np.ndarray:
    """(p,) how far the rays of view k through pixels_xy (p, 2) pass outside the visual hull of
    the other views `others` (default all but k), in pixels (<= 0: the ray meets it).

    distances (n, h, w) from coarse.silhouette_distance; depth_range (near, far) metres along the
    rays (the object's extent). config.register_samples points per ray of the coarse search,
    then config.register_refinements finer searches around each ray's best point.
    """
    others = [j for j in range(views.n) if j != k] if others is None else others
    origins, dirs = pixel_rays(views.camera(k))
    # Rays through arbitrary sub-pixel positions: interpolate the pixel-centre rays.
    origin = sample_bilinear(origins, pixels_xy)
    ray = sample_bilinear(dirs, pixels_xy)
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)

    def outside(t):  # t (p, s) distances along the rays -> (p, s) largest silhouette distance
        points = origin[:, None, :] + ray[:, None, :] * t[..., None]
        flat = points.reshape(-1, 3)
        worst = np.full(len(flat), -np.inf)
        for j in others:
            pixels, depth = silhouette_pixels(distances[j], views.camera(j), flat)
            worst = np.maximum(worst, np.where(depth > 0, pixels, np.inf))
        return worst.reshape(t.shape)

    near, far = depth_range
    samples, refine = config.register_samples, config.register_refine_samples
    t = np.broadcast_to(np.linspace(near, far, samples), (len(ray), samples))
    step = (far - near) / (samples - 1)
    least = np.full(len(ray), np.inf)
    for _ in range(config.register_refinements + 1):
        values = outside(t)
        least = np.minimum(least, values.min(axis=1))
        best = t[np.arange(len(ray)), np.argmin(values, axis=1)]
        t = best[:, None] + np.linspace(-step, step, refine)[None, :]
        step *= 2.0 / (refine - 1)
    return least


def _depth_range(views, k: int, grid):
    """(near, far) metres along view k's rays that hold the coarse grid's cube."""
    side = grid.voxel_size * grid.resolution
    distance = np.linalg.norm(views.c2w[k][:3, 3] - (grid.origin + side / 2.0))
    half = side * np.sqrt(3) / 2.0
    return max(distance - half, 1e-3), distance + half


def register_view(views, k: int, distances, grid, config):
    """(offset (2,) px, roll radians, misfit px, misfit px as given) of view k's content
    against the other views' hull (distances (n, h, w) from coarse.silhouette_distance, grid the coarse.Grid around the
    object): the grid search of the module docstring over offsets up to config.register_pixels
    (step config.register_step) and rolls up to config.register_roll_deg (step
    config.register_roll_step_deg)."""
    outline = _outline_pixels(views.mask[k], config.register_outline)
    # The content moved by (offset, roll) from where the camera puts it: the camera's own
    # outline is the content's taken back, so the others' hull is sampled there.
    centre = np.array([views.w / 2.0, views.h / 2.0])
    radius = np.linalg.norm(outline - centre, axis=1).max()
    reach = np.hypot(config.register_pixels, config.register_pixels) + 1.0 + \
        np.radians(config.register_roll_deg) * radius
    # The hull distance on a lattice of `stride` pixels: node (i, j) at image point
    # stride * (j + 0.5, i + 0.5), so that image point xy samples it at xy / stride.
    stride = config.register_stride
    coarse = distances[k][stride // 2::stride, stride // 2::stride]
    rows, cols = np.nonzero(np.abs(coarse) <= reach + stride)
    field = np.zeros(coarse.shape)
    field[rows, cols] = hull_image_distance(
        views, k, distances, stride * np.column_stack([cols + 0.5, rows + 0.5]),
        _depth_range(views, k, grid), config)
    shifts = np.arange(-config.register_pixels, config.register_pixels + 1e-9,
                       config.register_step)
    rolls = np.radians(np.arange(-config.register_roll_deg, config.register_roll_deg + 1e-9,
                                 config.register_roll_step_deg))
    best, as_given = (np.inf, np.zeros(2), 0.0, 0.0), 0.0
    for roll in rolls:
        # Undo the roll, then every offset: (content point - offset) rolled back.
        back = _rotated(outline - centre, -roll) + centre
        for dy in shifts:
            tried = np.column_stack([shifts, np.full(len(shifts), dy)])
            xy = (back[None, :, :] - _rotated(tried, -roll)[:, None, :]).reshape(-1, 2)
            hinge = np.maximum(sample_bilinear(field, xy / stride) +
                               config.register_margin, 0.0)
            cost = np.mean(hinge.reshape(len(tried), -1) ** 2, axis=1)
            total = cost + config.register_pull * (np.sum(tried ** 2, axis=1) +
                                                   (roll * max(views.w, views.h) / 2) ** 2)
            i = int(np.argmin(total))
            if total[i] < best[0]:
                best = (total[i], tried[i], roll, float(np.sqrt(cost[i])))
            still = np.flatnonzero(np.all(np.abs(tried) < 1e-9, axis=1))
            if abs(roll) < 1e-12 and len(still):
                as_given = float(np.sqrt(cost[still[0]]))
    # The outline fits the others' hull only so well (their masks are a pixel off too): a
    # correction that buys less than config.register_min_gain pixels of misfit is noise.
    if as_given - best[3] < config.register_min_gain:
        return np.zeros(2), 0.0, as_given, as_given
    return best[1], best[2], best[3], as_given


def _rotated(vectors, angle):
    """(p, 2) vectors rotated by angle radians (+x towards +y)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.column_stack([c * vectors[:, 0] - s * vectors[:, 1],
                            s * vectors[:, 0] + c * vectors[:, 1]])


def corrected_camera(camera, offset, roll) -> np.ndarray:
    """(4, 4) c2w of `camera` (a cameras.Camera) moved so that it projects the world rolled by
    `roll` radians about the image centre and moved by offset (2,) px, where the view's content
    sits: a PERSPECTIVE camera turns about its centre, an ORTHOGRAPHIC one slides in its image
    plane (both move the image rigidly)."""
    rz = np.array([[np.cos(roll), -np.sin(roll), 0], [np.sin(roll), np.cos(roll), 0],
                   [0, 0, 1]])
    out = np.array(camera.c2w, dtype=np.float64)
    if camera.orthographic:
        pixel = camera.ortho_scale / camera.w
        out[:3, 3] += out[:3, :3] @ np.array([-offset[0] * pixel, offset[1] * pixel, 0.0])
        out[:3, :3] = out[:3, :3] @ rz
        return out
    f = focal_length(camera.fov_x, camera.w)
    a, b = np.arctan(offset[0] / f), np.arctan(offset[1] / f)
    ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    rx = np.array([[1, 0, 0], [0, np.cos(b), -np.sin(b)], [0, np.sin(b), np.cos(b)]])
    out[:3, :3] = out[:3, :3] @ rz @ rx @ ry
    return out


def register_views(views, distances, grid, config):
    """(registered ViewSet, Registration): config.register_sweeps sweeps of `register_view`
    over the views, each against the others' current cameras; distances (n, h, w) from
    coarse.silhouette_distance (unchanged: the masks are not moved), grid the coarse
    coarse.Grid around the object (it bounds the rays' search). With fewer than three views the others' hull constrains nothing and
    the views come back as they are."""
    n = views.n
    offset, roll, misfit, before = np.zeros((n, 2)), np.zeros(n), np.zeros(n), np.zeros(n)
    if n < 3 or config.register_sweeps == 0:
        return views, Registration(offset, roll, misfit, before)
    original = views.c2w.copy()
    current = replace(views, c2w=original.copy())
    for _ in range(config.register_sweeps):
        for k in range(n):
            # Estimate against the original camera of k: offsets are totals, not increments.
            current.c2w[k] = original[k]
            offset[k], roll[k], misfit[k], before[k] = register_view(current, k, distances, grid,
                                                                     config)
            current.c2w[k] = corrected_camera(replace(views, c2w=original).camera(k), offset[k],
                                              roll[k])
    return current, Registration(offset, roll, misfit, before)


def matting_bias(views, distances, grid, config):
    """(bias (n,) float64, residual) pixels by which each view's mask is fat (+) or thin (-)
    against the others (module docstring; mean 0), and the root mean square of the pairs'
    differences that the biases leave unexplained, pixels (large where the outlines do not meet
    as a smooth closed surface's do: a thin shell's rims). From the views' outlines (distances
    (n, h, w) from coarse.silhouette_distance, grid the coarse.Grid around the object;
    config.register_outline pixels per outline). Under three views nothing can tell: zeros, inf."""
    n = views.n
    if n < 3:
        return np.zeros(n), np.inf
    misfit = np.zeros((n, n))
    for k in range(n):
        outline = _outline_pixels(views.mask[k], config.register_outline)
        span = _depth_range(views, k, grid)
        for j in range(n):
            if j != k:
                misfit[k, j] = hull_image_distance(views, k, distances, outline, span, config,
                                                   others=[j]).max()
    first, second = np.triu_indices(n, 1)
    pairs = np.zeros((len(first) + 1, n))
    rows = np.arange(len(first))
    pairs[rows, first], pairs[rows, second], pairs[-1] = 1.0, -1.0, 1.0
    differences = np.append((misfit[first, second] - misfit[second, first]) / 2.0, 0.0)
    bias = np.linalg.lstsq(pairs, differences, rcond=None)[0]
    return bias, float(np.sqrt(np.mean((pairs @ bias - differences)[:-1] ** 2)))


def correct_matting(views, distances, bias):
    """The views and their silhouette distances (n, h, w) with each view's outline moved in by
    bias (n,) pixels (`matting_bias`; negative: out): distance + bias, the mask where that is
    negative, and the pixels a mask gains taking the colour and normal of the nearest pixel it
    had. Returns (ViewSet, distances)."""
    moved = distances + np.asarray(bias, dtype=np.float64)[:, None, None]
    mask = moved < 0.0
    rgb, normal = views.rgb.copy(), views.normal.copy()
    for k in range(views.n):
        grown = mask[k] & ~views.mask[k]
        if grown.any():
            nearest = ndimage.distance_transform_edt(~views.mask[k], return_distances=False,
                                                     return_indices=True)
            rows, cols = nearest[0][grown], nearest[1][grown]
            rgb[k][grown], normal[k][grown] = rgb[k][rows, cols], normal[k][rows, cols]
        normal[k][~mask[k]] = 0.0
    return replace(views, rgb=rgb, normal=normal, mask=mask), moved
