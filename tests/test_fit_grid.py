import numpy as np
import pytest

from meshformer_core.fit.coarse import Grid
from meshformer_core.fit.grid import band_grid
from meshformer_core.geometry.extract import CORNERS


def test_band_grid_keeps_a_band_around_the_hull_surface():
    occupancy = np.zeros((10, 10, 10), dtype=bool)
    occupancy[2:8, 2:8, 2:8] = True  # a 6^3 block: its inner 2^3 core is deeper than band 2
    sparse = band_grid(occupancy, Grid(np.zeros(3), 0.1, 10), factor=2, band=2)
    coarse = np.unique(sparse.coords // 2, axis=0)
    selected = np.zeros_like(occupancy)
    selected[tuple(coarse.T)] = True
    assert not selected[4:6, 4:6, 4:6].any() and selected[2:8, 2:8, 2].all()
    assert selected[1, 2:8, 2:8].all() and not selected[0].any()
    assert len(sparse.coords) == 8 * selected.sum()
    assert sparse.grid.voxel_size == pytest.approx(0.05) and sparse.grid.resolution == 20
    assert len(sparse.lattice()) == len(np.unique((sparse.coords[:, None] + CORNERS).reshape(-1, 3), axis=0))
