"""Stage 2 of the `fit` engine: the sparse fine grid and the fields fitted on it, and
`fit_geometry`, the engine's geometry end to end (coarse -> fine -> extract -> enhance).

Method (measurements in docs/decisions.md, "Fit engine"). The near-surface voxels of the visual hull
are subdivided into a sparse fine grid whose lattice points carry the SDF. The SDF is fitted to the
views in rounds; each round
  1. renders the current surface's depth in every view (the hull's in the first round),
  2. integrates each view's normal map into a depth map: a least-squares fit of log-depth whose
     differences between neighbouring pixels are those of the plane of their mean normal (exact
     for planes under perspective), anchored to the rendered depth, with neighbour pairs at
     grazing normals down-weighted and pairs across depth jumps of the anchor cut (they straddle
     occluding contours); then rescales the map about its camera (one log-depth offset, a 1-D
     search) so that its points fall inside the other views' silhouette cones (the hull anchor
     sits too near). In the first round each view is integrated twice, held firmly to the hull
     and all but free of it, and takes the free map only where it fits the other silhouettes
     clearly better: the free one sees through the hull's phantom volume (a web across a
     hole), the firm one survives occluding contours that no cut caught,
  3. fuses the depth maps into the lattice as a truncated SDF (weighted by the viewing cosine);
     points no view observes keep the hull's SDF, and the result is intersected with the hull, so
     that everything outside a mask is carved,
  4. grows the fused surface back, voxel by voxel and inside the hull, wherever it leaves a mask
     pixel uncovered (`restore_coverage`, from the deepest part of the hull along the pixel's
     ray): wrong depth maps carve thin parts away.
Then dual marching cubes extract the surface, Taubin smoothing removes the voxel ripples, and the
Nehab enhancement (enhance.py, in passes with tangential relaxation between them) pulls the mesh
onto the views' normals where they see it, the last pass taking back the moves that would fold
triangles over (`undo_folds`); each pass ends by pushing the mesh's outlines onto the masks'
(`fit_silhouettes`). Unseen regions (the poles of the standard six views) keep the hull's smooth
closure.

Frames: world (Z up); depth is -Z camera (cameras.py); lattice point (i, j, k) of the fine grid is at
``grid.origin + grid.voxel_size * (i, j, k)`` (coarse.py's convention).
"""

import time
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy import ndimage
from scipy.sparse.linalg import cg, spsolve

from .cameras import focal_length, project
from .coarse import Grid, grid_for_views, silhouette_distance, silhouette_sdf, visual_hull
from .enhance import combine_positions_normals, gather_target_normals, sample_scalar, unique_edges
from .errors import InputError
from .extract import CORNERS, LatticeTopology, sparse_dual_marching_cubes
from .mesh import face_normals, vertex_normals
from .render import rasterize

# coarse: resolution of the occupancy grid; factor: fine voxels per coarse voxel and axis;
# band: coarse voxels of the hull's inside kept near its surface; rounds: fitting rounds; grow:
# fine voxels the fused surface may grow back per round where it uncovers a mask (restore_coverage);
# smooth: Taubin iterations; enhance: (passes, Nehab iterations per pass), the normal targets
# gathered afresh and the triangles relaxed (RELAX_ITERATIONS) before each pass after the first.
PRESETS = {
    "fast": dict(coarse=48, factor=2, band=4, rounds=2, grow=2, smooth=6, enhance=(4, 2)),
    "default": dict(coarse=64, factor=2, band=5, rounds=3, grow=4, smooth=6, enhance=(8, 3)),
    "high": dict(coarse=64, factor=3, band=5, rounds=4, grow=6, smooth=6, enhance=(8, 3)),
}
TRUNCATION_VOXELS = 3.0   # half-width of the truncated SDF band, in fine voxels
HULL_PRIOR_WEIGHT = 0.05  # weight of the hull's SDF beside the views' (cosine-weighted) depths
# Anchor weights per pixel (relative to one neighbour equation) tried in the first round, to the
# hull's depth: firm (the map keeps the hull's low frequencies, safe where an occluding contour
# goes undetected) and all but free (the normals alone shape each piece, which removes the hull's
# phantom volume). The free map is kept where its points fit the other views' silhouettes with
# under LOOSER_MARGIN of the firm map's misfit (view_depths).
ANCHOR_FIRST = (2e-3, 1e-6)
ANCHOR_LATER = (2e-2,)    # ... in later rounds, to the fused surface of the previous round
LOOSER_MARGIN = 0.5       # share of the misfit a looser anchor's map must stay under to be taken
GRAZING = 0.25            # |cos| between ray and normal below which a pixel pair loses weight
DEPTH_JUMP = 0.02         # log-depth step of the anchor between neighbours that marks a contour
SCALE_SAMPLES = 4000      # pixels per view that judge its depth scale against the silhouettes
SCALE_SLACK_PIXELS = 1.0  # distance outside a cone (pixels) that the scale search forgives
SCALE_OFFSETS = np.linspace(-0.1, 0.1, 41)  # log-depth offsets tried (+-10%)
COVERAGE_INSET = 1.0      # pixels inside a mask outline from which an uncovered pixel is restored
COVERAGE_BLOCK = 3        # pixels per side of the blocks whose rays share one hull depth
COVERAGE_STEPS = 4        # fine voxels the fused surface may grow back to cover the masks (default)
MIN_COMPONENT = 0.02      # connected components under this share of the faces are floaters
FOLD_HALVINGS = 3         # times a folding step is halved before it is dropped (undo_folds)
RELAX_ITERATIONS = 4      # tangential relaxation steps between two Nehab passes
RELAX_STEP = 0.5          # share of the tangential step to the neighbours' centroid per step
SILHOUETTE_ITERATIONS = 1  # rounds of pushing the mesh's outlines onto the masks' per Nehab pass
CONTOUR_PIXELS = 1.0      # a vertex within this many pixels of the mesh's rendered outline is on it
CONTOUR_SINE = 0.7        # ... and its normal this close to the image plane (sine to the ray)
SILHOUETTE_MAX_PIXELS = 2.0  # largest outline correction per round
SILHOUETTE_SPREAD = 1.0   # Laplacian weight spreading the corrections to the contours' neighbours
SILHOUETTE_SCREEN = 0.1   # per-vertex pull to zero displacement (the spread decays over ~3 edges)


