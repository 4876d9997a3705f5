"""Tests of the step-map wrapper: lag matrices, free run, stride, fast path, safe files."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import ModelFileError, ValidationError
from surrosim.surrogates.mars import MARS
from surrosim.surrogates.polynomial import Polynomial
from surrosim.surrogates.step_map import StepMap, lagged_matrix, load_step_map, save_step_map

A, B = 0.95, 0.1


def linear_run(seed: int, T: int = 300, block: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """y[t] = A y[t-1] + B u[t-1], u piecewise constant on aligned blocks of ``block`` rows."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1, 1, T // block + 1), block)[:T, None]
    y = np.zeros((T, 1))
    y[0] = rng.uniform(-1, 1)
    for t in range(1, T):
        y[t] = A * y[t - 1] + B * u[t - 1]
    return u, y


def saturating_run(seed: int, T: int = 300) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-2, 2, T // 25 + 1), 25)[:T, None]
    y = np.zeros((T, 2))
    for t in range(1, T):
        y[t, 0] = y[t - 1, 0] + 0.05 * (np.tanh(u[t - 1, 0]) - y[t - 1, 0])
        y[t, 1] = y[t - 1, 1] + 0.05 * (y[t - 1, 0] - y[t - 1, 1])
    return u, y


def test_lagged_matrix_orders_columns_by_lag_block():
    u = np.arange(10.0).reshape(5, 2)
    y = 100 + np.arange(5.0).reshape(5, 1)
    X = lagged_matrix(u, y, [0, 2], [1])
    # rows are t = 2, 3, 4: [u(t), u(t-2), y(t-1)]
    np.testing.assert_array_equal(X[0], [4, 5, 0, 1, 101])
    np.testing.assert_array_equal(X[-1], [8, 9, 4, 5, 103])
    with pytest.raises(ValidationError, match="too short"):
        lagged_matrix(u[:2], y[:2], [0, 2], [1])


@pytest.mark.parametrize("target", ["increment", "next"])
def test_free_run_of_exact_linear_map_reproduces_held_out_run(target):
    runs = [linear_run(s) for s in range(3)]
    sm = StepMap(Polynomial(degree=1), target=target).fit([r[0] for r in runs], [r[1] for r in runs])
    u, y = linear_run(99)
    sim = sm.simulate(u, y[:sm.n_initial_])
    np.testing.assert_allclose(sim, y, atol=1e-8)


def test_simulate_feeds_back_its_own_outputs_not_the_reference():
    runs = [saturating_run(s) for s in range(3)]
    sm = StepMap(Polynomial(degree=2)).fit([r[0] for r in runs], [r[1] for r in runs])
    u, y = saturating_run(7)
    sim = sm.simulate(u, y[:1])
    manual = [y[0].copy()]
    for t in range(1, len(u)):
        x = np.r_[u[t], u[t - 1], manual[-1]][None, :]
        manual.append(manual[-1] + sm.estimator_.predict(x)[0])
    np.testing.assert_allclose(sim, np.array(manual), rtol=1e-12, atol=1e-12)
    one = sm.predict(u, y)
    assert not np.allclose(one, sim)  # one-step uses the reference at every lag; free run does not


def test_increment_target_needs_lag_one():
    u, y = linear_run(0)
    with pytest.raises(ValidationError, match="output lag 1"):
        StepMap(Polynomial(degree=1), output_lags=[2]).fit(u, y)


def smooth_run(seed: int, T: int = 400) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = np.sin(2 * np.pi * np.arange(T) / rng.uniform(80, 200) + rng.uniform(0, 6))[:, None]
    y = np.zeros((T, 1))
    for t in range(1, T):
        y[t] = A * y[t - 1] + B * u[t - 1]
    return u, y


def test_stride_runs_at_coarser_internal_step():
    runs = [smooth_run(s) for s in range(3)]
    sm = StepMap(Polynomial(degree=1), stride=5).fit([r[0] for r in runs], [r[1] for r in runs])
    assert sm.n_initial_ == 5
    u, y = smooth_run(42)
    sim = sm.simulate(u, y[:5])
    assert sim.shape == y.shape
    assert np.max(np.abs(sim[::5] - y[::5])) < 0.01 * np.ptp(y)   # on the map's own grid
    last = (len(u) - 1) // 5 * 5                                   # held after the last step
    assert np.max(np.abs(sim[:last] - y[:last])) < 0.02 * np.ptp(y)  # interpolated in between


