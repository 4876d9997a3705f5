"""MARS surrogate: pyearth's forward pass and GCV pruning, exported to hinge-product arrays.

Multivariate adaptive regression splines are one of the paper's five families (section 5.4,
ref. [20]).  pyearth finds the basis; evaluation is our own, from the exported arrays.
"""

from __future__ import annotations

from numbers import Integral, Real

import numpy as np
from pyearth import Earth
from pyearth._basis import ConstantBasisFunction, HingeBasisFunction, LinearBasisFunction
from sklearn.utils._param_validation import Interval

from ..errors import ValidationError
from ._base import Surrogate
from ._fast import eval_mars
from ._spec import LoadCheck

__all__ = ["MARS"]


def _factors(bf) -> list[tuple[int, int, float]]:
    """(variable, kind, knot) of each factor of one pyearth basis function, root excluded."""
    out = []
    while bf is not None:
        if isinstance(bf, HingeBasisFunction):
            out.append((int(bf.get_variable()), 3 if bf.get_reverse() else 2, float(bf.get_knot())))
        elif isinstance(bf, LinearBasisFunction):
            out.append((int(bf.get_variable()), 1, 0.0))
        elif not isinstance(bf, ConstantBasisFunction):
            raise ValidationError(f"MARS: pyearth basis function {type(bf).__name__} is not "
                                  "supported (expected constant, linear or hinge factors).")
        bf = bf.get_parent()
    return sorted(out)


class MARS(Surrogate):
    """Multivariate adaptive regression splines (Friedman 1991) via pyearth, one per output.

    Parameters
    ----------
    max_degree : int, default=2
        Largest number of hinge/linear factors in one term (2 allows pairwise interactions).
    max_terms : int or None, default=None
        Terms of the forward pass; None: ``min(2 * n_features + m // 10, 100)`` with ``m``
        the rows the pass sees (pyearth's own cap is 400; the forward pass costs grow with the
        square of the terms, and 100 hinge terms already cover the vehicle's step maps).
    penalty : float or None, default=None
        GCV cost per knot in the pruning pass; None: pyearth's 3.0 (2.0 when additive).
    max_points : int or None, default=5000
        Rows the forward and pruning passes see: a seeded uniform sample of that many rows
        when there are more (pyearth's forward pass grows with rows x features x terms and
        took tens of minutes on 50,000 vehicle rows); None uses every row. The coefficients
        are then refitted on every row.
    random_state : int or None, default=None
        Seed of the row sample (pyearth itself is deterministic).

    Attributes
    ----------
    term_var_ : ndarray of shape (n_terms, max_degree), int64
        Feature of each factor (0 where unused).
    term_kind_ : ndarray of shape (n_terms, max_degree), int64
        0 = none, 1 = linear ``x``, 2 = ``max(0, x - knot)``, 3 = ``max(0, knot - x)``.
    term_knot_ : ndarray of shape (n_terms, max_degree)
        Knots in standardised input units.
    coef_ : ndarray of shape (n_terms, n_outputs)
        Terms are shared between outputs where identical; a term unused by an output has
        coefficient 0 there.

    Notes
    -----
    Each output gets its own forward pass and GCV pruning (pyearth); the terms of all
    outputs are merged, so the fast path evaluates each distinct term once.  The coefficients
    of each output are then refitted on its own terms by minimum-norm least squares, which
    keeps them bounded where pyearth leaves nearly collinear terms (rounding would otherwise
    be amplified by cancelling coefficients of order 1e12).
    """

    family = "MARS"
    _learned_arrays = ("term_var", "term_kind", "term_knot", "coef")
    _learned_meta = ()
    _fast_fn = staticmethod(eval_mars)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "max_degree": [Interval(Integral, 1, None, closed="left")],
        "max_terms": [Interval(Integral, 1, None, closed="left"), None],
        "penalty": [Interval(Real, 0, None, closed="left"), None],
        "max_points": [Interval(Integral, 10, None, closed="left"), None],
    }

    def __init__(self, *, max_degree=2, max_terms=None, penalty=None, max_points=5000, random_state=None):
        self.max_degree = max_degree
        self.max_terms = max_terms
        self.penalty = penalty
        self.max_points = max_points
        self.random_state = random_state

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        terms: dict[tuple, int] = {(): 0}
        coefs: list[dict[int, float]] = []
        rows = np.arange(Xs.shape[0])
        if self.max_points is not None and Xs.shape[0] > self.max_points:
            rows = np.sort(np.random.default_rng(seed).choice(Xs.shape[0], self.max_points, replace=False))
        for k in range(Ys.shape[1]):
            max_terms = self.max_terms if self.max_terms is not None else min(2 * Xs.shape[1] + rows.size // 10, 100)
            earth = Earth(max_degree=self.max_degree, max_terms=max_terms,
                          penalty=self.penalty).fit(Xs[rows], Ys[rows, k])
            col: dict[int, float] = {}
            i = 0
            for bf in earth.basis_:
                if bf.is_pruned():
                    continue
                key = tuple(_factors(bf))
                t = terms.setdefault(key, len(terms))
                col[t] = col.get(t, 0.0) + float(earth.coef_[0, i])
                i += 1
            coefs.append(col)
        T, D = len(terms), max(1, self.max_degree)
        self.term_var_ = np.zeros((T, D), dtype=np.int64)
        self.term_kind_ = np.zeros((T, D), dtype=np.int64)
        self.term_knot_ = np.zeros((T, D))
        for key, t in terms.items():
            for f, (v, kind, knot) in enumerate(key):
                self.term_var_[t, f], self.term_kind_[t, f], self.term_knot_[t, f] = v, kind, knot
        # pyearth's own coefficients can be huge and cancelling when two kept terms are
        # (nearly) collinear; refit each output on its own terms by minimum-norm least
        # squares (same fitted values, bounded coefficients).
        self.coef_ = np.zeros((T, Ys.shape[1]))
        B = self._basis(Xs)
        for k, col in enumerate(coefs):
            used = np.array(sorted(col), dtype=np.int64)
            sol, *_ = np.linalg.lstsq(B[:, used], Ys[:, k], rcond=1e-10)
            self.coef_[used, k] = sol

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        if not chk.array("term_var", self.term_var_, "i", (None, None), lo=0, hi=nf - 1):
            return
        shape = self.term_var_.shape
        chk.array("term_kind", self.term_kind_, "i", shape, lo=0, hi=3)
        chk.array("term_knot", self.term_knot_, "f", shape)
        chk.array("coef", self.coef_, "f", (shape[0], no))

    def _basis(self, Xs: np.ndarray) -> np.ndarray:
        B = np.ones((Xs.shape[0], self.term_var_.shape[0]))
        for f in range(self.term_var_.shape[1]):
            kind, knot = self.term_kind_[:, f], self.term_knot_[:, f]
            xv = Xs[:, self.term_var_[:, f]]
            fac = np.where(kind == 1, xv, 1.0)
            fac = np.where(kind == 2, np.maximum(0.0, xv - knot), fac)
            fac = np.where(kind == 3, np.maximum(0.0, knot - xv), fac)
            B *= fac
        return B

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        return self._basis(Xs) @ self.coef_
