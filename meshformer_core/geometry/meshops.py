"""Mesh operations every stage shares: edges, the faces around vertices, ragged runs, the
uniform Laplacian, smoothing and relaxation, connected components, midpoint subdivision, fold
repair, welding and shading normals.

Meshes are vertices (n, 3) float64 world and faces (m, 3) int64, counter-clockwise seen from
outside (geometry/mesh.py). Every tunable is an argument: the callers' configurations
(fit/config.py) hold the values.
"""

import hashlib

import numpy as np
import scipy.sparse as sp

from meshformer_core.geometry.mesh import face_normals, vertex_normals
from meshformer_core.geometry.sampling import unit


def ragged(counts: np.ndarray):
    """Enumerate runs of the given lengths (n,) int64: owner (c,) the run of each element and
    offset (c,) its place within the run, c = counts.sum()."""
    owner = np.repeat(np.arange(len(counts)), counts)
    return owner, np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)


def vertex_faces(faces: np.ndarray, count: int):
    """The faces around each of count vertices, compressed: start (count + 1,) int64 and face
    (3m,) int64, vertex v's faces being face[start[v]:start[v + 1]]."""
    start = np.zeros(count + 1, dtype=np.int64)
    np.cumsum(np.bincount(faces.reshape(-1), minlength=count), out=start[1:])
    return start, np.argsort(faces.reshape(-1), kind="stable") // 3


def faces_around(vertex_ids: np.ndarray, incidence) -> np.ndarray:
    """Sorted unique indices of the faces around any of vertex_ids (k,), through incidence
    (`vertex_faces`)."""
    start, face = incidence
    owner, offset = ragged(start[vertex_ids + 1] - start[vertex_ids])
    return np.unique(face[start[vertex_ids][owner] + offset])


_last_edge_index = {}  # the faces' digest -> their edge_index (read-only): one entry


def edge_index(faces: np.ndarray):
    """Undirected edges of a triangle mesh: edges (e, 2) int64, each once, lower index first, and
    inverse (m, 3) int64, the edge of each face's sides 01, 12, 20 (both read-only).

    The last mesh's answer is kept, keyed by a digest of its faces: the enhancement's passes, the
    relaxations between them and the silhouette fits ask again for the same faces (24 times in a
    default fit; hashing 120k faces takes 3 ms, the edges 30 ms)."""
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    key = (faces.shape, hashlib.blake2b(faces.view(np.uint8), digest_size=16).digest())
    if key not in _last_edge_index:
        sides = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        n = int(sides.max()) + 1 if len(sides) else 1
        # 1-D keys sort far faster than rows.
        keys, inverse = np.unique(sides[:, 0] * n + sides[:, 1], return_inverse=True)
        answer = np.stack([keys // n, keys % n], axis=1), inverse.reshape(-1, 3)
        for array in answer:
            array.setflags(write=False)
        _last_edge_index.clear()
        _last_edge_index[key] = answer
    return _last_edge_index[key]


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """(e, 2) int64 undirected edges of a triangle mesh, each once, lower index first."""
    return edge_index(faces)[0]


def edge_lengths(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(e,) float64 lengths of the mesh's undirected edges (`unique_edges` order), in the
    vertices' units."""
    edges = unique_edges(faces)
    return np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)


def umbrella(faces: np.ndarray, n: int):
    """The mesh graph of n vertices as (adjacency (n, n) csr, 1 over each vertex's degree (n,)):
    the uniform ("umbrella") Laplacian of v is inv_degree * (adjacency @ v) - v."""
    edges = unique_edges(faces)
    adj = sp.coo_matrix((np.ones(2 * len(edges)), (edges.ravel(), edges[:, ::-1].ravel())),
                        shape=(n, n)).tocsr()
    return adj, 1.0 / np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1)


def graph_laplacian(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, n) csr combinatorial Laplacian D - A of the mesh graph (D the degrees, A the
    adjacency, every edge once): symmetric positive semi-definite, zero on constants."""
    adj, _ = umbrella(faces, n)
    return sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj


def taubin_smooth(vertices, faces, iterations: int, lam: float = 0.5, mu: float = -0.53):
    """Taubin's lambda|mu smoothing (uniform Laplacian): removes voxel-scale ripples without
    shrinking the shape; lam > 0 smooths, mu < -lam inflates back. Returns vertices (n, 3)."""
    adj, inv_degree = umbrella(faces, len(vertices))
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        for factor in (lam, mu):
            v = v + factor * (inv_degree[:, None] * (adj @ v) - v)
    return v


def tangential_relax(vertices, faces, iterations: int, step: float):
    """Move each vertex towards its neighbours' centroid within its tangent plane, `iterations`
    times by `step` (share of the way): evens out stretched triangles without changing the shape
    to first order. Returns vertices (n, 3) float64."""
    adj, inv_degree = umbrella(faces, len(vertices))
    v = np.array(vertices, dtype=np.float64)
    for _ in range(iterations):
        normals = vertex_normals(v, faces)
        d = inv_degree[:, None] * (adj @ v) - v
        d -= np.einsum("ij,ij->i", d, normals)[:, None] * normals
        v = v + step * d
    return v


def drop_small_components(vertices, faces, min_share: float):
    """Remove connected components with fewer than `min_share` (0..1) of the faces (floaters)
    and the vertices no face uses. Returns vertices (n', 3), faces (m', 3)."""
    n = len(vertices)
    edges = unique_edges(faces)
    graph = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = sp.csgraph.connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    counts = np.bincount(face_label)
    faces = faces[counts[face_label] >= min_share * len(faces)]
    used = np.unique(faces)
    remap = np.full(n, -1)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[faces]


def subdivide_midpoint(vertices, faces, times: int = 1):
    """Midpoint subdivision: each triangle into 4, `times` times (positions unchanged in shape).

    vertices (n, d) (positions, optionally with extra coordinates such as UVs), faces (m, 3) ->
    (n', d) float64, (4^times m, 3) int64; the original vertices keep their indices, orientation
    is preserved.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    for _ in range(times):
        edges, inverse = edge_index(f)
        mid = len(v) + inverse  # (m, 3): midpoints of sides 01, 12, 20
        v = np.concatenate([v, v[edges].mean(axis=1)], axis=0)
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = mid[:, 0], mid[:, 1], mid[:, 2]
        f = np.concatenate([np.stack(t, axis=1) for t in
                            ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))], axis=0)
    return v, f


