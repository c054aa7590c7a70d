"""Dual marching cubes (one vertex per surface patch of a cell, quads across
sign-changing edges), after Nielsen 2004.

Conventions: the SDF is negative inside. Samples sit on a lattice: lattice point (i, j, k) is at
world position ``origin + voxel_size * (i, j, k)``; a *cell* is the cube whose lowest corner is a
lattice point. The surface crosses a cell in one or more *patches*: the cell's sign-changing edges
are linked through the cell's faces (on a face, the contour joins the two crossings around a
corner that differs from the other three; on an ambiguous face, two diagonal corners inside and
two outside, the asymptotic decider's saddle value says which pair of corners the contours cut
off), and each closed loop of links is one patch. Each patch gets one vertex, the mean of the
linearly interpolated zero crossings on its edges. One vertex per cell instead would join two
sheets that pass through one cell (a thin part, a narrow gap) into non-manifold edges and folded
triangles. Each sign-changing lattice edge whose 4 surrounding cells all exist gives one quad over
the vertices of the patches that hold it in those cells, split along its shorter diagonal and
ordered counter-clockwise seen from outside (its normal points from the negative end to the
positive end of the edge).

Both entry points accept numpy arrays or torch tensors. With torch, the vertex positions are computed
with torch operations from the SDF values, so they carry gradients to them (training uses this); the
topology (which cells, patches and faces exist) is discrete and computed from detached values.
"""

import numpy as np

# Corner k of a cell is at offset (k & 1, k >> 1 & 1, k >> 2 & 1) from its lowest corner.
CORNERS = np.array([[k & 1, (k >> 1) & 1, (k >> 2) & 1] for k in range(8)], dtype=np.int64)
# The 12 cell edges as pairs of corner numbers that differ in exactly one axis bit.
EDGES = np.array([(a, a | bit) for bit in (1, 2, 4) for a in range(8) if not a & bit], dtype=np.int64)
# EDGE_OF[k, a]: the cell edge from corner k along axis a (k without bit a), -1 otherwise.
EDGE_OF = np.full((8, 3), -1, dtype=np.int64)
EDGE_OF[EDGES[:, 0], np.log2(EDGES[:, 1] - EDGES[:, 0]).astype(np.int64)] = np.arange(12)
# The 6 cell faces as 4 corners in cyclic order (axis a fixed at side 0 or 1).
FACES = np.array([[c | (s << a) for c in ((0, 1 << b, (1 << b) | (1 << d), 1 << d))]
                  for a in range(3) for s in (0, 1)
                  for b, d in [tuple(x for x in range(3) if x != a)]], dtype=np.int64)
# FACE_EDGES[f, i]: the cell edge between corners i and i + 1 (cyclic) of face f.
FACE_EDGES = np.array([[next(e for e, (p, q) in enumerate(EDGES) if {p, q} == {f[i], f[(i + 1) % 4]})
                        for i in range(4)] for f in FACES], dtype=np.int64)


class _LatticeIndex:
    """Lookup from integer lattice coordinates (k, 3) to their row in a point list, by sorted keys."""

    def __init__(self, coords: np.ndarray):
        self.low = coords.min(axis=0) - 2  # margin so that neighbours at -1 / +1 stay in range
        self.dims = coords.max(axis=0) - self.low + 3
        keys = self._key(coords)
        self.order = np.argsort(keys, kind="stable")
        self.sorted = keys[self.order]

    def _key(self, coords: np.ndarray) -> np.ndarray:
        c = coords - self.low
        return (c[..., 0] * self.dims[1] + c[..., 1]) * self.dims[2] + c[..., 2]

    def lookup(self, coords: np.ndarray) -> np.ndarray:
        """Row of each query point (..., 3), or -1 where it is not in the list."""
        inside = np.all((coords > self.low) & (coords < self.low + self.dims), axis=-1)
        keys = np.where(inside, self._key(np.clip(coords, self.low, self.low + self.dims - 1)), -1)
        pos = np.clip(np.searchsorted(self.sorted, keys), 0, len(self.sorted) - 1)
        found = inside & (self.sorted[pos] == keys)
        return np.where(found, self.order[pos], -1)


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def _to_numpy(x) -> np.ndarray:
    return x.detach().cpu().numpy() if _is_torch(x) else np.asarray(x)


