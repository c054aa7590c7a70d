"""Generator layouts (issue 14): a known mesh rendered by the core's renderer in each generator's
own convention, written as that generator writes its files, imported (`views import --layout`)
and reconstructed (`reconstruct --layout`); files that do not match their layout exit 2.

The conventions are restated here from the generators' repositories (docs/ARCHITECTURE.md,
"Generator layouts"), independently of formats/layouts.py: our azimuth 0 is the front (input)
view, a camera on +X; "front-frame" normals are the front camera's (+X right = world +Y, +Y up =
world +Z, +Z towards the viewer = world +X), so a world normal (x, y, z) is stored as (y, z, x).
"""

import shutil

import numpy as np
import pytest
from PIL import Image

from meshformer_core import cli, metrics, render
from meshformer_core.demo import striped_torus
from meshformer_core.formats import layouts, mesh_io
from meshformer_core.formats import viewset as views_io
from meshformer_core.geometry.cameras import rig
from meshformer_core.shared import layout, options

SIX_NAMES = ("front", "front_right", "right", "back", "left", "front_left")
SIX_AZIMUTHS = (0.0, 45.0, 90.0, 180.0, 270.0, 315.0)
WHITE, GREY = (1.0, 1.0, 1.0), (0.5, 0.5, 0.5)


@pytest.fixture(scope="module")
def torus():
    return striped_torus(rings=64, sides=32)  # stands in the XZ plane, its hole along Y


def _truth(mesh, azimuths, size, ortho_scale=None, elevations=None, fov_x=None):
    elevations = elevations or [0.0] * len(azimuths)
    c2w = layout.orbit_cameras(azimuths, elevations, layout.DISTANCE)
    if ortho_scale is None:
        return render.render_view_set(mesh, rig(c2w, size, size, fov_x=fov_x))
    return render.render_view_set(mesh, rig(c2w, size, size, ortho_scale=ortho_scale))


def _front_frame(normal):
    """World normals (..., 3) -> the front camera's frame, as Wonder3D / Era3D / Unique3D store
    them."""
    return normal[..., [1, 2, 0]]


def _png(path, pixels, mask=None, background=None):
    """Save (h, w, 3) [0, 1] pixels as 8-bit RGB (background colour off the mask) or, with no
    background, RGBA with alpha = mask."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if background is not None:
        pixels = np.where(mask[..., None], pixels, background)
    else:
        pixels = np.concatenate([pixels, mask[..., None]], axis=-1)
    Image.fromarray(np.round(np.clip(pixels, 0, 1) * 255).astype(np.uint8)).save(path)


def _grid(tiles, rows, cols):
    """(rows * cols, t, t, c) -> (rows t, cols t, c), row-major."""
    n, t, _, c = tiles.shape
    return tiles.reshape(rows, cols, t, t, c).transpose(0, 2, 1, 3, 4).reshape(rows * t, cols * t, c)


def write_wonder3d(truth, folder):
    """Wonder3D's raw files: rgb_000_<view>.png and normals/normals_000_<view>.png, RGB on white."""
    for k, name in enumerate(SIX_NAMES):
        _png(folder / f"rgb_000_{name}.png", truth.rgb[k], truth.mask[k], WHITE)
        _png(folder / "normals" / f"normals_000_{name}.png",
             _front_frame(truth.normal[k]) * 0.5 + 0.5, truth.mask[k], WHITE)


def write_era3d(truth, folder):
    """Era3D's save_mode rgba: color_<view>_masked.png, normals_<view>_masked.png (RGBA)."""
    for k, name in enumerate(SIX_NAMES):
        _png(folder / f"color_{name}_masked.png", truth.rgb[k], truth.mask[k])
        _png(folder / f"normals_{name}_masked.png", _front_frame(truth.normal[k]) * 0.5 + 0.5,
             truth.mask[k])


def write_unique3d(truth, folder):
    """Unique3D's 2x2 grids [front, right; back, left]: colour on white, front-frame normals
    black with alpha 0 off the object."""
    rgb = np.where(truth.mask[..., None], truth.rgb, 1.0)
    normal = np.where(truth.mask[..., None], _front_frame(truth.normal) * 0.5 + 0.5, 0.0)
    folder.mkdir(parents=True, exist_ok=True)
    _png(folder / "rgb.png", _grid(rgb, 2, 2), _grid(truth.mask[..., None], 2, 2)[..., 0], WHITE)
    _png(folder / "normal.png", _grid(normal, 2, 2), _grid(truth.mask[..., None], 2, 2)[..., 0])
    return [folder / "rgb.png", folder / "normal.png"]


