"""A study, declared in one TOML file: the typed, frozen specification the engine runs.

``Study.from_toml(path)`` reads ``study.toml`` (format ``surrosim-study``, version 1,
docs/study-format.md) with :mod:`tomllib`, checks every key and reports every problem in one
:class:`~surrosim.errors.StudyError`, each naming the file and the key (unknown keys with a
did-you-mean, reversed or empty ranges, a validation seed used for training, ...).  With
``check_system=True`` (the default) it also imports the system factory, builds the
:class:`~surrosim.system.System` and checks the study against its ports: every external input
declared (none left unconnected), units equal, ranges inside the ports' ranges, judged
outputs that exist.

Below this edge everything is a frozen dataclass; no stage reads the TOML again.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import importlib
import keyword
import math
import re
import sys
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._checks import did_you_mean, is_finite_number, is_version
from ..errors import StudyError, SurrosimError
from ..sampling.signals import GENERATOR_KINDS, VARYING_KINDS, InputChannel
from ..surrogates.registry import DEFAULT_FAMILIES
from ..surrogates.registry import FAMILIES as _FAMILIES
from ..system import Port, System
from .fmus import ConnectionSpec, FMUSpec, FMUWiring, wire_fmus

__all__ = ["FORMAT", "VERSION", "Study", "SystemSpec", "InputSpec", "OutputSpec", "CampaignSpec", "DecompositionSpec",
           "FitSpec", "ValidationSpec", "RealtimeSpec", "MapOverride", "StartSpec", "FMUSpec", "ConnectionSpec",
           "TEAR_MODES", "DESIGNS", "MAX_FILE_BYTES"]

FORMAT = "surrosim-study"
VERSION = 1
TEAR_MODES = ("measured", "declared", "none")
DESIGNS = ("lhs", "sobol", "halton", "random")
MAX_FILE_BYTES = 1 << 20
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_FACTORY = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*$")
#: Largest macro step and duration a study may ask for (s); runs take duration / dt steps.
MAX_DT, MIN_DT = 1.0, 1e-6
MAX_DURATION = 3600.0
MAX_RUNS = 10_000
#: Training draws from campaign.seed to campaign.seed + this (the campaign and its coverage rounds).
TRAINING_SEED_SPAN = 2


@dataclass(frozen=True)
class SystemSpec:
    """The reference: ``factory`` (``"package.module:function"``) returning a System, or the
    ``fmus`` (``[[fmus]]``) wired by ``connections`` (``[[connections]]``).

    ``path``: folders put in front of ``sys.path`` while the factory is imported (absolute);
    ``params``: a parameter file handed to the factory as ``factory(params=str(path))``, or None
    (then the factory is called with no argument); ``dt``: the macro step (s).
    """

    factory: str | None = None
    path: tuple[Path, ...] = ()
    params: Path | None = None
    dt: float = 1e-3
    fmus: tuple[FMUSpec, ...] = ()
    connections: tuple[ConnectionSpec, ...] = ()
    #: the SSP 1.0 file the ``fmus`` and ``connections`` were read from (``[system] ssp``), or None
    ssp: Path | None = None

    def identity(self) -> Any:
        """What identifies the reference in a dataset's configuration: the factory, or every
        FMU file's SHA-256 with its instance, parameters and start values, and the connections."""
        if not self.fmus:
            return self.factory
        return {"fmus": [{"sha256": hashlib.sha256(f.path.read_bytes()).hexdigest(), "name": f.name,
                          "parameters": dict(f.parameters), "start": dict(f.start), "ports": dict(f.ports)}
                         for f in self.fmus],
                "connections": [[c.source, c.target, c.tearable] for c in self.connections]}

    def wire(self) -> FMUWiring:
        """The System of the FMUs and how it is wired (a StudyError lists every problem)."""
        wiring, problems = wire_fmus(self.fmus, self.connections, self.dt)
        if wiring is None:
            raise StudyError(str(self.ssp) if self.ssp else "(fmus)", _ssp_keys(problems, self) if self.ssp else problems)
        return wiring

    @contextmanager
    def _on_path(self) -> Iterator[None]:
        added = [str(p) for p in self.path if str(p) not in sys.path]
        sys.path[:0] = added
        try:
            yield
        finally:
            for p in added:
                if p in sys.path:
                    sys.path.remove(p)

    def resolve(self) -> Callable[..., Any]:
        """The factory function (imports its module)."""
        module, _, func = self.factory.partition(":")
        with self._on_path():
            mod = importlib.import_module(module)
        fn = getattr(mod, func, None)
        if not callable(fn):
            raise AttributeError(f"module {module!r} has no function {func!r}")
        return fn

    def build(self, params: Path | None = None) -> System:
        """Call the factory (with ``params``, default this spec's parameter file) and check it returns a
        System; or wire the FMUs."""
        if self.fmus:
            return self.wire().system
        fn = self.resolve()
        p = params if params is not None else self.params
        with self._on_path():   # a factory may import its siblings when called
            system = fn(params=str(p)) if p is not None else fn()
        if not isinstance(system, System):
            raise TypeError(f"factory {self.factory!r} returned {type(system).__name__}, expected a surrosim.system.System")
        if abs(system.dt - self.dt) > 1e-12 * self.dt:
            system = System(list(system.subsystems), torn=sorted(system.torn), solver=system.solver, dt=self.dt,
                            name=system.name)
        return system


