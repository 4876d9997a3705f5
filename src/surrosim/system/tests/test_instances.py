"""Several instances of one Subsystem class under instance port names (``ports=``)."""

import math
from typing import NamedTuple

import numba
import numpy as np
import pytest

from surrosim.decompose import DSM
from surrosim.errors import ValidationError, WiringError
from surrosim.system import Port, State, Subsystem, System, SystemModel, layout


class LagParams(NamedTuple):
    tau: float = 0.1


_LU, _LY, _LX = layout((Port("u"),)), layout((Port("y"),)), layout((State("x"),))


@numba.njit
def _lag_out(p, i, t, dt, u, x, y):
    y[_LY.y] = x[_LX.x]


@numba.njit
def _lag_upd(p, i, t, dt, u, x, y, xn):
    # exact discretisation of tau dx/dt = u - x with u held over the step
    a = 1.0 - math.exp(-dt / p.tau)
    xn[_LX.x] = x[_LX.x] + a * (u[_LU.u] - x[_LX.x])


class Lag(Subsystem):
    """First-order lag: y = x, tau dx/dt = u - x."""

    inputs = (Port("u", unit="V", range=(-10.0, 10.0), doc="u, lag input"),)
    outputs = (Port("y", unit="V", range=(-10.0, 10.0), doc="y, lag output"),)
    states = (State("x", unit="V"),)
    feedthrough = {"y": ()}
    tearable = {"u": "only the state update reads it"}
    Params = LagParams
    output_kernel = staticmethod(_lag_out)
    update_kernel = staticmethod(_lag_upd)


@numba.njit
def _sum_out(p, i, t, dt, u, x, y):
    y[0] = u[0] + u[1]


@numba.njit
def _sum_upd(p, i, t, dt, u, x, y, xn):
    for k in range(xn.shape[0]):
        xn[k] = x[k]


class Sum(Subsystem):
    """y = a + b, no state."""

    inputs = (Port("a", unit="V"), Port("b", unit="V"))
    outputs = (Port("total", unit="V"),)
    output_kernel = staticmethod(_sum_out)
    update_kernel = staticmethod(_sum_upd)


def _branches(dt=1e-3):
    left = Lag(LagParams(tau=0.1), name="lag_left", ports={"u": "u_left", "y": "y_left"})
    right = Lag(LagParams(tau=0.3), name="lag_right", ports={"u": "u_right", "y": "y_right"})
    total = Sum(ports={"a": "y_left", "b": "y_right"})
    return System([left, right, total], dt=dt, name="branches")


def test_two_instances_of_one_class_simulate_their_own_branch():
    dt = 1e-3
    s = _branches(dt)
    m = SystemModel(s)
    assert m.input_names == ("u_left", "u_right")
    T = 500
    r = m.simulate(np.tile([1.0, 2.0], (T, 1)))
    k = np.arange(T)
    # from rest, with u held: x_k = u (1 - (1 - a)^k), a = 1 - exp(-dt / tau)
    left = 1.0 * (1.0 - np.exp(-dt / 0.1 * k))
    right = 2.0 * (1.0 - np.exp(-dt / 0.3 * k))
    np.testing.assert_allclose(r.signal("y_left")[:, 0], left, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.signal("y_right")[:, 0], right, rtol=0, atol=1e-12)
    np.testing.assert_allclose(r.signal("total")[:, 0], left + right, rtol=0, atol=1e-12)
    assert r.signal_columns == ("u_left", "u_right", "y_left", "y_right", "total")
    assert r.state_columns == ("lag_left.x", "lag_right.x")
    assert np.all(r.iterations == 0)


