"""mesh_io: round trips through GLB / OBJ / PLY, the other formats, scenes, and bad files."""

import os

import numpy as np
import pytest
import trimesh

from meshformer_core.formats.gltf import WORLD_TO_GLTF
from meshformer_core.formats.mesh_io import load_mesh, save_mesh
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.sampling import sample_texture
from meshformer_core.shared.errors import InputError
from meshformer_core.texture.uv import unwrap


def _textured_mesh():
    """A squashed, offset icosphere with an atlas, random textures, normals and colours."""
    sphere = trimesh.creation.icosphere(2)
    vertices, faces, uv, _ = unwrap(sphere.vertices * [0.5, 0.3, 0.2] + [0.1, -0.2, 0.3],
                                    sphere.faces)
    rng = np.random.default_rng(1)
    normals = vertices / np.linalg.norm(vertices, axis=1, keepdims=True)
    return Mesh(vertices, faces, uv=uv,
                albedo=rng.integers(0, 256, (32, 48, 3), dtype=np.uint8),
                normal_map=rng.integers(0, 256, (16, 16, 3), dtype=np.uint8),
                vertex_normals=normals)


def _assert_same_textured(loaded, mesh):
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    np.testing.assert_allclose(loaded.uv, mesh.uv, atol=1e-6)
    np.testing.assert_array_equal(loaded.albedo, mesh.albedo)
    np.testing.assert_array_equal(loaded.normal_map, mesh.normal_map)
    np.testing.assert_allclose(loaded.vertex_normals, mesh.vertex_normals, atol=1e-5)


@pytest.mark.parametrize("ext", [".glb", ".obj"])
def test_textured_round_trip(tmp_path, ext):
    mesh = _textured_mesh()
    written = save_mesh(mesh, tmp_path / f"out{ext}")
    assert os.path.isfile(written["mesh"])
    _assert_same_textured(load_mesh(written["mesh"]), mesh)
    # Atomic write: nothing but the outputs is left in the folder.
    assert sorted(os.listdir(tmp_path)) == sorted(os.path.basename(p) for p in written.values())


def test_obj_writes_material_and_textures_beside_it(tmp_path):
    written = save_mesh(_textured_mesh(), tmp_path / "thing.obj")
    assert {os.path.basename(p) for p in written.values()} == \
        {"thing.obj", "thing.mtl", "thing_albedo.png", "thing_normal.png"}
    mtl = open(written["mtl"]).read()
    assert "map_Kd thing_albedo.png" in mtl and "map_Bump thing_normal.png" in mtl


def test_ply_round_trip_keeps_normals_colours_and_uv(tmp_path):
    mesh = _textured_mesh()
    colours = np.random.default_rng(2).integers(0, 256, (len(mesh.vertices), 3)) / 255.0
    mesh = mesh.copy(vertex_colors=colours.astype(np.float32), albedo=None, normal_map=None)
    path = save_mesh(mesh, tmp_path / "m.ply")["mesh"]
    loaded = load_mesh(path)
    np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-12)  # doubles
    np.testing.assert_array_equal(loaded.faces, mesh.faces)
    np.testing.assert_allclose(loaded.vertex_normals, mesh.vertex_normals, atol=1e-6)
    np.testing.assert_allclose(loaded.vertex_colors, mesh.vertex_colors, atol=1e-6)
    np.testing.assert_allclose(loaded.uv, mesh.uv, atol=1e-6)
    # trimesh drops per-vertex UVs of PLY into a texture visual only with an image; the
    # geometry and its attributes are what PLY is used for here.


def test_gltf_scene_is_merged_with_transforms_and_turned_z_up(tmp_path):
    """Two instances of a box in a Y-up glTF scene land where their transforms put them, in
    the Z-up world."""
    box = trimesh.creation.box((1.0, 2.0, 3.0))
    moves = [trimesh.transformations.translation_matrix([1.0, 2.0, 3.0]),
             trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])]
    scene = trimesh.Scene()
    for k, move in enumerate(moves):
        scene.add_geometry(box, node_name=f"box{k}", geom_name=f"box{k}", transform=move)
    path = tmp_path / "scene.glb"
    scene.export(path)
    loaded = load_mesh(path)
    expected = np.concatenate([trimesh.transform_points(box.vertices, m) for m in moves])
    assert len(loaded.faces) == 2 * len(box.faces)
    np.testing.assert_allclose(np.sort(loaded.vertices, axis=0),
                               np.sort(expected @ WORLD_TO_GLTF, axis=0), atol=1e-6)


