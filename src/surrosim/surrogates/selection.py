"""Model selection: grouped K-fold CV among the five families, Optuna search, latency budget.

Rows of one scenario (1 ms apart, near-duplicates) always fall in the same fold, so the CV
error is the error on unseen scenarios.  Each family gets one seeded Optuna (TPE) study over
its hyperparameters; every trial is a candidate with its CV RMSE, R², |PRE|, fit time and
fast-path single-sample latency.  Without a latency budget the choice is deterministic for
a seed (``n_trials`` budget); a ``timeout`` or a latency budget make it depend on timing.

Given a Dask ``scheduler``, each trial's folds are fitted as tasks on the cluster and the
families' studies run side by side (each still sequential, so the trials and their parameters
equal the local run's, and the scores to rounding: a fit that stops at its iteration limit,
an ANN's lbfgs, can end elsewhere from a worker's last-bit rounding, and a free-run score
compounds that; up to 5e-2 relative measured on the vehicle's quick fit).  Given an Optuna ``storage``, the studies live there under names
derived from what they search, shared by every process running the same selection
(:mod:`surrosim.surrogates.studies`).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import optuna
from sklearn.base import clone
from sklearn.model_selection import GroupKFold

from .. import __version__
from .._checks import as_2d, check_finite
from .._pre import pre
from .._timing import latency, time_calls
from ..errors import ValidationError
from ..sampling.parallel import dask_client, run_tasks
from ._base import Surrogate
from .polynomial import Polynomial
from .registry import FAMILIES, FAMILY_NAMES, REGISTRY
from .residual import Residual
from .step_map import StepMap, _lags
from .studies import (
    SAMPLERS,
    candidate_params,
    describe,
    fingerprint,
    make_sampler,
    open_storage,
    run_study,
)
from .studies import study_name as _name_of
from .symmetric import Symmetric

__all__ = ["select", "select_step_map", "SelectionReport", "Candidate", "grouped_folds",
           "percentage_relative_error", "measure_latency", "FAMILY_NAMES"]

log = logging.getLogger(__name__)


def percentage_relative_error(y: np.ndarray, y_hat: np.ndarray, floor: float = 1e-9) -> np.ndarray:
    """PRE = (y - ŷ) / max|y| × 100 per column (paper eq. 1); ``max|y|`` is floored at ``floor``.

    Parameters
    ----------
    y, y_hat : ndarray of shape (n, n_outputs)
    floor : float, default=1e-9
        Smallest denominator, in the output's units: an output that stays at 0 gives
        ``(y - ŷ) / floor`` instead of a division by zero.

    Notes
    -----
    The formula is :func:`surrosim._pre.pre`, shared with ``surrosim.evaluate.pre_series``.
    """
    return pre(y, y_hat, floor)


def grouped_folds(groups: Any, cv: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(train, test)`` row indices of shuffled GroupKFold: no group is in both halves.

    ``cv`` is capped at the number of distinct groups (at least 2 are needed).
    """
    groups = np.asarray(groups)
    n_groups = np.unique(groups).size
    if n_groups < 2:
        raise ValidationError(f"grouped_folds: groups has {n_groups} distinct value(s); cross-validation needs >= 2 scenarios.")
    k = min(int(cv), n_groups)
    if k < 2:
        raise ValidationError(f"grouped_folds: cv = {cv!r} must be >= 2.")
    return list(GroupKFold(k, shuffle=True, random_state=seed).split(np.zeros(groups.size), groups=groups))


def measure_latency(call: Callable[[], Any], n: int = 1000, warmup: int = 50) -> tuple[float, float]:
    """Median and p99 (µs) of ``call()`` timed one by one after ``warmup`` calls (JIT, caches).

    The one timer of every benchmark (``surrosim.evaluate.time_calls``), both from the same calls.
    """
    t = latency(time_calls(call, n=n, warmup=warmup))
    return t.median_us, t.p99_us


