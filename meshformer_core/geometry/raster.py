"""A z-buffer rasteriser in numpy (no Blender): per-pixel face, barycentrics and depth.

Conventions are those of `cameras`: camera-to-world (4, 4) matrices, camera looking down -Z,
pixel (i, j) sampled at its centre (j + 0.5, i + 0.5), depth = -Z camera.

The rasteriser is exact at pixel centres: every row of every triangle's screen bounding box
becomes a scanline span of the columns the triangle may cover, the spans' pixels are enumerated
in chunks of bounded size (one huge triangle is as safe as many small ones), each candidate pixel
is tested against the triangle's edge functions and the nearest candidate per pixel wins through
one scatter-min over a packed int64 key (float32 depth bits above, face index below).
Barycentrics are then recomputed for the winners only: perspective-correct under PERSPECTIVE
(inverse depth is affine on the screen), affine under ORTHOGRAPHIC (the projection itself is
affine, so barycentrics and depth are linear in screen space, no 1/z correction). Triangles with a
vertex closer than `NEAR` to the camera plane (behind the camera or grazing it) are dropped rather
than clipped: the cameras of a view set sit outside the object.
"""

from dataclasses import dataclass

import numpy as np

from meshformer_core.geometry.cameras import NEAR, Camera, camera_to_screen, world_to_camera
from meshformer_core.geometry.meshops import ragged

CHUNK = 1 << 21  # candidate pixels per batch: bounds memory to ~200 MB whatever the triangles
SMALL_BOX = 16  # bounding boxes of at most this many pixels are tested whole, larger ones by spans
# Pixel centres exactly on a shared edge must not fall through both triangles through round-off:
# edges are widened by this (barycentric units); the z-buffer then picks one of the two.
EDGE_EPS = 1e-9
_NO_KEY = np.iinfo(np.int64).max


@dataclass
class Raster:
    """Per-pixel visibility of one render.

    face_id (h, w) int64, -1 = background; bary (h, w, 3) float32 (perspective-correct)
    barycentrics of the face's vertices (zeros on background); depth (h, w) float32 = -Z camera
    (inf on background).
    """

    face_id: np.ndarray
    bary: np.ndarray
    depth: np.ndarray


def _screen_triangles(vertices, faces, camera: Camera):
    """Project the faces to the screen.

    Returns keep (m',) int64 indices of the faces that survive (in front of NEAR, non-degenerate
    on screen) and their corners' screen x (3, m'), y (3, m') and the depth attribute that is
    affine on the screen, z (3, m') float64: inverse depth (PERSPECTIVE) or depth
    (ORTHOGRAPHIC). Corners come first and faces last throughout the rasteriser: numpy is slow
    on a short trailing axis, fast on long contiguous rows.
    """
    corners = np.asarray(faces).T  # (3, m)
    with np.errstate(divide="ignore", invalid="ignore"):  # vertices behind the camera
        x, y, depth = camera_to_screen(world_to_camera(vertices, camera.c2w), camera)
    front = depth > NEAR
    keep = np.flatnonzero(front[corners[0]] & front[corners[1]] & front[corners[2]])
    corners = corners[:, keep]
    x, y = x[corners], y[corners]
    area = (x[1] - x[0]) * (y[2] - y[0]) - (y[1] - y[0]) * (x[2] - x[0])
    good = np.flatnonzero(np.abs(area) > 1e-12)
    with np.errstate(divide="ignore"):
        z = depth if camera.orthographic else 1.0 / depth
    return keep[good], x[:, good], y[:, good], z[corners[:, good]]


def _pixel_boxes(x, y, w, h):
    """Inclusive pixel index ranges lo, hi (2, m) int64 (columns, rows) of the pixel centres that
    the triangles' bounding boxes contain (empty ranges have hi < lo); x, y (3, m) corners."""
    low = [np.minimum(np.minimum(c[0], c[1]), c[2]) for c in (x, y)]
    high = [np.maximum(np.maximum(c[0], c[1]), c[2]) for c in (x, y)]
    lo, hi = np.ceil(np.stack(low) - 0.5), np.floor(np.stack(high) - 0.5)
    lo = np.maximum(lo, 0).astype(np.int64)
    hi = np.minimum(hi, [[w - 1], [h - 1]]).astype(np.int64)
    return lo, hi


