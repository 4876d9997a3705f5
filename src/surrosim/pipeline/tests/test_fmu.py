"""The vehicle GSBM as an FMU on a quick study: FMPy's run equals VehicleGSBM's fed-road free run."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pythonfmu", reason="FMU export needs the fmu extra: pip install 'surrosim[fmu]'")
fmpy = pytest.importorskip("fmpy", reason="FMU checks need the fmu extra: pip install 'surrosim[fmu]'")
from fmpy.validation import validate_fmu  # noqa: E402

from surrosim.errors import ValidationError  # noqa: E402
from surrosim.gsbm import load_gsbm  # noqa: E402
from surrosim.pipeline.assemble import GSBM_FILE, VehicleGSBM, simulate_gsbm  # noqa: E402
from surrosim.pipeline.fmu import INITIAL_SPEED, export_vehicle_fmu, simulate_fmu  # noqa: E402
from surrosim.vehicle import get_scenario  # noqa: E402
from surrosim.vehicle.model import simulate_scenario  # noqa: E402
from surrosim.vehicle.road import ROAD_COLUMNS  # noqa: E402
from surrosim.vehicle.scenario import DRIVER_COLUMNS  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(quick_study):
    return quick_study        # the session's quick study (conftest.py), read-only


@pytest.fixture(scope="module")
def scenarios():
    return {name: get_scenario(name) for name in ("accel-brake", "sine-steer")}   # built once: seconds each


@pytest.fixture(scope="module")
def sine_speed(scenarios):
    return scenarios["sine-steer"].initial_speed


@pytest.fixture(scope="module")
def vehicle_fmu(study, sine_speed, tmp_path_factory):
    out = tmp_path_factory.mktemp("vehicle_fmu") / "vehicle.fmu"
    return export_vehicle_fmu(study, out, initial_speed=0.0, initial_speeds=[sine_speed])


def fed_inputs(sc, dt: float) -> tuple[float, np.ndarray]:
    """Driver inputs at the GSBM's dt and the road columns of the reference record at the same steps."""
    U = sc.driver_inputs(dt)
    ref = simulate_scenario(sc, columns=ROAD_COLUMNS)
    k = int(round(dt / float(ref["time"].iloc[1] - ref["time"].iloc[0])))
    R = ref[list(ROAD_COLUMNS)].to_numpy()[::k][: len(U)]
    R = np.vstack([R, np.repeat(R[-1:], len(U) - len(R), axis=0)])
    return sc.initial_speed, np.hstack([U, R])


def test_vehicle_fmu_validates_and_exposes_the_fed_road_model(study, vehicle_fmu, sine_speed, tmp_path):
    g = load_gsbm(study / "models" / GSBM_FILE)
    assert validate_fmu(str(vehicle_fmu)) == []
    md = fmpy.read_model_description(str(vehicle_fmu))
    names = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("input", "output", "parameter")}
    assert names["input"] == list(DRIVER_COLUMNS + ROAD_COLUMNS)
    assert names["output"] == list(g.output_names) and "longitudinal_velocity" in names["output"]
    assert names["parameter"] == [INITIAL_SPEED]
    assert float(md.defaultExperiment.stepSize) == g.dt
    assert f"{sine_speed}" in next(v.description for v in md.modelVariables if v.name == INITIAL_SPEED)
    # the reference's ports: units, ranges; inputs start at zero driver inputs on a flat, dry road
    var = {v.name: v for v in md.modelVariables}
    assert [(var[c].unit, float(var[c].min), float(var[c].max), float(var[c].start)) for c in
            ("throttle", "brake_torque", "road_friction")] == [("%", 0.0, 100.0, 0.0), ("N*m", 0.0, 300.0, 0.0),
                                                               ("1", 0.1, 1.2, 1.0)]
    assert (var["longitudinal_velocity"].unit, var["longitudinal_velocity"].start) == ("m/s", None)
    assert var["road_height_rl"].description.endswith("(rl)")
    assert all(var[c].unit is not None for c in names["input"] + names["output"])
    with pytest.raises(ValidationError, match="initial speeds"):
        export_vehicle_fmu(study, tmp_path / "bad.fmu", initial_speed=-1.0)


@pytest.mark.parametrize("scenario", ["accel-brake", "sine-steer"])
def test_fmpy_run_equals_vehicle_gsbm_fed_free_run(study, vehicle_fmu, scenarios, scenario):
    sc = scenarios[scenario]
    model = VehicleGSBM(study, road_mode="fed")
    v0, U = fed_inputs(sc, model.dt)
    model.initial_speed = v0
    cols = list(model.gsbm.output_names)          # the FMU has the GSBM's columns (no pose, no distance)
    expected = model.simulate(U)[:, :len(cols)]
    actual = simulate_fmu(vehicle_fmu, U, model.dt, parameters={INITIAL_SPEED: v0})
    assert actual.shape == expected.shape
    tol = 1e-9 * np.max(np.abs(expected), axis=0) + 1e-12
    assert np.all(np.abs(actual - expected) <= tol), np.max(np.abs(actual - expected))
    assert actual[0, cols.index("longitudinal_velocity")] == pytest.approx(v0)
    if sc.road.is_flat:   # then it is also what `surrosim simulate --model` writes
        df = simulate_gsbm(study, sc)
        np.testing.assert_array_equal(actual, df[cols].to_numpy())
