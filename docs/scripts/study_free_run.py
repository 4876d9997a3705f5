#!/usr/bin/env python3
"""The free-run feasibility study (docs/free-run-study.md): one submodel's step map, fed back, against horizon.

A finished research study, kept as a script beside its results; it is not part of the
library.  Rerun it on a sampled study (``surrosim sample --out runs/vehicle``)::

    python docs/scripts/study_free_run.py --sample-dir runs/vehicle --out /tmp/free-run

:func:`free_run_study` fits a :class:`~surrosim.surrogates.step_map.StepMap` for one
submodel (by default the {handling, vertical load, tire} block) in several configurations
(levels or increments, outputs only or full state, lag depth, internal step, noise),
runs each in free run over the bundled validation scenarios (the block's external and
coupled inputs from the reference run, its own outputs fed back), and reports |PRE| of
longitudinal velocity, lateral acceleration and yaw rate over the first 1 s, 5 s and the
whole scenario, as JSON and a figure in ``out_dir``.  ``--configs FILE`` reads other
configurations (the second study's) from a JSON object, label -> configuration, whose
``estimator`` and ``static_estimator`` are names of :data:`ESTIMATORS`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import clone

from surrosim._jsonio import read_json, write_json
from surrosim.errors import SurrosimError, ValidationError
from surrosim.evaluate import DEFAULT_FLOORS, pre_series
from surrosim.pipeline.fit import (
    SubmodelData,
    free_run,
    load_training,
    restride,
    submodel_signals,
    trajectories,
    validation_runs,
)
from surrosim.pipeline.mirror import mirror_maps, mirror_run, stack_maps
from surrosim.surrogates import ANN, Kriging, Polynomial, StepMap, Symmetric
from surrosim.vehicle.scenarios import VALIDATION_SCENARIOS

log = logging.getLogger(__name__)
#: Outputs whose |PRE| the study reports.
STUDY_OUTPUTS = ("longitudinal_velocity", "lateral_acceleration", "yaw_rate")
_BASE = {"state": "full", "input_lags": 1, "output_lags": 1, "stride": 10, "target": "increment", "noise": 0.0}
#: The compared configurations: the baseline and one change each.
STUDY_CONFIGS: dict[str, dict[str, Any]] = {
    "baseline (full state, increment, lags 1, stride 10)": _BASE,
    "levels (target next)": {**_BASE, "target": "next"},
    "outputs only": {**_BASE, "state": "outputs"},
    "lag depth 2": {**_BASE, "input_lags": 2, "output_lags": 2},
    "stride 1 (1 ms step)": {**_BASE, "stride": 1},
    "stride 5": {**_BASE, "stride": 5},
    "stride 20": {**_BASE, "stride": 20},
    "noise 0.01 std": {**_BASE, "noise": 0.01},
}


def horizon_errors(truth: np.ndarray, sim: np.ndarray, dt: float, n0: int, horizons: Sequence[float | None],
                   floors: Sequence[float]) -> dict[str, list[float]]:
    """Mean and max |PRE| (%) per column over rows ``n0 .. n0 + h / dt`` (None: to the end).

    ``max|y|`` of PRE is over the whole scenario, floored per output (``floors``, the
    evaluation's :data:`~surrosim.evaluate.DEFAULT_FLOORS`); a divergent (NaN) run counts as inf.
    """
    pre = np.abs(pre_series(truth, np.nan_to_num(sim, nan=np.inf), np.asarray(floors, dtype=float)))
    out: dict[str, list[float]] = {}
    for h in horizons:
        end = pre.shape[0] if h is None else min(pre.shape[0], n0 + int(round(h / dt)))
        seg = pre[n0:end]
        key = "whole" if h is None else f"{h:g}s"
        out[f"mean_{key}"] = [float(v) for v in seg.mean(axis=0)]
        out[f"max_{key}"] = [float(v) for v in seg.max(axis=0)]
    return out


def free_run_study(out_dir: str | Path, *, sample_dir: str | Path, submodel: Sequence[str] = ("handling", "tire",
                   "vertical_load"), configs: dict[str, dict[str, Any]] | None = None,
                   estimator: Any = None, scenarios: Sequence[str] = VALIDATION_SCENARIOS,
                   horizons: Sequence[float | None] = (1.0, 5.0, None), seed: int = 0) -> dict[str, Any]:
    """Fit one submodel's step map per configuration and measure its free-run error against horizon.

    Parameters
    ----------
    out_dir : path-like
        Writes ``free_run_study.json`` and ``free_run_study.png`` here (never commit them).
    sample_dir : path-like
        A ``sample_vehicle`` folder (``training/<submodel>.parquet``).
    submodel : sequence of str, default=("handling", "tire", "vertical_load")
        Members of the submodel studied.
    configs : dict or None, default=None
        Label -> StepMap configuration (``state``, ``input_lags``, ``output_lags``, ``stride``,
        ``target``, ``noise``; optional keys in :func:`_study_one`); None: :data:`STUDY_CONFIGS`.
    estimator : regressor or None, default=None
        Inner family, the same for every configuration; None: ``Polynomial(degree=2)``.
    scenarios : sequence of str, default=VALIDATION_SCENARIOS
        Bundled validation scenarios (never training ones).
    horizons : sequence of float or None, default=(1.0, 5.0, None)
        Seconds from the free run's start; None is the whole scenario.
    seed : int, default=0

    Returns
    -------
    dict
        ``outputs``, ``scenarios``, and per configuration: ``fit_s``, ``n_train_rows``,
        ``n_outputs``, per scenario the :func:`horizon_errors` of :data:`STUDY_OUTPUTS`, and
        ``summary`` (the mean over scenarios).
    """
    out = Path(out_dir)
    files = sorted((Path(sample_dir) / "training").glob("*.parquet"))
    want = tuple(sorted(submodel))
    data = next((d for d in map(load_training, files) if tuple(sorted(d.layout["members"])) == want), None)
    if data is None:
        raise ValidationError(f"free_run_study: no training set in {str(sample_dir)!r} has members {list(want)}.")
    val = validation_runs(data, scenarios)
    configs = STUDY_CONFIGS if configs is None else configs
    est = Polynomial(degree=2) if estimator is None else estimator
    result: dict[str, Any] = {"submodel": data.name, "members": list(want), "outputs": list(STUDY_OUTPUTS),
                              "scenarios": list(scenarios), "train_scenarios": list(data.runs), "configs": {}}
    floors = [DEFAULT_FLOORS.get(c, 0.0) for c in STUDY_OUTPUTS]
    for label, cfg in configs.items():
        result["configs"][label] = _study_one(data, val, cfg, est, horizons, floors, seed)
        log.info("free_run_study: %s: whole-run mean |PRE| %s (fit %.1f s)", label,
                 result["configs"][label]["summary"].get("mean_whole"), result["configs"][label]["fit_s"])
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "free_run_study.json", result)
    _figure(result, horizons, out / "free_run_study.png")
    return result


def _columns(data: SubmodelData, cfg: dict[str, Any]) -> tuple[list[str], list[str]]:
    """Inputs and fed-back outputs: ``cfg["inputs"]`` / ``cfg["outputs"]`` if given, else :func:`submodel_signals`."""
    inputs, outputs = submodel_signals(data, cfg)
    inputs = list(cfg.get("inputs", inputs))
    outputs = list(cfg.get("outputs", outputs))
    have = set(next(iter(data.runs.values())))
    missing = [c for c in inputs + outputs + list(cfg.get("static", ())) if c not in have]
    if missing:
        raise ValidationError(f"free_run_study: columns {missing} are not in submodel {data.name!r} "
                              f"(expected columns of its training set).")
    return inputs, outputs


def _study_one(data: SubmodelData, val: dict[str, dict[str, np.ndarray]], cfg: dict[str, Any], est: Any,
               horizons: Sequence[float | None], floors: Sequence[float], seed: int) -> dict[str, Any]:
    """Fit, free-run and score one configuration.

    Besides the StepMap parameters, ``cfg`` may hold ``inputs`` / ``outputs`` (explicit
    input and fed-back columns), ``estimator`` (this configuration's inner family),
    ``train_exclude`` (training scenarios left out of the fit), ``mirror`` (add each training
    scenario's left-right mirror image, :func:`mirror_run`), ``symmetric`` (wrap the step map's
    and the static map's family in :class:`~surrosim.surrogates.Symmetric`; integer lags only), ``static`` (columns not fed
    back but computed by a static, non-autoregressive map ``g(u(t), y_fb(t))`` from the
    current inputs and the free-run fed-back outputs) and ``static_estimator`` (its family;
    default the configuration's estimator).  A reported output neither fed back nor static
    scores NaN.
    """
    inputs, outputs = _columns(data, cfg)
    static = list(cfg.get("static", ()))
    runs = {n: r for n, r in data.runs.items() if n not in set(cfg.get("train_exclude", ()))}
    if cfg.get("mirror", False):
        runs = {**runs, **{f"{n}~mirror": mirror_run(r) for n, r in runs.items()}}
    k = int(cfg["stride"])
    trajs = trajectories(runs, inputs, outputs, decimate=k)
    inner = cfg.get("estimator", est)
    static_inner = cfg.get("static_estimator", inner)
    if cfg.get("symmetric", False):
        n_in = int(cfg["input_lags"]) + 1
        n_out = int(cfg["output_lags"])
        ui, yo = mirror_maps(inputs), mirror_maps(outputs)
        inner = Symmetric(inner, *stack_maps([ui] * n_in + [yo] * n_out), *yo, random_state=seed)
        static_inner = Symmetric(static_inner, *stack_maps([ui, yo]), *mirror_maps(static), random_state=seed)
    sm = StepMap(inner, input_lags=cfg["input_lags"], output_lags=cfg["output_lags"], target=cfg["target"],
                 noise=float(cfg["noise"]), random_state=seed)
    t0 = time.perf_counter()
    sm.fit([u for u, _ in trajs], [y for _, y in trajs])
    g = None
    if static:
        rows = trajectories(runs, inputs + outputs, static, decimate=k)
        g = clone(static_inner)
        if "random_state" in g.get_params(deep=False):
            g.set_params(random_state=seed)
        g.fit(np.vstack([x for x, _ in rows]), np.vstack([y for _, y in rows]))
    fit_s = time.perf_counter() - t0
    model = restride(sm, k)
    sims = free_run(model, val, inputs, outputs)
    per = {}
    for (name, run), s in zip(val.items(), sims, strict=True):
        cols = dict(zip(outputs, s.T, strict=True))
        if g is not None:
            ok = np.all(np.isfinite(s), axis=1)
            x = np.column_stack([np.column_stack([run[c] for c in inputs]), s])
            ys = np.full((s.shape[0], len(static)), np.nan)
            if ok.any():
                ys[ok] = np.asarray(g.predict(x[ok]), dtype=float).reshape(-1, len(static))
            cols.update(zip(static, ys.T, strict=True))
        truth = np.column_stack([run[c] for c in STUDY_OUTPUTS])
        sim = np.column_stack([cols.get(c, np.full(s.shape[0], np.nan)) for c in STUDY_OUTPUTS])
        per[name] = horizon_errors(truth, sim, data.dt, model.n_initial_, horizons, floors)
    summary = {key: [float(np.mean([per[n][key][j] for n in per])) for j in range(len(STUDY_OUTPUTS))]
               for key in next(iter(per.values()))}
    doc = {kk: (str(v) if kk in ("estimator", "static_estimator") else v) for kk, v in cfg.items()}
    return {"config": doc, "fit_s": fit_s, "n_outputs": len(outputs), "n_inputs": len(inputs),
            "inputs": inputs, "outputs": outputs, "static": static,
            "n_train_rows": int(sum(u.shape[0] for u, _ in trajs)), "scenarios": per, "summary": summary}


def _figure(result: dict[str, Any], horizons: Sequence[float | None], path: Path) -> None:
    """Mean |PRE| against horizon, one panel per output, one line per configuration (log scale)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    keys = [f"mean_{'whole' if h is None else f'{h:g}s'}" for h in horizons]
    ticks = ["whole" if h is None else f"{h:g} s" for h in horizons]
    fig, axes = plt.subplots(1, len(result["outputs"]), figsize=(4.2 * len(result["outputs"]), 3.6),
                             constrained_layout=True)
    for j, (ax, name) in enumerate(zip(np.atleast_1d(axes), result["outputs"], strict=True)):
        for label, r in result["configs"].items():
            ys = [min(r["summary"][k][j], 1e4) for k in keys]
            ax.plot(range(len(keys)), ys, marker="o", label=label)
        ax.set_xticks(range(len(keys)), ticks)
        ax.set_yscale("log")
        ax.set_title(f"{name}: mean |PRE| (%)", fontsize=9)
        ax.set_xlabel("horizon")
    np.atleast_1d(axes)[0].legend(fontsize=6)
    fig.suptitle(f"Free run of {'/'.join(result['members'])} over the validation scenarios", fontsize=10)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


#: Inner families the command line and ``--configs`` name (those of docs/free-run-study.md).
ESTIMATORS: dict[str, Callable[[], Any]] = {
    "quadratic": lambda: Polynomial(degree=2),
    "linear": lambda: Polynomial(degree=1, alpha=1e-6),
    "ann": lambda: ANN(hidden_layer_sizes=(32, 32), max_iter=200),
    "kriging": lambda: Kriging(max_points=300, kernel="rbf"),
}


def _estimator(name: Any, where: str) -> Any:
    if not isinstance(name, str) or name not in ESTIMATORS:
        raise ValidationError(f"{where} = {name!r}, expected one of {sorted(ESTIMATORS)}.")
    return ESTIMATORS[name]()


def read_configs(path: str | Path) -> dict[str, dict[str, Any]]:
    """Configurations from a JSON object ``{label: configuration}``; estimators by :data:`ESTIMATORS` name."""
    doc = read_json(path, "configurations file")
    if not isinstance(doc, dict) or not doc or not all(isinstance(v, dict) for v in doc.values()):
        raise ValidationError(f"configurations file {str(path)!r}: expected a non-empty JSON object of "
                              "label -> configuration object.")
    out = {}
    for label, cfg in doc.items():
        cfg = dict(cfg)
        for key in ("estimator", "static_estimator"):
            if key in cfg:
                cfg[key] = _estimator(cfg[key], f"configurations file {str(path)!r}: {label!r}.{key}")
        out[label] = cfg
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: run the study and print where its JSON and figure went."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sample-dir", required=True, type=Path,
                    help="a sampled study (surrosim sample --out DIR): reads DIR/training/*.parquet")
    ap.add_argument("--out", required=True, type=Path, help="folder for free_run_study.json and .png")
    ap.add_argument("--submodel", nargs="+", default=["handling", "tire", "vertical_load"],
                    help="members of the submodel studied (default: handling tire vertical_load)")
    ap.add_argument("--estimator", default="quadratic", choices=sorted(ESTIMATORS),
                    help="inner family of every configuration (default: quadratic)")
    ap.add_argument("--configs", type=Path, default=None,
                    help="JSON object label -> configuration (default: the first study's STUDY_CONFIGS)")
    ap.add_argument("--scenario", action="append", default=None,
                    help=f"bundled validation scenario, repeatable (default: all of {list(VALIDATION_SCENARIOS)})")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        configs = read_configs(args.configs) if args.configs is not None else None
        free_run_study(args.out, sample_dir=args.sample_dir, submodel=args.submodel, configs=configs,
                       estimator=_estimator(args.estimator, "--estimator"),
                       scenarios=tuple(args.scenario or VALIDATION_SCENARIOS), seed=args.seed)
    except SurrosimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'free_run_study.json'} and {args.out / 'free_run_study.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
