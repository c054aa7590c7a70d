"""Generator layouts (issue 14): a known mesh rendered by the core's renderer in each generator's
own convention, written as that generator writes its files (tests/layout_files.py), imported
(`views import --layout`) and reconstructed (`reconstruct --layout`); files that do not match
their layout exit 2.
"""

import shutil

import numpy as np
import pytest
from layout_files import (
    SIX_AZIMUTHS,
    grid,
    truth_views,
    write_era3d,
    write_mv_adapter,
    write_unique3d,
    write_wonder3d,
)
from PIL import Image

from meshformer_core import cli, metrics
from meshformer_core.demo import striped_torus
from meshformer_core.formats import layouts, mesh_io
from meshformer_core.formats import viewset as views_io
from meshformer_core.shared import layout, options


@pytest.fixture(scope="module")
def torus():
    return striped_torus(rings=64, sides=32)  # stands in the XZ plane, its hole along Y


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


def test_the_cli_and_the_add_on_know_every_layout_as_it_is():
    """shared.options.LAYOUT_FILES (the add-on's pickers) agrees with formats/layouts.py."""
    assert options.LAYOUTS == tuple(layouts.LAYOUTS)
    for name, files in options.LAYOUT_FILES.items():
        chosen = layouts.LAYOUTS[name]
        assert files.folder == (chosen.grid is None), name
        assert (files.normals == "none") == (chosen.normals == "none"), name
        assert files.orthographic == (chosen.ortho_scale is not None), name
    assert options.LAYOUT_FILES["unique3d"].normals == "optional"
    assert options.LAYOUT_FILES["zero123pp"].normals == "required"


def test_wonder3d_import_and_reconstruction(torus, tmp_path, capsys):
    truth = truth_views(torus, SIX_AZIMUTHS, 256, ortho_scale=256 / 192)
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
    truth = truth_views(torus, SIX_AZIMUTHS, 512, ortho_scale=512 / 420)
    write_era3d(truth, tmp_path / "owl")
    _assert_matches(layouts.import_layout("era3d", [tmp_path / "owl"]), truth)


def test_unique3d_import_and_reconstruction(torus, tmp_path, capsys):
    truth = truth_views(torus, (0.0, 90.0, 180.0, 270.0), 160, ortho_scale=1.0)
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
    truth = truth_views(torus, SIX_AZIMUTHS, 512, ortho_scale=1.1)
    views = layouts.import_layout("mv-adapter", write_mv_adapter(truth, tmp_path / "mv"))
    _assert_matches(views, truth, normals=False)
    on = views.mask & truth.mask
    assert np.abs(views.rgb[on] - truth.rgb[on]).max() < 1 / 255 + 1e-6


def test_zero123pp_layout_is_the_old_option(torus, tmp_path, capsys):
    truth = truth_views(torus, layout.AZIMUTHS_DEG, 320, elevations=list(layout.ELEVATIONS_DEG),
                   fov_x=np.radians(layout.FOV_DEG))
    rgb = np.where(truth.mask[..., None], truth.rgb, 0.5)
    cam = np.einsum("kij,khwi->khwj", truth.c2w[:, :3, :3], truth.normal)  # R^T n per view
    nrm = np.where(truth.mask[..., None], cam * 0.5 + 0.5, 0.5)
    for name, tiles in (("rgb.png", rgb), ("normal.png", nrm)):
        Image.fromarray(np.round(grid(tiles, 3, 2) * 255).astype(np.uint8)).save(tmp_path / name)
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
    write_wonder3d(truth_views(torus, SIX_AZIMUTHS, 256, ortho_scale=256 / 192), folder)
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
    truth = truth_views(torus, (0.0, 90.0, 180.0, 270.0), 64, ortho_scale=1.0)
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
