"""Tests of the speed and path drivers and of drive(), on a stand-in point-mass car."""

from __future__ import annotations

import math

import numpy as np
import pytest

from surrosim.errors import ScenarioError
from surrosim.system import Model
from surrosim.vehicle.drivers import PathDriver, SpeedDriver, drive, run_scenario
from surrosim.vehicle.model import VehicleModel, build_reference
from surrosim.vehicle.road import RoadProfile
from surrosim.vehicle.scenario import Scenario, load_scenario, save_scenario


class PointMassCar:
    """Kinematic single-track car with a crude drive/brake/drag/grade force balance.

    Meets the Model step protocol. Inputs: throttle (%), brake_torque (N*m per wheel),
    steering_wheel_angle (rad), and road_grade (rad) when ``with_road``.
    """

    mass, wheelbase, ratio, radius = 1500.0, 2.756, 16.0, 0.326

    def __init__(self, dt: float = 1e-3, with_road: bool = False):
        self.dt = dt
        self.input_names = ("throttle", "brake_torque", "steering_wheel_angle") + (("road_grade",) if with_road else ())
        self.output_names = ("longitudinal_velocity", "x", "y", "heading", "travelled_distance", "yaw_rate")
        self.reset()

    def reset(self, u0=None, *, initial_speed: float = 0.0) -> None:
        self.s = np.array([initial_speed, 0.0, 0.0, 0.0, 0.0])

    def get_state(self):
        return self.s.copy()

    def set_state(self, state) -> None:
        self.s = np.array(state, dtype=float)

    def step(self, u):
        u = np.asarray(u, dtype=float).reshape(-1)
        v, x, y, psi, dist = self.s
        grade = u[3] if u.size > 3 else 0.0
        r = v * math.tan(u[2] / self.ratio) / self.wheelbase
        out = np.array([[v, x, y, psi, dist, r]])
        f = 60.0 * u[0] - 150.0 - 0.4 * v * v - self.mass * 9.81 * math.sin(grade)
        f -= (4.0 * u[1] / self.radius) if v > 0 else 0.0
        vn = max(v + self.dt * f / self.mass, 0.0)
        self.s = np.array([vn, x + self.dt * v * math.cos(psi), y + self.dt * v * math.sin(psi),
                           psi + self.dt * r, dist + self.dt * v])
        return out


def _coast(duration: float, v0: float = 0.0, road: RoadProfile | None = None, **cols) -> Scenario:
    t = np.array([0.0, duration])
    z = np.zeros(2)
    return Scenario(name="t", duration=duration, time=t, throttle=cols.get("throttle", z),
                    brake_torque=cols.get("brake", z), steering_wheel_angle_deg=cols.get("steer", z),
                    road=road or RoadProfile.flat(), initial_speed=v0)


def test_point_mass_car_meets_model_protocol():
    assert isinstance(PointMassCar(), Model)


def test_speed_driver_reaches_and_holds_target_without_pedal_overlap():
    res = run_scenario(PointMassCar(), _coast(25.0), [SpeedDriver(21.0)])
    v = res.output("longitudinal_velocity")
    assert abs(v[-5000:] - 21.0).max() < 0.2
    thr, brk = res.inputs[:, 0], res.inputs[:, 1]
    assert not np.any((thr > 0) & (brk > 0))
    assert np.all((thr >= 0) & (thr <= 100) & (brk >= 0) & (brk <= 300))
    assert np.abs(np.diff(thr)).max() <= 200.0 * 1e-3 + 1e-9  # rate limit %/s


def test_speed_driver_brakes_down_to_a_lower_target_and_hold_on_uphill():
    target = lambda t: 20.0 if t < 5.0 else 10.0  # noqa: E731
    road = RoadProfile([0.0], grade=[np.radians(3.0)])
    res = run_scenario(PointMassCar(with_road=True), _coast(20.0, 20.0, road), [SpeedDriver(target)])
    v = res.output("longitudinal_velocity")
    assert res.inputs[:, 1].max() > 0  # it used the brakes
    assert abs(v[-3000:] - 10.0).max() < 0.3
    assert not np.any((res.inputs[:, 0] > 0) & (res.inputs[:, 1] > 0))


