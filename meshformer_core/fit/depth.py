"""Normals to depth: each view's normal map integrated into a depth map anchored to the current
surface, and moved along its rays to fit the other views' silhouettes.

The integration is a least-squares fit of log-depth (perspective) or depth (orthographic) whose
differences between neighbouring pixels are those of the plane of their mean normal (exact for
planes), anchored to the rendered depth, with neighbour pairs at grazing normals down-weighted and
pairs across depth jumps of the anchor cut (they straddle occluding contours). A map is then moved
along its rays (one offset, a 1-D search: a rescaling about a perspective camera, a shift along an
orthographic camera's axis) so that its points fall inside the other views' silhouette cones (the
hull anchor sits too near). In the first round each view is integrated with several anchor
weights, each map is also placed against the hull (`hull_touch_offset`), and the views'
candidates are chosen by agreement with each other (agreement.py).

Frames: depth is -Z camera (geometry/cameras.py); camera-space rays (cameras.camera_rays) have
origins o and directions r with r_z = -1, so the point at depth z on a pixel's ray is o + z r
(o = 0 under perspective).
"""

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.csgraph import connected_components
from scipy.sparse.linalg import splu

from meshformer_core.fit.agreement import choose_maps
from meshformer_core.fit.coarse import silhouette_sdf
from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.geometry.cameras import camera_rays, camera_to_world, pixels_to_metres
from meshformer_core.geometry.linalg import solve_spd
from meshformer_core.geometry.raster import rasterize
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError


def depth_unit(camera) -> float:
    """The depth scale (metres) of an orthographic camera's depth maps: the distance at which the
    standard perspective camera (layout.FOV_DEG) sees its ortho_scale across, so that
    FitConfig.depth_jump and the scale offsets, relative depths under perspective, mean the same
    there."""
    return camera.ortho_scale / (2.0 * np.tan(np.radians(layout.FOV_DEG) / 2.0))


def _to_unknown(depth, camera):
    """Depth -> the unknown that normal integration solves for: log-depth (perspective, where a
    plane's depths are related by ratios), depth itself (orthographic, by differences)."""
    return depth if camera.orthographic else np.log(depth)


def shift_depth(depth, offset, camera):
    """A depth map (any shape) moved along its rays by `offset` (a scale offset, broadcastable):
    scaled by exp(offset) about a perspective camera, shifted by offset * depth_unit along an
    orthographic camera's axis."""
    if camera.orthographic:
        return depth + offset * depth_unit(camera)
    return depth * np.exp(offset)


def shift_points(points_cam, offset, camera):
    """Camera-space points (..., 3) on their pixels' rays moved as `shift_depth` moves their
    depths: offset (...) broadcast against the points' leading shape."""
    offset = np.asarray(offset, dtype=np.float64)[..., None]
    if camera.orthographic:
        return points_cam + offset * depth_unit(camera) * np.array([0.0, 0.0, -1.0])
    return np.exp(offset) * points_cam


