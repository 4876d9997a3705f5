"""Shared validators that write error messages in one style: who, what, expected."""

from __future__ import annotations

import difflib
import keyword
import math
from collections.abc import Iterable

import numpy as np

from .errors import ValidationError

__all__ = ["check_name", "check_finite", "check_range", "did_you_mean", "as_2d", "check_positive",
           "is_number", "is_finite_number", "is_version"]


def is_number(x: object) -> bool:
    """True for an int or float that is not a bool (as JSON numbers arrive)."""
    return isinstance(x, int | float) and not isinstance(x, bool)


def is_finite_number(x: object) -> bool:
    """True for a finite int or float that is not a bool; an int beyond the float range is not."""
    try:
        return is_number(x) and math.isfinite(x)  # type: ignore[arg-type]
    except OverflowError:
        return False


def is_version(v: object, expected: int) -> bool:
    """True if a file's version field is the int ``expected`` (``true`` is not version 1)."""
    return type(v) is int and v == expected


def check_name(who: str, field: str, name: object) -> str:
    """Return ``name`` if it is a valid snake_case identifier, else raise ValidationError."""
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise ValidationError(f"{who}: {field} {name!r} is not a valid identifier (expected snake_case, e.g. 'engine_speed').")
    return name


def check_positive(who: str, field: str, value: float) -> float:
    """Return ``value`` as float if it is finite and > 0."""
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValidationError(f"{who}: {field} = {value!r} must be a finite number > 0.")
    return v


def check_finite(who: str, field: str, a: np.ndarray) -> np.ndarray:
    """Raise ValidationError naming the first non-finite entry of ``a``."""
    a = np.asarray(a, dtype=float)
    bad = ~np.isfinite(a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValidationError(f"{who}: {field} has a non-finite value {a[idx]!r} at index {idx}.")
    return a


def check_range(who: str, field: str, a: np.ndarray, lo: float, hi: float, unit: str = "") -> np.ndarray:
    """Raise ValidationError if any entry of ``a`` lies outside ``[lo, hi]``."""
    a = np.asarray(a, dtype=float)
    bad = (a < lo) | (a > hi)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        u = f" {unit}" if unit else ""
        raise ValidationError(
            f"{who}: {field} = {a[idx]:g}{u} at index {idx} is outside [{lo:g}, {hi:g}]{u}."
        )
    return a


def did_you_mean(name: str, candidates: Iterable[str]) -> str:
    """Return "; did you mean 'x'?" for the closest candidate, or an empty string."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def as_2d(who: str, field: str, a: object, n_cols: int | None = None) -> np.ndarray:
    """Return ``a`` as a C-contiguous float64 2-D array, checking the column count."""
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1) if n_cols in (None, 1) else arr.reshape(1, -1)
    if arr.ndim != 2:
        raise ValidationError(f"{who}: {field} must be 2-D (n_samples, n_features), got shape {arr.shape}.")
    if n_cols is not None and arr.shape[1] != n_cols:
        raise ValidationError(f"{who}: {field} has {arr.shape[1]} columns, expected {n_cols}.")
    return np.ascontiguousarray(arr)
