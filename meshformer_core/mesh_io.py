"""Reading and writing mesh files (OBJ, PLY, GLB/GLTF, STL, OFF).

Reading goes through trimesh (process=False: vertices keep their order and are never merged) and
ends in one `Mesh` in the world frame (Z up): every geometry of a scene is moved by its scene
transform and all are merged into one mesh; glTF files (Y up) are turned to Z up by
(x, y, z)_gltf -> (x, -z, y)_world, the inverse of export.WORLD_TO_GLTF. When merged parts carry
different textures, the textures are packed side by side into one atlas and the UVs remapped.

Writing picks the format from the extension (.glb, .obj with its .mtl and textures, .ply) and is
atomic: files are written under temporary names in the target folder and renamed into place.
"""

import math
import os
import shutil
import tempfile
from dataclasses import dataclass
from typing import Optional

import numpy as np
from PIL import Image

from meshformer_core.errors import InputError
from meshformer_core.export import WORLD_TO_GLTF, write_glb, write_obj
from meshformer_core.mesh import Mesh

LOADABLE = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
SAVEABLE = (".glb", ".obj", ".ply")
FLAT_NORMAL = (128, 128, 255)  # tangent-space (0, 0, 1): "no detail"
MAX_ATLAS_CELL = 2048  # texels: a cell of the merged texture atlas is at most this wide


@dataclass
class _Part:
    """One geometry of a file, already in the world frame, before merging."""

    vertices: np.ndarray  # (n, 3) float64
    faces: np.ndarray  # (m, 3) int64
    uv: Optional[np.ndarray]  # (n, 2) float64, v up
    albedo: Optional[np.ndarray]  # (H, W, 3) uint8 sRGB
    normal_map: Optional[np.ndarray]  # (H, W, 3) uint8
    normals: Optional[np.ndarray]  # (n, 3) float64, stored in the file
    colors: Optional[np.ndarray]  # (n, 3) float32 sRGB [0, 1]
    base_color: np.ndarray  # (3,) float32 sRGB [0, 1], the material's flat colour


def _rgb8(image) -> Optional[np.ndarray]:
    """A PIL image (or None) -> (H, W, 3) uint8 RGB (or None)."""
    return None if image is None else np.asarray(image.convert("RGB"), dtype=np.uint8)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB-encoded values (IEC 61966-2-1)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def _material_maps(material):
    """(albedo, normal_map, base colour (3,) sRGB [0, 1]) of a trimesh material."""
    if material is None:
        return None, None, np.ones(3, dtype=np.float32)
    if hasattr(material, "baseColorTexture"):  # PBRMaterial (glTF)
        factor = material.baseColorFactor
        # glTF's baseColorFactor is linear; our colours are sRGB.
        base = np.ones(3) if factor is None else linear_to_srgb(np.asarray(factor[:3]) / 255.0)
        return _rgb8(material.baseColorTexture), _rgb8(material.normalTexture), \
            base.astype(np.float32)
    diffuse = getattr(material, "diffuse", None)  # SimpleMaterial (OBJ): Kd, sRGB in practice
    base = np.ones(3) if diffuse is None else np.asarray(diffuse[:3]) / 255.0
    return _rgb8(getattr(material, "image", None)), None, base.astype(np.float32)


def _placed_part(vertices, faces, normals, uv, colors, material, transform, y_up) -> _Part:
    """A _Part from a geometry's arrays (file frame), moved by `transform` (4, 4) and, for glTF,
    turned from Y up to Z up. normals, uv, colors (uint8 RGB(A)) and material may be None."""
    rotation, offset = transform[:3, :3], transform[:3, 3]
    if y_up:
        rotation, offset = WORLD_TO_GLTF.T @ rotation, WORLD_TO_GLTF.T @ offset
    vertices = np.asarray(vertices, dtype=np.float64) @ rotation.T + offset
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if normals is not None and len(normals) == len(vertices):
        # Normals transform by the inverse transpose (scene transforms may scale).
        normals = np.asarray(normals, dtype=np.float64) @ np.linalg.inv(rotation)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-20)
    else:
        normals = None
    if np.linalg.det(rotation) < 0:  # a mirroring transform turns the winding inside out
        faces = faces[:, ::-1]
    if uv is not None:
        uv = np.asarray(uv, dtype=np.float64) if len(uv) == len(vertices) else None
    if colors is not None:
        colors = np.asarray(colors, dtype=np.float32)[:, :3] / 255.0
        if y_up:  # glTF COLOR_0 is linear
            colors = linear_to_srgb(colors).astype(np.float32)
    albedo, normal_map, base = _material_maps(material)
    return _Part(vertices, faces, uv, albedo, normal_map, normals, colors, base)


