"""Run independent tasks serially, on a local process pool, or on a Dask cluster, behind one call.

Tasks are shipped to workers by the executor's own transport (pickle in transit, never stored).
``func`` must therefore be importable by name in the workers: a module-level function.
"""

from __future__ import annotations

import logging
import multiprocessing
import sys
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from contextlib import contextmanager
from typing import Any, TypeVar

from .._cpus import default_workers
from ..errors import ValidationError

__all__ = ["run_tasks", "batch", "default_workers", "dask_client", "check_scheduler_address"]

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")
Progress = Callable[[int, int], None]


def batch(items: Sequence[T], n_batches: int) -> list[list[T]]:
    """Split ``items`` into at most ``n_batches`` contiguous, near-equal, non-empty lists.

    Small simulations cost less than a task's overhead (0.14 ms on a process pool, 2 ms on
    Dask), so they travel a batch per task. Concatenating the batches gives ``items`` back.

    Parameters
    ----------
    items : sequence
    n_batches : int
        Upper bound on the number of batches, >= 1.

    Returns
    -------
    list of list
        ``min(n_batches, len(items))`` batches; sizes differ by at most one, larger first.

    Examples
    --------
    >>> batch(list(range(5)), 2)
    [[0, 1, 2], [3, 4]]
    """
    if isinstance(n_batches, bool) or not isinstance(n_batches, int) or n_batches < 1:
        raise ValidationError(f"batch: n_batches = {n_batches!r} must be an integer >= 1.")
    items = list(items)
    k = min(n_batches, len(items))
    if k == 0:
        return []
    q, r = divmod(len(items), k)
    out, start = [], 0
    for b in range(k):
        size = q + (1 if b < r else 0)
        out.append(items[start:start + size])
        start += size
    return out


def _context(func: Callable) -> multiprocessing.context.BaseContext:
    # fork copies a process with threads in unknown states (Numba, BLAS, Dask): never fork.
    # The fork server (started once per process) preloads the task's module, so workers
    # fork with NumPy, SciPy and the model already imported instead of importing each.
    if not sys.platform.startswith("linux"):
        return multiprocessing.get_context("spawn")
    ctx = multiprocessing.get_context("forkserver")
    mods = ["__main__", "surrosim.sampling"]
    mod = getattr(func, "__module__", None)
    if mod and mod != "__main__":
        mods.append(mod)
    ctx.set_forkserver_preload(mods)
    return ctx


def _noted(exc: BaseException, index: int, where: str) -> BaseException:
    exc.add_note(f"surrosim.sampling.run_tasks: raised by task {index} ({where}).")
    return exc


def run_tasks(func: Callable[[T], R], tasks: Iterable[T], *, workers: int | None = None,
              scheduler: Any = None, progress: Progress | None = None) -> list[R]:
    """Apply ``func`` to every task and return the results in task order.

    Parameters
    ----------
    func : callable
        ``func(task) -> result``; module-level (picklable by reference) unless run serially.
    tasks : iterable
        Arguments, one per task; each must be picklable for the parallel paths.
    workers : int or None, default=None
        Local processes. ``None`` uses every CPU this process may use (capped by the number
        of tasks); ``1`` runs serially in this process (no pickling, easiest to debug).
        Ignored when ``scheduler`` is given.
    scheduler : str or distributed.Client or None, default=None
        A Dask scheduler address (``"tcp://host:8786"``) or a connected ``Client``. The
        workers must be able to import ``func``'s module and reach any paths the tasks name.
    progress : callable or None, default=None
        ``progress(done, total)``, called in this process after each finished task (and
        once with ``done = 0`` before the first).

    Returns
    -------
    list
        ``[func(t) for t in tasks]``, in task order, whatever order they finished in.

    Raises
    ------
    Exception
        The first exception a task raised, re-raised here with a note naming the task; the
        remaining queued tasks are cancelled.

    Notes
    -----
    The local pool uses the ``forkserver`` start method on Linux and ``spawn`` elsewhere:
    ``fork`` is unsafe once threads exist. Scripts using it, like any ``spawn`` code, need
    an ``if __name__ == "__main__":`` guard.
    """
    tasks = list(tasks)
    total = len(tasks)
    if progress is not None:
        progress(0, total)
    if total == 0:
        return []
    if scheduler is not None:
        return _run_dask(func, tasks, scheduler, progress)
    if workers is None:
        workers = default_workers()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValidationError(f"run_tasks: workers = {workers!r} must be an integer >= 1 or None.")
    workers = min(workers, total)
    if workers == 1:
        out = []
        for i, t in enumerate(tasks):
            try:
                out.append(func(t))
            except Exception as exc:
                raise _noted(exc, i, "serial") from None
            if progress is not None:
                progress(i + 1, total)
        return out
    return _run_pool(func, tasks, workers, progress)


