"""The GLB (glTF 2.0 binary) writer.

glTF is Y up (formats/__init__.py's table): a world point (x, y, z) is written as (x, z, -y);
Blender's glTF importer applies the inverse, so an imported mesh sits exactly where the object
was, and mesh_io.load_mesh uses the same inverse. glTF texture coordinates have v down:
v_gltf = 1 - v, and the images are stored unflipped (row 0 = top = v 1 = v_gltf 0). COLOR_0 and
baseColorFactor are linear, the core's colours sRGB.

The normals written are geometry.meshops.shading_normals(mesh), the very normals the normal map was baked
against, so Blender's MikkTSpace tangents (from these normals and the UVs) rebuild the frame.
"""

import json
import os
import struct

import numpy as np

from meshformer_core.formats import GENERATOR, ROUGHNESS
from meshformer_core.formats.png import texture_pngs
from meshformer_core.geometry.meshops import shading_normals
from meshformer_core.shared.axes import WORLD_TO_Y_UP

# glTF constants (glTF 2.0 specification, section 5).
_FLOAT, _UINT32 = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_LINEAR, _LINEAR_MIPMAP_LINEAR = 9729, 9987
_GLB_MAGIC, _CHUNK_JSON, _CHUNK_BIN = 0x46546C67, 0x4E4F534A, 0x004E4942

# Y-up (glTF) coordinates of a Z-up world vector: (x, y, z) -> (x, z, -y).
WORLD_TO_GLTF = np.array(WORLD_TO_Y_UP)


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear light (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB-encoded values (IEC 61966-2-1)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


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


def _material(buffer: _GlbBuffer, gltf: dict, textures: dict) -> dict:
    """The PBR material of a mesh, its textures (`texture_pngs`) embedded as bufferViews."""
    pbr = {"metallicFactor": 0.0, "roughnessFactor": ROUGHNESS}
    material = {"name": "meshformer", "pbrMetallicRoughness": pbr, "doubleSided": False}

    def texture(png: bytes) -> dict:
        gltf["images"].append({"bufferView": buffer.view(png),
                               "mimeType": "image/png"})
        gltf["textures"].append({"sampler": 0, "source": len(gltf["images"]) - 1})
        return {"index": len(gltf["textures"]) - 1}

    if "albedo" in textures:
        pbr["baseColorTexture"] = texture(textures["albedo"])
    if "normal" in textures:
        material["normalTexture"] = texture(textures["normal"])
    return material


def glb_bytes(mesh, textures=None) -> bytes:
    """The GLB (glTF 2.0 binary) file contents of `mesh`: one node, one primitive with POSITION,
    NORMAL, TEXCOORD_0 (when the mesh has UVs) and COLOR_0 (vertex colours, linear, when it has
    them and no colour texture), uint32 indices and one PBR material. textures: the mesh's
    `texture_pngs` where already encoded."""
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
    textures = texture_pngs(mesh) if textures is None else textures
    gltf["materials"] = [_material(buffer, gltf, textures)]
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


def write_glb(mesh, path: str, textures=None) -> str:
    """Write `mesh` as a GLB file at `path`, a path inside an atomic.staged folder (this writes
    in place); its absolute path. textures: the mesh's `texture_pngs` where already encoded."""
    with open(path, "wb") as f:
        f.write(glb_bytes(mesh, textures))
    return os.path.abspath(path)
