"""meshformer_core/data/faults.py: the generator fault model, seeded, at the sizes DESIGN.md
gives; benchmarks/faults.py writes its view-set folders."""

import os
import sys

import numpy as np
import trimesh
from scipy import ndimage

from meshformer_core.geometry.cameras import standard_rig
from meshformer_core.geometry.mesh import Mesh
from meshformer_core.render import render_view_set

from meshformer_core.data.faults import Faults, apply_faults
from meshformer_core.formats import viewset as views_io

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
import faults as faults_cli  # noqa: E402  (benchmarks/faults.py)


def _views(size=160):
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    return render_view_set(Mesh(sphere.vertices, sphere.faces), standard_rig(size))


def test_faults_have_the_model_sizes_and_are_seeded(tmp_path):
    views = _views()
    model = Faults(seed=3)
    faulty, drawn = apply_faults(views, model)
    again, _ = apply_faults(views, model)
    np.testing.assert_array_equal(faulty.normal, again.normal)  # same seed, same faults
    other, _ = apply_faults(views, Faults(seed=4))
    assert not np.array_equal(other.normal, faulty.normal)
    both = views.mask & faulty.mask
    cos = np.clip(np.sum(views.normal * faulty.normal, axis=3), -1, 1)[both]
    # ~11 degrees of smooth error; drift and blur add a little on the curved sphere.
    assert 9.0 < np.degrees(np.arccos(cos)).mean() < 15.0
    changed = (views.mask != faulty.mask).sum(axis=(1, 2))
    rim = (views.mask & ~np.roll(views.mask, 1, axis=1)).sum(axis=(1, 2))
    assert np.all(changed > 0.5 * rim) and np.all(changed < 6 * rim)  # about a pixel off
    assert np.all(np.abs(drawn.gain - 1) < 0.2) and drawn.gain.std() > 0
    np.testing.assert_allclose(np.hypot(*drawn.shift.T), 1.5)
    np.testing.assert_allclose(np.abs(drawn.roll), 0.5)
    fat = faulty.mask.sum(axis=(1, 2)) > views.mask.sum(axis=(1, 2))
    np.testing.assert_array_equal(fat, drawn.fat)
    # A fault view set folder loads back as a view set with the same cameras.
    src = tmp_path / "views"
    views_io.write_view_set(views, str(src))
    rows = faults_cli.fault_view_set(str(src), str(tmp_path / "faulty"), model)
    assert [r["mask"] for r in rows] == ["fat" if f else "thin" for f in drawn.fat]
    loaded = views_io.load_view_set(str(tmp_path / "faulty"))
    np.testing.assert_allclose(loaded.c2w, views.c2w)


def test_an_exact_first_view_keeps_its_place_and_gain():
    views = _views(96)
    faulty, drawn = apply_faults(views, Faults(first_exact=True, seed=5))
    assert drawn.gain[0] == 1.0 and not drawn.shift[0].any() and drawn.roll[0] == 0.0
    # Unmoved, its mask is only matted: one pixel fat or thin where it was.
    matted = ndimage.binary_dilation if drawn.fat[0] else ndimage.binary_erosion
    np.testing.assert_array_equal(faulty.mask[0], matted(views.mask[0]))
    # Its blur and normal error stay: a generator's views are all generated.
    assert not np.array_equal(faulty.normal[0], views.normal[0])
    assert np.all(drawn.gain[1:] != 1.0) and np.all(np.hypot(*drawn.shift[1:].T) > 1.4)


def test_the_benchmarks_faulty_copy_is_made_anew_for_another_seed(tmp_path):
    import reconstruct as bench  # benchmarks/reconstruct.py: its cache of faulty view sets

    src, out = tmp_path / "views", tmp_path / "views_faults"
    views_io.write_view_set(_views(64), str(src))
    bench.faulty_views(str(src), str(out), Faults(seed=0))
    first = views_io.load_view_set(str(out))
    (out / "marker").write_text("made before")
    bench.faulty_views(str(src), str(out), Faults(seed=0))  # the same model: kept as it is
    assert (out / "marker").exists()
    bench.faulty_views(str(src), str(out), Faults(seed=1))
    assert not (out / "marker").exists()
    second = views_io.load_view_set(str(out))
    expected, _ = apply_faults(views_io.load_view_set(str(src)), Faults(seed=1))
    np.testing.assert_array_equal(second.mask, expected.mask)
    assert not np.array_equal(first.mask, second.mask)
