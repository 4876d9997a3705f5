"""A small study system for the engine's tests: a cart on a saturating spring, and a sensor.

Three subsystems, as a user would write them: ``cart`` (mass, states position and velocity),
``spring`` (a stiffening spring-damper whose force saturates: algebraic in the cart's motion)
and ``sensor`` (a first-order lag of the position, in plain Python). External input: ``force`` (N).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from surrosim.system import Port, State, Subsystem, System, layout


class ToyParams(NamedTuple):
    mass: float = 2.0
    k: float = 40.0
    k3: float = 400.0
    c: float = 1.5
    f_max: float = 60.0
    tau: float = 0.05


_CART_IN = (Port("force", unit="N", range=(-50.0, 50.0)), Port("spring_force", unit="N", range=(-60.0, 60.0)))
_CART_OUT = (Port("position", unit="m", range=(-2.0, 2.0)), Port("velocity", unit="m/s", range=(-20.0, 20.0)))
_CART_X = (State("x", unit="m"), State("v", unit="m/s"))
_UC, _YC, _XC = layout(_CART_IN), layout(_CART_OUT), layout(_CART_X)


@numba.njit(cache=True)
def _cart_out(p, i, t, dt, u, x, y):
    y[_YC.position] = x[_XC.x]
    y[_YC.velocity] = x[_XC.v]


@numba.njit(cache=True)
def _cart_upd(p, i, t, dt, u, x, y, xn):
    a = (u[_UC.force] + u[_UC.spring_force]) / p.mass
    v = x[_XC.v] + dt * a          # semi-implicit Euler
    xn[_XC.v] = v
    xn[_XC.x] = x[_XC.x] + dt * v


class Cart(Subsystem):
    inputs = _CART_IN
    outputs = _CART_OUT
    states = _CART_X
    feedthrough = {"position": (), "velocity": ()}
    Params = ToyParams
    output_kernel = _cart_out
    update_kernel = _cart_upd


_SP_IN = (Port("position", unit="m"), Port("velocity", unit="m/s"))
_SP_OUT = (Port("spring_force", unit="N", range=(-60.0, 60.0)),)
_US, _YS = layout(_SP_IN), layout(_SP_OUT)


@numba.njit(cache=True)
def _spring_out(p, i, t, dt, u, x, y):
    z = u[_US.position]
    f = -(p.k * z + p.k3 * z * z * z) - p.c * u[_US.velocity]
    y[_YS.spring_force] = min(max(f, -p.f_max), p.f_max)


@numba.njit(cache=True)
def _spring_upd(p, i, t, dt, u, x, y, xn):
    return


class Spring(Subsystem):
    inputs = _SP_IN
    outputs = _SP_OUT
    Params = ToyParams
    output_kernel = _spring_out
    update_kernel = _spring_upd


_SE_IN = (Port("position", unit="m"),)
_SE_OUT = (Port("measured", unit="m", range=(-2.0, 2.0)),)
_SE_X = (State("y", unit="m"),)
_UE, _YE, _XE = layout(_SE_IN), layout(_SE_OUT), layout(_SE_X)


# the sensor is plain Python, as a user might first write a subsystem: the reference then runs
# the interpreted step (slower, same semantics)
def _sensor_out(p, i, t, dt, u, x, y):
    y[_YE.measured] = x[_XE.y]


def _sensor_upd(p, i, t, dt, u, x, y, xn):
    xn[_XE.y] = x[_XE.y] + dt / p.tau * (u[_UE.position] - x[_XE.y])


class Sensor(Subsystem):
    inputs = _SE_IN
    outputs = _SE_OUT
    states = _SE_X
    feedthrough = {"measured": ()}
    Params = ToyParams
    output_kernel = _sensor_out
    update_kernel = _sensor_upd


def make_system(params: str | None = None) -> System:
    """The toy System; ``params`` (a JSON file of ToyParams fields) overrides the defaults."""
    p = ToyParams()
    if params is not None:
        import json

        with open(params, encoding="utf-8") as fh:
            over = json.load(fh)
        unknown = set(over) - set(ToyParams._fields)
        if unknown:
            raise ValueError(f"toy params {params!r}: unknown keys {sorted(unknown)}")
        p = p._replace(**{k: float(v) for k, v in over.items()})
    return System([Cart(p), Spring(p), Sensor(p)], dt=1e-3, name="toy")


def not_a_system() -> np.ndarray:
    """For the tests: a factory that returns the wrong thing."""
    return np.zeros(3)
