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

The shading normal PSNR (`shading_normal_scores`, DESIGN.md's normal PSNR of a textured asset)
renders the same 24 views of the world normals, n*0.5+0.5 on white, and takes the PSNR over the
pixels that either mesh covers (their mask union), not the whole frame: the ground truth smooth
by angle (SMOOTH_DEGREES; the dev meshes have 500-13k faces, whose facets no reconstruction
should be asked to copy), the prediction with the normals it is shaded with, once with its own
vertex normals alone ("geometry": bake.shading_normals) and once perturbed by its tangent-space
normal map in the MikkTSpace frame the baker used ("map"; the same as "geometry" without a map).
"""

import math

import numpy as np
from scipy.spatial import cKDTree

from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh, face_normals
from meshformer_core.geometry.meshops import ragged
from meshformer_core.geometry.raster import interpolate, rasterize
from meshformer_core.geometry.sampling import sample_texture, unit
from meshformer_core.render import render_mesh
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

FSCORE_THRESHOLD = 0.05
NORMAL_DEGREES = (5, 10, 15)
VIEW_SIZE = 320
SUPERSAMPLE = 2
SMOOTH_DEGREES = 30.0
"""degrees: the ground truth's shading normals average the faces within this angle (Blender's
"smooth by angle" default), so a low-poly ground truth is not scored by its facets."""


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
    colour, normal = [], []
    for camera in rig(layout.evaluation_cameras(layout.DISTANCE), VIEW_SIZE, VIEW_SIZE,
                      fov_x=math.radians(layout.FOV_DEG)):
        p, g = (_on_white(render_mesh(m, camera, SUPERSAMPLE))
                for m in (pred, gt))
        colour.append(psnr(p[0], g[0]))
        normal.append(psnr(p[1], g[1]))
    return {"psnr": float(np.mean(colour)), "normal_psnr": float(np.mean(normal))}


def _shaded_normals(mesh: Mesh, raster, with_map: bool) -> np.ndarray:
    """World normals (h, w, 3) of the covered pixels of `raster` (zeros elsewhere): the mesh's
    shading normals, and with_map (and a normal map with UVs) decoded through the map."""
    from meshformer_core.texture import bake

    normals = bake.shading_normals(mesh)
    n = unit(interpolate(raster, mesh.faces, normals).astype(np.float64))
    if with_map and mesh.normal_map is not None and mesh.uv is not None:
        frame = bake.tangents(mesh.vertices, mesh.faces, mesh.uv, normals)
        t = interpolate(raster, mesh.faces, frame[:, :3]).astype(np.float64)
        t = unit(t - np.sum(t * n, axis=-1, keepdims=True) * n)
        sign = np.where(interpolate(raster, mesh.faces, frame[:, 3:]) >= 0, 1.0, -1.0)
        local = sample_texture(mesh.normal_map, interpolate(raster, mesh.faces, mesh.uv))
        local = local[..., :3].astype(np.float64) * 2.0 - 1.0
        n = unit(local[..., :1] * t + local[..., 1:2] * sign * np.cross(n, t) +
                  local[..., 2:] * n)
    return np.where((raster.face_id >= 0)[..., None], n, 0.0)


def _encoded_on_white(normals: np.ndarray, hit: np.ndarray, k: int):
    """Supersampled normals (k h, k w, 3) and coverage (k h, k w) -> the box-filtered n*0.5+0.5
    image on white (h, w, 3) and its coverage (h, w)."""
    h, w = hit.shape[0] // k, hit.shape[1] // k
    encoded = np.where(hit[..., None], normals * 0.5 + 0.5, 1.0)
    return (encoded.reshape(h, k, w, k, 3).mean(axis=(1, 3)),
            hit.reshape(h, k, w, k).mean(axis=(1, 3)))


def smooth_by_angle(vertices: np.ndarray, faces: np.ndarray, degrees: float = SMOOTH_DEGREES):
    """(m, 3, 3) unit normals at each face corner: the area-weighted mean of the normals of the
    faces around that vertex within `degrees` of this face's (Blender's "smooth by angle": smooth
    shading that keeps sharp edges sharp)."""
    doubled = face_normals(vertices, faces, unit=False)
    directions = unit(doubled)
    corner_vertex = faces.reshape(-1)
    corner_face = np.repeat(np.arange(len(faces)), 3)
    order = np.argsort(corner_vertex, kind="stable")
    starts = np.searchsorted(corner_vertex[order], np.arange(len(vertices) + 1))
    sizes = np.diff(starts)[corner_vertex[order]]
    # Every pair (corner, other corner at the same vertex), ragged by the vertex's valence.
    first, offset = ragged(sizes)
    second = starts[corner_vertex[order]][first] + offset
    f, g = corner_face[order][first], corner_face[order][second]
    near = np.sum(directions[f] * directions[g], axis=1) >= math.cos(math.radians(degrees))
    total = np.zeros((len(order), 3))
    np.add.at(total, first[near], doubled[g[near]])
    corners = np.zeros((len(order), 3))
    corners[order] = total
    return unit(corners).reshape(len(faces), 3, 3)


def shading_normal_scores(pred: Mesh, gt: Mesh) -> dict:
    """Normal PSNR on the mask union over the 24 evaluation views of two normalised meshes:
    normal_psnr_geometry (the prediction's own shading normals) and normal_psnr_map (with its
    normal map), both in dB (see the module docstring)."""
    k = SUPERSAMPLE
    scores = {"normal_psnr_geometry": [], "normal_psnr_map": []}
    gt_corners = smooth_by_angle(gt.vertices, gt.faces)
    for camera in rig(layout.evaluation_cameras(layout.DISTANCE), k * VIEW_SIZE, k * VIEW_SIZE,
                      fov_x=math.radians(layout.FOV_DEG)):
        g_raster = rasterize(gt.vertices, gt.faces, camera)
        g_hit = g_raster.face_id >= 0
        g_normals = np.zeros(g_hit.shape + (3,))
        face = g_raster.face_id[g_hit]
        g_normals[g_hit] = unit(np.einsum("kj,kjc->kc", g_raster.bary[g_hit], gt_corners[face]))
        g_image, g_cover = _encoded_on_white(g_normals, g_hit, k)
        p_raster = rasterize(pred.vertices, pred.faces, camera)
        p_hit = p_raster.face_id >= 0
        union = (g_cover > 0) | (p_hit.reshape(VIEW_SIZE, k, VIEW_SIZE, k).any(axis=(1, 3)))
        for key, with_map in (("normal_psnr_geometry", False), ("normal_psnr_map", True)):
            p_image, _ = _encoded_on_white(_shaded_normals(pred, p_raster, with_map), p_hit, k)
            scores[key].append(psnr(p_image[union], g_image[union]) if union.any() else 100.0)
    return {key: float(np.mean(values)) for key, values in scores.items()}


def evaluate(pred: Mesh, gt: Mesh, samples=100_000, seed=0, colour=True) -> dict:
    """DESIGN.md's metrics of a predicted mesh against the ground truth.

    Returns fscore, precision, recall, chamfer, normal_acc_5 / _10 / _15 and, with colour=True,
    psnr, normal_psnr (face normals, whole frame), normal_psnr_geometry and normal_psnr_map
    (shading normals without and with the normal map, mask union) (floats; see the module
    docstring for the exact definitions).
    """
    center, scale = gt_frame(gt)
    pred, gt = normalise(pred, center, scale), normalise(gt, center, scale)
    pred_pts, pred_nrm = sample_surface(pred, samples, np.random.default_rng(seed))
    gt_pts, gt_nrm = sample_surface(gt, samples, np.random.default_rng(seed))
    scores = geometry_scores(pred_pts, pred_nrm, gt_pts, gt_nrm)
    if colour:
        scores.update(image_scores(pred, gt))
        scores.update(shading_normal_scores(pred, gt))
    return scores