def _planes(x, y, z):
    """Affine maps from pixel coordinates to screen-space barycentrics and the depth attribute.

    x, y, z (3, m) corners -> planes (4, 3, m) float64 with q_k = planes[k, 0] x +
    planes[k, 1] y + planes[k, 2]: for k < 3 the edge function of the edge opposite vertex k over
    twice the area (b sums to 1, b_k = 1 at vertex k); q_3 = sum_k b_k z_k, the inverse depth
    (PERSPECTIVE) or the depth (ORTHOGRAPHIC), both affine on the screen.
    """
    xi, yi = x[[1, 2, 0]], y[[1, 2, 0]]  # the two other vertices of k: i and j
    ex, ey = x[[2, 0, 1]] - xi, y[[2, 0, 1]] - yi
    area2 = ex[0] * (y[0] - yi[0]) - ey[0] * (x[0] - xi[0])
    # b_k = (e_x (y - y_i) - e_y (x - x_i)) / area2
    edges = np.stack([-ey, ex, ey * xi - ex * yi], axis=1) / area2  # (3, 3, m)
    depth = np.einsum("kim,km->im", edges, z)
    return np.concatenate([edges, depth[None]], axis=0)


def _box_pixels(faces, lo, hi):
    """Every pixel of the given triangles' bounding boxes: faces (f,) int64 indices into lo/hi
    -> face (c,), row (c,), col (c,) int64."""
    width = hi[0, faces] - lo[0, faces] + 1
    owner, local = ragged(width * (hi[1, faces] - lo[1, faces] + 1))
    face, width = faces[owner], width[owner]
    return face, lo[1, face] + local // width, lo[0, face] + local % width


def _spans(faces, lo, hi, planes):
    """Scanline spans of the given triangles: for every pixel row of their bounding boxes, the
    columns whose centres may lie inside the triangle.

    Each barycentric is affine in x along a row, b_k = A_k x + D_k, so the span is where all
    three are >= 0. Returns face (s,) int64, row (s,) int64, first column (s,) int64 and count
    (s,) int64 (> 0); the column range is widened by up to one pixel on each side so that
    round-off never loses a pixel (the exact test comes later).
    """
    owner, local = ragged(hi[1, faces] - lo[1, faces] + 1)
    face = faces[owner]
    row = lo[1, face] + local
    a = planes[:3, 0, face].T
    d = (planes[:3, 1, face] * (row + 0.5) + planes[:3, 2, face]).T
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -d / a
    left = np.where(a > 0, bound, -np.inf)
    left = np.maximum(np.maximum(left[:, 0], left[:, 1]), left[:, 2])
    right = np.where(a < 0, bound, np.inf)
    right = np.where((a == 0) & (d < -EDGE_EPS), -np.inf, right)  # an edge parallel to the row
    right = np.minimum(np.minimum(right[:, 0], right[:, 1]), right[:, 2])
    c0 = np.clip(np.floor(left - 0.5), lo[0, face], hi[0, face] + 1).astype(np.int64)
    c1 = np.clip(np.ceil(right - 0.5), lo[0, face] - 1, hi[0, face]).astype(np.int64)
    count = c1 - c0 + 1
    ok = count > 0
    return face[ok], row[ok], c0[ok], count[ok]


def _batches(sizes):
    """Split items of the given sizes (n,) into consecutive ranges [start, stop) of at most ~CHUNK
    in total (a single item may exceed it)."""
    if not len(sizes):
        return []
    ends = np.cumsum(sizes)
    cuts = np.searchsorted(ends, np.arange(CHUNK, int(ends[-1]), CHUNK), side="right")
    bounds = np.unique(np.concatenate([[0], cuts, [len(sizes)]]))
    return zip(bounds[:-1], bounds[1:])


def _candidates(lo, hi, planes):
    """Candidate pixels of all triangles, in chunks of bounded size (one huge triangle is as
    safe as many small ones): yields face (c,), row (c,), col (c,) int64.

    A triangle whose bounding box holds at most SMALL_BOX pixels offers them all (at a pixel or
    two per triangle, the typical case, finding its exact spans costs more than testing the few
    extra pixels); larger ones offer their scanline spans."""
    area = (hi[0] - lo[0] + 1) * (hi[1] - lo[1] + 1)
    small = np.flatnonzero(area <= SMALL_BOX)
    for a, b in _batches(area[small]):
        yield _box_pixels(small[a:b], lo, hi)
    face, row, c0, count = _spans(np.flatnonzero(area > SMALL_BOX), lo, hi, planes)
    for a, b in _batches(count):
        span, local = ragged(count[a:b])
        span += a
        yield face[span], row[span], c0[span] + local


def _plane_values(face, row, col, planes, count):
    """The first `count` of the planes (4, 3, m) (`_planes`) evaluated at candidate pixels
    face, row, col (c,) int64: a list of (c,) float64."""
    x, y = col + 0.5, row + 0.5
    return [p[0][face] * x + p[1][face] * y + p[2][face] for p in planes[:count]]


def _inside(values) -> np.ndarray:
    """(c,) bool: candidate pixel centres inside their triangle (edges included), from the three
    barycentric values of `_plane_values`."""
    return (values[0] >= -EDGE_EPS) & (values[1] >= -EDGE_EPS) & (values[2] >= -EDGE_EPS)


