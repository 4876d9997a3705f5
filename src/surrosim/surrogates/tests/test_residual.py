"""Residual: a linear base plus a nonlinear correction where the base misses; fast path, files."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ModelFileError, ValidationError
from surrosim.surrogates import (
    MARS,
    Polynomial,
    Residual,
    StepMap,
    Symmetric,
    load_step_map,
    save_step_map,
)


def stop(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A linear spring with a stop: force = -k x - k_stop max(0, x - 0.8) (engaged on 10 % of rows)."""
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1.0, 1.0, size=(n, 3))
    y = -X[:, 0] + 0.5 * X[:, 1] - 0.2 * X[:, 2] - 8.0 * np.maximum(0.0, X[:, 0] - 0.8)
    return X, y[:, None]


def test_the_correction_bends_the_linear_base_where_the_stop_engages():
    X, y = stop(4000, 0)
    Xt, yt = stop(2000, 1)
    lin = Polynomial(degree=1).fit(X, y)
    hyb = Residual(Polynomial(degree=1), MARS(max_degree=1), max_rows=1000, random_state=0).fit(X, y)
    err_lin = np.abs(lin.predict(Xt).reshape(-1, 1) - yt)
    err_hyb = np.abs(hyb.predict(Xt) - yt)
    assert err_hyb.max() < 0.1 * err_lin.max()
    free = Xt[:, 0] < 0.5   # away from the stop the hybrid stays as good as the linear map's best
    assert err_hyb[free].max() < 0.05
    assert 0.0 < hyb.residual_share_ < 0.1
    ev = hyb.fast_evaluator()
    F = np.array([ev(np.ascontiguousarray(x)).copy() for x in Xt[:50]])
    np.testing.assert_allclose(F, hyb.predict(Xt[:50]), rtol=1e-10, atol=1e-12)


def test_a_hybrid_step_map_saves_and_reloads_bit_identically(tmp_path):
    rng = np.random.default_rng(2)
    U = [rng.uniform(-1, 1, (300, 1)) for _ in range(4)]
    Y = []
    for u in U:   # a first-order lag that saturates: y' = u - y - 5 max(0, y - 0.3)
        y = np.zeros((300, 1))
        for k in range(1, 300):
            y[k] = y[k - 1] + 0.1 * (u[k - 1] - y[k - 1] - 5.0 * max(0.0, y[k - 1, 0] - 0.3))
        Y.append(y)
    sym = dict(x_perm=[0, 1, 2], x_sign=[1.0, 1.0, 1.0], y_perm=[0], y_sign=[1.0])   # u(t), u(t-1), y(t-1)
    est = Residual(Symmetric(Polynomial(degree=1), **sym), Symmetric(MARS(max_degree=1), **sym), max_rows=500)
    m = StepMap(est).fit(U, Y)
    save_step_map(tmp_path / "h.npz", m)
    back = load_step_map(tmp_path / "h.npz")
    assert back.estimator_.family == "Residual[Symmetric[Polynomial]+Symmetric[MARS]]"
    np.testing.assert_array_equal(back.simulate(U[0], Y[0][:1]), m.simulate(U[0], Y[0][:1]))
    raw = (tmp_path / "h.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError):
        load_step_map(tmp_path / "t.npz")


def test_bad_members_and_row_budget_are_named():
    X, y = stop(50, 0)
    with pytest.raises(ValidationError, match="correction is a str"):
        Residual(Polynomial(), "ANN").fit(X, y)
    with pytest.raises(ValidationError, match="max_rows = 1, expected an integer >= 2"):
        Residual(Polynomial(), MARS(), max_rows=1).fit(X, y)