@dataclass
class SparseGrid:
    """The fine voxels near the hull's surface: coords (k, 3) int64 fine voxel indices, grid the
    fine Grid (same origin as the coarse one, voxel_size / factor), factor the subdivision."""

    coords: np.ndarray
    grid: Grid
    factor: int

    @cached_property
    def topology(self) -> LatticeTopology:
        """The lattice's connectivity for dual marching cubes (built once: every round extracts)."""
        return LatticeTopology(self.lattice())

    def lattice(self) -> np.ndarray:
        """(p, 3) int64 unique lattice points: the corners of the fine voxels."""
        size = self.grid.resolution + 1
        corners = (self.coords[:, None, :] + CORNERS[None]).reshape(-1, 3)
        flat = np.unique(np.ravel_multi_index(corners.T, (size,) * 3))
        return np.stack(np.unravel_index(flat, (size,) * 3), axis=1).astype(np.int64)

    def world(self, points: np.ndarray) -> np.ndarray:
        """World positions (p, 3) of lattice points (p, 3)."""
        return self.grid.origin + self.grid.voxel_size * points


@dataclass
class Fields:
    """The fitted fields at the lattice points (p, 3) int64 of a sparse grid: sdf (p,) float64
    metres (negative inside), hull_sdf (p,) the visual hull's (the prior it started from), colour (p, 3) float32 sRGB [0, 1] and normal (p, 3) float32 unit
    world (both zero where no view sees the point near the surface)."""

    points: np.ndarray
    sdf: np.ndarray
    hull_sdf: np.ndarray
    colour: np.ndarray
    normal: np.ndarray
    sparse: SparseGrid


def subdivide(occupancy: np.ndarray, grid: Grid, factor: int = 2, band: int = 5) -> SparseGrid:
    """The sparse fine grid: the occupied coarse voxels within `band` voxels (Chebyshev) of a free
    one, and the free voxels touching an occupied one, each cut into factor^3 fine voxels."""
    cube = np.ones((3, 3, 3), dtype=bool)
    free = ~occupancy
    near_inside = occupancy & ndimage.binary_dilation(free, cube, iterations=band, border_value=1)
    near_outside = free & ndimage.binary_dilation(occupancy, cube)
    coarse = np.argwhere(near_inside | near_outside)
    offsets = np.stack(np.meshgrid(*[np.arange(factor)] * 3, indexing="ij"), -1).reshape(-1, 3)
    coords = (coarse[:, None, :] * factor + offsets[None]).reshape(-1, 3).astype(np.int64)
    fine = Grid(np.asarray(grid.origin, dtype=np.float64), grid.voxel_size / factor,
                grid.resolution * factor)
    return SparseGrid(coords, fine, factor)


