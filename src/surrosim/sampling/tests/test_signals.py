"""Excitation signals: ranges, rest, rate limits, seeds, what each generator does, campaigns."""

import math
from collections import Counter

import numpy as np
import pytest
from scipy.signal import welch

from surrosim.errors import ValidationError
from surrosim.sampling import (
    GENERATOR_KINDS,
    KIND_PARAMS,
    LOG_PARAMS,
    VARYING_KINDS,
    CampaignRun,
    InputChannel,
    Scenario,
    campaign_signals,
    canonical_json,
    parameter_space,
    signal,
)

D, DT = 60.0, 0.01
N = round(D / DT) + 1
CH = InputChannel("u", -1.0, 2.0)

# parameters that exercise every generator, clipping included (sine and chirp overshoot)
PARAMS = {
    "steps": {"hold_min": 0.5, "hold_max": 4.0},
    "ramps": {"ramp_min": 0.5, "ramp_max": 3.0, "hold_min": 0.2, "hold_max": 2.0},
    "sine": {"f": 0.3, "offset": 0.8, "amplitude": 1.0, "phase": 1.0, "fade": 2.0},
    "chirp": {"f0": 0.05, "f1": 2.0, "offset": 0.3, "amplitude": 1.0},
    "aprbs": {"hold_min": 0.5, "hold_max": 3.0},
    "smooth": {"cutoff": 0.5, "offset": 0.6, "amplitude": 1.0, "fade": 3.0},
}


def rng(seed=0):
    return np.random.default_rng(seed)


def segments(u):
    """(start, stop) index pairs of the constant pieces of ``u``, and their levels."""
    cuts = np.flatnonzero(np.diff(u) != 0.0) + 1
    starts = np.concatenate(([0], cuts))
    stops = np.concatenate((cuts, [u.size]))
    return starts, stops, u[starts]


def slew_reference(x, max_step):
    y = [x[0]]
    for v in x[1:]:
        y.append(y[-1] + min(max(v - y[-1], -max_step), max_step))
    return np.array(y)


# --- InputChannel ---------------------------------------------------------------------------------

def test_input_channel_defaults_and_coercion():
    a = InputChannel("throttle", 0, 1)
    assert a.rest == 0.0 and a.kinds == VARYING_KINDS and a.rate_limit is None
    assert GENERATOR_KINDS == VARYING_KINDS + ("constant",)     # held levels only where asked for
    assert isinstance(a.low, float) and isinstance(a.high, float)
    assert InputChannel("steer", -0.5, 0.5).rest == 0.0
    assert InputChannel("load", 5.0, 10.0).rest == 5.0          # 0 outside the range: low
    assert InputChannel("vac", -10.0, -5.0).rest == -10.0
    b = InputChannel("brake", 0.0, 300.0, rate_limit=np.float64(50), rest=20, kinds=["steps", "sine"])
    assert b.kinds == ("steps", "sine") and b.rate_limit == 50.0 and b.rest == 20.0


@pytest.mark.parametrize("kwargs, match", [
    ({"low": 1.0, "high": 1.0}, r"low = 1 and high = 1 need low < high"),
    ({"low": 2.0, "high": 1.0}, r"need low < high"),
    ({"low": -np.inf}, r"low = -inf must be a finite number"),
    ({"high": np.nan}, r"high = nan must be a finite number"),
    ({"low": "0"}, r"low = '0' must be a finite number"),
    ({"rate_limit": 0.0}, r"rate_limit = 0.0 must be None or a finite number > 0"),
    ({"rate_limit": -1.0}, r"rate_limit = -1.0 must be None or a finite number > 0"),
    ({"rate_limit": np.inf}, r"rate_limit = inf"),
    ({"rest": 3.0}, r"rest = 3 is outside \[low, high\] = \[0, 1\]"),
    ({"kinds": ("steps", "sinus")}, r"'sinus'.*did you mean 'sine'"),
    ({"kinds": ()}, r"kinds is empty"),
    ({"kinds": ("steps", "steps")}, r"kinds repeats \['steps'\]"),
    ({"kinds": "steps"}, r"kinds = 'steps' must be a tuple"),
    ({"name": "not a name"}, r"not a valid identifier"),
])
def test_input_channel_errors(kwargs, match):
    args = {"name": "u", "low": 0.0, "high": 1.0, **kwargs}
    with pytest.raises(ValidationError, match=match):
        InputChannel(**args)


