"""System analysis of the bundled vehicle: measured coupling strengths, tearing and the DSM decomposition.

The backend of ``surrosim analyze`` on the vehicle. Assumes the bundled reference model
(:func:`surrosim.vehicle.build_reference`) and its bundled scenarios; the generic algorithms
live in :mod:`surrosim.decompose`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._cache import cache_dir as _cache_dir
from .._cache import source_digest
from .._checks import is_version
from .._jsonio import read_json, to_json_data, write_json
from ..decompose import (
    CONVENTION,
    DSM,
    Decomposition,
    LagError,
    decompose,
    system_sensitivity,
    tear_candidates,
)
from ..decompose import write_figures as _write_figures
from ..errors import ConvergenceError, ValidationError
from ..evaluate.metrics import DEFAULT_FLOORS, pre_series
from ..system import System
from ..vehicle import (
    PAPER_OUTPUTS,
    Scenario,
    VehicleModel,
    build_reference,
    build_scenario,
    list_scenarios,
)

__all__ = ["VehicleAnalysis", "analyze_vehicle", "VEHICLE_THRESHOLD", "LAG_OUTPUTS"]

log = logging.getLogger(__name__)

#: Outputs the lag error compares: the six the paper evaluates (Table 3), with evaluate's floors.
LAG_OUTPUTS = PAPER_OUTPUTS
#: Largest lag error (max |PRE|, %) accepted for a declared tear on the vehicle; see analyze_vehicle.
VEHICLE_THRESHOLD = 2.5
_CACHE_FORMAT = "surrosim.vehicle-strengths"
_CACHE_VERSION = 1
Progress = Callable[[int, int, str], None]


def _scenario_key(s: str | Scenario, dt: float) -> Any:
    if isinstance(s, str):
        return s
    r = s.road
    arrays = [s.driver_inputs(dt), r.distance, r.grade, r.height_left, r.height_right, r.friction]
    h = hashlib.sha256(float(s.initial_speed).hex().encode())
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return {"name": s.name, "inputs": h.hexdigest()}


def _run(system: System, scenarios: Sequence[Scenario], seconds: float | None,
         cols: Sequence[str]) -> tuple[list[np.ndarray], list[Any]]:
    ys, recs = [], []
    for s in scenarios:
        m = VehicleModel(s.road, system=system, outputs=tuple(cols))
        m.reset(initial_speed=s.initial_speed)
        E = s.driver_inputs(m.dt)
        if seconds is not None:
            E = E[:max(1, int(round(seconds / m.dt)))]
        with np.errstate(all="ignore"):
            rec = m.simulate(E)
        ys.append(np.stack([rec.column(c)[:, 0] for c in cols], axis=-1))
        recs.append(rec)
    return ys, recs


def _state_ranges(system: System, recs: Sequence[Any]) -> dict[str, dict[str, tuple[float, float]]]:
    out: dict[str, dict[str, tuple[float, float]]] = {}
    for sub in system.subsystems:
        out[sub.name] = {}
        for st in sub.states:
            idx = [recs[0].state_columns.index(f"{sub.name}.{c}") for c in st.columns]
            v = np.concatenate([r.states[:, :, idx].ravel() for r in recs])
            out[sub.name][st.name] = (float(v.min()), float(v.max()))
    return out


def _measure(params: Any, scenarios: Sequence[str | Scenario], seconds: float | None, cols: Sequence[str],
             couplings: Sequence[tuple[str, str]], progress: Progress) -> dict[str, Any]:
    ref = build_reference(params)
    total = len(scenarios) + 1 + len(couplings)
    built = []
    for k, s in enumerate(scenarios):
        progress(k, total, f"scenario {s if isinstance(s, str) else s.name}")
        built.append(s if isinstance(s, Scenario) else build_scenario(s, lambda: VehicleModel(False, system=ref)))
    progress(len(built), total, "reference run")
    y_ref, recs = _run(ref, built, seconds, cols)
    floors = np.array([DEFAULT_FLOORS.get(c, 0.0) for c in cols])
    lag = []
    for k, c in enumerate(couplings):
        progress(len(built) + 1 + k, total, f"lag error of {c[0]}.{c[1]}")
        try:
            y_torn, _ = _run(build_reference(params, torn=[c]), built, seconds, cols)
        except ConvergenceError as e:
            log.warning("analyze_vehicle: tearing %s made a loop fail to converge (%s); error set to inf", c, e)
            y_torn = [np.full_like(y, np.inf) for y in y_ref]
        errs = [np.abs(pre_series(r, g, floors)) for r, g in zip(y_ref, y_torn, strict=True)]
        errs = [np.where(np.isfinite(e), e, np.inf) for e in errs]
        allv = np.concatenate(errs)
        lag.append({"consumer": c[0], "port": c[1],
                    "mean": {col: float(allv[:, j].mean()) for j, col in enumerate(cols)},
                    "max": {col: float(allv[:, j].max()) for j, col in enumerate(cols)},
                    "by_scenario": {s.name: {"mean_pre": float(e.mean(axis=0).max()), "max_pre": float(e.max())}
                                    for s, e in zip(built, errs, strict=True)}})
    progress(total, total, "lag errors measured")
    return {"lag_errors": lag, "state_ranges": _state_ranges(ref, recs), "sensitivity": {},
            "scenarios": [s.name for s in built]}


def _load_cache(path: Path, key: str) -> dict[str, Any] | None:
    if not os.path.lexists(path):
        return None
    try:
        doc = read_json(path, "strength cache")
    except ValidationError as e:
        log.warning("analyze_vehicle: ignoring unreadable strength cache %s (%s)", path, e)
        return None
    if not (isinstance(doc, dict) and doc.get("format") == _CACHE_FORMAT and is_version(doc.get("version"), _CACHE_VERSION)
            and doc.get("key") == key):
        log.warning("analyze_vehicle: ignoring strength cache %s (other format, version or key)", path)
        return None
    for e in doc["lag_errors"]:  # None stands for an infinite error (see to_json_data)
        for kind in ("mean", "max"):
            e[kind] = {c: np.inf if v is None else v for c, v in e[kind].items()}
    return doc


@dataclass(frozen=True)
class VehicleAnalysis:
    """The decomposition of the bundled vehicle and the measurements behind it.

    Attributes
    ----------
    decomposition : Decomposition
        Submodels in cascade order, torn couplings with reasons, the DSM with strengths.
    lag_errors : dict of (str, str) to LagError
        Measured lag error of every state-carried coupling inside a circuit.
    lag_by_scenario : dict of (str, str) to dict
        Per coupling and scenario: ``{"mean_pre", "max_pre"}`` (%), largest over the outputs.
    sensitivities : dict of (str, str) to dict
        ``{"sobol_total", "morris_mu_star"}`` of every coupling (empty if not asked for).
    state_ranges : dict of str to dict of str to (float, float)
        State ranges (SI) of the sensitivity analysis: min/max of the reference runs.
    scenarios : tuple of str
    seconds : float or None
        Window of each scenario (s); None for the whole scenario.
    outputs : tuple of str
        Output columns the lag error compares.
    tear : "declared" or float
    threshold : float
        Largest accepted lag error of a declared tear (max |PRE|, %).
    from_cache : bool
        True if the strengths were read from the cache file.
    """

    decomposition: Decomposition
    lag_errors: Mapping[tuple[str, str], LagError]
    lag_by_scenario: Mapping[tuple[str, str], Mapping[str, Mapping[str, float]]]
    sensitivities: Mapping[tuple[str, str], Mapping[str, float]]
    state_ranges: Mapping[str, Mapping[str, tuple[float, float]]]
    scenarios: tuple[str, ...]
    seconds: float | None
    outputs: tuple[str, ...]
    tear: str | float
    threshold: float
    from_cache: bool = False

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the decomposition's dict plus ``measurements`` (infinite errors as None)."""
        d = self.decomposition.to_dict()
        d["tear"] = self.tear
        d["threshold"] = self.threshold
        d["measurements"] = {
            "scenarios": list(self.scenarios), "seconds": self.seconds, "outputs": list(self.outputs),
            "lag_pre": "PRE = (y - y_torn) / max(max|y|, floor) * 100 (paper eq. 1), floors of surrosim.evaluate",
            "lag_errors": [{"consumer": c[0], "port": c[1], "mean_pre": e.mean_pre, "max_pre": e.max_pre,
                            "mean": dict(e.mean), "max": dict(e.max),
                            "by_scenario": dict(self.lag_by_scenario.get(c, {}))} for c, e in self.lag_errors.items()],
            "sensitivity": [{"consumer": c[0], "port": c[1], **v} for c, v in self.sensitivities.items()],
            "state_ranges": {k: {s: list(r) for s, r in v.items()} for k, v in self.state_ranges.items()},
            "from_cache": self.from_cache,
        }
        return to_json_data(d)

    def to_text(self) -> str:
        """Plain-text report: both DSMs, blocks, couplings with strengths, tears, submodels."""
        dec = self.decomposition
        torn = {(t.consumer, t.provider) for t in dec.torn}
        win = "whole scenarios" if self.seconds is None else f"first {self.seconds:g} s of each"
        lines = [f"DSM of the vehicle: {len(dec.dsm.elements)} subsystems", CONVENTION.split("; a mark")[0]
                 + "; marks above the diagonal are feedback", "X mark, o torn mark (read from the previous step), # diagonal", "",
                 f"Original order ({dec.feedback_original} feedback marks):", *_matrix(dec.dsm, dec.dsm.elements, set()), "",
                 f"Ordered ({dec.feedback_ordered} feedback marks, {dec.feedback_untorn} after tearing):",
                 *_matrix(dec.dsm, dec.order, torn), "", "Blocks (cascade order, sinks last):"]
        lines += [f"  {k + 1}. {{{', '.join(b)}}}" + ("  (sink)" if b[0] in dec.sinks and len(b) == 1 else "")
                  for k, b in enumerate(dec.blocks)]
        lines += ["", f"Couplings (lag error: |PRE| of {', '.join(self.outputs)} over {', '.join(self.scenarios)}, {win};",
                  "  sensitivity: Sobol total index ST and normalised Morris mu* on the receiver's instantaneous response):"]
        for m in dec.dsm.marks:
            for lk in m.links:
                c = (m.receiver, lk.port)
                kind = "state-carried" if lk.state_carried else ("direct" if lk.direct else "into-state")
                e = self.lag_errors.get(c)
                lag = f"lag mean {e.mean_pre:.3g} % max {e.max_pre:.3g} %" if e else "lag -"
                s = self.sensitivities.get(c)
                sens = f"ST {s['sobol_total']:.3g} mu* {s['morris_mu_star']:.3g}" if s else "ST -"
                tag = "  [declared tearable]" if lk.tearable else ""
                lines.append(f"  {m.provider:>13} -> {m.receiver:<13} {lk.port:<27} {kind:<13} {lag:<30} {sens}{tag}")
        lines += ["", f"Torn couplings (tear={self.tear!r}, threshold {self.threshold:g} % max |PRE|):"]
        lines += [f"  {t.provider} -> {t.consumer}: {t.port}: {t.reason}" for t in dec.torn] or ["  none"]
        if dec.kept:
            lines += ["Tear candidates kept:"] + [f"  {p} -> {r}: {port}: {why}" for r, p, port, why in dec.kept]
        lines += ["", "Submodels in cascade order:"]
        for s in dec.submodels:
            lines += [f"  {s.name}: {{{', '.join(s.members)}}}" + ("  (sink)" if s.sink else ""),
                      f"    external inputs: {', '.join(s.external_inputs) or '-'}",
                      f"    coupled inputs:  {', '.join(f'{p}.{port}' for p, port in s.coupled_inputs) or '-'}",
                      f"    torn inputs:     {', '.join(f'{t.provider}.{t.port}' for t in s.torn_inputs) or '-'}",
                      f"    outputs:         {', '.join(s.outputs)}"]
        return "\n".join(lines) + "\n"

    def write_figures(self, directory: str | os.PathLike) -> dict[str, Path]:
        """Write the DSM figures (original, ordered, partitioned; paper Figures 5–7) and the cascade as PNG."""
        return _write_figures(self.decomposition, directory)


