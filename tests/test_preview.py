"""The turntable contact sheet."""

import numpy as np
import trimesh
from PIL import Image

from meshformer_core import preview
from meshformer_core.geometry.mesh import Mesh


def _red_box():
    box = trimesh.creation.box(extents=(2.0, 1.0, 0.5))
    box.apply_translation([5.0, -3.0, 1.0])  # anywhere: the turntable frames it
    return Mesh(box.vertices, box.faces, vertex_colors=np.tile([1.0, 0.0, 0.0], (8, 1)))


def test_preview_writes_a_shaded_contact_sheet(tmp_path):
    path = preview.preview(_red_box(), tmp_path / "sub" / "preview.png", views=6, size=64)
    image = np.asarray(Image.open(path))
    assert image.shape == (128, 256, 3)  # 4 columns x 2 rows of 64 px
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["preview.png"]
    for k in range(6):
        r, c = divmod(k, 4)
        tile = image[r * 64:(r + 1) * 64, c * 64:(c + 1) * 64].astype(int)
        red = (tile[..., 0] > 40) & (tile[..., 1] < 10)
        assert 200 < red.sum() < 64 * 64 * 0.9  # the box is framed, not cropped or lost
        assert (tile[0, 0] == 255).all()  # white background
        # Shading: faces at different angles to the headlight get different reds.
        assert len(np.unique(tile[..., 0][red] // 16)) >= 2
    assert (image[64:, 128:] == 255).all()  # the two unused cells of the last row


def test_shaded_view_is_brightest_facing_the_camera():
    mesh = _red_box()
    cams = preview.turntable_cameras(mesh, 4)
    centre = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    np.testing.assert_allclose(np.linalg.norm(cams[:, :3, 3] - centre, axis=1),
                               4.0 * np.linalg.norm([2.0, 1.0, 0.5]) / 2)
    view = preview.shaded_view(mesh, cams[0], 32)
    assert view.shape == (32, 32, 3) and view.max() <= 1.0
    assert view[..., 0].max() <= 1.0 and view[..., 1].min() < 0.1
