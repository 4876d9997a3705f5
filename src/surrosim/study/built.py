"""Using a finished study build without the reference beside it: simulate, real time, FMU.

A GSBM's free run starts from stage outputs at t0. The validation takes them from the
reference's first recorded frame (:func:`surrosim.study.engine.run_pair`); a run on its own
(``surrosim simulate --model BUILD``, ``surrosim realtime``, an exported FMU) takes them from
``initial.json``, which the assemble stage writes (:func:`write_initial`): the reference's
outputs and states at t = 0 with every input at its ``rest`` value, one reference step, exactly
what the validation's first frame holds for a scenario that starts at rest.

- :func:`initial_state` reads it (refusing a missing or stale one, with the command that writes it);
- :func:`simulate_built` runs the GSBM over a version-2 scenario file, :func:`simulate_reference`
  the study's reference over it, both into the same columns (``time``, the study's inputs, its
  judged outputs: the GSBM's output columns), SI units;
- :func:`run_scenario` is what ``surrosim simulate`` calls on a study (the two above, by flag);
- :func:`realtime_setup` gives the GSBM paced at the study's real-time step behind its envelope
  guard (counting excursions), the scenario's inputs on that grid and the inputs' ranges;
- :func:`export_built_fmu` writes the FMI 2.0 co-simulation FMU of the build's GSBM, with the
  study's units, ranges, rest values and descriptions (:func:`fmu_variables`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._checks import is_finite_number
from .._jsonio import read_json, write_json
from ..errors import DivergenceError, ModelFileError, ScenarioError, StudyError, ValidationError
from ..gsbm import GSBM, GSBMState, load_gsbm, model_hash
from ..system import System
from .engine import _initial, _record_frame, load_built_study, reference_model
from .scenario import load_input_scenario
from .spec import Study

if TYPE_CHECKING:
    from ..realtime.fmu import FMUVariableInfo

__all__ = ["INITIAL_FILE", "write_initial", "initial_state", "recorded_variables", "simulate_built", "simulate_reference", "run_scenario",
           "scenario_version", "RealtimeGSBM", "RealtimeSetup", "realtime_setup", "export_built_fmu",
           "fmu_model_name", "fmu_variables", "is_build"]

#: The build folder's record of the GSBM's start state.
INITIAL_FILE = "initial.json"
_FORMAT = 1
_HOW = ("the reference's outputs and states at t = 0 with every input at its rest value (its first recorded "
        "frame, one reference step from its reset state)")


def is_build(path: str | Path) -> bool:
    """Whether ``path`` is a build folder of a study file (it holds ``study.json``)."""
    return Path(path).is_dir() and (Path(path) / "study.json").is_file()


# --------------------------------------------------------------------- the initial state
def write_initial(study: Study, root: Path, gsbm: GSBM, gsbm_hash: str) -> dict[str, Any]:
    """Record the GSBM's start state in ``root / initial.json`` (atomic); return the document.

    One reference step with every input at its ``rest`` value from the reference's reset
    state; the GSBM's stage outputs are read from that first frame as the validation reads
    them (:func:`surrosim.study.engine._initial`). ``gsbm_hash`` (:func:`surrosim.gsbm.model_hash`
    of the saved GSBM) ties the record to that GSBM.
    """
    u = np.array([i.rest for i in study.inputs], dtype=np.float64)
    ref = reference_model(study)
    ref.reset(u0=u)
    frame = _record_frame(ref.simulate(u[None, :]))
    state = _initial(gsbm, frame)
    bad = [c for c, v in state.items() if not math.isfinite(v)]
    if bad:
        raise StudyError(str(study.path), [f"the reference's state at t = 0 with every input at rest is not finite "
                                           f"in {bad}; the GSBM has no start state"])
    doc = {"format": _FORMAT, "study": study.name, "model_hash": gsbm_hash, "time": 0.0,
           "inputs": dict(zip(study.input_names, u.tolist(), strict=True)), "state": state, "how": _HOW,
           # the interface an exported FMU declares, recorded while the system is at hand
           "variables": {c: asdict(v) for c, v in fmu_variables(study, ref.system).items()}}
    write_json(root / INITIAL_FILE, doc)
    return doc


def _build_command(root: Path) -> str:
    """``surrosim build <the recorded study file> --out ROOT``."""
    study_file = "STUDY.toml"
    try:
        doc = read_json(root / "study.json", "study record", error=ModelFileError)
        if isinstance(doc, dict) and isinstance(doc.get("study_file"), str):
            study_file = doc["study_file"]
    except ModelFileError:
        pass
    return f"surrosim build {study_file} --out {root}"


def _rebuild_hint(root: Path) -> str:
    return (f"rerun `{_build_command(root)} --stage assemble` to write it (the validate, bench and report stages "
            f"are then redone by the next `surrosim build`)")


def _gsbm(root: Path) -> GSBM:
    path = root / "gsbm.npz"
    if not path.is_file():
        raise ModelFileError(f"{str(root)!r} holds no assembled GSBM (gsbm.npz): the build did not reach its assemble "
                             f"stage; run `{_build_command(root)}` first.")
    return load_gsbm(path)


def initial_state(root: str | Path, gsbm: GSBM | None = None) -> dict[str, float]:
    """The GSBM's start state a build recorded: stage output column -> value at t = 0.

    Parameters
    ----------
    root : path-like
        A build folder (``surrosim build STUDY.toml --out ROOT``).
    gsbm : GSBM or None, default=None
        The build's GSBM if already loaded (else ``root / gsbm.npz`` is loaded to check the record
        against it).

    Raises
    ------
    ModelFileError
        If ``initial.json`` is missing (a build assembled before it was written), malformed, or
        recorded for another GSBM than ``gsbm.npz`` (an interrupted assemble): the message names
        the command that writes it.
    """
    root = Path(root)
    path = root / INITIAL_FILE
    if not path.is_file():
        raise ModelFileError(f"{str(root)!r} has no {INITIAL_FILE} (the GSBM's start state, written by the assemble "
                             f"stage since this version; the build is older or did not reach it): "
                             f"{_rebuild_hint(root)}.")
    doc = read_json(path, "initial state", error=ModelFileError)
    problems = []
    if not isinstance(doc, dict):
        raise ModelFileError(f"initial state {str(path)!r}: must be a JSON object with keys format, model_hash, state; "
                             f"{_rebuild_hint(root)}.")
    if doc.get("format") != _FORMAT:
        problems.append(f"format = {doc.get('format')!r} must be {_FORMAT}")
    if not isinstance(doc.get("model_hash"), str):
        problems.append("model_hash must be the GSBM's model hash (a string)")
    state = doc.get("state")
    if not isinstance(state, dict) or not state:
        problems.append("state must be a non-empty table of column -> value")
        state = {}
    for c, v in state.items():
        if not is_finite_number(v):
            problems.append(f"state.{c} = {v!r} must be a finite number")
    if problems:
        raise ModelFileError(f"initial state {str(path)!r}: {len(problems)} problem{'s' if len(problems) != 1 else ''}:\n"
                             + "\n".join(f"  - {p}" for p in problems) + f"\n{_rebuild_hint(root)}.")
    g = gsbm if gsbm is not None else _gsbm(root)
    h = model_hash(g)
    if doc["model_hash"] != h:
        raise ModelFileError(f"initial state {str(path)!r} was recorded for the GSBM {doc['model_hash'][:12]}, "
                             f"gsbm.npz holds {h[:12]} (an interrupted assemble); {_rebuild_hint(root)}.")
    return {str(c): float(v) for c, v in state.items()}


# ----------------------------------------------------------------------------- simulate
def _table(study: Study, U: np.ndarray, outputs: Mapping[str, np.ndarray], dt: float) -> Any:
    import pandas as pd

    cols: dict[str, np.ndarray] = {"time": np.arange(U.shape[0]) * dt}
    cols.update({n: U[:, j] for j, n in enumerate(study.input_names)})
    cols.update({c: np.asarray(outputs[c], dtype=np.float64) for c in study.output_names})
    return pd.DataFrame(cols)


def _check_finite(what: str, name: str, Y: np.ndarray, columns: Sequence[str], dt: float) -> None:
    bad = np.argwhere(~np.isfinite(Y))
    if len(bad):
        k, j = (int(i) for i in bad[0])
        raise DivergenceError(f"simulate: {what} went non-finite on scenario {name!r}: {columns[j]!r} = "
                              f"{float(Y[k, j])!r} at t = {k * dt:g} s (step {k} of {Y.shape[0]}); nothing was written.")


def _away_from_rest(study: Study, u0: np.ndarray) -> list[str]:
    return [f"{i.name} = {float(v):g} {i.unit} (rest {i.rest:g})" for i, v in zip(study.inputs, u0, strict=True)
            if float(v) != i.rest]


def _start_note(study: Study, u0: np.ndarray) -> list[str]:
    away = _away_from_rest(study, u0)
    if not away:
        return []
    return [f"the scenario starts with {', '.join(away)}: the GSBM starts from the reference's state with every "
            f"input at rest ({INITIAL_FILE}), so an output the inputs move within one step starts from its rest "
            f"value; start the scenario at rest for a like-for-like comparison"]


def _built(root: str | Path) -> tuple[Path, Study, GSBM]:
    root = Path(root)
    if not is_build(root):
        raise ValidationError(f"{str(root)!r} is not a build of a study file (no study.json in it); give a folder "
                              f"written by `surrosim build STUDY.toml --out DIR`.")
    study = load_built_study(root)
    gsbm = _gsbm(root)
    if gsbm.input_names != study.input_names or gsbm.output_names != study.output_names:
        raise ModelFileError(f"{str(root / 'gsbm.npz')!r} takes {list(gsbm.input_names)} and gives "
                             f"{list(gsbm.output_names)}, the study {list(study.input_names)} and "
                             f"{list(study.output_names)}: the folder mixes builds; rebuild it with "
                             f"`{_build_command(root)} --stage fit --stage assemble`.")
    return root, study, gsbm


def simulate_built(root: str | Path, scenario: str | Path) -> Any:
    """The build's GSBM in free run over a version-2 scenario file, from :func:`initial_state`.

    Returns
    -------
    pandas.DataFrame
        ``time``, the study's inputs, the study's judged outputs (the GSBM's output columns),
        one row per system step, SI units. ``attrs["outside_envelope"]``: the
        :class:`~surrosim.gsbm.Excursion` of every input outside its training range;
        ``attrs["notes"]``: a scenario that does not start at rest.

    Raises
    ------
    ScenarioError
        The scenario's problems, all of them (a column that is not an input of the study, a
        value outside its range, ...).
    DivergenceError
        If an output goes non-finite.
    """
    root, study, gsbm = _built(root)
    return _run_built(root, study, gsbm, load_input_scenario(scenario, study.inputs, starts=study.starts))


def _run_built(root: Path, study: Study, gsbm: GSBM, sc: Any) -> Any:
    """:func:`simulate_built` on a loaded build and a loaded scenario."""
    dt = study.system.dt
    U = sc.inputs(study.inputs, dt)
    init, notes = _scenario_initial(root, study, gsbm, sc, U)
    Y = gsbm.simulate(U, initial=init)
    _check_finite(f"the GSBM of {str(root)!r}", sc.name, Y, gsbm.output_names, dt)
    df = _table(study, U, {c: Y[:, j] for j, c in enumerate(gsbm.output_names)}, dt)
    df.attrs["outside_envelope"] = gsbm.envelope.excursions(U) if gsbm.envelope is not None else []
    df.attrs["notes"] = notes or _start_note(study, U[0])   # a start from the scenario is the reference's own
    df.attrs["scenario"] = sc.name
    return df


def _scenario_initial(root: Path, study: Study, gsbm: GSBM, sc: Any, U: np.ndarray) -> tuple[dict[str, float], list[str]]:
    """The GSBM's start: ``initial.json``, or, for a scenario with start values (``"start"``), the
    reference's first frame at them, as the validation takes it (:func:`surrosim.study.engine.run_pair`)."""
    if not sc.start:
        return initial_state(root, gsbm), []
    ref = reference_model(study)
    ref.reset(u0=U[0], start=dict(sc.start))
    frame = _record_frame(ref.simulate(U[:1]))
    return _initial(gsbm, frame), [f"the scenario sets start values {sorted(sc.start)}: the GSBM starts from the "
                                   f"reference's first step at them (one reference step, at its first inputs), not from {INITIAL_FILE}"]


