"""The reconstruction benchmark of issue 2: every mesh of ../shared/data/meshes, normalised into a
sphere of radius 0.5, rendered with Blender (bpy, Cycles) in the six standard views at 320x320,
reconstructed by `meshformer reconstruct` (each preset, several runs), scored with DESIGN.md's
metrics against the normalised source; the visual hull (with our texturing) beside it.

    .venv/bin/python benchmarks/reconstruct.py [--presets fast,default] [--runs 3] [--only cow]

Prints a markdown table (also written to benchmarks/results/table.md). Views are cached in
benchmarks/results/NAME/views (delete the folder to re-render).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
from PIL import Image

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from meshformer_core import bake, fine, mesh_io, metrics, uv, views as views_io  # noqa: E402
from meshformer_core.mesh import Mesh, normalized_to_sphere  # noqa: E402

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
    """The source mesh turned from the file's Y up into Blender's Z up (as Blender's OBJ importer
    does), normalised, coloured: NAME_texture.png beside NAME.obj through the file's UVs (spot),
    else `procedural_colours`."""
    mesh = mesh_io.load_mesh(path)
    v = mesh.vertices
    mesh = normalized_to_sphere(mesh.copy(vertices=np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1)))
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


def render_views(gt_path: str, views_dir: str) -> float:
    if os.path.isfile(os.path.join(views_dir, "transforms.json")):
        return 0.0
    start = time.perf_counter()
    subprocess.run([PYTHON, os.path.join(ROOT, "benchmarks", "blender_views.py"), gt_path,
                    views_dir], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def run_core(views_dir: str, out_dir: str, preset: str) -> tuple:
    """(wall seconds, peak resident memory in GB) of one `meshformer reconstruct` process."""
    start = time.perf_counter()
    process = subprocess.Popen([PYTHON, "-m", "meshformer_core", "reconstruct", views_dir, "-o",
                                out_dir, "--preset", preset, "--progress", "quiet"], cwd=ROOT)
    _, status, usage = os.wait4(process.pid, 0)
    process.returncode = os.waitstatus_to_exitcode(status)
    if process.returncode != 0:
        raise RuntimeError(f"reconstruct failed on {views_dir} (exit {process.returncode})")
    return time.perf_counter() - start, usage.ru_maxrss / 1024 ** 2


def hull_mesh(views) -> Mesh:
    """The visual hull's surface, unwrapped and textured exactly like the full result."""
    geometry = fine.fit_geometry(views, "fast", enhance_strength=0.0)
    vertices, faces, uvs, _ = uv.unwrap(geometry["hull_vertices"], geometry["hull_faces"])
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
            f"{f'{max(memory):.2f}' if memory else '-'} |")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--meshes", default=DEFAULT_MESHES)
    parser.add_argument("--presets", default="fast,default")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--only", default="", help="comma-separated mesh names")
    parser.add_argument("--no-hull", action="store_true")
    args = parser.parse_args(argv)
    names = sorted(os.path.splitext(f)[0] for f in os.listdir(args.meshes) if f.endswith(".obj"))
    if args.only:
        names = [n for n in names if n in args.only.split(",")]
    presets = args.presets.split(",")
    lines = ["| mesh | method | F@0.05 | Chamfer | normal acc 5/10/15 deg | PSNR dB | "
             "wall s (median, range) | peak GB |", "|---|---|---|---|---|---|---|---|"]
    summary = {}
    for name in names:
        folder = os.path.join(RESULTS, name)
        os.makedirs(folder, exist_ok=True)
        gt = ground_truth(os.path.join(args.meshes, name + ".obj"))
        gt_path = os.path.join(folder, "gt.npz")
        save_gt(gt, gt_path)
        views_dir = os.path.join(folder, "views")
        render_seconds = render_views(gt_path, views_dir)
        if render_seconds:
            print(f"{name}: Blender rendered the views in {render_seconds:.1f} s", file=sys.stderr)
        views = views_io.load_view_set(views_dir)
        if not args.no_hull:
            scores = score(hull_mesh(views), gt)
            summary.setdefault("hull", []).append(scores)
            lines.append(row(name, "visual hull", scores))
        for preset in presets:
            out_dir = os.path.join(folder, preset)
            seconds, memory = [], []
            for _ in range(args.runs):
                wall, peak = run_core(views_dir, out_dir, preset)
                seconds.append(wall)
                memory.append(peak)
            scores = score(mesh_io.load_mesh(os.path.join(out_dir, "mesh.glb")), gt)
            scores.update(seconds=seconds, peak_gb=max(memory))
            summary.setdefault(preset, []).append(scores)
            lines.append(row(name, preset, scores, seconds, memory))
            print(lines[-1], file=sys.stderr)
    for method, all_scores in summary.items():
        mean = {k: float(np.mean([s[k] for s in all_scores]))
                for k in ("fscore", "chamfer", "normal_acc_5", "normal_acc_10", "normal_acc_15",
                          "psnr")}
        mean["fscore_min"] = float(min(s["fscore"] for s in all_scores))
        summary[method] = {"mean": mean, "meshes": all_scores}
        lines.append(f"| **mean** | {method} | {mean['fscore']:.3f} (min {mean['fscore_min']:.3f}) "
                     f"| {mean['chamfer']:.4f} | {mean['normal_acc_5']:.2f} / "
                     f"{mean['normal_acc_10']:.2f} / {mean['normal_acc_15']:.2f} | "
                     f"{mean['psnr']:.2f} | | |")
    table = "\n".join(lines)
    print(table)
    with open(os.path.join(RESULTS, "table.md"), "w") as stream:
        stream.write(table + "\n")
    with open(os.path.join(RESULTS, "summary.json"), "w") as stream:
        json.dump(summary, stream, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
