"""Fitting the vehicle's submodels (paper 5.4): one free-run step map per submodel, into a study directory.

:func:`fit_vehicle` reads the training sets that ``sample_vehicle`` wrote
(``training/<submodel>.parquet``), rebuilds each scenario's trajectories, chooses the inner
family of a :class:`~surrosim.surrogates.step_map.StepMap` by free-run error on held-out
scenarios (``select_step_map``) with the per-submodel configuration of
``docs/free-run-study.md`` (:data:`STEP_CONFIGS`), and saves ``models/<submodel>.npz`` and
``fit.json``.  :func:`bench_fit_latency` times each saved model's fast step.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._jsonio import read_json, to_json_data, write_json
from .._lock import writes_study
from .._safeio import load_arrays, save_arrays
from ..errors import ModelFileError, ValidationError
from ..surrogates.polynomial import Polynomial
from ..surrogates.registry import DEFAULT_FAMILIES, FAMILIES, QUICK_FAMILIES, REGISTRY
from ..surrogates.residual import Residual
from ..surrogates.step_map import StepMap, load_step_map
from ..surrogates.symmetric import Symmetric
from ..surrogates.tree import Tree
from ..vehicle import VehicleModel, build_reference, get_scenario
from ..vehicle.model import PAPER_OUTPUTS
from ..vehicle.scenarios import VALIDATION_SCENARIOS
from .mirror import mirror_maps, stack_maps

__all__ = ["fit_vehicle", "FitResult", "STEP_CONFIGS", "SubmodelData", "load_training", "submodel_signals",
           "trajectories", "free_run", "validation_runs", "bench_fit_latency", "restride", "load_fitted", "map_columns", "map_file",
           "submodel_maps", "spin_outs", "MAX_BODY_SLIP"]

log = logging.getLogger(__name__)
_KIND = "surrogate/StepMap"
_FORMAT = 1
#: Step-map configuration per submodel (keyed by its sorted members), from docs/free-run-study.md.
#: Each submodel is a list of ``maps`` run in order within its cascade stage: a ``dynamic`` map
#: (a StepMap fed back its own ``outputs``) then optional ``static`` maps ``g(u(t), y(t))`` of the
#: submodel's inputs and the earlier maps' outputs (accelerations, forces: algebraic given the
#: states; feeding them back only adds loops).  ``outputs="default"``: the columns other
#: submodels read and the paper's outputs (``state="full"`` adds the members' states);
#: ``discrete``: outputs rounded to integers each step (the gear), within their training range;
#: ``bounded``: outputs (or ``"all"``) held within their training range each step;
#: ``inputs``: the columns the map reads, when not all it could; ``every_offset``: fit on every
#: offset of the stride (``stride`` times the rows); ``symmetric``: wrap the family in :class:`~surrosim.surrogates.Symmetric` with the vehicle's
#: left-right mirror; ``families``: candidates (None: the budget's).  Lags count map steps of
#: ``stride`` data rows.
_WHEELS = ("_fl", "_fr", "_rl", "_rr")
#: Kriging's centre count bounds its per-step cost (~2 flops per centre and feature, twice
#: when symmetric): 200 keeps a map near 5 µs; the study found 300 accurate.
_KRIGING = {"family": "Kriging", "max_points": 200}
_LINEAR = {"family": "Polynomial", "degree": 1}
# "bounded": every fed-back output stays in its training range (an anti-windup integrator that
# a map carried below its clamp took the crank speed with it: docs/build.md)
_DYN = {"kind": "dynamic", "input_lags": 1, "output_lags": 1, "stride": 10, "target": "increment", "noise": 0.0,
        "symmetric": True, "families": None, "bounded": "all"}
STEP_CONFIGS: dict[tuple[str, ...], dict[str, Any]] = {
    ("engine", "powertrain"): {"maps": [
        # brake actuators: linear lags; the shift logic (gear rounded); the engine and converter
        {**_DYN, "outputs": [f"powertrain.brake_actuator{w}" for w in _WHEELS], "families": [_LINEAR]},
        # a tree keeps the rare whole-gear jumps that a smooth family averages away; it reads only
        # what the shift schedule reads, and learns from every offset of its 10-row step (docs/build.md)
        {**_DYN, "outputs": ["powertrain.gear", "powertrain.shift_timer"], "discrete": ["powertrain.gear"],
         "inputs": ["throttle", "longitudinal_velocity"], "every_offset": True, "symmetric": False, "families": ["Tree"]},
        {**_DYN, "outputs": ["engine.crank_speed", "engine.idle_integrator"], "families": [_KRIGING, "ANN"]},
        {"kind": "static", "outputs": "rest", "symmetric": True, "families": ["ANN", _KRIGING, "Polynomial"]}]},
    ("handling", "tire", "vertical_load"): {"maps": [
        {**_DYN, "outputs": ["longitudinal_velocity", "lateral_velocity", "yaw_rate"], "families": [_KRIGING, "ANN"]},
        # wheel spin is a state (a launch spins the driven wheels): a map of its own, fed the body's velocities
        {**_DYN, "outputs": [f"wheel_speed{w}" for w in _WHEELS], "families": [_KRIGING, "ANN"]},
        {"kind": "static", "outputs": "rest", "symmetric": True, "families": [_KRIGING, "ANN", "Polynomial"]}]},
    # near-linear 7-DOF with wheel hop at ~12 Hz: a linear map every 5 ms (as accurate as every
    # 1 ms on the validation set, docs/build.md; a fifth of the per-step cost), and a tree of its
    # residual for the bump stops and tire lift-off (piecewise: near zero where the ride is linear)
    ("suspension",): {"maps": [
        # not bounded: a bump at the edge of the training heights drives the states to its range,
        # and holding them there cost pitch 5.8 -> 40.8 % max on the bump (docs/build.md)
        {**_DYN, "outputs": "default", "state": "full", "stride": 5, "widen": False, "bounded": (),
         "families": [{"family": "Residual", "base": _LINEAR, "correction": {"family": "Tree", "min_samples_leaf": 5}}]}]},
}
_DEFAULT_CONFIG: dict[str, Any] = {"maps": [{**_DYN, "outputs": "default", "state": "outputs"}]}
#: Training runs left out of every fit: spin-outs, outside the envelope the GSBM is meant for
#: (body slip |v_y| / max(|v_x|, 5 m/s) above this, rad; the free-run study's design-2 and -4).
MAX_BODY_SLIP = 0.3
#: States that only integrate the pose (nothing reads them back): never fed back.
_POSE_STATES = ("handling.x_pos", "handling.y_pos", "handling.psi", "handling.distance")


@dataclass(frozen=True)
class SubmodelData:
    """One submodel's training set as whole trajectories.

    Attributes
    ----------
    name : str
        Submodel name (file stem).
    layout : dict
        The training file's ``layout`` (features, targets, feature roles, members).
    meta : dict
        The training file's ``surrosim`` metadata.
    runs : dict of str to dict of str to ndarray
        Per scenario: column -> values at every step ``0..T-1`` (external, coupled, outputs and
        states at their step; torn columns already shifted to the previous step).
    dt : float
        Data step (s): the smallest of the sampled steps.
    """

    name: str
    layout: dict[str, Any]
    meta: dict[str, Any]
    runs: dict[str, dict[str, np.ndarray]]
    dt: float


def load_training(path: str | Path) -> SubmodelData:
    """Read ``training/<submodel>.parquet`` back into per-scenario trajectories (smallest dt only)."""
    import pyarrow.parquet as pq

    path = Path(path)
    try:
        table = pq.read_table(path)
        meta = json.loads((table.schema.metadata or {})[b"surrosim"])
        layout = meta["layout"]
    except (OSError, KeyError, ValueError) as exc:
        raise ValidationError(f"load_training: {str(path)!r} is not a training set written by sample_vehicle ({exc}).") from exc
    df = table.to_pandas()
    dt = float(df["dt"].min())
    df = df[df["dt"] == dt]
    roles = layout["feature_roles"]
    runs = {}
    for name, g in df.groupby("scenario", sort=True):
        g = g.sort_values("time")
        cols: dict[str, np.ndarray] = {}
        for c in roles["external"] + roles["coupled"] + roles["outputs"] + roles["states"]:
            v = g[c].to_numpy(dtype=float)
            cols[c] = np.append(v, g[f"{c}@k+1"].to_numpy(dtype=float)[-1])
        for c in roles["torn"]:
            v = g[c].to_numpy(dtype=float)
            cols[c] = np.concatenate([v[:1], v])
        runs[str(name)] = cols
    return SubmodelData(path.stem, layout, meta, runs, dt)


def _read_by_others(meta: dict[str, Any], name: str) -> set[str]:
    """Signal ports this submodel provides that another submodel reads (coupled or torn)."""
    ports = set()
    for s in meta["decomposition"]["submodels"]:
        if s["name"] == name:
            continue
        ports |= {p for _, p in s["coupled_inputs"] if p is not None}
        ports |= {t["port"] for t in s["torn_inputs"]}
    return ports


def submodel_signals(data: SubmodelData, config: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Input and default output columns of a submodel for one map configuration.

    Inputs: external, coupled and torn columns (torn ones from the previous step), constant
    columns dropped.  Outputs: the columns other submodels read and the paper's outputs;
    with ``state="full"`` also the members' states (not the pose integrators), constants dropped,
    and a state equal on every training row to an earlier column (the suspension's ``zs`` is its
    ``bounce`` output) left out: fed back twice, the twins' difference is a direction the data
    never shows, so the map cannot learn to restore it and any difference stays for ever (a
    resting state the reference does not have, docs/step-maps.md).
    """
    roles = data.layout["feature_roles"]
    ports = _read_by_others(data.meta, data.name) | set(PAPER_OUTPUTS)

    def read(c: str) -> bool:
        return c in ports or (c[-3:] in _WHEELS and c[:-3] in ports)

    inputs = [c for c in roles["external"] + roles["coupled"] + roles["torn"] if _varies(data, c)]
    outputs = [c for c in roles["outputs"] if read(c) and _varies(data, c)]
    if config.get("state") == "full":
        for c in roles["states"]:
            if c not in _POSE_STATES and _varies(data, c) and _twin(data, c, outputs) is None:
                outputs.append(c)
    if not outputs:
        raise ValidationError(f"submodel_signals: submodel {data.name!r} has no varying output to feed back.")
    return inputs, outputs


