"""Test meshes shared by the fit and mesh-operation tests: an octahedron, ellipsoids refined
from it, and one rendered view of an ellipsoid."""

import numpy as np

from meshformer_core.geometry.cameras import pixel_rays, rig
from meshformer_core.geometry.meshops import subdivide_midpoint
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.geometry.raster import rasterize
from meshformer_core.render import render_view_set
from meshformer_core.shared import layout

OCTAHEDRON_V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
OCTAHEDRON_F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                         [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])


def ellipsoid(times=4, axes=(0.45, 0.3, 0.25)):
    """A closed ellipsoid mesh (outward faces) and its exact distance-ish residual function."""
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, times)
    return np.asarray(axes) * v / np.linalg.norm(v, axis=1, keepdims=True), f


def ellipsoid_error(points, axes=(0.45, 0.3, 0.25)):
    """Approximate distance of points to the ellipsoid surface (first-order, accurate near it)."""
    q = points / np.asarray(axes)
    value = np.linalg.norm(q, axis=1) - 1.0
    grad = q / np.asarray(axes) / np.linalg.norm(q, axis=1, keepdims=True)
    return np.abs(value) / np.linalg.norm(grad, axis=1)


def ellipsoid_view(size=96):
    """One standard view of the ellipsoid: true depth (h, w), mask (h, w), camera-space normals
    (h, w, 3) and the camera (cameras.Camera)."""
    v, f = ellipsoid(5)
    views = render_view_set(Mesh(v, f), rig(layout.standard_cameras()[:1], size, size,
                                            fov_x=np.radians(30)))
    truth = rasterize(v, f, views.camera(0)).depth.astype(float)
    return truth, views.mask[0], views.normal[0] @ views.c2w[0][:3, :3], views.camera(0)


def facing_views(mesh, cameras, size, fov=np.radians(30)):
    """render_view_set of a mesh from cameras (k, 4, 4) c2w whose normals are turned to face
    each camera, as Blender's normal pass gives them on a single-sided surface seen from its
    back."""
    views = render_view_set(mesh, rig(cameras, size, size, fov_x=fov))
    for k in range(views.n):
        away = np.einsum("hwc,hwc->hw", views.normal[k], pixel_rays(views.camera(k))[1]) > 0
        views.normal[k][away] *= -1
    return views


def hemisphere_shell(times=4, radius=0.4):
    """A zero-thickness open hemisphere (x < 0 half of a sphere, opening towards +x):
    vertices (n, 3), faces (m, 3)."""
    v, f = subdivide_midpoint(OCTAHEDRON_V, OCTAHEDRON_F, times)
    v = radius * v / np.linalg.norm(v, axis=1, keepdims=True)
    f = f[v[f].mean(axis=1)[:, 0] < 0]
    used = np.unique(f)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    return v[used], remap[f]


def box(half_extents):
    """A closed axis-aligned box centred on the origin (outward faces): vertices (8, 3),
    faces (12, 3)."""
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return corners * np.asarray(half_extents), faces
