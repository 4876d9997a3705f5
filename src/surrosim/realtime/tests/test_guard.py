"""Tests of the envelope guard on small synthetic models: counts, policy, handover, report."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.gsbm import Envelope
from surrosim.realtime import ArrayInput, run_realtime
from surrosim.realtime.guard import CopyState, GuardedModel, GuardedState
from surrosim.system import Model


class Lag:
    """First-order lag ``tau x' = a + 0.5 b - x``, exact for held inputs, so any dt gives the same samples.

    Outputs ``y = x`` and ``z = x + b`` (``extra`` first if ``extra=True``: a fallback with more outputs).
    """

    input_names = ("a", "b")

    def __init__(self, dt: float, *, tau: float = 0.05, extra: bool = False):
        self.dt = dt
        self.tau = tau
        self.output_names = (("extra",) if extra else ()) + ("y", "z")
        self.extra = extra
        self.n_steps = 0
        self.reset()

    def reset(self, u0: np.ndarray | None = None) -> None:
        self.x = 1.0

    def step(self, u: np.ndarray) -> np.ndarray:
        a, b = np.asarray(u, dtype=float).reshape(-1)
        e = math.exp(-self.dt / self.tau)
        y = [self.x, self.x + b]
        self.x = e * self.x + (1.0 - e) * (a + 0.5 * b)
        self.n_steps += 1
        return np.array([([-1.0] if self.extra else []) + y])

    def get_state(self) -> float:
        return self.x

    def set_state(self, state: float) -> None:
        self.x = float(state)


def _box() -> Envelope:
    return Envelope(("a", "b"), [0.0, -1.0], [1.0, 1.0])


def _inputs(T: int, a_out: range | list = (), b_out: range | list = ()) -> np.ndarray:
    t = np.arange(T)
    U = np.column_stack([0.5 + 0.3 * np.sin(t / 7.0), 0.5 * np.cos(t / 5.0)])
    U[list(a_out), 0] = 2.0
    U[list(b_out), 1] = -3.0
    return U


def _run(model, U):
    model.reset(U[0])
    fb = []
    Y = []
    for u in U:
        Y.append(model.step(u))
        fb.append(model.in_fallback)
    return np.vstack(Y), np.array(fb)


def _bare(U, dt=0.01):
    m = Lag(dt)
    m.reset(U[0])
    return np.vstack([m.step(u) for u in U])


def test_steps_outside_are_counted_per_input_and_the_primary_runs_on_without_fallback():
    U = _inputs(60, a_out=range(10, 20), b_out=range(15, 30))
    g = GuardedModel(Lag(0.01), _box())
    assert isinstance(g, Model) and g.input_names == ("a", "b") and g.output_names == ("y", "z")
    Y, fb = _run(g, U)
    np.testing.assert_array_equal(Y, _bare(U))
    assert not fb.any()
    r = g.guard_report()
    assert r["steps"] == 60 and r["outside"] == 20 and r["first_outside_step"] == 10
    assert r["per_input"] == {"a": 10, "b": 15}
    assert r["fallback"] is False and r["fallback_steps"] == 0 and r["handovers"] == {"to_fallback": 0, "to_primary": 0}
    assert r["outside_fraction"] == pytest.approx(20 / 60)
    # reset zeroes every counter
    g.reset(U[0])
    assert g.guard_report()["outside"] == 0 and g.guard_report()["first_outside_step"] is None


def test_with_hold_zero_the_fallback_runs_exactly_the_steps_outside():
    outside = list(range(5, 9)) + list(range(30, 31)) + list(range(50, 62))
    U = _inputs(80, a_out=outside)
    fallback = Lag(0.0025, extra=True)
    g = GuardedModel(Lag(0.01), _box(), fallback=fallback, hold_steps=0)
    _, fb = _run(g, U)
    np.testing.assert_array_equal(np.flatnonzero(fb), outside)
    r = g.guard_report()
    assert r["fallback_steps"] == len(outside) and r["outside"] == len(outside)
    assert r["handovers"] == {"to_fallback": 3, "to_primary": 3}
    assert r["fallback_s"] == pytest.approx(len(outside) * 0.01)
    # each guarded step runs dt / fallback.dt = 4 fallback steps
    assert fallback.n_steps == 4 * len(outside)


def test_hysteresis_keeps_the_fallback_for_hold_steps_after_the_last_outside_step():
    U = _inputs(70, a_out=[10, 13, 16, 40])
    g = GuardedModel(Lag(0.01), _box(), fallback=Lag(0.01), hold_steps=5)
    _, fb = _run(g, U)
    # grazing the boundary (gaps under hold_steps) is one stretch: 10..16 plus 5 steps inside
    np.testing.assert_array_equal(np.flatnonzero(fb), list(range(10, 22)) + list(range(40, 46)))
    assert g.guard_report()["handovers"] == {"to_fallback": 2, "to_primary": 2}
    assert g.guard_report()["outside"] == 4


def test_outputs_are_continuous_across_handovers_of_two_models_that_agree():
    # same dynamics at dt and dt/4: the guarded run must equal the unguarded primary's
    U = _inputs(200, a_out=list(range(20, 45)) + list(range(90, 92)), b_out=range(150, 170))
    g = GuardedModel(Lag(0.01), _box(), fallback=Lag(0.0025, extra=True), handover=CopyState(), hold_steps=7)
    Y, fb = _run(g, U)
    assert g.guard_report()["handovers"]["to_primary"] == 3 and fb.sum() == 25 + 7 + 2 + 7 + 20 + 7
    np.testing.assert_allclose(Y, _bare(U), rtol=0, atol=1e-12)
    # a fallback that disagrees: same outputs up to its first step (the state at handover), then not
    g2 = GuardedModel(Lag(0.01), _box(), fallback=Lag(0.01, tau=0.2), hold_steps=7)
    Y2, fb2 = _run(g2, U)
    differs = np.abs(Y2 - _bare(U)).max(axis=1) > 1e-9
    k0 = int(np.argmax(fb2))
    assert k0 == 20 and not differs[:k0 + 1].any() and differs[k0 + 1:k0 + 32].all()


def test_get_and_set_state_continue_exactly_counters_included():
    U = _inputs(120, a_out=range(30, 50))
    g = GuardedModel(Lag(0.01), _box(), fallback=Lag(0.005), hold_steps=10)
    g.reset(U[0])
    for u in U[:40]:
        g.step(u)
    saved = g.get_state()
    assert isinstance(saved, GuardedState) and saved.in_fallback
    first = np.vstack([g.step(u) for u in U[40:]])
    report = g.guard_report()
    g.set_state(saved)
    again = np.vstack([g.step(u) for u in U[40:]])
    np.testing.assert_array_equal(first, again)
    assert g.guard_report() == report
    with pytest.raises(ValidationError, match="GuardedState"):
        g.set_state(1.0)


def test_envelope_inputs_get_the_model_about_to_step():
    seen = []

    def vector(u, active):
        seen.append(active)
        return np.array([u[0], active.get_state()])

    env = Envelope(("a", "x"), [0.0, 0.0], [1.0, 5.0])
    primary, fallback = Lag(0.01), Lag(0.01)
    g = GuardedModel(primary, env, fallback=fallback, hold_steps=3, envelope_inputs=vector)
    U = _inputs(40, a_out=range(10, 15))
    _, fb = _run(g, U)
    # the check of step k sees the model that took step k-1 (the switch comes after the check)
    took = [fallback if f else primary for f in fb]
    assert [a is b for a, b in zip(seen[1:], took[:-1], strict=True)] == [True] * 39
    assert g.guard_report()["per_input"] == {"a": 5, "x": 0}


def test_the_real_time_report_carries_the_guard_report():
    U = _inputs(300, a_out=range(100, 150))
    g = GuardedModel(Lag(1e-3), _box(), fallback=Lag(1e-3), hold_steps=20)
    res = run_realtime(g, ArrayInput(U), warmup=3)
    rep = res.report
    assert rep.guard is not None and rep.guard["steps"] == 300   # the warm-up steps are undone
    assert rep.guard["fallback_steps"] == 70 and rep.guard["per_input"]["a"] == 50
    assert json.loads(json.dumps(rep.to_dict()))["guard"]["handovers"] == {"to_fallback": 1, "to_primary": 1}
    assert run_realtime(Lag(1e-3), ArrayInput(U[:20])).report.guard is None


def test_mismatched_models_and_settings_are_refused():
    box = _box()
    with pytest.raises(ValidationError, match="hold_steps"):
        GuardedModel(Lag(0.01), box, hold_steps=-1)
    with pytest.raises(ValidationError, match="Model protocol"):
        GuardedModel(object(), box)
    with pytest.raises(ValidationError, match="whole number"):
        GuardedModel(Lag(0.01), box, fallback=Lag(0.003))
    other = Lag(0.01)
    other.input_names = ("b", "a")
    with pytest.raises(ValidationError, match="same inputs"):
        GuardedModel(Lag(0.01), box, fallback=other)
    fewer = Lag(0.01)
    fewer.output_names = ("y",)
    with pytest.raises(ValidationError, match=r"\['z'\]"):
        GuardedModel(Lag(0.01), box, fallback=fewer)
    with pytest.raises(ValidationError, match="envelope_inputs"):
        GuardedModel(Lag(0.01), Envelope(("a", "speed"), [0, 0], [1, 1]))
    with pytest.raises(ValidationError, match=r"inputs \['a'\] have no training range .* never flag them"):
        GuardedModel(Lag(0.01), Envelope(("b",), [-1], [1]))   # a subset of the inputs: 'a' would go unchecked
    g = GuardedModel(Lag(0.01), Envelope(("b", "a"), [-1, 0], [1, 1]))   # every input, picked by name
    g.reset()
    g.step([5.0, 3.0])
    assert g.guard_report()["per_input"] == {"b": 1, "a": 1}
    with pytest.raises(ValidationError, match="1 values, expected 2"):
        g.step([1.0])
    short = GuardedModel(Lag(0.01), _box(), envelope_inputs=lambda u, active: u[:1])
    short.reset()
    with pytest.raises(ValidationError, match=r"shape \(1,\), expected \(2,\)"):
        short.step([0.5, 0.0])


class Grip(Lag):
    """Throttle ``a`` and a road friction ``mu`` the trained map never reads (it was 1 in every run)."""

    input_names = ("a", "mu")

    def step(self, u: np.ndarray) -> np.ndarray:
        return super().step([np.asarray(u, dtype=float).reshape(-1)[0], 0.0])


def test_an_input_no_map_reads_is_flagged_outside_its_training_range():
    t = np.linspace(0.0, 1.0, 200)
    runs = [np.column_stack([0.5 + 0.4 * np.sin(t * k), np.ones_like(t)]) for k in (1.0, 3.0)]  # friction 1 throughout
    env = Envelope.from_data(Grip.input_names, runs)
    assert (env.lo[1], env.hi[1]) == (1.0, 1.0)
    for mu, outside in ((1.0, 0), (0.5, 50), (1.2, 50)):
        g = GuardedModel(Grip(0.01), env)
        _run(g, np.column_stack([np.full(50, 0.5), np.full(50, mu)]))
        assert g.guard_report()["per_input"] == {"a": 0, "mu": outside}
    with pytest.raises(ValidationError, match=r"\['mu'\] have no training range"):
        GuardedModel(Grip(0.01), Envelope.from_data(("a",), [r[:, :1] for r in runs]))   # the map-read inputs only