def simulate_reference(study: Study, scenario: str | Path) -> Any:
    """The study's reference over a version-2 scenario file, from its reset state; the columns of
    :func:`simulate_built` (``attrs["outside_envelope"]`` empty: the reference does not extrapolate)."""
    return _run_reference(study, load_input_scenario(scenario, study.inputs, starts=study.starts))


def _run_reference(study: Study, sc: Any) -> Any:
    """:func:`simulate_reference` on a loaded scenario."""
    dt = study.system.dt
    U = sc.inputs(study.inputs, dt)
    ref = reference_model(study)
    ref.reset(u0=U[0], start=dict(sc.start) or None)
    frame = _record_frame(ref.simulate(U))
    outs = list(study.output_names)
    _check_finite(f"the reference of {study.name!r}", sc.name, np.column_stack([frame[c] for c in outs]), outs, dt)
    df = _table(study, U, frame, dt)
    df.attrs["outside_envelope"] = []
    df.attrs["notes"] = []
    df.attrs["scenario"] = sc.name
    return df


def scenario_version(path: str | Path) -> int | None:
    """The ``version`` of a scenario file that is a readable JSON object, else None (its loader
    then reports what is wrong). Version 2 is a study's scenario, version 1 the vehicle's."""
    p = Path(path)
    if not p.is_file():
        return None
    try:
        doc = read_json(p, "scenario file", error=ScenarioError)
    except ScenarioError:
        return None
    v = doc.get("version") if isinstance(doc, dict) else None
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def run_scenario(scenario: str | Path, *, model: str, study: str | Path | None = None,
                 params: str | Path | None = None) -> Any:
    """``surrosim simulate`` on a study: the build's GSBM, or a study's reference, over a scenario file.

    Parameters
    ----------
    scenario : path-like
        A version-2 scenario file of the study.
    model : str
        A build folder (its GSBM), or ``"reference"`` (the reference of ``study``).
    study : path-like or None
        With ``model="reference"``: a study file, or a build folder (the study file it records,
        refused if it changed since).
    params : path-like or None
        With a study file: the model's parameter file instead of its ``system.params``.

    Returns
    -------
    pandas.DataFrame
        As :func:`simulate_built`; the same columns for both models.
    """
    return next(run_scenarios([scenario], model=model, study=study, params=params))


