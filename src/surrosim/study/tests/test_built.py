"""A finished study build on its own (surrosim.study.built): its recorded start state, the GSBM's
and the reference's runs over a scenario file, the real-time model. The commands on a build:
src/surrosim/tests/test_cli_built.py."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from surrosim.errors import ModelFileError, ScenarioError, StudyError, ValidationError
from surrosim.gsbm import load_gsbm, model_hash
from surrosim.study import (
    INITIAL_FILE,
    OutputSpec,
    RealtimeGSBM,
    Study,
    initial_state,
    load_input_scenario,
    realtime_setup,
    run_scenario,
    simulate_built,
    simulate_reference,
)
from surrosim.study.built import export_built_fmu, fmu_model_name, fmu_variables, recorded_variables
from surrosim.study.engine import _initial, load_built_study, reference_model, run_pair

from ._builds import MOVED, RAMPS, copy_build, edited_build, moved_build, narrow_build, rest_build

pytestmark = pytest.mark.slow


def _ramps_inputs(study: Study) -> np.ndarray:
    return load_input_scenario(RAMPS, study.inputs).inputs(study.inputs, study.system.dt)


def _scenario(tmp_path, name: str, force: list[float], time: list[float] | None = None, **extra) -> str:
    path = tmp_path / f"{name}.json"
    t = time or [0.0, 0.5]
    path.write_text(json.dumps({"format": "surrosim-scenario", "version": 2, "name": name, "duration": t[-1],
                                "inputs": {"time": t, "force": force, **extra}}))
    return str(path)


def test_assemble_records_the_references_first_frame_at_rest(toy_build, toy_file):
    root = toy_build.root
    study = Study.from_toml(toy_file)
    gsbm = load_gsbm(root / "gsbm.npz")
    doc = json.loads((root / INITIAL_FILE).read_text())
    assert doc["model_hash"] == model_hash(gsbm) and doc["inputs"] == {"force": 0.0}
    # the validation's start: the reference's first recorded frame of a scenario that starts at rest
    U = _ramps_inputs(study)
    assert U[0, 0] == study.input("force").rest
    frame, y = run_pair(study, gsbm, U, reference_model(study))
    start = initial_state(root)
    assert start == _initial(gsbm, frame) and set(start) == set(gsbm.state_names)
    # so the GSBM run on its own is the validation's free run, bit for bit
    df = simulate_built(root, RAMPS)
    np.testing.assert_array_equal(df[list(gsbm.output_names)].to_numpy(), y)


def test_a_missing_stale_or_malformed_start_state_is_refused_with_the_command_that_writes_it(toy_build, tmp_path):
    old = copy_build(toy_build.root, tmp_path / "old", without=(INITIAL_FILE,))
    with pytest.raises(ModelFileError, match=rf"has no initial\.json.*`surrosim build \S+study\.toml --out {old} "
                                             rf"--stage assemble`"):
        initial_state(old)
    with pytest.raises(ModelFileError, match="has no initial.json"):
        simulate_built(old, RAMPS)
    stale = copy_build(toy_build.root, tmp_path / "stale")
    doc = json.loads((stale / INITIAL_FILE).read_text())
    (stale / INITIAL_FILE).write_text(json.dumps({**doc, "model_hash": "0" * 64}))
    with pytest.raises(ModelFileError, match="recorded for the GSBM 000000000000"):
        initial_state(stale)
    (stale / INITIAL_FILE).write_text(json.dumps({**doc, "state": {"position": None, "velocity": "fast"}}))
    with pytest.raises(ModelFileError, match=r"2 problems(.|\n)*state\.position = None(.|\n)*state\.velocity = 'fast'"):
        initial_state(stale)
    nogsbm = copy_build(toy_build.root, tmp_path / "nogsbm", without=("gsbm.npz",))
    with pytest.raises(ModelFileError, match=rf"holds no assembled GSBM \(gsbm.npz\).*--out {nogsbm}`"):
        simulate_built(nogsbm, RAMPS)
    with pytest.raises(ValidationError, match="is not a build of a study file"):
        simulate_built(tmp_path, RAMPS)


def test_the_gsbm_starts_from_the_recorded_state_and_notes_a_scenario_that_does_not_start_at_rest(toy_build, tmp_path):
    moved = moved_build(toy_build.root, tmp_path / "moved")
    df = simulate_built(moved, RAMPS)
    assert list(df.columns) == ["time", "force", "position", "measured", "spring_force"]
    for c in ("position", "measured", "spring_force"):
        assert df[c].iloc[0] == MOVED[c]
    assert df.attrs["notes"] == [] and df.attrs["outside_envelope"] == []   # starts at rest, inside training
    hard = simulate_built(moved, _scenario(tmp_path, "hard", [40.0, 40.0]))
    assert len(hard) == 500 and (hard["force"] == 40.0).all()
    assert hard.attrs["notes"] and "starts with force = 40 N (rest 0)" in hard.attrs["notes"][0]
    assert hard.attrs["outside_envelope"] == []                             # training reached [-40, 40] N


def test_inputs_outside_the_training_envelope_are_reported(toy_build, tmp_path):
    narrow = narrow_build(toy_build.root, tmp_path / "narrow")
    (e,) = simulate_built(narrow, RAMPS).attrs["outside_envelope"]
    assert (e.name, e.lo, e.hi, e.low, e.high) == ("force", -10.0, 10.0, -15.0, 25.0)
    assert abs(e.first - 1600) <= 1   # the ramp to 25 N from t = 1 s passes 10 N at 1 + 1.5 * 10 / 25 s (rounding)


def test_the_reference_writes_the_gsbms_columns_from_a_study_file_or_its_build(toy_build, toy_file, tmp_path):
    study = Study.from_toml(toy_file)
    ref = simulate_reference(study, RAMPS)
    gs = simulate_built(toy_build.root, RAMPS)
    assert list(ref.columns) == list(gs.columns) and len(ref) == len(gs) == 8000
    np.testing.assert_array_equal(ref[["time", "force"]].to_numpy(), gs[["time", "force"]].to_numpy())
    frame, _ = run_pair(study, load_gsbm(toy_build.root / "gsbm.npz"), _ramps_inputs(study), reference_model(study))
    np.testing.assert_array_equal(ref["spring_force"].to_numpy(), frame["spring_force"])
    via_build = run_scenario(RAMPS, model="reference", study=toy_build.root)
    np.testing.assert_array_equal(via_build.to_numpy(), ref.to_numpy())
    heavy = tmp_path / "heavy.json"
    heavy.write_text(json.dumps({"mass": 8.0}))
    slow = run_scenario(RAMPS, model="reference", study=toy_file, params=heavy)
    # four times the mass: early in the ramp (x ~ F t^3 / m) the heavy cart is far behind
    assert np.all(slow["position"].to_numpy()[1100:1500] < 0.5 * ref["position"].to_numpy()[1100:1500])
    with pytest.raises(ValidationError, match="needs --study"):
        run_scenario(RAMPS, model="reference")
    with pytest.raises(ValidationError, match="records its parameter file"):
        run_scenario(RAMPS, model="reference", study=toy_build.root, params=heavy)
    with pytest.raises(ScenarioError, match=r"inputs\.torque is not an input of the study"):
        simulate_reference(study, _scenario(tmp_path, "bad", [0.0, 1.0], torque=[0.0, 1.0]))


def test_a_real_time_step_of_several_system_steps_holds_the_input(toy_build):
    gsbm = load_gsbm(toy_build.root / "gsbm.npz")
    start = initial_state(toy_build.root, gsbm)
    m = RealtimeGSBM(gsbm, start, 2 * gsbm.dt)
    assert m.dt == pytest.approx(2 * gsbm.dt) and m.substeps == 2
    U = np.linspace(0.0, 20.0, 50)[:, None]
    m.reset(U[0])
    got = np.vstack([m.step(u) for u in U])
    want = gsbm.simulate(np.repeat(U, 2, axis=0), initial=start)[::2]
    np.testing.assert_array_equal(got, want)
    with pytest.raises(ValidationError, match="not a whole multiple"):
        RealtimeGSBM(gsbm, start, 1.5 * gsbm.dt)


def test_the_real_time_setup_takes_the_studys_step_ranges_and_rest(toy_build):
    setup = realtime_setup(toy_build.root, RAMPS)
    assert setup.ranges == ((-40.0, 40.0),) and setup.rest == (0.0,) and setup.duration == 8.0
    assert setup.inputs.shape == (8000, 1) and setup.notes == () and setup.model.dt == 0.001
    assert setup.model.input_names == ("force",) and setup.model.output_names == ("position", "measured",
                                                                                  "spring_force")
    with pytest.raises(ValidationError, match="not available on a study build"):
        realtime_setup(toy_build.root, RAMPS, fallback=True)


def test_fmu_model_names_are_c_identifiers():
    assert fmu_model_name("toy") == "toy"
    assert fmu_model_name("ev-drivetrain.v2") == "ev_drivetrain_v2"
    assert fmu_model_name("2cars") == "gsbm_2cars"


# ----------------------------------------------------------------------------------- FMU
#: The toy's interface as the original system states it: the study's force (unit, range, rest) and the
#: judged outputs' ports (toy_model.py), none documented, so each description says whose signal it is.
TOY_INTERFACE = {
    "force": ("N", -40.0, 40.0, 0.0, "external input of the study 'toy' (rest 0 N)"),
    "position": ("m", -2.0, 2.0, None, "output of the subsystem 'cart', judged by the study 'toy'"),
    "measured": ("m", -2.0, 2.0, None, "output of the subsystem 'sensor', judged by the study 'toy'"),
    "spring_force": ("N", -60.0, 60.0, None, "output of the subsystem 'spring', judged by the study 'toy'"),
}


def _interface(fmu) -> dict[str, tuple]:
    from fmpy import read_model_description

    def num(x):
        return None if x is None else float(x)

    return {v.name: (v.unit, num(v.min), num(v.max), num(v.start), v.description)
            for v in read_model_description(str(fmu)).modelVariables}


def test_the_fmu_has_the_studys_units_ranges_and_rest_and_equals_simulate(toy_build, tmp_path):
    pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from surrosim.realtime.fmu import simulate_fmu

    root = toy_build.root
    fmu = export_built_fmu(root, tmp_path / "toy.fmu")
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    assert sorted(u.name for u in md.unitDefinitions) == ["N", "m"]
    assert _interface(fmu) == TOY_INTERFACE
    study = load_built_study(root)
    info = fmu_variables(study)
    assert {i.name: (i.unit, i.low, i.high, i.rest) for i in study.inputs} == \
        {c: (v.unit, v.low, v.high, v.start) for c, v in info.items() if c in study.input_names}
    # the values are unchanged: the FMU over ramps.json is `surrosim simulate --model BUILD`
    df = simulate_built(root, RAMPS)
    Y = simulate_fmu(fmu, _ramps_inputs(study), study.system.dt)
    np.testing.assert_allclose(Y, df[list(study.output_names)].to_numpy(), rtol=0, atol=1e-9)


def test_an_fmu_whose_inputs_are_never_set_runs_from_the_rest_values(toy_build, tmp_path):
    pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
    from surrosim.realtime.tests.test_fmu import run_unset

    build = rest_build(toy_build.root, tmp_path / "rest", rest=5.0)
    assert load_built_study(build).input("force").rest == 5.0
    fmu = export_built_fmu(build, tmp_path / "rest.fmu")
    assert _interface(fmu)["force"] == ("N", -40.0, 40.0, 5.0, "external input of the study 'toy' (rest 5 N)")
    at_rest = simulate_built(build, _scenario(tmp_path, "at-rest", [5.0, 5.0]))
    assert at_rest.attrs["notes"] == []                       # a scenario at the rest value starts at rest
    U, Y = run_unset(fmu, len(at_rest))
    assert (U == 5.0).all()                                   # the importer reads the rest back
    outs = ["position", "measured", "spring_force"]
    np.testing.assert_allclose(Y, at_rest[outs].to_numpy(), rtol=0, atol=1e-9)
    zero = simulate_built(build, _scenario(tmp_path, "zero", [0.0, 0.0]))
    assert np.max(np.abs(Y[:, 0] - zero["position"].to_numpy())) > 0.01   # 5 N moves the cart: not force 0


def test_export_takes_the_interface_recorded_at_assemble_not_the_system_factory(toy_build, tmp_path):
    pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
    study = load_built_study(toy_build.root)
    assert recorded_variables(toy_build.root, study) == fmu_variables(study)
    # on a machine without the user's model (its factory cannot be imported) the export still works
    away = edited_build(toy_build.root, tmp_path / "away", {'"toy_model:make_system"': '"toy_model_away:make_system"'},
                        record=False)
    with pytest.raises(StudyError, match="system.factory: 'toy_model_away:make_system' raised"):
        fmu_variables(load_built_study(away))
    assert _interface(export_built_fmu(away, tmp_path / "away.fmu")) == TOY_INTERFACE
    # the record is data, checked as such
    doc = json.loads((away / INITIAL_FILE).read_text())
    doc["variables"]["force"]["low"] = "minus forty"
    del doc["variables"]["position"]
    (away / INITIAL_FILE).write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"2 problems(.|\n)*variables must name the study's inputs and judged "
                                             r"outputs(.|\n)*variables\.force\.low = 'minus forty' must be a finite"):
        export_built_fmu(away, tmp_path / "bad.fmu")


def test_the_fmus_interface_refuses_a_study_that_no_longer_fits_its_system(toy_build, tmp_path):
    study = load_built_study(toy_build.root)
    system = study.build_system()
    renamed = OutputSpec("pos", 0.05)
    with pytest.raises(StudyError, match=r"outputs\.pos: is not a signal of the system any more"):
        fmu_variables(replace(study, outputs=(renamed,)), system)
    broken = replace(study, system=replace(study.system, factory="toy_model:not_a_system"))
    with pytest.raises(StudyError, match="system.factory: 'toy_model:not_a_system' raised TypeError"):
        fmu_variables(broken)
