"""FMU export of a synthetic GSBM: FMPy validates it, runs it like GSBM.simulate, refuses bad files."""

from __future__ import annotations

import sys
import zipfile

import numpy as np
import pytest

pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
fmpy = pytest.importorskip("fmpy", reason="FMU checks need the fmu extra: pip install 'surrosim[fmu]'")
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

from surrosim.errors import ModelFileError, SurrosimError, ValidationError  # noqa: E402
from surrosim.gsbm import GSBM, save_gsbm  # noqa: E402
from surrosim.gsbm.tests.test_cascade import fit_stages, inputs  # noqa: E402
from surrosim.realtime.fmu import (  # noqa: E402
    FMU_GSBM_FILE,
    FMUVariableInfo,
    InitialTable,
    MissingDependencyError,
    export_fmu,
    simulate_fmu,
)
from surrosim.system import Port  # noqa: E402

DT = 1e-3
INITIAL = {"y1": 0.2, "y2": 0.1}


def assert_matches(actual: np.ndarray, expected: np.ndarray) -> None:
    """Equal to 1e-9 relative (to each column's largest value) plus 1e-12 absolute."""
    assert actual.shape == expected.shape
    tol = 1e-9 * np.max(np.abs(expected), axis=0) + 1e-12
    assert np.all(np.abs(actual - expected) <= tol), np.max(np.abs(actual - expected))


@pytest.fixture(scope="module")
def gsbm_file(tmp_path_factory):
    # a torn two-stage cascade; outputs in another order than the stages produce them
    g = GSBM(fit_stages(torn=True), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))
    path = tmp_path_factory.mktemp("fmu") / "gsbm.npz"
    save_gsbm(g, path)
    return g, path


@pytest.fixture(scope="module")
def fmu(gsbm_file):
    g, path = gsbm_file
    table = InitialTable("start_level", {0.0: INITIAL, 1.0: {"y1": -0.4, "y2": 0.3}}, start=0.0,
                         description="which stored state the run starts from")
    return export_fmu(path, path.with_name("model.fmu"), model_name="synthetic_gsbm", initial_table=table)


def test_fmu_passes_fmpy_validation_and_describes_the_gsbm(gsbm_file, fmu):
    g, path = gsbm_file
    assert validate_fmu(str(fmu)) == []
    md = fmpy.read_model_description(str(fmu))
    assert md.coSimulation.modelIdentifier == "synthetic_gsbm"
    assert md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert md.coSimulation.needsExecutionTool is False
    assert float(md.defaultExperiment.stepSize) == g.dt
    by = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("input", "output", "parameter")}
    assert by == {"input": ["u1", "u2"], "output": ["y2", "y1"], "parameter": ["start_level"]}
    index = {v.name: v for v in md.modelVariables}
    deps = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert deps == {"y1": ["u1"], "y2": ["u1", "u2"]}   # y2 in the same step, y1 reads y2 torn
    assert {u.variable.name: [d.name for d in u.dependencies] for u in md.initialUnknowns} == \
        {"y2": ["start_level"], "y1": ["start_level"]}
    assert index["start_level"].variability == "fixed" and float(index["start_level"].start) == 0.0
    with zipfile.ZipFile(fmu) as z:
        assert z.read(f"resources/{FMU_GSBM_FILE}") == path.read_bytes()
        assert "binaries/linux64/synthetic_gsbm.so" in z.namelist()


def test_fmpy_run_equals_gsbm_simulate_row_for_row(gsbm_file, fmu):
    g, _ = gsbm_file
    U = inputs(1500, 11)
    assert_matches(simulate_fmu(fmu, U, DT), g.simulate(U, initial=INITIAL))
    other = simulate_fmu(fmu, U, DT, parameters={"start_level": 1.0})
    assert_matches(other, g.simulate(U, initial={"y1": -0.4, "y2": 0.3}))