def _matrix(dsm: DSM, order: Sequence[str], torn: set[tuple[str, str]]) -> list[str]:
    pos = {e: k for k, e in enumerate(order)}
    cells = [["." for _ in order] for _ in order]
    for k in range(len(order)):
        cells[k][k] = "#"
    for m in dsm.marks:
        cells[pos[m.receiver]][pos[m.provider]] = "o" if (m.receiver, m.provider) in torn else "X"
    w = max(len(e) for e in order)
    head = " " * (w + 6) + " ".join(str(k + 1) for k in range(len(order)))
    return [head] + [f"  {k + 1:>2} {e:<{w}} " + " ".join(cells[k]) for k, e in enumerate(order)]


def analyze_vehicle(*, tear: str | float = "declared", threshold: float | None = None,
                    untearable: Sequence[tuple[str, str]] = (), scenarios: Sequence[str | Scenario] | None = None,
                    seconds: float | None = None, sensitivity: bool = True, seed: int = 0,
                    cache_dir: str | os.PathLike | None = None, progress: Progress | None = None,
                    params: str | os.PathLike | None = None) -> VehicleAnalysis:
    """Measure the vehicle's coupling strengths and decompose it into ordered submodels.

    Parameters
    ----------
    tear : "declared" or float, default="declared"
        Tear the couplings the model declares tearable, each refused if its lag error
        exceeds ``threshold``; or a float EPS (``--tear-below``, %): tear every
        state-carried coupling whose lag error (max |PRE|) is below EPS.
    threshold : float or None, default=None
        Largest accepted lag error of a declared tear (max |PRE|, %); None uses
        :data:`VEHICLE_THRESHOLD` (2.5 %).
    untearable : sequence of (str, str), default=()
        ``(consumer, port)`` couplings never torn.
    scenarios : sequence of str or Scenario, or None, default=None
        Bundled scenario names (:func:`surrosim.vehicle.list_scenarios`) or Scenario
        objects; None uses every bundled scenario (93 s of driving in all).
    seconds : float or None, default=None
        Use only the first ``seconds`` (s) of each scenario.
    sensitivity : bool, default=True
        Also measure the SALib strengths (Morris, then Sobol total indices).
    seed : int, default=0
        Seed of the sensitivity sampling.
    cache_dir : path or None, default=None
        Folder of the strength cache (default ``$SURROSIM_CACHE/analyze``, else
        ``~/.cache/surrosim/analyze``).
    progress : callable (done, total, label) or None, default=None
        Called as the measurement advances.
    params : path or None, default=None
        Vehicle parameter file (default the bundled Taurus-class values).

    Returns
    -------
    VehicleAnalysis

    Raises
    ------
    ValidationError
        For a bad argument, or a declared tear whose lag error exceeds ``threshold``
        (the message names the coupling and its error).

    Notes
    -----
    Lag error (coupling strength (a)): each state-carried coupling inside a circuit
    (engine -> powertrain ``engine_speed``, handling -> powertrain ``longitudinal_velocity``,
    tire -> powertrain ``wheel_speed``, handling -> vertical load ``longitudinal_velocity``,
    powertrain -> tire ``wheel_brake_torque``) is torn alone and the scenarios are rerun
    from the same start; mean and max |PRE| (paper eq. 1, with the floors of
    :data:`surrosim.evaluate.metrics.DEFAULT_FLOORS`) of the paper's six outputs
    (:data:`LAG_OUTPUTS`) against the untorn run, over every step of every scenario.

    Sensitivity (strength (b)): :func:`surrosim.decompose.system_sensitivity` with the
    ports' declared ranges and, for the states, the min/max each state reached in the
    reference runs of the same scenarios (held constant where it never moved).

    Threshold: measured on the six bundled scenarios (whole), the declared tears give
    max |PRE| 0.0009 % (vertical load ``longitudinal_velocity``), 0.23 % (powertrain
    ``longitudinal_velocity``) and 1.72 % (powertrain ``wheel_speed``: bounce in
    accel-brake at 3.0 s, under full throttle), with mean |PRE| at most 0.05 %. The decomposition package's generic 1 %
    would refuse the paper's own tear, so the vehicle uses 2.5 %: above every declared
    tear with margin, a quarter of the GSBM's target max PRE of 10 %. The body
    longitudinal acceleration (not a paper output) spikes to 23 % under the same tear during
    the 1-2 shift of accel-brake (3.93 s; 18 steps above 5 %), a change of the shift transient
    rather than a drift, and is left out of the comparison for that reason.

    Cache: the strengths are kept in one JSON file (atomic write) keyed by a hash of the
    parameter file, the scenario inputs (a bundled scenario by its recipe name, since it is
    built deterministically from the parameters and the model code, whose source is hashed
    too; a given Scenario by its driver inputs, road and start speed), the window and the
    compared outputs, so a second call reads them instead of simulating.
    """
    if not (tear == "declared" or (isinstance(tear, int | float) and not isinstance(tear, bool) and tear >= 0)):
        raise ValidationError(f"analyze_vehicle: tear = {tear!r} must be 'declared' or a lag-error threshold EPS >= 0 (%).")
    thr = VEHICLE_THRESHOLD if threshold is None else float(threshold)
    if not (np.isfinite(thr) and thr >= 0):
        raise ValidationError(f"analyze_vehicle: threshold = {threshold!r} must be a finite lag error >= 0 (max |PRE|, %).")
    if seconds is not None and not (np.isfinite(seconds) and seconds > 0):
        raise ValidationError(f"analyze_vehicle: seconds = {seconds!r} must be a positive window (s) or None.")
    scen: list[str | Scenario] = list(list_scenarios()) if scenarios is None else list(scenarios)
    known = list_scenarios()
    bad = [s for s in scen if not isinstance(s, Scenario) and s not in known]
    if bad or not scen:
        raise ValidationError(f"analyze_vehicle: scenarios {bad or scen!r} must be a non-empty list of Scenario objects "
                              f"or bundled names ({', '.join(known)}).")
    progress = progress or (lambda done, total, label: None)
    system = build_reference(params)
    couplings = tear_candidates(DSM.from_system(system), 0.0)  # every state-carried coupling in a circuit
    cols = tuple(LAG_OUTPUTS)
    params_text = Path(params).read_bytes() if params is not None else b"bundled"
    key_doc = {"params": hashlib.sha256(params_text).hexdigest(), "source": source_digest("system", "vehicle", "decompose"), "dt": system.dt,
               "scenarios": [_scenario_key(s, system.dt) for s in scen], "seconds": seconds, "outputs": cols,
               "floors": [DEFAULT_FLOORS.get(c) for c in cols], "couplings": couplings}
    key = hashlib.sha256(json.dumps(key_doc, sort_keys=True).encode()).hexdigest()
    path = Path(cache_dir) if cache_dir is not None else _cache_dir("analyze")
    path = path / f"vehicle_strengths_{key[:24]}.json"
    doc = _load_cache(path, key)
    from_cache = doc is not None
    if doc is None:
        doc = _measure(params, scen, seconds, cols, couplings, progress)
    sens: dict[tuple[str, str], dict[str, float]] = {}
    if sensitivity:
        stored = doc["sensitivity"].get(str(seed))
        if stored is None:
            progress(0, 1, "sensitivity (Morris, Sobol)")
            sr = {k: {s: tuple(r) for s, r in v.items()} for k, v in doc["state_ranges"].items()}
            stored = [{"consumer": c, "port": p, **v}
                      for (c, p), v in system_sensitivity(system, state_ranges=sr, seed=seed).items()]
            doc["sensitivity"][str(seed)] = stored
            from_cache = False
            progress(1, 1, "sensitivity measured")
        sens = {(e["consumer"], e["port"]): {"sobol_total": e["sobol_total"], "morris_mu_star": e["morris_mu_star"]}
                for e in stored}
    if not from_cache:
        write_json(path, {**doc, "format": _CACHE_FORMAT, "version": _CACHE_VERSION, "key": key})
    lag = {(e["consumer"], e["port"]): LagError((e["consumer"], e["port"]), e["mean"], e["max"])
           for e in doc["lag_errors"]}
    by_scn = {(e["consumer"], e["port"]): e["by_scenario"] for e in doc["lag_errors"]}
    dec = decompose(system, tear=tear, threshold=thr, untearable=untearable, lag_errors=lag,
                    sensitivities=sens or None)
    ranges = {k: {s: (float(r[0]), float(r[1])) for s, r in v.items()} for k, v in doc["state_ranges"].items()}
    return VehicleAnalysis(decomposition=dec, lag_errors=lag, lag_by_scenario=by_scn, sensitivities=sens,
                           state_ranges=ranges, scenarios=tuple(doc["scenarios"]), seconds=seconds, outputs=cols,
                           tear=tear, threshold=thr, from_cache=from_cache)
