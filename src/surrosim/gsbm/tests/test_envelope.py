"""Envelope: box from training inputs, percentiles, Mahalanobis radius, per-input counts."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.gsbm import Envelope


def test_counts_out_of_range_steps_per_input():
    rng = np.random.default_rng(0)
    X = rng.uniform([0.0, -1.0, 10.0], [1.0, 1.0, 20.0], size=(500, 3))
    env = Envelope.from_data(("a", "b", "c"), X)
    np.testing.assert_array_equal(env.lo, X.min(axis=0))
    assert all(env.check(x) for x in X)
    assert env.check(np.array([1.5, 0.0, 15.0])) is False
    np.testing.assert_array_equal(env.flags, [True, False, False])
    env.check(np.array([2.0, -3.0, 15.0]))
    env.check(np.array([0.5, 0.0, np.nan]))
    np.testing.assert_array_equal(env.counts, [2, 1, 1])
    assert (env.n_checked, env.n_outside, env.n_outside_radius) == (503, 3, 0)
    assert env.summary()["per_input"] == {"a": 2, "b": 1, "c": 1}
    env.reset_counts()
    assert env.n_checked == 0 and env.counts.sum() == 0


def test_a_vector_that_leaves_out_an_input_is_refused():
    env = Envelope(("a", "b", "mu"), [0.0, 0.0, 1.0], [1.0, 1.0, 1.0])
    for u in (np.array([0.5, 0.5]), np.array([[0.5, 0.5, 1.0]]), np.array([0.5, 0.5, 1.0, 2.0])):
        with pytest.raises(ValidationError, match=r"Envelope.check: u has shape .* expected \(3,\)"):
            env.check(u)
    assert env.n_checked == 0
    assert env.check(np.array([0.5, 0.5, 1.0])) and not env.check(np.array([0.5, 0.5, 0.5]))


def test_percentiles_tighten_the_box():
    X = np.random.default_rng(1).normal(size=(2000, 2))
    full = Envelope.from_data(("a", "b"), X)
    tight = Envelope.from_data(("a", "b"), X, percentiles=(1, 99))
    assert np.all(tight.lo > full.lo) and np.all(tight.hi < full.hi)
    inside = sum(tight.check(x) for x in X)
    assert 0.95 * len(X) < inside < 0.99 * len(X)


def test_mahalanobis_radius_flags_a_point_inside_the_box_but_off_the_data():
    rng = np.random.default_rng(2)
    t = rng.uniform(-1, 1, size=1000)
    X = np.c_[t, t + 0.05 * rng.normal(size=1000)]    # strongly correlated inputs
    env = Envelope.from_data(("a", "b"), X, radius_quantile=0.999)
    assert env.check(np.array([0.5, 0.5]))
    off = np.array([0.8, -0.8])                       # inside the box, far from the data
    assert np.all((env.lo <= off) & (off <= env.hi))
    assert not env.check(off)
    assert env.n_outside_radius == 1 and env.counts.sum() == 0


def test_round_trip_and_bad_arguments():
    env = Envelope.from_data(("a",), np.arange(10.0)[:, None], radius_quantile=1.0)
    meta, arrays = env.to_arrays()
    back = Envelope.from_arrays(meta, arrays)
    assert back.check(np.array([3.0])) and not back.check(np.array([11.0]))
    with pytest.raises(ValidationError, match="percentiles"):
        Envelope.from_data(("a",), np.arange(10.0)[:, None], percentiles=(50, 10))
    with pytest.raises(ValidationError, match="lo <= hi"):
        Envelope(("a",), [1.0], [0.0])


def test_excursions_of_a_whole_run_name_each_input_that_left_its_box():
    env = Envelope.from_data(("a", "b", "c"), np.array([[0.0, 1.0, 5.0], [1.0, 1.0, 6.0]]))
    run = np.array([[0.5, 1.0, 5.5], [0.5, 0.5, 5.5], [1.5, 0.4, 5.5], [np.nan, 1.0, 5.5]])
    found = env.excursions(run)
    assert [e.name for e in found] == ["a", "b"]            # c stayed inside: not reported
    a, b = found
    assert (a.steps, a.first, a.low, a.high, a.lo, a.hi) == (2, 2, 0.5, 1.5, 0.0, 1.0)   # NaN counts as outside
    assert (b.steps, b.first, b.low, b.hi) == (2, 1, 0.4, 1.0)          # a constant training input: its box is one value
    assert "'b'" in b.describe(dt=0.01, rows=4) and "t = 0.01 s" in b.describe(dt=0.01, rows=4)
    assert env.n_checked == 0                                            # pure: the loop's counters untouched
    assert env.excursions(run[:2, :][[0]]) == []
    with pytest.raises(ValidationError, match=r"\(T, 3\)"):
        env.excursions(run[:, :2])
