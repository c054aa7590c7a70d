"""benchmarks/faults.py: the generator fault model, seeded, at the sizes DESIGN.md gives."""

import os
import sys

import numpy as np
import trimesh

from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.render import render_view_set

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
import faults  # noqa: E402


def _views(size=160):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    return render_view_set(Mesh(sphere.vertices, sphere.faces), standard_rig(size))


def test_faults_have_the_model_sizes_and_are_seeded(tmp_path):
    views = _views()
    model = faults.Faults(seed=3)
    faulty, drawn = faults.apply_faults(views, model)
    again, _ = faults.apply_faults(views, model)
    np.testing.assert_array_equal(faulty.normal, again.normal)  # same seed, same faults
    other, _ = faults.apply_faults(views, faults.Faults(seed=4))
    assert not np.array_equal(other.normal, faulty.normal)
    both = views.mask & faulty.mask
    cos = np.clip(np.sum(views.normal * faulty.normal, axis=3), -1, 1)[both]
    # ~11 degrees of smooth error; drift and blur add a little on the curved sphere.
    assert 9.0 < np.degrees(np.arccos(cos)).mean() < 15.0
    changed = (views.mask != faulty.mask).sum(axis=(1, 2))
    rim = (views.mask & ~np.roll(views.mask, 1, axis=1)).sum(axis=(1, 2))
    assert np.all(changed > 0.5 * rim) and np.all(changed < 6 * rim)  # about a pixel off
    gains = np.array([d["gain"] for d in drawn])
    assert np.all(np.abs(gains - 1) < 0.2) and gains.std() > 0
    assert {d["mask"] for d in drawn} <= {"fat", "thin"}
    assert all(abs(np.hypot(*d["shift_px"]) - 1.5) < 1e-2 for d in drawn)
    # A fault view set folder loads back as a view set with the same cameras.
    from meshformer_core.formats import viewset as views_io
    src = tmp_path / "views"
    views_io.write_view_set(views, str(src))
    faults.fault_view_set(str(src), str(tmp_path / "faulty"), model)
    loaded = views_io.load_view_set(str(tmp_path / "faulty"))
    np.testing.assert_allclose(loaded.c2w, views.c2w)