@dataclass(frozen=True)
class Candidate:
    """One Optuna trial of one family: its parameters and cross-validated scores.

    ``rmse``, ``r2``, ``mean_abs_pre`` and ``max_abs_pre`` (%) are per output (of ``outputs``);
    ``score`` is the mean over those outputs of RMSE / std(y), the quantity minimised (free
    run for step maps, whose ``one_step_score`` is the same on one-step predictions).
    ``fit_time_s`` is the mean per fold; latencies are of the fast single-sample (or
    single-step) evaluator of the first fold's model.  ``error`` says why a trial failed.
    """

    family: str
    trial: int
    params: dict
    outputs: tuple[int, ...]
    score: float
    rmse: tuple[float, ...] = ()
    r2: tuple[float, ...] = ()
    mean_abs_pre: tuple[float, ...] = ()
    max_abs_pre: tuple[float, ...] = ()
    fit_time_s: float = math.nan
    latency_median_us: float = math.nan
    latency_p99_us: float = math.nan
    one_step_score: float | None = None
    error: str | None = None


@dataclass(frozen=True)
class SelectionReport:
    """Every candidate, the choice per output group, and the chosen models refitted on all data.

    ``chosen[i]`` covers the outputs ``chosen[i].outputs``; ``models[i]`` is its refit model
    (for ``select`` fitted on those columns of ``y`` only, for step maps a ``StepMap``).
    """

    candidates: tuple[Candidate, ...]
    chosen: tuple[Candidate, ...]
    models: tuple[Any, ...]
    n_folds: int
    latency_budget_us: float | None = None
    latency_weight: float = 0.0
    n_outputs: int = 1
    folds: tuple[tuple[np.ndarray, np.ndarray], ...] = field(default=(), repr=False)

    def best_by_family(self, outputs: tuple[int, ...] | None = None) -> dict[str, Candidate]:
        """Lowest-score candidate of each family (for the given outputs, default the first group)."""
        outputs = self.chosen[0].outputs if outputs is None else tuple(outputs)
        best: dict[str, Candidate] = {}
        for c in self.candidates:
            if c.outputs == outputs and (c.family not in best or c.score < best[c.family].score):
                best[c.family] = c
        return best

    def predict(self, X) -> np.ndarray:
        """Predictions of the chosen static models, columns in output order, shape (n, n_outputs)."""
        X = np.asarray(X, dtype=float)
        out = np.empty((X.shape[0], self.n_outputs))
        for c, m in zip(self.chosen, self.models, strict=True):
            out[:, list(c.outputs)] = np.asarray(m.predict(X)).reshape(X.shape[0], len(c.outputs))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary: chosen families and every candidate's scores."""
        def row(c: Candidate) -> dict[str, Any]:
            d = {k: getattr(c, k) for k in Candidate.__dataclass_fields__}
            d["params"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in c.params.items()}
            return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
        return {"n_folds": self.n_folds, "latency_budget_us": self.latency_budget_us,
                "latency_weight": self.latency_weight, "chosen": [row(c) for c in self.chosen],
                "candidates": [row(c) for c in self.candidates]}


# -- search spaces ---------------------------------------------------------------------------
def _suggest(family: str, trial: optuna.Trial, n_train: int, n_features: int) -> dict[str, Any]:
    """Hyperparameters of one trial (the registry's search space); trial 0 keeps the family's own automatic choices."""
    entry = REGISTRY.get(family)
    if entry is None:
        return {}
    if trial.number == 0:
        return dict(entry.first_trial)
    return entry.space(trial, n_train, n_features) if entry.space is not None else {}


def _bases(who: str, families: Sequence[Any]) -> list[tuple[str, Any]]:
    """(name, base estimator) per entry: a family name, a family instance or any regressor."""
    out = []
    for f in families:
        if isinstance(f, str):
            if f not in FAMILIES:
                raise ValidationError(f"{who}: family {f!r} is not one of {list(FAMILIES)}.")
            out.append((f, FAMILIES[f]()))
        elif hasattr(f, "fit") and hasattr(f, "get_params"):
            name = getattr(f, "family", "") or type(f).__name__
            taken = {n for n, _ in out}
            out.append((name if name not in taken else f"{name}#{len(out)}", f))
        else:
            raise ValidationError(f"{who}: families entry {f!r} is neither a family name nor an estimator.")
    if len({n for n, _ in out}) != len(out):
        raise ValidationError(f"{who}: families {[n for n, _ in out]} name one family twice.")
    return out