def _deep_inside(points: np.ndarray, occupancy: np.ndarray, sparse: SparseGrid) -> np.ndarray:
    """(p,) bool: lattice points on the inner border of the band, i.e. corners of an occupied
    coarse voxel that the band left out. They must stay inside, or the surface would open there."""
    selected = np.zeros_like(occupancy)
    selected[tuple(np.unique(sparse.coords // sparse.factor, axis=0).T)] = True
    interior = occupancy & ~selected
    cells = (points[:, None, :] - CORNERS[None]) // sparse.factor  # the 8 voxels around a point
    cells = np.clip(cells, 0, occupancy.shape[0] - 1)
    return interior[cells[..., 0], cells[..., 1], cells[..., 2]].any(axis=1)


# --- normal integration ------------------------------------------------------------------------

def camera_rays(fov_x: float, w: int, h: int) -> np.ndarray:
    """(h, w, 3) camera-space rays r with r_z = -1 through the pixel centres (P = depth * r)."""
    f = focal_length(fov_x, w)
    x = (np.arange(w) + 0.5 - w / 2.0) / f
    y = (h / 2.0 - (np.arange(h) + 0.5)) / f
    return np.stack(np.broadcast_arrays(x[None, :], y[:, None], -np.ones((h, w))), axis=-1)


def _pairs(mask: np.ndarray):
    """Neighbouring mask pixel pairs as flat pixel indices (a (q,), b (q,)): right and down."""
    h, w = mask.shape
    flat = np.arange(h * w).reshape(h, w)
    right = mask[:, :-1] & mask[:, 1:]
    down = mask[:-1] & mask[1:]
    a = np.concatenate([flat[:, :-1][right], flat[:-1][down]])
    b = np.concatenate([flat[:, 1:][right], flat[1:][down]])
    return a, b


def _pair_equations(normals, rays, anchor_log, a, b):
    """Log-depth steps (q,) from pixel a to pixel b and their weights (q,).

    normals, rays (h*w, 3) camera space, anchor_log (h*w,) log anchor depth (nan = none).
    On a plane of normal n, depth * (n . r) is constant, so log z_b - log z_a = log(n.r_a / n.r_b),
    taken with the pair's mean normal.
    """
    mean = normals[a] + normals[b]
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-12)
    ca, cb = np.einsum("ij,ij->i", mean, rays[a]), np.einsum("ij,ij->i", mean, rays[b])
    facing = (ca < -1e-6) & (cb < -1e-6)
    step = np.where(facing, np.log(np.abs(ca) + 1e-12) - np.log(np.abs(cb) + 1e-12), 0.0)
    unit = np.linalg.norm(rays, axis=1)
    cos = np.minimum(-np.einsum("ij,ij->i", normals[a], rays[a]) / unit[a],
                     -np.einsum("ij,ij->i", normals[b], rays[b]) / unit[b])
    weight = np.where(facing, np.clip(cos / GRAZING, 0.0, 1.0) ** 2, 0.0)
    # Where the anchor jumps much more than the normals say, the pair straddles an occluding
    # contour: cut it.
    jump = np.abs(anchor_log[b] - anchor_log[a] - step)
    weight = np.where(np.nan_to_num(jump, nan=0.0) > DEPTH_JUMP, 0.0, weight)
    return step, weight


def _fill_anchor(anchor: np.ndarray, mask: np.ndarray):
    """Log anchor depth (h, w) on the mask, where the anchor misses taken from the nearest anchored
    pixel, and the per-pixel anchor confidence (h, w): 1 anchored, 0.01 filled in."""
    valid = np.isfinite(anchor) & mask
    if not valid.any():
        raise InputError("no part of the surface estimate falls inside a mask",
                         "check that the cameras match the images")
    logs = np.where(valid, np.log(np.where(valid, anchor, 1.0)), 0.0)
    nearest = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return logs[tuple(nearest)], np.where(valid, 1.0, 0.01)


def _solve_log_depth(diff, weight, step, mu, target):
    """argmin_x sum weight (diff x - step)^2 + sum mu (x - target)^2, by a sparse direct solve
    (with a weak anchor CG would need thousands of iterations)."""
    lhs = (diff.T @ sp.diags(weight) @ diff + sp.diags(mu)).tocsc()
    return spsolve(lhs, diff.T @ (weight * step) + mu * target)


def integrate_normals(normals_cam, mask, anchor, fov_x, anchor_weight):
    """A view's depth map from its normal map.

    normals_cam (h, w, 3) unit camera-space normals, mask (h, w) bool, anchor (h, w) depth of the
    current surface estimate (inf where it misses), anchor_weight the per-pixel weight of the
    anchor relative to one neighbour equation. Returns depth (h, w) float64 (inf off the mask) and
    confidence (h, w) in [0, 1], the cosine between the normal and the ray.
    """
    h, w = mask.shape
    rays = camera_rays(fov_x, w, h).reshape(-1, 3)
    normals = normals_cam.reshape(-1, 3).astype(np.float64)
    anchor_log, anchor_conf = _fill_anchor(anchor, mask)
    anchor_log = anchor_log.reshape(-1)
    index = np.full(h * w, -1)
    pixels = np.flatnonzero(mask)
    index[pixels] = np.arange(len(pixels))
    a, b = _pairs(mask)
    step, weight = _pair_equations(normals, rays, np.where(mask.reshape(-1), anchor_log, np.nan), a, b)
    n = len(pixels)
    diff = sp.csr_matrix((np.concatenate([-np.ones(len(a)), np.ones(len(a))]),
                          (np.concatenate([np.arange(len(a))] * 2),
                           np.concatenate([index[a], index[b]]))), shape=(len(a), n))
    mu = anchor_weight * anchor_conf.reshape(-1)[pixels]
    x = _solve_log_depth(diff, weight, step, mu, anchor_log[pixels])
    depth = np.full(h * w, np.inf)
    depth[pixels] = np.exp(x)
    cos = np.clip(-np.einsum("ij,ij->i", normals, rays) / np.linalg.norm(rays, axis=1), 0, 1)
    return depth.reshape(h, w), np.where(mask.reshape(-1), cos, 0.0).reshape(h, w)


def _silhouette_scale(views, k, depth, distances, pixels):
    """Log-depth offset (scalar) of view k's depth map (h, w) that best fits the other views'
    silhouettes, and the misfit there (mean squared distance outside the other cones, m^2),
    judged at pixels (s, 2) (row, col) of its mask. Integrated normals fix a view's surface up
    to a scale about its camera centre; anchored to a hull that bulges towards the cameras it
    comes out too near. Scaling it moves its points across the other views' masks, and only the
    right scale keeps them all inside: the offset minimising the misfit (a 1-D search) is taken."""
    others = [j for j in range(views.n) if j != k]
    if not others:
        return 0.0, 0.0
    rays = camera_rays(views.fov_x, views.w, views.h)[pixels[:, 0], pixels[:, 1]]
    cam = rays * depth[pixels[:, 0], pixels[:, 1], None]
    rot, eye = views.c2w[k][:3, :3], views.c2w[k][:3, 3]
    sub = _subset(views, others)
    # Within a pixel of a cone counts as inside: the masks are only known to a pixel.
    slack = SCALE_SLACK_PIXELS * depth[pixels[:, 0], pixels[:, 1]] / focal_length(views.fov_x, views.w)
    # All candidates in one call: (offsets, samples, 3) world points.
    world = eye + (np.exp(SCALE_OFFSETS)[:, None, None] * cam[None]) @ rot.T
    cones = silhouette_sdf(sub, world.reshape(-1, 3), distances[others]).reshape(len(SCALE_OFFSETS), -1)
    penalties = np.mean(np.maximum(cones - slack[None], 0.0) ** 2, axis=1)
    # Pushed deeper, a surface stays inside the cones until it leaves through the far side, so the
    # penalty is flat beyond the right offset: take the smallest offset that reaches the minimum
    # (within the silhouettes' pixel noise), i.e. the least push back that the masks demand.
    near_best = penalties <= 1.5 * penalties.min() + 1e-12
    return float(SCALE_OFFSETS[near_best].min()), float(penalties.min())


def _subset(views, index):
    """The ViewSet of the frames in `index` (list of ints)."""
    return type(views)(views.rgb[index], views.mask[index], views.normal[index],
                       views.has_normal[index], views.c2w[index], views.fov_x,
                       [views.names[j] for j in index])


def view_depths(views, vertices, faces, anchor_weights, distances):
    """Depth maps (n, h, w) and confidences (n, h, w) of all views with normal maps, anchored to
    the mesh (vertices, faces) and rescaled to the other views' silhouettes. Per view, the map
    is integrated with each of `anchor_weights` (tuple of floats, firmest first), and a looser
    anchor's map replaces the one before only if it fits the other silhouettes with under
    LOOSER_MARGIN of its misfit. Views without normals get the mesh's own depth at confidence 0.2.
    distances (n, h, w) from silhouette_distance."""
    depths = np.full((views.n, views.h, views.w), np.inf)
    conf = np.zeros((views.n, views.h, views.w))
    rng = np.random.default_rng(0)
    for k in range(views.n):
        anchor = rasterize(vertices, faces, views.c2w[k], views.fov_x, views.w, views.h).depth
        anchor = anchor.astype(np.float64)
        if views.has_normal[k]:
            normals_cam = views.normal[k] @ views.c2w[k][:3, :3]
            pixels = np.argwhere(views.mask[k])
            pixels = pixels[rng.choice(len(pixels), min(len(pixels), SCALE_SAMPLES), replace=False)]
            for i, weight in enumerate(anchor_weights):
                depth, cos = integrate_normals(normals_cam, views.mask[k], anchor, views.fov_x, weight)
                offset, misfit = _silhouette_scale(views, k, depth, distances, pixels)
                # The firmest map is always taken (even if its misfit is infinite).
                if i == 0 or misfit < LOOSER_MARGIN * best:
                    best, depths[k], conf[k] = misfit, depth * np.exp(offset), cos
        else:
            hit = np.isfinite(anchor) & views.mask[k]
            depths[k][hit], conf[k][hit] = anchor[hit], 0.2
    return depths, conf


# --- fusion ------------------------------------------------------------------------------------

def fuse(views, world_points, depths, conf, hull_sdf, truncation, colours=False):
    """Truncated SDF (p,) of the depth maps at world points (p, 3), negative inside.

    Per view, a point in the mask whose depth is within `truncation` behind the map's, or anywhere
    in front, observes the clipped difference (map - point depth) with the pixel's confidence.
    The hull's SDF joins with HULL_PRIOR_WEIGHT (it alone decides where no view observes), and
    the result is intersected with the hull (max), which carves everything outside the masks.
    With colours=True also returns the colour (p, 3) and normal (p, 3) fields (weighted means of
    the views at points within the truncation band, zeros elsewhere).
    """
    total = HULL_PRIOR_WEIGHT * np.clip(hull_sdf, -truncation, truncation)
    weight = np.full(len(world_points), HULL_PRIOR_WEIGHT)
    colour, normal, near_weight = (np.zeros((len(world_points), 3)), np.zeros((len(world_points), 3)),
                                   np.zeros(len(world_points)))
    for k in range(views.n):
        xy, d = project(world_points, views.c2w[k], views.fov_x, views.w, views.h)
        col = np.floor(xy[:, 0]).astype(np.int64)
        row = np.floor(xy[:, 1]).astype(np.int64)
        inside = (col >= 0) & (col < views.w) & (row >= 0) & (row < views.h) & (d > 0)
        col, row = np.clip(col, 0, views.w - 1), np.clip(row, 0, views.h - 1)
        observed = depths[k][row, col]
        sd = observed - d
        use = inside & np.isfinite(observed) & (sd > -truncation)
        w = np.where(use, conf[k][row, col], 0.0)
        total += w * np.clip(np.where(use, sd, 0.0), -truncation, truncation)
        weight += w
        if colours:
            near = w * (np.abs(np.where(use, sd, np.inf)) < truncation)
            colour += near[:, None] * views.rgb[k][row, col]
            normal += near[:, None] * views.normal[k][row, col]
            near_weight += near
    sdf = np.maximum(total / weight, hull_sdf)
    if not colours:
        return sdf
    colour = colour / np.maximum(near_weight, 1e-12)[:, None]
    normal = normal / np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    return sdf, colour.astype(np.float32), normal.astype(np.float32)


def uncovered_points(views, world_points, vertices, faces, distances, hull_sdf, depth_band,
                     indices=None):
    """Lattice points (p, 3) world to grow back: in one of the views `indices` (None: all), those
    that project into a mask pixel that the surface (vertices, faces) does not cover, more than
    COVERAGE_INSET pixels inside the mask outline (distances (n, h, w) from
    silhouette_distance), and that lie in the deepest part of the hull along their ray: hull_sdf
    (p,) within `depth_band` metres of its minimum over the points of the same
    COVERAGE_BLOCK x COVERAGE_BLOCK pixel block. An uncovered ray misses the surface, so what it
    lost is somewhere inside the hull along it; growing every point of the ray would also
    inflate surfaces it passes near (ridges along the edges of the uncovered region), growing
    its deepest part restores the lost part from its core. Returns lost (p,) bool and the views
    (list of ints) that have such pixels."""
    lost = np.zeros(len(world_points), dtype=bool)
    open_views = []
    blocks_x = -(-views.w // COVERAGE_BLOCK)
    for k in range(views.n) if indices is None else indices:
        covered = rasterize(vertices, faces, views.c2w[k], views.fov_x, views.w, views.h).face_id >= 0
        uncovered = views.mask[k] & ~covered & (distances[k] < -COVERAGE_INSET)
        if not uncovered.any():
            continue
        open_views.append(k)
        xy, depth = project(world_points, views.c2w[k], views.fov_x, views.w, views.h)
        col = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, views.w - 1)
        row = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, views.h - 1)
        on_ray = np.flatnonzero(uncovered[row, col] & (depth > 0))
        block = (row[on_ray] // COVERAGE_BLOCK) * blocks_x + col[on_ray] // COVERAGE_BLOCK
        deepest = np.full(blocks_x * (-(-views.h // COVERAGE_BLOCK)), np.inf)
        np.minimum.at(deepest, block, hull_sdf[on_ray])
        lost[on_ray[hull_sdf[on_ray] <= deepest[block] + depth_band]] = True
    return lost, open_views


def restore_coverage(views, points, sdf, hull_sdf, sparse, distances, steps=COVERAGE_STEPS):
    """The fused SDF (p,) grown back, one fine voxel at a time (at most `steps`) and never
    beyond the hull (hull_sdf (p,)), where its surface leaves mask pixels uncovered. Every ray
    through a mask hits the object, so an uncovered pixel was carved by wrong depth maps: thin
    parts (legs, ears, handles) and outlines, where the integrated depths are least reliable.
    Growing locally rather than putting the hull back keeps the hull's phantom volume (seen
    edge-on, a flat face's hull is a wedge) out. points (p, 3) int64 lattice points of `sparse`.
    Returns (sdf (p,), vertices, faces) with the surface extracted from the result."""
    world = sparse.world(points)
    vertices, faces = _extract(points, sdf, sparse)
    open_views = None
    for _ in range(steps):
        # Growing only adds surface: a view once covered stays covered.
        lost, open_views = uncovered_points(views, world, vertices, faces, distances, hull_sdf,
                                            sparse.grid.voxel_size, open_views)
        if not lost.any():
            break
        sdf = np.where(lost, np.maximum(sdf - sparse.grid.voxel_size, hull_sdf), sdf)
        vertices, faces = _extract(points, sdf, sparse)
    return sdf, vertices, faces


# --- mesh clean-up -----------------------------------------------------------------------------

def drop_small_components(vertices, faces, min_share=MIN_COMPONENT):
    """Remove connected components with fewer than `min_share` of the faces (floaters) and the
    vertices no face uses. Returns vertices (n', 3), faces (m', 3)."""
    n = len(vertices)
    edges = unique_edges(faces)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = sp.csgraph.connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    counts = np.bincount(face_label)
    faces = faces[counts[face_label] >= min_share * len(faces)]
    used = np.unique(faces)
    remap = np.full(n, -1)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def taubin_smooth(vertices, faces, iterations, lam=0.5, mu=-0.53):
    """Taubin's lambda|mu smoothing (uniform Laplacian): removes the voxel-scale ripples of marching
    cubes without shrinking the shape. Returns vertices (n, 3)."""
    adj, inv_degree = _umbrella(faces, len(vertices))
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        for factor in (lam, mu):
            v = v + factor * (inv_degree[:, None] * (adj @ v) - v)
    return v


def _umbrella(faces, n):
    """Uniform Laplacian of a mesh with n vertices as (adjacency (n, n) csr, 1 / degree (n,))."""
    edges = unique_edges(faces)
    adj = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())),
                        shape=(n, n)).tocsr()
    return adj, 1.0 / np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)


def tangential_relax(vertices, faces, iterations=RELAX_ITERATIONS, step=RELAX_STEP):
    """Move each vertex towards its neighbours' centroid within its tangent plane: evens out the
    triangles that Nehab passes stretch (repeated passes on a distorted mesh fold it) without
    changing the shape to first order. Returns vertices (n, 3) float64."""
    adj, inv_degree = _umbrella(faces, len(vertices))
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        normals = vertex_normals(v, faces)
        d = inv_degree[:, None] * (adj @ v) - v
        d -= np.einsum("ij,ij->i", d, normals)[:, None] * normals
        v = v + step * d
    return v


# --- the engine --------------------------------------------------------------------------------

def _preset(preset: str) -> dict:
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}", f"use one of {', '.join(PRESETS)}")
    return PRESETS[preset]


