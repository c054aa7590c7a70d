"""The three tiny MLP heads on trilinearly interpolated sparse features: SDF, colour, normal."""

import torch
import torch.nn.functional as F
from torch import nn

from meshformer_core.model.config import HeadConfig


def _mlp(cin: int, cout: int, cfg: HeadConfig) -> nn.Sequential:
    layers, width = [], cin
    for _ in range(cfg.layers):
        layers += [nn.Linear(width, cfg.hidden), nn.SiLU()]
        width = cfg.hidden
    layers.append(nn.Linear(width, cout))
    return nn.Sequential(*layers)


class FieldHeads(nn.Module):
    """features (P, C) -> sdf (P,) in truncation units (tanh, in [-1, 1]), colour (P, 3) sRGB in
    [0, 1] (sigmoid), normal (P, 3) unit world-space."""

    def __init__(self, feature_dim: int, cfg: HeadConfig):
        super().__init__()
        self.sdf_mlp = _mlp(feature_dim, 1, cfg)
        self.colour_mlp = _mlp(feature_dim, 3, cfg)
        self.normal_mlp = _mlp(feature_dim, 3, cfg)
        # Start the SDF near zero (both signs): a surface exists from the first step, so the
        # rendering losses are active from the start.
        nn.init.zeros_(self.sdf_mlp[-1].bias)
        self.sdf_mlp[-1].weight.data.mul_(0.1)

    def sdf(self, feats: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.sdf_mlp(feats)[:, 0])

    def colour(self, feats: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.colour_mlp(feats))

    def normal(self, feats: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.normal_mlp(feats), dim=-1, eps=1e-6)
