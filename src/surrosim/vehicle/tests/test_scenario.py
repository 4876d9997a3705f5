"""Tests of the scenario file: validation messages, step inputs, round trips, CSV import."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from surrosim.errors import ScenarioError
from surrosim.testing import make_fifo
from surrosim.vehicle.road import RoadProfile, bump
from surrosim.vehicle.scenario import (
    MAX_DURATION,
    Scenario,
    load_driver_csv,
    load_scenario,
    save_scenario,
    scenario_from_dict,
)

DOC = {"format": "surrosim-scenario", "version": 1, "name": "brake", "description": "hand written",
       "duration": 20.0, "initial": {"speed": 21.0},
       "driver": {"time": [0, 14, 14, 16.5, 16.5, 20], "throttle": [20, 20, 0, 0, 0, 0],
                  "brake_torque": [0, 0, 300, 300, 0, 0], "steering_wheel_angle_deg": [0, 0, 0, 0, 10, 10]},
       "road": {"distance": [0, 100, 200], "grade_deg": [0, 10, 10], "height_left": [0, 0.01, 0],
                "friction": [1, 0.8, 0.8]}}


def _bad(**edits) -> str:
    doc = copy.deepcopy(DOC)
    for path, value in edits.items():
        *head, last = path.split("__")
        d = doc
        for h in head:
            d = d[h]
        if value is KeyError:
            del d[last]
        else:
            d[last] = value
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(doc, "bad.json")
    return str(exc.value)


def test_hand_written_file_loads_with_defaults(tmp_path):
    p = tmp_path / "brake.json"
    p.write_text(json.dumps(DOC))
    sc = load_scenario(p)
    assert sc.name == "brake" and sc.initial_speed == 21.0 and sc.duration == 20.0
    np.testing.assert_array_equal(sc.road.height_right, sc.road.height_left)  # right copies left
    minimal = {"format": "surrosim-scenario", "version": 1, "name": "m", "duration": 1.0, "driver": {"time": [0.0]}}
    m = scenario_from_dict(minimal)
    assert m.road.is_flat and m.initial_speed == 0.0
    np.testing.assert_array_equal(m.driver_inputs(0.1), np.zeros((10, 3)))


def test_driver_inputs_interpolate_and_take_steps_from_repeated_stamps():
    sc = scenario_from_dict(DOC)
    u = sc.driver_inputs(0.001)
    assert u.shape == (20000, 3) and u.dtype == np.float64 and sc.column_names[2] == "steering_wheel_angle"
    k14, k165 = 14000, 16500
    assert u[k14 - 1, 0] == 20.0 and u[k14, 0] == 0.0  # step at 14 s: the later value holds from 14 s
    assert u[k14 - 1, 1] == 0.0 and u[k14, 1] == 300.0 and u[k165 - 1, 1] == 300.0 and u[k165, 1] == 0.0
    np.testing.assert_allclose(u[k165:, 2], np.radians(10.0))
    ramp = scenario_from_dict({**DOC, "driver": {"time": [0, 2], "throttle": [0, 50]}}).driver_inputs(0.5)
    np.testing.assert_allclose(ramp[:, 0], [0, 12.5, 25, 37.5] + [50] * 36)


@pytest.mark.parametrize(("edits", "expect"), [
    ({"format": "other"}, "format = 'other'"),
    ({"version": 2}, "version = 2"),
    ({"durration": 3}, "did you mean 'duration'"),
    ({"driver__throtle": [1]}, "did you mean 'throttle'"),
    ({"driver__time": KeyError}, "driver.time is missing"),
    ({"road__distance": KeyError}, "road.distance is missing"),
    ({"driver__throttle": [0, 1]}, "driver.throttle has 2 rows, but driver.time has 6"),
    ({"driver__time": [0, 14, 13, 16.5, 16.5, 20]}, "driver.time[2] = 13 is below driver.time[1] = 14"),
    ({"driver__time": [0, 14, 14, 14, 16.5, 20]}, "three times"),
    ({"road__distance": [0, 100, 100]}, "road.distance[2] = 100"),
    ({"driver__throttle": [0, 0, 101, 0, 0, 0]}, "driver.throttle[2] = 101 % is outside [0, 100] %"),
    ({"driver__brake_torque": [0, 0, 301, 0, 0, 0]}, "driver.brake_torque[2] = 301 N*m is outside [0, 300]"),
    ({"driver__steering_wheel_angle_deg": [0, -91, 0, 0, 0, 0]}, "steering_wheel_angle_deg[1] = -91 deg is outside [-90, 90]"),
    ({"road__grade_deg": [0, 21, 0]}, "road.grade_deg[1] = 21 deg is outside [-20, 20]"),
    ({"road__height_left": [0, 0.3, 0]}, "road.height_left[1] = 0.3 m is outside [-0.2, 0.2] m"),
    ({"road__friction": [1, 0.05, 1]}, "road.friction[1] = 0.05 is outside [0.1, 1.2]"),
    ({"driver__throttle": [0, float("nan"), 0, 0, 0, 0]}, "driver.throttle[1] = nan is not finite"),
    ({"duration": -1}, "duration = -1"),
    ({"initial__speed": -3}, "initial.speed = -3"),
    ({"initial__sped": 3}, "did you mean 'speed'"),
])
def test_bad_files_are_refused_naming_field_row_and_range(edits, expect):
    msg = _bad(**edits)
    assert expect in msg and "bad.json" in msg


def test_every_problem_is_reported_at_once():
    msg = _bad(driver__throttle=[0, 0, 101, 0, 0, 0], road__friction=[1, 2, 1], extra=1)
    assert "throttle[2]" in msg and "friction[1]" in msg and "'extra'" in msg


def test_nan_in_a_file_and_broken_json_are_refused(tmp_path):
    p = tmp_path / "nan.json"
    p.write_text(json.dumps(DOC).replace("300", "NaN", 1))
    with pytest.raises(ScenarioError, match=r"brake_torque\[2\] = nan"):
        load_scenario(p)
    p.write_text("{not json")
    with pytest.raises(ScenarioError, match="not valid JSON"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot be read"):
        load_scenario(tmp_path / "missing.json")


def test_save_load_round_trip_is_exact(tmp_path):
    road = bump(3.0, 1.0, 0.1, side="left")
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 10, 50))
    sc = Scenario(name="rt", duration=10.0, time=t, throttle=rng.uniform(0, 100, 50),
                  brake_torque=rng.uniform(0, 300, 50), steering_wheel_angle_deg=rng.uniform(-90, 90, 50),
                  road=road, initial_speed=3.3, description="d")
    p = save_scenario(sc, tmp_path / "sub" / "rt.json")
    back = load_scenario(p)
    assert back == sc
    np.testing.assert_array_equal(back.driver_inputs(0.01), sc.driver_inputs(0.01))
    np.testing.assert_allclose(back.road.lookup(np.linspace(0, 6, 61), 2.7), road.lookup(np.linspace(0, 6, 61), 2.7), atol=1e-15)
    assert not list((tmp_path / "sub").glob("*.part"))


def test_save_refuses_a_scenario_the_loader_could_not_read_back(tmp_path, monkeypatch):
    import surrosim.vehicle.scenario as scenario_module

    sc = Scenario(name="long-road", duration=5.0, time=[0.0], throttle=[10.0], brake_torque=[0.0],
                  steering_wheel_angle_deg=[0.0], road=bump(3.0, 1.0, 0.1))   # 1 cm road points
    p = save_scenario(sc, tmp_path / "ok.json")
    size = p.stat().st_size
    monkeypatch.setattr(scenario_module, "MAX_FILE_BYTES", size - 1)   # both ends read the same limit
    with pytest.raises(ScenarioError, match=rf"long-road.*{size} bytes.*above the {size - 1} bytes"):
        save_scenario(sc, tmp_path / "big.json")
    assert not (tmp_path / "big.json").exists()
    with pytest.raises(ScenarioError, match="above the limit"):
        load_scenario(p)


def test_scenario_object_is_frozen_and_validated():
    sc = scenario_from_dict(DOC)
    with pytest.raises(ValueError):
        sc.throttle[0] = 5.0
    with pytest.raises(ScenarioError, match="throttle"):
        Scenario(name="x", duration=1.0, time=[0.0], throttle=[120.0], brake_torque=[0.0], steering_wheel_angle_deg=[0.0])
    assert isinstance(sc.road, RoadProfile)


def test_csv_driver_table_imports(tmp_path):
    p = tmp_path / "drv.csv"
    p.write_text("time,throttle,steering_wheel_angle_deg\n0,0,0\n1,50,10\n1,0,10\n3,0,-10\n")
    sc = load_driver_csv(p, initial_speed=5.0)
    assert sc.name == "drv" and sc.duration == 3.0 and sc.initial_speed == 5.0
    u = sc.driver_inputs(0.5)
    np.testing.assert_allclose(u[:, 0], [0, 25, 0, 0, 0, 0])
    np.testing.assert_allclose(u[:, 1], 0.0)
    np.testing.assert_allclose(np.degrees(u[:, 2]), [0, 5, 10, 5, 0, -5])
    p.write_text("time,throttle\n0,x\n")
    with pytest.raises(ScenarioError, match="line 2, column 'throttle'"):
        load_driver_csv(p)


# ---------------------------------------------------------------- hostile files (issue 16)
def _file(tmp_path, text: str | bytes, name: str = "s.json"):
    p = tmp_path / name
    p.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
    return p


def test_a_version_that_is_a_boolean_is_refused():
    with pytest.raises(ScenarioError, match=r"version = True is not supported \(expected 1\)"):
        scenario_from_dict({**DOC, "version": True}, "v.json")


def test_duplicate_keys_are_refused_with_the_key_named(tmp_path):
    text = json.dumps(DOC)[:-1] + ', "duration": 5.0}'
    with pytest.raises(ScenarioError, match=r"s\.json.*duplicate key 'duration'"):
        load_scenario(_file(tmp_path, text))


def test_an_integer_of_400_digits_is_refused_not_overflowed(tmp_path):
    text = json.dumps({**DOC, "duration": 0}).replace('"duration": 0', '"duration": ' + "9" * 400)
    with pytest.raises(ScenarioError, match=r"s\.json.*integer with 400 digits"):
        load_scenario(_file(tmp_path, text))
    # the same number built in code (no file) is a range problem, not an OverflowError
    with pytest.raises(ScenarioError, match="duration"):
        scenario_from_dict({**DOC, "duration": 10**400})
    with pytest.raises(ScenarioError, match="initial.speed"):
        scenario_from_dict({**DOC, "initial": {"speed": 10**400}})
    with pytest.raises(ScenarioError, match="driver.throttle holds an integer beyond the float range"):
        scenario_from_dict({**DOC, "driver": {**DOC["driver"], "throttle": [10**400] * 6}})


def test_deep_nesting_is_refused_without_recursion_error(tmp_path):
    text = '{"format": "surrosim-scenario", "version": 1, "driver": ' + "[" * 100_000 + "]" * 100_000 + "}"
    with pytest.raises(ScenarioError, match=r"s\.json.*nested deeper than 64 levels"):
        load_scenario(_file(tmp_path, text))


@pytest.mark.parametrize("encoding, expected", [("utf-16", "UTF-16"), ("utf-16-be", "NUL byte"),
                                                ("utf-32", "UTF-32"), ("latin-1", "not UTF-8 text")])
def test_files_not_in_utf8_are_refused_by_name(tmp_path, encoding, expected):
    text = json.dumps({**DOC, "description": "Straße, 30 °C"}, ensure_ascii=False)
    with pytest.raises(ScenarioError, match=rf"scenario file '.*s\.json'.*{expected}"):
        load_scenario(_file(tmp_path, text.encode(encoding)))


def test_a_utf8_byte_order_mark_is_accepted(tmp_path):
    sc = load_scenario(_file(tmp_path, json.dumps(DOC).encode("utf-8-sig")))
    assert sc.name == "brake"


def test_a_fifo_or_a_directory_is_refused_without_hanging(tmp_path):
    fifo = tmp_path / "pipe.json"
    make_fifo(fifo)  # opening it for reading would block until a writer came
    with pytest.raises(ScenarioError, match=r"pipe\.json': is a FIFO"):
        load_scenario(fifo)
    with pytest.raises(ScenarioError, match="is a directory"):
        load_scenario(tmp_path)
    with pytest.raises(ScenarioError, match=r"driver CSV .*is a FIFO"):
        load_driver_csv(fifo)


def test_a_binary_driver_csv_is_refused(tmp_path):
    with pytest.raises(ScenarioError, match=r"driver CSV '.*d\.csv'.*NUL byte"):
        load_driver_csv(_file(tmp_path, b"time,throttle\n0,\x00\x01\n", "d.csv"))


def test_duration_is_limited_to_what_the_recording_fits(tmp_path):
    # 86400 s at 1 ms records ~96 GB; the limit is checked when the file loads, naming it
    doc = {**DOC, "duration": 86400.0}
    with pytest.raises(ScenarioError, match=r"long\.json.*duration = 86400 s is above the limit of 3600 s"):
        load_scenario(_file(tmp_path, json.dumps(doc), "long.json"))
    assert scenario_from_dict({**DOC, "duration": MAX_DURATION}).duration == MAX_DURATION
