"""Everything that renders as a surface is eligible, instances of every kind taken from the
evaluated depsgraph, and each lands in the views where it is."""

import importlib

import bpy
import numpy as np
import pytest

import scene_util
from conftest import PACKAGE
from views_util import load_view_set, project

RESOLUTION = 64


@pytest.fixture
def render(addon):
    return importlib.import_module(f"{PACKAGE}.addon.render")


def _names(objects):
    return [obj.name for obj in objects]


def test_every_kind_of_surface_is_eligible(render):
    bpy.ops.object.metaball_add(location=(3, 0, 0))
    ball = bpy.context.active_object
    bpy.ops.object.metaball_add(location=(3.5, 0, 0))
    second_ball = bpy.context.active_object  # its surface is carried by the family's first
    bpy.ops.surface.primitive_nurbs_surface_sphere_add(location=(-3, 0, 0))
    surface = bpy.context.active_object
    bpy.ops.object.text_add(location=(0, 3, 0))
    text = bpy.context.active_object
    bpy.ops.curve.primitive_bezier_circle_add(location=(0, -3, 0))
    tube = bpy.context.active_object
    tube.data.bevel_depth = 0.1
    instance = scene_util.collection_instance()
    scatter = scene_util.geometry_nodes_instances()
    emitter, _pebble = scene_util.particle_instances()
    chosen = [ball, second_ball, surface, text, tube, instance, scatter, emitter]
    assert _names(render.check_renderable(chosen)) == _names(chosen)


def test_a_selection_without_surfaces_is_refused_with_what_it_holds(render):
    bpy.ops.curve.primitive_bezier_curve_add()
    curve = bpy.context.active_object  # no depth, no extrusion: nothing renders
    bpy.ops.object.empty_add()
    empty = bpy.context.active_object
    bpy.ops.object.camera_add()
    camera = bpy.context.active_object
    with pytest.raises(render.JobError, match=r"Nothing to reconstruct: the selection \(BézierCurve "
                                              r"\(curve\), Empty \(empty\), Camera \(camera\)\) "
                                              r"has no surface") as error:
        render.check_renderable([curve, empty, camera])
    assert "instances" in error.value.hint
    with pytest.raises(render.JobError, match="nothing is selected"):
        render.check_renderable([])


def _covered(frames, transforms, points):
    """Share of `points` (world) that project onto the mask, over all views."""
    hits = []
    for frame in frames:
        xy, depth = project(points, frame["c2w"], transforms)
        assert (depth > 0).all() and ((xy >= 0) & (xy < RESOLUTION)).all()
        columns, rows = np.floor(xy).astype(int).T
        hits.append(frame["mask"][rows, columns])
    return float(np.mean(hits))


def test_instances_render_where_they_are(api, tmp_path):
    """A collection instance and Geometry Nodes instances: their instanced geometry fills the
    masks at its world place (the instancers themselves have no surface of their own)."""
    instance = scene_util.collection_instance(location=(1.0, 2.0, 0.5))
    scatter = scene_util.geometry_nodes_instances(count=3, spacing=1.0)
    folder = tmp_path / "views"
    transforms = api.render_views([instance, scatter], str(folder), resolution=RESOLUTION,
                                  samples=1, view_count=12)
    assert len(transforms["frames"]) == 12
    _, frames = load_view_set(str(folder))
    # Centres of the instanced pieces: the props' cube and sphere, moved by the empty; the three
    # cubes on the plane's line.
    pieces = np.array([[1.0, 2.0, 0.5], [1.8, 2.0, 0.5],
                       [0.5, 0.0, 0.0], [0.5, 0.0, 1.0], [0.5, 0.0, 2.0]])
    assert _covered(frames, transforms, pieces) > 0.95
    # Nothing where no piece is: halfway between the cubes on the line.
    gaps = np.array([[0.5, 0.0, 0.5], [0.5, 0.0, 1.5]])
    assert _covered(frames, transforms, gaps) < 0.6


def test_particle_instances_are_rendered_without_their_hidden_emitter(api, tmp_path):
    emitter, pebble = scene_util.particle_instances(count=6)
    folder = tmp_path / "views"
    api.render_views([emitter], str(folder), resolution=RESOLUTION, samples=1)
    _, frames = load_view_set(str(folder))
    mask = np.mean([frame["mask"].mean() for frame in frames])
    # Six pebbles of radius 0.15 on a 2 x 2 plane: a small share of each view, and not the
    # plane (which would cover far more from the elevated views).
    assert 0.002 < mask < 0.15
    radius = np.linalg.norm(np.array(frames[0]["c2w"])[:3, 3]) / 4
    assert radius < 1.6  # framed on the pebbles on the plane, not on the pebble at z = -5
