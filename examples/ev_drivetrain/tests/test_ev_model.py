"""The EV drivetrain reference: physics, numerics, parameter files and validation scenarios.

These fix the reference before any surrogate is fitted to it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import ev_model as ev
import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.system import SystemModel

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
VP, DP, MP, BP = ev.VehicleParams(), ev.DrivelineParams(), ev.MotorDriveParams(), ev.BatteryParams()
BASE_SPEED = MP.max_power / MP.max_torque  # rad/s


def params_file(tmp_path: Path, overrides: dict, name: str = "params.json") -> str:
    path = tmp_path / name
    path.write_text(json.dumps(overrides))
    return str(path)


def inputs(duration: float, dt: float = 1e-3, **segments) -> np.ndarray:
    """(T, 3) inputs; each keyword is a list of (t_from, t_to, value) holds for that input."""
    n = int(round(duration / dt))
    t = np.arange(n) * dt
    E = np.zeros((n, 3))
    for name, holds in segments.items():
        j = ev.INPUT_NAMES.index(name)
        for t0, t1, value in holds:
            E[(t >= t0 - 1e-12) & (t < t1 - 1e-12), j] = value
    return E


def simulate(E: np.ndarray, params: str | None = None, dt: float = 1e-3):
    model = SystemModel(ev.make_system(params, dt=dt), inputs=ev.INPUT_NAMES)
    return model.simulate(E)


def col(rec, name: str) -> np.ndarray:
    return rec.column(name)[:, 0]


def hard_scenario(dt: float = 1e-3) -> np.ndarray:
    """Full accelerator for 15 s, then full brake to standstill and beyond."""
    return inputs(30.0, dt, accelerator=[(0.0, 15.0, 1.0)], brake=[(15.0, 30.0, 1.0)])


@pytest.fixture(scope="module")
def hard():
    return simulate(hard_scenario())


def range_violations(rec) -> list[str]:
    bad = []
    for port in rec.ports:
        a = rec.signal(port.name)
        lo, hi = port.range
        if a.min() < lo or a.max() > hi:
            bad.append(f"{port.name}: [{a.min():.4g}, {a.max():.4g}] outside {port.range}")
    return bad


# ------------------------------------------------------------------------------ wiring
def test_wiring_externals_loop_and_declarations():
    system = ev.make_system()
    ext = {p.name: p for p in system.external_inputs}
    assert set(ext) == {"accelerator", "brake", "grade"}
    assert (ext["accelerator"].unit, ext["accelerator"].range) == ("1", (0.0, 1.0))
    assert (ext["brake"].unit, ext["brake"].range) == ("1", (0.0, 1.0))
    assert (ext["grade"].unit, ext["grade"].range) == ("rad", (-0.1, 0.1))
    loops = [g.members for g in system.groups if g.loop]
    assert loops == [("battery", "motor_drive")]
    for sub in system.subsystems:
        for port in sub.inputs + sub.outputs:
            assert port.unit and port.range is not None, f"{sub.name}.{port.name}"
    carried = {(c.producer, c.port): c.state_carried for c in system.couplings}
    assert not carried[("battery", "battery_voltage")] and not carried[("motor_drive", "dc_current")]
    for key in [("driveline", "motor_speed"), ("driveline", "axle_torque"), ("vehicle", "wheel_speed"),
                ("motor_drive", "motor_torque")]:
        assert carried[key], key
    assert system.subsystem("battery").n_states == 3 * 96


# --------------------------------------------------------------------- force balances
def test_steady_speed_on_grade_balances_drag_rolling_and_grade(tmp_path):
    v0, grade = 20.0, 0.05
    mg = VP.mass * VP.gravity
    resist = (0.5 * VP.air_density * VP.drag_coefficient * VP.frontal_area * v0 ** 2
              + VP.rolling_coefficient * mg * math.cos(grade) + mg * math.sin(grade))
    w = DP.gear_ratio * v0 / VP.wheel_radius
    assert w > BASE_SPEED  # the pedal scales the power-limited torque here
    torque = resist * VP.wheel_radius / (DP.gear_ratio * DP.gear_efficiency)
    pedal = torque / (MP.max_power / w)
    rec = simulate(inputs(20.0, accelerator=[(0.0, 20.0, pedal)], grade=[(0.0, 20.0, grade)]),
                   params_file(tmp_path, {"vehicle": {"initial_speed": v0}}))
    v = col(rec, "vehicle_speed")
    assert abs(v[-1] - v0) < 0.02
    last = slice(-2000, None)
    axle = col(rec, "axle_torque")[last].mean()
    tm = col(rec, "motor_torque")[last].mean()
    assert axle / VP.wheel_radius == pytest.approx(resist, rel=2e-3)
    assert tm * DP.gear_ratio * DP.gear_efficiency / VP.wheel_radius == pytest.approx(resist, rel=2e-3)


def test_coast_down_follows_the_closed_form(tmp_path):
    v0 = 30.0
    rec = simulate(inputs(20.0), params_file(tmp_path, {"vehicle": {"initial_speed": v0}}))
    v = col(rec, "vehicle_speed")
    # rolling + aero on the vehicle with the wheels and the rotor (through the gear) lumped in
    m = VP.mass + VP.wheel_inertia / VP.wheel_radius ** 2 + DP.rotor_inertia * DP.gear_ratio ** 2 / VP.wheel_radius ** 2
    a = VP.rolling_coefficient * VP.mass * VP.gravity / m
    b = 0.5 * VP.air_density * VP.drag_coefficient * VP.frontal_area / m
    t = rec.time
    exact = math.sqrt(a / b) * np.tan(math.atan(v0 * math.sqrt(b / a)) - math.sqrt(a * b) * t)
    assert np.all(np.diff(v) <= 0)
    assert np.max(np.abs(v - exact)) < 5e-4 * v0
    assert v[-1] < v0 - 5.0  # it really slowed down
    # coasting draws only the auxiliary load
    assert np.all(np.abs(col(rec, "motor_torque")) < 1e-6)
    assert col(rec, "dc_current")[-1] == pytest.approx(MP.aux_power / col(rec, "battery_voltage")[-1], rel=1e-9)


def test_power_limit_above_base_speed_and_max_torque_below(hard):
    w = col(hard, "motor_speed")
    tq = col(hard, "motor_torque")
    drive = hard.time < 15.0
    below = drive & (hard.time > 0.05) & (w < 0.9 * BASE_SPEED)
    above = drive & (w > 1.2 * BASE_SPEED) & (w < MP.max_speed - MP.overspeed_band)
    assert below.sum() > 500 and above.sum() > 5000
    assert np.all(np.abs(tq[below] - MP.max_torque) < 1e-3 * MP.max_torque)
    power = tq[above] * w[above]
    assert np.all(power <= 1.002 * MP.max_power)
    assert np.all(power >= 0.995 * MP.max_power)
    assert np.all(tq[above] < 0.85 * MP.max_torque)


def test_current_limit_holds_the_pack_current(tmp_path):
    limit = 250.0
    rec = simulate(inputs(10.0, accelerator=[(0.0, 10.0, 1.0)]),
                   params_file(tmp_path, {"motor_drive": {"max_discharge_current": limit}}))
    current = col(rec, "dc_current")
    assert current.max() <= limit * 1.01
    assert current.max() >= limit * 0.98  # the limit is what holds it, not the power limit
    power = col(rec, "motor_torque") * col(rec, "motor_speed")
    assert power.max() < 0.95 * MP.max_power


# ----------------------------------------------------------------------- the battery
def test_regen_charges_the_battery_and_friction_brakes_make_up_the_rest(tmp_path):
    rec = simulate(inputs(5.0, brake=[(0.0, 5.0, 0.3)]), params_file(tmp_path, {"vehicle": {"initial_speed": 25.0}}))
    soc = col(rec, "battery_soc")
    assert soc[-1] > soc[0] + 1e-3
    settled = rec.time > 0.05
    assert np.all(col(rec, "dc_current")[settled] < 0)
    regen = -col(rec, "motor_torque") * DP.gear_ratio
    demand = 0.3 * MP.brake_max_wheel_torque
    assert np.all(regen[settled] > 0.2 * demand)
    np.testing.assert_allclose((col(rec, "friction_brake_torque") + regen)[settled], demand, atol=1e-6)
    assert col(rec, "vehicle_speed")[-1] < 25.0 - 5.0


def test_temperature_rises_with_the_ohmic_heat(hard):
    t = hard.time < 15.0
    temp = col(hard, "battery_temperature")
    assert temp[t][-1] > temp[0] + 0.2
    current = col(hard, "dc_current")
    # R0 at 25 C; the pack warms by well under a kelvin, the RC pair adds a few per cent
    heat = np.sum(BP.r0[4] * current[t] ** 2) * 1e-3
    assert temp[t][-1] - temp[0] == pytest.approx(heat / BP.heat_capacity, rel=0.1)


def test_block_spread_is_seeded_and_keeps_the_pack_totals():
    k0 = ev.battery_kernel(BP)
    assert np.array_equal(k0.charge, ev.battery_kernel(BP).charge)
    k1 = ev.battery_kernel(BP._replace(spread_seed=1.0))
    assert not np.array_equal(k0.charge, k1.charge)
    assert k0.charge.mean() == pytest.approx(3600.0 * BP.capacity, rel=1e-12)
    assert k0.r0_scale.sum() == pytest.approx(1.0, rel=1e-12)
    assert 0.005 < np.std(k0.charge) / k0.charge.mean() < 0.02


def test_a_lumped_pack_matches_the_resolved_one(tmp_path, hard):
    lumped = simulate(hard_scenario(), params_file(tmp_path, {"battery": {"n_blocks": 1}}))
    assert np.max(np.abs(col(lumped, "battery_voltage") - col(hard, "battery_voltage"))) < 0.05
    assert np.max(np.abs(col(lumped, "battery_soc") - col(hard, "battery_soc"))) < 1e-4


# ---------------------------------------------------------------------- the loop
def test_the_algebraic_loop_converges_on_the_hard_scenario(hard):
    system = ev.make_system()
    assert system.solver.on_non_convergence == "raise"  # a miss would have raised in the fixture
    assert hard.failed.max() == 0
    assert hard.iterations.max() <= 12
    # the recorded signals are the loop's solution: each side reproduces the other
    battery, motor = system.subsystem("battery"), system.subsystem("motor_drive")
    xb = [j for j, c in enumerate(hard.state_columns) if c.startswith("battery.")]
    xm = [j for j, c in enumerate(hard.state_columns) if c.startswith("motor_drive.")]
    steps = np.linspace(0, len(hard.time) - 1, 300).astype(int)
    current, volts = col(hard, "dc_current")[steps], col(hard, "battery_voltage")[steps]
    yb, _ = battery.step(0.0, 1e-3, {"dc_current": current}, hard.states[steps, 0][:, xb])
    np.testing.assert_allclose(yb["battery_voltage"], volts, rtol=1e-8)
    ym, _ = motor.step(0.0, 1e-3, {"accelerator": hard.column("accelerator")[steps, 0],
                                   "brake": hard.column("brake")[steps, 0],
                                   "motor_speed": col(hard, "motor_speed")[steps], "battery_voltage": volts},
                       hard.states[steps, 0][:, xm])
    np.testing.assert_allclose(ym["dc_current"], current, rtol=1e-7, atol=1e-7)


def test_every_declared_range_holds_on_the_hard_scenario(hard):
    assert range_violations(hard) == []
    assert col(hard, "vehicle_speed").max() > 35.0  # it went fast
    assert col(hard, "vehicle_speed")[-1] == 0.0  # and came to rest


# ------------------------------------------------------------------ the stiff shaft
def test_halving_the_shaft_substep_changes_a_5s_run_by_under_1e_4(tmp_path):
    E = inputs(5.0, accelerator=[(0.0, 2.5, 1.0)], brake=[(2.5, 5.0, 0.6)])
    a = simulate(E, params_file(tmp_path, {"driveline": {"substep_fraction": 0.1}}, "a.json"))
    b = simulate(E, params_file(tmp_path, {"driveline": {"substep_fraction": 0.05}}, "b.json"))
    va, vb = col(a, "vehicle_speed"), col(b, "vehicle_speed")
    assert np.max(np.abs(va - vb)) < 1e-4 * np.max(np.abs(vb))
    assert np.max(np.abs(col(a, "motor_speed") - col(b, "motor_speed"))) < 1e-4 * np.max(col(b, "motor_speed"))


def test_the_coarsened_reference_at_10ms_is_stable_and_close():
    coarse = simulate(hard_scenario(1e-2), dt=1e-2)
    fine = simulate(hard_scenario())
    assert range_violations(coarse) == []
    assert np.all(np.isfinite(coarse.signals))
    v10, v1 = col(coarse, "vehicle_speed"), col(fine, "vehicle_speed")[::10]
    assert np.max(np.abs(v10 - v1)) < 0.1
    # no ringing of the stiff mode at 10 ms: the axle torque agrees away from the pedal switch
    away = np.abs(coarse.time - 15.0) > 0.2
    a10, a1 = col(coarse, "axle_torque")[away], col(fine, "axle_torque")[::10][away]
    assert np.percentile(np.abs(a10 - a1), 99) < 100.0


def test_the_driveline_is_stable_at_any_macro_step():
    drive = ev.Driveline(DP)
    x = drive.initial_state(1)
    u = {"motor_torque": np.array([100.0]), "wheel_speed": np.array([50.0])}
    for _ in range(20):  # 100 ms macro steps, 1,000 times the sub-step bound
        _, x = drive.step(0.0, 0.1, u, x)
        assert np.all(np.isfinite(x))
    assert x[0, 1] == pytest.approx(100.0 / DP.shaft_stiffness, rel=1e-6)
    assert x[0, 0] == pytest.approx(DP.gear_ratio * 50.0, rel=1e-9)


# ---------------------------------------------------------------------- standstill
def test_braking_to_standstill_on_a_downhill_holds_at_exactly_zero(tmp_path):
    rec = simulate(inputs(12.0, brake=[(0.0, 8.0, 0.5)], grade=[(0.0, 12.0, -0.05)]),
                   params_file(tmp_path, {"vehicle": {"initial_speed": 5.0}}))
    v = col(rec, "vehicle_speed")
    assert v.min() >= 0.0
    held = (rec.time > 3.0) & (rec.time < 8.0)
    assert np.all(v[held] == 0.0)
    assert np.all(np.abs(col(rec, "motor_speed")[held & (rec.time > 4.0)]) < 0.5)
    assert v[-1] > 1.0  # released, it rolls down again: the clamp does not stick


def test_a_car_at_rest_on_an_uphill_is_held_not_rolled_back():
    rec = simulate(inputs(5.0, grade=[(0.0, 5.0, 0.08)]))
    assert np.all(col(rec, "vehicle_speed") == 0.0)
    rec = simulate(inputs(5.0, accelerator=[(1.0, 5.0, 0.6)], grade=[(0.0, 5.0, 0.08)]))
    v = col(rec, "vehicle_speed")
    assert np.all(v[rec.time < 1.0] == 0.0) and v[-1] > 3.0


# --------------------------------------------------------------------- parameters
def test_a_valid_override_changes_the_result(tmp_path):
    E = inputs(5.0, accelerator=[(0.0, 5.0, 1.0)])
    heavy = simulate(E, params_file(tmp_path, {"vehicle": {"mass": 2000.0}}))
    base = simulate(E)
    assert col(heavy, "vehicle_speed")[-1] < 0.9 * col(base, "vehicle_speed")[-1]


def test_the_gear_ratio_is_one_key_for_driveline_and_blending(tmp_path):
    system = ev.make_system(params_file(tmp_path, {"driveline": {"gear_ratio": 9.0}}))
    assert system.subsystem("driveline").params.gear_ratio == 9.0
    assert system.subsystem("motor_drive").params.gear_ratio == 9.0


def test_unknown_key_is_refused_by_name_with_a_suggestion(tmp_path):
    with pytest.raises(ValidationError, match=r"unknown parameter 'vehicle\.mas' \(did you mean 'mass'\?\)"):
        ev.make_system(params_file(tmp_path, {"vehicle": {"mas": 2000.0}}))
    with pytest.raises(ValidationError, match=r"unknown section 'batery' \(did you mean 'battery'\?\)"):
        ev.make_system(params_file(tmp_path, {"batery": {"capacity": 100.0}}))
    with pytest.raises(ValidationError, match=r"'motor_drive\.gear_ratio' \(it is set from driveline\.gear_ratio\)"):
        ev.make_system(params_file(tmp_path, {"motor_drive": {"gear_ratio": 9.0}}))


def test_every_problem_of_a_file_is_listed_at_once(tmp_path):
    bad = {"vehicle": {"mass": "heavy", "frontal_ara": 2.0}, "battery": {"cell_ocv": [3.0, 4.0]}}
    with pytest.raises(ValidationError) as err:
        ev.make_system(params_file(tmp_path, bad))
    msg = str(err.value)
    assert "vehicle.mass must be a finite number" in msg
    assert "'vehicle.frontal_ara' (did you mean 'frontal_area'?)" in msg
    assert "2 problems" in msg  # the table length is checked once the forms are right
    with pytest.raises(ValidationError, match=r"battery\.cell_ocv has 2 values, expected one per battery\.soc_grid \(12\)"):
        ev.make_system(params_file(tmp_path, {"battery": {"cell_ocv": [3.0, 4.0]}}))


@pytest.mark.parametrize(("overrides", "expected"), [
    ({"battery": {"n_blocks": 5}}, r"battery\.n_blocks = 5 must divide battery\.n_series = 96"),
    ({"driveline": {"gear_efficiency": 1.2}}, r"driveline\.gear_efficiency = 1\.2 must be in \(0, 1\]"),
    ({"motor_drive": {"regen_zero_speed": 80.0}}, r"motor_drive\.regen_zero_speed = 80\.0 must be >= 0 and below"),
    ({"vehicle": {"mass": -1}}, r"vehicle\.mass = -1 must be > 0"),
    ({"motor_drive": {"efficiency": [[0.9, 0.9]]}}, r"motor_drive\.efficiency must be 13 rows"),
    ({"battery": {"initial_soc": True}}, r"battery\.initial_soc must be a finite number"),
    ([1, 2], r"the top level must be an object of sections"),
])
def test_out_of_range_values_are_refused_naming_the_key(tmp_path, overrides, expected):
    with pytest.raises(ValidationError, match=expected):
        ev.make_system(params_file(tmp_path, overrides))


def test_a_file_that_is_not_json_is_refused(tmp_path):
    path = tmp_path / "p.json"
    path.write_text("{vehicle: 1")
    with pytest.raises(ValidationError, match="is not valid JSON"):
        ev.make_system(str(path))
    with pytest.raises(ValidationError, match="cannot be read"):
        ev.make_system(str(tmp_path / "missing.json"))


def test_the_defaults_round_trip_through_a_file(tmp_path):
    system = ev.make_system(params_file(tmp_path, ev.default_parameters()))
    E = inputs(2.0, accelerator=[(0.0, 2.0, 0.8)])
    np.testing.assert_array_equal(simulate(E, params_file(tmp_path, ev.default_parameters())).signals,
                                  simulate(E).signals)
    assert system.subsystem("motor_drive").params.efficiency.shape == (13 * 11,)


# ----------------------------------------------------------------- scenario files
def write_scenario(tmp_path: Path, **changes) -> Path:
    doc = {"format": "surrosim-scenario", "version": 2, "name": "t", "description": "d", "duration": 3.0,
           "inputs": {"time": [0.0, 1.0, 1.0, 3.0], "accelerator": [0.2, 0.2, 0.6, 0.6]}}
    doc.update(changes)
    path = tmp_path / "s.json"
    path.write_text(json.dumps(doc))
    return path


def test_scenario_steps_ramps_and_omitted_inputs(tmp_path):
    path = write_scenario(tmp_path, inputs={"time": [0.0, 1.0, 1.0, 2.0, 3.0],
                                            "accelerator": [0.2, 0.2, 0.6, 0.6, 0.0]})
    E = ev.scenario_inputs(ev.read_scenario(path), 0.25)
    assert E.shape == (12, 3)
    np.testing.assert_allclose(E[:, 0], [0.2, 0.2, 0.2, 0.2, 0.6, 0.6, 0.6, 0.6, 0.6, 0.45, 0.3, 0.15])
    assert np.all(E[:, 1:] == 0.0)


def test_scenario_problems_are_listed_together(tmp_path):
    path = write_scenario(tmp_path, version=1, extra=1,
                          inputs={"time": [0.0, 1.0, 1.0, 1.0], "acclerator": [0, 0, 0, 0],
                                  "brake": [0.0, 1.5, 0.0, 0.0], "grade": [0.0]})
    with pytest.raises(ValidationError) as err:
        ev.read_scenario(path)
    msg = str(err.value)
    for part in ("version = 1, expected 2", "unknown key 'extra'", "unknown column 'acclerator' (did you mean 'accelerator'?)",
                 "three equal stamps", "inputs.brake must stay within [0, 1]", "inputs.grade has 1 values for 4 time stamps"):
        assert part in msg, part


# ------------------------------------------------------- the validation scenarios
def load(name: str) -> tuple[dict, object]:
    scenario = ev.read_scenario(SCENARIOS / f"{name}.json")
    return scenario, simulate(ev.scenario_inputs(scenario))


NAMES = ("ramp-accelerate-hold", "hill-climb", "stop-and-go", "regen-descent")
#: Held-out scenarios added after automatic builds had been looked at (each before the next fit).
LATER = ("merge-and-exit", "town-errands", "motorway-lift-off", "suburb-commute", "step-and-climb",
         "kick-and-stop", "creep-and-overtake")


@pytest.fixture(scope="module")
def validation():
    return {name: load(name) for name in NAMES}


def test_there_are_exactly_the_validation_scenarios():
    assert sorted(p.stem for p in SCENARIOS.glob("*.json")) == sorted(NAMES + LATER)


@pytest.mark.parametrize("name", NAMES + LATER)
def test_each_validation_scenario_runs_within_every_range(validation, name):
    scenario, rec = validation[name] if name in validation else load(name)
    assert scenario["name"] == name
    assert 30.0 <= scenario["duration"] <= 70.0
    assert len(rec.time) == int(round(scenario["duration"] / 1e-3))
    assert rec.failed.max() == 0
    assert range_violations(rec) == []
    assert col(rec, "vehicle_speed").max() > 5.0


def test_the_validation_scenarios_exercise_the_switching_elements(validation):
    def power_limited(rec):  # full power above base speed
        return np.any((col(rec, "motor_speed") > 1.2 * BASE_SPEED)
                      & (col(rec, "motor_torque") * col(rec, "motor_speed") > 0.99 * MP.max_power))

    def field_weakening(rec):  # the pedal scales the power-limited torque for a while
        on = (col(rec, "motor_speed") > 1.1 * BASE_SPEED) & (rec.column("accelerator")[:, 0] > 0.1)
        return on.sum() * 1e-3 > 2.0

    def regen(rec):
        brake = rec.column("brake")[:, 0] > 0
        soc = col(rec, "battery_soc")
        rising = np.diff(soc)[brake[:-1]] > 0
        return rising.sum() * 1e-3 > 2.0 and np.any((col(rec, "dc_current") < -50) & brake)

    recs = {name: rec for name, (_, rec) in validation.items()}
    assert any(power_limited(r) for r in recs.values())
    assert sum(field_weakening(r) for r in recs.values()) >= 2
    assert regen(recs["regen-descent"]) and sum(regen(r) for r in recs.values()) >= 2
    # stop-and-go comes to rest, clamped at exactly zero under the brake, at least twice
    rec = recs["stop-and-go"]
    v = col(rec, "vehicle_speed")
    at_rest = (v == 0.0) & (rec.column("brake")[:, 0] > 0) & (rec.time > 2.0)
    starts = np.flatnonzero(np.diff(at_rest.astype(int)) == 1)
    assert len(starts) >= 2
    assert v.min() == 0.0
