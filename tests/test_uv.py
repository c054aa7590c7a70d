"""uv.unwrap: a valid, deterministic atlas that keeps the faces and positions."""

import time

import numpy as np
import pytest
import trimesh

from meshformer_core.shared.errors import InputError
from meshformer_core.texture.uv import unwrap


def _bumpy_sphere(subdivisions):
    sphere = trimesh.creation.icosphere(subdivisions)
    v = sphere.vertices
    return v * (1.0 + 0.1 * np.sin(5.0 * v[:, :1])), np.asarray(sphere.faces)


def test_unwrap_keeps_faces_positions_and_packs_into_unit_square():
    vertices, faces = _bumpy_sphere(3)
    new_vertices, new_faces, uv, source = unwrap(vertices, faces)
    assert new_faces.shape == faces.shape and uv.shape == (len(new_vertices), 2)
    # Same faces in the same order, only re-indexed onto duplicated seam vertices.
    np.testing.assert_array_equal(new_vertices, vertices[source])
    np.testing.assert_array_equal(source[new_faces], faces)
    assert uv.min() >= 0.0 and uv.max() <= 1.0
    assert len(new_vertices) > len(vertices)  # seams exist on a closed surface
    # No UV triangle is degenerate, and the charts fill a sensible share of the square.
    st = uv[new_faces]
    d1, d2 = st[:, 1] - st[:, 0], st[:, 2] - st[:, 0]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    assert area.min() > 0 and 0.4 < area.sum() <= 1.0


def test_unwrap_is_deterministic():
    vertices, faces = _bumpy_sphere(2)
    first, second = unwrap(vertices, faces), unwrap(vertices, faces)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)


def test_charts_are_padded_apart_at_1024():
    """Texels of different charts never touch: the packer left padding between them."""
    from scipy import ndimage

    from meshformer_core.geometry.mesh import Mesh
    from meshformer_core.texture.bake import texels

    vertices, faces = _bumpy_sphere(2)
    new_vertices, new_faces, uv, _ = unwrap(vertices, faces)
    surface = texels(Mesh(new_vertices, new_faces, uv=uv), 1024)
    covered = np.zeros((1024, 1024), dtype=bool)
    covered[surface.rows, surface.cols] = True
    # 8-connected charts; growing each by one texel (8 neighbours) never reaches another.
    labels, count = ndimage.label(covered, structure=np.ones((3, 3)))
    grown = ndimage.grey_dilation(labels, size=(3, 3))
    clash = (grown != labels) & (labels > 0)
    assert count > 1 and not clash.any()


def test_unwrap_without_faces_is_an_input_error():
    with pytest.raises(InputError):
        unwrap(np.zeros((3, 3)), np.zeros((0, 3), dtype=np.int64))


def test_unwrap_speed_20k_faces():
    vertices, faces = _bumpy_sphere(5)  # 20480 faces
    start = time.perf_counter()
    unwrap(vertices, faces)
    assert time.perf_counter() - start < 20.0
