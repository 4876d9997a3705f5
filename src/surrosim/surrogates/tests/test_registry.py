"""The family registry: one entry per family, and every user of families reads it."""

from __future__ import annotations

import numpy as np
import optuna
import pytest

from surrosim._safeio import load_arrays
from surrosim.errors import ModelFileError, ValidationError
from surrosim.surrogates import (
    DEFAULT_FAMILIES,
    FAMILIES,
    FAMILY_NAMES,
    QUICK_FAMILIES,
    REGISTRY,
    StepMap,
    Surrogate,
    load_step_map,
    load_surrogate,
    save_step_map,
    save_surrogate,
    select_step_map,
)
from surrosim.surrogates.bench import bench_latency
from surrosim.surrogates.symmetric import Symmetric

X = np.random.default_rng(0).uniform(-1, 1, (60, 2))
Y = np.c_[np.sin(2 * X[:, 0]) + X[:, 1] ** 2, (X[:, 0] > 0.2).astype(float)]
#: Small settings per family so that every test fits each family in well under a second.
SMALL = {"Kriging": {"max_points": 30}, "MARS": {"max_terms": 8}, "ANN": {"hidden_layer_sizes": (4,), "max_iter": 60}}


def test_the_registry_lists_each_family_once_under_its_class_name_and_file_kind():
    assert list(REGISTRY) == ["Polynomial", "Kriging", "RBF", "MARS", "ANN", "Tree"]
    for name, fam in REGISTRY.items():
        assert fam.name == name == fam.cls.family
        assert issubclass(fam.cls, Surrogate)
        assert fam.kind == f"surrogate/{name}"
        assert FAMILIES[name] is fam.cls


def test_the_default_orders_are_those_selection_and_builds_always_used():
    # the order seeds each family's Optuna study (seed + position) and breaks ties: it must not move
    assert FAMILY_NAMES == ("Polynomial", "Kriging", "RBF", "MARS", "ANN")
    assert DEFAULT_FAMILIES == ("Polynomial", "MARS", "ANN", "RBF", "Kriging")
    assert QUICK_FAMILIES == ("Polynomial", "ANN", "Kriging")
    assert [repr(REGISTRY[n].make_quick()) for n in QUICK_FAMILIES] == [
        "Polynomial(degree=1)", "ANN(hidden_layer_sizes=(16,), max_iter=300)", "Kriging(max_points=200)"]   # 200: the mass-spring FMU pair's 6-input maps need them
    assert repr(REGISTRY["MARS"].make_quick()) == "MARS()"   # no quick settings: the defaults


def test_the_registry_cannot_be_changed_from_outside():
    with pytest.raises(TypeError):
        FAMILIES["Other"] = REGISTRY["Tree"].cls   # type: ignore[index]
    with pytest.raises(TypeError):
        REGISTRY["ANN"].quick["max_iter"] = 1        # type: ignore[index]


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_registered_family_saves_under_its_kind_and_loads_back(name, tmp_path):
    est = REGISTRY[name].make(**SMALL.get(name, {})).fit(X, Y)
    path = save_surrogate(est, tmp_path / "m.npz")
    meta, _ = load_arrays(path, REGISTRY[name].kind)           # refuses another kind
    assert meta["family"] == name
    back = load_surrogate(path, family=name)
    np.testing.assert_array_equal(back.predict(X), est.predict(X))
    other = next(n for n in REGISTRY if n != name)
    with pytest.raises(ModelFileError, match=REGISTRY[other].kind):
        load_surrogate(path, family=other)


@pytest.mark.parametrize("name", list(REGISTRY))
def test_every_registered_family_is_a_member_a_step_map_file_may_hold_inside_symmetric(name, tmp_path):
    u = np.random.default_rng(1).uniform(-1, 1, (120, 1))
    y = np.zeros((120, 1))
    for k in range(1, 120):
        y[k] = 0.8 * y[k - 1] + 0.2 * u[k - 1, 0] ** 2
    # regressor [u(t), y(t - 1)]: u odd, y even
    sm = StepMap(Symmetric(REGISTRY[name].make(**SMALL.get(name, {})), [0, 1], [-1.0, 1.0], [0], [1.0]),
                 input_lags=[0], output_lags=1).fit(u, y)
    save_step_map(tmp_path / "s.npz", sm)
    back = load_step_map(tmp_path / "s.npz")
    assert type(back.estimator_.estimator_) is REGISTRY[name].cls
    np.testing.assert_array_equal(back.simulate(u, y), sm.simulate(u, y))


@pytest.mark.parametrize("name", [n for n in REGISTRY if REGISTRY[n].space is not None])
def test_each_search_space_gives_parameters_its_family_fits_with(name):
    fam = REGISTRY[name]
    study = optuna.create_study(sampler=optuna.samplers.TPESampler(seed=0))
    for _ in range(4):
        trial = study.ask()
        params = fam.space(trial, X.shape[0], X.shape[1])
        assert params, f"{name}: an empty search space"
        est = fam.make(**{**SMALL.get(name, {}), **params}).fit(X, Y)
        assert np.all(np.isfinite(est.predict(X)))
        study.tell(trial, 0.0)


def test_selection_by_name_takes_every_registered_family_and_names_an_unknown_one():
    u = np.random.default_rng(2).uniform(-1, 1, (300, 1))
    y = np.zeros((300, 1))
    for k in range(1, 300):
        y[k] = 0.9 * y[k - 1] + 0.1 * u[k - 1, 0]
    runs = [(u[a:a + 100], y[a:a + 100]) for a in (0, 100, 200)]
    report = select_step_map(runs, families=["Tree", "Polynomial"], cv=3, n_trials=2, seed=0,
                             step_map=StepMap(REGISTRY["Polynomial"].make(), input_lags=1, output_lags=1))
    assert {c.family for c in report.candidates} == {"Tree", "Polynomial"}
    assert {c.trial for c in report.candidates} == {0, 1}
    assert all(np.isfinite(c.score) for c in report.candidates)
    with pytest.raises(ValidationError, match=r"family 'Krigin' is not one of \['Polynomial', 'Kriging'"):
        select_step_map(runs, families=["Krigin"], cv=3, n_trials=1)


def test_the_latency_bench_times_every_registered_family_against_a_library_equivalent():
    rows = bench_latency(n_features=2, n_points=60, n_outputs=2, repeats=5)
    assert [r["family"] for r in rows] == list(REGISTRY)
    for r in rows:
        assert r["max_rel_diff"] < 1e-9, r["family"]       # the compiled path is predict
        for key in ("fast", "predict", "library"):   # each path was timed (no family lacks its library call)
            assert np.isfinite([r[f"{key}_median_us"], r[f"{key}_p99_us"]]).all(), (r["family"], key)


def test_the_latency_bench_names_an_unregistered_family():
    with pytest.raises(ValidationError, match="'Tre'; did you mean 'Tree'"):
        bench_latency(["Polynomial", "Tre"])
