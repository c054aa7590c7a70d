import numpy as np
import pytest

from shape_helpers import OCTAHEDRON_F, OCTAHEDRON_V, ellipsoid

from meshformer_core.geometry.mesh import face_normals
from meshformer_core.geometry.meshops import (
    drop_small_components,
    graph_laplacian,
    subdivide_midpoint,
    tangential_relax,
    taubin_smooth,
    undo_folds,
    unique_edges,
)


def test_subdivide_midpoint_counts_positions_and_orientation():
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, 2)
    assert len(f) == 16 * 8
    # V - E + F stays 2 and the original vertices keep their places.
    assert len(v) - len(unique_edges(f)) + len(f) == 2
    assert np.array_equal(v[:6], OCTAHEDRON_V)
    # Midpoints stay on the flat faces: volume unchanged (4/3 for the unit octahedron), outward.
    tri = v[f]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == pytest.approx(4 / 3)


def test_taubin_smoothing_removes_noise_without_shrinking_and_floaters_are_dropped():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    noisy = v * (1 + np.random.default_rng(0).normal(0, 0.01, (len(v), 1)))
    smooth = taubin_smooth(noisy, f, 10)
    radius = np.linalg.norm(smooth, axis=1)
    assert np.abs(radius - 0.4).std() < 0.5 * np.abs(np.linalg.norm(noisy, axis=1) - 0.4).std()
    assert abs(radius.mean() - 0.4) < 0.004
    tiny_v, tiny_f = ellipsoid(1, axes=(0.01, 0.01, 0.01))
    both_v = np.concatenate([v, tiny_v + 1.0])
    both_f = np.concatenate([f, tiny_f + len(v)])
    kept_v, kept_f = drop_small_components(both_v, both_f, 0.02)
    assert len(kept_v) == len(v) and np.array_equal(kept_f, f)


def test_tangential_relaxation_evens_out_triangles_and_keeps_the_shape():
    v, f = ellipsoid(4, axes=(0.4, 0.4, 0.4))
    jitter = np.random.default_rng(1).normal(0, 0.006, v.shape)
    jitter -= np.einsum("ij,ij->i", jitter, v / 0.4)[:, None] * v / 0.4  # tangential only
    distorted = 0.4 * (v + jitter) / np.linalg.norm(v + jitter, axis=1, keepdims=True)
    relaxed = tangential_relax(distorted, f, 4, 0.5)

    def edge_spread(x):
        e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        lengths = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
        return lengths.std() / lengths.mean()

    assert edge_spread(relaxed) < 0.8 * edge_spread(distorted)  # measured 0.71
    assert np.abs(np.linalg.norm(relaxed, axis=1) - 0.4).max() < 0.004


def test_undo_folds_takes_back_only_the_steps_that_flip_triangles():
    # A flat grid; one vertex's step carries it across its neighbours (folding its fan over),
    # the others move smoothly up. The fold is taken back, the rest of the step stays.
    n = 9
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="ij")
    before = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a, b, c, d = (i * n + j).ravel(), ((i + 1) * n + j).ravel(), ((i + 1) * n + j + 1).ravel(), \
        (i * n + j + 1).ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    after = before + [0.0, 0.0, 0.1] * np.exp(-((before[:, :2] - 4) ** 2).sum(1) / 8)[:, None]
    centre = 4 * n + 4
    after[centre, :2] += 1.7  # past the diagonal neighbour: its fan folds
    assert (np.einsum("ij,ij->i", face_normals(after, faces),
                      face_normals(before, faces)) < 0).any()
    out = undo_folds(before, after, faces, 3)
    normals = face_normals(out, faces)
    assert (normals[:, 2] > 0).all()
    untouched = np.linalg.norm(before[:, :2] - 4, axis=1) > 2
    np.testing.assert_allclose(out[untouched], after[untouched])
    assert np.linalg.norm(out[centre] - before[centre]) < 0.5 * np.linalg.norm(after[centre] - before[centre])


def test_graph_laplacian_counts_every_edge_once_and_vanishes_on_constants():
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, 1)
    laplacian = graph_laplacian(f, len(v)).toarray()
    assert np.array_equal(laplacian, laplacian.T)
    np.testing.assert_allclose(laplacian @ np.ones(len(v)), 0.0)
    degree = np.bincount(unique_edges(f).ravel(), minlength=len(v))
    assert np.array_equal(np.diag(laplacian), degree) and set(np.unique(laplacian)) <= {-1, 0, *degree}
    # Positive semi-definite, with one zero eigenvalue per connected component.
    eigen = np.linalg.eigvalsh(laplacian)
    assert eigen.min() > -1e-9 and np.sum(eigen < 1e-9) == 1


def test_edge_index_answers_for_the_faces_it_is_given_even_when_they_change_in_place():
    from meshformer_core.geometry.meshops import edge_index

    faces = OCTAHEDRON_F.astype(np.int64).copy()
    edges, inverse = edge_index(faces)
    assert len(edges) == 12 and not edges.flags.writeable  # shared: nobody may write into it
    np.testing.assert_array_equal(np.sort(faces[:, [0, 1]], axis=1), edges[inverse[:, 0]])
    faces[0] = faces[0, ::-1]  # the same array, another mesh: the kept answer must not return
    again, inverse = edge_index(faces)
    np.testing.assert_array_equal(np.sort(faces[:, [0, 1]], axis=1), again[inverse[:, 0]])
    assert edge_index(faces.copy())[0] is again  # equal faces: the kept answer
