"""A System of FMUs from an SSP 1.0 file (``.ssp``): its ``SystemStructure.ssd``, read by FMPy.

The FMI project's System Structure and Parameterization standard packs the FMUs of a system
(``resources/*.fmu``), their connections and parameter values into one zip archive. A study
gives it as ``[system] ssp = "model.ssp"``; it becomes the same :class:`FMUSpec` and
:class:`ConnectionSpec` tables as ``[[fmus]]`` and ``[[connections]]`` (docs/study-format.md,
"Systems of FMUs"), then is wired by :func:`~surrosim.study.fmus.wire_fmus`:

- each ``<Component>`` of type ``application/x-fmu-sharedlibrary`` is one FMU instance named
  after the component, its file extracted once into the surrosim cache (``ssp/<sha256>/``);
- each ``<Connection>`` between two components is a connection; one from a system input
  connector names the external input it feeds after that connector, one to a system output
  connector names the output signal after it;
- each ``<ParameterBinding>`` (inline ``<ParameterValues>`` or an ``.ssv`` file in the archive;
  on a component, or on the system with ``<component>.<variable>`` names) sets the FMU's
  parameters, and the start values of its states (locals with ``initial="exact"``/``"approx"``)
  fixed for every run.

SSP cannot say that a connection may be lagged either: ``[system.tearable]`` declares it,
keyed by the connection's end (``"<component>.<input>" = "reason"``). Not taken, each refused
with the reason: nested systems, signal dictionaries, parameter mappings (``.ssm``), linear
transformations on connections, components that are no FMUs or live outside the archive, and
parameter values bound to an input (an input is the study's: give it a range in ``[inputs]``).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

from .._cache import cache_dir
from .fmus import ConnectionSpec, FMUSpec

__all__ = ["read_ssp"]

FMU_TYPE = "application/x-fmu-sharedlibrary"


def _extract(path: Path, sources: list[str]) -> Path:
    """The archive's ``sources`` unzipped into ``cache/ssp/<sha256 of the archive>/`` (once: a
    finished folder is reused; a new one is filled beside it and renamed into place)."""
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    root = cache_dir("ssp")
    done = root / sha
    if all((done / s).is_file() for s in sources):
        return done
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{sha[:12]}-", dir=root))
    try:
        with zipfile.ZipFile(path) as z:
            for s in sources:
                target = (tmp / s).resolve()
                if not str(target).startswith(str(tmp.resolve()) + os.sep):
                    raise ValueError(f"component source {s!r} leaves the archive")
                target.parent.mkdir(parents=True, exist_ok=True)
                with z.open(s) as src, open(target, "wb") as dst:
                    shutil.copyfileobj(src, dst)
        if all((done / s).is_file() for s in sources):   # another process finished first: use its folder
            return done
        if done.exists():   # an older, partial folder
            shutil.rmtree(done, ignore_errors=True)
        try:
            os.replace(tmp, done)
        except OSError:
            if not all((done / s).is_file() for s in sources):   # not a process that just filled it
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return done


def _unit(v: Any) -> str | None:
    return v.unit or (v.declaredType.unit if v.declaredType is not None else None)


def _value(p: Any, v: Any) -> tuple[Any, str | None]:
    """A parameter's value as Python for the FMU variable ``v``, or why it cannot be taken."""
    text = p.value
    if p.type in ("Real",):
        if p.unit and p.unit != (_unit(v) or p.unit):   # surrosim converts no units
            return None, f"is given in {p.unit!r}, the FMU's variable is in {_unit(v)!r}; give it in {_unit(v)!r}"
        try:
            return float(text), None
        except (TypeError, ValueError):
            return None, f"value {text!r} is not a number"
    if p.type == "Enumeration":   # SSV names the item
        items = {i.name: i.value for i in (getattr(v.declaredType, "items", None) or ())}
        if text in items:
            return int(items[text]), None
        return None, f"value {text!r} is not an item of its enumeration (items: {sorted(items)})"
    if p.type == "Integer":
        try:
            return int(text), None
        except (TypeError, ValueError):
            return None, f"value {text!r} is not an integer"
    if p.type == "Boolean":
        if str(text).lower() in ("true", "1"):
            return True, None
        if str(text).lower() in ("false", "0"):
            return False, None
        return None, f"value {text!r} is not a Boolean"
    return None, f"is of type {p.type}; only Real, Integer, Enumeration and Boolean values are taken"


