"""The `network` engine: trained weights -> SDF on the sparse lattice -> dual marching cubes mesh,
with per-vertex normals and colours from the MLPs, the geometry enhancement driven by the normal
MLP, and texture bakers that query the MLPs.

Entry point for pipeline.py:

    run_network(views, weights_path, progress=None, refine_with_fit=False,
                enhance_strength=ENHANCE_STRENGTH, texture_size=TEXTURE_SIZE,
                device=None) -> EngineResult

views is a ViewSet; the EngineResult (engines.py) has the vertices (n, 3) float64 world and faces
(m, 3) int64, bakers that query the MLPs (a mesh with UVs -> (S, S, 3) uint8 maps,
S = texture_size) and the timings. progress(stage, fraction, message) sees "coarse", "fine",
"extract", "enhance".
"""

import time
from dataclasses import dataclass

import numpy as np
import torch

from meshformer_core.engines import EngineResult
from meshformer_core.geometry.cameras import scene_bounds
from meshformer_core.geometry.extract import sparse_dual_marching_cubes
from meshformer_core.model.config import ModelConfig
from meshformer_core.model.meshformer import MeshFormer, build_model
from meshformer_core.model.sparse_conv import SparseTensor
from meshformer_core.shared.errors import InputError
from meshformer_core.shared.options import ENHANCE_STRENGTH, TEXTURE_SIZE

QUERY_CHUNK = 65536  # points per MLP query batch


def load_network(weights_path: str, device="cpu") -> MeshFormer:
    """The network of a checkpoint written by `meshformer train` (eval mode)."""
    try:
        # A corrupt or foreign file can make unpickling raise almost anything: all of it means
        # "not one of our checkpoints".
        state = torch.load(weights_path, map_location="cpu", weights_only=False)
        cfg = ModelConfig.from_dict(state["model_config"])
        cfg.vit.weights = None  # the checkpoint holds the trained ViT
        model = build_model(cfg)
        model.load_state_dict(state["model"])
    except Exception as error:
        raise InputError(f"{weights_path} is not a MeshFormer checkpoint "
                         f"({type(error).__name__}: {error})",
                         "pass the checkpoint.pt written by `meshformer train`") from error
    return model.to(device).eval()


def view_inputs(views, device="cpu") -> dict:
    """Network inputs (batch of one) of a ViewSet: rgb composited on white, world normals (zeros
    off the mask), cameras, and the box: the cameras' scene bounds (centre, radius = half-side).
    The network's projection is a pinhole shared by the views: orthographic frames, or frames of
    different fields of view, raise InputError."""
    if np.isnan(views.fov_x).any() or np.ptp(views.fov_x) > 1e-9:
        raise InputError("the network engine takes perspective views sharing one field of view",
                         "use --engine fit for orthographic or mixed views")
    mask = views.mask[..., None]
    rgb = np.where(mask, views.rgb, 1.0).astype(np.float32)
    normal = np.where(mask & views.has_normal[:, None, None, None], views.normal, 0.0).astype(np.float32)
    center, radius = scene_bounds(views.cameras())
    t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)[None]  # noqa: E731
    return {"rgb": t(rgb).permute(0, 1, 4, 2, 3), "normal": t(normal).permute(0, 1, 4, 2, 3),
            "c2w": t(views.c2w), "fov_x": t(views.fov_x[0]), "center": t(center),
            "half": t(radius), "valid": torch.ones(1, views.n, dtype=torch.bool, device=device)}


@dataclass
class NetworkGeometry:
    """The network's output for one object: mesh vertices (n, 3) float64 world and faces (m, 3)
    int64, plus what is needed to query the colour and normal MLPs anywhere near the surface."""

    vertices: np.ndarray
    faces: np.ndarray
    model: MeshFormer
    feats: SparseTensor
    center: torch.Tensor
    half: torch.Tensor

    @torch.no_grad()
    def _query(self, points: np.ndarray, head) -> np.ndarray:
        out = []
        device = self.center.device
        for start in range(0, len(points), QUERY_CHUNK):
            p = torch.as_tensor(points[start:start + QUERY_CHUNK], dtype=torch.float32, device=device)
            batch = torch.zeros(len(p), dtype=torch.long, device=device)
            out.append(head(self.model.query(self.feats, p, batch, self.center, self.half)).float().cpu())
        return torch.cat(out).numpy().astype(np.float64) if out else np.zeros((0, 3))

    def colour(self, points: np.ndarray) -> np.ndarray:
        """sRGB colours (k, 3) in [0, 1] of the colour MLP at world points (k, 3)."""
        return self._query(np.asarray(points, dtype=np.float64), self.model.heads.colour)

    def normal(self, points: np.ndarray) -> np.ndarray:
        """Unit world normals (k, 3) of the normal MLP at world points (k, 3)."""
        return self._query(np.asarray(points, dtype=np.float64), self.model.heads.normal)


