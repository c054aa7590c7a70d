"""Textures: colour and tangent-space normal maps baked from the views (or from a normal
field), MikkTSpace tangents, and decoding a mesh's own normal map back to world normals.

Baking works texel by texel: the mesh is rasterised in UV space (texel (row i, col j) is the
point uv = ((j + 0.5) / S, 1 - (i + 0.5) / S), row 0 at v = 1), which gives every covered texel
its face, barycentrics, 3D point and interpolated normal. Each point is projected into every
view; it counts where it lies inside the mask, faces the camera and is not hidden (its depth
agrees with the view's z-buffer of this mesh, geometry/raster.py). Views are blended with weight
cos(view angle)^COS_POWER times a ramp on the distance to the mask edge (silhouette pixels mix
object and background). Texels no view saw take a colour diffused over the mesh from the seen
vertices; texels outside every chart take the nearest chart texel's value, so bilinear filtering
and mipmaps never pull in black.

Tangent frames follow MikkTSpace (Morten Mikkelsen's mikktspace.c, which Blender uses): per face
the UV-gradient direction dP/du, projected into each vertex's tangent plane and summed weighted
by the corner angle; the bitangent is sign * cross(normal, tangent). The frame is built on
`shading_normals(mesh)` (geometry/meshops.py), which formats/gltf.py and obj.py write as the file's normals, so
that Blender rebuilds it.
"""

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.linalg import spsolve

from meshformer_core.geometry.cameras import (NEAR, Camera, directions_to_camera,
                                              pixels_to_metres, project)
from meshformer_core.geometry.meshops import graph_laplacian, shading_normals, weld
from meshformer_core.geometry.raster import rasterize
from meshformer_core.geometry.sampling import agreement, sample_bilinear, sample_texture, unit
from meshformer_core.shared.options import RESOLUTION

COS_POWER = 4  # sharper than cos: the most frontal view dominates, blur between views is small
MIN_COS = 0.05  # grazing views see nothing usable
EDGE_PIXELS = 4.0  # at RESOLUTION px views: weight ramps from EDGE_FLOOR to 1 over this many pixels
EDGE_FLOOR = 0.02  # a texel seen only near silhouettes still takes that colour
PRIOR_WEIGHT = 1e-3  # weight of the diffused colour / the smooth normal against the views
UNSEEN_GREY = 0.5  # colour of a mesh that no view sees at all
DETAIL_PIXELS = 2.0  # at RESOLUTION px views: the views' normal detail is finer than this blur
MAP_AGREEMENT_DEG = 6.0  # views' smooth normals spread this far (circular deviation): half


def _perpendicular(n: np.ndarray) -> np.ndarray:
    """(k, 3) unit vectors perpendicular to unit n (k, 3): the fallback tangent where UVs give
    none."""
    axis = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return unit(np.cross(n, axis))


def _face_tangents(vertices, faces, uv):
    """Per-face unit dP/du (m, 3) and orientation (m,) +1 / -1 (+1 where the UV triangle is
    counter-clockwise), as mikktspace.c's InitTriInfo; weight (m,) 0 for UV-degenerate faces."""
    tri, st = vertices[faces], uv[faces]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d1, d2 = st[:, 1] - st[:, 0], st[:, 2] - st[:, 0]
    area = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    orient = np.where(area > 0, 1.0, -1.0)
    # (area * dP/du); multiplying by the orientation makes it point along +u.
    face_t = unit((d2[:, 1:2] * e1 - d1[:, 1:2] * e2) * orient[:, None])
    return face_t, orient, (np.abs(area) > 1e-20).astype(np.float64)


