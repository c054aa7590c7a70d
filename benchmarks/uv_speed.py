"""UV unwrap and normal-map bake time of a large mesh, with and without the face budget
(docs/decisions.md, "Sixth session: face budget and UV speed").

    .venv/bin/python benchmarks/uv_speed.py [--subdivisions 6] [--budgets 20000,5000] [--full]

A bumpy icosphere (subdivisions 6: 81,920 faces) is decimated to each budget, unwrapped with
texture/uv.py and given a 1024 normal map baked from the full surface; wall and CPU seconds of each
step are printed. --full also unwraps the full mesh (minutes at 82k faces).
"""

import argparse
import os
import sys
import time

import numpy as np
import trimesh

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from meshformer_core.geometry import decimate  # noqa: E402
from meshformer_core.geometry.mesh import Mesh  # noqa: E402
from meshformer_core.texture import bake, uv  # noqa: E402


def clock(label, step):
    wall, cpu = time.perf_counter(), time.process_time()
    result = step()
    print(f"{label}: wall {time.perf_counter() - wall:.2f} s, cpu {time.process_time() - cpu:.2f} s",
          flush=True)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--subdivisions", type=int, default=6)
    parser.add_argument("--budgets", default="20000,5000")
    parser.add_argument("--full", action="store_true")
    args = parser.parse_args(argv)
    sphere = trimesh.creation.icosphere(subdivisions=args.subdivisions)
    v = sphere.vertices
    vertices = 0.4 * v * (1 + 0.01 * np.sin(7 * v[:, :1]) * np.cos(5 * v[:, 1:2]))
    faces = np.asarray(sphere.faces)
    print(f"{len(faces)} faces")
    source = clock("source normals", lambda: decimate.SourceNormals(vertices, faces))
    if args.full:
        clock(f"unwrap {len(faces)}", lambda: uv.unwrap(vertices, faces))
    for budget in (int(b) for b in args.budgets.split(",")):
        dv, df = clock(f"decimate -> {budget}", lambda: decimate.decimate(vertices, faces, budget))
        uv_vertices, uv_faces, uvs, _ = clock(f"unwrap {len(df)}", lambda: uv.unwrap(dv, df))
        mesh = Mesh(uv_vertices, uv_faces, uv=uvs)
        clock("normal map 1024 from the full surface",
              lambda: bake.bake_normal_map(mesh, size=1024, normal_fn=source))
    return 0


if __name__ == "__main__":
    sys.exit(main())
