"""export: our GLB writer (checked by Blender's own glTF importer), OBJ, and write_outputs'
all-or-nothing output folder."""

import json
import os
import struct

import numpy as np
import pytest
import trimesh

from meshformer_core import export
from meshformer_core.bake import shading_normals
from meshformer_core.errors import InputError
from meshformer_core.mesh import Mesh
from meshformer_core.uv import unwrap


def _mesh():
    """An off-centre, squashed, UV-mapped icosphere with small textures (Z up world)."""
    sphere = trimesh.creation.icosphere(2)
    vertices, faces, uv, _ = unwrap(sphere.vertices * [1.0, 0.7, 0.5] + [0.3, -0.2, 0.4],
                                    sphere.faces)
    rng = np.random.default_rng(0)
    return Mesh(vertices, faces, uv=uv,
                albedo=rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
                normal_map=np.full((8, 8, 3), (128, 128, 255), dtype=np.uint8))


def _glb_json(data: bytes) -> dict:
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_length, kind = struct.unpack_from("<II", data, 12)
    assert kind == 0x4E4F534A and json_length % 4 == 0
    bin_length, bin_kind = struct.unpack_from("<II", data, 20 + json_length)
    assert bin_kind == 0x004E4942 and 28 + json_length + bin_length == len(data)
    return json.loads(data[20:20 + json_length])


def test_glb_layout_and_material():
    mesh = _mesh()
    gltf = _glb_json(export.glb_bytes(mesh))
    primitive = gltf["meshes"][0]["primitives"][0]
    assert set(primitive["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0"}
    position = gltf["accessors"][primitive["attributes"]["POSITION"]]
    # Y up: the world's z range becomes glTF's y range.
    assert position["min"][1] == pytest.approx(mesh.vertices[:, 2].min(), abs=1e-6)
    assert position["count"] == len(mesh.vertices)
    assert all(view["byteOffset"] % 4 == 0 for view in gltf["bufferViews"])
    material = gltf["materials"][0]
    assert material["pbrMetallicRoughness"]["metallicFactor"] == 0.0
    assert material["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(0.8)
    assert material["doubleSided"] is False and "normalTexture" in material
    assert [image["mimeType"] for image in gltf["images"]] == ["image/png", "image/png"]


def test_blender_imports_our_glb_in_place_with_its_material(tmp_path):
    bpy = pytest.importorskip("bpy")
    mesh = _mesh()
    path = export.write_glb(mesh, str(tmp_path / "mesh.glb"))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=path)
    obj = next(o for o in bpy.context.scene.objects if o.type == "MESH")
    data = obj.data
    world = np.array(obj.matrix_world)
    local = np.zeros(len(data.vertices) * 3)
    data.vertices.foreach_get("co", local)
    local = local.reshape(-1, 3)
    placed = local @ world[:3, :3].T + world[:3, 3]
    np.testing.assert_allclose(placed, mesh.vertices, atol=1e-6)
    # The loop normals are the ones we baked against (they rebuild the tangent frame).
    loops = len(data.loops)
    normals, vertex = np.zeros(loops * 3), np.zeros(loops, dtype=np.int32)
    data.loops.foreach_get("normal", normals)
    data.loops.foreach_get("vertex_index", vertex)
    agree = np.sum(normals.reshape(-1, 3) * shading_normals(mesh)[vertex], axis=1)
    assert agree.min() > np.cos(np.radians(0.5))
    # UVs come back with v up (Blender's convention, ours).
    uv = np.zeros(loops * 2)
    data.uv_layers[0].data.foreach_get("uv", uv)
    np.testing.assert_allclose(uv.reshape(-1, 2), mesh.uv[vertex], atol=1e-6)
    nodes = obj.active_material.node_tree.nodes
    bsdf = next(n for n in nodes if n.type == "BSDF_PRINCIPLED")
    base = bsdf.inputs["Base Color"].links[0].from_node
    assert base.type == "TEX_IMAGE"
    normal_map = bsdf.inputs["Normal"].links[0].from_node
    assert normal_map.type == "NORMAL_MAP" and normal_map.space == "TANGENT"
    assert normal_map.inputs["Color"].links[0].from_node.type == "TEX_IMAGE"
    assert bsdf.inputs["Metallic"].default_value == pytest.approx(0.0)
    assert bsdf.inputs["Roughness"].default_value == pytest.approx(0.8)


def test_vertex_colours_go_to_color_0_when_untextured():
    mesh = Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]],
                vertex_colors=np.array([[1, 0, 0], [0, 1, 0], [0.5, 0.5, 0.5]], np.float32))
    gltf = _glb_json(export.glb_bytes(mesh))
    primitive = gltf["meshes"][0]["primitives"][0]
    assert "COLOR_0" in primitive["attributes"] and "TEXCOORD_0" not in primitive["attributes"]
    assert "images" not in gltf and "normalTexture" not in gltf["materials"][0]


def test_write_outputs_writes_everything(tmp_path):
    out = tmp_path / "result"
    outputs = export.write_outputs(_mesh(), str(out), {"vertices": np.int64(3), "t": 1.5})
    assert set(outputs) == {"glb", "obj", "mtl", "albedo", "normal", "report"}
    assert sorted(os.listdir(out)) == ["albedo.png", "mesh.glb", "mesh.mtl", "mesh.obj",
                                       "normal.png", "report.json"]
    assert all(os.path.isabs(p) and os.path.isfile(p) for p in outputs.values())
    assert json.load(open(outputs["report"])) == {"vertices": 3, "t": 1.5}
    mtl = open(outputs["mtl"]).read()
    assert "map_Kd albedo.png" in mtl and "norm normal.png" in mtl
    assert os.listdir(tmp_path) == ["result"]  # no staging folder left beside it


def test_existing_output_is_replaced_only_after_success(tmp_path, monkeypatch):
    out = tmp_path / "result"
    out.mkdir()
    (out / "old.txt").write_text("previous run")

    def broken(mesh, path):
        open(path, "wb").write(b"half")
        raise RuntimeError("disk full")

    monkeypatch.setattr(export, "write_glb", broken)
    with pytest.raises(RuntimeError):
        export.write_outputs(_mesh(), str(out), {})
    assert os.listdir(out) == ["old.txt"] and os.listdir(tmp_path) == ["result"]
    monkeypatch.undo()
    export.write_outputs(_mesh(), str(out), {})
    assert "old.txt" not in os.listdir(out) and "mesh.glb" in os.listdir(out)
    assert os.listdir(tmp_path) == ["result"]


def test_unwritable_output_folder_is_an_input_error(tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a file, not a folder")
    with pytest.raises(InputError, match="cannot write"):
        export.write_outputs(_mesh(), str(blocker / "out"), {})
    with pytest.raises(InputError, match="not a folder"):
        export.write_outputs(_mesh(), str(blocker), {})
    assert sorted(os.listdir(tmp_path)) == ["file.txt"]
