"""Rendering the six standard views of a selection into a view set (DESIGN.md's format).

Everything happens in a temporary scene that holds frozen copies of the selection (its evaluated
meshes: modifiers, shape keys, armatures and the current frame baked in), temporary cameras in
`layout.standard_cameras` framed on the copies' bounding sphere, and temporary materials. The
user's scene, objects and materials are never written to, so they come back exactly as they were;
every temporary datablock is removed afterwards, also when the render fails or is cancelled.

Two Cycles passes per view, both emission-only so that neither depends on the compositor (whose
Python API differs between Blender 4.2 and 5.0):
- colour: each material's base colour (its texture nodes included) as emission, written as sRGB
  RGBA with alpha = the object's coverage; or, with lighting "SCENE", the scene's own lights,
  world and materials;
- normals: each material's shading normal (its normal map or bump when one feeds the shader,
  else the geometry normal) as emission of n*0.5+0.5, written linear ("Raw" view transform) as
  16-bit RGBA PNG. Cycles' shading normals are in world space.
"""

import json
import math
import os
from dataclasses import dataclass

import bpy
import numpy as np
from mathutils import Matrix

from ..meshformer_core import layout
from .runner import JobError

RENDERABLE_TYPES = {'MESH', 'CURVE', 'SURFACE', 'META', 'FONT'}
LIGHTING = ("FLAT", "SCENE")
NO_MATERIAL_COLOUR = (0.8, 0.8, 0.8, 1.0)  # Blender's look of a surface without a material


@dataclass
class RenderOptions:
    resolution: int = layout.RESOLUTION
    samples: int = 16
    lighting: str = "FLAT"  # FLAT: unlit base colour; SCENE: the scene's lights and world
    device: str = "CPU"  # CPU, or GPU as set up in Cycles' preferences


def renderable(objects):
    return [obj for obj in objects if obj is not None and obj.type in RENDERABLE_TYPES]


def _surface_shader(node_tree):
    """(output node, the shader node that gives the surface its colour) of a Cycles node tree;
    the shader is the first node upstream of the output with a Base Color or Color input."""
    output = node_tree.get_output_node('CYCLES')
    if output is None or not output.inputs["Surface"].is_linked:
        return output, None
    pending = [output.inputs["Surface"].links[0].from_node]
    seen = set()
    while pending:
        node = pending.pop(0)
        if node.name in seen:
            continue
        seen.add(node.name)
        if "Base Color" in node.inputs or ("Color" in node.inputs and node.type != 'MIX_SHADER'):
            return output, node
        pending.extend(link.from_node for socket in node.inputs if socket.type == 'SHADER'
                       for link in socket.links)
    return output, None


def _emission_material(source, kind):
    """A temporary copy of `source` (None: no material) whose surface is an emission of its base
    colour (`kind` "colour") or of its encoded shading normal (`kind` "normal")."""
    if source is not None and source.node_tree is not None:
        material = source.copy()
    else:
        material = bpy.data.materials.new("MeshFormer temporary")
        if material.node_tree is None:
            material.use_nodes = True
    material.name = f"MeshFormer {kind} {source.name if source else 'none'}"
    tree = material.node_tree
    output, shader = _surface_shader(tree)
    if output is None:
        output = tree.nodes.new("ShaderNodeOutputMaterial")
    for link in list(output.inputs["Volume"].links):
        tree.links.remove(link)
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    if kind == "colour":
        colour = None
        if shader is not None:
            colour = shader.inputs["Base Color"] if "Base Color" in shader.inputs \
                else shader.inputs["Color"]
        if colour is not None and colour.is_linked:
            tree.links.new(colour.links[0].from_socket, emission.inputs["Color"])
        elif colour is not None:
            emission.inputs["Color"].default_value = colour.default_value
        elif source is not None:
            emission.inputs["Color"].default_value = source.diffuse_color
        else:
            emission.inputs["Color"].default_value = NO_MATERIAL_COLOUR
    else:
        normal_input = shader.inputs.get("Normal") if shader is not None else None
        if normal_input is not None and normal_input.is_linked:
            normal = normal_input.links[0].from_socket
        else:
            normal = tree.nodes.new("ShaderNodeNewGeometry").outputs["Normal"]
        encode = tree.nodes.new("ShaderNodeVectorMath")
        encode.operation = 'MULTIPLY_ADD'
        encode.inputs[1].default_value = (0.5, 0.5, 0.5)
        encode.inputs[2].default_value = (0.5, 0.5, 0.5)
        tree.links.new(normal, encode.inputs[0])
        tree.links.new(encode.outputs["Vector"], emission.inputs["Color"])
    tree.links.new(emission.outputs["Emission"], output.inputs["Surface"])
    return material