@dataclass(frozen=True)
class InputSpec:
    """An external input: SI ``unit``, range ``[low, high]``, optional slew ``rate_limit`` (unit/s),
    the ``rest`` value runs start from, and the generator kinds that excite it in training."""

    name: str
    unit: str
    low: float
    high: float
    rate_limit: float | None = None
    rest: float = 0.0
    excite: tuple[str, ...] = VARYING_KINDS

    def channel(self) -> InputChannel:
        """The sampling stage's view of this input."""
        return InputChannel(self.name, self.low, self.high, rate_limit=self.rate_limit, rest=self.rest,
                            kinds=self.excite)


@dataclass(frozen=True)
class StartSpec:
    """A start value drawn per run: ``name`` is ``"<instance>.<variable>"`` (an FMU's local with
    ``initial="exact"``, e.g. ``left._D_outputAlias_x1``), drawn in ``[low, high]`` by the
    campaign's design and set before the FMU is initialized."""

    name: str
    low: float
    high: float

    @property
    def instance(self) -> str:
        return self.name.partition(".")[0]

    @property
    def variable(self) -> str:
        return self.name.partition(".")[2]


@dataclass(frozen=True)
class OutputSpec:
    """A judged output and its PRE floor (output units: the smallest max|y| PRE divides by)."""

    name: str
    floor: float


@dataclass(frozen=True)
class CampaignSpec:
    """The training campaign: ``runs`` generated runs of ``duration`` s (the quick budget's
    ``quick_runs`` x ``quick_duration``), their generator parameters from a ``design``, ``seed``;
    ``subsets``: most runs excite a random subset of the inputs, the others held at rest;
    ``max_failed``: the share of runs the reference may fail in (raise: an FMU returning Error
    or Fatal) and the build still go on without them."""

    seed: int = 0
    runs: int = 32
    duration: float = 30.0
    design: str = "lhs"
    quick_runs: int = 6
    quick_duration: float = 10.0
    subsets: bool = True
    max_failed: float = 0.05


@dataclass(frozen=True)
class DecompositionSpec:
    """``tear``: "measured" (every state-carried coupling in a loop whose lag error, measured on
    training runs, is at most ``threshold`` max |PRE| %), "declared" (the subsystems' declared
    tears, each verified) or "none"."""

    tear: str = "measured"
    threshold: float = 1.0


@dataclass(frozen=True)
class FitSpec:
    """Candidate families, Optuna trials per family and folds over training runs."""

    families: tuple[str, ...] = DEFAULT_FAMILIES
    trials: int = 1
    cv: int = 2


@dataclass(frozen=True)
class ValidationSpec:
    """Held-out scenario files, the acceptance (max and mean |PRE| %), the long free run's
    duration (0: none) and seed (never a training seed)."""

    scenarios: tuple[Path, ...] = ()
    max_abs_pre: float = 20.0
    mean_abs_pre: float = 10.0
    free_run_duration: float = 0.0
    free_run_seed: int = 1_000_003


@dataclass(frozen=True)
class RealtimeSpec:
    """The real-time step (s) and the per-step budget (µs) the GSBM must meet."""

    dt: float = 1e-3
    budget_us: float = 100.0


@dataclass(frozen=True)
class MapOverride:
    """A hand choice for one submodel (named by its member subsystems), reported as an override."""

    members: tuple[str, ...]
    reason: str
    stride: int | None = None
    families: tuple[str, ...] | None = None
    feed_back: tuple[str, ...] | None = None


@dataclass(frozen=True)
class Study:
    """One study: the system, its inputs and judged outputs, campaign, checks and budgets."""

    path: Path
    name: str
    system: SystemSpec
    inputs: tuple[InputSpec, ...]
    outputs: tuple[OutputSpec, ...]
    description: str = ""
    campaign: CampaignSpec = field(default_factory=CampaignSpec)
    decomposition: DecompositionSpec = field(default_factory=DecompositionSpec)
    fit: FitSpec = field(default_factory=FitSpec)
    validation: ValidationSpec = field(default_factory=ValidationSpec)
    realtime: RealtimeSpec = field(default_factory=RealtimeSpec)
    overrides: tuple[MapOverride, ...] = ()
    starts: tuple[StartSpec, ...] = ()

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(i.name for i in self.inputs)

    @property
    def start_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.starts)

    @property
    def output_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.outputs)

    @property
    def floors(self) -> dict[str, float]:
        return {o.name: o.floor for o in self.outputs}

    def override_for(self, members: Sequence[str]) -> MapOverride | None:
        key = tuple(sorted(members))
        return next((o for o in self.overrides if tuple(sorted(o.members)) == key), None)

    def build_system(self, params: Path | None = None) -> System:
        """The reference System at this study's macro step."""
        return self.system.build(params)

    def input(self, name: str) -> InputSpec:
        return next(i for i in self.inputs if i.name == name)

    @classmethod
    def from_toml(cls, path: str | Path, *, check_system: bool = True, params: str | Path | None = None,
                  check_scenarios: bool = True) -> Study:
        """Read and check a study file; every problem in one :class:`StudyError`.

        ``params`` replaces the file's ``system.params`` (``surrosim build --params``).
        ``check_scenarios=False`` lets a ``validation.scenarios`` pattern match no file yet (for
        writing the scenarios it names: ``surrosim scenarios --held-out``).
        """
        return _parse(Path(path), check_system=check_system, params=params, check_scenarios=check_scenarios)


