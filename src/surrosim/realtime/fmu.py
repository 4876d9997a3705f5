"""FMI 2.0 co-simulation FMU export of a saved GSBM (pythonfmu), with a completed model description.

:func:`export_fmu` packs a GSBM file, the stage outputs at t0 and the slave
(:mod:`surrosim.realtime._fmu_slave`) into one FMU, then completes what pythonfmu leaves short in
``modelDescription.xml`` (ModelStructure Outputs with their input dependencies, InitialUnknowns,
``DefaultExperiment stepSize = dt``, a fixed communication step, and each variable's unit, range,
start and description with the ``UnitDefinitions`` they name) so that FMPy's validation passes.
Generic over any GSBM file; pythonfmu is the optional ``fmu`` extra, imported only here.
Semantics and the importing machine's needs: docs/fmu.md.
"""

from __future__ import annotations

import ctypes
import io
import json
import logging
import math
import os
import re
import shutil
import sys
import tempfile
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

import surrosim

from .._checks import did_you_mean, is_finite_number
from .._safeio import atomic_write
from ..errors import MissingDependencyError, SurrosimError, ValidationError
from ..gsbm import GSBM, load_gsbm, model_hash
from ..system import Port

__all__ = ["InitialTable", "FMUVariableInfo", "export_fmu", "simulate_fmu", "MissingDependencyError", "FMU_GSBM_FILE", "SLAVE_MODULE"]

log = logging.getLogger(__name__)

#: Name of the GSBM file inside the FMU's ``resources``.
FMU_GSBM_FILE = "gsbm.npz"
#: Module name of the slave inside the FMU's ``resources`` (``resources/slavemodule.txt``).
SLAVE_MODULE = "surrosim_fmu_slave"
_SLAVE_SOURCE = Path(__file__).with_name("_fmu_slave.py")
_CONFIG_FILE = "surrosim_fmu.json"
#: Version of ``surrosim_fmu.json`` (2: per-variable unit, range, start and description).
_CONFIG_VERSION = 2
_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_INSTALL = "pip install 'surrosim[fmu]'"


def _pythonfmu() -> Any:
    try:
        from pythonfmu.builder import FmuBuilder
    except ImportError as exc:
        raise MissingDependencyError(f"export_fmu: pythonfmu is not installed ({exc}); install the FMU extra with "
                                     f"`{_INSTALL}`.") from exc
    return FmuBuilder


@dataclass(frozen=True)
class InitialTable:
    """Stage outputs at t0 selectable by one FMU parameter (e.g. the initial speed).

    Parameters
    ----------
    parameter : str
        FMU parameter name (causality ``parameter``, variability ``fixed``), e.g. ``"initial_speed"``.
    rows : mapping of float to mapping of str to float
        Parameter value -> stage outputs at t0 (``GSBM.reset``'s ``initial``; unnamed columns 0).
        The FMU accepts only these values (to 1e-9 relative): no interpolation, so a run
        starts exactly as ``GSBM.simulate(U, initial=rows[value])``.
    start : float
        The parameter's default (one of the ``rows`` keys).
    unit : str, default=""
        Unit shown in the parameter's description (SI, e.g. ``"m/s"``).
    description : str, default=""
    """

    parameter: str
    rows: Mapping[float, Mapping[str, float]]
    start: float
    unit: str = ""
    description: str = field(default="")


