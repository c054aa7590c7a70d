"""benchmarks/blender_views.py, the benchmark's Blender renderer, runs (the `bpy` module of the
core's environment) and writes view sets the core reads: the add-on's perspective views and
the orthographic generator's views, of a small coloured octahedron."""

import os
import subprocess
import sys

import numpy as np
import pytest
from shape_helpers import OCTAHEDRON_F, OCTAHEDRON_V

from meshformer_core.formats import viewset

pytest.importorskip("bpy")

SCRIPT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks",
                      "blender_views.py")


@pytest.mark.parametrize("orthographic", [False, True])
def test_blender_views_render_a_view_set(tmp_path, orthographic):
    vertices = 0.4 * np.asarray(OCTAHEDRON_V, dtype=np.float64)
    np.savez(tmp_path / "gt.npz", vertices=vertices, faces=np.asarray(OCTAHEDRON_F),
             vertex_colors=np.full((len(vertices), 3), 0.6))
    done = subprocess.run([sys.executable, SCRIPT, str(tmp_path / "gt.npz"), str(tmp_path / "views"),
                           "--resolution", "32", "--samples", "1"]
                          + (["--orthographic"] if orthographic else []),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    views = viewset.load_view_set(tmp_path / "views")
    assert len(views.c2w) == 6 and views.has_normal.all()
    assert (views.ortho_scale > 0).all() == orthographic
    assert 0.05 < views.mask.mean() < 0.6