def test_input_channel_lists_every_problem():
    with pytest.raises(ValidationError) as e:
        InputChannel("u", 0.0, np.nan, rate_limit=-2.0, kinds=("chrip",))
    msg = str(e.value)
    assert "high = nan" in msg and "rate_limit = -2.0" in msg and "did you mean 'chirp'" in msg


# --- signal: the contract every kind keeps -------------------------------------------------------

@pytest.mark.parametrize("kind", VARYING_KINDS)
@pytest.mark.parametrize("rate", [None, 0.8])
def test_signal_in_range_starts_at_rest_and_respects_rate(kind, rate):
    ch = InputChannel("u", -1.0, 2.0, rate_limit=rate, rest=0.5)
    u = signal(kind, PARAMS[kind], D, DT, ch, rng(1))
    assert u.shape == (N,) and u.dtype == np.float64
    assert u[0] == 0.5
    assert u.min() >= -1.0 and u.max() <= 2.0
    assert np.ptp(u) > 1.0                      # it really excites the input
    if rate is not None:
        assert np.abs(np.diff(u)).max() <= rate * DT * (1 + 1e-12)
        free = signal(kind, PARAMS[kind], D, DT, InputChannel("u", -1.0, 2.0, rest=0.5), rng(1))
        # the limit is a causal slew limiter of the unlimited signal
        np.testing.assert_allclose(u, slew_reference(free, rate * DT), rtol=0, atol=1e-12)
        assert np.abs(np.diff(free)).max() > rate * DT   # and it did bind


def test_clipping_holds_the_range_bounds():
    u = signal("sine", {"f": 0.5, "offset": 0.9, "amplitude": 1.0}, D, DT, CH, rng())
    assert u.max() == 2.0
    # offset 0.9 of [-1, 2] is 1.7; the sine goes past 2 for about 40% of a period
    assert 0.3 < np.mean(u == 2.0) < 0.5


@pytest.mark.parametrize("kind", VARYING_KINDS)
def test_signal_rests_until_delay(kind):
    delay = 2.345
    u = signal(kind, {**PARAMS[kind], "delay": delay}, D, DT, InputChannel("u", -1.0, 2.0, rest=0.25), rng(2))
    t = np.arange(N) * DT
    assert np.all(u[t < delay] == 0.25)
    assert np.any(u[(t >= delay) & (t < delay + 3.0)] != 0.25)


@pytest.mark.parametrize("kind", ["steps", "ramps", "aprbs", "smooth"])
def test_same_seed_same_signal_other_seed_other_signal(kind):
    a = signal(kind, PARAMS[kind], D, DT, CH, rng(7))
    b = signal(kind, PARAMS[kind], D, DT, CH, rng(7))
    c = signal(kind, PARAMS[kind], D, DT, CH, rng(8))
    assert a.tobytes() == b.tobytes()
    assert not np.array_equal(a, c)


@pytest.mark.parametrize("kind", ["sine", "chirp"])
def test_deterministic_kinds_draw_nothing(kind):
    a = signal(kind, PARAMS[kind], D, DT, CH, rng(7))
    b = signal(kind, PARAMS[kind], D, DT, CH, rng(8))
    assert a.tobytes() == b.tobytes()


def test_time_grid_length_is_round_duration_over_dt_plus_one():
    for duration, dt in [(1.0, 0.1), (1.04, 0.1), (1.06, 0.1), (0.001, 0.001), (10.0, 0.003)]:
        assert signal("steps", {"hold_min": dt, "hold_max": 2 * dt}, duration, dt, CH, rng()).shape == (
            round(duration / dt) + 1,)


# --- what each generator does ----------------------------------------------------------------------

