"""Radial-basis-function surrogate: polyharmonic kernel with a linear tail, LOOCV smoothing.

RBF networks are one of the paper's five families (section 5.4, ref. [22]).
"""

from __future__ import annotations

import logging
import warnings
from numbers import Integral, Real

import numpy as np
import scipy.linalg
from sklearn.utils._param_validation import Interval, StrOptions

from ..errors import ValidationError
from ._base import Surrogate
from ._fast import eval_rbf
from ._spec import LoadCheck
from ._subset import select_subset
from .kriging import squared_distances

__all__ = ["RBF"]

log = logging.getLogger(__name__)
_CODES = {"thin_plate_spline": 0, "cubic": 1}
_SMOOTHING_GRID = np.concatenate([[0.0], np.logspace(-8, 1, 10)])


def _phi(d2: np.ndarray, code: int) -> np.ndarray:
    if code == 0:
        r = np.sqrt(d2)
        return d2 * np.log(np.where(r > 0.0, r, 1.0))
    return d2 * np.sqrt(d2)


class RBF(Surrogate):
    """Polyharmonic RBF interpolant (scipy ``RBFInterpolator`` maths) with chosen smoothing.

    ``f(x) = sum_i coef_i phi(|x - c_i|) + p(x)`` in standardised inputs, ``p`` linear
    (constant when there are too few points), solved from the saddle-point system
    ``[[Phi + s I, P], [P^T, 0]] [coef; tail] = [y; 0]``.

    Parameters
    ----------
    kernel : {"thin_plate_spline", "cubic"} or None, default=None
        ``r^2 log r`` or ``r^3``. None: chosen with ``smoothing`` by leave-one-out error.
    smoothing : float or None, default=None
        Ridge ``s`` on the kernel matrix (0 interpolates). None: chosen from
        ``{0} U logspace(-8, 1, 10)`` by the exact leave-one-out error (Rippa 1999:
        ``e_i = c_i / (M^-1)_ii``), summed over outputs.
    max_points : int, default=1000
        Centres kept; larger data sets are reduced with ``subset`` (as for Kriging).
    subset : {"kmeans", "maximin"}, default="kmeans"
    random_state : int or None, default=None
        Seed of the subset (None means 0).

    Attributes
    ----------
    kernel_ : str
    smoothing_ : float
    centers_ : ndarray of shape (m, n_features)
    coef_ : ndarray of shape (m, n_outputs)
    tail_ : ndarray of shape (n_features + 1, n_outputs) or (1, n_outputs)
        Constant then linear coefficients.
    kernel_params_ : ndarray of shape (2,)
        ``[kernel code, smoothing]``.
    """

    family = "RBF"
    _learned_arrays = ("centers", "coef", "tail", "kernel_params")
    _learned_meta = ("kernel", "smoothing", "loo_mse")
    _fast_fn = staticmethod(eval_rbf)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "kernel": [StrOptions(set(_CODES)), None],
        "smoothing": [Interval(Real, 0, None, closed="left"), None],
        "max_points": [Interval(Integral, 2, None, closed="left")],
        "subset": [StrOptions({"kmeans", "maximin"})],
    }

    def __init__(self, *, kernel=None, smoothing=None, max_points=1000, subset="kmeans",
                 random_state=None):
        self.kernel = kernel
        self.smoothing = smoothing
        self.max_points = max_points
        self.subset = subset
        self.random_state = random_state

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        idx = select_subset(Xs, self.max_points, self.subset, seed)
        C, Y = Xs[idx], Ys[idx]
        n, nf = C.shape
        P = np.c_[np.ones(n), C] if n > nf + 1 else np.ones((n, 1))
        q = P.shape[1]
        d2 = squared_distances(C, C)
        kernels = [self.kernel] if self.kernel is not None else list(_CODES)
        grid = _SMOOTHING_GRID if self.smoothing is None else [float(self.smoothing)]
        rhs = np.vstack([Y, np.zeros((q, Y.shape[1]))])
        best = None
        for name in kernels:
            Phi = _phi(d2, _CODES[name])
            for s in grid:
                M = np.zeros((n + q, n + q))
                M[:n, :n] = Phi + s * np.eye(n)
                M[:n, n:] = P
                M[n:, :n] = P.T
                try:
                    with warnings.catch_warnings():
                        warnings.simplefilter("error", scipy.linalg.LinAlgWarning)
                        Minv = scipy.linalg.inv(M, check_finite=False)
                except (np.linalg.LinAlgError, ValueError, scipy.linalg.LinAlgWarning):
                    continue  # singular or ill-conditioned (duplicate points): next candidate
                sol = Minv @ rhs
                diag = np.diag(Minv)[:n]
                if not np.all(np.isfinite(sol)) or np.any(np.abs(diag) < 1e-300):
                    continue
                loo = float(np.mean((sol[:n] / diag[:, None]) ** 2))
                if not np.isfinite(loo):
                    continue
                if best is None or loo < best[0]:
                    best = (loo, name, float(s), sol)
        if best is None:
            raise ValidationError(
                f"RBF: the interpolation system is singular for every kernel and smoothing "
                f"tried ({n} centres, {nf} features); give smoothing > 0 or more distinct points.")
        loo, name, s, sol = best
        log.debug("RBF: kernel %s, smoothing %g, LOO MSE %g", name, s, loo)
        self.kernel_, self.smoothing_, self.loo_mse_ = name, s, loo
        self.centers_ = np.ascontiguousarray(C)
        self.coef_ = np.ascontiguousarray(sol[:n])
        self.tail_ = np.ascontiguousarray(sol[n:])
        self.kernel_params_ = np.array([float(_CODES[name]), s])

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        if chk.array("kernel_params", self.kernel_params_, "f", (2,)) and self.kernel_params_[0] not in (0.0, 1.0):
            chk.problem(f"array 'kernel_params' has kernel code {self.kernel_params_[0]!r}, expected 0 or 1")
        if chk.array("centers", self.centers_, "f", (None, nf)):
            chk.array("coef", self.coef_, "f", (self.centers_.shape[0], no))
        if chk.array("tail", self.tail_, "f", (None, no)) and self.tail_.shape[0] not in (1, nf + 1):
            chk.problem(f"array 'tail' has {self.tail_.shape[0]} rows, expected 1 or {nf + 1}")

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        out = _phi(squared_distances(Xs, self.centers_), int(self.kernel_params_[0])) @ self.coef_
        out += self.tail_[0]
        if self.tail_.shape[0] > 1:
            out += Xs @ self.tail_[1:]
        return out
