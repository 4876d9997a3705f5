"""FMI 2.0 and 3.0 co-simulation FMUs as subsystems of a System, through FMPy (the ``fmu`` extra).

An :class:`FMUSubsystem` reads an FMU's ``modelDescription.xml``: its inputs and outputs become
ports (unit, range from ``min``/``max``, description), its parameters are settable by name,
and its ``ModelStructure/Outputs`` dependencies give the feedthrough. Its kernels are plain
Python (the interpreted path of :func:`~surrosim.system.compile_system`); ``p`` is the
:class:`FMUInstances` of one :class:`~surrosim.system.SystemModel`, one FMU instance per System
instance. The FMU's state lives inside the FMU. Semantics: docs/system.md, "FMUs as subsystems".

FMPy is imported when an FMUSubsystem is built, so :mod:`surrosim.system` imports without it.
"""

from __future__ import annotations

import collections
import ctypes
import itertools
import keyword
import logging
import math
import os
import re
import shutil
import tempfile
import weakref
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean, is_finite_number
from ..errors import MissingDependencyError, SurrosimError, ValidationError
from ._ports import Port
from ._subsystem import Subsystem

__all__ = ["FMUSubsystem", "FMUVariable", "FMUInstances", "FMUState"]

log = logging.getLogger(__name__)

_INSTALL = "pip install 'surrosim[fmu]'"
#: FMI types a port or parameter may have (FMI 2.0, then 3.0), carried as floats.
_REAL_TYPES = ("Real", "Float64", "Float32")
_INTEGER_TYPES = ("Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64")
_PORT_TYPES = _REAL_TYPES + _INTEGER_TYPES + ("Boolean",)
#: the C type of one value of each FMI type, by the kind of call that moves it (``fmi2SetReal``, ``fmi3SetInt32``)
_CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean2": ctypes.c_int,
           "Float64": ctypes.c_double, "Float32": ctypes.c_float, "Int8": ctypes.c_int8, "UInt8": ctypes.c_uint8,
           "Int16": ctypes.c_int16, "UInt16": ctypes.c_uint16, "Int32": ctypes.c_int32, "UInt32": ctypes.c_uint32,
           "Int64": ctypes.c_int64, "UInt64": ctypes.c_uint64, "Boolean3": ctypes.c_bool}
_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
#: messages kept per FMU instance for error reports
_LOG_KEPT = 64
#: instances of FMUs that returned Fatal: FMI 2.0 allows no further call to them, not even
#: fmi2FreeInstance (pythonfmu's crashes), so they stay allocated, with their callbacks, to the end
_ABANDONED: list[Any] = []


#: FMU instances' message logs by componentEnvironment id: (messages, label, file name, debug)
_ROUTES: dict[int, tuple[collections.deque, str, str, bool]] = {}
_ENV_IDS = itertools.count(1)
_LOGGER: dict[str, Any] = {}


def _route(env: Any, name: bytes, status: int, category: bytes, message: bytes) -> None:
    """The one logger every FMU instance calls (through FMPy's formatting proxy): keep and log its message."""
    entry = _ROUTES.get(int(env or 0))
    if entry is None:
        return
    messages, label, file, debug = entry
    text = message.decode("utf-8", "replace") if message else ""
    messages.append((int(status), text))
    if status >= 1:
        log.log(logging.ERROR if status >= 3 else logging.WARNING, "FMU %s (%s): %s", label, file, text)
    elif debug:
        log.debug("FMU %s (%s): %s", label, file, text)


def _claim_logger() -> None:
    """Point FMPy's process-wide formatting proxy at :func:`_route` (another FMPy user may have taken it);
    nothing before an FMI 2.0 instance set it up (FMI 3.0 messages need no proxy)."""
    if not _LOGGER:
        return
    probe = _LOGGER["probe"]
    probe.logger = _LOGGER["thunk"]
    _LOGGER["add"](_LOGGER["ref"])


def _callbacks(env: int) -> Any:
    """FMI 2 callbacks whose logger is :func:`_route` (formatted by FMPy's proxy), for instance ``env``."""
    fmpy, fmi2, fmpy_logging = _fmpy()
    if not _LOGGER:
        thunk = fmi2.fmi2CallbackLoggerTYPE(_route)  # module-lifetime: the proxy keeps pointing at it
        probe = fmi2.fmi2CallbackFunctions()
        _LOGGER.update(thunk=thunk, probe=probe, ref=ctypes.byref(probe), add=fmpy_logging.addLoggerProxy)
    cb = fmi2.fmi2CallbackFunctions()
    cb.logger = _LOGGER["thunk"]
    cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
    cb.componentEnvironment = env
    fmpy_logging.addLoggerProxy(ctypes.byref(cb))  # formats the FMU's printf-style messages, then calls _route
    return cb


def _callbacks3(env: int) -> Any:
    """The FMI 3.0 log-message callback for instance ``env`` (FMI 3.0 messages come formatted): :func:`_route`."""
    from fmpy import fmi3

    def route(instance_env: Any, status: int, category: bytes, message: bytes) -> None:
        _route(env, b"", status, category, message)

    return fmi3.fmi3LogMessageCallback(route)


def _instantiate3(fmu: Any, log_message: Any, env: int) -> None:
    """``fmi3InstantiateCoSimulation`` with this module's logger (FMPy's ``instantiate`` passes no environment)."""
    from fmpy import fmi3

    fmu.logMessage = log_message   # referenced while the instance lives
    fmu.intermediateUpdate = fmi3.fmi3IntermediateUpdateCallback()
    resources = os.path.join(fmu.unzipDirectory, "resources") + os.path.sep
    fmu.component = fmu.fmi3InstantiateCoSimulation(
        fmu.instanceName.encode("utf-8"), fmu.guid.encode("utf-8"), resources.encode("utf-8"),
        fmi3.fmi3Boolean(False), fmi3.fmi3Boolean(True), fmi3.fmi3Boolean(False), fmi3.fmi3Boolean(False),
        (fmi3.fmi3ValueReference * 0)(), 0, fmi3.fmi3InstanceEnvironment(env), log_message, fmu.intermediateUpdate)
    if not fmu.component:
        raise SurrosimError("fmi3InstantiateCoSimulation returned no instance")


def _fmpy() -> tuple[Any, Any, Any]:
    """FMPy, its fmi2 module and its logger proxy, or MissingDependencyError naming the extra."""
    try:
        import fmpy
        from fmpy import fmi2
        from fmpy import logging as fmpy_logging
    except ImportError as exc:
        raise MissingDependencyError(f"FMUSubsystem: FMPy is not installed ({exc}); install the FMU extra with "
                                     f"`{_INSTALL}`.") from exc
    return fmpy, fmi2, fmpy_logging