def _constant_like(values, array: np.ndarray):
    """`array` as the same kind of array (and for torch, dtype and device) as `values`."""
    if _is_torch(values):
        import torch
        dtype = values.dtype if array.dtype.kind == "f" else None
        return torch.as_tensor(array, dtype=dtype, device=values.device)
    return array


def _patch_labels(case: int, joined: int) -> np.ndarray:
    """Patch number (12,) int64 of each cell edge, -1 where the edge does not cross.

    case: bit k set when corner k is inside; joined: bit f set when face f is ambiguous and its
    saddle is inside, so that its two inside corners are connected across it.
    """
    inside = [(case >> k) & 1 for k in range(8)]
    crosses = [inside[p] != inside[q] for p, q in EDGES]
    parent = list(range(12))

    def root(e):
        while parent[e] != e:
            e = parent[e]
        return e

    for f, (corners, edges) in enumerate(zip(FACES, FACE_EDGES)):
        flags = [inside[c] for c in corners]
        crossing = [e for e in edges if crosses[e]]
        if len(crossing) == 2:
            parent[root(crossing[0])] = root(crossing[1])
        elif len(crossing) == 4:  # ambiguous: the contours cut off the corners not joined
            for i in range(4):
                if flags[i] != (joined >> f) & 1:
                    parent[root(edges[i - 1])] = root(edges[i])  # the two sides of corner i
    roots = sorted({root(e) for e in range(12) if crosses[e]})
    return np.array([roots.index(root(e)) if crosses[e] else -1 for e in range(12)])


_PATCHES = {}  # (case | joined << 8) -> _patch_labels, filled on demand


def cell_patches(corner_values: np.ndarray) -> np.ndarray:
    """Patch number (c, 12) int64 of each edge of each cell, -1 where it does not cross.

    corner_values (c, 8) float: SDF at the cells' corners (CORNERS order), negative inside.
    """
    inside = corner_values < 0
    case = (inside * (1 << np.arange(8))).sum(axis=1)
    joined = np.zeros(len(corner_values), dtype=np.int64)
    for f, (c0, c1, c2, c3) in enumerate(FACES):
        v0, v1, v2, v3 = (corner_values[:, c] for c in (c0, c1, c2, c3))
        ambiguous = (inside[:, c0] == inside[:, c2]) & (inside[:, c1] == inside[:, c3]) \
            & (inside[:, c0] != inside[:, c1])
        with np.errstate(divide="ignore", invalid="ignore"):
            saddle = (v0 * v2 - v1 * v3) / (v0 + v2 - v1 - v3)
        joined |= (ambiguous & (saddle < 0)).astype(np.int64) << f
    keys, inverse = np.unique(case | (joined << 8), return_inverse=True)
    for key in keys:
        if int(key) not in _PATCHES:
            _PATCHES[int(key)] = _patch_labels(int(key) & 0xFF, int(key) >> 8)
    return np.stack([_PATCHES[int(k)] for k in keys])[inverse.reshape(-1)]


def _patch_vertices(corner_values, cells: np.ndarray, members: np.ndarray, origin,
                    voxel_size: float):
    """World positions (v, 3) of patch vertices: the mean zero crossing of each patch's edges.

    corner_values (v, 8) numpy or torch: SDF at the corners of each vertex's cell (CORNERS
    order); cells (v, 3) int64 those cells' lowest-corner lattice coordinates; members (v, 12)
    bool, the patch's edges. Differentiable in `corner_values`.
    """
    v0, v1 = corner_values[:, EDGES[:, 0]], corner_values[:, EDGES[:, 1]]  # (v, 12)
    crossing = _constant_like(corner_values, members)
    # Denominators of edges without a crossing are replaced so that no 0/0 poisons the gradient.
    if _is_torch(corner_values):
        import torch
        t = v0 / torch.where(crossing, v0 - v1, torch.ones_like(v0))
        t = torch.where(crossing, t, torch.zeros_like(t))
    else:
        t = np.where(crossing, v0 / np.where(crossing, v0 - v1, 1.0), 0.0)
    start = _constant_like(corner_values, CORNERS[EDGES[:, 0]].astype(np.float64))  # (12, 3)
    step = _constant_like(corner_values, (CORNERS[EDGES[:, 1]] - CORNERS[EDGES[:, 0]]).astype(np.float64))
    local = start[None] + t[..., None] * step[None]  # (v, 12, 3) in cell units
    weights = _constant_like(corner_values, members.astype(np.float64))
    mean = (local * weights[..., None]).sum(1) / weights.sum(1)[:, None]
    base = _constant_like(corner_values, cells.astype(np.float64) * voxel_size
                          + np.asarray(origin, dtype=np.float64))
    return base + voxel_size * mean


