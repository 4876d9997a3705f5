"""Hybrid metamodel: a cheap base family plus a surrogate of its residual (paper section 4).

A near-linear subsystem with a few nonlinear elements (a suspension's bump stops and tire
lift-off) is fitted best by least squares on every row, but a linear map cannot bend where
the elements engage.  :class:`Residual` keeps the base on every row and fits a second,
nonlinear family to what the base misses, on the rows where it misses most (plus a uniform
sample, so the correction learns to stay near zero elsewhere).
"""

from __future__ import annotations

from numbers import Integral
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.utils.validation import check_is_fitted

from .._checks import as_2d
from .._codegen import composite_kernel
from ..errors import ModelFileError, ValidationError
from ._fast import FastEvaluator

__all__ = ["Residual"]


#: ``base(x) + correction(x)`` over the members' kernels (see :func:`surrosim._codegen.composite_kernel`).
_TEMPLATE = """\
@njit(cache=CACHE, nogil=True)
def {name}({a0}{a1}tmp, x, out):
    {m0}({a0}x, out)
    {m1}({a1}x, tmp)
    for k in range(out.shape[0]):
        out[k] += tmp[k]
"""


class Residual(RegressorMixin, BaseEstimator):
    """``base + correction``: the correction is fitted to the base's residual.

    Parameters
    ----------
    base : estimator
        Unfitted surrosim family (or Symmetric), fitted on every row.
    correction : estimator
        Unfitted surrosim family (or Symmetric) fitted to ``y - base.predict(X)``.
    max_rows : int or None, default=20000
        Rows the correction sees: half of them those with the largest base residual (in
        units of each output's spread), half a seeded uniform sample of the rest.  None: all.
    random_state : int or None, default=None
        Seed of the row sample; passed to both members.

    Attributes
    ----------
    base_, correction_ : estimator
    n_features_in_, n_outputs_ : int
    residual_share_ : float
        Mean squared residual of the base over the mean squared spread of ``y`` (what the
        correction had to explain).
    """

    def __init__(self, base=None, correction=None, *, max_rows=20000, random_state=None):
        self.base = base
        self.correction = correction
        self.max_rows = max_rows
        self.random_state = random_state

    @property
    def family(self) -> str:
        """``Residual[<base>+<correction>]``."""
        base, corr = (getattr(e, "family", type(e).__name__) for e in (self.base, self.correction))
        return f"Residual[{base}+{corr}]"

    def _members(self) -> None:
        for field in ("base", "correction"):
            est = getattr(self, field)
            if not (hasattr(est, "fit") and hasattr(est, "fast_spec") and hasattr(est, "to_arrays")):
                raise ValidationError(f"Residual: {field} is a {type(est).__name__}, expected a surrosim family "
                                      f"or Symmetric (fit, fast_spec and to_arrays).")
        if self.max_rows is not None and (not isinstance(self.max_rows, Integral) or self.max_rows < 2):
            raise ValidationError(f"Residual: max_rows = {self.max_rows!r}, expected an integer >= 2 or None.")

    def fit(self, X, y) -> Residual:
        """Fit ``base`` on every row, then ``correction`` on its residual (sampled rows)."""
        self._members()
        X = as_2d("Residual.fit", "X", X)
        Y = np.asarray(y, dtype=np.float64).reshape(X.shape[0], -1)
        seed = 0 if self.random_state is None else int(self.random_state)
        base, corr = clone(self.base), clone(self.correction)
        for est in (base, corr):
            if "random_state" in est.get_params():
                est.set_params(random_state=seed)
        self.base_ = base.fit(X, Y)
        R = Y - np.asarray(self.base_.predict(X), dtype=float).reshape(Y.shape)
        spread = np.where(Y.std(axis=0) > 0, Y.std(axis=0), 1.0)
        score = np.mean((R / spread) ** 2, axis=1)
        self.residual_share_ = float(score.mean())
        rows = np.arange(X.shape[0])
        if self.max_rows is not None and X.shape[0] > self.max_rows:
            half = self.max_rows // 2
            worst = np.argpartition(score, -half)[-half:]
            rest = np.setdiff1d(rows, worst, assume_unique=True)
            rows = np.sort(np.concatenate([worst, np.random.default_rng(seed).choice(rest, self.max_rows - half,
                                                                                    replace=False)]))
        self.correction_ = corr.fit(X[rows], R[rows])
        self.n_features_in_, self.n_outputs_ = int(X.shape[1]), int(Y.shape[1])
        return self

    def predict(self, X) -> np.ndarray:
        """``base_.predict(X) + correction_.predict(X)``, shape (n, n_outputs)."""
        check_is_fitted(self, "correction_")
        X = as_2d("Residual.predict", "X", X)
        if X.shape[1] != self.n_features_in_:
            raise ValidationError(f"Residual.predict: X has {X.shape[1]} columns, expected {self.n_features_in_}.")
        n = X.shape[0]
        return (np.asarray(self.base_.predict(X), dtype=float).reshape(n, -1)
                + np.asarray(self.correction_.predict(X), dtype=float).reshape(n, -1))

    # -- arrays, files, fast path ------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON metadata and arrays: the members' under ``base.`` and ``correction.``."""
        check_is_fitted(self, "correction_")
        out, meta = {}, {"family": "Residual", "max_rows": self.max_rows, "random_state": self.random_state,
                         "residual_share": self.residual_share_}
        for field in ("base", "correction"):
            m, a = getattr(self, field + "_").to_arrays()
            meta[field] = m
            out.update({f"{field}.{k}": v for k, v in a.items()})
        return meta, out

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray], members: dict[str, Any]) -> Residual:
        """Rebuild from :meth:`to_arrays` output; ``members`` maps family names to their classes."""
        try:
            if meta.get("family") != "Residual":
                raise ModelFileError(f"Residual.from_arrays: metadata is for family {meta.get('family')!r}.")
            fitted = {}
            for field in ("base", "correction"):
                sub = meta[field]
                if sub.get("family") not in members:
                    raise ModelFileError(f"Residual.from_arrays: {field} family {sub.get('family')!r} is not one of "
                                         f"{sorted(members)}.")
                p = field + "."
                try:
                    fitted[field] = members[sub["family"]].from_arrays(
                        sub, {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)})
                except ModelFileError as exc:
                    raise ModelFileError(f"Residual.from_arrays: {field} (arrays '{p}*'): {exc}") from exc
            m = cls(clone(fitted["base"]), clone(fitted["correction"]), max_rows=meta["max_rows"],
                    random_state=meta.get("random_state"))
        except (KeyError, TypeError, AttributeError) as exc:
            raise ModelFileError(f"Residual.from_arrays: metadata or arrays incomplete ({exc!r}).") from exc
        m.base_, m.correction_ = fitted["base"], fitted["correction"]
        m.residual_share_ = float(meta.get("residual_share", np.nan))
        m.n_features_in_, m.n_outputs_ = int(m.base_.n_features_in_), int(m.base_.n_outputs_)
        if int(m.correction_.n_features_in_) != m.n_features_in_ or int(m.correction_.n_outputs_) != m.n_outputs_:
            raise ModelFileError("Residual.from_arrays: base and correction have different input or output counts.")
        return m

    def fast_spec(self) -> tuple[Any, tuple[Any, ...]]:
        """Compiled kernel ``fn(*arrays, x, out)``; arrays own fresh scratch buffers."""
        check_is_fitted(self, "correction_")
        fb, ab = self.base_.fast_spec()
        fc, ac = self.correction_.fast_spec()
        return composite_kernel(_TEMPLATE, (fb, fc), (len(ab), len(ac))), (*ab, *ac, np.zeros(self.n_outputs_))

    def fast_evaluator(self) -> FastEvaluator:
        """A single-sample evaluator ``ev(x) -> (n_outputs,)`` with a preallocated buffer."""
        fn, arrays = self.fast_spec()
        return FastEvaluator(fn, arrays, self.n_outputs_)
