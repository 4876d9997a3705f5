"""Sampling runs: parts per scenario, same data on every executor, resume after SIGKILL, training rows."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pandas as pd
import pytest

from surrosim.errors import ValidationError
from surrosim.sampling import (
    DatasetError,
    read_dataset,
    sample_runs,
    simulate_scenario,
    training_set,
)
from surrosim.sampling.tests.plant import make_model, scenarios

CONFIG = {"model": "driven_plant", "seed": 0}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("reference")
    run = sample_runs(make_model, scenarios(8), out_dir=out, config=CONFIG, workers=1)
    return out, run


def test_one_part_per_scenario_with_every_signal_and_state(reference):
    out, run = reference
    assert sorted(run.written) == [f"s{j:03d}" for j in range(8)] and run.skipped == ()
    assert run.scenario_seconds == pytest.approx(8 * 400 * 1e-3)
    df = read_dataset(run.dataset.path)
    model = make_model()
    assert list(df.columns) == ["scenario", "dt", "time", *model.signal_columns, *model.state_columns,
                                "solver_iterations", "solver_failed"]
    sc = scenarios(8)[5]
    rec = simulate_scenario(make_model(), sc)
    part = df[df["scenario"] == sc.id]
    np.testing.assert_array_equal(part["position"].to_numpy(), rec.column("position")[:, 0])
    np.testing.assert_array_equal(part["plant.v"].to_numpy(), rec.column("plant.v")[:, 0])
    np.testing.assert_array_equal(part["command"].to_numpy(), sc.inputs[:, 0])
    assert part["plant.x"].iloc[0] == sc.x0[1]


def test_rerun_with_same_config_skips_everything(reference):
    out, run = reference
    again = sample_runs(make_model, scenarios(8), out_dir=out, config=CONFIG, workers=1)
    assert again.written == () and sorted(again.skipped) == sorted(run.written)


def test_other_config_or_scenarios_are_refused(reference):
    out, _ = reference
    with pytest.raises(DatasetError, match="differing keys"):
        sample_runs(make_model, scenarios(8), out_dir=out, config={**CONFIG, "seed": 1}, workers=1)
    with pytest.raises(DatasetError, match="scenarios"):
        sample_runs(make_model, scenarios(9), out_dir=out, config=CONFIG, workers=1)


@pytest.mark.slow  # compiles the model in fresh processes (or at a second step)
def test_two_processes_and_dask_give_the_serial_dataset(reference, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, _ = reference
    expected = read_dataset(out)
    pooled = sample_runs(make_model, scenarios(8), out_dir=tmp_path / "pool", config=CONFIG, workers=2)
    pd.testing.assert_frame_equal(read_dataset(pooled.dataset.path), expected)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                                  host="127.0.0.1", dashboard_address=None) as cluster:
        via = sample_runs(make_model, scenarios(8), out_dir=tmp_path / "dask", config=CONFIG,
                          scheduler=cluster.scheduler_address, n_batches=3)
    pd.testing.assert_frame_equal(read_dataset(via.dataset.path), expected)


_SCRIPT = textwrap.dedent("""
    import sys
    from surrosim.sampling import sample_runs
    from surrosim.sampling.tests.plant import make_model, scenarios, slow_simulate
    if __name__ == "__main__":
        sample_runs(make_model, scenarios(24), out_dir=sys.argv[1], config={"model": "driven_plant"},
                    workers=1, n_batches=24, simulate=slow_simulate)