def _fixed(base: Any) -> dict[str, Any]:
    """Parameters the caller set away from the class defaults: they are not searched."""
    if isinstance(base, Symmetric):   # the mirror maps are structure, not hyperparameters
        return {f"estimator__{k}": v for k, v in _fixed(base.estimator).items()}
    if isinstance(base, Residual):    # the members are named by the family; their own settings recorded
        return {**{f"base__{k}": v for k, v in _fixed(base.base).items()},
                **{f"correction__{k}": v for k, v in _fixed(base.correction).items()}, "max_rows": base.max_rows}
    if not isinstance(base, Surrogate):
        return base.get_params()
    defaults = type(base)().get_params()
    return {k: v for k, v in base.get_params().items() if k not in defaults or defaults[k] != v}


def _metrics(y: np.ndarray, yhat: np.ndarray, std: np.ndarray, pres: list[np.ndarray]) -> dict[str, Any]:
    err = yhat - y
    if not np.all(np.isfinite(err)):
        return {"score": math.inf}
    rmse = np.sqrt(np.mean(err ** 2, axis=0))
    sst = np.sum((y - y.mean(axis=0)) ** 2, axis=0)
    r2 = 1.0 - np.sum(err ** 2, axis=0) / np.where(sst > 0, sst, 1.0)
    pre = np.abs(np.vstack(pres))
    return {"score": float(np.mean(rmse / std)), "rmse": tuple(map(float, rmse)), "r2": tuple(map(float, r2)),
            "mean_abs_pre": tuple(map(float, pre.mean(axis=0))), "max_abs_pre": tuple(map(float, pre.max(axis=0)))}


def _search(who, bases, n_trials, timeout, seed, outputs, n_train, n_features,
            evaluate: Callable[[Any], dict[str, Any]], *, sampler: str = "tpe", storage: Any = None,
            name: str | None = None, digest: str = "", side_by_side: bool = False) -> list[Candidate]:
    """One seeded study per family; ``evaluate(estimator)`` returns a candidate's fields.

    ``storage`` (an Optuna storage or None) holds the studies, each named from ``name``, the
    family, its seed and a fingerprint of ``digest`` (what is searched) and the family;
    ``side_by_side`` runs the families' studies in threads (their folds go to a cluster).
    """
    prefix = name or who

    def family_study(k: int, fam: str, base: Any) -> list[Candidate]:
        fixed = _fixed(base)
        wrapped = isinstance(base, Symmetric)
        inner = base.estimator if wrapped else base
        searchable = isinstance(inner, Surrogate)
        pre = "estimator__" if wrapped else ""

        def suggest(trial: Any) -> dict[str, Any]:
            params = _suggest(inner.family, trial, n_train, n_features) if searchable else {}
            return {pre + p: v for p, v in params.items() if pre + p not in fixed}

        def objective(trial: optuna.Trial) -> dict[str, Any]:
            est = clone(base).set_params(**suggest(trial))
            try:
                return evaluate(est)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                log.info("%s: %s trial %d failed: %s", who, fam, trial.number, exc)
                return {"score": math.inf, "error": f"{type(exc).__name__}: {exc}"}

        key = fingerprint(__version__, digest, fam, describe(base), seed + k, sampler, n_train, n_features)
        done = run_study(who, objective, sampler=make_sampler(sampler, seed + k, who),
                         n_trials=n_trials if searchable else 1, timeout=timeout, storage=storage,
                         name=_name_of(prefix, fam, seed + k, key))
        return [Candidate(family=fam, trial=t.number, params={**fixed, **candidate_params(suggest, t)},
                          outputs=outputs, **fields) for t, fields in done]

    old = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        if side_by_side and len(bases) > 1:
            with ThreadPoolExecutor(max_workers=len(bases), thread_name_prefix=who) as pool:
                runs = [pool.submit(family_study, k, fam, base) for k, (fam, base) in enumerate(bases)]
                per_family = [r.result() for r in runs]
        else:
            per_family = [family_study(k, fam, base) for k, (fam, base) in enumerate(bases)]
    finally:
        optuna.logging.set_verbosity(old)
    return [c for cands in per_family for c in cands]


