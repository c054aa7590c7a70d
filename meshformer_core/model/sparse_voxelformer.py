"""SparseVoxelFormer: the sparse 3D UNet over the occupied coarse voxels subdivided to the fine grid.

Same shape as VoxelFormer, on `SparseTensor`s: each encoder level a sparse ResNet block, a
projection-aware cross-attention and a stride-2 sparse convolution to the parents of the voxels
(where the next level is coarser); a transformer over the voxels of each sample at the bottleneck;
a decoder of transposed sparse convolutions back onto the encoder's voxel sets, skip connections
added, and a per-voxel linear map to the output feature (32 channels in the paper).
"""

import torch
import torch.nn.functional as F
from torch import nn

from meshformer_core.model.config import UNetConfig
from meshformer_core.model.cross_attention import ProjectionAwareCrossAttention, ViewFeatures
from meshformer_core.model.sparse_conv import (CoordinateSet, SparseDown, SparseLinear, SparseResBlock, SparseTensor, SparseUp, )
from meshformer_core.model.voxelformer import BottleneckTransformer


def child_voxels(occupancy: torch.Tensor, factor: int) -> torch.Tensor:
    """Fine voxel coordinates (N, 4) int64 (batch, x, y, z) of the occupied coarse voxels
    (B, R, R, R) bool, each split into factor^3 children."""
    coarse = torch.nonzero(occupancy)  # (n, 4)
    rng = torch.arange(factor, device=occupancy.device)
    child = torch.stack(torch.meshgrid(rng, rng, rng, indexing="ij"), -1).reshape(-1, 3)
    fine = coarse[:, None, 1:] * factor + child[None]
    batch = coarse[:, None, :1].expand(-1, len(child), -1)
    return torch.cat([batch, fine], -1).reshape(-1, 4)


def sparse_centres(cset: CoordinateSet, center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """World centres (N, 3) of the voxels of `cset` inside the boxes center (B, 3) +- half (B,)."""
    b = cset.coords[:, 0]
    unit = (cset.coords[:, 1:].to(center.dtype) + 0.5) / cset.resolution * 2 - 1
    return center[b] + half[b, None] * unit


class SparseVoxelFormer(nn.Module):
    """forward(views, coords (N, 4) at resolutions[0], center (B, 3), half (B,)) ->
    SparseTensor with feats (N, out_channels) on those voxels."""

    def __init__(self, cfg: UNetConfig, view_dim: int):
        super().__init__()
        self.cfg = cfg
        ch, res = cfg.channels, cfg.resolutions
        self.token = nn.Parameter(torch.randn(ch[0]) * 0.02)
        self.enc = nn.ModuleList([SparseResBlock(ch[max(i - 1, 0)], ch[i]) for i in range(len(ch))])
        self.attn = nn.ModuleList([ProjectionAwareCrossAttention(c, view_dim, cfg.attention_heads)
                                   for c in ch])
        self.coarser = [res[i + 1] < res[i] for i in range(len(ch) - 1)]
        self.down = nn.ModuleList([SparseDown(ch[i], ch[i]) if self.coarser[i] else nn.Identity()
                                   for i in range(len(ch) - 1)])
        self.bottleneck = BottleneckTransformer(ch[-1], cfg.transformer_width,
                                                cfg.transformer_layers, cfg.transformer_heads)
        self.up = nn.ModuleList([SparseUp(ch[i + 1], ch[i]) if self.coarser[i]
                                 else SparseLinear(ch[i + 1], ch[i]) for i in range(len(ch) - 1)])
        self.dec = nn.ModuleList([SparseResBlock(c, c) for c in ch[:-1]])
        self.out_norm = nn.LayerNorm(ch[0])
        self.out = nn.Linear(ch[0], cfg.out_channels)

    def _transformer(self, x: SparseTensor) -> SparseTensor:
        """The bottleneck transformer over the voxels of each sample separately."""
        batch = x.coords[:, 0]
        unit = (x.coords[:, 1:].to(x.feats.dtype) + 0.5) / x.resolution * 2 - 1
        rows_all, outs = [], []
        for b in torch.unique(batch).tolist():
            rows = torch.nonzero(batch == b).squeeze(1)
            rows_all.append(rows)
            outs.append(self.bottleneck(x.feats[rows][None], unit[rows][None])[0])
        return x.replace(torch.cat(outs)[torch.argsort(torch.cat(rows_all))])

    def forward(self, views: ViewFeatures, coords: torch.Tensor, center: torch.Tensor,
                half: torch.Tensor) -> SparseTensor:
        cset = CoordinateSet(coords, self.cfg.resolutions[0])
        x = SparseTensor(self.token[None].expand(len(coords), -1).to(center.dtype), cset)
        skips = []
        for i in range(len(self.enc)):
            x = self.enc[i](x)
            x = x.replace(self.attn[i](x.feats, sparse_centres(x.cset, center, half).to(x.feats.dtype),
                                       x.coords[:, 0], views))
            if i < len(self.down):
                skips.append(x)
                x = self.down[i](x)
        x = self._transformer(x)
        for i in reversed(range(len(self.dec))):
            up = self.up[i](x, skips[i].cset) if self.coarser[i] else self.up[i](x)
            x = self.dec[i](up.replace(up.feats + skips[i].feats))
        return x.replace(self.out(F.silu(self.out_norm(x.feats))))
