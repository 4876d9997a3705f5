"""The assembled reference vehicle: what a vehicle engineer checks first (issue: reference model)."""

import numpy as np
import pytest

from surrosim.vehicle.drivers import SpeedDriver, run_scenario
from surrosim.vehicle.model import VehicleModel, build_reference, simulate_scenario
from surrosim.vehicle.road import RoadProfile, grade_segments
from surrosim.vehicle.scenario import Scenario
from surrosim.vehicle.scenarios import build_scenario

KMH = 1 / 3.6


@pytest.fixture(scope="module")
def system():
    return build_reference()


def _run(system, U, *, roads=None, n=1, v0=0.0):
    m = VehicleModel(roads, n=n, system=system)
    m.reset(initial_speed=v0)
    return m.simulate(U)


def _col(r, c, i=0):
    return r.column(c)[:, i]


def _inputs(T, throttle=0.0, brake=0.0, steer=0.0):
    U = np.zeros((T, 3))
    U[:, 0], U[:, 1], U[:, 2] = throttle, brake, steer
    return U


def test_full_throttle_standing_start(system):
    r = _run(system, _inputs(14000, throttle=100.0))
    v, gear, ne = _col(r, "longitudinal_velocity"), _col(r, "gear"), _col(r, "engine_speed")
    t100 = r.time[np.argmax(v >= 100 * KMH)]
    assert v.max() >= 100 * KMH and 8.0 <= t100 <= 12.0
    changes = np.flatnonzero(np.diff(gear) != 0)
    assert np.all(np.diff(gear)[changes] == 1.0)  # upshifts only, one gear at a time: no hunting
    assert list(np.unique(gear)) == [1.0, 2.0, 3.0]
    eng = system.subsystem("engine").params
    assert ne.min() >= 0.9 * eng.idle_speed
    assert ne.max() <= 6500 * 2 * np.pi / 60
    assert np.all(np.isfinite(r.signals))


def test_part_throttle_to_110_kmh_passes_all_four_gears_in_order(system):
    m = VehicleModel(False, system=system)
    scen = Scenario(name="part", duration=45.0, time=np.array([0.0, 45.0]), throttle=np.zeros(2),
                    brake_torque=np.zeros(2), steering_wheel_angle_deg=np.zeros(2), road=RoadProfile.flat())
    res = run_scenario(m, scen, [SpeedDriver(112 * KMH)])
    gear = res.outputs[:, m.output_names.index("gear")]
    v = res.outputs[:, m.output_names.index("longitudinal_velocity")]
    assert v.max() >= 110 * KMH
    seq = [int(g) for k, g in enumerate(gear) if k == 0 or g != gear[k - 1]]
    assert seq == [1, 2, 3, 4]


def test_creep_hold_and_standstill(system):
    U = np.zeros((10000, 2, 3))
    U[:, 1, 1] = 300.0  # second vehicle holds the brake (Table 2 maximum) against the creep torque
    r = _run(system, U, n=2)
    v = r.column("longitudinal_velocity")
    assert np.all(np.isfinite(r.signals))
    assert 0.2 < v[-1, 0] < 3.0  # creeps slowly in drive
    x = r.column("x")
    assert np.abs(x[:, 1]).max() < 0.01 and abs(v[-1, 1]) < 1e-4  # stays put with the brake held
    assert r.column("wheel_speed_fl")[:, 1].min() >= -1e-9


def test_coast_down_from_100_kmh(system):
    r = _run(system, _inputs(5000), v0=100 * KMH)
    v = _col(r, "longitudinal_velocity")
    decel = (v[0] - v[-1]) / 5.0
    # drag (~0.21 m/s^2) + rolling resistance (~0.12) + some engine braking through the converter
    assert 0.3 < decel < 1.0


def test_accel_brake_peaks_near_21_and_falls_monotonically_while_braking(system):
    scen = build_scenario("accel-brake", lambda: VehicleModel(False, system=system))
    df = simulate_scenario(scen, system=system)
    v = df["longitudinal_velocity"].to_numpy()
    assert 20.0 <= v.max() <= 22.0
    t = df["time"].to_numpy()
    braking = (t > 14.05) & (t < 16.5)
    assert np.all(np.diff(v[braking]) < 0)
    for w in ("fl", "fr", "rl", "rr"):
        assert df[f"wheel_speed_{w}"].min() >= -1e-9  # no wheel spins backwards


def test_grade_slows_uphill_and_speeds_downhill(system):
    U = _inputs(8000, throttle=40.0)
    ends = []
    for deg in (10.0, 0.0, -10.0):
        road = grade_segments([(-20.0, 1000.0, deg)], ramp=1.0) if deg else None
        ends.append(_col(_run(system, U, roads=road), "longitudinal_velocity")[-1])
    up, flat, down = ends
    assert up < flat < down


