"""Polynomial regression surrogate: total-degree monomials with ridge, degree and alpha by GCV.

Polynomial response surfaces are the paper's cheapest family (section 5.4, ref. [30]).
"""

from __future__ import annotations

from itertools import combinations_with_replacement
from math import comb
from numbers import Integral, Real

import numpy as np
from sklearn.utils._param_validation import Interval

from ._base import Surrogate
from ._fast import eval_polynomial
from ._spec import LoadCheck

__all__ = ["Polynomial", "monomial_exponents"]

_ALPHA_GRID = np.concatenate([[0.0], np.logspace(-10, 2, 13)])


def monomial_exponents(n_features: int, degree: int) -> np.ndarray:
    """Exponents of all monomials of total degree <= ``degree``, shape (n_terms, n_features)."""
    rows = [np.zeros(n_features, dtype=np.int64)]
    for d in range(1, degree + 1):
        for combo in combinations_with_replacement(range(n_features), d):
            e = np.zeros(n_features, dtype=np.int64)
            for j in combo:
                e[j] += 1
            rows.append(e)
    return np.ascontiguousarray(np.array(rows, dtype=np.int64))


def _design(Xs: np.ndarray, exponents: np.ndarray) -> np.ndarray:
    """Monomial design matrix (n, n_terms); powers by repeated products as in the fast path."""
    n, nf = Xs.shape
    deg = int(exponents.max()) if exponents.size else 0
    powers = np.ones((n, nf, deg + 1))
    for p in range(1, deg + 1):
        powers[:, :, p] = powers[:, :, p - 1] * Xs
    phi = np.ones((n, exponents.shape[0]))
    for j in range(nf):
        phi *= powers[:, j, exponents[:, j]]
    return phi


def _centred_svd(Xs: np.ndarray, Ys: np.ndarray, E: np.ndarray):
    """SVD of the column-centred design without the constant: (s, Vt, mean, yc, U^T yc)."""
    phi = _design(Xs, E)[:, 1:]
    mu = phi.mean(axis=0)
    phi -= mu
    yc = Ys - Ys.mean(axis=0)
    if phi.shape[1] == 0:
        return np.zeros(0), np.zeros((0, 0)), mu, yc, np.zeros((0, Ys.shape[1]))
    U, s, Vt = np.linalg.svd(phi, full_matrices=False)
    return s, Vt, mu, yc, U.T @ yc


