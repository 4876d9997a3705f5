"""The design structure matrix (DSM): elements and marks, derived from a System or read from JSON.

Convention (paper section 5.2, Figures 5–6): **rows are receivers, columns are providers**; a
mark (i, j) means an output of element j is an input of element i. In a given order, a mark
above the diagonal (provider after receiver) is *feedback*.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import networkx as nx
import numpy as np

from .._checks import did_you_mean, is_finite_number
from .._jsonio import read_json
from ..errors import ValidationError

__all__ = ["Link", "Mark", "DSM", "feedback_marks", "CONVENTION"]

CONVENTION = ("rows are receivers, columns are providers; a mark (i, j) means an output of j "
              "is an input of i; marks above the diagonal are feedback")



@dataclass(frozen=True)
class Link:
    """One port carried by a mark: the provider's output ``port`` is an input of the receiver.

    Attributes
    ----------
    port : str
    direct : bool
        Some output of the receiver depends on the port within the step (feedthrough).
    state_carried : bool
        The provider computes the port from its states only (moves O(dt) per step), so it
        may be torn (taken from the previous step).
    tearable : str or None
        The receiver's declared reason for tearing it, or None.
    strengths : mapping of str to float
        Measured coupling strengths, e.g. ``lag_mean_pre``, ``lag_max_pre`` (%, paper eq. 1),
        ``sobol_total``, ``morris_mu_star`` (dimensionless).
    """

    port: str
    direct: bool = True
    state_carried: bool = False
    tearable: str | None = None
    strengths: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Mark:
    """One off-diagonal mark: ``provider`` feeds ``receiver`` through ``links`` (its ports).

    ``strength`` is the coupling strength given in a DSM file (None if not given). A mark read
    from a file carries no links.
    """

    receiver: str
    provider: str
    links: tuple[Link, ...] = ()
    strength: float | None = None

    @property
    def ports(self) -> tuple[str, ...]:
        """Names of the ports this mark carries."""
        return tuple(lk.port for lk in self.links)

    @property
    def direct(self) -> bool:
        """True if any of its ports is a direct (feedthrough) input of the receiver."""
        return any(lk.direct for lk in self.links) if self.links else True

    @property
    def state_carried(self) -> bool:
        """True if every port is computed from the provider's states only."""
        return bool(self.links) and all(lk.state_carried for lk in self.links)

    def strengths(self) -> dict[str, float]:
        """Strengths of the mark: the largest of each measured kind over its ports, plus ``given``."""
        out: dict[str, float] = {}
        for lk in self.links:
            for k, v in lk.strengths.items():
                out[k] = max(out.get(k, -np.inf), float(v))
        if self.strength is not None:
            out["given"] = float(self.strength)
        return out


