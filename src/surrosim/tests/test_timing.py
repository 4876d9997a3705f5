"""The one timer of the benchmarks: which calls it makes and times, and the summary of one run."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim._timing import Latency, latency, time_calls
from surrosim.errors import ValidationError
from surrosim.evaluate import time_calls as public_time_calls


def test_rows_are_cycled_after_the_warm_up_and_after_runs_outside_each_timed_call():
    events: list[tuple[str, int]] = []
    rows = np.arange(3.0)[:, None]
    us = time_calls(lambda x: events.append(("call", int(x[0]))), rows, n=5, warmup=4,
                    after=lambda i: events.append(("after", i)))
    assert us.shape == (5,) and us.dtype == np.float64 and np.all(us >= 0)
    warm, timed = events[:4], events[4:]
    assert warm == [("call", 0), ("call", 1), ("call", 2), ("call", 0)]
    assert timed == [("call", 0), ("after", 0), ("call", 1), ("after", 1), ("call", 2), ("after", 2),
                     ("call", 0), ("after", 3), ("call", 1), ("after", 4)]


def test_one_call_per_row_by_default_and_a_given_count_without_rows():
    seen: list[int] = []
    assert time_calls(seen.append, [7, 8, 9]).shape == (3,) and seen == [7, 8, 9]
    count = []
    assert time_calls(lambda: count.append(1), n=6, warmup=2).shape == (6,) and len(count) == 8
    assert public_time_calls is time_calls       # surrosim.evaluate is its public face


def test_a_call_count_or_rows_are_required():
    with pytest.raises(ValidationError, match="time_calls: n is None and there are no rows"):
        time_calls(lambda: None)
    with pytest.raises(ValidationError, match="time_calls: rows is empty"):
        time_calls(lambda x: None, [], n=3)


def test_median_p99_and_max_come_from_the_same_times():
    t = latency(np.arange(1.0, 101.0))
    assert t == Latency(median_us=50.5, p99_us=pytest.approx(99.01), max_us=100.0)
    assert t.to_dict() == {"median_us": 50.5, "p99_us": pytest.approx(99.01), "max_us": 100.0}
    with pytest.raises(ValidationError, match="latency: no timed calls"):
        latency(np.array([]))