def test_steps_piecewise_constant_with_holds_in_bounds():
    p = {"hold_min": 0.3, "hold_max": 1.7}
    u = signal("steps", p, 300.0, DT, CH, rng(3))
    starts, stops, levels = segments(u[1:])             # sample 0 is the resting value
    holds = (stops - starts)[:-1] * DT                   # the last hold is cut by the run's end
    assert len(holds) > 200
    assert holds.min() >= p["hold_min"] - DT / 2 - 1e-9
    assert holds.max() <= p["hold_max"] + DT / 2 + 1e-9
    # hold times spread over their interval, levels over the whole range
    assert holds.min() < 0.4 and holds.max() > 1.6
    assert levels.min() < -0.9 and levels.max() > 1.9
    assert len(np.unique(levels)) == len(levels)


@pytest.mark.parametrize("kind", ["steps", "aprbs"])
def test_a_level_span_keeps_the_levels_near_rest(kind):
    ch = InputChannel("pedal", 0.0, 1.0, rest=0.0)
    p = {"hold_min": 0.4, "hold_max": 2.0}
    wide = signal(kind, {**p, "span": 1.0}, 200.0, DT, ch, rng(4))
    narrow = signal(kind, {**p, "span": 0.2}, 200.0, DT, ch, rng(4))
    assert wide.max() > 0.8 and narrow.max() <= 0.2 + 1e-12 and narrow.max() > 0.15
    np.testing.assert_array_equal(signal(kind, p, 200.0, DT, ch, rng(4)), wide)   # span 1 is the default
    mid = InputChannel("grade", -1.0, 1.0, rest=0.5)
    u = signal(kind, {**p, "span": 0.5}, 200.0, DT, mid, rng(5))
    assert u.min() >= -0.25 - 1e-12 and u.max() <= 0.75 + 1e-12        # half way from rest to each end
    with pytest.raises(ValidationError, match=r"span = 0 must be in \(0, 1\]"):
        signal(kind, {**p, "span": 0.0}, 200.0, DT, ch, rng(4))


def test_aprbs_holds_are_clock_multiples_and_levels_fill_the_range():
    p = {"hold_min": 0.4, "hold_max": 2.0}
    u = signal("aprbs", p, 200.0, DT, CH, rng(4))
    starts, stops, levels = segments(u[1:])
    holds = (stops - starts)[:-1] * DT
    assert holds.min() >= p["hold_min"] - DT / 2 - 1e-9
    assert holds.max() <= p["hold_max"] + DT / 2 + 1e-9
    clocks = holds / p["hold_min"]
    np.testing.assert_allclose(clocks, np.rint(clocks), atol=DT / 2 / p["hold_min"] + 1e-9)
    assert set(np.rint(clocks).astype(int)) == {1, 2, 3, 4, 5}
    # one level in each of n equal strata of the range (amplitude coverage of an APRBS)
    n = len(levels)
    strata = np.floor((levels + 1.0) / 3.0 * n).astype(int)
    assert sorted(strata.tolist()) == list(range(n))


def test_ramps_are_piecewise_linear_with_ramp_and_hold_times_in_bounds():
    p = {"ramp_min": 0.5, "ramp_max": 2.0, "hold_min": 0.3, "hold_max": 1.0}
    u = signal("ramps", p, 200.0, DT, InputChannel("u", -1.0, 2.0, rest=0.0), rng(5))
    d = np.diff(u)
    flat = np.abs(d) < 1e-12
    cuts = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    runs = np.split(np.arange(d.size), cuts)[:-1]       # the last piece is cut by the run's end
    ramps = [r for r in runs if not flat[r[0]]]
    holds = [r for r in runs if flat[r[0]]]
    assert len(ramps) > 50 and abs(len(ramps) - len(holds)) <= 1
    assert not flat[0]                                    # it ramps away from rest at once
    for r in ramps:
        # a ramp's interior steps are all equal (linear); its length is in bounds within 2 steps
        assert np.ptp(d[r[1:-1]]) < 1e-9
        assert p["ramp_min"] - 1e-9 <= len(r) * DT <= p["ramp_max"] + 2 * DT + 1e-9
    for r in holds:
        assert p["hold_min"] - 2 * DT - 1e-9 <= len(r) * DT <= p["hold_max"] + 1e-9
    levels = np.array([u[r[0]] for r in holds])
    assert levels.min() < -0.8 and levels.max() > 1.8


