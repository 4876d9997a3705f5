"""Surrogate base class: validation, input/output scaling and array export, done once.

A family subclasses :class:`Surrogate` (SMT's template method) and supplies ``_fit(Xs, Ys,
seed)`` and ``_predict(Xs)`` working on standardised arrays, the names of its learned arrays
(``_learned_arrays``) and scalars (``_learned_meta``), its compiled kernel ``_fast_fn`` and
the scratch buffers it needs (``_scratch``), and the checks of its loaded arrays
(``_check_learned``, run by ``from_arrays`` before any kernel sees them).  Everything a fitted surrogate knows is in those
named arrays, so the safe file, the fast evaluator and ``predict`` share one source of truth.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from numbers import Integral
from typing import Any, ClassVar

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, _fit_context
from sklearn.exceptions import NotFittedError as _SkNotFitted
from sklearn.utils._param_validation import Interval
from sklearn.utils.validation import check_is_fitted, validate_data

from ..errors import ModelFileError, NotFittedError
from ._fast import FastEvaluator
from ._spec import LoadCheck

__all__ = ["Surrogate", "standardise"]

_CHUNK = 8192
_SCALER_NAMES = ("x_mean", "x_scale", "y_mean", "y_scale")


def standardise(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Column means and standard deviations of ``a`` (n, m); a zero spread is replaced by 1."""
    mean = a.mean(axis=0)
    scale = a.std(axis=0)
    scale = np.where(scale > 1e-12 * np.maximum(1.0, np.abs(mean)), scale, 1.0)
    return np.ascontiguousarray(mean), np.ascontiguousarray(scale)


class SurrogateNotFittedError(NotFittedError, _SkNotFitted):
    """Raised when an unfitted surrogate is used; both surrosim's and scikit-learn's error."""


