"""The panel's options (saved with the scene) and the running job's status (on the window
manager: never saved), and their translation into the workflow's options."""

import bpy

from . import workflow

INPUT_SOURCES = (
    ('SELECTED', "Selected Objects", "Render six views of the selected objects"),
    ('VIEW_SET', "View Set Folder", "A folder with transforms.json (DESIGN.md's format)"),
    ('ZERO123PP', "Zero123++ Images", "A Zero123++ v1.2 RGB grid and normal grid"),
)


class MeshFormerSettings(bpy.types.PropertyGroup):
    input_source: bpy.props.EnumProperty(name="Input", items=INPUT_SOURCES, default='SELECTED')
    view_set_folder: bpy.props.StringProperty(name="View Set", subtype='DIR_PATH')
    zero123pp_rgb: bpy.props.StringProperty(name="RGB Grid", subtype='FILE_PATH')
    zero123pp_normal: bpy.props.StringProperty(name="Normal Grid", subtype='FILE_PATH')

    resolution: bpy.props.IntProperty(name="Resolution", default=320, min=32, soft_max=1024,
                                      description="Width and height of each rendered view")
    samples: bpy.props.IntProperty(name="Samples", default=16, min=1, soft_max=256,
                                   description="Cycles samples per view")
    lighting: bpy.props.EnumProperty(
        name="Lighting", default='FLAT',
        items=(('FLAT', "Flat Albedo", "Each material's base colour, unlit"),
               ('SCENE', "Scene Lights", "The scene's own lights and world")))

    preset: bpy.props.EnumProperty(
        name="Preset", default='default',
        items=tuple((name, name.title(), f"The core's {name} preset")
                    for name in workflow.PRESETS))
    engine: bpy.props.EnumProperty(
        name="Engine", default='fit',
        items=(('fit', "Fit", "Fit the representation to the views (needs no weights)"),
               ('network', "Network", "The trained feed-forward model (needs weights)"),
               ('network+fit', "Network + Fit",
                "The trained model's mesh, enhanced towards the views' own normal maps (needs weights)")))
    texture_size: bpy.props.EnumProperty(
        name="Texture Size", default='1024',
        items=tuple((str(size), str(size), f"{size} x {size} pixel textures")
                    for size in (256, 512, 1024, 2048, 4096)))
    enhance: bpy.props.BoolProperty(name="Enhance Geometry", default=True,
                                    description="Normal-guided geometry enhancement")
    enhance_strength: bpy.props.FloatProperty(
        name="Strength", default=0.9, min=0.01, max=0.99, subtype='FACTOR',
        description="Weight of the normals against the positions")
    pack_images: bpy.props.BoolProperty(
        name="Pack Images", default=True,
        description="Pack the textures into the .blend; off: keep them as files in the job "
                    "folder")

    enhance_iterations: bpy.props.IntProperty(name="Iterations", default=3, min=1, max=20)
    enhance_subdivide: bpy.props.IntProperty(
        name="Subdivide First", default=0, min=0, max=3,
        description="Midpoint subdivisions before enhancing (new geometry, UVs dropped)")
    enhance_in_place: bpy.props.BoolProperty(
        name="In Place", default=True,
        description="Write the enhanced geometry back into the object; off: make a copy")

    def generate_options(self):
        return workflow.GenerateOptions(
            resolution=self.resolution, samples=self.samples, lighting=self.lighting,
            preset=self.preset, engine=self.engine, texture_size=int(self.texture_size),
            enhance=self.enhance, enhance_strength=self.enhance_strength,
            pack_images=self.pack_images)

    def enhance_options(self):
        return workflow.EnhanceOptions(
            strength=self.enhance_strength, iterations=self.enhance_iterations,
            subdivide=self.enhance_subdivide, in_place=self.enhance_in_place,
            resolution=self.resolution, samples=self.samples)


class MeshFormerStatus(bpy.types.PropertyGroup):
    running: bpy.props.BoolProperty(name="Running")
    cancel_requested: bpy.props.BoolProperty(name="Cancel Requested")
    stage: bpy.props.StringProperty(name="Stage")
    message: bpy.props.StringProperty(name="Message")
    progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype='FACTOR')
    last_result: bpy.props.StringProperty(name="Last Result")

    def show(self, progress):
        self.stage, self.progress, self.message = progress.stage, progress.fraction, \
            progress.message


CLASSES = (MeshFormerSettings, MeshFormerStatus)


def register_properties():
    bpy.types.Scene.meshformer = bpy.props.PointerProperty(type=MeshFormerSettings)
    bpy.types.WindowManager.meshformer_status = bpy.props.PointerProperty(type=MeshFormerStatus)


def unregister_properties():
    del bpy.types.WindowManager.meshformer_status
    del bpy.types.Scene.meshformer
