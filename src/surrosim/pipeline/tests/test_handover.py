"""Tests of the guarded vehicle GSBM on a quick fitted study: fallback to the reference and handover."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.pipeline.assemble import VehicleGSBM
from surrosim.pipeline.handover import SIGNAL_STATES, VehicleHandover, guarded_vehicle
from surrosim.realtime.guard import GuardedModel
from surrosim.system import Model
from surrosim.vehicle import VehicleModel
from surrosim.vehicle.road import RoadProfile

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(quick_study):
    return quick_study        # the session's quick study (conftest.py), read-only


def _drive(dt: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """25 % throttle; steering 1.0-1.4 s at 1.3 x the largest trained angle (beyond the envelope), else a small sine."""
    t = np.arange(round(2.0 / dt)) * dt
    steer = np.where((t >= 1.0) & (t < 1.4), 1.3 * hi, 0.05 * np.sin(np.pi * t))
    U = np.column_stack([np.full_like(t, 25.0), np.zeros_like(t), steer])
    return U, steer > hi


def _run(model: GuardedModel, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    model.reset(U[0])
    Y, fb = [], []
    for u in U:
        Y.append(model.step(u))
        fb.append(model.in_fallback)
    return np.vstack(Y), np.array(fb)


def test_the_mapped_signals_are_the_reference_states():
    ref = VehicleModel(initial_speed=12.0)
    T = 300
    rec = ref.simulate(np.column_stack([np.full(T, 60.0), np.zeros(T), np.linspace(0, 0.3, T)]))
    for signal, state in SIGNAL_STATES.items():
        np.testing.assert_array_equal(rec.column(signal), rec.states[:, :, rec.state_columns.index(state)],
                                      err_msg=signal)


def test_a_run_beyond_the_envelope_falls_back_to_the_reference_and_hands_over_smoothly(study):
    hold = 50
    gm = guarded_vehicle(study, fallback=True, hold_steps=hold, initial_speed=10.0)
    assert isinstance(gm, Model) and isinstance(gm.fallback, VehicleModel)
    env = gm.envelope
    U, outside = _drive(gm.dt, env.hi[env.names.index("steering_wheel_angle")])
    assert outside.sum() > 0
    Y, fb = _run(gm, U)
    r = gm.guard_report()
    # counted per input; the fallback runs the outside steps and hold_steps after them
    assert r["outside"] == outside.sum() and r["per_input"]["steering_wheel_angle"] == outside.sum()
    assert sum(v for k, v in r["per_input"].items() if k != "steering_wheel_angle") == 0
    assert r["fallback_steps"] == outside.sum() + hold == fb.sum()
    assert r["handovers"] == {"to_fallback": 1, "to_primary": 1}
    assert r["fallback_fraction"] == pytest.approx(fb.mean())
    first = int(np.argmax(outside))
    assert r["first_outside_step"] == first and fb[first] and not fb[:first].any()
    # over the first steps after each handover (the GSBM predicts from its second step on) the
    # outputs move by no more than a small tolerance (yaw: 1 % of its range in the run, the
    # steering excursion turns the car)
    vx, yaw, s = (gm.output_names.index(c) for c in ("longitudinal_velocity", "yaw_rate", "travelled_distance"))
    switches = np.flatnonzero(np.diff(fb.astype(int))) + 1
    assert len(switches) == 2
    for k in switches:
        for j in range(k, k + 3):
            assert abs(Y[j, vx] - Y[j - 1, vx]) < 0.01, j
            assert abs(Y[j, yaw] - Y[j - 1, yaw]) < 0.003 + 0.01 * np.ptp(Y[:, yaw]), j
            assert 0 < Y[j, s] - Y[j - 1, s] < 1.5 * gm.dt * Y[j, vx], j
    assert np.all(np.isfinite(Y))
    # the fallback keeps the run nearer the reference than the GSBM alone, which extrapolates
    ref = VehicleModel(initial_speed=10.0)
    n = round(gm.dt / ref.dt)
    rv = ref.simulate(np.repeat(U, n, axis=0)).column("longitudinal_velocity")[::n, 0]
    alone = VehicleGSBM(study, initial_speed=10.0).simulate(U)[:, 0]
    end = int(np.flatnonzero(fb)[-1])
    assert abs(Y[end, vx] - rv[end]) < 0.75 * abs(alone[end] - rv[end])


def test_without_fallback_the_guard_only_counts(study):
    gm = guarded_vehicle(study, fallback=False, initial_speed=10.0)
    U, outside = _drive(gm.dt, gm.envelope.hi[gm.envelope.names.index("steering_wheel_angle")])
    U = U[::3]
    Y, fb = _run(gm, U)
    np.testing.assert_array_equal(Y, VehicleGSBM(study, initial_speed=10.0).simulate(U))
    r = gm.guard_report()
    assert not fb.any() and r["fallback"] is False and r["fallback_steps"] == 0
    assert r["outside"] == r["per_input"]["steering_wheel_angle"] == outside[::3].sum()


def test_the_count_only_vehicle_guard_runs_the_compiled_loop_on_a_flat_road_alike(study):
    from surrosim.realtime import ArrayInput, run_realtime
    from surrosim.vehicle.road import bump

    U = None
    runs = []
    for compiled in (None, False):
        gm = guarded_vehicle(study, fallback=False, initial_speed=10.0)
        if U is None:
            U, _ = _drive(gm.dt, gm.envelope.hi[gm.envelope.names.index("steering_wheel_angle")])
        assert gm.pace_compiled
        runs.append(run_realtime(gm, ArrayInput(U), pace=False, compiled=compiled))
    fast, slow = runs
    assert (fast.report.loop, slow.report.loop) == ("compiled", "python")
    np.testing.assert_array_equal(fast.recording.outputs, slow.recording.outputs)
    assert fast.report.guard == slow.report.guard and fast.report.guard["outside"] > 0
    # on a profiled road the envelope's road columns follow the distance: paced in Python
    on_bump = guarded_vehicle(study, bump(5.0, 0.5, 0.05), fallback=False, initial_speed=10.0)
    assert not on_bump.pace_compiled
    assert run_realtime(on_bump, ArrayInput(U[:50]), pace=False).report.loop == "python"
    # the bare vehicle GSBM too, bit for bit with its own step
    vg = VehicleGSBM(study, initial_speed=10.0)
    bare = run_realtime(vg, ArrayInput(U), pace=False)
    assert bare.report.loop == "compiled"
    np.testing.assert_array_equal(bare.recording.outputs, fast.recording.outputs)


def test_the_road_envelope_follows_a_road_given_to_the_model_later():
    from surrosim.pipeline.handover import CoupledRoadEnvelope
    from surrosim.vehicle.road import bump

    class Car:
        road = RoadProfile.flat()

    env = CoupledRoadEnvelope(RoadProfile.flat(), 2.7)
    cols, const = env.fixed(Car())
    assert cols.tolist() == [0, 1, 2, -1, -1, -1, -1, -1, -1] and const[3:].tolist() == env(np.zeros(3), Car())[3:].tolist()
    Car.road = bump(5.0, 0.5, 0.05)      # as VehicleGSBM.road = ... between runs
    assert env.fixed(Car()) is None      # a profiled road: the guard's vector follows the distance


def test_a_handover_to_the_gsbm_gives_the_reference_outputs_and_back_its_state(study):
    gm = guarded_vehicle(study, fallback=True, initial_speed=15.0)
    g, ref, h = gm.primary, gm.fallback, gm.handover
    assert isinstance(h, VehicleHandover)
    u = np.array([30.0, 0.0, 0.1])
    gm.reset(u)
    for _ in range(200):                         # the reference drives, then hands over
        ref.step(u)
    h.to_primary(ref, g, u, u)
    state = ref.get_state()
    y_ref = ref.step(u)[0]
    ref.set_state(state)
    y_g = g.step(u)[0]
    cols = [ref.output_names.index(c) for c in g.output_names]
    np.testing.assert_allclose(y_g, y_ref[cols], rtol=0, atol=1e-9)
    assert g.t == pytest.approx(ref.t + g.dt)
    # and back right away: the reference replays the GSBM's last step from its values, so it continues
    # from its own state; the tire's relaxed slips are taken at steady state, which moves the
    # replayed step's velocities a little (well under the step's own change)
    h.to_fallback(g, ref, u, u)
    x = ref.get_state().x[0]
    ref.set_state(state)
    ref.step(u)
    x_own = ref.get_state().x[0]
    col = ref.model.state_columns.index
    for c in ("handling.distance", "engine.crank_speed", "powertrain.gear", "suspension.zs"):
        assert x[col(c)] == pytest.approx(x_own[col(c)], rel=1e-8, abs=1e-12), c
    for c in ("handling.vx", "handling.r"):
        j = col(c)
        assert abs(x[j] - x_own[j]) < 0.5 * abs(x_own[j] - state.x[0, j]), c


def test_a_friction_outside_every_training_run_is_flagged(study):
    # no map reads the friction (1 in every training run), yet the guard flags a run on another
    for mu, flagged in ((0.5, True), (1.0, False)):
        gm = guarded_vehicle(study, RoadProfile([0.0], friction=[mu]), fallback=False, initial_speed=10.0)
        env = gm.envelope
        assert env.names == gm.primary.gsbm.input_names   # every external input has a training range
        j = env.names.index("road_friction")
        assert env.lo[j] <= 1.0 <= env.hi[j] and env.lo[j] > 0.5
        _run(gm, np.tile([10.0, 0.0, 0.0], (100, 1)))
        r = gm.guard_report()
        assert r["per_input"]["road_friction"] == r["outside"] == (100 if flagged else 0)
