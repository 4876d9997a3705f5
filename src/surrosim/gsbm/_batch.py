"""Uncompiled cascade free run over a batch of scenarios in lockstep (NumPy matrix products).

This is the reference path the compiled step is tested against, and the batch path of
``GSBM.simulate`` for several scenarios: at each step every stage predicts all scenarios
with one call of its family's array path.  Same semantics as the compiled step.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..surrogates.step_map import _batch_predict

__all__ = ["run_batch"]


def run_batch(stages: list[dict[str, Any]], V0: np.ndarray, oi: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Free run of ``S`` scenarios from the reset state ``V0``.

    Parameters
    ----------
    stages : list of dict
        Per stage: ``estimator`` (fitted regressor), ``gi``, ``gt``, ``si`` (gather indices,
        torn flags, scatter indices), ``il``, ``ol`` (lags in map steps), ``increment`` (bool),
        ``stride`` (cascade steps per map step: the map runs at the steps divisible by it and
        its outputs continue linearly in between), ``phase`` (the map runs at the steps ``t`` with
        ``t - phase`` divisible by ``stride``), ``round`` (int8 flags of rounded outputs), ``lo``, ``hi`` (the range each output is held in).
    V0 : ndarray of shape (n_signals,)
        Signals after reset (initial stage outputs in place).
    oi : ndarray of int, shape (n_out,)
        Signal indices of the model outputs.
    U : ndarray of shape (S, T, n_in)
        External inputs of each scenario.

    Returns
    -------
    Y : ndarray of shape (S, T, n_out)
    """
    S, T, n_in = U.shape
    V = np.tile(V0, (S, 1))
    HU = [np.zeros((S, max(st["il"], default=0) + 1, len(st["gi"]))) for st in stages]
    HY = [np.repeat(np.tile(V0[st["si"]], (S, 1))[:, None, :], max(st["ol"], default=1), axis=1) for st in stages]
    last = [[V[:, st["si"]].copy(), V[:, st["si"]].copy()] for st in stages]
    torn = [np.asarray(st["gt"], dtype=bool) for st in stages]
    Y = np.empty((S, T, len(oi)))
    for t in range(T):
        VP = V.copy()
        V[:, :n_in] = U[:, t]
        for k, st in enumerate(stages):
            gi = np.asarray(st["gi"], dtype=np.int64)
            r = st["round"] == 1
            m = (t - st["phase"]) % st["stride"]
            if t > 0 and m:   # between the map's steps: along its last slope
                y0, y1 = last[k]
                w = m / st["stride"]
                V[:, st["si"]] = np.where(r, y1, y1 + (y1 - y0) * w)
                continue
            u = np.where(torn[k], VP[:, gi], V[:, gi])
            HU[k][:, 1:] = HU[k][:, :-1].copy()
            HU[k][:, 0] = u
            if t == 0:
                HU[k][:, 1:] = u[:, None, :]
                continue
            X = np.hstack([HU[k][:, lag] for lag in st["il"]] + [HY[k][:, lag - 1] for lag in st["ol"]])
            out = _batch_predict(st["estimator"], X, len(st["si"]))
            if st["increment"]:
                out = out + HY[k][:, 0]
            if r.any():
                out[:, r] = np.round(out[:, r])
            out = np.clip(out, st["lo"], st["hi"])
            HY[k][:, 1:] = HY[k][:, :-1].copy()
            HY[k][:, 0] = out
            V[:, st["si"]] = out
            last[k] = [last[k][1], out.copy()]
        Y[:, t] = V[:, oi]
    return Y