class Polynomial(Surrogate):
    """Polynomial response surface in standardised inputs, fitted by ridge least squares.

    Parameters
    ----------
    degree : int or None, default=None
        Total degree of the monomials. None: chosen in ``fit`` among 1..``max_degree``
        (keeping the number of terms below the number of samples and ``max_terms``) by
        generalised cross-validation (GCV), preferring the lowest degree within 1 % of the
        best score.
    alpha : float or None, default=None
        Ridge penalty per sample on the non-constant coefficients (the penalty is
        ``n_samples * alpha * |w|^2`` in standardised units). None: chosen by GCV on the
        grid ``{0} U logspace(-10, 2, 13)``.
    max_degree : int, default=4
        Largest degree tried when ``degree`` is None.
    max_terms : int, default=500
        Largest number of monomials tried when ``degree`` is None.
    random_state : int or None, default=None
        Unused (the fit is deterministic); kept for a uniform interface.

    Attributes
    ----------
    degree_ : int
    alpha_ : float
    exponents_ : ndarray of shape (n_terms, n_features), int64
    coef_ : ndarray of shape (n_terms, n_outputs)
        Coefficients in standardised units (row 0 is the constant).

    Notes
    -----
    GCV(alpha) = n RSS / (n - tr H)^2 from one SVD of the centred design matrix per degree.

    Examples
    --------
    >>> import numpy as np
    >>> X = np.random.default_rng(0).uniform(-1, 1, (50, 2))
    >>> m = Polynomial().fit(X, 1 + X[:, 0] * X[:, 1] ** 2)
    >>> int(m.degree_)
    3
    """

    family = "Polynomial"
    _learned_arrays = ("exponents", "coef")
    _learned_meta = ("degree", "alpha")
    _fast_fn = staticmethod(eval_polynomial)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "degree": [Interval(Integral, 0, None, closed="left"), None],
        "alpha": [Interval(Real, 0, None, closed="left"), None],
        "max_degree": [Interval(Integral, 1, None, closed="left")],
        "max_terms": [Interval(Integral, 1, None, closed="left")],
    }

    def __init__(self, *, degree=None, alpha=None, max_degree=4, max_terms=500,
                 random_state=None):
        self.degree = degree
        self.alpha = alpha
        self.max_degree = max_degree
        self.max_terms = max_terms
        self.random_state = random_state

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        n, nf = Xs.shape
        if self.degree is not None:
            degrees = [int(self.degree)]
        else:
            degrees = [d for d in range(1, self.max_degree + 1)
                       if comb(nf + d, d) <= min(self.max_terms, n - 1)] or [1]
        alphas = _ALPHA_GRID if self.alpha is None else np.array([float(self.alpha)])
        floor = 1e-12 * max(1.0, float(np.sum(Ys ** 2)))
        results = []
        for d in degrees:
            E = monomial_exponents(nf, d)
            s, _, mu, yc, UTy = _centred_svd(Xs, Ys, E)
            rss0 = float(np.sum(yc ** 2) - np.sum(UTy ** 2))
            for a in alphas:
                f = s ** 2 / (s ** 2 + n * a) if a > 0 else (s > s[0] * 1e-12).astype(float)
                rss = max(rss0, 0.0) + float(np.sum(((1.0 - f)[:, None] * UTy) ** 2))
                dof = 1.0 + float(np.sum(f))
                gcv = (n * rss + floor) / max(n - dof, 1e-3) ** 2
                results.append((gcv, d, float(a)))
        best_score = min(r[0] for r in results)
        d_best = min(r[1] for r in results if r[0] <= 1.01 * best_score)
        best = min((r for r in results if r[1] == d_best), key=lambda r: r[0])
        _, self.degree_, self.alpha_ = best
        self.degree_ = int(self.degree_)
        self.exponents_ = monomial_exponents(nf, self.degree_)
        s, Vt, mu, yc, UTy = _centred_svd(Xs, Ys, self.exponents_)
        a = self.alpha_
        if a > 0:
            g = s / (s ** 2 + n * a)
        else:
            g = np.where(s > s[0] * 1e-12, 1.0 / np.where(s > 0, s, 1.0), 0.0) if s.size else s
        w = Vt.T @ (g[:, None] * UTy) if s.size else np.zeros((0, Ys.shape[1]))
        coef = np.empty((self.exponents_.shape[0], Ys.shape[1]))
        coef[1:] = w
        coef[0] = Ys.mean(axis=0) - mu @ w
        self.coef_ = np.ascontiguousarray(coef)

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        chk.number("learned.alpha", self.alpha_, lo=0.0)
        ok = chk.integer("learned.degree", self.degree_, 0)
        if not chk.array("exponents", self.exponents_, "i", (None, nf), lo=0):
            return
        n_terms = self.exponents_.shape[0]
        chk.array("coef", self.coef_, "f", (n_terms, no))
        if ok and comb(nf + self.degree_, self.degree_) != n_terms:
            chk.problem(f"array 'exponents' has {n_terms} rows, expected the {comb(nf + self.degree_, self.degree_)} "
                        f"monomials of degree <= {self.degree_} in {nf} features")
        elif ok and not np.array_equal(self.exponents_, monomial_exponents(nf, self.degree_)):
            chk.problem(f"array 'exponents' is not the monomials of degree <= {self.degree_} in {nf} features "
                        "in surrosim's order")

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        return _design(Xs, self.exponents_) @ self.coef_

    def _scratch(self) -> tuple[np.ndarray, ...]:
        return (np.zeros(self.n_features_in_), np.zeros((self.n_features_in_, self.degree_ + 1)))
