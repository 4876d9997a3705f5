"""Sampling on Dask workers that live in another folder than the caller."""

import os

import pandas as pd
import pytest

from surrosim.sampling import read_dataset, sample_runs
from surrosim.sampling.tests.plant import make_model, scenarios

CONFIG = {"model": "driven_plant", "seed": 0}


@pytest.mark.slow   # starts a worker process, which compiles the model
def test_a_relative_dataset_folder_is_written_where_the_caller_means(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    started_in, caller_in = tmp_path / "worker", tmp_path / "caller"
    started_in.mkdir()
    caller_in.mkdir()
    monkeypatch.chdir(started_in)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        monkeypatch.chdir(caller_in)   # the worker stays in started_in
        via = sample_runs(make_model, scenarios(3), out_dir="rel/dataset", config=CONFIG,
                          scheduler=cluster.scheduler_address, n_batches=2)
    local = sample_runs(make_model, scenarios(3), out_dir=tmp_path / "local", config=CONFIG, workers=1)
    assert len(via.written) == 3 and not (started_in / "rel").exists()
    assert os.path.samefile(via.dataset.path, caller_in / "rel" / "dataset")
    pd.testing.assert_frame_equal(read_dataset(caller_in / "rel" / "dataset"), read_dataset(local.dataset.path))