def tangents(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
             normals: np.ndarray) -> np.ndarray:
    """MikkTSpace per-vertex tangents.

    vertices (n, 3), faces (m, 3), uv (n, 2) v up, normals (n, 3) unit (the shading normals) ->
    (n, 4): unit tangent xyz (orthogonal to the normal, along +u) and w = bitangent sign (+1 / -1),
    bitangent = w * cross(normal, tangent), pointing along +v. Vertices are assumed split at UV
    seams (one tangent per vertex), as unwrap() produces.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    normals = unit(np.asarray(normals, dtype=np.float64))
    face_t, orient, valid = _face_tangents(vertices, faces, np.asarray(uv, dtype=np.float64))
    tri = vertices[faces]
    total_t = np.zeros((len(vertices), 3))
    total_o = np.zeros(len(vertices))
    for k in range(3):
        n = normals[faces[:, k]]
        # mikktspace weighs each face by its corner angle measured in the vertex's tangent plane.
        edges = [tri[:, (k + j) % 3] - tri[:, k] for j in (1, 2)]
        a, b = (unit(e - np.sum(e * n, axis=1, keepdims=True) * n) for e in edges)
        angle = np.arccos(np.clip(np.sum(a * b, axis=1), -1.0, 1.0)) * valid
        t = unit(face_t - np.sum(face_t * n, axis=1, keepdims=True) * n)
        np.add.at(total_t, faces[:, k], angle[:, None] * t)
        np.add.at(total_o, faces[:, k], angle * orient)
    total_t -= np.sum(total_t * normals, axis=1, keepdims=True) * normals
    length = np.linalg.norm(total_t, axis=1)
    tangent = np.where((length > 1e-12)[:, None], total_t / np.maximum(length, 1e-20)[:, None],
                       _perpendicular(normals))
    return np.column_stack([tangent, np.where(total_o >= 0, 1.0, -1.0)])


@dataclass
class Texels:
    """The covered texels of a size x size map: rows, cols (k,) int64, face (k,) int64,
    bary (k, 3) float64, points (k, 3) world, normals (k, 3) unit interpolated shading normals."""

    size: int
    rows: np.ndarray
    cols: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    def interpolate(self, faces: np.ndarray, attr: np.ndarray) -> np.ndarray:
        """Per-vertex attr (n, c) at the texels -> (k, c)."""
        return _interpolate(faces, self.face, self.bary, attr)


def _interpolate(faces, face, bary, attr) -> np.ndarray:
    """Per-vertex attr (n, c) at points given by face (k,) and barycentrics (k, 3) -> (k, c)."""
    return np.einsum("kj,kjc->kc", bary, np.asarray(attr, dtype=np.float64)[faces[face]])


def texels(mesh, size: int, normals=None) -> Texels:
    """Rasterise `mesh` in UV space at size x size: every texel whose centre lies in a UV
    triangle. normals (n, 3) default shading_normals(mesh).

    Done with render.rasterize: a camera at the origin looking down -Z with a 90 degree field of
    view (focal length size / 2) sees the point (2u - 1, 2v - 1, -1) at image coordinates
    (u size, (1 - v) size), i.e. exactly at texel (u, v); at constant depth its perspective-correct
    barycentrics are the affine ones.
    """
    uv = np.asarray(mesh.uv, dtype=np.float64)
    plane = np.column_stack([2.0 * uv - 1.0, -np.ones(len(uv))])
    raster = rasterize(plane, mesh.faces, Camera(np.eye(4), size, size, fov_x=np.pi / 2.0))
    rows, cols = np.nonzero(raster.face_id >= 0)
    face = raster.face_id[rows, cols]
    b = raster.bary[rows, cols].astype(np.float64)
    normals = shading_normals(mesh) if normals is None else normals
    return Texels(size, rows, cols, face, b, _interpolate(mesh.faces, face, b, mesh.vertices),
                  unit(_interpolate(mesh.faces, face, b, normals)))


def fill_outside(values: np.ndarray, rows, cols, size: int) -> np.ndarray:
    """Image (size, size, c) with `values` (k, c) at the covered texels and every other texel
    taking its nearest covered texel's value (seam padding that never runs out)."""
    image = np.zeros((size, size, values.shape[1]), dtype=values.dtype)
    empty = np.ones((size, size), dtype=bool)
    image[rows, cols] = values
    empty[rows, cols] = False
    if empty.all():
        return image
    nearest = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
    return image[nearest[0], nearest[1]]


@dataclass
class _View:
    """What visibility needs of one view: the mesh's z-buffer (h, w) and the distance (h, w)
    in pixels from each mask pixel to the background."""

    depth: np.ndarray
    edge_distance: np.ndarray


@dataclass
class _Seen:
    """Where one view sees a set of points: index (s,) int64 of the points it sees, their
    weight (s,) > 0 and image coordinates xy (s, 2)."""

    index: np.ndarray
    weight: np.ndarray
    xy: np.ndarray


def _prepare_views(mesh, views):
    """One _View per frame of the ViewSet `views` (rasterises the mesh once per view)."""
    return [_View(rasterize(mesh.vertices, mesh.faces, views.camera(i)).depth,
                  ndimage.distance_transform_edt(views.mask[i]))
            for i in range(views.n)]


