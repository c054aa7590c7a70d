"""The `meshformer` command end to end: reconstruct (events, outputs, report, geometry), every
bad-input case of issue 2 (one message, exit code 2, no traceback, no partial output), enhance,
render, preview, evaluate, doctor. Views come from the core's renderer at small resolution."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import scipy
from PIL import Image

from meshformer_core import cli, metrics, render
from meshformer_core.demo import striped_torus
from meshformer_core.formats import mesh_io
from meshformer_core.formats import viewset as views_io
from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.mesh import Mesh, vertex_normals

from formats_util import write_huge_png16

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PSNR_FLOOR = 27.0  # issue 2's colour target; measured 31.4 dB on this torus
RES = 160  # below ~128 px the fit engine loses the torus (docs/decisions.md, Known limits)


@pytest.fixture(scope="module")
def torus():
    return striped_torus(rings=64, sides=32)


@pytest.fixture(scope="module")
def torus_views(tmp_path_factory, torus):
    folder = tmp_path_factory.mktemp("views") / "torus"
    views = render.render_view_set(torus, standard_rig(RES))
    views_io.write_view_set(views, str(folder))
    return folder


@pytest.fixture(scope="module")
def reconstructed(tmp_path_factory, torus_views):
    out = tmp_path_factory.mktemp("recon") / "out"
    result = subprocess.run([sys.executable, "-m", "meshformer_core", "reconstruct",
                             str(torus_views), "-o", str(out), "--preset", "fast",
                             "--texture-size", "256", "--progress", "jsonl"],
                            cwd=ROOT, capture_output=True, text=True, timeout=600)
    return out, result


def test_reconstruct_speaks_the_protocol_and_writes_every_output(reconstructed):
    out, result = reconstructed
    assert result.returncode == 0, result.stderr[-2000:]
    events = [json.loads(line) for line in result.stdout.splitlines()]  # stdout: events only
    assert events[-1]["event"] == "done"
    fractions = [e["fraction"] for e in events if e["event"] == "progress"]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    stages = {e["stage"] for e in events if e["event"] == "progress"}
    assert {"coarse", "fine", "extract", "enhance", "uv", "bake", "export"} <= stages
    outputs = events[-1]["outputs"]
    for key in ("glb", "obj", "mtl", "albedo", "normal", "report"):
        assert os.path.isfile(outputs[key]) and os.path.dirname(outputs[key]) == str(out)
    report = json.loads(open(outputs["report"]).read())
    assert report["settings"]["preset"] == "fast"
    for stage in ("coarse", "fine", "extract", "enhance", "uv", "bake", "export", "total"):
        assert report["timings_s"][stage] >= 0
    assert report["faces"] > 1000 and report["warnings"] == []


def test_reconstruction_lands_in_place_with_its_texture(reconstructed, torus):
    out, _ = reconstructed
    mesh = mesh_io.load_mesh(str(out / "mesh.glb"))
    assert mesh.albedo is not None and mesh.normal_map is not None and mesh.uv is not None
    scores = metrics.evaluate(mesh, torus, samples=20_000)
    assert scores["fscore"] > 0.95, scores  # no alignment: the GLB must sit where the torus was
    assert scores["psnr"] > PSNR_FLOOR, scores
    obj = mesh_io.load_mesh(str(out / "mesh.obj"))
    assert np.allclose(np.sort(obj.vertices, axis=0), np.sort(mesh.vertices, axis=0), atol=1e-5)


def test_a_face_budget_decimates_and_the_normal_map_keeps_the_detail(tmp_path, torus_views,
                                                                      reconstructed, torus,
                                                                      capsys):
    out = tmp_path / "out"
    code, stdout, stderr = _run(["reconstruct", str(torus_views), "-o", str(out), "--preset",
                                 "fast", "--texture-size", "256", "--target-faces", "6000",
                                 "--progress", "jsonl"], capsys)
    assert code == 0, stderr[-2000:]
    events = [json.loads(line) for line in stdout.splitlines()]
    assert "decimate" in {e["stage"] for e in events if e["event"] == "progress"}
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["target_faces"] == 6000 and 5900 <= report["faces"] <= 6000
    assert report["warnings"] == []
    assert report["faces_before_budget"] > 3 * report["faces"] and \
        report["timings_s"]["decimate"] >= 0
    mesh = mesh_io.load_mesh(str(out / "mesh.glb"))
    assert len(mesh.faces) == report["faces"]
    full = mesh_io.load_mesh(str(reconstructed[0] / "mesh.glb"))
    scores = metrics.evaluate(mesh, torus, samples=20_000)
    full_scores = metrics.evaluate(full, torus, samples=20_000)
    assert scores["fscore"] > full_scores["fscore"] - 0.01, (scores, full_scores)
    # The map, baked from the full surface's normals, shades no worse than the decimated mesh's
    # own normals (measured 26.4 against 26.5 dB at 6000 of 20000 faces on this torus).
    assert scores["normal_psnr_map"] > scores["normal_psnr_geometry"] - 0.5, scores


def test_a_face_budget_too_small_is_bad_input(tmp_path, torus_views, capsys):
    with pytest.raises(SystemExit) as exit_info:  # argparse: one usage message, exit 2
        cli.main(["reconstruct", str(torus_views), "-o", str(tmp_path / "out"),
                  "--target-faces", "12"])
    assert exit_info.value.code == 2 and "--target-faces" in capsys.readouterr().err


def _run(argv, capsys):
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _corrupt(folder, how):
    meta = json.loads((folder / "transforms.json").read_text())
    frame = meta["frames"][2]
    if how == "missing image":
        os.remove(folder / frame["file_path"])
    elif how == "different sizes":
        Image.open(folder / frame["file_path"]).resize((RES // 2, RES // 2)).save(
            folder / frame["file_path"])
    elif how == "NaN matrix":
        frame["transform_matrix"][0][0] = float("nan")
    elif how == "singular matrix":
        frame["transform_matrix"][0][:3] = [0.0, 0.0, 0.0]
    elif how == "empty mask":
        rgba = np.array(Image.open(folder / frame["file_path"]))
        rgba[..., 3] = 0
        Image.fromarray(rgba).save(folder / frame["file_path"])
    elif how == "object outside every view":
        for f in meta["frames"]:  # every camera turned to look away from the object
            m = np.array(f["transform_matrix"])
            m[:3, :3] = m[:3, :3] @ np.diag([-1.0, 1.0, -1.0])
            f["transform_matrix"] = m.tolist()
    elif how == "normals not unit":
        rgba = np.array(Image.open(folder / frame["normal_path"]))
        rgba[..., :3] = 128  # decodes to (0, 0, 0)
        Image.fromarray(rgba).save(folder / frame["normal_path"])
    elif how == "corrupt PNG":
        (folder / frame["file_path"]).write_bytes(b"\x89PNG\r\n\x1a\nnot really")
    elif how == "path outside the folder":  # an image that exists, but outside the view set
        frame["file_path"] = os.path.relpath(os.path.join(ROOT, "README.md"), folder)
    elif how == "huge image header":
        write_huge_png16(folder / frame["file_path"])
    (folder / "transforms.json").write_text(json.dumps(meta))
    return frame


BAD_INPUTS = ("missing image", "different sizes", "NaN matrix", "singular matrix", "empty mask",
              "object outside every view", "normals not unit", "corrupt PNG",
              "path outside the folder", "huge image header")


@pytest.mark.parametrize("how", BAD_INPUTS)
def test_bad_views_give_one_message_exit_2_and_no_output(tmp_path, torus_views, capsys, how):
    folder = tmp_path / "views"
    shutil.copytree(torus_views, folder)
    _corrupt(folder, how)
    out = tmp_path / "out"
    code, stdout, stderr = _run(["reconstruct", str(folder), "-o", str(out), "--preset", "fast",
                                 "--progress", "jsonl"], capsys)
    assert code == 2, stderr
    error = json.loads(stdout.splitlines()[-1])
    assert error["event"] == "error" and error["message"] and error["hint"]
    assert "Traceback" not in stderr and stderr.count("error:") == 1
    assert not out.exists() and os.listdir(tmp_path) == ["views"]  # no partial or temp output


def test_a_path_outside_the_view_set_names_the_frame_and_the_path(tmp_path, torus_views, capsys):
    folder = tmp_path / "views"
    shutil.copytree(torus_views, folder)
    frame = _corrupt(folder, "path outside the folder")
    code, _, stderr = _run(["reconstruct", str(folder), "-o", str(tmp_path / "o")], capsys)
    assert code == 2 and "frame 2" in stderr and frame["file_path"] in stderr
    assert "outside the view-set folder" in stderr and "Traceback" not in stderr


def test_one_view_reconstructs_with_a_warning(tmp_path, torus_views, capsys):
    folder = tmp_path / "views"
    shutil.copytree(torus_views, folder)
    meta = json.loads((folder / "transforms.json").read_text())
    meta["frames"] = meta["frames"][:1]
    (folder / "transforms.json").write_text(json.dumps(meta))
    code, _, stderr = _run(["reconstruct", str(folder), "-o", str(tmp_path / "o"), "--preset",
                            "fast", "--texture-size", "128"], capsys)
    assert code == 0, stderr
    warnings = json.loads((tmp_path / "o" / "report.json").read_text())["warnings"]
    assert any("back" in w and "guess" in w for w in warnings)
    assert f"warning: {warnings[0]}" in stderr


def test_messages_name_the_file(tmp_path, torus_views, capsys):
    folder = tmp_path / "views"
    shutil.copytree(torus_views, folder)
    frame = _corrupt(folder, "corrupt PNG")
    code, _, stderr = _run(["reconstruct", str(folder), "-o", str(tmp_path / "o")], capsys)
    assert code == 2 and frame["file_path"] in stderr
    code, _, stderr = _run(["reconstruct", str(tmp_path / "nowhere"), "-o", str(tmp_path / "o")],
                           capsys)
    assert code == 2 and "nowhere" in stderr


def test_unwritable_output_folder(tmp_path, torus_views, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code, _, stderr = _run(["reconstruct", str(torus_views), "-o", str(blocker / "out")], capsys)
    assert code == 2 and "a_file" in stderr and "Traceback" not in stderr


def _noisy_sphere(seed=0):
    import trimesh
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    vertices = np.asarray(sphere.vertices, dtype=np.float64)
    normals = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    noise = np.random.default_rng(seed).normal(0, 0.004, len(vertices))
    return Mesh(vertices + normals * noise[:, None], sphere.faces, vertex_normals=normals)


def _mean_angle(mesh):
    true = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    cos = np.sum(vertex_normals(mesh.vertices, mesh.faces) * true, axis=1)
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())


def test_enhance_with_stored_vertex_normals(tmp_path, capsys):
    noisy = _noisy_sphere()
    mesh_io.save_mesh(noisy, str(tmp_path / "noisy.ply"))
    code, _, stderr = _run(["enhance", str(tmp_path / "noisy.ply"), "-o",
                            str(tmp_path / "smooth.ply"), "--vertex-normals", "--progress",
                            "quiet"], capsys)
    assert code == 0, stderr
    enhanced = mesh_io.load_mesh(str(tmp_path / "smooth.ply"))
    assert len(enhanced.vertices) == len(noisy.vertices)
    assert _mean_angle(enhanced) < 0.5 * _mean_angle(noisy)


def test_enhance_with_views_keeps_uvs_and_textures(tmp_path, torus_views, reconstructed, capsys):
    out, _ = reconstructed
    code, _, stderr = _run(["enhance", str(out / "mesh.glb"), "-o", str(tmp_path / "e.glb"),
                            "--views", str(torus_views), "--subdivide", "1", "--progress",
                            "quiet"], capsys)
    assert code == 0, stderr
    before, after = mesh_io.load_mesh(str(out / "mesh.glb")), mesh_io.load_mesh(
        str(tmp_path / "e.glb"))
    assert len(after.faces) == 4 * len(before.faces)
    assert after.uv is not None and after.albedo.shape == before.albedo.shape
    assert np.array_equal(after.albedo, before.albedo)


def test_enhance_rejects_missing_normals(tmp_path, capsys):
    plain = _noisy_sphere()  # written by hand: our own OBJ writer always adds normals
    (tmp_path / "plain.obj").write_text(
        "".join(f"v {x} {y} {z}\n" for x, y, z in plain.vertices)
        + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in plain.faces))
    code, _, stderr = _run(["enhance", str(tmp_path / "plain.obj"), "-o", str(tmp_path / "x.obj"),
                            "--vertex-normals"], capsys)
    assert code == 2 and "no vertex normals" in stderr
    code, _, stderr = _run(["enhance", str(tmp_path / "plain.obj"), "-o", str(tmp_path / "x.obj"),
                            "--normal-map"], capsys)
    assert code == 2 and "normal map" in stderr
    assert not (tmp_path / "x.obj").exists()


def test_empty_mesh_file_is_bad_input(tmp_path, capsys):
    (tmp_path / "empty.obj").write_text("v 0 0 0\nv 1 0 0\n")
    code, _, stderr = _run(["enhance", str(tmp_path / "empty.obj"), "-o", str(tmp_path / "x.ply"),
                            "--vertex-normals"], capsys)
    assert code == 2 and "empty.obj" in stderr and "Traceback" not in stderr


def test_render_preview_evaluate(tmp_path, torus, capsys):
    mesh_io.save_mesh(torus.copy(vertices=torus.vertices * 3 + 1.0), str(tmp_path / "t.ply"))
    code, _, stderr = _run(["render", str(tmp_path / "t.ply"), "-o", str(tmp_path / "v"),
                            "--resolution", "64", "--normalize", "--camera-normals"], capsys)
    assert code == 0, stderr
    views = views_io.load_view_set(str(tmp_path / "v"))
    assert views.n == 6 and views.w == 64 and views.has_normal.all()
    assert all(m.any() for m in views.mask)
    code, _, _ = _run(["preview", str(tmp_path / "t.ply"), "-o", str(tmp_path / "p.png"),
                       "--size", "64"], capsys)
    assert code == 0 and Image.open(tmp_path / "p.png").size[0] > 64
    mesh_io.save_mesh(torus, str(tmp_path / "gt.ply"))
    code, stdout, _ = _run(["evaluate", str(tmp_path / "gt.ply"), str(tmp_path / "gt.ply"),
                            "--samples", "5000", "--no-colour"], capsys)
    scores = json.loads(stdout)
    assert code == 0 and scores["fscore"] == 1.0 and scores["chamfer"] == 0.0


def test_doctor_reports_the_environment(capsys):
    code, stdout, _ = _run(["doctor", "--json"], capsys)
    report = json.loads(stdout)
    assert code == 0 and report["ok"] and report["network_ok"]
    assert report["network"]["torch"].startswith("2.13") and "torch" not in report["required"]
    assert report["origins"]["scipy"] == os.path.dirname(os.path.dirname(scipy.__file__))
    code, stdout, _ = _run(["doctor", "--json", "--weights", "/no/such/model.pt"], capsys)
    assert code == 1 and json.loads(stdout)["weights"]["exists"] is False


@pytest.mark.parametrize("argv", [["train"], ["model-info"], ["data", "procedural", "OUT", "--count", "1"]])
def test_config_and_model_are_one_flag(argv):
    parser = cli.build_parser()
    assert parser.parse_args(argv + ["--config", "tiny"]).model == "tiny"
    assert parser.parse_args(argv + ["--model", "tiny"]).model == "tiny"


def test_doctor_never_loads_bpy_mathutils_or_torch():
    probe = ("import json, sys\nfrom meshformer_core import cli\ncode = cli.main(['doctor'])\n"
             "print(json.dumps([code, sorted({'bpy', 'mathutils', 'torch'} & set(sys.modules))]))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    code, loaded = json.loads(done.stdout.splitlines()[-1])
    assert code == 0 and loaded == [], done.stderr[-2000:]
    assert "torch threads" in done.stdout and "bpy" in done.stdout  # still reported


def test_weights_that_are_not_a_checkpoint(tmp_path, torus_views, capsys):
    garbage = tmp_path / "model.pt"
    garbage.write_text("garbage")
    code, stdout, _ = _run(["doctor", "--weights", str(garbage)], capsys)
    assert code == 1 and "does NOT load" in stdout and "not a MeshFormer checkpoint" in stdout
    code, _, stderr = _run(["reconstruct", str(torus_views), "-o", str(tmp_path / "out"),
                            "--engine", "network", "--weights", str(garbage)], capsys)
    assert code == 2 and "not a MeshFormer checkpoint" in stderr and "Traceback" not in stderr
    code, _, stderr = _run(["reconstruct", str(torus_views), "-o", str(tmp_path / "out"),
                            "--engine", "network"], capsys)
    assert code == 2 and "--weights" in stderr and not (tmp_path / "out").exists()


def test_an_interpreter_without_the_core_packages_says_how_to_fix_it(tmp_path, torus_views):
    broken = tmp_path / "site" / "numpy"
    broken.mkdir(parents=True)
    (broken / "__init__.py").write_text("raise ImportError('No module named numpy (shadowed)')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "site"), ROOT]))
    result = subprocess.run([sys.executable, "-m", "meshformer_core", "reconstruct",
                             str(torus_views), "-o", str(tmp_path / "out"), "--progress", "jsonl"],
                            capture_output=True, text=True, env=env, timeout=120)
    assert result.returncode == 2
    error = json.loads(result.stdout.splitlines()[-1])
    assert "cannot run the core" in error["message"] and "requirements.txt" in error["hint"]
    assert "Traceback" not in result.stderr and not (tmp_path / "out").exists()