class LatticeTopology:
    """The connectivity of a sparse lattice that dual marching cubes needs, independent of the SDF
    values, so that a lattice extracted many times (the fit engine's rounds) pays for the lookups
    once. points (p, 3) int64 unique lattice coordinates; all rows below index `points`, -1 where
    the point is missing:
      corners (p, 8) int32, the corners of the cell whose lowest corner is each point (CORNERS
        order); complete (p,) bool, all 8 exist;
      neighbours (3, p) int32, the point one step along each axis;
      rings (3, p, 4) int32, for the edge along axis a from each point, the four cells around it
        (lowest corners P - e_b - e_c, P - e_c, P, P - e_b with (a, b, c) cyclic: that order
        turns counter-clockwise about +a), -1 where a cell is missing or incomplete.
    """

    def __init__(self, points: np.ndarray):
        self.points = np.asarray(points, dtype=np.int64).reshape(-1, 3)
        index = _LatticeIndex(self.points)
        self.corners = index.lookup(self.points[:, None, :] + CORNERS[None]).astype(np.int32)
        self.complete = np.all(self.corners >= 0, axis=1)
        eye = np.eye(3, dtype=np.int64)
        self.neighbours = np.stack([index.lookup(self.points + eye[a]) for a in range(3)]
                                   ).astype(np.int32)
        cell_row = np.where(self.complete, np.arange(len(self.points)), -1)
        rings = []
        for a in range(3):
            b, c = (a + 1) % 3, (a + 2) % 3
            offsets = [-eye[b] - eye[c], -eye[c], np.zeros(3, dtype=np.int64), -eye[b]]
            rows = np.stack([index.lookup(self.points + o) for o in offsets], axis=1)
            rings.append(np.where(rows >= 0, cell_row[np.maximum(rows, 0)], -1))
        self.rings = np.stack(rings).astype(np.int32)


def _quads(topology: LatticeTopology, inside: np.ndarray, vertex_at) -> np.ndarray:
    """Quads (q, 4) of vertex numbers, counter-clockwise seen from outside: one per sign-changing
    lattice edge whose four surrounding cells all exist. inside (p,) bool (SDF < 0);
    vertex_at(cells (e,) point rows, edges (e,) cell edge numbers) -> the vertex numbers of the
    patches that hold those edges in those cells."""
    quads = []
    eye = np.eye(3, dtype=np.int64)
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        other = topology.neighbours[a]
        has = other >= 0
        changes = np.zeros(len(inside), dtype=bool)
        changes[has] = inside[has] != inside[other[has]]
        ring = topology.rings[a][changes]  # (e, 4)
        complete = np.all(ring >= 0, axis=1)
        ring = ring[complete].astype(np.int64)
        # The lattice edge starts at corner -offset of each ring cell (offsets as in rings).
        starts = [eye[b] + eye[c], eye[c], np.zeros(3, dtype=np.int64), eye[b]]
        verts = np.stack([vertex_at(ring[:, r], np.full(len(ring), EDGE_OF[k @ [1, 2, 4], a]))
                          for r, k in enumerate(starts)], axis=1)
        # Outward is towards the positive end: flip the quads whose start point is outside.
        flip = ~inside[changes][complete]
        verts[flip] = verts[flip][:, ::-1]
        quads.append(verts)
    return np.concatenate(quads, axis=0)