def _part(geometry, transform: np.ndarray, y_up: bool) -> _Part:
    """The _Part of a trimesh.Trimesh placed in the scene by `transform` (4, 4)."""
    visual = geometry.visual
    textured = visual.kind == "texture"
    # Normals present in the file sit in trimesh's cache right after loading; reading
    # `geometry.vertex_normals` instead would invent them for files without any.
    return _placed_part(geometry.vertices, geometry.faces,
                        geometry._cache.cache.get("vertex_normals"),
                        visual.uv if textured else None,
                        visual.vertex_colors if visual.kind == "vertex" else None,
                        visual.material if textured else None, transform, y_up)


def _ply_parts(path: str):
    """The one _Part of a PLY file. trimesh's PLY reader is called directly because a Trimesh
    holds either UVs or vertex colours, and PLY files often carry both."""
    from trimesh.exchange.ply import load_ply
    from trimesh.resolvers import FilePathResolver

    with open(path, "rb") as f:
        data = load_ply(f, resolver=FilePathResolver(path), fix_texture=False)
    faces = data.get("faces")
    if faces is None or len(faces) == 0:
        return []
    visual = data.get("visual")
    textured = visual is not None and visual.kind == "texture"
    return [_placed_part(data["vertices"], faces, data.get("vertex_normals"),
                         visual.uv if textured else None, data.get("vertex_colors"),
                         visual.material if textured else None, np.eye(4), False)]


def _mtl_normal_map(path: str) -> Optional[np.ndarray]:
    """The tangent-space normal map an OBJ's MTL names (`norm`, `map_Bump` or `bump`, the first
    found), which trimesh does not read; None when there is none."""
    folder = os.path.dirname(os.path.abspath(path))
    with open(path, "r", errors="replace") as f:
        libraries = [line.split(None, 1)[1].strip() for line in f if line.startswith("mtllib ")]
    for library in libraries:
        mtl = os.path.join(folder, library)
        if not os.path.isfile(mtl):
            continue
        with open(mtl, "r", errors="replace") as f:
            for line in f:
                words = line.split()
                if words and words[0].lower() in ("norm", "map_bump", "bump"):
                    # The file name is the last word; options such as "-bm 1" come before it.
                    image = os.path.join(os.path.dirname(mtl), words[-1])
                    if os.path.isfile(image):
                        return _rgb8(Image.open(image))
    return None


def _atlas(images, uvs):
    """Pack k textures (each (H, W, 3) uint8) into one square-ish grid atlas and remap each
    part's UVs (n_i, 2) into its cell. Cells share the size of the largest texture (capped at
    MAX_ATLAS_CELL); UVs are clamped to [0, 1] since a tiling texture cannot tile in a cell."""
    cell = min(MAX_ATLAS_CELL, max(max(im.shape[:2]) for im in images))
    columns = math.ceil(math.sqrt(len(images)))
    rows = math.ceil(len(images) / columns)
    atlas = np.zeros((rows * cell, columns * cell, 3), dtype=np.uint8)
    remapped = []
    for k, (image, uv) in enumerate(zip(images, uvs)):
        row, col = divmod(k, columns)
        resized = np.asarray(Image.fromarray(image).resize((cell, cell), Image.BILINEAR))
        atlas[row * cell:(row + 1) * cell, col * cell:(col + 1) * cell] = resized
        # v is up and texture row 0 is v = 1, so cell row r spans v in [1-(r+1)/rows, 1-r/rows].
        u = (col + np.clip(uv[:, 0], 0.0, 1.0)) / columns
        v = (rows - 1 - row + np.clip(uv[:, 1], 0.0, 1.0)) / rows
        remapped.append(np.column_stack([u, v]))
    return atlas, remapped


def _merged_textures(parts):
    """(uv (n, 2), albedo, normal_map) of the merged parts; all None when no part has UVs and a
    texture. With several parts each texture kind present anywhere becomes one atlas, a part
    lacking it filling its cell with a flat tile (its base colour, or the flat normal)."""
    textured = [p.uv is not None and (p.albedo is not None or p.normal_map is not None)
                for p in parts]
    if not any(textured):
        return None, None, None
    if len(parts) == 1:
        return parts[0].uv, parts[0].albedo, parts[0].normal_map
    # Parts without a texture of their own sample the centre of their flat tile.
    uvs = [p.uv if ok else np.full((len(p.vertices), 2), 0.5) for p, ok in zip(parts, textured)]
    maps = []
    for kind in ("albedo", "normal_map"):
        if all(getattr(p, kind) is None for p in parts):
            maps.append(None)
            continue
        tiles = [getattr(p, kind) if ok and getattr(p, kind) is not None else
                 np.tile((np.round(p.base_color * 255).astype(np.uint8) if kind == "albedo"
                          else np.array(FLAT_NORMAL, dtype=np.uint8)), (4, 4, 1))
                 for p, ok in zip(parts, textured)]
        atlas, remapped = _atlas(tiles, uvs)
        maps.append(atlas)
    return np.concatenate(remapped), maps[0], maps[1]


