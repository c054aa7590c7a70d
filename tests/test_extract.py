import numpy as np
import pytest
import torch

from meshformer_core.geometry.extract import (
    LatticeTopology,
    cell_patches,
    dual_marching_cubes,
    sparse_dual_marching_cubes,
)
from meshformer_core.geometry.mesh import face_normals


def sphere_grid(resolution=32, radius=0.4, center=(0.03, -0.02, 0.01)):
    voxel = 1.2 / (resolution - 1)
    origin = np.full(3, -0.6)
    axes = np.arange(resolution) * voxel - 0.6
    grid = np.stack(np.meshgrid(axes, axes, axes, indexing="ij"), axis=-1)
    return np.linalg.norm(grid - np.asarray(center), axis=-1) - radius, origin, voxel


def euler_characteristic(faces):
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    unique_edges, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2), "every edge must have exactly two faces (closed manifold)"
    return len(np.unique(faces)) - len(unique_edges) + len(faces)


def signed_volume(vertices, faces):
    tri = vertices[faces]
    return np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0


def test_sphere_is_accurate_closed_and_outward():
    sdf, origin, voxel = sphere_grid()
    vertices, faces = dual_marching_cubes(sdf, origin, voxel)
    radii = np.linalg.norm(vertices - [0.03, -0.02, 0.01], axis=1)
    assert np.abs(radii - 0.4).max() < 0.1 * voxel
    assert euler_characteristic(faces) == 2
    # Counter-clockwise from outside: positive enclosed volume, face normals along the radius.
    assert signed_volume(vertices, faces) == pytest.approx(4 / 3 * np.pi * 0.4 ** 3, rel=0.02)
    centers = vertices[faces].mean(axis=1) - [0.03, -0.02, 0.01]
    cosines = np.einsum("ij,ij->i", face_normals(vertices, faces), centers / np.linalg.norm(
        centers, axis=1, keepdims=True))
    assert cosines.min() > 0.7


def test_two_components_and_empty_grid():
    sdf_a, origin, voxel = sphere_grid(radius=0.2, center=(-0.3, 0, 0))
    sdf_b, _, _ = sphere_grid(radius=0.2, center=(0.3, 0, 0))
    vertices, faces = dual_marching_cubes(np.minimum(sdf_a, sdf_b), origin, voxel)
    assert euler_characteristic(faces) == 4
    vertices, faces = dual_marching_cubes(np.ones((8, 8, 8)), origin, voxel)
    assert vertices.shape == (0, 3) and faces.shape == (0, 3)


@pytest.mark.parametrize("second", [(1, 1, 0), (1, 1, 1)])
def test_specks_that_share_only_a_cell_stay_separate_closed_surfaces(second):
    # Two inside samples diagonal across a face (the decider's saddle is outside) or across a
    # cell: one vertex per cell welds their two little surfaces at a shared vertex; one vertex
    # per patch gives two separate closed manifolds.
    sdf = np.ones((8, 8, 8))
    sdf[3, 3, 3] = sdf[(3 + second[0], 3 + second[1], 3 + second[2])] = -0.1
    vertices, faces = dual_marching_cubes(sdf, np.zeros(3), 0.1)
    assert euler_characteristic(faces) == 4
    assert len(vertices) == len(np.unique(faces)) == 2 * 8  # 8 cells around each sample
    patches = cell_patches(np.where(np.arange(8)[None] % 7 == 0, -1.0, 1.0))  # corners 0 and 7
    assert patches.max() == 1 and (patches[0] >= 0).sum() == 6


def test_sparse_matches_dense_on_a_band():
    sdf, origin, voxel = sphere_grid(resolution=24)
    dense_v, dense_f = dual_marching_cubes(sdf, origin, voxel)
    points = np.argwhere(np.abs(sdf) < 2.5 * voxel)
    sparse_v, sparse_f = sparse_dual_marching_cubes(points, sdf[tuple(points.T)], origin, voxel)
    assert len(sparse_f) == len(dense_f)
    assert np.allclose(np.sort(sparse_v, axis=0), np.sort(dense_v, axis=0))
    # Offsetting the lattice coordinates moves the mesh by whole voxels, nothing else.
    shifted_v, _ = sparse_dual_marching_cubes(points + 5, sdf[tuple(points.T)], origin - 5 * voxel, voxel)
    assert np.allclose(shifted_v, sparse_v)


def test_torch_vertices_are_differentiable_and_match_finite_differences():
    sdf_np, origin, voxel = sphere_grid(resolution=12, radius=0.35)
    sdf = torch.tensor(sdf_np, dtype=torch.float64, requires_grad=True)
    vertices, faces = dual_marching_cubes(sdf, origin, voxel)
    ref_v, ref_f = dual_marching_cubes(sdf_np, origin, voxel)
    assert np.allclose(vertices.detach().numpy(), ref_v) and np.array_equal(faces.numpy(), ref_f)
    weights = torch.linspace(-1.0, 1.0, vertices.numel(), dtype=torch.float64).reshape(vertices.shape)
    (vertices * weights).sum().backward()
    grad = sdf.grad.numpy()
    # Central differences on samples next to the surface, small enough not to flip any sign.
    near = np.argwhere(np.abs(sdf_np) < voxel)[:10]
    eps = 1e-6
    for idx in map(tuple, near):
        plus, minus = sdf_np.copy(), sdf_np.copy()
        plus[idx] += eps
        minus[idx] -= eps
        f_plus = (dual_marching_cubes(plus, origin, voxel)[0] * weights.numpy()).sum()
        f_minus = (dual_marching_cubes(minus, origin, voxel)[0] * weights.numpy()).sum()
        assert grad[idx] == pytest.approx((f_plus - f_minus) / (2 * eps), rel=1e-4, abs=1e-8)
    assert np.abs(grad[tuple(near.T)]).max() > 0


def test_a_shared_topology_gives_the_same_surfaces():
    sdf_a, origin, voxel = sphere_grid(resolution=20, radius=0.35)
    sdf_b, _, _ = sphere_grid(resolution=20, radius=0.25, center=(0.1, 0.0, 0.0))
    points = np.argwhere(np.abs(sdf_a) < 0.2)
    topology = LatticeTopology(points)
    for sdf in (sdf_a, sdf_b):
        values = sdf[tuple(points.T)]
        alone = sparse_dual_marching_cubes(points, values, origin, voxel)
        shared = sparse_dual_marching_cubes(points, values, origin, voxel, topology)
        assert len(alone[1]) > 100
        assert np.array_equal(alone[0], shared[0]) and np.array_equal(alone[1], shared[1])
