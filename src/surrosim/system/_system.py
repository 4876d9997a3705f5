"""System: subsystems wired by port name, external inputs found, every wiring error collected."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from .._checks import check_positive, did_you_mean
from ..errors import ValidationError, WiringError
from ._ports import Port
from ._solve import FixedPoint
from ._subsystem import Subsystem

__all__ = ["System", "Coupling", "Group"]


@dataclass(frozen=True)
class Coupling:
    """One wire: ``producer``'s output ``port`` is an input of ``consumer``.

    ``direct`` is True when some output of the consumer depends on the port within the step
    (the coupling takes part in algebraic loops); ``state_carried`` is True when the
    producer computes the port from its states only, so the value moves O(dt) per step
    and taking it from the previous step is a candidate tear. ``tearable`` holds the
    consumer's declared reason, or None.
    """

    producer: str
    consumer: str
    port: str
    direct: bool
    state_carried: bool
    tearable: str | None


@dataclass(frozen=True)
class Group:
    """Consecutive subsystems of the schedule solved together; ``loop`` if they need iteration."""

    members: tuple[str, ...]
    loop: bool


class System:
    """Subsystems wired by port name, run in a schedule with fixed-point loops.

    Parameters
    ----------
    subsystems : sequence of Subsystem
        Unique, non-empty names.
    external : iterable of str or None, default=None
        Names of inputs fed from outside. ``None`` lets the System find them: every input no
        subsystem produces. Given, any other unproduced input is an error.
    order : sequence of str or None, default=None
        Schedule: subsystem names in execution order (default: the given order). The DSM
        sequencing of :mod:`surrosim.decompose` supplies a good one.
    torn : iterable of (str, str), default=()
        ``(consumer, port)`` couplings read from the previous step instead of within it.
    solver : FixedPoint or None, default=None
        Settings of the Gauss–Seidel loops (default ``FixedPoint()``).
    dt : float, default=1e-3
        Macro step (s).
    name : str, default="system"

    Notes
    -----
    A coupling is *feedback* when its producer runs after its consumer in the schedule. Only
    feedback into a *direct* input (one some consumer output depends on within the step)
    needs iteration; every span of the schedule joined by such feedback becomes one loop
    group, solved by Gauss–Seidel on the outputs. Feedback into a non-direct input needs no
    iteration: that input is only used by the state update, after all outputs are known.
    """

    def __init__(self, subsystems: Sequence[Subsystem], *, external: Iterable[str] | None = None,
                 order: Sequence[str] | None = None, torn: Iterable[tuple[str, str]] = (),
                 solver: FixedPoint | None = None, dt: float = 1e-3, name: str = "system"):
        self.name = name
        self.dt = check_positive(f"System {name!r}", "dt", dt)
        self.solver = solver if solver is not None else FixedPoint()
        who = f"System {name!r}"
        problems: list[str] = []
        subs = list(subsystems)
        if not subs:
            raise WiringError(who, ["no subsystems given"])
        for s in subs:
            if not isinstance(s, Subsystem):
                raise WiringError(who, [f"{s!r} is not a Subsystem"])
        names = [s.name for s in subs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise WiringError(who, [f"subsystem names {dup} are used more than once; give each instance its own "
                                    f"name= (and its own signal names with ports=)"])
        by_name = {s.name: s for s in subs}

        # who produces each port
        producer: dict[str, tuple[str, Port]] = {}
        for s in subs:
            for p in s.outputs:
                if p.name in producer:
                    first = by_name[producer[p.name][0]]
                    key = s.class_port_name(p.name)
                    same = " (two instances of one class)" if type(first) is type(s) else ""
                    problems.append(f"port {p.name!r} is produced twice: by {first.name!r} and by {s.name!r}{same}; "
                                    f"give an instance its own signal name with ports=, e.g. "
                                    f"{type(s).__name__}(..., name={s.name!r}, ports={{{key!r}: '{p.name}_{s.name}'}})")
                else:
                    producer[p.name] = (s.name, p)
        # consumers, externals, unit and size agreement
        ext_decl = None if external is None else list(external)
        ext_ports: dict[str, tuple[str, Port]] = {}
        for s in subs:
            for p in s.inputs:
                if p.name in producer:
                    pname, pp = producer[p.name]
                    if pname == s.name:
                        problems.append(f"{s.name!r} reads its own output {p.name!r}; keep it as a State")
                    if pp.unit != p.unit:
                        problems.append(f"port {p.name!r}: {pname!r} produces it in {pp.unit!r} but {s.name!r} reads it in {p.unit!r}")
                    if pp.size != p.size:
                        problems.append(f"port {p.name!r}: {pname!r} produces {pp.size} elements but {s.name!r} reads {p.size}")
                    if ext_decl is not None and p.name in ext_decl:
                        problems.append(f"port {p.name!r} is declared external but is produced by {pname!r}")
                    continue
                if ext_decl is not None and p.name not in ext_decl:
                    close = difflib.get_close_matches(p.name, list(producer), n=1, cutoff=0.6)
                    hint = f"; did you mean {close[0]!r} (output of {producer[close[0]][0]!r})?" if close else ""
                    problems.append(f"input {p.name!r} of {s.name!r} is produced by no subsystem and not declared external{hint}")
                    continue
                if p.name in ext_ports:
                    first, fp = ext_ports[p.name]
                    if fp.unit != p.unit or fp.size != p.size:
                        problems.append(f"external input {p.name!r}: {first!r} reads it as {fp.size}x{fp.unit!r}, {s.name!r} as {p.size}x{p.unit!r}")
                else:
                    ext_ports[p.name] = (s.name, p)
        if ext_decl is not None:
            for e in ext_decl:
                if e not in ext_ports and e not in producer:
                    problems.append(f"declared external input {e!r} is read by no subsystem")
        # schedule
        sched = list(order) if order is not None else names
        for n in sched:
            if n not in by_name:
                problems.append(f"schedule names unknown subsystem {n!r}{did_you_mean(n, names)}")
        if len(set(sched)) != len(sched) or set(sched) != set(names):
            missing = sorted(set(names) - set(sched))
            twice = sorted({n for n in sched if sched.count(n) > 1})
            if missing or twice:
                problems.append(f"schedule must list every subsystem once (missing {missing}, repeated {twice})")
        torn_set = set()
        for c, port in torn:
            if c not in by_name:
                problems.append(f"torn coupling names unknown subsystem {c!r}{did_you_mean(c, names)}")
            elif port not in {p.name for p in by_name[c].inputs}:
                problems.append(f"torn coupling: {c!r} has no input {port!r}")
            elif port not in producer:
                problems.append(f"torn coupling ({c!r}, {port!r}) is an external input, not a coupling")
            else:
                torn_set.add((c, port))
        if problems:
            raise WiringError(who, problems)

        self.subsystems: tuple[Subsystem, ...] = tuple(by_name[n] for n in sched)
        self.torn: frozenset[tuple[str, str]] = frozenset(torn_set)
        self.external_inputs: tuple[Port, ...] = tuple(p for _, p in ext_ports.values())
        self.producer = {k: v[0] for k, v in producer.items()}
        couplings = []
        for s in self.subsystems:
            for p in s.inputs:
                if p.name in producer:
                    pname = producer[p.name][0]
                    prod = by_name[pname]
                    couplings.append(Coupling(
                        producer=pname, consumer=s.name, port=p.name, direct=s.is_direct(p.name),
                        state_carried=len(prod.direct_inputs(p.name)) == 0,
                        tearable=s.tearable.get(p.name)))
        self.couplings: tuple[Coupling, ...] = tuple(couplings)
        self.groups: tuple[Group, ...] = self._groups()

    # ------------------------------------------------------------------ structure
    def subsystem(self, name: str) -> Subsystem:
        """Return the subsystem called ``name``."""
        for s in self.subsystems:
            if s.name == name:
                return s
        raise ValidationError(f"System {self.name!r}: no subsystem {name!r}{did_you_mean(name, [s.name for s in self.subsystems])}.")

    def _groups(self) -> tuple[Group, ...]:
        pos = {s.name: k for k, s in enumerate(self.subsystems)}
        n = len(self.subsystems)
        reach = list(range(n))  # reach[i]: last index the span starting at i must include
        for c in self.couplings:
            if not c.direct or (c.consumer, c.port) in self.torn:
                continue
            i, j = pos[c.consumer], pos[c.producer]
            if j > i:
                reach[i] = max(reach[i], j)
        groups, k = [], 0
        while k < n:
            end, m = reach[k], k
            while m <= end:
                end = max(end, reach[m])
                m += 1
            members = tuple(s.name for s in self.subsystems[k:end + 1])
            groups.append(Group(members, loop=end > k))
            k = end + 1
        return tuple(groups)

    @property
    def signals(self) -> tuple[Port, ...]:
        """Every signal of the system: external inputs, then each subsystem's outputs."""
        return self.external_inputs + tuple(p for s in self.subsystems for p in s.outputs)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Flattened column names of the external inputs."""
        return tuple(c for p in self.external_inputs for c in p.columns)

    def __repr__(self) -> str:
        groups = " -> ".join(("{" + ", ".join(g.members) + "}") if g.loop else g.members[0] for g in self.groups)
        return f"System({self.name!r}: {groups})"