def _merge(parts) -> Mesh:
    """One Mesh of all parts; per-vertex attributes survive only when every part has them
    (vertex colours: when any has them, the others taking their material colour)."""
    offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    vertices = np.concatenate([p.vertices for p in parts])
    faces = np.concatenate([p.faces + o for p, o in zip(parts, offsets)])
    normals = np.concatenate([p.normals for p in parts]) \
        if all(p.normals is not None for p in parts) else None
    colors = None
    if any(p.colors is not None for p in parts):
        colors = np.concatenate([p.colors if p.colors is not None
                                 else np.tile(p.base_color, (len(p.vertices), 1)) for p in parts])
    uv, albedo, normal_map = _merged_textures(parts)
    return Mesh(vertices, faces, uv=uv, albedo=albedo, normal_map=normal_map,
                vertex_normals=normals, vertex_colors=colors)


def _scene_parts(path: str, y_up: bool):
    """The _Parts of every mesh instance of the file's scene."""
    import trimesh

    scene = trimesh.load(path, force="scene", process=False)
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces):
            parts.append(_part(geometry, np.asarray(transform, dtype=np.float64), y_up))
    return parts


def load_mesh(path) -> Mesh:
    """Read a mesh file (OBJ, PLY, GLB/GLTF, STL, OFF) into one world-frame (Z up) Mesh with its
    UVs, base-colour and normal textures, vertex normals and vertex colours where the file has
    them. A missing, unreadable or face-less file raises InputError."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise InputError(f"mesh file not found: {path}", "check the path")
    if ext not in LOADABLE:
        raise InputError(f"unsupported mesh format {ext or '(none)'}: {path}",
                         "use " + ", ".join(LOADABLE))
    try:
        parts = _ply_parts(path) if ext == ".ply" else \
            _scene_parts(path, y_up=ext in (".glb", ".gltf"))
    except Exception as exc:  # trimesh raises many kinds on broken files
        raise InputError(f"cannot read mesh file {path}: {exc}",
                         f"is it a valid {ext[1:].upper()} file?") from exc
    if not parts:
        raise InputError(f"{path} contains no triangles", "export the mesh with its faces")
    if ext == ".obj" and len(parts) == 1 and parts[0].uv is not None:
        # With one material the MTL's normal map belongs to this one part.
        parts[0].normal_map = _mtl_normal_map(path)
    return _merge(parts)


def ply_bytes(mesh: Mesh) -> bytes:
    """Binary little-endian PLY of `mesh`: x y z as double (exact round trip), nx ny nz when it
    has stored normals, s t when it has UVs, red green blue when it has vertex colours."""
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    columns = [mesh.vertices]
    if mesh.vertex_normals is not None:
        fields += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
        columns.append(mesh.vertex_normals)
    if mesh.uv is not None:
        fields += [("s", "<f4"), ("t", "<f4")]
        columns.append(mesh.uv)
    if mesh.vertex_colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        columns.append(np.round(np.clip(mesh.vertex_colors, 0, 1) * 255))
    vertex = np.empty(len(mesh.vertices), dtype=fields)
    flat = np.concatenate(columns, axis=1)
    for k, (name, _) in enumerate(fields):
        vertex[name] = flat[:, k]
    face = np.empty(len(mesh.faces), dtype=[("n", "u1"), ("v", "<i4", (3,))])
    face["n"], face["v"] = 3, mesh.faces
    kinds = {"<f8": "double", "<f4": "float", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment MeshFormer for Blender",
              f"element vertex {len(vertex)}"]
    header += [f"property {kinds[kind]} {name}" for name, kind in fields]
    header += [f"element face {len(face)}", "property list uchar int vertex_indices",
               "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.tobytes() + face.tobytes()


def save_mesh(mesh: Mesh, path) -> dict:
    """Write `mesh` by the extension of `path`: .glb (textures embedded), .obj (+ STEM.mtl,
    STEM_albedo.png, STEM_normal.png beside it) or .ply (no textures). Atomic: everything is
    written into a temporary folder beside `path`, then each file is renamed into place.
    Returns the absolute paths written (key "mesh" is `path`)."""
    path = os.path.abspath(os.fspath(path))
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAVEABLE:
        raise InputError(f"unsupported output format {ext or '(none)'}: {path}",
                         "use " + ", ".join(SAVEABLE))
    folder = os.path.dirname(path)
    try:
        os.makedirs(folder, exist_ok=True)
        staging = tempfile.mkdtemp(prefix=".meshformer-", dir=folder)
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror}",
                         "choose a folder you can write to") from exc
    try:
        staged = os.path.join(staging, os.path.basename(path))
        if ext == ".glb":
            written = {"mesh": write_glb(mesh, staged)}
        elif ext == ".obj":
            written = write_obj(mesh, staged)
            written["mesh"] = written.pop("obj")
        else:
            with open(staged, "wb") as f:
                f.write(ply_bytes(mesh))
            written = {"mesh": staged}
        for key, file in written.items():
            written[key] = os.path.join(folder, os.path.basename(file))
            os.replace(file, written[key])
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return written
