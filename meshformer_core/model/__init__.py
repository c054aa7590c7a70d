"""The MeshFormer network (issue 4): configs, parts, and `build_model`."""