def read_ssp(path: Path, tearable: Mapping[str, str] | None = None
             ) -> tuple[tuple[FMUSpec, ...], tuple[ConnectionSpec, ...], list[str]]:
    """The FMUs and connections of an SSP 1.0 file, and every problem (``"system.ssp: ..."``).

    ``tearable``: ``{"<component>.<input>": reason}`` for connections that may be taken from the
    previous step.
    """
    key = "system.ssp"
    problems: list[str] = []
    try:
        from fmpy import read_model_description
        from fmpy.ssp.ssd import read_ssd
    except ImportError as exc:
        return (), (), [f"{key}: reading an SSP file needs FMPy and lxml ({exc}); pip install 'surrosim[fmu]'"]
    if not zipfile.is_zipfile(path):
        return (), (), [f"{key}: {str(path)!r} is not an SSP file (an .ssp is a zip archive holding "
                        f"SystemStructure.ssd)"]
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    if "SystemStructure.ssd" not in names:
        return (), (), [f"{key}: {str(path)!r} has no SystemStructure.ssd at its top level"]
    try:
        ssd = read_ssd(str(path), validate=True)
    except Exception as exc:   # FMPy: schema findings, XML syntax, a missing .ssv
        return (), (), [f"{key}: {str(path)!r}: its SystemStructure.ssd cannot be read ({exc})"]
    # transformations on connections (ssc:LinearTransformation and the mapping ones): read from the XML
    # itself, as FMPy 0.3.32 looks for them in the wrong namespace and would drop them silently
    with zipfile.ZipFile(path) as z:
        tree = ElementTree.fromstring(z.read("SystemStructure.ssd"))
    for c in tree.iter():
        if c.tag.endswith("}Connection"):
            kinds = [t.tag.rsplit("}", 1)[-1] for t in c if t.tag.endswith("Transformation")]
            if kinds:
                problems.append(f"{key}: connection {c.get('startElement') or '(system)'}.{c.get('startConnector')} "
                                f"-> {c.get('endElement') or '(system)'}.{c.get('endConnector')} has a "
                                f"{kinds[0]}, which is not supported (connect variables of the same unit and scale)")
    if not str(ssd.version or "").startswith("1."):
        problems.append(f"{key}: SSP version {ssd.version!r}; surrosim reads SSP 1.0 files")
    system = ssd.system
    comps = []
    for e in system.elements:
        kind = type(e).__name__
        if kind == "System":
            problems.append(f"{key}: nested system {e.name!r}: surrosim takes one flat system of FMUs "
                            f"(flatten it in the authoring tool)")
        elif kind == "Component":
            if (e.type or FMU_TYPE) != FMU_TYPE:
                problems.append(f"{key}: component {e.name!r} is of type {e.type!r}, not an FMU ({FMU_TYPE})")
            elif not e.source or e.source not in names:
                problems.append(f"{key}: component {e.name!r}: its source {e.source!r} is not a file in the archive")
            elif not str(e.name or "").isidentifier():
                problems.append(f"{key}: component name {e.name!r} must be an identifier (it names the instance)")
            else:
                comps.append(e)
        else:
            problems.append(f"{key}: {kind} {getattr(e, 'name', '')!r} is not taken (signal dictionaries are not "
                            f"supported)")
    if system.signalDictionaries:
        problems.append(f"{key}: signal dictionaries are not supported")
    if problems:
        return (), (), list(dict.fromkeys(problems))
    try:
        folder = _extract(path, [c.source for c in comps])
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        return (), (), [f"{key}: cannot extract the FMUs into the cache ({exc})"]
    files = {c.name: folder / c.source for c in comps}
    variables: dict[str, dict[str, Any]] = {}
    for c in comps:
        try:
            md = read_model_description(str(files[c.name]))
            variables[c.name] = {v.name: v for v in md.modelVariables}
        except Exception as exc:
            problems.append(f"{key}: component {c.name!r}: {c.source!r} is not a readable FMU ({exc})")
    if problems:
        return (), (), problems

    params: dict[str, dict[str, Any]] = {c.name: {} for c in comps}
    starts: dict[str, dict[str, Any]] = {c.name: {} for c in comps}

    def bind(owner: str | None, binding: Any) -> None:
        where = f"component {owner!r}" if owner else "the system"
        if binding.parameterMapping:
            problems.append(f"{key}: {where}: parameter mappings (.ssm) are not supported; give the values "
                            f"under the variables' own names")
            return
        for pset in binding.parameterValues:
            for p in pset.parameters:
                name = (binding.prefix or "") + p.name
                inst, var = owner, name
                if owner is None:
                    inst, _, var = name.partition(".")
                    if inst not in variables or not var:
                        problems.append(f"{key}: the system binds {name!r}, which names no component's variable "
                                        f"('<component>.<variable>')")
                        continue
                v = variables[inst].get(var)
                if v is None:
                    problems.append(f"{key}: {where} binds {var!r}, which is no variable of {files[inst].name}")
                    continue
                value, why = _value(p, v)
                if why:
                    problems.append(f"{key}: {where}: parameter {var!r} {why}")
                elif v.causality == "parameter":
                    params[inst][var] = value
                elif v.causality == "input":
                    problems.append(f"{key}: {where} binds the input {var!r}; an input is the study's (give it a "
                                    f"range in [inputs], or export it from the model as a parameter)")
                else:
                    starts[inst][var] = value   # FMUSubsystem checks that its start value may be set

    for b in system.parameterBindings:
        bind(None, b)
    for c in comps:
        for b in c.parameterBindings:
            bind(c.name, b)

    ports: dict[str, dict[str, str]] = {c.name: {} for c in comps}
    conns = []
    ends = set()
    tearable = dict(tearable or {})
    for k, c in enumerate(system.connections):
        what = f"connection {k} ({c.startElement or '(system)'}.{c.startConnector} -> " \
               f"{c.endElement or '(system)'}.{c.endConnector})"
        if c.startElement and c.endElement:
            end = f"{c.endElement}.{c.endConnector}"
            ends.add(end)
            conns.append(ConnectionSpec(f"{c.startElement}.{c.startConnector}", end, tearable.get(end)))
        elif c.endElement and not c.startElement:      # a system input feeds a component input
            if c.endElement in ports:
                ports[c.endElement][c.endConnector] = c.startConnector
        elif c.startElement and not c.endElement:      # a component output is a system output
            if c.startElement in ports:
                ports[c.startElement][c.startConnector] = c.endConnector
        else:
            problems.append(f"{key}: {what} joins two connectors of the system itself")
    for end in tearable:
        if end not in ends:
            problems.append(f"system.tearable.{end}: no connection of the SSP ends there (ends: {sorted(ends)})")
    fmus = tuple(FMUSpec(path=files[c.name], name=c.name, parameters=params[c.name], start=starts[c.name],
                         ports=ports[c.name]) for c in comps)
    return fmus, tuple(conns), problems