def write_mv_adapter(truth, folder):
    """MV-Adapter's output.png: one row of the six colour views on grey 0.5."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.where(truth.mask[..., None], truth.rgb, 0.5)
    _png(folder / "output.png", _grid(rgb, 1, 6), _grid(truth.mask[..., None], 1, 6)[..., 0], GREY)
    return [folder / "output.png"]


def _run(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _assert_matches(views, truth, normals=True):
    """The imported views sit where the renders were taken, with their masks and normals."""
    np.testing.assert_allclose(views.c2w, truth.c2w, atol=1e-9)
    np.testing.assert_allclose(views.ortho_scale, truth.ortho_scale)
    iou = (views.mask & truth.mask).sum() / (views.mask | truth.mask).sum()
    assert iou > 0.995, iou
    assert views.has_normal.all() == normals
    if normals:
        on = views.mask & truth.mask
        cosine = np.einsum("...k,...k->...", views.normal, truth.normal)[on]
        assert np.median(cosine) > 0.9999 and np.mean(cosine > 0.99) > 0.99


def test_the_cli_knows_every_layout():
    assert options.LAYOUTS == tuple(layouts.LAYOUTS)


def test_wonder3d_import_and_reconstruction(torus, tmp_path, capsys):
    truth = _truth(torus, SIX_AZIMUTHS, 256, ortho_scale=256 / 192)
    write_wonder3d(truth, tmp_path / "owl")
    code, _, stderr = _run(["views", "import", "--layout", "wonder3d", str(tmp_path / "owl"),
                            "-o", str(tmp_path / "views")], capsys)
    assert code == 0, stderr
    _assert_matches(views_io.load_view_set(tmp_path / "views"), truth)
    code, _, stderr = _run(["reconstruct", "--layout", "wonder3d", str(tmp_path / "owl"),
                            "-o", str(tmp_path / "out"), "--preset", "fast", "--texture-size",
                            "256", "--progress", "quiet"], capsys)
    assert code == 0, stderr
    scores = metrics.evaluate(mesh_io.load_mesh(tmp_path / "out" / "mesh.glb"), torus,
                              samples=20_000)
    # Measured: F 1.000, normals within 10 degrees 0.988, PSNR 39.2 dB.
    assert scores["fscore"] > 0.99 and scores["normal_acc_10"] > 0.9, scores


def test_era3d_import(torus, tmp_path):
    truth = _truth(torus, SIX_AZIMUTHS, 512, ortho_scale=512 / 420)
    write_era3d(truth, tmp_path / "owl")
    _assert_matches(layouts.import_layout("era3d", [tmp_path / "owl"]), truth)


def test_unique3d_import_and_reconstruction(torus, tmp_path, capsys):
    truth = _truth(torus, (0.0, 90.0, 180.0, 270.0), 160, ortho_scale=1.0)
    grids = write_unique3d(truth, tmp_path / "grids")
    _assert_matches(layouts.import_layout("unique3d", grids), truth)
    code, _, stderr = _run(["reconstruct", "--layout", "unique3d", *map(str, grids), "-o",
                            str(tmp_path / "out"), "--preset", "fast", "--texture-size", "256",
                            "--progress", "quiet"], capsys)
    assert code == 0, stderr
    scores = metrics.evaluate(mesh_io.load_mesh(tmp_path / "out" / "mesh.glb"), torus,
                              samples=20_000)
    # Measured: F 1.000, normals within 10 degrees 0.977 (four views).
    assert scores["fscore"] > 0.99 and scores["normal_acc_10"] > 0.9, scores


def test_mv_adapter_import_has_colour_and_masks_only(torus, tmp_path):
    truth = _truth(torus, SIX_AZIMUTHS, 512, ortho_scale=1.1)
    views = layouts.import_layout("mv-adapter", write_mv_adapter(truth, tmp_path / "mv"))
    _assert_matches(views, truth, normals=False)
    on = views.mask & truth.mask
    assert np.abs(views.rgb[on] - truth.rgb[on]).max() < 1 / 255 + 1e-6


def test_zero123pp_layout_is_the_old_option(torus, tmp_path, capsys):
    truth = _truth(torus, layout.AZIMUTHS_DEG, 320, elevations=list(layout.ELEVATIONS_DEG),
                   fov_x=np.radians(layout.FOV_DEG))
    rgb = np.where(truth.mask[..., None], truth.rgb, 0.5)
    cam = np.einsum("kij,khwi->khwj", truth.c2w[:, :3, :3], truth.normal)  # R^T n per view
    nrm = np.where(truth.mask[..., None], cam * 0.5 + 0.5, 0.5)
    for name, tiles in (("rgb.png", rgb), ("normal.png", nrm)):
        Image.fromarray(np.round(_grid(tiles, 3, 2) * 255).astype(np.uint8)).save(tmp_path / name)
    grids = [str(tmp_path / "rgb.png"), str(tmp_path / "normal.png")]
    code, _, stderr = _run(["views", "import", "--layout", "zero123pp", *grids, "-o",
                            str(tmp_path / "views")], capsys)
    assert code == 0, stderr
    _assert_matches(views_io.load_view_set(tmp_path / "views"), truth)
    # --zero123pp is the same route; mixed with another layout it is refused.
    _fails(["reconstruct", "--zero123pp", *grids, "--layout", "wonder3d", "-o",
            str(tmp_path / "o")], capsys, "--zero123pp")


# --- files that do not match their layout ------------------------------------------------------

@pytest.fixture(scope="module")
def wonder3d_folder(tmp_path_factory, torus):
    folder = tmp_path_factory.mktemp("w3d") / "owl"
    write_wonder3d(_truth(torus, SIX_AZIMUTHS, 256, ortho_scale=256 / 192), folder)
    return folder


def _fails(argv, capsys, *words):
    code, _, stderr = _run(argv, capsys)
    assert code == 2 and "Traceback" not in stderr, stderr
    for word in words:
        assert word in stderr, stderr


def test_a_folder_of_another_layout(wonder3d_folder, tmp_path, capsys):
    _fails(["views", "import", "--layout", "era3d", str(wonder3d_folder), "-o",
            str(tmp_path / "v")], capsys, "color_front_masked.png", "--layout")
    assert not (tmp_path / "v").exists()


def test_views_of_the_wrong_size(wonder3d_folder, tmp_path, capsys):
    folder = tmp_path / "owl"
    shutil.copytree(wonder3d_folder, folder)
    image = Image.open(folder / "rgb_000_back.png")
    image.resize((128, 128)).save(folder / "rgb_000_back.png")
    _fails(["views", "import", "--layout", "wonder3d", str(folder), "-o", str(tmp_path / "v")],
           capsys, "rgb_000_back.png")


def test_a_grid_of_the_wrong_shape_or_background(torus, tmp_path, capsys):
    truth = _truth(torus, (0.0, 90.0, 180.0, 270.0), 64, ortho_scale=1.0)
    grids = write_unique3d(truth, tmp_path / "grids")
    _fails(["views", "import", "--layout", "mv-adapter", str(grids[0]), "-o",
            str(tmp_path / "v")], capsys, "6 x 1 square views")
    # A row of six 512 px views on white is not MV-Adapter's (grey).
    row = np.concatenate(list(np.where(truth.mask[..., None], truth.rgb, 1.0)[[0, 1, 2, 3, 0, 1]]),
                         axis=1)
    Image.fromarray(np.round(np.kron(row, np.ones((8, 8, 1))) * 255).astype(np.uint8)).save(
        tmp_path / "white_row.png")
    _fails(["views", "import", "--layout", "mv-adapter", str(tmp_path / "white_row.png"), "-o",
            str(tmp_path / "v")], capsys, "background")


def test_unknown_layout_and_stray_ortho_scale(wonder3d_folder, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["views", "import", "--layout", "sv3d", str(wonder3d_folder), "-o", "x"])
    assert exit_info.value.code == 2
    capsys.readouterr()
    _fails(["reconstruct", str(wonder3d_folder), "--ortho-scale", "1.2", "-o",
            str(tmp_path / "o")], capsys, "--layout")
    _fails(["views", "import", "--layout", "wonder3d", str(wonder3d_folder), "--ortho-scale",
            "-1", "-o", str(tmp_path / "v")], capsys, "ortho-scale")
