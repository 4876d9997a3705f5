"""The cascade's step is generated, compiled once and loaded from Numba's disk cache by later processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.gsbm import GSBM, Stage, save_gsbm
from surrosim.gsbm.tests.test_cascade import DT, fit_stages, inputs, system
from surrosim.surrogates import MARS, Polynomial
from surrosim.surrogates.residual import Residual
from surrosim.surrogates.step_map import StepMap
from surrosim.surrogates.tree import Tree

_SCRIPT = """
import json, sys
import numpy as np
from surrosim.gsbm import load_gsbm
g = load_gsbm(sys.argv[1])
U = np.load(sys.argv[2])
Y = g.simulate(U)
g.reset()
y0 = g.step(U[0])
print(json.dumps({"use": g._c.cache_use(), "cached": g._c.cached, "Y": Y.tolist(), "y0": y0.tolist()}))
"""


def _run(model: Path, U: Path, cache: Path) -> dict:
    env = {**os.environ, "SURROSIM_CACHE": str(cache)}
    out = subprocess.run([sys.executable, "-c", _SCRIPT, str(model), str(U)], env=env, capture_output=True,
                         text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_a_second_process_loads_the_step_instead_of_compiling_it(tmp_path):
    # a composite family (the vehicle's suspension's: a linear map plus a tree of its residual)
    g = GSBM(fit_stages(torn=True, family=Residual(Polynomial(degree=1), Tree(max_leaf_nodes=4))), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))
    model = tmp_path / "g.npz"
    save_gsbm(g, model)
    U = inputs(300, 11)
    np.save(tmp_path / "U.npy", U)
    first = _run(model, tmp_path / "U.npy", tmp_path / "cache")
    second = _run(model, tmp_path / "U.npy", tmp_path / "cache")
    assert first["cached"] and second["cached"]
    assert first["use"] == {"loaded": 0, "compiled": 2}     # run and call, compiled and written
    assert second["use"] == {"loaded": 2, "compiled": 0}    # both taken from the disk cache
    assert second["Y"] == first["Y"] and second["y0"] == first["y0"]
    np.testing.assert_array_equal(np.array(first["Y"]), g.simulate(U))   # this process, same numbers
    assert len(list((tmp_path / "cache" / "gsbm").glob("gsbm_*.py"))) == 1


def _stages(family) -> list[Stage]:
    return fit_stages(torn=True, family=family)


@pytest.mark.parametrize("family", [MARS(max_degree=1, max_terms=8), Tree(max_leaf_nodes=8),
                                    Residual(Polynomial(degree=1), Tree(max_leaf_nodes=4)),
                                    Residual(Residual(Polynomial(degree=1), Tree(max_leaf_nodes=4)), MARS(max_terms=6))],
                         ids=["MARS", "Tree", "Residual", "nested Residual"])
def test_the_generated_step_equals_the_closure_chain_bit_for_bit(family):
    g = GSBM(_stages(family), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))
    c = g._c
    assert c.cached
    U = inputs(250, 5)
    init = {"y1": 0.1, "y2": -0.2}
    want = g.simulate(U, initial=init)
    # the same state stepped by the closure chain (built on first use of .box, composed by the
    # vehicle's step), alternating with the generated step
    g.reset(initial=init)
    got = []
    for k, u in enumerate(U):
        if k % 2:
            got.append(g.step(u)[0].copy())
        else:
            c.u[:] = u
            c.advance(c.box, c.u, c.y)
            got.append(c.y.copy())
    np.testing.assert_array_equal(np.array(got), want)


class _Own(Polynomial):
    """A family whose kernel is a user's closure (not importable): its cascade keeps the closure chain."""

    def fast_spec(self):
        from numba import njit

        @njit
        def own(coef, x, out):
            for k in range(out.shape[0]):
                out[k] = coef[k] * x[0]

        return own, (np.full(self.n_outputs_, 0.5),)


def test_a_closure_kernel_keeps_the_closure_chain():
    g = GSBM(_stages(_Own(degree=1)), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))
    assert not g._c.cached and g._c.cache_use() == {"loaded": 0, "compiled": 0}
    U = inputs(100, 2)
    Y = g.simulate(U)
    g.reset()
    np.testing.assert_array_equal(np.vstack([g.step(u) for u in U]), Y)
    assert np.all(np.isfinite(Y)) and np.ptp(Y) > 0


def _strided(family) -> list[Stage]:
    """The torn two-stage cascade with its second map at stride 3, phase 1 (extrapolated in between)."""
    s1, s2 = fit_stages(torn=True, family=family)
    runs = [inputs(600, s) for s in range(3)]
    outs = [system(U, torn=True) for U in runs]
    sm2 = StepMap(family, stride=3).fit([np.c_[Y[:, :1], U[:, 1:]] for U, Y in zip(runs, outs, strict=True)],
                                        [Y[:, 1:] for Y in outs])
    return [s1, Stage(s2.name, sm2, s2.inputs, s2.outputs, phase=1)]


@pytest.mark.parametrize("family", [Residual(Polynomial(degree=1), Tree(max_leaf_nodes=4)), _Own(degree=1)],
                         ids=["generated (threads)", "closure chain (in turn)"])
def test_a_batch_over_threads_equals_each_scenario_run_alone_bit_for_bit(family):
    g = GSBM(_strided(family), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))
    assert g.compiled_step.cached == (not isinstance(family, _Own))
    init = {"y1": 0.1, "y2": -0.2}
    E = np.stack([inputs(157, s) for s in range(7)])           # 7 scenarios over 1, 2, 3 threads: uneven shares
    alone = np.stack([g.simulate(U, initial=init) for U in E])
    g.reset(initial={"y1": 0.5})
    for u in E[0, :10]:                                           # a run in progress: the batch leaves it alone
        g.step(u)
    before = g.get_state()
    for w in (1, 2, 3, None):
        np.testing.assert_array_equal(g.simulate(E, initial=init, workers=w), alone)
    after = g.get_state()
    np.testing.assert_array_equal(after.v, before.v)
    assert after.k == before.k
    if g.compiled_step.cached:   # (the closure family's kernel is not its predict: the NumPy path differs)
        np.testing.assert_allclose(g.simulate(E, initial=init, method="numpy"), alone, rtol=1e-12, atol=1e-12)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValidationError, match=r"workers = .*expected a whole number >= 1 or None"):
            g.simulate(E, workers=bad)
