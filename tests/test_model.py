"""The network's parts (issue 4): shapes through every module, sparse convolution against dense
convolution, the paper config's parameter count, and DINOv2-layout weight loading."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from meshformer_core.model.config import ViTConfig, get_config
from meshformer_core.model.cross_attention import ProjectionAwareCrossAttention, ViewFeatures
from meshformer_core.model.heads import FieldHeads
from meshformer_core.model.meshformer import build_model, count_parameters
from meshformer_core.model.sparse_conv import (
    CoordinateSet,
    SparseConv3d,
    SparseDown,
    SparseTensor,
    SparseUp,
    trilinear_gather,
)
from meshformer_core.model.sparse_voxelformer import SparseVoxelFormer, child_voxels
from meshformer_core.model.vit import DinoViT
from meshformer_core.model.voxelformer import VoxelFormer
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

torch.set_num_threads(1)


def _dense_coords(r: int, batch: int = 1) -> torch.Tensor:
    g = torch.stack(torch.meshgrid(*[torch.arange(r)] * 3, indexing="ij"), -1).reshape(-1, 3)
    return torch.cat([torch.cat([torch.full((len(g), 1), b), g], 1) for b in range(batch)])


def _views(batch=1, m=6, size=32, dim=20) -> ViewFeatures:
    c2w = torch.tensor(np.array(layout.standard_cameras()), dtype=torch.float32)[:m]
    return ViewFeatures(torch.randn(batch, m, dim, size // 8, size // 8), torch.rand(batch, m, 6, size, size),
                        c2w[None].expand(batch, -1, -1, -1), torch.full((batch,), np.radians(30.0)),
                        torch.ones(batch, m, dtype=torch.bool))


def test_paper_config_has_about_648m_parameters():
    counts = count_parameters(build_model(get_config("paper"), device="meta"))
    assert abs(counts["total"] - 648e6) / 648e6 < 0.10
    assert counts["sparse_voxelformer"] > counts["voxelformer"] > 0
    assert counts["total"] == sum(v for k, v in counts.items() if k != "total")


def test_unknown_config_is_input_error():
    with pytest.raises(InputError):
        get_config("huge")


def test_sparse_conv_equals_dense_conv_on_a_full_grid():
    torch.manual_seed(0)
    r, cin, cout = 5, 3, 4
    cset = CoordinateSet(_dense_coords(r), r)
    x = torch.randn(r ** 3, cin)
    conv = SparseConv3d(cin, cout)
    out = conv(SparseTensor(x, cset)).feats
    # dense reference: the kernel offsets (dx, dy, dz) in -1..1 are x-major in the weight
    w = conv.weight.view(3, 3, 3, cin, cout).permute(4, 3, 0, 1, 2)
    dense = F.conv3d(x.t().reshape(1, cin, r, r, r), w, conv.bias, padding=1)
    assert torch.allclose(out, dense.reshape(cout, -1).t(), atol=1e-5)


def test_sparse_down_and_up_equal_strided_dense_convs():
    torch.manual_seed(0)
    r, c = 4, 3
    cset = CoordinateSet(_dense_coords(r), r)
    x = torch.randn(r ** 3, c)
    down = SparseDown(c, 5)
    coarse = down(SparseTensor(x, cset))
    w = down.weight.view(2, 2, 2, c, 5).permute(4, 3, 0, 1, 2)
    ref = F.conv3d(x.t().reshape(1, c, r, r, r), w, down.bias, stride=2).reshape(5, -1).t()
    assert coarse.resolution == 2 and torch.allclose(coarse.feats, ref, atol=1e-5)
    up = SparseUp(5, c)
    fine = up(coarse, cset)
    wt = up.weight.view(2, 2, 2, 5, c).permute(3, 4, 0, 1, 2)
    ref = F.conv_transpose3d(coarse.feats.t().reshape(1, 5, 2, 2, 2), wt, up.bias, stride=2)
    assert torch.allclose(fine.feats, ref.reshape(c, -1).t(), atol=1e-5)


def test_sparse_lookup_misses_absent_and_out_of_range_voxels():
    cset = CoordinateSet(torch.tensor([[0, 1, 1, 1], [1, 0, 0, 0]]), 4)
    rows = cset.lookup(torch.tensor([[0, 1, 1, 1], [1, 0, 0, 0], [0, 0, 0, 0], [0, -1, 1, 1], [0, 4, 1, 1]]))
    assert rows.tolist() == [0, 1, -1, -1, -1]


def test_trilinear_gather_matches_grid_sample_inside_and_renormalises_at_holes():
    torch.manual_seed(0)
    r, c = 4, 2
    cset = CoordinateSet(_dense_coords(r), r)
    vol = torch.randn(c, r, r, r)
    feats = SparseTensor(vol.reshape(c, -1).t(), cset)
    pts = torch.rand(50, 3) * (r - 1) + 0.5  # between voxel centres
    got = trilinear_gather(feats, pts, torch.zeros(50, dtype=torch.long))
    grid = (pts / r * 2 - 1).flip(-1).view(1, 1, 1, -1, 3)
    ref = F.grid_sample(vol[None], grid, align_corners=False).view(c, -1).t()
    assert torch.allclose(got, ref, atol=1e-5)
    single = SparseTensor(torch.tensor([[3.0]]), CoordinateSet(torch.tensor([[0, 1, 1, 1]]), 4))
    near = trilinear_gather(single, torch.tensor([[1.9, 1.2, 1.7]]), torch.zeros(1, dtype=torch.long))
    assert near.item() == pytest.approx(3.0)


def test_vit_shapes_and_dinov2_weight_file(tmp_path):
    cfg = ViTConfig(patch_size=8, embed_dim=32, depth=2, num_heads=4, pos_grid=4)
    torch.manual_seed(1)
    source = DinoViT(cfg)
    state = {k: v + 0.01 * torch.randn_like(v) for k, v in source.state_dict().items()}
    # a checkpoint with a larger positional grid (like DINOv2's 37 x 37) and a "teacher" wrapper
    state["pos_embed"] = torch.randn(1, 1 + 6 * 6, 32)
    path = tmp_path / "dinov2.pth"
    torch.save({"teacher": {"backbone." + k: v for k, v in state.items()}}, path)
    loaded = DinoViT(ViTConfig(**{**cfg.__dict__, "weights": str(path)}))
    assert torch.equal(loaded.blocks[1].attn.qkv.weight, state["blocks.1.attn.qkv.weight"])
    assert torch.equal(loaded.blocks[0].ls1.gamma, state["blocks.0.ls1.gamma"])
    assert loaded.pos_embed.shape == (1, 17, 32)
    assert torch.equal(loaded.pos_embed[:, 0], state["pos_embed"][:, 0])
    out = loaded(torch.rand(2, 3, 40, 24))
    assert out.shape == (2, 32, 5, 3)
    bad = tmp_path / "bad.pth"
    torch.save({k: v for k, v in state.items() if k != "norm.weight"}, bad)
    with pytest.raises(InputError):
        DinoViT(ViTConfig(**{**cfg.__dict__, "weights": str(bad)}))


def test_cross_attention_masks_views_the_voxel_is_outside_of():
    torch.manual_seed(0)
    views = _views()
    attn = ProjectionAwareCrossAttention(8, views.dim, heads=2)
    v = torch.randn(3, 8)
    inside = torch.zeros(3, 3)
    far = torch.full((3, 3), 50.0)  # behind / outside every camera
    out_in = attn(v, inside, torch.zeros(3, dtype=torch.long), views)
    out_far = attn(v, far, torch.zeros(3, dtype=torch.long), views)
    assert out_in.shape == (3, 8)
    # only its own token is attended: softmax over one key gives that key's value
    vn = attn.norm(v)
    own = attn.out(attn.kv(vn)[:, 8:])
    assert torch.allclose(out_far, v + own, atol=1e-5)
    assert not torch.allclose(out_in, out_far)
    # changing the images changes voxels that see them
    views.pixels = views.pixels + 1.0
    assert not torch.allclose(attn(v, inside, torch.zeros(3, dtype=torch.long), views), out_in)


def test_voxelformer_and_sparse_voxelformer_shapes():
    torch.manual_seed(0)
    cfg = get_config("tiny")
    views = _views(batch=2, dim=20)
    center, half = torch.zeros(2, 3), torch.full((2,), 0.5)
    dense = VoxelFormer(cfg.voxel, views.dim)
    occ = dense(views, center, half)
    assert occ.shape == (2, 1, 8, 8, 8)
    occupied = torch.zeros(2, 8, 8, 8, dtype=torch.bool)
    occupied[0, 2:6, 2:6, 2:6] = True
    occupied[1, 3, 3, 3] = True
    coords = child_voxels(occupied, 2)
    assert coords.shape == (8 * (64 + 1), 4) and coords[:, 1:].max() < 16
    sparse = SparseVoxelFormer(cfg.sparse, views.dim)
    out = sparse(views, coords, center, half)
    assert out.feats.shape == (len(coords), cfg.sparse.out_channels)
    assert torch.equal(out.coords, coords)
    heads = FieldHeads(cfg.sparse.out_channels, cfg.heads)
    f = out.feats
    assert heads.sdf(f).shape == (len(f),) and heads.sdf(f).abs().max() <= 1
    assert torch.allclose(heads.normal(f).norm(dim=1), torch.ones(len(f)), atol=1e-4)
    assert heads.colour(f).min() >= 0 and heads.colour(f).max() <= 1


def test_meshformer_end_to_end_shapes():
    torch.manual_seed(0)
    cfg = get_config("tiny")
    model = build_model(cfg)
    c2w = torch.tensor(np.array(layout.standard_cameras()), dtype=torch.float32)[None]
    views = model.encode_views(torch.rand(1, 6, 3, 48, 48), torch.zeros(1, 6, 3, 48, 48), c2w,
                               torch.tensor([np.radians(30.0)]))
    assert views.feats.shape == (1, 6, 2 * cfg.vit.embed_dim, 4, 4)
    assert views.pixels.shape == (1, 6, 6, 32, 32)
    center, half = torch.zeros(1, 3), torch.full((1,), 0.5)
    assert model.coarse_occupancy(views, center, half).shape == (1, 8, 8, 8)
    occupied = torch.zeros(1, 8, 8, 8, dtype=torch.bool)
    occupied[0, 3:5, 3:5, 3:5] = True
    feats = model.sparse_features(views, occupied, center, half)
    lattice, points = model.lattice_points(feats, center, half)
    assert lattice.shape == (5 ** 3, 4) and lattice[:, 1:].min() == 6 and lattice[:, 1:].max() == 10
    assert torch.allclose(points[0], torch.tensor([-0.5 + 6 / 16] * 3))
    f = model.query(feats, points, lattice[:, 0], center, half)
    assert f.shape == (len(points), cfg.sparse.out_channels)
