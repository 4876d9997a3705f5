"""Edited and re-hashed surrogate and step-map files: each ends in a ModelFileError or a correct result.

The files are built here from tiny fits, edited and written back with fresh hashes
(:func:`surrosim.testing.rehash_model_file`), so the integrity check passes and only the
loader's content checks stand between an edit and the compiled kernels (a segfault or a hang
before them).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from surrosim.errors import ModelFileError
from surrosim.surrogates import (
    ANN,
    MARS,
    RBF,
    Kriging,
    Polynomial,
    Tree,
    load_surrogate,
    save_surrogate,
)
from surrosim.surrogates.residual import Residual
from surrosim.surrogates.step_map import StepMap, load_step_map, save_step_map
from surrosim.surrogates.symmetric import Symmetric
from surrosim.testing import rehash_model_file

FAMILIES = {
    "Polynomial": lambda: Polynomial(degree=2),
    "Kriging": lambda: Kriging(kernel="rbf", max_points=30),
    "RBF": lambda: RBF(),
    "MARS": lambda: MARS(max_terms=8),
    "ANN": lambda: ANN(hidden_layer_sizes=(4,), max_iter=60),
    "Tree": lambda: Tree(min_samples_leaf=3),
}
X = np.random.default_rng(0).uniform(-1, 1, (60, 2))
Y = np.c_[np.sin(2 * X[:, 0]) + X[:, 1] ** 2, (X[:, 0] > 0.2).astype(float)]
PROBE = np.random.default_rng(1).uniform(-1.2, 1.2, (25, 2))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("fuzz")
    out = {}
    for name, make in FAMILIES.items():
        est = make().fit(X, Y)
        out[name] = (save_surrogate(est, root / f"{name}.npz"), est)
    return out


def _edited(files, tmp_path, family, edit):
    path = tmp_path / f"{family}.npz"
    shutil.copy(files[family][0], path)
    rehash_model_file(path, edit)
    return path


def _set(name, fn):
    def edit(meta, arrays):
        arrays[name] = fn(arrays[name])
    return edit


def _mutations(a: np.ndarray) -> dict:
    """Invalid variants of one array: a hostile or careless edit of each kind."""
    out = {"one row short": a[:-1], "one column more": np.concatenate([a, a[..., :1]], axis=-1) if a.ndim else a,
           "flattened": a.reshape(-1)[:-1] if a.size > 1 else a.reshape(1, 1),
           "empty": a[:0]}
    if a.dtype.kind == "f":
        out.update({"NaN": np.where(np.arange(a.size).reshape(a.shape) == 0, np.nan, a),
                    "inf": np.full_like(a, np.inf), "as int": a.astype(np.int64)})
    else:
        out.update({"1e9": np.full_like(a, 10**9), "-7": np.full_like(a, -7), "zeros": np.zeros_like(a),
                    "as float": a.astype(np.float64)})
    return out


def _correct(est, path) -> None:
    """The only other acceptable end: it loads and predict and the compiled path agree, finite."""
    m = load_surrogate(path)
    p = np.asarray(m.predict(PROBE))
    ev = m.fast_evaluator()
    fast = np.array([ev(x).copy() for x in PROBE])
    assert np.all(np.isfinite(p))
    np.testing.assert_allclose(fast, p.reshape(fast.shape), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("family", list(FAMILIES))
def test_an_unedited_rehashed_file_loads_and_predicts_identically(files, tmp_path, family):
    path, est = files[family]
    again = _edited(files, tmp_path, family, lambda meta, arrays: None)
    m = load_surrogate(again)
    np.testing.assert_array_equal(m.predict(PROBE), est.predict(PROBE))
    ev, ev0 = m.fast_evaluator(), est.fast_evaluator()
    for x in PROBE:
        np.testing.assert_array_equal(ev(x), ev0(x))


@pytest.mark.parametrize("family", list(FAMILIES))
def test_every_edited_array_is_refused_or_still_correct(files, tmp_path, family):
    path, est = files[family]
    _, arrays = est.to_arrays()
    refused = 0
    for name, a in arrays.items():
        for what, b in _mutations(np.asarray(a)).items():
            edited = _edited(files, tmp_path, family, _set(name, lambda _, b=b: b))
            try:
                _correct(est, edited)
            except ModelFileError as exc:
                msg = str(exc)
                assert str(edited) in msg and "\n" not in msg, (name, what, msg)
                refused += 1
    assert refused > 0


def test_a_tree_with_a_feature_index_of_1e9_is_refused(files, tmp_path):
    def edit(meta, arrays):
        arrays["feature"][0] = 10**9
    with pytest.raises(ModelFileError, match=r"Tree.npz.*'feature' holds 1000000000 at index \(0,\), expected values <= 1"):
        load_surrogate(_edited(files, tmp_path, "Tree", edit))


@pytest.mark.parametrize("children", ["zeros", "cycle", "out of range", "leaf with a child"])
def test_a_tree_whose_walk_could_loop_or_leave_the_nodes_is_refused(files, tmp_path, children):
    def edit(meta, arrays):
        c, f = arrays["children"], arrays["feature"]
        inner = int(np.flatnonzero(f >= 0)[-1])
        if children == "zeros":
            c[:] = 0
        elif children == "cycle":
            c[inner, 1] = 0           # back to the root: the walk would never end
        elif children == "out of range":
            c[inner, 0] = c.shape[0]
        else:
            c[int(np.flatnonzero(f < 0)[0])] = (1, 2)
    with pytest.raises(ModelFileError, match="array 'children'"):
        load_surrogate(_edited(files, tmp_path, "Tree", edit))


def test_a_tree_depth_that_would_stop_predict_early_is_refused(files, tmp_path):
    def edit(meta, arrays):
        meta["learned"]["depth"] = 1
    with pytest.raises(ModelFileError, match="'learned.depth' = 1, expected"):
        load_surrogate(_edited(files, tmp_path, "Tree", edit))


def test_nan_and_short_polynomial_coefficients_are_refused(files, tmp_path):
    with pytest.raises(ModelFileError, match=r"'coef' holds nan at index \(0, 0\), expected finite"):
        load_surrogate(_edited(files, tmp_path, "Polynomial", _set("coef", lambda c: c * np.nan)))
    with pytest.raises(ModelFileError, match=r"'coef' has shape \(5, 2\), expected \(6, 2\)"):
        load_surrogate(_edited(files, tmp_path, "Polynomial", _set("coef", lambda c: c[:-1])))


def test_a_degree_that_does_not_match_the_exponents_is_refused(files, tmp_path):
    def edit(meta, arrays):
        meta["learned"]["degree"] = 10**12   # the scratch of the compiled path is (n_features, degree + 1)
    with pytest.raises(ModelFileError, match="monomials of degree"):
        load_surrogate(_edited(files, tmp_path, "Polynomial", edit))


def test_counts_in_the_metadata_must_match_the_arrays(files, tmp_path):
    def edit(meta, arrays):
        meta["n_features_in"] = 5
    with pytest.raises(ModelFileError, match=r"'x_mean' has shape \(2,\), expected \(5,\)"):
        load_surrogate(_edited(files, tmp_path, "MARS", edit))

    def edit2(meta, arrays):
        meta["n_outputs"] = "2"
    with pytest.raises(ModelFileError, match="'n_outputs' = '2', expected an integer"):
        load_surrogate(_edited(files, tmp_path, "ANN", edit2))


# ------------------------------------------------------------------------------ step maps
def _trajectories():
    rng = np.random.default_rng(3)
    us, ys = [], []
    for _ in range(3):
        u = np.repeat(rng.uniform(-1, 1, (15, 1)), 10, axis=0)
        y = np.zeros((150, 1))
        for k in range(1, 150):
            y[k] = 0.9 * y[k - 1] + 0.1 * u[k]
        us.append(u)
        ys.append(y)
    return us, ys


@pytest.fixture(scope="module")
def step_map_file(tmp_path_factory):
    us, ys = _trajectories()
    sm = StepMap(Residual(Polynomial(degree=1), Tree(min_samples_leaf=5)), input_lags=1, output_lags=2).fit(us, ys)
    path = tmp_path_factory.mktemp("fuzz_sm") / "sm.npz"
    save_step_map(path, sm)
    return path, sm


@pytest.fixture(scope="module")
def symmetric_map_file(tmp_path_factory):
    """An odd system mirrored by a sign flip of every regressor and output (as the vehicle's maps)."""
    us, ys = _trajectories()
    inner = Symmetric(MARS(max_terms=6), x_perm=[0, 1, 2, 3], x_sign=[-1, -1, -1, -1], y_perm=[0], y_sign=[-1])
    sm = StepMap(inner, input_lags=1, output_lags=2).fit(us, ys)
    path = tmp_path_factory.mktemp("fuzz_sym") / "sm.npz"
    save_step_map(path, sm)
    return path, sm


@pytest.mark.parametrize("which", ["step_map_file", "symmetric_map_file"])
def test_every_edited_step_map_array_is_refused_or_still_runs_finite(which, request, tmp_path):
    src, sm = request.getfixturevalue(which)
    us, ys = _trajectories()
    _, arrays = sm.to_arrays()
    refused = 0
    for name, a in arrays.items():
        for what, b in _mutations(np.asarray(a)).items():
            path = _edited_sm((src, sm), tmp_path, _set(name, lambda _, b=b: b))
            try:
                m = load_step_map(path)
            except ModelFileError as exc:
                assert "sm.npz" in str(exc) and "\n" not in str(exc), (name, what, str(exc))
                refused += 1
                continue
            ev = m.fast_evaluator()
            ev.reset(us[0], ys[0])
            fast = np.array([ev.step(u).copy() for u in us[0][2:40]])
            assert np.all(np.isfinite(fast)) and np.all(np.isfinite(m.simulate(us[0][:40], ys[0][:2]))), (name, what)
    assert refused > 0


def _edited_sm(step_map_file, tmp_path, edit):
    path = tmp_path / "sm.npz"
    shutil.copy(step_map_file[0], path)
    rehash_model_file(path, edit)
    return path


def test_an_unedited_step_map_loads_and_runs_identically(step_map_file, tmp_path):
    us, ys = _trajectories()
    m = load_step_map(_edited_sm(step_map_file, tmp_path, lambda meta, arrays: None))
    np.testing.assert_array_equal(m.simulate(us[0], ys[0][:2]), step_map_file[1].simulate(us[0], ys[0][:2]))


@pytest.mark.parametrize("case, match", [
    ("lags of 1e9", "'params.input_lags' = 1000000000, expected an integer in"),
    ("stride of 1e12", "'params.stride' = 1000000000000, expected an integer in"),
    ("more inputs than the inner model takes", "the inner model takes 4 features, expected 6"),
    ("outputs", "'learned.n_outputs' = 3, expected 1"),
    ("tree member children", "correction.*array 'children'"),
    ("y range reversed", "'y_lo' and 'y_hi' give output 0"),
    ("unknown inner family", "not a StepMap file"),
])
def test_an_edited_step_map_is_refused_naming_the_file_and_the_member(step_map_file, tmp_path, case, match):
    def edit(meta, arrays):
        if case == "lags of 1e9":
            meta["params"]["input_lags"] = 10**9
        elif case == "stride of 1e12":
            meta["params"]["stride"] = 10**12
        elif case == "more inputs than the inner model takes":
            meta["learned"]["n_inputs"] = 2
        elif case == "outputs":
            meta["learned"]["n_outputs"] = 3
        elif case == "tree member children":
            arrays["estimator.correction.children"][:] = 0
        elif case == "y range reversed":
            arrays["y_lo"], arrays["y_hi"] = arrays["y_hi"] + 1.0, arrays["y_lo"]
        else:
            meta["estimator"]["family"] = "Pickle"
    with pytest.raises(ModelFileError, match=match) as info:
        load_step_map(_edited_sm(step_map_file, tmp_path, edit))
    assert "sm.npz" in str(info.value)


def test_a_mirror_that_does_not_cover_the_inner_model_is_refused(symmetric_map_file, tmp_path):
    def edit(meta, arrays):
        arrays["estimator.x_perm"], arrays["estimator.x_sign"] = arrays["estimator.x_perm"][:3], arrays["estimator.x_sign"][:3]
    with pytest.raises(ModelFileError, match="the inner model has 4 inputs and 1 outputs; the mirror maps cover 3 and 1"):
        load_step_map(_edited_sm(symmetric_map_file, tmp_path, edit))
