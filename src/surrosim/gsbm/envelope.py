"""The training domain a GSBM carries: a per-input box and an optional Mahalanobis radius.

Built from the training inputs (``Envelope.from_data``), checked once per step in the
real-time loop (``check(u)``, one compiled call, no allocation) and counting, per input,
the steps that left the domain: a surrogate outside its sampled domain extrapolates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numba import njit

from .._checks import as_2d, check_finite
from ..errors import ValidationError

__all__ = ["Envelope", "Excursion"]


@njit(cache=True, nogil=True)
def _check(u, lo, hi, flags, counts, mean, scale, prec, radius, z, tally):
    inside = True
    for j in range(u.shape[0]):
        out = not (lo[j] <= u[j] <= hi[j])   # NaN counts as outside
        flags[j] = out
        if out:
            counts[j] += 1
            inside = False
    if radius > 0.0:
        for j in range(u.shape[0]):
            z[j] = (u[j] - mean[j]) / scale[j]
        d2 = 0.0
        for i in range(u.shape[0]):
            acc = 0.0
            for j in range(u.shape[0]):
                acc += prec[i, j] * z[j]
            d2 += z[i] * acc
        if not d2 <= radius * radius:
            tally[2] += 1
            inside = False
    tally[0] += 1
    if not inside:
        tally[1] += 1
    return inside


@dataclass(frozen=True)
class Excursion:
    """One input of a whole run outside its training box (:meth:`Envelope.excursions`).

    Attributes
    ----------
    name : str
        The input column.
    steps : int
        Rows of the run with this input outside ``[lo, hi]`` (NaN counts as outside).
    first : int
        Index of the first such row.
    low, high : float
        Smallest and largest value of the input over the run (NaN if it was never finite).
    lo, hi : float
        The training box of the input.
    """

    name: str
    steps: int
    first: int
    low: float
    high: float
    lo: float
    hi: float

    def describe(self, dt: float | None = None, rows: int | None = None) -> str:
        """One sentence: which input left its training range, how far and for how long."""
        when = f"from t = {self.first * dt:g} s" if dt is not None else f"from row {self.first}"
        share = f" ({100.0 * self.steps / rows:.3g} % of the run)" if rows else ""
        return (f"input {self.name!r} ran over [{self.low:.6g}, {self.high:.6g}], outside its training range "
                f"[{self.lo:.6g}, {self.hi:.6g}], on {self.steps} steps{share} {when}: the GSBM extrapolates there.")

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict (``low``/``high`` may be NaN: JSON writers turn it into null)."""
        return asdict(self)