@pytest.mark.parametrize("stride", [1, 2])
def test_fast_evaluator_equals_simulate(stride):
    runs = [saturating_run(s) for s in range(3)]
    sm = StepMap(MARS(), input_lags=2, output_lags=2, stride=stride).fit([r[0] for r in runs], [r[1] for r in runs])
    u, y = saturating_run(5)
    sim = sm.simulate(u, y[:sm.n_initial_])
    ev = sm.fast_evaluator()
    ev.reset(u, y)
    t0 = sm.n_initial_ // stride
    fast = np.array([ev.step(u[k * stride]).copy() for k in range(t0, (len(u) - 1) // stride + 1)])
    np.testing.assert_allclose(fast, sim[t0 * stride::stride], rtol=1e-12, atol=1e-12)


def test_save_load_round_trip_and_refuse_corrupt(tmp_path):
    runs = [saturating_run(s) for s in range(3)]
    sm = StepMap(Polynomial(degree=2), input_lags=[0, 1, 3], noise=0.01).fit([r[0] for r in runs], [r[1] for r in runs])
    path = tmp_path / "sm.npz"
    save_step_map(path, sm)
    back = load_step_map(path)
    u, y = saturating_run(11)
    np.testing.assert_array_equal(back.simulate(u, y[:sm.n_initial_]), sm.simulate(u, y[:sm.n_initial_]))
    assert back.get_params()["input_lags"] == [0, 1, 3]
    import zipfile

    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:   # a byte of the coefficients (not a zip header's timestamp)
        info = z.getinfo("estimator.coef.npy")
    raw[info.header_offset + 30 + len(info.filename) + len(info.extra) + info.compress_size - 3] ^= 0xFF
    (tmp_path / "bad.npz").write_bytes(bytes(raw))
    with pytest.raises(ModelFileError):
        load_step_map(tmp_path / "bad.npz")


def test_training_options_are_seeded_and_keep_an_exact_model_exact():
    runs = [linear_run(s) for s in range(3)]
    U, Y = [r[0] for r in runs], [r[1] for r in runs]
    a = StepMap(Polynomial(degree=1), noise=0.05, random_state=3).fit(U, Y)
    b = StepMap(Polynomial(degree=1), noise=0.05, random_state=3).fit(U, Y)
    np.testing.assert_array_equal(a.estimator_.coef_, b.estimator_.coef_)
    r = StepMap(Polynomial(degree=1), refine_iters=2, refine_horizon=10).fit(U, Y)
    u, y = linear_run(50)
    np.testing.assert_allclose(r.simulate(u, y[:1]), y, atol=1e-8)


class _Unstable:
    """y_next = 1.5 y: diverges in free run."""

    def fit(self, X, y):
        return self

    def predict(self, X):
        return 1.5 * X[:, -1:]

    def get_params(self, deep=True):
        return {}

    def set_params(self, **p):
        return self


def test_divergent_free_run_turns_nan_instead_of_raising():
    u, y = linear_run(0)
    sm = StepMap(_Unstable(), target="next").fit(u, y)
    sim = sm.simulate(u, y[:1])
    assert np.isnan(sim[-1]).all() and np.isfinite(sim[:5]).all()


def test_inputs_are_checked():
    u, y = linear_run(0)
    with pytest.raises(ValidationError, match="rows"):
        StepMap(Polynomial()).fit(u, y[:-1])
    sm = StepMap(Polynomial(degree=1)).fit(u, y)
    with pytest.raises(ValidationError, match="columns"):
        sm.simulate(np.c_[u, u], y[:1])


def test_discrete_outputs_stay_integers_in_every_free_run_path():
    """A gear-like state (the demanded level, rounded): a linear map of it, rounded each step, is exact."""
    rng = np.random.default_rng(5)
    levels = [np.repeat(rng.integers(1, 5, size=(30, 1)), 10, axis=0).astype(float) for _ in range(4)]
    U = [g + rng.uniform(-0.2, 0.2, size=g.shape) for g in levels]   # a noisy demand of the level
    Y = [np.c_[g[:, 0], np.cumsum(u[:, 0]) * 0.01] for g, u in zip(levels, U, strict=True)]
    sm = StepMap(Polynomial(degree=1), target="next", discrete=[0]).fit(U, Y)
    sim = sm.simulate(U[0], Y[0][:1])
    assert np.array_equal(sim[:, 0], np.round(sim[:, 0]))
    assert np.mean(sim[:, 0] == Y[0][:, 0]) > 0.98
    plain = StepMap(Polynomial(degree=1), target="next").fit(U, Y).simulate(U[0], Y[0][:1])
    assert np.mean(plain[:, 0] == Y[0][:, 0]) < 0.1
    ev = sm.fast_evaluator()
    ev.reset(U[0], Y[0])
    steps = np.array([ev.step(np.ascontiguousarray(u)).copy() for u in U[0][1:]])
    np.testing.assert_allclose(steps, sim[1:], rtol=1e-9, atol=1e-9)
    with pytest.raises(ValidationError, match="discrete"):
        StepMap(Polynomial(), discrete=[2]).fit(U, Y)


def test_a_rounded_output_stays_within_its_training_range_in_every_path():
    """A counter trained on 1 -> 2 -> 3 -> 4 learns "one up per step"; from 4 it would count on
    to gears that do not exist: rounded outputs are held to the range seen in training."""
    from surrosim.surrogates import Tree

    U = [np.zeros((4, 1)) for _ in range(3)]
    Y = [np.arange(1.0, 5.0)[:, None] for _ in range(3)]
    sm = StepMap(Tree(min_samples_leaf=1), input_lags=[0], output_lags=[1], discrete=[0]).fit(U, Y)
    u = np.zeros((12, 1))
    sim = sm.simulate(u, np.array([[1.0]]))[:, 0]
    assert sim.tolist() == [1, 2, 3] + [4] * 9
    lo, hi = sm.output_bounds()
    assert (lo[0], hi[0]) == (1.0, 4.0)
    ev = sm.fast_evaluator()
    ev.reset(u, np.array([[1.0]]))
    assert [float(ev.step(np.zeros(1))[0]) for _ in range(11)] == sim[1:].tolist()
    free = StepMap(Tree(min_samples_leaf=1), input_lags=[0], output_lags=[1]).fit(U, Y)
    assert free.simulate(u, np.array([[1.0]]))[-1, 0] == 12.0   # not rounded: not held either
    lo, hi = free.output_bounds()
    assert np.isinf(lo).all() and np.isinf(hi).all()


def test_a_bounded_output_cannot_leave_its_training_range():
    """An anti-windup integrator, clamped to [0, 1]: a linear map of its increments integrates
    straight through the clamp under a held input; ``bounded`` holds it on its data."""
    rng = np.random.default_rng(11)

    def clamped(u):
        y = np.zeros((u.shape[0], 1))
        for k in range(1, u.shape[0]):
            y[k] = min(max(y[k - 1, 0] + 0.05 * u[k, 0], 0.0), 1.0)
        return y

    U = [np.repeat(rng.uniform(-1, 1, size=(20, 1)), 25, axis=0) for _ in range(6)]
    Y = [clamped(u) for u in U]
    u = np.r_[np.ones((200, 1)), -np.ones((300, 1))]    # up into the top clamp, then down into the bottom one
    truth = clamped(u)[:, 0]
    free = StepMap(Polynomial(degree=1), input_lags=[0], output_lags=[1]).fit(U, Y).simulate(u, truth[:1, None])[:, 0]
    held_map = StepMap(Polynomial(degree=1), input_lags=[0], output_lags=[1], bounded="all").fit(U, Y)
    held = held_map.simulate(u, truth[:1, None])[:, 0]
    assert free.max() > 1.5 and free.min() < -0.5                          # through both clamps
    assert held.min() >= 0.0 and held.max() <= 1.0
    assert np.abs(held - truth).max() < 0.4 * np.abs(free - truth).max()
    assert np.all(held[-100:] == 0.0) and np.all(truth[-100:] == 0.0)      # on the bottom clamp, as the system
    ev = held_map.fast_evaluator()
    ev.reset(u, truth[:1, None])
    np.testing.assert_allclose([float(ev.step(np.ascontiguousarray(r))[0]) for r in u[1:]], held[1:], atol=1e-12)
    with pytest.raises(ValidationError, match="bounded"):
        StepMap(Polynomial(), bounded=[3]).fit(U, Y)