def _sighting(points, normals, views, i, cache: _View) -> _Seen:
    """Where view i sees points (k, 3) with unit normals (k, 3), and with what weight."""
    camera = views.camera(i)
    xy, depth = project(points, camera)
    col, row = np.floor(xy[:, 0]).astype(np.int64), np.floor(xy[:, 1]).astype(np.int64)
    inside = (depth > NEAR) & (col >= 0) & (col < views.w) & (row >= 0) & (row < views.h)
    col, row = np.where(inside, col, 0), np.where(inside, row, 0)
    to_camera = directions_to_camera(points, camera)
    cos = np.sum(normals * to_camera, axis=1)
    # Depth tolerance: one pixel footprint, more on slanted surfaces whose depth changes fast
    # across the pixel the z-buffer was sampled at.
    footprint = pixels_to_metres(1.0, depth, camera)
    slope = np.sqrt(np.maximum(1.0 - cos ** 2, 0.0)) / np.maximum(cos, MIN_COS)
    tolerance = footprint * (1.0 + 2.0 * slope)
    seen = np.flatnonzero(inside & views.mask[i][row, col] & (cos > MIN_COS) &
                          (depth <= cache.depth[row, col] + tolerance))
    # EDGE_PIXELS are pixels of a RESOLUTION-pixel view: the ramp scales with the view size.
    ramp = np.clip((cache.edge_distance[row[seen], col[seen]] - 0.5) /
                   (EDGE_PIXELS * views.h / RESOLUTION), 0, 1)
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep
    weight = cos[seen] ** COS_POWER * (EDGE_FLOOR + (1.0 - EDGE_FLOOR) * ramp)
    return _Seen(seen, weight, xy[seen])


def _sightings(points, normals, views, caches) -> list:
    """One _Seen per view of points (k, 3) with unit normals (k, 3); caches from
    _prepare_views."""
    return [_sighting(points, normals, views, i, cache) for i, cache in enumerate(caches)]


def gather(sightings, views, count: int, image_of):
    """Weighted sum over views of per-view images at `count` points, seen as `sightings` says
    (one _Seen per view).

    image_of(i) -> (h, w, c) image of view i, or None to skip that view. Samples are bilinear
    over mask pixels only (background never bleeds into the object's edge). Returns total
    (count, c) (sum of weight * sample; None when every view was skipped) and weight (count,)
    (sum of weights; 0 = seen by no view).
    """
    total, weight = None, np.zeros(count)
    for i, seen in enumerate(sightings):
        image = image_of(i)
        if image is None:
            continue
        mask = views.mask[i].astype(np.float64)[..., None]
        sample = sample_bilinear(np.concatenate([image * mask, mask], axis=2), seen.xy)
        if total is None:
            total = np.zeros((count, image.shape[2]))
        total[seen.index] += seen.weight[:, None] * sample[:, :-1] / \
            np.maximum(sample[:, -1:], 1e-6)
        weight[seen.index] += seen.weight
    return total, weight


@dataclass
class ViewedTexels:
    """The covered texels of a mesh's size x size maps and where each view of a ViewSet sees
    them: what its colour map and normal map are both baked from (`view_texels`, once).

    normals (n, 3): the mesh's shading normals; surface: the Texels; caches: one _View per
    frame; sightings: one _Seen per frame, of the texels."""

    size: int
    normals: np.ndarray
    surface: Texels
    caches: list
    sightings: list


def view_texels(mesh, views, size: int) -> ViewedTexels:
    """The ViewedTexels of `mesh` (with UVs) at size x size, seen by the ViewSet `views`."""
    _require_uv(mesh, "baking")
    normals = shading_normals(mesh)
    caches = _prepare_views(mesh, views)
    surface = texels(mesh, size, normals)
    return ViewedTexels(size, normals, surface, caches,
                        _sightings(surface.points, surface.normals, views, caches))


def _viewed(viewed, mesh, views, size: int) -> ViewedTexels:
    """`viewed` where given (it must be of `size`), else view_texels(mesh, views, size)."""
    if viewed is None:
        return view_texels(mesh, views, size)
    if viewed.size != size:
        raise ValueError(f"texels viewed at {viewed.size} px baked at {size} px")
    return viewed


