"""A study build on a Dask cluster with its trials in a journal: the local build's data and scores."""

from __future__ import annotations

import json

import numpy as np
import optuna
import pytest

from surrosim.errors import ValidationError
from surrosim.study import Study, build_study
from surrosim.study.engine import training_runs
from surrosim.surrogates import open_storage
from surrosim.testing import assert_same_candidates


def _candidates(root) -> dict:
    fit = json.loads((root / "fit.json").read_text())
    return {f"{sub}+{k}": m["candidates"] for sub, s in fit["submodels"].items() for k, m in enumerate(s["maps"])}


@pytest.mark.slow   # samples and fits the toy study again (the local build is the session's)
def test_a_build_on_a_cluster_with_a_journal_gives_the_local_dataset_and_fold_scores(toy_build, toy_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    journal = tmp_path / "trials.log"
    root = tmp_path / "cluster"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        build_study(Study.from_toml(toy_file), root, quick=True, workers=1, stages=("analyze", "sample", "fit"),
                    scheduler=cluster.scheduler_address, optuna_storage=str(journal))
    here, there = training_runs(toy_build.root), training_runs(root)
    assert sorted(here) == sorted(there) and len(here) > 0
    for name, cols in here.items():
        assert sorted(cols) == sorted(there[name])
        for c, v in cols.items():
            np.testing.assert_array_equal(there[name][c], v, err_msg=f"{name}.{c}")
    local, shared = _candidates(toy_build.root), _candidates(root)
    assert sorted(shared) == sorted(local) and all(local.values())
    # rounding on the worker (one BLAS thread there), compounded by free runs: 7.8e-12 measured
    # at the toy's 10-step stride, 1.8e-7 for a Kriging candidate at the 20-step one
    for key, cands in local.items():
        assert_same_candidates(shared[key], cands, rtol=1e-6)
    names = optuna.get_all_study_names(open_storage(str(journal)))
    assert names and all(n.startswith("surrosim:toy/") for n in names)


def test_a_bad_optuna_storage_is_refused_before_the_build_starts(toy_file, tmp_path):
    root = tmp_path / "b"
    with pytest.raises(ValidationError, match=r"optuna_storage: 'redis://h' .*journal"):
        build_study(Study.from_toml(toy_file), root, quick=True, workers=1, optuna_storage="redis://h")
    assert not root.exists()
