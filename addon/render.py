"""Rendering the views of a selection into a view set (DESIGN.md's format).

What is rendered is what the artist sees: every surface the evaluated depsgraph gives for the
selected objects, instances of every kind included (collection instances, Geometry Nodes
instances, particle instances, vertex and face instancing), meshes, curves, surfaces, text and
metaballs alike (`walk_geometry`). Everything happens in a temporary scene that holds frozen copies
of that geometry (modifiers, shape keys, armatures and the current frame baked in), temporary
cameras in `layout.view_cameras` framed on the copies' bounding sphere, and temporary materials.
The user's scene, objects and materials are never written to, so they come back exactly as they
were; every temporary datablock is removed afterwards, also when the render fails or is cancelled.

The render is a step generator that yields after each image; between two steps the UI runs, and
an undo there reloads every datablock. So nothing is held across a step by reference: the
temporary scene, cameras and meshes are looked up again by name after each one.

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

from ..meshformer_core.shared import layout
from .runner import JobError

# Object types whose evaluated geometry can be a surface (metaballs only in their family's
# first ball, which carries the whole family's surface).
GEOMETRY_TYPES = {'MESH', 'CURVE', 'SURFACE', 'META', 'FONT'}
LIGHTING = ("FLAT", "SCENE")
# PERSPECTIVE: the standard 30 degree views; ORTHOGRAPHIC: the projection of orthographic
# generators (Wonder3D, Era3D, ...), framed by layout.ortho_framing, from the same directions.
CAMERA_MODELS = ("PERSPECTIVE", "ORTHOGRAPHIC")
NO_MATERIAL_COLOUR = (0.8, 0.8, 0.8, 1.0)  # Blender's look of a surface without a material
TEMPORARY_SCENE = "MeshFormer render"  # the render's own scene (Blender may add ".001")


@dataclass
class RenderOptions:
    resolution: int = layout.RESOLUTION
    samples: int = 16
    lighting: str = "FLAT"  # FLAT: unlit base colour; SCENE: the scene's lights and world
    device: str = "CPU"  # CPU, or GPU as set up in Cycles' preferences
    view_count: int = 6  # one of layout.VIEW_COUNTS
    camera: str = "PERSPECTIVE"  # one of CAMERA_MODELS: the views' projection

    def __post_init__(self):
        """Refuse settings no render can honour (JobError), before anything is rendered."""
        if self.view_count not in layout.VIEW_COUNTS:
            raise JobError(f"Views must be one of {', '.join(map(str, layout.VIEW_COUNTS))} "
                           f"(got {self.view_count})", "choose 6, 12 or 24 views")
        if self.camera not in CAMERA_MODELS:
            raise JobError(f"Unknown camera {self.camera!r}",
                           f"use one of {', '.join(CAMERA_MODELS)}")
        if self.lighting not in LIGHTING:
            raise JobError(f"Unknown lighting {self.lighting!r}",
                           f"use one of {', '.join(LIGHTING)}")


@dataclass
class FrozenSource:
    """Geometry prepared by the caller (Enhance): mesh datablock `mesh_name` placed at
    `matrix_world` (4x4 nested lists) with the materials `materials` (names or None, one per
    slot). The render uses it as it is and does not remove it."""
    mesh_name: str
    matrix_world: list
    materials: list


@dataclass
class RenderedViews:
    """What `render_steps` returns: the view set's transforms dict and the world-space bounding
    box centre (3,) and bounding sphere radius of what was rendered."""
    transforms: dict
    centre: tuple
    radius: float


def _metaball_basis(obj):
    """The first ball of `obj`'s metaball family (the one that carries the family's surface)."""
    family = obj.name.rsplit(".", 1)[0] if obj.name.rsplit(".", 1)[-1].isdigit() else obj.name
    basis = bpy.data.objects.get(family)
    return basis if basis is not None and basis.type == 'META' else obj


def walk_geometry(objects, depsgraph, visit):
    """Call `visit(evaluated_object, matrix_world, source_name, is_instance)` for each surface
    the depsgraph gives for `objects` (originals): their own evaluated geometry where it shows,
    and every instance they make, however deep. `evaluated_object` is only valid during the
    call. Returns the number of visits."""
    wanted = set()
    for obj in objects:
        if obj is None:
            continue
        wanted.add(obj.name)
        if obj.type == 'META':
            wanted.add(_metaball_basis(obj).name)
    visits = 0
    for instance in depsgraph.object_instances:
        if instance.is_instance:
            source = instance.parent.original if instance.parent else None
            if source is None or source.name not in wanted:
                continue
        else:
            source = instance.object.original
            if source.name not in wanted or not instance.show_self:
                continue
        evaluated = instance.object
        if evaluated.type not in GEOMETRY_TYPES:
            continue
        visit(evaluated, instance.matrix_world, source.name, instance.is_instance)
        visits += 1
    return visits


def _faces_of(evaluated):
    """Number of faces of an evaluated object's surface."""
    if evaluated.type == 'MESH':
        return len(evaluated.data.polygons)
    mesh = evaluated.to_mesh()
    try:
        return len(mesh.polygons) if mesh is not None else 0
    finally:
        evaluated.to_mesh_clear()