def test_sine_is_offset_plus_amplitude_times_sine_after_the_fade():
    p = {"f": 0.7, "offset": 0.4, "amplitude": 0.5, "phase": 0.3, "delay": 1.0, "fade": 2.0}
    u = signal("sine", p, D, DT, CH, rng())
    t = np.arange(N) * DT
    tau = t - p["delay"]
    on = tau >= p["fade"]
    expected = (-1.0 + 0.4 * 3.0) + 0.5 * 1.5 * np.sin(2 * np.pi * 0.7 * tau + 0.3)
    np.testing.assert_allclose(u[on], expected[on], atol=1e-12)
    # the fade-in blends from rest (0) without a jump
    assert np.abs(np.diff(u[~on])).max() < 2 * np.pi * 0.7 * 0.75 * DT + 0.75 * np.pi / 2 / 2.0 * DT


def test_chirp_frequency_rises_from_f0_to_f1():
    f0, f1 = 0.1, 3.0
    ch = InputChannel("u", -1.0, 1.0)
    u = signal("chirp", {"f0": f0, "f1": f1, "offset": 0.5, "amplitude": 1.0}, D, DT, ch, rng())
    t = np.arange(N) * DT
    k = np.flatnonzero(np.signbit(u[1:-1]) != np.signbit(u[2:])) + 1
    k = k[u[k] != 0.0]
    zc = t[k] - u[k] * DT / (u[k + 1] - u[k])            # crossings, linearly interpolated
    spacing = np.diff(zc)
    f_inst = 1.0 / (2.0 * spacing)
    assert np.all(np.diff(spacing) < 1e-9)               # spacing shrinks all the way
    assert f_inst[0] < 1.5 * f0 and f_inst[-1] > 0.9 * f1
    # a logarithmic sweep: f(t) = f0 (f1/f0)^(t/duration), checked at every half period
    mid = (zc[:-1] + zc[1:]) / 2
    np.testing.assert_allclose(f_inst, f0 * (f1 / f0) ** (mid / D), rtol=0.03)


def test_smooth_is_band_limited_and_spans_its_amplitude():
    fc = 0.5
    duration = 400.0
    p = {"cutoff": fc, "offset": 0.5, "amplitude": 0.9, "fade": 5.0}
    u = signal("smooth", p, duration, DT, CH, rng(9))
    f, pxx = welch(u - u.mean(), fs=1 / DT, nperseg=4096)
    above = pxx[f > 3 * fc].sum() / pxx.sum()
    assert above < 1e-6
    assert pxx[f < fc].sum() / pxx.sum() > 0.9
    # an APRBS switching about as often has a broad spectrum: the test tells the two apart
    a = signal("aprbs", {"hold_min": 1 / (2 * fc), "hold_max": 2 / fc}, duration, DT, CH, rng(9))
    fa, pa = welch(a - a.mean(), fs=1 / DT, nperseg=4096)
    assert pa[fa > 3 * fc].sum() / pa.sum() > 1e-3
    # without fade the rescaled noise spans offset +- amplitude exactly
    v = signal("smooth", {"cutoff": fc, "offset": 0.5, "amplitude": 0.9}, D, DT, CH, rng(9))
    assert v[1:].min() == pytest.approx(0.5 - 0.9 * 1.5) and v[1:].max() == pytest.approx(0.5 + 0.9 * 1.5)


# --- signal: errors -----------------------------------------------------------------------------

