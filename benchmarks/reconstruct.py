"""The reconstruction benchmark of issues 2 and 11: every mesh of ../shared/data/meshes, normalised
into a sphere of radius 0.5, rendered with Blender (bpy, Cycles) in the six standard views at
320x320, reconstructed by `meshformer reconstruct` (each preset, several runs), scored with
DESIGN.md's metrics against the normalised source; the visual hull (with our texturing) beside it.
Each mesh also runs on the same views with the faults of a 2D generator (benchmarks/faults.py,
seeded; its parameters are printed under the table), and with --target-faces N under that face
budget too.

    .venv/bin/python benchmarks/reconstruct.py [--presets fast,default] [--runs 3] [--only cow]
        [--no-faults] [--target-faces 5000] [--orthographic]

With --orthographic the views are those of an orthographic generator (issue 14): six Blender
ORTHO cameras, ortho_scale 1.35, elevation 0, azimuths 0, 45, 90, 180, 270, 315, camera-space
normals (blender_views.py --orthographic); results go to benchmarks/results/orthographic/.

Prints a markdown table (also written to benchmarks/results/table.md). Views are cached in
benchmarks/results/NAME/views and NAME/views_faults (delete the folder to re-render; the
faulty copy is made anew when --fault-seed or the fault model changes). The last
two columns are the shading normal PSNR (metrics.shading_normal_scores: the mesh's own normals /
with its normal map, on the mask union) and the face count.
"""

import argparse
import dataclasses
import json
import os
import shutil
import statistics
import subprocess
import sys
import time

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import faults  # noqa: E402  (benchmarks/faults.py, beside this file)
from meshformer_core import metrics
from meshformer_core.fit import config as fit_config
from meshformer_core.fit import engine as fit_engine
from meshformer_core.formats import mesh_io
from meshformer_core.formats import viewset as views_io  # noqa: E402
from meshformer_core.geometry.mesh import Mesh, normalized_to_sphere  # noqa: E402
from meshformer_core.texture import bake, uv

DEFAULT_MESHES = os.path.join(ROOT, "..", "shared", "data", "meshes")
RESULTS = os.path.join(ROOT, "benchmarks", "results")
PYTHON = sys.executable


def procedural_colours(points: np.ndarray) -> np.ndarray:
    """(n, 3) float32 sRGB colours: smooth bands over the normalised object, one frequency and
    direction per channel (low enough for vertex colours to hold them)."""
    directions = np.array([[1.0, 0.3, 0.2], [-0.2, 1.0, 0.5], [0.3, -0.4, 1.0]])
    phase = np.array([0.0, 2.0, 4.0])
    colours = 0.5 + 0.35 * np.sin(2 * np.pi * 1.2 * points @ directions.T + phase)
    return colours.astype(np.float32)


def ground_truth(path: str) -> Mesh:
    """The source mesh as load_mesh reads it (OBJ is Y up, turned into the world's Z up as
    Blender's OBJ importer does), normalised, coloured: NAME_texture.png beside NAME.obj through
    the file's UVs (spot), else `procedural_colours`."""
    mesh = normalized_to_sphere(mesh_io.load_mesh(path))
    texture = os.path.splitext(path)[0] + "_texture.png"
    if mesh.uv is not None and os.path.isfile(texture):
        mesh.albedo = np.asarray(Image.open(texture).convert("RGB"))
    else:
        mesh = mesh.copy(uv=None, albedo=None, normal_map=None,
                         vertex_colors=procedural_colours(mesh.vertices))
    return mesh


def save_gt(mesh: Mesh, path: str) -> None:
    arrays = dict(vertices=mesh.vertices, faces=mesh.faces)
    if mesh.albedo is not None:
        arrays.update(uv=mesh.uv, albedo=mesh.albedo)
    else:
        arrays.update(vertex_colors=mesh.vertex_colors)
    np.savez(path, **arrays)