@dataclass(frozen=True)
class FMUVariableInfo:
    """What the FMU's model description says of one input or output column besides its name.

    Parameters
    ----------
    unit : str, default=""
        Unit (SI, as the system's ports write it: ``"N"``, ``"m/s"``, ``"1"``); ``""`` writes none.
        Each unit used gets a ``<Unit>`` in ``UnitDefinitions``.
    low, high : float or None, default=None
        The ``min`` and ``max`` of the ``<Real>`` element (finite; None writes none).
    start : float or None, default=None
        Inputs only: the value the input holds until the importer sets it, and what the GSBM's
        first step reads then (a study's ``rest``); None is 0. Within ``[low, high]``.
    description : str, default=""
        One line; ``""`` keeps the generic one.
    """

    unit: str = ""
    low: float | None = None
    high: float | None = None
    start: float | None = None
    description: str = ""

    @classmethod
    def from_port(cls, port: Port, column: str, *, start: float | None = None) -> FMUVariableInfo:
        """The unit, range and ``doc`` of the system's ``port`` for one of its ``columns`` (an element
        of a sized port gets its label in the description)."""
        if column not in port.columns:
            raise ValidationError(f"FMUVariableInfo.from_port: {column!r} is not a column of the port {port.name!r} "
                                  f"(its columns: {list(port.columns)}).")
        lo, hi = port.range if port.range is not None else (None, None)
        doc = " ".join((port.doc or "").split())   # one line: a model's documentation may wrap
        if port.size > 1 and doc:
            doc = f"{doc} ({column[len(port.name) + 1:]})"
        return cls(unit=port.unit, low=None if lo is None else float(lo), high=None if hi is None else float(hi),
                   start=start, description=doc)


def _text_problem(field_: str, v: object) -> str | None:
    if not isinstance(v, str):
        return f"{field_} = {v!r} must be a string"
    if not v.isprintable():
        return f"{field_} = {v!r} must be one line of printable characters"
    return None


def _variables_config(who: str, g: GSBM, variables: Mapping[str, FMUVariableInfo] | None) -> dict[str, dict[str, Any]]:
    """Every input and output column's unit, min, max, start (inputs) and description, checked."""
    if variables is None:
        variables = {}
    if not isinstance(variables, Mapping):
        raise ValidationError(f"{who}: variables is a {type(variables).__name__}, expected a mapping of input or "
                              f"output column to FMUVariableInfo.")
    ins, outs = list(g.input_names), list(g.output_names)
    known = ins + outs
    problems = []
    for name in variables:
        if name not in known:
            problems.append(f"variables[{name!r}]: not an input or output of the GSBM{did_you_mean(str(name), known)} "
                            f"(inputs {ins}, outputs {outs})")
    out: dict[str, dict[str, Any]] = {}
    for j, name in enumerate(known):
        info = variables.get(name, FMUVariableInfo())
        key = f"variables[{name!r}]"
        if not isinstance(info, FMUVariableInfo):
            problems.append(f"{key} is a {type(info).__name__}, expected an FMUVariableInfo")
            continue
        is_input = j < len(ins)
        bad = [p for p in (_text_problem(f"{key}.unit", info.unit),
                           _text_problem(f"{key}.description", info.description)) if p]
        numbers = [f for f in ("low", "high", "start") if getattr(info, f) is not None
                   and not is_finite_number(getattr(info, f))]
        bad += [f"{key}.{f} = {getattr(info, f)!r} must be a finite number or None" for f in numbers]
        lo, hi, start = (None if getattr(info, f) is None or f in numbers else float(getattr(info, f))
                         for f in ("low", "high", "start"))
        reversed_ = lo is not None and hi is not None and not lo <= hi
        if reversed_:
            bad.append(f"{key}: low = {lo!r} exceeds high = {hi!r} (expected low <= high)")
        if not is_input and info.start is not None:
            bad.append(f"{key}.start = {info.start!r}: an output has no start (it is calculated from the stored "
                       f"initial state and the inputs); give start for inputs only")
        if is_input and not numbers and not reversed_:
            s = 0.0 if start is None else start
            if (lo is not None and s < lo) or (hi is not None and s > hi):
                given = f"start = {s!r}" + (" (the default: none given)" if start is None else "")
                bad.append(f"{key}: {given} lies outside [{'-inf' if lo is None else repr(lo)}, "
                           f"{'inf' if hi is None else repr(hi)}]; give a start within the range (the input's "
                           f"rest value)")
        problems.extend(bad)
        if bad:
            continue
        desc = info.description or (f"external input {j} of the GSBM" if is_input else f"GSBM output column {name}")
        out[name] = {"unit": info.unit, "min": lo, "max": hi, "description": desc,
                     "start": (0.0 if start is None else start) if is_input else None}
    if problems:
        raise ValidationError(f"{who}: {len(problems)} problem{'s' if len(problems) != 1 else ''} in variables:\n"
                              + "\n".join(f"  - {p}" for p in problems))
    return out


