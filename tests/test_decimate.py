"""geometry.decimate: quadric decimation to a face budget that keeps shape, outlines and creases,
and the source surface's normals that the normal map takes over."""

import numpy as np
import trimesh
from scipy.spatial import Delaunay, cKDTree
from shape_helpers import facing_views, hemisphere_shell

from meshformer_core.fit import config, engine
from meshformer_core.geometry import decimate as decimation
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.decimate import SourceNormals, decimate
from meshformer_core.geometry.mesh import Mesh, face_normals
from meshformer_core.geometry.raster import rasterize
from meshformer_core.metrics import sample_surface
from meshformer_core.shared import layout


def _distances(a_vertices, a_faces, b_vertices, b_faces, count=20_000):
    """Distances from samples of surface a to the nearest samples of surface b, and back."""
    rng = np.random.default_rng(0)
    a, _ = sample_surface(_mesh(a_vertices, a_faces), count, rng)
    b, _ = sample_surface(_mesh(b_vertices, b_faces), count, rng)
    return cKDTree(b).query(a)[0], cKDTree(a).query(b)[0]


def _mesh(vertices, faces):
    return Mesh(vertices, faces)


def _area(vertices, faces):
    return 0.5 * np.linalg.norm(face_normals(vertices, faces, unit=False), axis=1).sum()


def test_a_torus_keeps_its_shape_at_a_twentieth_of_its_faces():
    torus = trimesh.creation.torus(major_radius=0.35, minor_radius=0.12, major_sections=160,
                                   minor_sections=64)
    vertices, faces = decimate(torus.vertices, torus.faces, 1000)
    assert abs(len(faces) - 1000) <= 20
    result = trimesh.Trimesh(vertices, faces, process=False)
    assert result.is_watertight and result.is_winding_consistent and result.euler_number == 0
    # Exact distance of the result's surface to the torus: within 1.5 % of the minor diameter
    # (measured 0.0047, mean 0.0009, about the sag of the chords of this face count).
    points, _ = sample_surface(Mesh(vertices, faces), 100_000, np.random.default_rng(0))
    exact = np.abs(np.hypot(np.linalg.norm(points[:, :2], axis=1) - 0.35, points[:, 2]) - 0.12)
    assert exact.max() < 0.006 and exact.mean() < 0.0015
    # And nothing of the torus is missing (sample-based Chamfer, the samples' spacing ~0.004).
    there, back = _distances(vertices, faces, torus.vertices, torus.faces, 100_000)
    assert back.max() < 0.015 and (there.mean() + back.mean()) / 2 < 0.003
    # Orientation kept and nothing folded: the enclosed volume is the torus' (2 pi^2 R r^2).
    assert abs(result.volume - 2 * np.pi ** 2 * 0.35 * 0.12 ** 2) < 0.02 * result.volume


def test_an_open_disc_keeps_its_outline():
    rng = np.random.default_rng(1)
    angle = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    rim = np.column_stack([np.cos(angle), np.sin(angle)])
    inner = rng.uniform(-1, 1, (6000, 2))
    inner = inner[np.linalg.norm(inner, axis=1) < 0.97]
    xy = np.vstack([rim, inner])
    faces = Delaunay(xy).simplices
    vertices = np.column_stack([xy, 0.05 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])])
    before = trimesh.Trimesh(vertices, faces, process=False)
    new_vertices, new_faces = decimate(vertices, faces, 800)
    assert len(new_faces) <= 820
    after = trimesh.Trimesh(new_vertices, new_faces, process=False)
    outline = new_vertices[np.unique(after.edges[trimesh.grouping.group_rows(
        after.edges_sorted, require_count=1)])]
    # Every outline vertex still sits on the unit circle, and the outline goes all the way round.
    radius = np.linalg.norm(outline[:, :2], axis=1)
    assert np.abs(radius - 1.0).max() < 2e-3
    angles = np.sort(np.arctan2(outline[:, 1], outline[:, 0]))
    assert np.diff(np.concatenate([angles, [angles[0] + 2 * np.pi]])).max() < 0.25
    assert abs(_area(new_vertices, new_faces) - before.area) < 5e-3 * before.area
    assert after.euler_number == 1  # still one disc, no holes punched, no pieces cut off


def test_a_cube_keeps_its_creases_and_corners():
    cube = trimesh.creation.box(extents=(1, 1, 1)).subdivide().subdivide().subdivide()
    cube = trimesh.Trimesh(cube.vertices, cube.faces)  # merged: one closed surface
    vertices, faces = decimate(cube.vertices, cube.faces, 60)
    assert len(faces) <= 60
    result = trimesh.Trimesh(vertices, faces, process=False)
    # Still exactly the cube: on its surface, its area and volume (a cut crease would lose both).
    assert np.abs(np.abs(vertices).max(axis=1) - 0.5).max() < 1e-9
    assert abs(result.area - 6.0) < 1e-9 and abs(result.volume - 1.0) < 1e-9
    corners = np.array(np.meshgrid([-0.5, 0.5], [-0.5, 0.5], [-0.5, 0.5])).reshape(3, -1).T
    assert cKDTree(vertices).query(corners)[0].max() < 1e-9


def test_a_big_mesh_decimates_in_seconds():
    import time

    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81,920 faces
    start = time.process_time()
    vertices, faces = decimate(0.5 * sphere.vertices, sphere.faces, 5000)
    seconds = time.process_time() - start
    assert abs(len(faces) - 5000) <= 50
    radius = np.linalg.norm(vertices, axis=1)
    assert np.abs(radius - 0.5).max() < 2e-3
    assert seconds < 15.0, seconds  # measured ~3 s of CPU on a loaded 2-core machine


