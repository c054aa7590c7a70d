"""DESIGN.md's metrics on meshes with known answers."""

import math

import numpy as np
import pytest
import trimesh

from meshformer_core import metrics
from meshformer_core.errors import InputError
from meshformer_core.mesh import Mesh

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
    assert set(scores) == GEOMETRY_KEYS | {"psnr", "normal_psnr"}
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
