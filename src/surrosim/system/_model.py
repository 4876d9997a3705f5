"""The drop-in step protocol (reset/step/get_state/set_state) and its System implementation."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from .._checks import as_2d, did_you_mean
from ..errors import ConvergenceError, ValidationError
from ._ports import flat_names
from ._record import Record
from ._solve import compile_system
from ._system import System

__all__ = ["Model", "ModelState", "SystemModel"]

log = logging.getLogger(__name__)


@runtime_checkable
class Model(Protocol):
    """What evaluate and realtime need of a model, reference or surrogate alike.

    ``step(u)`` takes the external inputs at the current time, returns the outputs at that
    time and advances the state by ``dt``: ``y_k = g(x_k, u_k)``, ``x_{k+1} = f(x_k, u_k)``.
    """

    dt: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    def reset(self, u0: np.ndarray | None = None) -> None: ...

    def step(self, u: np.ndarray) -> np.ndarray: ...

    def get_state(self) -> Any: ...

    def set_state(self, state: Any) -> None: ...


@dataclass(frozen=True)
class ModelState:
    """A copy of everything a SystemModel needs to continue a run (Drake's Context).

    ``held`` holds, for each subsystem that keeps its own state (an FMU), ``(name, state)``
    as its :meth:`HeldInstances.get_state` gave it (FMU states are handles valid only for the
    model that took them); it is empty for native systems.
    """

    t: float
    x: np.ndarray
    v: np.ndarray
    vp: np.ndarray
    held: tuple[tuple[str, Any], ...] = ()


_COMPILED: dict[tuple[int, int], tuple[Any, Any, dict[str, Any]]] = {}


def _compiled(system: System, environment: Any) -> dict[str, Any]:
    # keyed by the objects (held in the value, so their ids cannot be reused)
    key = (id(system), id(type(environment)) if environment is not None else 0)
    hit = _COMPILED.get(key)
    if hit is None or hit[0] is not system:
        _COMPILED[key] = (system, environment, compile_system(system, environment))
    return _COMPILED[key][2]


class SystemModel:
    """A System with its Context: time, states and signals of ``n`` independent instances.

    Parameters
    ----------
    system : System
    n : int, default=1
        Number of independent instances (batch). Each instance converges on its own.
    outputs : sequence of str or None, default=None
        Flattened signal columns ``step`` returns (default: every subsystem output).
    params : sequence or None, default=None
        Kernel parameters per subsystem in schedule order (default: each subsystem's own).
    environment : Environment or None, default=None
        Supplies some external inputs from the previous step's signals (the road); those
        columns are then not in ``input_names``.
    inputs : sequence of str or None, default=None
        Order of the external input columns ``step`` and ``simulate`` take (a permutation of
        them); default: order of first use in the schedule.
    """

    def __init__(self, system: System, n: int = 1, *, outputs: Any = None, params: Any = None,
                 environment: Any = None, inputs: Any = None):
        if not isinstance(n, int) or n < 1:
            raise ValidationError(f"SystemModel: n = {n!r} must be an integer >= 1.")
        self.system = system
        self.n = n
        self.dt = system.dt
        self.environment = environment
        self._c = _compiled(system, environment)
        P = list(params) if params is not None else [None] * len(system.subsystems)
        if len(P) != len(system.subsystems):
            raise ValidationError(f"SystemModel: {len(P)} parameter sets for {len(system.subsystems)} subsystems.")
        #: subsystems that keep their own state (FMUs): schedule index -> their HeldInstances
        self._held: dict[int, Any] = {}
        for k, s in enumerate(system.subsystems):
            held = s.open_instances(n, self.dt)
            if held is None:
                if params is None:
                    P[k] = s.kernel_params()
                continue
            if P[k] is not None:
                raise ValidationError(f"SystemModel: params[{k}] is given for subsystem {s.name!r} ({type(s).__name__}), "
                                      f"whose kernels get its own instances; set its parameters where it is built "
                                      f"and pass None in that place.")
            self._held[k] = held
            P[k] = held.params
        self.P = tuple(P)
        if environment is not None:
            self.P = self.P + (environment.kernel_params(),)
        self.signal_columns = flat_names(system.signals)
        self.state_columns = tuple(f"{s.name}.{c}" for s in system.subsystems for c in s.state_names())
        supplied = {c for p in environment.outputs for c in p.columns} if environment is not None else set()
        unknown = supplied - set(system.input_names)
        if unknown:
            raise ValidationError(f"SystemModel: environment writes {sorted(unknown)}, which are not external inputs of {system.name!r}.")
        self.input_names = tuple(c for c in system.input_names if c not in supplied)
        if inputs is not None:
            if sorted(inputs) != sorted(self.input_names):
                raise ValidationError(f"SystemModel: inputs {list(inputs)} must be a permutation of the external inputs {list(self.input_names)}.")
            self.input_names = tuple(inputs)
        all_out = tuple(c for s in system.subsystems for p in s.outputs for c in p.columns)
        self.output_names = tuple(outputs) if outputs is not None else all_out
        bad = [c for c in self.output_names if c not in self.signal_columns]
        if bad:
            raise ValidationError(f"SystemModel: unknown output columns {bad}{did_you_mean(bad[0], self.signal_columns)}.")
        self._ext_cols = np.array([self.signal_columns.index(c) for c in self.input_names], dtype=np.int64)
        starts: dict[str, float] = {}
        for s in system.subsystems:   # the first consumer's start value, for an input several read
            starts = {**s.input_starts(), **starts}
        #: the external inputs' values when reset is given no u0 (0, or a consumer's start value)
        self.input_starts = np.array([starts.get(c, 0.0) for c in self.input_names], dtype=np.float64)
        self._out_cols = np.array([self.signal_columns.index(c) for c in self.output_names], dtype=np.int64)
        nv, nx = self._c["nv"], self._c["nx"]
        self._V = np.zeros((n, nv))
        self._VP = np.zeros((n, nv))
        self._X = np.zeros((n, nx))
        self._XN = np.zeros((n, nx))
        self._W = np.zeros((n, self._c["work"]))
        self._ITER = np.zeros(n, dtype=np.int64)
        self._FAIL = np.zeros(n, dtype=np.int64)
        self._RES = np.zeros(n)
        sv = system.solver
        self._sargs = (float(sv.rtol), float(sv.atol), float(sv.relaxation), int(sv.max_iter))
        self.t = 0.0
        self.reset()

    # ------------------------------------------------------------------ protocol
    def _ext(self, u: Any) -> np.ndarray:
        U = as_2d("SystemModel.step", "u", u, len(self.input_names)) if len(self.input_names) else np.zeros((1, 0))
        if U.shape[0] not in (1, self.n):
            raise ValidationError(f"SystemModel: u has {U.shape[0]} rows for {self.n} instances.")
        return U

    def reset(self, u0: Any = None, x0: np.ndarray | None = None, t0: float = 0.0, *,
              start: Any = None) -> None:
        """Initial states (each subsystem's ``initial_state``, or ``x0``) and consistent signals.

        Outputs are solved twice so that torn couplings start from their consistent value
        rather than zero. Subsystems that keep their own state are reset first (an FMU is
        reset and initialized at ``t0`` with its parameters, from its own start values:
        ``x0`` holds no FMU state). ``start`` (``{"<subsystem>.<variable>": value}``, for this
        reset only) sets start values of such subsystems' own variables before they are
        initialized (an FMU's locals with ``initial="exact"``: ``FMUSubsystem.check_start``).
        """
        per = self._start_by_subsystem(start)
        if x0 is None:
            self._X[:] = np.hstack([s.initial_state(self.n) for s in self.system.subsystems]) \
                if self._c["nx"] else np.zeros((self.n, 0))
        else:
            self._X[:] = np.asarray(x0, dtype=np.float64).reshape(self.n, -1)
        self.t = float(t0)
        for k, held in self._held.items():
            vals = per.get(self.system.subsystems[k].name)
            if vals:
                held.reset(self.t, start=vals)
            else:
                held.reset(self.t)
        self._V[:] = 0.0
        self._V[:, self._ext_cols] = self._ext(u0) if u0 is not None else self.input_starts
        for _ in range(2):
            self._VP[:] = self._V
            self._c["outputs"](self.P, self.t, self.dt, self._V, self._VP, self._X, self._W, self._ITER,
                               self._FAIL, self._RES, *self._sargs)
        self._VP[:] = self._V

    def _start_by_subsystem(self, start: Any) -> dict[str, dict[str, Any]]:
        """``{"sub.var": v}`` -> ``{sub: {var: v}}``, refusing names of no subsystem that keeps its own state."""
        if start is None:
            return {}
        if not hasattr(start, "items"):
            raise ValidationError(f"SystemModel.reset: start = {start!r} must be a mapping "
                                  f"{{'<subsystem>.<variable>': value}}.")
        own = [self.system.subsystems[k].name for k in self._held]
        names = [s.name for s in self.system.subsystems]
        per: dict[str, dict[str, Any]] = {}
        problems = []
        for key, value in start.items():
            sub, dot, var = str(key).partition(".")
            if not dot or not var:
                problems.append(f"{key!r} must be '<subsystem>.<variable>'")
            elif sub not in own:
                why = (f"subsystem {sub!r} keeps its state in the System's arrays (give x0 instead)" if sub in names
                       else f"{sub!r} is not a subsystem{did_you_mean(sub, own)}")
                problems.append(f"{key!r}: {why}; start values are for subsystems that keep their own state "
                                f"({', '.join(own) or 'none here'})")
            else:
                per.setdefault(sub, {})[var] = value
        if problems:
            raise ValidationError("SystemModel.reset: start " + "; ".join(problems) + ".")
        return per

    def step(self, u: Any) -> np.ndarray:
        """Set the external inputs at ``t``, return the outputs at ``t`` and advance to ``t + dt``."""
        self._V[:, self._ext_cols] = self._ext(u)
        self._c["step"](self.P, self.t, self.dt, self._V, self._VP, self._X, self._XN, self._W,
                        self._ITER, self._FAIL, self._RES, *self._sargs)
        if self._FAIL.any():
            self._non_convergence(self.t, self._FAIL, self._RES)
        y = self._V[:, self._out_cols]
        self._VP, self._V = self._V, self._VP
        self._V[:] = self._VP
        self._X, self._XN = self._XN, self._X
        self.t += self.dt
        return y

    @property
    def compiled(self) -> bool:
        """True if the step runs compiled (every kernel Numba-jitted), False if interpreted."""
        return bool(self._c["compiled"])

    @property
    def iterations(self) -> np.ndarray:
        """Fixed-point passes of the last step, per instance."""
        return self._ITER.copy()

    def get_state(self) -> ModelState:
        """A copy of time, states and signals; ``set_state`` continues exactly from it.

        Subsystems that keep their own state add theirs (an FMU: ``fmi2GetFMUstate``, or a
        SurrosimError saying that it cannot).
        """
        held = tuple((self.system.subsystems[k].name, h.get_state()) for k, h in self._held.items())
        return ModelState(self.t, self._X.copy(), self._V.copy(), self._VP.copy(), held)

    def set_state(self, state: ModelState) -> None:
        """Continue from a state taken by ``get_state`` (of a model of the same system and size)."""
        if state.x.shape != self._X.shape or state.v.shape != self._V.shape:
            raise ValidationError(f"SystemModel.set_state: state shapes {state.x.shape}/{state.v.shape} do not match {self._X.shape}/{self._V.shape}.")
        if self._held:
            names = [self.system.subsystems[k].name for k in self._held]
            if [n for n, _ in state.held] != names:
                raise ValidationError(f"SystemModel.set_state: the state holds the own states of {[n for n, _ in state.held]}, "
                                      f"this model needs those of {names}; take it with get_state of this model.")
            for h, (_, st) in zip(self._held.values(), state.held, strict=True):
                h.set_state(st)
        self.t = float(state.t)
        self._X[:] = state.x
        self._V[:] = state.v
        self._VP[:] = state.vp

    # --------------------------------------------------------------------- runs
    def simulate(self, inputs: Any, *, record: bool = True) -> Record:
        """Run ``T`` steps from the current state with external inputs ``(T, n_in)`` or ``(T, N, n_in)``.

        Returns a Record (signals and states at each step's time; empty if ``record=False``,
        except iterations). The model is left at the end of the run, so runs can be chained.
        """
        E = np.asarray(inputs, dtype=np.float64)
        n_in = len(self.input_names)
        if E.ndim == 2:
            E = np.broadcast_to(E[:, None, :], (E.shape[0], self.n, E.shape[1]))
        if E.ndim != 3 or E.shape[1:] != (self.n, n_in):
            raise ValidationError(f"SystemModel.simulate: inputs have shape {np.shape(inputs)}, expected (T, {n_in}) or (T, {self.n}, {n_in}) with columns {list(self.input_names)}.")
        E = np.ascontiguousarray(E)
        T = E.shape[0]
        nv, nx = self._c["nv"], self._c["nx"]
        RV = np.zeros((T, self.n, nv)) if record else np.zeros((0, self.n, nv))
        RX = np.zeros((T, self.n, nx)) if record else np.zeros((0, self.n, nx))
        RITER = np.zeros((T, self.n), dtype=np.int64)
        RFAIL = np.zeros((T, self.n), dtype=np.int64)
        stop = self.system.solver.on_non_convergence == "raise"
        t0 = self.t
        done = self._c["run"](self.P, t0, self.dt, E, self._ext_cols, self._V, self._VP, self._X, self._XN,
                              self._W, self._ITER, self._FAIL, self._RES, RV, RX, RITER, RFAIL,
                              *self._sargs, stop)
        self.t = t0 + done * self.dt
        if RFAIL.any():
            k = int(np.argmax(RFAIL.any(axis=1)))
            self._non_convergence(t0 + k * self.dt, RFAIL[k], self._RES)
        time = t0 + np.arange(T) * self.dt
        return Record(time=time, signals=RV, states=RX, iterations=RITER, failed=RFAIL,
                      ports=self.system.signals, signal_columns=self.signal_columns,
                      state_columns=self.state_columns)

    def _non_convergence(self, t: float, fail: np.ndarray, res: np.ndarray) -> None:
        policy = self.system.solver.on_non_convergence
        if policy == "record":
            return
        inst = np.flatnonzero(fail)
        grp = self.system.groups[int(fail[inst[0]]) - 1]
        msg = (f"System {self.system.name!r}: loop {{{', '.join(grp.members)}}} did not converge at "
               f"t = {t:.6g} s within {self.system.solver.max_iter} iterations in instances "
               f"{inst[:10].tolist()}{' ...' if inst.size > 10 else ''} (scaled residual {float(res[inst[0]]):.3g}, "
               f"tolerance 1); raise max_iter, lower relaxation or check the loop's physics.")
        if policy == "raise":
            raise ConvergenceError(msg)
        log.warning(msg)
