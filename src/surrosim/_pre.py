"""Percentage relative error (paper eq. 1): the one formula every stage computes PRE with.

It assumes arrays of equal shape with time first and converts nothing, so each public name
built on it (``surrosim.evaluate.pre_series``, ``surrosim.decompose.tearing.pre``,
``surrosim.surrogates.percentage_relative_error``) keeps its own input checks and its own
default floor.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pre"]


def pre(y: np.ndarray, y_hat: np.ndarray, floor: float | np.ndarray) -> np.ndarray:
    """PRE(t) = (y − ŷ) / max(max|y|, floor) × 100 along axis 0 (paper eq. 1).

    Parameters
    ----------
    y, y_hat : ndarray of shape (T,) or (T, ...)
        Reference and compared series, time first.
    floor : float or ndarray broadcastable to ``y.shape[1:]``
        Lower bound on the denominator ``max|y|``, in the output's unit; it must be > 0
        where an output can stay at 0, or that column divides by zero.

    Returns
    -------
    ndarray of the shape of ``y``
        The signed error in percent of the reference's largest magnitude.

    Examples
    --------
    >>> import numpy as np
    >>> pre(np.array([2.0, -4.0]), np.array([1.0, -4.0]), 1e-9)
    array([25.,  0.])
    """
    den = np.maximum(np.max(np.abs(y), axis=0), floor)
    return (y - y_hat) / den * 100.0
