"""Plain Python / NumPy kernels: the interpreted path follows the compiled step exactly."""

import math

import numba
import numpy as np
import pytest
from numba.core.dispatcher import Dispatcher

from surrosim.errors import ConvergenceError, SurrosimError, ValidationError
from surrosim.system import (
    Environment,
    FixedPoint,
    ModelState,
    Port,
    State,
    Subsystem,
    System,
    SystemModel,
    compile_system,
)
from surrosim.testing import (
    MassTwo,
    PlainMassOne,
    PlainMassTwo,
    TwoMassParams,
    check_subsystem,
    two_mass_system,
)

X0 = np.array([[0.1, 0.0, 0.0, 0.0], [0.0, 0.3, -0.05, 0.0], [0.02, -0.1, 0.04, 0.2]])


def _records(kernels, n=1, T=400, **kw):
    m = SystemModel(two_mass_system(kernels=kernels, **kw), n=n)
    m.reset(x0=X0[:n])
    return m, m.simulate(np.zeros((T, n, 0)))


def test_plain_python_twin_gives_the_compiled_records():
    mc, rc = _records("numba", n=3)
    mp, rp = _records("python", n=3)
    assert mc.compiled and not mp.compiled
    assert rp.signal_columns == rc.signal_columns and rp.state_columns == rc.state_columns
    np.testing.assert_allclose(rp.signals, rc.signals, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rp.states, rc.states, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(rp.iterations, rc.iterations)
    np.testing.assert_array_equal(rp.time, rc.time)
    # a genuine algebraic loop, iterated the same number of times
    assert rp.iterations[1:].min() >= 2
    np.testing.assert_allclose(mp.get_state().x, mc.get_state().x, rtol=0, atol=1e-12)


def test_plain_python_follows_relaxation_and_torn_couplings():
    for kw in ({"solver": FixedPoint(relaxation=0.6, rtol=1e-11, atol=1e-12)},
               {"torn": [("mass_one", "coupling_force")]}):
        _, rc = _records("numba", **kw)
        _, rp = _records("python", **kw)
        np.testing.assert_allclose(rp.signals, rc.signals, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(rp.iterations, rc.iterations)
    assert rp.iterations.max() == 0  # torn: no loop


def test_mixed_system_of_one_compiled_and_one_plain_subsystem():
    m, r = _records("mixed", n=2)
    _, rc = _records("numba", n=2)
    assert not m.compiled and compile_system(m.system)["plain"] == ("mass_one",)
    np.testing.assert_allclose(r.signals, rc.signals, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r.iterations, rc.iterations)


def test_plain_step_reset_and_state_round_trip():
    s = two_mass_system(kernels="python")
    a, b = SystemModel(s), SystemModel(s)
    ra = a.simulate(np.zeros((30, 0)))
    ys = np.array([b.step(np.zeros(0))[0] for _ in range(30)])
    cols = [a.signal_columns.index(c) for c in b.output_names]
    np.testing.assert_array_equal(ra.signals[:, 0, cols], ys)
    assert b.iterations[0] == ra.iterations[-1, 0]
    snap = b.get_state()
    r1 = b.simulate(np.zeros((40, 0)))
    b.set_state(snap)
    r2 = b.simulate(np.zeros((40, 0)))
    np.testing.assert_array_equal(r1.signals, r2.signals)
    assert r2.time[0] == pytest.approx(0.03)
    b.reset()
    np.testing.assert_array_equal(b.simulate(np.zeros((30, 0))).signals, ra.signals)


def test_plain_non_convergence_is_handled_like_the_compiled_one():
    stiff = TwoMassParams(k=4e5, c=5e3)
    for kernels in ("numba", "python"):
        with pytest.raises(ConvergenceError, match=r"loop \{mass_one, mass_two\} did not converge at t = 0 s"):
            SystemModel(two_mass_system(stiff, dt=1e-2, kernels=kernels, solver=FixedPoint(max_iter=5))).simulate(np.zeros((10, 0)))
    rec = [SystemModel(two_mass_system(stiff, dt=1e-2, kernels=k, solver=FixedPoint(max_iter=5, on_non_convergence="record")))
           .simulate(np.zeros((3, 0))) for k in ("numba", "python")]
    assert rec[1].failed.all()
    np.testing.assert_array_equal(rec[1].failed, rec[0].failed)
    np.testing.assert_array_equal(rec[1].iterations, rec[0].iterations)


def test_plain_subsystem_steps_alone_and_passes_the_contract_checks():
    u = {"x1_next": np.array([0.1, 0.0]), "v1_next": np.array([0.0, 1.0])}
    x = np.array([[0.0, 0.0], [0.1, 0.2]])
    assert not PlainMassTwo().compiled and MassTwo().compiled
    yp, xp = PlainMassTwo().step(0.0, 1e-3, u, x)
    yc, xc = MassTwo().step(0.0, 1e-3, u, x)
    np.testing.assert_allclose(yp["coupling_force"], yc["coupling_force"], rtol=1e-14)
    np.testing.assert_allclose(xp, xc, rtol=1e-14)
    check_subsystem(PlainMassTwo(), u, x)
    check_subsystem(PlainMassOne(), {"coupling_force": np.array([1.0, -2.0])}, x)


def test_compiled_system_still_compiles_every_function():
    c = compile_system(two_mass_system())
    assert c["compiled"] and c["plain"] == ()
    assert all(isinstance(c[f], Dispatcher) for f in ("outputs", "updates", "step", "run"))
    p = compile_system(two_mass_system(kernels="python"))
    assert not any(isinstance(p[f], Dispatcher) for f in ("outputs", "updates", "step", "run"))
    assert c["source"].endswith(p["source"])  # one definition of the step


# ------------------------------------------------------------------ failing kernel
def _fragile_out(p, i, t, dt, u, x, y):
    y[0] = math.sqrt(u[0])  # ValueError for a negative input


def _fragile_upd(p, i, t, dt, u, x, y, xn):
    if t > 0.0045:
        raise RuntimeError("table lookup out of range")
    xn[0] = x[0] + dt * y[0]


class Fragile(Subsystem):
    inputs = (Port("level"),)
    outputs = (Port("root"),)
    states = (State("acc"),)
    output_kernel = staticmethod(_fragile_out)
    update_kernel = staticmethod(_fragile_upd)


def test_a_raising_plain_kernel_names_the_subsystem():
    m = SystemModel(System([Fragile(name="fragile")], name="plant"), n=2)
    with pytest.raises(SurrosimError, match=r"System 'plant': subsystem 'fragile' \(Fragile\): output_kernel raised "
                                            r"ValueError: math domain error at t = 0.002 s, instance 1") as e:
        m.simulate(np.array([[[1.0], [4.0]], [[1.0], [4.0]], [[1.0], [-1.0]]]))
    assert isinstance(e.value.__cause__, ValueError)
    m.reset(u0=[1.0])
    with pytest.raises(SurrosimError, match=r"update_kernel raised RuntimeError: table lookup out of range at t = 0.005 s, instance 0"):
        m.simulate(np.ones((10, 1)))
    with pytest.raises(SurrosimError, match=r"subsystem 'fragile' \(Fragile\): output_kernel raised ValueError"):
        Fragile(name="fragile").step(0.0, 1e-3, {"level": np.array([-1.0])}, np.zeros((1, 1)))


# -------------------------------------------------------------- plain environment
@numba.njit
def _cart_out(p, i, t, dt, u, x, y):
    y[0] = x[0]


@numba.njit
def _cart_upd(p, i, t, dt, u, x, y, xn):
    xn[0] = x[0] + dt * (u[0] + u[1])


def _wall_plain(p, i, t, u, y):
    y[0] = -p[0] * u[0]


def test_plain_environment_runs_interpreted_with_the_same_result():
    cart = type("Cart", (Subsystem,), dict(
        inputs=(Port("push"), Port("drift")), outputs=(Port("position"),),
        states=(State("pos", initial=1.0),), feedthrough={"position": ()},
        output_kernel=_cart_out, update_kernel=_cart_upd))()
    runs = []
    for kern in (numba.njit(_wall_plain), _wall_plain):
        wall = type("Wall", (Environment,), dict(inputs=(Port("position"),), outputs=(Port("push"),),
                                                 kernel=staticmethod(kern)))((2.0,))
        m = SystemModel(System([cart], name=f"cart_{len(runs)}"), environment=wall)
        runs.append((m.compiled, m.simulate(np.zeros((100, 1)))))
    assert [c for c, _ in runs] == [True, False]
    np.testing.assert_allclose(runs[1][1].signals, runs[0][1].signals, rtol=0, atol=1e-12)


# ------------------------------------------------------------------ subsystems that keep their own state
class _Tally:
    """A counter per instance kept outside the System's arrays (as an FMU keeps its state)."""

    def __init__(self, n: int, dt: float):
        self.count = np.full(n, -1.0)
        self.dt = dt
        self.resets: list[float] = []

    @property
    def params(self):
        return self

    def reset(self, t0: float) -> None:
        self.resets.append(t0)
        self.count[:] = 0.0

    def get_state(self):
        return self.count.copy()

    def set_state(self, state) -> None:
        self.count[:] = state


def _tally_out(p, i, t, dt, u, x, y):
    y[0] = p.count[i] + u[0]


def _tally_upd(p, i, t, dt, u, x, y, xn):
    p.count[i] += 1.0


class Tally(Subsystem):
    inputs = (Port("offset"),)
    outputs = (Port("tally"),)
    feedthrough = {"tally": ("offset",)}
    output_kernel = staticmethod(_tally_out)
    update_kernel = staticmethod(_tally_upd)

    def open_instances(self, n, dt):
        return _Tally(n, dt)


def test_a_subsystem_keeping_its_own_state_is_reset_and_saved_by_the_model():
    m = SystemModel(System([Tally()], dt=0.5), n=2)
    held = m._held[0]
    assert held.resets == [0.0] and held.dt == 0.5 and m.P[0] is held
    U = np.zeros((4, 2, 1))
    U[:, 1, 0] = 10.0
    r = m.simulate(U)
    np.testing.assert_array_equal(r.signal("tally"), [[0, 10], [1, 11], [2, 12], [3, 13]])
    st = m.get_state()
    assert [name for name, _ in st.held] == ["tally"]
    after = m.simulate(U)
    m.set_state(st)
    np.testing.assert_array_equal(m.simulate(U).signals, after.signals)
    m.reset(t0=2.0)
    assert held.resets[-1] == 2.0
    np.testing.assert_array_equal(m.simulate(U).signals, r.signals)
    # a native model's state holds nothing of the kind, and does not fit this one
    native = SystemModel(two_mass_system(kernels="python"))
    assert native.get_state().held == ()
    with pytest.raises(ValidationError, match="holds the own states of \\[\\], this model needs those of \\['tally'\\]"):
        m.set_state(ModelState(0.0, np.zeros((2, 0)), np.zeros((2, 2)), np.zeros((2, 2))))
    with pytest.raises(ValidationError, match=r"params\[0\] is given for subsystem 'tally'"):
        SystemModel(System([Tally()], dt=0.5), params=[()])