def test_constant_holds_one_level_over_the_whole_run_and_draws_nothing():
    ch = InputChannel("k", 0.5, 2.5, rest=1.0, rate_limit=0.1, kinds=("constant",))
    g = rng(4)
    u = signal("constant", {"level": 0.25}, D, DT, ch, g)
    assert u.shape == (N,)
    assert np.all(u == 1.0)            # 0.5 + 0.25 * (2.5 - 0.5), from the first sample on (no rest, no slew)
    assert signal("constant", {"level": 1.0}, D, DT, ch, g)[0] == 2.5
    assert g.random() == rng(4).random()   # nothing drawn
    with pytest.raises(ValidationError, match=r"level = 1.5 must be in \[0, 1\] \(a fraction of the range\)"):
        signal("constant", {"level": 1.5}, D, DT, ch, rng())
    with pytest.raises(ValidationError, match=r"params\['level'\] is missing"):
        signal("constant", {}, D, DT, ch, rng())
    with pytest.raises(ValidationError, match=r"params\['delay'\] is not a parameter of 'constant'"):
        signal("constant", {"level": 0.5, "delay": 1.0}, D, DT, ch, rng())
    with pytest.raises(ValidationError, match=r"kind 'constant' is not among channel 'u'"):
        signal("constant", {"level": 0.5}, D, DT, CH, rng())     # only where the channel allows it


def test_campaign_constant_levels_fill_the_range_one_lhs_and_change_with_the_seed():
    ch = InputChannel("k", 1.0, 3.0, kinds=("constant",))
    runs = campaign_signals([ch, InputChannel("m", 0.5, 2.0, kinds=("constant",))], 20, 5.0, DT, seed=6)
    assert parameter_space("constant", 5.0) == {"level": (0.0, 1.0)}
    levels = np.array([r.params["k"]["level"] for r in runs])
    for r, lv in zip(runs, levels, strict=True):
        assert r.kinds == {"k": "constant", "m": "constant"}
        assert np.all(r.inputs[:, 0] == 1.0 + 2.0 * lv) and np.ptp(r.inputs[:, 1]) == 0.0
    # one design over every use of the kind (both channels): one level in each of 40 strata
    both = np.concatenate([levels, [r.params["m"]["level"] for r in runs]])
    assert sorted(np.floor(both * 40).astype(int).tolist()) == list(range(40))
    again = campaign_signals([ch], 20, 5.0, DT, seed=6)
    other = campaign_signals([ch], 20, 5.0, DT, seed=7)
    assert [r.params["k"] for r in again] == [r.params["k"] for r in campaign_signals([ch], 20, 5.0, DT, seed=6)]
    assert {r.params["k"]["level"] for r in other}.isdisjoint(r.params["k"]["level"] for r in again)


@pytest.mark.parametrize("args, match", [
    (("sin", {}, D, DT), r"kind = 'sin' is not one of .*did you mean 'sine'"),
    (("steps", PARAMS["steps"], 0.0, DT), r"duration = 0.0 must be a finite number of seconds > 0"),
    (("steps", PARAMS["steps"], np.nan, DT), r"duration = nan"),
    (("steps", PARAMS["steps"], D, -0.1), r"dt = -0.1 must be a finite number of seconds > 0"),
    (("steps", PARAMS["steps"], 3601.0, 0.001), r"3.601e\+06 steps; at most 3600000"),
    (("steps", PARAMS["steps"], 0.001, 0.01), r"shorter than one step"),
    (("sine", {"offset": 0.5}, D, DT), r"params\['f'\] is missing"),
    (("sine", {"f": 1.0, "freq": 2.0}, D, DT), r"params\['freq'\] is not a parameter of 'sine'"),
    (("chirp", {"f0": 1.0, "f1": 60.0}, D, DT), r"f1 = 60 Hz must be in \(0, 50\) Hz"),
    (("sine", {"f": 1.0, "offset": 1.5}, D, DT), r"offset = 1.5 must be in \[0, 1\]"),
    (("smooth", {"cutoff": 1.0, "amplitude": -0.1}, D, DT), r"amplitude = -0.1 must be in \[0, 1\]"),
    (("steps", {"hold_min": 2.0, "hold_max": 1.0}, D, DT), r"hold_min = 2 s exceeds hold_max = 1 s"),
    (("aprbs", {"hold_min": 0.001, "hold_max": 1.0}, D, DT), r"hold_min = 0.001 s must be >= dt = 0.01 s"),
    (("ramps", {"ramp_min": 0.001, "ramp_max": 1.0, "hold_min": 0, "hold_max": 1}, D, DT), r"ramp_min"),
    (("steps", {**PARAMS["steps"], "delay": D}, D, DT), r"delay = 60 s must be in \[0, duration\)"),
    (("sine", {"f": "1"}, D, DT), r"params\['f'\] = '1' must be a finite number"),
    (("sine", [("f", 1.0)], D, DT), r"params must be a mapping"),
])
def test_signal_errors(args, match):
    with pytest.raises(ValidationError, match=match):
        signal(*args, CH, rng())


