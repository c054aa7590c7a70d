"""Geometry enhancement, Nehab et al. 2005 ("Efficiently combining positions and normals
for precise 3D geometry"), and the multi-view normal targets it aligns the mesh to.

`combine_positions_normals` has one unknown per vertex, its displacement d_i along a move
direction m_i (the target normal blended with the current normal by confidence; p_i' = p_i + d_i
m_i), and minimises

    lam^2 sum_i ((p_i' - a_i) . m_i)^2  +  (1 - lam)^2 sum_(faces, corners k) (w_k / f_k) (t_k . (p_b' - p_a'))^2

where a_i is vertex i's anchor (its input position), and for every corner k of every face, (a, b)
is the face's side opposite k: t_k, vertex k's target unit normal, must be orthogonal to the
tangents of its one-ring. The opposite sides are Nehab's central differences, orthogonal to the
normal at k to second order on a smooth surface; the edges from k itself dip below k's tangent
plane by half the curvature times their length squared (on benchmarks/enhance.py they gave 2.92
and 2.25 degrees on cow and fandisk, against 2.85 and 2.22 with the opposite sides).
f_k is the number of faces around vertex k, so that each vertex's normal constraints share one
unit of weight: this is the weighting of Nehab's own mesh implementation (mesh_opt), so `lam`
means what it means there and the two solve the same problem (benchmarks/enhance.py).
w_k in [0, 1] is the target's confidence (0 = no target: the vertex keeps
only its position term). Both terms are lengths squared, so the balance does not depend on the
mesh's scale. With the directions fixed it is linear least squares in d, solved through its
normal equations (symmetric positive definite: lam > 0 on the diagonal) by conjugate gradients;
the directions are recomputed between iterations until they hold still.

All arrays are world frame (Z up); faces counter-clockwise seen from outside.
"""

import numpy as np
import scipy.sparse as sp

from meshformer_core.geometry.cameras import directions_to_camera, project
from meshformer_core.geometry.linalg import solve_spd
from meshformer_core.geometry.mesh import vertex_normals
from meshformer_core.geometry.meshops import edge_lengths
from meshformer_core.geometry.raster import rasterize
from meshformer_core.geometry.sampling import sample_masked

CONVERGED = 1e-4  # largest change of a move direction (unit vector) that ends the iterations


def _normal_system(vertices, directions, faces, targets, weights, lam, offsets):
    """Sparse matrix A (3m + n, n) and right-hand side b (3m + n,) of the least-squares problem
    min |A d - b|^2 of one iteration (see the module docstring): vertices move along
    `directions` (n, 3), and offsets (n,) are their displacements from the anchors along them."""
    n = len(vertices)
    faces_around = np.maximum(np.bincount(faces.ravel(), minlength=n), 1)
    rows, cols, vals, rhs = [], [], [], []
    # One residual per face corner k with opposite side (a, b): t_k . (p_b' - p_a').
    for corner in range(3):
        k, a, b = (faces[:, (corner + s) % 3] for s in range(3))
        scale = (1.0 - lam) * np.sqrt(weights[k] / faces_around[k])
        t = targets[k]
        r = corner * len(faces) + np.arange(len(faces))
        rows += [r, r]
        cols += [b, a]
        vals += [scale * np.einsum("ij,ij->i", t, directions[b]),
                 -scale * np.einsum("ij,ij->i", t, directions[a])]
        rhs.append(-scale * np.einsum("ij,ij->i", t, vertices[b] - vertices[a]))
    r = 3 * len(faces) + np.arange(n)
    rows.append(r)
    cols.append(np.arange(n))
    vals.append(np.full(n, lam))
    rhs.append(-lam * offsets)
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(3 * len(faces) + n, n))
    return a, np.concatenate(rhs)


def _move_directions(normals, targets, weights):
    """(n, 3) unit directions the vertices move along: the target normal blended with the
    current one by confidence. Moving along the target rather than the (noisy) current normal
    keeps vertices from sliding sideways across the surface."""
    blend = weights[:, None] * targets + (1.0 - weights[:, None]) * normals
    length = np.linalg.norm(blend, axis=1, keepdims=True)
    return np.where(length > 1e-6, blend / np.maximum(length, 1e-12), normals)


