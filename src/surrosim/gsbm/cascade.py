"""The global surrogate-based model (GSBM): fitted step maps chained in cascade, wired by name.

A :class:`GSBM` is a drop-in replacement for the reference model (the step protocol of
:mod:`surrosim.system._model`): same ``dt``, external inputs and output columns.  Each
:class:`Stage` is one submodel's StepMap, fed external inputs and earlier stages' outputs of
the same step, and torn couplings from the previous step (paper Figures 7 and 8).  Assumes
every StepMap is fitted on data at the GSBM's ``dt``; a map with ``stride`` s > 1 runs at the
steps divisible by s (its own, coarser step, as it was trained) and its outputs continue
linearly between them, so the cascade keeps the data step, a torn coupling is one data step
old as in the training rows, and most steps cost only the extrapolation.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._checks import check_name, check_positive, did_you_mean
from .._cpus import default_workers
from .._paced import P_SIZE
from ..errors import NotFittedError, ValidationError, WiringError
from ..surrogates.step_map import StepMap
from ._batch import run_batch
from ._compiled import CompiledCascade
from .envelope import Envelope

__all__ = ["Stage", "GSBMState", "GSBM", "check_paced"]

log = logging.getLogger(__name__)
#: Range of a GSBM's step (s): its runs take ``duration / dt`` steps and its time axis ``k * dt``.
MIN_DT, MAX_DT = 1e-6, 1.0


@dataclass(frozen=True)
class Stage:
    """One surrogate of the cascade.

    Parameters
    ----------
    name : str
        Stage name (e.g. the decomposition's ``submodel_1``), used in messages and files.
    step_map : StepMap
        Fitted on data at the GSBM's ``dt`` (any ``stride``); its exogenous input columns are
        ``inputs`` in this order and its targets are ``outputs`` in this order.
    inputs : tuple of str
        Signal columns the step map reads: external inputs of the GSBM, outputs of earlier
        stages (same step), or names listed in ``torn``.
    outputs : tuple of str
        Columns this stage produces (the step map's targets).
    torn : tuple of str, default=()
        Inputs read from the previous step (any stage's output, this one's or a later one's
        included): the decomposition's torn couplings.
    phase : int, default=0
        A map of ``stride`` s > 1 runs at the steps ``k`` with ``k - phase`` divisible by s
        (0 <= phase < s).  Submodels at different phases share out the steps that evaluate a
        map, which bounds the slowest step (its p99); between its steps a map's outputs are
        extrapolated, so a later stage at another phase reads that extrapolation.
    """

    name: str
    step_map: StepMap
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    torn: tuple[str, ...] = field(default=())
    phase: int = 0

    def __post_init__(self) -> None:
        for f in ("inputs", "outputs", "torn"):
            object.__setattr__(self, f, tuple(getattr(self, f)))


@dataclass(frozen=True)
class GSBMState:
    """Everything a GSBM needs to continue a run: step count, signals, lag histories.

    ``last`` holds each stage's outputs of its last two map steps (what a strided map
    extrapolates from between its steps); empty means "the current outputs" (a restart).
    """

    k: int
    v: np.ndarray
    vp: np.ndarray
    hist_u: tuple[np.ndarray, ...]
    hist_y: tuple[np.ndarray, ...]
    last: tuple[np.ndarray, ...] = ()


def _check_stage(who: str, st: Stage, problems: list[str]) -> bool:
    sm = st.step_map
    if not isinstance(sm, StepMap):
        problems.append(f"stage {st.name!r}: step_map is a {type(sm).__name__}, expected a fitted StepMap.")
        return False
    if not hasattr(sm, "estimator_"):
        raise NotFittedError(f"{who}: the StepMap of stage {st.name!r} is not fitted; call fit first.")
    if not hasattr(sm.estimator_, "fast_spec"):
        problems.append(f"stage {st.name!r}: inner {type(sm.estimator_).__name__} has no fast_spec; use a surrosim family.")
    if sm.n_inputs_ != len(st.inputs):
        problems.append(f"stage {st.name!r}: {len(st.inputs)} input names {list(st.inputs)} for a StepMap with {sm.n_inputs_} inputs.")
    if sm.n_outputs_ != len(st.outputs):
        problems.append(f"stage {st.name!r}: {len(st.outputs)} output names {list(st.outputs)} for a StepMap with {sm.n_outputs_} outputs.")
    stride = int(sm.stride)
    if isinstance(st.phase, bool) or not isinstance(st.phase, int | np.integer) or not 0 <= st.phase < stride:
        problems.append(f"stage {st.name!r}: phase = {st.phase!r}, expected an integer in [0, {stride - 1}] "
                        f"(the map's stride is {stride}).")
    return True


def check_paced(who: str, n_in: int, n_out: int, U: Any, Y: Any, Z: Any, RT: Any, k0: Any, k1: Any, keep: Any,
                P: Any, n_sub: Any = 1) -> None:
    """Refuse buffers of a compiled paced run (:meth:`GSBM.paced`) that compiled code would read out of bounds."""
    arrays = {"U": (U, 2, n_in), "Y": (Y, 2, n_out), "Z": (Z, 1, None), "RT": (RT, 2, 3), "P": (P, 1, None)}
    for name, (a, ndim, width) in arrays.items():
        want = np.int64 if name == "P" else np.float64
        if (type(a) is not np.ndarray or a.dtype != want or a.ndim != ndim or not a.flags.c_contiguous
                or (width is not None and a.shape[1] != width)):
            raise ValidationError(f"{who}: {name} must be a C-contiguous {ndim}-D {np.dtype(want).name} array"
                                  + (f" of {width} columns" if width is not None else "")
                                  + f", got {getattr(a, 'dtype', type(a).__name__)} of shape {np.shape(a)}.")
    ints = all(isinstance(v, int) and not isinstance(v, bool) for v in (k0, k1, n_sub))
    if not (ints and n_sub >= 1 and 0 <= k0 <= k1 <= min(U.shape[0], RT.shape[0]) and (not keep or k1 <= Y.shape[0])
            and Y.shape[0] >= 1 and Z.shape[0] == n_out and P.shape[0] == P_SIZE):
        raise ValidationError(f"{who}: steps {k0!r}..{k1!r} (n_sub = {n_sub!r}) do not fit U {U.shape}, Y {Y.shape} "
                              f"(keep = {keep}), Z {Z.shape}, RT {RT.shape}, P {P.shape}: expected "
                              f"0 <= k0 <= k1 <= rows of U and RT (and of Y if keep), Z of {n_out}, P of {P_SIZE}.")


class GSBM:
    """Surrogate step maps chained in cascade order, as one model with the step protocol.

    Parameters
    ----------
    stages : sequence of Stage
        In cascade order.
    dt : float
        Step (s); the StepMaps' data step, in ``[MIN_DT, MAX_DT]`` = [1e-6, 1] s.
    input_names : sequence of str
        External input columns, in the order ``step`` and ``simulate`` take them.
    output_names : sequence of str
        Columns ``step`` returns: outputs of any stage.
    envelope : Envelope or None, default=None
        Training domain of the external inputs (see :mod:`surrosim.gsbm.envelope`); not
        applied by ``step`` (the real-time runner calls ``envelope.check``).

    Raises
    ------
    WiringError
        Listing every problem: an input no earlier stage produces and not external (naming
        the stage and the column), a later stage's output read without being torn, a column
        produced twice, a count that does not match the StepMap, an unknown output column.

    Notes
    -----
    ``step(u_k)`` returns ``y_k``.  At the first step after ``reset`` every stage returns its
    ``initial`` outputs (the state at t0, as StepMap.simulate copies its initial rows) and
    the inputs before t0 are taken equal to that step's; from then on every stage predicts
    from its own past outputs and the external inputs only (free run).
    """

    def __init__(self, stages: Sequence[Stage], *, dt: float, input_names: Sequence[str],
                 output_names: Sequence[str], envelope: Envelope | None = None):
        who = "GSBM"
        self.stages = tuple(stages)
        self.dt = check_positive(who, "dt", dt)
        if not MIN_DT <= self.dt <= MAX_DT:
            raise ValidationError(f"{who}: dt = {dt!r} s is outside [{MIN_DT:g}, {MAX_DT:g}] s (the step of a "
                                  f"real-time surrogate: 1 us to 1 s).")
        self.input_names = tuple(check_name(who, "input name", c) for c in input_names)
        self.output_names = tuple(output_names)
        self.envelope = envelope
        if not self.stages:
            raise ValidationError(f"{who}: no stages given (expected at least one Stage).")
        if envelope is not None and tuple(envelope.names) != self.input_names:
            raise ValidationError(f"{who}: envelope covers {list(envelope.names)}, expected the input names {list(self.input_names)}.")
        problems: list[str] = []
        if len(set(self.input_names)) != len(self.input_names):
            problems.append(f"input_names {list(self.input_names)} repeat a column.")
        producer: dict[str, int] = {}
        for k, st in enumerate(self.stages):
            if not isinstance(st, Stage):
                raise ValidationError(f"{who}: stages[{k}] is a {type(st).__name__}, expected a Stage.")
            _check_stage(who, st, problems)
            for c in st.outputs:
                if c in self.input_names:
                    problems.append(f"stage {st.name!r}: output {c!r} is also an external input.")
                elif c in producer:
                    problems.append(f"stage {st.name!r}: output {c!r} is already produced by stage {self.stages[producer[c]].name!r}.")
                else:
                    producer[c] = k
        if len({st.name for st in self.stages}) != len(self.stages):
            problems.append(f"stage names {[st.name for st in self.stages]} repeat a name.")
        known = list(self.input_names) + list(producer)
        for k, st in enumerate(self.stages):
            for c in st.torn:
                if c not in st.inputs:
                    problems.append(f"stage {st.name!r}: torn column {c!r} is not one of its inputs {list(st.inputs)}.")
                elif c not in producer:
                    problems.append(f"stage {st.name!r}: torn input {c!r} is produced by no stage{did_you_mean(c, producer)}.")
            for c in st.inputs:
                if c in st.torn or c in self.input_names or (c in producer and producer[c] < k):
                    continue
                if c in producer:
                    problems.append(f"stage {st.name!r}: input {c!r} is produced by stage {self.stages[producer[c]].name!r}, "
                                    f"which is not earlier in the cascade; list it in torn= to read its previous-step value.")
                else:
                    problems.append(f"stage {st.name!r}: input {c!r} is produced by no earlier stage and is not an "
                                    f"external input{did_you_mean(c, known)}.")
        for c in self.output_names:
            if c not in producer:
                problems.append(f"output column {c!r} is produced by no stage{did_you_mean(c, producer)}.")
        if problems:
            raise WiringError(who, problems)
        self.signal_names = self.input_names + tuple(producer)
        self._index = {c: i for i, c in enumerate(self.signal_names)}
        self._oi = np.array([self._index[c] for c in self.output_names], dtype=np.int64)
        self._plan = []
        specs = []
        for st in self.stages:
            sm = st.step_map
            fn, arrays = sm.estimator_.fast_spec()
            plan = {"estimator": sm.estimator_, "gi": np.array([self._index[c] for c in st.inputs], dtype=np.int64),
                    "gt": np.array([c in st.torn for c in st.inputs], dtype=np.int8),
                    "si": np.array([self._index[c] for c in st.outputs], dtype=np.int64),
                    "il": tuple(sm.input_lags_), "ol": tuple(sm.output_lags_), "increment": sm.target == "increment",
                    "stride": int(sm.stride), "round": np.asarray(sm.round_, dtype=np.int8), "phase": int(st.phase)}
            plan["lo"], plan["hi"] = sm.output_bounds()
            self._plan.append(plan)
            specs.append((fn, arrays, plan["gi"], plan["gt"], plan["si"], plan["il"], plan["ol"], plan["increment"],
                          plan["stride"], plan["round"], plan["phase"], plan["lo"], plan["hi"]))
        self._c = CompiledCascade(specs, len(self.input_names), len(self.signal_names), self._oi)
        self._in_shape = (len(self.input_names),)
        self.reset()

    # ------------------------------------------------------------------ protocol
    @property
    def compiled_step(self) -> Any:
        """The compiled step: ``cached`` (loaded from the disk-cached generated module by a later
        process) and ``cache_use()`` (its entry points loaded or compiled in this process)."""
        return self._c

    @property
    def state_names(self) -> tuple[str, ...]:
        """Columns ``initial`` may set: every stage output, in cascade order."""
        return self.signal_names[len(self.input_names):]

    def _initial_signals(self, initial: Mapping[str, float] | None) -> np.ndarray:
        V = np.zeros(len(self.signal_names))
        if initial is None:
            return V
        if not isinstance(initial, Mapping):
            raise ValidationError(f"GSBM.reset: initial is a {type(initial).__name__}, expected a mapping of column to value.")
        bad = [c for c in initial if c not in self.state_names]
        if bad:
            raise ValidationError(f"GSBM.reset: initial sets {bad}, which no stage produces"
                                  f"{did_you_mean(str(bad[0]), self.state_names)}.")
        for c, v in initial.items():
            fv = float(v)
            if not np.isfinite(fv):
                raise ValidationError(f"GSBM.reset: initial[{c!r}] = {v!r} must be finite.")
            V[self._index[c]] = fv
        return V

    def _vector(self, who: str, u: Any) -> np.ndarray:
        a = np.asarray(u, dtype=np.float64)
        if a.size != len(self.input_names) or (a.ndim == 2 and a.shape[0] != 1) or a.ndim > 2:
            raise ValidationError(f"{who}: u has shape {a.shape}, expected ({len(self.input_names)},) or "
                                  f"(1, {len(self.input_names)}) with columns {list(self.input_names)}.")
        return a.reshape(-1)

    def reset(self, u0: Any = None, initial: Mapping[str, float] | None = None) -> None:
        """Start a run: stage outputs at t0 from ``initial`` (column -> value, default 0).

        Parameters
        ----------
        u0 : array-like of shape (n_in,) or None, default=None
            External inputs at t0; checked and stored (the outputs at t0 are ``initial``).
        initial : mapping of str to float or None, default=None
            Stage outputs at t0 (e.g. the reference state), every lag of the output
            histories; unnamed columns start at 0.
        """
        V = self._initial_signals(initial)
        if u0 is not None:
            V[:len(self.input_names)] = self._vector("GSBM.reset", u0)
        c = self._c
        c.V[:] = V
        c.VP[:] = V
        c.K[0] = 0
        for plan, HU, HY, YX in zip(self._plan, c.HU, c.HY, c.YX, strict=True):
            HU[:] = 0.0
            HY[:] = V[plan["si"]]
            YX[:] = V[plan["si"]]

    def step(self, u: Any) -> np.ndarray:
        """Outputs ``(1, n_out)`` at the current step for external inputs ``u`` (n_in,); advance by dt."""
        if type(u) is not np.ndarray or u.dtype != np.float64 or u.shape != self._in_shape:
            u = np.ascontiguousarray(self._vector("GSBM.step", u))
        return self._c.call(u)   # one compiled call: inputs in, cascade, outputs out

    def get_state(self) -> GSBMState:
        """A copy of the step count, signals and every stage's lag histories."""
        c = self._c
        return GSBMState(int(c.K[0]), c.V.copy(), c.VP.copy(), tuple(h.copy() for h in c.HU),
                         tuple(h.copy() for h in c.HY), tuple(h.copy() for h in c.YX))

    def set_state(self, state: GSBMState) -> None:
        """Continue exactly from a state taken by ``get_state`` of a GSBM with the same wiring."""
        c = self._c
        shapes = [h.shape for h in c.HU] + [h.shape for h in c.HY]
        given = [np.shape(h) for h in (*state.hist_u, *state.hist_y)]
        if np.shape(state.v) != c.V.shape or given != shapes:
            raise ValidationError(f"GSBM.set_state: state shapes {np.shape(state.v)}/{given} do not match "
                                  f"{c.V.shape}/{shapes} of this GSBM.")
        c.K[0] = int(state.k)
        c.V[:] = state.v
        c.VP[:] = state.vp
        for dst, src in zip((*c.HU, *c.HY), (*state.hist_u, *state.hist_y), strict=True):
            dst[:] = src
        if state.last:
            if [np.shape(h) for h in state.last] != [h.shape for h in c.YX]:
                raise ValidationError("GSBM.set_state: state.last does not match the stages of this GSBM.")
            for dst, src in zip(c.YX, state.last, strict=True):
                dst[:] = src
        else:   # a restart: the outputs in the signal vector are the last map step's
            for plan, YX in zip(self._plan, c.YX, strict=True):
                YX[:] = c.V[plan["si"]]

    #: ``paced`` runs the whole real-time loop compiled (:func:`surrosim.realtime.run_realtime`).
    pace_compiled = True

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray, *, n_sub: int = 1) -> int:
        """Steps ``k0``.. of the inputs ``U`` (T, n_in) float64, paced to the wall clock in one compiled call.

        The real-time runner's loop (see :mod:`surrosim._paced`): step ``k`` holds ``U[k]``
        over ``n_sub`` GSBM steps and writes the first one's outputs into ``Y[k]`` (``Y[0]``
        unless ``keep``), its start, lateness and compute time (s) into ``RT[k]``; ``P`` is the
        pacer state (:func:`surrosim._paced.new_state`). The buffers' shapes and types are
        checked once per call (not the values: the runner gives finite rows). Returns the next
        step to run (``k1``, or earlier when the status is due).
        """
        check_paced("GSBM.paced", len(self.input_names), len(self.output_names), U, Y, Z, RT, k0, k1, keep, P, n_sub)
        return self._c.paced(U, Y, Z, RT, k0, k1, n_sub, bool(keep), P)

    # --------------------------------------------------------------------- runs
    def simulate(self, inputs: Any, initial: Mapping[str, float] | None = None, *, method: str = "compiled",
                 workers: int | None = None) -> np.ndarray:
        """Free run from a fresh start, equal to ``reset(initial=initial)`` and ``T`` calls of ``step``.

        Parameters
        ----------
        inputs : array-like of shape (T, n_in) or (S, T, n_in)
            External inputs per step; a 3-D array runs ``S`` scenarios in lockstep.
        initial : mapping of str to float or None, default=None
            As in :meth:`reset` (the same for every scenario).
        method : {"compiled", "numpy"}, default="compiled"
            ``"compiled"``: each trajectory through the compiled step (one call per trajectory,
            bit-identical to ``step``); ``"numpy"``: the scenarios in lockstep through the
            NumPy batch path (one matrix prediction per stage and step for all of them; the
            independent implementation the compiled one is tested against).
        workers : int or None, default=None
            Threads for the compiled path over several scenarios (None: the CPUs this process
            may use, at most one per scenario). The compiled runs release the GIL, so the
            scenarios spread over that many cores when the step is the generated, cached one
            (``compiled_step.cached``); the closure chain runs them in turn. The results do
            not depend on it: each scenario equals its own run from a fresh start, bit for bit.
            The NumPy path runs in this thread whatever it is.

        Returns
        -------
        y : ndarray of shape (T, n_out) or (S, T, n_out)

        Notes
        -----
        The model's own step state is left untouched.  Measured (default vehicle build, 2-core
        machine): the compiled path runs 32 vehicles several times faster than the NumPy one,
        whose per-step Python overhead only pays off for thousands of scenarios.
        """
        E = np.asarray(inputs, dtype=np.float64)
        n_in = len(self.input_names)
        if E.ndim not in (2, 3) or E.shape[-1] != n_in:
            raise ValidationError(f"GSBM.simulate: inputs have shape {E.shape}, expected (T, {n_in}) or "
                                  f"(S, T, {n_in}) with columns {list(self.input_names)}.")
        if not np.all(np.isfinite(E)):
            raise ValidationError("GSBM.simulate: inputs hold non-finite values.")
        if method not in ("compiled", "numpy"):
            raise ValidationError(f"GSBM.simulate: method = {method!r}, expected 'compiled' or 'numpy'.")
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                    or workers < 1):
            raise ValidationError(f"GSBM.simulate: workers = {workers!r}, expected a whole number >= 1 or None.")
        V0 = self._initial_signals(initial)
        if E.ndim == 3 and method == "numpy":
            return run_batch(self._plan, V0, self._oi, np.ascontiguousarray(E))
        runs = np.ascontiguousarray(E if E.ndim == 3 else E[None])
        saved = self.get_state()
        Y = np.empty((*runs.shape[:2], len(self.output_names)))
        try:
            self.reset(initial=initial)
            self._c.run_many(runs, Y, default_workers() if workers is None else int(workers))
        finally:
            self.set_state(saved)
        return Y if E.ndim == 3 else Y[0]
