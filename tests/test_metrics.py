"""DESIGN.md's metrics on meshes with known answers."""

import math

import numpy as np
import pytest
import trimesh

from meshformer_core import metrics
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared.errors import InputError

GEOMETRY_KEYS = {"fscore", "precision", "recall", "chamfer",
                 "normal_acc_5", "normal_acc_10", "normal_acc_15"}


@pytest.fixture(autouse=True)
def small_views(monkeypatch):
    """The 24 colour views at 64 px instead of 320: same definitions, a 25th of the time."""
    monkeypatch.setattr(metrics, "VIEW_SIZE", 64)


def _sphere(radius=1.0, subdivisions=4, colour=(0.8, 0.3, 0.2)):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    colours = np.tile(np.float32(colour), (len(s.vertices), 1))
    return Mesh(s.vertices, s.faces, vertex_colors=colours)


def _plate(tilt_deg=0.0):
    """A 1 x 1 square in the XY plane, tilted about the X axis."""
    v = np.array([[-0.5, -0.5, 0.0], [0.5, -0.5, 0.0], [0.5, 0.5, 0.0], [-0.5, 0.5, 0.0]])
    t = math.radians(tilt_deg)
    rot = np.array([[1, 0, 0], [0, math.cos(t), -math.sin(t)], [0, math.sin(t), math.cos(t)]])
    return Mesh(v @ rot.T, [[0, 1, 2], [0, 2, 3]])


def test_identical_meshes_score_perfectly():
    gt = _sphere(subdivisions=3)
    scores = metrics.evaluate(gt, gt.copy(), samples=5000)
    assert set(scores) == GEOMETRY_KEYS | {"psnr", "normal_psnr", "normal_psnr_geometry",
                                           "normal_psnr_map"}
    assert scores["fscore"] == scores["precision"] == scores["recall"] == 1.0
    assert scores["chamfer"] == 0.0
    assert scores["normal_acc_5"] == scores["normal_acc_10"] == scores["normal_acc_15"] == 1.0
    assert scores["psnr"] == pytest.approx(100.0) and scores["normal_psnr"] == pytest.approx(100.0)


def test_a_sphere_1_1_times_larger_has_the_radial_gap_as_chamfer():
    gt = _sphere(radius=2.0, subdivisions=5)
    scale = 1.0 / np.ptp(gt.vertices, axis=0).max()  # the GT bounding-box normalisation
    scores = metrics.evaluate(_sphere(radius=2.2, subdivisions=5), gt, samples=20_000,
                              colour=False)
    assert set(scores) == GEOMETRY_KEYS
    # Every point is 0.1 r from the other sphere (r = 2 before normalisation).
    assert scores["chamfer"] == pytest.approx(0.2 * scale, abs=1e-3)
    assert scores["normal_acc_5"] > 0.99  # concentric: the same normal direction


def test_a_shifted_mesh_lowers_the_fscore_and_colour_scores():
    gt = _sphere(subdivisions=3)
    shifted = gt.copy(vertices=gt.vertices + [0.3, 0.0, 0.0])  # 0.15 of the bounding box
    scores = metrics.evaluate(shifted, gt, samples=5000)
    assert scores["fscore"] < 0.6
    assert scores["chamfer"] > 0.03
    assert scores["psnr"] < 25 and scores["normal_psnr"] < 25


def test_normal_accuracy_of_a_tilted_plate_counts_by_angle():
    scores = metrics.evaluate(_plate(7.0), _plate(0.0), samples=2000, colour=False)
    assert (scores["normal_acc_5"], scores["normal_acc_10"], scores["normal_acc_15"]) == (0, 1, 1)
    flipped = _plate(0.0).copy(faces=_plate(0.0).faces[:, ::-1])  # orientation is ignored
    assert metrics.evaluate(flipped, _plate(0.0), samples=2000, colour=False)["normal_acc_5"] == 1


def test_a_colour_change_lowers_colour_psnr_only():
    gt = _sphere(subdivisions=3, colour=(0.5, 0.5, 0.5))
    recoloured = _sphere(subdivisions=3, colour=(0.6, 0.6, 0.6))
    scores = metrics.evaluate(recoloured, gt, samples=2000)
    # An error of 0.1 on the object pixels only: PSNR above the 20 dB of a full-image error.
    assert 20.0 < scores["psnr"] < 40.0
    assert scores["normal_psnr"] == pytest.approx(100.0)
    assert scores["fscore"] == 1.0


def test_psnr_of_a_constant_error():
    assert metrics.psnr(np.zeros((4, 4, 3)), np.full((4, 4, 3), 0.1)) == pytest.approx(20.0)


def test_a_mesh_without_faces_is_an_input_error():
    with pytest.raises(InputError):
        metrics.evaluate(Mesh(np.zeros((3, 3)), np.zeros((0, 3))), _plate(), colour=False)


def test_shading_normal_psnr_counts_the_normal_map_and_only_the_mask_union():
    """A smooth sphere shaded by its own normals misses the bumps of the true surface; with a
    normal map baked from the bumpy surface's normals it matches them; without a map both scores
    agree."""
    from meshformer_core.geometry.decimate import SourceNormals
    from meshformer_core.texture import bake, uv

    fine = trimesh.creation.icosphere(subdivisions=5)
    d = fine.vertices
    bumps = 1 + 0.03 * np.sin(12 * d[:, 0]) * np.sin(12 * d[:, 1]) * np.sin(12 * d[:, 2])
    gt = Mesh(d * bumps[:, None], fine.faces)
    smooth = trimesh.creation.icosphere(subdivisions=3)
    vertices, faces, uvs, _ = uv.unwrap(smooth.vertices, smooth.faces)
    pred = Mesh(vertices, faces, uv=uvs)
    plain = metrics.shading_normal_scores(pred, gt)
    assert plain["normal_psnr_map"] == plain["normal_psnr_geometry"] < 30  # measured 25.5
    pred.normal_map = bake.bake_normal_map(pred, size=512, normal_fn=SourceNormals(gt.vertices,
                                                                                   gt.faces))
    mapped = metrics.shading_normal_scores(pred, gt)
    assert mapped["normal_psnr_geometry"] == plain["normal_psnr_geometry"]
    assert mapped["normal_psnr_map"] > plain["normal_psnr_geometry"] + 10.0, mapped  # 40.0
    # On the union only: a far smaller object scores far lower than the whole frame would say.
    small = metrics.shading_normal_scores(Mesh(0.5 * gt.vertices, gt.faces), gt)
    assert small["normal_psnr_geometry"] < 12.0, small  # measured 10.4


def test_ground_truth_normals_are_smooth_by_angle():
    """Sharp edges (a cube's 90 degrees) stay sharp; a sphere's facets are smoothed away."""
    from meshformer_core.geometry.mesh import face_normals, vertex_normals

    cube = trimesh.creation.box().subdivide()
    corners = metrics.smooth_by_angle(cube.vertices, cube.faces)
    np.testing.assert_allclose(corners, np.repeat(face_normals(cube.vertices, cube.faces)[:, None],
                                                  3, axis=1), atol=1e-12)
    sphere = trimesh.creation.icosphere(subdivisions=3)
    np.testing.assert_allclose(metrics.smooth_by_angle(sphere.vertices, sphere.faces),
                               vertex_normals(sphere.vertices, sphere.faces)[sphere.faces],
                               atol=1e-12)