def surface_sources(objects, depsgraph=None):
    """The names of the objects among `objects` that give at least one face to render."""
    depsgraph = depsgraph or bpy.context.evaluated_depsgraph_get()
    found = set()

    def visit(evaluated, matrix, source, is_instance):
        if source not in found and _faces_of(evaluated) > 0:
            found.add(source)

    walk_geometry(objects, depsgraph, visit)
    return found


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
    """The temporary scene and everything made for it, held by name (see the module's note on
    undo); `remove()` deletes all of it."""

    def __init__(self, options):
        self.had_render_result = any(image.type == 'RENDER_RESULT' for image in bpy.data.images)
        scene = bpy.data.scenes.new(TEMPORARY_SCENE)
        self.scene_name = scene.name
        self.names = {"objects": [], "meshes": [], "cameras": [], "materials": []}
        self.camera_names = []
        self.original_materials = {}  # temporary mesh name -> its source material names
        self.borrowed = []  # names of the caller's meshes (FrozenSource): restored, not removed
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

    @staticmethod
    def _get(kind, name):
        item = getattr(bpy.data, kind).get(name)
        if item is None:
            raise JobError(f"MeshFormer's temporary {kind[:-1]} {name!r} was removed during the "
                           "render (by Undo?)",
                           "run it again and leave Undo alone until the views are rendered")
        return item

    @property
    def scene(self):
        return self._get("scenes", self.scene_name)

    def _link(self, obj):
        self.scene.collection.objects.link(obj)
        self.names["objects"].append(obj.name)

    def add_frozen_copy(self, evaluated, matrix_world, is_instance, depsgraph, meshes_by_key):
        """A mesh object frozen from the evaluated object `evaluated` as the user sees it now,
        at `matrix_world`. Instances of one mesh share one frozen mesh (`meshes_by_key`)."""
        key = evaluated.data.as_pointer() if evaluated.type == 'MESH' else None
        mesh_name = meshes_by_key.get(key) if key is not None else None
        if mesh_name is None:
            # An instance's geometry is only in the evaluated object the iterator hands out:
            # preserve_all_data_layers would evaluate the original again (the instancer's own,
            # often empty, mesh). What is kept without it is what rendering needs.
            mesh = bpy.data.meshes.new_from_object(evaluated, preserve_all_data_layers=False) \
                if is_instance else bpy.data.meshes.new_from_object(
                    evaluated, preserve_all_data_layers=True, depsgraph=depsgraph)
            mesh.name = f"MeshFormer frozen {evaluated.name}"
            self.names["meshes"].append(mesh.name)
            slots = [slot.material for slot in evaluated.material_slots]
            materials = []
            for index in range(max(1, len(mesh.materials))):
                material = slots[index] if index < len(slots) else None
                if material is None and index < len(mesh.materials):
                    material = mesh.materials[index]
                materials.append(material.name if material else None)
            self.original_materials[mesh.name] = materials
            mesh_name = mesh.name
            if key is not None:
                meshes_by_key[key] = mesh_name
        return self.add_source(FrozenSource(mesh_name, matrix_world, None))

    def add_source(self, source):
        """An object of the frozen mesh `source.mesh_name` at `source.matrix_world`."""
        mesh = self._get("meshes", source.mesh_name)
        if source.materials is not None:
            self.original_materials[mesh.name] = list(source.materials) or [None]
            self.borrowed.append(mesh.name)
        copy = bpy.data.objects.new(mesh.name, mesh)
        copy.matrix_world = Matrix(source.matrix_world)
        self._link(copy)
        return copy

    def add_light_copies(self, scene, depsgraph):
        for light in scene.objects:
            if light.type == 'LIGHT' and light.visible_get():
                copy = bpy.data.objects.new(f"MeshFormer light {light.name}", light.data)
                copy.matrix_world = light.evaluated_get(depsgraph).matrix_world.copy()
                self._link(copy)

    def add_camera(self, c2w, clip_start, clip_end, fov_x=None, ortho_scale=None):
        """A camera at `c2w` (4x4 nested lists): perspective with horizontal field of view
        `fov_x` (radians), or orthographic `ortho_scale` world units wide."""
        data = bpy.data.cameras.new("MeshFormer camera")
        data.sensor_fit = 'HORIZONTAL'
        if ortho_scale is None:
            data.angle_x = fov_x
        else:
            data.type, data.ortho_scale = 'ORTHO', ortho_scale
        data.clip_start, data.clip_end = clip_start, clip_end
        self.names["cameras"].append(data.name)
        camera = bpy.data.objects.new("MeshFormer camera", data)
        camera.matrix_world = Matrix(c2w)
        self._link(camera)
        self.camera_names.append(camera.name)
        return camera

    def cameras(self):
        return [self._get("objects", name) for name in self.camera_names]

    def use_materials(self, kind):
        """Give every frozen mesh its source materials (`kind` None) or their emission copies."""
        converted = {}
        for mesh_name, sources in self.original_materials.items():
            mesh = self._get("meshes", mesh_name)
            while len(mesh.materials) < len(sources):
                mesh.materials.append(None)
            for index, source_name in enumerate(sources):
                source = bpy.data.materials.get(source_name) if source_name else None
                if kind is None:
                    mesh.materials[index] = source
                    continue
                if source_name not in converted:
                    material = _emission_material(source, kind)
                    self.names["materials"].append(material.name)
                    converted[source_name] = material.name
                mesh.materials[index] = self._get("materials", converted[source_name])

    def remove(self):
        for name in self.borrowed:
            mesh = bpy.data.meshes.get(name)
            if mesh is not None:
                for index, material in enumerate(self.original_materials[name]):
                    if index < len(mesh.materials):
                        mesh.materials[index] = bpy.data.materials.get(material) \
                            if material else None
        scene = bpy.data.scenes.get(self.scene_name)
        if scene is not None:
            bpy.data.scenes.remove(scene)
        for kind in ("objects", "meshes", "cameras", "materials"):
            collection = getattr(bpy.data, kind)
            for name in self.names[kind]:
                item = collection.get(name)
                if item is not None:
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


