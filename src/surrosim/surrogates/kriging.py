"""Kriging (Gaussian-process mean) surrogate: sklearn GP fitted by likelihood, own predictor.

Kriging is one of the two families the paper's final SBVDM uses (section 5.4, ref. [31]).
"""

from __future__ import annotations

import logging
import warnings
from numbers import Integral, Real

import numpy as np
from scipy.optimize import minimize
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF as RBFKernel
from sklearn.gaussian_process.kernels import ConstantKernel, Matern, WhiteKernel
from sklearn.utils._param_validation import Interval, StrOptions

from ._base import Surrogate
from ._fast import eval_kriging
from ._spec import LoadCheck
from ._subset import select_subset

__all__ = ["Kriging"]

log = logging.getLogger(__name__)
_CODES = {"rbf": 0, "matern32": 1, "matern52": 2}


def squared_distances(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (n, m) summed feature by feature (no cancellation)."""
    d2 = np.zeros((A.shape[0], B.shape[0]))
    for j in range(A.shape[1]):
        d2 += (A[:, j, None] - B[None, :, j]) ** 2
    return d2


def kernel_matrix(A: np.ndarray, B: np.ndarray, code: int, constant: float) -> np.ndarray:
    """Stationary kernel between rows of ``A`` (n, d) and ``B`` (m, d), both already / l."""
    d2 = squared_distances(A, B)
    if code == 0:
        return constant * np.exp(-0.5 * d2)
    if code == 1:
        d = np.sqrt(3.0) * np.sqrt(d2)
        return constant * (1.0 + d) * np.exp(-d)
    d = np.sqrt(5.0) * np.sqrt(d2)
    return constant * (1.0 + d + d * d / 3.0) * np.exp(-d)


def _lbfgs(obj_func, initial_theta, bounds):
    """L-BFGS-B on the negative log marginal likelihood, capped at 200 iterations."""
    res = minimize(obj_func, initial_theta, method="L-BFGS-B", jac=True, bounds=bounds,
                   options={"maxiter": 200})
    return res.x, res.fun


class Kriging(Surrogate):
    """Kriging mean predictor with an anisotropic stationary kernel.

    The kernel is ``c * k(x / l, x' / l) + noise * delta`` (constant, anisotropic length
    scales ``l``, white noise), fitted by maximising the log marginal likelihood with
    scikit-learn's ``GaussianProcessRegressor`` on standardised data.  The exported
    predictor is the posterior mean ``k(x)^T alpha`` (no variance: it costs an O(m^2) solve).

    Parameters
    ----------
    kernel : {"rbf", "matern32", "matern52"} or None, default=None
        None: both ``"rbf"`` and ``"matern52"`` are fitted and the one with the higher log
        marginal likelihood is kept.
    noise : float or None, default=None
        White-noise variance in standardised output units. None: fitted by likelihood in
        [1e-8, 1] (at 1e-8, the model interpolates its points to about 1e-6 of the
        output spread).  The constant is bounded to [1e-2, 1e2] and the length scales to
        [1e-2, 1e3] (standardised units), which keeps the kernel matrix well conditioned.
    max_points : int, default=1000
        At most this many training points are used.  Larger data sets are reduced with
        ``subset`` before the GP fit: fit cost O(m^3), prediction O(m) per sample.
    subset : {"kmeans", "maximin"}, default="kmeans"
        How the ``max_points`` points are chosen (see ``select_subset``).
    n_restarts_optimizer : int, default=0
        Extra likelihood optimisations from random starts (each L-BFGS-B run is capped at
        200 iterations).
    random_state : int or None, default=None
        Seed of the subset and of the restarts (None means 0).

    Attributes
    ----------
    kernel_ : str
        The kernel kept.
    log_marginal_likelihood_ : float
    length_scale_ : ndarray of shape (n_features,)
        In standardised input units.
    inv_length_ : ndarray of shape (n_features,)
    centers_ : ndarray of shape (m, n_features)
        Training points kept, standardised and divided by the length scales.
    alpha_ : ndarray of shape (m, n_outputs)
    kernel_params_ : ndarray of shape (3,)
        ``[kernel code, constant, noise]``.
    """

    family = "Kriging"
    _learned_arrays = ("centers", "inv_length", "alpha", "kernel_params", "length_scale")
    _learned_meta = ("kernel", "log_marginal_likelihood")
    _fast_fn = staticmethod(eval_kriging)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "kernel": [StrOptions(set(_CODES)), None],
        "noise": [Interval(Real, 0, None, closed="left"), None],
        "max_points": [Interval(Integral, 2, None, closed="left")],
        "subset": [StrOptions({"kmeans", "maximin"})],
        "n_restarts_optimizer": [Interval(Integral, 0, None, closed="left")],
    }

    def __init__(self, *, kernel=None, noise=None, max_points=1000, subset="kmeans",
                 n_restarts_optimizer=0, random_state=None):
        self.kernel = kernel
        self.noise = noise
        self.max_points = max_points
        self.subset = subset
        self.n_restarts_optimizer = n_restarts_optimizer
        self.random_state = random_state

    def _gp_kernel(self, name: str, nf: int):
        base = (RBFKernel(np.ones(nf), (1e-2, 1e3)) if name == "rbf"
                else Matern(np.ones(nf), (1e-2, 1e3), nu=1.5 if name == "matern32" else 2.5))
        k = ConstantKernel(1.0, (1e-2, 1e2)) * base
        if self.noise is None:
            k = k + WhiteKernel(1e-4, (1e-8, 1.0))
        return k

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        idx = select_subset(Xs, self.max_points, self.subset, seed)
        Xf, Yf = Xs[idx], Ys[idx]
        names = [self.kernel] if self.kernel is not None else ["rbf", "matern52"]
        best = None
        for name in names:
            gp = GaussianProcessRegressor(
                self._gp_kernel(name, Xs.shape[1]),
                alpha=1e-10 if self.noise is None else max(float(self.noise), 1e-10),
                normalize_y=False, optimizer=_lbfgs, n_restarts_optimizer=self.n_restarts_optimizer,
                random_state=seed)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", ConvergenceWarning)
                gp.fit(Xf, Yf)
            for w in caught:
                log.debug("Kriging(%s): %s", name, w.message)
            lml = float(gp.log_marginal_likelihood_value_)
            if best is None or lml > best[0]:
                best = (lml, name, gp)
        lml, name, gp = best
        k = gp.kernel_
        prod = k.k1 if self.noise is None else k
        constant = float(prod.k1.constant_value)
        ls = np.broadcast_to(np.asarray(prod.k2.length_scale, dtype=float), (Xs.shape[1],))
        noise = float(k.k2.noise_level) if self.noise is None else float(self.noise)
        self.kernel_ = name
        self.log_marginal_likelihood_ = lml
        self.length_scale_ = np.ascontiguousarray(ls, dtype=float)
        self.inv_length_ = 1.0 / self.length_scale_
        self.centers_ = np.ascontiguousarray(Xf * self.inv_length_)
        alpha = np.asarray(gp.alpha_, dtype=float)
        self.alpha_ = np.ascontiguousarray(alpha.reshape(len(idx), -1))
        self.kernel_params_ = np.array([float(_CODES[name]), constant, noise])

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        chk.array("inv_length", self.inv_length_, "f", (nf,), positive=True)
        chk.array("length_scale", self.length_scale_, "f", (nf,), positive=True)
        if chk.array("kernel_params", self.kernel_params_, "f", (3,)) and self.kernel_params_[0] not in (0.0, 1.0, 2.0):
            chk.problem(f"array 'kernel_params' has kernel code {self.kernel_params_[0]!r}, expected 0, 1 or 2")
        if chk.array("centers", self.centers_, "f", (None, nf)):
            chk.array("alpha", self.alpha_, "f", (self.centers_.shape[0], no))

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        K = kernel_matrix(Xs * self.inv_length_, self.centers_, int(self.kernel_params_[0]),
                          float(self.kernel_params_[1]))
        return K @ self.alpha_

    def _fast_arrays(self) -> tuple[str, ...]:
        return ("centers", "inv_length", "alpha", "kernel_params")
