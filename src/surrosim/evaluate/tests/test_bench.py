"""Which steps a benchmark keeps: every phase of a multi-rate cycle, reproducibly."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.evaluate import batch_scaling, bench_steps, sample_steps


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


class _Iterating(_Counter):
    """A model whose fixed-point loop takes 1, 2 or 3 passes per step, in a cycle (as a cascade's loops report)."""

    def reset(self, u0=None):
        self.k = 0
        self.iterations = np.zeros(1)

    def step(self, u):
        self.k += 1
        self.iterations = np.array([float(1 + self.k % 3)])
        return np.zeros(1)


def test_bench_reports_the_mean_passes_of_the_steps_it_timed_and_refuses_no_steps():
    t = bench_steps(_Iterating(), np.zeros((300, 1)), runs=3, warmup=0)
    assert t.mean_iterations == 2.0            # 100 steps each of 1, 2 and 3 passes, every run
    assert bench_steps(_Counter(), np.zeros((300, 1)), runs=1).mean_iterations is None
    with pytest.raises(ValidationError, match=r"bench_steps: inputs of shape \(0, 1\) hold no step"):
        bench_steps(_Counter(), np.zeros((0, 1)))


def test_startup_reports_a_process_that_cannot_load_the_model(tmp_path):
    from surrosim.evaluate import startup

    bad = tmp_path / "g.npz"
    bad.write_bytes(b"not a model")
    with pytest.raises(ValidationError, match="exited with status 1"):
        startup(bad, cache=tmp_path / "c")


def test_batch_scaling_runs_each_size_on_the_inputs_cut_to_its_share_and_refuses_bad_sizes():
    seen = []

    def simulate(U):
        seen.append(U.shape)
        np.testing.assert_array_equal(U[-1], np.arange(U.shape[1])[:, None] * np.ones(2))  # every instance: the inputs
        return U

    E = np.arange(5000)[:, None] * np.ones(2)
    rows = batch_scaling(simulate, E, (1, 4, 100), steps=2000, repeat=2)
    assert [(r["instances"], r["steps_per_instance"]) for r in rows] == [(1, 2000), (4, 500), (100, 200)]
    # per size: a short compiling call, then the timed ones
    assert seen == [(1, 20, 2), (1, 2000, 2), (1, 2000, 2), (4, 20, 2), (4, 500, 2), (4, 500, 2),
                    (100, 20, 2), (100, 200, 2), (100, 200, 2)]
    for r in rows:
        assert r["instance_steps_per_second"] == pytest.approx(r["instances"] * r["steps_per_instance"] / r["seconds"])
    assert batch_scaling(simulate, E[:50], (2,), repeat=1)[0]["steps_per_instance"] == 50   # never past the inputs
    for bad in ((0,), (), (2.5,), (True,)):
        with pytest.raises(ValidationError, match="sizes"):
            batch_scaling(simulate, E, bad)
    with pytest.raises(ValidationError, match=r"expected \(T, n_in\)"):
        batch_scaling(simulate, np.zeros(5), (1,))
    for kw in ({"repeat": 0}, {"steps": 0}, {"repeat": 1.5}):
        with pytest.raises(ValidationError, match=f"{next(iter(kw))} = .*expected a whole number >= 1"):
            batch_scaling(simulate, E, (1,), **kw)
    assert [r["instances"] for r in batch_scaling(simulate, E, (n for n in (1, 2)), repeat=1)] == [1, 2]
