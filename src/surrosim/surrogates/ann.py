"""ANN surrogate: a small tanh multilayer perceptron trained by scikit-learn, own forward pass.

The paper starts its metamodelling with ANNs and keeps them in the final SBVDM (section 5.4,
refs. [32, 33]).
"""

from __future__ import annotations

import logging
import warnings
from numbers import Integral, Real

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import train_test_split
from sklearn.neural_network import MLPRegressor
from sklearn.utils._param_validation import Interval, StrOptions

from ._base import Surrogate
from ._fast import eval_ann
from ._spec import LoadCheck

__all__ = ["ANN"]

log = logging.getLogger(__name__)
_SIZES = ((16, 16), (32, 32))
_LBFGS_MAX_N = 5000


def pack_weights(coefs: list[np.ndarray], intercepts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Flatten MLP layers into ``(weights, layout)``: per layer ``W`` row-major then ``b``."""
    layout = np.array([coefs[0].shape[0]] + [w.shape[1] for w in coefs], dtype=np.int64)
    flat = np.concatenate([np.concatenate([w.ravel(), b.ravel()]) for w, b in zip(coefs, intercepts, strict=True)])
    return np.ascontiguousarray(flat, dtype=np.float64), layout


def unpack_weights(weights: np.ndarray, layout: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Inverse of :func:`pack_weights`: list of ``(W (n_in, n_out), b (n_out,))`` views."""
    layers, pos = [], 0
    for n_in, n_out in zip(layout[:-1], layout[1:], strict=True):
        W = weights[pos:pos + n_in * n_out].reshape(n_in, n_out)
        pos += n_in * n_out
        layers.append((W, weights[pos:pos + n_out]))
        pos += n_out
    return layers


class ANN(Surrogate):
    """Tanh multilayer perceptron with linear output, on standardised inputs and outputs.

    Parameters
    ----------
    hidden_layer_sizes : tuple of int or None, default=None
        Widths of the hidden layers. None: chosen between (16, 16) and (32, 32) by the mean
        squared error on a seeded hold-out of ``validation_fraction`` of the rows.
    alpha : float, default=1e-5
        L2 penalty (scikit-learn ``MLPRegressor.alpha``) in standardised units.
    solver : {"auto", "lbfgs", "adam"}, default="auto"
        "auto": L-BFGS up to 5,000 rows (accurate on small smooth data), Adam with early
        stopping above.
    max_iter : int, default=500
        Iterations (L-BFGS) or epochs (Adam).
    validation_fraction : float, default=0.25
        Hold-out share of the size selection.
    random_state : int or None, default=None
        Seed of initial weights, folds and batches (None means 0).

    Attributes
    ----------
    hidden_layer_sizes_ : list of int
    cv_mse_ : float or None
        Hold-out MSE (standardised units) of the chosen size, None if given.
    n_iter_ : int
        Iterations or epochs of the final training run.
    weights_ : ndarray of shape (n_weights,)
    layout_ : ndarray of shape (n_layers + 1,), int64
        ``[n_features, h_1, ..., n_outputs]``.
    """

    family = "ANN"
    _learned_arrays = ("weights", "layout")
    _learned_meta = ("hidden_layer_sizes", "cv_mse", "n_iter")
    _fast_fn = staticmethod(eval_ann)
    _parameter_constraints = {
        **Surrogate._parameter_constraints,
        "hidden_layer_sizes": [tuple, list, None],
        "alpha": [Interval(Real, 0, None, closed="left")],
        "solver": [StrOptions({"auto", "lbfgs", "adam"})],
        "max_iter": [Interval(Integral, 1, None, closed="left")],
        "validation_fraction": [Interval(Real, 0, 1, closed="neither")],
    }

    def __init__(self, *, hidden_layer_sizes=None, alpha=1e-5, solver="auto", max_iter=500,
                 validation_fraction=0.25, random_state=None):
        self.hidden_layer_sizes = hidden_layer_sizes
        self.alpha = alpha
        self.solver = solver
        self.max_iter = max_iter
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    def _mlp(self, sizes, n: int, seed: int) -> MLPRegressor:
        solver = self.solver if self.solver != "auto" else ("lbfgs" if n <= _LBFGS_MAX_N else "adam")
        return MLPRegressor(hidden_layer_sizes=tuple(sizes), activation="tanh", solver=solver,
                            alpha=self.alpha, max_iter=self.max_iter, random_state=seed,
                            early_stopping=solver == "adam", tol=1e-6,
                            max_fun=10 * self.max_iter)

    def _train(self, sizes, X, Y, seed) -> MLPRegressor:
        mlp = self._mlp(sizes, X.shape[0], seed)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            mlp.fit(X, Y)
        if caught:
            log.info("ANN %s: stopped at max_iter=%d before converging.", tuple(sizes), self.max_iter)
        return mlp

    def _fit(self, Xs: np.ndarray, Ys: np.ndarray, seed: int) -> None:
        n = Xs.shape[0]
        if self.hidden_layer_sizes is not None:
            sizes, cv_mse = [int(h) for h in self.hidden_layer_sizes], None
        else:
            n_te = min(max(1, int(round(self.validation_fraction * n))), n - 1)
            parts = [train_test_split(np.arange(n), test_size=n_te, random_state=seed)]
            scores = []
            for cand in _SIZES:
                err = [np.mean((self._train(cand, Xs[tr], Ys[tr], seed).predict(Xs[te]).reshape(len(te), -1)
                                - Ys[te]) ** 2) for tr, te in parts]
                scores.append(float(np.mean(err)))
            k = int(np.argmin(scores))
            sizes, cv_mse = list(_SIZES[k]), scores[k]
            log.debug("ANN: CV MSE %s -> %s", dict(zip(_SIZES, scores, strict=True)), sizes)
        mlp = self._train(sizes, Xs, Ys, seed)
        self.hidden_layer_sizes_, self.cv_mse_ = sizes, cv_mse
        self.n_iter_ = int(mlp.n_iter_)
        self.weights_, self.layout_ = pack_weights(mlp.coefs_, mlp.intercepts_)

    def _check_learned(self, chk: LoadCheck, nf: int, no: int) -> None:
        if not chk.array("layout", self.layout_, "i", (None,), lo=1):
            return
        sizes = [int(v) for v in self.layout_]
        if len(sizes) < 2 or sizes[0] != nf or sizes[-1] != no:
            chk.problem(f"array 'layout' = {sizes}, expected [{nf}, hidden sizes..., {no}]")
            return
        n_weights = sum(a * b + b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        chk.array("weights", self.weights_, "f", (n_weights,))

    def _predict(self, Xs: np.ndarray) -> np.ndarray:
        h = Xs
        layers = unpack_weights(self.weights_, self.layout_)
        for i, (W, b) in enumerate(layers):
            h = h @ W + b
            if i < len(layers) - 1:
                h = np.tanh(h)
        return h

    def _scratch(self) -> tuple[np.ndarray, ...]:
        return (np.zeros((2, int(self.layout_.max()))),)
