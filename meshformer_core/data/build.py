"""Training samples from meshes: `meshformer data build` (a mesh folder) and
`meshformer data procedural` (generated shapes).

One sample = one randomly rotated copy of a shape, normalised into a sphere of radius 0.45 at the
origin (inside the standard framing's radius 0.5): its six views in the Zero123++ v1.2 layout
rendered by the core renderer (base colour RGB on white, world normals, masks), the ground truth
SDF on a lattice of `sdf_res` cells over the box [-0.5, 0.5]^3 (negative inside; the paper uses
512), the 64^3 near-surface occupancy, and the shape's mesh (for the held-out metrics). It is stored
as one compressed .npz (keys listed in `SampleOptions`'s docstring; loaded by data.dataset).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from meshformer_core.data.sdf import mesh_sdf, occupancy_from_sdf
from meshformer_core.data.shapes import random_rotation, random_shape, shape_mesh
from meshformer_core.formats import atomic
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh, normalized_to_sphere
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
BOX_HALF = 0.5
OBJECT_RADIUS = 0.45


@dataclass
class SampleOptions:
    """How samples are made. Keys of a sample file: rgb (6, s, s, 3) uint8 sRGB on white;
    normal (6, s, s, 3) uint8 world normal * 0.5 + 0.5 (128 off the object); mask (6, s, s) bool;
    c2w (6, 4, 4) float32; fov_x () float32; sdf (r+1, r+1, r+1) float16 world units;
    occupancy (64, 64, 64) bool; center (3,) float32; half () float32; vertices (n, 3) float32;
    faces (m, 3) int32; vertex_colors (n, 3) uint8 (zeros when the mesh has none)."""

    image_size: int = 128
    sdf_res: int = 64
    occupancy_res: int = 64
    rotations: int = 1
    shape_resolution: int = 96  # lattice of the procedural shapes' marching cubes


def make_sample(mesh: Mesh, rotation: np.ndarray, options: SampleOptions) -> dict:
    """The arrays of one sample of `mesh` (already normalised) turned by rotation (3, 3)."""
    rotated = mesh.copy(vertices=mesh.vertices @ rotation.T,
                        vertex_normals=None if mesh.vertex_normals is None
                        else mesh.vertex_normals @ rotation.T)
    cameras = np.array(layout.standard_cameras(), dtype=np.float64)
    fov = np.radians(layout.FOV_DEG)
    size = options.image_size
    views = render_view_set(rotated, rig(cameras, size, size, fov_x=fov))
    sdf = mesh_sdf(rotated, options.sdf_res, half=BOX_HALF)
    occupancy_sdf = sdf if options.sdf_res % options.occupancy_res == 0 else \
        mesh_sdf(rotated, options.occupancy_res, half=BOX_HALF)
    colours = (np.zeros((len(rotated.vertices), 3)) if rotated.vertex_colors is None
               else rotated.vertex_colors)
    return {
        "rgb": np.round(views.rgb * 255).astype(np.uint8),
        "normal": np.round((views.normal * 0.5 + 0.5) * 255).astype(np.uint8),
        "mask": views.mask,
        "c2w": cameras.astype(np.float32),
        "fov_x": np.float32(fov),
        "sdf": sdf.astype(np.float16),
        "occupancy": occupancy_from_sdf(occupancy_sdf, options.occupancy_res, BOX_HALF),
        "center": np.zeros(3, dtype=np.float32),
        "half": np.float32(BOX_HALF),
        "vertices": rotated.vertices.astype(np.float32),
        "faces": rotated.faces.astype(np.int32),
        "vertex_colors": np.round(np.asarray(colours) * 255).astype(np.uint8),
    }


def write_sample(sample: dict, path: Path) -> None:
    """Write atomically (atomic.replaced_file)."""
    with atomic.replaced_file(path) as staged:
        np.savez_compressed(staged, **sample)


def parse_shard(text: str):
    """"K/N" -> (K, N) with 0 <= K < N; InputError otherwise."""
    try:
        k, n = (int(v) for v in text.split("/"))
    except ValueError as error:
        raise InputError(f"bad shard {text!r}", "write it as K/N, e.g. 0/4") from error
    if not 0 <= k < n:
        raise InputError(f"bad shard {text!r}: need 0 <= K < N", "e.g. --shard 0/4 ... 3/4")
    return k, n


def build_from_meshes(mesh_dir, out_dir, options: SampleOptions, shard=(0, 1), seed: int = 0,
                      progress=None) -> list:
    """Samples of every mesh in `mesh_dir` (recursively; OBJ, PLY, GLB, GLTF, STL, OFF) whose
    sorted index i has i % N == K, `options.rotations` random rotations each (seeded per mesh,
    so shards and reruns agree). Existing samples are kept (a rerun resumes). Returns the paths."""
    from meshformer_core.formats.mesh_io import load_mesh

    files = sorted(p for p in Path(mesh_dir).rglob("*") if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise InputError(f"no meshes in {mesh_dir}", f"expected files ending in {MESH_SUFFIXES}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    k, n = shard
    mine = [(i, p) for i, p in enumerate(files) if i % n == k]
    written = []
    for done, (i, path) in enumerate(mine):
        mesh = None
        for r in range(options.rotations):
            target = out / f"{i:06d}_{path.stem}_r{r}.npz"
            if not target.exists():
                mesh = mesh or normalized_to_sphere(load_mesh(str(path)), OBJECT_RADIUS)
                rng = np.random.default_rng([seed, i, r])
                write_sample(make_sample(mesh, random_rotation(rng), options), target)
            written.append(target)
        if progress:
            progress((done + 1) / len(mine), path.name)
    return written


def build_procedural(out_dir, count: int, options: SampleOptions, seed: int = 0,
                     shard=(0, 1), progress=None) -> list:
    """`count` samples of random procedural shapes (shape i drawn from seed [seed, i]; shapes
    too small after CSG are redrawn), `options.rotations` rotations each."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    k, n = shard
    mine = [i for i in range(count) if i % n == k]
    written = []
    for done, i in enumerate(mine):
        rng = np.random.default_rng([seed, i])
        mesh = None
        for r in range(options.rotations):
            target = out / f"shape_{i:06d}_r{r}.npz"
            if not target.exists():
                while mesh is None:
                    candidate = shape_mesh(random_shape(rng), options.shape_resolution)
                    if len(candidate.faces) >= 500:
                        mesh = normalized_to_sphere(candidate, OBJECT_RADIUS)
                write_sample(make_sample(mesh, random_rotation(rng), options), target)
            written.append(target)
        if progress:
            progress((done + 1) / len(mine), f"shape {i}")
    return written
