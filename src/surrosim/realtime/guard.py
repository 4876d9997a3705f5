"""The envelope guard: a model that counts its steps outside the training domain and can fall back.

:class:`GuardedModel` meets the step protocol of its primary model (a GSBM, say) and checks
the primary's external inputs against an :class:`~surrosim.gsbm.Envelope` every step.  With a
fallback model (the reference, say) it hands over to it while the inputs are outside and back
once they have been inside for ``hold_steps`` steps; a :class:`Handover` moves the state both
ways.  Knows nothing of vehicles: the vehicle handover lives in ``surrosim.pipeline.handover``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numba import njit

from ..errors import ValidationError
from ..gsbm import Envelope
from ..gsbm.envelope import _check as _envelope_check
from ..system import Model

__all__ = ["Handover", "CopyState", "GuardedModel", "GuardedState", "DEFAULT_HOLD_STEPS"]

#: Consecutive inside steps the fallback keeps running before the primary takes over again.
DEFAULT_HOLD_STEPS = 100


@runtime_checkable
class Handover(Protocol):
    """Moves the state between the primary and the fallback model at a switch.

    Both methods are called just before the step at which the arriving model takes over,
    when the leaving model has taken its last step.  ``u_last`` holds the inputs of that last
    step (None if no step was taken since ``reset``), ``u`` the inputs of the step about to
    be taken (both in the guarded model's ``input_names`` order).  After the call,
    ``arriving.step(u)`` must give the outputs at the current time and continue the run;
    the leaving model's state may be changed (it is set again at the next handover).
    """

    def to_fallback(self, primary: Any, fallback: Any, u_last: np.ndarray | None, u: np.ndarray) -> None: ...

    def to_primary(self, fallback: Any, primary: Any, u_last: np.ndarray | None, u: np.ndarray) -> None: ...


class CopyState:
    """The handover of two models that share their state representation: ``set_state(get_state())``."""

    def to_fallback(self, primary: Any, fallback: Any, u_last: np.ndarray | None, u: np.ndarray) -> None:
        """``fallback.set_state(primary.get_state())``."""
        fallback.set_state(primary.get_state())

    def to_primary(self, fallback: Any, primary: Any, u_last: np.ndarray | None, u: np.ndarray) -> None:
        """``primary.set_state(fallback.get_state())``."""
        primary.set_state(fallback.get_state())


@dataclass(frozen=True)
class GuardedState:
    """Everything a GuardedModel needs to continue: both models' states, the policy and the counters."""

    primary: Any
    fallback: Any
    in_fallback: bool
    inside_run: int
    u_last: np.ndarray | None
    counters: np.ndarray
    per_input: np.ndarray


def _envelope_map(envelope: Envelope, input_names: tuple[str, ...]) -> np.ndarray | None:
    """Columns of the step's inputs in the envelope's order; every input must have a training range."""
    if tuple(envelope.names) == input_names:
        return None
    missing = [c for c in envelope.names if c not in input_names]
    unguarded = [c for c in input_names if c not in envelope.names]
    if missing:
        raise ValidationError(f"GuardedModel: the envelope covers {list(envelope.names)}, the model takes "
                              f"{list(input_names)} (no {missing}); give envelope_inputs=, a function of the "
                              f"step's inputs (and the active model) returning the envelope's {len(envelope.names)} values.")
    if unguarded:
        raise ValidationError(f"GuardedModel: the model's inputs {unguarded} have no training range in the envelope "
                              f"(it covers {list(envelope.names)}), so the guard would never flag them. Build the "
                              f"envelope over every input (Envelope.from_data(model.input_names, training_inputs)), "
                              f"or give envelope_inputs= to choose the checked vector explicitly.")
    return np.array([input_names.index(c) for c in envelope.names], dtype=np.int64)


@njit(cache=True, nogil=True)
def _count_rows(U, k0, k1, emap, const, e, lo, hi, flags, counts, mean, scale, prec, radius, z, tally, c, per_input):
    """The count-only guard over input rows ``k0..k1-1`` (what ``GuardedModel._check`` does per step).

    Envelope column ``j`` is input ``emap[j]`` of the row, or ``const[j]`` where ``emap[j] < 0``.
    """
    for k in range(k0, k1):
        for j in range(emap.shape[0]):
            e[j] = U[k, emap[j]] if emap[j] >= 0 else const[j]
        before = tally[2]
        if not _envelope_check(e, lo, hi, flags, counts, mean, scale, prec, radius, z, tally):
            for j in range(per_input.shape[0]):
                per_input[j] += flags[j]
            c[5] += 1
            if tally[2] != before:
                c[6] += 1
            if c[4] < 0:
                c[4] = c[0]
        c[0] += 1


class GuardedModel:
    """A model behind an envelope guard, with an optional fallback model and state handover.

    Meets ``surrosim.system.Model`` with the primary's ``dt``, ``input_names`` and
    ``output_names``.

    Parameters
    ----------
    primary : Model
        The model normally run (e.g. a GSBM); its external inputs are checked.
    envelope : Envelope
        Domain the primary was trained on (``primary.gsbm.envelope`` for a vehicle GSBM).
    fallback : Model or None, default=None
        Run instead of the primary while outside; same ``input_names``, ``output_names`` a
        superset of the primary's (picked by name), ``dt`` an integer fraction of the primary's
        (a guarded step then runs ``primary.dt / fallback.dt`` fallback steps with the inputs
        held, returning the first one's outputs, those at the step's time).  None: only count.
    handover : Handover or None, default=None
        Moves the state between the two (default :class:`CopyState`, right only when both
        share their state representation).
    hold_steps : int, default=DEFAULT_HOLD_STEPS (100)
        Consecutive steps inside that the fallback keeps running before handing back.
    envelope_inputs : callable or None, default=None
        ``envelope_inputs(u, active) -> ndarray (n_env,)``: the envelope vector of the step
        with inputs ``u``, ``active`` being the model about to step (primary or fallback),
        e.g. driver inputs plus the road under the active model.  None: ``u`` itself, or its
        columns reordered by name; the envelope must then cover every input (a read by no
        map included, say a road friction the training never varied), else the guard refuses.
        It may have ``fixed(primary) -> (columns, constants) or None``: its vector is the step's inputs
        ``columns`` and ``constants`` where a column is -1 (the count-only guard then counts in
        the compiled real-time loop); None when the vector depends on the model's state.

    Attributes
    ----------
    in_fallback : bool
        True while the fallback runs.
    active : Model
        The model the next step goes to (unless that step's check switches).

    Notes
    -----
    Policy, per step ``k`` with inputs ``u_k``: the envelope vector is checked (box per
    input, and the Mahalanobis radius if the envelope has one).  On the primary, the first
    step outside hands over to the fallback, which takes that step.  On the fallback, a step
    inside after at least ``hold_steps`` consecutive inside steps run on the fallback hands
    back to the primary, which takes that step; a step outside restarts the count.  So the
    fallback runs every outside step and the ``hold_steps`` steps after each outside
    stretch (hysteresis: an input grazing the boundary does not switch every step).  With
    ``hold_steps=0`` it runs exactly the outside steps.  Without a fallback the primary runs
    every step and the guard only counts.  The counters (:meth:`guard_report`) are the
    guard's own, zeroed by ``reset`` and carried by ``get_state``/``set_state``; the
    envelope's own counters keep counting every check.
    """

    def __init__(self, primary: Model, envelope: Envelope, *, fallback: Model | None = None,
                 handover: Handover | None = None, hold_steps: int = DEFAULT_HOLD_STEPS,
                 envelope_inputs: Callable[[np.ndarray, Any], np.ndarray] | None = None):
        who = "GuardedModel"
        if not isinstance(primary, Model):
            raise ValidationError(f"{who}: primary is a {type(primary).__name__}, which does not meet the "
                                  f"surrosim.system.Model protocol.")
        if not isinstance(envelope, Envelope):
            raise ValidationError(f"{who}: envelope is a {type(envelope).__name__}, expected a surrosim.gsbm.Envelope.")
        if isinstance(hold_steps, bool) or not isinstance(hold_steps, int | np.integer) or hold_steps < 0:
            raise ValidationError(f"{who}: hold_steps = {hold_steps!r} must be an integer >= 0.")
        self.primary = primary
        self.fallback = fallback
        self.envelope = envelope
        self.handover = handover if handover is not None else CopyState()
        self.hold_steps = int(hold_steps)
        self.dt = float(primary.dt)
        self.input_names = tuple(primary.input_names)
        self.output_names = tuple(primary.output_names)
        self.envelope_inputs = envelope_inputs
        self._emap = None if envelope_inputs is not None else _envelope_map(envelope, self.input_names)
        self._n_sub = 1
        self._fi = np.arange(len(self.output_names))
        if fallback is not None:
            self._check_fallback(who, fallback)
        if not isinstance(self.handover, Handover):
            raise ValidationError(f"{who}: handover is a {type(self.handover).__name__}, expected an object with "
                                  f"to_fallback(primary, fallback, u_last, u) and to_primary(fallback, primary, u_last, u).")
        self._u_last = np.zeros(len(self.input_names))
        self._has_last = False
        # steps, fallback steps, handovers to the fallback, back to the primary, first outside step,
        # steps outside (box or radius), steps beyond the radius
        self._counters = np.zeros(7, dtype=np.int64)
        self._per_input = np.zeros(len(envelope.names), dtype=np.int64)
        self.in_fallback = False
        self._inside_run = 0
        self._zero_counters()

    def _check_fallback(self, who: str, fallback: Any) -> None:
        if not isinstance(fallback, Model):
            raise ValidationError(f"{who}: fallback is a {type(fallback).__name__}, which does not meet the "
                                  f"surrosim.system.Model protocol.")
        if tuple(fallback.input_names) != self.input_names:
            raise ValidationError(f"{who}: the fallback takes {list(fallback.input_names)}, the primary "
                                  f"{list(self.input_names)}; both must take the same inputs in the same order.")
        missing = [c for c in self.output_names if c not in fallback.output_names]
        if missing:
            raise ValidationError(f"{who}: the fallback does not give the primary's outputs {missing}.")
        self._fi = np.array([list(fallback.output_names).index(c) for c in self.output_names], dtype=np.int64)
        ratio = self.dt / float(fallback.dt)
        n = round(ratio)
        if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
            raise ValidationError(f"{who}: the fallback's dt = {fallback.dt!r} s must divide the primary's "
                                  f"dt = {self.dt!r} s a whole number of times.")
        self._n_sub = n

    # ----------------------------------------------------------------- protocol
    @property
    def active(self) -> Any:
        """The model currently run (the fallback while ``in_fallback``)."""
        return self.fallback if self.in_fallback else self.primary

    def _zero_counters(self) -> None:
        self._counters[:] = 0
        self._counters[4] = -1
        self._per_input[:] = 0

    def reset(self, u0: np.ndarray | None = None) -> None:
        """Reset both models (``reset(u0)``) and every counter; the primary runs first."""
        self.primary.reset(u0)
        if self.fallback is not None:
            self.fallback.reset(u0)
        self.in_fallback = False
        self._inside_run = 0
        self._has_last = False
        self._zero_counters()

    def _vector(self, u: Any) -> np.ndarray:
        a = np.asarray(u, dtype=np.float64).reshape(-1)
        if a.shape[0] != len(self.input_names):
            raise ValidationError(f"GuardedModel.step: u has {a.shape[0]} values, expected {len(self.input_names)} "
                                  f"({list(self.input_names)}).")
        return a

    def _check(self, u: np.ndarray) -> bool:
        if self.envelope_inputs is not None:
            e = np.ascontiguousarray(self.envelope_inputs(u, self.active), dtype=np.float64)
        elif self._emap is None:
            e = u
        else:
            e = u[self._emap]
        env = self.envelope
        radius_before = env.n_outside_radius
        inside = env.check(e)
        if not inside:
            c = self._counters
            np.add(self._per_input, env.flags, out=self._per_input)
            c[5] += 1
            if env.n_outside_radius != radius_before:
                c[6] += 1
            if c[4] < 0:
                c[4] = c[0]
        return inside

    def step(self, u: Any) -> np.ndarray:
        """Check ``u``'s envelope vector, switch model if the policy says so, step; outputs ``(1, n_out)``."""
        u = self._vector(u)
        inside = self._check(u)
        c = self._counters
        if self.fallback is not None:
            last = self._u_last if self._has_last else None
            if self.in_fallback:
                if not inside:
                    self._inside_run = 0
                elif self._inside_run >= self.hold_steps:
                    self.handover.to_primary(self.fallback, self.primary, last, u)
                    self.in_fallback = False
                    c[3] += 1
                else:
                    self._inside_run += 1
            elif not inside:
                self.handover.to_fallback(self.primary, self.fallback, last, u)
                self.in_fallback = True
                self._inside_run = 0
                c[2] += 1
        if self.in_fallback:
            y = np.asarray(self.fallback.step(u)).reshape(-1)[self._fi]
            for _ in range(self._n_sub - 1):
                self.fallback.step(u)
            c[1] += 1
        else:
            y = np.asarray(self.primary.step(u)).reshape(-1)
        c[0] += 1
        self._u_last[:] = u
        self._has_last = True
        return y.reshape(1, -1)

    def _fixed_envelope(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(columns, constants)`` when the envelope vector is some of the step's inputs and constants
        (column ``j``: input ``columns[j]``, or ``constants[j]`` where ``columns[j] < 0``), else None.

        ``envelope_inputs`` may say so by a ``fixed(primary)`` method returning that pair (or None when
        its vector depends on the model's state, a road under the wheels say).
        """
        if self.envelope_inputs is None:
            cols = self._emap if self._emap is not None else np.arange(len(self.input_names), dtype=np.int64)
            return cols, np.zeros(cols.shape[0])
        fixed = getattr(self.envelope_inputs, "fixed", None)
        got = fixed(self.primary) if callable(fixed) else None
        if got is None:
            return None
        n = len(self.envelope.names)
        try:
            cols, const = (np.ascontiguousarray(a) for a in got)
            const = const.astype(np.float64)
            ok = (cols.shape == (n,) and const.shape == (n,) and cols.dtype == np.int64
                  and bool((cols < len(self.input_names)).all()))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValidationError(f"GuardedModel: envelope_inputs.fixed(primary) must give None or a pair: {n} int64 input "
                                  f"columns (< {len(self.input_names)}; -1 for a constant) and {n} constants.")
        return cols, const

    @property
    def pace_compiled(self) -> bool:
        """The real-time loop runs compiled: the primary's can and the guard only counts (no fallback,
        the envelope vector some of the step's inputs and constants)."""
        return (self.fallback is None and getattr(self.primary, "pace_compiled", False)
                and self._fixed_envelope() is not None)

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray) -> int:
        """The primary's compiled paced steps, then the same counts :meth:`step` keeps, over the steps run.

        Without a fallback the guard cannot change what the primary runs, so its check runs
        after the paced chunk (compiled, about 0.05 µs a step), out of the steps' timing.
        """
        fixed = self._fixed_envelope() if self.fallback is None and getattr(self.primary, "pace_compiled", False) \
            else None
        if fixed is None:
            raise ValidationError("GuardedModel.paced: needs a primary with a compiled paced step, no fallback and an "
                                  "envelope vector of the step's inputs and constants; step it with step().")
        try:
            k = self.primary.paced(U, Y, Z, RT, k0, k1, keep, P)
        except ValidationError:   # buffers refused before any step: nothing to count
            raise
        except BaseException:     # Ctrl-C as the compiled chunk returns: count what it ran (P[10])
            self._count(U, k0, int(P[10]), *fixed)
            raise
        self._count(U, k0, k, *fixed)   # on an empty chunk too: the runner's warm-up call compiles it
        return k

    def _count(self, U: np.ndarray, k0: int, k: int, cols: np.ndarray, const: np.ndarray) -> None:
        k = min(max(k0, k), U.shape[0])
        env = self.envelope
        _count_rows(U, k0, k, cols, const, np.zeros(cols.shape[0]), env.lo, env.hi, env.flags, env.counts,
                    env.mean, env.scale, env.precision, env.radius, env._z, env._tally, self._counters,
                    self._per_input)
        if k > k0:
            self._u_last[:] = U[k - 1]
            self._has_last = True

    def get_state(self) -> GuardedState:
        """Copies of both models' states, the policy's state and the counters."""
        return GuardedState(self.primary.get_state(), None if self.fallback is None else self.fallback.get_state(),
                            self.in_fallback, self._inside_run, self._u_last.copy() if self._has_last else None,
                            self._counters.copy(), self._per_input.copy())

    def set_state(self, state: GuardedState) -> None:
        """Continue exactly from a state taken by :meth:`get_state` (counters included)."""
        if not isinstance(state, GuardedState):
            raise ValidationError(f"GuardedModel.set_state: state is a {type(state).__name__}, expected a GuardedState.")
        self.primary.set_state(state.primary)
        if self.fallback is not None and state.fallback is not None:
            self.fallback.set_state(state.fallback)
        self.in_fallback = bool(state.in_fallback) and self.fallback is not None
        self._inside_run = int(state.inside_run)
        self._has_last = state.u_last is not None
        if state.u_last is not None:
            self._u_last[:] = state.u_last
        self._counters[:] = state.counters
        self._per_input[:] = state.per_input

    # ------------------------------------------------------------------- report
    @property
    def steps(self) -> int:
        """Steps taken since ``reset``."""
        return int(self._counters[0])

    @property
    def fallback_steps(self) -> int:
        """Steps the fallback took since ``reset``."""
        return int(self._counters[1])

    def guard_report(self) -> dict[str, Any]:
        """JSON-ready counts since ``reset``.

        Returns
        -------
        dict
            ``steps``; ``outside`` (steps with the envelope vector outside, box or radius),
            ``outside_radius``, ``outside_fraction``, ``first_outside_step`` (None if never);
            ``per_input`` (envelope column -> steps outside its box); ``fallback`` (whether
            there is a fallback model), ``fallback_steps``, ``fallback_fraction``,
            ``fallback_s`` (simulated seconds in fallback); ``handovers`` (``to_fallback``,
            ``to_primary``); ``hold_steps``; ``in_fallback`` at the end.
        """
        c = self._counters
        n = int(c[0])
        return {"steps": n, "outside": int(c[5]), "outside_radius": int(c[6]),
                "outside_fraction": int(c[5]) / n if n else 0.0,
                "first_outside_step": int(c[4]) if c[4] >= 0 else None,
                "per_input": {name: int(k) for name, k in zip(self.envelope.names, self._per_input, strict=True)},
                "fallback": self.fallback is not None,
                "fallback_steps": int(c[1]), "fallback_fraction": int(c[1]) / n if n else 0.0,
                "fallback_s": int(c[1]) * self.dt,
                "handovers": {"to_fallback": int(c[2]), "to_primary": int(c[3])},
                "hold_steps": self.hold_steps, "in_fallback": self.in_fallback}
