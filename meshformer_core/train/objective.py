"""One training forward pass: the network, the surface renders and the six loss terms.

`TrainingModule` wraps a MeshFormer so that DistributedDataParallel sees one forward per step.
Per sample: ViT features of the six views; the VoxelFormer's coarse occupancy (L_occ against the
max-pooled 64^3 ground truth); the SparseVoxelFormer over the *ground-truth* occupied coarse voxels
(teacher forcing, as coarse-to-fine models are trained; inference uses the prediction); the SDF MLP
at the lattice points of the sparse voxels (L_SDF against the ground truth, both truncated at one
coarse voxel and expressed in that unit); dual marching cubes of the predicted SDF, rendered in
every input view with colour and normal from the MLPs at the surface points (MSE and, when VGG
weights are given, perceptual terms against the input views).
"""

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from meshformer_core.model.meshformer import MeshFormer
from meshformer_core.train.losses import LossWeights, occupancy_target, total_loss
from meshformer_core.train.surface import SurfaceHits, extract_surface, paint, surface_hits

WHITE = (1.0, 1.0, 1.0)
ZERO = (0.0, 0.0, 0.0)


@dataclass
class ObjectiveConfig:
    """render_res: side of the training renders; weights: lambda1..6."""

    render_res: int = 64
    weights: LossWeights = None

    def __post_init__(self):
        self.weights = self.weights or LossWeights()


def sample_lattice(volume: torch.Tensor, unit: torch.Tensor) -> torch.Tensor:
    """Trilinear samples (K,) of a lattice volume (R+1, R+1, R+1) (point [i, j, k]) at positions
    unit (K, 3) in [0, 1] (0 = first lattice point, 1 = last)."""
    grid = (unit.flip(-1) * 2 - 1).view(1, 1, 1, -1, 3).to(volume.dtype)
    return F.grid_sample(volume[None, None], grid, mode="bilinear", align_corners=True).view(-1)


class TrainingModule(nn.Module):
    """forward(batch) -> (loss () tensor, terms dict of float) for a batch of samples
    (data.dataset.collate); the loss is the mean over the samples of the weighted terms."""

    def __init__(self, model: MeshFormer, cfg: ObjectiveConfig, perceptual=None):
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.perceptual = perceptual
        if perceptual is None:
            self.cfg.weights.colour_lpips = self.cfg.weights.normal_lpips = 0.0

    def forward(self, batch: dict):
        losses, terms_sum = [], {}
        for b in range(len(batch["rgb"])):
            one = {k: v[b:b + 1] for k, v in batch.items() if torch.is_tensor(v)}
            terms = self.sample_terms(one)
            losses.append(total_loss(terms, self.cfg.weights))
            for k, v in terms.items():
                terms_sum[k] = terms_sum.get(k, 0.0) + float(v.detach()) / len(batch["rgb"])
        return torch.stack(losses).mean(), terms_sum

    def sample_terms(self, s: dict) -> dict:
        """The loss terms of one sample (tensors with a batch axis of 1)."""
        model, cfg = self.model, self.model.cfg
        center, half = s["center"], s["half"]
        views = model.encode_views(s["rgb"], s["normal"], s["c2w"], s["fov_x"])
        occ_logits = model.coarse_occupancy(views, center, half)
        occ_gt = occupancy_target(s["occupancy"], cfg.coarse_res)
        terms = {"occupancy": F.mse_loss(torch.sigmoid(occ_logits.float()), occ_gt)}
        feats = model.sparse_features(views, occ_gt > 0.5, center, half)
        lattice, points = model.lattice_points(feats, center, half)
        sdf = model.heads.sdf(model.query(feats, points, lattice[:, 0], center, half)).float()
        trunc = 2 * half[0] / cfg.coarse_res
        gt_res = s["sdf"].shape[-1] - 1
        unit = lattice[:, 1:].float() / cfg.sdf_res
        gt = sample_lattice(s["sdf"][0], unit) if gt_res != cfg.sdf_res else \
            s["sdf"][0][lattice[:, 1], lattice[:, 2], lattice[:, 3]]
        terms["sdf"] = F.mse_loss(sdf, (gt / trunc).clamp(-1, 1))
        terms.update(self.render_terms(s, feats, lattice[:, 1:], sdf))
        return terms

    def render_terms(self, s: dict, feats, lattice: torch.Tensor, sdf: torch.Tensor) -> dict:
        """Colour / normal MSE (and perceptual) terms of the renders of the predicted surface."""
        model, res = self.model, self.cfg.render_res
        center, half = s["center"], s["half"]
        origin = (center[0] - half[0]).detach().cpu().numpy().astype(np.float64)
        vertices, faces = extract_surface(lattice, sdf, origin, float(2 * half[0]) / model.cfg.sdf_res)
        gt_rgb = F.interpolate(s["rgb"][0], size=(res, res), mode="area")
        gt_nrm = F.interpolate(s["normal"][0], size=(res, res), mode="area")
        pred_rgb, pred_nrm = [], []
        c2w = s["c2w"][0].double().cpu().numpy()
        fov = float(s["fov_x"][0])
        zeros = torch.zeros(0, dtype=torch.long, device=sdf.device)
        for k in range(len(c2w)):
            if len(faces):
                hits = surface_hits(vertices, faces, c2w[k], fov, res, res)
                f = model.query(feats, hits.points.to(feats.feats.dtype), zeros.new_zeros(len(hits.points)),
                                center, half)
                colour, normal = model.heads.colour(f).float(), model.heads.normal(f).float()
            else:  # no surface yet: empty renders (background only, no gradient)
                hits = SurfaceHits(zeros, vertices.new_zeros(0, 3))
                colour = normal = vertices.new_zeros(0, 3)
            pred_rgb.append(paint(hits, colour, WHITE, res, res))
            pred_nrm.append(paint(hits, normal, ZERO, res, res))
        pred_rgb, pred_nrm = torch.stack(pred_rgb), torch.stack(pred_nrm)
        terms = {"colour_mse": F.mse_loss(pred_rgb, gt_rgb), "normal_mse": F.mse_loss(pred_nrm, gt_nrm)}
        if self.perceptual is not None:
            terms["colour_lpips"] = self.perceptual(pred_rgb, gt_rgb).mean()
            terms["normal_lpips"] = self.perceptual(pred_nrm * 0.5 + 0.5, gt_nrm * 0.5 + 0.5).mean()
        return terms
