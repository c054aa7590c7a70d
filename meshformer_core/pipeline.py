"""The main job end to end: a view set in, an enhanced UV-textured mesh and its files out.

Stages (protocol.RECONSTRUCT_STAGES): load, coarse, fine, extract, enhance (the geometry engine),
then decimate (with a face budget, Options.target_faces), uv, bake, export here. Under a face
budget the normal map is baked from the full-resolution surface's normals (the detail the
decimation took away), not from the views. Every stage's wall time goes into report.json.
"""

import os
import time
from dataclasses import asdict, dataclass
from typing import Optional

import numpy as np

from meshformer_core.engines import EngineResult
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared import options as defaults
from meshformer_core.shared.errors import InputError


UV_FACE_LIMIT = 20_000
"""faces: without a face budget, a mesh with more faces is decimated to this many before UV and
baking (the normal map keeps the full surface's detail). xatlas' cost grows much faster than the
face count: 20k faces unwrap in ~1.5 s of CPU, 82k took over 110 s (docs/decisions.md, Sixth
session: face budget and UV speed)."""


BUDGET_SLACK = 1.05
"""a decimation that ends above this times the face budget is reported as a warning."""


@dataclass
class Options:
    """Settings of `reconstruct` (the CLI's flags)."""

    preset: str = defaults.DEFAULT_PRESET   # one of shared/options.PRESETS
    engine: str = defaults.DEFAULT_ENGINE   # one of shared/options.ENGINES
    weights: Optional[str] = None           # checkpoint for the network engines
    texture_size: int = defaults.TEXTURE_SIZE
    enhance: bool = True
    enhance_strength: float = defaults.ENHANCE_STRENGTH  # normal term; position weight 1 - it
    target_faces: int = 0             # face budget: decimate to about this many faces (0: only
                                      # meshes above UV_FACE_LIMIT, to that limit)


class _StageClock:
    """Wall time of each stage, in the order the stages ran."""

    def __init__(self):
        self.seconds = {}
        self._stage, self._start = None, 0.0

    def start(self, stage: str) -> None:
        self.stop()
        self._stage, self._start = stage, time.perf_counter()

    def stop(self) -> None:
        if self._stage is not None:
            self.seconds[self._stage] = self.seconds.get(self._stage, 0.0) + \
                time.perf_counter() - self._start
            self._stage = None

    def add(self, seconds: dict) -> None:
        for stage, value in seconds.items():
            self.seconds[stage] = self.seconds.get(stage, 0.0) + float(value)


def _check_writable(out_dir: str) -> None:
    parent = os.path.dirname(os.path.abspath(out_dir)) or "."
    while not os.path.exists(parent):  # the output folder's parents are created on success
        parent = os.path.dirname(parent)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write the output folder {out_dir}: {parent} is not writable",
                         "choose another output folder (-o) or fix its permissions")


def _view_warnings(views) -> list:
    """Warnings about the input views: their cameras (viewset.camera_warnings), missing normals."""
    from meshformer_core.formats.viewset import camera_warnings

    warnings = camera_warnings(views)
    missing = [name for name, has in zip(views.names, views.has_normal) if not has]
    if missing:
        warnings.append(f"{len(missing)} of {views.n} frames have no normal map "
                        f"({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}): geometry "
                        "there comes from the masks alone and is less detailed")
    return warnings


def _geometry(views, options: Options, progress) -> EngineResult:
    """The engine's mesh, timings, warnings and (network) bakers."""
    if options.engine == "fit":
        from meshformer_core.fit import config, engine
        return engine.fit_geometry(views, config.preset(options.preset), progress=progress,
                                   enhance_strength=options.enhance_strength if options.enhance
                                   else 0.0)
    if not options.weights:
        raise InputError(f"engine '{options.engine}' needs trained weights",
                         "pass --weights CHECKPOINT (made by `meshformer train`), or use --engine fit")
    if not os.path.isfile(options.weights):
        raise InputError(f"weights file not found: {options.weights}",
                         "check the path, or use --engine fit, which needs no weights")
    from meshformer_core import inference
    return inference.run_network(views, options.weights, progress=progress,
                                 refine_with_fit=options.engine == "network+fit",
                                 texture_size=options.texture_size,
                                 enhance_strength=options.enhance_strength if options.enhance
                                 else 0.0)


