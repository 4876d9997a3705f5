"""Wall-clock pacing of a fixed-step loop: absolute deadlines, sleep then spin, late policy.

Assumes a general-purpose OS: it measures and counts deadline misses, it cannot prevent
them (a shared VM stalls for up to ~20 ms now and then).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, Literal

from .._checks import check_positive
from .._paced import release_rule
from ..errors import ValidationError

__all__ = ["Pacer", "LATE_POLICIES", "check_pacing"]

LATE_POLICIES = ("catch_up", "skip")


def check_pacing(who: str, spin: Any, late: Any, max_catch_up: Any) -> float:
    """Refuse pacing options out of range (naming ``who``); returns ``spin`` as a float."""
    try:
        value = float(spin)
    except (TypeError, ValueError):
        value = float("nan")
    if not value >= 0 or value == float("inf"):
        raise ValidationError(f"{who}: spin = {spin!r} s must be a finite number >= 0.")
    if late not in LATE_POLICIES:
        raise ValidationError(f"{who}: late = {late!r} is not a late policy; expected one of {LATE_POLICIES}.")
    if isinstance(max_catch_up, bool) or not isinstance(max_catch_up, int) or max_catch_up < 0:
        raise ValidationError(f"{who}: max_catch_up = {max_catch_up!r} must be an integer >= 0.")
    return value


class Pacer:
    """Releases step ``k`` at the absolute time ``t0 + k·dt`` and counts late steps.

    Waiting sleeps until ``spin`` seconds before the release time, then spins on
    ``time.perf_counter_ns``; the release times are computed from ``t0`` and the step index,
    never by adding ``dt`` to the previous wake-up, so errors never accumulate (no drift).

    Parameters
    ----------
    dt : float
        Step (s), e.g. 1e-3 for 1 kHz.
    spin : float, default=5e-4
        How long before each release time sleeping stops and spinning starts (s). Sleeping
        alone overshoots by up to ~1 ms; spinning the last 500 µs gave p99 lateness < 14 µs.
    late : {"catch_up", "skip"}, default="catch_up"
        What happens when a step ends after the next release time. ``"catch_up"``: the
        following steps run back to back, with no sleep, until the loop is on time again, so
        simulated time stays locked to wall time; if it falls more than ``max_catch_up`` steps
        behind, the overdue release times beyond that are skipped. ``"skip"``: every overdue
        release time is skipped and the next step waits for the next future one, so simulated
        time falls behind wall time by the skipped steps.
    max_catch_up : int, default=50
        Most overdue steps ``"catch_up"`` runs back to back (50 ms at 1 kHz); ignored by
        ``"skip"``.
    clock : callable, default=time.perf_counter_ns
        Monotonic clock in integer nanoseconds (tests may pass a fake).
    sleep : callable, default=time.sleep
        Sleep in seconds.
    free : bool, default=False
        Run back to back: ``wait`` returns at once (lateness 0), no step is a miss, nothing is
        skipped (a replay as fast as it goes).

    Attributes
    ----------
    index : int
        Grid index of the next release time.
    misses : int
        Steps that ended after the next release time (their deadline).
    skipped : int
        Release times skipped by the late policy (steps never simulated).

    Notes
    -----
    Step ``k`` has release time ``r_k = t0 + k·dt`` and deadline ``r_{k+1}``. Its *lateness* is
    ``start − r_k`` (≥ 0), its *compute time* ``end − start``; it is a *miss* if
    ``end > r_{k+1}``.
    """

    def __init__(self, dt: float, *, spin: float = 5e-4, late: Literal["catch_up", "skip"] = "catch_up",
                 max_catch_up: int = 50, clock: Callable[[], int] = time.perf_counter_ns,
                 sleep: Callable[[float], None] = time.sleep, free: bool = False):
        self.dt = check_positive("Pacer", "dt", dt)
        self.spin = check_pacing("Pacer", spin, late, max_catch_up)
        self.late = late
        self.max_catch_up = max_catch_up
        self._clock = clock
        self._sleep = sleep
        self.free = bool(free)
        self._dt_ns = round(self.dt * 1e9)
        self._spin_ns = round(self.spin * 1e9)
        self.t0_ns: int | None = None
        self.index = 0
        self.misses = 0
        self.skipped = 0
        self._start_ns = 0

    def start(self) -> int:
        """Set ``t0`` to now (step 0 is released at once); return ``t0`` in ns."""
        self.t0_ns = self._clock()
        self.index = 0
        self.misses = 0
        self.skipped = 0
        return self.t0_ns

    def release_ns(self, k: int) -> int:
        """Absolute release time of grid step ``k`` (ns on the pacer's clock)."""
        if self.t0_ns is None:
            raise ValidationError("Pacer: start() must be called before release_ns().")
        return self.t0_ns + k * self._dt_ns

    def wait(self) -> int:
        """Block until the release time of the next step; return the step's lateness (ns).

        Sleeps until ``spin`` before the release time, then spins. Returns at once (with the
        lateness) if the release time has already passed.
        """
        if self.t0_ns is None:
            raise ValidationError("Pacer: start() must be called before wait().")
        now = self._clock()
        if self.free:
            self._start_ns = now
            return 0
        target = self.t0_ns + self.index * self._dt_ns
        remaining = target - now
        if remaining > self._spin_ns:
            self._sleep((remaining - self._spin_ns) * 1e-9)
            now = self._clock()
        while now < target:
            now = self._clock()
        self._start_ns = now
        return now - target

    @property
    def started_ns(self) -> int:
        """When the current step was released by :meth:`wait` (ns on the pacer's clock)."""
        return self._start_ns

    def finish(self) -> tuple[int, bool]:
        """End the current step; return its compute time (ns) and whether it missed its deadline.

        Advances to the next release time by the late policy.
        """
        now = self._clock()
        compute = now - self._start_ns
        if self.free:
            self.index += 1
            return compute, False
        nxt, skipped, missed = release_rule(now, self.t0_ns, self.index, self._dt_ns, self.late == "skip",
                                            self.max_catch_up)
        self.misses += missed
        self.skipped += skipped
        self.index = nxt
        return compute, bool(missed)