#: Scores closer than this (absolute, or relative to the best) are equal for the choice.
SCORE_TIE = 1e-12


def _choose(who: str, cands: list[Candidate], budget: float | None, weight: float) -> Candidate:
    """Lowest score (x (1 + weight x latency / budget) with a budget) among feasible candidates.

    Ties within :data:`SCORE_TIE` go to the first candidate in order, so the choice does not
    depend on rounding or on measured latency noise between equally exact fits.
    """
    ok = [c for c in cands if math.isfinite(c.score) and (budget is None or c.latency_median_us <= budget)]
    if not ok:
        fastest = min((c.latency_median_us for c in cands if math.isfinite(c.score)), default=math.nan)
        raise ValidationError(f"{who}: no candidate for outputs {cands[0].outputs} is finite and within the latency "
                              f"budget {budget} µs (fastest finite candidate: {fastest:.3g} µs); raise the budget.")
    if budget is None:
        key = [c.score for c in ok]
    else:
        key = [c.score * (1.0 + weight * c.latency_median_us / budget) for c in ok]
    # scores within rounding of the best are a tie, taken by candidate order (families as
    # given, then trial): two exact fits differ at 1e-15 by the BLAS kernel, not by merit
    best = min(key)
    return next(c for c, k in zip(ok, key, strict=True) if k <= best + max(SCORE_TIE, SCORE_TIE * abs(best)))


def _static_latency(m: Any, x1: np.ndarray) -> tuple[float, float]:
    """Latency of the fast evaluator, or of a library ``predict`` on one row if there is none."""
    if hasattr(m, "fast_evaluator"):
        ev = m.fast_evaluator()
        return measure_latency(lambda: ev(x1))
    return measure_latency(lambda: m.predict(x1[None, :]), n=200, warmup=5)


def _check_common(who, cv, n_trials, timeout, budget, weight, sampler="tpe") -> None:
    if n_trials is not None and int(n_trials) < 1:
        raise ValidationError(f"{who}: n_trials = {n_trials!r} must be >= 1.")
    if n_trials is None and timeout is None:
        raise ValidationError(f"{who}: give n_trials or timeout (a budget of trials or seconds per study).")
    if budget is not None and not budget > 0:
        raise ValidationError(f"{who}: latency_budget_us = {budget!r} must be > 0 µs.")
    if not weight >= 0:
        raise ValidationError(f"{who}: latency_weight = {weight!r} must be >= 0.")
    if sampler not in SAMPLERS:
        raise ValidationError(f"{who}: sampler = {sampler!r} is not one of {list(SAMPLERS)}.")


def _static_fold(task: tuple) -> dict[str, Any]:
    """Fit one fold of :func:`select` and predict its held-out rows (a task: module level, picklable)."""
    est, data, tr, te, seed, timed = task
    X, fit_y = data
    m = clone(est)
    if "random_state" in m.get_params(deep=False):
        m.set_params(random_state=seed)
    t0 = time.perf_counter()
    m.fit(X[tr], fit_y[tr])
    fit_s = time.perf_counter() - t0
    pred = np.asarray(m.predict(X[te])).reshape(len(te), -1)
    lat = _static_latency(m, np.ascontiguousarray(X[te[0]])) if timed else (math.nan, math.nan)
    return {"pred": pred, "fit_s": fit_s, "lat": lat}


def _step_map_fold(task: tuple) -> dict[str, Any]:
    """Fit one fold of :func:`select_step_map`; free-run and one-step predictions of its held-out
    trajectories from row ``n0`` on (a task: module level, picklable)."""
    template, est, data, tr, te, seed, timed = task
    us, ys = data
    sm = clone(template).set_params(estimator=est, random_state=seed)
    t0 = time.perf_counter()
    sm.fit([us[j] for j in tr], [ys[j] for j in tr])
    fit_s = time.perf_counter() - t0
    n0 = sm.n_initial_
    sims = sm.simulate([us[j] for j in te], [ys[j][:n0] for j in te])
    preds = sm.predict([us[j] for j in te], [ys[j] for j in te])
    lat = (math.nan, math.nan)
    if timed and hasattr(sm.estimator_, "fast_spec"):
        ev = sm.fast_evaluator()
        u0, y0 = us[te[0]], ys[te[0]]
        ev.reset(u0, y0)
        u1 = np.ascontiguousarray(u0[n0])
        lat = measure_latency(lambda: ev.step(u1))
    return {"n0": n0, "free": [s[n0:] for s in sims], "one": [p[n0:] for p in preds], "fit_s": fit_s, "lat": lat}


