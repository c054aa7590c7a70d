"""Development benchmark of the `fit` engine's geometry (not a test: it reads ../shared data).

Each mesh of MESH_DIR (default ../shared/data/meshes) is normalised into a sphere of radius 0.5
at the origin, rendered in the six standard views with the core's rasteriser (320x320, 30 degree
FOV), reconstructed by `fit.engine.fit_geometry`, and scored (metrics.evaluate, geometry only) for the
visual hull and the fitted mesh. Prints one table; usage:
`python benchmarks/fit_dev.py [--preset default] [--meshes cow,teapot] [MESH_DIR]`.
"""

import argparse
import os
import sys
import time

import numpy as np

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO_ROOT)  # run as a script from anywhere

from meshformer_core.fit import config as fit_config  # noqa: E402
from meshformer_core.fit import engine as fit_engine  # noqa: E402
from meshformer_core.formats.mesh_io import load_mesh  # noqa: E402
from meshformer_core.geometry.mesh import Mesh  # noqa: E402
from meshformer_core.metrics import evaluate  # noqa: E402
from meshformer_core.geometry.cameras import standard_rig  # noqa: E402
from meshformer_core.render import render_view_set  # noqa: E402
from meshformer_core.shared import layout  # noqa: E402

DEFAULT_DIR = os.path.join(REPO_ROOT, "..", "shared", "data", "meshes")


def normalised(mesh: Mesh) -> Mesh:
    """The mesh moved and scaled into a bounding sphere of radius 0.5 around its box centre."""
    centre = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2.0
    radius = np.linalg.norm(mesh.vertices - centre, axis=1).max()
    return mesh.copy(vertices=(mesh.vertices - centre) * (0.5 / radius))


def run_one(path: str, preset: str) -> dict:
    gt = normalised(load_mesh(path))
    views = render_view_set(gt, standard_rig(layout.RESOLUTION))
    start = time.perf_counter()
    out = fit_engine.fit_geometry(views, fit_config.preset(preset))
    seconds = time.perf_counter() - start
    hull = evaluate(Mesh(*fit_engine.hull_surface(views, fit_config.preset(preset))), gt,
                    colour=False)
    fitted = evaluate(Mesh(out.vertices, out.faces), gt, colour=False)
    return dict(hull=hull, fitted=fitted, seconds=seconds, timings=out.timings,
                vertices=len(out.vertices))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mesh_dir", nargs="?", default=DEFAULT_DIR)
    parser.add_argument("--preset", default="default", choices=sorted(fit_config.PRESETS))
    parser.add_argument("--meshes", default="cow,teapot,fandisk,suzanne,spot")
    args = parser.parse_args()
    print(f"preset {args.preset}; F@0.05 / Chamfer / share of normals within 10 degrees")
    print(f"{'mesh':<9}{'hull F':>8}{'hull CD':>9}{'hull N10':>9}{'F':>8}{'CD':>8}{'N10':>7}"
          f"{'verts':>8}{'s':>7}  stages")
    rows = []
    for name in args.meshes.split(","):
        r = run_one(os.path.join(args.mesh_dir, name + ".obj"), args.preset)
        rows.append(r)
        h, f = r["hull"], r["fitted"]
        stages = " ".join(f"{k}={v:.1f}" for k, v in r["timings"].items())
        print(f"{name:<9}{h['fscore']:>8.3f}{h['chamfer']:>9.4f}{h['normal_acc_10']:>9.3f}"
              f"{f['fscore']:>8.3f}{f['chamfer']:>8.4f}{f['normal_acc_10']:>7.3f}"
              f"{r['vertices']:>8}{r['seconds']:>7.1f}  {stages}", flush=True)
    mean = {k: np.mean([r["fitted"][k] for r in rows]) for k in ("fscore", "chamfer", "normal_acc_10")}
    hull = {k: np.mean([r["hull"][k] for r in rows]) for k in ("fscore", "chamfer", "normal_acc_10")}
    print(f"{'mean':<9}{hull['fscore']:>8.3f}{hull['chamfer']:>9.4f}{hull['normal_acc_10']:>9.3f}"
          f"{mean['fscore']:>8.3f}{mean['chamfer']:>8.4f}{mean['normal_acc_10']:>7.3f}"
          f"{'':>8}{np.mean([r['seconds'] for r in rows]):>7.1f}")


if __name__ == "__main__":
    main()