def _extract(points, sdf, sparse: SparseGrid):
    """The surface (vertices, faces) of the SDF (p,) at the sparse grid's lattice points (p, 3)."""
    vertices, faces = sparse_dual_marching_cubes(points, sdf, sparse.grid.origin,
                                                 sparse.grid.voxel_size, sparse.topology)
    if len(faces) == 0:
        raise InputError("the fitted surface is empty", "check the masks and the cameras")
    return drop_small_components(vertices, faces)


def fit_fields(views, coarse, sparse: SparseGrid, preset="default", progress=None,
               distances=None) -> Fields:
    """Fit the SDF (and colour and normal fields) on the sparse grid's lattice to the views.

    coarse (R, R, R) bool is the coarse occupancy the sparse grid came from; progress(fraction,
    message) is called after each round. See the module docstring for the method.
    """
    settings = _preset(preset)
    if distances is None:
        distances = np.stack([silhouette_distance(m) for m in views.mask])
    points = sparse.lattice()
    world = sparse.world(points)
    hull_sdf = silhouette_sdf(views, world, distances)
    keep_inside = _deep_inside(points, coarse, sparse)
    hull_sdf[keep_inside] = np.minimum(hull_sdf[keep_inside], -0.5 * sparse.grid.voxel_size)
    truncation = TRUNCATION_VOXELS * sparse.grid.voxel_size
    sdf = hull_sdf
    vertices, faces = _extract(points, sdf, sparse)
    for r in range(settings["rounds"]):
        depths, conf = view_depths(views, vertices, faces, ANCHOR_FIRST if r == 0 else ANCHOR_LATER,
                                   distances)
        last = r == settings["rounds"] - 1
        fused = fuse(views, world, depths, conf, hull_sdf, truncation, colours=last)
        sdf = fused[0] if last else fused
        sdf, vertices, faces = restore_coverage(views, points, sdf, hull_sdf, sparse, distances,
                                                settings["grow"])
        if progress:
            progress((r + 1) / settings["rounds"], f"round {r + 1} of {settings['rounds']}")
    _, colour, normal = fused
    return Fields(points, sdf, hull_sdf, colour, normal, sparse)


