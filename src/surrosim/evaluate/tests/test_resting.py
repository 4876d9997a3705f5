"""Resting-state check on synthetic cascades: a map that returns passes, one with a spurious resting state is flagged."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.evaluate import format_resting, perturbed_starts, resting_check
from surrosim.gsbm import GSBM, Stage
from surrosim.surrogates import Polynomial
from surrosim.surrogates.step_map import StepMap

DT = 0.01


def _runs() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``y_k = 0.9 y_{k-1} + 0.1 u_k`` (rest: y = u) on held random input levels."""
    us, ys = [], []
    for s in range(3):
        u = np.repeat(np.random.default_rng(s).uniform(-1, 1, 30), 20)[:, None]
        y = np.zeros_like(u)
        for k in range(1, u.shape[0]):
            y[k] = 0.9 * y[k - 1] + 0.1 * u[k]
        us.append(u)
        ys.append(y)
    return us, ys


def _gsbm(twin: bool) -> GSBM:
    """One stage; ``twin`` feeds the output back twice (two columns equal on every training row)."""
    us, ys = _runs()
    outs = ("y", "y_twin") if twin else ("y",)
    sm = StepMap(Polynomial(degree=1, alpha=1e-9), input_lags=1, output_lags=1)
    sm.fit(us, [np.hstack([y] * len(outs)) for y in ys])
    return GSBM([Stage("s", sm, ("u",), outs)], dt=DT, input_names=("u",), output_names=outs)


def test_a_map_that_returns_to_rest_passes():
    g = _gsbm(twin=False)
    r = resting_check(g, [0.0], {"y": 0.0}, {"y": 0.0}, tolerance={"y": 1e-3}, seconds=2.0)
    assert r.passed and r.starts == 8 and r.perturbed == ("y",)
    (o,) = r.outputs
    assert o["returned"] and o["worst_deviation"] <= 1e-3
    assert "returned" in format_resting(r) and r.to_dict()["passed"]


def test_a_twin_fed_back_twice_keeps_its_difference_for_ever_and_is_flagged():
    # the data never shows y != y_twin: the map cannot restore their difference, so every
    # state with y - y_twin = d (any d) is a resting state the system does not have
    g = _gsbm(twin=True)
    r = resting_check(g, [0.0], {"y": 0.0, "y_twin": 0.0}, {"y": 0.0, "y_twin": 0.0},
                      tolerance={"y": 1e-3, "y_twin": 1e-3}, seconds=5.0)
    assert not r.passed
    assert all(not o["returned"] and o["worst_deviation"] > 1e-3 for o in r.outputs)
    assert r.outputs[0]["worst_start"] > 0   # the unperturbed start stays at rest
    assert "DID NOT RETURN (y, y_twin)" in format_resting(r)


def test_the_reference_rest_need_not_be_zero_and_is_met_from_every_start():
    g = _gsbm(twin=False)
    r = resting_check(g, [0.5], {"y": 0.5}, {"y": 0.5}, tolerance={"y": 1e-3}, seconds=3.0, n_starts=4)
    assert r.passed and r.outputs[0]["reference"] == 0.5
    wrong = resting_check(g, [0.5], {"y": 0.5}, {"y": 0.0}, tolerance={"y": 1e-3}, seconds=3.0, n_starts=4)
    assert not wrong.passed and wrong.outputs[0]["worst_end"] == pytest.approx(0.5, abs=1e-3)


def test_starts_are_seeded_within_the_training_range_and_the_first_is_the_rest():
    g = _gsbm(twin=True)
    a, cols = perturbed_starts(g, {"y": 0.1}, n_starts=5, amplitude=0.2, seed=3)
    b, _ = perturbed_starts(g, {"y": 0.1}, n_starts=5, amplitude=0.2, seed=3)
    assert a == b and cols == ("y", "y_twin") and a[0] == {"y": 0.1, "y_twin": 0.0}
    sm = g.stages[0].step_map
    span = sm.y_hi_ - sm.y_lo_
    for s in a[1:]:
        assert abs(s["y"] - 0.1) <= 0.2 * span[0] and sm.y_lo_[0] <= s["y"] <= sm.y_hi_[0]


def test_bad_arguments_name_the_field():
    g = _gsbm(twin=False)
    with pytest.raises(ValidationError, match="inputs"):
        resting_check(g, [0.0, 1.0], {}, {"y": 0.0}, tolerance={"y": 1e-3})
    with pytest.raises(ValidationError, match="not outputs"):
        resting_check(g, [0.0], {}, {"z": 0.0}, tolerance={"z": 1e-3})
    with pytest.raises(ValidationError, match="tolerance"):
        resting_check(g, [0.0], {}, {"y": 0.0}, tolerance={})
    with pytest.raises(ValidationError, match="no stage"):
        resting_check(g, [0.0], {"q": 1.0}, {"y": 0.0}, tolerance={"y": 1e-3})
    with pytest.raises(ValidationError, match="n_starts"):
        resting_check(g, [0.0], {}, {"y": 0.0}, tolerance={"y": 1e-3}, n_starts=0)