def _check_initial(who: str, g: GSBM, initial: Mapping[str, float], what: str) -> dict[str, float]:
    if not isinstance(initial, Mapping):
        raise ValidationError(f"{who}: {what} is a {type(initial).__name__}, expected a mapping of stage output "
                              f"column to value.")
    try:
        g.reset(initial=initial)   # the GSBM's own check: known columns, finite values
    except ValidationError as exc:
        raise ValidationError(f"{who}: {what}: {exc}") from exc
    return {c: float(v) for c, v in initial.items()}


def _table_config(who: str, g: GSBM, initial: Mapping[str, float] | None, table: InitialTable | None) -> dict[str, Any]:
    cols = list(g.state_names)
    if table is None:
        init = _check_initial(who, g, initial or {}, "initial")
        return {"parameter": None, "values": [0.0], "start": 0.0, "description": "",
                "columns": cols, "rows": [[init.get(c, 0.0) for c in cols]]}
    if initial is not None:
        raise ValidationError(f"{who}: give either initial or initial_table, not both.")
    if not isinstance(table, InitialTable):
        raise ValidationError(f"{who}: initial_table is a {type(table).__name__}, expected an InitialTable.")
    p = table.parameter
    if not isinstance(p, str) or not _IDENT.match(p) or p in g.input_names or p in g.output_names:
        raise ValidationError(f"{who}: initial_table.parameter = {p!r}, expected an identifier that is neither an "
                              f"input nor an output of the GSBM.")
    if not table.rows:
        raise ValidationError(f"{who}: initial_table.rows is empty, expected at least one parameter value.")
    values = sorted(float(v) for v in table.rows)
    if not all(math.isfinite(v) for v in values):
        raise ValidationError(f"{who}: initial_table values {values} must be finite.")
    start = float(table.start)
    if not any(math.isclose(start, v, rel_tol=1e-9, abs_tol=1e-12) for v in values):
        raise ValidationError(f"{who}: initial_table.start = {start!r} is not one of its values {values}.")
    rows = []
    for v in values:
        init = _check_initial(who, g, table.rows[next(k for k in table.rows if float(k) == v)], f"initial_table[{v!r}]")
        rows.append([init.get(c, 0.0) for c in cols])
    desc = table.description or f"selects the stored stage outputs at t0; one of {values}"
    if table.unit:
        desc = f"{desc} ({table.unit})"
    return {"parameter": p, "values": values, "start": start, "description": desc, "columns": cols, "rows": rows}


def _dependencies(g: GSBM) -> dict[str, list[str]]:
    """External inputs each output reads within the same step (torn inputs come from the last step)."""
    deps: dict[str, set[str]] = {c: {c} for c in g.input_names}
    for st in g.stages:
        reach: set[str] = set()
        for c in st.inputs:
            if c not in st.torn:
                reach |= deps.get(c, set())
        for c in st.outputs:
            deps[c] = reach
    return {c: [i for i in g.input_names if i in deps[c]] for c in g.output_names}


def _indent(elem: ET.Element, level: int = 0) -> None:
    pad = "\n" + "  " * level
    if len(elem):
        elem.text = pad + "  "
        for child in elem:
            _indent(child, level + 1)
        child.tail = pad
    if level and not (elem.tail or "").strip():
        elem.tail = pad


def fixed_step_and_units(root: ET.Element, dt: float, units: set[str]) -> None:
    """In a pythonfmu model description: a fixed step ``dt`` (no variable step, no interpolation,
    no saved state; ``DefaultExperiment stepSize``) and a ``UnitDefinitions`` of ``units``."""
    cs = root.find("CoSimulation")
    for k in ("needsExecutionTool", "canHandleVariableCommunicationStepSize", "canInterpolateInputs",
              "canGetAndSetFMUstate", "canSerializeFMUstate"):
        cs.set(k, "false")
    for old in root.findall("DefaultExperiment"):
        root.remove(old)
    de = ET.Element("DefaultExperiment", {"startTime": "0.0", "stepSize": repr(float(dt))})
    root.insert(list(root).index(root.find("ModelVariables")), de)
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if units:   # FMI 2.0 order: CoSimulation, UnitDefinitions, TypeDefinitions, LogCategories, DefaultExperiment
        ud = ET.Element("UnitDefinitions")
        for u in sorted(units):
            ET.SubElement(ud, "Unit", {"name": u})
        root.insert(list(root).index(cs) + 1, ud)