def run_scenarios(scenarios: Sequence[str | Path], *, model: str, study: str | Path | None = None,
                  params: str | Path | None = None) -> Iterator[Any]:
    """:func:`run_scenario` over several scenario files, the build or the study loaded once.

    Every file is read and checked against the study before the first one runs (a bad file
    raises its ScenarioError before anything ran); the tables then come one at a time, in order.
    """
    if model == "reference":
        if study is None:
            raise ValidationError("--model reference on a version-2 scenario needs --study STUDY.toml (or a build "
                                  "folder of it): the study says which reference runs it.")
        if is_build(study):
            if params is not None:
                raise ValidationError(f"--params {str(params)!r}: the build {str(study)!r} records its parameter file; "
                                      f"give --params with --study STUDY.toml.")
            spec = load_built_study(study)
        elif Path(study).is_dir():
            raise ValidationError(f"--study {str(study)!r} is a folder but not a build of a study file (no study.json "
                                  f"in it); give a study file (.toml) or a folder written by `surrosim build`.")
        else:
            spec = Study.from_toml(study, params=params)
        loaded = [load_input_scenario(sc, spec.inputs, starts=spec.starts) for sc in scenarios]
        return (_run_reference(spec, sc) for sc in loaded)
    if study is not None:
        raise ValidationError(f"--study {str(study)!r}: the build {model!r} records the study it was built from; "
                              f"give --study only with --model reference.")
    if params is not None:
        raise ValidationError(f"--params {str(params)!r}: a GSBM carries the parameters it was built with; --params "
                              f"applies to --model reference.")
    root, spec, gsbm = _built(model)
    loaded = [load_input_scenario(sc, spec.inputs, starts=spec.starts) for sc in scenarios]
    return (_run_built(root, spec, gsbm, sc) for sc in loaded)