# ----------------------------------------------------------------------------- parsing
class _Reader:
    """Collects problems, each as ``key: what is wrong (expected ...)``."""

    def __init__(self, path: Path):
        self.path = path
        self.problems: list[str] = []

    def bad(self, key: str, msg: str) -> None:
        self.problems.append(f"{key}: {msg}")

    def table(self, doc: Mapping[str, Any], key: str, allowed: Sequence[str], *, required: bool = False) -> dict[str, Any]:
        v = doc.get(key.rsplit(".", 1)[-1]) if "." in key else doc.get(key)
        if v is None:
            if required:
                self.bad(key, "missing table")
            return {}
        if not isinstance(v, dict):
            self.bad(key, f"must be a table, got {type(v).__name__}")
            return {}
        self.keys(v, key, allowed)
        return v

    def keys(self, doc: Mapping[str, Any], where: str, allowed: Sequence[str]) -> None:
        for k in doc:
            if k not in allowed:
                self.bad(f"{where}.{k}" if where else k, f"unknown key{did_you_mean(k, allowed)} "
                                                         f"(allowed: {', '.join(allowed)})")

    def number(self, doc: Mapping[str, Any], where: str, key: str, default: float | None, *, lo: float | None = None,
               hi: float | None = None, open_lo: bool = False, required: bool = False) -> float | None:
        k = f"{where}.{key}" if where else key
        if key not in doc:
            if required:
                self.bad(k, "missing")
            return default
        v = doc[key]
        rng = _range_text(lo, hi, open_lo)
        if not is_finite_number(v):
            self.bad(k, f"{v!r} is not a finite number{rng}")
            return default
        v = float(v)
        if (lo is not None and (v <= lo if open_lo else v < lo)) or (hi is not None and v > hi):
            self.bad(k, f"{v:g} is outside{rng}")
            return default
        return v

    def integer(self, doc: Mapping[str, Any], where: str, key: str, default: int, *, lo: int, hi: int) -> int:
        k = f"{where}.{key}" if where else key
        if key not in doc:
            return default
        v = doc[key]
        if type(v) is not int or not lo <= v <= hi:
            self.bad(k, f"{v!r} must be an integer in [{lo}, {hi}]")
            return default
        return v

    def boolean(self, doc: Mapping[str, Any], where: str, key: str, default: bool) -> bool:
        if key not in doc:
            return default
        v = doc[key]
        if not isinstance(v, bool):
            self.bad(f"{where}.{key}", f"{v!r} must be true or false")
            return default
        return v

    def string(self, doc: Mapping[str, Any], where: str, key: str, default: str | None, *,
               choices: Sequence[str] | None = None, required: bool = False) -> str | None:
        k = f"{where}.{key}" if where else key
        if key not in doc:
            if required:
                self.bad(k, "missing")
            return default
        v = doc[key]
        if not isinstance(v, str):
            self.bad(k, f"{v!r} must be a string")
            return default
        if choices is not None and v not in choices:
            self.bad(k, f"{v!r} is not one of {', '.join(choices)}{did_you_mean(v, choices)}")
            return default
        return v

    def strings(self, doc: Mapping[str, Any], where: str, key: str, *, choices: Sequence[str] | None = None,
                nonempty: bool = True) -> tuple[str, ...] | None:
        k = f"{where}.{key}" if where else key
        if key not in doc:
            return None
        v = doc[key]
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v) or (nonempty and not v):
            self.bad(k, f"{v!r} must be a{' non-empty' if nonempty else ''} list of strings")
            return None
        if choices is not None:
            for x in v:
                if x not in choices:
                    self.bad(k, f"{x!r} is not one of {', '.join(choices)}{did_you_mean(x, choices)}")
        if len(set(v)) != len(v):
            self.bad(k, f"{v!r} names an entry twice")
        return tuple(v)


def _range_text(lo: float | None, hi: float | None, open_lo: bool) -> str:
    if lo is None and hi is None:
        return ""
    a = "(" if open_lo else "["
    return f" (expected a number in {a}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}])"


_TOP = ("format", "version", "name", "description", "system", "fmus", "connections", "decomposition", "inputs",
        "outputs", "start", "campaign", "fit", "validation", "realtime", "overrides")


