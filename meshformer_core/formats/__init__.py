"""Files read and written by the core; knows no engine.

One module per format: `png` (image headers, the 16-bit decoder, the encoder), `viewset` (ViewSet,
transforms.json folders), `zero123pp` (grid images -> ViewSet), `gltf` (the GLB writer), `obj`
(OBJ + MTL), `ply`, `mesh_io` (load_mesh / save_mesh by extension), `output` (the job's output
folder and report.json) and `atomic`, the one atomic writer every writer of the core goes through.

Axis conventions (shared/axes.py holds the numbers). The world is Blender's: Z up, -Y forward.
Each format is read and written in the convention Blender's importer and exporter default to, so
that a file the core writes imports in place and a file Blender exports at its defaults reads in
place:

| format | read | written | up axis in the file | world (x, y, z) is stored as | Blender default |
|---|---|---|---|---|---|
| glTF / GLB | yes | yes (GLB) | +Y | (x, z, -y) | glTF importer / exporter: +Y up |
| OBJ (+ MTL) | yes | yes | +Y | (x, z, -y) | wm.obj_import / obj_export: forward -Z, up Y |
| PLY | yes | yes | +Z | (x, y, z) | wm.ply_import / ply_export: forward Y, up Z |
| STL | yes | no | +Z | (x, y, z) | wm.stl_import / stl_export: forward Y, up Z |
| OFF | yes | no | +Z | (x, y, z) | (no Blender importer; Z up as written by most tools) |
| view set | yes | yes | +Z (world) | transform_matrix camera-to-world in the world | - |

Normals turn with the positions. Colours: glTF's COLOR_0 and baseColorFactor are linear, OBJ, PLY
and every texture sRGB.
"""

GENERATOR = "MeshFormer for Blender"  # the writer's name in the files (glTF asset, OBJ, MTL, PLY)
ROUGHNESS = 0.8  # PBR roughness of the one material written (glTF, MTL Pr)
