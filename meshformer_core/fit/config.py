"""Every tunable of the `fit` engine, one documented field each, and the presets as instances.

Lengths are in the unit named (fine voxels, pixels of the views, metres, log-depth); the
measurements behind the values are in docs/decisions.md ("Fit engine" and later sessions). The
preset names are shared/options.PRESETS (the CLI and the add-on offer them).
"""

from dataclasses import dataclass, replace

from meshformer_core.shared.errors import InputError


@dataclass(frozen=True)
class FitConfig:
    """The fit engine's settings (see the module docstring for the units)."""

    # --- coarse: the visual hull (coarse.py) -----------------------------------------------------
    coarse_resolution: int = 64
    """voxels per side of the coarse occupancy grid; the fine grid's resolution is this times
    fine_factor. More resolves thinner parts of the hull, at cubic cost."""
    margin_voxels: int = 3
    """coarse voxels kept free around the tightened hull on each side (grid_for_views)."""
    first_cube_radii: float = 1.25
    """half-side of the first, untightened cube around the cameras' scene bounds, in scene radii
    (cameras.scene_bounds)."""

    # --- the sparse fine grid (grid.py) ----------------------------------------------------------
    fine_factor: int = 2
    """fine voxels per coarse voxel and axis: the final lattice step is the coarse voxel / this."""
    band_voxels: int = 5
    """coarse voxels (Chebyshev) of the hull's inside kept near its surface and subdivided; the
    surface can move this far inwards of the hull."""
    deep_inside_voxels: float = 0.5
    """fine voxels: the lattice points on the band's inner border are held at least this deep
    inside, or the surface would open there."""

    # --- registration of the views against each other (register.py) -----------------------------
    register_sweeps: int = 1
    """sweeps of per-view registration (each view against the others' current cameras); 0
    trusts the cameras as given."""
    register_pixels: float = 2.5
    """largest image offset searched per axis, pixels (generators drift a pixel or two)."""
    register_step: float = 0.25
    """pixels between the offsets tried."""
    register_roll_deg: float = 0.75
    """largest roll searched, degrees (generators roll a fraction of a degree)."""
    register_roll_step_deg: float = 0.25
    """degrees between the rolls tried."""
    register_outline: int = 600
    """outline pixels per view that judge an offset (evenly picked along the outline)."""
    register_samples: int = 24
    """points per ray of the coarse search for where it passes nearest the others' hull."""
    register_refinements: int = 2
    """finer searches along each ray after the coarse one, each over the two coarse steps around
    the best point so far."""
    register_refine_samples: int = 9
    """points per finer search (each divides the step by a quarter of this less one)."""
    register_stride: int = 2
    """pixels between the points where the others' hull distance is computed (bilinear
    between): it changes by at most about a pixel per pixel."""
    register_margin: float = 0.5
    """pixels: an outline pixel's centre lies this far inside its outline, so a ray through it
    should meet the others' hull by this much."""
    register_min_gain: float = 0.1
    """pixels of root mean squared misfit a view's correction must remove to be applied."""
    register_pull: float = 0.05
    """weight, per squared pixel of correction (the roll's at half the image), of the pull
    towards the cameras as given, beside the mean squared hinge in pixels: where the others'
    hull leaves an offset free the camera stays."""
    matting_min_px: float = 0.5
    """pixels of estimated matting bias (register.matting_bias) from which a view's outline is
    moved by its own (register.correct_matting; clean views' estimates spread about 0.3 px).
    inf turns the correction off."""
    matting_max_residual: float = 1.0
    """pixels (root mean square) of the views' pairwise outline misfits left unexplained by the
    biases above which none is trusted (a thin shell's rims meet unlike a closed surface's)."""

    # --- per-view colour gain (appearance.py) ----------------------------------------------------
    gain_min_cos: float = 0.5
    """cosine between a vertex normal and its ray below which a view's colour there is not
    compared (grazing pixels smear neighbouring colours together)."""
    gain_edge_pixels: float = 3.0
    """pixels inside the mask outline a compared pixel must be (the outline mixes in the
    background, and a registration error of a pixel or so moves it)."""
    gain_dark: float = 0.03
    """colour values below this or above 1 - this are not compared (noise and clipping)."""
    gain_flat: float = 0.03
    """largest change of log colour per pixel (Gaussian gradient, 1 px) where colours are
    compared."""
    gain_depth_tolerance: float = 0.01
    """share of the view's depth by which a vertex may lie behind the z-buffer and still be
    seen."""
    gain_floor: float = 0.035
    """log gain by which every estimate is shrunk towards 1 (soft threshold): on clean renders
    the estimates scatter up to this far (the fitted surface and the views a pixel apart on
    colour gradients; measured at most 0.015 on the dev meshes but shell_house, 0.046; 0.015
    cost shell_house with faults 0.16 dB), so smaller gains are not removed."""
    gain_min_shared: int = 20
    """vertices two views must both see to compare their colours."""
    gain_min_spread: float = 0.005
    """least robust spread (1.4826 MAD) of a pair's log colour ratios taken in its weight
    (appearance._pair_log_ratio): flat colours would otherwise make a pair count as exact."""

    # --- fitting rounds (engine.py) --------------------------------------------------------------
    rounds: int = 3
    """fitting rounds (depth maps -> fusion -> coverage); each round anchors the next."""
    grow_steps: int = 4
    """fine voxels the fused surface may grow back per round where it leaves a mask pixel
    uncovered (restore_coverage)."""
    taubin_iterations: int = 6
    """Taubin smoothing iterations after extraction: remove the voxel ripples of marching cubes."""
    taubin_lam: float = 0.5
    """Taubin's smoothing factor (share of the umbrella step)."""
    taubin_mu: float = -0.53
    """Taubin's inflating factor (negative, |mu| > lam so that the shape does not shrink)."""
    min_component: float = 0.02
    """share of the faces under which a connected component is a floater and dropped."""

    # --- normals to depth (depth.py) -------------------------------------------------------------
    anchor_first: tuple = (2e-3, 1e-6)
    """anchor weights per pixel (relative to one neighbour equation) to the hull's depth tried in
    the first round, firmest first: firm keeps the hull's low frequencies (safe where an occluding
    contour goes undetected), all but free lets the normals alone shape each piece (removes the
    hull's phantom volume)."""
    anchor_later: tuple = (2e-2,)
    """anchor weights in later rounds, to the fused surface of the previous round."""
    iterative_anchor: float = 1e-2
    """median anchor weight from which a depth map is solved by conjugate gradients from its
    anchor instead of a factorisation (depth._solve_depth): well conditioned there, 3x faster,
    the same solution to 1e-10. A speed setting: the result does not depend on it."""
    iterative_max: int = 1000
    """CG iterations before the depth solve falls back to the factorisation."""
    looser_margin: float = 0.5
    """share of the firmer map's silhouette misfit that a looser anchor's map must stay under to
    replace it."""
    hull_touch_share: float = 0.85
    """share of a first-round map's pixels near its outline that lie at or behind the visual hull
    once the map is placed by touching it (depth.hull_touch_offset; below 1: the hull is known to
    a voxel and the map's shape to a few)."""
    hull_touch_band: float = 4.0
    """pixels from the mask's outline within which a map is held to touch the hull."""
    agreement_voxels: float = 6.0
    """fine voxels of depth difference between two views' maps at which their disagreement stops
    growing (agreement.py: larger differences are occlusions or contours, not misplacement);
    0 turns the first round's choice by agreement off (the silhouettes choose and place)."""
    agreement_facing: float = 0.5
    """cosine between a map point's normal and the direction to another view above which that
    view is expected to see the point (agreement.py)."""
    grazing: float = 0.25
    """|cos| between ray and normal below which a neighbour pair loses weight (quadratically)."""
    depth_jump: float = 0.02
    """log-depth step of the anchor between neighbours, beyond what the normals say, that marks
    an occluding contour: the pair is cut (orthographic: a depth step of this share of
    fit.depth.depth_unit)."""
    filled_anchor_confidence: float = 0.01
    """anchor weight (relative to 1 where the anchor hits) of mask pixels whose anchor is taken
    from the nearest anchored pixel."""
    no_normal_confidence: float = 0.2
    """fusion weight of a view without a normal map, whose depth is the mesh's own."""
    scale_samples: int = 4000
    """mask pixels per view that judge its depth scale against the other views' silhouettes."""
    scale_slack_pixels: float = 1.0
    """pixels outside a silhouette cone that the scale search forgives (masks are known to a
    pixel)."""
    scale_range: float = 0.1
    """largest log-depth offset (+-) the scale search tries (0.1: +-10%; orthographic: shifts of
    this share of fit.depth.depth_unit along the axis)."""
    scale_steps: int = 41
    """offsets tried, evenly spaced over [-scale_range, scale_range]."""
    scale_tolerance: float = 1.5
    """the smallest offset whose misfit is within this factor of the least is taken."""
    sample_seed: int = 0
    """seed of the scale search's pixel sample (fixed: a reconstruction is reproducible)."""

    # --- pieces of the first round's maps (pieces.py) --------------------------------------------
    piece_sweeps: int = 2
    """sweeps over the views in which each piece of a first-round map may move on its own
    (pieces.place_pieces); 0 turns the pieces off."""
    piece_crease_cos: float = 0.95
    """cosine between neighbouring pixels' normals under which the pieces' integration cuts the
    pair (about 18 degrees: creases and the rims of openings alike)."""
    piece_crease_reach: int = 1
    """pixels beyond each end of a neighbour pair whose normals the crease test also compares
    (depth._crease_cosines): a generator's blur spreads a crease over a few pixels; 0 compares
    the pair alone."""
    piece_min_share: float = 0.02
    """share of the image's pixels under which a piece stays where the chosen map puts it
    (smaller ones, a thin plate's edge seen edge-on, are too easily fooled)."""
    piece_search_voxels: int = 64
    """fine voxels of depth (+-) over which a piece is searched along its rays."""
    piece_outside: float = 0.02
    """share of a piece's points beyond the least that a searched offset may put outside the
    other views' silhouette cones."""
    piece_gain: float = 1.5
    """factor by which a piece's support at the best offset must beat its support in place for
    it to move (the first time; once moved, any gain)."""
    piece_min_support: float = 20.0
    """support (agreeing comparisons) that a piece's best offset must reach, whatever its support
    in place."""
    piece_samples: int = 2000
    """pixels of a piece that judge its offsets."""

    # --- fusion and coverage (fusion.py) ---------------------------------------------------------
    truncation_voxels: float = 3.0
    """half-width of the truncated SDF band, in fine voxels."""
    thin_voxels: float = 2.0
    """fine voxels: thickness of the slab that a wall seen from both sides becomes (fuse); 0 turns
    the thin-shell model off. On since the pieces (pieces.py) place the inside of an opening:
    with the walls seen from both sides at last, their mean was holes (docs/decisions.md,
    "Eleventh session"; the sixth session had it off, when those maps sat on the hull's
    closure)."""
    hull_prior_weight: float = 0.05
    """weight of the hull's SDF beside the views' cosine-weighted depths (it alone decides where
    no view observes)."""
    coverage_inset: float = 1.0
    """pixels inside a mask outline from which an uncovered pixel is restored."""
    empty_margin_voxels: float = 6.0
    """fine voxels in front of a view's depth map beyond which that view sees through a point
    (fusion.seen_through); 0 lets restore_coverage grow anywhere in the hull."""
    empty_views: int = 2
    """views that must see through a point for restore_coverage to leave it empty (one view's
    wrong map must not keep a carved thin part from growing back)."""
    coverage_block: int = 3
    """pixels per side of the blocks whose rays share one deepest hull depth."""

    # --- enhancement passes (engine.py, silhouettes.py) ------------------------------------------
    enhance_passes: int = 8
    """Nehab passes; before each the target normals are gathered afresh."""
    enhance_iterations: int = 3
    """Nehab iterations (direction updates) per pass."""
    fold_halvings: int = 3
    """times a folding step of the last pass is halved before it is dropped (undo_folds)."""
    relax_iterations: int = 4
    """tangential relaxation steps between two Nehab passes."""
    relax_step: float = 0.5
    """share of the tangential step to the neighbours' centroid per relaxation step."""
    silhouette_iterations: int = 1
    """rounds of pushing the mesh's outlines onto the masks' per Nehab pass."""
    contour_pixels: float = 1.0
    """pixels: a vertex this near the mesh's rendered outline is on it ..."""
    contour_sine: float = 0.7
    """... and its normal at least this near the image plane (sine to the ray)."""
    silhouette_max_pixels: float = 2.0
    """pixels: largest outline correction per round."""
    silhouette_spread: float = 1.0
    """Laplacian weight spreading the outline corrections to the contours' neighbours."""
    silhouette_screen: float = 0.1
    """per-vertex pull to zero displacement (with spread 1 the corrections decay over ~3 edges)."""


DEFAULT = FitConfig()
"""The default preset: the quality the benchmarks report."""

FAST = replace(DEFAULT, coarse_resolution=48, band_voxels=4, rounds=2, grow_steps=2,
               enhance_passes=4, enhance_iterations=2)
"""The fast preset: a coarser hull, fewer rounds and passes (about half the time)."""

HIGH = replace(DEFAULT, fine_factor=3, rounds=4, grow_steps=6)
"""The high preset: a finer lattice and one more round."""

PRESETS = {"fast": FAST, "default": DEFAULT, "high": HIGH}
"""The presets by name; the names are shared/options.PRESETS."""


def preset(name: str) -> FitConfig:
    """The FitConfig of a preset name; InputError naming the choices for an unknown one."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}", f"use one of {', '.join(PRESETS)}")
    return PRESETS[name]
