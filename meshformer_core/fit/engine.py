"""The `fit` engine's driver: views in, the geometry (an EngineResult) out, through
coarse -> fine -> extract -> enhance.

Method (measurements in docs/decisions.md, "Fit engine"). The near-surface voxels of the visual
hull (coarse.py) are subdivided into a sparse fine grid (grid.py) whose lattice points carry the
SDF. The SDF is fitted to the views in rounds (`fit_fields`); each round
  1. renders the current surface's depth in every view (the hull's in the first round),
  2. integrates each view's normal map into a depth map and moves it along its rays (rescales
     about a perspective camera, shifts along an orthographic one) to fit the other views'
     silhouettes (depth.py); in the first round each map is also put against the hull, and
     the views' candidates are chosen by agreement with each other (agreement.py), and
     each piece of a map (a face, the inside of an opening) may then move on its own to
     where the other views agree with it (pieces.py),
  3. fuses the depth maps into the lattice as a truncated SDF, intersected with the hull, and
     grows it back where it leaves mask pixels uncovered, but never where two views see through
     to their maps (fusion.py).
Then dual marching cubes extract the surface, Taubin smoothing removes the voxel ripples, and the
Nehab enhancement (enhance.py, in passes with tangential relaxation between them) pulls the mesh
onto the views' normals where they see it, the last pass taking back the moves that would fold
triangles over (meshops.undo_folds); each pass ends by pushing the mesh's outlines onto the masks'
(silhouettes.py). Unseen regions (the poles of the standard six views) keep the hull's smooth
closure. Every tunable is a field of the FitConfig (config.py) passed in.

Frames: world (Z up); depth is -Z camera (geometry/cameras.py).
"""

import time
from dataclasses import dataclass

import numpy as np

from meshformer_core.enhance import combine_positions_normals, gather_target_normals
from meshformer_core.engines import EngineResult
from meshformer_core.fit.coarse import (
    grid_for_views,
    silhouette_distance,
    silhouette_sdf,
    visual_hull,
)
from meshformer_core.fit.appearance import estimate_gains, remove_gains
from meshformer_core.fit.config import DEFAULT, FitConfig
from meshformer_core.fit.depth import view_depths
from meshformer_core.fit.fusion import PointPixels, fuse, restore_coverage
from meshformer_core.fit.grid import SparseGrid, band_grid, deep_inside, extract_surface
from meshformer_core.fit.pieces import place_pieces
from meshformer_core.fit.register import correct_matting, matting_bias, register_views
from meshformer_core.fit.silhouettes import fit_silhouettes
from meshformer_core.geometry.meshops import taubin_smooth, tangential_relax, undo_folds


@dataclass
class Fields:
    """The fitted fields at the lattice points (p, 3) int64 of a sparse grid: sdf (p,) float64
    metres (negative inside) and hull_sdf (p,), the visual hull's (the prior it started from)."""

    points: np.ndarray
    sdf: np.ndarray
    hull_sdf: np.ndarray
    sparse: SparseGrid


def _hull_fields(views, occupancy, sparse: SparseGrid, distances, config: FitConfig):
    """The lattice points (p, 3) of `sparse` and the hull's SDF (p,) there, held inside on the
    band's inner border (grid.deep_inside)."""
    points = sparse.lattice()
    world = sparse.world(points)
    hull_sdf = np.maximum(silhouette_sdf(views, world, distances), sparse.grid.outside_bounds(world))
    keep_inside = deep_inside(points, occupancy, sparse)
    hull_sdf[keep_inside] = np.minimum(hull_sdf[keep_inside],
                                       -config.deep_inside_voxels * sparse.grid.voxel_size)
    return points, hull_sdf


def fit_fields(views, coarse, sparse: SparseGrid, config: FitConfig = DEFAULT, progress=None,
               distances=None) -> Fields:
    """Fit the SDF on the sparse grid's lattice to the views.

    coarse (R, R, R) bool is the coarse occupancy the sparse grid came from; progress(fraction,
    message) is called after each round. See the module docstring for the method.
    """
    if distances is None:
        distances = np.stack([silhouette_distance(m) for m in views.mask])
    points, hull_sdf = _hull_fields(views, coarse, sparse, distances, config)
    projected = PointPixels(views, sparse.world(points))
    truncation = config.truncation_voxels * sparse.grid.voxel_size
    sdf = hull_sdf
    vertices, faces = extract_surface(points, sdf, sparse, config.min_component)
    for r in range(config.rounds):
        weights = config.anchor_first if r == 0 else config.anchor_later
        # The first round's maps are anchored to the visual hull: also placed by touching it,
        # and chosen by agreement between the views (depth.view_depths).
        voxel = sparse.grid.voxel_size if r == 0 and config.agreement_voxels > 0 else None
        depths, conf = view_depths(views, vertices, faces, weights, distances, config, voxel)
        if voxel is not None and config.piece_sweeps > 0:
            depths = place_pieces(views, depths, vertices, faces, distances, voxel, config)
        sdf = fuse(views, projected, depths, conf, hull_sdf, truncation, config)
        sdf, vertices, faces = restore_coverage(views, points, sdf, hull_sdf, sparse, distances,
                                                depths, config, projected)
        if progress:
            progress((r + 1) / config.rounds, f"round {r + 1} of {config.rounds}")
    return Fields(points, sdf, hull_sdf, sparse)