def test_renamed_instance_sees_its_own_names_everywhere():
    s = _branches()
    left = s.subsystem("lag_left")
    assert [p.name for p in left.inputs] == ["u_left"] and [p.name for p in left.outputs] == ["y_left"]
    # a renamed port keeps everything but its name
    assert left.port("y_left") == Port("y_left", unit="V", range=(-10.0, 10.0), doc="y, lag output")
    assert left.feedthrough == {"y_left": ()} and left.tearable == {"u_left": "only the state update reads it"}
    assert left.direct_inputs("y_left") == () and not left.is_direct("u_left")
    assert left.port_renames == {"u": "u_left", "y": "y_left"}
    assert left.class_port_name("y_left") == "y" and left.class_port_name("other") == "other"
    # the class keeps the class's names
    assert [p.name for p in Lag.inputs] == ["u"] and Lag.feedthrough == {"y": ()}
    with pytest.raises(ValidationError, match="no port 'u'; this instance calls the class's port 'u' 'u_left'"):
        left.port("u")
    # stepping the subsystem alone takes and gives instance names
    y, xn = left.step(0.0, 1e-3, {"u_left": np.array([1.0, 3.0])}, np.array([[0.5], [0.0]]))
    assert list(y) == ["y_left"]
    np.testing.assert_array_equal(y["y_left"], [0.5, 0.0])
    np.testing.assert_allclose(xn[:, 0], [0.5 + 0.5 * (1 - math.exp(-0.01)), 3.0 * (1 - math.exp(-0.01))], rtol=1e-14)
    with pytest.raises(ValidationError, match=r"inputs missing \['u_left'\], unknown \['u'\]"):
        left.pack_inputs({"u": [1.0]})
    # the couplings carry instance names, the tearable reason translated
    cs = {(c.producer, c.consumer, c.port): c for c in s.couplings}
    assert set(cs) == {("lag_left", "sum", "y_left"), ("lag_right", "sum", "y_right")}
    assert all(c.state_carried and c.direct and c.tearable is None for c in cs.values())


def test_dsm_of_the_system_has_both_instances():
    dsm = DSM.from_system(_branches())
    assert dsm.elements == ("lag_left", "lag_right", "sum")
    marks = {(m.provider, m.receiver): [lk.port for lk in m.links] for m in dsm.marks}
    assert marks == {("lag_left", "sum"): ["y_left"], ("lag_right", "sum"): ["y_right"]}


def test_torn_coupling_by_instance_port_name():
    # the sum runs first: its inputs are feedback, taken from the previous step when torn
    s = System(list(_branches().subsystems), order=["sum", "lag_left", "lag_right"],
               torn=[("sum", "y_left"), ("sum", "y_right")], name="torn_branches")
    assert [g.loop for g in s.groups] == [False, False, False]
    r = SystemModel(s).simulate(np.tile([1.0, 2.0], (50, 1)))
    y = r.signal("y_left")[:, 0] + r.signal("y_right")[:, 0]
    np.testing.assert_array_equal(r.signal("total")[1:, 0], y[:-1])


def test_a_rename_onto_an_existing_port_of_the_instance_is_refused():
    with pytest.raises(ValidationError, match=r"Lag 'lag': ports renames 'y' to 'u', which is the name of its own input 'u'"):
        Lag(ports={"y": "u"})
    with pytest.raises(ValidationError, match=r"ports renames 'a', 'b' all to 'c'; each port needs its own name"):
        Sum(ports={"a": "c", "b": "c"})
    # swapping two names is a valid renaming
    sw = Sum(ports={"a": "b", "b": "a"})
    assert [p.name for p in sw.inputs] == ["b", "a"]


def test_unknown_or_invalid_port_renames_are_refused():
    with pytest.raises(ValidationError, match=r"ports names unknown port 'yy'; did you mean 'y'\? \(ports of Lag: \['u', 'y'\]\)"):
        Lag(name="lag_left", ports={"yy": "y_left"})
    with pytest.raises(ValidationError, match=r"ports\['y'\] = 'y left' is not a valid identifier"):
        Lag(ports={"y": "y left"})
    with pytest.raises(ValidationError, match=r"ports\['y'\] = 'class' is not a valid identifier"):
        Lag(ports={"y": "class"})
    with pytest.raises(ValidationError, match="ports = .* must be a mapping"):
        Lag(ports=[("y", "y_left")])


def test_an_unrenamed_second_instance_is_produced_twice_with_a_hint():
    a = Lag(name="lag_left")
    b = Lag(name="lag_right")
    with pytest.raises(WiringError) as e:
        System([a, b])
    msg = str(e.value)
    assert "port 'y' is produced twice: by 'lag_left' and by 'lag_right' (two instances of one class)" in msg
    assert "Lag(..., name='lag_right', ports={'y': 'y_lag_right'})" in msg
    # the hint names the class's port even when the clash is on an instance name
    c = Lag(name="lag_c", ports={"y": "y_left"})
    with pytest.raises(WiringError, match=r"ports=\{'y': 'y_left_lag_c'\}"):
        System([Lag(name="lag_left", ports={"y": "y_left"}), c])
    with pytest.raises(WiringError, match=r"subsystem names \['lag'\] are used more than once; give each instance its own name="):
        System([Lag(), Lag(ports={"y": "y2"})])
