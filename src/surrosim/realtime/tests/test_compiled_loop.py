"""The compiled real-time loop: the same run as the Python loop, paced, counted and recorded alike."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from surrosim._paced import COMPILED_CLOCK, mono_ns, new_state, next_release
from surrosim.errors import ValidationError
from surrosim.gsbm import GSBM, Envelope, save_gsbm
from surrosim.gsbm.tests.test_cascade import DT, fit_stages, inputs
from surrosim.realtime import ArrayInput, GuardedModel, run_realtime

from .standins import KinematicCar

pytestmark = pytest.mark.skipif(not COMPILED_CLOCK, reason="the compiled clock is Linux's")


@pytest.fixture(scope="module")
def gsbm() -> GSBM:
    return GSBM(fit_stages(torn=True), dt=DT, input_names=("u1", "u2"), output_names=("y2", "y1"))


def test_paced_compiled_run_records_what_the_python_loop_records(gsbm):
    U = inputs(40, 3)   # 0.4 s at the GSBM's 10 ms step
    fast = run_realtime(gsbm, ArrayInput(U))
    slow = run_realtime(gsbm, ArrayInput(U), compiled=False)
    assert (fast.report.loop, slow.report.loop) == ("compiled", "python")
    np.testing.assert_array_equal(fast.recording.outputs, slow.recording.outputs)
    np.testing.assert_array_equal(fast.recording.inputs, U)
    np.testing.assert_array_equal(fast.recording.outputs, gsbm.simulate(U))
    r, rec = fast.report, fast.recording
    assert r.steps == 40 and not r.free_run
    assert r.wall_s >= 40 * DT            # paced: never ahead of the wall clock
    assert (rec.lateness >= 0).all() and (rec.compute > 0).all()
    # each step started at or after its release time k*dt, in order
    assert (rec.wall_time >= rec.time - 1e-9).all() and (np.diff(rec.wall_time) > 0).all()
    assert r.to_dict()["loop"] == "compiled"


def test_free_run_goes_back_to_back_and_gives_the_offline_outputs(gsbm):
    U = inputs(3000, 5)   # 30 s of simulated time
    res = run_realtime(gsbm, ArrayInput(U), pace=False)
    assert res.report.free_run and res.report.misses == 0 and res.report.skipped == 0
    np.testing.assert_array_equal(res.recording.outputs, gsbm.simulate(U))
    py = run_realtime(gsbm, ArrayInput(U[:300]), pace=False, compiled=False)
    assert py.report.free_run and py.report.loop == "python"
    np.testing.assert_array_equal(py.recording.outputs, gsbm.simulate(U[:300]))


def test_unrecorded_run_keeps_timing_only(gsbm):
    res = run_realtime(gsbm, ArrayInput(inputs(200, 2)), pace=False, record=False)
    assert res.recording.outputs.shape == (0, 2) and res.recording.compute.shape == (200,)
    assert res.report.non_finite is None


def test_compiled_late_policies_count_and_skip_as_the_shared_rule_says(gsbm):
    # a run whose clock started 1,000 steps ago: the first step is 10 s late
    U = inputs(60, 1)
    for skip, keep in ((True, 0), (False, 50), (False, 3)):
        gsbm.reset(U[0])
        P = new_state(DT, spin=5e-4, late_skip=skip, max_catch_up=keep)
        P[0] = int(mono_ns()) - 1000 * P[4]
        P[8] = np.iinfo(np.int64).max
        RT, Y = np.zeros((60, 3)), np.zeros((60, 2))
        assert gsbm.paced(U, Y, np.zeros(2), RT, 0, 60, True, P) == 60
        skipped = int(P[3])
        # step 0 misses; the rule leaves `keep` overdue release times to run back to back, each a miss
        assert 1000 - keep - 1 <= skipped <= 1000 - keep + 1
        assert max(keep, 1) <= P[2] <= keep + 1
        assert RT[0, 1] > 9.9                      # lateness of step 0 (s)
        np.testing.assert_array_equal(Y, gsbm.simulate(U))


def test_next_release_is_the_documented_rule():
    dt = 1_000_000
    assert next_release(500_000, 0, 0, dt, 0, 50) == (1, 0, 0)          # ended before its deadline
    assert next_release(2_500_000, 0, 0, dt, 0, 50) == (1, 0, 1)        # a miss, caught up
    assert next_release(2_500_000, 0, 0, dt, 1, 50) == (3, 2, 1)        # skip: to the next future release
    assert next_release(100_500_000, 0, 0, dt, 0, 50) == (51, 50, 1)    # catch-up keeps 50 overdue


def test_count_only_guard_counts_alike_in_both_loops(gsbm):
    U = inputs(3000, 11)
    counts = []
    for compiled in (None, False):
        guarded = GuardedModel(gsbm, Envelope.from_data(gsbm.input_names, U[:1500]))
        assert guarded.pace_compiled
        res = run_realtime(guarded, ArrayInput(U), pace=False, compiled=compiled)
        counts.append((res.report.loop, res.report.guard))
    assert [c[0] for c in counts] == ["compiled", "python"]
    assert counts[0][1] == counts[1][1] and counts[0][1]["outside"] > 0


def test_runs_the_compiled_loop_cannot_take_are_paced_in_python_or_refused(gsbm):
    assert run_realtime(KinematicCar(), ArrayInput(np.zeros((5, 3)))).report.loop == "python"
    with pytest.raises(ValidationError, match="KinematicCar has no compiled paced step"):
        run_realtime(KinematicCar(), ArrayInput(np.zeros((5, 3))), compiled=True)
    with_fallback = GuardedModel(gsbm, Envelope.from_data(gsbm.input_names, inputs(100, 1)), fallback=gsbm)
    assert not with_fallback.pace_compiled
    assert run_realtime(with_fallback, ArrayInput(inputs(5, 1))).report.loop == "python"


class _Counting:
    """Counts the calls of a model's compiled ``paced`` (one per chunk of steps)."""

    def __init__(self, model):
        self.model, self.calls = model, 0
        self.paced_fn = model.paced

    def __call__(self, *args):
        self.calls += 1
        return self.paced_fn(*args)