def reconstruct(views, out_dir: str, options: Options, reporter) -> dict:
    """Reconstruct `views` (a views.ViewSet) into `out_dir`; returns the absolute paths written
    (glb, obj, mtl, albedo, normal, report). Nothing is left in `out_dir` on failure."""
    from meshformer_core.formats import output
    from meshformer_core.texture import bake, uv

    _check_writable(out_dir)
    clock = _StageClock()
    started = time.perf_counter()
    warnings = _view_warnings(views)
    for warning in warnings:
        reporter.warning(warning)

    geometry = _geometry(views, options, reporter.progress)
    clock.add(geometry.timings)
    warnings += geometry.warnings

    if geometry.views is not None:
        views = geometry.views
    source_normals = None
    vertices, faces = geometry.vertices, geometry.faces
    budget = options.target_faces or UV_FACE_LIMIT
    if budget < len(faces):
        from meshformer_core.geometry import decimate
        clock.start("decimate")
        reporter.progress("decimate", 0.0, f"{len(faces)} -> {budget} faces")
        # The full surface's normals go into the normal map of the decimated one.
        source_normals = decimate.SourceNormals(vertices, faces)
        vertices, faces = decimate.decimate(vertices, faces, budget)
        if len(faces) > BUDGET_SLACK * budget:
            warnings.append(f"the face budget was not reached: {len(faces)} faces for "
                            f"{budget} asked (further collapses would fold the surface or move "
                            "it off its shape)")

    clock.start("uv")
    reporter.progress("uv", 0.0, "unwrapping")
    vertices, faces, uvs, _ = uv.unwrap(vertices, faces)
    mesh = Mesh(vertices, faces, uv=uvs)

    clock.start("bake")
    reporter.progress("bake", 0.0, "where the views see the texels")
    # Both maps are baked from the same texels and the same per-view visibility.
    viewed = None if geometry.bake_albedo and geometry.bake_normal_map else \
        bake.view_texels(mesh, views, options.texture_size)
    reporter.progress("bake", 0.25, "colour map")
    mesh.albedo = geometry.bake_albedo(mesh) if geometry.bake_albedo else \
        bake.bake_albedo(mesh, views, size=options.texture_size, viewed=viewed)
    reporter.progress("bake", 0.5, "normal map")
    if geometry.bake_normal_map:
        mesh.normal_map = geometry.bake_normal_map(mesh)
    else:
        # A decimated mesh's texels no view sees take the full surface's normals, not its own.
        mesh.normal_map = bake.bake_normal_map(mesh, views=views, size=options.texture_size,
                                               normal_fn=source_normals, viewed=viewed)

    clock.start("export")
    reporter.progress("export", 0.0, "writing files")
    clock.stop()
    report = {
        "settings": asdict(options),
        "input": {"frames": views.n, "width": views.w, "height": views.h,
                  "cameras": [{"model": c.model, "fov_x_deg": float(np.degrees(c.fov_x))}
                              if c.fov_x is not None else
                              {"model": c.model, "ortho_scale": c.ortho_scale}
                              for c in views.cameras()]},
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "faces_before_budget": int(len(geometry.faces)),
        "timings_s": {k: round(v, 3) for k, v in clock.seconds.items()},
        "warnings": warnings,
    }
    report["timings_s"]["total"] = round(time.perf_counter() - started, 3)
    outputs = output.write_outputs(mesh, out_dir, report)
    reporter.progress("export", 1.0, "done")
    return outputs


def _subdivide_with_uv(mesh: Mesh, times: int) -> Mesh:
    """Midpoint subdivision that carries UVs along (enhance's --subdivide): the UVs ride as two
    extra coordinates, since a midpoint is a midpoint in every coordinate."""
    from meshformer_core.geometry.meshops import subdivide_midpoint

    if times <= 0:
        return mesh
    carried = mesh.vertices if mesh.uv is None else np.hstack([mesh.vertices, mesh.uv])
    carried, faces = subdivide_midpoint(carried, mesh.faces, times)
    return mesh.copy(vertices=carried[:, :3], faces=faces,
                     uv=None if mesh.uv is None else carried[:, 3:], vertex_normals=None,
                     vertex_colors=None)


