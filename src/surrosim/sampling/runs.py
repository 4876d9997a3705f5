"""The sampling run (paper 5.3): a model over many scenarios, in parallel, one resumable part each.

Every recorded signal (external inputs and every subsystem output) and every state is kept,
so each submodel's training set (:func:`surrosim.sampling.training_set`) comes from the same
runs. Knows nothing of vehicles: a model is anything with ``reset`` and ``simulate``.
"""

from __future__ import annotations

import dataclasses
import inspect
import logging
import threading
import time as _time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import check_positive
from .._jsonio import to_json_data
from .._safeio import digest
from ..errors import SamplingError, ValidationError
from .datasets import FAILED_SUFFIX, StudyDataset, record_failure, write_part
from .parallel import Progress, batch, default_workers, run_tasks

__all__ = ["Scenario", "SampleRun", "sample_runs", "simulate_scenario", "resample"]

log = logging.getLogger(__name__)

#: Column names a part adds to the model's own signal and state columns.
ID_COLUMNS = ("scenario", "dt", "time")
SOLVER_COLUMNS = ("solver_iterations", "solver_failed")


@dataclass(frozen=True)
class Scenario:
    """One run of the model: external inputs against time, with an id.

    Parameters
    ----------
    id : str
        Unique within a study; becomes a file name (letters, digits, ``_.=+-``).
    inputs : ndarray of shape (T, n_in)
        External inputs at ``t_k = k * dt``, columns as the model's ``input_names``.
    seed : int or None, default=None
        Seed the scenario was generated from (kept in the part's metadata).
    x0 : ndarray of shape (n_states,) or None, default=None
        Initial states (default: the model's own).
    dt : float or None, default=None
        Interval of ``inputs`` (s); ``None`` means the model's step.
    meta : dict, default={}
        JSON data describing the scenario (kind, speed, ...), kept in the part's metadata.
    """

    id: str
    inputs: np.ndarray
    seed: int | None = None
    x0: np.ndarray | None = None
    dt: float | None = None
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        a = np.ascontiguousarray(np.asarray(self.inputs, dtype=np.float64))
        if a.ndim != 2 or a.shape[0] < 1:
            raise ValidationError(f"Scenario {self.id!r}: inputs have shape {a.shape}, expected (T, n_in) with T >= 1.")
        if not np.isfinite(a).all():
            row = int(np.argwhere(~np.isfinite(a))[0, 0])
            raise ValidationError(f"Scenario {self.id!r}: inputs are not finite at row {row}.")
        object.__setattr__(self, "inputs", a)
        if self.x0 is not None:
            object.__setattr__(self, "x0", np.asarray(self.x0, dtype=np.float64).ravel())
        if self.dt is not None:
            object.__setattr__(self, "dt", check_positive(f"Scenario {self.id!r}", "dt", self.dt))

    def fingerprint(self) -> list[Any]:
        """What identifies the scenario in a study config: id, seed, dt and array hashes."""
        return [self.id, self.seed, self.dt, digest(self.inputs),
                digest(self.x0) if self.x0 is not None else None]


@dataclass(frozen=True)
class SampleRun:
    """What :func:`sample_runs` did: the dataset, the parts written and skipped, the cost.

    ``scenario_seconds`` is the simulated time of the parts run now (steps x dt, s);
    ``wall_s`` the wall-clock time of the whole call (s); ``simulate_s`` the time spent
    inside ``simulate`` summed over those parts and workers (s; the first run in each
    worker includes compiling the model).
    """

    dataset: StudyDataset | None
    written: tuple[str, ...]
    skipped: tuple[str, ...]
    scenario_seconds: float
    wall_s: float
    simulate_s: float = 0.0
    #: part id -> the error its run raised, for every part of the call recorded as failed
    #: (now or by an earlier, resumed call); only with ``max_failed > 0``
    failed: dict[str, str] = field(default_factory=dict)


def resample(inputs: np.ndarray, dt_in: float, dt_out: float) -> np.ndarray:
    """Linearly interpolate an input series from interval ``dt_in`` to ``dt_out`` (s).

    Returns ``(T', n_in)`` with ``T' = floor((T - 1) dt_in / dt_out) + 1``: the same span.
    """
    if dt_in == dt_out:
        return inputs
    T = inputs.shape[0]
    n_out = int(np.floor((T - 1) * dt_in / dt_out + 1e-9)) + 1
    t_in = np.arange(T) * dt_in
    t_out = np.arange(n_out) * dt_out
    return np.column_stack([np.interp(t_out, t_in, inputs[:, j]) for j in range(inputs.shape[1])]) \
        if inputs.shape[1] else np.zeros((n_out, 0))


