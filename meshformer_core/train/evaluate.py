"""Held-out evaluation during training: F-score and Chamfer (metrics.evaluate, DESIGN.md's
definitions, geometry only) of the network's meshes, and of the visual hull of the same views as
the baseline (the silhouette-cone SDF of coarse.silhouette_sdf on the network's SDF lattice,
extracted by the same dual marching cubes)."""

import numpy as np

from meshformer_core import metrics
from meshformer_core.data.sdf import lattice_points
from meshformer_core.fit.coarse import silhouette_sdf
from meshformer_core.formats.viewset import ViewSet
from meshformer_core.geometry.extract import dual_marching_cubes
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.inference import predict
from meshformer_core.shared.errors import InputError

HULL_RESOLUTION = 64


def sample_views(item: dict) -> ViewSet:
    """The ViewSet of a dataset item (data.dataset.SampleDataset)."""
    m = item["rgb"].shape[0]
    return ViewSet(item["rgb"].permute(0, 2, 3, 1).numpy(), item["mask"].numpy(),
                   item["normal"].permute(0, 2, 3, 1).numpy(), np.ones(m, dtype=bool),
                   item["c2w"].numpy().astype(np.float64), float(item["fov_x"]),
                   [f"{item['name']}_{k}" for k in range(m)])


def _summary(scores: list) -> dict:
    found = [s for s in scores if s is not None]
    return {"fscore": float(np.mean([s["fscore"] if s else 0.0 for s in scores])),
            "chamfer": float(np.mean([s["chamfer"] for s in found])) if found else None,
            "empty": len(scores) - len(found), "count": len(scores)}


def _score(vertices, faces, gt: Mesh, points: int):
    if len(faces) == 0:
        return None
    return metrics.evaluate(Mesh(vertices, faces), gt, samples=points, colour=False)


def visual_hull_baseline(held, count: int, points: int) -> dict:
    """Mean F-score / Chamfer of the visual hulls of the first `count` held-out samples."""
    scores = []
    for i in range(count):
        item = held[i]
        views = sample_views(item)
        half = float(item["half"])
        center = item["center"].numpy().astype(np.float64)
        grid = lattice_points(HULL_RESOLUTION, center, half)
        sdf = silhouette_sdf(views, grid).reshape((HULL_RESOLUTION + 1,) * 3)
        v, f = dual_marching_cubes(sdf, center - half, 2 * half / HULL_RESOLUTION)
        scores.append(_score(v, f, item["mesh"], points))
    return _summary(scores)


def evaluate_heldout(model, held, count: int, points: int, device) -> dict:
    """Mean F-score / Chamfer of the network's meshes of the first `count` held-out samples
    (an empty prediction scores F = 0 and is left out of the Chamfer mean)."""
    scores = []
    for i in range(count):
        item = held[i]
        inputs = {k: item[k][None].to(device) for k in ("rgb", "normal", "c2w", "fov_x", "center", "half")}
        try:
            geometry = predict(model, inputs)
        except InputError:
            scores.append(None)
            continue
        scores.append(_score(geometry.vertices, geometry.faces, item["mesh"], points))
    return _summary(scores)