def _folds_of(func: Callable[[tuple], dict[str, Any]], tasks: list[tuple], client: Any) -> list[dict[str, Any]]:
    """Every fold's result, in fold order: in this process, or as tasks on the Dask cluster."""
    if client is None:
        return [func(t) for t in tasks]
    return run_tasks(func, tasks, scheduler=client)


def _shared(client: Any, data: Any) -> Any:
    """``data`` itself, or (on a cluster) a future of it scattered once, for every fold task."""
    if client is None:
        return data
    [future] = client.scatter([data], hash=False)
    return future


def select(X, y, groups, *, families: Sequence[Any] = FAMILY_NAMES, cv: int = 5, n_trials: int | None = 8,
           timeout: float | None = None, latency_budget_us: float | None = None, latency_weight: float = 0.0,
           per_output: bool = True, seed: int = 0, scheduler: Any = None, storage: Any = None,
           study_name: str | None = None, sampler: str = "tpe") -> SelectionReport:
    """Choose a family and its hyperparameters by cross-validation grouped by scenario.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
    y : array-like of shape (n_samples,) or (n_samples, n_outputs)
    groups : array-like of shape (n_samples,)
        Scenario of each row; a scenario is never split between training and test folds.
    families : sequence of str or estimator, default=FAMILY_NAMES
        Family names, family instances (parameters set away from the defaults stay fixed,
        the rest are searched) or any regressor (evaluated once, not searched).
    cv : int, default=5
        Folds (capped at the number of scenarios).
    n_trials : int or None, default=8
        Trials per study (family x output group); trial 0 uses the family's own automatic
        choices (GCV, likelihood, LOO).
    timeout : float or None, default=None
        Seconds per study (Optuna ``timeout``); the trial count then depends on speed.
    latency_budget_us : float or None, default=None
        Candidates whose median single-sample fast-path latency (µs) exceeds it are excluded.
    latency_weight : float, default=0.0
        With a budget, minimise ``score * (1 + latency_weight * latency / budget)``.
    per_output : bool, default=True
        One study and one choice per output; False: one model for all outputs (score averaged).
    seed : int, default=0
        Seeds the folds, the samplers and every fit.
    scheduler : str or distributed.Client or None, default=None
        A Dask scheduler address (``"tcp://host:8786"``) or ``Client``: every trial's folds are
        fitted as tasks there and the families' studies run side by side; the candidates equal
        the local run's, their scores to rounding (see the module notes; latencies are measured
        on the workers).
    storage : str or optuna.storages.BaseStorage or None, default=None
        Where the Optuna studies live: None (in memory), a journal file
        (``"journal:///shared/trials.log"`` or a plain path) or a database URL
        (``"sqlite:///trials.db"``). Processes running the same selection share its trials; see
        :mod:`surrosim.surrogates.studies` for the budget and what a rerun reuses.
    study_name : str or None, default=None
        Prefix of the studies' names in ``storage`` (default ``"select"``); the rest is the
        family, its seed and a fingerprint of the data, folds, family and settings.
    sampler : {"tpe", "random"}, default="tpe"
        Seeded TPE (each trial guided by the earlier ones: with one process and a fresh storage
        the trials equal the in-memory run's), or random search whose trial ``k`` follows from
        the seed and ``k`` alone (the same trials however many processes share the study).

    Returns
    -------
    SelectionReport
    """
    who = "select"
    _check_common(who, cv, n_trials, timeout, latency_budget_us, latency_weight, sampler)
    X = check_finite(who, "X", as_2d(who, "X", X))
    Y = check_finite(who, "y", as_2d(who, "y", y))
    groups = np.asarray(groups)
    if groups.shape != (X.shape[0],) or Y.shape[0] != X.shape[0]:
        raise ValidationError(f"{who}: X has {X.shape[0]} rows, y {Y.shape[0]} and groups shape {groups.shape}; expected ({X.shape[0]},) each.")
    folds = grouped_folds(groups, cv, seed)
    bases = _bases(who, families)
    std = Y.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    targets = [(k,) for k in range(Y.shape[1])] if per_output else [tuple(range(Y.shape[1]))]
    n_train = min(len(tr) for tr, _ in folds)
    store = open_storage(storage, f"{who}: storage")
    chosen, models, cands_all = [], [], []
    with dask_client(scheduler, f"{who}: scheduler") if scheduler is not None else nullcontext() as client:
        for outs in targets:
            Yt = Y[:, list(outs)]
            fit_y = Yt[:, 0] if len(outs) == 1 else Yt
            data = _shared(client, (X, fit_y))

            def evaluate(est, Yt=Yt, outs=outs, data=data):
                tasks = [(est, data, tr, te, seed, i == 0) for i, (tr, te) in enumerate(folds)]
                res = _folds_of(_static_fold, tasks, client)
                oof = np.empty_like(Yt)
                for (_, te), r in zip(folds, res, strict=True):
                    oof[te] = r["pred"]
                fields = _metrics(Yt, oof, std[list(outs)], [percentage_relative_error(Yt, oof)])
                return {**fields, "fit_time_s": float(np.mean([r["fit_s"] for r in res])),
                        "latency_median_us": res[0]["lat"][0], "latency_p99_us": res[0]["lat"][1]}

            digest = fingerprint(who, X, Yt, groups, folds, outs, per_output)
            cands = _search(who, bases, n_trials, timeout, seed, outs, n_train, X.shape[1], evaluate, sampler=sampler,
                            storage=store, name=study_name, digest=digest, side_by_side=client is not None)
            best = _choose(who, cands, latency_budget_us, latency_weight)
            base = dict(bases)[best.family]
            model = clone(base).set_params(**{k: v for k, v in best.params.items() if k in base.get_params()})
            if "random_state" in model.get_params(deep=False):
                model.set_params(random_state=seed)
            models.append(model.fit(X, fit_y))
            chosen.append(best)
            cands_all += cands
    return SelectionReport(tuple(cands_all), tuple(chosen), tuple(models), len(folds), latency_budget_us,
                           latency_weight, Y.shape[1], tuple(folds))