def test_signal_refuses_kinds_the_channel_does_not_allow_and_non_generators():
    ch = InputChannel("u", 0.0, 1.0, kinds=("steps",))
    with pytest.raises(ValidationError, match=r"kind 'sine' is not among channel 'u'.s kinds \['steps'\]"):
        signal("sine", {"f": 1.0}, D, DT, ch, rng())
    with pytest.raises(ValidationError, match=r"rng must be a numpy.random.Generator"):
        signal("steps", PARAMS["steps"], D, DT, ch, 0)
    with pytest.raises(ValidationError, match=r"channel must be an InputChannel"):
        signal("steps", PARAMS["steps"], D, DT, (0.0, 1.0), rng())


def test_signal_lists_every_parameter_problem():
    with pytest.raises(ValidationError) as e:
        signal("sine", {"f": 0.0, "offset": 2.0, "phse": 1.0}, D, DT, CH, rng())
    msg = str(e.value)
    assert "f = 0 Hz" in msg and "offset = 2" in msg and "did you mean 'phase'" in msg


# --- parameter spaces -----------------------------------------------------------------------------

@pytest.mark.parametrize("kind", GENERATOR_KINDS)
def test_parameter_space_ranges(kind):
    dt = 0.05
    space = parameter_space(kind, D, dt=dt)
    assert tuple(space) == KIND_PARAMS[kind]
    assert all(lo < hi for lo, hi in space.values())
    for name, (lo, hi) in space.items():
        if name in LOG_PARAMS:
            assert 0 < lo and hi <= 0.1 / dt + 1e-12
        if name in ("offset", "amplitude"):
            assert 0 <= lo and hi <= 1
    for a, b in (("hold_min", "hold_max"), ("ramp_min", "ramp_max")):
        if a in space:
            assert space[a][1] <= space[b][0]
    # the corners of the space are valid parameters of the generator
    for corner in ("lo", "hi"):
        p = {k: (v[0] if corner == "lo" else v[1]) for k, v in space.items()}
        if "delay" in p:
            p["delay"] = min(p["delay"], D / 2)
        u = signal(kind, p, D, dt, InputChannel("u", -1.0, 2.0, kinds=GENERATOR_KINDS), rng())
        assert u.shape == (round(D / dt) + 1,)


def test_parameter_space_scales_with_duration_and_dt():
    assert parameter_space("steps", 60.0)["hold_max"] == (1.2, 6.0)
    assert parameter_space("steps", 600.0)["hold_max"] == (12.0, 60.0)
    assert parameter_space("sine", 60.0)["f"][1] == 5.0
    assert parameter_space("sine", 60.0, dt=0.1)["f"][1] == pytest.approx(1.0)
    assert parameter_space("aprbs", 1.0, dt=0.01)["hold_min"][0] == 0.01    # never below one step
    with pytest.raises(ValidationError, match=r"did you mean 'chirp'"):
        parameter_space("chrip", 60.0)
    with pytest.raises(ValidationError, match=r"duration = -1.0 must be a finite number of seconds > 0"):
        parameter_space("sine", -1.0)
    with pytest.raises(ValidationError, match=r"dt = 0 must be None or a finite number"):
        parameter_space("sine", 1.0, dt=0)


# --- campaigns ----------------------------------------------------------------------------------

CHANNELS = (
    InputChannel("throttle", 0.0, 1.0, rate_limit=2.0),
    InputChannel("brake", 0.0, 300.0, rest=10.0),
    InputChannel("steer", -0.5, 0.5, rate_limit=0.5),
    InputChannel("grade", -0.1, 0.1, kinds=("steps", "smooth", "ramps")),
)


@pytest.fixture(scope="module")
def campaign():
    return campaign_signals(CHANNELS, 24, 20.0, DT, seed=5)


