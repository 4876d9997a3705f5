"""Safe surrogate files: JSON metadata + NumPy arrays through ``surrosim._safeio``, no pickle.

The file kind is ``"surrogate/<Family>"`` (``Family.kind`` in :mod:`.registry`, the one list of
families); loading verifies format, version, kind and the SHA-256 of every array and of the
metadata before rebuilding the estimator from its arrays.
"""

from __future__ import annotations

import os
from pathlib import Path

from .._safeio import load_arrays, save_arrays
from ..errors import ModelFileError
from ._base import Surrogate
from .registry import FAMILIES, REGISTRY

__all__ = ["save_surrogate", "load_surrogate", "FAMILIES"]


def save_surrogate(est: Surrogate, path: str | os.PathLike) -> Path:
    """Write a fitted surrogate atomically to ``path`` (conventionally ``*.npz``).

    Parameters
    ----------
    est : Surrogate
        A fitted surrogate of a registered family (Polynomial, Kriging, RBF, MARS, ANN, Tree).
    path : path-like

    Returns
    -------
    path : Path

    Raises
    ------
    ModelFileError
        If ``est`` is not of a registered family.
    """
    if not isinstance(est, Surrogate) or est.family not in FAMILIES:
        raise ModelFileError(f"save_surrogate: {type(est).__name__} is not a surrosim surrogate "
                             f"(expected one of {sorted(FAMILIES)}).")
    meta, arrays = est.to_arrays()
    return save_arrays(path, REGISTRY[est.family].kind, meta, arrays)


def load_surrogate(path: str | os.PathLike, family: str | None = None) -> Surrogate:
    """Load a surrogate saved by :func:`save_surrogate`, bit-identical, executing no code.

    Parameters
    ----------
    path : path-like
    family : str or None, default=None
        If given, insist on this registered family ("Polynomial", "Kriging", "RBF", "MARS", "ANN", "Tree").

    Raises
    ------
    ModelFileError
        If the file is missing, corrupt, truncated, foreign, of another version, or holds
        another kind or family.
    """
    if family is not None and family not in FAMILIES:
        raise ModelFileError(f"load_surrogate: family {family!r} is not one of {sorted(FAMILIES)}.")
    meta, arrays = load_arrays(path, None if family is None else REGISTRY[family].kind)
    fam = meta.get("family") if isinstance(meta, dict) else None
    if fam not in FAMILIES:
        raise ModelFileError(f"load_surrogate({str(path)!r}): file holds {fam!r}, expected a "
                             f"surrogate of family {sorted(FAMILIES)}.")
    try:
        return FAMILIES[fam].from_arrays(meta, arrays)
    except ModelFileError as exc:
        raise ModelFileError(f"load_surrogate({str(path)!r}): {exc}") from exc