def _complete_description(xml: bytes, g: GSBM, cfg: dict[str, Any]) -> bytes:
    """pythonfmu's modelDescription.xml with the ModelStructure, step and flags FMI 2.0 asks for."""
    root = ET.fromstring(xml)
    fixed_step_and_units(root, float(g.dt), {v["unit"] for v in cfg["variables"].values() if v["unit"]})
    index: dict[str, int] = {}
    for i, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
        index[sv.get("name")] = i
        v = cfg["variables"].get(sv.get("name"))
        if v is None:   # the initial-state parameter
            continue
        sv.set("description", v["description"])
        real = sv.find("Real")
        real.attrib.clear()   # written in full, every number as repr (pythonfmu rounds to 16 digits)
        if v["unit"]:
            real.set("unit", v["unit"])
        for attr in ("min", "max", "start"):
            if v[attr] is not None:
                real.set(attr, repr(float(v[attr])))
    deps = _dependencies(g)
    for old in root.findall("ModelStructure"):
        root.remove(old)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for c in g.output_names:
        ET.SubElement(outs, "Unknown", {"index": str(index[c]),
                                        "dependencies": " ".join(str(index[i]) for i in deps[c])})
    # At t0 every output is the stored stage output: it depends on the table's parameter only.
    init = ET.SubElement(ms, "InitialUnknowns")
    p = cfg["initial_table"]["parameter"]
    for c in g.output_names:
        ET.SubElement(init, "Unknown", {"index": str(index[c]), "dependencies": str(index[p]) if p else ""})
    _indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def build_slave_fmu(slave_source: Path, module: str, model_name: str, resources: Mapping[str, bytes],
                    complete: Any, out: Path) -> Path:
    """Build a pythonfmu FMU of the slave script ``slave_source`` (as module ``module``) with
    ``resources`` (file name -> bytes) in its ``resources``, pass its ``modelDescription.xml``
    through ``complete(xml) -> xml``, and write it to ``out`` atomically (an interrupted export
    leaves the old file). The one pythonfmu build both of surrosim's exports go through."""
    builder = _pythonfmu()
    with tempfile.TemporaryDirectory(prefix="surrosim_fmu_") as tmp:
        stage = Path(tmp)
        (stage / "src").mkdir()
        script = stage / "src" / f"{module}.py"
        shutil.copyfile(slave_source, script)
        res = stage / "res"
        res.mkdir()
        for name, data in resources.items():
            (res / name).write_bytes(data)
        path_before = list(sys.path)
        try:
            built = builder.build_FMU(script, dest=stage / f"{model_name}.fmu",
                                      project_files=[res / name for name in resources],
                                      needsExecutionTool=False, canHandleVariableCommunicationStepSize=False)
        except Exception as exc:   # pythonfmu instantiates the slave to describe it: its errors
            raise SurrosimError(f"pythonfmu could not build the FMU {model_name!r}: {type(exc).__name__}: {exc}") from exc
        finally:  # pythonfmu imports the script as a top-level module and leaves its folder on sys.path
            sys.path[:] = path_before
            sys.modules.pop(module, None)
        with zipfile.ZipFile(built) as zin:
            members = [(info, zin.read(info)) for info in zin.infolist()]
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zout:
            for info, data in members:
                if info.filename == "modelDescription.xml":
                    data = complete(data)
                zout.writestr(info.filename, data)
        atomic_write(out, lambda fh: fh.write(buf.getvalue()))
    return out


