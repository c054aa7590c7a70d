"""The panel's options (saved with the scene) and the running job's status (on the window
manager: never saved), and their translation into the workflow's options."""

import bpy

from ..meshformer_core.shared import options as defaults
from . import workflow

INPUT_SOURCES = (
    ('SELECTED', "Selected Objects", "Render views of the selected objects: meshes, curves, "
     "text, metaballs, surfaces and instances of them, as they look now"),
    ('VIEW_SET', "View Set Folder", "A folder with transforms.json (DESIGN.md's format)"),
    ('GENERATOR', "Generator Output", "The output files of a multi-view generator: "
     + ", ".join(files.title for files in defaults.LAYOUT_FILES.values())),
)
LAYOUT_ITEMS = tuple((name, files.title, f"{files.title}'s own output "
                      + ("folder" if files.folder else "images"))
                     for name, files in defaults.LAYOUT_FILES.items())


class MeshFormerSettings(bpy.types.PropertyGroup):
    input_source: bpy.props.EnumProperty(name="Input", items=INPUT_SOURCES, default='SELECTED',
                                         description="What the reconstruction starts from")
    view_set_folder: bpy.props.StringProperty(
        name="View Set", subtype='DIR_PATH',
        description="Folder with transforms.json and its images (RGB, optional normal maps)")
    generator_layout: bpy.props.EnumProperty(
        name="Generator", items=LAYOUT_ITEMS, default="zero123pp",
        description="Which generator wrote the files: its views, cameras and normal maps are "
                    "read in its own convention (docs/ARCHITECTURE.md, 'Generator layouts')")
    generator_folder: bpy.props.StringProperty(
        name="Scene Folder", subtype='DIR_PATH',
        description="The generator's output folder of one object (e.g. Wonder3D's "
                    "outputs/cropsize-192-cfg1.0/owl)")
    generator_colour: bpy.props.StringProperty(
        name="Colour Grid", subtype='FILE_PATH',
        description="The generator's image of all colour views in one grid")
    generator_normals: bpy.props.StringProperty(
        name="Normal Grid", subtype='FILE_PATH',
        description="The generator's image of all normal views in the same grid")
    generator_ortho_scale: bpy.props.FloatProperty(
        name="Ortho Scale", default=0.0, min=0.0, soft_max=4.0,
        description="World units across one orthographic view; 0: the generator's own "
                    "(e.g. 256 / crop_size for Wonder3D)")
    views: bpy.props.EnumProperty(
        name="Views", default='6',
        description="How many views of the selection are rendered; more views see more of "
                    "hollows, openings, tops and undersides, and take longer",
        items=(('6', "6", "The paper's layout (Zero123++ v1.2): six views around the object"),
               ('12', "12", "Six more, between them and higher and lower"),
               ('24', "24", "Twelve more again, on three rings; for open and hollow shapes")))
    camera: bpy.props.EnumProperty(
        name="Camera", default='PERSPECTIVE',
        description="Projection of the rendered views",
        items=(('PERSPECTIVE', "Perspective", "30 degree field of view, as Zero123++ renders"),
               ('ORTHOGRAPHIC', "Orthographic", "Parallel views, as Wonder3D, Era3D and other "
                "orthographic generators render; no foreshortening of deep objects")))

    resolution: bpy.props.IntProperty(name="Resolution", default=defaults.RESOLUTION, min=32,
                                      soft_max=1024,
                                      description="Width and height of each rendered view")
    samples: bpy.props.IntProperty(name="Samples", default=defaults.SAMPLES, min=1, soft_max=256,
                                   description="Cycles samples per view")
    lighting: bpy.props.EnumProperty(
        name="Lighting", default='FLAT',
        description="How the colour views are lit (the core wants unlit base colour)",
        items=(('FLAT', "Flat Albedo", "Each material's base colour, unlit"),
               ('SCENE', "Scene Lights", "The scene's own lights and world")))

    preset: bpy.props.EnumProperty(
        name="Preset", default=defaults.DEFAULT_PRESET,
        description="Speed against detail of the reconstruction (fast, default, high)",
        items=tuple((name, name.title(), f"The core's {name} preset")
                    for name in defaults.PRESETS))
    engine: bpy.props.EnumProperty(
        name="Engine", default=defaults.DEFAULT_ENGINE,
        description="How the mesh is made from the views",
        items=(('fit', "Fit", "Fit the representation to the views (needs no weights)"),
               ('network', "Network", "The trained feed-forward model (needs weights)"),
               ('network+fit', "Network + Fit",
                "The trained model's mesh, enhanced towards the views' own normal maps (needs weights)")))
    texture_size: bpy.props.EnumProperty(
        name="Texture Size", default=str(defaults.TEXTURE_SIZE),
        description="Width and height of the baked colour and normal maps",
        items=tuple((str(size), str(size), f"{size} x {size} pixel textures")
                    for size in defaults.TEXTURE_SIZES))
    enhance: bpy.props.BoolProperty(name="Enhance Geometry", default=True,
                                    description="Normal-guided geometry enhancement")
    enhance_strength: bpy.props.FloatProperty(
        name="Strength", default=defaults.ENHANCE_STRENGTH, min=0.01, max=0.99, subtype='FACTOR',
        description="Weight of the normals against the positions")
    pack_images: bpy.props.BoolProperty(
        name="Pack Images", default=True,
        description="Pack the textures into the .blend; off: keep them as files in the job "
                    "folder")
    hide_source: bpy.props.BoolProperty(
        name="Hide Source", default=True,
        description="Hide the source objects once the result is in (Undo brings them back "
                    "and removes the result in one step)")
    one_per_object: bpy.props.BoolProperty(
        name="One Result per Object", default=False,
        description="Reconstruct each selected object on its own (one result each) instead of "
                    "the whole selection as one")

    enhance_iterations: bpy.props.IntProperty(
        name="Iterations", default=3, min=1, max=20,
        description="Most solves of the enhancement (it stops earlier once the surface holds "
                    "still)")
    enhance_subdivide: bpy.props.IntProperty(
        name="Subdivide First", default=0, min=0, max=3,
        description="Midpoint subdivisions before enhancing (new geometry, UVs dropped)")
    enhance_in_place: bpy.props.BoolProperty(
        name="In Place", default=True,
        description="Write the enhanced geometry back into the object; off: make a copy")
    enhance_modifiers: bpy.props.EnumProperty(
        name="Modifiers", default='BASE',
        description="What Enhance works on when the object has modifiers",
        items=(('BASE', "Base Mesh", "Enhance the object's own mesh (the active shape key's "
                "shape, or the basis); its modifiers are left out of the views and stay on top"),
               ('EVALUATED', "Modifier Result", "Enhance the result of the modifiers (and shape "
                "keys) as you see it, into a new object <name>_enhanced")))

    def generate_options(self):
        return workflow.GenerateOptions(
            resolution=self.resolution, samples=self.samples, lighting=self.lighting,
            preset=self.preset, engine=self.engine, texture_size=int(self.texture_size),
            enhance=self.enhance, enhance_strength=self.enhance_strength,
            pack_images=self.pack_images, view_count=int(self.views), camera=self.camera,
            hide_source=self.hide_source, preview=True)

    def generator_input(self):
        """The chosen generator output as a workflow.GeneratorInput (absolute paths; the
        normal grid left out when none is picked)."""
        files = defaults.LAYOUT_FILES[self.generator_layout]
        picked = [self.generator_folder] if files.folder else \
            [self.generator_colour, self.generator_normals if files.normals != "none" else ""]
        return workflow.GeneratorInput(
            self.generator_layout, tuple(bpy.path.abspath(path) for path in picked if path),
            self.generator_ortho_scale if files.orthographic else 0.0)

    def enhance_options(self):
        return workflow.EnhanceOptions(
            strength=self.enhance_strength, iterations=self.enhance_iterations,
            subdivide=self.enhance_subdivide, in_place=self.enhance_in_place,
            modifiers=self.enhance_modifiers, resolution=self.resolution, samples=self.samples,
            view_count=int(self.views))


class MeshFormerStatus(bpy.types.PropertyGroup):
    running: bpy.props.BoolProperty(name="Running", description="A MeshFormer job is running")
    cancel_requested: bpy.props.BoolProperty(name="Cancel Requested",
                                             description="Cancel was pressed")
    stage: bpy.props.StringProperty(name="Stage", description="The running job's stage")
    message: bpy.props.StringProperty(name="Message", description="What the job does now")
    progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype='FACTOR',
                                      description="Share of the running job done")
    last_result: bpy.props.StringProperty(name="Last Result",
                                          description="The last run's result and timings")
    last_report: bpy.props.StringProperty(
        name="Last Report", description="The last run's full report (timings, warnings, "
                                        "counts), as JSON")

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