@dataclass(frozen=True)
class DSM:
    """A design structure matrix: ordered elements and the marks between them (frozen).

    Parameters
    ----------
    elements : tuple of str
        Unique element names, in the original order (rows and columns of the original DSM).
    marks : tuple of Mark
        At most one mark per (receiver, provider) pair, never on the diagonal.

    Notes
    -----
    Rows are receivers, columns are providers; see :data:`CONVENTION`.
    """

    elements: tuple[str, ...]
    marks: tuple[Mark, ...]

    def __post_init__(self) -> None:
        problems = _problems(self.elements, [(m.provider, m.receiver) for m in self.marks])
        if problems:
            raise ValidationError("DSM: " + "; ".join(problems) + ".")

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_system(cls, system: Any) -> DSM:
        """Derive the DSM of a :class:`surrosim.system.System` from its port wiring.

        Elements are the subsystems in the System's schedule order; each mark holds one
        :class:`Link` per coupling port with its ``direct``, ``state_carried`` and ``tearable``.
        """
        elements = tuple(s.name for s in system.subsystems)
        links: dict[tuple[str, str], list[Link]] = {}
        for c in system.couplings:
            links.setdefault((c.consumer, c.producer), []).append(
                Link(c.port, direct=c.direct, state_carried=c.state_carried, tearable=c.tearable))
        marks = tuple(Mark(r, p, tuple(lk)) for (r, p), lk in links.items())
        return cls(elements, marks)

    @classmethod
    def from_json(cls, source: str | os.PathLike | Mapping[str, Any]) -> DSM:
        """Read a DSM from a JSON file or an already parsed mapping.

        The form is ``{"elements": ["A", "B", ...], "edges": [["A", "C"], ["B", "C", 0.4]]}``:
        ``[u, v]`` means u's output is an input of v, an optional third number is a coupling
        strength. Every problem (unknown element, self-loop, duplicate element or edge, wrong
        types) is collected and reported at once.
        """
        where = "DSM file"
        if not isinstance(source, str | os.PathLike):
            data = source
        else:
            where = f"DSM file {os.fspath(source)!r}"
            data = read_json(source, "DSM file")
        if not isinstance(data, Mapping):
            raise ValidationError(f"{where}: top level is {type(data).__name__}, expected an object "
                                  '{"elements": [...], "edges": [...]}.')
        problems: list[str] = []
        extra = sorted(set(data) - {"elements", "edges"})
        if extra:
            problems.append(f"unknown keys {extra} (expected 'elements' and 'edges')")
        elements = data.get("elements")
        edges = data.get("edges", [])
        if not isinstance(elements, list) or not elements:
            problems.append(f"'elements' = {elements!r} must be a non-empty list of names")
            elements = []
        bad = [e for e in elements if not isinstance(e, str) or not e]
        if bad:
            problems.append(f"'elements' holds {bad!r}, expected non-empty strings")
        if not isinstance(edges, list):
            problems.append(f"'edges' = {edges!r} must be a list of [provider, receiver(, strength)]")
            edges = []
        pairs: list[tuple[str, str]] = []
        strengths: list[float | None] = []
        for k, e in enumerate(edges):
            if (not isinstance(e, list) or len(e) not in (2, 3)
                    or not all(isinstance(x, str) for x in e[:2])):
                problems.append(f"edge {k} = {e!r} must be [provider, receiver] or [provider, receiver, strength] with names as strings")
                continue
            s = None
            if len(e) == 3:
                if isinstance(e[2], bool) or not is_finite_number(e[2]):
                    problems.append(f"edge {k} = {e!r}: strength {e[2]!r} must be a finite number")
                    continue
                s = float(e[2])
            pairs.append((e[0], e[1]))
            strengths.append(s)
        names = tuple(e for e in elements if isinstance(e, str))
        problems += _problems(names, pairs)
        if problems:
            raise ValidationError(f"{where}: {len(problems)} problem(s): " + "; ".join(problems) + ".")
        marks = tuple(Mark(receiver=v, provider=u, strength=s) for (u, v), s in zip(pairs, strengths, strict=True))
        return cls(names, marks)

    # ------------------------------------------------------------------ queries
    def index(self, element: str) -> int:
        """Position of ``element`` in the original order."""
        try:
            return self.elements.index(element)
        except ValueError:
            raise ValidationError(f"DSM: no element {element!r}{did_you_mean(element, self.elements)}.") from None

    def graph(self) -> nx.DiGraph:
        """The information-flow digraph: an edge provider → receiver per mark."""
        g = nx.DiGraph()
        g.add_nodes_from(self.elements)
        g.add_edges_from((m.provider, m.receiver) for m in self.marks)
        return g

    def mark(self, receiver: str, provider: str) -> Mark | None:
        """The mark (receiver, provider), or None."""
        for m in self.marks:
            if m.receiver == receiver and m.provider == provider:
                return m
        return None

    def check_order(self, order: Sequence[str], who: str = "DSM") -> tuple[str, ...]:
        """Return ``order`` as a tuple if it lists every element exactly once."""
        order = tuple(order)
        if sorted(order) != sorted(self.elements):
            missing = sorted(set(self.elements) - set(order))
            unknown = sorted(set(order) - set(self.elements))
            twice = sorted({e for e in order if order.count(e) > 1})
            raise ValidationError(f"{who}: order must list every element once (missing {missing}, unknown {unknown}, repeated {twice}).")
        return order

    def to_matrix(self, order: Sequence[str] | None = None, *, strength: str | None = None) -> np.ndarray:
        """The DSM as an ``(n, n)`` array in ``order`` (default: original), rows receivers.

        With ``strength=None`` an entry is 1 where there is a mark, else 0; with a strength
        name (``"lag_max_pre"``, ``"sobol_total"``, ``"given"``, ...) it is that measured
        value, NaN where a mark has none, 0 where there is no mark (a numerical DSM).
        """
        order = self.check_order(order if order is not None else self.elements)
        pos = {e: k for k, e in enumerate(order)}
        n = len(order)
        M = np.zeros((n, n))
        for m in self.marks:
            if strength is None:
                v = 1.0
            else:
                v = m.strengths().get(strength, np.nan)
            M[pos[m.receiver], pos[m.provider]] = v
        return M

    def subset(self, elements: Iterable[str]) -> DSM:
        """The DSM restricted to ``elements`` (kept in original order) and the marks among them."""
        keep = set(elements)
        return DSM(tuple(e for e in self.elements if e in keep),
                   tuple(m for m in self.marks if m.receiver in keep and m.provider in keep))

    def without(self, marks: Iterable[tuple[str, str]]) -> DSM:
        """The DSM with the given ``(receiver, provider)`` marks removed (torn)."""
        drop = set(marks)
        return DSM(self.elements, tuple(m for m in self.marks if (m.receiver, m.provider) not in drop))

    def with_strengths(self, kind: str, values: Mapping[tuple[str, str], float]) -> DSM:
        """A copy with measured strength ``kind`` set on links, keyed by ``(receiver, port)``."""
        marks = []
        for m in self.marks:
            links = tuple(replace(lk, strengths={**lk.strengths, kind: float(values[(m.receiver, lk.port)])})
                          if (m.receiver, lk.port) in values else lk for lk in m.links)
            marks.append(replace(m, links=links))
        return DSM(self.elements, tuple(marks))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: convention, elements and every mark with its ports."""
        return {
            "convention": CONVENTION,
            "elements": list(self.elements),
            "marks": [{"receiver": m.receiver, "provider": m.provider, "strength": m.strength,
                       "links": [{"port": lk.port, "direct": lk.direct, "state_carried": lk.state_carried,
                                  "tearable": lk.tearable, "strengths": dict(lk.strengths)} for lk in m.links]}
                      for m in self.marks],
        }


def _problems(elements: Sequence[str], pairs: Sequence[tuple[str, str]]) -> list[str]:
    problems = []
    dup = sorted({e for e in elements if list(elements).count(e) > 1})
    if dup:
        problems.append(f"elements {dup} are listed more than once")
    known = set(elements)
    seen = set()
    for u, v in pairs:
        for x in (u, v):
            if x not in known:
                problems.append(f"edge [{u!r}, {v!r}] names unknown element {x!r}{did_you_mean(x, elements)}")
        if u == v:
            problems.append(f"edge [{u!r}, {v!r}] is a self-loop (an element's own outputs are not a coupling)")
        if (u, v) in seen:
            problems.append(f"edge [{u!r}, {v!r}] is given more than once")
        seen.add((u, v))
    return problems


def feedback_marks(dsm: DSM, order: Sequence[str] | None = None) -> int:
    """Number of marks above the diagonal (provider after receiver) in ``order``.

    >>> d = DSM.from_json({"elements": ["A", "B"], "edges": [["A", "B"], ["B", "A"]]})
    >>> feedback_marks(d, ["A", "B"])
    1
    """
    order = dsm.check_order(order if order is not None else dsm.elements, "feedback_marks")
    pos = {e: k for k, e in enumerate(order)}
    return sum(1 for m in dsm.marks if pos[m.provider] > pos[m.receiver])
