"""Compiled single-sample evaluators of the five surrogate families (Numba, allocation-free).

Each ``eval_<family>(x_mean, x_scale, y_mean, y_scale, <family arrays>, <scratch>, x, out)``
is a pure ``numba.njit(cache=True)`` function over the arrays a fitted surrogate exports
(:meth:`Surrogate.fast_spec` returns it with the tuple of arrays it needs).  It scales ``x``
(shape ``(n_features,)``), evaluates the family's maths, unscales and writes ``out`` (shape
``(n_outputs,)``) in place.  Scratch arrays are owned by one spec: never share them between
two evaluators that may run concurrently.  A later stage may call these functions from its
own njit code to compose several surrogates into one compiled step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["FastEvaluator", "eval_polynomial", "eval_kriging", "eval_rbf", "eval_mars",
           "eval_ann", "eval_tree"]

#: Fast-math flags that let LLVM reorder sums (vectorised dot products and distances) but keep
#: NaN and infinity semantics, so a diverging input still shows as non-finite.
_REASSOC = {"reassoc", "contract"}
_SQRT3 = math.sqrt(3.0)
_SQRT5 = math.sqrt(5.0)


@njit(cache=True, nogil=True)
def _scale_in(x_mean, x_scale, x, xs):
    for j in range(x.shape[0]):
        xs[j] = (x[j] - x_mean[j]) / x_scale[j]


@njit(cache=True, nogil=True)
def _scale_out(y_mean, y_scale, out):
    for k in range(out.shape[0]):
        out[k] = out[k] * y_scale[k] + y_mean[k]


@njit(cache=True, nogil=True, fastmath=_REASSOC)
def _linear(coef, xs, out):
    for k in range(out.shape[0]):
        out[k] = coef[0, k]
    for j in range(xs.shape[0]):
        v = xs[j]
        for k in range(out.shape[0]):
            out[k] += v * coef[1 + j, k]


@njit(cache=True, nogil=True)
def eval_polynomial(x_mean, x_scale, y_mean, y_scale, exponents, coef, xs, powers, x, out):
    """Total-degree polynomial: ``sum_t coef[t] * prod_j xs_j**exponents[t, j]``.

    ``powers`` is scratch of shape ``(n_features, degree + 1)``, ``xs`` of ``(n_features,)``.
    """
    _scale_in(x_mean, x_scale, x, xs)
    nf = xs.shape[0]
    if powers.shape[1] == 2 and exponents.shape[0] == nf + 1:
        _linear(coef, xs, out)   # degree 1: rows are 1, x_0, ..., x_{nf-1} (monomial_exponents' order)
        _scale_out(y_mean, y_scale, out)
        return
    for j in range(nf):
        powers[j, 0] = 1.0
        for p in range(1, powers.shape[1]):
            powers[j, p] = powers[j, p - 1] * xs[j]
    out[:] = 0.0
    for t in range(exponents.shape[0]):
        v = 1.0
        for j in range(nf):
            v *= powers[j, exponents[t, j]]
        for k in range(out.shape[0]):
            out[k] += v * coef[t, k]
    _scale_out(y_mean, y_scale, out)


@njit(cache=True, nogil=True, fastmath=_REASSOC)
def eval_kriging(x_mean, x_scale, y_mean, y_scale, centers, inv_length, alpha, kernel_params,
                 xs, x, out):
    """Kriging mean: ``sum_i k(xs / l, centers_i) * alpha_i``; ``centers`` are already / l.

    ``kernel_params = [code, constant]`` with code 0 = RBF, 1 = Matérn 3/2, 2 = Matérn 5/2.
    """
    _scale_in(x_mean, x_scale, x, xs)
    nf = xs.shape[0]
    for j in range(nf):
        xs[j] *= inv_length[j]
    code = int(kernel_params[0])
    c = kernel_params[1]
    out[:] = 0.0
    for i in range(centers.shape[0]):
        d2 = 0.0
        for j in range(nf):
            t = xs[j] - centers[i, j]
            d2 += t * t
        if code == 0:
            kv = c * math.exp(-0.5 * d2)
        elif code == 1:
            d = _SQRT3 * math.sqrt(d2)
            kv = c * (1.0 + d) * math.exp(-d)
        else:
            d = _SQRT5 * math.sqrt(d2)
            kv = c * (1.0 + d + d * d / 3.0) * math.exp(-d)
        for k in range(out.shape[0]):
            out[k] += kv * alpha[i, k]
    _scale_out(y_mean, y_scale, out)


@njit(cache=True, nogil=True, fastmath=_REASSOC)
def eval_rbf(x_mean, x_scale, y_mean, y_scale, centers, coef, tail, kernel_params, xs, x, out):
    """RBF: ``sum_i phi(|xs - c_i|) coef_i + tail[0] + sum_j xs_j tail[1 + j]``.

    ``kernel_params = [code, smoothing]``; code 0 = thin-plate ``r^2 log r``, 1 = cubic ``r^3``.
    """
    _scale_in(x_mean, x_scale, x, xs)
    nf = xs.shape[0]
    code = int(kernel_params[0])
    for k in range(out.shape[0]):
        out[k] = tail[0, k]
    if tail.shape[0] > 1:
        for j in range(nf):
            for k in range(out.shape[0]):
                out[k] += xs[j] * tail[1 + j, k]
    for i in range(centers.shape[0]):
        d2 = 0.0
        for j in range(nf):
            t = xs[j] - centers[i, j]
            d2 += t * t
        r = math.sqrt(d2)
        if code == 0:
            phi = d2 * math.log(r) if r > 0.0 else 0.0
        else:
            phi = d2 * r
        for k in range(out.shape[0]):
            out[k] += phi * coef[i, k]
    _scale_out(y_mean, y_scale, out)


@njit(cache=True, nogil=True)
def eval_mars(x_mean, x_scale, y_mean, y_scale, term_var, term_kind, term_knot, coef, xs, x,
              out):
    """MARS: ``sum_t coef[t] * prod_f factor(t, f)``.

    ``term_kind`` per factor: 0 = none (1), 1 = linear ``x``, 2 = hinge ``max(0, x - knot)``,
    3 = mirrored hinge ``max(0, knot - x)``; ``term_var`` gives the feature of each factor.
    """
    _scale_in(x_mean, x_scale, x, xs)
    out[:] = 0.0
    for t in range(term_var.shape[0]):
        v = 1.0
        for f in range(term_var.shape[1]):
            kind = term_kind[t, f]
            if kind == 0:
                continue
            xv = xs[term_var[t, f]]
            if kind == 1:
                v *= xv
            elif kind == 2:
                v *= max(0.0, xv - term_knot[t, f])
            else:
                v *= max(0.0, term_knot[t, f] - xv)
        for k in range(out.shape[0]):
            out[k] += v * coef[t, k]
    _scale_out(y_mean, y_scale, out)


@njit(cache=True, nogil=True, fastmath=_REASSOC)
def eval_ann(x_mean, x_scale, y_mean, y_scale, weights, layout, work, x, out):
    """Tanh MLP with identity output; ``weights`` packs ``W_l`` (row-major) then ``b_l``.

    ``layout = [n_in, h_1, ..., n_out]``; ``work`` is scratch of shape ``(2, max(layout))``.
    """
    _scale_in(x_mean, x_scale, x, work[0, : x.shape[0]])
    src = 0
    pos = 0
    n_layers = layout.shape[0] - 1
    for layer in range(n_layers):
        n_in = layout[layer]
        n_out = layout[layer + 1]
        dst = 1 - src
        w0 = pos
        b0 = pos + n_in * n_out
        for o in range(n_out):
            acc = weights[b0 + o]
            for i in range(n_in):
                acc += work[src, i] * weights[w0 + i * n_out + o]
            if layer < n_layers - 1:
                acc = math.tanh(acc)
            work[dst, o] = acc
        pos = b0 + n_out
        src = dst
    for k in range(out.shape[0]):
        out[k] = work[src, k]
    _scale_out(y_mean, y_scale, out)


@njit(cache=True, nogil=True)
def eval_tree(x_mean, x_scale, y_mean, y_scale, feature, threshold, children, value, xs, x, out):
    """Regression tree: from the root, go left while ``xs[feature] <= threshold``, to a leaf.

    ``feature[n] < 0`` marks a leaf; ``children[n] = (left, right)``; ``value[n]`` is the
    node's (standardised) outputs.
    """
    _scale_in(x_mean, x_scale, x, xs)
    n = 0
    while feature[n] >= 0:
        n = children[n, 0] if xs[feature[n]] <= threshold[n] else children[n, 1]
    for k in range(out.shape[0]):
        out[k] = value[n, k]
    _scale_out(y_mean, y_scale, out)


class FastEvaluator:
    """Single-sample evaluator: ``ev(x)`` returns the surrogate's outputs for one input.

    Parameters
    ----------
    fn : numba dispatcher
        One of the ``eval_<family>`` functions.
    arrays : tuple of ndarray
        The arrays ``fn`` takes before ``x`` and ``out`` (from ``fast_spec()``).
    n_outputs : int
        Length of the output buffer.

    Notes
    -----
    ``__call__`` writes into one preallocated buffer and returns it (no allocation per
    call): copy the result if you keep it across calls.  ``x`` must be a float64 array of
    shape ``(n_features,)``.
    """

    __slots__ = ("fn", "arrays", "out")

    def __init__(self, fn, arrays: tuple[np.ndarray, ...], n_outputs: int):
        self.fn = fn
        self.arrays = arrays
        self.out = np.zeros(n_outputs)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Evaluate at ``x`` of shape ``(n_features,)``; returns the ``(n_outputs,)`` buffer."""
        self.fn(*self.arrays, x, self.out)
        return self.out