def test_chunks_return_at_most_every_tenth_of_a_second_without_a_status_hook(gsbm, monkeypatch):
    count = _Counting(gsbm)
    monkeypatch.setattr(gsbm, "paced", count)
    run_realtime(gsbm, ArrayInput(inputs(30_000, 2)), pace=False)
    assert count.calls <= 1 + 10        # the warm-up call and chunks of 0.1 s: not one call per step
    count.calls = 0
    res = run_realtime(gsbm, ArrayInput(inputs(50, 2)))   # 0.5 s paced
    assert res.report.steps == 50 and 2 <= count.calls <= 1 + 5 + 2


def test_a_real_time_step_of_several_gsbm_steps_runs_alike_in_both_loops(gsbm):
    from surrosim.study.built import RealtimeGSBM

    rt = RealtimeGSBM(gsbm, {}, 3 * DT)
    U = inputs(500, 6)
    fast = run_realtime(rt, ArrayInput(U), pace=False)
    slow = run_realtime(rt, ArrayInput(U), pace=False, compiled=False)
    assert fast.report.loop == "compiled" and rt.dt == pytest.approx(3 * DT)
    np.testing.assert_array_equal(fast.recording.outputs, slow.recording.outputs)
    # each real-time step holds its input over three GSBM steps and gives the first one's outputs
    np.testing.assert_array_equal(fast.recording.outputs, gsbm.simulate(np.repeat(U, 3, axis=0))[::3])


def test_paced_checks_its_buffers_before_compiled_code_touches_them(gsbm):
    P = new_state(DT, spin=5e-4, late_skip=False, max_catch_up=50)
    U, Y, Z, RT = np.zeros((5, 2)), np.zeros((5, 2)), np.zeros(2), np.zeros((5, 3))
    with pytest.raises(ValidationError, match="do not fit"):
        gsbm.paced(U, Y, Z, RT, 0, 2_000_000, True, P)
    with pytest.raises(ValidationError, match="U must be a C-contiguous 2-D float64 array of 2 columns"):
        gsbm.paced(np.zeros((5, 3)), Y, Z, RT, 0, 5, True, P)
    with pytest.raises(ValidationError, match="P must be"):
        gsbm.paced(U, Y, Z, RT, 0, 5, True, P.astype(float))
    with pytest.raises(ValidationError, match="do not fit"):
        gsbm.paced(U, np.zeros((1, 2)), Z, RT, 0, 5, True, P)    # keep needs a row per step