# ----------------------------------------------------------------------------- real time
class RealtimeGSBM:
    """A build's GSBM as a :class:`~surrosim.system.Model` at the study's real-time step.

    ``reset`` starts it from the build's initial state; ``step(u)`` holds ``u`` over
    ``realtime.dt / system.dt`` GSBM steps and returns the first one's outputs (those at the
    step's time), as the reference's step protocol does.
    """

    def __init__(self, gsbm: GSBM, initial: Mapping[str, float], realtime_dt: float):
        ratio = float(realtime_dt) / gsbm.dt
        n = int(round(ratio))
        if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
            raise ValidationError(f"RealtimeGSBM: realtime dt = {realtime_dt!r} s is not a whole multiple of the "
                                  f"GSBM's dt = {gsbm.dt!r} s.")
        self.gsbm = gsbm
        self.initial = dict(initial)
        self.substeps = n
        self.dt = gsbm.dt * n
        self.input_names = gsbm.input_names
        self.output_names = gsbm.output_names
        self.envelope = gsbm.envelope
        gsbm.reset(initial=self.initial)   # checks the columns

    def reset(self, u0: np.ndarray | None = None) -> None:
        """Start from the build's initial state, inputs ``u0``."""
        self.gsbm.reset(u0, initial=self.initial)

    def step(self, u: np.ndarray) -> np.ndarray:
        """Outputs ``(1, n_out)`` at the step's time; advance by ``dt`` with ``u`` held."""
        u = np.ascontiguousarray(u, dtype=np.float64).reshape(-1)
        y = self.gsbm.step(u)
        if self.substeps == 1:
            return y
        y = y.copy()
        for _ in range(self.substeps - 1):
            self.gsbm.step(u)
        return y

    #: Runs the real-time loop compiled (:meth:`surrosim.gsbm.GSBM.paced`).
    pace_compiled = True

    def paced(self, U: np.ndarray, Y: np.ndarray, Z: np.ndarray, RT: np.ndarray, k0: int, k1: int, keep: bool,
              P: np.ndarray) -> int:
        """:meth:`surrosim.gsbm.GSBM.paced` with each input row held over the real-time step's GSBM steps."""
        return self.gsbm.paced(U, Y, Z, RT, k0, k1, keep, P, n_sub=self.substeps)

    def get_state(self) -> GSBMState:
        return self.gsbm.get_state()

    def set_state(self, state: GSBMState) -> None:
        self.gsbm.set_state(state)