def test_source_normals_are_the_nearest_surface_points_normals():
    sphere = trimesh.creation.icosphere(subdivisions=4)
    normals = SourceNormals(0.5 * sphere.vertices, sphere.faces)
    rng = np.random.default_rng(2)
    directions = rng.normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # Points a little off the surface, inside and outside, get the radial direction.
    points = directions * rng.uniform(0.45, 0.55, (500, 1))
    got = normals(points)
    assert np.degrees(np.arccos(np.clip(np.sum(got * directions, axis=1), -1, 1))).max() < 2.0


def test_the_edge_cache_gives_what_a_fresh_solve_gives_after_collapses():
    # One round's collapses by hand: the cache must hand back, for every edge of the collapsed
    # mesh, the errors a fresh solve gives, recomputing only the edges at the kept vertices.
    sphere = trimesh.creation.icosphere(subdivisions=3)
    vertices, faces = 0.5 * np.asarray(sphere.vertices), np.asarray(sphere.faces)
    quadrics, features, creases = decimation._initial_quadrics(vertices, faces)
    cache = decimation._EdgeCache()
    pairs, _, _ = decimation._edges(faces, len(vertices))
    cache.errors(quadrics, vertices, pairs)
    chosen = decimation._local_minima(pairs, np.arange(len(pairs), dtype=np.float64), faces,
                                      len(vertices))[:20]
    keep, gone = pairs[chosen, 0], pairs[chosen, 1]
    vertices = vertices.copy()
    vertices[keep] = 0.5 * (vertices[keep] + vertices[gone])
    quadrics[keep] += quadrics[gone]
    remap = np.arange(len(vertices))
    remap[gone] = keep
    vertices, faces, quadrics, _, _, index = decimation._compact(vertices, remap[faces], quadrics,
                                                                 features, creases)
    changed = np.zeros(len(remap), dtype=bool)
    changed[keep] = changed[gone] = True
    cache.renumber(changed, index)
    pairs, _, _ = decimation._edges(faces, len(vertices))
    reused = np.isin(pairs[:, 0] * len(vertices) + pairs[:, 1], cache.keys).mean()
    assert 0.5 < reused < 1.0
    for got, fresh in zip(cache.errors(quadrics, vertices, pairs),
                          decimation._edge_errors(quadrics, vertices, pairs)):
        np.testing.assert_array_equal(got, fresh)


def test_closest_points_on_triangles_match_a_dense_search():
    rng = np.random.default_rng(5)
    a, b, c = rng.normal(size=(3, 300, 3))
    points = rng.normal(size=(300, 3))
    bary, d2 = decimation._closest_on_triangles(points, decimation._Triangles.of(a, b, c))
    # Every triangle sampled on a fine barycentric lattice: none of its samples is nearer.
    steps = np.linspace(0, 1, 41)
    u, v = np.meshgrid(steps, steps)
    inside = u + v <= 1
    lattice = np.column_stack([1 - u[inside] - v[inside], u[inside], v[inside]])
    samples = np.einsum("sk,tkc->tsc", lattice, np.stack([a, b, c], axis=1))
    dense = ((samples - points[:, None]) ** 2).sum(axis=2).min(axis=1)
    closest = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    np.testing.assert_allclose(((closest - points) ** 2).sum(axis=1), d2, atol=1e-12)
    assert (bary >= -1e-12).all() and np.allclose(bary.sum(axis=1), 1.0)
    assert (d2 <= dense + 1e-12).all()
    assert (dense - d2 < 0.01 * (1 + dense)).all()  # the lattice's resolution


def _back_facing_share(vertices, faces, cameras) -> float:
    """Mean share over the cameras of the covered pixels whose visible face looks away from the
    camera: on a closed surface none does, unless one sheet dips through another."""
    normals = face_normals(vertices, faces)
    shares = []
    for camera in cameras:
        face = rasterize(vertices, faces, camera).face_id
        face = face[face >= 0]
        towards_eye = camera.c2w[:3, 3] - vertices[faces[face]].mean(axis=1)
        shares.append(np.mean(np.sum(normals[face] * towards_eye, axis=1) < 0))
    return float(np.mean(shares))


def test_a_thin_shell_decimated_25_times_does_not_show_its_inside(monkeypatch):
    # The fit engine's slab of an open hemisphere: two rough sheets two fine voxels apart.
    views = facing_views(Mesh(*hemisphere_shell(5)), layout.standard_cameras(), 96)
    shell = engine.fit_geometry(views, config.FAST)
    cameras = rig(layout.evaluation_cameras(2 * layout.DISTANCE)[::3], 160, 160,
                  fov_x=np.radians(layout.FOV_DEG))
    target = len(shell.faces) // 25
    assert _back_facing_share(shell.vertices, shell.faces, cameras) < 0.005
    vertices, faces = decimate(shell.vertices, shell.faces, target)
    assert abs(len(faces) - target) <= 0.05 * target
    bounded = _back_facing_share(vertices, faces, cameras)
    assert bounded < 0.02
    # Without the bound on how far a collapse moves, the outer sheet's large faces dip through
    # (0.043 and 0.086 on two fits of this shell that differ in round-off, 0.009 and 0.010 with
    # the bound).
    monkeypatch.setattr(decimation, "MAX_DRIFT", np.inf)
    vertices, faces = decimate(shell.vertices, shell.faces, target)
    unbounded = _back_facing_share(vertices, faces, cameras)
    assert unbounded > 0.02 and unbounded > 3 * bounded, (bounded, unbounded)