def _parse(path: Path, *, check_system: bool, params: str | Path | None = None,
           check_scenarios: bool = True) -> Study:
    where = str(path)
    try:
        st = path.stat()
    except OSError as exc:
        raise StudyError(where, [f"cannot read the study file ({exc.strerror or exc})"]) from None
    if not path.is_file():
        raise StudyError(where, ["is not a regular file (expected a study.toml)"])
    if st.st_size > MAX_FILE_BYTES:
        raise StudyError(where, [f"is {st.st_size} bytes, more than the {MAX_FILE_BYTES} a study file may have"])
    try:
        doc = tomllib.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise StudyError(where, [f"is not UTF-8 text ({exc.reason} at byte {exc.start})"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(where, [f"is not valid TOML: {exc}"]) from None
    r = _Reader(path)
    base = path.resolve().parent
    r.keys(doc, "", _TOP)
    if doc.get("format") != FORMAT:
        r.bad("format", f"{doc.get('format')!r} must be {FORMAT!r}")
    if not is_version(doc.get("version"), VERSION):
        r.bad("version", f"{doc.get('version')!r} must be {VERSION} (the only study format version)")
    name = r.string(doc, "", "name", None, required=True)
    if name is not None and not _NAME.match(name):
        r.bad("name", f"{name!r} must be 1-64 letters, digits, '.', '_' or '-' (it names the study folder)")
        name = None
    description = r.string(doc, "", "description", "") or ""

    fmus, connections = _fmus(r, doc, base)
    system = _system(r, doc, base, fmus, connections)
    wiring = None
    if system is not None and system.fmus and not any(x.startswith(("fmus", "connections")) and ".path" not in x
                                                      for x in r.problems):
        wiring, problems = wire_fmus(system.fmus, system.connections, system.dt)
        if system.ssp is not None:
            problems = _ssp_keys(problems, system)
        said = {x.split(":", 1)[0] for x in r.problems}   # a missing file is said once, by its key
        r.problems += [x for x in problems if x.split(":", 1)[0] not in said]
    if params is not None and system is not None and system.fmus:
        r.bad("system.params", "--params is for a system factory; an FMU's parameters go in its [[fmus]] table "
                               "(or the SSP file's parameter bindings)")
    elif params is not None and system is not None:
        p = Path(params).resolve()
        if not p.is_file():
            r.bad("system.params", f"--params {str(params)!r} is not a file")
        system = dataclasses.replace(system, params=p)
    dec_t = r.table(doc, "decomposition", ("tear", "threshold"))
    decomposition = DecompositionSpec(tear=r.string(dec_t, "decomposition", "tear", "measured", choices=TEAR_MODES) or "measured",
                                      threshold=r.number(dec_t, "decomposition", "threshold", 1.0, lo=0.0, hi=100.0,
                                                         open_lo=True) or 1.0)
    ports = {c: p for p in wiring.system.external_inputs for c in p.columns} if wiring is not None else None
    # FMUs that cannot be wired: their inputs cannot be known (the FMUs' problems are listed already)
    unwired = system is None and isinstance(doc.get("system"), dict) and "ssp" in doc["system"]
    inputs = () if unwired or (system is not None and system.fmus and wiring is None) else _inputs(r, doc, ports)
    outputs = _outputs(r, doc)
    starts = _starts(r, doc)
    campaign = _campaign(r, doc)
    fit = _fit(r, doc)
    validation = _validation(r, doc, base, campaign, check_scenarios)
    rt = r.table(doc, "realtime", ("dt", "budget_us"))
    realtime = RealtimeSpec(dt=r.number(rt, "realtime", "dt", 1e-3, lo=MIN_DT, hi=MAX_DT) or 1e-3,
                            budget_us=r.number(rt, "realtime", "budget_us", 100.0, lo=0.0, hi=1e6, open_lo=True) or 100.0)
    overrides = _overrides(r, doc)
    if system is None and "system" in doc and not any(x.startswith(("system", "fmus")) for x in r.problems):
        r.bad("system", "missing")
    study = None
    if system is not None:
        study = Study(path=path.resolve(), name=name or "study", description=description, system=system,
                      inputs=inputs, outputs=outputs, campaign=campaign, decomposition=decomposition, fit=fit,
                      validation=validation, realtime=realtime, overrides=overrides, starts=starts)
        if check_system and (not system.fmus or wiring is not None):   # one error lists every problem
            declared = set(doc["inputs"]) if isinstance(doc.get("inputs"), dict) else set()
            if ports is not None:   # every external input is one (its range missing is said above)
                declared |= set(ports)
            _check_against_system(r, study, declared, wiring.system if wiring is not None else None)
    if r.problems or study is None:
        raise StudyError(where, r.problems)
    return study


def _system(r: _Reader, doc: Mapping[str, Any], base: Path, fmus: tuple[FMUSpec, ...] | None,
            connections: tuple[ConnectionSpec, ...]) -> SystemSpec | None:
    if fmus is not None:   # [[fmus]]: exactly one of the two ways to give the system
        t = r.table(doc, "system", ("factory", "path", "params", "dt"))
        for k in ("factory", "path", "params"):
            if k in t:
                r.bad(f"system.{k}", "is for a system factory; this study gives its system as [[fmus]] tables "
                                     "(give either [system] factory or [[fmus]], not both)")
        dt = r.number(t, "system", "dt", 1e-3, lo=MIN_DT, hi=MAX_DT)
        return SystemSpec(dt=dt or 1e-3, fmus=fmus, connections=connections)
    if "connections" in doc:
        r.bad("connections", "connect the variables of [[fmus]] tables; this study has none")
    t = r.table(doc, "system", ("factory", "path", "params", "dt", "ssp", "tearable"), required=True)
    if not t:
        return None
    if "ssp" in t:   # an SSP 1.0 file: its FMUs and connections
        return _ssp_system(r, t, base)
    if "tearable" in t:
        r.bad("system.tearable", "declares tearable connections of an SSP file (system.ssp); [[connections]] "
                                 "tables say tearable = \"reason\" themselves")
    factory = r.string(t, "system", "factory", None, required=True)
    if factory is not None and not _FACTORY.match(factory):
        r.bad("system.factory", f"{factory!r} must be 'package.module:function'")
        factory = None
    paths = r.strings(t, "system", "path", nonempty=False)
    folders = []
    for p in paths if paths is not None else (".",):
        f = (base / p).resolve()
        if not f.is_dir():
            r.bad("system.path", f"{p!r} is not a folder (relative to the study file: {str(f)!r})")
        folders.append(f)
    params = None
    ps = r.string(t, "system", "params", None)
    if ps is not None:
        params = (base / ps).resolve()
        if not params.is_file():
            r.bad("system.params", f"{ps!r} is not a file (relative to the study file: {str(params)!r})")
    dt = r.number(t, "system", "dt", 1e-3, lo=MIN_DT, hi=MAX_DT)
    if factory is None:
        return None
    return SystemSpec(factory=factory, path=tuple(folders), params=params, dt=dt or 1e-3)


def _ssp_system(r: _Reader, t: Mapping[str, Any], base: Path) -> SystemSpec | None:
    """``[system] ssp = "model.ssp"`` (and ``[system.tearable]``): the FMUs and connections it holds."""
    from .ssp import read_ssp

    for k in ("factory", "path", "params"):
        if k in t:
            r.bad(f"system.{k}", "is for a system factory; this study gives its system as an SSP file "
                                 "(give either [system] factory or ssp, not both)")
    dt = r.number(t, "system", "dt", 1e-3, lo=MIN_DT, hi=MAX_DT) or 1e-3
    ps = r.string(t, "system", "ssp", None, required=True)
    tear = t.get("tearable", {})
    if not isinstance(tear, dict) or not all(isinstance(v, str) and v.strip() for v in tear.values()):
        r.bad("system.tearable", "must be a table {\"<component>.<input>\" = \"why it may be taken from the "
                                 "previous step\"}")
        tear = {}
    if ps is None:
        return None
    f = (base / ps).resolve()
    if not f.is_file():
        r.bad("system.ssp", f"{ps!r} is not a file (relative to the study file: {str(f)!r})")
        return None
    fmus, conns, problems = read_ssp(f, tear)
    for x in problems:
        k, _, msg = x.partition(": ")
        r.bad(k, msg)
    if problems:
        return None
    return SystemSpec(dt=dt, fmus=fmus, connections=conns, ssp=f)


def _ssp_keys(problems: list[str], system: SystemSpec) -> list[str]:
    """Wiring problems of an SSP system under its own names: ``fmus[k]`` is its component, ``connections[k]``
    its connection (``from -> to``)."""
    out = []
    for x in problems:
        for k, f in enumerate(system.fmus):
            x = x.replace(f"fmus[{k}]", f"system.ssp (component {f.name!r})")
        for k, c in enumerate(system.connections):
            x = x.replace(f"connections[{k}]", f"system.ssp (connection {c.source} -> {c.target})")
        out.append(x)
    return out


def _fmus(r: _Reader, doc: Mapping[str, Any], base: Path) -> tuple[tuple[FMUSpec, ...] | None, tuple[ConnectionSpec, ...]]:
    """``[[fmus]]`` (None when absent) and ``[[connections]]``, their keys and types checked."""
    v = doc.get("fmus")
    if v is None:
        return None, ()
    if not isinstance(v, list) or not v or not all(isinstance(x, dict) for x in v):
        r.bad("fmus", "must be a non-empty array of tables ([[fmus]] with path, name, parameters)")
        return None, ()   # judged as absent: a [system] factory beside it is not wrong too
    fmus = []
    for k, t in enumerate(v):
        key = f"fmus[{k}]"
        r.keys(t, key, ("path", "name", "parameters", "start", "ports"))
        ps = r.string(t, key, "path", None, required=True)
        name = r.string(t, key, "name", None)
        if name is not None and (not name.isidentifier() or keyword.iskeyword(name)):
            r.bad(f"{key}.name", f"{name!r} must be an identifier (letters, digits, '_'; it names the instance)")
            name = None
        tables = {}
        for sub in ("parameters", "start", "ports"):
            x = t.get(sub, {})
            if not isinstance(x, dict):
                r.bad(f"{key}.{sub}", f"must be a table {{name = value}}, got {type(x).__name__}")
                x = {}
            tables[sub] = x
        if ps is None:
            fmus.append(FMUSpec(path=base / f"fmus[{k}]", name=name))   # keeps the indices; not wired
            continue
        f = (base / ps).resolve()
        if not f.is_file():
            r.bad(f"{key}.path", f"{ps!r} is not a file (relative to the study file: {str(f)!r})")
        fmus.append(FMUSpec(path=f, name=name, **tables))
    conns = []
    c = doc.get("connections", [])
    if not isinstance(c, list) or not all(isinstance(x, dict) for x in c):
        r.bad("connections", "must be an array of tables ([[connections]] with from, to, tearable)")
        c = []
    for k, t in enumerate(c):
        key = f"connections[{k}]"
        r.keys(t, key, ("from", "to", "tearable"))
        src = r.string(t, key, "from", None, required=True)
        dst = r.string(t, key, "to", None, required=True)
        why = r.string(t, key, "tearable", None)
        if why is not None and not why.strip():
            r.bad(f"{key}.tearable", "must say why the coupling may be taken from the previous step")
            why = None
        if src is not None and dst is not None:
            conns.append(ConnectionSpec(src, dst, why))
    return tuple(fmus), tuple(conns)


def _starts(r: _Reader, doc: Mapping[str, Any]) -> tuple[StartSpec, ...]:
    """``[start.<instance>.<variable>]`` (or ``[start."<instance>.<variable>"]``) tables, each a ``range``."""
    t = doc.get("start")
    if t is None:
        return ()
    if not isinstance(t, dict):
        r.bad("start", f"must be tables [start.<instance>.<variable>], got {type(t).__name__}")
        return ()
    leaves: list[tuple[str, str, Any]] = []
    for inst, sub in t.items():
        if "." in inst:   # [start."<instance>.<variable>"]: the quoted name is the variable
            leaves.append((inst, f"start.{inst}", sub))
        elif isinstance(sub, dict) and not (isinstance(sub.get("range"), list) and len(sub) == 1):
            # [start.<instance>.<variable>]; a variable may itself be named "range"
            for var, spec in sub.items():
                leaves.append((f"{inst}.{var}", f"start.{inst}.{var}", spec))
        else:
            r.bad(f"start.{inst}", "must name a variable: [start.<instance>.<variable>] tables, each with "
                                   "range = [low, high]")
    out = []
    for name, key, spec in leaves:
        if not isinstance(spec, dict):
            r.bad(key, f"must be a table with range = [low, high], got {type(spec).__name__}")
            continue
        r.keys(spec, key, ("range",))
        lo_hi = _pair(r, spec, key, "range")
        if lo_hi is not None:
            out.append(StartSpec(name, *lo_hi))
    return tuple(out)


def _named_tables(r: _Reader, doc: Mapping[str, Any], table: str, what: str,
                  allowed: Sequence[str]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    """``(name, key, table)`` of every ``[<table>.<name>]``, its keys checked; a missing one is a problem."""
    t = doc.get(table)
    if not isinstance(t, dict) or not t:
        r.bad(table, f"missing or empty: one [{table}.<name>] table per {what}")
        return
    for name, spec in t.items():
        key = f"{table}.{name}"
        if not isinstance(spec, dict):
            r.bad(key, f"must be a table, got {type(spec).__name__}")
            continue
        r.keys(spec, key, allowed)
        yield name, key, spec


def _inputs(r: _Reader, doc: Mapping[str, Any], ports: Mapping[str, Port] | None = None) -> tuple[InputSpec, ...]:
    """``[inputs.<name>]`` tables; with ``ports`` (a System of FMUs: its external inputs), every
    external input is one, its unit and range defaulting to the port's (a table may narrow it)."""
    out = []
    allowed = ("unit", "range", "rate_limit", "rest", "excite")
    if ports is None:
        tables = _named_tables(r, doc, "inputs", "external input of the system", allowed)
    else:
        given = doc.get("inputs", {})
        if not isinstance(given, dict):
            r.bad("inputs", f"must be tables [inputs.<name>], got {type(given).__name__}")
            given = {}
        tables = []
        for name in list(ports) + [n for n in given if n not in ports]:
            spec = given.get(name, {})
            if not isinstance(spec, dict):
                r.bad(f"inputs.{name}", f"must be a table, got {type(spec).__name__}")
                continue
            r.keys(spec, f"inputs.{name}", allowed)
            tables.append((name, f"inputs.{name}", spec))
    for name, key, spec in tables:
        port = ports.get(name) if ports is not None else None
        if port is not None and "unit" not in spec:
            unit: str | None = port.unit
        else:
            unit = r.string(spec, key, "unit", None, required=True)
        if port is not None and "range" not in spec:
            if port.range is None:
                r.bad(f"{key}.range", f"missing: the FMU declares no min/max for input {name!r}; give the range the "
                                      f"GSBM must cover, [low, high] {port.unit}")
                lo_hi = None
            else:
                lo_hi = (float(port.range[0]), float(port.range[1]))
        else:
            lo_hi = _pair(r, spec, key, "range")
        rate = r.number(spec, key, "rate_limit", None, lo=0.0, open_lo=True)
        excite = r.strings(spec, key, "excite", choices=GENERATOR_KINDS) or VARYING_KINDS
        excite = tuple(k for k in excite if k in GENERATOR_KINDS) or VARYING_KINDS
        if lo_hi is None or unit is None:
            continue
        lo, hi = lo_hi
        rest_default = min(max(0.0, lo), hi)
        rest = r.number(spec, key, "rest", rest_default, lo=lo, hi=hi)
        out.append(InputSpec(name=name, unit=unit, low=lo, high=hi, rate_limit=rate,
                             rest=rest_default if rest is None else rest, excite=excite))
    return tuple(out)


def _pair(r: _Reader, doc: Mapping[str, Any], where: str, key: str) -> tuple[float, float] | None:
    k = f"{where}.{key}"
    v = doc.get(key)
    if v is None:
        r.bad(k, "missing (expected [low, high])")
        return None
    if not (isinstance(v, list) and len(v) == 2 and all(is_finite_number(x) for x in v)):
        r.bad(k, f"{v!r} must be [low, high], two finite numbers")
        return None
    lo, hi = float(v[0]), float(v[1])
    if not lo < hi:
        r.bad(k, f"[{lo:g}, {hi:g}] is {'empty' if lo == hi else 'reversed'} (expected low < high)")
        return None
    return lo, hi


def _outputs(r: _Reader, doc: Mapping[str, Any]) -> tuple[OutputSpec, ...]:
    out = []
    for name, key, spec in _named_tables(r, doc, "outputs", "judged output, with its PRE floor", ("floor",)):
        floor = r.number(spec, key, "floor", None, lo=0.0, open_lo=True, required=True)
        if floor is not None:
            out.append(OutputSpec(name, floor))
    return tuple(out)


def _campaign(r: _Reader, doc: Mapping[str, Any]) -> CampaignSpec:
    t = r.table(doc, "campaign", ("seed", "runs", "duration", "design", "quick_runs", "quick_duration", "subsets",
                                  "max_failed"))
    d = CampaignSpec()
    runs = r.integer(t, "campaign", "runs", d.runs, lo=2, hi=MAX_RUNS)
    quick_runs = r.integer(t, "campaign", "quick_runs", min(d.quick_runs, runs), lo=2, hi=MAX_RUNS)
    if quick_runs > runs:
        r.bad("campaign.quick_runs", f"{quick_runs} is more than campaign.runs = {runs}")
    return CampaignSpec(seed=r.integer(t, "campaign", "seed", d.seed, lo=0, hi=2**63 - 1), runs=runs,
                        duration=r.number(t, "campaign", "duration", d.duration, lo=0.0, hi=MAX_DURATION, open_lo=True) or d.duration,
                        design=r.string(t, "campaign", "design", d.design, choices=DESIGNS) or d.design,
                        quick_runs=quick_runs,
                        quick_duration=r.number(t, "campaign", "quick_duration", d.quick_duration, lo=0.0,
                                                hi=MAX_DURATION, open_lo=True) or d.quick_duration,
                        subsets=r.boolean(t, "campaign", "subsets", d.subsets),
                        max_failed=r.number(t, "campaign", "max_failed", d.max_failed, lo=0.0, hi=0.5) or 0.0)


def _fit(r: _Reader, doc: Mapping[str, Any]) -> FitSpec:
    t = r.table(doc, "fit", ("families", "trials", "cv"))
    d = FitSpec()
    fams = r.strings(t, "fit", "families", choices=sorted(_FAMILIES))
    return FitSpec(families=tuple(f for f in fams if f in _FAMILIES) if fams else d.families,
                   trials=r.integer(t, "fit", "trials", d.trials, lo=1, hi=1000),
                   cv=r.integer(t, "fit", "cv", d.cv, lo=2, hi=20))


def _validation(r: _Reader, doc: Mapping[str, Any], base: Path, campaign: CampaignSpec,
                check_scenarios: bool = True) -> ValidationSpec:
    t = r.table(doc, "validation", ("scenarios", "max_abs_pre", "mean_abs_pre", "free_run_duration", "free_run_seed"))
    d = ValidationSpec()
    files: list[Path] = []
    for pattern in r.strings(t, "validation", "scenarios", nonempty=False) or ():
        full = str(base / pattern)
        hits = sorted(Path(p).resolve() for p in glob.glob(full)) if glob.has_magic(pattern) else [Path(full).resolve()]
        hits = [h for h in hits if h.is_file()]
        if not hits and check_scenarios:
            r.bad("validation.scenarios", f"{pattern!r} matches no file (relative to the study file: {full!r})")
        files += [h for h in hits if h not in files]
    mx = r.number(t, "validation", "max_abs_pre", d.max_abs_pre, lo=0.0, hi=1e6, open_lo=True) or d.max_abs_pre
    mean = r.number(t, "validation", "mean_abs_pre", d.mean_abs_pre, lo=0.0, hi=1e6, open_lo=True) or d.mean_abs_pre
    if mean > mx:
        r.bad("validation.mean_abs_pre", f"{mean:g} is above validation.max_abs_pre = {mx:g}")
    seed = r.integer(t, "validation", "free_run_seed", d.free_run_seed, lo=0, hi=2**63 - 1)
    if campaign.seed <= seed <= campaign.seed + TRAINING_SEED_SPAN:
        r.bad("validation.free_run_seed", f"{seed} is a training seed (campaign.seed = {campaign.seed} and its "
                                          f"coverage rounds up to {campaign.seed + TRAINING_SEED_SPAN}); a validation "
                                          f"run must use a seed training does not")
    return ValidationSpec(scenarios=tuple(files), max_abs_pre=mx, mean_abs_pre=mean,
                          free_run_duration=r.number(t, "validation", "free_run_duration", d.free_run_duration,
                                                     lo=0.0, hi=MAX_DURATION) or 0.0,
                          free_run_seed=seed)


def _overrides(r: _Reader, doc: Mapping[str, Any]) -> tuple[MapOverride, ...]:
    v = doc.get("overrides")
    if v is None:
        return ()
    if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
        r.bad("overrides", "must be an array of tables ([[overrides]])")
        return ()
    out = []
    for k, o in enumerate(v):
        key = f"overrides[{k}]"
        r.keys(o, key, ("submodel", "reason", "stride", "families", "feed_back"))
        members = r.strings(o, key, "submodel")
        reason = r.string(o, key, "reason", None, required=True)
        if reason is not None and not reason.strip():
            r.bad(f"{key}.reason", "must say why (an override is reported with its reason)")
        stride = r.integer(o, key, "stride", 0, lo=1, hi=1000) or None
        fams = r.strings(o, key, "families", choices=sorted(_FAMILIES))
        feed = r.strings(o, key, "feed_back")
        if members is None:
            if "submodel" not in o:
                r.bad(f"{key}.submodel", "missing (the member subsystems of the submodel it applies to)")
            continue
        out.append(MapOverride(members=members, reason=reason or "", stride=stride, families=fams, feed_back=feed))
    return tuple(out)


def _check_against_system(r: _Reader, study: Study, declared: set[str], built: System | None = None) -> None:
    if any(p.startswith(("system.path", "system.params")) for p in r.problems):
        return   # the factory cannot be called as the file says
    try:
        system = built if built is not None else study.system.build()
    except (ImportError, AttributeError) as exc:
        r.bad("system.factory", f"{study.system.factory!r} cannot be imported: {exc}")
        return
    except TypeError as exc:
        r.bad("system.factory", f"{study.system.factory!r}: {exc}")
        return
    except Exception as exc:   # the user's own code failed: say so, with its message
        r.bad("system.factory", f"{study.system.factory!r} raised {type(exc).__name__}: {exc}")
        return
    ports = {c: p for p in system.external_inputs for c in p.columns}
    for name in ports:
        if name not in declared:
            p = ports[name]
            r.bad("inputs", f"external input {name!r} ({p.unit}) of the system is not declared: add [inputs.{name}] "
                            f"(left unconnected)")
    for i in study.inputs:
        p = ports.get(i.name)
        if p is None:
            r.bad(f"inputs.{i.name}", f"is not an external input of the system{did_you_mean(i.name, ports)} "
                                      f"(external inputs: {', '.join(ports)})")
            continue
        if i.unit != p.unit:
            r.bad(f"inputs.{i.name}.unit", f"{i.unit!r} does not match the port's unit {p.unit!r}")
        if p.range is not None and (i.low < p.range[0] or i.high > p.range[1]):
            r.bad(f"inputs.{i.name}.range", f"[{i.low:g}, {i.high:g}] reaches outside the port's range "
                                            f"[{p.range[0]:g}, {p.range[1]:g}] {p.unit}")
    columns = {c for s in system.subsystems for p in s.outputs for c in p.columns}
    for o in study.outputs:
        if o.name in ports:
            r.bad(f"outputs.{o.name}", "is an external input of the system, not an output a GSBM computes")
        elif o.name not in columns:
            r.bad(f"outputs.{o.name}", f"is not a signal of the system{did_you_mean(o.name, sorted(columns))}")
    names = {s.name for s in system.subsystems}
    _check_starts(r, study, system)
    for k, o in enumerate(study.overrides):
        for m in o.members:
            if m not in names:
                r.bad(f"overrides[{k}].submodel", f"{m!r} is not a subsystem{did_you_mean(m, sorted(names))}")
    if not math.isclose(round(study.realtime.dt / study.system.dt) * study.system.dt, study.realtime.dt, rel_tol=1e-9):
        r.bad("realtime.dt", f"{study.realtime.dt:g} s must be a whole multiple of system.dt = {study.system.dt:g} s")


def _check_starts(r: _Reader, study: Study, system: System) -> None:
    """Every ``[start.*]`` names a settable start value of a subsystem that keeps its own state."""
    subs = {s.name: s for s in system.subsystems}
    own = [n for n, s in subs.items() if getattr(s, "keeps_own_state", False) and hasattr(s, "check_start")]
    for st in study.starts:
        key = f"start.{st.name}"
        sub = subs.get(st.instance)
        if sub is None or st.instance not in own:
            why = (f"subsystem {st.instance!r} keeps its state in the System's arrays (no start values to set)"
                   if sub is not None else f"{st.instance!r} is not a subsystem{did_you_mean(st.instance, own)}")
            r.bad(key, f"{why}; start values are for FMU instances ({', '.join(own) or 'none here'})")
            continue
        try:
            sub.check_start({st.variable: st.low})
            sub.check_start({st.variable: st.high})
        except SurrosimError as exc:
            r.bad(key, str(exc))