@dataclass(frozen=True)
class RealtimeSetup:
    """What ``surrosim realtime --model BUILD`` runs: the model, its scenario inputs and input ranges."""

    #: The GSBM at the real-time step behind its envelope guard (no fallback: it counts excursions).
    model: Any
    #: The scenario's inputs at the real-time step, ``(T, n_in)`` in ``model.input_names`` order.
    inputs: np.ndarray
    #: The scenario's duration (s).
    duration: float
    #: Each input's range in the study (what live UDP inputs are checked against).
    ranges: tuple[tuple[float, float], ...]
    #: Each input's rest value (held by a live source until its first packet).
    rest: tuple[float, ...]
    #: Things the user should know before the run (a scenario that does not start at rest).
    notes: tuple[str, ...]


#: Why ``--fallback`` is refused on a study build.
FALLBACK_REFUSED = ("the fallback to the reference is not available on a study build yet: handing a run from the "
                    "GSBM to the reference needs every reference state, and a GSBM carries only its fed-back "
                    "signals (the bundled vehicle has its own handover); run without --fallback: the guard then "
                    "counts the steps outside the training envelope in the report")


def realtime_setup(root: str | Path, scenario: str | Path, *, fallback: bool = False) -> RealtimeSetup:
    """The build's GSBM at the study's ``realtime.dt``, from its initial state, for :func:`surrosim.realtime.run_realtime`.

    Raises
    ------
    ValidationError
        With ``fallback=True`` (:data:`FALLBACK_REFUSED`).
    """
    from ..realtime import GuardedModel

    if fallback:
        raise ValidationError(f"--fallback: {FALLBACK_REFUSED}.")
    root, study, gsbm = _built(root)
    sc = load_input_scenario(scenario, study.inputs, starts=study.starts)
    init, notes = _scenario_initial(root, study, gsbm, sc, sc.inputs(study.inputs, study.system.dt))
    primary = RealtimeGSBM(gsbm, init, study.realtime.dt)
    model = GuardedModel(primary, gsbm.envelope) if gsbm.envelope is not None else primary
    U = np.ascontiguousarray(sc.inputs(study.inputs, primary.dt))
    return RealtimeSetup(model, U, sc.duration, tuple((i.low, i.high) for i in study.inputs),
                         tuple(i.rest for i in study.inputs), tuple(notes or _start_note(study, U[0])))


