"""Tests of model selection: grouped folds, PRE, family choice, free-run scoring, latency budget."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from surrosim.errors import ValidationError
from surrosim.surrogates.ann import ANN
from surrosim.surrogates.kriging import Kriging
from surrosim.surrogates.polynomial import Polynomial
from surrosim.surrogates.rbf import RBF
from surrosim.surrogates.selection import (
    grouped_folds,
    percentage_relative_error,
    select,
    select_step_map,
)
from surrosim.surrogates.step_map import StepMap

# cheap but real members of the five families, so that the tests stay fast
FIVE = ("Polynomial", Kriging(kernel="matern52", noise=1e-6), "RBF", "MARS",
        ANN(hidden_layer_sizes=(8,), max_iter=200))


def data(f, n=120, d=3, seed=0, per_group=10):
    X = np.random.default_rng(seed).uniform(-1, 1, (n, d))
    return X, f(X), np.repeat(np.arange(n // per_group), per_group)


def cubic(X):
    return 1 + X[:, 0] ** 3 - 2 * X[:, 0] * X[:, 1] + 0.5 * X[:, 2] ** 2 * X[:, 1]


def hinge(X):
    return 4 * np.maximum(0, X[:, 0] - 0.3) - 3 * np.maximum(0, -0.2 - X[:, 1]) + X[:, 2]


def smooth(X):
    return np.sin(2.5 * X[:, 0]) * np.cos(2 * X[:, 1])


def test_pre_is_eq1_with_a_floor():
    y = np.array([[2.0, 0.0], [-4.0, 0.0]])
    yh = np.array([[1.0, 1e-12], [-4.0, 0.0]])
    pre = percentage_relative_error(y, yh, floor=1e-9)
    np.testing.assert_allclose(pre[:, 0], [25.0, 0.0])
    np.testing.assert_allclose(pre[:, 1], [-1e-12 / 1e-9 * 100, 0.0])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.integers(0, 7), min_size=4, max_size=60), st.integers(2, 6), st.integers(0, 5))
def test_grouped_folds_never_split_a_scenario(groups, cv, seed):
    groups = np.array(groups)
    if np.unique(groups).size < 2:
        with pytest.raises(ValidationError):
            grouped_folds(groups, cv, seed)
        return
    folds = grouped_folds(groups, cv, seed)
    tested = np.concatenate([te for _, te in folds])
    assert np.array_equal(np.sort(tested), np.arange(groups.size))  # every row tested once
    for tr, te in folds:
        assert not set(groups[tr]) & set(groups[te])


def test_select_picks_polynomial_for_an_exact_cubic_and_reports_every_candidate():
    X, y, g = data(cubic)
    rep = select(X, y, g, families=("Polynomial", "RBF", "MARS"), cv=3, n_trials=3)
    assert rep.chosen[0].family == "Polynomial"
    assert rep.chosen[0].score < 1e-6
    assert len(rep.candidates) == 9
    for c in rep.candidates:
        assert c.outputs == (0,) and len(c.rmse) == len(c.r2) == len(c.max_abs_pre) == 1
        assert c.fit_time_s > 0 and c.latency_median_us > 0 and c.latency_p99_us >= c.latency_median_us
    assert rep.chosen[0].r2[0] > 0.999999
    np.testing.assert_allclose(rep.predict(X)[:, 0], y, atol=1e-6)
    json.dumps(rep.to_dict())


def test_select_is_deterministic_for_a_seed():
    X, y, g = data(smooth)
    a = select(X, y, g, families=("Polynomial", "MARS"), cv=3, n_trials=3, seed=4)
    b = select(X, y, g, families=("Polynomial", "MARS"), cv=3, n_trials=3, seed=4)
    assert [(c.family, c.params, c.score) for c in a.candidates] == [(c.family, c.params, c.score) for c in b.candidates]


def test_select_per_output_chooses_per_output():
    X, y0, g = data(cubic)
    Y = np.c_[y0, hinge(X)]
    rep = select(X, Y, g, families=("Polynomial", "MARS"), cv=3, n_trials=2)
    assert [c.family for c in rep.chosen] == ["Polynomial", "MARS"]
    assert rep.predict(X).shape == (X.shape[0], 2)
    joint = select(X, Y, g, families=("Polynomial", "MARS"), cv=3, n_trials=2, per_output=False)
    assert len(joint.chosen) == 1 and joint.chosen[0].outputs == (0, 1)


@pytest.mark.parametrize("f, expected", [(cubic, {"Polynomial"}), (hinge, {"MARS"}),
                                         (smooth, {"Kriging", "RBF"})])
def test_select_among_all_five_picks_the_family_built_to_win(f, expected):
    X, y, g = data(f, n=120 if f is not smooth else 60, per_group=10 if f is not smooth else 5)
    rep = select(X, y, g, families=FIVE, cv=3, n_trials=2)
    assert rep.chosen[0].family in expected, {k: c.score for k, c in rep.best_by_family().items()}


@pytest.mark.slow
def test_latency_budget_excludes_a_slow_model():
    # ~3000 centres per fold: about nine times the cubic polynomial's latency, so a budget at
    # their geometric mean separates them even when the machine is busy (800 centres did not).
    X, y, g = data(smooth, n=6000, d=2, per_group=20)
    slow = RBF(kernel="cubic", smoothing=1e-8, max_points=3000)
    fams = (Polynomial(degree=3), slow)
    free = select(X, y, g, families=fams, cv=2, n_trials=1)
    best = free.best_by_family()
    assert free.chosen[0].family == "RBF"  # more accurate on a smooth non-polynomial
    budget = math.sqrt(best["RBF"].latency_median_us * best["Polynomial"].latency_median_us)
    tight = select(X, y, g, families=fams, cv=2, n_trials=1, latency_budget_us=budget)
    assert tight.chosen[0].family == "Polynomial"
    with pytest.raises(ValidationError, match="latency"):
        select(X, y, g, families=fams, cv=2, n_trials=1, latency_budget_us=1e-6)


class _Linear:
    """Fixed one-step map y(t) = a y(t-1) + b u(t-1) + c (a test-only regressor)."""

    def __init__(self, a=0.0, b=0.0, c=0.0):
        self.a, self.b, self.c = a, b, c

    def fit(self, X, y):
        return self

    def predict(self, X):  # regressor columns: u(t), u(t-1), y(t-1)
        return (self.a * X[:, 2] + self.b * X[:, 1] + self.c)[:, None]

    def get_params(self, deep=True):
        return {"a": self.a, "b": self.b, "c": self.c}

    def set_params(self, **p):
        for k, v in p.items():
            setattr(self, k, v)
        return self


def _first_order(seed, T=1500):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1, 1, T // 30 + 1), 30)[:T, None]
    y = np.zeros((T, 1))
    for t in range(1, T):
        y[t] = 0.98 * y[t - 1] + 0.02 * u[t - 1]
    return u, y


def test_free_run_scoring_prefers_stable_over_better_one_step_but_divergent():
    runs = [_first_order(s) for s in range(4)]
    biased = _Linear(a=0.98, b=0.02, c=0.03)      # one-step error 0.03; free run settles 1.5 off
    unstable = _Linear(a=1.005, b=0.02, c=0.0)    # one-step error 0.025 |y|; grows as 1.005^t
    tmpl = StepMap(None, target="next")
    rep = select_step_map(runs, step_map=tmpl, families=(biased, unstable), cv=2, n_trials=1)
    by = {c.params["a"]: c for c in rep.candidates}
    assert by[1.005].one_step_score < by[0.98].one_step_score
    assert by[1.005].score > by[0.98].score and math.isfinite(by[0.98].score)
    assert rep.chosen[0].params["a"] == 0.98
    assert isinstance(rep.models[0], StepMap)


def test_select_step_map_with_families_scores_free_run_and_refits():
    runs = [_first_order(s) for s in range(4)]
    rep = select_step_map(runs, groups=[0, 0, 1, 1], families=("Polynomial", "MARS"), cv=2, n_trials=2)
    assert rep.chosen[0].family == "Polynomial" and rep.chosen[0].score < 1e-6
    assert all(len(tr) == 2 and len(te) == 2 for tr, te in rep.folds)
    assert all(c.latency_median_us > 0 for c in rep.candidates)
    u, y = _first_order(9)
    np.testing.assert_allclose(rep.models[0].simulate(u, y[:1]), y, atol=1e-6)


def test_select_step_map_floors_the_fold_pre_per_output():
    # the free run is 1.5 off at rest: PRE in % of max|y| (about 1 here), or of a floor of 10
    runs = [_first_order(s) for s in range(4)]
    biased = _Linear(a=0.98, b=0.02, c=0.03)
    tmpl = StepMap(None, target="next")
    raw = select_step_map(runs, step_map=tmpl, families=(biased,), cv=2, n_trials=1).chosen[0]
    floored = select_step_map(runs, step_map=tmpl, families=(biased,), cv=2, n_trials=1, pre_floor=[10.0]).chosen[0]
    tops = [float(np.max(np.abs(y))) for _, y in runs]   # each held-out run's max|y|, all below the floor
    assert max(tops) < 10.0
    assert raw.max_abs_pre[0] * min(tops) / 10.0 <= floored.max_abs_pre[0] * (1 + 1e-12)
    assert floored.max_abs_pre[0] <= raw.max_abs_pre[0] * max(tops) / 10.0 * (1 + 1e-12)
    assert floored.score == raw.score   # the normalised RMSE is not a PRE
    for bad in (0.0, [1.0, 2.0], float("nan"), -1.0, "abc", 1j, [1.0, [2.0]], True):
        with pytest.raises(ValidationError, match="pre_floor"):
            select_step_map(runs, step_map=tmpl, families=(biased,), cv=2, n_trials=1, pre_floor=bad)