def render_views(gt_path: str, views_dir: str, orthographic=False) -> float:
    if os.path.isfile(os.path.join(views_dir, "transforms.json")):
        return 0.0
    start = time.perf_counter()
    subprocess.run([PYTHON, os.path.join(ROOT, "benchmarks", "blender_views.py"), gt_path,
                    views_dir] + (["--orthographic"] if orthographic else []), check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def run_core(views_dir: str, out_dir: str, preset: str, target_faces: int = 0) -> tuple:
    """(wall seconds, peak resident memory in GB) of one `meshformer reconstruct` process."""
    start = time.perf_counter()
    process = subprocess.Popen([PYTHON, "-m", "meshformer_core", "reconstruct", views_dir, "-o",
                                out_dir, "--preset", preset, "--progress", "quiet",
                                "--target-faces", str(target_faces)], cwd=ROOT)
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise RuntimeError(f"reconstruct failed on {views_dir} (exit {process.returncode})")
    return time.perf_counter() - start, usage.ru_maxrss / 1024 ** 2


def hull_mesh(views) -> Mesh:
    """The visual hull's surface, unwrapped and textured exactly like the full result."""
    vertices, faces, uvs, _ = uv.unwrap(*fit_engine.hull_surface(views, fit_config.FAST))
    mesh = Mesh(vertices, faces, uv=uvs)
    mesh.albedo = bake.bake_albedo(mesh, views, size=1024)
    return mesh


def score(pred: Mesh, gt: Mesh) -> dict:
    return metrics.evaluate(pred, gt, samples=100_000, seed=0, colour=True)


def row(name, method, scores, seconds=None, memory=None) -> str:
    time_text = f"{statistics.median(seconds):.1f}" if seconds else "-"
    spread = f" ({min(seconds):.1f}-{max(seconds):.1f})" if seconds and len(seconds) > 1 else ""
    return (f"| {name} | {method} | {scores['fscore']:.3f} | {scores['chamfer']:.4f} | "
            f"{scores['normal_acc_5']:.2f} / {scores['normal_acc_10']:.2f} / "
            f"{scores['normal_acc_15']:.2f} | {scores['psnr']:.2f} | {time_text}{spread} | "
            f"{f'{max(memory):.2f}' if memory else '-'} | "
            f"{scores['normal_psnr_geometry']:.2f} / {scores['normal_psnr_map']:.2f} | "
            f"{scores['faces']} |")


def faulty_views(views_dir: str, out_dir: str, model) -> None:
    """The generator-fault copy of a view set, cached like the clean views but per fault model:
    out_dir/faults.json holds the parameters (the seed among them) it was made with, and a copy
    made with others (or none recorded) is made anew."""
    stamp = os.path.join(out_dir, "faults.json")
    wanted = dataclasses.asdict(model)
    if os.path.isfile(stamp):
        with open(stamp) as stream:
            if json.load(stream) == wanted:
                return
    shutil.rmtree(out_dir, ignore_errors=True)
    faults.fault_view_set(views_dir, out_dir, model)
    with open(stamp, "w") as stream:
        json.dump(wanted, stream, indent=1)


MEAN_KEYS = ("fscore", "chamfer", "normal_acc_5", "normal_acc_10", "normal_acc_15", "psnr",
             "normal_psnr_geometry", "normal_psnr_map")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", default=DEFAULT_MESHES)
    parser.add_argument("--presets", default="fast,default")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--only", default="", help="comma-separated mesh names")
    parser.add_argument("--no-hull", action="store_true")
    parser.add_argument("--no-faults", action="store_true",
                        help="skip the runs on views with a 2D generator's faults")
    parser.add_argument("--target-faces", type=int, default=0,
                        help="also run each preset on the clean views under this face budget")
    parser.add_argument("--fault-seed", type=int, default=0)
    parser.add_argument("--orthographic", action="store_true",
                        help="six orthographic views with camera-space normals (module docstring)")
    args = parser.parse_args(argv)
    results = os.path.join(RESULTS, "orthographic") if args.orthographic else RESULTS
    names = sorted(os.path.splitext(f)[0] for f in os.listdir(args.meshes) if f.endswith(".obj"))
    if args.only:
        names = [n for n in names if n in args.only.split(",")]
    presets = args.presets.split(",")
    model = faults.Faults(seed=args.fault_seed)
    lines = ["| mesh | method | F@0.05 | Chamfer | normal acc 5/10/15 deg | PSNR dB | "
             "wall s (median, range) | peak GB | normal PSNR geometry / map dB | faces |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    summary = {}

    def record(name, method, scores, mesh, seconds=None, memory=None):
        scores["faces"] = int(len(mesh.faces))
        if seconds:
            scores.update(seconds=seconds, peak_gb=max(memory))
        summary.setdefault(method, []).append(scores)
        label = method.replace("hull", "visual hull", 1) if method.startswith("hull") else method
        lines.append(row(name, label, scores, seconds, memory))
        print(lines[-1], file=sys.stderr)

    for name in names:
        folder = os.path.join(results, name)
        os.makedirs(folder, exist_ok=True)
        gt = ground_truth(os.path.join(args.meshes, name + ".obj"))
        gt_path = os.path.join(folder, "gt.npz")
        save_gt(gt, gt_path)
        views_dir = os.path.join(folder, "views")
        render_seconds = render_views(gt_path, views_dir, args.orthographic)
        if render_seconds:
            print(f"{name}: Blender rendered the views in {render_seconds:.1f} s", file=sys.stderr)
        runs = [("", views_dir, 0)]
        if not args.no_faults:
            faulty_dir = os.path.join(folder, "views_faults")
            faulty_views(views_dir, faulty_dir, model)
            runs.append(("+faults", faulty_dir, 0))
        if args.target_faces:
            runs.append((f"@{args.target_faces}", views_dir, args.target_faces))
        for suffix, run_views, budget in runs:
            if not args.no_hull and not budget:
                hull = hull_mesh(views_io.load_view_set(run_views))
                record(name, "hull" + suffix, score(hull, gt), hull)
            for preset in presets:
                out_dir = os.path.join(folder, preset + suffix)
                seconds, memory = [], []
                for _ in range(args.runs):
                    wall, peak = run_core(run_views, out_dir, preset, budget)
                    seconds.append(wall)
                    memory.append(peak)
                result = mesh_io.load_mesh(os.path.join(out_dir, "mesh.glb"))
                record(name, preset + suffix, score(result, gt), result, seconds, memory)
    for method, all_scores in summary.items():
        mean = {k: float(np.mean([s[k] for s in all_scores])) for k in MEAN_KEYS}
        mean["fscore_min"] = float(min(s["fscore"] for s in all_scores))
        summary[method] = {"mean": mean, "meshes": all_scores}
        lines.append(f"| **mean** | {method} | {mean['fscore']:.3f} (min {mean['fscore_min']:.3f}) "
                     f"| {mean['chamfer']:.4f} | {mean['normal_acc_5']:.2f} / "
                     f"{mean['normal_acc_10']:.2f} / {mean['normal_acc_15']:.2f} | "
                     f"{mean['psnr']:.2f} | | | {mean['normal_psnr_geometry']:.2f} / "
                     f"{mean['normal_psnr_map']:.2f} | |")
    if not args.no_faults:
        lines += ["", "`+faults`: " + faults.describe(model)]
    table = "\n".join(lines)
    print(table)
    with open(os.path.join(results, "table.md"), "w") as stream:
        stream.write(table + "\n")
    with open(os.path.join(results, "summary.json"), "w") as stream:
        json.dump(summary, stream, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