def render_steps(objects, folder, options=None, sources=None):
    """Render the views (`options.view_count` of them) of `objects` (their evaluated surfaces,
    see `walk_geometry`), or of the caller's `sources` (FrozenSource list), into the view-set folder
    `folder`: a generator that yields (fraction done, message) after each image and returns a
    `RenderedViews`. Call `check_renderable` first: it gives the errors before anything starts."""
    options = options or RenderOptions()
    names = [obj.name for obj in objects or []]
    os.makedirs(folder, exist_ok=True)
    user_scene = bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    temporary = _TemporaryScene(options)
    try:
        if sources is None:
            meshes_by_key = {}
            walk_geometry([bpy.data.objects.get(name) for name in names], depsgraph,
                          lambda evaluated, matrix, source, is_instance:
                          temporary.add_frozen_copy(evaluated, matrix.copy(), is_instance,
                                                    depsgraph, meshes_by_key))
        else:
            for source in sources:
                temporary.add_source(source)
        copies = [temporary._get("objects", name) for name in temporary.names["objects"]]
        centre, radius = bounding_sphere(copies)
        distance = layout.framing(radius)
        projection = {"ortho_scale": layout.ortho_framing(radius)} \
            if options.camera == "ORTHOGRAPHIC" else {"fov_x": math.radians(layout.FOV_DEG)}
        for c2w in layout.view_cameras(options.view_count, distance, tuple(centre)):
            temporary.add_camera(c2w, 0.25 * radius, distance + 4.0 * radius, **projection)
        if options.lighting == "SCENE":
            temporary.add_light_copies(user_scene, depsgraph)
            temporary.scene.world = user_scene.world
        passes = [("rgb", "colour" if options.lighting == "FLAT" else None, 'Standard', '8'),
                  ("normal", "normal", 'Raw', '16')]
        total, done = len(passes) * options.view_count, 0
        for prefix, material_kind, view_transform, depth in passes:
            temporary.use_materials(material_kind)
            for index in range(options.view_count):
                scene = temporary.scene  # looked up again after every step
                scene.cycles.max_bounces = 0 if material_kind else 12
                scene.view_settings.view_transform = view_transform
                scene.render.image_settings.color_depth = depth
                scene.camera = temporary.cameras()[index]
                scene.render.filepath = os.path.join(folder, f"{prefix}_{index:02d}.png")
                _render_still(scene, scene.render.filepath)
                done += 1
                yield done / total, f"{prefix} view {index + 1} of {options.view_count}"
        scene = temporary.scene
        scene.view_layers[0].update()
        cameras = temporary.cameras()
        intrinsics = {"camera_model": "ORTHOGRAPHIC", "ortho_scale": cameras[0].data.ortho_scale} \
            if options.camera == "ORTHOGRAPHIC" else {"camera_angle_x": cameras[0].data.angle_x}
        transforms = {
            **intrinsics,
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
    return RenderedViews(transforms, tuple(float(c) for c in centre), radius)


def render_in_progress():
    """Whether a render's temporary scene exists (a render is between two of its steps)."""
    return any(scene.name.split(".")[0] == TEMPORARY_SCENE for scene in bpy.data.scenes)


def check_renderable(objects):
    """The objects among `objects` that give a surface to render (their names, in order); a
    `JobError` that says what the selection holds when none does."""
    objects = [obj for obj in objects or [] if obj is not None]
    found = surface_sources(objects)
    chosen = [obj for obj in objects if obj.name in found
              or (obj.type == 'META' and _metaball_basis(obj).name in found)]
    if not chosen:
        held = ", ".join(f"{obj.name} ({obj.type.lower()})" for obj in objects[:4])
        what = f"the selection ({held}{', ...' if len(objects) > 4 else ''}) has no surface" \
            if objects else "nothing is selected"
        raise JobError(f"Nothing to reconstruct: {what}",
                       "select objects with faces: meshes, curves with depth or extrusion, "
                       "text, metaballs, surfaces, or instances of them (or choose a view-set "
                       "folder as input)")
    return chosen


def render_views(objects, folder, **options):
    """Render the view set of `objects` into `folder` and return its transforms dict (blocking)."""
    steps = render_steps(check_renderable(objects), folder, RenderOptions(**options))
    while True:
        try:
            next(steps)
        except StopIteration as stop:
            return stop.value.transforms
