"""MeshFormer core: view sets in, enhanced UV-textured meshes out. Never imports bpy.

Only `protocol`, `layout` and `errors` are stdlib-only (the add-on imports them); everything else
needs numpy / scipy / torch.
"""

__version__ = "0.1.0"
