"""DESIGN.md's evaluation metrics, so that numbers compare with the paper's.

Both meshes are normalised with the ground truth's bounding box (centre at the origin, longest side
1); there is no alignment: the prediction must land in place. Geometry is compared on area-uniform
surface samples: each point's nearest sample on the other surface stands in for its closest
surface point (at 100k samples the spacing, ~0.006, is far below the 0.05 threshold). Both meshes
are sampled from generators seeded alike, so identical meshes give identical samples and exact
scores (F = 1, Chamfer 0).

Colour PSNR renders 24 views (`layout.evaluation_cameras`: distance 2, 30 degree field of view,
320x320) of the normalised meshes' unlit base colour composited on white; normal PSNR the same
views of the world normals encoded n*0.5+0.5 on white. Both meshes are rendered at supersample=2
(box-filtered 2x2), so that the score measures colour rather than silhouette aliasing, and with
their face normals (stored vertex normals are ignored: the geometry is scored, not its shading).
Each view's PSNR (peak 1, per-view MSE floored at 1e-10, i.e. at most 100 dB) is averaged over the
24 views.
"""

import math

import numpy as np
from scipy.spatial import cKDTree

from . import layout
from .errors import InputError
from .mesh import Mesh, face_normals
from .render import render_mesh

FSCORE_THRESHOLD = 0.05
NORMAL_DEGREES = (5, 10, 15)
VIEW_SIZE = 320
SUPERSAMPLE = 2


def normalise(mesh: Mesh, center: np.ndarray, scale: float) -> Mesh:
    """The mesh moved by -center (3,) and scaled by scale; textures and colours kept, stored
    normals dropped (see the module docstring)."""
    return mesh.copy(vertices=(mesh.vertices - center) * scale, vertex_normals=None)


def gt_frame(gt: Mesh):
    """Centre (3,) float64 and scale of the ground truth's bounding box normalisation (centre at
    the origin, longest side 1)."""
    lo, hi = gt.vertices.min(axis=0), gt.vertices.max(axis=0)
    return (lo + hi) / 2.0, 1.0 / max(float((hi - lo).max()), 1e-12)


def sample_surface(mesh: Mesh, count: int, rng: np.random.Generator):
    """Area-uniform surface samples: points (count, 3) float64 and their unit face normals
    (count, 3) float64."""
    fn = face_normals(mesh.vertices, mesh.faces, unit=False)
    area = np.linalg.norm(fn, axis=1)
    if len(area) == 0 or area.sum() <= 0:
        raise InputError("a mesh to evaluate has no surface (no faces or zero area)",
                         "check that the prediction and ground-truth files hold triangles")
    cdf = np.cumsum(area) / area.sum()
    face = np.minimum(np.searchsorted(cdf, rng.random(count), side="right"), len(area) - 1)
    # Uniform in a triangle: fold the unit square's upper half back (u + v <= 1).
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    tri = mesh.vertices[mesh.faces[face]]
    points = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return points, fn[face] / area[face, None]


def geometry_scores(pred_pts, pred_nrm, gt_pts, gt_nrm) -> dict:
    """F-score, precision, recall, Chamfer and normal accuracy from surface samples (k, 3)."""
    d_pred, nearest_gt = cKDTree(gt_pts).query(pred_pts)
    d_gt, _ = cKDTree(pred_pts).query(gt_pts)
    precision = float(np.mean(d_pred < FSCORE_THRESHOLD))
    recall = float(np.mean(d_gt < FSCORE_THRESHOLD))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    # Orientation ignored: |cos| of the angle between the two face normals.
    cosine = np.abs(np.einsum("ij,ij->i", pred_nrm, gt_nrm[nearest_gt]))
    scores = {"fscore": fscore, "precision": precision, "recall": recall,
              "chamfer": float((d_pred.mean() + d_gt.mean()) / 2)}
    for deg in NORMAL_DEGREES:
        scores[f"normal_acc_{deg}"] = float(np.mean(cosine >= math.cos(math.radians(deg))))
    return scores


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR in dB (peak 1) of two images (..., 3) in [0, 1]; MSE floored at 1e-10."""
    mse = float(np.mean((np.asarray(a, np.float64) - b) ** 2))
    return 10.0 * math.log10(1.0 / max(mse, 1e-10))


def _on_white(render: dict) -> tuple:
    """Colour and encoded-normal images (h, w, 3) of one render, composited on white."""
    alpha = render["alpha"][..., None]
    colour = render["rgb"] * alpha + (1 - alpha)
    normal = (render["normal"] * 0.5 + 0.5) * alpha + (1 - alpha)
    return colour, normal


def image_scores(pred: Mesh, gt: Mesh) -> dict:
    """Mean colour and normal PSNR over the 24 evaluation views of two normalised meshes."""
    fov = math.radians(layout.FOV_DEG)
    colour, normal = [], []
    for c2w in np.array(layout.evaluation_cameras(layout.DISTANCE)):
        p, g = (_on_white(render_mesh(m, c2w, fov, VIEW_SIZE, VIEW_SIZE, SUPERSAMPLE))
                for m in (pred, gt))
        colour.append(psnr(p[0], g[0]))
        normal.append(psnr(p[1], g[1]))
    return {"psnr": float(np.mean(colour)), "normal_psnr": float(np.mean(normal))}


def evaluate(pred: Mesh, gt: Mesh, samples=100_000, seed=0, colour=True) -> dict:
    """DESIGN.md's metrics of a predicted mesh against the ground truth.

    Returns fscore, precision, recall, chamfer, normal_acc_5 / _10 / _15 and, with colour=True,
    psnr and normal_psnr (floats; see the module docstring for the exact definitions).
    """
    center, scale = gt_frame(gt)
    pred, gt = normalise(pred, center, scale), normalise(gt, center, scale)
    pred_pts, pred_nrm = sample_surface(pred, samples, np.random.default_rng(seed))
    gt_pts, gt_nrm = sample_surface(gt, samples, np.random.default_rng(seed))
    scores = geometry_scores(pred_pts, pred_nrm, gt_pts, gt_nrm)
    if colour:
        scores.update(image_scores(pred, gt))
    return scores
