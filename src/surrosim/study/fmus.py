"""A System of FMUs declared in the study file: ``[[fmus]]`` instances wired by ``[[connections]]``.

Each ``[[fmus]]`` table is one :class:`~surrosim.system.FMUSubsystem` (a co-simulation FMU, its
instance name, parameters and fixed start values); each ``[[connections]]`` table wires an
output of one instance to an input of another (``from = "a.y"``, ``to = "b.u"``, optionally
``tearable = "reason"``). A System wires ports by name, so a connection renames the consumer's
input (``ports=``) to the producer's output signal. Every input no connection feeds is an
external input of the study; inputs of the same name on several instances are one external
input (the gemseo-fmu pair's shared spring ``k2``), and one whose name is also an output
signal of the system is renamed ``<instance>_<name>`` so that it stays external.
Semantics: docs/study-format.md, "Systems of FMUs".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._checks import did_you_mean
from ..errors import SurrosimError, ValidationError
from ..system import FMUSubsystem, System

__all__ = ["FMUSpec", "ConnectionSpec", "FMUWiring", "fmu_system", "wire_fmus"]


@dataclass(frozen=True)
class FMUSpec:
    """One ``[[fmus]]`` table: the FMU file (absolute), the instance name (None: the FMU's
    snake_case model name), parameter values and fixed start values by the FMU's names, and
    renames of its ports (``ports``: FMU variable or port name -> signal name)."""

    path: Path
    name: str | None = None
    parameters: Mapping[str, Any] = field(default_factory=dict)
    start: Mapping[str, Any] = field(default_factory=dict)
    ports: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ConnectionSpec:
    """One ``[[connections]]`` table: ``source`` (``"a.y"``, an output) feeds ``target`` (``"b.u"``,
    an input); ``tearable`` is the declared reason it may be taken from the previous step."""

    source: str
    target: str
    tearable: str | None = None


@dataclass(frozen=True)
class FMUWiring:
    """What :func:`wire_fmus` built: the System, and how its signals came about.

    ``connected``: ``(source, target, signal)`` per connection; ``external``: each external
    input's signal -> the ``"instance.variable"`` inputs it feeds; ``renamed``: unconnected
    inputs renamed to stay external (``"instance.variable"`` -> signal).
    """

    system: System
    connected: tuple[tuple[str, str, str], ...]
    external: dict[str, tuple[str, ...]]
    renamed: dict[str, str]


def _split(ref: Any) -> tuple[str, str] | None:
    if not isinstance(ref, str):
        return None
    inst, dot, var = ref.partition(".")
    return (inst, var) if dot and inst and var else None


def wire_fmus(fmus: Sequence[FMUSpec], connections: Sequence[ConnectionSpec], dt: float
              ) -> tuple[FMUWiring | None, list[str]]:
    """The System of ``fmus`` wired by ``connections`` at macro step ``dt``, or the problems.

    Returns ``(wiring, [])`` or ``(None, problems)``, each problem ``"<key>: <what is wrong>"``
    with the study file's key (``fmus[0].path``, ``connections[1].to``, ...), all of them at once.
    """
    problems: list[str] = []
    probes: list[FMUSubsystem | None] = []
    for k, f in enumerate(fmus):
        try:   # the file alone: missing, not an FMU, Model Exchange only, no binary, FMI version
            probes.append(FMUSubsystem(f.path, name=f.name))
        except (ValidationError, SurrosimError) as exc:
            problems.append(f"fmus[{k}].path: {exc}")
            probes.append(None)
    names: dict[str, int] = {}
    for k, sub in enumerate(probes):
        if sub is None:
            continue
        if sub.name in names:
            problems.append(f"fmus[{k}].name: instance name {sub.name!r} is used by fmus[{names[sub.name]}] too; "
                            f"give each instance its own name")
        else:
            names[sub.name] = k
    subs = {s.name: s for s in probes if s is not None}
    spec_of = {s.name: fmus[k] for k, s in enumerate(probes) if s is not None}

    def port_of(sub: FMUSubsystem, var: str, want: str) -> str | None:
        """The (un-renamed) port of ``sub`` named ``var`` (FMU or port name) of causality ``want``."""
        ports = sub.inputs if want == "input" else sub.outputs
        by_fmu = {sub.fmu_variables[p.name]: p.name for p in ports}
        if var in by_fmu:
            return by_fmu[var]
        if var in {p.name for p in ports}:
            return var
        return None

    def lookup(ref: Any, key: str, want: str) -> tuple[str, str] | None:
        parts = _split(ref)
        if parts is None:
            problems.append(f"{key}: {ref!r} must be '<instance>.<variable>' (e.g. 'left.x1')")
            return None
        inst, var = parts
        sub = subs.get(inst)
        if sub is None:
            if probes and all(p is not None for p in probes):
                problems.append(f"{key}: {inst!r} is not an FMU instance{did_you_mean(inst, subs)} "
                                f"(instances: {', '.join(subs)})")
            return None
        port = port_of(sub, var, want)
        if port is None:
            other = port_of(sub, var, "output" if want == "input" else "input")
            if other is not None:
                problems.append(f"{key}: {ref!r} is an {'output' if want == 'input' else 'input'} of {inst!r}; "
                                f"a connection goes from an output to an input")
            else:
                ports = sub.inputs if want == "input" else sub.outputs
                cands = [sub.fmu_variables[p.name] for p in ports]
                problems.append(f"{key}: {inst!r} has no {want} {var!r}{did_you_mean(var, cands)} "
                                f"(its {want}s: {', '.join(cands) or 'none'})")
            return None
        return inst, port

    # user renames first (ports), to know every output's signal name
    renames: dict[str, dict[str, str]] = {}
    for inst, sub in subs.items():
        ren: dict[str, str] = {}
        for key, new in dict(spec_of[inst].ports).items():
            port = port_of(sub, key, "input") or port_of(sub, key, "output")
            if port is None:
                cands = list(sub.fmu_variables.values())
                problems.append(f"fmus[{names[inst]}].ports: {key!r} is not a port of {inst!r}"
                                f"{did_you_mean(str(key), cands)} (its ports: {', '.join(cands)})")
                continue
            if not isinstance(new, str) or not new.isidentifier():
                problems.append(f"fmus[{names[inst]}].ports.{key}: {new!r} must be an identifier (a signal name)")
                continue
            ren[port] = new
        renames[inst] = ren

    def signal(inst: str, port: str) -> str:
        return renames.get(inst, {}).get(port, port)

    producers: dict[str, list[str]] = {}
    for inst, sub in subs.items():
        for p in sub.outputs:
            producers.setdefault(signal(inst, p.name), []).append(inst)
    for sig, who in producers.items():
        if len(who) > 1:
            ks = [f"fmus[{names[w]}]" for w in who]
            problems.append(f"fmus: output signal {sig!r} is produced by {' and '.join(repr(w) for w in who)} "
                            f"({', '.join(ks)}); rename it on all but one with ports = {{{sig} = \"{sig}_{who[1]}\"}}")

    tearable: dict[str, dict[str, str]] = {}
    fed: dict[tuple[str, str], int] = {}
    connected: list[tuple[str, str, str]] = []
    for k, c in enumerate(connections):
        src = lookup(c.source, f"connections[{k}].from", "output")
        dst = lookup(c.target, f"connections[{k}].to", "input")
        if src is None or dst is None:
            continue
        if dst in fed:
            problems.append(f"connections[{k}].to: {c.target!r} is connected twice (connections[{fed[dst]}] feeds it "
                            f"already); an input takes one output")
            continue
        fed[dst] = k
        sp, dp = subs[src[0]].port(src[1]), subs[dst[0]].port(dst[1])
        if sp.unit != dp.unit:
            problems.append(f"connections[{k}]: {c.source!r} is in {sp.unit!r} but {c.target!r} in {dp.unit!r}; "
                            f"connected variables must have the same unit")
            continue
        if sp.size != dp.size:
            problems.append(f"connections[{k}]: {c.source!r} has size {sp.size} but {c.target!r} size {dp.size}")
            continue
        if dst[1] in renames[dst[0]] and renames[dst[0]][dst[1]] != signal(*src):
            problems.append(f"connections[{k}].to: {c.target!r} is renamed by fmus[{names[dst[0]]}].ports too; "
                            f"a connected input takes its producer's signal name")
            continue
        renames[dst[0]][dst[1]] = signal(*src)
        connected.append((c.source, c.target, signal(*src)))
        if c.tearable is not None:
            tearable.setdefault(dst[0], {})[dst[1]] = c.tearable
    if problems:
        return None, problems

    # unconnected inputs: external; renamed if an output of the system has their name
    outputs = set(producers)
    renamed: dict[str, str] = {}
    external: dict[str, list[str]] = {}
    for inst, sub in subs.items():
        for p in sub.inputs:
            ref = f"{inst}.{sub.fmu_variables[p.name]}"
            if (inst, p.name) in fed:
                continue
            sig = signal(inst, p.name)
            if sig in outputs:
                sig = f"{inst}_{sig}"
                renames[inst][p.name] = sig
                renamed[ref] = sig
            external.setdefault(sig, []).append(ref)
    built = []
    for inst in subs:
        f = spec_of[inst]
        try:
            built.append(FMUSubsystem(f.path, name=inst, parameters=dict(f.parameters) or None,
                                      start=dict(f.start) or None, ports=renames[inst] or None,
                                      tearable=tearable.get(inst) or None))
        except (ValidationError, SurrosimError) as exc:
            problems.append(f"fmus[{names[inst]}]: {exc}")
    if problems:
        return None, problems
    try:
        system = System(built, dt=dt, name="fmus")
    except (ValidationError, SurrosimError) as exc:
        return None, [f"connections: {exc}"]
    return FMUWiring(system, tuple(connected), {k: tuple(v) for k, v in external.items()}, renamed), []


def fmu_system(fmus: Sequence[FMUSpec], connections: Sequence[ConnectionSpec], dt: float) -> System:
    """The System of :func:`wire_fmus`, or a ValidationError listing every problem."""
    wiring, problems = wire_fmus(fmus, connections, dt)
    if wiring is None:
        raise ValidationError("FMU system: " + "; ".join(problems) + ".")
    return wiring.system
