"""`./run demo`: render an embedded demo object, reconstruct it, write the GLB and a preview.

    python -m meshformer_core.demo [OUT_DIR]      (default out/demo)

The object is an upright torus with colour stripes: the masks give its outline and hole, the
normal maps its round cross-section, the colours a texture to bake.
"""

import os
import sys
import time

import numpy as np

from meshformer_core import pipeline, preview, render
from meshformer_core.geometry.cameras import rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.shared import layout, protocol


def striped_torus(major: float = 0.32, minor: float = 0.13, rings: int = 96,
                  sides: int = 48) -> Mesh:
    """An upright torus (its hole along world Y) with six colour stripes around the ring, as
    vertex colours; fits in the radius-0.5 sphere."""
    u = np.linspace(0, 2 * np.pi, rings, endpoint=False)[:, None]
    v = np.linspace(0, 2 * np.pi, sides, endpoint=False)[None, :]
    x = (major + minor * np.cos(v)) * np.cos(u)
    z = (major + minor * np.cos(v)) * np.sin(u)
    y = minor * np.sin(v) * np.ones_like(u)
    vertices = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(sides), indexing="ij")
    a, b = i * sides + j, ((i + 1) % rings) * sides + j
    c, d = ((i + 1) % rings) * sides + (j + 1) % sides, i * sides + (j + 1) % sides
    faces = np.concatenate([np.stack([a, d, b], -1).reshape(-1, 3),
                            np.stack([b, d, c], -1).reshape(-1, 3)])
    palette = np.array([[0.85, 0.2, 0.15], [0.95, 0.75, 0.2], [0.2, 0.6, 0.3],
                        [0.15, 0.4, 0.8], [0.55, 0.25, 0.65], [0.9, 0.9, 0.85]], np.float32)
    stripe = (np.repeat(np.arange(rings), sides) * 6) // rings
    return Mesh(vertices, faces, vertex_colors=palette[stripe])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out_dir = argv[0] if argv else os.path.join("out", "demo")
    started = time.perf_counter()
    cameras = rig(layout.standard_cameras(), layout.RESOLUTION, layout.RESOLUTION,
                  fov_x=np.radians(layout.FOV_DEG))
    views = render.render_view_set(striped_torus(), cameras)
    outputs = pipeline.reconstruct(views, out_dir, pipeline.Options(),
                                   protocol.Reporter("bar"))
    picture = os.path.join(out_dir, "preview.png")
    from meshformer_core.formats import mesh_io
    preview.preview(mesh_io.load_mesh(outputs["glb"]), picture)
    print(f"wrote {outputs['glb']} and {os.path.abspath(picture)} "
          f"in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
