"""Scenes an artist has, built in tests: collection instances, Geometry Nodes instances, particle
instances, metaballs, surfaces, text, curves."""

import bpy
import numpy as np


def props_collection(name="Props"):
    """A collection (not in the scene) holding a cube at the origin and a sphere beside it."""
    collection = bpy.data.collections.new(name)
    bpy.ops.mesh.primitive_cube_add(size=0.6, location=(0, 0, 0))
    cube = bpy.context.active_object
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.3, location=(0.8, 0, 0))
    sphere = bpy.context.active_object
    for obj in (cube, sphere):
        for owner in list(obj.users_collection):
            owner.objects.unlink(obj)
        collection.objects.link(obj)
    return collection


def collection_instance(location=(1.0, 2.0, 0.5)):
    """An empty instancing `props_collection` at `location`, selected and active."""
    collection = props_collection()
    empty = bpy.data.objects.new("Props instance", None)
    empty.instance_type = 'COLLECTION'
    empty.instance_collection = collection
    empty.location = location
    bpy.context.scene.collection.objects.link(empty)
    _select_only(empty)
    return empty


def geometry_nodes_instances(count=3, spacing=1.0):
    """A plane whose Geometry Nodes modifier replaces it by `count` cubes (instances, not
    realised) on a line along +Z, `spacing` apart, starting at the plane's origin."""
    bpy.ops.mesh.primitive_plane_add(location=(0.5, 0.0, 0.0))
    obj = bpy.context.active_object
    tree = bpy.data.node_groups.new("Scatter", 'GeometryNodeTree')
    tree.interface.new_socket(name="Geometry", in_out='OUTPUT', socket_type='NodeSocketGeometry')
    output = tree.nodes.new('NodeGroupOutput')
    line = tree.nodes.new('GeometryNodeMeshLine')
    line.inputs['Count'].default_value = count
    line.inputs['Offset'].default_value = (0.0, 0.0, spacing)
    cube = tree.nodes.new('GeometryNodeMeshCube')
    cube.inputs['Size'].default_value = (0.4, 0.4, 0.4)
    instance = tree.nodes.new('GeometryNodeInstanceOnPoints')
    tree.links.new(line.outputs['Mesh'], instance.inputs['Points'])
    tree.links.new(cube.outputs['Mesh'], instance.inputs['Instance'])
    tree.links.new(instance.outputs['Instances'], output.inputs[0])
    obj.modifiers.new("Scatter", 'NODES').node_group = tree
    _select_only(obj)
    return obj


def particle_instances(count=6):
    """A plane emitting `count` hair particles rendered as instances of a small ico sphere (the
    plane itself hidden in renders, as 'Show Emitter' off does)."""
    bpy.ops.mesh.primitive_ico_sphere_add(radius=0.15, location=(0, 0, -5))
    pebble = bpy.context.active_object
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    emitter = bpy.context.active_object
    emitter.modifiers.new("Particles", 'PARTICLE_SYSTEM')
    settings = emitter.particle_systems[0].settings
    settings.type = 'HAIR'
    settings.count = count
    settings.hair_length = 0.2
    settings.particle_size = 1.0
    settings.render_type = 'OBJECT'
    settings.instance_object = pebble
    settings.use_emit_random = True
    emitter.show_instancer_for_viewport = emitter.show_instancer_for_render = False
    _select_only(emitter)
    return emitter, pebble


def _select_only(obj):
    for other in bpy.context.view_layer.objects.selected:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj


def connected_components(mesh):
    """Number of edge-connected pieces of `mesh`'s faces (union-find over the face corners)."""
    corners = np.empty(len(mesh.loops), dtype=np.int64)
    mesh.loops.foreach_get("vertex_index", corners)
    starts = np.empty(len(mesh.polygons), dtype=np.int64)
    mesh.polygons.foreach_get("loop_start", starts)
    parent = np.arange(len(mesh.vertices))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    sizes = np.diff(np.append(starts, len(corners)))
    for start, size in zip(starts, sizes):
        first = root(corners[start])
        for corner in corners[start + 1:start + size]:
            parent[root(corner)] = first
    used = np.unique(corners)
    return len({root(i) for i in used})


def is_manifold(mesh):
    """Every edge of `mesh` has exactly two faces."""
    keys = {}
    for polygon in mesh.polygons:
        for key in polygon.edge_keys:
            keys[key] = keys.get(key, 0) + 1
    return len(keys) == len(mesh.edges) and all(count == 2 for count in keys.values())