def test_campaign_runs_respect_every_channel(campaign):
    assert [r.id for r in campaign] == [f"run-{r:03d}" for r in range(24)]
    T = round(20.0 / DT) + 1
    for run in campaign:
        assert isinstance(run, CampaignRun)
        assert run.inputs.shape == (T, 4) and run.inputs.dtype == np.float64
        assert run.names == ("throttle", "brake", "steer", "grade") and run.dt == DT
        assert set(run.kinds) == set(run.params) == set(run.names)
        for c, ch in enumerate(CHANNELS):
            u = run.inputs[:, c]
            assert u[0] == ch.rest
            assert u.min() >= ch.low and u.max() <= ch.high
            if ch.rate_limit is not None:
                assert np.abs(np.diff(u)).max() <= ch.rate_limit * DT * (1 + 1e-12)
            assert run.kinds[ch.name] in ch.kinds
            assert tuple(run.params[ch.name]) == KIND_PARAMS[run.kinds[ch.name]]
    assert len({r.seed for r in campaign}) == 24


def test_campaign_is_reproducible_from_its_seed(campaign):
    again = campaign_signals(CHANNELS, 24, 20.0, DT, seed=5)
    other = campaign_signals(CHANNELS, 24, 20.0, DT, seed=6)
    for a, b in zip(campaign, again, strict=True):
        assert a.inputs.tobytes() == b.inputs.tobytes()
        assert a.kinds == b.kinds and a.params == b.params and a.seed == b.seed
    assert all(not np.array_equal(a.inputs, b.inputs) for a, b in zip(campaign, other, strict=True))


def test_each_run_regenerates_from_its_own_seed(campaign):
    run = campaign[7]
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(run.seed).spawn(len(CHANNELS))]
    for c, ch in enumerate(CHANNELS):
        u = signal(run.kinds[ch.name], run.params[ch.name], 20.0, DT, ch, rngs[c])
        assert u.tobytes() == run.inputs[:, c].tobytes()


def test_campaign_uses_every_kind_equally_and_combines_them(campaign):
    for ch in CHANNELS:
        counts = Counter(r.kinds[ch.name] for r in campaign)
        assert set(counts) == set(ch.kinds)
        assert max(counts.values()) - min(counts.values()) <= 1
    # channels with the same kinds are not locked together: their pairs vary
    pairs = Counter((r.kinds["throttle"], r.kinds["steer"]) for r in campaign)
    assert len(pairs) > len(GENERATOR_KINDS)
    # a partial last cycle still keeps the counts within one
    for n in (1, 5, 13):
        runs = campaign_signals(CHANNELS[:1], n, 2.0, DT, seed=1)
        counts = Counter(r.kinds["throttle"] for r in runs)
        assert sum(counts.values()) == n and max(counts.values()) - min(counts.values(), default=0) <= 1
        assert len(counts) == min(n, 6)


def test_campaign_parameters_fill_their_ranges_one_lhs_per_kind():
    runs = campaign_signals(CHANNELS[:3], 36, 20.0, DT, seed=2)     # 6 whole cycles
    by_kind: dict[str, list[dict]] = {}
    for r in runs:
        for ch in CHANNELS[:3]:
            by_kind.setdefault(r.kinds[ch.name], []).append(r.params[ch.name])
    assert set(by_kind) == set(VARYING_KINDS)
    for kind, sets in by_kind.items():
        n = len(sets)
        assert n == 18
        for name, (lo, hi) in parameter_space(kind, 20.0, dt=DT).items():
            v = np.array([s[name] for s in sets])
            if name in LOG_PARAMS:
                v, lo, hi = np.log10(v), math.log10(lo), math.log10(hi)
            # Latin hypercube over all uses of the kind: one value in each of n strata
            strata = np.clip(np.floor((v - lo) / (hi - lo) * n).astype(int), 0, n - 1)
            assert sorted(strata.tolist()) == list(range(n)), (kind, name)


