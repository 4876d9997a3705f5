"""The vehicle GSBM's whole step as one compiled call: road lookup, cascade, pose, distance.

:class:`~surrosim.pipeline.assemble.VehicleGSBM` wraps the cascade's compiled ``advance``
with what the reference vehicle does around its own subsystems: the road under the wheels
looked up from the travelled distance (``road_mode="coupled"``), the pose integrated from
the velocities.  Done in Python that wrapper cost several times the cascade; here it is one
njit function over one float buffer, so a step crosses the Python boundary once; the
real-time runner's compiled loop (:mod:`surrosim._paced`) runs the same step with no Python at all.

The step is generated as source (:data:`_SOURCE`, the sizes and indices written in) around
the cascade's own generated ``advance`` and compiled through the cache folder
(:func:`surrosim._codegen.generated_module`), so a later process loads it from Numba's disk
cache instead of compiling it (about 40 s for the vehicle's cascade as closures). A cascade
that is not generated (a kernel that is not importable) gets the same source compiled in
memory over its closure chain.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._codegen import generated_module, importable
from .._paced import PACED_KERNELS, paced_source
from ..vehicle.road import _road_kernel

__all__ = ["VehicleStep"]

# the float buffer W: cascade inputs U, cascade outputs y, distance s, time t, road, pose, outputs
_SOURCE = """\
@njit(cache=CACHE, nogil=True)
def vadvance({args}R, W, u, out):
    U = W[{U}:{U} + {nu}]
    y = W[{Y}:{Y} + {ny}]
    s = W[{S}:{S} + 1]
    road = W[{R}:{R} + {nroad}]
    p = W[{P}:{P} + 3]
    for c in range({nd}):
        U[c] = u[c]
    if {fed}:
        for c in range({nd}, {nu}):
            U[c] = u[c]
    else:   # the road at the distance travelled up to the previous step, as the reference's
        _road_kernel(R, 0, W[{T}], s, road)
        for c in range({nroad}):
            U[{nd} + c] = road[c]
    _advance({args}U, y)
    for c in range({ny}):
        out[c] = y[c]
    vx = y[{ivx}]
    if {pose}:
        for c in range(3):
            out[{ny} + c] = p[c]
        vy = y[{ivy}] if {ivy} >= 0 else 0.0
        r = y[{ir}] if {ir} >= 0 else 0.0
        psi = p[2] + {dt!r} * r
        p[0] += {dt!r} * (vx * np.cos(psi) - vy * np.sin(psi))
        p[1] += {dt!r} * (vx * np.sin(psi) + vy * np.cos(psi))
        p[2] = psi
    out[{nout} - 1] = s[0]
    s[0] += {dt!r} * vx
    W[{T}] += {dt!r}


@njit(cache=CACHE, nogil=True)
def call({args}R, W, u):
    out = W[{O}:{O} + {nout}]
    vadvance({args}R, W, u, out)
    res = np.empty((1, {nout}))
    for c in range({nout}):
        res[0, c] = out[c]
    return res


@njit(cache=CACHE, nogil=True)
def run({args}R, W, U, Y):
    for k in range(U.shape[0]):
        vadvance({args}R, W, U[k], Y[k])
"""


class VehicleStep:
    """Buffers and compiled step of one vehicle GSBM (see :class:`~surrosim.pipeline.assemble.VehicleGSBM`).

    Parameters
    ----------
    cascade : CompiledCascade
        The GSBM's compiled cascade (``GSBM._c``).
    tables : RoadTables
        The road of the coupled mode (assign :attr:`tables` to change it).
    fed : bool
        Road columns come with the inputs instead of the lookup.
    idx : (int, int, int)
        Output indices of longitudinal velocity, lateral velocity and yaw rate (-1: absent).
    pose : bool
        Integrate and emit x, y and heading (when the cascade does not produce them).
    dt : float
    n_out : int
        Outputs per step: the cascade's, the pose if integrated, then the travelled distance.
    n_road : int
        Road columns (the last inputs of the cascade).

    Attributes
    ----------
    s, t, pose : ndarray
        Travelled distance (m), time (s) and pose (x m, y m, heading rad), views of the compiled
        step's buffer (write them to set the state).
    cached : bool
        Whether the step came from the generated, disk-cached module.
    """

    def __init__(self, cascade: Any, tables: Any, *, fed: bool, idx: tuple[int, int, int], pose: bool,
                 dt: float, n_out: int, n_road: int):
        state, advance = cascade.composable()
        nu, ny = int(cascade.u.shape[0]), int(cascade.y.shape[0])
        lay = {"U": 0, "Y": nu, "S": nu + ny, "T": nu + ny + 1, "R": nu + ny + 2, "P": nu + ny + 2 + n_road}
        lay["O"] = lay["P"] + 3
        self._W = np.zeros(lay["O"] + n_out)
        fields = {**lay, "nu": nu, "ny": ny, "nroad": int(n_road), "nd": nu - int(n_road), "nout": int(n_out),
                  "fed": bool(fed), "pose": bool(pose), "ivx": int(idx[0]), "ivy": int(idx[1]), "ir": int(idx[2]),
                  "dt": float(dt)}
        args = "".join(f"S{j}, " for j in range(len(state)))
        body = "import numpy as np\n\n\n" + _SOURCE.format(args=args, **fields) + paced_source(args + "R, W", "vadvance")
        ns = generated_module("vehicles", f"a vehicle GSBM step over a cascade of {len(cascade.HU)} stages", body,
                              {"_advance": advance, "_road_kernel": _road_kernel, **PACED_KERNELS})
        self.cached = importable(ns["call"]) is not None
        self._fns = (ns["call"], ns["paced"], ns["run"])
        self.n_out = int(n_out)
        self._state = tuple(state)
        self.tables = tables
        self.s = self._W[lay["S"]:lay["S"] + 1]
        self.t = self._W[lay["T"]:lay["T"] + 1]
        self.pose = self._W[lay["P"]:lay["P"] + (3 if pose else 0)]

    def cache_use(self) -> dict[str, int]:
        """Entry points of the generated step loaded from Numba's disk cache or compiled in this process."""
        hits = sum(sum(f.stats.cache_hits.values()) for f in self._fns)
        misses = sum(sum(f.stats.cache_misses.values()) for f in self._fns)
        return {"loaded": hits, "compiled": misses}

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """One step with inputs ``u`` (float64, driver then road columns if fed); a new ``(1, n_out)`` array."""
        return self._fns[0](*self._state, self.tables, self._W, u)

    def run(self, U: np.ndarray, Y: np.ndarray) -> None:
        """Steps over the rows of ``U`` (T, n_in) C-contiguous float64, outputs into ``Y`` (T, n_out); unchecked."""
        self._fns[2](*self._state, self.tables, self._W, U, Y)

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray) -> int:
        """The real-time loop over this step, compiled (:data:`surrosim._paced.PACED`; buffers unchecked)."""
        return int(self._fns[1](*self._state, self.tables, self._W, U, Y, Z, RT, k0, k1, 1, keep, P))
