"""The one timer of every benchmark: calls timed one by one, median and p99 from the same run.

Speed is measured in benchmarks, never asserted in tests: numbers depend on the machine and
its load, so compare them only within one run, as ratios.  Each call is timed alone with
``time.perf_counter_ns``; picking the call's argument and any bookkeeping stay outside the
timed span.  The public face is :mod:`surrosim.evaluate.bench` (``time_calls``,
``bench_steps``); layers below ``evaluate`` (the surrogates' latency) import this module.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .errors import ValidationError

__all__ = ["time_calls", "Latency", "latency", "since_launch_s"]


def time_calls(call: Callable[..., Any], rows: Sequence[Any] | np.ndarray | None = None, *, n: int | None = None,
               warmup: int = 0, after: Callable[[int], Any] | None = None) -> np.ndarray:
    """Microseconds of each of ``n`` calls of ``call``, timed one by one after ``warmup`` untimed calls.

    Parameters
    ----------
    call : callable
        ``call()`` when ``rows`` is None, else ``call(rows[i % len(rows)])`` for call ``i``.
    rows : sequence or ndarray or None, default=None
        Arguments, cycled (an array's rows: one model input per step).
    n : int or None, default=None
        Timed calls; None: ``len(rows)`` (one per row).
    warmup : int, default=0
        Untimed calls first (JIT compilation, caches), over the first rows, cycled.
    after : callable or None, default=None
        ``after(i)`` after timed call ``i``, outside the timed span (reading a model's
        iteration count, for one).

    Returns
    -------
    us : ndarray of shape (n,)
        Wall time of each call in µs.
    """
    if rows is None:
        if n is None:
            raise ValidationError("time_calls: n is None and there are no rows; give n, the number of calls.")
        for _ in range(warmup):
            call()
    else:
        m = len(rows)
        n = m if n is None else n
        if m == 0 and (n > 0 or warmup > 0):
            raise ValidationError("time_calls: rows is empty; give at least one argument row.")
        for i in range(warmup):
            call(rows[i % m])
    clock = time.perf_counter_ns
    ns = np.empty(int(n), dtype=np.int64)
    for i in range(int(n)):
        if rows is None:
            t0 = clock()
            call()
        else:
            x = rows[i % m]
            t0 = clock()
            call(x)
        ns[i] = clock() - t0
        if after is not None:
            after(i)
    return ns / 1e3


@dataclass(frozen=True)
class Latency:
    """Median, 99th percentile and largest time of one set of timed calls (µs)."""

    median_us: float
    p99_us: float
    max_us: float

    def to_dict(self) -> dict[str, float]:
        """JSON-able form."""
        return asdict(self)


def latency(us: np.ndarray) -> Latency:
    """:class:`Latency` of the times ``us`` (µs) from :func:`time_calls`, all three from the same calls."""
    t = np.asarray(us, dtype=np.float64)
    if t.size == 0:
        raise ValidationError("latency: no timed calls; expected at least one time.")
    return Latency(median_us=float(np.median(t)), p99_us=float(np.percentile(t, 99)), max_us=float(t.max()))


def since_launch_s() -> float | None:
    """Seconds since this process was launched, to the kernel's clock tick (10 ms); None off Linux.

    The process's start time in ``/proc/self/stat`` (clock ticks since boot) against
    ``CLOCK_BOOTTIME`` now: what a user waits from typing a command, interpreter start-up and
    imports included, which a timer started inside the program cannot see.
    """
    try:
        with open("/proc/self/stat", "rb") as fh:
            stat = fh.read()
        fields = stat[stat.rindex(b")") + 2:].split()   # after the command name, which may hold spaces
        started = int(fields[19]) / os.sysconf("SC_CLK_TCK")   # field 22: starttime
        return max(time.clock_gettime(time.CLOCK_BOOTTIME) - started, 0.0)
    except (OSError, ValueError, IndexError, AttributeError):
        return None
