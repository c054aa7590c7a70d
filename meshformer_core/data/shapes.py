"""Procedural training shapes: CSG of primitives and superquadrics with random colours and 3D
textures, so that the network can be trained without any download.

A `Shape` is a set of primitives combined by union / subtraction / intersection (min / max of
their fields) and a colour function; `random_shape(rng)` draws one that fits inside a sphere of
radius ~0.45 at the origin; `shape_mesh(shape, resolution)` extracts its surface with the core's
dual marching cubes and colours the vertices.
"""

from dataclasses import dataclass, field

import numpy as np

from meshformer_core.geometry.extract import dual_marching_cubes
from meshformer_core.geometry.mesh import Mesh

KINDS = ("sphere", "box", "cylinder", "torus", "capsule", "superquadric")
PATTERNS = ("plain", "stripes", "checker", "blend")


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation matrix (3, 3) (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


@dataclass
class Primitive:
    """One primitive: kind, size parameters, pose (rotation (3, 3), centre (3,)), colour pattern."""

    kind: str
    params: np.ndarray
    rotation: np.ndarray
    centre: np.ndarray
    colour: np.ndarray  # (2, 3) two sRGB colours in [0, 1]
    pattern: str
    frequency: float

    def local(self, points: np.ndarray) -> np.ndarray:
        return (points - self.centre) @ self.rotation

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (n,) (exact for sphere, box, cylinder, torus, capsule; a first-order
        estimate for superquadrics), negative inside."""
        p, a = self.local(points), self.params
        if self.kind == "sphere":
            return np.linalg.norm(p, axis=1) - a[0]
        if self.kind == "box":
            q = np.abs(p) - a[:3] + a[3]
            return (np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)) - a[3]
        if self.kind == "cylinder":
            d = np.stack([np.linalg.norm(p[:, :2], axis=1) - a[0], np.abs(p[:, 2]) - a[1]], 1)
            return np.minimum(d.max(axis=1), 0) + np.linalg.norm(np.maximum(d, 0), axis=1)
        if self.kind == "torus":
            q = np.stack([np.linalg.norm(p[:, :2], axis=1) - a[0], p[:, 2]], 1)
            return np.linalg.norm(q, axis=1) - a[1]
        if self.kind == "capsule":
            z = np.clip(p[:, 2], -a[1], a[1])
            return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], 1), axis=1) - a[0]
        # superquadric: inside-outside function F, distance ~ (F^(e1/2) - 1) * radius
        sx, sy, sz, e1, e2 = a
        x, y, z = np.abs(p[:, 0]) / sx, np.abs(p[:, 1]) / sy, np.abs(p[:, 2]) / sz
        f = (x ** (2 / e2) + y ** (2 / e2)) ** (e2 / e1) + z ** (2 / e1)
        return (f ** (e1 / 2) - 1.0) * min(sx, sy, sz)

    def albedo(self, points: np.ndarray) -> np.ndarray:
        """sRGB colour (n, 3) of the primitive's 3D texture at points."""
        p = self.local(points) * self.frequency
        if self.pattern == "plain":
            t = np.zeros(len(p))
        elif self.pattern == "stripes":
            t = (np.floor(p[:, 2]) % 2).astype(np.float64)
        elif self.pattern == "checker":
            t = (np.floor(p).sum(axis=1) % 2).astype(np.float64)
        else:
            t = 0.5 + 0.5 * np.sin(p[:, 0] + 0.7 * p[:, 1] + 1.3 * p[:, 2])
        return self.colour[0] * (1 - t[:, None]) + self.colour[1] * t[:, None]


@dataclass
class Shape:
    """Primitives and how they combine: ops[i] in {"union", "subtract", "intersect"} applies
    primitive i + 1 to the result so far. rotation (3, 3) turns the whole shape."""

    primitives: list
    ops: list
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) world points -> (n,) field, negative inside (exact on the zero set)."""
        p = points @ self.rotation
        d = self.primitives[0].sdf(p)
        for op, prim in zip(self.ops, self.primitives[1:]):
            e = prim.sdf(p)
            d = np.minimum(d, e) if op == "union" else (np.maximum(d, -e) if op == "subtract"
                                                        else np.maximum(d, e))
        return d

    def albedo(self, points: np.ndarray) -> np.ndarray:
        """(n, 3) sRGB colour: that of the primitive whose surface is nearest each point."""
        p = points @ self.rotation
        dist = np.stack([np.abs(prim.sdf(p)) for prim in self.primitives], 1)
        owner = dist.argmin(axis=1)
        out = np.zeros((len(p), 3))
        for i, prim in enumerate(self.primitives):
            sel = owner == i
            out[sel] = prim.albedo(p[sel])
        return np.clip(out, 0, 1)


def _random_primitive(rng: np.random.Generator, scale: float) -> Primitive:
    kind = KINDS[rng.integers(len(KINDS))]
    s = scale * rng.uniform(0.5, 1.0)
    if kind == "sphere":
        params = np.array([s])
    elif kind == "box":
        half = s * rng.uniform(0.4, 1.0, size=3)
        params = np.append(half, rng.uniform(0.0, 0.3) * half.min())
    elif kind == "cylinder":
        params = np.array([s * rng.uniform(0.3, 0.8), s * rng.uniform(0.4, 1.0)])
    elif kind == "torus":
        major = s * rng.uniform(0.6, 0.9)
        params = np.array([major, major * rng.uniform(0.2, 0.45)])
    elif kind == "capsule":
        params = np.array([s * rng.uniform(0.2, 0.45), s * rng.uniform(0.3, 0.7)])
    else:
        params = np.append(s * rng.uniform(0.5, 1.0, size=3), rng.uniform(0.3, 1.6, size=2))
    return Primitive(kind, params, random_rotation(rng), rng.uniform(-0.15, 0.15, size=3),
                     rng.uniform(0.05, 0.95, size=(2, 3)), PATTERNS[rng.integers(len(PATTERNS))],
                     float(rng.uniform(6.0, 16.0)))


def random_shape(rng: np.random.Generator) -> Shape:
    """1 to 4 primitives, the first a union base, later ones unioned (60%), subtracted (30%) or
    intersected (10%), under a random rotation."""
    count = int(rng.integers(1, 5))
    prims = [_random_primitive(rng, 0.32)] + [_random_primitive(rng, 0.24) for _ in range(count - 1)]
    ops = list(rng.choice(["union", "subtract", "intersect"], size=count - 1, p=[0.6, 0.3, 0.1]))
    return Shape(prims, ops, random_rotation(rng))


def shape_mesh(shape: Shape, resolution: int = 96, extent: float = 0.5) -> Mesh:
    """The shape's surface by dual marching cubes of its field on a resolution^3 lattice over
    [-extent, extent]^3, with per-vertex colours from its texture. The field is forced positive on
    the lattice border so that the surface is closed."""
    axis = np.linspace(-extent, extent, resolution + 1)
    pts = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    field_ = shape.sdf(pts).reshape((resolution + 1,) * 3)
    step = 2 * extent / resolution
    for axis_ in range(3):
        border = [slice(None)] * 3
        border[axis_] = [0, -1]
        field_[tuple(border)] = np.maximum(field_[tuple(border)], step)
    vertices, faces = dual_marching_cubes(field_, np.full(3, -extent), step)
    return Mesh(vertices, faces, vertex_colors=shape.albedo(vertices).astype(np.float32))