def _steady(system, steer_deg, speed, friction=1.0, seconds=6.0):
    road = RoadProfile(distance=[0.0, 1e4], friction=[friction, friction])
    m = VehicleModel(False, system=system)
    scen = Scenario(name="circle", duration=seconds, time=np.array([0.0, seconds]), throttle=np.zeros(2),
                    brake_torque=np.zeros(2), steering_wheel_angle_deg=np.full(2, steer_deg), road=road,
                    initial_speed=speed)
    res = run_scenario(m, scen, [SpeedDriver(speed)])
    Y = res.outputs[-500:]
    get = lambda c: Y[:, m.output_names.index(c)].mean()  # noqa: E731
    return get("lateral_acceleration"), get("yaw_rate"), get("longitudinal_velocity")


@pytest.mark.slow
def test_steady_cornering_understeers_saturates_and_mirrors(system):
    hp = system.subsystem("handling").params
    L = float(hp.wheelbase) if hasattr(hp, "wheelbase") else 2.756
    ratio = float(getattr(hp, "steering_ratio", 16.0))
    ks = []
    for sw in (15.0, 30.0):
        ay, r, v = _steady(system, sw, 20.0)
        ks.append((np.radians(sw) / ratio - L * r / v) / ay)
    assert all(k > 0 for k in ks)  # positive understeer gradient (rad per m/s^2)
    ay_dry, _, _ = _steady(system, 90.0, 25.0)
    ay_wet, _, _ = _steady(system, 90.0, 25.0, friction=0.5)
    assert 5.0 < ay_dry < 9.81
    assert ay_wet < 0.65 * ay_dry
    left, right = _steady(system, 30.0, 20.0, seconds=3.0), _steady(system, -30.0, 20.0, seconds=3.0)
    np.testing.assert_allclose(left[:2], [-right[0], -right[1]], rtol=1e-6)


def test_bump_front_before_rear_and_settles(system):
    scen = build_scenario("bump", lambda: VehicleModel(False, system=system))
    df = simulate_scenario(scen, system=system, columns=("bounce", "pitch", "longitudinal_velocity",
                                                         "road_height_fl", "road_height_rl"))
    t = df["time"].to_numpy()
    v = df["longitudinal_velocity"].to_numpy()
    tf, tr = t[np.argmax(df["road_height_fl"].to_numpy())], t[np.argmax(df["road_height_rl"].to_numpy())]
    assert tr - tf == pytest.approx(2.756 / v[np.argmax(t >= tf)], rel=0.05)
    b, p = df["bounce"].to_numpy(), df["pitch"].to_numpy()
    assert np.abs(b).max() > 0.005 and np.abs(p).max() > 0.002
    # the front wheel hits first: nose up (ISO pitch < 0) before the rear lifts the tail
    k_up, k_down = np.argmin(p), np.argmax(p)
    assert t[k_up] < t[k_down]
    late = t > t[-1] - 0.5
    assert np.abs(b[late]).max() < 0.002 and np.abs(p[late]).max() < 0.002


@pytest.mark.slow
def test_loops_converge_on_every_bundled_scenario_and_batch_equals_single(system):
    from surrosim.vehicle.scenarios import list_scenarios

    scens = [build_scenario(n, lambda: VehicleModel(False, system=system)) for n in list_scenarios()]
    T = min(round(s.duration / system.dt) for s in scens)
    U = np.stack([s.driver_inputs(system.dt)[:T] for s in scens], axis=1)
    v0 = np.array([s.initial_speed for s in scens])
    m = VehicleModel([s.road for s in scens], n=len(scens), system=system)
    m.reset(initial_speed=v0)
    rb = m.simulate(U)
    assert not rb.failed.any() and rb.iterations.max() < system.solver.max_iter
    for i in (0, len(scens) - 1):
        ri = _run(system, U[:, i], roads=scens[i].road, v0=v0[i])
        np.testing.assert_array_equal(ri.signals[:, 0], rb.signals[:, i])


# ------------------------------------------------- bundled names against files (issue 16)
_MINE = {"format": "surrosim-scenario", "version": 1, "name": "mine", "duration": 1.0,
         "driver": {"time": [0.0], "throttle": [5.0]}}


@pytest.fixture()
def bundled_stub(monkeypatch, tmp_path):
    """Working directory tmp_path; bundled recipes replaced by a cheap stand-in named like them."""
    import surrosim.vehicle.model as vm
    import surrosim.vehicle.scenarios as recipes

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(vm, "_bundled", lambda name, system, build: build())   # no cached real recipe
    monkeypatch.setattr(recipes, "build_scenario", lambda name, factory: Scenario(
        name=f"bundled {name}", duration=1.0, time=[0.0], throttle=[0.0], brake_torque=[0.0],
        steering_wheel_angle_deg=[0.0]))
    (tmp_path / "bump").write_text(__import__("json").dumps(_MINE))


def test_a_bare_bundled_name_means_the_bundled_scenario_even_beside_a_file_of_that_name(bundled_stub, caplog, system):
    from surrosim.vehicle.model import get_scenario

    with caplog.at_level("WARNING", logger="surrosim.vehicle.model"):
        assert get_scenario("bump", system=system).name == "bundled bump"
    assert "write ./bump for the file" in caplog.text


def test_a_path_to_a_file_named_like_a_bundled_scenario_reads_the_file(bundled_stub, system):
    from pathlib import Path

    from surrosim.vehicle.model import get_scenario

    assert get_scenario("./bump", system=system).name == "mine"
    assert get_scenario(Path("bump"), system=system).name == "mine"   # a Path is always a file


