import math

import numpy as np
import pytest

from meshformer_core.shared import layout


def test_standard_cameras_look_at_the_origin_from_the_paper_layout():
    cams = np.array(layout.standard_cameras())
    assert cams.shape == (6, 4, 4)
    for c2w, az, el in zip(cams, layout.AZIMUTHS_DEG, layout.ELEVATIONS_DEG):
        eye = c2w[:3, 3]
        assert abs(np.linalg.norm(eye) - 2.0) < 1e-12
        assert abs(math.degrees(math.atan2(eye[1], eye[0])) % 360 - az) < 1e-9
        assert abs(math.degrees(math.asin(eye[2] / 2.0)) - el) < 1e-9
        forward = -c2w[:3, 2]  # the camera looks down its -Z
        assert np.allclose(forward, -eye / np.linalg.norm(eye))
        assert np.allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(c2w[:3, :3]) > 0
        assert c2w[2, 1] > 0  # camera up has a positive world-Z part: images are upright


def test_look_at_straight_down_is_still_a_rotation():
    c2w = np.array(layout.look_at((0, 0, 3), (0, 0, 0)))
    assert np.allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3))
    assert np.allclose(-c2w[:3, 2], [0, 0, -1])


def test_evaluation_views_and_framing():
    cams = np.array(layout.evaluation_cameras())
    assert cams.shape == (24, 4, 4)
    elevations = np.degrees(np.arcsin(cams[:, 2, 3] / 2.0))
    assert np.allclose(elevations[:3], [0, 20, -10])
    assert layout.framing(0.5) == 2.0 and layout.framing(1.0) == 4.0


def test_view_counts_start_with_the_standard_six_and_see_the_poles_better():
    for count in layout.VIEW_COUNTS:
        cameras = np.array(layout.view_cameras(count, distance=3.0, center=(1.0, 2.0, 0.5)))
        assert cameras.shape == (count, 4, 4)
        assert np.allclose(cameras[:6], layout.standard_cameras(3.0, (1.0, 2.0, 0.5)))
        offsets = cameras[:, :3, 3] - [1.0, 2.0, 0.5]
        assert np.allclose(np.linalg.norm(offsets, axis=1), 3.0)
        # every camera looks at the centre (down its -Z)
        assert np.allclose(-cameras[:, :3, 2] * 3.0, -offsets)
        elevations = np.degrees(np.arcsin(offsets[:, 2] / 3.0))
        assert len({tuple(np.round(row, 6)) for row in cameras[:, :3, 3]}) == count
        if count > 6:
            assert elevations.max() > 40 and elevations.min() < -25
    with pytest.raises(ValueError, match="one of"):
        layout.view_cameras(7)
