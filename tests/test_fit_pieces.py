"""Pieces of the first round's depth maps moved on their own (fit/pieces.py): an open box seen
through its missing side, a closed box on which nothing moves, a box's faces kept apart under a
generator's blur, and the support of a placement."""

from dataclasses import replace

import numpy as np
import pytest

from shape_helpers import box, ellipsoid, facing_views

from meshformer_core import metrics
from meshformer_core.data.faults import Faults, apply_faults
from meshformer_core.fit import config, engine
from meshformer_core.fit.depth import integrate_pieces, shift_depth
from meshformer_core.fit.pieces import support
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

NO_PIECES = replace(config.FAST, piece_sweeps=0)


def _fscore(vertices, faces, truth: Mesh) -> float:
    return metrics.evaluate(Mesh(vertices, faces), truth, samples=20_000, colour=False)["fscore"]


def _geometry(views, cfg):
    """The fitted surface before the enhancement: vertices (n, 3), faces (m, 3)."""
    out = engine.fit_geometry(views, cfg, enhance_strength=0.0)
    return out.vertices, out.faces


@pytest.fixture(scope="module")
def open_box():
    """A zero-thickness box without its +y face: the standard view at azimuth 90 looks straight
    in, those at 30 and 150 obliquely past the rims (shell_house's case)."""
    vertices, faces = box((0.38, 0.21, 0.24))
    truth = Mesh(vertices, faces[~(vertices[faces][:, :, 1] > 0).all(axis=1)])
    return truth, facing_views(truth, layout.standard_cameras(), 96)


def test_pieces_place_the_inside_of_an_opening(open_box):
    # Without the pieces the views into the box keep their maps on the hull's closure over the
    # opening, a phantom lid (measured F 0.88); with them the inside is where the box is (0.95).
    truth, views = open_box
    with_pieces = _fscore(*_geometry(views, config.FAST), truth)
    without = _fscore(*_geometry(views, NO_PIECES), truth)
    hull = _fscore(*engine.hull_surface(views, config.FAST), truth)
    assert with_pieces >= 0.9 and with_pieces >= without + 0.05 and with_pieces >= hull + 0.2


def test_nothing_moves_on_a_closed_box():
    # Every face of a closed box is a piece, and the first round already placed them well: none
    # may gain enough support to move, so the surface is the one without pieces, bit for bit.
    truth = Mesh(*box((0.38, 0.21, 0.24)))
    views = render_view_set(truth, rig(layout.standard_cameras(), 96, 96, fov_x=np.radians(30)))
    vertices, faces = _geometry(views, config.FAST)
    plain_vertices, plain_faces = _geometry(views, NO_PIECES)
    np.testing.assert_array_equal(faces, plain_faces)
    np.testing.assert_array_equal(vertices, plain_vertices)


def _piece_counts(views, truth: Mesh, cfg) -> list:
    """Per view, the pieces of at least cfg.piece_min_share of the image (depth.integrate_pieces
    anchored to the true depth)."""
    counts = []
    for k in range(views.n):
        camera = views.camera(k)
        anchor = rasterize(truth.vertices, truth.faces, camera).depth.astype(np.float64)
        _, labels = integrate_pieces(views.normal[k] @ views.c2w[k][:3, :3], views.mask[k],
                                     anchor, camera, cfg.anchor_first[-1], cfg)
        _, sizes = np.unique(labels[labels >= 0], return_counts=True)
        counts.append(int((sizes >= cfg.piece_min_share * labels.size).sum()))
    return counts


def test_a_generators_blur_does_not_join_a_boxs_faces():
    # Blurred by 1.2 px (the fault model's), a 90 degree crease leaves pairs along it whose own
    # normals differ by under the crease angle, and one such pair joins two faces into one
    # piece; the test over a pixel beyond each end of the pair keeps them apart (shell_house
    # under the blur alone: F 0.76 with the pair alone, 0.91 with the wider test; clean 0.96).
    truth = Mesh(*box((0.38, 0.21, 0.24)))
    views = render_view_set(truth, rig(layout.standard_cameras(), 96, 96, fov_x=np.radians(30)))
    blurred, _ = apply_faults(views, Faults(normal_error_deg=0.0, colour_blur_px=0.0,
                                            normal_blur_px=1.2, drift_px=0.0, roll_deg=0.0,
                                            mask_px=0, gain_sigma=0.0))
    clean = np.array(_piece_counts(views, truth, config.DEFAULT))
    oblique = clean == 3  # the views that see three faces, each a piece
    assert oblique.sum() >= 2
    assert (np.array(_piece_counts(blurred, truth, config.DEFAULT))[oblique] == 3).all()
    # The pair alone: the faces join (measured one piece where there are three).
    pair_alone = replace(config.DEFAULT, piece_crease_reach=0)
    assert (np.array(_piece_counts(blurred, truth, pair_alone))[oblique] < 3).all()


def test_support_peaks_where_the_map_is_true():
    mesh = Mesh(*ellipsoid(5))
    views = render_view_set(mesh, rig(layout.standard_cameras(), 64, 64, fov_x=np.radians(30)))
    maps = np.stack([rasterize(mesh.vertices, mesh.faces, views.camera(k)).depth
                     for k in range(views.n)]).astype(np.float64)
    maps[~views.mask] = np.inf
    pixels = [np.argwhere(views.mask[k] & np.isfinite(maps[k])) for k in range(views.n)]
    offsets = np.array([-0.04, -0.02, 0.0, 0.02, 0.04])  # log-depth: 8 cm steps at 2 m
    scores = support(views, 0, maps[0], pixels, maps, offsets, tolerance=0.03, min_facing=0.5)
    assert np.argmax(scores) == 2
    # Moved along its rays by 4% of its depth (8 cm, past the 3 cm tolerance), the map agrees
    # only where it happens to cross the other views' surfaces (measured 12% of the support).
    far = support(views, 0, shift_depth(maps[0], 0.04, views.camera(0)), pixels, maps,
                  np.zeros(1), 0.03, 0.5)[0]
    assert far < 0.2 * scores[2]