def undo_folds(before, after, faces, halvings: int):
    """Take back the part of a step (before -> after, (n, 3) each) that folds triangles over.

    A face whose normal turns by more than 90 degrees in the step has folded; its vertices'
    moves are halved, up to `halvings` times, and then dropped, until no face of the step folds
    (where neighbouring move directions cross, on a thin part or a fold, a full step flips the
    small triangles between them). Returns vertices (n, 3) float64.
    """
    before = np.asarray(before, dtype=np.float64)
    step = np.asarray(after, dtype=np.float64) - before
    start = face_normals(before, faces)
    for attempt in range(halvings + 1):
        moved = before + step
        folded = np.einsum("ij,ij->i", face_normals(moved, faces), start) < 0
        if not folded.any():
            break
        back = np.unique(faces[folded])
        step[back] *= 0.5 if attempt < halvings else 0.0
    return before + step


def weld(vertices: np.ndarray) -> np.ndarray:
    """(n,) int64 index of each vertex's position among the distinct positions: UV seams
    duplicate vertices, welding joins the copies again."""
    _, inverse = np.unique(vertices, axis=0, return_inverse=True)
    return inverse.reshape(-1).astype(np.int64)


def shading_normals(mesh) -> np.ndarray:
    """(n, 3) unit normals a Mesh is shaded with: the file's vertex normals when it has them,
    else area-weighted normals of the welded mesh (copies of a vertex along UV seams get the same
    normal, so seams do not show). The glTF and OBJ writers store these, and the normal map is
    baked against them."""
    if mesh.vertex_normals is not None:
        return unit(np.asarray(mesh.vertex_normals, dtype=np.float64))
    welded = weld(mesh.vertices)
    positions = np.zeros((welded.max() + 1, 3))
    positions[welded] = mesh.vertices
    return vertex_normals(positions, welded[mesh.faces])[welded]