def simulate_scenario(model: Any, scenario: Scenario) -> Any:
    """The default run of one scenario: reset (with ``x0`` and the first inputs), then simulate.

    Replace it (``simulate=`` of :func:`sample_runs`) where a scenario needs more set-up,
    e.g. a road handed to the model's environment; it must be module-level and return a
    ``Record`` of one instance.
    """
    u0 = scenario.inputs[0] if scenario.inputs.shape[1] else None
    model.reset(u0=u0, x0=scenario.x0)
    return model.simulate(scenario.inputs)


def _kept_states(record: Any, states: bool | tuple[str, ...]) -> list[str]:
    if states is True:
        return list(record.state_columns)
    if states is False:
        return []
    unknown = [c for c in states if c not in record.state_columns]
    if unknown:
        raise ValidationError(f"sample_runs: states {unknown} are not state columns of the model "
                              f"({list(record.state_columns)[:8]}...).")
    return [c for c in record.state_columns if c in states]


def _record_columns(record: Any, scenario: Scenario, dt: float, states: bool | tuple[str, ...]) -> dict[str, np.ndarray]:
    if record.signals.ndim != 3 or record.signals.shape[1] != 1:
        raise ValidationError(f"sample_runs: scenario {scenario.id!r}: the record holds {record.signals.shape[1]} instances; sampling needs models of one instance.")
    T = record.time.shape[0]
    cols: dict[str, np.ndarray] = {"scenario": np.full(T, scenario.id, dtype=object),
                                   "dt": np.full(T, dt), "time": np.asarray(record.time, dtype=np.float64)}
    kept = _kept_states(record, states)
    names = list(record.signal_columns) + kept
    clash = sorted(set(names) & (set(ID_COLUMNS) | set(SOLVER_COLUMNS)))
    if clash or len(set(names)) != len(names):
        raise ValidationError(f"sample_runs: model columns {clash or names} clash with each other or with {ID_COLUMNS + SOLVER_COLUMNS}.")
    for j, c in enumerate(record.signal_columns):
        cols[c] = np.ascontiguousarray(record.signals[:, 0, j])
    for c in kept:
        cols[c] = np.ascontiguousarray(record.states[:, 0, record.state_columns.index(c)])
    cols["solver_iterations"] = np.asarray(record.iterations[:, 0], dtype=np.int64)
    cols["solver_failed"] = np.asarray(record.failed[:, 0], dtype=np.int64)
    return cols


@dataclass(frozen=True)
class _Task:
    make_model: Callable[..., Any]
    simulate: Callable[[Any, Scenario], Any]
    folder: str
    config_sha256: str
    states: bool | tuple[str, ...]
    write: bool
    jobs: tuple[tuple[Scenario, float | None, str], ...]
    record_failures: bool = False


_MODELS: dict[tuple[Any, float | None], tuple[Any, threading.Lock]] = {}
_MODELS_LOCK = threading.Lock()


def _model_for(make_model: Callable[..., Any], dt: float | None) -> tuple[Any, threading.Lock]:
    """One model per factory and step in each worker process, reused by every task there.

    Building a model can mean compiling it (seconds); a worker runs many tasks. The lock
    keeps threads of one worker (Dask) from sharing the model at the same time.
    """
    try:
        key = (make_model, dt)
        hash(key)
    except TypeError:
        return (make_model() if dt is None else make_model(dt=dt)), threading.Lock()
    with _MODELS_LOCK:
        if key not in _MODELS:
            _MODELS[key] = (make_model() if dt is None else make_model(dt=dt), threading.Lock())
        return _MODELS[key]


def _forget_model(make_model: Callable[..., Any], dt: float | None) -> None:
    """Drop this process's cached model: the next run builds a fresh one (after a crash, a
    model's state, or an FMU's instances, may be unusable)."""
    try:
        with _MODELS_LOCK:
            _MODELS.pop((make_model, dt), None)
    except TypeError:   # unhashable factory: never cached
        pass


