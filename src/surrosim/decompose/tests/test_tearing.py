"""Tearing and decompose() on a synthetic System: declared tears, refusals, refinement, submodels."""

import numpy as np
import pytest

from surrosim.decompose import DSM, LagError, decompose, lag_errors, pre, select_tears
from surrosim.errors import ValidationError

from .synthetic import synthetic_inputs, synthetic_system

SYSTEM = synthetic_system()


def _lag(coupling, err):
    return LagError(coupling, {"ride": err / 3}, {"ride": err})


# measured values come from the slow test below; these stand-ins keep the fast tests fast
LAG = {("link", "body_speed"): _lag(("link", "body_speed"), 0.08),
       ("link", "source_speed"): _lag(("link", "source_speed"), 1.1),
       ("ride", "body_speed"): _lag(("ride", "body_speed"), 0.35)}


def test_pre_is_relative_to_the_reference_peak_with_a_floor():
    y = np.array([0.0, 2.0, -4.0])
    assert np.allclose(pre(y, y - 1.0), [25.0, 25.0, 25.0])
    assert np.all(np.isfinite(pre(np.zeros(3), np.ones(3))))


def test_declared_tear_gives_three_submodels_in_cascade():
    dec = decompose(SYSTEM, lag_errors=LAG)
    assert dec.blocks == (("source", "link"), ("body", "contact"), ("ride",))
    assert [t.port for t in dec.torn] == ["body_speed"] and dec.torn[0].lag_max_pre == pytest.approx(0.08)
    first, second, sink = dec.submodels
    assert first.external_inputs == ("drive", "trim") and first.coupled_inputs == ()
    assert [t.provider for t in first.torn_inputs] == ["body"]
    assert second.coupled_inputs == (("link", "push"),)
    assert set(second.outputs) == {"force", "body_speed", "body_acc"}
    assert sink.sink and sink.coupled_inputs == (("body", "body_speed"),)
    assert dec.feedback_untorn < dec.feedback_original


def test_untearable_declaration_merges_the_first_two_submodels():
    dec = decompose(SYSTEM, lag_errors=LAG, untearable=[("link", "body_speed")])
    assert [set(s.members) for s in dec.submodels] == [{"source", "link", "body", "contact"}, {"ride"}]
    assert dec.torn == ()


def test_a_declared_tear_above_the_threshold_is_refused_by_name():
    with pytest.raises(ValidationError, match=r"\('link', 'body_speed'\).*0\.08 %.*threshold 0\.01 %"):
        decompose(SYSTEM, lag_errors=LAG, threshold=0.01)


def test_an_unmeasured_declared_tear_is_refused_unless_verify_is_off():
    with pytest.raises(ValidationError, match="no measured lag error"):
        decompose(SYSTEM)
    assert len(decompose(SYSTEM, verify=False).submodels) == 3


def test_tearing_a_direct_coupling_is_refused():
    dsm = DSM.from_system(SYSTEM)
    bad = DSM(dsm.elements, tuple(
        m if m.receiver != "contact" else type(m)(m.receiver, m.provider,
                                                   tuple(type(lk)(lk.port, lk.direct, False, "wrong") for lk in m.links))
        for m in dsm.marks))
    with pytest.raises(ValidationError, match="only state-carried couplings can be torn"):
        select_tears(bad, verify=False)


def test_tear_below_refines_monotonically():
    prev = None
    sizes = []
    for eps in (0.0, 0.05, 0.1, 0.5, 2.0, 50.0):
        dec = decompose(SYSTEM, tear=eps, lag_errors=LAG)
        assert sorted(e for s in dec.submodels for e in s.members) == sorted(s.name for s in SYSTEM.subsystems)
        if prev is not None:
            assert dec.refines(prev)
        sizes.append(len(dec.submodels))
        prev = dec
    assert sizes == sorted(sizes) and sizes[0] == 2 and sizes[-1] == 4
    # every torn coupling is state-carried and below EPS
    assert all(t.lag_max_pre < 2.0 for t in decompose(SYSTEM, tear=2.0, lag_errors=LAG).torn)


def test_bad_tear_argument():
    with pytest.raises(ValidationError, match="tear"):
        decompose(SYSTEM, tear="all", lag_errors=LAG)


@pytest.mark.slow
def test_lag_errors_are_measured_by_simulation():
    inputs = synthetic_inputs(SYSTEM, n_steps=800)
    le = lag_errors(SYSTEM, inputs)
    assert set(le) == {("link", "body_speed"), ("link", "source_speed"), ("ride", "body_speed")}
    for e in le.values():
        assert 0 < e.mean_pre <= e.max_pre < 5.0  # a one-step lag at dt = 1 ms is a small error
    dec = decompose(SYSTEM, inputs=inputs, lag_errors={k: v for k, v in le.items() if k[1] != "body_speed"})
    assert dec.blocks[0] == ("source", "link") and dec.torn[0].lag_max_pre == pytest.approx(le[("link", "body_speed")].max_pre)


def test_pooled_lag_errors_judge_an_output_one_run_leaves_at_zero_on_the_scale_of_all_runs(monkeypatch):
    """An output one run leaves at rounding level (a car driven straight: lateral forces of 1e-9 N)
    moves by rounding when a coupling is torn: per run that is 100 % of its "peak"; pooled with a run
    that moves it, a millionth of a percent. An output that moves in every run is judged alike."""
    import surrosim.decompose.tearing as tearing

    system = synthetic_system()
    T = 100
    t = np.linspace(0.0, 1.0, T)[:, None, None]
    level = np.concatenate([1e-9 * np.sin(50 * t), np.sin(3 * t)], axis=-1)        # run 1: columns (rounding, moving)
    moving = np.concatenate([np.sin(3 * t), np.sin(3 * t)], axis=-1)              # run 2: both move
    ref = [level, moving]
    torn = [level + np.array([1e-9, 1e-3]), moving + np.array([1e-8, 1e-3])]
    calls = iter([ref, torn, ref, torn])
    monkeypatch.setattr(tearing, "_simulate", lambda *a: next(calls))
    c = next((x.consumer, x.port) for x in system.couplings if x.state_carried)
    cols = ("source_speed", "load")
    monkeypatch.setattr(tearing, "_output_columns", lambda *a: cols)
    alone = lag_errors(system, [np.zeros((T, 3))] * 2, [c])[c]
    pooled = lag_errors(system, [np.zeros((T, 3))] * 2, [c], pooled=True)[c]
    assert alone.max["source_speed"] == pytest.approx(100.0, rel=0.05)         # rounding over rounding
    assert pooled.max["source_speed"] == pytest.approx(1e-8 / 1.0 * 100, rel=1e-4)     # over the peak of run 2
    assert pooled.max["load"] == pytest.approx(alone.max["load"], rel=1e-12)
