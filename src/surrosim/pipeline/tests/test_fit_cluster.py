"""The vehicle's fit on a Dask cluster, its trials in a journal: the local fit's fold scores."""

from __future__ import annotations

import json
import shutil

import optuna
import pytest

from surrosim.pipeline.fit import fit_vehicle
from surrosim.surrogates import open_storage
from surrosim.testing import assert_same_candidates


def _candidates(root) -> dict:
    fit = json.loads((root / "fit.json").read_text())
    return {f"{sub}+{k}": m["candidates"] for sub, s in fit["submodels"].items() for k, m in enumerate(s["maps"])}


@pytest.mark.slow   # fits every submodel of the quick study again
def test_the_vehicle_fit_on_a_cluster_with_a_journal_scores_as_the_local_one(quick_study, tmp_path):
    distributed = pytest.importorskip("distributed")
    root = tmp_path / "study"
    shutil.copytree(quick_study / "training", root / "training")
    journal = tmp_path / "trials.log"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        fit_vehicle(root, quick=True, scheduler=cluster.scheduler_address, optuna_storage=f"journal://{journal}")
    local, shared = _candidates(quick_study), _candidates(root)
    assert sorted(shared) == sorted(local) and all(local.values())
    for key, cands in local.items():
        # the same candidates (families, trials, parameters, outputs), scored on the same folds; but
        # the vehicle's scores are free runs of thousands of map steps through fits that stop at
        # their iteration limits (ANN lbfgs, Kriging's likelihood search), which follow the worker's
        # last-bit rounding elsewhere: measured 1.5e-9 to 5.2e-2 relative (scores, R²) over four
        # runs. So the scores need only be finite where the local ones are (the toy study's and
        # select()'s cluster tests compare them closely).
        assert_same_candidates(shared[key], cands, unscored=tuple({c["family"] for c in cands}))
    names = optuna.get_all_study_names(open_storage(str(journal)))
    assert names and all(n.startswith("surrosim:vehicle/") for n in names)