""")


@pytest.mark.slow  # compiles the model in fresh processes (or at a second step)
def test_killed_run_resumes_to_the_uninterrupted_dataset(tmp_path):
    out = tmp_path / "killed"
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT)
    proc = subprocess.Popen([sys.executable, str(script), str(out)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while len(list(out.glob("*.parquet"))) < 3:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no parts appeared within 120 s"
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)   # the script and anything it started
        proc.wait()
    done = sorted(p.stem for p in out.glob("*.parquet"))
    assert 3 <= len(done) < 24
    resumed = sample_runs(make_model, scenarios(24), out_dir=out, config={"model": "driven_plant"}, workers=1)
    assert sorted(resumed.skipped) == done and len(resumed.written) == 24 - len(done)
    assert not list(out.glob(".*.part"))
    fresh = sample_runs(make_model, scenarios(24), out_dir=tmp_path / "fresh",
                        config={"model": "driven_plant"}, workers=1)
    pd.testing.assert_frame_equal(read_dataset(out), read_dataset(fresh.dataset.path))


@pytest.mark.slow  # compiles the model in fresh processes (or at a second step)
def test_dt_list_runs_every_scenario_at_every_step(tmp_path):
    run = sample_runs(make_model, scenarios(2), out_dir=tmp_path, config=CONFIG, workers=1,
                      dt_list=[1e-3, 4e-3])
    assert sorted(run.written) == ["s000.dt=0.001", "s000.dt=0.004", "s001.dt=0.001", "s001.dt=0.004"]
    df = read_dataset(tmp_path)
    coarse = df[(df["scenario"] == "s000") & (df["dt"] == 4e-3)]
    fine = df[(df["scenario"] == "s000") & (df["dt"] == 1e-3)]
    assert len(coarse) == 100 and len(fine) == 400
    np.testing.assert_allclose(coarse["command"].to_numpy(), fine["command"].to_numpy()[::4])
    np.testing.assert_allclose(coarse["time"].to_numpy(), np.arange(100) * 4e-3)


def test_bad_calls(tmp_path):
    sc = scenarios(2)
    with pytest.raises(ValidationError, match="more than once"):
        sample_runs(make_model, [sc[0], sc[0]], out_dir=tmp_path, config=CONFIG, workers=1)
    with pytest.raises(ValidationError, match="dt="):
        sample_runs(lambda: make_model(), sc, out_dir=tmp_path, config=CONFIG, workers=1, dt_list=[1e-3])
    with pytest.raises(ValidationError, match="Scenario"):
        sample_runs(make_model, [sc[0].inputs], out_dir=tmp_path, config=CONFIG, workers=1)


# ------------------------------------------------------------------------------ training rows
def test_training_rows_reproduce_each_subsystem(reference):
    out, _ = reference
    df = read_dataset(out)
    model = make_model()
    for sub in model.system.subsystems:
        u = [c for p in sub.inputs for c in p.columns]
        y = [c for p in sub.outputs for c in p.columns]
        x = [f"{sub.name}.{c}" for c in sub.state_names()]
        ts = training_set(df, inputs=u + x + y, outputs=x, output_lags=0)
        assert ts.X.shape == (8 * 399, len(u) + len(x) + len(y))
        feats = ts.to_frame()
        yk, xn = sub.step(0.0, model.dt, {c: feats[c].to_numpy() for c in u}, feats[x].to_numpy())
        for c in y:                      # outputs at step k from the inputs and states at k
            np.testing.assert_allclose(yk[c], feats[c].to_numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(xn, ts.Y, rtol=0, atol=1e-12)   # states at k + 1
        assert set(ts.groups) == {f"s{j:03d}" for j in range(8)}


def test_training_lags_stay_inside_each_scenario(reference):
    out, _ = reference
    df = read_dataset(out)
    ts = training_set(df, inputs=["command", "drive_force"], outputs=["position", "velocity"],
                      lags={"command": 2}, output_lags=2)
    assert ts.feature_names == ("command", "command@k-1", "command@k-2", "drive_force",
                                "position", "position@k-1", "velocity", "velocity@k-1")
    assert ts.target_names == ("position@k+1", "velocity@k+1")
    assert ts.X.shape[0] == 8 * (400 - 1 - 2)
    s = df[df["scenario"] == "s003"]
    rows = ts.groups == "s003"
    np.testing.assert_array_equal(ts.X[rows, 2], s["command"].to_numpy()[:-3])
    np.testing.assert_array_equal(ts.X[rows, 0], s["command"].to_numpy()[2:-1])
    np.testing.assert_array_equal(ts.Y[rows, 0], s["position"].to_numpy()[3:])
    np.testing.assert_array_equal(ts.time[rows], s["time"].to_numpy()[2:-1])
    with pytest.raises(ValidationError, match="no columns"):
        training_set(df, inputs=["comand"], outputs=["position"])
    with pytest.raises(ValidationError, match="twice"):
        training_set(df, inputs=["position"], outputs=["position"])


def test_only_the_named_states_are_kept(tmp_path):
    model = make_model()
    keep = (model.state_columns[-1],)
    run = sample_runs(make_model, scenarios(2), out_dir=tmp_path / "d", config=CONFIG, workers=1, states=keep)
    df = read_dataset(run.dataset.path)
    assert [c for c in df.columns if c in model.state_columns] == list(keep)
    assert all(c in df.columns for c in model.signal_columns)
    with pytest.raises(ValidationError, match="are not state columns of the model"):
        sample_runs(make_model, scenarios(2), out_dir=tmp_path / "e", config=CONFIG, workers=1, states=("nope.x",))
