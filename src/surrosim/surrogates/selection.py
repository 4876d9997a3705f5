"""Model selection: grouped K-fold CV among the five families, Optuna search, latency budget.

Rows of one scenario (1 ms apart, near-duplicates) always fall in the same fold, so the CV
error is the error on unseen scenarios.  Each family gets one seeded Optuna (TPE) study over
its hyperparameters; every trial is a candidate with its CV RMSE, R², |PRE|, fit time and
fast-path single-sample latency.  Without a latency budget the choice is deterministic for
a seed (``n_trials`` budget); a ``timeout`` or a latency budget make it depend on timing.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import optuna
from sklearn.base import clone
from sklearn.model_selection import GroupKFold

from .._checks import as_2d, check_finite
from .._pre import pre
from .._timing import latency, time_calls
from ..errors import ValidationError
from ._base import Surrogate
from .polynomial import Polynomial
from .registry import FAMILIES, FAMILY_NAMES, REGISTRY
from .residual import Residual
from .step_map import StepMap, _lags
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
            evaluate: Callable[[Any], dict[str, Any]]) -> list[Candidate]:
    """One seeded TPE study per family; ``evaluate(estimator)`` returns a candidate's fields."""
    cands: list[Candidate] = []
    for k, (name, base) in enumerate(bases):
        fixed = _fixed(base)
        wrapped = isinstance(base, Symmetric)
        inner = base.estimator if wrapped else base
        searchable = isinstance(inner, Surrogate)
        prefix = "estimator__" if wrapped else ""

        def objective(trial: optuna.Trial, name=name, inner=inner, base=base, fixed=fixed, searchable=searchable,
                      prefix=prefix) -> float:
            params = _suggest(inner.family, trial, n_train, n_features) if searchable else {}
            params = {prefix + p: v for p, v in params.items() if prefix + p not in fixed}
            est = clone(base).set_params(**params)
            try:
                fields = evaluate(est)
            except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
                log.info("%s: %s trial %d failed: %s", who, name, trial.number, exc)
                fields = {"score": math.inf, "error": f"{type(exc).__name__}: {exc}"}
            cands.append(Candidate(family=name, trial=trial.number, params={**fixed, **params},
                                   outputs=outputs, **fields))
            return fields["score"]

        old = optuna.logging.get_verbosity()
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        try:
            study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed + k))
            study.optimize(objective, n_trials=n_trials if searchable else 1, timeout=timeout)
        finally:
            optuna.logging.set_verbosity(old)
    return cands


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


def _check_common(who, cv, n_trials, timeout, budget, weight) -> None:
    if n_trials is not None and int(n_trials) < 1:
        raise ValidationError(f"{who}: n_trials = {n_trials!r} must be >= 1.")
    if n_trials is None and timeout is None:
        raise ValidationError(f"{who}: give n_trials or timeout (a budget of trials or seconds per study).")
    if budget is not None and not budget > 0:
        raise ValidationError(f"{who}: latency_budget_us = {budget!r} must be > 0 µs.")
    if not weight >= 0:
        raise ValidationError(f"{who}: latency_weight = {weight!r} must be >= 0.")


