"""PLY: the binary writer, and the reader (trimesh's, and ours for binary files whose faces mix
polygon sizes, such as Blender's exports of quad meshes, which trimesh's binary reader refuses).

PLY is Z up (formats/__init__.py's table), as Blender's PLY importer and exporter default
(forward Y, up Z): world coordinates are stored as they are. Vertex colours are sRGB.
"""

import numpy as np

from meshformer_core.formats import GENERATOR
from meshformer_core.geometry.mesh import Mesh


def read_ply(path: str) -> dict:
    """The arrays of a PLY file: vertices (n, 3), faces (m, 3) or None when it has none,
    vertex_normals, uv (n, 2), vertex_colors (n, 3|4) uint8 and material (each None when absent).
    trimesh's PLY reader is called directly because a Trimesh holds either UVs or vertex
    colours, and PLY files often carry both; binary files whose faces mix polygon sizes, which
    it refuses, are read by `_body`."""
    from trimesh.exchange.ply import load_ply
    from trimesh.resolvers import FilePathResolver

    with open(path, "rb") as f:
        try:
            data = load_ply(f, resolver=FilePathResolver(path), fix_texture=False)
        except ValueError as exc:  # binary faces of mixed sizes ("unexpected length")
            f.seek(0)
            body = f.read()
            if not body.startswith(b"ply") or b"format binary_" not in body[:4096]:
                raise
            try:
                return _polygon_arrays(*_body(body))
            except (ValueError, KeyError, IndexError):
                raise exc from None
    visual = data.get("visual")
    textured = visual is not None and visual.kind == "texture"
    faces = data.get("faces")
    return {"vertices": data["vertices"],
            "faces": faces if faces is not None and len(faces) else None,
            "vertex_normals": data.get("vertex_normals"),
            "uv": visual.uv if textured else None,
            "vertex_colors": data.get("vertex_colors"),
            "material": visual.material if textured else None}


# PLY scalar type names -> numpy type codes (PLY 1.0 and the sized aliases).
_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4",
          "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}


def _header(data: bytes):
    """(byte order "<" or ">", [(element, count, [(property, type code) or (property,
    (count type, item type))])], offset of the body) of binary PLY contents."""
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    order, elements = "<", []
    for line in data[:end].decode("ascii", errors="replace").splitlines():
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            order = "<" if words[1] == "binary_little_endian" else ">"
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and words[1] == "list":
            elements[-1][2].append((words[4], (_TYPES[words[2]], _TYPES[words[3]])))
        elif words[0] == "property":
            elements[-1][2].append((words[2], _TYPES[words[1]]))
    return order, elements, end


def _body(data: bytes):
    """(vertex records (n,) structured array, list of faces (tuples of indices)) of binary PLY
    contents; elements other than vertex and face are skipped."""
    order, elements, pos = _header(data)
    vertices, faces = None, []
    for name, count, properties in elements:
        if all(isinstance(kind, str) for _, kind in properties):
            dtype = np.dtype([(p, order + kind) for p, kind in properties])
            records = np.frombuffer(data, dtype, count, pos)
            pos += count * dtype.itemsize
            if name == "vertex":
                vertices = records
            continue
        for _ in range(count):  # records with lists: one at a time
            for prop, kind in properties:
                if isinstance(kind, str):
                    pos += np.dtype(kind).itemsize
                    continue
                length = int(np.frombuffer(data, order + kind[0], 1, pos)[0])
                pos += np.dtype(kind[0]).itemsize
                items = np.frombuffer(data, order + kind[1], length, pos)
                pos += length * items.itemsize
                if name == "face" and prop in ("vertex_indices", "vertex_index"):
                    faces.append(tuple(int(i) for i in items))
    if vertices is None:
        raise ValueError("no vertex element")
    return vertices, faces


def _polygon_arrays(vertices: np.ndarray, polygons: list) -> dict:
    """read_ply's arrays from `_body`'s vertex records and polygons: positions, normals
    (nx ny nz), UVs (s t or u v), colours (red green blue), polygons fanned into triangles."""
    names = vertices.dtype.names

    def columns(*keys):
        return np.column_stack([vertices[k] for k in keys]) if set(keys) <= set(names) else None

    uv = columns("s", "t")
    triangles = [(p[0], p[i], p[i + 1]) for p in polygons for i in range(1, len(p) - 1)]
    return {"vertices": columns("x", "y", "z").astype(np.float64),
            "faces": np.array(triangles, dtype=np.int64).reshape(-1, 3) if triangles else None,
            "vertex_normals": columns("nx", "ny", "nz"),
            "uv": uv if uv is not None else columns("u", "v"),
            "vertex_colors": columns("red", "green", "blue"),
            "material": None}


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
    header = ["ply", "format binary_little_endian 1.0", f"comment {GENERATOR}",
              f"element vertex {len(vertex)}"]
    header += [f"property {kinds[kind]} {name}" for name, kind in fields]
    header += [f"element face {len(face)}", "property list uchar int vertex_indices",
               "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.tobytes() + face.tobytes()
