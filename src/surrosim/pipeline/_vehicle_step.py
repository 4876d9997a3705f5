"""The vehicle GSBM's whole step as one compiled call: road lookup, cascade, pose, distance.

:class:`~surrosim.pipeline.assemble.VehicleGSBM` wraps the cascade's compiled ``advance``
with what the reference vehicle does around its own subsystems: the road under the wheels
looked up from the travelled distance (``road_mode="coupled"``), the pose integrated from
the velocities.  Done in Python that wrapper cost several times the cascade; here it is one
njit function over one jitclass of buffers, so a step crosses the Python boundary once; the
real-time runner's compiled loop (:mod:`surrosim._paced`) runs the same step with no Python at all.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numba
import numpy as np
from numba import njit
from numba.experimental import jitclass

from .._paced import paced_closure
from ..vehicle.road import _road_kernel

__all__ = ["VehicleStep"]


class _Template:
    def __init__(self, box, tables, u, y, s, t, road, pose, out, idx, fed, dt):
        self.box = box
        self.tables = tables
        self.u = u
        self.y = y
        self.s = s
        self.t = t
        self.road = road
        self.pose = pose
        self.out = out
        self.idx = idx
        self.fed = fed
        self.dt = dt


@cache
def _box_class(box_type: Any, tables_type: Any):
    spec = [("box", box_type), ("tables", tables_type), ("u", numba.float64[::1]), ("y", numba.float64[::1]),
            ("s", numba.float64[::1]), ("t", numba.float64[::1]), ("road", numba.float64[::1]),
            ("pose", numba.float64[::1]), ("out", numba.float64[::1]), ("idx", numba.int64[::1]),
            ("fed", numba.int64), ("dt", numba.float64)]
    return jitclass(spec)(_Template)


@cache
def _make_advance(advance: Any):
    @njit(nogil=True)
    def vadvance(vb, u, out):
        """One step with inputs ``u``; the outputs written into ``out`` (n_out)."""
        U, y, p = vb.u, vb.y, vb.pose
        nd = U.shape[0] - vb.road.shape[0]
        for c in range(nd):
            U[c] = u[c]
        if vb.fed:
            for c in range(nd, U.shape[0]):
                U[c] = u[c]
        else:   # the road at the distance travelled up to the previous step, as the reference's
            _road_kernel(vb.tables, 0, vb.t[0], vb.s, vb.road)
            for c in range(vb.road.shape[0]):
                U[nd + c] = vb.road[c]
        advance(vb.box, U, y)
        n = y.shape[0]
        for c in range(n):
            out[c] = y[c]
        dt = vb.dt
        vx = y[vb.idx[0]]
        if p.shape[0] == 3:
            for c in range(3):
                out[n + c] = p[c]
            vy = y[vb.idx[1]] if vb.idx[1] >= 0 else 0.0
            r = y[vb.idx[2]] if vb.idx[2] >= 0 else 0.0
            psi = p[2] + dt * r
            p[0] += dt * (vx * np.cos(psi) - vy * np.sin(psi))
            p[1] += dt * (vx * np.sin(psi) + vy * np.cos(psi))
            p[2] = psi
        out[out.shape[0] - 1] = vb.s[0]
        vb.s[0] += dt * vx
        vb.t[0] += dt
    return vadvance


@cache
def _make_step(vadvance: Any):
    @njit(nogil=True)
    def step(vb, u):
        vadvance(vb, u, vb.out)
        res = np.empty((1, vb.out.shape[0]))
        for c in range(vb.out.shape[0]):
            res[0, c] = vb.out[c]
        return res
    return step


class VehicleStep:
    """Buffers and compiled step of one vehicle GSBM (see :class:`~surrosim.pipeline.assemble.VehicleGSBM`).

    Parameters
    ----------
    cascade : CompiledCascade
        The GSBM's compiled cascade (``GSBM._c``).
    tables : RoadTables
        The road of the coupled mode.
    fed : bool
        Road columns come with the inputs instead of the lookup.
    idx : (int, int, int)
        Output indices of longitudinal velocity, lateral velocity and yaw rate (-1: absent).
    pose : bool
        Integrate and emit x, y and heading (when the cascade does not produce them).
    dt : float
    n_out : int
        Outputs per step: the cascade's, the pose if integrated, then the travelled distance.

    Attributes
    ----------
    s, t, pose : ndarray
        Travelled distance (m), time (s) and pose (x m, y m, heading rad), shared with the
        compiled step (write them to set the state).
    """

    def __init__(self, cascade: Any, tables: Any, *, fed: bool, idx: tuple[int, int, int], pose: bool,
                 dt: float, n_out: int, n_road: int):
        self.s = np.zeros(1)
        self.t = np.zeros(1)
        self.pose = np.zeros(3 if pose else 0)
        vb_cls = _box_class(numba.typeof(cascade.box), numba.typeof(tables))
        self.box = vb_cls(cascade.box, tables, cascade.u, cascade.y, self.s, self.t, np.zeros(n_road), self.pose,
                          np.zeros(n_out), np.asarray(idx, dtype=np.int64), int(bool(fed)), float(dt))
        self._advance = _make_advance(cascade.advance)
        self._step = _make_step(self._advance)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """One step with inputs ``u`` (float64, driver then road columns if fed); a new ``(1, n_out)`` array."""
        return self._step(self.box, u)

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray) -> int:
        """The real-time loop over this step, compiled (:func:`surrosim._paced.paced_closure`; buffers unchecked)."""
        return int(paced_closure(self._advance)(self.box, U, Y, Z, RT, k0, k1, 1, keep, P))