def _contour_shifts(vertices, faces, normals, views, k, mask_distance):
    """View k's outline corrections: displacements (n,) in metres along the vertex normals (n, 3)
    that put the vertices on the mesh's rendered outline onto the mask's outline (mask_distance
    (h, w) from silhouette_distance), and on (n,) bool, the vertices they apply to."""
    covered = rasterize(vertices, faces, views.c2w[k], views.fov_x, views.w, views.h).face_id >= 0
    xy, depth = project(vertices, views.c2w[k], views.fov_x, views.w, views.h)
    mesh_px = sample_scalar(silhouette_distance(covered), xy)
    mask_px = sample_scalar(mask_distance, xy)
    to_camera = views.c2w[k][:3, 3] - vertices
    to_camera /= np.linalg.norm(to_camera, axis=1, keepdims=True)
    sine = np.sqrt(np.clip(1.0 - np.einsum("ij,ij->i", normals, to_camera) ** 2, 0.0, 1.0))
    on_screen = (xy[:, 0] >= 0) & (xy[:, 0] < views.w) & (xy[:, 1] >= 0) & (xy[:, 1] < views.h)
    on = on_screen & (depth > 0) & (np.abs(mesh_px) < CONTOUR_PIXELS) & (sine > CONTOUR_SINE)
    # A step t along the normal moves the projection t * sine * f / depth pixels outwards.
    pixels = np.clip(mesh_px - mask_px, -SILHOUETTE_MAX_PIXELS, SILHOUETTE_MAX_PIXELS)
    shift = pixels * depth / (focal_length(views.fov_x, views.w) * np.maximum(sine, CONTOUR_SINE))
    return np.where(on, shift, 0.0), on