def _run_task(task: _Task) -> list[tuple[str, bool, float, float, str | None]]:
    """Simulate a batch of scenarios and write one part each.

    Returns ``(part, written, wall_s, simulated_s, error)`` per job; ``error`` is the text of
    the exception a run raised when ``task.record_failures`` (else it propagates).
    """
    out: list[tuple[str, bool, float, float, str | None]] = []
    for scenario, dt, part in task.jobs:
        path = Path(task.folder) / f"{part}.parquet"
        if task.write and path.is_file():
            out.append((part, False, 0.0, 0.0, None))
            continue
        model, lock = _model_for(task.make_model, dt)
        with lock:
            step = float(model.dt)
            sc = scenario
            if scenario.dt is not None and scenario.dt != step:
                sc = dataclasses.replace(scenario, inputs=resample(scenario.inputs, scenario.dt, step), dt=step)
            t0 = _time.perf_counter()
            try:
                record = task.simulate(model, sc)
            except Exception as exc:
                _forget_model(task.make_model, dt)   # whatever happens next, not with this model
                if not task.record_failures or isinstance(exc, MemoryError):   # the machine's, not the run's
                    raise
                error = f"{type(exc).__name__}: {exc}"
                log.warning("sample_runs: run %s failed: %s", part, error)
                if task.write:
                    record_failure(task.folder, part, error, to_json_data({
                        "scenario": scenario.id, "seed": scenario.seed, "dt": step,
                        "config_sha256": task.config_sha256, "scenario_meta": dict(scenario.meta)}))
                out.append((part, False, _time.perf_counter() - t0, 0.0, error))
                continue
            wall = _time.perf_counter() - t0
        if task.write:
            meta = {"config_sha256": task.config_sha256, "part": part, "scenario": scenario.id,
                    "seed": scenario.seed, "dt": step, "n_steps": int(record.time.shape[0]),
                    "input_names": list(getattr(model, "input_names", ())),
                    "signal_columns": list(record.signal_columns),
                    "state_columns": _kept_states(record, task.states),
                    "scenario_meta": dict(scenario.meta), "simulate_wall_s": wall}
            write_part(path, _record_columns(record, scenario, step, task.states), meta)
            (Path(task.folder) / f"{part}{FAILED_SUFFIX}").unlink(missing_ok=True)   # it ran now: not failed
        out.append((part, True, wall, record.time.shape[0] * step, None))
    return out


