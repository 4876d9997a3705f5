"""One BLAS thread while a block of work runs, so its floating-point result does not depend on where.

BLAS splits a product between its threads, and the split changes the order of the sums: the
same least squares run with two threads and with one differs in the last bits.  Sixteen
digits are nothing to a fit, but a free-run score compounds them over thousands of map steps
(measured: 1e-9 to 2e-5 relative between a local fit and the same fit on a Dask worker).  The
fit's folds, the unit of parallel work, run with one BLAS thread wherever they run, so a
selection scores the same in this process, in a worker process and in a worker's threads.

:func:`one_blas_thread` is reentrant across threads: the first thread in pins the limit
(process-wide, as BLAS's thread count is), the last one out restores the original.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from threadpoolctl import threadpool_limits

__all__ = ["one_blas_thread", "pinned"]

R = TypeVar("R")

_LOCK = threading.Lock()
_inside = 0
_limiter: Any = None


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with every BLAS library of this process at one thread."""
    global _inside, _limiter
    with _LOCK:
        if _inside == 0:
            _limiter = threadpool_limits(limits=1, user_api="blas")
        _inside += 1
    try:
        yield
    finally:
        with _LOCK:
            _inside -= 1
            if _inside == 0:
                _limiter.restore_original_limits()
                _limiter = None


def pinned(func: Callable[[Any], R], task: Any) -> R:
    """``func(task)`` under :func:`one_blas_thread` (module-level: picklable for workers)."""
    with one_blas_thread():
        return func(task)
