"""Projection-aware cross-attention (MeshFormer, Sec. 3.1).

Each voxel is projected into the m views; bilinear samples of the RGB and normal patch features
(f, g) and of the raw RGB and normal values (c, n) at the projection form m 2D features p_i. The
voxel feature v gives the query; v and the p_i give m + 1 keys and values; views the voxel falls
outside of (or behind) are masked out, the voxel's own token never is:

    v <- v + CrossAttention(Q = {v}, K = V = {p_i} + {v})
"""

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass
class ViewFeatures:
    """Encoded input views of a batch.

    feats (B, m, Cf, Hp, Wp): patch features (RGB feature ++ normal feature);
    pixels (B, m, 6, H, W): RGB in [0, 1] ++ world normals in [-1, 1];
    c2w (B, m, 4, 4) float32 camera-to-world; fov_x (B,) radians; valid (B, m) bool.
    """

    feats: torch.Tensor
    pixels: torch.Tensor
    c2w: torch.Tensor
    fov_x: torch.Tensor
    valid: torch.Tensor

    @property
    def dim(self) -> int:
        """Channels of one projected 2D feature p_i."""
        return self.feats.shape[2] + self.pixels.shape[2]


def project_points(points: torch.Tensor, c2w: torch.Tensor, fov_x: torch.Tensor, w: int, h: int):
    """World points (N, 3) seen by cameras c2w (N, m, 4, 4) with fov_x (N,) ->
    grid coordinates (N, m, 2) in [-1, 1] for `grid_sample` (align_corners=False) and
    in_view (N, m) bool (in front of the camera and inside the image)."""
    rot, eye = c2w[..., :3, :3], c2w[..., :3, 3]
    cam = torch.einsum("nmij,nmi->nmj", rot, points[:, None, :] - eye)  # R^T (p - eye)
    depth = -cam[..., 2]
    f = (w / 2.0) / torch.tan(fov_x / 2.0)[:, None]
    safe = torch.where(depth > 1e-6, depth, torch.ones_like(depth))
    x = w / 2.0 + f * cam[..., 0] / safe
    y = h / 2.0 - f * cam[..., 1] / safe
    grid = torch.stack([x / w * 2 - 1, y / h * 2 - 1], dim=-1)
    in_view = (depth > 1e-6) & (grid.abs() <= 1).all(-1)
    return grid, in_view


def sample_views(maps: list, views: ViewFeatures, points: torch.Tensor, batch: torch.Tensor):
    """Bilinear samples of per-view maps at the projections of points.

    maps: tensors (B, m, C_k, H_k, W_k) (any resolutions: the image spans [-1, 1] in each);
    points (N, 3) world, batch (N,) int64 -> samples [(N, m, C_k)] and valid (N, m) bool.
    """
    b_count, m = views.valid.shape
    h, w = views.pixels.shape[-2:]
    rows_all, samples, valid = [], [], []
    for b in range(b_count):
        rows = torch.nonzero(batch == b).squeeze(1)
        pts = points[rows]
        grid, in_view = project_points(pts, views.c2w[b].expand(len(pts), -1, -1, -1),
                                       views.fov_x[b].expand(len(pts)), w, h)
        g = grid.transpose(0, 1)[:, None].to(maps[0].dtype)  # (m, 1, n, 2)
        rows_all.append(rows)
        samples.append([F.grid_sample(x[b], g, mode="bilinear", align_corners=False)[:, :, 0]
                        .permute(2, 0, 1) for x in maps])  # (n, m, C_k)
        valid.append(in_view & views.valid[b][None])
    inverse = torch.argsort(torch.cat(rows_all))
    return ([torch.cat([s[k] for s in samples])[inverse] for k in range(len(maps))],
            torch.cat(valid)[inverse])


class ProjectionAwareCrossAttention(nn.Module):
    """v (N, C) at world points (N, 3) of batch (N,) -> v' (N, C), residual."""

    def __init__(self, dim: int, view_dim: int, heads: int):
        super().__init__()
        self.heads = heads if dim % heads == 0 else 1
        self.norm = nn.LayerNorm(dim)
        self.view_in = nn.Linear(view_dim, dim)  # maps p_i = (f, g, c, n) to the voxel width
        self.view_norm = nn.LayerNorm(dim)
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, v: torch.Tensor, points: torch.Tensor, batch: torch.Tensor,
                views: ViewFeatures) -> torch.Tensor:
        n, c = v.shape
        feats, pixels = views.feats.to(v.dtype), views.pixels.to(v.dtype)
        if n > pixels.shape[-1] * pixels.shape[-2]:
            # Many points: map the images to C channels first (a linear map commutes with
            # bilinear sampling), then sample C instead of Cf + 6 channels per point and view.
            cf = feats.shape[2]
            weight, bias = self.view_in.weight.to(v.dtype), self.view_in.bias.to(v.dtype)
            maps = [torch.einsum("bmchw,dc->bmdhw", feats, weight[:, :cf]),
                    torch.einsum("bmchw,dc->bmdhw", pixels, weight[:, cf:])]
            (f, px), valid = sample_views(maps, views, points, batch)
            p = f + px + bias
        else:
            (f, px), valid = sample_views([feats, pixels], views, points, batch)
            p = self.view_in(torch.cat([f, px], -1))
        vn = self.norm(v)
        tokens = torch.cat([vn[:, None], self.view_norm(p)], dim=1)
        d = c // self.heads
        q = self.q(vn).view(n, 1, self.heads, d).transpose(1, 2)  # (n, h, 1, d)
        k, val = self.kv(tokens).view(n, -1, 2, self.heads, d).permute(2, 0, 3, 1, 4)
        mask = torch.cat([valid.new_ones(n, 1), valid], dim=1)[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, val, attn_mask=mask)
        return v + self.out(out.transpose(1, 2).reshape(n, c))