def _twin(data: SubmodelData, c: str, columns: Sequence[str]) -> str | None:
    """The first of ``columns`` equal to column ``c`` on every training row, or None."""
    for o in columns:
        if all(np.array_equal(r[c], r[o]) for r in data.runs.values()):
            return o
    return None


def _varies(data: SubmodelData, c: str) -> bool:
    v = np.concatenate([r[c] for r in data.runs.values()])
    return bool(np.ptp(v) > 1e-12 * max(1.0, float(np.max(np.abs(v)))))


def map_columns(data: SubmodelData, maps: Sequence[dict[str, Any]]) -> list[tuple[list[str], list[str]]]:
    """``(inputs, outputs)`` of each map of a submodel, in order.

    A map reads the submodel's inputs and the earlier maps' outputs (same step): a submodel
    is a small cascade of its own, its first map dynamic.  ``outputs`` is a list of columns, ``"default"`` (:func:`submodel_signals`),
    ``"states"`` (the members' dynamic states) or ``"rest"`` (the default columns no earlier map
    produces).  ``inputs``, when given, is the list of columns the map reads instead (a subset
    of those it could read: a switching logic that reads two signals splits on nothing else).
    """
    have = set(next(iter(data.runs.values())))
    out: list[tuple[list[str], list[str]]] = []
    produced: list[str] = []
    for k, spec in enumerate(maps):
        if spec.get("kind", "dynamic") not in ("dynamic", "static"):
            raise ValidationError(f"map_columns: maps[{k}].kind = {spec.get('kind')!r}, expected 'dynamic' or 'static'.")
        inputs, default = submodel_signals(data, spec)
        want = spec.get("outputs", "default")
        if want == "default":
            outputs = default
        elif want == "states":
            roles = data.layout["feature_roles"]
            outputs = [c for c in roles["states"] if c not in _POSE_STATES and _varies(data, c)]
        elif want == "rest":
            outputs = [c for c in default if c not in produced]
        else:
            outputs = [c for c in want if c not in have or _varies(data, c)]
        missing = [c for c in outputs if c not in have]
        if missing:
            raise ValidationError(f"map_columns: submodel {data.name!r} maps[{k}] outputs {missing} are not columns of "
                                  f"its training set.")
        outputs = [c for c in outputs if c not in produced]
        if not outputs:
            raise ValidationError(f"map_columns: submodel {data.name!r} maps[{k}] has no output left to produce.")
        if spec.get("kind", "dynamic") == "static" and not produced:
            raise ValidationError(f"map_columns: submodel {data.name!r} maps[{k}] is static but no dynamic map "
                                  f"comes before it.")
        inputs = inputs + produced   # the earlier maps' outputs of the same step
        chosen = spec.get("inputs")
        if chosen is not None:
            bad = [c for c in chosen if c not in inputs] if isinstance(chosen, list | tuple) else []
            if not isinstance(chosen, list | tuple) or not chosen or bad:
                raise ValidationError(f"map_columns: submodel {data.name!r} maps[{k}].inputs = {chosen!r}; expected a "
                                      f"non-empty list of the columns it can read: {inputs}"
                                      + (f" ({bad} are not among them)." if bad else "."))
            inputs = [c for c in inputs if c in chosen]
        out.append((inputs, outputs))
        produced += outputs
    return out


