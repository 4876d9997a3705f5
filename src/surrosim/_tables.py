"""Tables against time: right-continuous linear interpolation that allows steps."""

from __future__ import annotations

import numpy as np

__all__ = ["interp_steps"]


def interp_steps(t: np.ndarray, tp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Values of the table ``(tp, fp)`` at ``t``: linear between stamps, end values held outside.

    ``tp`` is non-decreasing; two equal stamps in a row are a step: the first row ends the old
    value, the second starts the new one, which applies from that instant on.
    """
    j = np.searchsorted(tp, t, side="right")
    hi = np.clip(j, 1, tp.size - 1) if tp.size > 1 else np.zeros_like(j)
    lo = np.maximum(hi - 1, 0)
    span = tp[hi] - tp[lo]
    w = np.where(span > 0, (t - tp[lo]) / np.where(span > 0, span, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    out = fp[lo] + w * (fp[hi] - fp[lo])
    out = np.where(t >= tp[-1], fp[-1], out)
    return np.where(t < tp[0], fp[0], out)
