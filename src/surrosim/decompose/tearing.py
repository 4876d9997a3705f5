"""Tearing: lag-error measurement of a coupling, and the choice of couplings to tear.

Only state-carried couplings can be torn (read from the previous step). The lag error runs a
:class:`surrosim.system.System` over given scenario inputs with and without one coupling
torn and compares the outputs by the percentage relative error of paper eq. 1.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import networkx as nx
import numpy as np

from .._pre import pre as _pre
from ..errors import ConvergenceError, ValidationError
from ..system import System, SystemModel
from .dsm import DSM

__all__ = ["LagError", "pre", "lag_error", "lag_errors", "select_tears", "TearChoice",
           "DEFAULT_THRESHOLD", "PRE_FLOOR"]

log = logging.getLogger(__name__)

DEFAULT_THRESHOLD = 1.0
PRE_FLOOR = 1e-9


@dataclass(frozen=True)
class LagError:
    """The change in the system outputs caused by tearing one coupling.

    Attributes
    ----------
    coupling : (str, str)
        ``(consumer, port)``.
    mean, max : dict of str to float
        Mean and max |PRE| (%) per output column, over time, instances and scenarios.
    """

    coupling: tuple[str, str]
    mean: Mapping[str, float]
    max: Mapping[str, float]

    @property
    def mean_pre(self) -> float:
        """Largest mean |PRE| over the outputs (%)."""
        return max(self.mean.values()) if self.mean else 0.0

    @property
    def max_pre(self) -> float:
        """Largest max |PRE| over the outputs (%); the strength compared with thresholds."""
        return max(self.max.values()) if self.max else 0.0


def pre(y: np.ndarray, y_hat: np.ndarray, *, floor: float = PRE_FLOOR) -> np.ndarray:
    """Percentage relative error, paper eq. 1: ``(y − ŷ) / max|y| × 100`` along axis 0.

    Parameters
    ----------
    y, y_hat : ndarray of shape (T, ...)
        Reference and compared series (time first).
    floor : float, default=1e-9
        Lower bound on ``max|y|`` (in the output's unit), so an output that stays at zero
        gives a finite PRE.

    Notes
    -----
    The formula is :func:`surrosim._pre.pre`, shared with ``surrosim.evaluate.pre_series``.
    """
    return _pre(np.asarray(y, dtype=float), np.asarray(y_hat, dtype=float), floor)


def _runs(inputs: Any) -> list[np.ndarray]:
    if isinstance(inputs, np.ndarray):
        return [np.asarray(inputs, dtype=float)]
    runs = list(inputs)
    if not runs:
        raise ValidationError("lag_error: inputs hold no scenario; give (T, n_in) arrays of external inputs.")
    if np.ndim(runs[0]) >= 2:
        return [np.asarray(r, dtype=float) for r in runs]
    return [np.asarray(runs, dtype=float)]


def _simulate(system: System, runs: list[np.ndarray], columns: tuple[str, ...], environment: Any) -> list[np.ndarray]:
    out = []
    for E in runs:
        n = E.shape[1] if E.ndim == 3 else 1
        model = SystemModel(system, n, environment=environment)
        model.reset(u0=E[0])
        rec = model.simulate(E)
        out.append(np.stack([rec.column(c) for c in columns], axis=-1))
    return out


def _retorn(system: System, torn: Iterable[tuple[str, str]]) -> System:
    return System(list(system.subsystems), external=[p.name for p in system.external_inputs],
                  order=[s.name for s in system.subsystems], torn=set(system.torn) | set(torn),
                  solver=system.solver, dt=system.dt, name=system.name)


def _output_columns(system: System, outputs: Sequence[str] | None) -> tuple[str, ...]:
    cols = tuple(c for s in system.subsystems for p in s.outputs for c in p.columns)
    if outputs is None:
        return cols
    bad = [c for c in outputs if c not in cols]
    if bad:
        raise ValidationError(f"lag_error: outputs {bad} are not output columns of {system.name!r} (known: {list(cols)}).")
    return tuple(outputs)


def lag_errors(system: System, inputs: Any, couplings: Iterable[tuple[str, str]] | None = None, *,
               outputs: Sequence[str] | None = None, environment: Any = None,
               floor: float = PRE_FLOOR, pooled: bool = False) -> dict[tuple[str, str], LagError]:
    """Measure the lag error of several couplings against one reference run.

    Parameters
    ----------
    system : System
        The reference (its own torn couplings stay torn in both runs).
    inputs : ndarray of shape (T, n_in) or (T, N, n_in), or a sequence of them
        External-input series of the scenarios, columns ``SystemModel(system).input_names``;
        each run starts from ``reset``.
    couplings : iterable of (str, str) or None, default=None
        ``(consumer, port)`` pairs; default every state-carried coupling not torn already.
    outputs : sequence of str or None, default=None
        Output columns compared (default every subsystem output).
    environment : Environment or None, default=None
        Passed to :class:`SystemModel` (e.g. the road).
    floor : float, default=1e-9
        Floor on the PRE denominator (see :func:`pre`).
    pooled : bool, default=False
        Divide each output's error by its largest magnitude over **all** the runs, not run by
        run. A run that leaves an output at zero (a car driven straight: no lateral force but
        rounding) then does not turn that rounding into a huge percentage: the output's scale
        is the one the runs together give it. Per run (False) is paper eq. 1 applied to each
        scenario.

    Returns
    -------
    dict of (str, str) to LagError
        A run that diverges or does not converge gets an infinite error.

    Notes
    -----
    Coupling strength (a) of the issue: each coupling is taken from the previous step
    instead of being solved within it, one at a time, and the outputs are compared with
    the untorn run by |PRE| (paper eq. 1).
    """
    if couplings is None:
        couplings = [(c.consumer, c.port) for c in system.couplings
                     if c.state_carried and (c.consumer, c.port) not in system.torn]
    couplings = list(couplings)
    known = {(c.consumer, c.port) for c in system.couplings}
    bad = [c for c in couplings if tuple(c) not in known]
    if bad:
        raise ValidationError(f"lag_error: {bad} are not couplings (consumer, port) of {system.name!r}; known: {sorted(known)}.")
    cols = _output_columns(system, outputs)
    runs = _runs(inputs)
    ref = _simulate(system, runs, cols, environment)
    result = {}
    for c in couplings:
        c = (str(c[0]), str(c[1]))
        try:
            with np.errstate(all="ignore"):
                got = _simulate(_retorn(system, [c]), runs, cols, environment)
        except ConvergenceError as e:
            log.warning("lag_error: tearing %s made a loop fail to converge (%s); error set to inf", c, e)
            result[c] = LagError(c, dict.fromkeys(cols, np.inf), dict.fromkeys(cols, np.inf))
            continue
        mean, mx = {}, {}
        for j, col in enumerate(cols):
            f = max(floor, max(float(np.max(np.abs(r[..., j]))) for r in ref)) if pooled else floor
            errs = [np.abs(pre(r[..., j], g[..., j], floor=f)) for r, g in zip(ref, got, strict=True)]
            allv = np.concatenate([e.ravel() for e in errs])
            finite = np.isfinite(allv).all()
            mean[col] = float(allv.mean()) if finite else np.inf
            mx[col] = float(allv.max()) if finite else np.inf
        result[c] = LagError(c, mean, mx)
    return result


def lag_error(system: System, inputs: Any, coupling: tuple[str, str], *, outputs: Sequence[str] | None = None,
              environment: Any = None, floor: float = PRE_FLOOR) -> LagError:
    """Lag error of one coupling ``(consumer, port)``; see :func:`lag_errors`."""
    return lag_errors(system, inputs, [coupling], outputs=outputs, environment=environment, floor=floor)[tuple(coupling)]


@dataclass(frozen=True)
class TearChoice:
    """Which marks are torn and why, and the tear candidates left in place with the reason."""

    torn: tuple[tuple[str, str, str, str], ...]   # (receiver, provider, port, reason)
    kept: tuple[tuple[str, str, str, str], ...]   # (receiver, provider, port, reason)

    @property
    def marks(self) -> tuple[tuple[str, str], ...]:
        """The torn ``(receiver, provider)`` marks."""
        return tuple(dict.fromkeys((r, p) for r, p, _, _ in self.torn))


def select_tears(dsm: DSM, tear: str | float = "declared", *, threshold: float = DEFAULT_THRESHOLD,
                 untearable: Iterable[tuple[str, str]] = (), verify: bool = True) -> TearChoice:
    """Choose the marks to tear.

    Parameters
    ----------
    dsm : DSM
        With ``lag_max_pre`` strengths on its links where they were measured.
    tear : "declared" or float, default="declared"
        ``"declared"``: tear the couplings the model declares tearable, refusing any whose
        measured lag error (max |PRE|, %) exceeds ``threshold``. A float EPS: tear every
        state-carried coupling whose lag error is below EPS (finer partitions as EPS grows).
    threshold : float, default=1.0
        Largest accepted lag error of a declared tear (max |PRE|, %).
    untearable : iterable of (str, str), default=()
        ``(consumer, port)`` couplings never torn, whatever the declarations.
    verify : bool, default=True
        Require a measured lag error for every declared tear (``False`` accepts declarations
        unmeasured, noted in the reason).

    Notes
    -----
    A mark is torn only when every port it carries qualifies and its two ends lie in one
    circuit of the untorn DSM: a mark between blocks needs no tear, and tearing one port
    of a mark that keeps another changes no partition. The candidates grow with EPS, so
    the partitions refine monotonically.
    """
    if not (tear == "declared" or (isinstance(tear, int | float) and not isinstance(tear, bool) and tear >= 0)):
        raise ValidationError(f"select_tears: tear = {tear!r} must be 'declared' or a lag-error threshold EPS >= 0 (%).")
    never = {tuple(c) for c in untearable}
    comp = {e: k for k, c in enumerate(nx.strongly_connected_components(dsm.graph())) for e in c}
    torn, kept = [], []
    for m in dsm.marks:
        if not m.links or comp[m.receiver] != comp[m.provider]:
            continue  # a mark between blocks needs no tear
        ok, why = [], []
        for lk in m.links:
            err = lk.strengths.get("lag_max_pre")
            meas = f"lag error max |PRE| = {err:.3g} %" if err is not None else "lag error not measured"
            if (m.receiver, lk.port) in never:
                why.append((lk.port, "declared untearable"))
            elif tear == "declared":
                if lk.tearable is None:
                    why.append((lk.port, "not declared tearable"))
                    continue
                if not lk.state_carried:
                    raise ValidationError(f"select_tears: coupling ({m.receiver!r}, {lk.port!r}) is declared tearable but "
                                          f"{m.provider!r} computes {lk.port!r} directly from its inputs, not from its states; "
                                          "only state-carried couplings can be torn: remove the declaration.")
                if err is None and verify:
                    raise ValidationError(f"select_tears: declared tear ({m.receiver!r}, {lk.port!r}) has no measured lag error; "
                                          "measure it (decompose(..., inputs=...) or lag_errors) or pass verify=False.")
                if err is not None and not err <= threshold:
                    raise ValidationError(f"select_tears: declared tear ({m.receiver!r}, {lk.port!r}) from {m.provider!r} has "
                                          f"{meas}, above the threshold {threshold:g} %; declare it untearable or raise the threshold.")
                ok.append((lk.port, f"declared: {lk.tearable} ({meas}{'' if err is None else f' <= {threshold:g} %'})"))
            else:
                if not lk.state_carried:
                    why.append((lk.port, "not state-carried"))
                elif err is None:
                    raise ValidationError(f"select_tears: state-carried coupling ({m.receiver!r}, {lk.port!r}) inside a circuit has no "
                                          "measured lag error; measure it (decompose(..., inputs=...) or lag_errors) before tearing below EPS.")
                elif err < tear:
                    ok.append((lk.port, f"{meas} < EPS = {tear:g} %"))
                else:
                    why.append((lk.port, f"{meas} >= EPS = {tear:g} %"))
        if ok and not why:
            torn += [(m.receiver, m.provider, p, r) for p, r in ok]
        elif ok:
            reason = "not torn: its mark also carries " + ", ".join(f"{p!r} ({r})" for p, r in why)
            kept += [(m.receiver, m.provider, p, reason) for p, _ in ok]
    return TearChoice(tuple(torn), tuple(kept))
