"""Reading and writing mesh files by extension (OBJ, PLY, GLB/GLTF, STL, OFF).

Reading goes through trimesh (process=False: vertices keep their order and are never merged) and
ends in one `Mesh` in the world frame (Z up): every geometry of a scene is moved by its scene
transform and all are merged into one mesh; Y-up files (glTF, OBJ: formats/__init__.py's table)
are turned to Z up by (x, y, z)_file -> (x, -z, y)_world, the inverse of what the writers do.
When merged parts carry different textures, the textures are packed side by side into one atlas
and the UVs remapped.

Writing picks the format from the extension (.glb, .obj with its .mtl and textures, .ply) and is
atomic as a unit (atomic.staged): the OBJ, its MTL and its textures replace the previous files
together or not at all.
"""

import math
import os
from dataclasses import dataclass
from typing import Optional

import numpy as np
from PIL import Image

from meshformer_core.formats import atomic
from meshformer_core.formats.gltf import linear_to_srgb, write_glb
from meshformer_core.formats.obj import mtl_normal_map, write_obj
from meshformer_core.formats.ply import ply_bytes, read_ply
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared.axes import WORLD_TO_Y_UP, is_y_up
from meshformer_core.shared.errors import InputError

LOADABLE = (".obj", ".ply", ".glb", ".gltf", ".stl", ".off")
SAVEABLE = (".glb", ".obj", ".ply")
FLAT_NORMAL = (128, 128, 255)  # tangent-space (0, 0, 1): "no detail"
MAX_ATLAS_CELL = 2048  # texels: a cell of the merged texture atlas is at most this wide
_Y_UP_TO_WORLD = np.array(WORLD_TO_Y_UP).T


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


def _placed_part(vertices, faces, normals, uv, colors, material, transform, y_up,
                 linear_colors) -> _Part:
    """A _Part from a geometry's arrays (file frame), moved by `transform` (4, 4) and, for Y-up
    files, turned to Z up. normals, uv, colors (uint8 RGB(A); linear in the file when
    `linear_colors`) and material may be None."""
    rotation, offset = transform[:3, :3], transform[:3, 3]
    if y_up:
        rotation, offset = _Y_UP_TO_WORLD @ rotation, _Y_UP_TO_WORLD @ offset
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
        if linear_colors:  # glTF COLOR_0 is linear
            colors = linear_to_srgb(colors).astype(np.float32)
    albedo, normal_map, base = _material_maps(material)
    return _Part(vertices, faces, uv, albedo, normal_map, normals, colors, base)


def _part(geometry, transform: np.ndarray, y_up: bool, linear_colors: bool) -> _Part:
    """The _Part of a trimesh.Trimesh placed in the scene by `transform` (4, 4)."""
    visual = geometry.visual
    textured = visual.kind == "texture"
    # Normals present in the file sit in trimesh's cache right after loading; reading
    # `geometry.vertex_normals` instead would invent them for files without any.
    return _placed_part(geometry.vertices, geometry.faces,
                        geometry._cache.cache.get("vertex_normals"),
                        visual.uv if textured else None,
                        visual.vertex_colors if visual.kind == "vertex" else None,
                        visual.material if textured else None, transform, y_up,
                        linear_colors)


def _ply_parts(path: str):
    """The one _Part of a PLY file (Z up, sRGB colours), or none when it has no faces."""
    data = read_ply(path)
    if data["faces"] is None:
        return []
    return [_placed_part(data["vertices"], data["faces"], data["vertex_normals"], data["uv"],
                         data["vertex_colors"], data["material"], np.eye(4), False, False)]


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


def _scene_parts(path: str, y_up: bool, linear_colors: bool):
    """The _Parts of every mesh instance of the file's scene."""
    import trimesh

    scene = trimesh.load(path, force="scene", process=False)
    parts = []
    for node in scene.graph.nodes_geometry:
        transform, name = scene.graph[node]
        geometry = scene.geometry[name]
        if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces):
            parts.append(_part(geometry, np.asarray(transform, dtype=np.float64), y_up,
                               linear_colors))
    return parts


def load_mesh(path) -> Mesh:
    """Read a mesh file (OBJ, PLY, GLB/GLTF, STL, OFF; each in its axis convention,
    formats/__init__.py) into one world-frame (Z up) Mesh with its UVs, base-colour and normal
    textures, vertex normals and vertex colours where the file has them. A missing, unreadable
    or face-less file raises InputError."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if not os.path.isfile(path):
        raise InputError(f"mesh file not found: {path}", "check the path")
    if ext not in LOADABLE:
        raise InputError(f"unsupported mesh format {ext or '(none)'}: {path}",
                         "use " + ", ".join(LOADABLE))
    try:
        gltf = ext in (".glb", ".gltf")
        parts = _ply_parts(path) if ext == ".ply" else \
            _scene_parts(path, y_up=is_y_up(ext), linear_colors=gltf)
    except Exception as exc:  # trimesh raises many kinds on broken files
        raise InputError(f"cannot read mesh file {path}: {exc}",
                         f"is it a valid {ext[1:].upper()} file?") from exc
    if not parts:
        raise InputError(f"{path} contains no triangles", "export the mesh with its faces")
    if ext == ".obj" and len(parts) == 1 and parts[0].uv is not None:
        # With one material the MTL's normal map belongs to this one part.
        parts[0].normal_map = mtl_normal_map(path)
    return _merge(parts)


def save_mesh(mesh: Mesh, path) -> dict:
    """Write `mesh` by the extension of `path`: .glb (textures embedded), .obj (+ STEM.mtl,
    STEM_albedo.png, STEM_normal.png beside it) or .ply (no textures). Atomic as a unit: all
    files are written into a staging folder beside `path`, then replace the previous ones
    together (atomic.staged). Returns the absolute paths written (key "mesh" is `path`)."""
    path = os.path.abspath(os.fspath(path))
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAVEABLE:
        raise InputError(f"unsupported output format {ext or '(none)'}: {path}",
                         "use " + ", ".join(SAVEABLE))
    folder = os.path.dirname(path)
    with atomic.staged(folder, path) as staging:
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
    return {key: os.path.join(folder, os.path.basename(file)) for key, file in written.items()}