class Surrogate(RegressorMixin, BaseEstimator, ABC):
    """Common machinery of the five families (scikit-learn regressor, multi-output).

    ``fit`` validates ``X`` (n_samples, n_features) and ``y`` (n_samples,) or (n_samples,
    n_outputs), standardises both (``x_mean_``, ``x_scale_``, ``y_mean_``, ``y_scale_``) and
    calls the family's ``_fit``.  ``predict`` checks the feature count, evaluates the family's
    NumPy batch path from its exported arrays and returns 1-D output for 1-D ``y``.

    Attributes
    ----------
    n_features_in_ : int
    n_outputs_ : int
    x_mean_, x_scale_ : ndarray of shape (n_features,)
    y_mean_, y_scale_ : ndarray of shape (n_outputs,)
    """

    family: ClassVar[str] = ""
    _learned_arrays: ClassVar[tuple[str, ...]] = ()
    _learned_meta: ClassVar[tuple[str, ...]] = ()
    _fast_fn: ClassVar[Callable[..., None]]
    _parameter_constraints: ClassVar[dict] = {
        "random_state": [Interval(Integral, 0, None, closed="left"), None],
    }

    # -- family hooks ----------------------------------------------------------------------
    @abstractmethod
    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        """Learn from standardised ``Xs`` (n, d) and ``Ys`` (n, m); set the learned arrays."""

    @abstractmethod
    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        """Standardised predictions (n, m) from the learned arrays."""

    def _scratch(self) -> tuple[np.ndarray, ...]:
        return (np.zeros(self.n_features_in_),)

    def _check_fitted(self) -> None:
        try:
            check_is_fitted(self, "y_scale_")
        except _SkNotFitted as exc:
            raise SurrogateNotFittedError(f"{type(self).__name__} is not fitted yet; call fit(X, y) "
                                 "or load a saved surrogate first.") from exc

    # -- scikit-learn API ------------------------------------------------------------------
    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y):
        """Fit the surrogate.

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)
        y : array-like of shape (n_samples,) or (n_samples, n_outputs)

        Returns
        -------
        self : Surrogate
        """
        X, y = validate_data(self, X, y, multi_output=True, y_numeric=True, dtype=np.float64,
                             ensure_min_samples=2)
        y = np.asarray(y, dtype=np.float64)
        self.single_output_ = y.ndim == 1
        Y = y.reshape(-1, 1) if y.ndim == 1 else y
        self.n_outputs_ = int(Y.shape[1])
        self.x_mean_, self.x_scale_ = standardise(X)
        self.y_mean_, self.y_scale_ = standardise(Y)
        Xs = (X - self.x_mean_) / self.x_scale_
        Ys = (Y - self.y_mean_) / self.y_scale_
        seed = 0 if self.random_state is None else int(self.random_state)
        self._fit(np.ascontiguousarray(Xs), np.ascontiguousarray(Ys), seed)
        return self

    def predict(self, X) -> np.ndarray:
        """Predict with the NumPy batch path (matrix products over the exported arrays).

        Parameters
        ----------
        X : array-like of shape (n_samples, n_features)

        Returns
        -------
        y : ndarray of shape (n_samples,) or (n_samples, n_outputs)
            1-D when the model was fitted on 1-D ``y``.
        """
        self._check_fitted()
        X = validate_data(self, X, reset=False, dtype=np.float64)
        out = np.empty((X.shape[0], self.n_outputs_))
        for s in range(0, X.shape[0], _CHUNK):
            Xs = (X[s:s + _CHUNK] - self.x_mean_) / self.x_scale_
            out[s:s + _CHUNK] = self._predict(Xs) * self.y_scale_ + self.y_mean_
        return out[:, 0] if self.single_output_ else out

    # -- arrays, files, fast path ----------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Export the fitted model as JSON metadata and named arrays (what files hold).

        Returns
        -------
        meta : dict
            ``family``, ``params`` (constructor arguments), ``n_features_in``, ``n_outputs``,
            ``single_output``, ``feature_names`` (or None) and ``learned`` (chosen scalars).
        arrays : dict of str to ndarray
            ``x_mean``, ``x_scale``, ``y_mean``, ``y_scale`` and the family's learned arrays.
        """
        self._check_fitted()
        params = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.get_params().items()}
        names = getattr(self, "feature_names_in_", None)
        meta = {"family": self.family, "params": params, "n_features_in": int(self.n_features_in_),
                "n_outputs": int(self.n_outputs_), "single_output": bool(self.single_output_),
                "feature_names": None if names is None else [str(n) for n in names],
                "learned": {k: getattr(self, k + "_") for k in self._learned_meta}}
        arrays = {k: getattr(self, k + "_") for k in _SCALER_NAMES + self._learned_arrays}
        return meta, arrays

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Surrogate:
        """Rebuild a fitted surrogate from :meth:`to_arrays` output, without refitting.

        Raises
        ------
        ModelFileError
            If ``meta`` names another family, an array or field is missing, or an array does
            not have the dtype, shape, finiteness or index range the family's kernels assume
            (every problem at once).
        """
        who = f"{cls.__name__}.from_arrays"
        if not isinstance(meta, dict) or meta.get("family") != cls.family:
            fam = meta.get("family") if isinstance(meta, dict) else None
            raise ModelFileError(f"{who}: metadata is for family {fam!r}, expected {cls.family!r}.")
        learned = meta.get("learned", {})
        missing = [k for k in _SCALER_NAMES + cls._learned_arrays if k not in arrays]
        missing += [f"learned.{k}" for k in cls._learned_meta if not isinstance(learned, dict) or k not in learned]
        missing += [k for k in ("params", "n_features_in", "n_outputs", "single_output") if k not in meta]
        if missing:
            raise ModelFileError(f"{who}: missing {missing}; the file is truncated or not a {cls.family} model.")
        chk = LoadCheck(who)
        ok = chk.integer("n_features_in", meta["n_features_in"], 1) & chk.integer("n_outputs", meta["n_outputs"], 1)
        if not isinstance(meta["params"], dict) or not isinstance(meta["single_output"], bool):
            chk.problem("fields 'params' and 'single_output' must be a mapping and a boolean")
            ok = False
        elif meta["single_output"] and meta["n_outputs"] != 1:
            chk.problem(f"field 'single_output' is true with n_outputs = {meta['n_outputs']!r}, expected 1")
        if not ok:
            chk.done()
        params = {k: (tuple(v) if isinstance(v, list) else v) for k, v in meta["params"].items()}
        try:
            est = cls(**params)
        except TypeError as exc:
            raise ModelFileError(f"{who}: parameters {sorted(params)} do not match {cls.__name__}: {exc}") from exc
        for k in _SCALER_NAMES + cls._learned_arrays:
            a = arrays[k]
            setattr(est, k + "_", np.ascontiguousarray(a) if isinstance(a, np.ndarray) else a)
        for k in cls._learned_meta:
            setattr(est, k + "_", learned[k])
        est.n_features_in_ = int(meta["n_features_in"])
        est.n_outputs_ = int(meta["n_outputs"])
        est.single_output_ = bool(meta["single_output"])
        names = meta.get("feature_names")
        if names is not None:
            if not isinstance(names, list) or len(names) != est.n_features_in_ or not all(isinstance(n, str) for n in names):
                chk.problem(f"field 'feature_names' must be {est.n_features_in_} strings or null")
            else:
                est.feature_names_in_ = np.asarray(names, dtype=object)
        est._check_loaded(chk)
        chk.done()
        return est

    def _check_loaded(self, chk: LoadCheck) -> None:
        """Check the scalers, then the family's arrays (``_check_learned``), against the counts."""
        nf, no = self.n_features_in_, self.n_outputs_
        chk.array("x_mean", self.x_mean_, "f", (nf,))
        chk.array("x_scale", self.x_scale_, "f", (nf,), positive=True)
        chk.array("y_mean", self.y_mean_, "f", (no,))
        chk.array("y_scale", self.y_scale_, "f", (no,), positive=True)
        self._check_learned(chk, nf, no)

    @abstractmethod
    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        """Check the family's learned arrays and scalars of a loaded model (``nf`` inputs, ``no`` outputs)."""

    def fast_spec(self) -> tuple[Callable[..., None], tuple[np.ndarray, ...]]:
        """The compiled kernel and the arrays it takes: ``fn(*arrays, x, out)``.

        Returns
        -------
        fn : numba dispatcher
            ``eval_<family>`` from :mod:`surrosim.surrogates._fast`.
        arrays : tuple of ndarray
            Scalers, learned arrays (C-contiguous) and fresh scratch buffers owned by this spec.
        """
        self._check_fitted()
        learned = tuple(np.ascontiguousarray(getattr(self, k + "_"))
                        for k in _SCALER_NAMES + self._fast_arrays())
        return type(self)._fast_fn, learned + self._scratch()

    def _fast_arrays(self) -> tuple[str, ...]:
        return self._learned_arrays

    def fast_evaluator(self) -> FastEvaluator:
        """A single-sample evaluator ``ev(x) -> (n_outputs,)`` with a preallocated buffer."""
        fn, arrays = self.fast_spec()
        return FastEvaluator(fn, arrays, self.n_outputs_)
