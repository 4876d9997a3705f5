"""Percentage relative error (paper eq. 1) per output, with documented denominator floors."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .._pre import pre
from ..errors import ValidationError

__all__ = ["pre_series", "pre_summary", "PreSummary", "DEFAULT_FLOORS"]

# Floors on max|y| (SI units) for outputs that stay near zero in some scenarios: without them
# a 1e-6 rad roll in straight driving would give a huge PRE for a harmless deviation. Each is
# about 5-10 % of the output's typical range in the paper's manoeuvres.
DEFAULT_FLOORS: dict[str, float] = {
    "longitudinal_velocity": 1.0,      # m/s
    "lateral_velocity": 0.1,           # m/s
    "longitudinal_acceleration": 0.5,  # m/s^2
    "lateral_acceleration": 0.5,       # m/s^2
    "vertical_acceleration": 0.5,      # m/s^2
    "yaw_rate": 0.02,                  # rad/s (~1.1 deg/s)
    "bounce": 0.002,                   # m
    "roll": 0.002,                     # rad (~0.11 deg)
    "pitch": 0.002,                    # rad
}


def pre_series(y: np.ndarray, y_hat: np.ndarray, floor: float | np.ndarray = 0.0) -> np.ndarray:
    """PRE(t) = (y − ŷ) / max(max|y|, floor) × 100, along axis 0 (paper eq. 1).

    Parameters
    ----------
    y, y_hat : ndarray of shape (T,) or (T, n_outputs)
        Reference and predicted series.
    floor : float or ndarray of shape (n_outputs,), default=0.0
        Lower bound on the denominator, in the output's unit; floors below 1e-300 count as
        1e-300, so an output that stays at 0 gives a finite PRE.

    Notes
    -----
    The formula is :func:`surrosim._pre.pre`, shared with ``surrosim.decompose.tearing.pre``
    and ``surrosim.surrogates.percentage_relative_error``.
    """
    y = np.asarray(y, dtype=float)
    yh = np.asarray(y_hat, dtype=float)
    if y.shape != yh.shape:
        raise ValidationError(f"pre_series: y has shape {y.shape} but y_hat has {yh.shape}.")
    return pre(y, yh, np.maximum(floor, 1e-300))


@dataclass(frozen=True)
class PreSummary:
    """Mean and max |PRE| of one output, and whether it meets the acceptance bounds."""

    output: str
    mean_abs: float
    max_abs: float
    floor: float
    accepted: bool

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"output": self.output, "mean_abs_pre": self.mean_abs, "max_abs_pre": self.max_abs,
                "floor": self.floor, "accepted": self.accepted}


def pre_summary(y: np.ndarray, y_hat: np.ndarray, names: Sequence[str], *,
                floors: Mapping[str, float] | None = None, max_bound: float = 20.0,
                mean_bound: float = 10.0) -> list[PreSummary]:
    """Mean and max |PRE| per output with acceptance (paper: max ≤ 20 %, mean ≤ 10 %).

    A non-finite prediction counts as an infinite error (never accepted).
    """
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    yh = np.asarray(y_hat, dtype=float).reshape(len(y_hat), -1)
    if y.shape[1] != len(names):
        raise ValidationError(f"pre_summary: {y.shape[1]} columns but {len(names)} names.")
    fl = {**DEFAULT_FLOORS, **(floors or {})}
    out = []
    for j, name in enumerate(names):
        f = float(fl.get(name, 0.0))
        if not np.all(np.isfinite(yh[:, j])):
            out.append(PreSummary(name, float("inf"), float("inf"), f, False))
            continue
        e = np.abs(pre_series(y[:, j], yh[:, j], f))
        mean, mx = float(e.mean()), float(e.max())
        out.append(PreSummary(name, mean, mx, f, bool(mx <= max_bound and mean <= mean_bound)))
    return out
