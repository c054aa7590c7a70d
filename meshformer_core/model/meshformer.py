"""MeshFormer assembled: ViT encoders -> VoxelFormer (coarse occupancy) -> subdivision ->
SparseVoxelFormer (fine sparse features) -> MLP heads (SDF, colour, normal).

Geometry: every sample has a world box center (3,) +- half; the coarse grid has
`cfg.coarse_res` voxels per side, the sparse features `cfg.fine_res`, and the SDF is sampled on the
lattice of `cfg.sdf_res` cells per side (`sdf_res + 1` points per side, point (i, j, k) at
``center - half + (i, j, k) * 2 half / sdf_res``), as extract.dual_marching_cubes expects.
"""

import torch
import torch.nn.functional as F
from torch import nn

from meshformer_core.model.config import ModelConfig
from meshformer_core.model.cross_attention import ViewFeatures
from meshformer_core.model.heads import FieldHeads
from meshformer_core.model.sparse_conv import SparseTensor, trilinear_gather, unique_coords
from meshformer_core.model.sparse_voxelformer import SparseVoxelFormer, child_voxels
from meshformer_core.model.vit import DinoViT
from meshformer_core.model.voxelformer import VoxelFormer


def sdf_lattice(fine_coords: torch.Tensor, factor: int, fine_res: int) -> torch.Tensor:
    """Unique SDF lattice points (K, 4) int64 (batch, i, j, k) at the corners of the
    factor^3 sub-cells of the fine voxels (N, 4)."""
    rng = torch.arange(factor + 1, device=fine_coords.device)
    corner = torch.stack(torch.meshgrid(rng, rng, rng, indexing="ij"), -1).reshape(-1, 3)
    pts = fine_coords[:, None, 1:] * factor + corner[None]
    batch = fine_coords[:, None, :1].expand(-1, len(corner), -1)
    return unique_coords(torch.cat([batch, pts], -1).reshape(-1, 4), fine_res * factor + 1)


class MeshFormer(nn.Module):
    """The network. Typical use (see train/ and inference.py):

    views = model.encode_views(rgb, normal, c2w, fov_x)     # rgb, normal (B, m, 3, H, W)
    occ_logits = model.coarse_occupancy(views, center, half)  # (B, R, R, R)
    feats = model.sparse_features(views, occupied, center, half)  # SparseTensor at fine_res
    f = model.query(feats, points, batch, center, half)      # (P, C) at world points
    model.heads.sdf(f), model.heads.colour(f), model.heads.normal(f)
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.rgb_encoder = DinoViT(cfg.vit)
        self.normal_encoder = DinoViT(cfg.vit) if cfg.separate_normal_encoder else None
        view_dim = 2 * cfg.vit.embed_dim + 6
        self.voxelformer = VoxelFormer(cfg.voxel, view_dim)
        self.sparse_voxelformer = SparseVoxelFormer(cfg.sparse, view_dim)
        self.heads = FieldHeads(cfg.sparse.out_channels, cfg.heads)

    def encode_views(self, rgb: torch.Tensor, normal: torch.Tensor, c2w: torch.Tensor,
                     fov_x: torch.Tensor, valid: torch.Tensor = None) -> ViewFeatures:
        """rgb (B, m, 3, H, W) in [0, 1] (composited on the background), normal (B, m, 3, H, W)
        unit world normals (zeros off the object), c2w (B, m, 4, 4), fov_x (B,) ->
        ViewFeatures (images resized to cfg.image_size)."""
        b, m = rgb.shape[:2]
        size = (self.cfg.image_size, self.cfg.image_size)
        flat_rgb = F.interpolate(rgb.flatten(0, 1), size=size, mode="bilinear", align_corners=False,
                                 antialias=True)
        flat_nrm = F.interpolate(normal.flatten(0, 1), size=size, mode="bilinear",
                                 align_corners=False, antialias=True)
        normal_encoder = self.normal_encoder or self.rgb_encoder
        feats = torch.cat([self.rgb_encoder(flat_rgb), normal_encoder(flat_nrm * 0.5 + 0.5)], 1)
        pixels = torch.cat([flat_rgb, flat_nrm], 1)
        if valid is None:
            valid = torch.ones(b, m, dtype=torch.bool, device=rgb.device)
        return ViewFeatures(feats.unflatten(0, (b, m)), pixels.unflatten(0, (b, m)),
                            c2w.to(feats.dtype), fov_x.to(feats.dtype), valid)

    def coarse_occupancy(self, views: ViewFeatures, center: torch.Tensor,
                         half: torch.Tensor) -> torch.Tensor:
        """Occupancy logits (B, R, R, R) of the near-surface coarse voxels."""
        return self.voxelformer(views, center, half)[:, 0]

    def sparse_features(self, views: ViewFeatures, occupied: torch.Tensor, center: torch.Tensor,
                        half: torch.Tensor) -> SparseTensor:
        """Fine sparse features over the occupied coarse voxels (B, R, R, R) bool, subdivided."""
        factor = self.cfg.fine_res // self.cfg.coarse_res
        return self.sparse_voxelformer(views, child_voxels(occupied, factor), center, half)

    def query(self, feats: SparseTensor, points: torch.Tensor, batch: torch.Tensor,
              center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        """Trilinear features (P, C) at world points (P, 3) of samples batch (P,)."""
        lattice = (points - (center[batch] - half[batch, None])) / (2 * half[batch, None]) * self.cfg.fine_res
        return trilinear_gather(feats, lattice.to(feats.feats.dtype), batch)

    def lattice_points(self, feats: SparseTensor, center: torch.Tensor, half: torch.Tensor):
        """The SDF lattice points of the sparse voxels: coords (K, 4) int64 (batch, i, j, k)
        and their world positions (K, 3)."""
        coords = sdf_lattice(feats.coords, self.cfg.sdf_factor, self.cfg.fine_res)
        b = coords[:, 0]
        step = 2 * half[b, None] / self.cfg.sdf_res
        return coords, center[b] - half[b, None] + coords[:, 1:].to(center.dtype) * step


def count_parameters(model: nn.Module) -> dict:
    """Parameter counts of the named parts and the total (trainable and frozen alike)."""
    parts = {name: sum(p.numel() for p in child.parameters())
             for name, child in model.named_children() if child is not None}
    parts["total"] = sum(p.numel() for p in model.parameters())
    return parts


def build_model(cfg: ModelConfig, device="cpu") -> MeshFormer:
    """The network of `cfg` on `device` (use "meta" to count parameters without memory)."""
    with torch.device(device):
        return MeshFormer(cfg)