def test_inputs_set_twice_in_a_step_count_once_and_outputs_follow_them(gsbm_file, fmu):
    """Outputs at t_k reflect the inputs last set at t_k (feedthrough), whatever was read before."""
    g, _ = gsbm_file
    U = inputs(200, 3)
    md = fmpy.read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = fmpy.extract(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier="synthetic_gsbm", instanceName="t")
    slave.instantiate()
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        Y = np.empty((len(U), 2))
        for k, u in enumerate(U):
            slave.setReal([vr["u1"], vr["u2"]], [9.0, -9.0])      # a guess, read, then replaced
            slave.getReal([vr["y2"], vr["y1"]])
            slave.setReal([vr["u1"], vr["u2"]], u.tolist())
            Y[k] = slave.getReal([vr["y2"], vr["y1"]])
            slave.doStep(k * DT, DT)
        assert_matches(Y, g.simulate(U, initial=INITIAL))
        with pytest.raises(Exception, match="discard"):            # the step is fixed
            slave.doStep(len(U) * DT, 2 * DT)
        slave.terminate()
    finally:
        slave.freeInstance()


def test_wrong_step_or_unknown_start_value_is_refused_with_the_reason(fmu):
    U = inputs(10, 1)
    with pytest.raises(ValidationError, match="expected the FMU's step"):
        simulate_fmu(fmu, U, 2 * DT)
    with pytest.raises(ValidationError, match=r"expected \(T, 2\)"):
        simulate_fmu(fmu, U[:, :1], DT)
    with pytest.raises(SurrosimError, match=r"start_level = 0.5 has no stored initial state.*\[0.0, 1.0\]"):
        simulate_fmu(fmu, U, DT, parameters={"start_level": 0.5})


def test_missing_corrupt_or_mismatched_gsbm_is_refused(gsbm_file, fmu, tmp_path):
    g, path = gsbm_file
    with pytest.raises(ModelFileError, match="no such file"):
        export_fmu(tmp_path / "absent.npz", tmp_path / "a.fmu")
    broken = tmp_path / "broken.npz"
    broken.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(ModelFileError):
        export_fmu(broken, tmp_path / "b.fmu")
    assert not (tmp_path / "a.fmu").exists() and not (tmp_path / "b.fmu").exists()
    with pytest.raises(ValidationError, match="model_name"):
        export_fmu(path, tmp_path / "c.fmu", model_name="2 bad")
    with pytest.raises(ValidationError, match="which no stage produces"):
        export_fmu(path, tmp_path / "c.fmu", initial={"u1": 1.0})
    # an FMU whose GSBM was swapped afterwards refuses to instantiate
    tampered = tmp_path / "tampered.fmu"
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tampered, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            zout.writestr(info, broken.read_bytes() if info.filename.endswith(FMU_GSBM_FILE) else data)
    with pytest.raises(SurrosimError, match="(?s)Failed to instantiate.*not a surrosim model file"):
        simulate_fmu(tampered, inputs(10, 1), DT)


def test_a_missing_pythonfmu_names_the_extra_to_install(gsbm_file, tmp_path, monkeypatch):
    _, path = gsbm_file
    monkeypatch.setitem(sys.modules, "pythonfmu.builder", None)   # import fails as if not installed
    with pytest.raises(MissingDependencyError, match=r"pip install 'surrosim\[fmu\]'"):
        export_fmu(path, tmp_path / "m.fmu")
    assert not (tmp_path / "m.fmu").exists()


