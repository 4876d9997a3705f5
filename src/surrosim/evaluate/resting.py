"""Resting-state check of a GSBM: from perturbed states, inputs held at rest, does it return?

A free-run surrogate can have a fixed point the reference has not: a step map whose increment
vanishes at a displaced state as well as at rest (a piecewise-constant correction that cancels
the restoring part of the base map there) holds that state for ever once a transient leaves it
there, while the reference settles back.  :func:`resting_check` starts the cascade from a seeded
set of states around the reference's resting state, holds the external inputs at their resting
values, runs it for a few seconds and compares where each judged output ends with the
reference's resting value.  Assumes nothing about the model beyond :class:`~surrosim.gsbm.GSBM`
(stage outputs as the carried state, each stage's training range); the caller supplies the
resting inputs, state and values (for the bundled vehicle: cruising straight on a flat road,
``surrosim.pipeline.validate``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._jsonio import to_json_data
from ..errors import ValidationError
from ..gsbm import GSBM

__all__ = ["RestingCheck", "resting_check", "perturbed_starts", "format_resting", "REST_TOLERANCE"]

#: A judged output has returned to rest when it ends within this fraction of its PRE floor of
#: the reference's resting value.
REST_TOLERANCE = 0.25


@dataclass(frozen=True)
class RestingCheck:
    """Result of :func:`resting_check`.

    Attributes
    ----------
    outputs : tuple of dict
        Per judged output: ``output``, ``reference`` (its resting value), ``tolerance``,
        ``worst_end`` (the end value furthest from it over the starts), ``worst_deviation``
        (``|worst_end - reference|``, inf if a run went non-finite), ``worst_start`` (index of
        that start; 0 is the unperturbed one) and ``returned`` (deviation <= tolerance).
    passed : bool
        Every judged output returned from every start.
    starts, seconds, amplitude, seed : int, float, float, int
        The check's settings.
    perturbed : tuple of str
        The carried states that were perturbed.
    """

    outputs: tuple[dict[str, Any], ...]
    passed: bool
    starts: int
    seconds: float
    amplitude: float
    seed: int
    perturbed: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict[str, Any]:
        """JSON-able copy (an infinite deviation is stored as None)."""
        outs = [to_json_data(o) for o in self.outputs]
        return {"passed": self.passed, "starts": self.starts, "seconds": self.seconds, "amplitude": self.amplitude,
                "seed": self.seed, "perturbed": list(self.perturbed), "outputs": outs}


def _perturbable(model: GSBM) -> list[tuple[str, float, float, float]]:
    """``(column, training low, training high, is rounded)`` of every output of a dynamic stage."""
    out = []
    for st in model.stages:
        sm = st.step_map
        if not sm.output_lags_:   # a static map: recomputed from its inputs, nothing carried
            continue
        for j, c in enumerate(st.outputs):
            out.append((c, float(sm.y_lo_[j]), float(sm.y_hi_[j]), float(sm.round_[j])))
    return out


def perturbed_starts(model: GSBM, rest: Mapping[str, float], *, n_starts: int = 8, amplitude: float = 0.05,
                     seed: int = 0) -> tuple[list[dict[str, float]], tuple[str, ...]]:
    """Seeded starts around ``rest``: the unperturbed state, then ``n_starts - 1`` perturbed ones.

    Each carried state of a dynamic stage (a rounded one excepted: a gear is not perturbed) is
    moved by ``amplitude * U(-1, 1)`` times its training range (the stage map's ``y_hi_ -
    y_lo_``), kept within that range; states not in ``rest`` start at 0.  Returns the starts
    (``initial`` mappings for :meth:`GSBM.reset`) and the perturbed columns.
    """
    if not (isinstance(n_starts, int) and n_starts >= 1):
        raise ValidationError(f"resting_check: n_starts = {n_starts!r}, expected an integer >= 1.")
    if not (math.isfinite(float(amplitude)) and amplitude >= 0):
        raise ValidationError(f"resting_check: amplitude = {amplitude!r}, expected a finite fraction >= 0 of each "
                              f"state's training range.")
    bad = [c for c in rest if c not in model.state_names]
    if bad:
        raise ValidationError(f"resting_check: rest sets {bad}, which no stage of the GSBM produces.")
    base = {c: float(rest.get(c, 0.0)) for c in model.state_names}
    cols = [(c, lo, hi) for c, lo, hi, rnd in _perturbable(model) if not rnd and hi > lo]
    rng = np.random.default_rng(seed)
    starts = [dict(base)]
    for _ in range(n_starts - 1):
        s = dict(base)
        for (c, lo, hi), r in zip(cols, rng.uniform(-1.0, 1.0, len(cols)), strict=True):
            s[c] = float(np.clip(base[c] + amplitude * r * (hi - lo), lo, hi))
        starts.append(s)
    return starts, tuple(c for c, _, _ in cols)


def resting_check(model: GSBM, inputs: Any, rest: Mapping[str, float], reference: Mapping[str, float], *,
                  tolerance: Mapping[str, float], n_starts: int = 8, amplitude: float = 0.05, seconds: float = 10.0,
                  seed: int = 0) -> RestingCheck:
    """Run the GSBM from perturbed resting states with its inputs held; judge where the outputs end.

    Parameters
    ----------
    model : GSBM
    inputs : array-like of shape (n_in,)
        The resting external inputs (the model's ``input_names`` order), held every step.
    rest : mapping of str to float
        The reference's resting state for the GSBM's carried columns (``state_names``; missing: 0).
    reference : mapping of str to float
        Judged outputs (GSBM output columns) and the reference's resting value of each.
    tolerance : mapping of str to float
        Largest ``|end - reference|`` (output's unit) that counts as returned, per judged output.
    n_starts : int, default=8
        Starts: the unperturbed resting state and ``n_starts - 1`` seeded perturbations.
    amplitude : float, default=0.05
        Perturbation size, a fraction of each carried state's training range.
    seconds : float, default=10.0
        Length of each run (s); the end value is its last step's.
    seed : int, default=0
        Seed of the perturbations.

    Returns
    -------
    RestingCheck

    Raises
    ------
    ValidationError
        If the inputs have the wrong length or are not finite, a judged output is not an output
        of the model or has no finite tolerance >= 0, or ``rest`` names a column no stage produces.
    """
    who = "resting_check"
    u = np.asarray(inputs, dtype=np.float64).reshape(-1)
    if u.size != len(model.input_names) or not np.all(np.isfinite(u)):
        raise ValidationError(f"{who}: inputs = {np.asarray(inputs).tolist()!r}, expected {len(model.input_names)} "
                              f"finite values for {list(model.input_names)}.")
    judged = list(reference)
    bad = [c for c in judged if c not in model.output_names]
    if bad:
        raise ValidationError(f"{who}: judged outputs {bad} are not outputs of the GSBM ({list(model.output_names)}).")
    tol = {}
    for c in judged:
        t = tolerance.get(c)
        if t is None or not math.isfinite(float(t)) or float(t) < 0:
            raise ValidationError(f"{who}: tolerance[{c!r}] = {t!r}, expected a finite value >= 0 for every judged output.")
        tol[c] = float(t)
    if not (math.isfinite(float(seconds)) and seconds > 0):
        raise ValidationError(f"{who}: seconds = {seconds!r}, expected a finite duration > 0.")
    steps = max(1, int(round(float(seconds) / model.dt)))
    starts, perturbed = perturbed_starts(model, rest, n_starts=n_starts, amplitude=amplitude, seed=seed)
    held = np.ascontiguousarray(np.broadcast_to(u, (steps, u.size)))
    idx = [model.output_names.index(c) for c in judged]
    ends = np.array([model.simulate(held, initial=s)[-1, idx] for s in starts])   # (starts, judged)
    rows = []
    for j, c in enumerate(judged):
        ref = float(reference[c])
        dev = np.where(np.isfinite(ends[:, j]), np.abs(ends[:, j] - ref), np.inf)
        k = int(np.argmax(dev))
        rows.append({"output": c, "reference": ref, "tolerance": tol[c], "worst_end": float(ends[k, j]),
                     "worst_deviation": float(dev[k]), "worst_start": k, "returned": bool(dev[k] <= tol[c])})
    return RestingCheck(tuple(rows), all(r["returned"] for r in rows), len(starts), float(seconds), float(amplitude),
                        int(seed), perturbed)


def format_resting(check: Mapping[str, Any] | RestingCheck, outputs: Sequence[str] | None = None) -> str:
    """One line: returned or not, and the output furthest from its resting value (in tolerances)."""
    d = check.to_dict() if isinstance(check, RestingCheck) else check
    rows = [o for o in d["outputs"] if outputs is None or o["output"] in outputs]

    def ratio(o: Mapping[str, Any]) -> float:
        dev = o["worst_deviation"]
        if dev is None:
            return math.inf
        return dev / o["tolerance"] if o["tolerance"] > 0 else (0.0 if dev == 0 else math.inf)
    worst = max(rows, key=ratio) if rows else None
    bad = [o["output"] for o in rows if not o["returned"]]
    head = "returned" if not bad else "DID NOT RETURN (" + ", ".join(bad) + ")"
    if worst is None:
        return f"resting state: {head}"
    end = "n/a" if worst["worst_deviation"] is None else f"{worst['worst_end']:.3g}"
    return (f"resting state ({d['starts']} starts, {d['seconds']:g} s, inputs held): {head}; furthest: "
            f"{worst['output']} ends at {end} against {worst['reference']:.3g} (tolerance {worst['tolerance']:.3g})")
