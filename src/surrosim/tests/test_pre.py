"""PRE (paper eq. 1) is one formula: every public name gives the same bits with its own default floor."""

import numpy as np

from surrosim._pre import pre
from surrosim.decompose.tearing import PRE_FLOOR
from surrosim.decompose.tearing import pre as tearing_pre
from surrosim.evaluate import pre_series
from surrosim.surrogates import percentage_relative_error


def _data(seed):
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(50, 3)) * [1.0, 1e-3, 0.0]   # the last output stays at 0
    return y, y + rng.normal(scale=0.01, size=y.shape)


def test_pre_is_error_over_the_floored_peak():
    y = np.array([[2.0, 0.0], [-4.0, 0.0]])
    yh = np.array([[1.0, 1e-12], [-4.0, 0.0]])
    np.testing.assert_array_equal(pre(y, yh, 1e-9), [[25.0, -1e-12 / 1e-9 * 100], [0.0, 0.0]])
    np.testing.assert_array_equal(pre(y, yh, np.array([5.0, 1e-3])), [[20.0, -1e-12 / 1e-3 * 100], [0.0, 0.0]])


def test_public_names_agree_bit_for_bit_with_their_default_floors():
    y, yh = _data(0)
    eq1 = (y - yh) / np.maximum(np.abs(y).max(axis=0), 1e-9) * 100.0
    assert PRE_FLOOR == 1e-9
    np.testing.assert_array_equal(tearing_pre(y, yh), eq1)
    np.testing.assert_array_equal(percentage_relative_error(y, yh), eq1)
    np.testing.assert_array_equal(pre_series(y, yh, 1e-9), eq1)


def test_pre_series_default_floor_divides_a_zero_output_by_1e_300():
    y, yh = _data(1)
    got = pre_series(y, yh)
    np.testing.assert_array_equal(got[:, :2], (y - yh)[:, :2] / np.abs(y[:, :2]).max(axis=0) * 100.0)
    np.testing.assert_array_equal(got[:, 2], (y - yh)[:, 2] / 1e-300 * 100.0)
    assert np.all(np.isfinite(got[:, 2])) and np.all(got[:, 2] != 0)
