"""A native subsystem as an FMI 2.0 co-simulation FMU (pythonfmu), its feedthrough in ModelStructure.

:func:`export_subsystem_fmu` writes one FMU per subsystem of a System built by a factory
(``"package.module:function"``, as a study's), so a model written with surrosim's Subsystem
protocol can be handed to any FMI master, and its FMUs imported back as a study of FMUs
(``examples/vehicle_fmus/``: the bundled vehicle as six FMUs). The model description lists
each output's dependencies on the inputs it reads within the step (``Subsystem.feedthrough``;
an output computed from the state alone depends on none), so an importer finds the same
couplings and loops. Semantics and the importing machine's needs: docs/fmu.md, "A native
subsystem as an FMU".
"""

from __future__ import annotations

import importlib
import json
import logging
import os
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import surrosim

from ..errors import ValidationError
from ..system import Subsystem, System
from .fmu import _IDENT, _indent, build_slave_fmu, fixed_step_and_units

__all__ = ["export_subsystem_fmu", "SUBSYSTEM_SLAVE_MODULE"]

log = logging.getLogger(__name__)

#: Module name of the slave inside the FMU's ``resources``.
SUBSYSTEM_SLAVE_MODULE = "surrosim_subsystem_slave"
_SLAVE_SOURCE = Path(__file__).with_name("_subsystem_slave.py")
_CONFIG_FILE = "surrosim_subsystem.json"
_CONFIG_KIND = "surrosim-subsystem-fmu"
_CONFIG_VERSION = 1


def _resolve(factory: str, name: str) -> tuple[Subsystem, float]:
    module, sep, func = factory.partition(":")
    if not sep or not module or not func:
        raise ValidationError(f"export_subsystem_fmu: factory {factory!r} must be 'package.module:function'.")
    try:
        fn = getattr(importlib.import_module(module), func)
    except (ImportError, AttributeError) as exc:
        raise ValidationError(f"export_subsystem_fmu: factory {factory!r} cannot be imported ({exc}); the FMU "
                              f"imports it by name, so it must be importable where the FMU runs too.") from exc
    made = fn()
    if isinstance(made, System):
        names = [s.name for s in made.subsystems]
        if name not in names:
            raise ValidationError(f"export_subsystem_fmu: {factory!r} builds no subsystem {name!r} (its subsystems: "
                                  f"{names}).")
        return made.subsystem(name), float(made.dt)
    if isinstance(made, Subsystem):
        raise ValidationError(f"export_subsystem_fmu: {factory!r} returns a Subsystem; give a factory returning "
                              f"the System it steps in (its step dt is the FMU's).")
    raise ValidationError(f"export_subsystem_fmu: {factory!r} returned {type(made).__name__}, expected a System.")


def _complete_description(xml: bytes, sub: Subsystem, cfg: dict[str, Any]) -> bytes:
    """pythonfmu's modelDescription.xml with units, descriptions, the step and the feedthrough."""
    root = ET.fromstring(xml)
    ports = {c: p for p in sub.inputs + sub.outputs for c in p.columns}
    fixed_step_and_units(root, cfg["dt"], {p.unit for p in ports.values() if p.unit})
    index: dict[str, int] = {}
    for i, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
        name = sv.get("name")
        index[name] = i
        real = sv.find("Real")
        if name in ports:
            p = ports[name]
            sv.set("description", " ".join((p.doc or f"{p.name} of {sub.name}").split()))
            if p.unit:
                real.set("unit", p.unit)
            if p.range is not None:
                real.set("min", repr(float(p.range[0])))
                real.set("max", repr(float(p.range[1])))
        else:   # every number in full: pythonfmu rounds the start to 16 digits
            sv.set("description", f"state {name[len('state.'):]} of {sub.name} (its start: the run's start)")
            real.set("start", repr(cfg["x0"][cfg["states"].index(name[len("state."):])]))
    for old in root.findall("ModelStructure"):
        root.remove(old)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    states = [index[f"state.{c}"] for c in cfg["states"]]
    for p in sub.outputs:
        direct = [c for d in sub.direct_inputs(p.name) for c in sub.port(d).columns]
        for c in p.columns:
            ET.SubElement(outs, "Unknown", {"index": str(index[c]),
                                            "dependencies": " ".join(str(index[d]) for d in direct)})
    init = ET.SubElement(ms, "InitialUnknowns")
    for p in sub.outputs:
        direct = [index[c] for d in sub.direct_inputs(p.name) for c in sub.port(d).columns]
        for c in p.columns:
            ET.SubElement(init, "Unknown", {"index": str(index[c]),
                                            "dependencies": " ".join(str(k) for k in sorted(direct + states))})
    _indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def export_subsystem_fmu(factory: str, subsystem: str, out_fmu: str | os.PathLike, *,
                         model_name: str | None = None) -> Path:
    """Write subsystem ``subsystem`` of the System ``factory()`` builds as an FMI 2.0 CS FMU (atomically).

    Parameters
    ----------
    factory : str
        ``"package.module:function"`` returning a :class:`~surrosim.system.System`; importable
        here and where the FMU runs (the FMU builds the subsystem from it, with the factory's
        own parameters; its step ``dt`` is the FMU's fixed communication step).
    subsystem : str
        The subsystem's name in that System.
    out_fmu : path-like
        Target ``.fmu`` file.
    model_name : str or None, default=None
        FMU model name and ``modelIdentifier`` (a C identifier); default the subsystem's name.

    Returns
    -------
    Path

    Notes
    -----
    Inputs and outputs are the subsystem's port columns (units, ranges and docs from its ports);
    each output lists as dependencies the inputs it reads within the step (its feedthrough).
    Each state is a local ``state.<column>`` (``initial="exact"``, start: the subsystem's initial
    state), whose start value an importer may set before initialization. The step is fixed
    (``DefaultExperiment stepSize``); the FMU cannot save its state.
    """
    who = "export_subsystem_fmu"
    sub, dt = _resolve(factory, subsystem)
    model_name = model_name if model_name is not None else sub.name
    if not isinstance(model_name, str) or not _IDENT.match(model_name):
        raise ValidationError(f"{who}: model_name = {model_name!r}, expected a C identifier (letters, digits, "
                              f"underscores; not starting with a digit).")
    ins = [c for p in sub.inputs for c in p.columns]
    outs = [c for p in sub.outputs for c in p.columns]
    states = list(sub.state_names())
    clash = sorted(set(ins) & set(outs))
    if clash:
        raise ValidationError(f"{who}: {subsystem!r} has inputs and outputs of the same names {clash}.")
    cfg = {"kind": _CONFIG_KIND, "format_version": _CONFIG_VERSION, "surrosim_version": surrosim.__version__,
           "model_name": model_name, "description": f"surrosim subsystem {sub.name!r} of {factory} "
                                                    f"({type(sub).__name__}, dt = {dt!r} s)",
           "factory": factory, "subsystem": subsystem, "dt": dt, "inputs": ins, "outputs": outs, "states": states,
           "x0": [float(x) for x in sub.initial_state(1)[0]]}
    out = build_slave_fmu(_SLAVE_SOURCE, SUBSYSTEM_SLAVE_MODULE, model_name,
                          {_CONFIG_FILE: (json.dumps(cfg, indent=1, allow_nan=False) + "\n").encode("utf-8")},
                          lambda xml: _complete_description(xml, sub, cfg), Path(out_fmu))
    log.info("export_subsystem_fmu: %s of %s (%d inputs, %d outputs, %d states) -> %s", subsystem, factory,
             len(ins), len(outs), len(states), out)
    return out