def fit_silhouettes(vertices, faces, views, distances, iterations=SILHOUETTE_ITERATIONS):
    """Push the mesh's outlines onto the masks' in every view, to the pixel: fusion and Nehab leave
    the surface inside the silhouettes near its contour generators (fandisk: 11% of the mask
    uncovered), which the novel views' PSNR pays for. Per round, each contour vertex gets the mean
    of its views' corrections (`_contour_shifts`), spread to its neighbours by a screened
    Laplacian solve, and moves along its normal. vertices (n, 3), faces (m, 3), distances
    (n_views, h, w) from silhouette_distance. Returns vertices (n, 3) float64."""
    adj, _ = _umbrella(faces, len(vertices))
    laplacian = sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        normals = vertex_normals(v, faces)
        total, count = np.zeros(len(v)), np.zeros(len(v))
        for k in range(views.n):
            shift, on = _contour_shifts(v, faces, normals, views, k, distances[k])
            total += shift
            count += on
        seen = (count > 0).astype(np.float64)
        lhs = (sp.diags(seen + SILHOUETTE_SCREEN) + SILHOUETTE_SPREAD * laplacian).tocsr()
        d, _ = cg(lhs, total / np.maximum(count, 1), rtol=1e-6, maxiter=500,
                  M=sp.diags(1.0 / lhs.diagonal()))
        v = v + d[:, None] * normals
    return v