@dataclass(frozen=True)
class FMUVariable:
    """One variable of an FMU's ``modelDescription.xml``, as an FMUSubsystem uses it.

    Attributes
    ----------
    name : str
        The FMU's name of the variable (e.g. ``"mass.m"``).
    value_reference : int
    type : str
        The FMI type; ports and settable parameters are ``"Real"``, ``"Integer"``,
        ``"Enumeration"`` or ``"Boolean"`` (carried as floats).
    causality, variability : str
    unit : str or None
        Declared unit (or that of its declared type).
    min, max : float or None
        Declared bounds (or those of its declared type).
    start : float or None
    description : str
    initial : str or None
        ``"exact"``, ``"approx"`` or ``"calculated"`` (FMPy fills in the FMI 2.0 default).
    size : int
        Values it holds: 1, or the product of an FMI 3.0 array variable's dimensions.
    """

    name: str
    value_reference: int
    type: str
    causality: str
    variability: str
    unit: str | None
    min: float | None
    max: float | None
    start: float | None
    description: str
    initial: str | None = None
    size: int = 1
    #: an array variable's start values, one per value (None where not declared); scalars: ``(start,)``
    starts: tuple[float | None, ...] = ()


def _number(text: Any) -> float | None:
    if text is None:
        return None
    if isinstance(text, str) and text.strip().lower() in ("true", "false"):
        return 1.0 if text.strip().lower() == "true" else 0.0
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


def _variable(v: Any, by_vr: Mapping[int, Any] | None = None) -> FMUVariable:
    dt = v.declaredType
    unit = v.unit or (dt.unit if dt is not None else None)
    lo = v.min if v.min is not None else (dt.min if dt is not None else None)
    hi = v.max if v.max is not None else (dt.max if dt is not None else None)
    items = [_number(i.value) for i in (getattr(dt, "items", None) or ())] if v.type == "Enumeration" else []
    if items and None not in items:   # an enumeration's range: its items' values
        lo = min(items) if lo is None else lo
        hi = max(items) if hi is None else hi
    start = v.start
    size = 1
    for d in getattr(v, "dimensions", None) or ():   # FMI 3.0 arrays: a fixed size, or a structural parameter's
        n = _number(d.start) if d.start is not None else None
        if n is None and d.valueReference is not None and by_vr is not None and int(d.valueReference) in by_vr:
            n = _number(by_vr[int(d.valueReference)].start)
        if n is None or n < 1 or n != int(n):
            raise ValidationError(f"FMU variable {v.name!r}: an array dimension of unknown size (start "
                                  f"{d.start!r}, valueReference {d.valueReference!r})")
        size *= int(n)
    starts: tuple[float | None, ...] = (_number(start),)
    if isinstance(start, str) and size > 1:   # an array's start is its values, space-separated
        words = start.split()
        starts = tuple(_number(w) for w in words) if len(words) == size else (_number(words[0]),) * size \
            if words else (None,) * size
        start = words[0] if words else None
    return FMUVariable(name=v.name, value_reference=int(v.valueReference), type=v.type, causality=v.causality,
                       variability=v.variability, unit=unit, min=_number(lo), max=_number(hi), start=_number(start),
                       description=(v.description or "").strip(), initial=v.initial, size=size, starts=starts)


def _model_snake(name: str) -> str:
    """An FMU model name in snake_case, acronyms kept whole (``MassSpringSubSystem1`` ->
    ``mass_spring_sub_system1``, ``FMU3Model`` -> ``fmu3_model``)."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])|(?<=[A-Z])(?=[A-Z][a-z])", "_", name).lower()


def _port_name(name: str) -> str:
    """A snake_case identifier for an FMU variable name (``"body.x[1]"`` -> ``"body_x_1"``)."""
    s = re.sub(r"\W+", "_", name).strip("_")
    s = re.sub(r"_+", "_", s)
    if not s or s[0].isdigit():
        s = "v_" + s
    if not s.isidentifier():
        s = "v_" + s
    return s + "_" if keyword.iskeyword(s) else s


def _read(path: Path, fmpy: Any) -> Any:
    """The FMU's model description, or a ValidationError saying why this file cannot be one."""
    who = f"FMUSubsystem: {str(path)!r}"
    if not path.is_file():
        raise ValidationError(f"{who} does not exist or is not a file (expected an .fmu file).")
    if not zipfile.is_zipfile(path):
        raise ValidationError(f"{who} is not an FMU: an FMU is a zip archive holding modelDescription.xml, "
                              f"and this file is not a zip archive.")
    with zipfile.ZipFile(path) as z:
        names = set(z.namelist())
    if "modelDescription.xml" not in names:
        raise ValidationError(f"{who} is not an FMU: the zip archive has no modelDescription.xml at its top level.")
    try:
        md = fmpy.read_model_description(str(path))
    except Exception as exc:  # FMPy raises plain Exceptions (schema, XML syntax) with the details
        raise ValidationError(f"{who}: its modelDescription.xml cannot be read ({type(exc).__name__}: {exc}).") from exc
    version = str(md.fmiVersion)
    if not version.startswith(("2.", "3.")):
        raise ValidationError(f"{who} is an FMI {version} FMU; FMUSubsystem takes FMI 2.0 and 3.0 co-simulation "
                              f"FMUs: export the model as an FMI 2.0 or 3.0 co-simulation FMU.")
    if md.coSimulation is None and getattr(md, "scheduledExecution", None) is not None:
        raise ValidationError(f"{who} is an FMI 3.0 Scheduled Execution FMU (no <CoSimulation> element): "
                              f"FMUSubsystem needs a co-simulation FMU; export the model for co-simulation.")
    if md.coSimulation is None:
        raise ValidationError(f"{who} is a Model Exchange FMU only (its modelDescription.xml has no <CoSimulation> "
                              f"element): FMUSubsystem needs a co-simulation FMU, which brings its own solver and "
                              f"steps itself. Export the model for co-simulation (FMI 2.0 or 3.0 CS, e.g. "
                              f"OpenModelica's buildModelFMU(..., fmuType=\"cs\")).")
    folder = fmpy.platform_tuple if version.startswith("3.") else fmpy.platform
    lib = f"binaries/{folder}/{md.coSimulation.modelIdentifier}{fmpy.sharedLibraryExtension}"
    if lib not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2 and n.split("/")[1]})
        has = f"it has binaries for {', '.join(have)} only" if have else "it has no binaries at all"
        raise ValidationError(f"{who} has no binary for this platform: it needs {lib}, but {has}. Export the FMU "
                              f"on (or for) {folder}.")
    return md