def _run_pool(func: Callable, tasks: list, workers: int, progress: Progress | None) -> list:
    total = len(tasks)
    results: list[Any] = [None] * total
    with ProcessPoolExecutor(max_workers=workers, mp_context=_context(func)) as pool:
        index = {pool.submit(func, t): i for i, t in enumerate(tasks)}
        pending, done_n = set(index), 0
        while pending:
            done, pending = wait(pending, return_when=FIRST_EXCEPTION)
            for f in sorted(done, key=index.__getitem__):
                exc = f.exception()
                if exc is not None:
                    for p in pending:
                        p.cancel()
                    raise _noted(exc, index[f], f"process pool, {workers} workers")
                results[index[f]] = f.result()
                done_n += 1
                if progress is not None:
                    progress(done_n, total)
    return results


def check_scheduler_address(scheduler: Any, who: str = "scheduler") -> None:
    """Refuse, without connecting, a scheduler that is not an address of a form Dask knows.

    Parameters
    ----------
    scheduler : str or distributed.Client or None
        None and a ``Client`` pass; a string must be ``scheme://host:port`` (tcp, tls, ws,
        wss; ``host:port`` means tcp) or another Dask scheme (inproc, ucx).
    who : str, default="scheduler"
        Name of the field in the error message (``--scheduler`` on the command line).

    Raises
    ------
    ValidationError
    """
    if scheduler is None or type(scheduler).__name__ == "Client":
        return
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValidationError(f"{who}: {scheduler!r} is not a Dask scheduler; expected an address such as "
                              f"tcp://host:8786 or a distributed.Client.")
    import distributed.comm

    address = scheduler.strip()
    try:
        scheme = distributed.comm.parse_address(address)[0]
        distributed.comm.registry.get_backend(scheme)
        if scheme in ("tcp", "tls", "ws", "wss"):
            distributed.comm.get_address_host_port(address)
    except ValueError as exc:
        raise ValidationError(f"{who}: {scheduler!r} is not a Dask address ({exc}); expected e.g. "
                              f"tcp://host:8786.") from None


@contextmanager
def dask_client(scheduler: Any, who: str = "scheduler") -> Iterator[Any]:
    """A ``distributed.Client`` for ``scheduler``: connected here and closed on exit for an address,
    passed through (left open) for a ``Client``.

    Parameters
    ----------
    scheduler : str or distributed.Client
        A Dask scheduler address (``"tcp://host:8786"``) or a connected ``Client``.
    who : str, default="scheduler"
        Name of the field in the error message (``--scheduler`` on the command line).

    Raises
    ------
    ValidationError
        If the address has no form Dask knows (:func:`check_scheduler_address`), or no
        scheduler answers there.
    """
    try:
        import distributed
    except ImportError as exc:  # declared dependency; only missing in a broken install
        raise ValidationError(f"{who}: a scheduler was given but the 'distributed' package is not installed.") from exc
    if isinstance(scheduler, distributed.Client):
        yield scheduler
        return
    # an address of no known form is refused before a Client exists (a half-made one hangs at exit)
    check_scheduler_address(scheduler, who)
    try:
        client = distributed.Client(scheduler.strip(), set_as_default=False)
    except (OSError, ValueError, TimeoutError) as exc:
        raise ValidationError(f"{who}: no Dask scheduler answered at {scheduler!r} ({type(exc).__name__}: {exc}); "
                              f"start one with `dask scheduler` and give its address, e.g. tcp://host:8786.") from exc
    try:
        yield client
    finally:
        client.close()


def _run_dask(func: Callable, tasks: list, scheduler: Any, progress: Progress | None) -> list:
    import distributed

    with dask_client(scheduler, "run_tasks: scheduler") as client:
        futures = client.map(func, tasks, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        results: list[Any] = [None] * len(tasks)
        done_n = 0
        with client.as_current():
            for f in distributed.as_completed(futures, raise_errors=False):
                i = index[f.key]
                if f.status == "error":
                    exc = f.exception()
                    client.cancel(futures)
                    raise _noted(exc, i, f"dask scheduler {client.scheduler.address}")
                results[i] = f.result()
                f.release()
                done_n += 1
                if progress is not None:
                    progress(done_n, len(tasks))
        return results
