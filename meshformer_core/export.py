"""Stage 7: the output files (glTF binary, OBJ + MTL + PNG textures, report.json).

The world is Z up (Blender's); glTF is Y up. A world point (x, y, z) is written as glTF
(x, z, -y); Blender's glTF importer applies the inverse, (x, y, z)_gltf -> (x, -z, y), so an
imported mesh sits exactly where the object was. mesh_io.load_mesh uses the same inverse.
glTF texture coordinates have v down: v_gltf = 1 - v, and the images are stored unflipped
(row 0 = top = v 1 = v_gltf 0).

The normals written are bake.shading_normals(mesh), the very normals the normal map was baked
against, so Blender's MikkTSpace tangents (from these normals and the UVs) rebuild the frame.
"""

import io
import json
import os
import shutil
import struct
import tempfile

import numpy as np
from PIL import Image

from meshformer_core.errors import InputError

# glTF constants (glTF 2.0 specification, section 5).
_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINEAR, _LINEAR_MIPMAP_LINEAR = 9729, 9987
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942

ROUGHNESS = 0.8
GENERATOR = "MeshFormer for Blender"
# Y-up (glTF) coordinates of a Z-up world vector: (x, y, z) -> (x, z, -y).
WORLD_TO_GLTF = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def png_bytes(image: np.ndarray) -> bytes:
    """PNG file contents of an (H, W, 3) or (H, W, 4) uint8 image."""
    buffer = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear light (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


class _GlbBuffer:
    """The binary chunk of a GLB being assembled, with its bufferViews and accessors."""

    def __init__(self):
        self.chunks, self.length = [], 0
        self.views, self.accessors = [], []

    def view(self, data: bytes, target=None) -> int:
        """Append `data` (4-byte aligned, as accessors require) as a bufferView; its index."""
        pad = (-self.length) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.length += pad
        view = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.chunks.append(data)
        self.length += len(data)
        self.views.append(view)
        return len(self.views) - 1

    def accessor(self, array: np.ndarray, kind: str, target: int, bounds=False) -> int:
        """Append a float32 (VEC2/VEC3/VEC4) or uint32 (SCALAR) accessor; its index."""
        dtype, component = (np.uint32, _UINT32) if kind == "SCALAR" else (np.float32, _FLOAT)
        data = np.ascontiguousarray(array, dtype=dtype)
        accessor = {"bufferView": self.view(data.tobytes(), target), "componentType": component,
                    "count": int(len(data)), "type": kind}
        if bounds:  # POSITION must carry min and max
            accessor["min"] = data.min(axis=0).astype(float).tolist()
            accessor["max"] = data.max(axis=0).astype(float).tolist()
        self.accessors.append(accessor)
        return len(self.accessors) - 1

    def blob(self) -> bytes:
        """The binary chunk's contents, padded to 4 bytes with zeros."""
        data = b"".join(self.chunks)
        return data + b"\0" * ((-len(data)) % 4)


def _material(mesh, buffer: _GlbBuffer, gltf: dict) -> dict:
    """The PBR material of `mesh` (textures embedded as PNG bufferViews)."""
    pbr = {"metallicFactor": 0.0, "roughnessFactor": ROUGHNESS}
    material = {"name": "meshformer", "pbrMetallicRoughness": pbr, "doubleSided": False}

    def texture(image) -> dict:
        gltf["images"].append({"bufferView": buffer.view(png_bytes(image)),
                               "mimeType": "image/png"})
        gltf["textures"].append({"sampler": 0, "source": len(gltf["images"]) - 1})
        return {"index": len(gltf["textures"]) - 1}

    if mesh.uv is not None and mesh.albedo is not None:
        pbr["baseColorTexture"] = texture(mesh.albedo)
    if mesh.uv is not None and mesh.normal_map is not None:
        material["normalTexture"] = texture(mesh.normal_map)
    return material


def glb_bytes(mesh) -> bytes:
    """The GLB (glTF 2.0 binary) file contents of `mesh`: one node, one primitive with POSITION,
    NORMAL, TEXCOORD_0 (when the mesh has UVs) and COLOR_0 (vertex colours, linear, when it has
    them and no colour texture), uint32 indices and one PBR material."""
    from meshformer_core.bake import shading_normals

    buffer = _GlbBuffer()
    gltf = {"asset": {"version": "2.0", "generator": GENERATOR}, "scene": 0,
            "scenes": [{"nodes": [0]}], "nodes": [{"name": "meshformer", "mesh": 0}],
            "images": [], "textures": [],
            "samplers": [{"magFilter": _LINEAR, "minFilter": _LINEAR_MIPMAP_LINEAR}]}
    attributes = {
        "POSITION": buffer.accessor(mesh.vertices @ WORLD_TO_GLTF.T, "VEC3", _ARRAY_BUFFER, True),
        "NORMAL": buffer.accessor(shading_normals(mesh) @ WORLD_TO_GLTF.T, "VEC3", _ARRAY_BUFFER),
    }
    if mesh.uv is not None:
        uv = np.column_stack([mesh.uv[:, 0], 1.0 - mesh.uv[:, 1]])
        attributes["TEXCOORD_0"] = buffer.accessor(uv, "VEC2", _ARRAY_BUFFER)
    if mesh.vertex_colors is not None and (mesh.uv is None or mesh.albedo is None):
        attributes["COLOR_0"] = buffer.accessor(srgb_to_linear(mesh.vertex_colors), "VEC3",
                                                _ARRAY_BUFFER)
    indices = buffer.accessor(mesh.faces.reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER)
    gltf["materials"] = [_material(mesh, buffer, gltf)]
    gltf["meshes"] = [{"name": "meshformer", "primitives": [
        {"attributes": attributes, "indices": indices, "material": 0, "mode": 4}]}]
    for key in ("images", "textures"):
        if not gltf[key]:
            del gltf[key]
    if "textures" not in gltf:
        del gltf["samplers"]
    binary = buffer.blob()
    gltf["buffers"] = [{"byteLength": len(binary)}]
    gltf["bufferViews"], gltf["accessors"] = buffer.views, buffer.accessors
    text = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    text += b" " * ((-len(text)) % 4)  # the JSON chunk is padded with spaces
    total = 12 + 8 + len(text) + 8 + len(binary)
    return b"".join([struct.pack("<III", _GLB_MAGIC, 2, total),
                     struct.pack("<II", len(text), _CHUNK_JSON), text,
                     struct.pack("<II", len(binary), _CHUNK_BIN), binary])


def write_glb(mesh, path: str) -> str:
    """Write `mesh` as a GLB file at `path` (not atomic: see mesh_io.save_mesh); its absolute path."""
    with open(path, "wb") as f:
        f.write(glb_bytes(mesh))
    return os.path.abspath(path)


def _obj_text(mesh, mtl_name: str) -> str:
    """OBJ text of `mesh`: v (with r g b when it has vertex colours), vt, vn, f v/vt/vn with
    the same index for all three since UVs and normals are per vertex."""
    from meshformer_core.bake import shading_normals

    has_uv = mesh.uv is not None
    vertex_block = mesh.vertices if mesh.vertex_colors is None else \
        np.column_stack([mesh.vertices, mesh.vertex_colors])
    vertex_format = "v" + " %.9g" * vertex_block.shape[1]
    lines = [f"# {GENERATOR}", f"mtllib {mtl_name}", "o meshformer"]
    lines += [vertex_format % tuple(row) for row in vertex_block]
    if has_uv:
        lines += ["vt %.9g %.9g" % tuple(row) for row in mesh.uv]
    lines += ["vn %.7g %.7g %.7g" % tuple(row) for row in shading_normals(mesh)]
    lines.append("usemtl meshformer")
    one = mesh.faces + 1  # OBJ indices are 1-based
    corner = "%d/%d/%d" if has_uv else "%d//%d"
    per_corner = 3 if has_uv else 2
    face_format = "f " + " ".join([corner] * 3)
    lines += [face_format % tuple(np.repeat(row, per_corner)) for row in one]
    return "\n".join(lines) + "\n"


def _mtl_text(albedo_name, normal_name) -> str:
    """MTL text of the one material; `norm` (PBR extension) and `map_Bump` both name the
    tangent-space normal map because readers understand one or the other."""
    lines = [f"# {GENERATOR}", "newmtl meshformer", "Ka 0 0 0", "Kd 1 1 1", "Ks 0 0 0",
             "Ns 10", "d 1", "illum 1", "Pm 0", f"Pr {ROUGHNESS}"]
    if albedo_name:
        lines.append(f"map_Kd {albedo_name}")
    if normal_name:
        lines += [f"norm {normal_name}", f"map_Bump {normal_name}"]
    return "\n".join(lines) + "\n"


def write_obj(mesh, path: str, albedo_name=None, normal_name=None) -> dict:
    """Write `mesh` as OBJ at `path` with its MTL (same stem) and PNG textures beside it.

    The textures are named `albedo_name` / `normal_name` (default STEM_albedo.png,
    STEM_normal.png); a texture the mesh lacks (or that has no UVs to map it) is not written.
    Returns the absolute paths written: {obj, mtl, albedo?, normal?}. Not atomic (see
    mesh_io.save_mesh and write_outputs).
    """
    folder, stem = os.path.dirname(os.path.abspath(path)), os.path.splitext(os.path.basename(path))[0]
    textured = mesh.uv is not None
    names = {"albedo": (albedo_name or f"{stem}_albedo.png") if textured and mesh.albedo is not None
             else None,
             "normal": (normal_name or f"{stem}_normal.png")
             if textured and mesh.normal_map is not None else None}
    written = {"obj": os.path.join(folder, stem + ".obj"), "mtl": os.path.join(folder, stem + ".mtl")}
    with open(written["obj"], "w") as f:
        f.write(_obj_text(mesh, stem + ".mtl"))
    with open(written["mtl"], "w") as f:
        f.write(_mtl_text(names["albedo"], names["normal"]))
    for key, image in (("albedo", mesh.albedo), ("normal", mesh.normal_map)):
        if names[key]:
            written[key] = os.path.join(folder, names[key])
            with open(written[key], "wb") as f:
                f.write(png_bytes(image))
    return written


def _json_default(value):
    """json.dump fallback for numpy scalars and arrays in reports."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _staging_folder(out_dir: str) -> str:
    """A new empty folder beside `out_dir` (same file system, so moving it is a rename)."""
    parent = os.path.dirname(out_dir)
    try:
        os.makedirs(parent, exist_ok=True)
        return tempfile.mkdtemp(prefix=f".{os.path.basename(out_dir)}.partial-", dir=parent)
    except OSError as exc:
        raise InputError(f"cannot write the output folder {out_dir}: {exc.strerror}",
                         "choose a folder you can write to") from exc


def _move_into_place(staging: str, out_dir: str) -> None:
    """Rename `staging` to `out_dir`; an existing `out_dir` is replaced (and deleted) only once
    the new folder is in place."""
    if os.path.lexists(out_dir) and not os.path.isdir(out_dir):
        raise InputError(f"{out_dir} exists and is not a folder", "choose another output path")
    old = None
    if os.path.isdir(out_dir):
        old = tempfile.mkdtemp(prefix=f".{os.path.basename(out_dir)}.old-",
                               dir=os.path.dirname(out_dir))
        os.replace(out_dir, os.path.join(old, "out"))
    try:
        os.replace(staging, out_dir)
    except OSError:
        if old:  # put the previous output back
            os.replace(os.path.join(old, "out"), out_dir)
            os.rmdir(old)
        raise
    if old:
        shutil.rmtree(old, ignore_errors=True)


def write_outputs(mesh, out_dir: str, report: dict) -> dict:
    """Write mesh.glb, mesh.obj, mesh.mtl, albedo.png, normal.png and report.json into
    `out_dir`, all or nothing: they are written into a hidden folder beside it which then
    replaces `out_dir`. Returns absolute paths {glb, obj, mtl, albedo, normal, report} (albedo
    and normal only when the mesh has UVs and that texture). An output folder that cannot be
    written raises InputError."""
    out_dir = os.path.abspath(out_dir)
    staging = _staging_folder(out_dir)
    try:
        write_glb(mesh, os.path.join(staging, "mesh.glb"))
        written = write_obj(mesh, os.path.join(staging, "mesh.obj"), "albedo.png", "normal.png")
        with open(os.path.join(staging, "report.json"), "w") as f:
            json.dump(report, f, indent=2, default=_json_default)
        _move_into_place(staging, out_dir)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    names = {key: os.path.basename(path) for key, path in written.items()}
    names.update(glb="mesh.glb", report="report.json")
    return {key: os.path.join(out_dir, name) for key, name in names.items()}