def test_inactive_window_leaves_scenario_inputs():
    sc = _coast(4.0, brake=np.array([50.0, 50.0]))
    res = run_scenario(PointMassCar(), sc, [SpeedDriver(30.0, active=(0.0, 2.0))])
    k = 2000
    assert res.inputs[:k, 1].max() == 0.0 and res.inputs[:k, 0].max() > 0
    np.testing.assert_array_equal(res.inputs[k:, 1], 50.0)
    np.testing.assert_array_equal(res.inputs[k:, 0], 0.0)


def test_path_driver_follows_a_lane_change_and_a_circle():
    s = np.linspace(0.0, 400.0, 801)
    lane_y = 3.5 / (1.0 + np.exp(-(s - 100.0) / 8.0))
    res = run_scenario(PointMassCar(), _coast(15.0, 15.0), [SpeedDriver(15.0), PathDriver(s, lane_y)])
    x, y = res.output("x"), res.output("y")
    err = np.abs(y - np.interp(x, s, lane_y))
    assert err[x > 180].max() < 0.1 and err.max() < 0.6
    a = np.linspace(0.0, 2 * np.pi, 721)
    R = 40.0
    res = run_scenario(PointMassCar(), _coast(12.0, 10.0), [PathDriver(R * np.sin(a), R - R * np.cos(a))])
    rad = np.hypot(res.output("x"), res.output("y") - R)
    assert abs(rad[3000:] - R).max() < 0.5
    sw = res.inputs[3000:, 2]
    assert np.all(sw > 0)  # a left-hand circle needs positive (left) steering
    np.testing.assert_allclose(np.median(sw), 16.0 * math.atan(2.756 / R), rtol=0.05)


def test_drive_records_inputs_that_replay_open_loop_exactly():
    s = np.linspace(0.0, 300.0, 601)
    sc = _coast(12.0, 8.0, RoadProfile([0.0, 100.0, 200.0], grade=np.radians([0.0, 4.0, -2.0])))
    drivers = [SpeedDriver(lambda t: 8.0 + t), PathDriver(s, 2.0 * np.sin(s / 20.0))]
    closed = run_scenario(PointMassCar(with_road=True), sc, drivers)
    rec = closed.scenario
    assert rec.time.size < closed.time.size  # collinear points were dropped
    replay = run_scenario(PointMassCar(with_road=True), rec)
    np.testing.assert_allclose(replay.inputs, closed.inputs, atol=1e-6)
    np.testing.assert_allclose(replay.outputs, closed.outputs, rtol=1e-9, atol=1e-6)
    assert drive(PointMassCar(with_road=True), sc, drivers) == rec  # deterministic


def test_drive_refuses_unknown_inputs_missing_outputs_and_start_speed():
    car = PointMassCar()
    car.input_names = ("throttle", "wind")
    with pytest.raises(ScenarioError, match="'wind'"):
        drive(car, _coast(1.0))

    class Rest(PointMassCar):
        def reset(self, u0=None):
            super().reset()

    with pytest.raises(ScenarioError, match="initial_speed"):
        drive(Rest(), _coast(1.0, 5.0))
    car = PointMassCar()
    car.output_names = ("x",) + car.output_names[1:]
    with pytest.raises(ScenarioError, match="longitudinal_velocity"):
        drive(car, _coast(1.0), [SpeedDriver(3.0)])


class Const:
    """A driver that sets one column to a constant (SI units)."""

    requires = ()

    def __init__(self, column: str, value: float):
        self.columns, self.value = (column,), value

    def reset(self) -> None:
        """Nothing to forget."""

    def __call__(self, t, outputs):
        return np.array([self.value])


