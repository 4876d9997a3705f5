"""A family wrapper that makes any surrogate exactly equivariant under a signed permutation.

A physical model with a symmetry (a vehicle mirrored left to right: steering, lateral and
yaw quantities change sign, left and right wheels swap) should keep it: a straight run of a
symmetric car must stay exactly straight.  A regressor fitted on data only approximately
symmetric leaks the even inputs into the odd outputs and drifts sideways in free run
(docs/free-run-study.md).  :class:`Symmetric` fits its inner family on the rows and their
mirror images and predicts ``(f(x) + M_y f(M_x x)) / 2``, which is exactly equivariant
whatever the family.  It is saved like the families (JSON + arrays) and has a compiled
single-sample path that calls the inner kernel twice.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin, clone
from sklearn.utils.validation import check_is_fitted

from .._checks import as_2d
from .._codegen import composite_kernel
from ..errors import ModelFileError, ValidationError
from ._base import Surrogate
from ._fast import FastEvaluator
from .registry import FAMILIES

__all__ = ["Symmetric", "check_signed_permutation"]


def check_signed_permutation(who: str, field: str, perm: Any, sign: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(perm, sign)`` as arrays, checked: a permutation that is its own inverse, signs +-1 consistent with it."""
    p = np.asarray(perm, dtype=np.int64).reshape(-1)
    s = np.asarray(sign, dtype=np.float64).reshape(-1)
    n = p.size
    if s.size != n or n == 0:
        raise ValidationError(f"{who}: {field} permutation and signs have {n} and {s.size} entries; expected equal, >= 1.")
    if sorted(p.tolist()) != list(range(n)):
        raise ValidationError(f"{who}: {field} permutation {p.tolist()} is not a permutation of 0..{n - 1}.")
    if not np.all(np.isin(s, (-1.0, 1.0))):
        raise ValidationError(f"{who}: {field} signs must be +1 or -1, got {s.tolist()}.")
    # a mirror applied twice is the identity: M M v = s * (s[p] * v[p[p]]) = v
    if not (np.array_equal(p[p], np.arange(n)) and np.array_equal(s * s[p], np.ones(n))):
        raise ValidationError(f"{who}: {field} is not an involution (applying the mirror twice must give the identity).")
    return np.ascontiguousarray(p), np.ascontiguousarray(s)


#: ``(f(x) + M_y f(M_x x)) / 2`` over the inner kernel (see :func:`surrosim._codegen.composite_kernel`).
_TEMPLATE = """\
@njit(cache=CACHE, nogil=True)
def {name}({a0}x_perm, x_sign, y_perm, y_sign, xm, tmp, x, out):
    {m0}({a0}x, out)
    for j in range(x.shape[0]):
        xm[j] = x_sign[j] * x[x_perm[j]]
    {m0}({a0}xm, tmp)
    for k in range(out.shape[0]):
        out[k] = 0.5 * (out[k] + y_sign[k] * tmp[y_perm[k]])
"""