def combine_positions_normals(vertices, faces, target_normals, weights=None, lam=0.1,
                              iterations=3, anchor=None):
    """Move the vertices along their normals so that the mesh's tangents become orthogonal to the
    target normals, while staying near their positions.

    vertices (n, 3), faces (m, 3) int64, target_normals (n, 3) unit (any length is normalised;
    zero rows count as no target), weights (n,) in [0, 1] or None (all 1), lam in (0, 1] the
    weight of the position term, anchor (n, 3) the positions it holds the vertices to (None: the
    input vertices). Returns the new vertices (n, 3) float64.
    """
    if not 0.0 < lam <= 1.0:
        raise ValueError(f"lam must be in (0, 1], got {lam}")
    v = np.array(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    targets = np.asarray(target_normals, dtype=np.float64)
    length = np.linalg.norm(targets, axis=1, keepdims=True)
    targets = targets / np.maximum(length, 1e-12)
    w = np.ones(len(v)) if weights is None else np.clip(np.asarray(weights, np.float64), 0, 1)
    w = np.where(length[:, 0] > 1e-12, w, 0.0)
    anchor = v.copy() if anchor is None else np.asarray(anchor, dtype=np.float64)
    directions = None
    for _ in range(iterations):
        previous, directions = directions, _move_directions(vertex_normals(v, faces), targets, w)
        # The directions are the problem's only nonlinearity: once they hold still, the next
        # solve would return the same positions.
        if previous is not None and np.abs(directions - previous).max() < CONVERGED:
            break
        offsets = np.einsum("ij,ij->i", v - anchor, directions)
        a, b = _normal_system(v, directions, faces, targets, w, lam, offsets)
        # A well-conditioned shifted Laplacian: tens of CG iterations, far cheaper than a
        # factorisation; without convergence the last iterate is still a good descent: kept.
        d, _ = solve_spd((a.T @ a).tocsr(), a.T @ b)
        v = v + d[:, None] * directions
    return v


def _visible(depth_buffer, xy, depth, tolerance):
    """(n,) bool: a vertex is visible when its depth is not behind the z-buffer at its pixel by more than `tolerance` (metres)."""
    h, w = depth_buffer.shape
    col = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, h - 1)
    on_screen = (xy[:, 0] >= 0) & (xy[:, 0] < w) & (xy[:, 1] >= 0) & (xy[:, 1] < h) & (depth > 0)
    return on_screen & (depth <= depth_buffer[row, col] + tolerance)


def gather_target_normals(vertices, faces, views, tolerance=None):
    """Per-vertex target normals from the views' normal maps.

    vertices (n, 3), faces (m, 3), views a ViewSet (world-space unit normal maps). A vertex
    takes a view's normal where it is visible there (its depth matches the z-buffer within
    `tolerance`, by default 1.5 mean edge lengths) and faces the camera; the views' bilinearly
    sampled normals are averaged with weight cos(angle between the vertex normal and the direction
    back along its ray to the camera). Returns normals (n, 3) unit (zeros where no view sees the
    vertex) and weights (n,) in [0, 1], the largest of those cosines (0 = unseen).
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    normals = vertex_normals(vertices, faces)
    if tolerance is None:
        tolerance = 1.5 * edge_lengths(vertices, faces).mean()
    total = np.zeros_like(vertices)
    best = np.zeros(len(vertices))
    for k in np.flatnonzero(views.has_normal):
        camera = views.camera(k)
        raster = rasterize(vertices, faces, camera)
        xy, depth = project(vertices, camera)
        to_camera = directions_to_camera(vertices, camera)
        cosine = np.einsum("ij,ij->i", normals, to_camera)
        sampled, coverage = sample_masked(views.normal[k], views.mask[k], xy)
        seen = _visible(raster.depth, xy, depth, tolerance) & (cosine > 0) \
            & (coverage > 0.5)
        weight = np.where(seen, cosine, 0.0)
        total += weight[:, None] * sampled
        best = np.maximum(best, weight)
    length = np.linalg.norm(total, axis=1, keepdims=True)
    return np.where(length > 1e-12, total / np.maximum(length, 1e-12), 0.0), best
