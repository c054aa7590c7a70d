"""Geometry primitives every stage shares: the mesh type, cameras, the rasteriser, image sampling,
mesh operations and dual marching cubes. Knows no file format and no engine."""