def sample_runs(make_model: Callable[..., Any], scenarios: Sequence[Scenario], *,
                out_dir: Any, config: Mapping[str, Any], workers: int | None = None,
                scheduler: Any = None, dt_list: Sequence[float] | None = None,
                record: bool = True, states: bool | Sequence[str] = True,
                simulate: Callable[[Any, Scenario], Any] = simulate_scenario,
                n_batches: int | None = None, on_mismatch: str = "raise",
                progress: Progress | None = None, max_failed: float = 0.0) -> SampleRun:
    """Run a model over scenarios in parallel, one Parquet part per scenario (and step); resumable.

    Parameters
    ----------
    make_model : callable
        Module-level factory, called in the worker once per step size and process (the
        model is reused by every task the process runs, so compile once): ``make_model()`` gives a
        model of one instance with ``reset(u0=, x0=)``, ``simulate(inputs) -> Record`` and
        ``dt`` (a :class:`~surrosim.system.SystemModel` is one); with ``dt_list`` it is
        called as ``make_model(dt=dt)``.
    scenarios : sequence of Scenario
        Unique ids.
    out_dir : path-like
        Dataset folder (see :class:`StudyDataset`); Dask workers must see it.
    config : mapping
        What decides the data besides the scenarios (model and parameter hash, seed,
        decomposition...). The scenarios' fingerprints, ``dt_list`` and ``states`` are added
        to it; rerunning with the same config resumes, another config is refused.
    workers, scheduler, progress
        As :func:`surrosim.sampling.run_tasks` (``progress`` counts tasks).
    dt_list : sequence of float or None, default=None
        Macro steps (s) to run every scenario at (paper 5.3: 0.1, 0.01 and 0.001 s); inputs
        are interpolated to each step from the scenario's ``dt``, which must then be given.
        ``None`` runs at the model's own step.
    record : bool, default=True
        Write the parts. ``False`` only simulates (no dataset, no resume): for timing.
    states : bool or sequence of str, default=True
        Also keep the state columns (``Record.state_columns``), or only those named (a
        detailed model's hundreds of internal states need not all be stored).
    simulate : callable, default=simulate_scenario
        ``simulate(model, scenario) -> Record``; module-level.
    n_batches : int or None, default=None
        Tasks to split the pending scenarios into (default ``4 * workers``, so small
        simulations share a task and a slow one does not idle the others).
    on_mismatch : {"raise", "subfolder"}, default="raise"
        See :class:`StudyDataset`.
    max_failed : float, default=0.0
        Share of the parts whose run may raise (a model that crashes in some states: an FMU
        returning Error or Fatal, a solver that fails) in [0, 1). ``0``: the first exception
        propagates, as from any task. Above 0, a run that raises is recorded as failed
        (``<part>.failed.json`` with the exception's text; the process's model is built again
        for its next run) and the others go on; :class:`SamplingError` is raised at the end
        if more than ``max_failed`` of the parts failed. A failed part counts as finished: a
        resumed call does not run it again (delete its ``.failed.json`` to retry it).

    Returns
    -------
    SampleRun

    Notes
    -----
    A part's columns: ``scenario`` (id), ``dt`` (s), ``time`` (s), every signal column,
    every state column, ``solver_iterations`` and ``solver_failed``; its metadata holds the
    scenario's seed and ``meta``. Finished parts are skipped, so a killed run resumes where
    it stopped and ends with the same dataset as an uninterrupted one.
    """
    if not callable(make_model) or not callable(simulate):
        raise ValidationError("sample_runs: make_model and simulate must be callables.")
    if isinstance(max_failed, bool) or not isinstance(max_failed, (int, float)) or not 0.0 <= max_failed < 1.0:
        raise ValidationError(f"sample_runs: max_failed = {max_failed!r} must be a share of the runs in [0, 1).")
    scenarios = list(scenarios)
    for s in scenarios:
        if not isinstance(s, Scenario):
            raise ValidationError(f"sample_runs: {type(s).__name__} given where a Scenario was expected.")
    ids = [s.id for s in scenarios]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValidationError(f"sample_runs: scenario ids {dup} are used more than once.")
    dts: list[float | None] = [None]
    if dt_list is not None:
        dts = [check_positive("sample_runs", "dt_list entry", d) for d in dt_list]
        if not dts or len(set(dts)) != len(dts):
            raise ValidationError(f"sample_runs: dt_list = {list(dt_list)!r} must be non-empty without repeats.")
        try:
            inspect.signature(make_model).bind(dt=dts[0])
        except (TypeError, ValueError) as exc:
            raise ValidationError("sample_runs: dt_list given, so make_model must accept dt= (make_model(dt=0.001)).") from exc
        no_dt = [s.id for s in scenarios if s.dt is None]
        if no_dt:
            raise ValidationError(f"sample_runs: dt_list given, so every Scenario needs dt (the interval of its inputs); scenarios {no_dt[:5]} have none.")
    full = {"config": dict(config), "scenarios": [s.fingerprint() for s in scenarios],
            "dt_list": dts if dt_list is not None else None, "states": states if isinstance(states, bool) else sorted(states)}
    t_start = _time.perf_counter()
    dataset = StudyDataset(out_dir, full, on_mismatch=on_mismatch) if record else None
    jobs = []
    for s in scenarios:
        for dt in dts:
            part = s.id if dt is None else f"{s.id}.dt={dt:.9g}"
            if dataset is not None:
                dataset.part_path(part)  # validates the id as a file name
            jobs.append((s, dt, part))
    def finished(part: str) -> bool:   # a part with data wins over an old failure record
        return dataset is not None and (dataset.has_part(part) or (max_failed > 0 and dataset.has_failed(part)))

    skipped = [p for _, _, p in jobs if finished(p)]
    pending = [j for j in jobs if not finished(j[2])]
    if dataset is not None:
        stale = dataset.remove_stale()
        if stale:
            log.info("sample_runs: removed %d unfinished part file(s) of an interrupted run.", stale)
    if scheduler is None and workers is None:
        workers = default_workers()
    nb = n_batches if n_batches is not None else 4 * (workers or default_workers())
    # absolute: a Dask worker (or a pool started elsewhere) resolves a relative path in its own folder
    folder = str(dataset.path.absolute()) if dataset is not None else ""
    sha = dataset.config_sha256 if dataset is not None else ""
    keep = states if isinstance(states, bool) else tuple(states)
    tasks = [_Task(make_model, simulate, folder, sha, keep, bool(record), tuple(b), max_failed > 0)
             for b in batch(pending, nb)]
    log.info("sample_runs: %d parts to run, %d already finished, %d tasks.", len(pending), len(skipped), len(tasks))
    results = run_tasks(_run_task, tasks, workers=workers, scheduler=scheduler, progress=progress)
    done = [row for r in results for row in r]
    written = [p for p, w, _, _, _ in done if w]
    skipped += [p for p, w, _, _, e in done if not w and e is None]
    seconds = float(sum(sim for _, w, _, sim, _ in done if w))
    busy = float(sum(w for _, ok, w, _, _ in done if ok))
    failed = {p: e for p, _, _, _, e in done if e is not None}
    if dataset is not None and max_failed > 0:   # and those an earlier, resumed call recorded
        earlier = dataset.failed()
        failed.update({p: earlier[p] for _, _, p in jobs if p in earlier and not dataset.has_part(p)})
        skipped = [p for p in skipped if p not in failed]
    failed = dict(sorted(failed.items()))
    if len(failed) > max_failed * len(jobs) + 1e-9:   # 0.29 * 100 is 28.999...
        listed = "\n".join(f"  - {p}: {e}" for p, e in list(failed.items())[:5])
        more = f"\n  ... and {len(failed) - 5} more" if len(failed) > 5 else ""
        where = f" (recorded as <part>.failed.json in {str(dataset.path)!r}; delete them to run those again)" \
            if dataset is not None else ""
        raise SamplingError(f"sample_runs: {len(failed)} of {len(jobs)} runs failed, more than the "
                            f"{100 * max_failed:.3g}% allowed{where}:\n{listed}{more}", failed)
    return SampleRun(dataset, tuple(written), tuple(skipped), seconds, _time.perf_counter() - t_start, busy,
                     failed)