def _diffuse(vertices, faces, values, known) -> np.ndarray:
    """Harmonic extension of per-vertex values (n, c) from the `known` (n,) bool vertices to all
    others over the welded mesh graph (crossing UV seams): each unknown vertex becomes the mean of
    its neighbours. A small pull towards the known mean keeps parts that touch no known vertex
    solvable (they take that mean)."""
    welded = weld(vertices)
    count = welded.max() + 1
    sums = np.zeros((count, values.shape[1]))
    np.add.at(sums, welded[known], values[known])
    hits = np.bincount(welded[known], minlength=count)
    is_known = hits > 0
    fixed = sums[is_known] / hits[is_known, None]
    mean = fixed.mean(axis=0)
    laplacian = graph_laplacian(welded[faces], count)
    free = np.flatnonzero(~is_known)
    result = np.zeros((count, values.shape[1]))
    result[is_known] = fixed
    if len(free):
        eps = 1e-6
        system = laplacian[free][:, free] + eps * sparse.eye(len(free))
        rhs = -(laplacian[free][:, np.flatnonzero(is_known)] @ fixed) + eps * mean
        result[free] = np.asarray(spsolve(system.tocsc(), rhs)).reshape(len(free), -1)
    return result[welded]


def _vertex_colours(mesh, views, caches, normals) -> np.ndarray:
    """(n, 3) sRGB colour per vertex from the views, diffused over the mesh where unseen."""
    total, weight = gather(_sightings(mesh.vertices, normals, views, caches), views,
                           len(mesh.vertices), lambda i: views.rgb[i])
    # Only vertices seen squarely enough seed the diffusion; the barely seen ones inherit.
    seen = weight > PRIOR_WEIGHT
    if not seen.any():
        return np.full((len(mesh.vertices), 3), UNSEEN_GREY)
    colours = np.zeros((len(mesh.vertices), 3))
    colours[seen] = total[seen] / weight[seen, None]
    return _diffuse(mesh.vertices, mesh.faces, colours, seen)


def _require_uv(mesh, what: str):
    if mesh.uv is None:
        raise ValueError(f"{what} needs a mesh with UVs (uv.unwrap)")


def bake_albedo(mesh, views, size: int = 1024, viewed: ViewedTexels = None) -> np.ndarray:
    """Colour map (size, size, 3) uint8 sRGB of `mesh` (with UVs) from the ViewSet `views`;
    viewed: their `view_texels(mesh, views, size)` where already made (the normal map shares
    it). Blending happens on the sRGB values as stored: the views agree closely where they
    overlap, so the encoding barely matters and the texture reproduces the views' pixels."""
    _require_uv(mesh, "bake_albedo")
    viewed = _viewed(viewed, mesh, views, size)
    surface = viewed.surface
    total, weight = gather(viewed.sightings, views, len(surface.points), lambda i: views.rgb[i])
    prior = surface.interpolate(mesh.faces,
                                _vertex_colours(mesh, views, viewed.caches, viewed.normals))
    colour = (total + PRIOR_WEIGHT * prior) / (weight + PRIOR_WEIGHT)[:, None]
    encoded = np.round(np.clip(colour, 0.0, 1.0) * 255.0).astype(np.uint8)
    return fill_outside(encoded, surface.rows, surface.cols, viewed.size)


def _texel_frames(mesh, surface: Texels, normals):
    """Orthonormal tangent frames at the texels: T, B, N (k, 3) each, B = sign * N x T."""
    frame = tangents(mesh.vertices, mesh.faces, mesh.uv, normals)
    n = surface.normals
    t = surface.interpolate(mesh.faces, frame[:, :3])
    t = t - np.sum(t * n, axis=1, keepdims=True) * n
    t = np.where((np.linalg.norm(t, axis=1) > 1e-12)[:, None], unit(t), _perpendicular(n))
    sign = np.where(surface.interpolate(mesh.faces, frame[:, 3:]) >= 0, 1.0, -1.0)
    return t, sign * np.cross(n, t), n


def _smoothed_normals(views, i: int) -> np.ndarray:
    """(h, w, 3) view i's normals blurred over its mask (Gaussian of DETAIL_PIXELS at
    RESOLUTION-pixel views), not renormalised."""
    sigma = DETAIL_PIXELS * views.h / RESOLUTION
    mask = views.mask[i].astype(np.float64)
    blurred = ndimage.gaussian_filter(views.normal[i] * mask[..., None], (sigma, sigma, 0))
    return blurred / np.maximum(ndimage.gaussian_filter(mask, sigma), 1e-6)[..., None]