def _output_kernel(p: FMUInstances, i: int, t: float, dt: float, u: np.ndarray, x: np.ndarray, y: np.ndarray) -> None:
    """Outputs at ``t``: set the direct inputs of FMU instance ``i`` and read its outputs."""
    p.output(i, t, u, y)


def _update_kernel(p: FMUInstances, i: int, t: float, dt: float, u: np.ndarray, x: np.ndarray, y: np.ndarray,
                   xn: np.ndarray) -> None:
    """State update: set every input of FMU instance ``i`` and ``fmi2DoStep(t, dt)`` (its state lives inside)."""
    p.update(i, t, dt, u)


def _value(who: str, value: Any, v: FMUVariable, what: str) -> tuple[float, str | None]:
    """``value`` for variable ``v`` as a float, or why it cannot be (its type, its declared range)."""
    if v.type == "Boolean":
        if not (isinstance(value, bool) or (is_finite_number(value) and value in (0, 1))):
            return math.nan, f"{who} = {value!r} must be a bool (Boolean {what})"
        return float(bool(value)), None
    if not is_finite_number(value):
        return math.nan, f"{who} = {value!r} must be a finite number"
    if v.type in _INTEGER_TYPES and float(value) != int(value):
        return math.nan, f"{who} = {value!r} must be an integer ({v.type} {what})"
    x = float(value)
    lo = -math.inf if v.min is None else v.min
    hi = math.inf if v.max is None else v.max
    if not lo <= x <= hi:
        u = f" {v.unit}" if v.unit else ""
        return math.nan, f"{who} = {x:g}{u} is outside its declared range [{lo:g}, {hi:g}]{u}"
    return x, None