def _coarse(views, config: FitConfig):
    """The views registered against each other and their masks' matting bias undone
    (register.py), their silhouette distances (n, h, w), coarse occupancy (R, R, R) bool and
    the sparse fine grid around its surface."""
    distances = np.stack([silhouette_distance(m) for m in views.mask])
    grid = grid_for_views(views, config, distances)
    if config.register_sweeps:
        views, _ = register_views(views, distances, grid, config)
        grid = grid_for_views(views, config, distances)
    if np.isfinite(config.matting_min_px):
        bias, residual = matting_bias(views, distances, grid, config)
        bias[np.abs(bias) < config.matting_min_px] = 0.0
        if residual <= config.matting_max_residual and bias.any():
            views, distances = correct_matting(views, distances, bias)
            grid = grid_for_views(views, config, distances)
    occupancy = visual_hull(views, grid, distances)
    return views, distances, occupancy, band_grid(occupancy, grid, config.fine_factor,
                                                  config.band_voxels)


def hull_surface(views, config: FitConfig = DEFAULT):
    """The visual hull's surface on the engine's sparse grid, as the engine starts from it:
    vertices (n, 3), faces (m, 3). For comparisons (benchmarks/reconstruct.py); the engine
    itself never extracts it whole."""
    views, distances, occupancy, sparse = _coarse(views, config)
    points, hull_sdf = _hull_fields(views, occupancy, sparse, distances, config)
    return extract_surface(points, hull_sdf, sparse, config.min_component)


def enhance_passes(vertices, faces, views, lam, distances=None, config: FitConfig = DEFAULT,
                   progress=None):
    """Nehab et al. 2005 in config.enhance_passes passes of config.enhance_iterations: before each
    pass the target normals are gathered afresh (visibility and sampling follow the moved
    surface) and, after the first, the triangles are relaxed tangentially. With distances
    (n_views, h, w) from silhouette_distance, each pass ends with `fit_silhouettes`: repeated
    Nehab passes round off the creases that form a CAD part's outlines, and pass after pass the
    outlines would creep inside the masks. vertices (n, 3), faces (m, 3); lam in (0, 1] the
    position weight; progress(fraction, message) or None. Returns vertices (n, 3) float64."""
    passes = config.enhance_passes
    for p in range(passes):
        if progress:
            progress(p / passes, f"Nehab et al. 2005, pass {p + 1} of {passes}")
        if p:
            vertices = tangential_relax(vertices, faces, config.relax_iterations, config.relax_step)
        targets, weights = gather_target_normals(vertices, faces, views)
        moved = combine_positions_normals(vertices, faces, targets, weights, lam=lam,
                                          iterations=config.enhance_iterations)
        # Folds of earlier passes are relaxed away by the next; the last pass must not fold.
        vertices = undo_folds(vertices, moved, faces, config.fold_halvings) \
            if p == passes - 1 else moved
        if distances is not None:
            vertices = fit_silhouettes(vertices, faces, views, distances, config)
    return vertices


def fit_geometry(views, config: FitConfig = DEFAULT, progress=None,
                 enhance_strength: float = 0.9) -> EngineResult:
    """The `fit` engine's geometry: views (ViewSet) -> EngineResult (vertices (n, 3) float64,
    faces (m, 3) int64, timings {stage: seconds}, views: the input registered, its matting
    undone (register.py) and its colour gains removed (appearance.py); no bakers: the pipeline
    bakes from them).
    progress(stage, fraction, message) gets the stages "coarse", "fine", "extract", "enhance";
    enhance_strength in [0, 1] is 1 - the Nehab position weight (0 skips the enhancement: Nehab
    and the silhouette fit). Raises InputError on inconsistent input (empty hull or surface).
    """
    report = progress or (lambda stage, fraction, message="": None)
    timings = {}
    start = time.perf_counter()
    report("coarse", 0.0, "registration and visual hull")
    views, distances, occupancy, sparse = _coarse(views, config)
    timings["coarse"] = time.perf_counter() - start

    start = time.perf_counter()
    report("fine", 0.0, f"{len(sparse.coords)} fine voxels")
    fields = fit_fields(views, occupancy, sparse, config,
                        lambda f, message: report("fine", f, message), distances)
    timings["fine"] = time.perf_counter() - start

    start = time.perf_counter()
    report("extract", 0.0, "dual marching cubes")
    vertices, faces = extract_surface(fields.points, fields.sdf, sparse, config.min_component)
    vertices = taubin_smooth(vertices, faces, config.taubin_iterations, config.taubin_lam,
                             config.taubin_mu)
    timings["extract"] = time.perf_counter() - start

    start = time.perf_counter()
    if enhance_strength > 0 and views.has_normal.any():
        vertices = enhance_passes(vertices, faces, views, max(1.0 - enhance_strength, 1e-3),
                                  distances, config,
                                  lambda f, message: report("enhance", f, message))
    # The views' colour gains, from their agreement on the final surface (appearance.py).
    views = remove_gains(views, estimate_gains(vertices, faces, views, config))
    report("enhance", 1.0, f"{len(vertices)} vertices")
    timings["enhance"] = time.perf_counter() - start
    return EngineResult(vertices, faces, timings, views=views)
