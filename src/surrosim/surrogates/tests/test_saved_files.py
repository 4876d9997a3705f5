"""Model files written by an earlier surrosim keep loading, predicting as they did, and save back unchanged.

The files in ``saved/`` were written by :func:`write_saved_files` at commit 6ce8c69, before
the family registry (``surrosim.surrogates.registry``) replaced the four lists of families:
one file per family (``save_surrogate``), and step maps holding the two wrappers whose
loading looks members up by family name (``Symmetric`` of a family, ``Residual`` of two).
``saved/expected.json`` holds what each predicted on a fixed probe when it was written.
Rerun :func:`write_saved_files` only to add a file; never to make a failing test pass.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from surrosim._safeio import load_arrays
from surrosim.errors import ModelFileError
from surrosim.surrogates import (
    ANN,
    MARS,
    RBF,
    Kriging,
    Polynomial,
    StepMap,
    Tree,
    load_step_map,
    load_surrogate,
    save_step_map,
    save_surrogate,
)
from surrosim.surrogates.residual import Residual
from surrosim.surrogates.symmetric import Symmetric

SAVED = Path(__file__).parent / "saved"
FAMILY_FILES = {"Polynomial": "polynomial.npz", "Kriging": "kriging.npz", "RBF": "rbf.npz", "MARS": "mars.npz",
                "ANN": "ann.npz", "Tree": "tree.npz"}
STEP_MAP_FILES = ("step_map_symmetric.npz", "step_map_residual.npz")
PROBE = np.random.default_rng(7).uniform(-1.1, 1.1, (12, 2))
STEPS = 40


def _data() -> tuple[np.ndarray, np.ndarray]:
    X = np.random.default_rng(0).uniform(-1, 1, (80, 2))
    return X, np.c_[np.sin(2 * X[:, 0]) + X[:, 1] ** 2, (X[:, 0] > 0.2).astype(float)]


def _trajectory() -> tuple[np.ndarray, np.ndarray]:
    """A first-order lag driven by sines: inputs (a, b), output y even in a (the regressor's mirror: a odd)."""
    t = np.arange(200) * 0.05
    u = np.c_[np.sin(t), np.cos(0.7 * t)]
    y = np.zeros((200, 1))
    for k in range(1, 200):
        y[k] = 0.9 * y[k - 1] + 0.1 * (u[k - 1, 1] + u[k - 1, 0] ** 2)
    return u, y


def _predictions(name: str, model) -> list[list[float]]:
    if name in STEP_MAP_FILES:
        u, y = _trajectory()
        return model.simulate(u[:STEPS], y[:STEPS]).tolist()
    return model.predict(PROBE).tolist()


def write_saved_files(folder: Path) -> None:
    """Fit small seeded models, save them into ``folder`` and record their predictions (how ``saved/`` was made)."""
    folder.mkdir(parents=True, exist_ok=True)
    X, Y = _data()
    makers = {"Polynomial": Polynomial(degree=2), "Kriging": Kriging(kernel="rbf", max_points=30, random_state=0),
              "RBF": RBF(random_state=0), "MARS": MARS(max_terms=8, random_state=0),
              "ANN": ANN(hidden_layer_sizes=(4,), max_iter=60, random_state=0), "Tree": Tree(min_samples_leaf=3)}
    expected = {}
    for name, est in makers.items():
        est.fit(X, Y)
        save_surrogate(est, folder / FAMILY_FILES[name])
        expected[FAMILY_FILES[name]] = _predictions(name, est)
    u, y = _trajectory()
    maps = {"step_map_symmetric.npz": StepMap(Symmetric(Polynomial(degree=2), [0, 1, 2, 3, 4],
                                                        [-1.0, 1.0, -1.0, 1.0, 1.0], [0], [1.0]),
                                              input_lags=1, output_lags=1),
            "step_map_residual.npz": StepMap(Residual(Polynomial(degree=1), Tree(min_samples_leaf=5), random_state=0),
                                             input_lags=1, output_lags=1)}
    for file, sm in maps.items():
        sm.fit(u, y)
        save_step_map(folder / file, sm)
        expected[file] = _predictions(file, sm)
    (folder / "expected.json").write_text(json.dumps(expected, indent=1) + "\n", encoding="utf-8")


def _expected() -> dict[str, list]:
    return json.loads((SAVED / "expected.json").read_text(encoding="utf-8"))


@pytest.mark.parametrize("family", list(FAMILY_FILES))
def test_a_surrogate_file_written_before_loads_as_its_family_and_predicts_as_it_did(family):
    path = SAVED / FAMILY_FILES[family]
    est = load_surrogate(path)
    assert type(est).__name__ == family
    assert type(load_surrogate(path, family=family)) is type(est)
    np.testing.assert_allclose(est.predict(PROBE), _expected()[FAMILY_FILES[family]], rtol=1e-12, atol=1e-12)
    ev = est.fast_evaluator()
    np.testing.assert_allclose([ev(np.ascontiguousarray(x)).copy() for x in PROBE], est.predict(PROBE),
                               rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("family", list(FAMILY_FILES))
def test_a_surrogate_file_written_before_refuses_another_family(family):
    other = "Tree" if family != "Tree" else "Polynomial"
    with pytest.raises(ModelFileError, match=f"surrogate/{other}"):
        load_surrogate(SAVED / FAMILY_FILES[family], family=other)


@pytest.mark.parametrize("file", STEP_MAP_FILES)
def test_a_step_map_file_written_before_loads_its_wrapped_members_and_runs_free_as_it_did(file):
    sm = load_step_map(SAVED / file)
    inner = sm.estimator_
    if file == "step_map_symmetric.npz":
        assert isinstance(inner, Symmetric) and isinstance(inner.estimator_, Polynomial)
    else:
        assert isinstance(inner, Residual)
        assert isinstance(inner.base_, Polynomial) and isinstance(inner.correction_, Tree)
    np.testing.assert_allclose(_predictions(file, sm), _expected()[file], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("file", [*FAMILY_FILES.values(), *STEP_MAP_FILES])
def test_a_file_written_before_saves_back_with_the_same_kind_metadata_and_arrays(file, tmp_path):
    old = SAVED / file
    kind = "surrogate/StepMap" if file in STEP_MAP_FILES else f"surrogate/{next(k for k, v in FAMILY_FILES.items() if v == file)}"
    new = tmp_path / file
    if file in STEP_MAP_FILES:
        save_step_map(new, load_step_map(old))
    else:
        save_surrogate(load_surrogate(old), new)
    meta_old, arrays_old = load_arrays(old, kind)
    meta_new, arrays_new = load_arrays(new, kind)
    assert meta_new == meta_old
    assert sorted(arrays_new) == sorted(arrays_old)
    for name, a in arrays_old.items():
        assert arrays_new[name].dtype == a.dtype
        np.testing.assert_array_equal(arrays_new[name], a)