def undo_folds(before, after, faces, halvings=FOLD_HALVINGS):
    """Take back the part of a step (before -> after, (n, 3) each) that folds triangles over.

    A face whose normal turns by more than 90 degrees in the step has folded; its vertices'
    moves are halved, up to `halvings` times, and then dropped, until no face of the step folds
    (Nehab moves each vertex along its own direction, and where neighbouring directions cross,
    on a thin part or a fold of the fused surface, a full step flips the small triangles between
    them). Returns vertices (n, 3) float64.
    """
    before = np.asarray(before, dtype=np.float64)
    step = np.asarray(after, dtype=np.float64) - before
    start = face_normals(before, faces)
    for attempt in range(halvings + 1):
        moved = before + step
        folded = np.einsum("ij,ij->i", face_normals(moved, faces), start) < 0
        if not folded.any():
            break
        back = np.unique(faces[folded])
        step[back] *= 0.5 if attempt < halvings else 0.0
    return before + step


def enhance_passes(vertices, faces, views, schedule, lam, distances=None, progress=None):
    """Nehab et al. 2005 in passes: schedule (passes, iterations per pass); before each pass the
    target normals are gathered afresh (visibility and sampling follow the moved surface) and,
    after the first, the triangles are relaxed tangentially. With distances (n_views, h, w) from
    silhouette_distance, each pass ends with one round of `fit_silhouettes`: repeated Nehab
    passes round off the creases that form a CAD part's outlines, and pass after pass the
    outlines would creep inside the masks. vertices (n, 3), faces (m, 3); progress(fraction,
    message) or None. Returns vertices (n, 3) float64."""
    passes, iterations = schedule
    for p in range(passes):
        if progress:
            progress(p / passes, f"Nehab et al. 2005, pass {p + 1} of {passes}")
        if p:
            vertices = tangential_relax(vertices, faces)
        targets, weights = gather_target_normals(vertices, faces, views)
        moved = combine_positions_normals(vertices, faces, targets, weights, lam=lam,
                                          iterations=iterations)
        # Folds of earlier passes are relaxed away by the next; the last pass must not fold.
        vertices = undo_folds(vertices, moved, faces) if p == passes - 1 else moved
        if distances is not None:
            vertices = fit_silhouettes(vertices, faces, views, distances)
    return vertices