# ----------------------------------------------------------------------------------- FMU
_NOT_IDENT = re.compile(r"[^A-Za-z0-9_]")


def fmu_model_name(name: str) -> str:
    """A study name as an FMU model identifier (a C identifier): ``.`` and ``-`` become ``_``, a
    leading digit gets the prefix ``gsbm_`` (``ev-drivetrain`` -> ``ev_drivetrain``, ``2car`` -> ``gsbm_2car``)."""
    ident = _NOT_IDENT.sub("_", name) or "gsbm"
    return f"gsbm_{ident}" if ident[0].isdigit() else ident


def fmu_variables(study: Study, system: System | None = None) -> dict[str, FMUVariableInfo]:
    """What an FMU of the study's GSBM says of each input and judged output (column -> info).

    Inputs: the study's unit, range (``[low, high]``, what the GSBM was trained on) and ``rest``
    (the start: what the FMU holds until the importer sets the input, and what its start state
    was recorded at); outputs: their port's unit and range. Descriptions are the ports' ``doc``
    (with the element label of a sized port), else say whose signal it is.

    Parameters
    ----------
    study : Study
    system : System or None, default=None
        The study's reference System if already built (else ``study.build_system()``: its ports).

    Raises
    ------
    StudyError
        If the study's system factory cannot be called.
    """
    from ..realtime.fmu import FMUVariableInfo

    if system is None:
        try:
            system = study.build_system()
        except Exception as exc:   # the user's factory: name it and its message
            raise StudyError(str(study.path), [f"system.factory: {study.system.factory!r} raised "
                                               f"{type(exc).__name__}: {exc} (its ports give the FMU's units and "
                                               f"ranges)"]) from exc
    ins = {c: p for p in system.external_inputs for c in p.columns}
    outs = {c: (s.name, p) for s in system.subsystems for p in s.outputs for c in p.columns}
    out: dict[str, FMUVariableInfo] = {}
    for i in study.inputs:
        port = ins.get(i.name)
        doc = FMUVariableInfo.from_port(port, i.name).description if port is not None else ""
        out[i.name] = FMUVariableInfo(unit=i.unit, low=i.low, high=i.high, start=i.rest,
                                      description=doc or f"external input of the study {study.name!r} (rest "
                                                         f"{i.rest:g} {i.unit})")
    for c in study.output_names:
        if c not in outs:   # the study file was checked against the system when built; say so if it changed
            raise StudyError(str(study.path), [f"outputs.{c}: is not a signal of the system any more (it was when "
                                               f"the study was built); rebuild, or restore the system"])
        sub, port = outs[c]
        info = FMUVariableInfo.from_port(port, c)
        out[c] = info if info.description else replace(info, description=f"output of the subsystem {sub!r}, "
                                                                          f"judged by the study {study.name!r}")
    return out