class FMUSubsystem(Subsystem):
    """An FMI 2.0 or 3.0 co-simulation FMU as a subsystem, stepped through FMPy.

    Parameters
    ----------
    path : path-like
        The ``.fmu`` file (FMI 2.0 or 3.0, with ``<CoSimulation>`` and a binary for this platform).
    name : str or None, default=None
        Instance name in the System; defaults to the snake_case model name
        (``MassSpringSubSystem1`` -> ``mass_spring_sub_system1``).
    parameters : mapping of str to float or None, default=None
        Values of the FMU's parameters (causality ``parameter``, fixed or tunable), by the FMU's
        names, set after every instantiation or reset, before initialization. Each is checked
        against the parameter's declared ``min``/``max``.
    ports : mapping of str to str or None, default=None
        This instance's signal names (see :class:`Subsystem`); keys may be the FMU's variable
        names or their port names.
    tearable : mapping of str to str or None, default=None
        Inputs that may be taken from the previous step, each with a one-line reason (FMI
        cannot say so); keys as for ``ports``.
    start : mapping of str to float or None, default=None
        Start values of the FMU's local or output variables (its states, e.g. OpenModelica's
        ``_D_outputAlias_x1``), by the FMU's names, set after every instantiation or reset,
        before initialization, in place of the FMU's own start values. Only variables with
        ``initial="exact"`` or ``"approx"`` and variability continuous or discrete may be set
        (FMI 2.0: what ``fmi2Set*`` may set before ``fmi2EnterInitializationMode``); see
        :attr:`start_info`. ``SystemModel.reset(start=...)`` overrides them for one run.
    debug_logging : bool, default=False
        Keep every message the FMU logs (and pass them to Python logging at DEBUG level).
        Otherwise an FMU that logs routine messages while it is instantiated is asked, with
        ``fmi2SetDebugLogging``, for its declared categories other than ``logAll`` and call
        traces, which costs far less per step.

    Notes
    -----
    Ports are the FMU's inputs and outputs of type Real (FMI 3.0: Float64, Float32; Integer,
    Enumeration, FMI 3.0's Int8 to UInt64, and Boolean ones are carried as floats: rounded,
    resp. nonzero, on the way in), named by their FMU names made snake_case (``"body.x"`` ->
    ``body_x``); ``fmu_variables`` maps each port back. An FMI 3.0 array variable is one port
    of its size (its values in the FMU's order). Inputs of other types (String, Binary, Clock)
    are no ports: they keep their start values (:attr:`held_inputs`); outputs of those types
    are not read (:attr:`unread_outputs`).
    A port's unit is the declared one (or ``"1"``), its range ``(min, max)`` where the FMU
    declares both, its doc the description. An output whose ``ModelStructure/Outputs``
    entry lists no ``dependencies`` attribute depends on every input (the conservative
    default); a listed one depends on the inputs named there (states and time are not ports),
    so an explicit empty list makes it state-carried.

    The kernels run interpreted: ``output`` sets the inputs the outputs depend on directly and
    reads the outputs at ``t``; ``update`` sets every input and calls ``fmi2DoStep(t, dt)``.
    """

    output_kernel = staticmethod(_output_kernel)
    update_kernel = staticmethod(_update_kernel)
    #: the FMU's state lives inside the FMU (none of it in the System's state arrays)
    keeps_own_state = True

    def __init__(self, path: str | Path, *, name: str | None = None, parameters: Mapping[str, Any] | None = None,
                 ports: Mapping[str, str] | None = None, tearable: Mapping[str, str] | None = None,
                 start: Mapping[str, Any] | None = None, debug_logging: bool = False):
        fmpy, _, _ = _fmpy()
        self.path = Path(path)
        md = _read(self.path, fmpy)
        who = f"FMUSubsystem {str(self.path)!r}"
        cs = md.coSimulation
        self.model_name: str = md.modelName
        self.fmi_version: str = str(md.fmiVersion)
        #: FMI 3.0 (else 2.0): which C API the instances are called through
        self.fmi3: bool = self.fmi_version.startswith("3.")
        self.guid: str = md.guid   # FMI 3.0: the instantiationToken
        self.model_identifier: str = cs.modelIdentifier
        #: whether the FMU can save and restore its state (``canGetAndSetFMUstate``)
        self.can_get_and_set_state: bool = bool(cs.canGetAndSetFMUstate)
        self.can_be_instantiated_only_once: bool = bool(cs.canBeInstantiatedOnlyOncePerProcess)
        exp = md.defaultExperiment
        self.default_step: float | None = _number(exp.stepSize) if exp is not None else None
        self.tolerance: float | None = _number(exp.tolerance) if exp is not None else None
        self.log_categories: tuple[str, ...] = tuple(c.name for c in (md.logCategories or ()))
        self.debug_logging = bool(debug_logging)
        by_vr = {int(v.valueReference): v for v in md.modelVariables}
        try:
            variables = [_variable(v, by_vr) for v in md.modelVariables]
        except ValidationError as exc:
            raise ValidationError(f"{who}: {exc}") from None
        problems: list[str] = []
        ins = [v for v in variables if v.causality == "input" and v.type in _PORT_TYPES]
        outs = [v for v in variables if v.causality == "output" and v.type in _PORT_TYPES]
        #: inputs of a type no port carries (String, Binary, Clock): held at their start values (FMU name -> start)
        self.held_inputs: dict[str, Any] = {v.name: next((x.start for x in md.modelVariables if x.name == v.name), None)
                                            for v in variables if v.causality == "input" and v.type not in _PORT_TYPES}
        #: outputs of a type no port carries, not read (FMU name -> FMI type)
        self.unread_outputs: dict[str, str] = {v.name: v.type for v in variables
                                               if v.causality == "output" and v.type not in _PORT_TYPES}
        for held in self.held_inputs:
            log.info("FMUSubsystem %s: input %r is of type %s, not a port: it keeps its start value %r", self.path.name,
                     held, self._type_of(variables, held), self.held_inputs[held])
        port_of: dict[str, str] = {}
        for v in ins + outs:
            p = _port_name(v.name)
            clash = [n for n, q in port_of.items() if q == p]
            if clash:
                problems.append(f"variables {clash[0]!r} and {v.name!r} both become port {p!r}")
            port_of[v.name] = p
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")

        def port(v: FMUVariable) -> Port:
            rng = (v.min, v.max) if v.min is not None and v.max is not None and v.min <= v.max else None
            return Port(port_of[v.name], unit=v.unit or "1", range=rng, doc=v.description, size=v.size)

        self.inputs = tuple(port(v) for v in ins)
        self.outputs = tuple(port(v) for v in outs)
        feed: dict[str, tuple[str, ...]] = {}
        declared = set()
        for unknown in md.outputs:
            if unknown.dependencies is None or unknown.variable.name not in port_of:  # none declared: every input
                continue
            declared.add(unknown.variable.name)
            named = {d.name for d in unknown.dependencies}
            feed[port_of[unknown.variable.name]] = tuple(port_of[v.name] for v in ins if v.name in named)
        self.feedthrough = feed
        #: outputs (FMU names) whose ModelStructure entry lists no dependencies: taken to depend on every input
        self.undeclared_dependencies: tuple[str, ...] = tuple(v.name for v in outs if v.name not in declared)
        self._in_vars = tuple(ins)
        self._out_vars = tuple(outs)
        if tearable is not None and not isinstance(tearable, Mapping):
            raise ValidationError(f"{who}: tearable = {tearable!r} must be a mapping of input names to one-line reasons.")
        self.tearable = {port_of.get(k, k): r for k, r in (tearable or {}).items()}
        renames = None if ports is None else (
            {port_of.get(k, k): v for k, v in ports.items()} if isinstance(ports, Mapping) else ports)
        default = _port_name(_model_snake(md.modelName))
        super().__init__(None, name=name if name is not None else default, ports=renames)
        #: this instance's port name -> the FMU's variable name
        self.fmu_variables: dict[str, str] = {p.name: v.name for p, v in
                                              zip(self.inputs + self.outputs, ins + outs, strict=True)}
        #: the FMU's parameters (causality ``parameter``) by name
        self.parameter_info: dict[str, FMUVariable] = {v.name: v for v in variables if v.causality == "parameter"}
        self.parameters: dict[str, float] = self._check_parameters(parameters, variables)
        #: the FMU's continuous states (ModelStructure/Derivatives), by the FMU's names
        self.state_variables: tuple[str, ...] = tuple(
            d.variable.derivative.name for d in (md.derivatives or ()) if d.variable.derivative is not None)
        #: variables whose start value may be set before initialization (``start=``), by name
        self.start_info: dict[str, FMUVariable] = {
            v.name: v for v in variables if v.causality in ("local", "output") and v.variability in
            ("continuous", "discrete") and v.initial in ("exact", "approx") and v.type in _PORT_TYPES}
        self._variables: dict[str, FMUVariable] = {v.name: v for v in variables}
        #: start values set at every reset (``start=``), by the FMU's names
        self.start: dict[str, float] = self.check_start(start)
        self._tmp: str | None = None
        #: the first Fatal status of any instance of this FMU (its library copy), described; then no call is allowed
        self._fatal: list[str] = []

    @staticmethod
    def _type_of(variables: list[FMUVariable], name: str) -> str:
        return next(v.type for v in variables if v.name == name)

    # ------------------------------------------------------------------ declarations
    def _check_parameters(self, parameters: Mapping[str, Any] | None, variables: list[FMUVariable]) -> dict[str, float]:
        who = f"FMUSubsystem {self.name!r} ({str(self.path)!r})"
        if parameters is None:
            return {}
        if not isinstance(parameters, Mapping):
            raise ValidationError(f"{who}: parameters = {parameters!r} must be a mapping of the FMU's parameter names to values.")
        by_name = {v.name: v for v in variables}
        settable = [n for n, v in self.parameter_info.items() if v.variability in ("fixed", "tunable")]
        problems: list[str] = []
        out: dict[str, float] = {}
        for key, value in parameters.items():
            v = by_name.get(key)
            if v is None:
                problems.append(f"{key!r} is not a parameter of the FMU{did_you_mean(str(key), settable)} "
                                f"(its parameters: {settable})")
                continue
            if v.causality != "parameter":
                kind = "an input: it is a port, fed through the System" if v.causality == "input" else \
                    f"a variable of causality {v.causality!r}, not a parameter"
                problems.append(f"{key!r} is {kind}")
                continue
            if v.variability not in ("fixed", "tunable"):
                problems.append(f"parameter {key!r} has variability {v.variability!r}; only fixed and tunable ones can be set")
                continue
            if v.type not in _PORT_TYPES:
                problems.append(f"parameter {key!r} is of type {v.type}; only {', '.join(_PORT_TYPES)} can be set")
                continue
            if v.size > 1:
                problems.append(f"parameter {key!r} is an array of {v.size} values; only scalar parameters can be set")
                continue
            x, why = _value(f"parameter {key!r}", value, v, "parameter")
            if why:
                problems.append(why)
            else:
                out[key] = x
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
        return out

    def check_start(self, start: Mapping[str, Any] | None) -> dict[str, float]:
        """Start values checked against :attr:`start_info`; every problem in one ValidationError.

        Names are the FMU's variable names; a name that is a parameter, an input or a calculated
        variable is refused saying what it is; values must be finite (integral for Integer ones,
        0/1 or bool for Boolean ones) and inside the variable's declared ``min``/``max``.
        """
        who = f"FMUSubsystem {self.name!r} ({str(self.path)!r})"
        if start is None:
            return {}
        if not isinstance(start, Mapping):
            raise ValidationError(f"{who}: start = {start!r} must be a mapping of the FMU's variable names to values.")
        problems: list[str] = []
        out: dict[str, float] = {}
        settable = sorted(self.start_info)
        for key, value in start.items():
            v = self.start_info.get(key)
            if v is None:
                w = self._variables.get(key)
                if w is None:
                    problems.append(f"start {key!r} is not a variable of the FMU{did_you_mean(str(key), settable)} "
                                    f"(variables whose start value can be set: {settable})")
                elif w.causality == "parameter":
                    problems.append(f"start {key!r} is a parameter: set it with parameters=")
                elif w.causality == "input":
                    problems.append(f"start {key!r} is an input: it is a port, fed through the System")
                else:
                    problems.append(f"start {key!r} cannot be set before initialization (causality {w.causality!r}, "
                                    f"variability {w.variability!r}, initial {w.initial!r}; FMI sets start values "
                                    f"of variables with initial=\"exact\" or \"approx\" only)")
                continue
            if v.size > 1:
                problems.append(f"start {key!r} is an array of {v.size} values; only scalar start values can be set")
                continue
            x, why = _value(f"start {key!r}", value, v, "variable")
            if why:
                problems.append(why)
            else:
                out[key] = x
        if problems:
            raise ValidationError(f"{who}: " + "; ".join(problems) + ".")
        return out

    def analysis(self) -> dict[str, Any]:
        """What the analysis says of this FMU: its file and FMI version, which outputs' dependencies
        are declared and which are taken as every input (the conservative default), how its state is
        saved, and its inputs that are no ports."""
        undeclared = [self.fmu_variables_inverse[n] for n in self.undeclared_dependencies]
        return {"file": self.path.name, "fmi_version": self.fmi_version, "model": self.model_name,
                "dependencies": {"declared": sorted(o.name for o in self.outputs if o.name not in undeclared),
                                 "every_input": undeclared,
                                 "note": ("outputs in every_input declare no dependencies in ModelStructure: each is "
                                          "taken to depend on every input (the conservative default)")
                                 if undeclared else "every output declares its dependencies"},
                "state": (("fmi3GetFMUState/SetFMUState" if self.fmi3 else "fmi2GetFMUstate/SetFMUstate")
                          if self.can_get_and_set_state else
                          "cannot be saved (canGetAndSetFMUstate=\"false\"): to go back, reset and run again from "
                          "the start"),
                "held_inputs": {k: v for k, v in self.held_inputs.items()},
                "unread_outputs": dict(self.unread_outputs)}

    @property
    def fmu_variables_inverse(self) -> dict[str, str]:
        """The FMU's variable name -> this instance's port name."""
        return {v: p for p, v in self.fmu_variables.items()}

    def input_starts(self) -> dict[str, float]:
        """Each input column's declared start value (what the FMU holds until it is set; else 0)."""
        out = {}
        for p, v in zip(self.inputs, self._in_vars, strict=True):
            starts = v.starts if len(v.starts) == p.size else (v.start,) * p.size
            for c, x in zip(p.columns, starts, strict=True):
                out[c] = x if x is not None else 0.0
        return out

    def fmu_variable(self, port: str) -> FMUVariable:
        """The FMU variable behind this instance's port ``port``."""
        self.port(port)  # did-you-mean on an unknown name
        name = self.fmu_variables[port]
        return next(v for v in self._in_vars + self._out_vars if v.name == name)

    # ------------------------------------------------------------------ numerics
    def kernel_params(self) -> Any:
        """Refused: the kernels of an FMU get the FMU instances of a SystemModel (see :meth:`open_instances`)."""
        raise SurrosimError(f"FMUSubsystem {self.name!r}: its kernels need FMU instances, which a SystemModel opens "
                            f"(open_instances); simulate the FMU in a SystemModel.")

    def step(self, t: float, dt: float, u: Mapping[str, Any], x: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Refused: an FMU's state lives inside the FMU, so it cannot be stepped from a given ``x``."""
        raise SurrosimError(f"FMUSubsystem {self.name!r}: an FMU cannot be stepped from a given state x (its state "
                            f"lives inside the FMU, not in x); simulate it in a SystemModel.")

    def open_instances(self, n: int, dt: float) -> FMUInstances:
        """Instantiate ``n`` FMUs for one SystemModel stepped by ``dt`` (see :class:`FMUInstances`)."""
        return FMUInstances(self, n, dt)

    def _unzipped(self) -> str:
        if self._tmp is None:
            fmpy, _, _ = _fmpy()
            tmp = tempfile.mkdtemp(prefix="surrosim-fmu-")
            weakref.finalize(self, shutil.rmtree, tmp, True)
            fmpy.extract(str(self.path), unzipdir=tmp)
            self._tmp = tmp
        return self._tmp

    def __repr__(self) -> str:
        return f"FMUSubsystem({str(self.path)!r}, name={self.name!r})"


class _Slave:
    """One FMU instance, its callbacks and the messages it logged."""

    __slots__ = ("fmu", "label", "messages", "callbacks", "alive", "fresh", "failed", "generation", "env",
                 "fatal", "set_direct", "set_all", "get_out", "do_step", "step_flags")

    def __init__(self, fmu: Any, label: str, messages: collections.deque, callbacks: Any, generation: int, env: int,
                 fatal: list[str]):
        self.fmu = fmu
        self.fatal = fatal  # shared by every instance of the FMU's library: non-empty after a Fatal status
        self.env = env
        self.label = label
        self.messages = messages
        self.callbacks = callbacks  # kept referenced: the FMU calls into it
        self.alive = False
        self.fresh = True
        self.failed = 0
        self.generation = generation


def _kind(v: FMUVariable, fmi3: bool) -> str:
    """The FMI type whose ``fmi<2|3>Set<kind>``/``Get<kind>`` moves ``v``'s values (Enumeration: Integer, FMI 3.0 Int64)."""
    if v.type == "Enumeration":
        return "Int64" if fmi3 else "Integer"
    return v.type


class _Group:
    """Values of one FMI type moved in one call: ctypes value references and a buffer with a NumPy view.

    ``args`` are the call's arguments after the instance: ``(vr, nvr, values)`` in FMI 2.0,
    ``(vr, nvr, values, nValues)`` in FMI 3.0 (an array variable holds several values).
    """

    __slots__ = ("kind", "vr", "n", "buf", "view", "pos", "args", "real", "boolean", "lo", "hi")

    def __init__(self, kind: str, vrs: list[int], pos: list[int], fmi3: bool):
        self.kind = kind
        self.n = len(vrs)
        self.vr = (ctypes.c_uint * self.n)(*vrs)   # fmi2ValueReference and fmi3ValueReference: unsigned int
        ctype = _CTYPES[kind + ("3" if fmi3 else "2") if kind == "Boolean" else kind]
        self.buf = (ctype * len(pos))()
        self.view = np.ctypeslib.as_array(self.buf)
        self.real = kind in _REAL_TYPES
        self.boolean = kind == "Boolean"
        if not self.real and not self.boolean:   # integers saturate at their C type's range, never wrap
            info = np.iinfo(self.view.dtype)
            self.lo, self.hi = float(info.min), float(info.max)
        contiguous = pos == list(range(pos[0], pos[0] + len(pos)))
        self.pos: Any = slice(pos[0], pos[0] + len(pos)) if contiguous else np.array(pos, dtype=np.intp)
        self.args = (self.vr, self.n, self.buf, len(pos)) if fmi3 else (self.vr, self.n, self.buf)


def _put(g: _Group, u: np.ndarray) -> None:
    """Copy the group's inputs from ``u`` into its buffer (integers rounded, Boolean nonzero)."""
    if g.real:
        g.view[:] = u[g.pos]
    elif g.boolean:
        g.view[:] = u[g.pos] != 0
    else:
        g.view[:] = np.clip(np.rint(u[g.pos]), g.lo, g.hi)


def _groups(variables: tuple[FMUVariable, ...], positions: list[int], fmi3: bool) -> list[_Group]:
    """One group per call kind; ``positions[k]`` is where variable ``k``'s first value sits in the
    port vector (an array variable's values follow it)."""
    by: dict[str, tuple[list[int], list[int]]] = {}
    for v, j in zip(variables, positions, strict=True):
        vrs, pos = by.setdefault(_kind(v, fmi3), ([], []))
        vrs.append(v.value_reference)
        pos.extend(range(j, j + v.size))
    return [_Group(kind, vrs, pos, fmi3) for kind, (vrs, pos) in by.items()]


def _check_alive(sub: FMUSubsystem) -> None:
    """Refuse any further call into an FMU one of whose instances returned Fatal."""
    if sub._fatal:
        raise SurrosimError(f"FMUSubsystem {sub.name!r} ({str(sub.path)!r}): an instance of the FMU returned Fatal, "
                            f"after which FMI {sub.fmi_version[:3]} allows no call to any of its instances (not even a "
                            f"reset); build a "
                            f"new FMUSubsystem from the file (a fresh copy of its library) and a new SystemModel. "
                            f"The failure: {sub._fatal[0]}")


def _free_states(slaves: list[_Slave], handles: list[Any], generations: list[int]) -> None:
    for s, h, g in zip(slaves, handles, generations, strict=True):
        if s.alive and s.generation == g and not s.fatal:
            try:
                s.fmu.freeFMUState(h)
            except Exception as exc:  # a finalizer must not raise; the FMU frees it with its instance
                log.debug("FMU %s: fmi2FreeFMUstate failed (%s)", s.label, exc)


def _close(slaves: list[_Slave | None], state_finalizers: list[Any]) -> None:
    for fin in state_finalizers:
        fin()
    for s in slaves:
        if s is not None:
            _free_slave(s)


def _free_slave(s: _Slave) -> None:
    if not s.alive:
        return
    s.alive = False
    if s.fatal:  # no FMI call is allowed any more
        _ABANDONED.append(s)
        return
    try:
        if s.failed < 3 and not s.fresh:
            s.fmu.terminate()
    except Exception as exc:
        log.debug("FMU %s: fmi2Terminate failed (%s)", s.label, exc)
    try:
        s.fmu.freeInstance()
    except Exception as exc:
        log.debug("FMU %s: fmi2FreeInstance failed (%s)", s.label, exc)
    _ROUTES.pop(s.env, None)


class FMUState:
    """The saved internal states (``fmi2GetFMUstate``) of one model's FMU instances.

    Valid only for the :class:`FMUInstances` that took it; freed when no longer referenced
    (``fmi2FreeFMUstate``) or when the instances are closed.
    """

    def __init__(self, owner: FMUInstances, handles: list[Any]):
        self._owner = weakref.ref(owner)
        self._slaves = list(owner._slaves)
        self._handles = handles
        self._generations = [s.generation for s in self._slaves]
        fin = weakref.finalize(self, _free_states, self._slaves, handles, self._generations)
        owner._state_finalizers.append(fin)


class FMUInstances:
    """The FMU instances of one SystemModel: the kernels' ``p`` (:class:`~surrosim.system.HeldInstances`).

    One FMU instance per System instance, instantiated here, reset and initialized by
    :meth:`reset`, freed by :meth:`close` or when no longer referenced.
    """

    def __init__(self, sub: FMUSubsystem, n: int, dt: float):
        if sub.can_be_instantiated_only_once and n > 1:
            raise ValidationError(f"FMUSubsystem {sub.name!r} ({str(sub.path)!r}): the FMU declares "
                                  f"canBeInstantiatedOnlyOncePerProcess=\"true\", so a model of {n} instances cannot "
                                  f"hold it; use n=1 (one FMU per process).")
        _, fmi2, _ = _fmpy()
        _check_alive(sub)
        self.sub = sub
        self.n = n
        self.dt = float(dt)
        self._fmi2 = fmi2
        from fmpy.fmi1 import FMICallException

        self._call_error = FMICallException
        # fmi2DoStep's noSetFMUStatePriorToCurrentPoint: promise no rollback unless states can be restored
        self._no_rollback = 0 if sub.can_get_and_set_state else 1
        j = 0
        in_pos = []
        for p in sub.inputs:
            in_pos.append(j)
            j += p.size
        direct = {d for o in sub.outputs for d in sub.direct_inputs(o.name)}
        names = [p.name for p in sub.inputs]
        v3 = sub.fmi3
        self._api = "fmi3" if v3 else "fmi2"
        self._in_all = _groups(sub._in_vars, in_pos, v3) if sub.inputs else []
        dvars = tuple(v for v, nm in zip(sub._in_vars, names, strict=True) if nm in direct)
        dpos = [k for k, nm in zip(in_pos, names, strict=True) if nm in direct]
        self._in_direct = _groups(dvars, dpos, v3) if dvars else []
        out_pos = list(itertools.accumulate([0] + [p.size for p in sub.outputs]))[:-1]
        self._out = _groups(sub._out_vars, out_pos, v3) if sub.outputs else []
        self._params = []
        for pname, value in sub.parameters.items():
            v = sub.parameter_info[pname]
            self._params.append((_kind(v, v3), v.value_reference, value))
        self._starts: dict[str, float] = dict(sub.start)
        self._slaves: list[_Slave | None] = [None] * n
        self._state_finalizers: list[Any] = []
        self._finalizer = weakref.finalize(self, _close, self._slaves, self._state_finalizers)
        for i in range(n):
            self._slaves[i] = self._instantiate(i, 0)
        self._bind_all()

    @property
    def params(self) -> FMUInstances:
        """What the kernels get as ``p``: these instances."""
        return self

    # ------------------------------------------------------------------ lifecycle
    def _who(self, i: int) -> str:
        s = self.sub
        return f"FMU {str(s.path)!r} (subsystem {s.name!r}, instance {i})"

    def _log_text(self, s: _Slave) -> str:
        kept = [(st, msg) for st, msg in s.messages if st >= 1]
        if not kept:
            return ("the FMU logged no warning or error (some FMUs, OpenModelica's among them, print their "
                    "errors to the process's standard output instead; debug_logging=True keeps every message)")
        seen = list(dict.fromkeys(f"[{_STATUS[st] if 0 <= st < len(_STATUS) else st}] {msg}" for st, msg in kept))
        return "the FMU's log: " + " | ".join(seen[-5:])

    def _instantiate(self, i: int, generation: int) -> _Slave:
        _, fmi2, _ = _fmpy()
        sub = self.sub
        label = f"{sub.name}[{i}]"
        messages: collections.deque = collections.deque(maxlen=_LOG_KEPT)
        debug = sub.debug_logging
        env = next(_ENV_IDS)
        _ROUTES[env] = (messages, label, sub.path.name, debug)
        callbacks = _callbacks3(env) if sub.fmi3 else _callbacks(env)
        try:
            if sub.fmi3:
                from fmpy import fmi3

                fmu = fmi3.FMU3Slave(guid=sub.guid, unzipDirectory=sub._unzipped(),
                                     modelIdentifier=sub.model_identifier, instanceName=label)
            else:
                fmu = fmi2.FMU2Slave(guid=sub.guid, unzipDirectory=sub._unzipped(),
                                     modelIdentifier=sub.model_identifier, instanceName=label)
        except Exception as exc:  # FMPy: "Cannot find shared library" / "Failed to load shared library ..."
            _ROUTES.pop(env, None)
            raise SurrosimError(f"{self._who(i)}: cannot load its binary: {exc}") from exc
        slave = _Slave(fmu, label, messages, callbacks, generation, env, sub._fatal)
        try:
            if sub.fmi3:
                _instantiate3(fmu, callbacks, env)
            else:
                _claim_logger()
                fmu.instantiate(callbacks=callbacks, loggingOn=True)
        except Exception as exc:
            fmu.freeLibrary()
            _ROUTES.pop(env, None)
            raise SurrosimError(f"{self._who(i)}: {self._api}Instantiate{'CoSimulation' if sub.fmi3 else ''} failed; "
                                f"{self._log_text(slave)}.") from exc
        slave.alive = True
        chatty = any(st == 0 for st, _ in messages)
        if chatty and not debug and sub.log_categories:
            keep = [c for c in sub.log_categories if c != "logAll" and "call" not in c.lower()]
            try:
                fmu.setDebugLogging(bool(keep), keep)
            except Exception as exc:
                log.debug("FMU %s: fmi2SetDebugLogging failed (%s); keeping every message", label, exc)
        return slave

    def _bind(self, s: _Slave) -> None:
        """Precompute one instance's FMI calls: the library's functions, as FMPy typed them, called directly."""
        dll, a = s.fmu.dll, self._api
        s.set_direct = [(getattr(dll, f"{a}Set{g.kind}"), f"{a}Set{g.kind}", g) for g in self._in_direct]
        s.set_all = [(getattr(dll, f"{a}Set{g.kind}"), f"{a}Set{g.kind}", g) for g in self._in_all]
        s.get_out = [(getattr(dll, f"{a}Get{g.kind}"), f"{a}Get{g.kind}", g) for g in self._out]
        s.do_step = getattr(dll, f"{a}DoStep")
        if self.sub.fmi3:   # fmi3DoStep's out-arguments: eventHandlingNeeded, terminateSimulation, earlyReturn, lastSuccessfulTime
            flags = (ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double())
            s.step_flags = (flags, tuple(ctypes.byref(f) for f in flags))

    def _bind_all(self) -> None:
        for s in self._slaves:
            self._bind(s)

    def reset(self, t0: float, start: Mapping[str, Any] | None = None) -> None:
        """Reset every instance (``fmi2Reset``, or a new instance where that fails) and initialize it at ``t0``.

        Initialization: ``fmi2SetupExperiment(t0)``, the parameters, the start values (the
        subsystem's ``start``, updated by ``start`` for this run only: the FMU's variable names,
        checked by :meth:`FMUSubsystem.check_start`), ``fmi2EnterInitializationMode``,
        ``fmi2ExitInitializationMode``; inputs keep their start values until the first step sets them.
        """
        t0 = float(t0)
        starts = {**self.sub.start, **self.sub.check_start(start)} if start else self.sub.start
        values = list(self._params)
        for name, value in starts.items():
            v = self.sub.start_info[name]
            values.append((_kind(v, self.sub.fmi3), v.value_reference, value))
        self._starts = starts
        _check_alive(self.sub)
        _claim_logger()
        for i in range(self.n):
            s = self._slaves[i]
            if not s.fresh:
                ok = False
                if s.failed < 3:  # after Error, fmi2Reset may bring it back; else a new instance
                    try:
                        s.fmu.reset()
                        ok = True
                    except self._call_error as exc:
                        log.debug("FMU %s: fmi2Reset failed (%s); instantiating it again", s.label, exc)
                if not ok:
                    _free_slave(s)
                    s = self._slaves[i] = self._instantiate(i, s.generation + 1)
                    self._bind(s)
            s.fresh = False
            s.failed = 0
            fmu = s.fmu
            try:
                if not self.sub.fmi3:   # FMI 3.0 gives the tolerance and start time on entering initialization
                    fmu.setupExperiment(tolerance=self.sub.tolerance, startTime=t0)
                for kind, vr, value in values:
                    cast = float if kind in _REAL_TYPES else bool if kind == "Boolean" else int
                    getattr(fmu, f"set{kind}")([vr], [cast(value)])
                if self.sub.fmi3:
                    fmu.enterInitializationMode(tolerance=self.sub.tolerance, startTime=t0)
                else:
                    fmu.enterInitializationMode()
                fmu.exitInitializationMode()
            except self._call_error as exc:
                raise self._fail(i, t0, exc, f"initialization{self._param_note()}") from exc

    def _param_note(self) -> str:
        note = ""
        if self.sub.parameters:
            note = ", with parameters " + ", ".join(f"{k} = {v:g}" for k, v in self.sub.parameters.items())
        if self._starts:
            note += ", with start values " + ", ".join(f"{k} = {v:g}" for k, v in self._starts.items())
        return note

    def close(self) -> None:
        """Free every saved state and FMU instance now (``fmi2Terminate``, ``fmi2FreeInstance``)."""
        self._finalizer()

    # ------------------------------------------------------------------ kernels' calls
    def _fail(self, i: int, t: float | None, exc: Any, what: str) -> SurrosimError:
        s = self._slaves[i]
        s.failed = max(s.failed, int(exc.status))
        status = _STATUS[exc.status] if 0 <= exc.status < len(_STATUS) else str(exc.status)
        hint = ""
        if exc.function.endswith("DoStep") and self.sub.default_step is not None and \
                not math.isclose(self.sub.default_step, self.dt, rel_tol=1e-9):
            hint = (f"; the FMU's DefaultExperiment stepSize is {self.sub.default_step:g} s and the System's dt "
                    f"{self.dt:g} s")
        when = f" at t = {float(t):.6g} s" if t is not None else ""
        msg = f"{self._who(i)}: {exc.function} returned {status}{when} ({what}{hint}); {self._log_text(s)}."
        if exc.status >= 4 and not s.fatal:
            s.fatal.append(msg)
        return SurrosimError(msg)

    def output(self, i: int, t: float, u: np.ndarray, y: np.ndarray) -> None:
        """Set the inputs the outputs depend on directly and read the outputs at ``t`` into ``y``."""
        if i == 0:  # once per step: FMPy's message proxy is process-wide
            _claim_logger()
        s = self._slaves[i]
        if s.fatal:
            _check_alive(self.sub)
        c = s.fmu.component
        try:
            for call, name, g in s.set_direct:
                _put(g, u)
                r = call(c, *g.args)
                if r > 1:
                    raise self._call_error(name, r)
            for call, name, g in s.get_out:
                r = call(c, *g.args)
                if r > 1:
                    raise self._call_error(name, r)
                y[g.pos] = g.view
        except self._call_error as exc:
            raise self._fail(i, t, exc, "reading the outputs") from exc

    def update(self, i: int, t: float, dt: float, u: np.ndarray) -> None:
        """Set every input and advance the FMU from ``t`` to ``t + dt`` (``fmi2DoStep``)."""
        s = self._slaves[i]
        if s.fatal:
            _check_alive(self.sub)
        c = s.fmu.component
        try:
            for call, name, g in s.set_all:
                _put(g, u)
                r = call(c, *g.args)
                if r > 1:
                    raise self._call_error(name, r)
            if self.sub.fmi3:
                flags, refs = s.step_flags
                r = s.do_step(c, t, dt, bool(self._no_rollback), *refs)
                if r <= 1 and flags[1].value:   # terminateSimulation: the FMU cannot go on
                    raise self._call_error("fmi3DoStep", 3)
            else:
                r = s.do_step(c, t, dt, self._no_rollback)
            if r > 1:
                raise self._call_error(f"{self._api}DoStep", r)
        except self._call_error as exc:
            what = f"step of {float(dt):g} s"
            if self.sub.fmi3 and s.step_flags[0][1].value:
                what += ", the FMU asked to terminate the simulation"
            raise self._fail(i, t, exc, what) from exc

    # ------------------------------------------------------------------ state
    def get_state(self) -> FMUState:
        """Save every instance's state (``fmi2GetFMUstate``), or say that the FMU cannot."""
        sub = self.sub
        if not sub.can_get_and_set_state:
            raise SurrosimError(f"FMUSubsystem {sub.name!r} ({str(sub.path)!r}): the FMU cannot save its state (it "
                                f"declares canGetAndSetFMUstate=\"false\"), so get_state/set_state are not available; "
                                f"to go back, reset the model and run again from the start (or from t0 with reset(t0=...)).")
        _check_alive(sub)
        _claim_logger()
        handles = []
        for i, s in enumerate(self._slaves):
            try:
                handles.append(s.fmu.getFMUState())
            except self._call_error as exc:
                for s2, h in zip(self._slaves, handles, strict=False):
                    s2.fmu.freeFMUState(h)
                raise self._fail(i, None, exc, "saving its state") from exc
        return FMUState(self, handles)

    def set_state(self, state: FMUState) -> None:
        """Restore every instance's state from :meth:`get_state` of these instances."""
        sub = self.sub
        if not isinstance(state, FMUState) or state._owner() is not self:
            raise ValidationError(f"FMUSubsystem {sub.name!r}: the state was not saved by this model's FMU instances "
                                  f"(an FMU state is valid only for the instance that took it); take it with "
                                  f"get_state of this model.")
        _check_alive(sub)
        _claim_logger()
        for i, (s, h, g) in enumerate(zip(self._slaves, state._handles, state._generations, strict=True)):
            if s.generation != g or s is not state._slaves[i]:
                raise ValidationError(f"{self._who(i)}: the saved state belongs to an FMU instance that was replaced "
                                      f"since (after a failure, reset instantiates it again); take a new state.")
            try:
                s.fmu.setFMUState(h)
            except self._call_error as exc:
                raise self._fail(i, None, exc, "restoring its state") from exc
            s.failed = 0