class Envelope:
    """Box ``lo <= u <= hi`` per input, optionally also ``|z|_P <= radius`` on standardised inputs.

    Parameters
    ----------
    names : sequence of str
        Input columns, in the order ``check`` takes them.
    lo, hi : ndarray of shape (n,)
        Box bounds (input units).
    mean, scale : ndarray of shape (n,) or None, default=None
        Standardisation of the Mahalanobis test.
    precision : ndarray of shape (n, n) or None, default=None
        Inverse correlation matrix of the standardised training inputs.
    radius : float, default=0.0
        Mahalanobis radius; 0 switches the test off.

    Attributes
    ----------
    counts : ndarray of int64, shape (n,)
        Checked steps with each input outside its box.
    flags : ndarray of bool, shape (n,)
        Per input, outside at the last check (reused buffer).
    n_checked, n_outside, n_outside_radius : int
        Steps checked, steps outside (box or radius), steps beyond the radius.
    """

    def __init__(self, names: Sequence[str], lo: Any, hi: Any, *, mean: Any = None, scale: Any = None,
                 precision: Any = None, radius: float = 0.0):
        self.names = tuple(names)
        n = len(self.names)
        self.lo = np.ascontiguousarray(lo, dtype=np.float64).reshape(-1)
        self.hi = np.ascontiguousarray(hi, dtype=np.float64).reshape(-1)
        if self.lo.shape != (n,) or self.hi.shape != (n,) or not np.all(self.lo <= self.hi):
            raise ValidationError(f"Envelope: lo/hi of shapes {self.lo.shape}/{self.hi.shape} must be ({n},) with lo <= hi for {list(self.names)}.")
        self.radius = float(radius)
        if not np.isfinite(self.radius) or self.radius < 0:
            raise ValidationError(f"Envelope: radius = {radius!r} must be finite and >= 0 (0 = no Mahalanobis test).")
        self.mean = np.zeros(n) if mean is None else np.ascontiguousarray(mean, dtype=np.float64).reshape(-1)
        self.scale = np.ones(n) if scale is None else np.ascontiguousarray(scale, dtype=np.float64).reshape(-1)
        self.precision = np.zeros((n, n)) if precision is None else np.ascontiguousarray(precision, dtype=np.float64)
        if self.radius > 0 and (self.mean.shape != (n,) or self.scale.shape != (n,) or self.precision.shape != (n, n)
                                or not np.all(self.scale > 0) or not np.all(np.isfinite(self.mean))
                                or not np.all(np.isfinite(self.scale)) or not np.all(np.isfinite(self.precision))):
            raise ValidationError(f"Envelope: the Mahalanobis test needs finite mean and scale > 0 of shape ({n},) and "
                                  f"finite precision of shape ({n}, {n}).")
        self.flags = np.zeros(n, dtype=np.bool_)
        self.counts = np.zeros(n, dtype=np.int64)
        self._z = np.zeros(n)
        self._tally = np.zeros(3, dtype=np.int64)

    @classmethod
    def from_data(cls, names: Sequence[str], inputs: Any, *, percentiles: tuple[float, float] | None = None,
                  radius_quantile: float | None = None) -> Envelope:
        """The envelope of training inputs.

        Parameters
        ----------
        names : sequence of str
        inputs : ndarray of shape (N, n), or a list of (T_s, n) arrays
            Every training row's external inputs.
        percentiles : (float, float) or None, default=None
            Box from these percentiles (e.g. ``(0.5, 99.5)``) instead of min/max.
        radius_quantile : float in (0, 1] or None, default=None
            Also test the Mahalanobis distance of the standardised inputs against this
            quantile of the training rows' distances (e.g. 0.999); None: box only.
        """
        parts = [inputs] if isinstance(inputs, np.ndarray) else list(inputs)
        X = check_finite("Envelope.from_data", "inputs", np.vstack([as_2d("Envelope.from_data", "inputs", p, len(names)) for p in parts]))
        if X.shape[0] < 2:
            raise ValidationError(f"Envelope.from_data: {X.shape[0]} rows; give at least 2 training rows.")
        if percentiles is None:
            lo, hi = X.min(axis=0), X.max(axis=0)
        else:
            a, b = (float(p) for p in percentiles)
            if not 0 <= a < b <= 100:
                raise ValidationError(f"Envelope.from_data: percentiles = {percentiles!r}, expected 0 <= low < high <= 100.")
            lo, hi = np.percentile(X, a, axis=0), np.percentile(X, b, axis=0)
        if radius_quantile is None:
            return cls(names, lo, hi)
        if not 0 < float(radius_quantile) <= 1:
            raise ValidationError(f"Envelope.from_data: radius_quantile = {radius_quantile!r}, expected in (0, 1].")
        mean = X.mean(axis=0)
        std = X.std(axis=0)
        scale = np.where(std > 0, std, 1.0)
        Z = (X - mean) / scale
        prec = np.linalg.pinv(np.atleast_2d(np.cov(Z, rowvar=False)), hermitian=True)
        d = np.sqrt(np.maximum(np.einsum("ij,jk,ik->i", Z, prec, Z), 0.0))
        radius = float(np.quantile(d, float(radius_quantile)))
        return cls(names, lo, hi, mean=mean, scale=scale, precision=prec, radius=max(radius, 1e-12))

    def check(self, u: np.ndarray) -> bool:
        """True if ``u`` (n,) float64 lies inside; updates ``flags`` and the counters.

        Raises
        ------
        ValidationError
            If ``u`` does not hold one value per input (no input goes unchecked).
        """
        if u.ndim != 1 or len(u) != len(self.names):   # the compiled check reads lo/hi by u's length
            raise ValidationError(f"Envelope.check: u has shape {u.shape}, expected {self.lo.shape} "
                                  f"(one value per input {list(self.names)}).")
        return bool(_check(u, self.lo, self.hi, self.flags, self.counts, self.mean, self.scale,
                           self.precision, self.radius, self._z, self._tally))

    @property
    def n_checked(self) -> int:
        """Steps checked since the last ``reset_counts``."""
        return int(self._tally[0])

    @property
    def n_outside(self) -> int:
        """Steps with any input outside the box or beyond the radius."""
        return int(self._tally[1])

    @property
    def n_outside_radius(self) -> int:
        """Steps beyond the Mahalanobis radius."""
        return int(self._tally[2])

    def reset_counts(self) -> None:
        """Zero every counter and flag."""
        self.counts[:] = 0
        self.flags[:] = False
        self._tally[:] = 0

    def summary(self) -> dict[str, Any]:
        """JSON-ready counts: steps checked and outside, and per input the steps outside its box."""
        return {"checked": self.n_checked, "outside": self.n_outside, "outside_radius": self.n_outside_radius,
                "per_input": {c: int(n) for c, n in zip(self.names, self.counts, strict=True)}}

    def to_arrays(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """JSON metadata and arrays of the domain (not the counters)."""
        return ({"names": list(self.names), "radius": self.radius},
                {"lo": self.lo, "hi": self.hi, "mean": self.mean, "scale": self.scale, "precision": self.precision})

    @classmethod
    def from_arrays(cls, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Envelope:
        """Rebuild from :meth:`to_arrays` output."""
        return cls(meta["names"], arrays["lo"], arrays["hi"], mean=arrays["mean"], scale=arrays["scale"],
                   precision=arrays["precision"], radius=meta["radius"])

    def excursions(self, inputs: Any) -> list[Excursion]:
        """The inputs of a whole run that leave their training box, in column order.

        Vectorised over the run and pure: the counters of :meth:`check` are not touched.

        Parameters
        ----------
        inputs : ndarray of shape (T, n)
            Every step's input vector, columns :attr:`names`.

        Returns
        -------
        list of Excursion
            One per input outside its box on at least one row; empty if the run stayed inside.
        """
        X = np.asarray(inputs, dtype=np.float64)
        n = len(self.names)
        if X.ndim != 2 or X.shape[1] != n:
            raise ValidationError(f"Envelope.excursions: inputs of shape {X.shape}, expected (T, {n}) with columns "
                                  f"{list(self.names)}.")
        with np.errstate(invalid="ignore"):
            outside = ~((X >= self.lo) & (X <= self.hi))
        found = []
        for j in np.flatnonzero(outside.any(axis=0)):
            col = X[:, j]
            fin = col[np.isfinite(col)]
            low, high = (float(fin.min()), float(fin.max())) if fin.size else (math.nan, math.nan)
            found.append(Excursion(self.names[j], int(outside[:, j].sum()), int(np.argmax(outside[:, j])),
                                   low, high, float(self.lo[j]), float(self.hi[j])))
        return found