def fit_geometry(views, preset="default", progress=None, enhance_strength=0.9) -> dict:
    """The `fit` engine's geometry: views (ViewSet) -> dict(vertices (n, 3), faces (m, 3) int64,
    hull_vertices, hull_faces (the visual hull's surface, for comparison), fields (Fields),
    timings {stage: seconds}). progress(stage, fraction, message) gets the stages "coarse",
    "fine", "extract", "enhance"; enhance_strength in [0, 1] is 1 - the Nehab position weight
    (0 skips the enhancement: Nehab and the silhouette fit). Raises InputError on inconsistent
    input (empty hull, bad preset).
    """
    settings = _preset(preset)
    report = progress or (lambda stage, fraction, message="": None)
    timings = {}
    start = time.perf_counter()
    report("coarse", 0.0, "visual hull")
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, settings["coarse"], distances)
    occupancy = visual_hull(views, grid, distances)
    sparse = subdivide(occupancy, grid, settings["factor"], settings["band"])
    timings["coarse"] = time.perf_counter() - start

    start = time.perf_counter()
    report("fine", 0.0, f"{len(sparse.coords)} fine voxels")
    fields = fit_fields(views, occupancy, sparse, preset,
                        lambda f, message: report("fine", f, message), distances)
    timings["fine"] = time.perf_counter() - start

    start = time.perf_counter()
    report("extract", 0.0, "dual marching cubes")
    hull_vertices, hull_faces = _extract(fields.points, fields.hull_sdf, sparse)
    vertices, faces = _extract(fields.points, fields.sdf, sparse)
    vertices = taubin_smooth(vertices, faces, settings["smooth"])
    timings["extract"] = time.perf_counter() - start

    start = time.perf_counter()
    if enhance_strength > 0 and views.has_normal.any():
        vertices = enhance_passes(vertices, faces, views, settings["enhance"],
                                  max(1.0 - enhance_strength, 1e-3), distances,
                                  lambda f, message: report("enhance", f, message))
    report("enhance", 1.0, f"{len(vertices)} vertices")
    timings["enhance"] = time.perf_counter() - start
    return dict(vertices=vertices, faces=faces, hull_vertices=hull_vertices, hull_faces=hull_faces,
                fields=fields, timings=timings)
