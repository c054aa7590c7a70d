"""Up axes of the mesh files the core and the add-on exchange (the full table with the reasons:
meshformer_core/formats/__init__.py).

The world is Blender's: Z up, -Y forward, metres. A Y-up file (glTF, OBJ) stores a world point
(x, y, z) as (x, z, -y): what Blender's glTF exporter and its OBJ exporter at their defaults
(forward -Z, up Y) write and what their importers undo. Z-up files (PLY, STL, OFF) store world
coordinates as they are, as Blender's PLY and STL importers and exporters default.
"""

# file = WORLD_TO_Y_UP @ world, world = transpose(WORLD_TO_Y_UP) @ file (a rotation).
WORLD_TO_Y_UP = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))
UP_AXIS = {".glb": "Y", ".gltf": "Y", ".obj": "Y", ".ply": "Z", ".stl": "Z", ".off": "Z"}


def is_y_up(extension: str) -> bool:
    """Whether files with `extension` (".obj", case-insensitive) store Y up; KeyError if the
    extension is not a mesh format of UP_AXIS."""
    return UP_AXIS[extension.lower()] == "Y"
