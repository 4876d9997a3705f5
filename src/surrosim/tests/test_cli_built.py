"""surrosim simulate / realtime / export-fmu on a build of a study file, as a user meets them
(one quick toy build for the module; the library: src/surrosim/study/tests/test_built.py)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from surrosim.cli import app
from surrosim.study import Study, build_study, load_input_scenario, simulate_built
from surrosim.study.tests._builds import MOVED, RAMPS, TOY, copy_build, moved_build, narrow_build

pytestmark = pytest.mark.slow
runner = CliRunner()
STUDY = TOY / "study.toml"
OUTS = ["position", "measured", "spring_force"]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return build_study(Study.from_toml(STUDY), tmp_path_factory.mktemp("toy-cli-built"), quick=True, workers=1).root


@pytest.fixture(scope="module")
def moved(built, tmp_path_factory):
    return moved_build(built, tmp_path_factory.mktemp("moved") / "build")


def _one_error(r, *needles: str) -> str:
    """The single `error:` message of a run that failed with exit status 2 and no traceback."""
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    text = " ".join(r.output.split())
    assert text.count("error:") == 1, r.output
    for n in needles:
        assert n in text, text
    return text


def _scenario(tmp_path, name: str, force: list[float], time: list[float] | None = None, **extra):
    path = tmp_path / f"{name}.json"
    t = time or [0.0, 0.5]
    path.write_text(json.dumps({"format": "surrosim-scenario", "version": 2, "name": name, "duration": t[-1],
                                "inputs": {"time": t, "force": force, **extra}}))
    return path


# ----------------------------------------------------------------------------- simulate
def test_simulate_writes_the_same_columns_for_the_gsbm_and_the_reference(built, tmp_path):
    g, r, r2 = tmp_path / "gsbm.csv", tmp_path / "ref.parquet", tmp_path / "ref2.csv"
    res = runner.invoke(app, ["simulate", str(RAMPS), "--model", str(built), "--out", str(g)])
    assert res.exit_code == 0 and "wrote" in res.output and "warning" not in res.output, res.output
    res = runner.invoke(app, ["simulate", str(RAMPS), "--model", "reference", "--study", str(STUDY), "--out", str(r)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["simulate", str(RAMPS), "--study", str(built), "--out", str(r2)])   # reference: default
    assert res.exit_code == 0, res.output
    dg, dr, dr2 = pd.read_csv(g), pd.read_parquet(r), pd.read_csv(r2)
    assert list(dg.columns) == list(dr.columns) == list(dr2.columns) == ["time", "force", *OUTS]
    assert len(dg) == len(dr) == 8000 and dg["time"].iloc[1] == pytest.approx(1e-3)
    np.testing.assert_array_equal(dg[["time", "force"]].to_numpy(), dr[["time", "force"]].to_numpy())
    assert dg["force"].max() == 25.0 and dg["force"].min() == -15.0            # the ramps, in N
    np.testing.assert_array_equal(dr.to_numpy(), dr2.to_numpy())               # study file or its build: one reference
    np.testing.assert_array_equal(dg.to_numpy(), simulate_built(built, RAMPS).to_numpy())   # CSV: exact
    assert not np.array_equal(dg[OUTS].to_numpy(), dr[OUTS].to_numpy())       # two models, not one written twice
    assert np.max(np.abs(dg["position"] - dr["position"])) < 0.5 * np.ptp(dr["position"])


def test_simulate_warns_of_a_start_away_from_rest_and_of_inputs_outside_training(built, moved, tmp_path):
    res = runner.invoke(app, ["simulate", str(_scenario(tmp_path, "hard", [40.0, 40.0])), "--model", str(moved),
                              "--out", str(tmp_path / "h.csv")])
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "warning: the scenario starts with force = 40 N (rest 0)" in text and "initial.json" in text
    assert pd.read_csv(tmp_path / "h.csv")["position"].iloc[0] == MOVED["position"]
    narrow = narrow_build(built, tmp_path / "narrow")
    res = runner.invoke(app, ["simulate", str(RAMPS), "--model", str(narrow), "--out", str(tmp_path / "n.csv")])
    assert res.exit_code == 0, res.output
    text = " ".join(res.output.split())
    assert "warning: input 'force' ran over [-15, 25], outside its training range [-10, 10]" in text
    assert "the GSBM extrapolates there" in text and "from t = 1.6" in text


def test_simulate_refuses_what_a_study_cannot_run(built, tmp_path):
    out = tmp_path / "o.csv"
    bad = _scenario(tmp_path, "bad", [0.0, 1.0], forc=[0.0, 1.0], torque=[0.0, 2.0])
    _one_error(runner.invoke(app, ["simulate", str(bad), "--model", str(built), "--out", str(out)]),
               "2 problems", "inputs.forc is not an input of the study; did you mean 'force'?",
               "inputs.torque is not an input of the study")
    _one_error(runner.invoke(app, ["simulate", str(bad), "--model", "reference", "--study", str(STUDY),
                                   "--out", str(out)]), "inputs.torque is not an input of the study")
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(empty), "--out", str(out)]),
               "is a study's scenario (version 2)", "(not a build of a study file)", "--model BUILD")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--out", str(out)]),
               "is a study's scenario (version 2)", "--model reference --study STUDY.toml")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--study", str(empty), "--out", str(out)]),
               "is a folder but not a build of a study file")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(built), "--study", str(STUDY),
                                   "--out", str(out)]), "records the study it was built from")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(built), "--params", str(bad),
                                   "--out", str(out)]), "a GSBM carries the parameters it was built with")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(built), "--plot", str(tmp_path / "p.png"),
                                   "--out", str(out)]), "--plot", "validation/*.png")
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(built), "--out", str(tmp_path / "o.txt")]),
               "expected a .csv or .parquet")
    old = copy_build(built, tmp_path / "old", without=("initial.json",))
    _one_error(runner.invoke(app, ["simulate", str(RAMPS), "--model", str(old), "--out", str(out)]),
               "has no initial.json", f"--out {old} --stage assemble`")
    assert not out.exists()


# ----------------------------------------------------------------------------- real time
def test_realtime_paces_the_gsbm_from_the_recorded_state(moved, tmp_path):
    out = tmp_path / "rt"
    res = runner.invoke(app, ["realtime", "--model", str(moved), "--scenario", str(RAMPS), "--duration", "0.2",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    report = json.loads((out / "report.json").read_text())
    assert report["steps"] == 200 and report["dt"] == 0.001 and report["guard"]["steps"] == 200
    assert report["guard"]["outside"] == 0 and report["guard"]["fallback"] is False
    assert report["initial_inputs"] == {"force": 0.0}
    rec = pd.read_csv(out / "recording.csv")
    cols = ["force", *OUTS]
    assert list(rec.columns[-4:]) == cols
    # every step runs (catch_up), so the recording is the GSBM's free run from the recorded state
    np.testing.assert_array_equal(rec[cols].to_numpy(), simulate_built(moved, RAMPS)[cols].to_numpy()[:200])
    assert rec["position"].iloc[0] == MOVED["position"]


def test_realtime_counts_steps_outside_training_and_takes_live_inputs(built, tmp_path):
    narrow = narrow_build(built, tmp_path / "narrow")
    hard = _scenario(tmp_path, "hard", [40.0, 40.0])
    out = tmp_path / "rt"
    res = runner.invoke(app, ["realtime", "--model", str(narrow), "--scenario", str(hard), "--duration", "0.05",
                              "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "starts with force = 40 N (rest 0)" in " ".join(res.output.split())
    guard = json.loads((out / "report.json").read_text())["guard"]
    assert guard["steps"] == 50 and guard["outside"] == 50 and guard["per_input"] == {"force": 50}
    assert guard["first_outside_step"] == 0 and guard["fallback_steps"] == 0
    res = runner.invoke(app, ["realtime", "--model", str(built), "--scenario", str(RAMPS), "--duration", "0.05",
                              "--udp-in", "127.0.0.1:0"])
    assert res.exit_code == 0, res.output
    report = json.loads(res.output[res.output.index("{"):])
    assert report["steps"] == 50 and report["input_packets"]["received"] == 0
    assert report["initial_inputs"] == {"force": 0.0}     # a live source holds the rest values until a packet


def test_realtime_refuses_the_fallback_and_a_bad_scenario_on_a_study_build(built, tmp_path):
    _one_error(runner.invoke(app, ["realtime", "--model", str(built), "--scenario", str(RAMPS), "--fallback"]),
               "--fallback", "not available on a study build", "run without --fallback")
    bad = _scenario(tmp_path, "bad", [0.0, 90.0], time=[0.0, 1.0])
    _one_error(runner.invoke(app, ["realtime", "--model", str(built), "--scenario", str(bad), "--duration", "0.01"]),
               "inputs.force[1] = 90 N is outside the input's range [-40, 40]")
    _one_error(runner.invoke(app, ["realtime", "--scenario", str(RAMPS), "--duration", "0.01"]),
               "is a study's scenario (version 2)")


# ----------------------------------------------------------------------------------- FMU
def test_the_fmu_validates_and_equals_simulate(moved, tmp_path):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from surrosim.realtime.fmu import simulate_fmu

    fmu, table = tmp_path / "toy.fmu", tmp_path / "gsbm.parquet"
    res = runner.invoke(app, ["export-fmu", str(moved), "--out", str(fmu)])
    assert res.exit_code == 0 and "wrote" in res.output, res.output
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == "toy" and float(md.defaultExperiment.stepSize) == 0.001
    assert [(v.name, v.causality) for v in md.modelVariables] == [("force", "input")] + [(c, "output") for c in OUTS]
    # the original system's interface: the study's force, the judged outputs' ports (toy_model.py)
    assert [(v.unit, v.min, v.max, v.start) for v in md.modelVariables] == \
        [("N", "-40.0", "40.0", "0.0"), ("m", "-2.0", "2.0", None), ("m", "-2.0", "2.0", None),
         ("N", "-60.0", "60.0", None)]
    res = runner.invoke(app, ["simulate", str(RAMPS), "--model", str(moved), "--out", str(table)])
    assert res.exit_code == 0, res.output
    df = pd.read_parquet(table)
    study = Study.from_toml(STUDY)
    U = load_input_scenario(RAMPS, study.inputs).inputs(study.inputs, study.system.dt)
    Y = simulate_fmu(fmu, U, study.system.dt)
    np.testing.assert_allclose(Y, df[OUTS].to_numpy(), rtol=0, atol=1e-9)
    assert Y[0, 0] == MOVED["position"]          # the FMU starts from the build's recorded state


def test_export_fmu_refuses_the_vehicles_flags_and_a_build_without_its_gsbm(built, tmp_path):
    for flags in (["--initial-speed", "0"], ["--also-speed", "5"]):
        _one_error(runner.invoke(app, ["export-fmu", str(built), "--out", str(tmp_path / "x.fmu"), *flags]),
                   flags[0], "the bundled vehicle's", "initial.json")
    nogsbm = copy_build(built, tmp_path / "nogsbm", without=("gsbm.npz",))
    _one_error(runner.invoke(app, ["export-fmu", str(nogsbm), "--out", str(tmp_path / "x.fmu")]),
               "holds no assembled GSBM (gsbm.npz)", f"--out {nogsbm}`")
    old = copy_build(built, tmp_path / "old", without=("initial.json",))
    _one_error(runner.invoke(app, ["export-fmu", str(old), "--out", str(tmp_path / "x.fmu")]),
               "has no initial.json", "--stage assemble")
    assert not (tmp_path / "x.fmu").exists()


def test_simulate_runs_several_study_scenarios_into_a_folder_and_says_which_failed(built, tmp_path):
    up, down = _scenario(tmp_path, "up", [0.0, 40.0]), _scenario(tmp_path, "down", [40.0, 0.0])
    res = runner.invoke(app, ["simulate", str(up), str(down), "--model", str(built), "--out", str(tmp_path / "runs")])
    assert res.exit_code == 0, res.output
    for f in (up, down):
        alone = tmp_path / f"{f.stem}-alone.csv"
        assert runner.invoke(app, ["simulate", str(f), "--model", str(built), "--out", str(alone)]).exit_code == 0
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "runs" / f"{f.stem}.csv"), pd.read_csv(alone))
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "surrosim-scenario", "version": 2, "name": "bad", "duration": 0.5,
                               "inputs": {"time": [0.0, 0.5], "forse": [0.0, 1.0]}}))
    _one_error(runner.invoke(app, ["simulate", str(up), str(bad), "--model", str(built), "--out", str(tmp_path / "mixed")]),
               "bad.json", "forse")
    assert not list((tmp_path / "mixed").iterdir())           # every file checked before the first ran
    res = runner.invoke(app, ["simulate", str(up), str(down), "--model", "reference", "--study", str(STUDY),
                              "--out", str(tmp_path / "refs")])
    assert res.exit_code == 0, res.output
    alone = tmp_path / "down-ref.csv"
    assert runner.invoke(app, ["simulate", str(down), "--model", "reference", "--study", str(STUDY),
                               "--out", str(alone)]).exit_code == 0
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "refs" / "down.csv"), pd.read_csv(alone))


def test_a_scenario_failing_among_several_names_itself_and_what_was_written(tmp_path):
    from surrosim.cli import _run_targets
    from surrosim.errors import SurrosimError

    targets = [(n, tmp_path / f"{n}.csv") for n in ("first", "second", "third")]

    def frames():
        yield pd.DataFrame({"time": [0.0, 0.1], "y": [1.0, 2.0]})
        raise SurrosimError("the GSBM went non-finite")

    with pytest.raises(SurrosimError, match=r"scenario 'second': the GSBM went non-finite \(written before it: .*first\.csv\)"):
        _run_targets(targets, frames())
    assert (tmp_path / "first.csv").is_file() and not (tmp_path / "second.csv").exists()
    with pytest.raises(SurrosimError, match=r"^the GSBM went non-finite$"):   # one scenario: its own message
        _run_targets(targets[1:2], _failing())


def _failing():
    from surrosim.errors import SurrosimError

    raise SurrosimError("the GSBM went non-finite")
    yield