def export_fmu(gsbm_file: str | os.PathLike, out_fmu: str | os.PathLike, *,
               initial: Mapping[str, float] | None = None, model_name: str = "surrosim_gsbm",
               initial_table: InitialTable | None = None,
               variables: Mapping[str, FMUVariableInfo] | None = None) -> Path:
    """Write an FMI 2.0 co-simulation FMU of a saved GSBM (atomically); return its path.

    Parameters
    ----------
    gsbm_file : path-like
        A GSBM file (:func:`surrosim.gsbm.save_gsbm`); copied into the FMU's ``resources``.
    out_fmu : path-like
        Target ``.fmu`` file; replaced atomically (an interrupted export leaves the old one).
    initial : mapping of str to float or None, default=None
        Stage outputs at t0 (``GSBM.reset``'s ``initial``; unnamed columns 0).
    model_name : str, default="surrosim_gsbm"
        FMU model name and ``modelIdentifier`` (a C identifier; names the binaries).
    initial_table : InitialTable or None, default=None
        Instead of ``initial``: several t0 states chosen by one FMU parameter.
    variables : mapping of str to FMUVariableInfo or None, default=None
        Input or output column -> its unit, ``min``/``max``, start (inputs) and description in the
        model description (e.g. a study's ports: :meth:`FMUVariableInfo.from_port`). Columns left
        out get no unit or range, start 0 and a generic description.

    Returns
    -------
    Path
        ``out_fmu``.

    Raises
    ------
    ModelFileError
        If the GSBM file is missing, corrupt or edited (:func:`surrosim.gsbm.load_gsbm`).
    ValidationError
        If ``model_name``, ``initial`` or ``initial_table`` is malformed; if ``variables`` names a
        column the GSBM does not have, holds a non-finite or reversed range, an input start
        outside its range or a start for an output (every problem in one error).
    MissingDependencyError
        If pythonfmu is not installed (``pip install 'surrosim[fmu]'``).

    Notes
    -----
    FMU inputs are the GSBM's ``input_names``, outputs its ``output_names``, with direct
    feedthrough: the outputs at ``t_k = k dt`` are ``GSBM.simulate``'s row ``k`` for the
    inputs set at ``t_k``, and ``doStep(t_k, dt)`` holds them over the step.  The step is fixed
    (``canHandleVariableCommunicationStepSize = false``, ``DefaultExperiment stepSize = dt``).
    Each input holds its start value until the importer sets it, so the GSBM's first step reads
    the start of an input never set.
    """
    who = "export_fmu"
    if not isinstance(model_name, str) or not _IDENT.match(model_name):
        raise ValidationError(f"{who}: model_name = {model_name!r}, expected a C identifier such as 'surrosim_gsbm' "
                              f"(letters, digits, underscores; not starting with a digit).")
    gsbm_file = Path(gsbm_file)
    g = load_gsbm(gsbm_file)
    h = model_hash(g)
    cfg = {"kind": "surrosim-fmu", "format_version": _CONFIG_VERSION, "surrosim_version": surrosim.__version__,
           "model_name": model_name, "description": f"surrosim GSBM {h[:12]} (dt = {g.dt!r} s)",
           "gsbm_file": FMU_GSBM_FILE, "model_hash": h, "dt": float(g.dt),
           "input_names": list(g.input_names), "output_names": list(g.output_names),
           "variables": _variables_config(who, g, variables),
           "initial_table": _table_config(who, g, initial, initial_table)}
    out = build_slave_fmu(_SLAVE_SOURCE, SLAVE_MODULE, model_name,
                          {FMU_GSBM_FILE: Path(gsbm_file).read_bytes(),
                           _CONFIG_FILE: (json.dumps(cfg, indent=1, allow_nan=False) + "\n").encode("utf-8")},
                          lambda xml: _complete_description(xml, g, cfg), Path(out_fmu))
    log.info("export_fmu: %s (GSBM %s, dt = %g s, %d inputs, %d outputs) -> %s", gsbm_file, h[:12], g.dt,
             len(g.input_names), len(g.output_names), out)
    return out


def _fmpy() -> Any:
    try:
        import fmpy
        from fmpy import fmi2
        from fmpy import logging as fmpy_logging
    except ImportError as exc:
        raise MissingDependencyError(f"simulate_fmu: FMPy is not installed ({exc}); install the FMU extra with "
                                     f"`pip install 'surrosim[fmu]'`.") from exc
    return fmpy, fmi2, fmpy_logging


