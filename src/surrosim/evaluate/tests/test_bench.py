"""Which steps a benchmark keeps: every phase of a multi-rate cycle, reproducibly."""

from __future__ import annotations

import numpy as np

from surrosim.evaluate import bench_steps, sample_steps


def test_samples_cover_every_phase_of_a_ten_step_cycle():
    # a 5 s run at 1 ms sampled 1,000 times: evenly spaced picks (every 5th step) would see
    # only phases 0 and 5 of a cascade whose maps run on a 10-step cycle
    pick = sample_steps(5000, 1000, seed=0)
    assert pick.sum() == 1000
    counts = np.bincount(np.nonzero(pick)[0] % 10, minlength=10)
    assert counts.min() >= 60 and counts.max() <= 140, counts
    np.testing.assert_array_equal(pick, sample_steps(5000, 1000, seed=0))
    assert not np.array_equal(pick, sample_steps(5000, 1000, seed=1))
    assert sample_steps(500, 1000).all() and sample_steps(500, None).all()


class _Counter:
    """A model that counts its steps (no timing asserted: only what bench_steps reports)."""

    def __init__(self):
        self.k = 0

    def reset(self, u0=None):
        self.k = 0

    def step(self, u):
        self.k += 1
        return np.zeros(1)


def test_bench_keeps_the_requested_samples_per_run():
    m = _Counter()
    t = bench_steps(m, np.zeros((3000, 1)), runs=2, samples=700, warmup=10)
    assert t.steps == 700 and t.runs == 2 and m.k == 3000
    assert 0 < t.median_us <= t.p99_us <= t.max_us