def _only_adding(viewed: ViewedTexels, views, geometry: np.ndarray) -> np.ndarray:
    """(k, 3) unit target normals at the texels that only add to the geometry's own normals
    geometry (k, 3) unit (the mesh's interpolated normal, or the full surface's when the mesh
    was decimated).

    The views' normals n split into their smooth part s (blurred over DETAIL_PIXELS) and their
    detail n - s. The detail is always added to the geometry's normal g; the smooth part
    replaces g by a trust t: target = g + (n - s) + t (s - g). Where two or more views see a
    texel, t is their smooth parts' `agreement` (each view counted once, MAP_AGREEMENT_DEG):
    views that agree show real shape the geometry lacks, a generator's smooth normal error
    differs from view to view. Where one view sees it, nothing can tell, and t is 1. On clean
    views the target is the views' normal; where a generator's views disagree, the geometry's
    normal with the views' detail on it.
    """
    has, count = views.has_normal, len(geometry)
    total, weight = gather(viewed.sightings, views, count,
                           lambda i: views.normal[i] if has[i] else None)
    g = geometry
    if total is None:
        return g
    smooth, directions, seen_by = np.zeros_like(g), np.zeros_like(g), np.zeros(count)
    for k in np.flatnonzero(has):
        part, seen = gather(viewed.sightings, views, count,
                            lambda i: _smoothed_normals(views, i) if i == k else None)
        smooth += part
        directions += unit(part)
        seen_by += seen > 0
    seen = weight[:, None] > 0
    mean = np.where(seen, total / np.maximum(weight, 1e-12)[:, None], g)
    smooth = np.where(seen, smooth / np.maximum(weight, 1e-12)[:, None], g)
    trust = np.where(seen_by > 1, agreement(directions, seen_by, MAP_AGREEMENT_DEG), 1.0)
    return unit(g + (mean - smooth) + trust[:, None] * (smooth - g))


def bake_normal_map(mesh, views=None, size: int = 1024, normal_fn=None,
                    viewed: ViewedTexels = None) -> np.ndarray:
    """Tangent-space normal map (size, size, 3) uint8 (n * 0.5 + 0.5) of `mesh` (with UVs).

    The target world normals come from the normal maps of the ViewSet `views`, so that the map
    only adds to the geometry's own normal (`_only_adding`); texels no view saw
    get `normal_fn(points (k, 3)) -> (k, 3)` when given (e.g. the full-resolution surface of a
    decimated mesh), else the interpolated mesh normal, i.e. flat (0.5, 0.5, 1). Without views
    `normal_fn` (e.g. the network's normal MLP) is the target everywhere; a callable passed as
    `views` is taken as normal_fn; viewed: `view_texels(mesh, views, size)` where already made
    (the colour map shares it). Encoded against the MikkTSpace frame of shading_normals(mesh),
    as Blender decodes it.
    """
    _require_uv(mesh, "bake_normal_map")
    if callable(views):
        views, normal_fn = None, views
    if views is None and normal_fn is None:
        raise ValueError("bake_normal_map needs views or normal_fn")
    if views is not None:
        viewed = _viewed(viewed, mesh, views, size)
        normals, surface = viewed.normals, viewed.surface
    else:
        normals = shading_normals(mesh)
        surface = texels(mesh, size, normals)
    prior = surface.normals if normal_fn is None else \
        unit(np.asarray(normal_fn(surface.points), dtype=np.float64))
    target = prior if views is None else _only_adding(viewed, views, prior)
    t, b, n = _texel_frames(mesh, surface, normals)
    local = np.stack([np.sum(target * axis, axis=1) for axis in (t, b, n)], axis=1)
    encoded = np.round(np.clip(local * 0.5 + 0.5, 0.0, 1.0) * 255.0).astype(np.uint8)
    return fill_outside(encoded, surface.rows, surface.cols, size)


def decode_normal_map(mesh) -> np.ndarray:
    """(n, 3) unit world normals per vertex read from the mesh's own normal map at its UVs
    (bilinear), decoded in the MikkTSpace frame of shading_normals(mesh)."""
    _require_uv(mesh, "decode_normal_map")
    if mesh.normal_map is None:
        raise ValueError("decode_normal_map needs a mesh with a normal map")
    normals = shading_normals(mesh)
    frame = tangents(mesh.vertices, mesh.faces, mesh.uv, normals)
    local = sample_texture(mesh.normal_map, mesh.uv)[:, :3].astype(np.float64) * 2.0 - 1.0
    bitangent = frame[:, 3:] * np.cross(normals, frame[:, :3])
    return unit(local[:, :1] * frame[:, :3] + local[:, 1:2] * bitangent + local[:, 2:] * normals)