class _TemporaryScene:
    """The temporary scene and everything made for it; `remove()` deletes all of it."""

    def __init__(self, options):
        self.had_render_result = any(image.type == 'RENDER_RESULT' for image in bpy.data.images)
        self.scene = bpy.data.scenes.new("MeshFormer render")
        self.objects, self.meshes, self.cameras, self.materials = [], [], [], []
        self.original_materials = {}  # temporary mesh name -> its source materials
        scene = self.scene
        scene.render.engine = 'CYCLES'
        scene.cycles.device = 'GPU' if options.device == "GPU" else 'CPU'
        scene.cycles.samples = options.samples
        scene.cycles.use_denoising = False
        scene.render.resolution_x = scene.render.resolution_y = options.resolution
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
        scene.render.film_transparent = True
        scene.render.image_settings.file_format = 'PNG'
        scene.render.image_settings.color_mode = 'RGBA'
        scene.display_settings.display_device = 'sRGB'
        scene.view_settings.look = 'None'
        scene.view_settings.exposure = 0.0
        scene.view_settings.gamma = 1.0

    def add_frozen_copy(self, obj, depsgraph):
        """A mesh object frozen from `obj` as the user sees it now, in the same world place."""
        evaluated = obj.evaluated_get(depsgraph)
        mesh = bpy.data.meshes.new_from_object(evaluated, preserve_all_data_layers=True,
                                               depsgraph=depsgraph)
        mesh.name = f"MeshFormer frozen {obj.name}"
        self.meshes.append(mesh)
        slots = [slot.material for slot in evaluated.material_slots]
        self.original_materials[mesh.name] = [slots[i] if i < len(slots) else None
                                              for i in range(max(1, len(mesh.materials)))]
        copy = bpy.data.objects.new(mesh.name, mesh)
        copy.matrix_world = evaluated.matrix_world.copy()
        self.scene.collection.objects.link(copy)
        self.objects.append(copy)
        return copy

    def add_light_copies(self, scene, depsgraph):
        for light in scene.objects:
            if light.type == 'LIGHT' and light.visible_get():
                copy = bpy.data.objects.new(f"MeshFormer light {light.name}", light.data)
                copy.matrix_world = light.evaluated_get(depsgraph).matrix_world.copy()
                self.scene.collection.objects.link(copy)
                self.objects.append(copy)

    def add_camera(self, c2w, fov_x, clip_start, clip_end):
        data = bpy.data.cameras.new("MeshFormer camera")
        data.sensor_fit = 'HORIZONTAL'
        data.angle_x = fov_x
        data.clip_start, data.clip_end = clip_start, clip_end
        self.cameras.append(data)
        camera = bpy.data.objects.new("MeshFormer camera", data)
        camera.matrix_world = Matrix(c2w)
        self.scene.collection.objects.link(camera)
        self.objects.append(camera)
        return camera

    def use_materials(self, kind):
        """Give every frozen mesh its source materials (`kind` None) or their emission copies."""
        converted = {}
        for mesh in self.meshes:
            sources = self.original_materials[mesh.name]
            if len(mesh.materials) == 0:
                mesh.materials.append(None)
            for index, source in enumerate(sources):
                if kind is None:
                    mesh.materials[index] = source
                    continue
                key = (source.name if source else None)
                if key not in converted:
                    converted[key] = _emission_material(source, kind)
                    self.materials.append(converted[key])
                mesh.materials[index] = converted[key]

    def remove(self):
        bpy.data.scenes.remove(self.scene)
        for obj in self.objects:
            bpy.data.objects.remove(obj)
        for collection, items in ((bpy.data.meshes, self.meshes), (bpy.data.cameras, self.cameras),
                                  (bpy.data.materials, self.materials)):
            for item in items:
                collection.remove(item)
        if not self.had_render_result:
            for image in [image for image in bpy.data.images if image.type == 'RENDER_RESULT']:
                bpy.data.images.remove(image)


