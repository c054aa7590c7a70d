"""output: write_outputs' all-or-nothing output folder."""

import json
import os

import numpy as np
import pytest

from meshformer_core.formats import output
from meshformer_core.shared.errors import InputError

from formats_util import textured_mesh


def test_write_outputs_writes_everything(tmp_path):
    out = tmp_path / "result"
    outputs = output.write_outputs(textured_mesh(), str(out), {"vertices": np.int64(3), "t": 1.5})
    assert set(outputs) == {"glb", "obj", "mtl", "albedo", "normal", "report"}
    assert sorted(os.listdir(out)) == ["albedo.png", "mesh.glb", "mesh.mtl", "mesh.obj",
                                       "normal.png", "report.json"]
    assert all(os.path.isabs(p) and os.path.isfile(p) for p in outputs.values())
    assert json.load(open(outputs["report"])) == {"vertices": 3, "t": 1.5}
    mtl = open(outputs["mtl"]).read()
    assert "map_Kd albedo.png" in mtl and "norm normal.png" in mtl
    assert os.listdir(tmp_path) == ["result"]  # no staging folder left beside it


def test_each_texture_is_encoded_once_and_the_glb_embeds_the_files_bytes(tmp_path, monkeypatch):
    from meshformer_core.formats import png

    encoded = []
    encode = png.png_bytes
    monkeypatch.setattr(png, "png_bytes", lambda image: encoded.append(image) or encode(image))
    outputs = output.write_outputs(textured_mesh(), str(tmp_path / "result"), {})
    assert len(encoded) == 2  # the albedo and the normal map, for the GLB and the OBJ alike
    glb = open(outputs["glb"], "rb").read()
    for key in ("albedo", "normal"):
        assert open(outputs[key], "rb").read() in glb


def test_existing_output_is_replaced_only_after_success(tmp_path, monkeypatch):
    out = tmp_path / "result"
    out.mkdir()
    (out / "old.txt").write_text("previous run")

    def broken(mesh, path, textures):
        open(path, "wb").write(b"half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(output, "write_glb", broken)
    with pytest.raises(RuntimeError):
        output.write_outputs(textured_mesh(), str(out), {})
    assert os.listdir(out) == ["old.txt"] and os.listdir(tmp_path) == ["result"]
    monkeypatch.undo()
    output.write_outputs(textured_mesh(), str(out), {})
    assert "old.txt" not in os.listdir(out) and "mesh.glb" in os.listdir(out)
    assert os.listdir(tmp_path) == ["result"]


def test_unwritable_output_folder_is_an_input_error(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a file, not a folder")
    with pytest.raises(InputError, match="cannot write"):
        output.write_outputs(textured_mesh(), str(blocker / "out"), {})
    with pytest.raises(InputError, match="not a folder"):
        output.write_outputs(textured_mesh(), str(blocker), {})
    assert sorted(os.listdir(tmp_path)) == ["file.txt"]