def test_an_unknown_bare_name_suggests_the_bundled_one(bundled_stub, system):
    from surrosim.errors import ValidationError
    from surrosim.vehicle.model import get_scenario

    with pytest.raises(ValidationError, match="neither a file nor a bundled scenario.*did you mean 'bump'"):
        get_scenario("bumpp", system=system)


@pytest.fixture()
def scenario_cache(monkeypatch, tmp_path):
    """The bundled-scenario cache in tmp_path/cache/scenarios (the other caches stay where they are)."""
    import surrosim._cache as cache

    real = cache.cache_dir
    monkeypatch.setattr(cache, "cache_dir", lambda name: tmp_path / "cache" / name if name == "scenarios" else real(name))
    return tmp_path / "cache" / "scenarios"


def _fields(sc):
    r = sc.road
    return (sc.name, sc.duration, sc.initial_speed, sc.description, sc.time.tobytes(), sc.throttle.tobytes(),
            sc.brake_torque.tobytes(), sc.steering_wheel_angle_deg.tobytes(), r.distance.tobytes(),
            r.grade.tobytes(), r.height_left.tobytes(), r.height_right.tobytes(), r.friction.tobytes())


def test_a_bundled_scenario_is_built_once_then_read_from_the_cache_bit_for_bit(scenario_cache, system, monkeypatch):
    import surrosim.vehicle.scenarios as recipes
    from surrosim.vehicle.model import get_scenario

    built = get_scenario("bump", system=system)
    (entry,) = scenario_cache.glob("bump-*.json")
    fresh = build_scenario("bump", lambda: VehicleModel(False, system=system))
    assert _fields(built) == _fields(fresh)

    def no_build(name, factory):
        raise AssertionError("built again although cached")

    monkeypatch.setattr(recipes, "build_scenario", no_build)
    cached = get_scenario("bump", system=system)
    assert _fields(cached) == _fields(fresh)                     # the same inputs, road and start, exactly
    # a run on it is the run on the built one
    a = simulate_scenario(cached, system=system)
    b = simulate_scenario(fresh, system=system)
    assert a.equals(b)
    assert list(scenario_cache.glob("*.json")) == [entry]


def test_the_cache_key_follows_the_parameters_and_the_code(system):
    from surrosim._cache import source_digest
    from surrosim.vehicle import build_reference
    from surrosim.vehicle._params import load_param_file
    from surrosim.vehicle.model import _system_digest

    raw = load_param_file(None)
    assert _system_digest(build_reference(raw)) == _system_digest(system)
    heavier = __import__("copy").deepcopy(raw)
    _bump_mass(heavier)
    assert _system_digest(build_reference(heavier)) != _system_digest(system)
    assert _system_digest(build_reference(dt=2e-3)) != _system_digest(system)
    assert source_digest("vehicle") != source_digest("system") and len(source_digest("vehicle")) == 64
    assert source_digest(".") != source_digest("vehicle")      # the shared helpers (_tables, ...) too


def test_a_reference_with_a_subsystem_from_elsewhere_is_not_cached(system):
    from surrosim.system import System
    from surrosim.vehicle.model import _system_digest

    class MyEngine(type(system.subsystem("engine"))):   # a user's subclass: its code is in no key
        pass

    mine = MyEngine.from_params(__import__("surrosim.vehicle._params", fromlist=["x"]).load_param_file(None))
    subs = [mine if s.name == "engine" else s for s in system.subsystems]
    other = System(subs, solver=system.solver, dt=system.dt, name="vehicle")
    assert any(type(s) is MyEngine for s in other.subsystems)
    assert _system_digest(other) is None


def _bump_mass(doc):
    """Raise the first ``mass`` found in a parameter document by 1 %."""
    stack = [doc]
    while stack:
        d = stack.pop()
        if isinstance(d, dict):
            for k, v in d.items():
                if k == "mass" and isinstance(v, (int, float)):
                    d[k] = v * 1.01
                    return
                stack.append(v)
    raise AssertionError("no mass in the parameter file")


def test_an_unreadable_entry_is_built_again_and_a_read_only_cache_only_costs_time(scenario_cache, system, caplog):
    from surrosim.vehicle.model import get_scenario

    want = _fields(get_scenario("bump", system=system))
    (entry,) = scenario_cache.glob("bump-*.json")
    entry.write_text('{"format": "surrosim-scenario", "version": 1, "name": "bump"')   # cut short
    with caplog.at_level("WARNING", logger="surrosim.vehicle.model"):
        assert _fields(get_scenario("bump", system=system)) == want
    assert "unreadable" in caplog.text and "building it again" in caplog.text
    assert _fields(get_scenario("bump", system=system)) == want   # replaced by a good entry
    entry.unlink()
    scenario_cache.rmdir()
    scenario_cache.write_text("not a folder")   # nothing can be written there (whatever the user's rights)
    assert _fields(get_scenario("bump", system=system)) == want
    assert scenario_cache.read_text() == "not a folder"