@pytest.mark.parametrize(("driver", "shown"), [
    (SpeedDriver(5.0, brake_gain=50.0, max_brake=438.0), r"brake_torque = 438 N\*m at t = 0 s"),
    (PathDriver([0.0, 1.0, 1.0], [0.0, 0.0, 1.0], max_angle=2.0), r"steering_wheel_angle_deg = 114.592 deg at t = 0 s"),
    (Const("throttle", 120.0), r"throttle = 120 % at t = 0 s"),
    (Const("brake_torque", float("nan")), r"brake_torque = nan N\*m at t = 0 s"),
])
def test_drive_refuses_driver_values_the_scenario_file_cannot_hold(driver, shown):
    # a run braked at 438 N*m used to be saved as 300 N*m, so its replay did not reproduce it
    with pytest.raises(ScenarioError, match=shown + r" of scenario 't', (outside|not finite, .*) the scenario file's \[") as info:
        drive(PointMassCar(), _coast(2.0, 20.0), [driver])
    assert "nothing is clipped" in str(info.value)


def test_drive_saved_and_loaded_replays_the_closed_loop_run(tmp_path):
    # at the file's limits: full throttle up to 25 m/s, then 300 N*m braking down to 5 m/s
    target = lambda t: 25.0 if t < 8.0 else 5.0  # noqa: E731
    sc = _coast(14.0, 0.0, RoadProfile([0.0, 50.0], grade=np.radians([0.0, 3.0])))
    closed = run_scenario(PointMassCar(with_road=True), sc, [SpeedDriver(target, brake_gain=50.0)])
    assert closed.inputs[:, 0].max() == 100.0 and closed.inputs[:, 1].max() == 300.0
    rec = load_scenario(save_scenario(closed.scenario, tmp_path / "run.json"))
    replay = run_scenario(PointMassCar(with_road=True), rec)
    np.testing.assert_allclose(replay.inputs, closed.inputs, atol=1e-6)
    np.testing.assert_allclose(replay.outputs, closed.outputs, rtol=1e-9, atol=1e-6)


class OwnRoadCar(PointMassCar):
    """A stand-in that drives on a road of its own, as VehicleModel does."""

    def __init__(self, road: RoadProfile):
        super().__init__()
        self.road = road


def test_drive_refuses_a_model_whose_own_road_is_not_the_scenarios():
    hill = RoadProfile([0.0], grade=[np.radians(5.0)])
    with pytest.raises(ScenarioError, match=r"OwnRoadCar drives on a flat, dry road, but scenario 't' has another "
                                            r"road\. .*VehicleModel\(scenario\.road\)"):
        drive(OwnRoadCar(RoadProfile.flat()), _coast(1.0, road=hill))
    with pytest.raises(ScenarioError, match="drives on a road of its own, but scenario 't' is flat and dry"):
        drive(OwnRoadCar(hill), _coast(1.0))
    with pytest.raises(ScenarioError, match=r"PointMassCar takes no road input .* VehicleModel\(False\)"):
        drive(PointMassCar(), _coast(1.0, road=hill))
    # the same road, or a flat one without any road, runs
    assert drive(OwnRoadCar(hill), _coast(1.0, road=hill)).road == hill
    assert drive(PointMassCar(), _coast(1.0)).road.is_flat


def test_vehicle_model_carries_its_road_and_drive_checks_it():
    system = build_reference()
    hill = RoadProfile([0.0], grade=[np.radians(5.0)])
    assert VehicleModel(system=system).road == RoadProfile.flat()
    assert VehicleModel(hill, system=system).road == hill and VehicleModel(False, system=system).road is None
    with pytest.raises(ScenarioError, match=r"VehicleModel drives on a flat, dry road, but scenario 't'"):
        drive(VehicleModel(system=system), _coast(0.02, road=hill))
    res = run_scenario(VehicleModel(hill, system=system), _coast(0.02, road=hill))
    assert res.scenario.road == hill and np.all(np.isfinite(res.outputs))