@pytest.mark.parametrize("method", ["sobol", "halton", "random"])
def test_campaign_other_design_methods_cover_the_ranges(method):
    runs = campaign_signals([InputChannel("u", 0.0, 1.0, kinds=("sine",))], 32, 20.0, DT, seed=3,
                            design_method=method)
    f = np.log10([r.params["u"]["f"] for r in runs])
    lo, hi = np.log10(parameter_space("sine", 20.0, dt=DT)["f"])
    assert f.min() >= lo - 1e-12 and f.max() <= hi + 1e-12
    assert f.min() < lo + 0.15 * (hi - lo) and f.max() > hi - 0.15 * (hi - lo)


def test_campaign_spaces_override_and_fix_parameters():
    ch = InputChannel("u", 0.0, 1.0, kinds=("sine", "steps"))
    runs = campaign_signals([ch], 10, 20.0, DT, seed=0,
                            spaces={"sine": {"phase": 0.0, "f": (0.2, 0.4)}, "steps": {"hold_min": (0.1, 0.1)}})
    sines = [r.params["u"] for r in runs if r.kinds["u"] == "sine"]
    steps = [r.params["u"] for r in runs if r.kinds["u"] == "steps"]
    assert len(sines) == len(steps) == 5
    assert all(p["phase"] == 0.0 and 0.2 <= p["f"] <= 0.4 for p in sines)
    assert all(p["hold_min"] == 0.1 for p in steps)


@pytest.mark.parametrize("spaces, match", [
    ({"sinus": {}}, r"kind 'sinus'.*did you mean 'sine'"),
    ({"sine": {"freq": (0.1, 1.0)}}, r"'freq', not a parameter of 'sine'"),
    ({"sine": {"f": (1.0, 0.1)}}, r"must be a number or a pair \(lo, hi\)"),
    ({"sine": {"f": (0.1, 80.0)}}, r"f = 80 Hz must be in \(0, 50\) Hz"),
    ({"steps": {"hold_min": (0.5, 3.0)}}, r"hold_min may reach 3 s but hold_max may be as small as 0.4 s"),
    ({"sine": [0.1]}, r"spaces\['sine'\] must be a mapping"),
])
def test_campaign_spaces_errors(spaces, match):
    with pytest.raises(ValidationError, match=match):
        campaign_signals([CH], 6, 20.0, DT, seed=0, spaces=spaces)


@pytest.mark.parametrize("kwargs, match", [
    ({"n_runs": 0}, r"n_runs = 0 must be an integer >= 1"),
    ({"n_runs": True}, r"n_runs = True"),
    ({"channels": []}, r"non-empty sequence of InputChannel"),
    ({"channels": CH}, r"non-empty sequence of InputChannel"),
    ({"channels": [CH, ("v", 0, 1)]}, r"channels\[1\] is a tuple"),
    ({"channels": [CH, InputChannel("u", 0.0, 5.0)]}, r"channel names \['u'\] are repeated"),
    ({"seed": -1}, r"seed = -1 must be an integer >= 0"),
    ({"seed": None}, r"seed = None"),
    ({"design_method": "lhc"}, r"design_method = 'lhc'.*did you mean 'lhs'"),
    ({"duration": 3601.0, "dt": 0.001}, r"at most 3600000 steps"),
    ({"dt": 0.0}, r"dt = 0.0 must be a finite number of seconds > 0"),
])
def test_campaign_errors(kwargs, match):
    args = {"channels": [CH], "n_runs": 4, "duration": 20.0, "dt": DT, "seed": 0, **kwargs}
    with pytest.raises(ValidationError, match=match):
        campaign_signals(args.pop("channels"), args.pop("n_runs"), args.pop("duration"), args.pop("dt"), **args)


def test_campaign_run_becomes_a_scenario(campaign):
    run = campaign[3]
    sc = run.to_scenario()
    assert isinstance(sc, Scenario)
    assert sc.id == "run-003" and sc.seed == run.seed and sc.dt == DT
    np.testing.assert_array_equal(sc.inputs, run.inputs)
    assert sc.meta["excitation"]["brake"] == {"kind": run.kinds["brake"], "params": run.params["brake"]}
    assert "run-003" in canonical_json(sc.fingerprint())
    canonical_json(sc.meta)     # plain JSON: the part's metadata can hold it
