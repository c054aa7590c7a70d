"""Named configurations of the MeshFormer network (nerfstudio style: a config picks the parts).

`paper` follows the appendix of Liu et al. 2024 (about 648M parameters); `small` keeps the same
structure at sizes that train on a 2-core CPU; `tiny` is for tests. `get_config(name)` returns a fresh copy, so callers
may edit fields without touching the registry.
"""

import copy
from dataclasses import asdict, dataclass, field
from typing import Optional, Tuple

from meshformer_core.shared.errors import InputError


@dataclass
class ViTConfig:
    """A ViT in the DINOv2 layout (patch embedding, cls token, pre-norm blocks with LayerScale)."""

    patch_size: int = 14
    embed_dim: int = 768
    depth: int = 12
    num_heads: int = 12
    mlp_ratio: float = 4.0
    # Grid of the stored positional embedding (DINOv2 ships 37 x 37 for 518 px); it is resized
    # bicubically to the input's patch grid at run time, as DINOv2 does.
    pos_grid: int = 37
    # A local DINOv2-layout state dict (.pth / .pt) to start from; None = random init.
    weights: Optional[str] = None


@dataclass
class UNetConfig:
    """A (sparse) 3D UNet with projection-aware cross-attention at every level and a transformer
    at the bottleneck. Level i works at `resolutions[i]` with `channels[i]` channels."""

    resolutions: Tuple[int, ...] = (64, 32, 16, 16)
    channels: Tuple[int, ...] = (64, 128, 256, 512)
    transformer_layers: int = 6
    transformer_width: int = 512
    transformer_heads: int = 8
    attention_heads: int = 4  # heads of the projection-aware cross-attention
    out_channels: int = 1


@dataclass
class HeadConfig:
    """The three tiny MLPs on trilinearly interpolated sparse features."""

    hidden: int = 64
    layers: int = 2


@dataclass
class ModelConfig:
    """The whole network and its working resolutions.

    coarse occupancy at `voxel.resolutions[0]`; sparse features at `sparse.resolutions[0]`;
    SDF queried on a lattice `sdf_factor` times finer than the sparse features (paper: 512 from 256).
    Truncation of the SDF: one coarse voxel (the near-surface band's width); SDF values are
    predicted in units of that truncation, clamped to [-1, 1].
    """

    name: str = "paper"
    image_size: int = 322  # views are resized to this (a multiple of the patch size)
    vit: ViTConfig = field(default_factory=ViTConfig)
    separate_normal_encoder: bool = True  # a second ViT for the normal maps (RGB feature f, normal g)
    voxel: UNetConfig = field(default_factory=UNetConfig)
    sparse: UNetConfig = field(default_factory=lambda: UNetConfig(
        resolutions=(256, 128, 64, 32, 16, 16), channels=(16, 32, 64, 128, 512, 2048),
        transformer_layers=16, transformer_width=1024, transformer_heads=16, attention_heads=4,
        out_channels=32))
    heads: HeadConfig = field(default_factory=HeadConfig)
    sdf_factor: int = 2
    occupancy_threshold: float = 0.5

    @property
    def coarse_res(self) -> int:
        return self.voxel.resolutions[0]

    @property
    def fine_res(self) -> int:
        return self.sparse.resolutions[0]

    @property
    def sdf_res(self) -> int:
        return self.fine_res * self.sdf_factor

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(data: dict) -> "ModelConfig":
        data = dict(data)
        data["vit"] = ViTConfig(**data["vit"])
        data["voxel"] = UNetConfig(**{k: tuple(v) if isinstance(v, list) else v
                                      for k, v in data["voxel"].items()})
        data["sparse"] = UNetConfig(**{k: tuple(v) if isinstance(v, list) else v
                                       for k, v in data["sparse"].items()})
        data["heads"] = HeadConfig(**data["heads"])
        return ModelConfig(**data)


CONFIGS = {
    "paper": ModelConfig(),
    "small": ModelConfig(
        name="small",
        image_size=64,
        vit=ViTConfig(patch_size=8, embed_dim=64, depth=2, num_heads=4, pos_grid=8),
        voxel=UNetConfig(resolutions=(16, 8, 4, 4), channels=(16, 24, 32, 48),
                         transformer_layers=2, transformer_width=48, transformer_heads=4,
                         attention_heads=2, out_channels=1),
        sparse=UNetConfig(resolutions=(48, 24, 12, 6, 3, 3), channels=(8, 16, 24, 32, 48, 64),
                          transformer_layers=2, transformer_width=64, transformer_heads=4,
                          attention_heads=2, out_channels=16),
        heads=HeadConfig(hidden=32, layers=2),
        sdf_factor=1,
    ),
    # For tests and smoke runs only: every part present, seconds per step.
    "tiny": ModelConfig(
        name="tiny",
        image_size=32,
        vit=ViTConfig(patch_size=8, embed_dim=16, depth=1, num_heads=2, pos_grid=4),
        voxel=UNetConfig(resolutions=(8, 4, 2, 2), channels=(8, 8, 16, 16), transformer_layers=1,
                         transformer_width=16, transformer_heads=2, attention_heads=2,
                         out_channels=1),
        sparse=UNetConfig(resolutions=(16, 8, 4, 4), channels=(8, 8, 16, 16), transformer_layers=1,
                          transformer_width=16, transformer_heads=2, attention_heads=2,
                          out_channels=8),
        heads=HeadConfig(hidden=16, layers=1),
        sdf_factor=1,
    ),
}


def get_config(name: str) -> ModelConfig:
    """A fresh copy of the named configuration; unknown names raise InputError."""
    if name not in CONFIGS:
        raise InputError(f"unknown model config {name!r}", f"choose one of {sorted(CONFIGS)}")
    return copy.deepcopy(CONFIGS[name])