def _split_quads(quads: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Triangles (2q, 3) from quads (q, 4), each cut along its shorter diagonal (better shaped)."""
    d02 = np.linalg.norm(vertices[quads[:, 0]] - vertices[quads[:, 2]], axis=1)
    d13 = np.linalg.norm(vertices[quads[:, 1]] - vertices[quads[:, 3]], axis=1)
    short02 = (d02 <= d13)[:, None]
    first = np.where(short02, quads[:, [0, 1, 2]], quads[:, [0, 1, 3]])
    second = np.where(short02, quads[:, [0, 2, 3]], quads[:, [1, 2, 3]])
    return np.concatenate([first, second], axis=0)


def sparse_dual_marching_cubes(points, sdf, origin, voxel_size: float, topology=None):
    """Dual marching cubes over SDF samples at a sparse set of lattice points.

    points (p, 3) int64 lattice coordinates (unique); sdf (p,) numpy or torch, the SDF there;
    topology the points' LatticeTopology when the caller extracts the same lattice repeatedly
    (None: built here). A cell takes part when all 8 of its corners are in `points`; the surface
    is open where the sampled region ends. Returns vertices (n, 3) (float64 numpy, or a torch
    tensor of sdf's dtype that carries gradients to `sdf`) and faces (m, 3) int64 (numpy, or a
    torch tensor for torch input), counter-clockwise seen from outside.
    """
    if topology is None:
        topology = LatticeTopology(points)
    values_np = _to_numpy(sdf).reshape(-1)
    inside = values_np < 0
    corner_inside = inside[np.where(topology.complete[:, None], topology.corners, 0)]
    active = topology.complete & corner_inside.any(axis=1) & ~corner_inside.all(axis=1)
    if not active.any():
        return _empty_like(sdf)
    rows = topology.corners[active].astype(np.int64)  # (c, 8) corner point rows
    patches = cell_patches(values_np[rows])  # (c, 12)
    counts = patches.max(axis=1) + 1
    first = np.cumsum(counts) - counts  # vertex number of each active cell's patch 0
    cell = np.repeat(np.arange(len(rows)), counts)
    members = patches[cell] == (np.arange(len(cell)) - first[cell])[:, None]
    corner_rows = rows[cell]
    vertices = _patch_vertices(sdf.reshape(-1)[_constant_like(sdf, corner_rows)] if _is_torch(sdf)
                               else values_np[corner_rows].astype(np.float64),
                               topology.points[active][cell], members, origin, voxel_size)
    cell_of = np.full(len(inside), -1, dtype=np.int64)
    cell_of[active] = np.arange(len(rows))

    def vertex_at(points, edges):
        c = cell_of[points]
        return first[c] + patches[c, edges]

    faces = _split_quads(_quads(topology, inside, vertex_at), _to_numpy(vertices).astype(np.float64))
    return vertices, _constant_like(sdf, faces)


def _empty_like(sdf):
    return (_constant_like(sdf, np.zeros((0, 3), dtype=np.float64)),
            _constant_like(sdf, np.zeros((0, 3), dtype=np.int64)))


def active_cells(inside: np.ndarray) -> np.ndarray:
    """Lowest-corner coordinates (c, 3) of the cells of a dense boolean grid (R0, R1, R2) whose 8
    corners are not all of one sign."""
    shape = np.array(inside.shape) - 1
    any_in = np.zeros(shape, dtype=bool)
    all_in = np.ones(shape, dtype=bool)
    for dx, dy, dz in CORNERS:
        corner = inside[dx:dx + shape[0], dy:dy + shape[1], dz:dz + shape[2]]
        any_in |= corner
        all_in &= corner
    return np.argwhere(any_in & ~all_in).astype(np.int64)


def dual_marching_cubes(sdf, origin, voxel_size: float):
    """Dual marching cubes over a dense SDF grid.

    sdf (R0, R1, R2) numpy or torch, sample (i, j, k) at ``origin + voxel_size * (i, j, k)``.
    Returns vertices (n, 3) and faces (m, 3) as `sparse_dual_marching_cubes` does; the surface is
    closed when the SDF is positive on the grid's border.
    """
    values_np = _to_numpy(sdf)
    cells = active_cells(values_np < 0)
    if len(cells) == 0:
        return _empty_like(sdf)
    # Only the corners of active cells matter: every sign-changing edge lies on one.
    flat = np.unique(np.ravel_multi_index((cells[:, None, :] + CORNERS[None]).reshape(-1, 3).T,
                                          values_np.shape))
    points = np.stack(np.unravel_index(flat, values_np.shape), axis=1).astype(np.int64)
    values = sdf.reshape(-1)[_constant_like(sdf, flat)] if _is_torch(sdf) else values_np.reshape(-1)[flat]
    return sparse_dual_marching_cubes(points, values, origin, voxel_size)
