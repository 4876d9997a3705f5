"""Symmetric: exact equivariance whatever the family, compiled path, safe files, selection."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ModelFileError, ValidationError
from surrosim.surrogates import (
    ANN,
    Kriging,
    Polynomial,
    StepMap,
    load_step_map,
    save_step_map,
    select_step_map,
)
from surrosim.surrogates.symmetric import Symmetric

# inputs (a, b, c): a odd, (b, c) swap; outputs (p, q): p odd, q even
X_PERM, X_SIGN = [0, 2, 1], [-1.0, 1.0, 1.0]
Y_PERM, Y_SIGN = [0, 1], [-1.0, 1.0]


def data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """An equivariant function sampled on a lopsided (asymmetric) set of points."""
    rng = np.random.default_rng(seed)
    X = rng.uniform([-0.2, 0.0, -1.0], [1.0, 1.0, 0.5], size=(n, 3))
    a, b, c = X.T
    return X, np.c_[a * (1.0 + b + c) + 0.3 * a ** 3, b * c + a ** 2 + np.sin(b + c)]


def mirror(X: np.ndarray) -> np.ndarray:
    return X[:, X_PERM] * X_SIGN


@pytest.mark.parametrize("family", [Polynomial(degree=3), Kriging(), ANN(hidden_layer_sizes=(16,), max_iter=300)])
def test_prediction_is_exactly_equivariant_and_fits_the_function(family):
    X, Y = data(300, 0)
    m = Symmetric(family, X_PERM, X_SIGN, Y_PERM, Y_SIGN, random_state=0).fit(X, Y)
    Xt, Yt = data(200, 1)
    P, Pm = m.predict(Xt), m.predict(mirror(Xt))
    np.testing.assert_allclose(Pm, P[:, Y_PERM] * Y_SIGN, rtol=1e-12, atol=1e-12)
    # a symmetric point (a = 0, b = c) gets exactly zero odd output
    sym = np.array([[0.0, 0.3, 0.3], [0.0, -0.5, -0.5]])
    assert np.all(m.predict(sym)[:, 0] == 0.0)
    assert np.sqrt(np.mean((P - Yt) ** 2)) < 0.1 * Yt.std()


@pytest.mark.parametrize("family", [Polynomial(degree=3), ANN(hidden_layer_sizes=(8,), max_iter=50), Kriging()],
                         ids=lambda e: type(e).__name__)
def test_fast_path_equals_predict(family):
    X, Y = data(200, 2)
    m = Symmetric(family, X_PERM, X_SIGN, Y_PERM, Y_SIGN).fit(X, Y)
    ev = m.fast_evaluator()
    Xt, _ = data(50, 3)
    fast = np.array([ev(x).copy() for x in Xt])
    P = m.predict(Xt)
    # Kriging: mirror pairs near the symmetry plane are near-duplicate training points, so its
    # weights are large and the summation order of the two paths shows at ~1e-9 of the output
    floor = (1e-8 if isinstance(family, Kriging) else 1e-12) * np.abs(P).max()
    np.testing.assert_allclose(fast, P, rtol=1e-9, atol=floor)


def test_step_map_files_with_a_symmetric_inner_reload_bit_identically(tmp_path):
    # inside a StepMap file
    U = [np.c_[np.sin(np.arange(300) * 0.05 + s), np.cos(np.arange(300) * 0.03 * (s + 1))] for s in range(3)]
    Ys = [np.c_[np.cumsum(u[:, 0]) * 0.01, np.cumsum(u[:, 1] ** 2) * 0.01] for u in U]
    inner = Symmetric(Polynomial(degree=2), [0, 1, 2, 3, 4, 5], [-1.0, 1, -1, 1, -1, 1], [0, 1], [-1.0, 1.0])
    sm = StepMap(inner, input_lags=1, output_lags=1).fit(U, Ys)
    path = tmp_path / "sym.npz"
    save_step_map(path, sm)
    back = load_step_map(path)
    a = sm.simulate(U[0], Ys[0][:1])
    np.testing.assert_array_equal(back.simulate(U[0], Ys[0][:1]), a)
    e = back.fast_evaluator()
    e.reset(U[0], Ys[0])
    steps = np.array([e.step(np.ascontiguousarray(u)).copy() for u in U[0][1:]])
    np.testing.assert_allclose(steps, a[1:], rtol=1e-9, atol=1e-12)
    path.write_bytes(path.read_bytes()[:-200])   # truncated
    with pytest.raises(ModelFileError):
        load_step_map(path)


def test_bad_mirror_maps_are_refused_with_the_field_named():
    X, Y = data(50, 4)
    with pytest.raises(ValidationError, match="x permutation"):
        Symmetric(Polynomial(), [0, 0, 1], X_SIGN, Y_PERM, Y_SIGN).fit(X, Y)
    with pytest.raises(ValidationError, match="y signs must be"):
        Symmetric(Polynomial(), X_PERM, X_SIGN, Y_PERM, [2.0, 1.0]).fit(X, Y)
    with pytest.raises(ValidationError, match="not an involution"):
        Symmetric(Polynomial(), [1, 2, 0], [1.0, 1.0, 1.0], Y_PERM, Y_SIGN).fit(X, Y)
    with pytest.raises(ValidationError, match="X has 3 columns"):
        Symmetric(Polynomial(), [0, 1], [1.0, 1.0], Y_PERM, Y_SIGN).fit(X, Y)


def test_selection_searches_the_inner_family_of_a_symmetric_base():
    U = [np.c_[np.sin(np.arange(200) * 0.05 * (s + 1))] for s in range(4)]
    Ys = [np.c_[np.cumsum(u[:, 0]) * 0.05] for u in U]
    base = Symmetric(Polynomial(), [0, 1, 2], [-1.0, -1.0, -1.0], [0], [-1.0])
    rep = select_step_map(list(zip(U, Ys, strict=True)), step_map=StepMap(Polynomial()), families=[base], cv=2,
                          n_trials=3, seed=0)
    assert rep.chosen[0].family == "Symmetric[Polynomial]"
    assert {c.trial for c in rep.candidates} == {0, 1, 2}
    assert any("estimator__degree" in c.params for c in rep.candidates)
    assert isinstance(rep.models[0].estimator_, Symmetric)
