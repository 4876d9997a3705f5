"""Edited GSBM files, re-hashed (file hashes and model hash): refused before the compiled cascade runs."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from surrosim.errors import ModelFileError
from surrosim.gsbm import GSBM, Envelope, load_gsbm, save_gsbm
from surrosim.gsbm.files import _hash
from surrosim.surrogates import Tree
from surrosim.testing import rehash_model_file

from .test_cascade import DT, fit_stages, inputs


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A polynomial stage then a tree stage, with an envelope; the file and the model."""
    poly, _ = fit_stages()
    _, tree = fit_stages(family=Tree(min_samples_leaf=5))
    U = np.vstack([inputs(400, s) for s in range(2)])
    g = GSBM([poly, tree], dt=DT, input_names=("u1", "u2"), output_names=("y1", "y2"),
             envelope=Envelope.from_data(("u1", "u2"), U, radius_quantile=0.99))
    path = tmp_path_factory.mktemp("gsbm_fuzz") / "gsbm.npz"
    save_gsbm(g, path)
    return path, g


def edit_gsbm(src, tmp_path, edit):
    """Copy ``src``, let ``edit(wiring, arrays)`` change it and re-hash the model hash and the file."""
    path = tmp_path / "edited.npz"
    shutil.copy(src, path)

    def both(meta, arrays):
        edit(meta["wiring"], arrays)
        meta["model_hash"] = _hash(meta["wiring"], arrays)
    rehash_model_file(path, both)
    return path


def test_an_unedited_rehashed_gsbm_runs_identically(saved, tmp_path):
    path, g = saved
    loaded = load_gsbm(edit_gsbm(path, tmp_path, lambda wiring, arrays: None))
    U = inputs(200, 9)
    np.testing.assert_array_equal(loaded.simulate(U), g.simulate(U))


def _arr(name, fn):
    def edit(wiring, arrays):
        arrays[name] = fn(arrays[name].copy())
    return edit


def _wiring(fn):
    def edit(wiring, arrays):
        fn(wiring)
    return edit


def _feature(a):
    a[0] = 10**9
    return a


@pytest.mark.parametrize("edit, match", [
    (_arr("stage1.estimator.feature", _feature), r"stage 1 'submodel_2'.*'feature' holds 1000000000"),
    (_arr("stage1.estimator.children", lambda c: c * 0), r"stage 1 'submodel_2'.*array 'children'"),
    (_arr("stage0.estimator.coef", lambda c: c * np.nan), r"stage 0 'submodel_1'.*'coef' holds nan"),
    (_arr("stage0.estimator.coef", lambda c: c[:-1]), r"stage 0 'submodel_1'.*'coef' has shape"),
    (_arr("stage0.estimator.exponents", lambda e: e + 3), r"'exponents' is not the monomials"),
    (_arr("envelope.lo", lambda a: a * np.nan), r"envelope .*lo <= hi"),
    (_wiring(lambda w: w.update(dt=1e300)), r"dt = 1e\+300 s is outside \[1e-06, 1\] s"),
    (_wiring(lambda w: w.update(dt=1e-300)), r"dt = 1e-300 s is outside"),
    (_wiring(lambda w: w.update(dt="fast")), r"wiring incomplete .*'fast'"),
    (_wiring(lambda w: w["stages"][1].update(phase=7)), r"phase = 7, expected an integer in \[0, 0\]"),
    (_wiring(lambda w: w["stages"][0]["step_map"]["params"].update(output_lags=10**9)), r"'params.output_lags'"),
    (_wiring(lambda w: w.update(stages="all")), r"not a GSBM file"),
])
def test_an_edited_gsbm_is_refused_naming_the_file_stage_and_member(saved, tmp_path, edit, match):
    path = edit_gsbm(saved[0], tmp_path, edit)
    with pytest.raises(ModelFileError, match=match) as info:
        load_gsbm(path)
    assert str(path) in str(info.value)
