"""The job's output folder: mesh.glb, mesh.obj + mesh.mtl, albedo.png, normal.png, report.json,
written all or nothing through the atomic writer."""

import json
import os

import numpy as np

from meshformer_core.formats import atomic
from meshformer_core.formats.gltf import write_glb
from meshformer_core.formats.obj import write_obj
from meshformer_core.formats.png import texture_pngs


def _json_default(value):
    """json.dump fallback for numpy scalars and arrays in reports."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def write_outputs(mesh, out_dir: str, report: dict) -> dict:
    """Write mesh.glb, mesh.obj, mesh.mtl, albedo.png, normal.png and report.json into
    `out_dir`, all or nothing (atomic.replaced_folder: a hidden folder beside it then
    replaces `out_dir`). Returns absolute paths {glb, obj, mtl, albedo, normal, report} (albedo
    and normal only when the mesh has UVs and that texture). An output folder that cannot be
    written raises InputError."""
    out_dir = os.path.abspath(out_dir)
    with atomic.replaced_folder(out_dir) as staging:
        textures = texture_pngs(mesh)  # both files carry the same PNGs: encoded once
        write_glb(mesh, os.path.join(staging, "mesh.glb"), textures)
        written = write_obj(mesh, os.path.join(staging, "mesh.obj"), "albedo.png", "normal.png",
                            textures)
        with open(os.path.join(staging, "report.json"), "w") as f:
            json.dump(report, f, indent=2, default=_json_default)
    names = {key: os.path.basename(path) for key, path in written.items()}
    names.update(glb="mesh.glb", report="report.json")
    return {key: os.path.join(out_dir, name) for key, name in names.items()}
