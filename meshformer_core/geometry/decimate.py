"""The face budget: quadric-error decimation (Garland & Heckbert 1997) and the normals of the
surface it came from.

Every vertex carries the quadric of the planes of its faces (area-weighted); boundary and crease
edges add, for each face beside them, the plane through the edge perpendicular to that face
(weighted FEATURE_WEIGHT, Garland-Heckbert's boundary penalty); a vertex on the outline may
only slide along it, and collapses at a crease may turn no face by more than CREASE_FLIP_COS, so
the outline of an open surface and the sharp edges of a hard one stay where they are. Collapsing edge (a, b) merges the two
quadrics and puts the vertex at the point of least error.

Instead of one collapse at a time from a heap (a Python loop of ~30k steps), the collapses run in
rounds, vectorised: each round takes the cheapest edges, keeps those that are the cheapest within
every face around their ends (so no two chosen collapses touch the same face and each can be
checked and applied on its own), rejects those that would make the surface non-manifold (the link
condition), turn a face over or move it too far from the planes it stands for (MAX_DRIFT), and
applies the rest at once. The order is the greedy order up to that independence, and quadrics
accumulate across rounds as in the original algorithm.
"""

from dataclasses import dataclass, fields

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from meshformer_core.geometry.mesh import face_normals, vertex_normals
from meshformer_core.geometry.meshops import edge_lengths, faces_around, vertex_faces

FEATURE_WEIGHT = 100.0
"""weight of a boundary or crease edge's constraint plane, per squared edge length, against the
face planes' weight per unit area (Garland-Heckbert use 1000 for boundaries; 100 holds outlines
and creases to well under an edge length while letting noise on them go)."""

CREASE_DEGREES = 45.0
"""degrees: an edge whose two faces' normals differ more than this is a crease and kept sharp."""

FLIP_COS = 0.2
"""a collapse is refused when any face around it would turn by more than arccos(FLIP_COS) (78
degrees, i.e. nearly over) or shrink to a sliver of no area."""

CREASE_FLIP_COS = 0.85
"""the same bound (32 degrees) for collapses with an end on a crease, as long as any collapse
passes it (when none does, the creases are noise of a rough surface and take FLIP_COS). The quadrics measure
distances at the vertices only; this is what stops a face from cutting across a crease whose
vertices all stay on their planes (measured on a subdivided cube: 0.2 leaves 26 of 400 faces
cutting corners, 0.85 none). Everywhere else it would stall the decimation of the rough surfaces
marching cubes gives (a reconstructed torus stuck at 7k faces)."""

MAX_DRIFT = 1.0
"""a collapse is refused when its vertex would lie further than MAX_DRIFT times the input's median
edge length from the planes it stands for (the root mean square over its quadric's weights: its
error over the trace of its 3x3 part). The escalated rounds of a rough surface otherwise accept
collapses ten to thirty times costlier than the greedy rounds', whose large faces dip through
the other sheet of a thin shell (the fit's slab, two sheets two fine voxels apart): its inside
shows through (bowl_shell at 5,000 faces: 14.6% of the pixels show a face from behind, 1.0% with
the bound; docs/decisions.md, "Twelfth session"). Smooth surfaces barely meet it: an 82k-face
icosphere still decimates to 500 faces (to 140 where 100 are asked)."""

SLIVER = 1e-10
"""a face whose doubled area is below SLIVER times the sum of two squared edge lengths counts as
having no area (no normal)."""

ROUND_FRACTION = 0.3
"""at most this share of the edges (the cheapest) are candidates in one round; smaller keeps the
order closer to one-at-a-time greedy at the cost of more rounds."""

SINGULAR = 1e-3
"""the optimal position is mid + A^+ (-b - A mid) with the pseudo-inverse of the quadric's 3x3
part A dropping eigenvalues below SINGULAR times the largest: exact where the planes pin the
point, the edge's midpoint along directions they leave free (a crease line, a flat region), so
vertices stay spread and the solve is defined everywhere (Lindstrom 2000)."""

