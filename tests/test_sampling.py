import numpy as np
import pytest

from meshformer_core.geometry.sampling import sample_bilinear, sample_masked, sample_texture, unit


def test_sample_masked_is_bilinear_over_the_mask():
    image = np.arange(12, dtype=float).reshape(3, 4, 1)
    mask = np.ones((3, 4), dtype=bool)
    values, coverage = sample_masked(image, mask, np.array([[1.0, 1.0], [0.5, 0.5], [2.0, 1.5]]))
    assert np.allclose(values[:, 0], [2.5, 0.0, 5.5]) and np.allclose(coverage, 1.0)
    mask[0, 1] = False  # the masked-out pixel drops out and the rest renormalise
    values, coverage = sample_masked(image, mask, np.array([[1.0, 1.0]]))
    assert coverage[0] == pytest.approx(0.75) and values[0, 0] == pytest.approx((0 + 4 + 5) / 3)


def test_texture_lookup_is_v_up_and_bilinear():
    tex = np.array([[[255, 0, 0], [0, 255, 0]], [[0, 0, 255], [255, 255, 255]]], np.uint8)
    got = sample_texture(tex, np.array([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25],
                                        [0.5, 0.75], [1.25, 0.75]]))
    np.testing.assert_allclose(got, [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [1, 0, 0]])


def test_bilinear_sampling_is_one_rule_for_scalar_and_multichannel_images():
    image = np.arange(20, dtype=float).reshape(4, 5)
    xy = np.array([[0.5, 0.5], [1.0, 1.0], [2.25, 3.0], [-3.0, 9.0], [4.5, 3.5], [7.0, 1.5]])
    scalar = sample_bilinear(image, xy)
    # Pixel centres are exact, a point between four centres is their mean, outside is clamped
    # (also past the last column and row).
    np.testing.assert_allclose(scalar, [0.0, 3.0, (11.75 + 16.75) / 2, 15.0, 19.0, 9.0])
    stacked = sample_bilinear(np.stack([image, 2 * image], axis=-1), xy)
    np.testing.assert_allclose(stacked, np.stack([scalar, 2 * scalar], axis=1))


def test_unit_normalises_and_keeps_zero_vectors_zero():
    v = np.array([[3.0, 0.0, 4.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(unit(v), [[0.6, 0.0, 0.8], [0.0, 0.0, 0.0]])
