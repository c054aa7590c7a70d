"""Stage 5: UV unwrapping with xatlas.

xatlas cuts the surface into charts, flattens each one and packs them into one square atlas.
Vertices on chart seams are duplicated (one copy per chart), so the result is a new vertex list
plus, for every new vertex, the index of the input vertex it came from.
"""

import numpy as np
import xatlas

from meshformer_core.geometry.mesh import face_normals
from meshformer_core.shared.errors import InputError

# The atlas is packed for this texture size; the UVs are normalised to [0, 1] so any other
# texture size works, only the padding (in texels) scales with it.
ATLAS_RESOLUTION = 1024
# Empty texels kept between charts at ATLAS_RESOLUTION: bilinear filtering and the seam
# dilation of the baker (bake.py) need room, and mipmaps a little more.
PADDING_TEXELS = 4
# Longest chart boundary, as a fraction of sqrt(surface area) (so independent of scale). Unbounded
# charts grow to a handful of huge ones whose flattening takes xatlas minutes on 100k faces
# (measured: 40k faces 15 s, 6 charts); this bound gives ~150 charts in 2 s (40k) / 5 s (97k)
# at about the same atlas utilisation (62 % against 68 %).
BOUNDARY_FRACTION = 0.6


def _options(surface_area: float):
    """xatlas chart and pack options for a mesh of `surface_area`, packing for a 1024 map."""
    chart = xatlas.ChartOptions()
    # No chart-growing iterations after the first growth: on the crumpled regions of an open
    # shell's fit the default single iteration took 16-19 s for 20k faces (thousands of tiny
    # charts), none takes 0.8 s there; on closed meshes 0.4-0.5 s instead of 0.7-1.8 s, with
    # about 15% more charts at the same atlas utilisation (docs/decisions.md, "Seventh session").
    chart.max_iterations = 0
    chart.max_boundary_length = BOUNDARY_FRACTION * float(np.sqrt(surface_area))
    pack = xatlas.PackOptions()
    pack.resolution = ATLAS_RESOLUTION
    pack.padding = PADDING_TEXELS
    # Charts start on texel boundaries with room for bilinear lookups at their edges.
    pack.bilinear = True
    pack.blockAlign = True
    return chart, pack


def unwrap(vertices: np.ndarray, faces: np.ndarray):
    """UV-unwrap a triangle mesh.

    vertices (n, 3) float, faces (m, 3) int ->
      vertices' (n', 3) float64 (input vertices, seam vertices duplicated),
      faces' (m, 3) int64 (same faces, same order, indexing vertices'),
      uv (n', 2) float64 in [0, 1], v up (OpenGL / Blender convention, texture row 0 at v = 1),
      source_index (n',) int64: vertices'[k] == vertices[source_index[k]].
    Deterministic: the same input gives the same atlas.
    """
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(faces) == 0:
        raise InputError("cannot unwrap a mesh without faces", "the mesh is empty")
    atlas = xatlas.Atlas()
    atlas.add_mesh(np.ascontiguousarray(vertices, dtype=np.float32),
                   np.ascontiguousarray(faces, dtype=np.uint32))
    area = 0.5 * np.linalg.norm(face_normals(vertices, faces, unit=False), axis=1).sum()
    atlas.generate(*_options(area))
    source_index, new_faces, uv = atlas[0]
    source_index = np.asarray(source_index, dtype=np.int64)
    # Positions come from the float64 input, not xatlas' float32 copy, so they stay exact.
    return (vertices[source_index], np.asarray(new_faces, dtype=np.int64),
            np.asarray(uv, dtype=np.float64), source_index)
