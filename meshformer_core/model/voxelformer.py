"""VoxelFormer: the dense 3D UNet that predicts the coarse near-surface occupancy, and the
bottleneck transformer it shares with SparseVoxelFormer.

The feature volume starts from one learnable token shared by all voxels. Each encoder level runs a
ResNet block, a projection-aware cross-attention into the views and a downsampling step (stride-2
convolution where the next level is coarser). At the bottleneck every voxel is a token of a
transformer (Fourier position encoding of its centre). The decoder mirrors the encoder with skip
connections (added) and ends in a 1x1 convolution to `out_channels` (the occupancy logit).
"""

import math

import torch
import torch.nn.functional as F
from torch import nn

from meshformer_core.model.config import UNetConfig
from meshformer_core.model.cross_attention import ProjectionAwareCrossAttention, ViewFeatures


def _groups(c: int) -> int:
    return math.gcd(c, 8)


def voxel_centres(resolution: int, center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
    """World centres (B, R^3, 3) of the voxels of the box center (B, 3) +- half (B,), x-major
    (matching a (R, R, R) volume indexed [x, y, z])."""
    t = (torch.arange(resolution, device=center.device, dtype=center.dtype) + 0.5) / resolution * 2 - 1
    grid = torch.stack(torch.meshgrid(t, t, t, indexing="ij"), -1).reshape(-1, 3)
    return center[:, None, :] + half[:, None, None] * grid[None]


class FourierPosition(nn.Module):
    """Unit-cube positions (N, 3) in [-1, 1] -> (N, width): sin/cos features, linearly mapped."""

    def __init__(self, width: int, frequencies: int = 8):
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(frequencies)) * math.pi, persistent=False)
        self.linear = nn.Linear(6 * frequencies, width)

    def forward(self, pos: torch.Tensor) -> torch.Tensor:
        angles = (pos[..., None] * self.freqs).flatten(-2)
        return self.linear(torch.cat([angles.sin(), angles.cos()], -1))


class TransformerBlock(nn.Module):
    """Pre-norm self-attention + MLP (ratio 4); (B, N, D) -> (B, N, D)."""

    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(width)
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)
        self.norm2 = nn.LayerNorm(width)
        self.mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.GELU(), nn.Linear(4 * width, width))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        qkv = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        x = x + self.proj(F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2]).transpose(1, 2).reshape(b, n, d))
        return x + self.mlp(self.norm2(x))


class BottleneckTransformer(nn.Module):
    """Voxel tokens (B, N, C) at unit-cube positions (B, N, 3) -> (B, N, C), residual: projected
    to the transformer width, position encoded, `layers` blocks, projected back."""

    def __init__(self, channels: int, width: int, layers: int, heads: int):
        super().__init__()
        self.proj_in = nn.Linear(channels, width)
        self.position = FourierPosition(width)
        self.blocks = nn.ModuleList([TransformerBlock(width, heads) for _ in range(layers)])
        self.norm = nn.LayerNorm(width)
        self.proj_out = nn.Linear(width, channels)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        h = self.proj_in(x) + self.position(pos)
        for block in self.blocks:
            h = block(h)
        return x + self.proj_out(self.norm(h))


class ResBlock3d(nn.Module):
    """GroupNorm-SiLU-Conv3d(3) twice with a residual (1x1 projection when channels change);
    (B, Cin, R, R, R) -> (B, Cout, R, R, R)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.norm1 = nn.GroupNorm(_groups(cin), cin)
        self.conv1 = nn.Conv3d(cin, cout, 3, padding=1)
        self.norm2 = nn.GroupNorm(_groups(cout), cout)
        self.conv2 = nn.Conv3d(cout, cout, 3, padding=1)
        self.skip = nn.Conv3d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x):
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(F.silu(self.norm2(h)))
        return self.skip(x) + h


class VoxelFormer(nn.Module):
    """Dense UNet over the coarse grid.

    forward(views, center (B, 3), half (B,)) -> (B, out_channels, R, R, R), R = resolutions[0],
    over the box center +- half (world units; voxel [x, y, z] indexing).
    """

    def __init__(self, cfg: UNetConfig, view_dim: int):
        super().__init__()
        self.cfg = cfg
        ch, res = cfg.channels, cfg.resolutions
        self.token = nn.Parameter(torch.randn(ch[0]) * 0.02)
        self.enc = nn.ModuleList([ResBlock3d(ch[max(i - 1, 0)], ch[i]) for i in range(len(ch))])
        self.attn = nn.ModuleList([ProjectionAwareCrossAttention(c, view_dim, cfg.attention_heads)
                                   for c in ch])
        self.down = nn.ModuleList([nn.Conv3d(ch[i], ch[i], 2, stride=2) if res[i + 1] < res[i]
                                   else nn.Identity() for i in range(len(ch) - 1)])
        self.bottleneck = BottleneckTransformer(ch[-1], cfg.transformer_width,
                                                cfg.transformer_layers, cfg.transformer_heads)
        self.up = nn.ModuleList([nn.ConvTranspose3d(ch[i + 1], ch[i], 2, stride=2) if res[i + 1] < res[i]
                                 else nn.Conv3d(ch[i + 1], ch[i], 1) for i in range(len(ch) - 1)])
        self.dec = nn.ModuleList([ResBlock3d(c, c) for c in ch[:-1]])
        self.out = nn.Sequential(nn.GroupNorm(_groups(ch[0]), ch[0]), nn.SiLU(),
                                 nn.Conv3d(ch[0], cfg.out_channels, 1))

    def _cross(self, i, x, views, center, half):
        b, c, r = x.shape[0], x.shape[1], x.shape[2]
        points = voxel_centres(r, center, half).reshape(-1, 3)
        batch = torch.arange(b, device=x.device).repeat_interleave(r ** 3)
        flat = x.reshape(b, c, -1).transpose(1, 2).reshape(-1, c)
        flat = self.attn[i](flat, points.to(flat.dtype), batch, views)
        return flat.reshape(b, r ** 3, c).transpose(1, 2).reshape(b, c, r, r, r)

    def forward(self, views: ViewFeatures, center: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        b, r0 = center.shape[0], self.cfg.resolutions[0]
        x = self.token.view(1, -1, 1, 1, 1).expand(b, -1, r0, r0, r0)
        skips = []
        for i in range(len(self.enc)):
            x = self._cross(i, self.enc[i](x), views, center, half)
            if i < len(self.down):
                skips.append(x)
                x = self.down[i](x)
        c, r = x.shape[1], x.shape[2]
        pos = voxel_centres(r, torch.zeros_like(center), torch.ones_like(half))
        tokens = self.bottleneck(x.reshape(b, c, -1).transpose(1, 2), pos.to(x.dtype))
        x = tokens.transpose(1, 2).reshape(b, c, r, r, r)
        for i in reversed(range(len(self.dec))):
            x = self.dec[i](self.up[i](x) + skips[i])
        return self.out(x)