REACH = 0.5
"""the optimal point counts only within REACH edge lengths of the edge's midpoint (else the
collapse takes the better end)."""

INDEPENDENT_PASSES = 6
"""passes of the selection per round: each takes the local minima of the remaining candidates,
checks them, and leaves room for the next (the refused ones drop out, so a cheap edge that turns
a face over cannot block its neighbours)."""

STALLED_PASSES = 64
"""passes of a round after one that collapsed nothing (every valid edge then competes)."""

MAX_ROUNDS = 400
NEAREST_CANDIDATES = 8
"""faces (by nearest centroid) searched for the closest point of the source surface."""


def _plane_quadrics(normals: np.ndarray, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(k, 4, 4) weighted quadrics w p p^T of the planes p = (n, -n.x) through points (k, 3) with
    unit normals (k, 3)."""
    p = np.column_stack([normals, -np.sum(normals * points, axis=1)])
    return weights[:, None, None] * p[:, :, None] * p[:, None, :]


def _accumulate(count: int, index: np.ndarray, quadrics: np.ndarray) -> np.ndarray:
    """(count, 4, 4) sums of quadrics (k, 4, 4) grouped by vertex index (k,)."""
    flat = quadrics.reshape(len(quadrics), 16)
    return np.stack([np.bincount(index, flat[:, c], count) for c in range(16)],
                    axis=1).reshape(count, 4, 4)


def _edges(faces: np.ndarray, count: int):
    """Undirected edges of faces (m, 3): pairs (e, 2) with a < b, the number of faces on each
    (e,), and for every half-edge k * m + f (edge k of face f, from corner k to k + 1) its edge."""
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    lo, hi = half.min(axis=1), half.max(axis=1)
    keys, edge_of, faces_on = np.unique(lo * count + hi, return_inverse=True, return_counts=True)
    return np.column_stack([keys // count, keys % count]), faces_on, edge_of.reshape(-1)


def _initial_quadrics(vertices, faces):
    """(n, 4, 4) quadrics: face planes weighted by area, plus boundary and crease planes; the
    outline (boundary and non-manifold) edges (k, 2); and the crease edges (c, 2)."""
    n, m = len(vertices), len(faces)
    doubled = face_normals(vertices, faces, unit=False)
    area = 0.5 * np.linalg.norm(doubled, axis=1)
    unit = doubled / np.maximum(2.0 * area, 1e-30)[:, None]
    per_face = _plane_quadrics(unit, vertices[faces[:, 0]], area)
    quadrics = _accumulate(n, faces.reshape(-1), np.repeat(per_face, 3, axis=0))
    pairs, faces_on, edge_of = _edges(faces, n)
    face_of_half = np.tile(np.arange(m), 3)
    # Creases: edges with two faces whose normals differ by more than CREASE_DEGREES.
    order = np.argsort(edge_of, kind="stable")
    first = np.searchsorted(edge_of[order], np.arange(len(pairs)))
    two = faces_on == 2
    f0 = face_of_half[order[first[two]]]
    f1 = face_of_half[order[first[two] + 1]]
    feature = faces_on != 2  # boundaries (one face) and non-manifold edges (three or more)
    # Faces of no area (marching cubes leaves some) have no normal, so make no crease.
    flat = area < SLIVER * np.max(np.abs(vertices), initial=1.0) ** 2
    feature[np.flatnonzero(two)] = (np.sum(unit[f0] * unit[f1], axis=1) <
                                    np.cos(np.radians(CREASE_DEGREES))) & ~flat[f0] & ~flat[f1]
    half = np.flatnonzero(feature[edge_of])
    if len(half):
        k, f = half // m, half % m
        a, b = vertices[faces[f, k]], vertices[faces[f, (k + 1) % 3]]
        along = b - a
        normal = np.cross(along, unit[f])
        normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-30)
        extra = _plane_quadrics(normal, a, FEATURE_WEIGHT * np.sum(along * along, axis=1))
        quadrics += _accumulate(n, np.concatenate([faces[f, k], faces[f, (k + 1) % 3]]),
                                np.concatenate([extra, extra]))
    return quadrics, pairs[faces_on != 2], pairs[feature & (faces_on == 2)]


def _edge_errors(quadrics, vertices, pairs):
    """For collapsing edges pairs (e, 2): the quadric's optimal point (e, 3), the errors (e, 3)
    of the optimal point, end a and end b, and near (e,) bool, whether the optimal point lies
    within REACH edge lengths of the edge's midpoint. They depend on the two ends' quadrics and
    positions only, so `_EdgeCache` keeps them across rounds."""
    q = quadrics[pairs[:, 0]] + quadrics[pairs[:, 1]]
    a, b = q[:, :3, :3], q[:, :3, 3]
    mid = 0.5 * (vertices[pairs[:, 0]] + vertices[pairs[:, 1]])
    value, vector = np.linalg.eigh(a)
    keep = value > SINGULAR * value[:, -1:]
    inverse = np.where(keep, 1.0 / np.where(keep, value, 1.0), 0.0)
    residual = -b - np.einsum("eij,ej->ei", a, mid)
    optimal = mid + np.einsum("eij,ej,ej->ei", vector, inverse,
                              np.einsum("eji,ej->ei", vector, residual))
    options = np.stack([optimal, vertices[pairs[:, 0]], vertices[pairs[:, 1]]], axis=1)
    h = np.concatenate([options, np.ones(options.shape[:2] + (1,))], axis=2)
    # On rough surfaces the planes can meet far from the edge; such a point is no placement.
    length = np.linalg.norm(vertices[pairs[:, 1]] - vertices[pairs[:, 0]], axis=1)
    near = np.linalg.norm(optimal - mid, axis=1) <= REACH * length
    return optimal, np.maximum(np.einsum("eki,eij,ekj->ek", h, q, h), 0.0), near


class _EdgeCache:
    """`_edge_errors` of the edges of the last round, carried into the next: a collapse changes
    only its kept vertex (position and quadric), so only the edges at kept vertices need solving
    again (most of a round's edges touch none)."""

    def __init__(self):
        self.keys = np.zeros(0, dtype=np.int64)  # a * count + b of the cached edges, sorted

    def errors(self, quadrics, vertices, pairs):
        """`_edge_errors` of pairs (e, 2) (sorted by a * count + b, as `_edges` gives them)."""
        count = len(vertices)
        keys = pairs[:, 0] * count + pairs[:, 1]
        slot = np.minimum(np.searchsorted(self.keys, keys), max(len(self.keys) - 1, 0))
        hit = (self.keys[slot] == keys) if len(self.keys) else np.zeros(len(keys), dtype=bool)
        optimal, cost = np.zeros((len(pairs), 3)), np.zeros((len(pairs), 3))
        near = np.zeros(len(pairs), dtype=bool)
        if hit.any():
            optimal[hit], cost[hit], near[hit] = (x[slot[hit]] for x in self.cached)
        miss = np.flatnonzero(~hit)
        optimal[miss], cost[miss], near[miss] = _edge_errors(quadrics, vertices, pairs[miss])
        self.keys, self.pairs, self.cached = keys, pairs, (optimal, cost, near)
        return optimal, cost, near

    def renumber(self, changed, index):
        """After a round: drop the edges at vertices changed (n,) bool (moved or merged), and
        renumber the rest through index (n,) (-1 = dropped; it keeps the order of the rest)."""
        pairs = self.pairs
        kept = ~changed[pairs[:, 0]] & ~changed[pairs[:, 1]]
        kept &= (index[pairs[:, 0]] >= 0) & (index[pairs[:, 1]] >= 0)
        count = int(index.max()) + 1
        self.keys = index[pairs[kept, 0]] * count + index[pairs[kept, 1]]
        self.cached = tuple(x[kept] for x in self.cached)


def _placement(errors, vertices, pairs, allowed):
    """Positions (e, 3, 3) to try for collapsing edges pairs (e, 2), cheapest first among those
    of the optimal point, end a and end b that allowed (e, 3) permits, and their errors (e, 3)
    (inf for the positions not permitted); errors is `_edge_errors` of the pairs."""
    optimal, raw, near = errors
    options = np.stack([optimal, vertices[pairs[:, 0]], vertices[pairs[:, 1]]], axis=1)
    allowed = allowed & np.column_stack([near, np.ones((len(near), 2), dtype=bool)])
    cost = np.where(allowed, raw, np.inf)
    order = np.argsort(cost, axis=1, kind="stable")
    return (np.take_along_axis(options, order[..., None], axis=1),
            np.take_along_axis(cost, order, axis=1))


def _local_minima(pairs, rank, faces, count) -> np.ndarray:
    """Indices of the candidate edges (rank (e,) finite; inf = not a candidate) whose rank is the
    least among all candidate edges of all faces around both ends: no two of them have ends on
    a common face, so each can be checked and collapsed on its own."""
    least = np.full(count, np.inf)
    np.minimum.at(least, pairs[:, 0], rank)
    np.minimum.at(least, pairs[:, 1], rank)
    around = np.full(count, np.inf)
    np.minimum.at(around, faces.reshape(-1), np.repeat(least[faces].min(axis=1), 3))
    return np.flatnonzero(np.isfinite(rank) & (rank == around[pairs[:, 0]]) &
                          (rank == around[pairs[:, 1]]))


def _claim(pairs, faces, incidence, count) -> np.ndarray:
    """(count,) bool: the vertices of every face around the ends of edges pairs (k, 2)."""
    claimed = np.zeros(count, dtype=bool)
    claimed[faces[faces_around(pairs.reshape(-1), incidence)].reshape(-1)] = True
    return claimed


def _link_ok(pairs, faces_on, faces, count) -> np.ndarray:
    """(e,) bool: edge collapse keeps the surface a manifold (the ends share exactly the
    neighbours of the faces on the edge) and does not join two boundary loops through the inside."""
    flat = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    adjacency = sparse.coo_matrix((np.ones(len(flat)), (flat[:, 0], flat[:, 1])),
                                  shape=(count, count)).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    common = np.asarray((adjacency @ adjacency)[pairs[:, 0], pairs[:, 1]]).reshape(-1)
    on_boundary = np.zeros(count, dtype=bool)
    on_boundary[pairs[faces_on == 1].reshape(-1)] = True
    interior_joins_boundaries = (faces_on == 2) & on_boundary[pairs[:, 0]] & \
        on_boundary[pairs[:, 1]]
    return (common == faces_on) & (faces_on <= 2) & ~interior_joins_boundaries


def _unflipped(chosen_pairs, positions, vertices, faces, incidence, bound) -> np.ndarray:
    """(c,) bool: no face around chosen edge c turns by more than arccos(bound[c]) when both ends
    move to positions[c] (faces on the edge itself vanish and are not checked); incidence is
    `meshops.vertex_faces` of faces."""
    faces = faces[faces_around(chosen_pairs.reshape(-1), incidence)]
    collapse = np.full(len(vertices), -1)
    collapse[chosen_pairs[:, 0]] = np.arange(len(chosen_pairs))
    collapse[chosen_pairs[:, 1]] = np.arange(len(chosen_pairs))
    corner = collapse[faces]  # (m, 3): at most one collapse per face, by independence
    touched = (corner >= 0).sum(axis=1) == 1
    which = corner[touched].max(axis=1)
    moved = vertices[faces[touched]]
    moved[corner[touched] >= 0] = positions[which]
    old = vertices[faces[touched]]
    before = np.cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])
    doubled = np.cross(moved[:, 1] - moved[:, 0], moved[:, 2] - moved[:, 0])
    length, old_length = np.linalg.norm(doubled, axis=1), np.linalg.norm(before, axis=1)
    scale = np.sum((old[:, 1] - old[:, 0]) ** 2 + (old[:, 2] - old[:, 0]) ** 2, axis=1)
    # A face that had no area (marching cubes leaves some) has no normal to keep: it may take any
    # orientation, as long as it gets an area.
    degenerate = old_length <= SLIVER * scale
    good = np.sum(before * doubled, axis=1) > bound[which] * np.maximum(length * old_length,
                                                                         1e-300)
    good = (good | degenerate) & (length > SLIVER * scale)
    ok = np.ones(len(chosen_pairs), dtype=bool)
    ok[which[~good]] = False
    return ok


