"""decompose(): tearing, sink removal, partitioning and sequencing of a System or DSM in one call.

Also the function behind ``surrosim analyze --dsm FILE.json``. Works on any System: it knows
nothing of the vehicle.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import networkx as nx

from ..errors import ValidationError
from ..system import System
from .dsm import DSM, feedback_marks
from .partition import partition, remove_sinks
from .result import Decomposition, Submodel, TornCoupling
from .sequence import EXACT_LIMIT, sequence
from .tearing import DEFAULT_THRESHOLD, LagError, select_tears
from .tearing import lag_errors as _lag_errors

__all__ = ["decompose", "analyze_dsm_json", "tear_candidates"]


def tear_candidates(dsm: DSM, tear: str | float = "declared",
                    untearable: Iterable[tuple[str, str]] = ()) -> list[tuple[str, str]]:
    """``(consumer, port)`` couplings whose lag error a tear decision needs.

    State-carried ports of marks inside a circuit (declared tearable ones only, for
    ``tear="declared"``), less the untearable ones.
    """
    never = {tuple(c) for c in untearable}
    comp = {e: k for k, c in enumerate(nx.strongly_connected_components(dsm.graph())) for e in c}
    return [(m.receiver, lk.port) for m in dsm.marks if comp[m.receiver] == comp[m.provider]
            for lk in m.links if lk.state_carried and (tear != "declared" or lk.tearable is not None)
            and (m.receiver, lk.port) not in never]


def decompose(system_or_dsm: System | DSM, *, tear: str | float = "declared",
              threshold: float = DEFAULT_THRESHOLD, untearable: Iterable[tuple[str, str]] = (),
              lag_errors: Mapping[tuple[str, str], LagError] | None = None,
              sensitivities: Mapping[tuple[str, str], Mapping[str, float]] | None = None,
              inputs: Any = None, outputs: Sequence[str] | None = None, environment: Any = None,
              verify: bool = True, exact_limit: int = EXACT_LIMIT, pooled: bool = False) -> Decomposition:
    """Decompose a System (or a DSM) into ordered submodels.

    Parameters
    ----------
    system_or_dsm : System or DSM
        A System's DSM is derived from its wiring (:meth:`DSM.from_system`).
    tear : "declared" or float, default="declared"
        Tear the declared tearable couplings (each verified against ``threshold``), or every
        state-carried coupling whose lag error (max |PRE|, %) is below this EPS.
    threshold : float, default=1.0
        Largest lag error (max |PRE|, %) accepted for a declared tear.
    untearable : iterable of (str, str), default=()
        ``(consumer, port)`` couplings never torn.
    lag_errors : mapping of (str, str) to LagError or None, default=None
        Lag errors measured already (e.g. by :func:`lag_errors`); those missing are measured
        over ``inputs``.
    sensitivities : mapping of (str, str) to dict or None, default=None
        Sensitivity strengths by coupling (from :func:`system_sensitivity`), stored on the DSM.
    inputs : array or sequence of arrays or None, default=None
        Scenario external inputs for the lag-error runs (see :func:`lag_errors`).
    outputs : sequence of str or None, default=None
        Output columns the lag error compares (default every subsystem output).
    environment : Environment or None, default=None
        Passed to the lag-error runs.
    verify : bool, default=True
        Refuse unmeasured declared tears (see :func:`select_tears`).
    pooled : bool, default=False
        Lag errors measured here scale each output by its largest magnitude over all the
        ``inputs`` runs (see :func:`lag_errors`), not run by run.
    exact_limit : int, default=12
        Largest block sequenced exactly (see :func:`sequence`).

    Returns
    -------
    Decomposition

    Notes
    -----
    Steps (paper sections 3 and 5.2): measure the tear candidates; tear; split off the sinks
    (one submodel each, at the end); partition the rest into circuits in cascade order;
    sequence each circuit to minimise feedback. Each circuit and each sink is one submodel.
    """
    system = system_or_dsm if isinstance(system_or_dsm, System) else None
    if system is None and not isinstance(system_or_dsm, DSM):
        raise ValidationError(f"decompose: expected a System or a DSM, got {type(system_or_dsm).__name__}.")
    dsm = DSM.from_system(system) if system is not None else system_or_dsm
    untearable = [tuple(c) for c in untearable]
    measured = dict(lag_errors or {})
    if system is not None:
        need = [c for c in tear_candidates(dsm, tear, untearable) if c not in measured]
        if need and inputs is not None:
            measured.update(_lag_errors(system, inputs, need, outputs=outputs, environment=environment,
                                        pooled=pooled))
    if measured:
        dsm = dsm.with_strengths("lag_max_pre", {c: e.max_pre for c, e in measured.items()})
        dsm = dsm.with_strengths("lag_mean_pre", {c: e.mean_pre for c, e in measured.items()})
    for kind in ("sobol_total", "morris_mu_star"):
        vals = {c: v[kind] for c, v in (sensitivities or {}).items() if kind in v}
        if vals:
            dsm = dsm.with_strengths(kind, vals)

    choice = select_tears(dsm, tear, threshold=threshold, untearable=untearable, verify=verify)
    torn_dsm = dsm.without(choice.marks)
    core, sinks = remove_sinks(torn_dsm)
    blocks = [tuple(sequence(torn_dsm, b, exact_limit=exact_limit)) for b in partition(core)]
    blocks += [(s,) for s in sinks]
    order = tuple(e for b in blocks for e in b)

    strengths = {(m.receiver, lk.port): lk.strengths for m in dsm.marks for lk in m.links}
    torn = tuple(TornCoupling(r, p, port, why, strengths[(r, port)].get("lag_mean_pre"),
                              strengths[(r, port)].get("lag_max_pre"), strengths[(r, port)].get("sobol_total"))
                 for r, p, port, why in choice.torn)
    submodels = tuple(_submodel(k, b, b[0] in sinks and len(b) == 1, dsm, torn_dsm, torn, system)
                      for k, b in enumerate(blocks))
    return Decomposition(dsm=dsm, order=order, blocks=tuple(blocks), sinks=sinks, submodels=submodels,
                         torn=torn, kept=choice.kept, feedback_original=feedback_marks(dsm),
                         feedback_ordered=feedback_marks(dsm, order),
                         feedback_untorn=feedback_marks(torn_dsm, order))


def _submodel(k: int, members: tuple[str, ...], sink: bool, dsm: DSM, torn_dsm: DSM,
              torn: tuple[TornCoupling, ...], system: System | None) -> Submodel:
    inside = set(members)
    coupled: list[tuple[str, str | None]] = []
    for m in torn_dsm.marks:
        if m.receiver in inside and m.provider not in inside:
            coupled += [(m.provider, lk.port) for lk in m.links
                        if not any(t.consumer == m.receiver and t.port == lk.port for t in torn)] \
                if m.links else [(m.provider, None)]
    ext: tuple[str, ...] = ()
    outs: tuple[str, ...] = ()
    if system is not None:
        ext_names = {p.name for p in system.external_inputs}
        ext = tuple(dict.fromkeys(p.name for e in members for p in system.subsystem(e).inputs if p.name in ext_names))
        outs = tuple(p.name for e in members for p in system.subsystem(e).outputs)
    return Submodel(name=f"submodel_{k + 1}", members=members, external_inputs=ext,
                    coupled_inputs=tuple(dict.fromkeys(coupled)),
                    torn_inputs=tuple(t for t in torn if t.consumer in inside), outputs=outs, sink=sink)


def analyze_dsm_json(path: str | os.PathLike | Mapping[str, Any]) -> dict[str, Any]:
    """Analyse a DSM JSON file for ``surrosim analyze --dsm FILE.json --json``.

    Returns a JSON-ready dict with at least ``order`` (sequenced element order), ``blocks``
    (circuits in cascade order, sinks last) and ``feedback_marks`` (marks above the diagonal
    in ``order``), plus the convention, both matrices and the original feedback count.
    """
    return decompose(DSM.from_json(path)).to_dict()
