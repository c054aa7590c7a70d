"""Benchmark of `enhance.combine_positions_normals` against the reference C++ implementation of
Nehab et al. 2005 (PyPI `normal-position-combination`, imported here only).

Noisy meshes with known normals: a bumpy sphere (40,962 vertices), a torus (~40k), cow and fandisk
(../shared/data/meshes, midpoint-subdivided to 26-46k vertices) get noise along their normals;
both implementations then pull them towards the clean mesh's vertex normals. Reported: the mean angle between the result's
vertex normals and the clean ones (and the share within 5 degrees), the RMS distance to the clean
vertices, and the CPU time (median of 5 runs, one thread). Run:
`OMP_NUM_THREADS=1 python benchmarks/enhance.py`.
"""

import contextlib
import ctypes
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy/scipy load their thread pools

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import trimesh  # noqa: E402

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO_ROOT)  # run as a script from anywhere

from meshformer_core.enhance import combine_positions_normals  # noqa: E402
from meshformer_core.geometry.mesh import vertex_normals  # noqa: E402


def bumpy_sphere(subdivisions=6):
    """Clean vertices (n, 3), faces (m, 3): a radius-0.5 sphere with smooth bumps of +-4%."""
    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    d = sphere.vertices
    bumps = 1.0 + 0.04 * np.sin(6 * d[:, 0]) * np.sin(7 * d[:, 1]) * np.sin(5 * d[:, 2] + 1.0) \
        + 0.02 * np.sin(17 * d[:, 0] + 3 * d[:, 2])
    return 0.5 * d * bumps[:, None], np.asarray(sphere.faces, dtype=np.int64)


def angles_deg(a, b):
    return np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", a, b), -1.0, 1.0)))


@contextlib.contextmanager
def quiet_output():
    """Silence file descriptors 1 and 2 (the reference's C++ code prints its progress there)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        os.dup2(null.fileno(), 2)
        try:
            yield
        finally:
            ctypes.CDLL(None).fflush(None)  # C's buffers go to /dev/null, not into the table
            for fd, copy in zip((1, 2), saved):
                os.dup2(copy, fd)
                os.close(copy)


def median_time(fn, repeats=5):
    """(median CPU seconds, list of the results) of `repeats` calls of fn."""
    times, results = [], []
    for _ in range(repeats):
        start = time.process_time()
        results.append(fn())
        times.append(time.process_time() - start)
    return float(np.median(times)), results


def torus(rings=280, sides=144):
    """Clean vertices, faces of a torus (major 0.35, minor 0.12) with rings x sides vertices."""
    shape = trimesh.creation.torus(0.35, 0.12, major_sections=rings, minor_sections=sides)
    return np.asarray(shape.vertices, dtype=np.float64), np.asarray(shape.faces, dtype=np.int64)


def shared_mesh(name, subdivisions):
    """Clean vertices, faces of a development mesh, normalised and midpoint-subdivided."""
    from meshformer_core.geometry.meshops import subdivide_midpoint as subdivide
    from meshformer_core.formats.mesh_io import load_mesh
    from meshformer_core.geometry.mesh import normalized_to_sphere

    mesh = normalized_to_sphere(load_mesh(os.path.join(REPO_ROOT, "..", "shared", "data",
                                                       "meshes", name + ".obj")))
    return subdivide(mesh.vertices, mesh.faces, subdivisions)


def compare(name, clean, faces, process_ndarray, rng):
    """Print one table: noisy input, ours and the reference at two position weights."""
    clean_normals = vertex_normals(clean, faces)
    edge = np.linalg.norm(clean[faces[:, 0]] - clean[faces[:, 1]], axis=1).mean()
    noisy = clean + rng.normal(0.0, 0.5 * edge, (len(clean), 1)) * clean_normals
    rows = [("noisy input", 0.0, noisy)]

    def error(v):
        angle = angles_deg(vertex_normals(v, faces), clean_normals).mean()
        return angle if np.isfinite(angle) else np.inf

    for lam in (0.1, 0.3):
        t, ours = median_time(lambda: combine_positions_normals(noisy, faces, clean_normals, lam=lam))
        rows.append((f"ours lam={lam}", t, ours[-1]))
        with quiet_output():
            t, refs = median_time(lambda: process_ndarray(
                noisy.astype(np.float32), faces, clean_normals.astype(np.float32), llambda=lam))
        best = min((np.asarray(r, dtype=np.float64) for r in refs), key=error)
        rows.append((f"reference lam={lam}", t, best))
    print(f"\n{name}: {len(clean)} vertices, {len(faces)} faces, noise sigma = 0.5 edge")
    print(f"{'method':<22}{'mean angle':>11}{'<5 deg':>9}{'RMS dist/edge':>15}{'CPU s':>8}")
    for label, seconds, v in rows:
        ang = angles_deg(vertex_normals(v, faces), clean_normals)
        rms = np.sqrt(np.mean(np.sum((v - clean) ** 2, axis=1))) / edge
        print(f"{label:<22}{ang.mean():>10.2f}°{np.mean(ang < 5) * 100:>8.1f}%{rms:>15.3f}"
              f"{seconds:>8.2f}")


def main():
    from normal_position_combination import process_ndarray  # the yardstick, never a dependency

    rng = np.random.default_rng(0)
    shapes = [("bumpy sphere", bumpy_sphere), ("torus", torus),
              ("cow", lambda: shared_mesh("cow", 2)), ("fandisk", lambda: shared_mesh("fandisk", 1))]
    for name, make in shapes:
        compare(name, *make(), process_ndarray, rng)


if __name__ == "__main__":
    main()