def run_unset(fmu, n: int, set_at: dict[int, dict[str, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``n`` steps of an FMU whose inputs are set only at the steps in ``set_at``: (inputs, outputs) read
    back at each communication point, in the FMU's input and output order."""
    md = fmpy.read_model_description(str(fmu))
    ins = [v for v in md.modelVariables if v.causality == "input"]
    outs = [v for v in md.modelVariables if v.causality == "output"]
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzipped = fmpy.extract(str(fmu))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="unset")
    slave.instantiate()
    U, Y = np.empty((n, len(ins))), np.empty((n, len(outs)))
    try:
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        slave.exitInitializationMode()
        dt = float(md.defaultExperiment.stepSize)
        for k in range(n):
            for name, value in (set_at or {}).get(k, {}).items():
                slave.setReal([vr[name]], [value])
            U[k] = slave.getReal([v.valueReference for v in ins])
            Y[k] = slave.getReal([v.valueReference for v in outs])
            slave.doStep(k * dt, dt)
        slave.terminate()
    finally:
        slave.freeInstance()
    return U, Y


VARIABLES = {"u1": FMUVariableInfo("N", -2.0, 2.0, 0.75, "force on the cart"),
             "u2": FMUVariableInfo("1", 0.1, 1.2, 1.0),
             "y2": FMUVariableInfo.from_port(Port("speed", unit="m/s", range=(-5.0, 5.0), doc="v, wheel speed",
                                                  size=2, labels=("l", "r")), "speed_r")}


@pytest.fixture(scope="module")
def described_fmu(gsbm_file):
    _, path = gsbm_file
    return export_fmu(path, path.with_name("described.fmu"), model_name="described_gsbm", initial=INITIAL,
                      variables=VARIABLES)


def test_units_ranges_starts_and_descriptions_reach_the_model_description(described_fmu, fmu):
    assert validate_fmu(str(described_fmu)) == []
    md = fmpy.read_model_description(str(described_fmu))
    assert sorted(u.name for u in md.unitDefinitions) == ["1", "N", "m/s"]

    def num(x):
        return None if x is None else float(x)

    got = {v.name: (v.unit, num(v.min), num(v.max), num(v.start), v.description) for v in md.modelVariables}
    assert got == {"u1": ("N", -2.0, 2.0, 0.75, "force on the cart"),
                   "u2": ("1", 0.1, 1.2, 1.0, "external input 1 of the GSBM"),
                   "y2": ("m/s", -5.0, 5.0, None, "v, wheel speed (r)"),
                   "y1": (None, None, None, None, "GSBM output column y1")}
    # without variables: no unit, no range, inputs start at 0, no UnitDefinitions
    plain = fmpy.read_model_description(str(fmu))
    assert plain.unitDefinitions == []
    assert [(v.unit, v.min, v.max, num(v.start)) for v in plain.modelVariables if v.causality == "input"] == \
        [(None, None, None, 0.0)] * 2


def test_inputs_never_set_hold_their_start_from_the_first_step(gsbm_file, described_fmu):
    g, _ = gsbm_file
    n = 300
    U, Y = run_unset(described_fmu, n)
    starts = np.tile([0.75, 1.0], (n, 1))
    np.testing.assert_array_equal(U, starts)                       # what the importer reads back
    assert_matches(Y, g.simulate(starts, initial=INITIAL))         # what the GSBM's first step saw
    assert np.max(np.abs(Y - g.simulate(np.zeros((n, 2)), initial=INITIAL))) > 1e-3   # not the zero inputs
    # one input set at step 100, the other still at its start
    U2, Y2 = run_unset(described_fmu, n, {100: {"u1": -1.5}})
    expected = starts.copy()
    expected[100:, 0] = -1.5
    np.testing.assert_array_equal(U2, expected)
    assert_matches(Y2, g.simulate(expected, initial=INITIAL))
    # simulate_fmu sets every input at every step: the starts do not change its run
    U3 = inputs(n, 5)
    assert_matches(simulate_fmu(described_fmu, U3, DT), g.simulate(U3, initial=INITIAL))


def test_malformed_variables_are_refused_each_problem_named(gsbm_file, tmp_path):
    _, path = gsbm_file
    out = tmp_path / "bad.fmu"
    bad = {"u_1": FMUVariableInfo("N"),
           "u1": FMUVariableInfo("N", -1.0, 1.0, start=3.0),
           "u2": FMUVariableInfo("1", 0.1, 1.2),                    # start 0 by default: outside
           "y2": FMUVariableInfo("m", 2.0, -2.0),
           "y1": FMUVariableInfo(3, high=float("nan"), start=0.0)}
    with pytest.raises(ValidationError) as err:
        export_fmu(path, out, variables=bad)
    text = str(err.value)
    assert "7 problems in variables" in text, text
    for needle in ("variables['u_1']: not an input or output of the GSBM; did you mean 'u1'?",
                   "variables['u1']: start = 3.0 lies outside [-1.0, 1.0]",
                   "variables['u2']: start = 0.0 (the default: none given) lies outside [0.1, 1.2]",
                   "variables['y2']: low = 2.0 exceeds high = -2.0",
                   "variables['y1'].unit = 3 must be a string",
                   "variables['y1'].high = nan must be a finite number or None",
                   "variables['y1'].start = 0.0: an output has no start"):
        assert needle in text, text
    with pytest.raises(ValidationError, match="expected an FMUVariableInfo"):
        export_fmu(path, out, variables={"u1": {"unit": "N"}})
    with pytest.raises(ValidationError, match="expected a mapping of input or output column"):
        export_fmu(path, out, variables=[("u1", FMUVariableInfo())])
    with pytest.raises(ValidationError, match="one line of printable characters"):
        export_fmu(path, out, variables={"u1": FMUVariableInfo(description="two\nlines")})
    with pytest.raises(ValidationError, match="'speed_x' is not a column of the port 'speed'"):
        FMUVariableInfo.from_port(Port("speed", size=2, labels=("l", "r")), "speed_x")
    assert not out.exists()
    # an unbounded side is fine; a start on the bound is within the range
    ok = export_fmu(path, out, variables={"u1": FMUVariableInfo(low=0.0), "u2": FMUVariableInfo(high=-1.0, start=-1.0)})
    md = {v.name: v for v in fmpy.read_model_description(str(ok)).modelVariables}
    assert float(md["u1"].min) == 0.0 and md["u1"].max is None and float(md["u2"].start) == -1.0


def test_a_native_subsystem_exports_as_an_fmu_with_its_feedthrough_and_runs_as_the_native_one(tmp_path):
    pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    from surrosim.realtime.subsystem_fmu import export_subsystem_fmu
    from surrosim.system import FMUSubsystem, System, SystemModel
    from surrosim.vehicle import build_reference

    fmu = export_subsystem_fmu("surrosim.vehicle:build_reference", "engine", tmp_path / "engine.fmu")
    assert validate_fmu(str(fmu)) == []
    md = read_model_description(str(fmu))
    native = build_reference().subsystem("engine")
    assert md.defaultExperiment.stepSize == "0.001" or float(md.defaultExperiment.stepSize) == 1e-3
    deps = {o.variable.name: sorted(d.name for d in o.dependencies or ()) for o in md.outputs}
    assert deps == {c: sorted(x for d in native.direct_inputs(p.name) for x in native.port(d).columns)
                    for p in native.outputs for c in p.columns}
    locals_ = {v.name: float(v.start) for v in md.modelVariables if v.causality == "local"}
    assert locals_ == {f"state.{c}": float(x) for c, x in zip(native.state_names(), native.initial_state(1)[0],
                                                                 strict=True)}
    sub = FMUSubsystem(fmu)
    U = np.column_stack([np.linspace(0.0, 60.0, 200), np.linspace(0.0, 40.0, 200)])
    names = SystemModel(System([sub], dt=1e-3)).input_names
    got = SystemModel(System([sub], dt=1e-3))
    want = SystemModel(System([native], dt=1e-3), inputs=names)
    cols = [c for c in ("throttle", "pump_torque") if c in names]
    assert cols == list(names)
    np.testing.assert_array_equal(got.simulate(U).column("engine_speed"), want.simulate(U).column("engine_speed"))


def test_exporting_a_subsystem_refuses_a_bad_factory_a_missing_subsystem_and_a_bad_name(tmp_path):
    pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
    from surrosim.realtime.subsystem_fmu import export_subsystem_fmu

    with pytest.raises(ValidationError, match="must be 'package.module:function'"):
        export_subsystem_fmu("surrosim.vehicle.build_reference", "engine", tmp_path / "x.fmu")
    with pytest.raises(ValidationError, match="cannot be imported"):
        export_subsystem_fmu("surrosim.nowhere:build", "engine", tmp_path / "x.fmu")
    with pytest.raises(ValidationError, match=r"builds no subsystem 'motor' \(its subsystems: \['engine'"):
        export_subsystem_fmu("surrosim.vehicle:build_reference", "motor", tmp_path / "x.fmu")
    with pytest.raises(ValidationError, match="model_name = '2engine', expected a C identifier"):
        export_subsystem_fmu("surrosim.vehicle:build_reference", "engine", tmp_path / "x.fmu", model_name="2engine")
    assert not (tmp_path / "x.fmu").exists()
