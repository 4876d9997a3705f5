"""Checks of a loaded model's arrays against what its kernels assume: dtype, shape, finiteness, index ranges.

A file's hashes prove it intact, not written by surrosim: anyone who can write the file can
re-hash an edited one.  So every family checks what it loads before the NumPy or compiled
code reads it (an index out of range there is a segfault, a cycle a hang).  Problems are
collected and raised once, as one :class:`~surrosim.errors.ModelFileError`.
"""

from __future__ import annotations

from numbers import Integral, Real
from typing import Any

import numpy as np

from ..errors import ModelFileError

__all__ = ["LoadCheck"]

_DTYPES = {"f": np.dtype(np.float64), "i": np.dtype(np.int64)}


def _shape(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


class LoadCheck:
    """Collects the problems of one loaded model; :meth:`done` raises them together.

    Parameters
    ----------
    who : str
        Prefix of the message, e.g. ``"Tree.from_arrays"``.
    """

    def __init__(self, who: str):
        self.who = who
        self.problems: list[str] = []

    def problem(self, text: str) -> None:
        """Record one problem (a sentence without the ``who`` prefix)."""
        self.problems.append(text)

    def array(self, name: str, a: Any, kind: str, shape: tuple[int | None, ...], *, lo: float | None = None,
              hi: float | None = None, positive: bool = False) -> bool:
        """Check array ``name``: dtype (``"f"`` float64, ``"i"`` int64), shape (None: any), finite, in ``[lo, hi]``.

        Returns True if the array passed, so that checks built on its shape or values may run.
        """
        if not isinstance(a, np.ndarray) or a.dtype != _DTYPES[kind]:
            got = a.dtype if isinstance(a, np.ndarray) else type(a).__name__
            self.problem(f"array {name!r} has dtype {got}, expected {_DTYPES[kind]}")
            return False
        if a.ndim != len(shape) or any(s is not None and n != s for n, s in zip(a.shape, shape, strict=False)):
            self.problem(f"array {name!r} has shape {a.shape}, expected {_shape(shape)}")
            return False
        if kind == "f":
            bad = ~np.isfinite(a)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                self.problem(f"array {name!r} holds {a[idx].item()!r} at index {idx}, expected finite values")
                return False
        tests = [(a <= 0, "> 0")] if positive else []
        tests += [(a < lo, f">= {lo:g}")] if lo is not None else []
        tests += [(a > hi, f"<= {hi:g}")] if hi is not None else []
        for bad, want in tests:
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                self.problem(f"array {name!r} holds {a[idx].item()!r} at index {idx}, expected values {want}")
                return False
        return True

    def integer(self, name: str, v: Any, lo: int, hi: int | None = None) -> bool:
        """Check metadata field ``name`` is an integer in ``[lo, hi]`` (hi None: no upper bound)."""
        if isinstance(v, bool) or not isinstance(v, Integral) or v < lo or (hi is not None and v > hi):
            rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
            self.problem(f"field {name!r} = {v!r}, expected an integer {rng}")
            return False
        return True

    def number(self, name: str, v: Any, lo: float | None = None) -> bool:
        """Check metadata field ``name`` is a finite number (>= lo when given), or None where allowed by the caller."""
        if isinstance(v, bool) or not isinstance(v, Real) or not np.isfinite(float(v)) or (lo is not None and v < lo):
            want = "a finite number" + (f" >= {lo:g}" if lo is not None else "")
            self.problem(f"field {name!r} = {v!r}, expected {want}")
            return False
        return True

    def done(self) -> None:
        """Raise every recorded problem as one ModelFileError (one line); nothing if there is none."""
        if self.problems:
            n = len(self.problems)
            raise ModelFileError(f"{self.who}: {n} problem{'s' if n != 1 else ''} in the stored model: "
                                 + "; ".join(self.problems) + " (file edited or not written by surrosim).")
