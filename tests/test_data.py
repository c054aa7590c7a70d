"""Training data (issue 4): procedural shapes, ground-truth SDF and occupancy, sample building
from a mesh folder (with shards) and loading."""

import numpy as np
import pytest
import torch
import trimesh

from meshformer_core.data.build import (
    SampleOptions,
    build_from_meshes,
    build_procedural,
    parse_shard,
)
from meshformer_core.data.dataset import SampleDataset, collate
from meshformer_core.data.sdf import lattice_points, mesh_sdf, occupancy_from_sdf
from meshformer_core.data.shapes import Primitive, Shape, random_rotation, random_shape, shape_mesh
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared.errors import InputError

OPTIONS = SampleOptions(image_size=32, sdf_res=16, occupancy_res=16, shape_resolution=40)


def _sphere(radius=0.3) -> Mesh:
    s = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    return Mesh(s.vertices, s.faces)


def test_random_rotation_is_a_rotation():
    r = random_rotation(np.random.default_rng(0))
    assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)


def test_csg_fields_and_colours():
    eye = np.eye(3)
    a = Primitive("sphere", np.array([0.3]), eye, np.zeros(3), np.array([[1, 0, 0], [0, 0, 1.0]]), "plain", 8.0)
    b = Primitive("box", np.array([0.1, 0.1, 0.1, 0.0]), eye, np.array([0.3, 0, 0]),
                  np.array([[0, 1, 0], [0, 1, 0.0]]), "checker", 8.0)
    pts = np.array([[0.0, 0, 0], [0.38, 0, 0], [0.0, 0.5, 0], [0.25, 0, 0]])
    union, cut = Shape([a, b], ["union"]), Shape([a, b], ["subtract"])
    assert np.allclose(union.sdf(pts), [-0.3, -0.02, 0.2, -0.05])
    assert np.allclose(cut.sdf(pts), [-0.2, 0.08, 0.2, 0.05])
    assert np.allclose(union.albedo(np.array([[0.0, 0.3, 0.0]])), [[1, 0, 0]])
    assert np.allclose(union.albedo(np.array([[0.39, 0.0, 0.0]])), [[0, 1, 0]])


def test_procedural_shapes_are_closed_coloured_and_inside_the_box():
    rng = np.random.default_rng(5)
    for _ in range(3):
        shape = random_shape(rng)
        mesh = shape_mesh(shape, 48)
        assert len(mesh.faces) > 0
        assert np.abs(mesh.vertices).max() <= 0.5
        # closed: no boundary edge (each edge is shared by an even number of faces; dual
        # marching cubes may join two sheets along an edge)
        edges = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.all(counts % 2 == 0)
        assert mesh.vertex_colors.shape == (len(mesh.vertices), 3)
        assert np.abs(shape.sdf(mesh.vertices)).max() < 2 / 48


def test_mesh_sdf_of_a_sphere():
    sdf = mesh_sdf(_sphere(0.3), 16)
    pts = lattice_points(16, (0, 0, 0), 0.5)
    exact = np.linalg.norm(pts, axis=1) - 0.3
    assert sdf.shape == (17, 17, 17)
    assert np.all(np.sign(sdf.reshape(-1)) == np.sign(exact))
    near = np.abs(exact) < 0.15
    assert np.abs(sdf.reshape(-1)[near] - exact[near]).max() < 0.01


def test_mesh_sdf_sign_survives_a_small_hole():
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    faces = s.faces[1:]  # one missing triangle
    sdf = mesh_sdf(Mesh(s.vertices, faces), 16)
    assert sdf[8, 8, 8] < 0 and sdf[0, 0, 0] > 0


def test_occupancy_contains_the_surface():
    sdf = np.linalg.norm(lattice_points(32, (0, 0, 0), 0.5), axis=1).reshape((33,) * 3) - 0.4
    occ = occupancy_from_sdf(sdf, 8)
    centres = (np.argwhere(occ) + 0.5) / 8 - 0.5
    assert np.abs(np.linalg.norm(centres, axis=1) - 0.4).max() < np.sqrt(3) / 8
    # every voxel the sphere passes through is occupied
    fine = (np.argwhere(np.ones((64,) * 3)) + 0.5) / 64 - 0.5
    on = np.abs(np.linalg.norm(fine, axis=1) - 0.4) < 0.005
    assert occ[tuple(((fine[on] + 0.5) * 8).astype(int).T)].all()
    assert not occ[4, 4, 4] and not occ[0, 0, 0]
    assert occ.sum() > 20


def test_build_from_mesh_folder_with_shards_and_load(tmp_path):
    meshes = tmp_path / "meshes"
    (meshes / "sub").mkdir(parents=True)
    trimesh.creation.icosphere(subdivisions=3, radius=0.7).export(meshes / "ball.obj")
    trimesh.creation.box(extents=(1.0, 0.5, 0.3)).export(meshes / "sub" / "brick.ply")
    options = SampleOptions(**{**OPTIONS.__dict__, "rotations": 2})
    first = build_from_meshes(meshes, tmp_path / "out", options, shard=(0, 2))
    second = build_from_meshes(meshes, tmp_path / "out", options, shard=(1, 2))
    assert len(first) == len(second) == 2 and not set(first) & set(second)
    ds = SampleDataset(tmp_path / "out")
    assert len(ds) == 4
    item = ds[0]
    assert item["rgb"].shape == (6, 3, 32, 32) and item["normal"].shape == (6, 3, 32, 32)
    assert item["sdf"].shape == (17, 17, 17) and item["occupancy"].shape == (16, 16, 16)
    assert item["c2w"].shape == (6, 4, 4) and item["mask"].any()
    # normalised into the radius-0.45 sphere, the mesh stays inside it
    assert np.linalg.norm(item["mesh"].vertices, axis=1).max() <= 0.45 + 1e-5
    # world normals on the mask are unit, white background off it
    n = item["normal"].permute(0, 2, 3, 1)[item["mask"]]
    assert torch.allclose(n.norm(dim=1), torch.ones(len(n)), atol=0.02)
    assert torch.all(item["rgb"].permute(0, 2, 3, 1)[~item["mask"]] == 1.0)
    # the two rotations of the brick differ
    a, b = ds[2], ds[3]
    assert not torch.equal(a["rgb"], b["rgb"])
    batch = collate([a, b])
    assert batch["sdf"].shape == (2, 17, 17, 17) and len(batch["mesh"]) == 2


def test_procedural_samples_and_bad_input(tmp_path):
    paths = build_procedural(tmp_path / "p", 2, OPTIONS, seed=7)
    again = build_procedural(tmp_path / "p", 2, OPTIONS, seed=7)  # resumes: nothing rewritten
    assert paths == again and all(p.stat().st_size < 200_000 for p in paths)
    item = SampleDataset(tmp_path / "p")[1]
    inside = item["sdf"] < 0
    assert inside.any() and not inside[0].any()
    with pytest.raises(InputError):
        SampleDataset(tmp_path / "empty")
    with pytest.raises(InputError):
        build_from_meshes(tmp_path / "p", tmp_path / "o", OPTIONS)
    for bad in ("2/2", "x", "1/0"):
        with pytest.raises(InputError):
            parse_shard(bad)
    assert parse_shard("1/4") == (1, 4)