def select(X, y, groups, *, families: Sequence[Any] = FAMILY_NAMES, cv: int = 5, n_trials: int | None = 8,
           timeout: float | None = None, latency_budget_us: float | None = None, latency_weight: float = 0.0,
           per_output: bool = True, seed: int = 0) -> SelectionReport:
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

    Returns
    -------
    SelectionReport
    """
    who = "select"
    _check_common(who, cv, n_trials, timeout, latency_budget_us, latency_weight)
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
    chosen, models, cands_all = [], [], []
    for outs in targets:
        Yt = Y[:, list(outs)]
        fit_y = Yt[:, 0] if len(outs) == 1 else Yt

        def evaluate(est, Yt=Yt, fit_y=fit_y, outs=outs):
            oof, times, lat = np.empty_like(Yt), [], (math.nan, math.nan)
            for i, (tr, te) in enumerate(folds):
                m = clone(est)
                if "random_state" in m.get_params(deep=False):
                    m.set_params(random_state=seed)
                t0 = time.perf_counter()
                m.fit(X[tr], fit_y[tr])
                times.append(time.perf_counter() - t0)
                oof[te] = np.asarray(m.predict(X[te])).reshape(len(te), -1)
                if i == 0:
                    lat = _static_latency(m, np.ascontiguousarray(X[te[0]]))
            fields = _metrics(Yt, oof, std[list(outs)], [percentage_relative_error(Yt, oof)])
            return {**fields, "fit_time_s": float(np.mean(times)), "latency_median_us": lat[0], "latency_p99_us": lat[1]}

        cands = _search(who, bases, n_trials, timeout, seed, outs, n_train, X.shape[1], evaluate)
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
                    latency_weight: float = 0.0, seed: int = 0) -> SelectionReport:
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

    Returns
    -------
    SelectionReport
        ``score`` is the free-run normalised RMSE over held-out rows ``>= n_initial_``
        (inf if a free run diverges); ``one_step_score`` the same for one-step predictions.
    """
    who = "select_step_map"
    _check_common(who, cv, n_trials, timeout, latency_budget_us, latency_weight)
    if len(trajectories) < 2:
        raise ValidationError(f"{who}: {len(trajectories)} trajectories given; free-run CV needs >= 2.")
    us = [check_finite(who, f"trajectories[{i}][0]", as_2d(who, "inputs", t[0])) for i, t in enumerate(trajectories)]
    ys = [check_finite(who, f"trajectories[{i}][1]", as_2d(who, "outputs", t[1])) for i, t in enumerate(trajectories)]
    groups = np.arange(len(us)) if groups is None else np.asarray(groups)
    if groups.shape != (len(us),):
        raise ValidationError(f"{who}: groups has shape {groups.shape}, expected ({len(us)},) (one label per trajectory).")
    folds = grouped_folds(groups, cv, seed)
    template = StepMap(Polynomial()) if step_map is None else step_map
    Yall = np.vstack(ys)
    std = Yall.std(axis=0)
    std = np.where(std > 0, std, 1.0)
    n_y = Yall.shape[1]

    def evaluate(est):
        free, one, truth, pres, times, lat = [], [], [], [], [], (math.nan, math.nan)
        for i, (tr, te) in enumerate(folds):
            sm = clone(template).set_params(estimator=est, random_state=seed)
            t0 = time.perf_counter()
            sm.fit([us[j] for j in tr], [ys[j] for j in tr])
            times.append(time.perf_counter() - t0)
            n0 = sm.n_initial_
            sims = sm.simulate([us[j] for j in te], [ys[j][:n0] for j in te])
            preds = sm.predict([us[j] for j in te], [ys[j] for j in te])
            for j, s, p in zip(te, sims, preds, strict=True):
                free.append(s[n0:])
                one.append(p[n0:])
                truth.append(ys[j][n0:])
                pres.append(percentage_relative_error(ys[j][n0:], np.nan_to_num(s[n0:], nan=np.inf)))
            if i == 0 and hasattr(sm.estimator_, "fast_spec"):
                ev = sm.fast_evaluator()
                u0, y0 = us[te[0]], ys[te[0]]
                ev.reset(u0, y0)
                u1 = np.ascontiguousarray(u0[n0])
                lat = measure_latency(lambda ev=ev, u1=u1: ev.step(u1))
        Yt = np.vstack(truth)
        fields = _metrics(Yt, np.vstack(free), std, pres)
        fields["one_step_score"] = _metrics(Yt, np.vstack(one), std, [np.zeros((1, n_y))])["score"]
        return {**fields, "fit_time_s": float(np.mean(times)), "latency_median_us": lat[0], "latency_p99_us": lat[1]}

    n_rows = sum(y.shape[0] for y in ys) * (len(folds) - 1) // len(folds)
    n_feat = (len(_lags(who, "input_lags", template.input_lags, 0)) * us[0].shape[1]
              + len(_lags(who, "output_lags", template.output_lags, 1)) * n_y)
    cands = _search(who, _bases(who, families), n_trials, timeout, seed, tuple(range(n_y)), n_rows, n_feat, evaluate)
    best = _choose(who, cands, latency_budget_us, latency_weight)
    base = dict(_bases(who, families))[best.family]
    inner = clone(base).set_params(**{k: v for k, v in best.params.items() if k in base.get_params(deep=True)})
    model = clone(template).set_params(estimator=inner, random_state=seed).fit(us, ys)
    return SelectionReport(tuple(cands), (best,), (model,), len(folds), latency_budget_us, latency_weight,
                           n_y, tuple(folds))
