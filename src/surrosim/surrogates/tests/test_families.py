"""Each family recovers known functions; fast path equals predict; files round-trip."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from surrosim.errors import ModelFileError, NotFittedError, ValidationError
from surrosim.surrogates import (
    ANN,
    MARS,
    RBF,
    Kriging,
    Polynomial,
    StepMap,
    Tree,
    load_surrogate,
    save_surrogate,
    select_subset,
)


def smooth6(X):
    """A smooth nonlinear function of 6 inputs, two outputs."""
    return np.c_[np.sin(2 * X[:, 0]) * X[:, 1] + X[:, 2] ** 2 + 0.5 * X[:, 3] * X[:, 4] - X[:, 5],
                 np.cos(X[:, 0] + X[:, 1]) + 0.3 * X[:, 2]]


def friedman1(X):
    return (10 * np.sin(np.pi * X[:, 0] * X[:, 1]) + 20 * (X[:, 2] - 0.5) ** 2
            + 10 * X[:, 3] + 5 * X[:, 4])


def rel_max(y, p):
    return float(np.max(np.abs(y - p)) / np.ptp(y))


FAST = [
    Polynomial(degree=3),
    Kriging(kernel="matern52"),
    RBF(kernel="thin_plate_spline"),
    MARS(),
    ANN(hidden_layer_sizes=(8, 8), max_iter=200),
    Tree(min_samples_leaf=2),
]


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (120, 6)) * [1, 2, 3, 0.5, 1, 10] + [0, 5, 0, 0, -3, 100]
    return X, smooth6(X), rng.uniform(-1, 1, (40, 6)) * [1, 2, 3, 0.5, 1, 10] + [0, 5, 0, 0, -3, 100]


def test_polynomial_fits_a_polynomial_exactly():
    rng = np.random.default_rng(0)
    X = rng.uniform(-2, 3, (200, 4))
    f = lambda X: np.c_[1 + X[:, 0] * X[:, 1] ** 2 - 3 * X[:, 3] ** 3, 2 * X[:, 2] - X[:, 0] ** 2]  # noqa: E731
    m = Polynomial().fit(X, f(X))
    assert m.degree_ == 3 and m.degree is None
    Xt = rng.uniform(-2, 3, (300, 4))
    assert rel_max(f(Xt), m.predict(Xt)) < 1e-9


def test_polynomial_ridge_chosen_by_gcv_on_noise():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (60, 3))
    y = X[:, 0] + rng.normal(0, 0.5, 60)
    m = Polynomial(degree=4).fit(X, y)
    assert m.alpha_ > 0
    assert m.predict(X).shape == (60,)


@pytest.mark.slow
def test_kriging_interpolates_and_generalises():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (150, 6))
    m = Kriging().fit(X, smooth6(X))
    assert m.kernel_ in ("rbf", "matern52")
    assert rel_max(smooth6(X), m.predict(X)) < 1e-3  # fitted noise >= 1e-8 (standardised)
    exact = Kriging(kernel=m.kernel_, noise=0.0).fit(X, smooth6(X))
    assert rel_max(smooth6(X), exact.predict(X)) < 1e-5
    Xt = rng.uniform(-1, 1, (400, 6))
    assert rel_max(smooth6(Xt), m.predict(Xt)) < 0.05


def test_kriging_mean_equals_sklearn_gp():
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF as K
    from sklearn.gaussian_process.kernels import ConstantKernel

    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (60, 3))
    y = np.sin(3 * X[:, 0]) + X[:, 1] * X[:, 2]
    m = Kriging(kernel="rbf", noise=1e-6).fit(X, y)
    c, ls = m.kernel_params_[1], m.length_scale_
    gp = GaussianProcessRegressor(ConstantKernel(c) * K(ls), alpha=1e-6, optimizer=None)
    Xs = (X - m.x_mean_) / m.x_scale_
    gp.fit(Xs, (y - m.y_mean_) / m.y_scale_)
    Xt = rng.uniform(-1, 1, (50, 3))
    ref = gp.predict((Xt - m.x_mean_) / m.x_scale_) * m.y_scale_ + m.y_mean_
    np.testing.assert_allclose(m.predict(Xt), ref, rtol=1e-7, atol=1e-9)


def test_kriging_and_rbf_cap_points_with_subset():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (3000, 2))
    y = np.sin(3 * X[:, 0]) * X[:, 1]
    for m in (Kriging(kernel="rbf", max_points=150), RBF(kernel="cubic", max_points=150)):
        m.fit(X, y)
        assert m.centers_.shape[0] <= 150
        assert rel_max(y, m.predict(X)) < 0.05
    for method in ("kmeans", "maximin"):
        idx = select_subset(X, 100, method, seed=3)
        assert len(np.unique(idx)) == len(idx) <= 100
        np.testing.assert_array_equal(idx, select_subset(X, 100, method, seed=3))
    with pytest.raises(ValidationError, match="method 'grid'"):
        select_subset(X, 10, "grid", 0)


def test_rbf_matches_scipy_and_interpolates():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (200, 3))
    y = np.c_[np.sin(2 * X[:, 0]) + X[:, 1] * X[:, 2], np.exp(X[:, 0])]
    m = RBF().fit(X, y)
    assert m.kernel_ in ("thin_plate_spline", "cubic")
    Xt = rng.uniform(-1, 1, (300, 3))
    assert rel_max(np.sin(2 * Xt[:, 0]) + Xt[:, 1] * Xt[:, 2], m.predict(Xt)[:, 0]) < 0.03
    exact = RBF(kernel="cubic", smoothing=0.0).fit(X, y)
    assert rel_max(y, exact.predict(X)) < 1e-9
    ref = RBFInterpolator((X - exact.x_mean_) / exact.x_scale_, y, kernel="cubic")
    np.testing.assert_allclose(exact.predict(Xt), ref((Xt - exact.x_mean_) / exact.x_scale_),
                               rtol=1e-8, atol=1e-10)


def test_mars_fast_path_stays_exact_with_collinear_terms():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (500, 6))
    Y = np.sin(X @ rng.normal(size=(6, 4))) + 0.5 * (X ** 2) @ rng.normal(size=(6, 4))
    m = MARS().fit(X, Y)
    assert np.abs(m.coef_).max() < 1e6  # pyearth alone gave ~6e12 here
    Xt = np.ascontiguousarray(rng.uniform(-1, 1, (200, 6)))
    ev = m.fast_evaluator()
    F = np.array([ev(x).copy() for x in Xt])
    np.testing.assert_allclose(F, m.predict(Xt), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(m.predict(Xt[:1]), m.predict(Xt)[:1], rtol=1e-12)
    assert np.all(1 - np.var(Y - m.predict(X), 0) / np.var(Y, 0) > 0.9)


def test_mars_finds_friedman_hinge_structure():
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, (500, 7))  # two inputs are irrelevant
    y = friedman1(X) + rng.normal(0, 0.2, 500)
    m = MARS().fit(X, y)
    Xt = rng.uniform(0, 1, (2000, 7))
    r2 = 1 - np.var(friedman1(Xt) - m.predict(Xt)) / np.var(friedman1(Xt))
    assert r2 > 0.98
    used = set(m.term_var_[m.term_kind_ > 0].tolist())
    assert {0, 1, 2, 3, 4} <= used and not used & {5, 6}
    inter = (m.term_kind_ > 0).sum(axis=1) == 2
    assert any(set(m.term_var_[t].tolist()) == {0, 1} for t in np.flatnonzero(inter))


def test_mars_equals_pyearth_and_recovers_a_hinge():
    from pyearth import Earth

    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (300, 3))
    y = np.c_[3 * np.maximum(0, X[:, 0] - 0.2) - np.maximum(0, 0.1 - X[:, 1]), X[:, 2]]
    m = MARS().fit(X, y)
    assert rel_max(y[:, 0], m.predict(X)[:, 0]) < 1e-2
    Xs = (X - m.x_mean_) / m.x_scale_
    e = Earth(max_degree=2).fit(Xs, (y[:, 0] - m.y_mean_[0]) / m.y_scale_[0])
    np.testing.assert_allclose(e.predict(Xs) * m.y_scale_[0] + m.y_mean_[0], m.predict(X)[:, 0],
                               rtol=1e-8, atol=1e-8)


@pytest.mark.slow
def test_ann_fits_smooth_6d_function():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (400, 6))
    m = ANN().fit(X, smooth6(X))
    assert tuple(m.hidden_layer_sizes_) in ((16, 16), (32, 32))
    Xt = rng.uniform(-1, 1, (1000, 6))
    yt = smooth6(Xt)
    r2 = 1 - np.var(yt - m.predict(Xt), axis=0) / np.var(yt, axis=0)
    assert np.all(r2 > 0.99)


def test_ann_given_size_fits_smooth_6d_function():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (300, 6))
    m = ANN(hidden_layer_sizes=(16, 16), max_iter=300).fit(X, smooth6(X))
    Xt = rng.uniform(-1, 1, (500, 6))
    r2 = 1 - np.var(smooth6(Xt) - m.predict(Xt), axis=0) / np.var(smooth6(Xt), axis=0)
    assert np.all(r2 > 0.97)


@pytest.mark.parametrize("est", FAST, ids=lambda e: type(e).__name__)
def test_fast_path_equals_predict_and_file_round_trips(est, data, tmp_path):
    X, y, Xt = data
    m = est.fit(X, y)
    P = m.predict(Xt)
    ev = m.fast_evaluator()
    F = np.array([ev(np.ascontiguousarray(x)).copy() for x in Xt])
    np.testing.assert_allclose(F, P, rtol=1e-9, atol=1e-12 * np.abs(P).max())
    fn, arrays = m.fast_spec()
    out = np.zeros(2)
    fn(*arrays, Xt[0], out)
    np.testing.assert_allclose(out, P[0], rtol=1e-9, atol=1e-12 * np.abs(P).max())
    path = save_surrogate(m, tmp_path / "m.npz")
    back = load_surrogate(path, family=m.family)
    assert type(back) is type(m) and back.get_params() == m.get_params()
    np.testing.assert_array_equal(back.predict(Xt), P)
    meta0, arr0 = m.to_arrays()
    meta1, arr1 = back.to_arrays()
    assert meta0 == meta1 and arr0.keys() == arr1.keys()
    for k in arr0:
        assert arr0[k].dtype == arr1[k].dtype
        np.testing.assert_array_equal(arr0[k], arr1[k])
    y1 = m.fit(X, y[:, 0]).predict(Xt)
    assert y1.shape == (len(Xt),)
    assert m.fast_evaluator()(Xt[0]).shape == (1,)


def test_files_refuse_corrupt_truncated_and_foreign(tmp_path, data):
    X, y, _ = data
    m = Polynomial(degree=2).fit(X, y)
    path = save_surrogate(m, tmp_path / "p.npz")
    with pytest.raises(ModelFileError, match="expected 'surrogate/MARS'"):
        load_surrogate(path, family="MARS")
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ModelFileError):
        load_surrogate(tmp_path / "trunc.npz")
    flipped = bytearray(raw)
    flipped[len(raw) - 200] ^= 0xFF  # inside the last array's data
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(ModelFileError):
        load_surrogate(tmp_path / "flip.npz")
    (tmp_path / "foreign.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(ModelFileError, match="not a surrosim model file"):
        load_surrogate(tmp_path / "foreign.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ModelFileError, match="no __header__"):
        load_surrogate(tmp_path / "plain.npz")
    with pytest.raises(ModelFileError, match="not a surrosim surrogate"):
        save_surrogate(object(), tmp_path / "x.npz")


def test_errors_name_the_problem(data):
    X, y, _ = data
    with pytest.raises(NotFittedError):
        Polynomial().predict(X)
    m = Polynomial(degree=1).fit(X, y)
    with pytest.raises(ValueError, match="X has 5 features, but Polynomial is expecting 6"):
        m.predict(X[:, :5])
    with pytest.raises(ValueError, match="degree"):
        Polynomial(degree=-1).fit(X, y)


def test_mars_row_cap_finds_the_hinge_from_a_sample_and_refits_on_all_rows():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (3000, 3))
    y = 3 * np.maximum(0, X[:, 0] - 0.2) - np.maximum(0, 0.1 - X[:, 1]) + 0.5 * X[:, 2]
    capped = MARS(max_points=400, random_state=0).fit(X, y)
    assert rel_max(y, capped.predict(X)) < 2e-2
    again = MARS(max_points=400, random_state=0).fit(X, y)
    np.testing.assert_array_equal(capped.coef_, again.coef_)  # the sample is seeded
    # the coefficients come from every row: least squares on the capped basis over all rows
    B = capped._basis((X - capped.x_mean_) / capped.x_scale_)
    ys = (y - capped.y_mean_[0]) / capped.y_scale_[0]
    assert np.linalg.norm(B @ capped.coef_[:, 0] - ys) <= np.linalg.norm(B @ np.linalg.lstsq(B, ys, rcond=None)[0] - ys) * (1 + 1e-9)


def test_tree_keeps_a_rare_switch_that_a_smooth_family_rounds_away():
    # a 4-gear shift schedule: up one gear when the speed passes 8 m/s per gear, at most once
    # every 20 steps; the gear is rounded after each step (StepMap(discrete=...))
    rng = np.random.default_rng(3)
    runs_u, runs_y = [], []
    for _ in range(30):
        v = np.cumsum(np.clip(rng.normal(0.12, 0.2, 400), -0.3, 0.5)).clip(0, 40)
        g, timer, gears = 1.0, 20, []
        for vk in v:
            if timer >= 20 and g < 4 and vk > 8 * g:
                g, timer = g + 1, 0
            timer += 1
            gears.append(g)
        runs_u.append(v[:, None])
        runs_y.append(np.array(gears)[:, None])
    fit_u, fit_y = runs_u[:20], runs_y[:20]
    hits = {}
    for name, est in (("Tree", Tree(min_samples_leaf=1)), ("Polynomial", Polynomial(degree=2))):
        m = StepMap(est, input_lags=[0], output_lags=[1], discrete=[0]).fit(fit_u, fit_y)
        free = [m.simulate(u, y[:1]) for u, y in zip(runs_u[20:], runs_y[20:], strict=True)]
        hits[name] = float(np.mean([np.mean(f[:, 0] == y[:, 0]) for f, y in zip(free, runs_y[20:], strict=True)]))
    assert hits["Tree"] > 0.97, hits         # shifts within a few steps of the schedule
    assert hits["Polynomial"] < 0.6, hits    # the averaged jump rounds to "no shift": stuck in a low gear


def test_tree_nodes_are_exported_and_leaves_are_piecewise_constant():
    X = np.linspace(-1, 1, 200)[:, None]
    y = np.where(X[:, 0] > 0.3, 2.0, -1.0)
    m = Tree(min_samples_leaf=1).fit(X, y)
    assert m.depth_ == 1 and m.feature_.tolist() == [0, -1, -1]
    np.testing.assert_allclose(m.predict(np.array([[0.29], [0.31]])), [-1.0, 2.0])
    with pytest.raises(ValueError, match="min_samples_leaf"):
        Tree(min_samples_leaf=0).fit(X, y)
