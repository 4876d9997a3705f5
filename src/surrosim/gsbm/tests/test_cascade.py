"""GSBM on synthetic cascades: free run against the known system, wiring errors, compiled vs
NumPy path, batch vs steps, state round trip."""

from __future__ import annotations

import numpy as np
import pytest

from surrosim.errors import NotFittedError, ValidationError, WiringError
from surrosim.gsbm import GSBM, Envelope, Stage
from surrosim.surrogates import ANN, Polynomial
from surrosim.surrogates.step_map import StepMap
from surrosim.system import Model

DT = 0.01


def inputs(T: int, seed: int) -> np.ndarray:
    """Two external inputs: held random levels, smoothed (like a driver)."""
    rng = np.random.default_rng(seed)
    U = np.repeat(rng.uniform(-1, 1, size=(T // 20 + 1, 2)), 20, axis=0)[:T]
    for k in range(1, T):
        U[k] = 0.7 * U[k - 1] + 0.3 * U[k]
    return U


def system(U: np.ndarray, y0=(0.0, 0.0), torn: bool = False) -> np.ndarray:
    """y1_k = 0.9 y1_{k-1} + 0.1 u1_k (+ 0.05 y2_{k-1}); y2_k = 0.8 y2_{k-1} + 0.2 y1_k u2_k."""
    Y = np.zeros((U.shape[0], 2))
    Y[0] = y0
    for k in range(1, U.shape[0]):
        Y[k, 0] = 0.9 * Y[k - 1, 0] + 0.1 * U[k, 0] + (0.05 * Y[k - 1, 1] if torn else 0.0)
        Y[k, 1] = 0.8 * Y[k - 1, 1] + 0.2 * Y[k, 0] * U[k, 1]
    return Y


def fit_stages(torn: bool = False, family=None) -> list[Stage]:
    runs = [inputs(400, s) for s in range(4)]
    outs = [system(U, torn=torn) for U in runs]
    fam = family if family is not None else Polynomial(degree=2, alpha=1e-12)
    if torn:  # the torn column at row k holds y2 of row k - 1 (what the cascade has at k)
        u1 = [np.c_[U[:, :1], np.r_[Y[:1, 1], Y[:-1, 1]]] for U, Y in zip(runs, outs, strict=True)]
    else:
        u1 = [U[:, :1] for U in runs]
    sm1 = StepMap(fam, input_lags=1, output_lags=1).fit(u1, [Y[:, :1] for Y in outs])
    sm2 = StepMap(fam, input_lags=1, output_lags=1).fit(
        [np.c_[Y[:, :1], U[:, 1:]] for U, Y in zip(runs, outs, strict=True)], [Y[:, 1:] for Y in outs])
    s1 = Stage("submodel_1", sm1, ("u1", "y2") if torn else ("u1",), ("y1",), ("y2",) if torn else ())
    return [s1, Stage("submodel_2", sm2, ("y1", "u2"), ("y2",))]


@pytest.fixture(scope="module")
def cascade() -> GSBM:
    return GSBM(fit_stages(), dt=DT, input_names=("u1", "u2"), output_names=("y1", "y2"))


@pytest.fixture(scope="module")
def torn_cascade() -> GSBM:
    return GSBM(fit_stages(torn=True), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))


def test_is_a_model_and_reproduces_the_system_in_free_run(cascade):
    assert isinstance(cascade, Model)
    U = inputs(300, 99)
    ref = system(U, y0=(0.3, -0.1))
    cascade.reset(initial={"y1": 0.3, "y2": -0.1})
    Y = np.vstack([cascade.step(u) for u in U])
    assert Y.shape == (300, 2)
    np.testing.assert_allclose(Y, ref, atol=1e-8)


def test_torn_input_comes_from_previous_step(torn_cascade):
    U = inputs(300, 7)
    ref = system(U, y0=(0.2, 0.1), torn=True)
    Y = torn_cascade.simulate(U, initial={"y1": 0.2, "y2": 0.1})
    np.testing.assert_allclose(Y, ref[:, ::-1], atol=1e-8)


@pytest.mark.parametrize("which", ["cascade", "torn_cascade"])
def test_compiled_step_equals_numpy_path_and_batch_equals_steps(which, request):
    g = request.getfixturevalue(which)
    U = inputs(200, 3)
    init = {"y1": 0.1, "y2": 0.05}
    g.reset(initial=init)
    steps = np.vstack([g.step(u) for u in U])
    numpy_path = g.simulate(U[None], initial=init, method="numpy")[0]
    compiled_run = g.simulate(U, initial=init)
    np.testing.assert_allclose(steps, numpy_path, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(steps, compiled_run)
    batch = g.simulate(np.stack([U, inputs(200, 4)]), initial=init)
    np.testing.assert_array_equal(batch[0], steps)
    np.testing.assert_allclose(g.simulate(np.stack([U, inputs(200, 4)]), initial=init, method="numpy"), batch,
                               rtol=1e-12, atol=1e-12)
    with pytest.raises(ValidationError, match="method = 'gpu'"):
        g.simulate(U, method="gpu")


def test_compiled_equals_numpy_with_an_ann_and_longer_lags():
    runs = [inputs(300, s) for s in range(3)]
    outs = [system(U) for U in runs]
    sm1 = StepMap(ANN(hidden_layer_sizes=(8,), max_iter=50, random_state=0), input_lags=2, output_lags=2).fit(
        [U[:, :1] for U in runs], [Y[:, :1] for Y in outs])
    sm2 = StepMap(Polynomial(degree=2), input_lags=(0, 2), output_lags=(1, 3), target="next").fit(
        [np.c_[Y[:, :1], U[:, 1:]] for U, Y in zip(runs, outs, strict=True)], [Y[:, 1:] for Y in outs])
    g = GSBM([Stage("a", sm1, ("u1",), ("y1",)), Stage("b", sm2, ("y1", "u2"), ("y2",))],
             dt=DT, input_names=("u1", "u2"), output_names=("y2",))
    U = inputs(150, 11)
    steps = np.vstack([g.step(u) for u in U])
    np.testing.assert_allclose(steps, g.simulate(U[None], method="numpy")[0], rtol=1e-12, atol=1e-12)


def test_first_step_returns_initial_and_state_round_trips(cascade):
    U = inputs(120, 5)
    cascade.reset(u0=U[0], initial={"y2": 0.4})
    np.testing.assert_array_equal(cascade.step(U[0]), [[0.0, 0.4]])
    for u in U[1:50]:
        cascade.step(u)
    state = cascade.get_state()
    rest = np.vstack([cascade.step(u) for u in U[50:]])
    cascade.reset()
    cascade.set_state(state)
    np.testing.assert_array_equal(np.vstack([cascade.step(u) for u in U[50:]]), rest)
    state.v[:] = 99.0  # a taken state is a copy
    cascade.set_state(cascade.get_state())


def test_simulate_leaves_step_state_alone(cascade):
    U = inputs(60, 8)
    cascade.reset()
    first = np.vstack([cascade.step(u) for u in U[:30]])
    cascade.simulate(U, initial={"y1": 5.0})
    cascade.reset()
    np.testing.assert_array_equal(np.vstack([cascade.step(u) for u in U[:30]]), first)


def test_wiring_errors_name_stage_and_column():
    s1, s2 = fit_stages()
    with pytest.raises(WiringError) as err:
        GSBM([s1, Stage("submodel_2", s2.step_map, ("y1", "u22"), ("y2",))], dt=DT,
             input_names=("u1", "u2"), output_names=("y2", "yaw"))
    msg = str(err.value)
    assert "stage 'submodel_2': input 'u22' is produced by no earlier stage" in msg
    assert "did you mean 'u2'" in msg
    assert "output column 'yaw'" in msg
    assert len(err.value.problems) == 2
    with pytest.raises(WiringError, match="input 'y1' is produced by stage 'submodel_1', which is not earlier.*torn="):
        GSBM([s2, s1], dt=DT, input_names=("u1", "u2"), output_names=("y2",))
    with pytest.raises(WiringError, match="stage 'submodel_2': 1 input names"):
        GSBM([s1, Stage("submodel_2", s2.step_map, ("y1",), ("y2",))], dt=DT,
             input_names=("u1", "u2"), output_names=("y2",))
    with pytest.raises(WiringError, match="output 'y1' is already produced by stage 'submodel_1'"):
        GSBM([s1, Stage("submodel_2", s2.step_map, ("y1", "u2"), ("y1",))], dt=DT,
             input_names=("u1", "u2"), output_names=("y1",))
    with pytest.raises(WiringError, match="torn column 'u2' is not one of its inputs"):
        GSBM([s1, Stage("submodel_2", s2.step_map, ("y1", "u1"), ("y2",), ("u2",))], dt=DT,
             input_names=("u1", "u2"), output_names=("y2",))


def test_strided_map_runs_at_its_own_step_and_continues_linearly_between():
    """A stride-3 map: at steps 3j, y = y_{3(j-1)} + f(u_3j, u_3(j-1), y_3(j-1)) (its coarse free
    run, as trained on decimated data); in between, the outputs follow the last step's slope."""
    U = [inputs(600, s) for s in range(3)]
    sm = StepMap(Polynomial(degree=1, alpha=1e-12), stride=3).fit([u[:, :1] for u in U],
                                                                   [system(u)[:, :1] for u in U])
    g = GSBM([Stage("s", sm, ("u1",), ("y1",))], dt=DT, input_names=("u1",), output_names=("y1",))
    u = inputs(200, 42)[:, :1]
    y0 = float(u[0, 0])
    Y = g.simulate(u, initial={"y1": y0})[:, 0]
    est = sm.estimator_
    coarse = [y0]
    for j in range(1, (200 - 1) // 3 + 1):
        coarse.append(coarse[-1] + est.predict(np.array([[u[3 * j, 0], u[3 * (j - 1), 0], coarse[-1]]]))[0, 0])
    np.testing.assert_allclose(Y[::3], coarse, rtol=1e-12, atol=1e-12)
    for k in range(1, 200):
        j, ph = divmod(k, 3)
        if ph:
            prev = coarse[j - 1] if j >= 1 else coarse[0]
            np.testing.assert_allclose(Y[k], coarse[j] + (coarse[j] - prev) * ph / 3, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g.simulate(np.stack([u, u]), initial={"y1": y0}, method="numpy")[1, :, 0], Y, rtol=1e-12, atol=1e-12)
    # and the whole run tracks the 1-step system it was fitted to (between map steps the
    # extrapolation overshoots where the input jumps, by up to a step's change)
    truth = system(np.c_[u, u], y0=(y0, 0.0))[:, 0]
    np.testing.assert_allclose(Y[::3], truth[::3], atol=0.06)
    np.testing.assert_allclose(Y, truth, atol=0.15)
    # state round trip mid-way between two map steps
    g.reset(initial={"y1": y0})
    for v in u[:7]:
        g.step(v)
    st = g.get_state()
    a = np.vstack([g.step(v) for v in u[7:20]])
    g.set_state(st)
    np.testing.assert_array_equal(np.vstack([g.step(v) for v in u[7:20]]), a)


def test_a_phased_map_runs_at_its_own_steps_and_every_path_agrees(tmp_path):
    """Stride 3, phase 1: the map runs at steps 1, 4, 7, ... (its first from the initial state),
    holds the initial value before; the compiled step, the batch path and a reloaded file agree."""
    from surrosim.gsbm import load_gsbm, save_gsbm
    U = [inputs(600, s) for s in range(3)]
    sm = StepMap(Polynomial(degree=1, alpha=1e-12), stride=3).fit([u[:, :1] for u in U],
                                                                   [system(u)[:, :1] for u in U])
    g = GSBM([Stage("s", sm, ("u1",), ("y1",), phase=1)], dt=DT, input_names=("u1",), output_names=("y1",))
    u = inputs(100, 7)[:, :1]
    y0 = float(u[0, 0])
    Y = g.simulate(u, initial={"y1": y0})[:, 0]
    est = sm.estimator_
    # map steps k = 1 + 3j read u at k and at its previous map step (clamped to step 0), y at its previous
    coarse, prev_u = [y0], u[0, 0]
    for k in range(1, 100, 3):
        coarse.append(coarse[-1] + est.predict(np.array([[u[k, 0], prev_u, coarse[-1]]]))[0, 0])
        prev_u = u[k, 0]
    np.testing.assert_allclose(Y[1::3], coarse[1:], rtol=1e-12, atol=1e-12)
    assert Y[0] == y0
    np.testing.assert_allclose(g.simulate(np.stack([u, u]), initial={"y1": y0}, method="numpy")[0, :, 0], Y, rtol=1e-12, atol=1e-12)
    back = load_gsbm(tmp_path / "g.npz") if save_gsbm(g, tmp_path / "g.npz") else None
    assert back.stages[0].phase == 1
    np.testing.assert_array_equal(back.simulate(u, initial={"y1": y0})[:, 0], Y)
    with pytest.raises(WiringError, match=r"phase = 3, expected an integer in \[0, 2\]"):
        GSBM([Stage("s", sm, ("u1",), ("y1",), phase=3)], dt=DT, input_names=("u1",), output_names=("y1",))


def test_a_rounded_output_stays_in_its_training_range_in_the_cascade(tmp_path):
    """The compiled step, the batch path and a reloaded file all hold a rounded output to the
    values it was trained on (a counter that learned "one up per step" stops at 4)."""
    from surrosim.gsbm import load_gsbm, save_gsbm
    from surrosim.surrogates import Tree
    sm = StepMap(Tree(min_samples_leaf=1), input_lags=[0], output_lags=[1], discrete=[0]).fit(
        [np.zeros((4, 1))] * 3, [np.arange(1.0, 5.0)[:, None]] * 3)
    g = GSBM([Stage("s", sm, ("u1",), ("gear",))], dt=DT, input_names=("u1",), output_names=("gear",))
    u = np.zeros((10, 1))
    want = [1, 2, 3] + [4] * 7
    assert g.simulate(u, initial={"gear": 1.0})[:, 0].tolist() == want
    assert g.simulate(np.stack([u, u]), initial={"gear": 1.0}, method="numpy")[1, :, 0].tolist() == want
    save_gsbm(g, tmp_path / "g.npz")
    assert load_gsbm(tmp_path / "g.npz").simulate(u, initial={"gear": 1.0})[:, 0].tolist() == want


def test_refuses_unfitted_and_bad_arguments(cascade):
    s1, s2 = fit_stages()
    with pytest.raises(NotFittedError, match="stage 'x'"):
        GSBM([Stage("x", StepMap(Polynomial()), ("u1",), ("y1",))], dt=DT, input_names=("u1",), output_names=("y1",))
    with pytest.raises(ValidationError, match="initial sets \\['y3'\\]"):
        cascade.reset(initial={"y3": 1.0})
    with pytest.raises(ValidationError, match="u has shape \\(3,\\), expected \\(2,\\)"):
        cascade.step(np.zeros(3))
    with pytest.raises(ValidationError, match="inputs have shape"):
        cascade.simulate(np.zeros((10, 3)))
    with pytest.raises(ValidationError, match="envelope covers"):
        GSBM([s1, s2], dt=DT, input_names=("u1", "u2"), output_names=("y2",),
             envelope=Envelope(("u1",), [0.0], [1.0]))


def test_compiled_step_does_not_allocate(torn_cascade):
    from numba.core.runtime import _nrt_python, rtsys

    was_on = _nrt_python.memsys_stats_enabled()
    _nrt_python.memsys_enable_stats()
    try:
        from numba import njit

        c = torn_cascade._c
        assert c.cached   # the generated step over flat buffers
        U = inputs(1000, 2)
        torn_cascade.reset()
        c.u[:] = U[0]
        c.step()
        # a call from Python adapts its array arguments (an NRT record each, freed on return):
        # the step allocates exactly what an empty function of the same arguments does
        args = (c._F, c._I, c._B, c._X, c.u, c.y)
        empty = njit(lambda F, I, B, X, u, y: None)
        empty(*args)
        s0 = rtsys.get_allocation_stats()
        for _ in U[1:]:
            empty(*args)
        s1 = rtsys.get_allocation_stats()
        for u in U[1:]:
            c.u[:] = u
            c.step()
        s2 = rtsys.get_allocation_stats()
        assert s2.alloc - s1.alloc == s1.alloc - s0.alloc
        assert s2.alloc - s2.free == s0.alloc - s0.free   # nothing kept
        Y = np.empty((1000, 2))
        a0 = rtsys.get_allocation_stats().alloc
        c.run(U[:10], Y[:10])
        a1 = rtsys.get_allocation_stats().alloc
        c.run(U, Y)
        assert rtsys.get_allocation_stats().alloc - a1 == a1 - a0   # per call, not per step
    finally:
        if not was_on:
            _nrt_python.memsys_disable_stats()
