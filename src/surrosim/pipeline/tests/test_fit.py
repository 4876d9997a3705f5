"""Tests of fit_vehicle on a quick sampled study: models per submodel, exact reload, free run, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.pipeline.fit import (
    bench_fit_latency,
    fit_vehicle,
    free_run,
    load_fitted,
    load_training,
    trajectories,
    validation_runs,
)
from surrosim.pipeline.mirror import mirror_groups, mirror_maps, mirror_run
from surrosim.pipeline.sample import sample_vehicle
from surrosim.surrogates import Polynomial, Symmetric

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    root = tmp_path_factory.mktemp("fit_study")
    sample_vehicle(root, quick=True, workers=1)
    calls = []
    res = fit_vehicle(root, quick=True, progress=lambda d, t, label: calls.append((d, t, label)))
    return root, res, calls


def test_a_model_per_submodel_that_reloads_and_reproduces_its_free_run(study):
    root, res, calls = study
    names = sorted(p.stem for p in (root / "training").glob("*.parquet"))
    assert sorted(res.models) == names and all(p.is_file() for p in res.models.values())
    assert [c[0] for c in calls] == list(range(1, len(names) + 1))
    doc = json.loads((root / "fit.json").read_text())
    for name in names:
        entry = doc["submodels"][name]
        assert entry["chosen"]["family"] in ("Symmetric[Polynomial]", "Symmetric[ANN]")
        c = entry["candidates"][0]
        assert {"rmse", "r2", "mean_abs_pre", "fit_time_s", "latency_median_us"} <= set(c)
        model, fit = load_fitted(res.models[name])
        assert fit["inputs"] == entry["inputs"] and fit["outputs"] == entry["maps"][0]["outputs"]
        kinds = {"engine": ["dynamic"] * 3 + ["static"], "handling": ["dynamic"] * 2 + ["static"],
                 "suspension": ["dynamic"]}
        assert [m["kind"] for m in entry["maps"]] == next(v for k, v in kinds.items() if k in entry["members"])
        data = load_training(root / "training" / f"{name}.parquet")
        sims = free_run(model, data.runs, fit["inputs"], fit["outputs"])
        again = free_run(load_fitted(res.models[name])[0], data.runs, fit["inputs"], fit["outputs"])
        for a, b in zip(sims, again, strict=True):
            np.testing.assert_array_equal(a, b)
        # the fast path steps the same map
        u, y = trajectories(data.runs, fit["inputs"], fit["outputs"])[0]
        ev = model.fast_evaluator()
        ev.reset(u, y)
        first = ev.step(np.ascontiguousarray(u[model.n_initial_])).copy()
        np.testing.assert_allclose(first, sims[0][model.n_initial_], rtol=1e-9, atol=1e-9)


def test_handling_block_free_run_beats_holding_the_last_value(study):
    root, res, _ = study
    doc = json.loads((root / "fit.json").read_text())
    name = next(n for n, e in doc["submodels"].items() if "handling" in e["members"])
    model, fit = load_fitted(res.models[name])
    data = load_training(root / "training" / f"{name}.parquet")
    # a bundled validation scenario, never in the campaign; its first 3 s (the quick runs last 2 s)
    val = {k: {c: v[:3000] for c, v in r.items()} for k, r in validation_runs(data, ["sine-steer"]).items()}
    idx = [fit["outputs"].index(c) for c in ("longitudinal_velocity", "yaw_rate")]
    s = free_run(model, val, fit["inputs"], fit["outputs"])[0]
    _, y = trajectories(val, fit["inputs"], fit["outputs"])[0]
    n0 = model.n_initial_
    err_model = np.sqrt(np.mean((s[n0:, idx] - y[n0:, idx]) ** 2, axis=0))
    err_hold = np.sqrt(np.mean((y[n0 - 1, idx] - y[n0:, idx]) ** 2, axis=0))
    assert np.all(np.isfinite(err_model))
    assert np.all(err_model < 0.5 * err_hold)


def test_rerun_skips_fitted_submodels(study):
    root, res, _ = study
    again = fit_vehicle(root, quick=True)
    assert sorted(again.skipped) == sorted(res.models)
    assert again.report == json.loads((root / "fit.json").read_text())
    changed = fit_vehicle(root, quick=True, seed=1)
    assert changed.skipped == ()


def test_latency_bench_reports_every_submodel(study):
    root, res, _ = study
    rows = bench_fit_latency(root, repeats=50)
    assert sorted({r["submodel"].split("+")[0] for r in rows}) == sorted(res.models)
    assert any(r["submodel"].endswith("+1") for r in rows)   # the handling block's static map
    assert all(r["fast_median_us"] > 0 and r["predict_median_us"] > 0 for r in rows)


def test_missing_training_data_says_to_run_sample(tmp_path):
    with pytest.raises(ValidationError, match="surrosim sample"):
        fit_vehicle(tmp_path, quick=True)


def test_mirror_run_negates_lateral_columns_and_swaps_sides():
    run = {"steering_wheel_angle": np.array([0.1]), "yaw_rate": np.array([0.2]), "lateral_velocity": np.array([0.3]),
           "longitudinal_velocity": np.array([10.0]), "wheel_speed_fl": np.array([1.0]),
           "wheel_speed_fr": np.array([2.0]), "tire.relaxed_slip_angle_rl": np.array([0.01]),
           "tire.relaxed_slip_angle_rr": np.array([0.02])}
    m = mirror_run(run)
    assert m["steering_wheel_angle"][0] == -0.1 and m["yaw_rate"][0] == -0.2 and m["lateral_velocity"][0] == -0.3
    assert m["longitudinal_velocity"][0] == 10.0
    assert m["wheel_speed_fl"][0] == 2.0 and m["wheel_speed_fr"][0] == 1.0
    assert m["tire.relaxed_slip_angle_rl"][0] == -0.02
    back = mirror_run(m)
    assert all(np.array_equal(back[c], run[c]) for c in run)


def test_mirror_symmetric_map_is_exactly_equivariant_and_zero_on_symmetric_rows():
    cols = ["steering_wheel_angle", "longitudinal_velocity", "wheel_brake_torque_fl", "wheel_brake_torque_fr"]
    xp, xs = mirror_maps(cols)
    yp, ys = mirror_maps(["yaw_rate", "longitudinal_acceleration"])
    rng = np.random.default_rng(3)
    X = rng.normal(size=(200, 4))
    Y = np.column_stack([X[:, 0] * X[:, 1] + 0.3 * X[:, 2], X[:, 1] ** 2 + X[:, 3]])   # not symmetric data
    m = Symmetric(Polynomial(degree=2), xp, xs, yp, ys).fit(X, Y)
    Xt = rng.normal(size=(20, 4))
    np.testing.assert_allclose(m.predict(Xt[:, xp] * xs), m.predict(Xt)[:, yp] * ys, atol=1e-12)
    straight = np.column_stack([np.zeros(5), rng.normal(size=5), np.ones(5), np.ones(5)])
    assert np.all(np.abs(m.predict(straight)[:, 0]) < 1e-12)    # no yaw without steering or asymmetry
    assert mirror_groups(["lateral_acceleration", "wheel_speed_fl", "roll", "wheel_speed_fr"]) == [
        ["lateral_acceleration"], ["wheel_speed_fl", "wheel_speed_fr"], ["roll"]]


def test_changing_one_map_refits_only_that_map(study, tmp_path, caplog):
    import copy
    import logging
    import shutil

    from surrosim.pipeline.fit import STEP_CONFIGS

    root, _, _ = study
    work = tmp_path / "study"
    shutil.copytree(root, work)
    fit_vehicle(work, quick=True)            # the default maps (an earlier test refitted with another seed)
    cfg = copy.deepcopy(STEP_CONFIGS)
    key = ("handling", "tire", "vertical_load")
    cfg[key]["maps"][-1]["families"] = ["Polynomial"]   # the static map's spec changes
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="surrosim.pipeline.fit"):
        res = fit_vehicle(work, quick=True, configs=cfg)
    kept = [r.getMessage() for r in caplog.records if "kept" in r.getMessage()]
    n = len(cfg[key]["maps"])
    assert [m for m in kept if "submodel_2" in m] == [f"fit_vehicle: submodel_2 map {k} is fitted with this "
                                                     f"configuration; kept." for k in range(n - 1)]
    assert "submodel_2" not in res.skipped and "submodel_1" in res.skipped


def test_a_map_reads_only_its_declared_inputs(study):
    """The default shift map reads what the shift schedule reads; a name it cannot read is refused by name."""
    import copy

    from surrosim.pipeline.fit import STEP_CONFIGS, map_columns

    root, _, _ = study
    data = load_training(root / "training" / "submodel_1.parquet")
    key = ("engine", "powertrain")
    maps = copy.deepcopy(STEP_CONFIGS[key]["maps"])
    cols = map_columns(data, maps)
    assert cols[1] == (["throttle", "longitudinal_velocity"], ["powertrain.gear", "powertrain.shift_timer"])
    _, meta = load_fitted(root / "models" / "submodel_1+1.npz")
    assert meta["inputs"] == ["throttle", "longitudinal_velocity"]
    assert len(cols[2][0]) > 2                                 # the next map still reads everything
    maps[1]["inputs"] = ["throttle", "engine.crank_speed"]     # produced only after this map
    with pytest.raises(ValidationError, match=r"maps\[1\]\.inputs .*\['engine.crank_speed'\] are not among them"):
        map_columns(data, maps)
    maps[1]["inputs"] = []
    with pytest.raises(ValidationError, match=r"maps\[1\]\.inputs = \[\]; expected a non-empty list"):
        map_columns(data, maps)


def test_a_symmetric_map_holds_its_outputs_in_a_mirror_invariant_range(study):
    """Held outputs keep the map exactly equivariant: a lateral output's range is symmetric about
    zero, and a left wheel's range is its right partner's."""
    root, _, _ = study
    model, meta = load_fitted(root / "models" / "submodel_2.npz")
    assert model.bounded == "all" and (model.bound_ == 1).all()
    out = meta["outputs"]
    lo, hi = model.output_bounds()
    for c in ("lateral_velocity", "yaw_rate"):
        assert lo[out.index(c)] == -hi[out.index(c)] < 0
    for a, b in (("wheel_speed_fl", "wheel_speed_fr"), ("wheel_speed_rl", "wheel_speed_rr")):
        if a in out:
            assert (lo[out.index(a)], hi[out.index(a)]) == (lo[out.index(b)], hi[out.index(b)])
    perm, sign = mirror_maps(out)
    np.testing.assert_array_equal(np.sort(np.c_[lo, hi] * sign[:, None], axis=1), np.c_[lo, hi][perm])


def test_a_state_equal_to_an_output_is_fed_back_once(study):
    """The suspension's heave, pitch and roll states equal its bounce, pitch and roll outputs on
    every row: fed back twice, their difference would be a direction no training row shows (kept
    for ever by the map, a resting state the reference has not), so the states are left out."""
    from surrosim.pipeline.fit import STEP_CONFIGS, map_columns

    root, _, _ = study
    data = load_training(root / "training" / "submodel_3.parquet")
    run = next(iter(data.runs.values()))
    assert np.array_equal(run["bounce"], run["suspension.zs"])
    (_, outputs), = map_columns(data, STEP_CONFIGS[("suspension",)]["maps"])
    assert outputs[:3] == ["bounce", "pitch", "roll"]
    assert not {"suspension.zs", "suspension.theta", "suspension.phi"} & set(outputs)
    assert {"suspension.vzs", "suspension.dtheta", "suspension.dphi", "suspension.zu_fl"} <= set(outputs)