def sample_pixels(mask: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """(s, 2) int64 (row, col) of min(count, mask.sum()) pixels of mask (h, w) bool, drawn
    without replacement."""
    pixels = np.argwhere(mask)
    return pixels[rng.choice(len(pixels), min(len(pixels), count), replace=False)]


def moved_points(depth, pixels, offsets, camera):
    """World points (o, s, 3) of a depth map (h, w) at pixels (s, 2) (row, col), moved along
    their rays by each of offsets (o,) as `shift_depth` moves the map."""
    origins, rays = (r[pixels[:, 0], pixels[:, 1]] for r in camera_rays(camera))
    cam = origins + rays * depth[pixels[:, 0], pixels[:, 1], None]
    return camera_to_world(shift_points(cam[None], offsets[:, None], camera), camera.c2w)


def _pairs(mask: np.ndarray):
    """Neighbouring mask pixel pairs as flat pixel indices (a (q,), b (q,)): right and down."""
    h, w = mask.shape
    flat = np.arange(h * w).reshape(h, w)
    right = mask[:, :-1] & mask[:, 1:]
    down = mask[:-1] & mask[1:]
    a = np.concatenate([flat[:, :-1][right], flat[:-1][down]])
    b = np.concatenate([flat[:, 1:][right], flat[1:][down]])
    return a, b


def _crease_cosines(normals, mask, a, b, reach):
    """Per neighbour pair a (q,), b (q,) of `_pairs(mask)`: the least cosine between the normals
    (h*w, 3) of the pixels d before a and d after b along the pair, for d = 0 .. reach (pixels
    off the mask or the image skipped). A generator's blur spreads a crease over a few pixels,
    and aliasing leaves pairs along it whose own normals differ little: one such pair joins the
    faces."""
    h, w = mask.shape
    inside = mask.reshape(-1)
    step = b - a  # 1 (right) or w (down)
    least = np.minimum(np.einsum("ij,ij->i", normals[a], normals[b]), 1.0)
    for d in range(1, reach + 1):
        before, after = a - d * step, b + d * step
        in_image = np.where(step == 1, (a % w >= d) & (b % w < w - d),
                            (before >= 0) & (after < h * w))
        before, after = np.clip(before, 0, h * w - 1), np.clip(after, 0, h * w - 1)
        use = in_image & inside[before] & inside[after]
        cos = np.einsum("ij,ij->i", normals[before], normals[after])
        least = np.where(use, np.minimum(least, cos), least)
    return least


def _pair_equations(normals, origins, rays, anchor_x, a, b, camera, config: FitConfig):
    """Steps (q,) of the unknown (`_to_unknown`) from pixel a to pixel b and their weights (q,).

    normals, origins, rays (h*w, 3) camera space (cameras.camera_rays: the point at depth z is
    o + z r), anchor_x (h*w,) the anchor's unknown (nan = none). On a plane of normal n,
    n . (o + z r) is constant: under perspective (o = 0) log z_b - log z_a = log(n.r_a / n.r_b),
    under orthographic projection (r shared) z_b - z_a = n . (o_a - o_b) / (n . r); both taken
    with the pair's mean normal.
    """
    mean = normals[a] + normals[b]
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    ca, cb = np.einsum("ij,ij->i", mean, rays[a]), np.einsum("ij,ij->i", mean, rays[b])
    facing = (ca < -1e-6) & (cb < -1e-6)
    if camera.orthographic:
        step = np.einsum("ij,ij->i", mean, origins[a] - origins[b]) / np.where(facing, ca, -1.0)
        jump_limit = config.depth_jump * depth_unit(camera)
    else:
        step = np.log(np.abs(ca) + 1e-12) - np.log(np.abs(cb) + 1e-12)
        jump_limit = config.depth_jump
    step = np.where(facing, step, 0.0)
    unit = np.linalg.norm(rays, axis=1)
    cos = np.minimum(-np.einsum("ij,ij->i", normals[a], rays[a]) / unit[a],
                     -np.einsum("ij,ij->i", normals[b], rays[b]) / unit[b])
    weight = np.where(facing, np.clip(cos / config.grazing, 0.0, 1.0) ** 2, 0.0)
    # Where the anchor jumps much more than the normals say, the pair straddles an occluding
    # contour: cut it.
    jump = np.abs(anchor_x[b] - anchor_x[a] - step)
    weight = np.where(np.nan_to_num(jump, nan=0.0) > jump_limit, 0.0, weight)
    return step, weight


def _fill_anchor(anchor: np.ndarray, mask: np.ndarray, filled_confidence: float):
    """Anchor depth (h, w) on the mask, where the anchor misses taken from the nearest anchored
    pixel, and the per-pixel anchor confidence (h, w): 1 anchored, `filled_confidence` filled in."""
    valid = np.isfinite(anchor) & mask
    if not valid.any():
        raise InputError("no part of the surface estimate falls inside a mask",
                         "check that the cameras match the images")
    depth = np.where(valid, anchor, 1.0)
    nearest = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return depth[tuple(nearest)], np.where(valid, 1.0, filled_confidence)


def _solve_depth(diff, weight, step, mu, target, config: FitConfig = DEFAULT):
    """argmin_x sum weight (diff x - step)^2 + sum mu (x - target)^2.

    The normal equations are symmetric positive definite. With a firm anchor (median mu at
    least config.iterative_anchor: the later rounds) they are well conditioned, and
    Jacobi-preconditioned CG from the target converges in ~200 iterations, 3x faster than a
    factorisation. With a weak one CG would need thousands, so SuperLU factorises, ordering
    A^T + A without pivoting (20-30% faster than its defaults). Both give the same solution to
    1e-10 (docs/decisions.md, "Fifteenth session")."""
    lhs = (diff.T @ sp.diags(weight) @ diff + sp.diags(mu)).tocsc()
    rhs = diff.T @ (weight * step) + mu * target
    if np.median(mu) >= config.iterative_anchor:
        x, converged = solve_spd(lhs, rhs, target, rtol=1e-10, maxiter=config.iterative_max)
        if converged:
            return x
    factor = splu(lhs, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    return factor.solve(rhs)


def _integrate(normals_cam, mask, anchor, camera, anchor_weight, config: FitConfig,
               crease_cos=None):
    """`integrate_normals`, with neighbour pairs whose normals' cosine is under crease_cos also
    cut (None: none). Returns depth (h, w), confidence (h, w), and the neighbour pairs as indices
    a (q,), b (q,) into the mask's pixels (row-major order) with their weights (q,)."""
    h, w = mask.shape
    origins, rays = (r.reshape(-1, 3) for r in camera_rays(camera))
    normals = normals_cam.reshape(-1, 3).astype(np.float64)
    anchor_depth, anchor_conf = _fill_anchor(anchor, mask, config.filled_anchor_confidence)
    anchor_x = _to_unknown(anchor_depth.reshape(-1), camera)
    index = np.full(h * w, -1)
    pixels = np.flatnonzero(mask)
    index[pixels] = np.arange(len(pixels))
    a, b = _pairs(mask)
    step, weight = _pair_equations(normals, origins, rays,
                                   np.where(mask.reshape(-1), anchor_x, np.nan), a, b, camera,
                                   config)
    if crease_cos is not None:
        weight = np.where(_crease_cosines(normals, mask, a, b, config.piece_crease_reach) <
                          crease_cos,
                          0.0, weight)
    n = len(pixels)
    diff = sp.csr_matrix((np.concatenate([-np.ones(len(a)), np.ones(len(a))]),
                          (np.concatenate([np.arange(len(a))] * 2),
                           np.concatenate([index[a], index[b]]))), shape=(len(a), n))
    mu = anchor_weight * anchor_conf.reshape(-1)[pixels]
    x = _solve_depth(diff, weight, step, mu, anchor_x[pixels], config)
    depth = np.full(h * w, np.inf)
    depth[pixels] = x if camera.orthographic else np.exp(x)
    cos = np.clip(-np.einsum("ij,ij->i", normals, rays) / np.linalg.norm(rays, axis=1), 0, 1)
    return (depth.reshape(h, w), np.where(mask.reshape(-1), cos, 0.0).reshape(h, w),
            index[a], index[b], weight)


def integrate_normals(normals_cam, mask, anchor, camera, anchor_weight,
                      config: FitConfig = DEFAULT):
    """A view's depth map from its normal map.

    normals_cam (h, w, 3) unit camera-space normals, mask (h, w) bool, anchor (h, w) depth of the
    current surface estimate (inf where it misses), camera the view's cameras.Camera (its w x h
    is the mask's), anchor_weight the per-pixel weight of the anchor relative to one neighbour
    equation. Returns depth (h, w) float64 (inf off the mask) and
    confidence (h, w) in [0, 1], the cosine between the normal and the ray.
    """
    return _integrate(normals_cam, mask, anchor, camera, anchor_weight, config)[:2]


def integrate_pieces(normals_cam, mask, anchor, camera, anchor_weight,
                     config: FitConfig = DEFAULT):
    """A view's depth map integrated in pieces: `integrate_normals` with the neighbour pairs
    across creases also cut (normals' cosine under config.piece_crease_cos), so that every face
    of a box, and the inside of an opening beside the rim that hides it, is a piece whose shape
    the normals fix and whose depth only the anchor sets. Returns depth (h, w) and labels (h, w)
    int64, the piece of each mask pixel (-1 off the mask): the connected parts of the pairs
    that keep weight."""
    depth, _, a, b, weight = _integrate(normals_cam, mask, anchor, camera, anchor_weight, config,
                                        config.piece_crease_cos)
    linked = weight > 0
    count = int(mask.sum())
    graph = sp.coo_matrix((np.ones(linked.sum()), (a[linked], b[linked])), shape=(count, count))
    labels = np.full(mask.shape, -1)
    labels[mask] = connected_components(graph, directed=False)[1]
    return depth, labels


def silhouette_misfits(views, k, depth, distances, pixels, offsets, config: FitConfig = DEFAULT):
    """How far view k's depth map (h, w), moved along its rays by each of offsets (o,)
    (`shift_depth`), leaves the other views' silhouette cones, judged at pixels (s, 2) (row, col)
    of its mask with config.scale_slack_pixels of slack (the masks are known to a pixel): the
    mean squared distance outside them (o,) m^2 and the share of the points outside (o,).
    distances (n, h, w) from silhouette_distance."""
    others = [j for j in range(views.n) if j != k]
    if not others:
        return np.zeros(len(offsets)), np.zeros(len(offsets))
    camera = views.camera(k)
    slack = pixels_to_metres(config.scale_slack_pixels, depth[pixels[:, 0], pixels[:, 1]], camera)
    # All offsets in one call: (offsets, samples, 3) world points.
    world = moved_points(depth, pixels, offsets, camera)
    cones = silhouette_sdf(views.subset(others), world.reshape(-1, 3),
                           distances[others]).reshape(len(offsets), -1)
    outside = np.maximum(cones - slack[None], 0.0)
    return np.mean(outside ** 2, axis=1), np.mean(outside > 0.0, axis=1)


def silhouette_scale(views, k, depth, distances, pixels, config: FitConfig = DEFAULT):
    """Offset (scalar, applied by `shift_depth`) of view k's depth map (h, w) that best fits the
    other views' silhouettes, and the misfit there (mean squared distance outside the other
    cones, m^2, `silhouette_misfits`), judged at pixels (s, 2) (row, col) of its mask. Integrated
    normals fix a view's surface up to a scale about a perspective camera's centre (up to a shift
    along an orthographic camera's axis); anchored to a hull that bulges towards the cameras it
    comes out too near. Moving it moves its points across the other views' masks, and only the
    right offset keeps them all inside: the offset minimising the misfit (a 1-D search) is
    taken."""
    if views.n < 2:
        return 0.0, 0.0
    offsets = np.linspace(-config.scale_range, config.scale_range, config.scale_steps)
    penalties, _ = silhouette_misfits(views, k, depth, distances, pixels, offsets, config)
    # Pushed deeper, a surface stays inside the cones until it leaves through the far side, so the
    # penalty is flat beyond the right offset: take the smallest offset that reaches the minimum
    # (within the silhouettes' pixel noise), i.e. the least push back that the masks demand.
    near_best = penalties <= config.scale_tolerance * penalties.min() + 1e-12
    return float(offsets[near_best].min()), float(penalties.min())


def hull_touch_offset(depth, hull_depth, mask_distance, camera, config: FitConfig = DEFAULT):
    """Offset (scalar, applied by `shift_depth`) that puts config.hull_touch_share of a depth
    map's (h, w) pixels within config.hull_touch_band pixels of the mask's outline (mask_distance
    (h, w) from silhouette_distance) at or behind the visual hull's depth hull_depth (h, w; inf
    where it misses). The hull encloses the object and touches it along the other views' contour
    generators, so a map of the right shape lies behind it and meets it there, near its outline
    (a view into a concavity sees a surface far behind the hull everywhere but at the rim)."""
    seen = (mask_distance >= -config.hull_touch_band) & np.isfinite(hull_depth) \
        & np.isfinite(depth)
    if not seen.any():
        return 0.0
    gap = _to_unknown(hull_depth[seen], camera) - _to_unknown(depth[seen], camera)
    offset = float(np.quantile(gap, config.hull_touch_share))
    return offset / depth_unit(camera) if camera.orthographic else offset


def view_depths(views, vertices, faces, anchor_weights, distances, config: FitConfig = DEFAULT,
                voxel_size=None):
    """Depth maps (n, h, w) and confidences (n, h, w) of all views, anchored to the mesh
    (vertices, faces) and moved along their rays. Per view with a normal map, the map is
    integrated with each of `anchor_weights` (tuple of floats, firmest first) and placed to fit
    the other views' silhouettes (`silhouette_scale`); a looser anchor's map replaces the one
    before only if it fits them with under config.looser_margin of its misfit. Views without
    normals get the mesh's own depth at config.no_normal_confidence. distances (n, h, w) from
    silhouette_distance.

    With voxel_size (the fine voxels' size, metres; the first round, where the mesh is the
    visual hull), every map is also placed by touching the hull (`hull_touch_offset`), and each
    view takes the one of its candidates that agrees best with the other views'
    (agreement.choose_maps, to config.agreement_voxels; the silhouettes' choice is its first
    guess)."""
    depths = np.full((views.n, views.h, views.w), np.inf)
    conf = np.zeros((views.n, views.h, views.w))
    rng = np.random.default_rng(config.sample_seed)
    candidates, confidences, samples, guess = [], [], [], []
    for k in range(views.n):
        camera = views.camera(k)
        anchor = rasterize(vertices, faces, camera).depth.astype(np.float64)
        pixels = sample_pixels(views.mask[k], config.scale_samples, rng)
        maps, cosines, best, chosen = [], [], np.inf, 0
        if views.has_normal[k]:
            normals_cam = views.normal[k] @ views.c2w[k][:3, :3]
            for i, weight in enumerate(anchor_weights):
                depth, cos = integrate_normals(normals_cam, views.mask[k], anchor, camera, weight,
                                               config)
                offset, misfit = silhouette_scale(views, k, depth, distances, pixels, config)
                # The firmest map is always taken (even if its misfit is infinite).
                if i == 0 or misfit < config.looser_margin * best:
                    best, chosen = misfit, len(maps)
                offsets = [offset]
                if voxel_size is not None:
                    offsets.append(hull_touch_offset(depth, anchor, distances[k], camera, config))
                maps += [shift_depth(depth, o, camera) for o in offsets]
                cosines += [cos] * len(offsets)
        else:
            hit = np.isfinite(anchor) & views.mask[k]
            maps.append(np.where(hit, anchor, np.inf))
            cosines.append(np.where(hit, config.no_normal_confidence, 0.0))
        candidates.append(maps)
        confidences.append(cosines)
        samples.append(pixels)
        guess.append(chosen)
    if voxel_size is not None and views.n > 1:
        guess = choose_maps(views, candidates, samples, guess,
                            config.agreement_voxels * voxel_size, config.agreement_facing)
    for k in range(views.n):
        depths[k], conf[k] = candidates[k][guess[k]], confidences[k][guess[k]]
    return depths, conf
