"""Sparse 3D convolution in pure PyTorch: hashed coordinates, then gather / matmul / scatter.

A `SparseTensor` holds features at a set of voxels of a cubic lattice of `resolution` cells per
side, for a batch of samples: coords (N, 4) int64 rows (batch, x, y, z). Neighbour lookups hash each
voxel to one int64 key and search the sorted keys (`torch.searchsorted`), so the same code runs
on CPU and CUDA without any extension. Kernel maps are cached on the tensor's `CoordinateSet`,
which all layers at one resolution share.
"""

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn


def unique_coords(coords: torch.Tensor, resolution: int) -> torch.Tensor:
    """Unique rows of coords (N, 4) int64 (batch, x, y, z) with 0 <= x, y, z < resolution, sorted
    by (batch, x, y, z); via one int64 key per row (torch.unique(dim=0) is slow on CPU)."""
    r = resolution
    keys = torch.unique(((coords[:, 0] * r + coords[:, 1]) * r + coords[:, 2]) * r + coords[:, 3])
    return torch.stack([keys // r ** 3, keys // r ** 2 % r, keys // r % r, keys % r], 1)


class CoordinateSet:
    """Voxel coordinates (N, 4) int64 (batch, x, y, z) at `resolution`, with a hash index and a
    cache of kernel maps."""

    def __init__(self, coords: torch.Tensor, resolution: int):
        self.coords = coords
        self.resolution = resolution
        keys = self.key(coords)
        self.sorted_keys, self.order = torch.sort(keys)
        self.cache = {}

    def key(self, coords: torch.Tensor) -> torch.Tensor:
        """int64 hash of coordinates (..., 4); only meaningful for in-range coordinates."""
        r = self.resolution
        return ((coords[..., 0] * r + coords[..., 1]) * r + coords[..., 2]) * r + coords[..., 3]

    def lookup(self, coords: torch.Tensor) -> torch.Tensor:
        """Row of each query (..., 4) in this set, or -1 (absent or out of the lattice)."""
        xyz = coords[..., 1:]
        inside = ((xyz >= 0) & (xyz < self.resolution)).all(-1)
        keys = self.key(coords.clamp(min=0))
        if len(self.sorted_keys) == 0:
            return torch.full(keys.shape, -1, dtype=torch.long, device=coords.device)
        pos = torch.searchsorted(self.sorted_keys, keys).clamp(max=len(self.sorted_keys) - 1)
        found = inside & (self.sorted_keys[pos] == keys)
        return torch.where(found, self.order[pos], torch.full_like(pos, -1))

    def neighbour_map(self, kernel: int):
        """Submanifold kernel map: list over the kernel^3 offsets of (out_rows, in_rows)."""
        name = ("sub", kernel)
        if name not in self.cache:
            half = kernel // 2
            rng = torch.arange(-half, kernel - half, device=self.coords.device)
            offsets = torch.stack(torch.meshgrid(rng, rng, rng, indexing="ij"), -1).reshape(-1, 3)
            shifts = torch.cat([offsets.new_zeros(len(offsets), 1), offsets], 1)
            pairs = []
            for o in range(len(shifts)):
                rows = self.lookup(self.coords + shifts[o])
                hit = torch.nonzero(rows >= 0).squeeze(1)
                pairs.append((hit, rows[hit]))
            self.cache[name] = pairs
        return self.cache[name]

    def coarser(self) -> "CoordinateSet":
        """The set at half the resolution (parents of these voxels), cached."""
        if "coarser" not in self.cache:
            parent = torch.cat([self.coords[:, :1], self.coords[:, 1:] // 2], 1)
            self.cache["coarser"] = CoordinateSet(unique_coords(parent, self.resolution // 2),
                                                   self.resolution // 2)
        return self.cache["coarser"]

    def parent_map(self, coarse: "CoordinateSet"):
        """For each voxel: (parent row in `coarse` (N,), child offset id 0..7 (N,)), cached."""
        if "parent" not in self.cache:
            parent = torch.cat([self.coords[:, :1], self.coords[:, 1:] // 2], 1)
            bits = self.coords[:, 1:] % 2
            child = bits[:, 0] * 4 + bits[:, 1] * 2 + bits[:, 2]
            self.cache["parent"] = (coarse.lookup(parent), child)
        return self.cache["parent"]


@dataclass
class SparseTensor:
    """Features (N, C) at the voxels of `cset` (coords (N, 4))."""

    feats: torch.Tensor
    cset: CoordinateSet = field(repr=False)

    @property
    def coords(self) -> torch.Tensor:
        return self.cset.coords

    @property
    def resolution(self) -> int:
        return self.cset.resolution

    def replace(self, feats: torch.Tensor) -> "SparseTensor":
        return SparseTensor(feats, self.cset)


class SparseConv3d(nn.Module):
    """Submanifold sparse convolution (outputs at the input voxels), kernel k^3.

    (N, Cin) -> (N, Cout): out[i] = b + sum_offsets W[o] x[neighbour_o(i)], computed per offset as
    a gather, a matmul and a scatter-add (index_add_).
    """

    def __init__(self, cin: int, cout: int, kernel: int = 3):
        super().__init__()
        self.kernel = kernel
        self.weight = nn.Parameter(torch.empty(kernel ** 3, cin, cout))
        self.bias = nn.Parameter(torch.zeros(cout))
        nn.init.normal_(self.weight, std=(2.0 / (cin * kernel ** 3)) ** 0.5)

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = x.feats.new_zeros(len(x.feats), self.weight.shape[2]) + self.bias
        for o, (out_rows, in_rows) in enumerate(x.cset.neighbour_map(self.kernel)):
            if len(out_rows):
                out = out.index_add(0, out_rows, (x.feats[in_rows] @ self.weight[o]).to(out.dtype))
        return x.replace(out)


class SparseDown(nn.Module):
    """Stride-2 sparse convolution, kernel 2^3: (N, Cin) at R -> (N', Cout) at R/2 over the
    parents of the input voxels."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(8, cin, cout))
        self.bias = nn.Parameter(torch.zeros(cout))
        nn.init.normal_(self.weight, std=(2.0 / (cin * 8)) ** 0.5)

    def forward(self, x: SparseTensor) -> SparseTensor:
        coarse = x.cset.coarser()
        parent, child = x.cset.parent_map(coarse)
        out = x.feats.new_zeros(len(coarse.coords), self.weight.shape[2]) + self.bias
        for c in range(8):
            rows = torch.nonzero(child == c).squeeze(1)
            if len(rows):
                out = out.index_add(0, parent[rows], (x.feats[rows] @ self.weight[c]).to(out.dtype))
        return SparseTensor(out, coarse)


class SparseUp(nn.Module):
    """Transposed stride-2 convolution onto a known finer set: (N', Cin) at R/2 -> (N, Cout) at R,
    each child taking W[child offset] times its parent's feature."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(8, cin, cout))
        self.bias = nn.Parameter(torch.zeros(cout))
        nn.init.normal_(self.weight, std=(1.0 / cin) ** 0.5)

    def forward(self, x: SparseTensor, fine: CoordinateSet) -> SparseTensor:
        parent, child = fine.parent_map(x.cset)
        src = x.feats[parent]  # (N, Cin)
        rows_all, outs = [], []
        for c in range(8):
            rows = torch.nonzero(child == c).squeeze(1)
            rows_all.append(rows)
            outs.append(src[rows] @ self.weight[c])
        out = torch.cat(outs)[torch.argsort(torch.cat(rows_all))]
        return SparseTensor(out + self.bias.to(out.dtype), fine)


class SparseLinear(nn.Module):
    """Per-voxel linear map (N, Cin) -> (N, Cout)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.linear = nn.Linear(cin, cout)

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.replace(self.linear(x.feats))


class SparseResBlock(nn.Module):
    """LayerNorm-SiLU-conv3 twice with a residual (1x1 projection when channels change)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(cin)
        self.conv1 = SparseConv3d(cin, cout)
        self.norm2 = nn.LayerNorm(cout)
        self.conv2 = SparseConv3d(cout, cout)
        self.skip = nn.Linear(cin, cout) if cin != cout else nn.Identity()

    def forward(self, x: SparseTensor) -> SparseTensor:
        h = self.conv1(x.replace(F.silu(self.norm1(x.feats))))
        h = self.conv2(h.replace(F.silu(self.norm2(h.feats))))
        return x.replace(self.skip(x.feats) + h.feats)


def trilinear_gather(x: SparseTensor, points: torch.Tensor, batch: torch.Tensor) -> torch.Tensor:
    """Trilinear interpolation of sparse features at continuous points.

    points (P, 3) in lattice units (voxel (i, j, k) has its centre at (i + 0.5, j + 0.5, k + 0.5)),
    batch (P,) int64 -> (P, C). Absent neighbours drop out and the remaining weights are
    renormalised; a point with no present neighbour gets zeros.
    """
    base = torch.floor(points - 0.5)
    frac = points - 0.5 - base
    base = base.long()
    out = x.feats.new_zeros(len(points), x.feats.shape[1])
    total = points.new_zeros(len(points))
    for k in range(8):
        bits = torch.tensor([(k >> 2) & 1, (k >> 1) & 1, k & 1], device=points.device)
        weight = torch.prod(torch.where(bits.bool(), frac, 1 - frac), dim=1)
        rows = x.cset.lookup(torch.cat([batch[:, None], base + bits], 1))
        present = rows >= 0
        weight = weight * present
        out = out + weight[:, None] * x.feats[rows.clamp(min=0)]
        total = total + weight
    return out / total.clamp(min=1e-8)[:, None]
