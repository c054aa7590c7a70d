"""The view-set format: round trips, 16-bit PNGs, every bad input, Zero123++ grids."""

import json
import math
import struct
import zlib

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy import ndimage

from meshformer_core import layout, render, views
from meshformer_core.errors import InputError
from meshformer_core.mesh import Mesh

FOV = math.radians(30)


def _sphere_views(n=48, radius=0.4):
    """Rendered views (6 standard cameras, n x n) of a vertex-coloured sphere."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    colours = (np.asarray(s.vertices) / radius * 0.5 + 0.5).astype(np.float32)
    mesh = Mesh(s.vertices, s.faces, vertex_colors=colours)
    return render.render_view_set(mesh, np.array(layout.standard_cameras()), FOV, n, n)


def _png16(path, pixels, filters=(0, 1, 2, 3, 4)):
    """Write pixels (h, w, c) uint16 as a 16-bit PNG, row r filtered with filters[r % len]."""
    h, w, c = pixels.shape
    raw = pixels.astype(">u2").view(np.uint8).reshape(h, w, 2 * c).astype(np.int32)
    rows = []
    for r in range(h):
        x = raw[r]
        a = np.concatenate([np.zeros((1, 2 * c), np.int32), x[:-1]])  # left pixel
        b = raw[r - 1] if r else np.zeros_like(x)  # pixel above
        ab = np.concatenate([np.zeros((1, 2 * c), np.int32), b[:-1]])
        p = a + b - ab
        pa, pb, pc = abs(p - a), abs(p - b), abs(p - ab)
        paeth = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, ab))
        kind = filters[r % len(filters)]
        pred = [0, a, b, (a + b) // 2, paeth][kind]
        rows.append(bytes([kind]) + ((x - pred) % 256).astype(np.uint8).tobytes())

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(
            ">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    colour = {1: 0, 2: 4, 3: 2, 4: 6}[c]
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, colour,
                                                                        0, 0, 0))
                     + chunk(b"IDAT", zlib.compress(b"".join(rows))) + chunk(b"IEND", b""))


def _write_frame_set(folder, frames, w=8, h=6, **meta):
    """transforms.json with the given frames (files written by the caller)."""
    folder.mkdir(parents=True, exist_ok=True)
    body = {"camera_angle_x": FOV, "w": w, "h": h, "frames": frames, **meta}
    (folder / "transforms.json").write_text(json.dumps(body))


def _rgba(mask, colour=(0.2, 0.4, 0.6)):
    """(h, w, 4) uint8 image of a flat colour, alpha = mask."""
    rgb = np.broadcast_to(np.array(colour) * 255, mask.shape + (3,))
    return np.concatenate([rgb, mask[..., None] * 255.0], axis=2).round().astype(np.uint8)


def _small_set(folder, **frame_changes):
    """A one-frame 8x6 view set with a 2x3 object; frame_changes edit the frame entry."""
    mask = np.zeros((6, 8), bool)
    mask[2:4, 3:6] = True
    frame = {"file_path": "rgb.png", "transform_matrix": layout.standard_cameras()[0]}
    frame.update(frame_changes)
    _write_frame_set(folder, [frame])
    Image.fromarray(_rgba(mask), "RGBA").save(folder / "rgb.png")
    return mask


def test_write_then_load_round_trips(tmp_path):
    rendered = _sphere_views()
    views.write_view_set(rendered, tmp_path / "set")
    loaded = views.load_view_set(tmp_path / "set")
    assert (loaded.n, loaded.h, loaded.w) == (6, 48, 48)
    np.testing.assert_array_equal(loaded.mask, rendered.mask)
    np.testing.assert_allclose(loaded.rgb, rendered.rgb, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(loaded.normal, rendered.normal, atol=0.01)
    np.testing.assert_allclose(loaded.c2w, rendered.c2w, atol=1e-12)
    assert loaded.fov_x == pytest.approx(FOV) and loaded.has_normal.all()
    assert loaded.names == [f"rgb_{i:02d}.png" for i in range(6)]
    # Writing again replaces the folder whole and leaves no temporary folders behind.
    views.write_view_set(rendered, tmp_path / "set")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]


def test_camera_space_normals_are_rotated_to_world(tmp_path):
    rendered = _sphere_views(n=32)
    frames = []
    for i in range(rendered.n):
        rot = rendered.c2w[i, :3, :3]
        cam = rendered.normal[i] @ rot  # world -> camera: R^T n
        rgba = np.concatenate([cam * 0.5 + 0.5, rendered.mask[i][..., None]], axis=2)
        Image.fromarray((rgba * 255).round().astype(np.uint8), "RGBA").save(tmp_path / f"n{i}.png")
        Image.fromarray(_rgba(rendered.mask[i]), "RGBA").save(tmp_path / f"c{i}.png")
        frames.append({"file_path": f"c{i}.png", "normal_path": f"n{i}.png",
                       "transform_matrix": rendered.c2w[i].tolist()})
    _write_frame_set(tmp_path, frames, w=32, h=32, normal_space="camera")
    loaded = views.load_view_set(tmp_path)
    np.testing.assert_allclose(loaded.normal, rendered.normal, atol=0.01)
    # The writer's camera space is the same convention: its files read back alike.
    views.write_view_set(rendered, tmp_path / "written", normal_space="camera")
    assert json.loads((tmp_path / "written" / "transforms.json").read_text())["normal_space"] \
        == "camera"
    written = np.asarray(Image.open(tmp_path / "written" / "normal_03.png"))
    np.testing.assert_array_equal(written, np.asarray(Image.open(tmp_path / "n3.png")))
    np.testing.assert_allclose(views.load_view_set(tmp_path / "written").normal, rendered.normal,
                               atol=0.01)


def test_16_bit_colour_and_normal_pngs_keep_their_precision(tmp_path):
    rng = np.random.default_rng(0)
    h, w = 6, 8
    mask = np.ones((h, w), bool)
    mask[0, 0] = False
    rgb16 = rng.integers(0, 65536, (h, w, 3)).astype(np.uint16)
    alpha16 = (mask * 65535).astype(np.uint16)[..., None]
    _png16(tmp_path / "rgb.png", np.concatenate([rgb16, alpha16], axis=2))
    n = rng.normal(size=(h, w, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n16 = np.round((n * 0.5 + 0.5) * 65535).astype(np.uint16)
    _png16(tmp_path / "normal.png", n16, filters=(4, 3, 1, 2, 0))  # RGB: no alpha
    _write_frame_set(tmp_path, [{"file_path": "rgb.png", "normal_path": "normal.png",
                                 "transform_matrix": np.eye(4).tolist()}], w=w, h=h)
    loaded = views.load_view_set(tmp_path)
    np.testing.assert_allclose(loaded.rgb[0], rgb16 / 65535.0, atol=1e-6)
    np.testing.assert_array_equal(loaded.mask[0], mask)
    np.testing.assert_allclose(loaded.normal[0][mask], n[mask], atol=1e-4)


def test_mask_path_overrides_alpha_and_missing_normals_are_flagged(tmp_path):
    mask = _small_set(tmp_path, mask_path="mask.png")
    override = np.zeros_like(mask)
    override[1, 1] = True
    Image.fromarray((override * 255).astype(np.uint8), "L").save(tmp_path / "mask.png")
    loaded = views.load_view_set(tmp_path)
    np.testing.assert_array_equal(loaded.mask[0], override)
    assert not loaded.has_normal[0] and (loaded.normal == 0).all()
    np.testing.assert_allclose(loaded.rgb[0, 2, 3], [0.2, 0.4, 0.6], atol=0.5 / 255)


def test_nerf_paths_without_extension_and_scaled_cameras_are_accepted(tmp_path):
    scaled = np.array(layout.standard_cameras()[0])
    scaled[:3, :3] *= 2.0
    _small_set(tmp_path, file_path="rgb", transform_matrix=scaled.tolist())
    loaded = views.load_view_set(tmp_path)
    np.testing.assert_allclose(loaded.c2w[0], layout.standard_cameras()[0], atol=1e-12)


def _expect_input_error(folder, *names):
    with pytest.raises(InputError) as info:
        views.load_view_set(folder)
    for name in names:
        assert name in info.value.message
    assert info.value.hint
    return info.value


def test_missing_transforms_json(tmp_path):
    _expect_input_error(tmp_path, "transforms.json")


def test_no_frames(tmp_path):
    _write_frame_set(tmp_path, [])
    _expect_input_error(tmp_path, "transforms.json", "no frames")


def test_missing_image_file(tmp_path):
    _small_set(tmp_path, normal_path="normal_00.png")
    _expect_input_error(tmp_path, "normal_00.png", "not found")


def test_corrupt_png(tmp_path):
    _small_set(tmp_path)
    data = (tmp_path / "rgb.png").read_bytes()
    (tmp_path / "rgb.png").write_bytes(data[:40])
    _expect_input_error(tmp_path, "rgb.png")
    (tmp_path / "rgb.png").write_text("not a png")
    _expect_input_error(tmp_path, "rgb.png")


def test_corrupt_16_bit_png(tmp_path):
    _small_set(tmp_path)
    _png16(tmp_path / "rgb.png", np.zeros((6, 8, 4), np.uint16))
    data = bytearray((tmp_path / "rgb.png").read_bytes())
    data[45:50] = b"xxxxx"  # inside the compressed IDAT stream
    (tmp_path / "rgb.png").write_bytes(bytes(data))
    _expect_input_error(tmp_path, "rgb.png")


def test_image_size_mismatch(tmp_path):
    _small_set(tmp_path, normal_path="normal.png")
    Image.new("RGBA", (9, 6), (128, 128, 255, 255)).save(tmp_path / "normal.png")
    err = _expect_input_error(tmp_path, "normal.png", "9x6", "8x6")
    assert "size" in err.hint


@pytest.mark.parametrize("matrix, words", [
    (np.full((4, 4), np.nan).tolist(), "NaN"),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], "4x4"),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]], "singular"),
    ("eye", "4x4"),
])
def test_bad_transform_matrix(tmp_path, matrix, words):
    _small_set(tmp_path, transform_matrix=matrix)
    _expect_input_error(tmp_path, "transforms.json frame 0", words)


def test_empty_mask(tmp_path):
    _small_set(tmp_path)
    Image.fromarray(_rgba(np.zeros((6, 8), bool)), "RGBA").save(tmp_path / "rgb.png")
    _expect_input_error(tmp_path, "rgb.png", "empty")


def test_normals_that_are_not_unit_vectors(tmp_path):
    mask = _small_set(tmp_path, normal_path="normal.png")
    # sRGB-encoded or half-scaled normals: (0, 0, 0.5) encodes to 0.5, 0.5, 0.75.
    Image.fromarray(_rgba(mask, colour=(0.5, 0.5, 0.75)), "RGBA").save(tmp_path / "normal.png")
    _expect_input_error(tmp_path, "normal.png", "unit")


def _zero123pp_grids(mesh, grey=0.5):
    """Render the six standard tiles of `mesh` into Zero123++-style grids on a grey background:
    colour and camera-space normals, (960, 640, 3) uint8 each, plus the masks (6, 320, 320)."""
    rig = np.array(layout.standard_cameras())
    tiles = render.render_view_set(mesh, rig, FOV, views.TILE, views.TILE)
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
    got = views.load_zero123pp(tmp_path / "rgb.png", nrm, distance=2.0)
    assert (got.n, got.h, got.w) == (6, 320, 320) and got.has_normal.all()
    np.testing.assert_array_equal(got.mask, truth.mask)
    np.testing.assert_allclose(got.c2w, truth.c2w, atol=1e-12)
    assert got.fov_x == pytest.approx(FOV)
    np.testing.assert_allclose(got.normal[got.mask], truth.normal[truth.mask], atol=0.01)
    assert "rgb.png tile 0" == got.names[0][-len("rgb.png tile 0"):]


def test_zero123pp_grid_of_the_wrong_size(tmp_path):
    Image.new("RGB", (640, 640)).save(tmp_path / "grid.png")
    with pytest.raises(InputError) as info:
        views.load_zero123pp(tmp_path / "grid.png", np.zeros((960, 640, 3), np.uint8))
    assert "grid.png" in info.value.message and "640x960" in info.value.message
