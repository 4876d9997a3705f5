"""Step maps: NARX-style dynamic surrogates around any regressor, with free-run simulation.

A :class:`StepMap` predicts a dynamic submodel's outputs at step ``t`` from its exogenous
inputs at ``input_lags`` (0 = the same step) and its own outputs at ``output_lags`` (>= 1),
as the next value or the increment.  ``simulate`` runs it in free run: only the inputs and
the first ``n_initial_`` output rows are given; every later output is its own.  Assumes each
trajectory is sampled at one constant step; ``stride`` makes the map advance several rows.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from numbers import Integral, Real
from typing import Any

import numpy as np
from numba import njit
from sklearn.base import BaseEstimator, clone
from sklearn.utils._param_validation import Interval, StrOptions, validate_parameter_constraints
from sklearn.utils.validation import check_is_fitted

from .._checks import as_2d, check_finite
from .._safeio import load_arrays, save_arrays
from ..errors import ModelFileError, ValidationError
from ._base import Surrogate
from ._spec import LoadCheck
from .registry import FAMILIES
from .residual import Residual
from .symmetric import Symmetric

__all__ = ["StepMap", "StepMapEvaluator", "lagged_matrix", "as_trajectories",
           "save_step_map", "load_step_map"]

log = logging.getLogger(__name__)
#: Inner models a StepMap file may hold: the registered families, their symmetric wrapper and
#: the hybrid of two of them (whose members are any of the others).
_MEMBERS: dict[str, Any] = {**FAMILIES, "Symmetric": Symmetric}
_SAVEABLE: dict[str, Any] = {**_MEMBERS, "Residual": Residual}
_KIND = "surrogate/StepMap"
_DIVERGED = 100.0   # free run stops (NaN) beyond this many half-ranges of the training outputs
_REFINE_CLIP = 3.0  # refinement keeps simulated rows until the error exceeds this many std
#: Largest lag (steps) and stride a loaded StepMap may hold: they size its lag histories.
MAX_LAG = 1000
MAX_STRIDE = 100_000


def _lags(who: str, field: str, lags: Any, minimum: int) -> tuple[int, ...]:
    """Int ``n`` -> lags ``minimum..n``; a sequence -> its sorted distinct ints (>= minimum)."""
    if isinstance(lags, Integral):
        out = tuple(range(minimum, int(lags) + 1))
    else:
        out = tuple(sorted({int(v) for v in lags}))
    if any(v < minimum for v in out):
        raise ValidationError(f"{who}: {field} = {lags!r} has a lag below {minimum}.")
    return out


def lagged_matrix(inputs: np.ndarray, outputs: np.ndarray, input_lags: Sequence[int],
                  output_lags: Sequence[int]) -> np.ndarray:
    """Regressor rows ``[u(t - l) for l in input_lags] + [y(t - l) for l in output_lags]``.

    Parameters
    ----------
    inputs : ndarray of shape (T, n_u)
    outputs : ndarray of shape (T, n_y)
    input_lags, output_lags : sequence of int
        Lags in rows; each lag block holds all columns in order.

    Returns
    -------
    X : ndarray of shape (T - t0, len(input_lags) * n_u + len(output_lags) * n_y)
        Row ``i`` is the regressor of time ``t0 + i``, ``t0 = max(all lags)``.
    """
    t0 = max((*input_lags, *output_lags), default=0)
    T = inputs.shape[0]
    if T <= t0:
        raise ValidationError(f"lagged_matrix: a trajectory of {T} rows is too short for lags up to {t0}.")
    cols = [inputs[t0 - lag:T - lag] for lag in input_lags] + [outputs[t0 - lag:T - lag] for lag in output_lags]
    return np.hstack(cols) if cols else np.empty((T - t0, 0))


def as_trajectories(who: str, inputs: Any, outputs: Any = None) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
    """Lists of 2-D float arrays (one per scenario) with equal column counts and lengths."""
    def listify(a):
        if isinstance(a, np.ndarray) and a.ndim <= 2:
            return [a]
        return list(a)
    us = [check_finite(who, f"inputs[{i}]", as_2d(who, f"inputs[{i}]", u)) for i, u in enumerate(listify(inputs))]
    if not us:
        raise ValidationError(f"{who}: no trajectories given (expected a list of (T_s, n_u) arrays).")
    if len({u.shape[1] for u in us}) > 1:
        raise ValidationError(f"{who}: inputs have different column counts {[u.shape[1] for u in us]}.")
    if outputs is None:
        return us, None
    ys = [check_finite(who, f"outputs[{i}]", as_2d(who, f"outputs[{i}]", y)) for i, y in enumerate(listify(outputs))]
    if len(ys) != len(us):
        raise ValidationError(f"{who}: {len(us)} input trajectories but {len(ys)} output trajectories.")
    for i, (u, y) in enumerate(zip(us, ys, strict=True)):
        if u.shape[0] != y.shape[0]:
            raise ValidationError(f"{who}: trajectory {i} has {u.shape[0]} input rows but {y.shape[0]} output rows.")
    if len({y.shape[1] for y in ys}) > 1:
        raise ValidationError(f"{who}: outputs have different column counts {[y.shape[1] for y in ys]}.")
    return us, ys


def _batch_predict(est: Any, X: np.ndarray, n_y: int) -> np.ndarray:
    """2-D prediction; a surrosim Surrogate goes straight to its array path (no validation)."""
    if isinstance(est, Symmetric):
        a = _batch_predict(est.estimator_, X, n_y)
        b = _batch_predict(est.estimator_, X[:, est._xp] * est._xs, n_y)
        return 0.5 * (a + b[:, est._yp] * est._ys)
    if isinstance(est, Surrogate):
        return est._predict((X - est.x_mean_) / est.x_scale_) * est.y_scale_ + est.y_mean_
    return np.asarray(est.predict(X), dtype=float).reshape(X.shape[0], n_y)


class StepMap(BaseEstimator):
    """Dynamic surrogate ``y(t) = f(u(t - a), ..., y(t - b), ...)`` around any regressor.

    Parameters
    ----------
    estimator : regressor
        Unfitted multi-output regressor (one of the five families, or any scikit-learn
        regressor); cloned in ``fit``.
    input_lags : int or sequence of int, default=1
        Lags of the exogenous inputs, in steps; an int ``n`` means ``0..n`` (0 = the same step,
        direct feedthrough).
    output_lags : int or sequence of int, default=1
        Lags of the fed-back outputs, ``>= 1``; an int ``n`` means ``1..n``.
    target : {"increment", "next"}, default="increment"
        Learn ``y(t) - y(t - 1)`` (needs lag 1) or ``y(t)`` itself.
    stride : int, default=1
        Data rows per step of the map: its internal step is ``stride * dt`` of the data.
        Lags count internal steps; free-run outputs between steps are linearly interpolated.
    noise : float, default=0.0
        Noise injection: standard deviation, in units of each output's standard deviation,
        of Gaussian noise added to the fed-back outputs of ``noise_copies`` extra copies of
        the training rows (targets stay the true values, so the map learns to pull back).
    noise_copies : int, default=1
    refine_iters : int, default=0
        Multi-step refinement (scheduled sampling, "data as demonstrator"): after each fit,
        run the map in free run over ``refine_horizon``-step windows of every training
        trajectory (restarted from the true outputs), add the rows it visits (its own
        fed-back outputs, true targets) while its error stays below 3 standard deviations,
        and refit.
    refine_horizon : int, default=20
        Steps of each refinement window.
    discrete : sequence of int, default=()
        Outputs that take integer values (a gear, a mode): rounded to the nearest integer and
        held within the range seen in training
        after every step of a free run (``simulate``, the fast path, the GSBM), so a smooth
        regressor of a discrete state cannot drift between its values.
    bounded : sequence of int or "all", default=()
        Outputs held within the range seen in training after every step of a free run (a
        clamped state such as an anti-windup integrator; "all": every output). A map's error
        then cannot carry a state into a region it has no data for.
    random_state : int or None, default=None
        Seed of the injected noise and of the inner estimator (None means 0).

    Attributes
    ----------
    estimator_ : fitted regressor
    input_lags_, output_lags_ : tuple of int
    n_inputs_, n_outputs_ : int
    n_initial_ : int
        Output rows ``simulate`` needs (and copies): ``stride * max(1, all lags)``.
    y_lo_, y_hi_, y_std_ : ndarray of shape (n_outputs,)
        Range and spread of the training outputs (divergence test, noise scale).
    """

    _parameter_constraints: dict = {
        "estimator": [object],
        "input_lags": [Interval(Integral, 0, None, closed="left"), list, tuple],
        "output_lags": [Interval(Integral, 0, None, closed="left"), list, tuple],
        "target": [StrOptions({"increment", "next"})],
        "stride": [Interval(Integral, 1, None, closed="left")],
        "noise": [Interval(Real, 0, None, closed="left")],
        "noise_copies": [Interval(Integral, 1, None, closed="left")],
        "refine_iters": [Interval(Integral, 0, None, closed="left")],
        "refine_horizon": [Interval(Integral, 1, None, closed="left")],
        "discrete": [list, tuple],
        "bounded": [list, tuple, StrOptions({"all"})],
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    def __init__(self, estimator, *, input_lags=1, output_lags=1, target="increment", stride=1,
                 noise=0.0, noise_copies=1, refine_iters=0, refine_horizon=20, discrete=(), bounded=(),
                 random_state=None):
        self.estimator = estimator
        self.input_lags = input_lags
        self.output_lags = output_lags
        self.target = target
        self.stride = stride
        self.noise = noise
        self.noise_copies = noise_copies
        self.refine_iters = refine_iters
        self.refine_horizon = refine_horizon
        self.discrete = discrete
        self.bounded = bounded
        self.random_state = random_state

    # -- set-up ----------------------------------------------------------------------------
    def _setup(self, n_u: int, n_y: int) -> None:
        who = "StepMap"
        validate_parameter_constraints(self._parameter_constraints, self.get_params(deep=False), who)
        self.input_lags_ = _lags(who, "input_lags", self.input_lags, 0)
        self.output_lags_ = _lags(who, "output_lags", self.output_lags, 1)
        if self.target == "increment" and 1 not in self.output_lags_:
            raise ValidationError(f"{who}: target='increment' needs output lag 1, got output_lags={self.output_lags!r}.")
        self.n_inputs_, self.n_outputs_ = n_u, n_y
        bad = [d for d in self.discrete if not isinstance(d, Integral) or not 0 <= int(d) < n_y]
        if bad:
            raise ValidationError(f"{who}: discrete = {list(self.discrete)!r} holds {bad}, expected output indices "
                                  f"0..{n_y - 1}.")
        self.round_ = np.zeros(n_y, dtype=np.int8)
        self.round_[[int(d) for d in self.discrete]] = 1
        bounded = range(n_y) if isinstance(self.bounded, str) else self.bounded
        bad = [d for d in bounded if not isinstance(d, Integral) or not 0 <= int(d) < n_y]
        if bad:
            raise ValidationError(f"{who}: bounded = {self.bounded!r} holds {bad}, expected output indices "
                                  f"0..{n_y - 1} or 'all'.")
        self.bound_ = self.round_.copy()
        self.bound_[[int(d) for d in bounded]] = 1
        self._t0 = max((1, *self.input_lags_, *self.output_lags_))
        self.n_initial_ = self._t0 * int(self.stride)

    def _rows(self, U: np.ndarray, Yfeed: np.ndarray, Ytrue: np.ndarray, scale: int):
        """Regressors from the fed-back ``Yfeed`` and targets from ``Ytrue`` (lags x ``scale``)."""
        il = [lag * scale for lag in self.input_lags_]
        ol = [lag * scale for lag in self.output_lags_]
        t0 = self._t0 * scale
        X = lagged_matrix(U, Yfeed, il, ol)
        X = X[X.shape[0] - (U.shape[0] - t0):]
        target = Ytrue[t0:] - Yfeed[t0 - scale:-scale] if self.target == "increment" else Ytrue[t0:]
        return X, target

    def _fit_inner(self, X: np.ndarray, T: np.ndarray, seed: int):
        est = clone(self.estimator)
        if "random_state" in est.get_params(deep=False):
            est.set_params(random_state=seed)
        return est.fit(X, T)

    # -- fit -------------------------------------------------------------------------------
    def fit(self, inputs, outputs):
        """Fit on whole trajectories.

        Parameters
        ----------
        inputs : list of ndarray of shape (T_s, n_u), or one such array
            Exogenous inputs of each scenario, one row per data step.
        outputs : list of ndarray of shape (T_s, n_y), or one such array
            The submodel's outputs (its fed-back signals) on the same rows.

        Returns
        -------
        self : StepMap
        """
        us, ys = as_trajectories("StepMap.fit", inputs, outputs)
        self._setup(us[0].shape[1], ys[0].shape[1])
        s = int(self.stride)
        short = [i for i, u in enumerate(us) if u.shape[0] <= self.n_initial_]
        if short:
            raise ValidationError(f"StepMap.fit: trajectories {short} have <= {self.n_initial_} rows (lags x stride); give longer ones.")
        Yall = np.vstack(ys)
        self.y_lo_, self.y_hi_ = Yall.min(axis=0), Yall.max(axis=0)
        std = Yall.std(axis=0)
        self.y_std_ = np.where(std > 0, std, 1.0)
        seed = 0 if self.random_state is None else int(self.random_state)
        rng = np.random.default_rng(seed)
        parts = [self._rows(u, y, y, s) for u, y in zip(us, ys, strict=True)]
        if self.noise > 0:
            for _ in range(int(self.noise_copies)):
                parts += [self._rows(u, y + rng.standard_normal(y.shape) * self.noise * self.y_std_, y, s)
                          for u, y in zip(us, ys, strict=True)]
        X = np.vstack([p[0] for p in parts])
        T = np.vstack([p[1] for p in parts])
        self.estimator_ = self._fit_inner(X, T, seed)
        t0, H = self._t0, int(self.refine_horizon)
        for it in range(int(self.refine_iters)):
            cu, cy = [], []
            for u, y in zip(us, ys, strict=True):
                for o in range(s):
                    for a in range(0, u[o::s].shape[0] - t0 - 1, H):
                        cu.append(u[o::s][a:a + t0 + H])
                        cy.append(y[o::s][a:a + t0 + H])
            sims = self._rollout(cu, [y[:t0] for y in cy])
            extra = []
            for u, y, ysim in zip(cu, cy, sims, strict=True):
                err = np.abs(np.nan_to_num(ysim, nan=np.inf) - y) / self.y_std_
                over = np.nonzero((err > _REFINE_CLIP).any(axis=1))[0]
                end = int(over[0]) if over.size else y.shape[0]
                if end > t0 + 1:
                    extra.append(self._rows(u[:end], ysim[:end], y[:end], 1))
            if not extra:
                break
            X = np.vstack([X] + [e[0] for e in extra])
            T = np.vstack([T] + [e[1] for e in extra])
            log.debug("StepMap refinement %d: %d rows", it + 1, X.shape[0])
            self.estimator_ = self._fit_inner(X, T, seed)
        return self

    # -- prediction ------------------------------------------------------------------------
    def predict(self, inputs, outputs):
        """One-step-ahead prediction, fed the given (reference) outputs at every lag.

        Parameters
        ----------
        inputs : list of ndarray of shape (T_s, n_u), or one such array
        outputs : list of ndarray of shape (T_s, n_y), or one such array

        Returns
        -------
        y : ndarray of shape (T_s, n_y), or a list of them
            Rows before ``n_initial_`` are copied from ``outputs``.
        """
        check_is_fitted(self, "estimator_")
        single = isinstance(inputs, np.ndarray) and inputs.ndim <= 2
        us, ys = as_trajectories("StepMap.predict", inputs, outputs)
        self._check_columns("StepMap.predict", us, ys)
        res = []
        for u, y in zip(us, ys, strict=True):
            out = y.copy()
            if y.shape[0] > self.n_initial_:
                X, _ = self._rows(u, y, y, int(self.stride))
                pred = _batch_predict(self.estimator_, X, self.n_outputs_)
                if self.target == "increment":
                    pred = pred + y[self.n_initial_ - int(self.stride):-int(self.stride)]
                out[self.n_initial_:] = pred
            res.append(out)
        return res[0] if single else res

    def _check_columns(self, who: str, us, ys) -> None:
        if us[0].shape[1] != self.n_inputs_:
            raise ValidationError(f"{who}: inputs have {us[0].shape[1]} columns, StepMap is expecting {self.n_inputs_}.")
        if ys is not None and ys[0].shape[1] != self.n_outputs_:
            raise ValidationError(f"{who}: outputs have {ys[0].shape[1]} columns, StepMap is expecting {self.n_outputs_}.")

    def _rollout(self, us: list[np.ndarray], y0s: list[np.ndarray]) -> list[np.ndarray]:
        """Free run on the map's own grid, all scenarios in lockstep; NaN after divergence."""
        S, t0, n_y = len(us), self._t0, self.n_outputs_
        Tmax = max(u.shape[0] for u in us)
        U = np.stack([np.pad(u, ((0, Tmax - u.shape[0]), (0, 0)), mode="edge") for u in us])
        Y = np.full((S, Tmax, n_y), np.nan)
        for i, y0 in enumerate(y0s):
            Y[i, :t0] = y0[:t0]
        centre, half = 0.5 * (self.y_hi_ + self.y_lo_), 0.5 * (self.y_hi_ - self.y_lo_) + self.y_std_
        rounded, held = self.round_ == 1, self.bound_ == 1
        lo, hi = self.output_bounds()
        alive = np.ones(S, dtype=bool)
        with np.errstate(all="ignore"):
            for t in range(t0, Tmax):
                idx = np.nonzero(alive)[0]
                if idx.size == 0:
                    break
                X = np.hstack([U[idx, t - lag] for lag in self.input_lags_]
                              + [Y[idx, t - lag] for lag in self.output_lags_])
                new = _batch_predict(self.estimator_, X, n_y)
                if self.target == "increment":
                    new = new + Y[idx, t - 1]
                if self.discrete:
                    new[:, rounded] = np.round(new[:, rounded])
                if held.any():
                    new[:, held] = np.clip(new[:, held], lo[held], hi[held])
                bad = ~np.all(np.isfinite(new) & (np.abs(new - centre) <= _DIVERGED * half), axis=1)
                new[bad] = np.nan
                Y[idx, t] = new
                alive[idx[bad]] = False
        if not alive.all():
            log.info("StepMap free run diverged in %d of %d scenarios (NaN from then on).", int((~alive).sum()), S)
        return [Y[i, :u.shape[0]] for i, u in enumerate(us)]

    def simulate(self, inputs, initial):
        """Free run: feed back the map's own outputs, never reference values.

        Parameters
        ----------
        inputs : list of ndarray of shape (T_s, n_u), or one such array
            Exogenous inputs over the whole run, at the data step.
        initial : list of ndarray of shape (>= n_initial_, n_y), or one such array
            The first output rows of each run (only the first ``n_initial_`` are used).

        Returns
        -------
        y : ndarray of shape (T_s, n_y), or a list of them
            Rows ``< n_initial_`` copy ``initial``; after a divergence (non-finite or beyond
            100 half-ranges of the training outputs) the rest is NaN.
        """
        check_is_fitted(self, "estimator_")
        single = isinstance(inputs, np.ndarray) and inputs.ndim <= 2
        us, y0 = as_trajectories("StepMap.simulate", inputs, None)
        y0 = [as_2d("StepMap.simulate", "initial", a) for a in ([initial] if single else list(initial))]
        self._check_columns("StepMap.simulate", us, y0)
        if len(y0) != len(us) or any(a.shape[0] < self.n_initial_ for a in y0):
            raise ValidationError(f"StepMap.simulate: initial must give >= {self.n_initial_} output rows for each of the {len(us)} runs.")
        s = int(self.stride)
        coarse = self._rollout([u[::s] for u in us], [a[:self.n_initial_:s] for a in y0])
        res = []
        for u, a, yc in zip(us, y0, coarse, strict=True):
            T = u.shape[0]
            r = np.arange(T)
            k = np.minimum(r // s, yc.shape[0] - 1)
            k1 = np.minimum(k + 1, yc.shape[0] - 1)
            w = np.where(k1 > k, (r - k * s) / s, 0.0)[:, None]
            with np.errstate(invalid="ignore"):
                y = (1.0 - w) * yc[k] + w * yc[k1]
            y[w[:, 0] == 0] = yc[k[w[:, 0] == 0]]
            y[:self.n_initial_] = a[:self.n_initial_]
            res.append(y)
        return res[0] if single else res

    # -- fast path, arrays, files ----------------------------------------------------------
    def output_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` (n_outputs,) each: the training range of the rounded and ``bounded`` outputs, +-inf for the others.

        A regression tree's leaf may hold a jump seen from another value (a shift up from the
        top gear), and a smooth map may carry a clamped integrator past its clamp: holding
        them to the values they were trained on keeps the map on its data.
        """
        check_is_fitted(self, "estimator_")
        b = self.bound_ == 1
        return np.where(b, self.y_lo_, -np.inf), np.where(b, self.y_hi_, np.inf)

    def fast_evaluator(self) -> StepMapEvaluator:
        """Allocation-free single-step evaluator over the inner family's compiled kernel."""
        check_is_fitted(self, "estimator_")
        if not hasattr(self.estimator_, "fast_spec"):
            raise ValidationError(f"StepMap.fast_evaluator: inner {type(self.estimator_).__name__} has no fast_spec (use a surrosim family).")
        fn, arrays = self.estimator_.fast_spec()
        return StepMapEvaluator(fn, arrays, self.input_lags_, self.output_lags_, self.n_inputs_,
                                self.n_outputs_, self.target == "increment", self._t0, int(self.stride), self.round_,
                                *self.output_bounds())

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON metadata and named arrays (the inner model's under ``estimator.<name>``)."""
        check_is_fitted(self, "estimator_")
        if not isinstance(self.estimator_, Surrogate | Symmetric | Residual):
            raise ValidationError(f"StepMap.to_arrays: inner {type(self.estimator_).__name__} is not a surrosim family; it cannot be saved safely.")
        inner_meta, inner_arrays = self.estimator_.to_arrays()
        params = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.get_params(deep=False).items() if k != "estimator"}
        meta = {"family": "StepMap", "params": params, "estimator": inner_meta,
                "learned": {"input_lags": list(self.input_lags_), "output_lags": list(self.output_lags_),
                            "n_inputs": self.n_inputs_, "n_outputs": self.n_outputs_}}
        arrays = {"y_lo": self.y_lo_, "y_hi": self.y_hi_, "y_std": self.y_std_}
        arrays.update({f"estimator.{k}": v for k, v in inner_arrays.items()})
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> StepMap:
        """Rebuild a fitted StepMap from :meth:`to_arrays` output (no refit).

        Raises
        ------
        ModelFileError
            If a field or array is missing, or the inner model, the lags (at most
            ``MAX_LAG`` steps), the stride (at most ``MAX_STRIDE``) and the stored ranges do
            not fit together (the regressor length the inner model takes, the output count).
        """
        who = "StepMap.from_arrays"
        try:
            inner_cls = _SAVEABLE[meta["estimator"]["family"]]
            inner_arrays = {k[len("estimator."):]: v for k, v in arrays.items() if k.startswith("estimator.")}
            try:
                inner = (inner_cls.from_arrays(meta["estimator"], inner_arrays, _MEMBERS) if inner_cls is Residual
                         else inner_cls.from_arrays(meta["estimator"], inner_arrays))
            except ModelFileError as exc:
                raise ModelFileError(f"{who}: inner model (arrays 'estimator.*'): {exc}") from exc
            params, learned = dict(meta["params"]), meta["learned"]
            chk = LoadCheck(who)
            for name in ("input_lags", "output_lags"):
                lags = params[name]
                if isinstance(lags, list):
                    if len(lags) > MAX_LAG + 1:
                        chk.problem(f"field 'params.{name}' lists {len(lags)} lags, expected at most {MAX_LAG + 1}")
                    for v in lags[:MAX_LAG + 2]:
                        chk.integer(f"params.{name}", v, 0, MAX_LAG)
                else:
                    chk.integer(f"params.{name}", lags, 0, MAX_LAG)
            chk.integer("params.stride", params.get("stride", 1), 1, MAX_STRIDE)
            n_y = int(inner.n_outputs_)
            chk.integer("learned.n_inputs", learned["n_inputs"], 0)
            if chk.integer("learned.n_outputs", learned["n_outputs"], 1) and learned["n_outputs"] != n_y:
                chk.problem(f"field 'learned.n_outputs' = {learned['n_outputs']}, expected {n_y} (the inner model's outputs)")
            chk.done()
            sm = cls(clone(inner), **params)
            try:
                sm._setup(int(learned["n_inputs"]), n_y)
            except ValidationError as exc:
                raise ModelFileError(f"{who}: the stored parameters are invalid: {exc}") from exc
            n_x = len(sm.input_lags_) * sm.n_inputs_ + len(sm.output_lags_) * n_y
            if int(inner.n_features_in_) != n_x:
                chk.problem(f"the inner model takes {inner.n_features_in_} features, expected {n_x} "
                            f"({len(sm.input_lags_)} input lags x {sm.n_inputs_} inputs + "
                            f"{len(sm.output_lags_)} output lags x {n_y} outputs)")
            if [learned["input_lags"], learned["output_lags"]] != [list(sm.input_lags_), list(sm.output_lags_)]:
                chk.problem("fields 'learned.input_lags' and 'learned.output_lags' do not match the parameters' lags")
            if chk.array("y_lo", arrays["y_lo"], "f", (n_y,)) & chk.array("y_hi", arrays["y_hi"], "f", (n_y,)):
                bad = np.flatnonzero(arrays["y_lo"] > arrays["y_hi"])
                if bad.size:
                    chk.problem(f"arrays 'y_lo' and 'y_hi' give output {int(bad[0])} the range "
                                f"[{arrays['y_lo'][bad[0]]:g}, {arrays['y_hi'][bad[0]]:g}], expected low <= high")
            chk.array("y_std", arrays["y_std"], "f", (n_y,), lo=0.0)
            chk.done()
            sm.y_lo_, sm.y_hi_, sm.y_std_ = arrays["y_lo"], arrays["y_hi"], arrays["y_std"]
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            if isinstance(exc, ModelFileError):
                raise
            raise ModelFileError(f"{who}: metadata or arrays incomplete ({exc!r}); not a StepMap file.") from exc
        sm.estimator_ = inner
        return sm


def save_step_map(path: str | os.PathLike, model: StepMap) -> None:
    """Save a fitted StepMap as a safe model file (JSON + arrays, atomic, never pickle)."""
    meta, arrays = model.to_arrays()
    save_arrays(path, _KIND, meta, arrays)


def load_step_map(path: str | os.PathLike) -> StepMap:
    """Load a StepMap saved by :func:`save_step_map`; refuses corrupt or foreign files."""
    meta, arrays = load_arrays(path, kind=_KIND)
    try:
        return StepMap.from_arrays(meta, arrays)
    except ModelFileError as exc:
        raise ModelFileError(f"load_step_map({str(path)!r}): {exc}") from exc


@njit(cache=True, nogil=True)
def _push_inputs(hist_u, hist_y, in_lags, out_lags, u, x):
    for j in range(hist_u.shape[0] - 1, 0, -1):
        hist_u[j, :] = hist_u[j - 1, :]
    hist_u[0, :] = u
    n_u, n_y, p = u.shape[0], hist_y.shape[1], 0
    for lag in in_lags:
        for c in range(n_u):
            x[p] = hist_u[lag, c]
            p += 1
    for lag in out_lags:
        for c in range(n_y):
            x[p] = hist_y[lag - 1, c]
            p += 1


@njit(cache=True, nogil=True)
def _push_outputs(hist_y, out, increment, rnd, lo, hi, y):
    for c in range(out.shape[0]):
        y[c] = out[c] + hist_y[0, c] if increment else out[c]
        if rnd[c]:
            y[c] = np.round(y[c])
        y[c] = min(max(y[c], lo[c]), hi[c])   # +-inf where not held: NaN passes through
    for j in range(hist_y.shape[0] - 1, 0, -1):
        hist_y[j, :] = hist_y[j - 1, :]
    hist_y[0, :] = y


class StepMapEvaluator:
    """Single-step free-run evaluator of a fitted StepMap: ``reset`` once, then ``step(u)``.

    Holds the lag histories in preallocated arrays; each ``step`` assembles the regressor,
    calls the inner family's compiled kernel (``fast_spec``) and returns the new outputs in
    one reused ``(n_outputs,)`` buffer (copy it to keep it).  One ``step`` advances one
    internal step of the map (``stride`` data rows).
    """

    def __init__(self, fn, arrays, input_lags, output_lags, n_u, n_y, increment, t0, stride, rnd=None,
                 lo=None, hi=None):
        self.fn, self.arrays, self.increment, self.t0, self.stride = fn, arrays, bool(increment), t0, stride
        self.rnd = np.zeros(n_y, dtype=np.int8) if rnd is None else np.ascontiguousarray(rnd, dtype=np.int8)
        self.lo = np.full(n_y, -np.inf) if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
        self.hi = np.full(n_y, np.inf) if hi is None else np.ascontiguousarray(hi, dtype=np.float64)
        self.in_lags = np.asarray(input_lags, dtype=np.int64)
        self.out_lags = np.asarray(output_lags, dtype=np.int64)
        self.hist_u = np.zeros((max(input_lags, default=0) + 1, n_u))
        self.hist_y = np.zeros((max(output_lags, default=1), n_y))
        self.x = np.zeros(len(input_lags) * n_u + len(output_lags) * n_y)
        self.out = np.zeros(n_y)
        self.y = np.zeros(n_y)

    def reset(self, inputs: np.ndarray, outputs: np.ndarray) -> None:
        """Load histories from the first ``n_initial_`` data rows of inputs (., n_u) and outputs (., n_y)."""
        n0 = self.t0 * self.stride
        if inputs.shape[0] < n0 or outputs.shape[0] < n0:
            raise ValidationError(f"StepMapEvaluator.reset: needs >= {n0} rows of inputs and outputs.")
        uc, yc = inputs[:n0:self.stride], outputs[:n0:self.stride]
        for j in range(self.hist_u.shape[0] - 1):
            self.hist_u[j] = uc[self.t0 - 1 - j]
        for j in range(self.hist_y.shape[0]):
            self.hist_y[j] = yc[self.t0 - 1 - j]

    def step(self, u: np.ndarray) -> np.ndarray:
        """Advance one step with the inputs ``u`` (n_u,) of the new time; returns its outputs."""
        _push_inputs(self.hist_u, self.hist_y, self.in_lags, self.out_lags, u, self.x)
        self.fn(*self.arrays, self.x, self.out)
        _push_outputs(self.hist_y, self.out, self.increment, self.rnd, self.lo, self.hi, self.y)
        return self.y
