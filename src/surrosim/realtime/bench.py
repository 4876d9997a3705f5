"""Pacing benchmark: a model run at its step rate for some seconds, misses and timing reported.

Not a test: numbers depend on the machine and its load (``surrosim bench`` calls it).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from .._checks import check_positive
from ..errors import ValidationError
from ..system import Model
from .runner import ArrayInput, RunReport, RunResult, _pct, run_realtime

__all__ = ["bench_pacing", "bench_loop"]


def bench_pacing(model: Model, seconds: float, *, inputs: Any = None, late: Literal["catch_up", "skip"] = "catch_up",
                 max_catch_up: int = 50, spin: float = 5e-4) -> RunReport:
    """Run ``model`` paced to wall-clock for ``seconds`` and return the run's report.

    Parameters
    ----------
    model : Model
        Anything meeting ``surrosim.system.Model``; it is reset first.
    seconds : float
        Length of the run (s of simulated and, if it keeps up, wall time).
    inputs : array-like of shape (n_in,) or (T, n_in), or None, default=None
        A constant input row, or rows cycled over the run (default zeros).
    late, max_catch_up, spin
        Pacing (see :class:`~surrosim.realtime.pacing.Pacer`).

    Returns
    -------
    RunReport
        ``misses``, ``skipped``, ``lateness_us`` and ``compute_us`` (p50/p99/max, µs),
        ``real_time_factor``, ``steps``.
    """
    n_in = len(model.input_names)
    steps = round(check_positive("bench_pacing", "seconds", seconds) / model.dt)
    U = np.zeros((1, n_in)) if inputs is None else np.asarray(inputs, dtype=np.float64).reshape(-1, n_in) \
        if np.size(inputs) % max(n_in, 1) == 0 else None
    if U is None or U.shape[0] < 1:
        raise ValidationError(f"bench_pacing: inputs of shape {np.shape(inputs)} do not give rows of the model's {n_in} inputs {list(model.input_names)}.")
    rows = np.resize(U, (steps, n_in)) if n_in else np.zeros((steps, 0))
    return run_realtime(model, ArrayInput(rows, n_in), late=late, max_catch_up=max_catch_up, spin=spin,
                        record=False).report


def _own(res: RunResult) -> dict[str, Any]:
    """Per step of a free run: start to next start (the whole loop), the model's compute, and the rest (µs)."""
    rec = res.recording
    interval = np.diff(rec.wall_time) * 1e6
    compute = rec.compute[:-1] * 1e6
    return {"loop": res.report.loop, "steps": res.report.steps, "interval_us": _pct(interval),
            "compute_us": _pct(compute), "own_us": _pct(interval - compute)}


def bench_loop(model: Model, inputs: Any, *, seconds: float = 10.0, runs: int = 3, free_steps: int = 20_000,
               late: Literal["catch_up", "skip"] = "catch_up") -> dict[str, Any]:
    """The real-time loop on ``model``: its own cost per step, and paced runs with their misses.

    Parameters
    ----------
    model : Model
        Run as ``surrosim realtime`` runs it (the compiled loop where it applies).
    inputs : array-like of shape (T, n_in)
        Input rows at the model's step, cycled to fill each run.
    seconds : float, default=10.0
        Length of each paced run (s of wall time).
    runs : int, default=3
        Paced runs (each reported; ``best`` is the one with the fewest misses).
    free_steps : int, default=20000
        Steps of the free runs (back to back, no waiting) that measure the loop's own cost.
    late : {"catch_up", "skip"}, default="catch_up"

    Returns
    -------
    dict
        ``free``: per loop (``"compiled"`` when the model has one, and ``"python"``, the
        step-by-step loop on the same model), ``interval_us`` (start to next start),
        ``compute_us`` (what the runner times as the step: the model's compiled step in the
        compiled loop; the input poll, the Python call of ``model.step`` and the output
        reshaping in the Python loop) and ``own_us``, their difference per step (pacing and
        recording), each p50 / p99 / max. ``paced``: per run ``loop``, ``steps``,
        ``compute_us`` and ``lateness_us`` (p50 / p99 / max), ``misses`` (and
        ``compute_misses``: steps whose own compute exceeded ``dt``; ``stall_misses``: the
        others, late starts after the machine stalled), ``miss_fraction``,
        ``real_time_factor``; ``best``: index of the run with the fewest misses.
    """
    n_in = len(model.input_names)
    U = np.asarray(inputs, dtype=np.float64).reshape(-1, n_in) if n_in else np.zeros((1, 0))
    if U.shape[0] < 1:
        raise ValidationError("bench_loop: inputs have no rows.")
    if not isinstance(runs, int) or runs < 1:
        raise ValidationError(f"bench_loop: runs = {runs!r} must be an integer >= 1.")
    if not isinstance(free_steps, int) or free_steps < 2:
        raise ValidationError(f"bench_loop: free_steps = {free_steps!r} must be an integer >= 2.")
    steps = round(check_positive("bench_loop", "seconds", seconds) / model.dt)
    free: dict[str, Any] = {}
    for compiled in (None, False):
        res = run_realtime(model, ArrayInput(np.resize(U, (free_steps, n_in))), pace=False, compiled=compiled)
        free.setdefault(res.report.loop, _own(res))
    paced = []
    for _ in range(runs):
        r = run_realtime(model, ArrayInput(np.resize(U, (max(steps, 1), n_in))), late=late, record=False).report
        paced.append({"loop": r.loop, "steps": r.steps, "seconds": r.wall_s, "compute_us": r.compute_us,
                      "lateness_us": r.lateness_us, "misses": r.misses, "compute_misses": r.compute_misses,
                      "stall_misses": r.misses - r.compute_misses, "skipped": r.skipped,
                      "miss_fraction": r.misses / max(r.steps, 1), "real_time_factor": r.real_time_factor})
    best = min(range(runs), key=lambda i: (paced[i]["misses"], i))
    return {"dt": float(model.dt), "free": free, "paced": paced, "best": best}