def spin_outs(datas: Sequence[SubmodelData], max_body_slip: float = MAX_BODY_SLIP) -> list[str]:
    """Scenarios of the training sets whose body slip exceeds ``max_body_slip`` (rad) at some step."""
    for d in datas:
        run = next(iter(d.runs.values()))
        if "lateral_velocity" in run and "longitudinal_velocity" in run:
            bad = []
            for name, r in d.runs.items():
                beta = np.abs(r["lateral_velocity"]) / np.maximum(np.abs(r["longitudinal_velocity"]), 5.0)
                if float(beta.max()) > max_body_slip:
                    bad.append(name)
            return bad
    return []


def trajectories(runs: dict[str, dict[str, np.ndarray]], inputs: Sequence[str], outputs: Sequence[str],
                 decimate: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(U (T, n_u), Y (T, n_y))`` per scenario, every ``decimate``-th row, in ``runs`` order."""
    k = int(decimate)
    return [(np.column_stack([r[c] for c in inputs])[::k], np.column_stack([r[c] for c in outputs])[::k])
            for r in runs.values()]


def restride(model: StepMap, stride: int) -> StepMap:
    """The same fitted map declared to advance ``stride`` data rows per step.

    A map fitted with ``stride=1`` on data decimated by ``stride`` is the map of phase 0 of a
    ``stride``-row fit; re-declaring it lets ``simulate`` and the fast path run it on the
    original rows.
    """
    meta, arrays = model.to_arrays()
    meta["params"]["stride"] = int(stride)
    return StepMap.from_arrays(meta, arrays)


def free_run(model: StepMap, runs: dict[str, dict[str, np.ndarray]], inputs: Sequence[str],
             outputs: Sequence[str]) -> list[np.ndarray]:
    """Free run of ``model`` over every scenario of ``runs`` (first ``n_initial_`` rows from the data)."""
    trajs = trajectories(runs, inputs, outputs)
    return model.simulate([u for u, _ in trajs], [y[:model.n_initial_] for _, y in trajs])


def validation_runs(data: SubmodelData, names: Sequence[str] = VALIDATION_SCENARIOS) -> dict[str, dict[str, np.ndarray]]:
    """Reference runs of bundled validation scenarios, as ``load_training`` trajectories of the submodel's columns."""
    ref = build_reference(dt=data.dt)
    roles = data.layout["feature_roles"]
    runs = {}
    for name in names:
        sc = get_scenario(name, system=ref)
        m = VehicleModel(sc.road, system=ref, initial_speed=sc.initial_speed)
        frame = m.simulate(sc.driver_inputs(m.dt)).to_frame(states=True)
        cols = {}
        for c in roles["external"] + roles["coupled"] + roles["outputs"]:
            cols[c] = frame[c].to_numpy(dtype=float)
        for c in roles["states"]:
            cols[c] = frame[f"state.{c}"].to_numpy(dtype=float)
        for c in roles["torn"]:
            v = frame[c].to_numpy(dtype=float)
            cols[c] = np.concatenate([v[:1], v[:-1]])
        runs[name] = cols
    return runs


@dataclass(frozen=True)
class FitResult:
    """What :func:`fit_vehicle` wrote: ``models`` (submodel -> file), ``report`` (as ``fit.json``), ``skipped``."""

    root: Path
    models: dict[str, Path]
    report: dict[str, Any]
    skipped: tuple[str, ...]


def _config_sha(doc: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def _stored_sha(path: Path, field: str = "config_sha256") -> str | None:
    try:
        meta, _ = load_arrays(path, kind=_KIND)
        return meta.get("fit", {}).get(field)
    except (ModelFileError, OSError, ValueError):
        return None


def _budget(quick: bool, families: Sequence[Any] | None, n_trials: int | None, cv: int | None):
    if quick:   # a linear map, and small nonlinear ones where it diverges or cannot scale with speed
        fams = list(families) if families else [REGISTRY[n].make_quick() for n in QUICK_FAMILIES]
        return fams, (1 if n_trials is None else n_trials), (cv or 2)
    # default: each map's own candidates (STEP_CONFIGS), one trial each (the family's automatic
    # choices: GCV, likelihood, early stopping), two folds; --trials and --cv buy more search
    return (list(families) if families else list(DEFAULT_FAMILIES)), \
        (1 if n_trials is None else n_trials), (cv or 2)


@writes_study("fit")
def fit_vehicle(study_dir: str | Path, *, families: Sequence[Any] | None = None, n_trials: int | None = None,
                timeout: float | None = None, latency_budget_us: float | None = None, cv: int | None = None,
                seed: int = 0, quick: bool = False, configs: dict[tuple[str, ...], dict[str, Any]] | None = None,
                progress: Callable[[int, int, str], None] | None = None, scheduler: Any = None,
                optuna_storage: str | None = None) -> FitResult:
    """Fit one free-run step map per submodel from the sampled training sets.

    Parameters
    ----------
    study_dir : path-like
        Study folder holding ``training/<submodel>.parquet`` (from ``surrosim sample``);
        ``models/<submodel>.npz`` and ``fit.json`` are written there.
    families : sequence or None, default=None
        Inner families to choose among (names or instances); None: all five, or with
        ``quick`` the registry's ``QUICK_FAMILIES`` at their quick settings.
    n_trials : int or None, default=None
        Optuna trials per family (None: 1, the family's automatic choices).
    timeout : float or None, default=None
        Seconds per family's study (trial count then depends on the machine).
    latency_budget_us : float or None, default=None
        Largest median single-step latency (µs) of a chosen model.
    cv : int or None, default=None
        Folds over scenarios (None: 2).
    seed : int, default=0
    quick : bool, default=False
        The CI budget: a linear Polynomial, a one-layer ANN and a 100-centre Kriging, one
        trial, two folds.
    configs : dict or None, default=None
        StepMap configuration per sorted member tuple (default :data:`STEP_CONFIGS`).
    progress : callable or None, default=None
        ``progress(done, total, label)`` after each submodel.
    scheduler : str or distributed.Client or None, default=None
        A Dask scheduler address (``"tcp://host:8786"``) or Client: the cross-validation folds
        are fitted there (the candidates' scores equal the local run's).
    optuna_storage : str or None, default=None
        A journal file or database URL holding the Optuna trials, shared by every process that
        fits the same study (:func:`surrosim.surrogates.select_step_map`). Neither changes the
        configuration hash: a map fitted one way is kept when fitted the other.

    Returns
    -------
    FitResult

    Raises
    ------
    ValidationError
        If ``study_dir/training`` holds no training set.

    Notes
    -----
    A submodel whose model file exists with the same configuration hash (training data,
    configuration, families, budget, seed) is skipped; the report keeps its earlier entry.
    """
    # the model selection (Optuna) is imported to fit only: loading and running a model never needs it
    from ..surrogates.studies import check_storage_url

    root = Path(study_dir)
    check_storage_url(optuna_storage, "fit_vehicle: optuna_storage")
    files = sorted((root / "training").glob("*.parquet"))
    if not files:
        raise ValidationError(f"fit_vehicle: no training sets in {str(root / 'training')!r} "
                              f"(expected <submodel>.parquet); run `surrosim sample` into this study first.")
    fams, trials, folds = _budget(quick, families, n_trials, cv)
    configs = STEP_CONFIGS if configs is None else configs
    old_path = root / "fit.json"
    old = read_json(old_path, "fit report", error=ModelFileError) if old_path.is_file() else {}
    old = old if isinstance(old, dict) else {}
    datas = [load_training(f) for f in files]
    excluded = spin_outs(datas)
    report: dict[str, Any] = {"format": _FORMAT, "excluded_scenarios": excluded, "max_body_slip": MAX_BODY_SLIP,
                              "submodels": {}}
    models, skipped = {}, []
    for i, data in enumerate(datas):
        members = tuple(sorted(data.layout["members"]))
        config = json.loads(json.dumps(configs.get(members, _DEFAULT_CONFIG)))
        key = {"dataset": data.meta.get("dataset_config_sha256"), "decomposition": data.meta.get("decomposition_sha256"),
               "config": config, "families": [str(x) for x in fams], "explicit_families": families is not None,
               "quick": bool(quick), "n_trials": trials, "cv": folds, "timeout": timeout,
               "latency_budget_us": latency_budget_us, "seed": int(seed), "excluded": excluded}
        sha = _config_sha(key)
        paths = [root / "models" / map_file(data.name, k) for k in range(len(config["maps"]))]
        models[data.name] = paths[0]
        prev = old.get("submodels", {}).get(data.name)
        if prev is not None and all(p.is_file() and _stored_sha(p) == sha for p in paths):
            report["submodels"][data.name] = prev
            skipped.append(data.name)
            log.info("fit_vehicle: %s is fitted with this configuration; skipped.", data.name)
        else:
            for stale in (root / "models").glob(f"{data.name}+*.npz"):
                if stale not in paths:
                    stale.unlink()
            # a map is kept when its own inputs are unchanged (a timeout only bounds the search)
            base = {k: v for k, v in key.items() if k not in ("config", "timeout")}
            report["submodels"][data.name] = _fit_submodel(data, config, sha, paths, fams, families is not None or quick,
                                                           trials, folds, timeout, latency_budget_us, int(seed),
                                                           set(excluded), base=base, prev=prev, quick=bool(quick),
                                                           scheduler=scheduler, optuna_storage=optuna_storage)
        write_json(old_path, report)
        if progress is not None:
            progress(i + 1, len(datas), data.name)
    return FitResult(root, models, report, tuple(skipped))


def map_file(submodel: str, k: int) -> str:
    """File name of map ``k`` of a submodel: ``<submodel>.npz`` for the first, ``<submodel>+<k>.npz`` after."""
    return f"{submodel}.npz" if k == 0 else f"{submodel}+{k}.npz"


def _families_for(spec: dict[str, Any], fams: list[Any], forced: bool, quick: bool = False) -> list[Any]:
    """The map's own candidates unless the caller (or ``quick``) fixed them.

    Under the ``quick`` budget a map with rounded outputs keeps its own Tree as well: the
    budget's smooth families never switch a rounded output (docs/surrogates.md, Tree).
    """
    if forced or not spec.get("families"):
        own = [_family(f) for f in spec.get("families") or ()] if quick and spec.get("discrete") else []
        return [_family(f) for f in fams] + [f for f in own if isinstance(f, Tree)]
    return [_family(f) for f in spec["families"]]


def _wrap(fams: list[Any], inputs: list[str], outputs: list[str], il: int, ol: int, seed: int) -> list[Any]:
    """Each family instance inside :class:`Symmetric` with the mirror of a regressor ``[u lags] + [y lags]``."""

    ui, yo = mirror_maps(inputs), mirror_maps(outputs)
    xp, xs = stack_maps([ui] * il + [yo] * ol)

    def wrap(f: Any) -> Any:   # a hybrid is symmetric when both its members are
        if isinstance(f, Residual):
            return f.set_params(base=wrap(f.base), correction=wrap(f.correction), random_state=seed)
        return Symmetric(f, xp, xs, *yo, random_state=seed)
    return [wrap(f) for f in fams]


def _family(f: Any) -> Any:
    """A family instance from a name, ``{"family": name, **params}`` (JSON-able configs) or an instance."""
    if isinstance(f, str) and f in FAMILIES:
        return FAMILIES[f]()
    if isinstance(f, dict) and f.get("family") == "Residual":   # {"family": "Residual", "base": .., "correction": ..}
        params = {k: v for k, v in f.items() if k not in ("family", "base", "correction")}
        return Residual(_family(f.get("base")), _family(f.get("correction")), **params)
    if isinstance(f, dict):
        params = {k: v for k, v in f.items() if k != "family"}
        if f.get("family") not in FAMILIES:
            raise ValidationError(f"fit_vehicle: family entry {f!r} names no family of {list(FAMILIES)}.")
        return FAMILIES[f["family"]](**params)
    return f


def _fit_submodel(data: SubmodelData, config: dict[str, Any], sha: str, paths: list[Path], fams: list[Any],
                  forced: bool, trials: int, folds: int, timeout: float | None, budget: float | None, seed: int,
                  excluded: set[str], base: dict[str, Any] | None = None,
                  prev: dict[str, Any] | None = None, quick: bool = False, scheduler: Any = None,
                  optuna_storage: str | None = None) -> dict[str, Any]:
    runs = {n: r for n, r in data.runs.items() if n not in excluded}
    if len(runs) < 2:
        raise ValidationError(f"fit_vehicle: submodel {data.name!r} has {len(runs)} training scenario(s) after "
                              f"excluding spin-outs {sorted(excluded)}; sample more scenarios.")
    maps = config["maps"]
    columns = map_columns(data, maps)
    entries = []
    t_all = time.perf_counter()
    for k, (spec, (inputs, outputs), out) in enumerate(zip(maps, columns, paths, strict=True)):
        # a map learns from reference data only, so it is refitted only when its own inputs change
        msha = _config_sha({"base": base, "spec": spec, "inputs": inputs, "outputs": outputs})
        old = (prev or {}).get("maps", [])
        if k < len(old) and old[k].get("map_sha256") == msha and _stored_sha(out, "map_sha256") == msha:
            log.info("fit_vehicle: %s map %d is fitted with this configuration; kept.", data.name, k)
            entries.append(old[k])
            continue
        static = spec.get("kind", "dynamic") == "static"
        # a static map may run every step (stride 1) or at its submodel's rate, extrapolated between
        stride = int(spec.get("stride", 10 if static else 1))
        il, ol = ([0], 0) if static else (spec["input_lags"], spec["output_lags"])
        discrete = [outputs.index(c) for c in spec.get("discrete", ()) if c in outputs]
        held = spec.get("bounded", ())
        bounded = "all" if held == "all" else [outputs.index(c) for c in held if c in outputs]
        template = StepMap(Polynomial(), input_lags=il, output_lags=ol, target="next" if static else spec["target"],
                           noise=0.0 if static else float(spec["noise"]), discrete=discrete, bounded=bounded,
                           random_state=seed)
        template._setup(len(inputs), len(outputs))
        cands = _families_for(spec, fams, forced, quick)
        if spec.get("symmetric", False):
            cands = _wrap(cands, inputs, outputs, len(template.input_lags_), len(template.output_lags_), seed)
        groups = list(runs)
        if not static and spec.get("every_offset") and stride > 1:
            # each stride offset is its own trajectory: a one-row event (a shift) then gives
            # ``stride`` training rows instead of one, so a tree leaf can hold it on its own
            full = trajectories(runs, inputs, outputs)
            trajs = [(u[j::stride], y[j::stride]) for j in range(stride) for u, y in full]
            groups = groups * stride
        else:   # a static map needs no history: every 10th row of each scenario is plenty and keeps fits small
            trajs = trajectories(runs, inputs, outputs, decimate=max(stride, 10) if static else stride)
        t0 = time.perf_counter()
        n_trials = trials if forced or not spec.get("n_trials") else int(spec["n_trials"])
        from ..surrogates.selection import select_step_map

        rep = select_step_map(trajs, groups, step_map=template, families=cands, cv=folds, n_trials=n_trials,
                              timeout=timeout, latency_budget_us=budget, seed=seed, scheduler=scheduler,
                              storage=optuna_storage, study_name=f"vehicle/{data.name}+{k}")
        wall = time.perf_counter() - t0
        model = restride(rep.models[0], stride)
        if spec.get("symmetric", False):
            _mirror_bounds(model, outputs)
        meta, arrays = model.to_arrays()
        meta["fit"] = {"config_sha256": sha, "map_sha256": msha, "submodel": data.name, "map": k, "kind": "static" if static else "dynamic",
                       "members": data.layout["members"], "inputs": inputs, "outputs": outputs,
                       "torn": [c for c in data.layout["feature_roles"]["torn"] if c in inputs],
                       "dt": data.dt, "config": spec}
        out.parent.mkdir(parents=True, exist_ok=True)
        save_arrays(out, _KIND, meta, arrays)
        sel = to_json_data(rep.to_dict())
        log.info("fit_vehicle: %s map %d (%s) -> %s (score %.3g, %.1f s).", data.name, k, meta["fit"]["kind"],
                 rep.chosen[0].family, rep.chosen[0].score, wall)
        entries.append({"kind": meta["fit"]["kind"], "map_sha256": msha, "config": spec, "inputs": inputs, "outputs": outputs,
                        "model": out.name, "chosen": sel["chosen"][0], "candidates": sel["candidates"],
                        "n_folds": sel["n_folds"], "wall_s": wall})
    first = entries[0]
    return {"members": data.layout["members"], "config": config, "config_sha256": sha, "inputs": first["inputs"],
            "outputs": [c for e in entries for c in e["outputs"]], "dt": data.dt, "scenarios": list(runs),
            "excluded_scenarios": sorted(excluded & set(data.runs)), "model": first["model"], "chosen": first["chosen"],
            "candidates": first["candidates"], "n_folds": first["n_folds"], "maps": entries,
            "latency_budget_us": budget, "wall_s": time.perf_counter() - t_all}


def _mirror_bounds(model: StepMap, outputs: list[str]) -> None:
    """Widen the training range of each output to its mirror image's (a roll range and its negative).

    A bounded output held at a range that is not mirror-invariant breaks the map's exact
    equivariance where the range is hit: a straight run on a symmetric road then rolls.
    """
    perm, sign = mirror_maps(outputs)
    lo, hi = model.y_lo_, model.y_hi_
    mlo = np.where(sign > 0, lo[perm], -hi[perm])
    mhi = np.where(sign > 0, hi[perm], -lo[perm])
    model.y_lo_, model.y_hi_ = np.minimum(lo, mlo), np.maximum(hi, mhi)


def _first_estimator(fams: list[Any]) -> Any:
    f = fams[0]
    return FAMILIES[f]() if isinstance(f, str) and f in FAMILIES else f


def load_fitted(path: str | Path) -> tuple[StepMap, dict[str, Any]]:
    """A model written by :func:`fit_vehicle` and its ``fit`` metadata (columns, config, dt)."""
    meta, _ = load_arrays(path, kind=_KIND)
    if "fit" not in meta:
        raise ModelFileError(f"load_fitted: {str(path)!r} is a StepMap file without fit metadata (not from fit_vehicle).")
    return load_step_map(path), meta["fit"]


def submodel_maps(study_dir: str | Path, submodel: str) -> list[Path]:
    """The fitted map files of one submodel, in cascade order (``<submodel>.npz``, ``<submodel>+1.npz``, ...)."""
    root = Path(study_dir) / "models"
    out, k = [], 0
    while (root / map_file(submodel, k)).is_file():
        out.append(root / map_file(submodel, k))
        k += 1
    return out


def bench_fit_latency(study_dir: str | Path, *, repeats: int = 2000) -> list[dict[str, Any]]:
    """Single-step latency (µs) of each fitted submodel: fast path against the library ``predict`` step.

    Parameters
    ----------
    study_dir : path-like
        Study folder with ``models/*.npz`` from :func:`fit_vehicle` and the training sets.
    repeats : int, default=2000
        Timed calls per path (after 50 warm-up calls).

    Returns
    -------
    rows : list of dict
        One per submodel: ``submodel``, ``family``, ``n_inputs``, ``n_outputs``,
        ``n_features`` (regressor width), ``fast_median_us``, ``fast_p99_us``,
        ``predict_median_us``, ``predict_p99_us`` (the inner model's ``predict`` on one row).
    """
    root = Path(study_dir)
    # one model per training set; other files in models/ (the assembled gsbm.npz) are not step maps
    files = [f for t in sorted((root / "training").glob("*.parquet")) for f in submodel_maps(root, t.stem)]
    if not files:
        raise ValidationError(f"bench_fit_latency: no models in {str(root / 'models')!r}; run fit_vehicle first.")
    from ..surrogates.selection import measure_latency

    rows = []
    for f in files:
        model, fit = load_fitted(f)
        data = load_training(root / "training" / f"{fit['submodel']}.parquet")
        u, y = trajectories(data.runs, fit["inputs"], fit["outputs"])[0]
        ev = model.fast_evaluator()
        ev.reset(u, y)
        u1 = np.ascontiguousarray(u[model.n_initial_])
        fast = measure_latency(lambda ev=ev, u1=u1: ev.step(u1), n=repeats)
        x1 = ev.x[None, :].copy()
        est = model.estimator_
        lib = measure_latency(lambda est=est, x1=x1: est.predict(x1), n=repeats)
        rows.append({"submodel": f.stem, "family": type(est).__name__, "n_inputs": model.n_inputs_,
                     "n_outputs": model.n_outputs_, "n_features": int(ev.x.size),
                     "fast_median_us": fast[0], "fast_p99_us": fast[1],
                     "predict_median_us": lib[0], "predict_p99_us": lib[1]})
    return rows
