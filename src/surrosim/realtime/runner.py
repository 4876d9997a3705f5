"""The real-time runner: any step-protocol model paced to wall-clock, fed, published, recorded.

Knows nothing of the model behind the protocol (reference or surrogate); does not print
(live display goes through ``on_status``); Ctrl-C ends a run with its partial report.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from .._checks import as_2d, check_finite, check_positive
from .._jsonio import write_json
from .._paced import COMPILED_CLOCK, mono_ns, new_state
from .._timing import since_launch_s
from ..errors import ValidationError
from ..system import Model
from .guard import GuardedModel
from .pacing import Pacer, check_pacing
from .recording import Recorder, Recording
from .udp import format_address

__all__ = ["InputSource", "ArrayInput", "RunReport", "LiveStatus", "RunResult", "run_realtime",
           "summarize"]

log = logging.getLogger(__name__)

#: Longest stretch (ns) the compiled loop runs before it returns to Python (where Ctrl-C is seen).
_CHUNK_NS = 100_000_000


class InputSource(Protocol):
    """Where the driver inputs come from: a precomputed array or a live UDP source."""

    @property
    def steps(self) -> int | None: ...

    def initial(self) -> np.ndarray: ...

    def poll(self, k: int) -> np.ndarray: ...


class ArrayInput:
    """Inputs precomputed per step (e.g. from a scenario), shape ``(T, n_in)``; step ``k`` gets row ``k``.

    Parameters
    ----------
    inputs : array-like of shape (T, n_in)
        External inputs in the order of the model's ``input_names`` (SI units).
    """

    def __init__(self, inputs: Any, n_inputs: int | None = None):
        U = as_2d("ArrayInput", "inputs", inputs, n_inputs)
        if U.shape[0] < 1:
            raise ValidationError("ArrayInput: inputs have no rows; give at least one step.")
        self.inputs = check_finite("ArrayInput", "inputs", U)

    @property
    def steps(self) -> int:
        """Number of rows (the run's length)."""
        return self.inputs.shape[0]

    def initial(self) -> np.ndarray:
        """Row 0, shape ``(n_in,)``."""
        return self.inputs[0].copy()

    def poll(self, k: int) -> np.ndarray:
        """Row ``k``, shape ``(n_in,)``."""
        return self.inputs[k]


def _pct(a: np.ndarray) -> dict[str, float]:
    if a.size == 0:
        return {"p50": 0.0, "p99": 0.0, "max": 0.0}
    p50, p99 = np.percentile(a, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(a.max())}


def summarize(lateness_s: np.ndarray, compute_s: np.ndarray) -> tuple[dict[str, float], dict[str, float]]:
    """p50/p99/max of lateness and compute time, in µs."""
    return ({k: v * 1e6 for k, v in _pct(np.asarray(lateness_s)).items()},
            {k: v * 1e6 for k, v in _pct(np.asarray(compute_s)).items()})


@dataclass(frozen=True)
class RunReport:
    """What a real-time run did.

    Attributes
    ----------
    steps : int
        Steps simulated.
    dt : float
        Model step (s); the pacing step is the same.
    misses : int
        Steps that ended after their deadline (the next release time).
    skipped : int
        Release times skipped by the late policy (never simulated).
    late_policy : str
        ``"catch_up"`` or ``"skip"`` (see :class:`Pacer`).
    lateness_us, compute_us : dict
        ``p50``, ``p99``, ``max`` of step start lateness and of the step's work (input poll,
        model step, publish), in µs.
    real_time_factor : float
        Simulated time over wall time (1.0: kept up; < 1: behind, e.g. after skips).
    wall_s, sim_s : float
        Wall time from the first release time to the end of the last step or the release time
        after it, whichever is later; and simulated time (s).
    interrupted : bool
        True if Ctrl-C ended the run.
    input_packets : dict or None
        Counts of the UDP input source (received, accepted, wrong_peer, short, malformed,
        bad_mac, out_of_range, stale, too_far_ahead, resyncs, dropped), None for array input.
    input_peer : str or None
        The sender the UDP input source accepted, ``"HOST:PORT"`` (configured, or locked to
        the first valid sender; port 0: any port), None for array input or before any packet.
    published, send_errors : int
        State packets sent, and sends that failed.
    initial_inputs : dict of str to float
        What ``model.reset(u0)`` was given (an offline replay must start the same way).
    guard : dict or None
        :meth:`GuardedModel.guard_report` of the paced steps when the model is a
        :class:`~surrosim.realtime.guard.GuardedModel` (steps outside the envelope per input,
        steps in fallback, handovers), None otherwise.
    non_finite : dict or None
        Recorded steps whose outputs hold NaN or infinity (``steps``; ``first_step``,
        ``first_output`` and ``time`` of the first), checked once the run is over (never in the
        paced loop); None when nothing was recorded.  A run with any is a failed run.
    loop : str
        ``"compiled"``: the whole loop ran in one compiled call per status interval (the
        model's :meth:`paced`, array input, no publisher); ``"python"``: paced step by step in
        Python (:class:`Pacer`). ``compute_us`` is the model step alone in the first, the
        input poll, model step and publish in the second.
    free_run : bool
        True when the steps ran back to back without waiting for their release times.
    compute_misses : int
        Misses whose step alone took longer than ``dt`` (the model's own fault); the other
        ``misses - compute_misses`` started late, after the machine stalled the loop.
    first_step_after_launch_s : float or None
        Seconds from the launch of this process to the first paced step (interpreter,
        imports, loading and compiling or loading the step included; to 10 ms); None off Linux
        or when no step ran.
    """

    steps: int
    dt: float
    misses: int
    skipped: int
    late_policy: str
    lateness_us: dict[str, float]
    compute_us: dict[str, float]
    real_time_factor: float
    wall_s: float
    sim_s: float
    interrupted: bool = False
    input_packets: dict[str, int] | None = None
    input_peer: str | None = None
    published: int = 0
    send_errors: int = 0
    initial_inputs: dict[str, float] = field(default_factory=dict)
    guard: dict[str, Any] | None = None
    non_finite: dict[str, Any] | None = None
    loop: str = "python"
    free_run: bool = False
    compute_misses: int = 0
    first_step_after_launch_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of every field."""
        return {"steps": self.steps, "dt": self.dt, "misses": self.misses, "skipped": self.skipped,
                "late_policy": self.late_policy, "lateness_us": dict(self.lateness_us),
                "compute_us": dict(self.compute_us), "real_time_factor": self.real_time_factor,
                "wall_s": self.wall_s, "sim_s": self.sim_s, "interrupted": self.interrupted,
                "input_packets": dict(self.input_packets) if self.input_packets is not None else None,
                "input_peer": self.input_peer,
                "published": self.published, "send_errors": self.send_errors,
                "initial_inputs": dict(self.initial_inputs),
                "guard": dict(self.guard) if self.guard is not None else None,
                "non_finite": dict(self.non_finite) if self.non_finite is not None else None,
                "loop": self.loop, "free_run": self.free_run, "compute_misses": self.compute_misses,
                "first_step_after_launch_s": self.first_step_after_launch_s}


@dataclass(frozen=True)
class LiveStatus:
    """A snapshot given to ``on_status`` while the run goes (times in µs over the last window)."""

    steps: int
    sim_s: float
    wall_s: float
    misses: int
    skipped: int
    lateness_us: dict[str, float]
    compute_us: dict[str, float]
    real_time_factor: float
    input_packets: dict[str, int] | None = None
    input_peer: str | None = None


@dataclass(frozen=True)
class RunResult:
    """The report and the recording of a run (without inputs and outputs if ``record=False``)."""

    report: RunReport
    recording: Recording

    def write(self, directory: str | os.PathLike, *, fmt: Literal["csv", "npz"] = "csv") -> tuple[Path, Path]:
        """Write ``report.json`` and ``recording.csv`` (or ``.npz``) atomically into ``directory``."""
        if fmt not in ("csv", "npz"):
            raise ValidationError(f"RunResult.write: fmt = {fmt!r}; expected 'csv' or 'npz'.")
        d = Path(directory)
        rep = write_json(d / "report.json", self.report.to_dict())
        return rep, self.recording.write(d / f"recording.{fmt}")


def run_realtime(model: Model, source: InputSource, *, publisher: Any = None,
                 duration: float | None = None, late: Literal["catch_up", "skip"] = "catch_up",
                 max_catch_up: int = 50, spin: float = 5e-4, record: bool = True, reset: bool = True,
                 warmup: int = 1, on_status: Callable[[LiveStatus], None] | None = None, status_every: float = 0.25,
                 pace: bool = True, compiled: bool | None = None) -> RunResult:
    """Run ``model`` in real time: one ``model.step`` per ``model.dt`` of wall time.

    Each step: wait for its release time (:class:`Pacer`), poll the input source, step the
    model, publish the outputs, record. The loop ends when the source runs out (array input),
    when ``duration`` seconds of simulated time have been run, or on Ctrl-C, which ends the
    run cleanly with the partial report and recording.

    Parameters
    ----------
    model : Model
        Anything meeting ``surrosim.system.Model``.
    source : InputSource
        :class:`ArrayInput` or :class:`~surrosim.realtime.udp.UdpInputSource`, with the
        model's ``input_names`` order.
    publisher : UdpStatePublisher or None, default=None
        Receives ``publish(k, t, y)`` after each step.
    duration : float or None, default=None
        Simulated seconds to run (s); None runs until the array input ends or Ctrl-C.
    late, max_catch_up, spin
        Pacing (see :class:`Pacer`).
    record : bool, default=True
        Keep the applied inputs, outputs, lateness and compute time of every step.
    reset : bool, default=True
        Call ``model.reset(u0)`` with the source's initial inputs before the run.
    warmup : int, default=1
        Untimed steps at ``u0`` before the run, undone afterwards (by ``reset(u0)``, or by
        ``get_state``/``set_state`` when ``reset=False``), so that lazy compilation (Numba)
        and first-call costs do not land in the paced loop.
    on_status : callable or None, default=None
        Called with a :class:`LiveStatus` every ``status_every`` seconds of wall time, between
        steps; it must return quickly (its time falls into the next step's slack).
    status_every : float, default=0.25
        Seconds between ``on_status`` calls.
    pace : bool, default=True
        False runs the steps back to back, as fast as they go (a replay, or the loop's own
        cost measured: wall time over steps against the compute time).
    compiled : bool or None, default=None
        The compiled loop (:mod:`surrosim._paced`): None uses it when it applies (a model
        with a compiled ``paced`` step such as a GSBM, :class:`ArrayInput`, no publisher, and
        a system with the compiled clock), False always paces in Python, True refuses to run
        otherwise.  Both loops pace, count misses and apply the late policy alike.

    Returns
    -------
    RunResult
    """
    if not isinstance(model, Model):
        raise ValidationError(f"run_realtime: {type(model).__name__} does not meet the surrosim.system.Model protocol (dt, input_names, output_names, reset, step, get_state, set_state).")
    dt = check_positive("run_realtime", "model.dt", model.dt)
    n_in, n_out = len(model.input_names), len(model.output_names)
    u0 = np.asarray(source.initial(), dtype=np.float64).reshape(-1)
    if u0.shape != (n_in,):
        raise ValidationError(f"run_realtime: the input source gives {u0.size} inputs, the model takes {n_in} {list(model.input_names)}.")
    steps = source.steps
    if duration is not None:
        n_dur = round(check_positive("run_realtime", "duration", duration) / dt)
        steps = n_dur if steps is None else min(steps, n_dur)
    status_ns = round(check_positive("run_realtime", "status_every", status_every) * 1e9)
    rec = Recorder(model.input_names, model.output_names, dt, u0, steps, keep=record)
    check_pacing("run_realtime", spin, late, max_catch_up)
    if not isinstance(warmup, int) or warmup < 0:
        raise ValidationError(f"run_realtime: warmup = {warmup!r} must be an integer >= 0.")
    saved = None if reset or not warmup else model.get_state()
    if reset:
        model.reset(u0)
    if warmup:
        for _ in range(warmup):
            model.step(u0)
        if reset:
            model.reset(u0)
        else:
            model.set_state(saved)
    counts = getattr(source, "counts", None)
    loop = _compiled_loop(model, source, publisher, steps, compiled)
    if loop is not None:
        k, interrupted, t0, t_end, done = _run_compiled(loop, source.inputs, rec, steps, dt, late, max_catch_up,
                                                       spin, record, pace, on_status, status_ns, counts, source)
        misses, skipped, index = done
    else:
        k, interrupted, t0, t_end, pacer = _run_python(model, source, publisher, rec, steps, dt, n_out, late,
                                                       max_catch_up, spin, pace, on_status, status_ns, counts)
        misses, skipped, index = pacer.misses, pacer.skipped, pacer.index
    launched = since_launch_s()
    first_after_launch = None if launched is None or k == 0 else launched - (time.perf_counter_ns() - t0) * 1e-9
    recording = rec.finish()
    # the run holds the wall clock until the release time of the step after its last one
    dt_ns = round(dt * 1e9)
    wall_ns = max(t_end - t0, 0 if not pace else index * dt_ns, 1)
    wall = wall_ns * 1e-9
    lat, comp = summarize(recording.lateness, recording.compute)
    report = RunReport(steps=k, dt=dt, misses=misses, skipped=skipped, late_policy=late,
                       lateness_us=lat, compute_us=comp, real_time_factor=k * dt_ns / wall_ns, wall_s=wall,
                       sim_s=k * dt, interrupted=interrupted,
                       input_packets=counts.to_dict() if counts is not None else None,
                       input_peer=_peer(source),
                       published=getattr(publisher, "sent", 0), send_errors=getattr(publisher, "send_errors", 0),
                       initial_inputs={n: float(v) for n, v in zip(model.input_names, u0, strict=True)},
                       guard=model.guard_report() if isinstance(model, GuardedModel) else None,
                       non_finite=_non_finite(recording) if record else None,
                       loop="compiled" if loop is not None else "python", free_run=not pace,
                       compute_misses=0 if not pace else int(np.count_nonzero(recording.compute > dt)),
                       first_step_after_launch_s=first_after_launch)
    return RunResult(report, recording)


def _compiled_loop(model: Any, source: Any, publisher: Any, steps: int | None, compiled: bool | None) -> Any:
    """The model's compiled ``paced`` step where the compiled loop applies, else None (or why not, if required)."""
    if compiled is False:
        return None
    why = ("the system has no compiled clock (Linux only)" if not COMPILED_CLOCK else
           f"{type(model).__name__} has no compiled paced step" if not getattr(model, "pace_compiled", False) else
           "the inputs come live (only array input is run compiled)" if not isinstance(source, ArrayInput) or steps is None else
           "a publisher is given (state packets are sent from Python)" if publisher is not None else None)
    if why is None:
        return model.paced
    if compiled:
        raise ValidationError(f"run_realtime: compiled=True, but {why}; pass compiled=None to pace in Python then.")
    return None


def _run_compiled(loop: Any, inputs: np.ndarray, rec: Recorder, steps: int, dt: float, late: str, max_catch_up: int,
                  spin: float, record: bool, pace: bool, on_status: Any, status_ns: int, counts: Any,
                  source: Any) -> tuple[int, bool, int, int, tuple[int, int, int]]:
    """The loop in compiled chunks that return to Python for the status, and at least every 0.1 s (Ctrl-C)."""
    U = np.ascontiguousarray(inputs[:steps], dtype=np.float64)
    RT, Y = rec.direct(steps)
    Z = np.zeros(Y.shape[1])
    P = new_state(dt, spin=spin, late_skip=late == "skip", max_catch_up=max_catch_up, free=not pace)
    loop(U, Y, Z, RT, 0, 0, record, P)   # compiles or loads the loop before the clock starts
    view = _Counters(P)
    k, interrupted = 0, False
    t_end = start = int(mono_ns())
    next_status = start + status_ns      # t0 itself is read by the loop at its first step (P[0])
    try:
        while k < steps:
            now = int(mono_ns())
            P[8] = now + _CHUNK_NS if on_status is None else min(next_status, now + _CHUNK_NS)
            k = loop(U, Y, Z, RT, k, steps, record, P)
            rec.filled(k, U)
            t_end = int(mono_ns())
            if on_status is not None and t_end >= next_status:
                next_status = t_end + status_ns
                on_status(_status(rec, k, dt, int(P[0]), t_end, view, counts, source))
    except KeyboardInterrupt:
        interrupted = True
        t_end = int(mono_ns())
        k = int(P[10])   # the steps run, even if Ctrl-C came between the loop's return and `k = ...`
        rec.filled(k, U)
        log.info("run_realtime: interrupted after %d steps", k)
    t0 = int(P[0]) or t_end
    return k, interrupted, t0, t_end, (int(P[2]), int(P[3]), int(P[1]))


def _run_python(model: Any, source: Any, publisher: Any, rec: Recorder, steps: int | None, dt: float, n_out: int,
                late: Any, max_catch_up: int, spin: float, pace: bool, on_status: Any, status_ns: int,
                counts: Any) -> tuple[int, bool, int, int, Pacer]:
    """The loop step by step in Python (any model, any source)."""
    pacer = Pacer(dt, spin=spin, late=late, max_catch_up=max_catch_up, free=not pace)
    wait = pacer.wait
    step, poll, add, clock = model.step, source.poll, rec.add, time.perf_counter_ns
    k, interrupted = 0, False
    t_end = t0 = pacer.start()
    next_status = t0 + status_ns
    try:
        while steps is None or k < steps:
            lateness = wait()
            started = pacer.started_ns - t0
            u = poll(k)
            y = np.asarray(step(u)).reshape(-1)
            if y.shape[0] != n_out:
                raise ValidationError(f"run_realtime: model.step returned {y.shape[0]} outputs, output_names has {n_out}.")
            if publisher is not None:
                publisher.publish(k, k * dt, y)
            compute, _ = pacer.finish()
            add(u, y, started, lateness, compute)
            k += 1
            t_end = clock()
            if on_status is not None and t_end >= next_status:
                next_status = t_end + status_ns
                on_status(_status(rec, k, dt, t0, t_end, pacer, counts, source))
    except KeyboardInterrupt:
        interrupted = True
        t_end = clock()
        log.info("run_realtime: interrupted after %d steps", k)
    return k, interrupted, t0, t_end, pacer


class _Counters:
    """The compiled pacer state ``P`` read as a :class:`Pacer`'s counters (for the live status)."""

    def __init__(self, P: np.ndarray):
        self._P = P

    @property
    def misses(self) -> int:
        return int(self._P[2])

    @property
    def skipped(self) -> int:
        return int(self._P[3])


def _non_finite(recording: Recording) -> dict[str, Any]:
    bad = ~np.isfinite(recording.outputs)
    rows = np.flatnonzero(bad.any(axis=1))
    if not rows.size:
        return {"steps": 0}
    k = int(rows[0])
    return {"steps": int(rows.size), "first_step": k, "time": float(recording.time[k]),
            "first_output": recording.output_names[int(np.argmax(bad[k]))]}


def _peer(source: Any) -> str | None:
    peer = getattr(source, "peer", None)
    return None if peer is None else format_address(peer)


def _status(rec: Recorder, k: int, dt: float, t0: int, now: int, pacer: Any, counts: Any, source: Any) -> LiveStatus:
    lat, comp = rec.window()
    lat_us, comp_us = summarize(lat, comp)
    wall = max(now - t0, 1) * 1e-9
    return LiveStatus(steps=k, sim_s=k * dt, wall_s=wall, misses=pacer.misses, skipped=pacer.skipped,
                      lateness_us=lat_us, compute_us=comp_us, real_time_factor=k * dt / wall,
                      input_packets=counts.to_dict() if counts is not None else None,
                      input_peer=_peer(source))
