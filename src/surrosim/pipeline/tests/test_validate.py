"""Tests of the GSBM validation on the quick study: PRE per scenario and road mode, figures, closed loop, free run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.evaluate import DEFAULT_FLOORS
from surrosim.pipeline.assemble import ROAD_MODES, VehicleGSBM, simulate_gsbm
from surrosim.pipeline.validate import (
    REST_OUTPUTS,
    REST_SPEED,
    REST_TOLERANCE,
    compare_frames,
    format_validation,
    grid_stride,
    validate_study,
)
from surrosim.vehicle import RoadProfile, Scenario, save_scenario
from surrosim.vehicle.model import PAPER_OUTPUTS
from surrosim.vehicle.scenarios import VALIDATION_SEEDS

pytestmark = pytest.mark.slow
_PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    sc = Scenario(name="coast-steer", duration=3.0, time=np.array([0.0, 1.0, 3.0]), throttle=np.array([10.0, 10.0, 0.0]),
                  brake_torque=np.zeros(3), steering_wheel_angle_deg=np.array([0.0, 20.0, 20.0]),
                  road=RoadProfile.flat(), initial_speed=12.0)
    return save_scenario(sc, tmp_path_factory.mktemp("scenario") / "coast-steer.json")


@pytest.fixture(scope="module")
def run(quick_study, scenario_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("validation_out")
    return out, validate_study(quick_study, [scenario_file], out_dir=out, scenarios=("bump",), free_run_seconds=6.0)


def test_the_gsbm_against_itself_has_zero_error_and_is_accepted(quick_study, scenario_file):
    df = simulate_gsbm(quick_study, str(scenario_file))
    c = compare_frames(df, df, PAPER_OUTPUTS, acceptance=(0.0, 0.0))
    assert c["accepted"] and c["worst_max_abs_pre"] == 0.0
    assert np.all(c["series"] == 0.0) and c["series"].shape == (len(df), len(PAPER_OUTPUTS))


def test_every_scenario_is_scored_in_both_road_modes_on_the_gsbm_grid(run, quick_study):
    _, r = run
    dt = VehicleGSBM(quick_study).dt
    assert r["dt"]["gsbm"] == dt and r["dt"]["reference"] == pytest.approx(1e-3)
    assert list(r["scenarios"]) == ["bump", "coast-steer"]
    for e in r["scenarios"].values():
        assert set(e["modes"]) == set(ROAD_MODES)
        for m in e["modes"].values():
            assert m["steps"] == round(e["duration"] / dt)
            assert [p["output"] for p in m["outputs"]] == list(PAPER_OUTPUTS)
            for p in m["outputs"]:
                assert 0.0 <= p["mean_abs_pre"] <= p["max_abs_pre"]
                assert p["accepted"] == (p["max_abs_pre"] <= 20.0 and p["mean_abs_pre"] <= 10.0)
            assert m["accepted"] == all(p["accepted"] for p in m["outputs"])
    assert "coast-steer" in format_validation(r) and "free run" in format_validation(r)


def test_acceptance_follows_the_thresholds(quick_study, tmp_path):
    kw = dict(out_dir=tmp_path, scenarios=("bump",), figures=False, lane_change=False, free_run_seconds=0,
              resting_seconds=0)
    loose = validate_study(quick_study, acceptance=(1e9, 1e9), **kw)
    strict = validate_study(quick_study, acceptance=(0.0, 0.0), **kw)
    assert loose["accepted"] and not strict["accepted"]
    for p in strict["scenarios"]["bump"]["modes"]["coupled"]["outputs"]:
        assert p["accepted"] == (p["max_abs_pre"] == 0.0)
    with pytest.raises(ValidationError, match="acceptance"):
        validate_study(quick_study, acceptance=(-1.0, 10.0), **kw)


def test_figures_are_pngs_and_the_section_is_recorded(run):
    out, r = run
    for e in r["scenarios"].values():
        assert e["figure"].startswith(str(out / "validation")) and open(e["figure"], "rb").read(8) == _PNG
    assert open(r["lane_change"]["figure"], "rb").read(8) == _PNG
    doc = json.loads((out / "metrics.json").read_text())  # strict JSON: infinities stored as null
    assert set(doc["validation"]["scenarios"]) == {"bump", "coast-steer"}


def test_the_lane_change_closes_the_loop_on_both_models(run):
    lc = run[1]["lane_change"]
    ref = lc["models"]["reference"]
    assert ref["finite"] and ref["max_abs_deviation"] < 0.5  # the driver tracks a 3.5 m lane change closely
    assert 0.0 < ref["rms_deviation"] <= ref["max_abs_deviation"]
    assert "GSBM" in lc["models"]
    if lc["models"]["GSBM"].get("finite"):
        assert lc["path_difference"]["max_abs"] >= lc["path_difference"]["rms"] >= 0.0


def test_the_free_run_checks_every_output_against_its_bound(run, quick_study):
    fr = run[1]["free_run"]
    assert fr["seed"] not in VALIDATION_SEEDS and fr["duration"] == 6.0
    names = set(VehicleGSBM(quick_study).output_names)
    for m in fr["modes"].values():
        assert set(m["outputs"]) == names
        assert m["bounded"] == all(p["within"] for p in m["outputs"].values())
        assert m["outputs"]["roll"]["bound"] == [-0.1, 0.1]
        assert m["outputs"]["wheel_speed_fl"]["bound"] == [-15.0, 185.0]  # the per-wheel port's range
        for p in m["outputs"].values():
            if p["finite"]:
                assert p["max_abs"] == pytest.approx(max(abs(p["min"]), abs(p["max"])))
                if p["bound"] is not None and not (p["bound"][0] <= p["min"] and p["max"] <= p["bound"][1]):
                    assert not p["within"]


def test_grid_stride_reads_both_steps_and_refuses_misaligned_grids():
    assert grid_stride(0.01, 0.001) == 10 and grid_stride(0.001, 0.001) == 1
    with pytest.raises(ValidationError, match="whole multiple"):
        grid_stride(0.0015, 0.001)


def test_a_validation_seed_is_refused_for_the_free_run(quick_study, tmp_path):
    with pytest.raises(ValidationError, match="validation seed"):
        validate_study(quick_study, out_dir=tmp_path, scenarios=(), lane_change=False, free_run_seconds=5.0,
                       free_run_seed=next(iter(VALIDATION_SEEDS)))


def test_the_resting_check_runs_from_perturbed_states_and_decides_acceptance(run):
    r = run[1]
    rest = r["resting"]
    assert rest["speed"] == pytest.approx(REST_SPEED) and rest["starts"] == 8 and rest["seconds"] == 10.0
    assert rest["inputs"]["steering_wheel_angle"] == 0.0 and rest["inputs"]["road_height_fr"] == 0.0
    assert 0.0 < rest["inputs"]["throttle"] < 100.0   # the cruise throttle the speed driver found
    assert [o["output"] for o in rest["outputs"]] == list(REST_OUTPUTS)
    assert "bounce" in rest["perturbed"] and "gear" not in rest["perturbed"]   # a rounded state is not perturbed
    for o in rest["outputs"]:
        assert o["tolerance"] == pytest.approx(REST_TOLERANCE * DEFAULT_FLOORS[o["output"]])
        assert o["returned"] == (o["worst_deviation"] is not None and o["worst_deviation"] <= o["tolerance"])
    # the reference itself stays at its resting state: its drift over the run is within the tolerances
    for o in rest["outputs"]:
        assert abs(rest["reference_drift"][o["output"]]) <= o["tolerance"]
    assert rest["passed"] == all(o["returned"] for o in rest["outputs"])
    assert r["accepted"] == (r["scenarios_accepted"] and rest["passed"])
    assert "resting state" in format_validation(r)