def select_step_map(trajectories: Sequence[tuple[Any, Any]], groups: Any = None, *, step_map: StepMap | None = None,
                    families: Sequence[Any] = FAMILY_NAMES, cv: int = 5, n_trials: int | None = 8,
                    timeout: float | None = None, latency_budget_us: float | None = None,
                    latency_weight: float = 0.0, seed: int = 0, scheduler: Any = None, storage: Any = None,
                    study_name: str | None = None, sampler: str = "tpe",
                    pre_floor: Any = 1e-9) -> SelectionReport:
    """Choose the inner family of a step map by free-run error on held-out scenarios.

    Parameters
    ----------
    trajectories : sequence of (inputs (T_s, n_u), outputs (T_s, n_y))
    groups : array-like of shape (n_trajectories,) or None, default=None
        Scenario label of each trajectory (None: each is its own); folds split over groups.
    step_map : StepMap or None, default=None
        Template (lags, target, stride, noise, refinement); its ``estimator`` is replaced by
        each candidate. None: ``StepMap(Polynomial())`` defaults.
    families, cv, n_trials, timeout, latency_budget_us, latency_weight, seed
        As in :func:`select`; one joint choice for all outputs (they feed each other back).
        Latency is that of one ``StepMapEvaluator.step``.
    scheduler, storage, study_name, sampler
        As in :func:`select` (default ``study_name``: ``"select_step_map"``); on a cluster each
        fold fits, free-runs and one-step predicts its held-out trajectories in one task.
    pre_floor : float or array-like of shape (n_outputs,), default=1e-9
        Floor of the candidates' ``mean_abs_pre`` / ``max_abs_pre`` denominators (output
        units, > 0), as :func:`percentage_relative_error`'s, per held-out trajectory.

    Returns
    -------
    SelectionReport
        ``score`` is the free-run normalised RMSE over held-out rows ``>= n_initial_``
        (inf if a free run diverges); ``one_step_score`` the same for one-step predictions.
    """
    who = "select_step_map"
    _check_common(who, cv, n_trials, timeout, latency_budget_us, latency_weight, sampler)
    if len(trajectories) < 2:
        raise ValidationError(f"{who}: {len(trajectories)} trajectories given; free-run CV needs >= 2.")
    us = [check_finite(who, f"trajectories[{i}][0]", as_2d(who, "inputs", t[0])) for i, t in enumerate(trajectories)]
    ys = [check_finite(who, f"trajectories[{i}][1]", as_2d(who, "outputs", t[1])) for i, t in enumerate(trajectories)]
    groups = np.arange(len(us)) if groups is None else np.asarray(groups)
    if groups.shape != (len(us),):
        raise ValidationError(f"{who}: groups has shape {groups.shape}, expected ({len(us)},) (one label per trajectory).")
    folds = grouped_folds(groups, cv, seed)
    template = StepMap(Polynomial()) if step_map is None else step_map
    try:
        given = np.asarray(pre_floor, dtype=float)
    except (TypeError, ValueError):
        given = None
    ok = given is not None and not isinstance(pre_floor, bool) and given.ndim <= 1 and given.size in (1, ys[0].shape[1])
    floor = np.broadcast_to(given, (ys[0].shape[1],)) if ok else None
    if floor is None or not np.all(np.isfinite(floor) & (floor > 0)):
        raise ValidationError(f"{who}: pre_floor = {pre_floor!r}, expected a float > 0 or {ys[0].shape[1]} of them "
                              f"(one per output).")
    Yall = np.vstack(ys)
    std = Yall.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    n_y = Yall.shape[1]
    n_rows = sum(y.shape[0] for y in ys) * (len(folds) - 1) // len(folds)
    n_feat = (len(_lags(who, "input_lags", template.input_lags, 0)) * us[0].shape[1]
              + len(_lags(who, "output_lags", template.output_lags, 1)) * n_y)
    bases = _bases(who, families)
    store = open_storage(storage, f"{who}: storage")
    with dask_client(scheduler, f"{who}: scheduler") if scheduler is not None else nullcontext() as client:
        data = _shared(client, (us, ys))

        def evaluate(est):
            tasks = [(template, est, data, tr, te, seed, i == 0) for i, (tr, te) in enumerate(folds)]
            free, one, truth, pres = [], [], [], []
            res = _folds_of(_step_map_fold, tasks, client)
            for (_, te), r in zip(folds, res, strict=True):
                n0 = r["n0"]
                for j, s, p in zip(te, r["free"], r["one"], strict=True):
                    free.append(s)
                    one.append(p)
                    truth.append(ys[j][n0:])
                    pres.append(percentage_relative_error(ys[j][n0:], np.nan_to_num(s, nan=np.inf), floor))
            Yt = np.vstack(truth)
            fields = _metrics(Yt, np.vstack(free), std, pres)
            fields["one_step_score"] = _metrics(Yt, np.vstack(one), std, [np.zeros((1, n_y))])["score"]
            return {**fields, "fit_time_s": float(np.mean([r["fit_s"] for r in res])),
                    "latency_median_us": res[0]["lat"][0], "latency_p99_us": res[0]["lat"][1]}

        digest = fingerprint(who, us, ys, groups, folds, describe(template), floor)
        cands = _search(who, bases, n_trials, timeout, seed, tuple(range(n_y)), n_rows, n_feat, evaluate,
                        sampler=sampler, storage=store, name=study_name, digest=digest, side_by_side=client is not None)
    best = _choose(who, cands, latency_budget_us, latency_weight)
    base = dict(_bases(who, families))[best.family]
    inner = clone(base).set_params(**{k: v for k, v in best.params.items() if k in base.get_params(deep=True)})
    model = clone(template).set_params(estimator=inner, random_state=seed).fit(us, ys)
    return SelectionReport(tuple(cands), (best,), (model,), len(folds), latency_budget_us, latency_weight,
                           n_y, tuple(folds))