def test_parts_with_different_textures_share_one_atlas(tmp_path):
    """An OBJ with two materials: after merging, each part's UVs still read its own colour."""
    red, blue = np.zeros((4, 4, 3), np.uint8), np.zeros((8, 8, 3), np.uint8)
    red[..., 0], blue[..., 2] = 255, 255
    quad = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]
    parts = []
    for k, image in enumerate((red, blue)):
        visual = trimesh.visual.TextureVisuals(
            uv=[[0.1, 0.1], [0.9, 0.1], [0.9, 0.9], [0.1, 0.9]],
            material=trimesh.visual.material.SimpleMaterial(
                image=trimesh.visual.material.Image.fromarray(image)))
        parts.append(trimesh.Trimesh(np.array(quad) + [0, 0, k], [[0, 1, 2], [0, 2, 3]],
                                     visual=visual, process=False))
    path = tmp_path / "two.obj"
    trimesh.Scene(parts).export(path)
    loaded = load_mesh(path)
    colour = sample_texture(loaded.albedo, loaded.uv)
    z = -loaded.vertices[:, 1]  # OBJ is Y up: the file's z is the world's -y
    np.testing.assert_allclose(colour[z < 0.5], [[1, 0, 0]] * int((z < 0.5).sum()), atol=0.02)
    np.testing.assert_allclose(colour[z > 0.5], [[0, 0, 1]] * int((z > 0.5).sum()), atol=0.02)


@pytest.mark.parametrize("ext", [".stl", ".off"])
def test_stl_and_off_load(tmp_path, ext):
    box = trimesh.creation.box()
    path = tmp_path / f"box{ext}"
    box.export(path)
    loaded = load_mesh(path)
    assert len(loaded.faces) == 12
    np.testing.assert_allclose(np.abs(loaded.vertices), 0.5, atol=1e-6)


def test_missing_unreadable_and_empty_files_are_input_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_mesh(tmp_path / "nope.obj")
    garbage = tmp_path / "garbage.glb"
    garbage.write_bytes(b"this is not a glb file")
    with pytest.raises(InputError, match="garbage.glb"):
        load_mesh(garbage)
    points = tmp_path / "points.off"
    points.write_text("OFF\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n")
    with pytest.raises(InputError, match="no triangles"):
        load_mesh(points)
    with pytest.raises(InputError, match="unsupported"):
        save_mesh(_textured_mesh(), tmp_path / "x.fbx")


def test_obj_is_written_and_read_y_up(tmp_path):
    """OBJ stores a world point (x, y, z) as (x, z, -y), as Blender's OBJ exporter does by
    default; load_mesh undoes it (tests/addon/test_axes.py checks against Blender itself)."""
    mesh = Mesh([[0.1, 0.2, 0.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], [[0, 1, 2]])
    save_mesh(mesh, tmp_path / "tri.obj")
    rows = [line.split()[1:] for line in (tmp_path / "tri.obj").read_text().splitlines()
            if line.startswith("v ")]
    np.testing.assert_allclose(np.array(rows, float)[0], [0.1, 0.3, -0.2])
    np.testing.assert_allclose(load_mesh(tmp_path / "tri.obj").vertices, mesh.vertices)


def test_binary_ply_with_quads_and_triangles(tmp_path):
    """Blender exports quad meshes as binary PLY with polygons of mixed sizes, which trimesh's
    binary reader refuses; they are read and fanned into triangles."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1]], "<f4")
    header = ("ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n"
              "property float y\nproperty float z\nelement face 2\n"
              "property list uchar uint vertex_indices\nend_header\n").encode("ascii")
    faces = bytes([4]) + np.array([0, 1, 2, 3], "<u4").tobytes() + \
        bytes([3]) + np.array([0, 1, 4], "<u4").tobytes()
    (tmp_path / "mixed.ply").write_bytes(header + vertices.tobytes() + faces)
    loaded = load_mesh(tmp_path / "mixed.ply")
    np.testing.assert_allclose(loaded.vertices, vertices)
    np.testing.assert_array_equal(loaded.faces, [[0, 1, 2], [0, 2, 3], [0, 1, 4]])
    (tmp_path / "mixed.ply").write_bytes(header + vertices.tobytes() + faces[:7])  # truncated
    with pytest.raises(InputError, match="mixed.ply"):
        load_mesh(tmp_path / "mixed.ply")