def test_ctrl_c_as_a_signal_during_a_guarded_compiled_run_keeps_runs_and_counts_together(gsbm):
    import signal
    import threading

    U = inputs(400, 4)   # 4 s if it were not stopped
    guarded = GuardedModel(gsbm, Envelope.from_data(gsbm.input_names, U[:50]))
    run_realtime(guarded, ArrayInput(U[:2]))   # compiled before the signal is armed (not hit mid-compile)
    # Python's own Ctrl-C handler (an earlier test's library, Dask say, may have left another one)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    timer = threading.Timer(0.7, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        res = run_realtime(guarded, ArrayInput(U))
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, before)
    n = res.report.steps
    assert res.report.interrupted and res.report.loop == "compiled" and 0 < n < 400
    assert res.report.guard["steps"] == n and res.recording.outputs.shape == (n, 2)
    np.testing.assert_array_equal(res.recording.outputs, gsbm.simulate(U)[:n])
    np.testing.assert_array_equal(res.recording.inputs, U[:n])


def test_ctrl_c_between_compiled_chunks_ends_with_the_steps_run(gsbm):
    calls = []

    def stop(status) -> None:
        calls.append(status.steps)
        raise KeyboardInterrupt

    U = inputs(400, 4)   # 4 s if it were not stopped
    res = run_realtime(gsbm, ArrayInput(U), on_status=stop, status_every=0.05)
    assert res.report.interrupted and res.report.loop == "compiled"
    assert calls and res.report.steps == calls[0] < 400
    np.testing.assert_array_equal(res.recording.outputs, gsbm.simulate(U)[:res.report.steps])
    np.testing.assert_array_equal(res.recording.inputs, U[:res.report.steps])


_SCRIPT = """
import json, sys
import numpy as np
from surrosim.gsbm import load_gsbm
from surrosim.realtime import ArrayInput, run_realtime
g = load_gsbm(sys.argv[1])
res = run_realtime(g, ArrayInput(np.load(sys.argv[2])), pace=False)
print(json.dumps({"loop": res.report.loop, "use": g._c.cache_use(), "Y": res.recording.outputs.tolist()}))
"""


@pytest.mark.slow
def test_a_second_process_loads_the_compiled_loop(gsbm, tmp_path):
    model = tmp_path / "g.npz"
    save_gsbm(gsbm, model)
    U = inputs(200, 9)
    np.save(tmp_path / "U.npy", U)
    env = {**os.environ, "SURROSIM_CACHE": str(tmp_path / "cache")}
    runs = [json.loads(subprocess.run([sys.executable, "-c", _SCRIPT, str(model), str(tmp_path / "U.npy")], env=env,
                                      capture_output=True, text=True, timeout=600, check=True).stdout.splitlines()[-1])
            for _ in range(2)]
    assert runs[0]["loop"] == runs[1]["loop"] == "compiled"
    assert runs[0]["use"]["compiled"] >= 1 and runs[1]["use"]["compiled"] == 0 and runs[1]["use"]["loaded"] >= 1
    assert runs[0]["Y"] == runs[1]["Y"]
    np.testing.assert_array_equal(np.array(runs[1]["Y"]), gsbm.simulate(U))


def test_a_bad_fixed_envelope_hook_and_refused_buffers_are_clear_errors(gsbm):
    env = Envelope.from_data(gsbm.input_names, inputs(100, 1))

    class Hook:
        def __call__(self, u, active):
            return u

        def fixed(self, primary):
            return "nonsense"

    with pytest.raises(ValidationError, match=r"fixed\(primary\) must give None or a pair"):
        assert GuardedModel(gsbm, env, envelope_inputs=Hook()).pace_compiled
    guarded = GuardedModel(gsbm, env)
    P = new_state(DT, spin=5e-4, late_skip=False, max_catch_up=50)
    with pytest.raises(ValidationError, match="do not fit"):
        guarded.paced(np.zeros((5, 2)), np.zeros((5, 2)), np.zeros(2), np.zeros((5, 3)), 0, 2_000_000, True, P)
    assert guarded.guard_report()["steps"] == 0
