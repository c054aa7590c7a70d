"""The view-set format: round trips, 16-bit PNGs, every bad input, hostile view sets."""

import json
import math

import numpy as np
import pytest
import trimesh
from PIL import Image

from meshformer_core import render
from meshformer_core.formats import viewset as views
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared import layout
from meshformer_core.shared.errors import InputError

from formats_util import write_huge_png16, write_png16

FOV = math.radians(30)


def _sphere_views(n=48, radius=0.4):
    """Rendered views (6 standard cameras, n x n) of a vertex-coloured sphere."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    colours = (np.asarray(s.vertices) / radius * 0.5 + 0.5).astype(np.float32)
    mesh = Mesh(s.vertices, s.faces, vertex_colors=colours)
    return render.render_view_set(mesh, rig(np.array(layout.standard_cameras()), n, n, fov_x=FOV))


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
    write_png16(tmp_path / "rgb.png", np.concatenate([rgb16, alpha16], axis=2))
    n = rng.normal(size=(h, w, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    n16 = np.round((n * 0.5 + 0.5) * 65535).astype(np.uint16)
    write_png16(tmp_path / "normal.png", n16, filters=(4, 3, 1, 2, 0))  # RGB: no alpha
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
    write_png16(tmp_path / "rgb.png", np.zeros((6, 8, 4), np.uint16))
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


# --- hostile view sets ---------------------------------------------------------------------------


@pytest.mark.parametrize("key", ["file_path", "normal_path", "mask_path"])
def test_a_path_leading_out_of_the_folder_is_refused(tmp_path, key):
    folder = tmp_path / "set"
    Image.fromarray(_rgba(np.ones((6, 8), bool)), "RGBA").save(tmp_path / "outside.png")
    _small_set(folder, **{key: "../outside.png"})
    err = _expect_input_error(folder, "frame 0", key, "../outside.png", "outside")
    assert "inside the view-set folder" in err.hint


def test_absolute_paths_and_symlinks_out_of_the_folder_are_refused(tmp_path):
    folder = tmp_path / "set"
    _small_set(folder)
    outside = tmp_path / "outside.png"
    Image.fromarray(_rgba(np.ones((6, 8), bool)), "RGBA").save(outside)
    _small_set(folder, file_path=str(outside))
    _expect_input_error(folder, "frame 0", str(outside))
    (folder / "link.png").symlink_to(outside)
    _small_set(folder, file_path="link.png")
    _expect_input_error(folder, "frame 0", "link.png", "outside")
    # A symlink that stays inside the folder is fine.
    (folder / "inner.png").symlink_to(folder / "rgb.png")
    _small_set(folder, file_path="inner.png")
    assert views.load_view_set(folder).n == 1


def test_a_huge_image_is_refused_from_its_header(tmp_path):
    _small_set(tmp_path)
    write_huge_png16(tmp_path / "rgb.png")
    _expect_input_error(tmp_path, "rgb.png", "12000x12000", "8x6")  # against w x h
    meta = json.loads((tmp_path / "transforms.json").read_text())
    del meta["w"], meta["h"]
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    err = _expect_input_error(tmp_path, "rgb.png", "12000x12000", "8192")  # the maximum
    assert "8192" in err.hint
    meta["w"] = meta["h"] = 100_000
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    _expect_input_error(tmp_path, "transforms.json", "100000x100000")


def test_per_frame_settings_override_the_files(tmp_path):
    rendered = _sphere_views(n=16)
    views.write_view_set(rendered, tmp_path / "set", normal_space="camera")
    meta = json.loads((tmp_path / "set" / "transforms.json").read_text())
    meta["normal_space"] = "world"  # wrong for every frame ...
    for frame in meta["frames"]:
        frame["normal_space"] = "camera"  # ... and put right frame by frame
    (tmp_path / "set" / "transforms.json").write_text(json.dumps(meta))
    np.testing.assert_allclose(views.load_view_set(tmp_path / "set").normal, rendered.normal,
                               atol=0.02)
    # Per-frame intrinsics: a frame's own field of view and camera model win over the file's.
    meta["frames"][1]["camera_angle_x"] = 0.7
    meta["frames"][2]["camera_model"] = "ORTHOGRAPHIC"
    (tmp_path / "set" / "transforms.json").write_text(json.dumps(meta))
    _expect_input_error(tmp_path / "set", "frame 2", "ortho_scale")
    meta["frames"][2]["ortho_scale"] = 1.3
    (tmp_path / "set" / "transforms.json").write_text(json.dumps(meta))
    loaded = views.load_view_set(tmp_path / "set")
    assert loaded.camera(1).fov_x == 0.7 and loaded.camera(0).fov_x == pytest.approx(FOV)
    assert loaded.camera(2).orthographic and loaded.camera(2).ortho_scale == 1.3


def _views_with_cameras(c2w):
    n = len(c2w)
    return views.ViewSet(np.zeros((n, 2, 2, 3), np.float32), np.ones((n, 2, 2), bool),
                         np.zeros((n, 2, 2, 3), np.float32), np.zeros(n, bool), np.array(c2w),
                         FOV, [f"rgb_{i:02d}.png" for i in range(n)])


def test_the_standard_layout_gives_no_camera_warning():
    assert views.camera_warnings(_views_with_cameras(layout.standard_cameras())) == []


def test_one_view_warns_that_the_back_is_a_guess():
    warnings = views.camera_warnings(_views_with_cameras(layout.standard_cameras()[:1]))
    assert len(warnings) == 1 and "back" in warnings[0] and "guess" in warnings[0]


def test_copies_of_one_camera_warn_about_duplicates_and_positions():
    warnings = views.camera_warnings(_views_with_cameras([layout.standard_cameras()[0]] * 6))
    assert len(warnings) == 2
    assert "15 pair(s)" in warnings[0] and "frames 0 = 1, 0 = 2" in warnings[0]
    assert "1 distinct camera position" in warnings[1] and "back" in warnings[1]


def test_two_positions_warn_about_unseen_sides():
    cameras = layout.standard_cameras()
    warnings = views.camera_warnings(_views_with_cameras([cameras[0], cameras[3], cameras[0]]))
    assert any("2 distinct camera position" in w for w in warnings)