def bounding_sphere(objects):
    """(centre (3,), radius) of the world-space vertices of mesh objects: the centre of their
    bounding box and the largest distance from it."""
    points = []
    for obj in objects:
        coordinates = np.empty(len(obj.data.vertices) * 3)
        obj.data.vertices.foreach_get("co", coordinates)
        matrix = np.array(obj.matrix_world)
        points.append(coordinates.reshape(-1, 3) @ matrix[:3, :3].T + matrix[:3, 3])
    points = np.concatenate(points) if points else np.zeros((0, 3))
    if len(points) == 0:
        raise JobError("The selection has no geometry to render",
                       "select objects with visible faces")
    centre = (points.min(axis=0) + points.max(axis=0)) / 2
    radius = float(np.linalg.norm(points - centre, axis=1).max())
    return centre, max(radius, 1e-4)


def _render_still(scene, path):
    bpy.ops.render.render(write_still=True, scene=scene.name)
    if not os.path.isfile(path):
        raise JobError(f"Blender did not write the render {path}",
                       "check that the job folder is writable (add-on preferences)")


def render_steps(objects, folder, options=None):
    """Render the six standard views of `objects` into the view-set folder `folder`: a generator
    that yields (fraction done, message) after each image and returns the transforms dict.
    Call `check_renderable` first: it gives the errors before anything starts."""
    options = options or RenderOptions()
    objects = check_renderable(objects)
    os.makedirs(folder, exist_ok=True)
    user_scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    temporary = _TemporaryScene(options)
    try:
        copies = [temporary.add_frozen_copy(obj, depsgraph) for obj in objects]
        centre, radius = bounding_sphere(copies)
        distance = layout.framing(radius)
        fov_x = math.radians(layout.FOV_DEG)
        cameras = [temporary.add_camera(c2w, fov_x, 0.25 * radius, distance + 4.0 * radius)
                   for c2w in layout.standard_cameras(distance, tuple(centre))]
        scene = temporary.scene
        if options.lighting == "SCENE":
            temporary.add_light_copies(user_scene, depsgraph)
            scene.world = user_scene.world
        passes = [("rgb", "colour" if options.lighting == "FLAT" else None, 'Standard', '8'),
                  ("normal", "normal", 'Raw', '16')]
        total, done = len(passes) * len(cameras), 0
        for prefix, material_kind, view_transform, depth in passes:
            temporary.use_materials(material_kind)
            scene.cycles.max_bounces = 0 if material_kind else 12
            scene.view_settings.view_transform = view_transform
            scene.render.image_settings.color_depth = depth
            for index, camera in enumerate(cameras):
                scene.camera = camera
                scene.render.filepath = os.path.join(folder, f"{prefix}_{index:02d}.png")
                _render_still(scene, scene.render.filepath)
                done += 1
                yield done / total, f"{prefix} view {index + 1} of {len(cameras)}"
        scene.view_layers[0].update()
        transforms = {
            "camera_angle_x": cameras[0].data.angle_x,
            "w": options.resolution, "h": options.resolution,
            "normal_space": "world",
            "normal_encoding": "n*0.5+0.5",
            "frames": [{"file_path": f"rgb_{i:02d}.png", "normal_path": f"normal_{i:02d}.png",
                        "transform_matrix": [list(row) for row in camera.matrix_world]}
                       for i, camera in enumerate(cameras)],
        }
    finally:
        temporary.remove()
    with open(os.path.join(folder, "transforms.json"), "w") as stream:
        json.dump(transforms, stream, indent=2)
    return transforms


def check_renderable(objects):
    """The renderable objects among `objects`; a `JobError` when there are none."""
    chosen = renderable(objects or [])
    if not chosen:
        raise JobError("Nothing to reconstruct: no mesh, curve or text object is selected",
                       "select the object(s) in the 3D Viewport (or choose a view-set folder as "
                       "input) and try again")
    return chosen


def render_views(objects, folder, **options):
    """Render the view set of `objects` into `folder` and return its transforms dict (blocking)."""
    steps = render_steps(objects, folder, RenderOptions(**options))
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value
