"""The study engine on the toy study: automatic map configuration, a quick build, resume, refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from surrosim.errors import StudyError, ValidationError
from surrosim.gsbm import load_gsbm
from surrosim.study import Study, build_study, engine
from surrosim.study.engine import (
    STAGES,
    choose_stride,
    configure_submodel,
    peak_time_scale,
    reference_model,
    stride_candidates,
    time_scale,
)


def _roles(**kw):
    base = {"members": ["a"], "external": [], "coupled": [], "torn": [], "outputs": [], "states": []}
    return {**base, **kw}


def _runs(n=3, T=4000, dt=1e-3, f=2.0, seed=0):
    rng = np.random.default_rng(seed)
    out = {}
    for k in range(n):
        t = np.arange(T) * dt
        u = np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6))
        x = np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
        out[f"r{k}"] = {"u": u, "a.x": x, "y": x.copy(), "a.dist": np.cumsum(np.abs(u)) * dt,
                        "a.gear": np.round(2 + 2 * u), "a.const": np.full(T, 3.0), "z": 2 * x + u}
    return out


def test_time_scale_of_a_sine_is_one_over_two_pi_f():
    runs = _runs(f=2.0)
    assert time_scale(runs, "a.x", 1e-3) == pytest.approx(1 / (2 * math.pi * 2.0), rel=0.02)


def test_peak_time_scale_sees_a_fast_response_to_sparse_steps():
    # a first-order lag of 7 ms behind a pedal stepped every 2 s: the typical time scale is the
    # pedal's (about 0.3 s), the peak one the lag's
    dt, tau = 1e-3, 0.007
    rng = np.random.default_rng(3)
    cmd = np.repeat(rng.uniform(-1, 1, 30), 2000)
    x = np.zeros_like(cmd)
    for k in range(1, cmd.size):
        x[k] = x[k - 1] + dt / tau * (cmd[k - 1] - x[k - 1])
    runs = {"r": {"x": x}}
    assert time_scale(runs, "x", dt) > 0.1
    assert 0.5 * tau < peak_time_scale(runs, "x", dt) < 2 * tau
    sine = _runs(f=2.0)
    assert peak_time_scale(sine, "a.x", 1e-3) == pytest.approx(1 / (2 * math.pi * 2.0), rel=0.02)


def test_stride_candidates_span_the_typical_and_the_peak_time_scales():
    typ, fast = [1 / (2 * math.pi * 2.0)], [0.004]            # rules: 20 and 2
    assert stride_candidates(typ, fast, 1e-3, 1e-3) == (20, 5, 2)
    assert stride_candidates(typ, typ, 1e-3, 1e-3) == (20, 10, 5)   # agreeing: the next shorter ones
    assert stride_candidates(typ, [0.012], 1e-3, 1e-3) == (20, 10, 5)
    assert stride_candidates(typ, [0.025], 1e-3, 1e-3) == (20, 10)    # nothing between
    assert stride_candidates(typ, fast, 1e-3, 5e-3) == (20, 10, 5)    # on the 5 ms grid


def test_stride_follows_the_fastest_signal_and_the_real_time_grid():
    # 0.5 * 1/(2 pi 2 Hz) = 40 ms -> 20 steps of 1 ms; 20 Hz -> 4 ms -> 2
    assert choose_stride([1 / (2 * math.pi * 2.0)], 1e-3, 1e-3) == 20
    assert choose_stride([1 / (2 * math.pi * 2.0), 1 / (2 * math.pi * 20.0)], 1e-3, 1e-3) == 2
    assert choose_stride([1e-5], 1e-3, 1e-3) == 1
    assert choose_stride([1 / (2 * math.pi * 2.0)], 1e-3, 5e-3) == 20   # a multiple of 5
    assert choose_stride([1 / (2 * math.pi * 20.0)], 1e-3, 5e-3) == 5


def test_configuration_from_the_data_alone():
    runs = _runs()
    roles = _roles(external=["u"], outputs=["y", "z"], states=["a.x", "a.dist", "a.gear", "a.const"])
    plan = configure_submodel("sub", roles, runs, needed={"z"}, dt=1e-3, realtime_dt=1e-3, families=("Polynomial",))
    dyn, static = plan.maps
    assert dyn.kind == "dynamic" and static.kind == "static"
    # the state equal to output y is fed back once, as y; the growing integrator and the constant are left out
    assert dyn.outputs == ("y", "a.gear")
    assert "equal to output 'y'" in plan.evidence["left_out"]["a.x"]
    assert "only ever grows" in plan.evidence["left_out"]["a.dist"]
    assert "constant" in plan.evidence["left_out"]["a.const"]
    assert dyn.discrete == ("a.gear",)                           # integer-valued in training
    assert static.outputs == ("z",) and static.inputs == ("u", "y", "a.gear")
    assert dyn.stride == 20 and dyn.other_strides == (10, 5) and plan.override is None


def test_an_override_is_applied_and_reported():
    from surrosim.study.spec import MapOverride

    runs = _runs()
    roles = _roles(external=["u"], outputs=["y"], states=["a.x"])
    o = MapOverride(("a",), "tuned by hand on the bundled scenarios", stride=5, families=("ANN",))
    plan = configure_submodel("sub", roles, runs, needed=set(), dt=1e-3, realtime_dt=1e-3,
                              families=("Polynomial",), override=o)
    assert plan.maps[0].stride == 5 and plan.maps[0].other_strides == () and plan.maps[0].families == ("ANN",)
    assert plan.override == "tuned by hand on the bundled scenarios"


@pytest.mark.slow
def test_quick_build_runs_every_stage_and_writes_a_validated_gsbm(toy_build, toy_file):
    res = toy_build
    assert res.ran == STAGES
    root = res.root
    for f in ("study.json", "study.toml", "decomposition.json", "fit.json", "gsbm.npz", "validation.json",
              "bench.json", "metrics.json", "report.html", "validation/ramps.png"):
        assert (root / f).is_file(), f
    page = (root / "report.html").read_text()
    assert "<h3>ramps</h3>" in page and "data:image/png;base64," in page and "resting check" in page
    assert "Training campaign" in page and "rows in the fullest of 20 bins" in page
    val = json.loads((root / "validation.json").read_text())
    rows = val["scenarios"]["ramps"]["outputs"]
    assert set(rows) == {"position", "measured", "spring_force"}
    assert all(math.isfinite(r["max_abs_pre"]) for r in rows.values())
    assert val["accepted"] == all(r["accepted"] for r in rows.values())
    # the saved GSBM reproduces the validation: rerun it against the reference
    study = Study.from_toml(toy_file)
    from surrosim.study.engine import run_pair
    from surrosim.study.scenario import load_input_scenario

    g = load_gsbm(root / "gsbm.npz")
    U = load_input_scenario(study.validation.scenarios[0], study.inputs).inputs(study.inputs, 1e-3)
    frame, y = run_pair(study, g, U, reference_model(study))
    j = g.output_names.index("position")
    e = np.abs(frame["position"] - y[:, j]).max() / max(np.abs(frame["position"]).max(), 0.05) * 100
    assert e == pytest.approx(rows["position"]["max_abs_pre"], rel=1e-9)
    bench = json.loads((root / "bench.json").read_text())
    assert bench["reference"]["median_us"] > 0 and bench["gsbm"]["median_us"] > 0
    assert {c["dt"] for c in bench["coarse"]} == {0.002, 0.005, 0.01}
    metrics = json.loads((root / "metrics.json").read_text())
    assert metrics["accepted"] == val["accepted"] and metrics["overrides"] == {}


@pytest.mark.slow
def test_a_finished_build_resumes_without_rerunning_and_refuses_another_study(toy_build, toy_file, tmp_path):
    root = toy_build.root
    before = (root / "gsbm.npz").read_bytes()
    again = build_study(Study.from_toml(toy_file), root, quick=True, workers=1)
    assert again.ran == () and again.skipped == STAGES
    assert (root / "gsbm.npz").read_bytes() == before
    with pytest.raises(StudyError, match="holds a build of another study file"):
        build_study(Study.from_toml(toy_file), root, quick=False, workers=1)


def test_the_long_free_run_uses_other_generators_and_seed_than_training(toy_file):
    import dataclasses

    from surrosim.study.engine import campaign, held_out_run

    study = Study.from_toml(toy_file)
    study = dataclasses.replace(study, validation=dataclasses.replace(study.validation, free_run_duration=5.0))
    U, recipe = held_out_run(study)
    assert U.shape == (5000, 1)
    assert set(recipe["kinds"]["force"]) == {"steps", "ramps", "sine"}      # training: aprbs, chirp, smooth
    assert recipe["drawn"]["force"] in {"steps", "ramps", "sine"}
    assert recipe["seed"] == 99 != study.campaign.seed
    train = campaign(study, quick=True)
    assert all(not np.array_equal(U[:100], s.inputs[:100]) or np.all(U[:100] == 0) for s in train)
    assert U.min() >= -40.0 and U.max() <= 40.0


def test_fresh_held_out_scenarios_read_back_as_the_generated_runs_of_untrained_kinds(toy_file, tmp_path):
    from surrosim.sampling.signals import campaign_signals
    from surrosim.study import held_out_scenarios, load_input_scenario, write_held_out
    from surrosim.study.engine import _held_out_channels, campaign

    study = Study.from_toml(toy_file)
    docs = held_out_scenarios(study, 3, 31, duration=4.0)
    assert [d["name"] for d in docs] == ["held-out-s31-1", "held-out-s31-2", "held-out-s31-3"]
    assert held_out_scenarios(study, 3, 31, duration=4.0) == docs != held_out_scenarios(study, 3, 32, duration=4.0)
    paths = write_held_out(study, tmp_path / "validation", 3, 31, duration=4.0)
    runs = campaign_signals(_held_out_channels(study)[0], 3, 4.0, study.system.dt, seed=31)
    train = campaign(study, quick=False)
    for p, run in zip(paths, runs, strict=True):
        sc = load_input_scenario(p, study.inputs)
        U = sc.inputs(study.inputs, study.system.dt)
        assert U.shape == (4000, 1) and run.kinds["force"] in {"steps", "ramps", "sine"}   # training: aprbs, chirp, smooth
        np.testing.assert_allclose(U, np.clip(run.inputs[:4000], -40.0, 40.0), rtol=0, atol=1e-9)
        assert run.kinds["force"] in sc.description and "seed 31" in sc.description
        assert all(not np.array_equal(U[:500], r.inputs[:500]) for r in train)
    assert json.loads(paths[0].read_text()) == docs[0]
    # a steps or ramps run is written as its knots, not a point per step
    assert min(len(d["inputs"]["time"]) for d in docs if "sine" not in d["description"]) < 200


def test_held_out_scenarios_refuse_a_training_seed_and_never_overwrite(toy_file, tmp_path):
    from surrosim.study import write_held_out

    study = Study.from_toml(toy_file)
    for seed in (0, 1, 2):   # campaign.seed 0 and its coverage rounds
        with pytest.raises(ValidationError, match=rf"seed {seed} is a training seed \(campaign.seed = 0"):
            write_held_out(study, tmp_path, 2, seed)
    with pytest.raises(ValidationError, match="the count must be an integer >= 1, got 0"):
        write_held_out(study, tmp_path, 0, 7)
    with pytest.raises(ValidationError, match=r"the duration must be in \(0, "):
        write_held_out(study, tmp_path, 1, 7, duration=-1.0)
    [first] = write_held_out(study, tmp_path, 1, 7, duration=1.0)
    before = first.read_bytes()
    with pytest.raises(ValidationError, match="exists already; a held-out scenario is never overwritten"):
        write_held_out(study, tmp_path, 2, 7, duration=2.0)
    assert first.read_bytes() == before and not (tmp_path / "held-out-s7-2.json").exists()


@pytest.mark.slow
def test_validation_holds_the_resting_check_and_acceptance_needs_it(toy_build):
    val = json.loads((toy_build.root / "validation.json").read_text())
    rest = val["resting"]
    assert rest["starts"] == 8 and rest["inputs"] == {"force": 0.0}
    assert rest["pulses"][0] == {"force": 0.0} and all(p["force"] != 0.0 for p in rest["pulses"][1:])
    assert all(-40.0 <= p["force"] <= 40.0 for p in rest["pulses"])
    assert {o["output"] for o in rest["outputs"]} == {"position", "measured", "spring_force"}
    assert all(o["tolerance"] > 0 for o in rest["outputs"])
    scen_ok = all(s["accepted"] for s in val["scenarios"].values())
    assert val["accepted"] == (scen_ok and rest["passed"])


@pytest.mark.slow
def test_the_resting_check_fails_a_gsbm_that_settles_elsewhere_than_the_reference(toy_build, toy_file, tmp_path):
    from surrosim.study.engine import reference_model, resting
    from surrosim.system import SystemModel

    study = Study.from_toml(toy_file)
    gsbm = load_gsbm(toy_build.root / "gsbm.npz")
    own = resting(study, gsbm, reference_model(study))
    # the same GSBM against a reference with a four times stiffer spring: after a pulse the
    # reference settles elsewhere than the GSBM does
    stiff = tmp_path / "stiff.json"
    stiff.write_text(json.dumps({"k": 160.0, "k3": 1600.0, "c": 0.5}))
    other = SystemModel(study.build_system(stiff), inputs=study.input_names)
    res = resting(study, gsbm, other)
    worst = {o["output"]: o for o in res["outputs"]}
    assert not res["passed"] and worst["position"]["worst_start"] > 0
    assert worst["position"]["worst_deviation"] > max(o["worst_deviation"] for o in own["outputs"]
                                                      if o["output"] == "position")


def test_many_states_are_reduced_to_the_state_carried_outputs():
    rng = np.random.default_rng(1)
    T = 2000
    runs = {}
    for k in range(2):
        u = np.cumsum(rng.normal(size=T)) * 1e-2
        cells = {f"pack.soc_{j}": 0.8 - 1e-3 * np.sin(0.01 * np.arange(T) + j + k) for j in range(20)}
        runs[f"r{k}"] = {"u": u, **cells, "soc": np.mean(list(cells.values()), axis=0),
                         "voltage": 350 + 10 * np.mean(list(cells.values()), axis=0) + u}
    roles = _roles(external=["u"], outputs=["soc", "voltage"], states=[f"pack.soc_{j}" for j in range(20)],
                   carried=["soc"])
    plan = configure_submodel("pack", roles, runs, needed={"voltage"}, dt=1e-3, realtime_dt=1e-3,
                              families=("Polynomial",))
    assert plan.maps[0].outputs == ("soc",)
    assert "more than 16" in plan.evidence["reduced"]
    assert plan.maps[1].outputs == ("voltage",) and plan.maps[1].inputs == ("u", "soc")


def test_most_runs_excite_a_subset_of_the_inputs_the_rest_held_at_rest(toy_file):
    import dataclasses

    from surrosim.study.engine import ALL_EVERY, campaign, excited_subsets

    names = ("a", "b", "c")
    subs = excited_subsets(names, 30, seed=4)
    assert subs == excited_subsets(names, 30, seed=4) and subs != excited_subsets(names, 30, seed=5)
    assert all(s == names for s in subs[::ALL_EVERY]) and all(len(s) >= 1 for s in subs)
    assert {n: sum(n in s for s in subs) for n in names} != {n: 30 for n in names}
    assert any(s == ("a",) or s == ("a", "c") for s in subs)           # 'a' also acts without 'b'
    assert excited_subsets(("only",), 5, seed=0) == [("only",)] * 5
    study = Study.from_toml(toy_file)
    two = dataclasses.replace(study, inputs=study.inputs + (dataclasses.replace(study.inputs[0], name="f2", rest=3.0),))
    runs = campaign(two, quick=True)
    for r in runs:
        for j, i in enumerate(two.inputs):
            if i.name not in r.meta["excited"]:
                assert np.all(r.inputs[:, j] == i.rest)
    off = dataclasses.replace(two, campaign=dataclasses.replace(two.campaign, subsets=False))
    assert all(r.meta["excited"] == ["force", "f2"] for r in campaign(off, quick=True))


@pytest.mark.slow
def test_sampling_reports_coverage_of_the_judged_outputs(toy_build):
    doc = json.loads((toy_build.root / "sample.json").read_text())
    cov = doc["coverage"]
    assert set(cov) == {"position", "measured", "spring_force"}
    for c in cov.values():
        assert c["min"] < c["max"] and 0 < c["fullest_bin_share"] <= 1 and c["warn"] == (c["fullest_bin_share"] > 0.5)


@pytest.mark.slow
def test_fit_compares_strides_by_the_acceptance_on_training_folds_and_static_maps_follow(toy_build, toy_file):
    study = Study.from_toml(toy_file)
    fit = json.loads((toy_build.root / "fit.json").read_text())
    for sub in fit["submodels"].values():
        dyn = sub["maps"][0]
        scores = {int(k): (v["acceptance"], v["score"]) for k, v in dyn["stride_scores"].items()}
        assert len(scores) >= 2 and dyn["stride"] in scores
        key = {st: (max(a, 1.0), sc, -st) for st, (a, sc) in scores.items()}   # meeting the bounds: a tie
        assert key[dyn["stride"]] == min(key.values())
        # the acceptance ratio is the chosen candidate's worst judged fold PRE over the study's bounds
        judged = [i for i, c in enumerate(dyn["outputs"]) if c in study.floors]
        c = dyn["chosen"]
        want = max((max(c["max_abs_pre"][i] / study.validation.max_abs_pre,
                        c["mean_abs_pre"][i] / study.validation.mean_abs_pre) for i in judged), default=0.0)
        assert scores[dyn["stride"]][0] == pytest.approx(want, rel=1e-12)
        assert all(m["stride"] == dyn["stride"] for m in sub["maps"])


def test_a_coverage_round_branches_from_the_states_away_from_the_crowded_one(tmp_path, toy_file):
    from surrosim.sampling import sample_runs
    from surrosim.study.engine import (
        BRANCH_SPAN,
        _factory,
        coverage,
        coverage_round,
        generate_runs,
        training_runs,
    )

    study = Study.from_toml(toy_file)
    T = int(round(2.0 / study.system.dt))
    # the toy's runs, one excited, five held at rest
    runs = generate_runs(study, [("force",), (), (), (), (), ()], 2.0, seed=3)
    sample_runs(_factory(study), runs, out_dir=tmp_path / "dataset", config={"t": 1}, workers=1, states=[])
    cov = coverage(tmp_path, ["position"])
    assert cov["position"]["warn"]                       # five of six runs sit at rest
    more = coverage_round(study, tmp_path, cov, 1, 4, 2.0)
    assert [r.id for r in more] == ["more1-000", "more1-001", "more1-002", "more1-003"]
    assert all(r.meta["branch"]["from"] == "run-000" for r in more)   # the one run that left rest
    for r in more:
        row = r.meta["branch"]["row"]
        assert r.meta["prefix_rows"] == row and BRANCH_SPAN[0] * T <= row < BRANCH_SPAN[1] * T
        assert r.inputs.shape == (T, 1)
        assert np.array_equal(r.inputs[:row], runs[0].inputs[:row])  # the parent's inputs up to the branch
    again = coverage_round(study, tmp_path, cov, 1, 4, 2.0)
    assert [r.meta["branch"] for r in again] == [r.meta["branch"] for r in more]
    # training reads a branch from where it leaves its parent
    sample_runs(_factory(study), more[:1], out_dir=tmp_path / "dataset+1", config={"t": 1}, workers=1, states=[])
    (tmp_path / "sample.json").write_text(json.dumps({"rounds": [{}, {}]}))
    whole = training_runs(tmp_path, columns=["position"], whole=True)
    cut = training_runs(tmp_path, columns=["position"])
    row = more[0].meta["prefix_rows"]
    assert whole["more1-000"]["position"].size == T and cut["more1-000"]["position"].size == T - row
    np.testing.assert_allclose(whole["more1-000"]["position"][:row], whole["run-000"]["position"][:row], rtol=0,
                               atol=1e-12)
    assert cut["run-000"]["position"].size == T


def test_the_row_budget_keeps_whole_windows_of_runs_and_their_groups():
    from surrosim.study.engine import WINDOW_ROWS, row_budget

    trajs = [(np.arange(3000.0)[:, None] + 10000 * k, np.arange(3000.0)[:, None]) for k in range(4)]
    groups = ["a", "b", "c", "d"]
    same, g = row_budget(trajs, groups, 20000, seed=0)
    assert same is trajs and g == groups
    cut, g = row_budget(trajs, groups, 5000, seed=0)
    assert sum(u.shape[0] for u, _ in cut) <= 5000
    assert all(u.shape[0] <= WINDOW_ROWS for u, _ in cut)
    for (u, _), grp in zip(cut, g, strict=True):
        assert np.all(np.diff(u[:, 0]) == 1.0)                     # contiguous rows of one run
        assert grp == "abcd"[int(u[0, 0] // 10000)]                 # grouped by the run it came from
    assert row_budget(trajs, groups, 5000, seed=0)[1] == g and row_budget(trajs, groups, 5000, seed=1)[1] != g


def test_the_row_budget_prefers_windows_of_rare_states():
    from surrosim.study.engine import WINDOW_ROWS, rarity, row_budget

    # twenty runs at rest, two that move: the moving windows are rare
    rest = [(np.zeros((2000, 1)), np.zeros((2000, 1))) for _ in range(20)]
    t = np.linspace(1.0, 2.0, 2000)[:, None]
    moving = [(t, np.sin(7 * t)), (t, np.cos(5 * t))]
    trajs = rest + moving
    groups = [f"r{k}" for k in range(22)]
    w = rarity(trajs)
    assert all(np.all(x < w[20].min()) for x in w[:20])          # every row at rest is commoner than any moving one
    cut, g = row_budget(trajs, groups, 6 * WINDOW_ROWS, seed=0)
    moving_kept = sum(grp in ("r20", "r21") for grp in g)
    # 10 of the 110 windows move; an unweighted draw of 6 would keep about half a moving window
    assert moving_kept >= 4
    assert row_budget(trajs, groups, 6 * WINDOW_ROWS, seed=0)[1] == g


def test_inputs_excited_together_act_in_bursts(toy_file):
    import dataclasses

    from surrosim.sampling import InputChannel, bursts
    from surrosim.study.engine import generate_runs

    ch = InputChannel("u", -1.0, 1.0, rate_limit=50.0, rest=0.25)
    u = np.full(20000, 0.9)
    out = bursts(u, ch, 1e-3, np.random.default_rng(3), duty=0.5, hold_min=0.5, hold_max=2.0)
    assert out[0] == 0.25 and np.all(np.abs(np.diff(out)) <= 50.0 * 1e-3 + 1e-12)
    share = np.mean(out == 0.9)
    assert 0.2 < share < 0.8                                      # bursts and pauses at rest
    between = (out != 0.9) & (out != 0.25)                        # on a ramp of the rate limit
    assert between.any() and np.allclose(np.abs(np.diff(out))[between[1:]], 50.0 * 1e-3)
    assert np.array_equal(out, bursts(u, ch, 1e-3, np.random.default_rng(3), duty=0.5, hold_min=0.5, hold_max=2.0))
    assert np.array_equal(bursts(u, ch, 1e-3, np.random.default_rng(3), duty=0.0, hold_min=0.5, hold_max=2.0),
                          np.full(20000, 0.25))
    with pytest.raises(ValidationError, match="duty = 1.5 must be in"):
        bursts(u, ch, 1e-3, np.random.default_rng(3), duty=1.5, hold_min=0.5, hold_max=2.0)
    with pytest.raises(ValidationError, match="hold_min"):
        bursts(u, ch, 1e-3, np.random.default_rng(3), duty=0.5, hold_min=3.0, hold_max=2.0)
    study = Study.from_toml(toy_file)
    two = dataclasses.replace(study, inputs=study.inputs + (dataclasses.replace(study.inputs[0], name="f2"),))
    alone, both = generate_runs(two, [("force",), ("force", "f2")], 20.0, seed=1)
    assert alone.meta["burst_duty"] == {} and set(both.meta["burst_duty"]) == {"force", "f2"}
    rest = two.inputs[0].rest
    assert np.mean(both.inputs[:, 0] == rest) > np.mean(alone.inputs[:, 0] == rest)


@pytest.mark.slow
def test_the_saved_maps_are_bounded_by_every_training_row(toy_build, toy_file):
    from surrosim.study.engine import training_runs

    g = load_gsbm(toy_build.root / "gsbm.npz")
    runs = training_runs(toy_build.root)
    for st in g.stages:
        ys = np.concatenate([np.column_stack([r[c] for c in st.outputs]) for r in runs.values()])
        assert np.array_equal(st.step_map.y_lo_, ys.min(axis=0)) and np.array_equal(st.step_map.y_hi_, ys.max(axis=0))


def test_rerunning_a_stage_invalidates_the_later_ones_and_refusals_before_work(tmp_path, toy_file):
    import dataclasses
    import shutil

    from surrosim.study.engine import validate_built

    study = Study.from_toml(toy_file)
    none = dataclasses.replace(study, validation=dataclasses.replace(study.validation, scenarios=()))
    with pytest.raises(StudyError, match="validation.scenarios: no validation scenario"):
        build_study(none, tmp_path / "none", quick=True, workers=1)
    assert not (tmp_path / "none" / "dataset").exists()                  # refused before any work
    root = tmp_path / "b"
    build_study(study, root, quick=True, workers=1, stages=("analyze",))
    (root / "build.json").write_text(json.dumps({"format": 1, "done": {s: {"wall_s": 0.0} for s in STAGES}}))
    build_study(study, root, quick=True, workers=1, stages=("analyze",))
    assert list(json.loads((root / "build.json").read_text())["done"]) == ["analyze"]
    # a build whose study file changed afterwards is refused by validate
    src = toy_file.parent
    copy = tmp_path / "copy"
    shutil.copytree(src, copy, ignore=shutil.ignore_patterns("__pycache__"))
    moved = Study.from_toml(copy / "study.toml")
    build_study(moved, tmp_path / "c", quick=True, workers=1, stages=("analyze",))
    (copy / "study.toml").write_text((copy / "study.toml").read_text() + "\n# edited\n")
    with pytest.raises(StudyError, match="has changed since"):
        validate_built(tmp_path / "c")


def test_an_override_of_no_submodel_and_a_constant_output_are_refused_before_fitting(toy_file):
    import dataclasses

    from surrosim.study.engine import _check_fit_inputs
    from surrosim.study.spec import MapOverride, OutputSpec

    study = Study.from_toml(toy_file)
    bad = dataclasses.replace(study, overrides=(MapOverride(("cart",), "by hand", stride=5),),
                              outputs=study.outputs + (OutputSpec("velocity", 1.0),))
    roles = {"submodel_1": {"members": ["cart", "spring"], "outputs": ["position", "velocity"], "states": []}}
    runs = {"r": {"position": np.linspace(0, 1, 5), "measured": np.ones(5), "spring_force": np.ones(5) * 2,
                  "velocity": np.zeros(5)}}
    with pytest.raises(StudyError) as e:
        _check_fit_inputs(bad, roles, runs)
    msg = str(e.value)
    assert "overrides[0].submodel ['cart'] is not a submodel of the decomposition" in msg
    assert "outputs.measured: constant in every training run" in msg and "outputs.velocity: constant" in msg


@pytest.mark.slow
def test_two_scenarios_of_one_name_are_refused_not_overwritten(toy_build, toy_file, tmp_path):
    import dataclasses
    import shutil

    from surrosim.study.engine import validate

    study = Study.from_toml(toy_file)
    twin = tmp_path / "ramps-copy.json"
    shutil.copy(study.validation.scenarios[0], twin)
    two = dataclasses.replace(study, validation=dataclasses.replace(study.validation,
                                                                    scenarios=(study.validation.scenarios[0], twin)))
    before = (toy_build.root / "validation.json").read_bytes()
    with pytest.raises(StudyError, match=r"scenario names \['ramps'\] are used twice"):
        validate(two, toy_build.root)
    assert (toy_build.root / "validation.json").read_bytes() == before


def _failing_in_run_2(model, scenario):
    from surrosim.study.starts import simulate_run

    if scenario.id == "run-002":
        raise ArithmeticError("the reference's solver diverged (on purpose)")
    return simulate_run(model, scenario)


def test_runs_the_reference_fails_in_are_left_out_within_max_failed_and_refused_above(toy_file, tmp_path,
                                                                                       monkeypatch):
    import dataclasses

    import surrosim.study.engine as engine
    from surrosim.errors import SamplingError

    monkeypatch.setattr(engine, "simulate_run", _failing_in_run_2)
    study = Study.from_toml(toy_file)
    assert study.campaign.max_failed == 0.05                                   # 1 of the 6 quick runs is too many
    with pytest.raises(SamplingError, match=r"(?s)1 of 6 runs failed, more than the 5% allowed.*run-002: "
                                            r"ArithmeticError: the reference's solver diverged"):
        build_study(study, tmp_path / "strict", quick=True, workers=1, stages=("analyze", "sample"))
    lenient = dataclasses.replace(study, campaign=dataclasses.replace(study.campaign, max_failed=0.2))
    build_study(lenient, tmp_path / "ok", quick=True, workers=1, stages=("analyze", "sample"))
    doc = json.loads((tmp_path / "ok" / "sample.json").read_text())
    assert doc["failed"] == {"run-002": "ArithmeticError: the reference's solver diverged (on purpose)"}
    assert doc["max_failed"] == 0.2 and "run-002" in doc["runs"]
    parts = sorted(p.name for p in (tmp_path / "ok" / "dataset").glob("run-*"))
    assert "run-002.failed.json" in parts and "run-002.parquet" not in parts and "run-003.parquet" in parts
    assert "the reference failed in 1 of" in engine.format_metrics(engine.BuildResult(tmp_path / "ok", (), (), {}))


def test_max_failed_is_a_share_of_the_runs_up_to_a_half(toy_file, tmp_path):
    import shutil

    text = toy_file.read_text().replace("quick_duration = 8.0", "quick_duration = 8.0\nmax_failed = 0.7")
    folder = shutil.copytree(toy_file.parent, tmp_path / "toy", ignore=shutil.ignore_patterns("__pycache__"))
    (folder / "study.toml").write_text(text)
    with pytest.raises(StudyError, match=r"campaign.max_failed: 0.7 is outside \(expected a number in \[0, 0.5\]\)"):
        Study.from_toml(folder / "study.toml")


@pytest.mark.slow
def test_bench_times_a_new_process_to_its_first_step_cold_then_warm(toy_build):
    up = json.loads((toy_build.root / "bench.json").read_text())["startup"]
    assert up["cold"]["cached"] and up["cold"]["cache"] == {"loaded": 0, "compiled": 1}   # compiled, written
    assert up["warm"]["cache"] == {"loaded": 1, "compiled": 0}                           # loaded from it
    for v in up.values():
        assert v["import_s"] > 0 and v["load_s"] > 0 and v["step_s"] > 0
        assert v["first_step_s"] == pytest.approx(v["import_s"] + v["load_s"] + v["step_s"])
    m = json.loads((toy_build.root / "metrics.json").read_text())
    assert m["startup_s"] == {k: v["first_step_s"] for k, v in up.items()}
    assert "launch to first step" in (toy_build.root / "report.html").read_text()


@pytest.mark.slow
def test_bench_measures_the_batch_path_over_batch_sizes(toy_build):
    b = json.loads((toy_build.root / "bench.json").read_text())["batch"]
    assert [r["instances"] for r in b["scaling"]] == list(engine.BATCH_QUICK[0]) and b["workers"] >= 1
    for r in b["scaling"]:
        assert r["instance_steps_per_second"] == pytest.approx(r["instances"] * r["steps_per_instance"] / r["seconds"])
    assert b["reference_steps_per_second"] > 0
    m = json.loads((toy_build.root / "metrics.json").read_text())
    assert m["batch_steps_per_second"] == {str(r["instances"]): r["instance_steps_per_second"] for r in b["scaling"]}
    assert "Many instances at once" in (toy_build.root / "report.html").read_text()
    assert "instance-steps/s" in engine.format_metrics(engine.BuildResult(toy_build.root, (), (), m))


@pytest.mark.slow
def test_bench_measures_the_real_time_loop_as_surrosim_realtime_runs_it(toy_build):
    loop = json.loads((toy_build.root / "bench.json").read_text())["loop"]
    assert set(loop["free"]) == {"compiled", "python"}          # the same GSBM through both loops
    for v in loop["free"].values():
        assert v["steps"] == 5000
        for k in ("interval_us", "compute_us", "own_us"):
            assert 0 <= v[k]["p50"] <= v[k]["p99"] <= v[k]["max"]
    (run,) = loop["paced"]                                       # a quick build: one run of 1 s
    assert run["loop"] == "compiled" and run["steps"] == 1000 and loop["best"] == 0
    assert 0 <= run["compute_misses"] <= run["misses"] <= run["steps"]
    assert loop["compute_over_bench"] > 0
    m = json.loads((toy_build.root / "metrics.json").read_text())["loop"]
    assert m["own_us"] == {k: v["own_us"]["p50"] for k, v in loop["free"].items()}
    assert m["interval_us"] == {k: v["interval_us"]["p50"] for k, v in loop["free"].items()}
    assert m["misses"] == run["misses"] and m["loop"] == "compiled"
    assert "The real-time loop (as <code>surrosim realtime</code> runs it" in (toy_build.root / "report.html").read_text()
