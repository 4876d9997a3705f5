"""bench_pacing returns the run's counts and timing statistics (values not asserted)."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.realtime import bench_loop, bench_pacing

from .standins import KinematicCar


def test_bench_reports_every_figure_for_the_steps_run():
    r = bench_pacing(KinematicCar(), 0.3, inputs=[[10.0, 0.0, 0.1], [20.0, 0.0, -0.1]])
    assert r.steps == 300 and 0 <= r.misses <= 300 and r.skipped == 0
    for stats in (r.lateness_us, r.compute_us):
        assert set(stats) == {"p50", "p99", "max"}
        assert 0 <= stats["p50"] <= stats["p99"] <= stats["max"]
    assert 0 < r.real_time_factor <= 1.0


def test_bench_refuses_inputs_of_the_wrong_width():
    with pytest.raises(ValidationError, match="3 inputs"):
        bench_pacing(KinematicCar(), 0.1, inputs=np.zeros(2))


def test_bench_loop_reports_the_loops_own_cost_and_the_paced_runs():
    res = bench_loop(KinematicCar(), [[10.0, 0.0, 0.1], [20.0, 0.0, -0.1]], seconds=0.2, runs=2, free_steps=500)
    assert set(res["free"]) == {"python"}        # a plain-Python model has no compiled loop
    free = res["free"]["python"]
    assert free["steps"] == 500
    for k in ("interval_us", "compute_us", "own_us"):
        assert 0 <= free[k]["p50"] <= free[k]["p99"] <= free[k]["max"]
    assert len(res["paced"]) == 2 and res["best"] in (0, 1)
    for r in res["paced"]:
        assert r["steps"] == 200 and 0 <= r["compute_misses"] <= r["misses"] <= 200
        assert r["miss_fraction"] == r["misses"] / 200


def test_bench_loop_refuses_bad_arguments():
    with pytest.raises(ValidationError, match="runs = 0"):
        bench_loop(KinematicCar(), np.zeros((1, 3)), runs=0)
    with pytest.raises(ValidationError, match="free_steps = 1"):
        bench_loop(KinematicCar(), np.zeros((1, 3)), free_steps=1)
    with pytest.raises(ValidationError, match="seconds"):
        bench_loop(KinematicCar(), np.zeros((1, 3)), seconds=-1.0)
