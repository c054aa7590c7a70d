"""The `fit` engine: the paper's representation fitted to the given views at inference time
(coarse hull -> sparse fine grid -> fitted SDF -> dual marching cubes -> enhancement).

One job per module: config (every tunable, the presets), coarse (the visual hull), grid (the
sparse fine grid and extraction on it), depth (normals to depth maps), fusion (depth maps into
the SDF, coverage restored), silhouettes (outlines onto the masks), engine (the driver)."""