def _depth_keys(face, row, col, planes, w, orthographic):
    """Candidate pixels -> flat pixel index (c,) int64 and packed z-buffer key (c,) int64:
    float32 depth bits << 32 | face for pixel centres inside their triangle (edges included),
    _NO_KEY outside (positive float32 bit patterns order like the floats)."""
    value = _plane_values(face, row, col, planes, 4)
    with np.errstate(divide="ignore", invalid="ignore"):  # outside candidates may divide by 0
        depth = value[3] if orthographic else 1.0 / value[3]
    bits = depth.astype(np.float32).view(np.int32).astype(np.int64)
    key = np.where(_inside(value), (bits << 32) | face, _NO_KEY)
    return row * w + col, key


def _setup(vertices, faces, camera: Camera):
    """The faces on screen: keep (m',) their indices, z (3, m') the corners' affine depth
    attribute, lo, hi (2, m') their pixel boxes and planes (4, 3, m') (`_planes`)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    keep, x, y, z = _screen_triangles(vertices, faces, camera)
    lo, hi = _pixel_boxes(x, y, camera.w, camera.h)
    visible = np.flatnonzero((hi[0] >= lo[0]) & (hi[1] >= lo[1]))
    keep, z, lo, hi = keep[visible], z[:, visible], lo[:, visible], hi[:, visible]
    return keep, z, lo, hi, _planes(x[:, visible], y[:, visible], z)


def rasterize(vertices, faces, camera: Camera) -> Raster:
    """Rasterise a triangle mesh seen by one camera.

    vertices (n, 3) float64 world, faces (m, 3) int64, camera a cameras.Camera (its w x h image).
    Both sides of every triangle are drawn; ties in depth go to the lower face index.
    """
    keep, z, lo, hi, planes = _setup(vertices, faces, camera)
    zbuf = np.full(camera.h * camera.w, _NO_KEY, dtype=np.int64)
    for face, row, col in _candidates(lo, hi, planes):
        pixel, key = _depth_keys(face, row, col, planes, camera.w, camera.orthographic)
        np.minimum.at(zbuf, pixel, key)
    return _resolve(zbuf.reshape(camera.h, camera.w), keep, planes, z, camera.orthographic)


def coverage(vertices, faces, camera: Camera) -> np.ndarray:
    """(h, w) bool: the pixels whose centres a triangle of the mesh covers, i.e.
    rasterize(...).face_id >= 0 without the z-buffer (the outline tests need no depth)."""
    _, _, lo, hi, planes = _setup(vertices, faces, camera)
    covered = np.zeros(camera.h * camera.w, dtype=bool)
    for face, row, col in _candidates(lo, hi, planes):
        inside = _inside(_plane_values(face, row, col, planes, 3))
        covered[row[inside] * camera.w + col[inside]] = True
    return covered.reshape(camera.h, camera.w)


def _resolve(zbuf, keep, planes, z, orthographic) -> Raster:
    """Turn the packed z-buffer (h, w) int64 into a Raster, recomputing the winners'
    barycentrics: affine ones weighted by the corners' inverse depths z (3, m) and renormalised
    (perspective-correct), or the affine ones themselves with depth their blend of z
    (orthographic)."""
    h, w = zbuf.shape
    hit = zbuf != _NO_KEY
    local = (zbuf[hit] & 0xFFFFFFFF).astype(np.int64)
    rows, cols = np.nonzero(hit)
    p = np.stack([cols + 0.5, rows + 0.5, np.ones(len(rows))], axis=1)
    b = np.einsum("kic,ci->ck", planes[:3, :, local], p)
    if orthographic:
        depth_hit = np.einsum("ck,kc->c", b, z[:, local])
    else:
        b = b * z[:, local].T
        depth_hit = 1.0 / (b[:, 0] + b[:, 1] + b[:, 2])
        b = b * depth_hit[:, None]
    face_id = np.full((h, w), -1, dtype=np.int64)
    face_id[hit] = keep[local]
    bary = np.zeros((h, w, 3), dtype=np.float32)
    bary[hit] = b
    depth = np.full((h, w), np.inf, dtype=np.float32)
    depth[hit] = depth_hit
    return Raster(face_id, bary, depth)


def interpolate(raster: Raster, faces, attr) -> np.ndarray:
    """Interpolate per-vertex attributes attr (n, k) over the raster -> (h, w, k) float32,
    zeros on background."""
    attr = np.asarray(attr)
    h, w = raster.face_id.shape
    out = np.zeros((h, w, attr.shape[1]), dtype=np.float32)
    hit = raster.face_id >= 0
    corners = attr[np.asarray(faces)[raster.face_id[hit]]]  # (c, 3, k)
    out[hit] = np.einsum("ck,ckd->cd", raster.bary[hit], corners)
    return out

