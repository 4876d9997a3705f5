"""Where surrosim keeps what it can recompute: one cache folder, ``$SURROSIM_CACHE`` or ``~/.cache/surrosim``.

Each user takes a subfolder (``systems``: a System's generated step modules and their Numba
caches; ``gsbm``: a GSBM cascade's, see :mod:`surrosim._codegen`; ``analyze``: the vehicle's
measured coupling strengths; ``scenarios``: the bundled vehicle scenarios, built closed loop on
the reference; ``vehicles``: the vehicle GSBM's generated step). Deleting the folder loses
nothing but time. What is cached from a computation
is keyed by what it depends on, the code among it (:func:`source_digest`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["cache_dir", "source_digest", "value_digest", "CACHE_VARIABLE"]

#: Environment variable naming the cache folder (default ``~/.cache/surrosim``).
CACHE_VARIABLE = "SURROSIM_CACHE"


def cache_dir(name: str) -> Path:
    """The cache subfolder ``name``: ``$SURROSIM_CACHE/<name>``, else ``~/.cache/surrosim/<name>``.

    The folder is not created; the environment is read at each call, so a test or a build can
    point it elsewhere.

    Parameters
    ----------
    name : str
        Subfolder of one kind of cached data (e.g. ``"systems"``, ``"analyze"``).
    """
    return Path(os.environ.get(CACHE_VARIABLE, Path.home() / ".cache" / "surrosim")) / name


def source_digest(*packages: str) -> str:
    """SHA-256 of the Python sources of surrosim's ``packages`` (e.g. ``"system"``, ``"vehicle"``) and its version.

    ``"."`` names the modules at the package's top (the shared helpers: ``_tables``,
    ``_checks``, ``_codegen``, ...). A result computed by that code is stale once any of its
    files changes: keys of cached results include this digest.
    """
    from . import __version__

    h = hashlib.sha256(__version__.encode())
    root = Path(__file__).resolve().parent
    for pkg in packages:
        for f in sorted((root / pkg).glob("*.py")):
            h.update(f"{pkg}/{f.name}".encode())
            h.update(f.read_bytes())
    return h.hexdigest()


def value_digest(obj: Any) -> str:
    """SHA-256 of a plain value: numbers, strings, arrays, and tuples, lists, dicts, named tuples and dataclasses of them.

    Floats are hashed exactly (``float.hex``), arrays by dtype, shape and bytes, a named tuple
    or dataclass by its class and fields. Raises TypeError for anything else (a value that
    cannot be told apart from another by its data is not a key).
    """
    h = hashlib.sha256()
    _feed(h, obj)
    return h.hexdigest()


def _feed(h: Any, obj: Any) -> None:
    if obj is None or isinstance(obj, (bool, str, int, np.bool_)):
        h.update(f"{type(obj).__name__}:{obj!r};".encode())
    elif isinstance(obj, np.integer):
        h.update(f"int:{int(obj)};".encode())
    elif isinstance(obj, (float, np.floating)):
        h.update(f"float:{float(obj).hex()};".encode())
    elif isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("value_digest: an object array has no byte image")
        h.update(f"array:{obj.dtype.str}:{obj.shape};".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(f"dataclass:{type(obj).__module__}.{type(obj).__qualname__}(".encode())
        for f in dataclasses.fields(obj):
            h.update(f"{f.name}=".encode())
            _feed(h, getattr(obj, f.name))
        h.update(b")")
    elif isinstance(obj, tuple) and hasattr(obj, "_fields"):
        h.update(f"namedtuple:{type(obj).__module__}.{type(obj).__qualname__}(".encode())
        for name, v in zip(obj._fields, obj, strict=True):
            h.update(f"{name}=".encode())
            _feed(h, v)
        h.update(b")")
    elif isinstance(obj, (tuple, list)):
        h.update(f"{type(obj).__name__}:{len(obj)}(".encode())
        for v in obj:
            _feed(h, v)
        h.update(b")")
    elif isinstance(obj, dict):
        h.update(f"dict:{len(obj)}(".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
        h.update(b")")
    else:
        raise TypeError(f"value_digest: {type(obj).__name__} is not plain data")
