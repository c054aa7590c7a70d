"""The 2D feature extractor: a Vision Transformer in the DINOv2 layout.

Parameter names follow facebookresearch/dinov2 (`patch_embed.proj`, `cls_token`, `pos_embed`,
`mask_token`, `blocks.{i}.norm1 / attn.qkv / attn.proj / ls1.gamma / norm2 / mlp.fc1 / mlp.fc2 /
ls2.gamma`, `norm`), so an official checkpoint (e.g. dinov2_vitb14_pretrain.pth) loads with
`load_dinov2_weights`. Nothing is downloaded: the weights come from a local file or the network
starts from a random init.
"""

import logging
import math

import torch
import torch.nn.functional as F
from meshformer_core.shared.errors import InputError
from torch import nn

from meshformer_core.model.config import ViTConfig

log = logging.getLogger(__name__)


class PatchEmbed(nn.Module):
    """(B, 3, H, W) -> (B, H/p * W/p, D) by a stride-p convolution."""

    def __init__(self, patch_size: int, embed_dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x):
        return self.proj(x).flatten(2).transpose(1, 2)


class Attention(nn.Module):
    """Multi-head self-attention with a fused qkv projection; (B, N, D) -> (B, N, D)."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = nn.Linear(dim, dim * 3)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x):
        b, n, d = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.num_heads, d // self.num_heads).permute(2, 0, 3, 1, 4)
        out = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class Mlp(nn.Module):
    """Two-layer GELU MLP, D -> hidden -> D."""

    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class LayerScale(nn.Module):
    """Per-channel residual scaling (DINOv2's `ls1` / `ls2`)."""

    def __init__(self, dim: int, init: float = 1e-5):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init))

    def forward(self, x):
        return x * self.gamma


class Block(nn.Module):
    """Pre-norm transformer block with LayerScale; (B, N, D) -> (B, N, D)."""

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim)

    def forward(self, x):
        x = x + self.ls1(self.attn(self.norm1(x)))
        return x + self.ls2(self.mlp(self.norm2(x)))


class DinoViT(nn.Module):
    """DINOv2-layout ViT returning patch features.

    forward: images (B, 3, H, W) in [0, 1] (H, W multiples of the patch size; ImageNet
    normalisation is applied inside) -> features (B, D, H/p, W/p).
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, cfg: ViTConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg.patch_size, d)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, d))
        self.pos_embed = nn.Parameter(torch.zeros(1, 1 + cfg.pos_grid ** 2, d))
        # Used by DINOv2's masked-image pretraining only; kept (frozen) so checkpoints load.
        self.mask_token = nn.Parameter(torch.zeros(1, d), requires_grad=False)
        self.blocks = nn.ModuleList([Block(d, cfg.num_heads, cfg.mlp_ratio) for _ in range(cfg.depth)])
        self.norm = nn.LayerNorm(d, eps=1e-6)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)
        nn.init.trunc_normal_(self.pos_embed, std=0.02)
        nn.init.normal_(self.cls_token, std=1e-6)
        if cfg.weights:
            load_dinov2_weights(self, cfg.weights)

    def _pos_embed(self, gh: int, gw: int):
        """Positional embedding (1, 1 + gh*gw, D), the stored grid resized bicubically."""
        cls_pos, patch_pos = self.pos_embed[:, :1], self.pos_embed[:, 1:]
        g = self.cfg.pos_grid
        if (gh, gw) != (g, g):
            grid = patch_pos.reshape(1, g, g, -1).permute(0, 3, 1, 2)
            grid = F.interpolate(grid, size=(gh, gw), mode="bicubic", align_corners=False)
            patch_pos = grid.permute(0, 2, 3, 1).reshape(1, gh * gw, -1)
        return torch.cat([cls_pos, patch_pos], dim=1)

    def forward(self, images):
        b, _, h, w = images.shape
        p = self.cfg.patch_size
        gh, gw = h // p, w // p
        x = self.patch_embed((images - self.mean) / self.std)
        x = torch.cat([self.cls_token.expand(b, -1, -1), x], dim=1) + self._pos_embed(gh, gw)
        for block in self.blocks:
            x = block(x)
        x = self.norm(x)[:, 1:]
        return x.transpose(1, 2).reshape(b, -1, gh, gw)


def load_dinov2_weights(model: DinoViT, path: str) -> None:
    """Load a local DINOv2-layout state dict into `model` (strict on shapes and names).

    Accepts a plain state dict or one nested under "model" / "state_dict" / "teacher", with an
    optional "backbone." prefix; a positional embedding of another grid is resized bicubically.
    Register tokens (DINOv2 "reg" models) are not part of this layout and are rejected.
    """
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except (OSError, RuntimeError) as error:
        raise InputError(f"cannot read ViT weights {path}: {error}",
                         "give a DINOv2 state dict saved with torch.save") from error
    for key in ("model", "state_dict", "teacher"):
        if isinstance(state, dict) and key in state and isinstance(state[key], dict):
            state = state[key]
    state = {k[len("backbone."):] if k.startswith("backbone.") else k: v for k, v in state.items()}
    if "register_tokens" in state:
        raise InputError(f"{path} is a DINOv2 model with register tokens",
                         "use a checkpoint without registers (dinov2_vit*14_pretrain.pth)")
    pos = state.get("pos_embed")
    target = model.pos_embed
    if pos is not None and pos.shape != target.shape:
        g_src = int(round(math.sqrt(pos.shape[1] - 1)))
        grid = pos[:, 1:].reshape(1, g_src, g_src, -1).permute(0, 3, 1, 2).float()
        grid = F.interpolate(grid, size=(model.cfg.pos_grid,) * 2, mode="bicubic", align_corners=False)
        state["pos_embed"] = torch.cat([pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, -1, pos.shape[2])], 1)
    if "mask_token" in state:
        state["mask_token"] = state["mask_token"].reshape(model.mask_token.shape)
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as error:
        raise InputError(f"{path} does not match the ViT config ({model.cfg}): {error}",
                         "pick the config (embed_dim, depth, heads, patch size) of the checkpoint") from error
    log.info("loaded DINOv2 weights from %s", path)