def _remap_edges(edges: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Edges (k, 2) through the vertex renumbering index (n,) (-1 = dropped), sorted, without
    the ones collapsed to a point, dropped or repeated."""
    edges = np.sort(index[edges], axis=1)
    return np.unique(edges[(edges[:, 0] != edges[:, 1]) & (edges[:, 0] >= 0)], axis=0)


def _compact(vertices, faces, quadrics, outline, creases):
    """Drop faces with a repeated vertex and vertices no face uses; the outline and crease edges
    (k, 2) follow. Returns them and index (n,), each old vertex's new number (-1: dropped)."""
    f = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) &
              (faces[:, 2] != faces[:, 0])]
    used = np.zeros(len(vertices), dtype=bool)
    used[f.reshape(-1)] = True
    index = np.where(used, np.cumsum(used) - 1, -1)
    return (vertices[used], index[f], quadrics[used], _remap_edges(outline, index),
            _remap_edges(creases, index), index)


def _allowed_options(pairs, features, count) -> np.ndarray:
    """(e, 3) bool: which of the positions (optimal, end a, end b) each edge collapse may use
    without moving a vertex off the outline (features (k, 2): boundary and non-manifold edges):
    a vertex on two outline edges may only slide along one, any other outline vertex (a corner
    of the outline, the end of a non-manifold seam) never moves."""
    degree = np.bincount(features.reshape(-1), minlength=count)
    on = degree > 0
    corner = (degree == 1) | (degree > 2)
    key = features[:, 0] * count + features[:, 1]
    along = np.isin(pairs[:, 0] * count + pairs[:, 1], key)
    a, b = pairs[:, 0], pairs[:, 1]
    free = ~on[a] & ~on[b]
    both = on[a] & on[b] & along
    optimal = free | (both & ~corner[a] & ~corner[b])
    end_a = free | (on[a] & ~on[b]) | (both & ~corner[b])
    end_b = free | (on[b] & ~on[a]) | (both & ~corner[a])
    return np.column_stack([optimal, end_a, end_b])


