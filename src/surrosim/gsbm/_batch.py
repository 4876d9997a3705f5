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
        ``stride`` (cascade steps per map step: the map runs every step on rows ``stride`` apart).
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
    il = [[lag * st["stride"] for lag in st["il"]] for st in stages]
    ol = [[lag * st["stride"] for lag in st["ol"]] for st in stages]
    HU = [np.zeros((S, max(a, default=0) + 1, len(st["gi"]))) for a, st in zip(il, stages, strict=True)]
    HY = [np.repeat(np.tile(V0[st["si"]], (S, 1))[:, None, :], max(b, default=1), axis=1)
          for b, st in zip(ol, stages, strict=True)]
    torn = [np.asarray(st["gt"], dtype=bool) for st in stages]
    Y = np.empty((S, T, len(oi)))
    for t in range(T):
        VP = V.copy()
        V[:, :n_in] = U[:, t]
        for k, st in enumerate(stages):
            gi = np.asarray(st["gi"], dtype=np.int64)
            u = np.where(torn[k], VP[:, gi], V[:, gi])
            HU[k][:, 1:] = HU[k][:, :-1].copy()
            HU[k][:, 0] = u
            if t == 0:
                HU[k][:, 1:] = u[:, None, :]
                continue
            X = np.hstack([HU[k][:, lag] for lag in il[k]] + [HY[k][:, lag - 1] for lag in ol[k]])
            out = _batch_predict(st["estimator"], X, len(st["si"]))
            if st["increment"]:
                out = out + HY[k][:, st["stride"] - 1]
            r = st["round"] == 1
            if r.any():
                out[:, r] = np.round(out[:, r])
            HY[k][:, 1:] = HY[k][:, :-1].copy()
            HY[k][:, 0] = out
            V[:, st["si"]] = out
        Y[:, t] = V[:, oi]
    return Y