@torch.no_grad()
def predict(model: MeshFormer, inputs: dict, threshold=None, progress=None) -> NetworkGeometry:
    """Feed-forward reconstruction of one object from `view_inputs`-style tensors."""
    cfg = model.cfg
    threshold = cfg.occupancy_threshold if threshold is None else threshold
    center, half = inputs["center"], inputs["half"]
    if progress:
        progress("coarse", 0.0, "encoding views, coarse occupancy")
    views = model.encode_views(inputs["rgb"], inputs["normal"], inputs["c2w"], inputs["fov_x"],
                               inputs.get("valid"))
    occupied = torch.sigmoid(model.coarse_occupancy(views, center, half)) > threshold
    if not occupied.any():
        raise InputError("the network found no surface in these views (empty coarse occupancy)",
                         "check that the object is centred in the views, or use --engine fit")
    if progress:
        progress("fine", 0.0, f"sparse features over {int(occupied.sum())} coarse voxels")
    feats = model.sparse_features(views, occupied, center, half)
    lattice, points = model.lattice_points(feats, center, half)
    sdf = torch.cat([model.heads.sdf(model.query(feats, points[s:s + QUERY_CHUNK],
                                                 lattice[s:s + QUERY_CHUNK, 0], center, half))
                     for s in range(0, len(points), QUERY_CHUNK)]).float()
    if progress:
        progress("extract", 0.0, "dual marching cubes")
    origin = (center[0] - half[0]).cpu().numpy().astype(np.float64)
    vertices, faces = sparse_dual_marching_cubes(lattice[:, 1:].cpu().numpy(), sdf.cpu().numpy(),
                                                 origin, float(2 * half[0]) / cfg.sdf_res)
    return NetworkGeometry(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64),
                           model, feats, center, half)


def _bake_colour(mesh, colour_fn, size: int) -> np.ndarray:
    """Colour map (size, size, 3) uint8 of a mesh with UVs from colour_fn at the texel points;
    uncovered texels take their nearest covered texel's colour (seam padding)."""
    from meshformer_core.texture.bake import fill_outside, texels

    surface = texels(mesh, size)
    colour = np.round(np.clip(colour_fn(surface.points), 0, 1) * 255).astype(np.uint8)
    return fill_outside(colour, surface.rows, surface.cols, size)


def run_network(views, weights_path: str, progress=None, refine_with_fit: bool = False,
                enhance_strength: float = ENHANCE_STRENGTH, texture_size: int = TEXTURE_SIZE,
                device=None) -> EngineResult:
    """The network engine end to end up to the mesh (see the module docstring).

    enhance_strength in [0, 1] is 1 - the Nehab position weight; 0 skips the enhancement. With
    refine_with_fit the enhancement's target normals are the views' own normal maps (visibility
    aware, enhance.gather_target_normals) where a view sees the vertex, the normal MLP's elsewhere.
    """
    from meshformer_core import enhance
    from meshformer_core.texture import bake

    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    timings, started = {}, time.perf_counter()
    model = load_network(weights_path, device)
    geometry = predict(model, view_inputs(views, device), progress=progress)
    timings["network"] = time.perf_counter() - started
    if len(geometry.faces) == 0:
        raise InputError("the network's SDF has no zero crossing (empty mesh)",
                         "use --engine fit, or weights trained longer")
    vertices = geometry.vertices
    if enhance_strength > 0:
        started = time.perf_counter()
        if progress:
            progress("enhance", 0.0, "Nehab position-normal combination")
        targets = geometry.normal(vertices)
        weights = None
        if refine_with_fit:
            seen, seen_w = enhance.gather_target_normals(vertices, geometry.faces, views)
            targets = np.where((seen_w > 0)[:, None], seen, targets)
            weights = np.where(seen_w > 0, seen_w, 1.0)
        vertices = enhance.combine_positions_normals(vertices, geometry.faces, targets, weights,
                                                     lam=max(1.0 - enhance_strength, 1e-3))
        timings["enhance"] = time.perf_counter() - started
    return EngineResult(
        vertices, geometry.faces, timings,
        bake_albedo=lambda mesh: _bake_colour(mesh, geometry.colour, texture_size),
        bake_normal_map=lambda mesh: bake.bake_normal_map(mesh, size=texture_size,
                                                          normal_fn=geometry.normal))
