"""Zero123++ v1.2 grids -> ViewSet: masks, cameras and normals of rendered grids; bad grids."""

import math

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy import ndimage

from meshformer_core import render
from meshformer_core.formats import zero123pp
from meshformer_core.geometry import cameras
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

FOV = math.radians(30)


def _zero123pp_grids(mesh, grey=0.5):
    """Render the six standard tiles of `mesh` into Zero123++-style grids on a grey background:
    colour and camera-space normals, (960, 640, 3) uint8 each, plus the masks (6, 320, 320)."""
    rig = np.array(layout.standard_cameras())
    tiles = render.render_view_set(mesh, cameras.rig(rig, zero123pp.TILE, zero123pp.TILE,
                                                        fov_x=FOV))
    m = tiles.mask[..., None]
    rgb = np.where(m, tiles.rgb, grey)
    cam = np.einsum("khwi,kij->khwj", tiles.normal, rig[:, :3, :3])  # R^T n per view
    nrm = np.where(m, cam * 0.5 + 0.5, grey)

    def grid(t):
        return (t.reshape(3, 2, 320, 320, 3).transpose(0, 2, 1, 3, 4).reshape(960, 640, 3)
                * 255).round().astype(np.uint8)

    return grid(rgb), grid(nrm), tiles


def test_zero123pp_grids_give_the_rendered_masks_and_normals(tmp_path):
    box = trimesh.creation.box(extents=(0.6, 0.5, 0.4))
    # A grey object on the grey background: only the normal grid can tell them apart.
    mesh = Mesh(box.vertices, box.faces, vertex_colors=np.full((8, 3), 0.5, np.float32))
    rgb, nrm, truth = _zero123pp_grids(mesh)
    rng = np.random.default_rng(1)
    specks = rng.integers(0, 960, 60), rng.integers(0, 640, 60)
    objects = truth.mask.reshape(3, 2, 320, 320).transpose(0, 2, 1, 3).reshape(960, 640)
    # A speck touching the object is part of it to any mask cleaner: keep them apart.
    keep = ~ndimage.binary_dilation(objects, iterations=2)[specks]
    assert keep.sum() > 20
    rgb[specks[0][keep], specks[1][keep]] = (250, 10, 10)  # isolated noise pixels
    Image.fromarray(rgb).save(tmp_path / "rgb.png")
    got = zero123pp.load_zero123pp(tmp_path / "rgb.png", nrm, distance=2.0)
    assert (got.n, got.h, got.w) == (6, 320, 320) and got.has_normal.all()
    np.testing.assert_array_equal(got.mask, truth.mask)
    np.testing.assert_allclose(got.c2w, truth.c2w, atol=1e-12)
    assert got.fov_x == pytest.approx(FOV)
    np.testing.assert_allclose(got.normal[got.mask], truth.normal[truth.mask], atol=0.01)
    assert "rgb.png tile 0" == got.names[0][-len("rgb.png tile 0"):]


def test_zero123pp_grid_of_the_wrong_size(tmp_path):
    Image.new("RGB", (640, 640)).save(tmp_path / "grid.png")
    with pytest.raises(InputError) as info:
        zero123pp.load_zero123pp(tmp_path / "grid.png", np.zeros((960, 640, 3), np.uint8))
    assert "grid.png" in info.value.message and "640x960" in info.value.message