def simulate_fmu(fmu_path: str | Path, inputs: Any, dt: float, *,
                 parameters: Mapping[str, float] | None = None) -> np.ndarray:
    """Run an FMI 2.0 co-simulation FMU with FMPy: outputs ``(T, n_out)`` for inputs ``(T, n_in)``.

    Parameters
    ----------
    fmu_path : path-like
        The FMU (e.g. from :func:`export_fmu`).
    inputs : array-like of shape (T, n_in)
        One row per communication step, columns in the FMU's input order (for a surrosim FMU
        the GSBM's ``input_names``).
    dt : float
        Communication step (s); must equal the FMU's ``DefaultExperiment stepSize`` when it has one.
    parameters : mapping of str to float or None, default=None
        Values set in initialization mode (e.g. ``{"initial_speed": 10.0}``).

    Returns
    -------
    ndarray of shape (T, n_out)
        Row ``k``: the outputs at ``t_k = k dt`` read after the inputs of row ``k`` are set
        (before ``doStep(t_k, dt)``), in the FMU's output order.

    Raises
    ------
    ValidationError
        If the inputs' shape, finiteness or ``dt`` does not fit the FMU, or a parameter is unknown.
    SurrosimError
        If the FMU fails (its log messages are in the message).
    MissingDependencyError
        If FMPy is not installed.
    """
    who = "simulate_fmu"
    fmpy, fmi2, fmpy_logging = _fmpy()
    path = str(fmu_path)
    md = fmpy.read_model_description(path)
    ins = [v for v in md.modelVariables if v.causality == "input"]
    outs = [v for v in md.modelVariables if v.causality == "output"]
    U = np.asarray(inputs, dtype=np.float64)
    if U.ndim != 2 or U.shape[1] != len(ins) or U.shape[0] < 1:
        raise ValidationError(f"{who}: inputs have shape {U.shape}, expected (T, {len(ins)}) with columns "
                              f"{[v.name for v in ins]}.")
    if not np.all(np.isfinite(U)):
        raise ValidationError(f"{who}: inputs hold non-finite values.")
    dt = float(dt)
    step = md.defaultExperiment.stepSize if md.defaultExperiment is not None else None
    if not dt > 0 or (step is not None and not math.isclose(dt, float(step), rel_tol=1e-9)):
        raise ValidationError(f"{who}: dt = {dt!r} s, expected the FMU's step {step!r} s.")
    params = {v.name: v for v in md.modelVariables if v.causality == "parameter"}
    unknown = [p for p in (parameters or {}) if p not in params]
    if unknown:
        raise ValidationError(f"{who}: parameters {unknown} are not parameters of the FMU (it has {list(params)}).")
    messages: list[str] = []

    def _log(env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
        text = message.decode("utf-8", "replace")
        messages.append(text)
        log.log(logging.ERROR if status >= 3 else logging.WARNING if status >= 1 else logging.DEBUG,
                "FMU %s: %s", md.modelName, text)

    callbacks = fmi2.fmi2CallbackFunctions()
    callbacks.logger = fmi2.fmi2CallbackLoggerTYPE(_log)
    callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
    fmpy_logging.addLoggerProxy(ctypes.byref(callbacks))  # formats the FMU's printf-style messages
    unzipped = fmpy.extract(path)
    fmu = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                         instanceName="surrosim")
    ivr = [v.valueReference for v in ins]
    ovr = [v.valueReference for v in outs]
    Y = np.empty((U.shape[0], len(outs)))
    instantiated = False
    try:
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
        instantiated = True
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for name, value in (parameters or {}).items():
            fmu.setReal([params[name].valueReference], [float(value)])
        fmu.setReal(ivr, U[0].tolist())
        fmu.exitInitializationMode()
        for k in range(U.shape[0]):
            fmu.setReal(ivr, U[k].tolist())
            Y[k] = fmu.getReal(ovr)
            fmu.doStep(currentCommunicationPoint=k * dt, communicationStepSize=dt)
        fmu.terminate()
    except Exception as exc:
        detail = "; ".join(dict.fromkeys(messages[-4:])) or "the FMU logged no message"
        raise SurrosimError(f"{who}: the FMU {path!r} failed ({exc}): {detail}") from exc
    finally:
        if instantiated:
            fmu.freeInstance()
        else:
            fmu.freeLibrary()
        shutil.rmtree(unzipped, ignore_errors=True)
    return Y
