"""Orthographic views end to end (issue 14): a known mesh rendered by the core's own renderer in
six orthographic views (elevation 0, azimuths 0, 45, 90, 180, 270, 315, ortho scale 1.35,
camera-space normals), written as a view set, loaded and reconstructed; a set mixing perspective
and orthographic frames; the bad camera keys (exit 2 with the fix)."""

import json
import shutil

import numpy as np
import pytest

from meshformer_core import cli, metrics, render
from meshformer_core.demo import striped_torus
from meshformer_core.formats import mesh_io
from meshformer_core.formats import viewset as views_io
from meshformer_core.geometry.cameras import rig, standard_rig
from meshformer_core.shared import layout

RES = 160
AZIMUTHS = (0.0, 45.0, 90.0, 180.0, 270.0, 315.0)
ORTHO_SCALE = 1.35


@pytest.fixture(scope="module")
def torus():
    """The demo torus, which stands in the XZ plane: the cameras on +-Y (azimuths 90, 270) look
    through its hole, which only their silhouettes can carve."""
    mesh = striped_torus(rings=64, sides=32)
    assert np.ptp(mesh.vertices[:, 1]) < 0.3 < np.ptp(mesh.vertices[:, 2])
    return mesh


def ortho_rig(size=RES):
    return rig(layout.orbit_cameras(AZIMUTHS, [0.0] * len(AZIMUTHS)), size, size,
               ortho_scale=ORTHO_SCALE)


@pytest.fixture(scope="module")
def ortho_views(tmp_path_factory, torus):
    folder = tmp_path_factory.mktemp("ortho") / "views"
    views_io.write_view_set(render.render_view_set(torus, ortho_rig()), folder,
                            normal_space="camera")
    return folder


def _run(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _reconstruct(folder, out, capsys):
    code, _, stderr = _run(["reconstruct", str(folder), "-o", str(out), "--preset", "fast",
                            "--texture-size", "256", "--progress", "quiet"], capsys)
    assert code == 0, stderr[-2000:]
    return mesh_io.load_mesh(out / "mesh.glb")


def test_the_view_set_says_orthographic_and_camera_normals(ortho_views, torus):
    meta = json.loads((ortho_views / "transforms.json").read_text())
    assert meta["camera_model"] == "ORTHOGRAPHIC" and meta["ortho_scale"] == ORTHO_SCALE
    assert meta["normal_space"] == "camera" and "camera_angle_x" not in meta
    loaded = views_io.load_view_set(ortho_views)
    assert [c.model for c in loaded.cameras()] == ["ORTHOGRAPHIC"] * 6
    # Camera-space normals come back as the renderer's world normals.
    truth = render.render_view_set(torus, ortho_rig())
    on = loaded.mask & truth.mask
    cosine = np.einsum("...k,...k->...", loaded.normal, truth.normal)[on]
    assert np.median(cosine) > 0.9999 and loaded.mask.sum() == truth.mask.sum()


def test_six_orthographic_views_reconstruct_the_torus(ortho_views, torus, tmp_path, capsys):
    mesh = _reconstruct(ortho_views, tmp_path / "out", capsys)
    scores = metrics.evaluate(mesh, torus, samples=20_000)
    # Measured: F 1.000, normals within 10 degrees 0.985 (the hull's: 0.998, 0.44).
    assert scores["fscore"] > 0.99 and scores["normal_acc_10"] > 0.9, scores
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["input"]["cameras"][0] == {"model": "ORTHOGRAPHIC", "ortho_scale": ORTHO_SCALE}


def test_a_set_mixing_perspective_and_orthographic_frames(torus, tmp_path, capsys):
    cameras = standard_rig(RES)[::2] + ortho_rig()[1::2]  # azimuths 30 150 270 / 45 90 315
    views = render.render_view_set(torus, cameras)
    views_io.write_view_set(views, tmp_path / "views", normal_space="camera")
    meta = json.loads((tmp_path / "views" / "transforms.json").read_text())
    assert "camera_model" not in meta  # per frame, as they differ
    assert [f["camera_model"] for f in meta["frames"]] == ["PERSPECTIVE"] * 3 + ["ORTHOGRAPHIC"] * 3
    mesh = _reconstruct(tmp_path / "views", tmp_path / "out", capsys)
    scores = metrics.evaluate(mesh, torus, samples=20_000)
    # Measured: F 1.000, normals within 10 degrees 0.989.
    assert scores["fscore"] > 0.99 and scores["normal_acc_10"] > 0.9, scores


def test_a_frame_overrides_the_files_camera(ortho_views, tmp_path):
    folder = tmp_path / "views"
    shutil.copytree(ortho_views, folder)
    meta = json.loads((folder / "transforms.json").read_text())
    meta["frames"][1].update(camera_model="PERSPECTIVE", camera_angle_x=0.5)
    meta["frames"][2]["ortho_scale"] = 2.0
    (folder / "transforms.json").write_text(json.dumps(meta))
    views = views_io.load_view_set(folder)
    assert views.camera(1).fov_x == 0.5 and views.camera(1).ortho_scale is None
    assert views.camera(2).ortho_scale == 2.0 and views.camera(0).ortho_scale == ORTHO_SCALE


BAD_CAMERAS = {
    "ortho without scale": ({"ortho_scale": None}, None, "positive ortho_scale"),
    "negative scale in a frame": ({}, {"ortho_scale": -1.0}, "positive ortho_scale"),
    "unknown model": ({"camera_model": "FISHEYE"}, None, "camera_model"),
    "unknown normal space in a frame": ({}, {"normal_space": "tangent"}, "normal_space"),
    "perspective frame without angle": ({}, {"camera_model": "PERSPECTIVE"}, "camera_angle_x"),
}


@pytest.mark.parametrize("how", BAD_CAMERAS)
def test_bad_camera_keys_exit_2_with_the_fix(ortho_views, tmp_path, capsys, how):
    folder = tmp_path / "views"
    shutil.copytree(ortho_views, folder)
    meta = json.loads((folder / "transforms.json").read_text())
    top, frame, words = BAD_CAMERAS[how]
    meta.update(top)
    meta["frames"][3].update(frame or {})
    meta = {k: v for k, v in meta.items() if v is not None}
    (folder / "transforms.json").write_text(json.dumps(meta))
    code, stdout, stderr = _run(["reconstruct", str(folder), "-o", str(tmp_path / "out"),
                                 "--progress", "jsonl"], capsys)
    assert code == 2 and "Traceback" not in stderr
    error = json.loads(stdout.splitlines()[-1])
    assert words in error["message"] and error["hint"]
    assert ("frame 3" if frame else "frame 0") in error["message"]
    assert not (tmp_path / "out").exists()


def test_render_ortho_scale_writes_an_orthographic_view_set(torus, tmp_path, capsys):
    mesh_io.save_mesh(torus, tmp_path / "torus.ply")
    code, _, _ = _run(["render", str(tmp_path / "torus.ply"), "-o", str(tmp_path / "v"),
                       "--resolution", "64", "--ortho-scale", "1.35"], capsys)
    assert code == 0
    views = views_io.load_view_set(tmp_path / "v")
    assert all(c.ortho_scale == 1.35 for c in views.cameras())
    code, _, stderr = _run(["render", str(tmp_path / "torus.ply"), "-o", str(tmp_path / "w"),
                            "--ortho-scale", "0"], capsys)
    assert code == 2 and "ortho-scale" in stderr