def export_built_fmu(root: str | Path, out_fmu: str | Path) -> Path:
    """Export a build's GSBM as an FMI 2.0 co-simulation FMU starting from :func:`initial_state`.

    The FMU's inputs are the study's inputs and its outputs the study's judged outputs, by the
    same names (flattened port columns: identifiers, valid FMI names as they are), with their
    units, ranges, descriptions and, for inputs, the ``rest`` values as starts
    (:func:`fmu_variables`): the original system's external interface. Its model name is the
    study's name as an identifier (:func:`fmu_model_name`); its step the study's ``system.dt``.
    Its outputs over a scenario equal :func:`simulate_built`'s; an input the importer never
    sets holds its rest value.

    Raises
    ------
    ValidationError
        If ``root`` is not a build of a study file.
    ModelFileError
        If the build has no GSBM or no (or a stale) ``initial.json``.
    StudyError
        If the study file changed since the build, or its system cannot be built.
    """
    from ..realtime.fmu import export_fmu

    root, study, gsbm = _built(root)
    initial = initial_state(root, gsbm)
    variables = recorded_variables(root, study)
    if variables is None:   # a build assembled before the interface was recorded: the system's ports now
        variables = fmu_variables(study)
    return export_fmu(root / "gsbm.npz", out_fmu, initial=initial, model_name=fmu_model_name(study.name),
                      variables=variables)


def recorded_variables(root: str | Path, study: Study) -> dict[str, FMUVariableInfo] | None:
    """The FMU interface (:func:`fmu_variables`) the assemble stage recorded in ``initial.json``, or
    None where that build's record has none (assembled by an earlier version).

    Read as data (strings and numbers), so exporting a build needs neither the study's system
    factory nor its FMUs. Raises :class:`ModelFileError` if the record is malformed or does not
    name exactly the study's inputs and judged outputs.
    """
    from ..realtime.fmu import FMUVariableInfo

    path = Path(root) / INITIAL_FILE
    doc = read_json(path, "initial state", error=ModelFileError)
    rec = doc.get("variables") if isinstance(doc, dict) else None
    if rec is None:
        return None
    names = [f.name for f in fields(FMUVariableInfo)]
    want = list(study.input_names) + list(study.output_names)
    problems = []
    if not isinstance(rec, dict) or sorted(rec) != sorted(want):
        got = sorted(rec) if isinstance(rec, dict) else type(rec).__name__
        problems.append(f"variables must name the study's inputs and judged outputs {want}, got {got}")
        rec = rec if isinstance(rec, dict) else {}
    out = {}
    for c, v in rec.items():
        if not isinstance(v, dict) or sorted(v) != sorted(names):
            problems.append(f"variables.{c} must be a table with keys {names}")
            continue
        bad = [f"variables.{c}.{k} = {v[k]!r} must be a finite number or null" for k in ("low", "high", "start")
               if v[k] is not None and not is_finite_number(v[k])]
        bad += [f"variables.{c}.{k} = {v[k]!r} must be a string" for k in ("unit", "description")
                if not isinstance(v[k], str)]
        if bad:
            problems += bad
            continue
        out[c] = FMUVariableInfo(**{k: (float(v[k]) if k in ("low", "high", "start") and v[k] is not None
                                        else v[k]) for k in names})
    if problems:
        raise ModelFileError(f"initial state {str(path)!r}: {len(problems)} problem{'s' if len(problems) != 1 else ''}:"
                             "\n" + "\n".join(f"  - {p}" for p in problems) + f"\n{_rebuild_hint(root)}.")
    return {c: out[c] for c in want}
