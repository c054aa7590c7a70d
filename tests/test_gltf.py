"""gltf: our GLB writer (checked by Blender's own glTF importer where bpy is present)."""

import json
import struct

import numpy as np
import pytest

from meshformer_core.formats import gltf
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.texture.bake import shading_normals

from formats_util import textured_mesh


def _glb_json(data: bytes) -> dict:
    magic, version, length = struct.unpack_from("<III", data, 0)
    assert (magic, version, length) == (0x46546C67, 2, len(data))
    json_length, kind = struct.unpack_from("<II", data, 12)
    assert kind == 0x4E4F534A and json_length % 4 == 0
    bin_length, bin_kind = struct.unpack_from("<II", data, 20 + json_length)
    assert bin_kind == 0x004E4942 and 28 + json_length + bin_length == len(data)
    return json.loads(data[20:20 + json_length])


def test_glb_layout_and_material():
    mesh = textured_mesh()
    gltf_json = _glb_json(gltf.glb_bytes(mesh))
    primitive = gltf_json["meshes"][0]["primitives"][0]
    assert set(primitive["attributes"]) == {"POSITION", "NORMAL", "TEXCOORD_0"}
    position = gltf_json["accessors"][primitive["attributes"]["POSITION"]]
    # Y up: the world's z range becomes glTF's y range.
    assert position["min"][1] == pytest.approx(mesh.vertices[:, 2].min(), abs=1e-6)
    assert position["count"] == len(mesh.vertices)
    assert all(view["byteOffset"] % 4 == 0 for view in gltf_json["bufferViews"])
    material = gltf_json["materials"][0]
    assert material["pbrMetallicRoughness"]["metallicFactor"] == 0.0
    assert material["pbrMetallicRoughness"]["roughnessFactor"] == pytest.approx(0.8)
    assert material["doubleSided"] is False and "normalTexture" in material
    assert [image["mimeType"] for image in gltf_json["images"]] == ["image/png", "image/png"]


def test_blender_imports_our_glb_in_place_with_its_material(tmp_path):
    bpy = pytest.importorskip("bpy")
    mesh = textured_mesh()
    path = gltf.write_glb(mesh, str(tmp_path / "mesh.glb"))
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
    gltf_json = _glb_json(gltf.glb_bytes(mesh))
    primitive = gltf_json["meshes"][0]["primitives"][0]
    assert "COLOR_0" in primitive["attributes"] and "TEXCOORD_0" not in primitive["attributes"]
    assert "images" not in gltf_json and "normalTexture" not in gltf_json["materials"][0]
