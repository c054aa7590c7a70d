"""The training objective of MeshFormer (Sec. 3.2):

    L = l1 MSE(colour) + l2 LPIPS(colour) + l3 MSE(normal) + l4 LPIPS(normal) + l5 L_occ + l6 L_SDF

with (l1 .. l6) = (80, 2, 16, 2, 8, 8). The renders are of the colour and normal MLPs at the
extracted surface (never mesh-derived normals); L_occ and L_SDF are MSEs of the occupancy and
(truncated) SDF volumes.

The perceptual term is LPIPS-style on VGG16 features (relu1_2 .. relu5_3, channel-normalised,
squared differences; with LPIPS' learned linear layers when the file has them). VGG weights cannot
be downloaded here: pass a local file (torchvision `vgg16` state dict, or LPIPS' combined one);
without it the perceptual terms are off (weight 0) and a warning is logged. Cost of that: the
renders are supervised per pixel only, which blurs texture detail (the paper's ablations do not
isolate the term; it weighs 2 against the MSE's 80 and 16).
"""

import logging
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from meshformer_core.shared.errors import InputError
from torch import nn

log = logging.getLogger(__name__)

VGG16_LAYOUT = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512)
TAPS = (3, 8, 15, 22, 29)  # indices in `features` of relu1_2, relu2_2, relu3_3, relu4_3, relu5_3
TAP_CHANNELS = (64, 128, 256, 512, 512)


@dataclass
class LossWeights:
    """lambda1..lambda6 of the paper."""

    colour_mse: float = 80.0
    colour_lpips: float = 2.0
    normal_mse: float = 16.0
    normal_lpips: float = 2.0
    occupancy: float = 8.0
    sdf: float = 8.0


class VGGPerceptual(nn.Module):
    """LPIPS-style distance between image batches (B, 3, H, W) in [0, 1] -> (B,).

    `features` mirrors torchvision's vgg16().features (names features.0.weight ...), so its state
    dict loads as is; `lin{k}` are LPIPS' per-channel weights (ones when the file has none).
    All parameters are frozen.
    """

    MEAN = (0.485, 0.456, 0.406)
    STD = (0.229, 0.224, 0.225)

    def __init__(self, weights_path: str):
        super().__init__()
        layers, c = [], 3
        for v in VGG16_LAYOUT:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=False)]
                c = v
        self.features = nn.Sequential(*layers)
        self.lins = nn.ParameterList([nn.Parameter(torch.ones(ch)) for ch in TAP_CHANNELS])
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)
        self._load(weights_path)
        self.requires_grad_(False)

    def _load(self, path: str) -> None:
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except (OSError, RuntimeError) as error:
            raise InputError(f"cannot read VGG weights {path}: {error}",
                             "give torchvision's vgg16 state dict saved with torch.save") from error
        feats = {k[len("features."):]: v for k, v in state.items() if k.startswith("features.")}
        try:
            self.features.load_state_dict(feats, strict=True)
        except RuntimeError as error:
            raise InputError(f"{path} is not a VGG16 state dict: {error}",
                             "expected keys features.0.weight ... features.28.bias") from error
        for k, lin in enumerate(self.lins):
            key = f"lin{k}.model.1.weight"
            if key in state:
                lin.data.copy_(state[key].reshape(-1))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        h = torch.cat([x, y]).sub(self.mean).div(self.std)
        total = x.new_zeros(len(x))
        tap = 0
        for i, layer in enumerate(self.features):
            h = layer(h)
            if i == TAPS[tap]:
                a, b = h.chunk(2)
                a = a / (a.norm(dim=1, keepdim=True) + 1e-10)
                b = b / (b.norm(dim=1, keepdim=True) + 1e-10)
                total = total + ((a - b) ** 2 * self.lins[tap].view(1, -1, 1, 1)).sum(1).mean((1, 2))
                tap += 1
                if tap == len(TAPS):
                    break
        return total


def perceptual_module(weights_path):
    """A VGGPerceptual from a local file, or None (perceptual terms off) with a logged warning."""
    if not weights_path:
        log.warning("no VGG weights given: the perceptual (LPIPS) loss terms are off "
                    "(lambda2 = lambda4 = 0); pass --perceptual-weights VGG16.pth to enable them")
        return None
    return VGGPerceptual(weights_path)


def total_loss(terms: dict, weights: LossWeights) -> torch.Tensor:
    """Weighted sum of the terms present (names as in LossWeights)."""
    return sum(getattr(weights, name) * value for name, value in terms.items())


def occupancy_target(occupancy: torch.Tensor, resolution: int) -> torch.Tensor:
    """Ground truth near-surface occupancy (B, r0, r0, r0) bool -> (B, r, r, r) float by max-pooling
    (a coarse voxel is occupied when any of its fine voxels is)."""
    k = occupancy.shape[-1] // resolution
    return F.max_pool3d(occupancy[:, None].float(), k)[:, 0]