def _welded_solve(mesh: Mesh, targets, weights, lam, iterations) -> np.ndarray:
    """The Nehab solve on the mesh with its UV-seam copies joined (solved apart, the copies would
    drift apart and tear the seams); returns (n, 3) positions for the unwelded vertices."""
    from meshformer_core import enhance
    from meshformer_core.geometry.meshops import weld

    welded = weld(mesh.vertices)
    count = int(welded.max()) + 1
    positions = np.zeros((count, 3))
    positions[welded] = mesh.vertices
    weights = np.ones(len(welded)) if weights is None else np.asarray(weights, np.float64)
    summed = np.stack([np.bincount(welded, weights * targets[:, c], count) for c in range(3)], 1)
    joined_weights = np.bincount(welded, weights, count) / np.bincount(welded, minlength=count)
    joined_targets = summed / np.maximum(np.linalg.norm(summed, axis=1, keepdims=True), 1e-12)
    solved = enhance.combine_positions_normals(positions, welded[mesh.faces], joined_targets,
                                               joined_weights, lam=lam, iterations=iterations)
    return solved[welded]


def enhance_file(mesh_path: str, out_path: str, views_dir=None, normal_map=False,
                 vertex_normals=False, lam=0.1, iterations=3, subdivide=0, reporter=None) -> dict:
    """`meshformer enhance`: the Nehab solve on a mesh file with target normals from a view set,
    the mesh's own normal map, or its stored vertex normals; materials and UVs survive."""
    from meshformer_core import enhance
    from meshformer_core.formats import mesh_io
    from meshformer_core.texture import bake

    if not 0.0 < lam < 1.0:
        raise InputError(f"--lam must be between 0 and 1 (got {lam})",
                         "0.1 trusts the normals, 0.9 keeps the positions")
    if os.path.splitext(out_path)[1].lower() not in (".glb", ".obj", ".ply"):
        raise InputError(f"unsupported output format: {out_path}", "use .glb, .obj or .ply")
    _check_writable(out_path)
    reporter.progress("load", 0.0, "reading mesh")
    mesh = mesh_io.load_mesh(mesh_path)
    if vertex_normals and mesh.vertex_normals is None:
        raise InputError(f"{mesh_path} stores no vertex normals",
                         "use --views DIR or --normal-map, or a file with normals (PLY nx/ny/nz)")
    if normal_map and (mesh.normal_map is None or mesh.uv is None):
        raise InputError(f"{mesh_path} has no normal map with UVs",
                         "use --views DIR, or a mesh whose material has a normal texture")
    if vertex_normals and subdivide:
        raise InputError("--subdivide cannot be combined with --vertex-normals",
                         "the stored normals belong to the original vertices")

    reporter.progress("enhance", 0.0, "preparing targets")
    mesh = _subdivide_with_uv(mesh, subdivide)
    weights = None
    if views_dir:
        from meshformer_core.formats import viewset as views_io
        targets, weights = enhance.gather_target_normals(mesh.vertices, mesh.faces,
                                                         views_io.load_view_set(views_dir))
    elif normal_map:
        targets = bake.decode_normal_map(mesh)
    else:
        targets = mesh.vertex_normals
    reporter.progress("enhance", 0.3, "solving")
    before = mesh.vertices
    enhanced = _welded_solve(mesh, targets, weights, lam, iterations)
    # The stored normals now belong to the old surface; the shading comes from the new one (and,
    # with --normal-map, from the normal map, which must not be applied twice).
    mesh = mesh.copy(vertices=enhanced, vertex_normals=None)
    reporter.progress("export", 0.0, "writing mesh")
    mesh_io.save_mesh(mesh, out_path)
    moved = np.linalg.norm(enhanced - before, axis=1)
    return {"mesh": os.path.abspath(out_path), "vertices": int(len(enhanced)),
            "mean_displacement": float(moved.mean()), "max_displacement": float(moved.max())}