def decimate(vertices: np.ndarray, faces: np.ndarray, target_faces: int):
    """Quadric-error decimation of a triangle mesh to about target_faces faces (never more faces
    removed than asked; fewer where no further collapse keeps the surface valid).

    vertices (n, 3) float, faces (m, 3) int (counter-clockwise, orientation kept) ->
    vertices (n', 3) float64, faces (m', 3) int64 with m' close to min(m, target_faces); the
    vertices are a subset of moved input vertices, in the input's frame. Deterministic.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3).copy()
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    target_faces = max(int(target_faces), 4)
    quadrics, features, creases = _initial_quadrics(vertices, faces)
    vertices, faces, quadrics, features, creases, _ = _compact(vertices, faces, quadrics,
                                                               features, creases)
    cache = _EdgeCache()
    drift = MAX_DRIFT * np.median(edge_lengths(vertices, faces))
    # Escalation when a round collapses nothing: 0 the cheapest edges compete, 1 every valid
    # edge, 2 every valid edge and creases bound like the rest (rough surfaces, where "creases"
    # are noise, would stall otherwise).
    stalled = 0
    for _ in range(MAX_ROUNDS):
        excess = len(faces) - target_faces
        if excess <= 0:
            break
        count = len(vertices)
        pairs, faces_on, _ = _edges(faces, count)
        incidence = vertex_faces(faces, count)
        allowed = _allowed_options(pairs, features, count)
        crease = np.zeros(count, dtype=bool)
        crease[creases.reshape(-1)] = True
        weight = np.trace(quadrics[:, :3, :3], axis1=1, axis2=2)  # (n,) the planes' weights
        valid = np.flatnonzero(_link_ok(pairs, faces_on, faces, count) & allowed.any(axis=1))
        errors = [x[valid] for x in cache.errors(quadrics, vertices, pairs)]
        options, cost = _placement(errors, vertices, pairs[valid], allowed[valid])
        wanted = len(valid) if stalled else max(1, min(int(ROUND_FRACTION * len(pairs)),
                                                       len(valid)))
        cheapest = np.argpartition(cost[:, 0], wanted - 1)[:wanted] if wanted < len(valid) \
            else np.arange(len(valid))
        cheapest = cheapest[np.lexsort((cheapest, cost[cheapest, 0]))]
        rank = np.full(len(pairs), np.inf)
        rank[valid[cheapest]] = np.arange(len(cheapest))
        final_rank = rank.copy()  # rank is used up by the passes
        slot = np.full(len(pairs), -1)
        slot[valid] = np.arange(len(valid))
        chosen, moved_to = [], []
        for _ in range(STALLED_PASSES if stalled else INDEPENDENT_PASSES):
            picked = _local_minima(pairs, rank, faces, count)
            if len(picked) == 0:
                break
            # Each collapse takes the cheapest of its positions that turns no face over; those
            # with none drop out, those placed claim the faces around them for this round.
            place = np.full((len(picked), 3), np.nan)
            for k in range(options.shape[1]):
                todo = np.flatnonzero(np.isnan(place[:, 0]) &
                                      np.isfinite(cost[slot[picked], k]))
                if len(todo) == 0:
                    break
                trial = options[slot[picked[todo]], k]
                ends = pairs[picked[todo]]
                bound = np.where(crease[ends].any(axis=1) & (stalled < 2), CREASE_FLIP_COS,
                                 FLIP_COS)
                ok = _unflipped(ends, trial, vertices, faces, incidence, bound)
                ok &= cost[slot[picked[todo]], k] <= drift ** 2 * weight[ends].sum(axis=1)
                place[todo[ok]] = trial[ok]
            placed = ~np.isnan(place[:, 0])
            chosen.append(picked[placed])
            moved_to.append(place[placed])
            rank[picked] = np.inf
            claimed = _claim(pairs[picked[placed]], faces, incidence, count)
            rank[claimed[pairs[:, 0]] | claimed[pairs[:, 1]]] = np.inf
        chosen = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
        moved_to = np.concatenate(moved_to) if moved_to else np.zeros((0, 3))
        if len(chosen) == 0:
            if stalled == 2:
                break
            stalled += 1
            continue
        stalled = 0
        # An interior collapse removes two faces, a boundary one one: no more than needed.
        first = np.argsort(final_rank[chosen], kind="stable")[:(excess + 1) // 2]
        chosen, moved_to = chosen[first], moved_to[first]
        keep, gone = pairs[chosen, 0], pairs[chosen, 1]
        vertices[keep] = moved_to
        quadrics[keep] += quadrics[gone]
        remap = np.arange(count)
        remap[gone] = keep
        vertices, faces, quadrics, features, creases, index = _compact(
            vertices, remap[faces], quadrics, remap[features], remap[creases])
        changed = np.zeros(count, dtype=bool)
        changed[keep] = changed[gone] = True
        cache.renumber(changed, index)
    return vertices, faces


@dataclass
class _Triangles:
    """What the closest-point test needs of triangles (a, b, c): corner a, edges ab, ac (m, 3)
    and the edges' dot products d00 = ab.ab, d01 = ab.ac, d11 = ac.ac and the Gram determinant
    denom (m,): fixed per triangle, so a source surface computes them once for all queries."""

    a: np.ndarray
    ab: np.ndarray
    ac: np.ndarray
    d00: np.ndarray
    d01: np.ndarray
    d11: np.ndarray
    denom: np.ndarray

    @classmethod
    def of(cls, a, b, c) -> "_Triangles":
        ab, ac = b - a, c - a
        d00, d01, d11 = (np.einsum("ij,ij->i", x, y) for x, y in ((ab, ab), (ab, ac), (ac, ac)))
        return cls(a, ab, ac, d00, d01, d11, np.maximum(d00 * d11 - d01 * d01, 1e-30))

    def take(self, index: np.ndarray) -> "_Triangles":
        """The triangles at index (k,) int64 (np.take: row gathers by fancy indexing are 4-10x
        slower in numpy 1.26 and 2.5)."""
        return _Triangles(*(np.take(getattr(self, f.name), index, axis=0)
                            for f in fields(self)))


def _closest_on_triangles(p, tri: _Triangles):
    """Closest points of triangles `tri` (k of them) each to points p (k, 3): barycentrics
    (k, 3) and squared distances (k,). Where p projects into its triangle the projection is the
    closest point; only the others search the three edges."""
    ap = p - tri.a
    d20, d21 = np.einsum("ij,ij->i", ap, tri.ab), np.einsum("ij,ij->i", ap, tri.ac)
    v = (tri.d11 * d20 - tri.d01 * d21) / tri.denom
    w = (tri.d00 * d21 - tri.d01 * d20) / tri.denom
    bary = np.column_stack([1.0 - v - w, v, w])
    inside = (bary >= 0).all(axis=1)
    best = np.full(len(p), np.inf)
    offset = v[inside, None] * tri.ab[inside] + w[inside, None] * tri.ac[inside] - ap[inside]
    best[inside] = np.einsum("ij,ij->i", offset, offset)
    out = np.flatnonzero(~inside)
    a = tri.a[out]
    corners = (a, a + tri.ab[out], a + tri.ac[out])
    q = p[out]
    for i, j in ((0, 1), (1, 2), (2, 0)):
        start, edge = corners[i], corners[j] - corners[i]
        t = np.clip(np.einsum("ij,ij->i", q - start, edge) /
                    np.maximum(np.einsum("ij,ij->i", edge, edge), 1e-30), 0.0, 1.0)
        gap = start + t[:, None] * edge - q
        d = np.einsum("ij,ij->i", gap, gap)
        closer = d < best[out]
        better = out[closer]
        bary[better] = 0.0
        bary[better, i], bary[better, j] = 1.0 - t[closer], t[closer]
        best[better] = d[closer]
    return bary, best


class SourceNormals:
    """The smooth normals of a mesh's surface at the point nearest to any query point: the
    targets that carry a full-resolution surface's detail into the normal map of its decimated
    copy (texture.bake.bake_normal_map's normal_fn).

    vertices (n, 3), faces (m, 3) of the source surface; calling with points (k, 3) returns
    (k, 3) unit normals (area-weighted vertex normals interpolated at the closest point, searched
    among the NEAREST_CANDIDATES faces with the nearest centroids).
    """

    CHUNK = 65536  # points per batch (bounds the memory of the candidate arrays)

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.normals = vertex_normals(self.vertices, self.faces)
        corners = np.take(self.vertices, self.faces, axis=0)
        self.triangles = _Triangles.of(corners[:, 0], corners[:, 1], corners[:, 2])
        self.tree = cKDTree(corners.mean(axis=1))

    def __call__(self, points: np.ndarray) -> np.ndarray:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        k = min(NEAREST_CANDIDATES, len(self.faces))
        out = np.zeros((len(points), 3))
        for start in range(0, len(points), self.CHUNK):
            p = points[start:start + self.CHUNK]
            cand = self.tree.query(p, k=k, workers=-1)[1].reshape(-1)
            bary, d2 = _closest_on_triangles(np.repeat(p, k, axis=0), self.triangles.take(cand))
            pick = np.argmin(d2.reshape(len(p), k), axis=1)
            rows = np.arange(len(p)) * k + pick
            corner_normals = np.take(self.normals, self.faces[cand[rows]], axis=0)
            out[start:start + len(p)] = np.einsum("kj,kjc->kc", bary[rows], corner_normals)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-20)