class Symmetric(RegressorMixin, BaseEstimator):
    """Any surrosim family made exactly equivariant: ``f(M_x x) = M_y f(x)``.

    Parameters
    ----------
    estimator : Surrogate
        Unfitted inner family (cloned in ``fit``).
    x_perm, x_sign : array-like of shape (n_features,)
        The mirror of an input row: ``(M_x x)[j] = x_sign[j] * x[x_perm[j]]``; an involution.
    y_perm, y_sign : array-like of shape (n_outputs,)
        The mirror of an output row.
    random_state : int or None, default=None
        Passed to the inner family.

    Attributes
    ----------
    estimator_ : Surrogate
        Fitted on the rows and their mirror images.
    n_features_in_, n_outputs_ : int

    Notes
    -----
    Doubles the training rows; the compiled path costs two inner evaluations.
    """

    def __init__(self, estimator=None, x_perm=None, x_sign=None, y_perm=None, y_sign=None, random_state=None):
        self.estimator = estimator
        self.x_perm = x_perm
        self.x_sign = x_sign
        self.y_perm = y_perm
        self.y_sign = y_sign
        self.random_state = random_state

    @property
    def family(self) -> str:
        """``Symmetric[<inner family>]``."""
        return f"Symmetric[{getattr(self.estimator, 'family', type(self.estimator).__name__)}]"

    def _maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        who = "Symmetric"
        if not isinstance(self.estimator, Surrogate):
            raise ValidationError(f"{who}: estimator is a {type(self.estimator).__name__}, expected one of the "
                                  f"surrosim families {list(FAMILIES)}.")
        if any(v is None for v in (self.x_perm, self.x_sign, self.y_perm, self.y_sign)):
            raise ValidationError(f"{who}: x_perm, x_sign, y_perm and y_sign are all required.")
        xp, xs = check_signed_permutation(who, "x", self.x_perm, self.x_sign)
        yp, ys = check_signed_permutation(who, "y", self.y_perm, self.y_sign)
        return xp, xs, yp, ys

    def fit(self, X, y) -> Symmetric:
        """Fit the inner family on ``X`` (n, n_features), ``y`` (n, n_outputs) and their mirror images."""
        xp, xs, yp, ys = self._maps()
        X = as_2d("Symmetric.fit", "X", X)
        Y = np.asarray(y, dtype=np.float64).reshape(X.shape[0], -1)
        if X.shape[1] != xp.size or Y.shape[1] != yp.size:
            raise ValidationError(f"Symmetric.fit: X has {X.shape[1]} columns and y {Y.shape[1]}; the mirror maps "
                                  f"cover {xp.size} and {yp.size}.")
        est = clone(self.estimator)
        if self.random_state is not None:
            est.set_params(random_state=self.random_state)
        self.estimator_ = est.fit(np.vstack([X, X[:, xp] * xs]), np.vstack([Y, Y[:, yp] * ys]))
        self._xp, self._xs, self._yp, self._ys = xp, xs, yp, ys
        self.n_features_in_, self.n_outputs_ = int(xp.size), int(yp.size)
        return self

    def predict(self, X) -> np.ndarray:
        """Symmetrised prediction, shape (n, n_outputs)."""
        check_is_fitted(self, "estimator_")
        X = as_2d("Symmetric.predict", "X", X)
        if X.shape[1] != self.n_features_in_:
            raise ValidationError(f"Symmetric.predict: X has {X.shape[1]} columns, expected {self.n_features_in_}.")
        a = np.asarray(self.estimator_.predict(X), dtype=float).reshape(X.shape[0], -1)
        b = np.asarray(self.estimator_.predict(X[:, self._xp] * self._xs), dtype=float).reshape(X.shape[0], -1)
        return 0.5 * (a + b[:, self._yp] * self._ys)

    # -- arrays, files, fast path ------------------------------------------------------------
    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON metadata and arrays: the mirror maps and the inner family's under ``inner.``."""
        check_is_fitted(self, "estimator_")
        meta, arrays = self.estimator_.to_arrays()
        out = {"x_perm": self._xp, "x_sign": self._xs, "y_perm": self._yp, "y_sign": self._ys}
        out.update({f"inner.{k}": v for k, v in arrays.items()})
        return {"family": "Symmetric", "inner": meta, "random_state": self.random_state}, out

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Symmetric:
        """Rebuild a fitted wrapper from :meth:`to_arrays` output (no refit)."""
        try:
            if meta.get("family") != "Symmetric":
                raise ModelFileError(f"Symmetric.from_arrays: metadata is for family {meta.get('family')!r}.")
            inner_cls = FAMILIES[meta["inner"]["family"]]
            try:
                inner = inner_cls.from_arrays(meta["inner"], {k[6:]: v for k, v in arrays.items() if k.startswith("inner.")})
            except ModelFileError as exc:
                raise ModelFileError(f"Symmetric.from_arrays: inner model (arrays 'inner.*'): {exc}") from exc
            m = cls(clone(inner), arrays["x_perm"], arrays["x_sign"], arrays["y_perm"], arrays["y_sign"],
                    meta.get("random_state"))
            xp, xs, yp, ys = m._maps()
        except (KeyError, TypeError, ValidationError) as exc:
            raise ModelFileError(f"Symmetric.from_arrays: metadata or arrays incomplete or inconsistent ({exc}).") from exc
        if (int(inner.n_features_in_), int(inner.n_outputs_)) != (xp.size, yp.size):
            raise ModelFileError(f"Symmetric.from_arrays: the inner model has {inner.n_features_in_} inputs and "
                                 f"{inner.n_outputs_} outputs; the mirror maps cover {xp.size} and {yp.size}.")
        m.estimator_ = inner
        m._xp, m._xs, m._yp, m._ys = xp, xs, yp, ys
        m.n_features_in_, m.n_outputs_ = int(xp.size), int(yp.size)
        return m

    def fast_spec(self) -> tuple[Any, tuple[Any, ...]]:
        """Compiled kernel ``fn(*arrays, x, out)``; arrays own fresh scratch buffers."""
        check_is_fitted(self, "estimator_")
        fn, inner_arrays = self.estimator_.fast_spec()
        return composite_kernel(_TEMPLATE, (fn,), (len(inner_arrays),)), (
            *inner_arrays, self._xp, self._xs, self._yp, self._ys, np.zeros(self.n_features_in_),
            np.zeros(self.n_outputs_))

    def fast_evaluator(self) -> FastEvaluator:
        """A single-sample evaluator ``ev(x) -> (n_outputs,)`` with a preallocated buffer."""
        fn, arrays = self.fast_spec()
        return FastEvaluator(fn, arrays, self.n_outputs_)
