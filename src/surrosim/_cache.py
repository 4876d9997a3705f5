"""Where surrosim keeps what it can recompute: one cache folder, ``$SURROSIM_CACHE`` or ``~/.cache/surrosim``.

Each user takes a subfolder (``systems``: a System's generated step modules and their Numba
caches; ``gsbm``: a GSBM cascade's, see :mod:`surrosim._codegen`; ``analyze``: the vehicle's
measured coupling strengths). Deleting the folder loses nothing
but time.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "CACHE_VARIABLE"]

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
