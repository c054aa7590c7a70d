"""OBJ + MTL: the writer, and the MTL's normal map, which trimesh's OBJ reader skips.

OBJ is Y up (formats/__init__.py's table), as Blender's OBJ importer and exporter default (forward
-Z, up Y): a world point (x, y, z) is written as (x, z, -y) and normals turn alike, so the core's
OBJ imports where its GLB does, and mesh_io.load_mesh reads Blender's OBJ exports in place.
Vertex colours (v x y z r g b) and textures are sRGB.
"""

import os
from typing import Optional

import numpy as np
from PIL import Image

from meshformer_core.formats import GENERATOR, ROUGHNESS
from meshformer_core.formats.png import texture_pngs
from meshformer_core.geometry.meshops import shading_normals
from meshformer_core.shared.axes import WORLD_TO_Y_UP

WORLD_TO_OBJ = np.array(WORLD_TO_Y_UP)  # file = WORLD_TO_OBJ @ world


def _obj_text(mesh, mtl_name: str) -> str:
    """OBJ text of `mesh`: v (Y up, with r g b when it has vertex colours), vt, vn, f v/vt/vn
    with the same index for all three since UVs and normals are per vertex."""
    has_uv = mesh.uv is not None
    positions = mesh.vertices @ WORLD_TO_OBJ.T
    vertex_block = positions if mesh.vertex_colors is None else \
        np.column_stack([positions, mesh.vertex_colors])
    vertex_format = "v" + " %.9g" * vertex_block.shape[1]
    lines = [f"# {GENERATOR}", f"mtllib {mtl_name}", "o meshformer"]
    lines += [vertex_format % tuple(row) for row in vertex_block]
    if has_uv:
        lines += ["vt %.9g %.9g" % tuple(row) for row in mesh.uv]
    lines += ["vn %.7g %.7g %.7g" % tuple(row) for row in shading_normals(mesh) @ WORLD_TO_OBJ.T]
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


def write_obj(mesh, path: str, albedo_name=None, normal_name=None, textures=None) -> dict:
    """Write `mesh` as OBJ at `path` with its MTL (same stem) and PNG textures beside it.

    The textures are named `albedo_name` / `normal_name` (default STEM_albedo.png,
    STEM_normal.png); a texture the mesh lacks (or that has no UVs to map it) is not written.
    Returns the absolute paths written: {obj, mtl, albedo?, normal?}. Writes in place: `path`
    lies in an atomic.staged folder (mesh_io.save_mesh, output.write_outputs). textures: the
    mesh's `png.texture_pngs` where already encoded.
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
    textures = texture_pngs(mesh) if textures is None else textures
    for key in ("albedo", "normal"):
        if names[key]:
            written[key] = os.path.join(folder, names[key])
            with open(written[key], "wb") as f:
                f.write(textures[key])
    return written


def mtl_normal_map(path: str) -> Optional[np.ndarray]:
    """(H, W, 3) uint8 tangent-space normal map that the MTL of the OBJ at `path` names (`norm`,
    `map_Bump` or `bump`, the first found), which trimesh does not read; None when there is
    none."""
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
                        with Image.open(image) as im:
                            return np.asarray(im.convert("RGB"), dtype=np.uint8)
    return None
