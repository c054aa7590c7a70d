import numpy as np
import pytest

from shape_helpers import OCTAHEDRON_F, OCTAHEDRON_V

from meshformer_core.enhance import combine_positions_normals, gather_target_normals
from meshformer_core.geometry.cameras import rig, standard_rig
from meshformer_core.geometry.mesh import Mesh, vertex_normals
from meshformer_core.geometry.meshops import subdivide_midpoint
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

def sphere(times=4, radius=0.4, center=(0.0, 0.0, 0.0)):
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, times)
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True) + center, f


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1, 1)))


def test_enhancement_removes_noise_towards_target_normals():
    clean, faces = sphere(5)
    truth = clean / np.linalg.norm(clean, axis=1, keepdims=True)
    edge = np.linalg.norm(clean[faces[:, 0]] - clean[faces[:, 1]], axis=1).mean()
    noisy = clean + np.random.default_rng(1).normal(0, 0.4 * edge, (len(clean), 1)) * truth
    before = angles_deg(vertex_normals(noisy, faces), truth).mean()
    out = combine_positions_normals(noisy, faces, truth, lam=0.1, iterations=3)
    after = angles_deg(vertex_normals(out, faces), truth).mean()
    assert before > 10 and after < 1.5
    radius_error = np.abs(np.linalg.norm(out, axis=1) - 0.4)
    assert radius_error.mean() < 0.1 * edge


def test_zero_weights_keep_positions_and_partial_weights_act_locally():
    clean, faces = sphere(3)
    flat = np.tile([0.0, 0.0, 1.0], (len(clean), 1))
    assert np.allclose(combine_positions_normals(clean, faces, flat, np.zeros(len(clean))), clean)
    # Only the top cap asks to be flattened: the bottom barely moves, the top flattens.
    top = clean[:, 2] > 0.3
    out = combine_positions_normals(clean, faces, flat, top.astype(float), lam=0.1)
    moved = np.linalg.norm(out - clean, axis=1)
    assert moved[clean[:, 2] < -0.2].max() < 0.2 * moved[top].max()
    assert np.ptp(out[top, 2]) < 0.5 * np.ptp(clean[top, 2])
    with pytest.raises(ValueError):
        combine_positions_normals(clean, faces, flat, lam=0.0)


def test_gather_finds_the_rendered_normals_and_respects_occlusion():
    fine_v, fine_f = sphere(5)
    views = render_view_set(Mesh(fine_v, fine_f), standard_rig(64))
    v, f = sphere(3, radius=0.4)
    normals, weights = gather_target_normals(v, f, views)
    seen = weights > 0
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert seen.mean() > 0.8 and np.all(weights <= 1)
    assert np.median(angles_deg(normals[seen], radial[seen])) < 5
    assert np.all(normals[~seen] == 0)

    # A small sphere right behind a big one, seen by one camera on +X: hidden, so no target.
    big_v, big_f = sphere(3, radius=0.3)
    small_v, small_f = sphere(2, radius=0.1, center=(-0.45, 0.0, 0.0))
    both_v = np.concatenate([big_v, small_v])
    both_f = np.concatenate([big_f, small_f + len(big_v)])
    one = render_view_set(Mesh(both_v, both_f),
                          rig([layout.look_at((2.0, 0, 0))], 64, 64, fov_x=np.radians(30)))
    _, weights = gather_target_normals(both_v, both_f, one)
    assert np.all(weights[len(big_v):] == 0)
    assert (weights[:len(big_v)] > 0).mean() > 0.3


def test_untargeted_vertices_return_to_their_anchor():
    clean, faces = sphere(3)
    lifted = 1.05 * clean  # 2 cm out along the normals
    out = combine_positions_normals(lifted, faces, vertex_normals(clean, faces),
                                    np.zeros(len(clean)), lam=0.1, anchor=clean)
    assert np.abs(out - clean).max() < 1e-3  # from 0.02: only the tangential part of the normals stays


def test_one_solve_minimises_the_documented_energy():
    # Built independently, row by row, from the module docstring: lam^2 per position,
    # (1 - lam)^2 w_k / f_k per face corner k against its opposite side (a, b).
    rng = np.random.default_rng(3)
    v, faces = sphere(1)
    v = v + rng.normal(0, 0.02, v.shape)
    targets = vertex_normals(v + rng.normal(0, 0.05, v.shape), faces)
    weights = rng.uniform(0.2, 1.0, len(v))
    lam = 0.2
    # One iteration moves along the directions of the input's normals blended with the targets.
    normals = vertex_normals(v, faces)
    m = weights[:, None] * targets + (1 - weights[:, None]) * normals
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    around = np.bincount(faces.ravel(), minlength=len(v))
    rows, rhs = [], []
    for face in faces:
        for c in range(3):
            k, a, b = face[c], face[(c + 1) % 3], face[(c + 2) % 3]
            s = (1 - lam) * np.sqrt(weights[k] / around[k])
            row = np.zeros(len(v))
            row[b] += s * targets[k] @ m[b]
            row[a] -= s * targets[k] @ m[a]
            rows.append(row)
            rhs.append(-s * targets[k] @ (v[b] - v[a]))
    a_matrix = np.vstack(rows + [lam * np.eye(len(v))])
    d = np.linalg.lstsq(a_matrix, np.concatenate([rhs, np.zeros(len(v))]), rcond=None)[0]
    out = combine_positions_normals(v, faces, targets, weights, lam=lam, iterations=1)
    np.testing.assert_allclose(out, v + d[:, None] * m, atol=1e-6)
