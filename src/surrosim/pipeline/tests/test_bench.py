"""The vehicle's benchmarks: the reference alone, and the timing study on the quick study (JSON contents, the
coarsened-reference competitor, figure)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.pipeline.bench import (
    BUDGET_US,
    TIMING_FIGURE,
    bench_reference,
    bench_study,
    format_bench,
)
from surrosim.vehicle import RoadProfile, Scenario, load_scenario, save_scenario

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def bench(quick_study, tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_out")
    sc = Scenario(name="weave", duration=3.0, time=np.array([0.0, 1.0, 2.0, 3.0]), throttle=np.full(4, 15.0),
                  brake_torque=np.zeros(4), steering_wheel_angle_deg=np.array([0.0, 30.0, -30.0, 0.0]),
                  road=RoadProfile.flat(), initial_speed=15.0)
    path = save_scenario(sc, out / "weave.json")
    return out, bench_study(quick_study, scenarios=(str(path),), samples=100, runs=1, coarse_dts=(2e-3, 1e-2),
                            loose_tolerances=((1e-3, 1e-2),), batch=2, batch_sizes=(1, 3), out_dir=out)


def test_every_scenario_has_a_finite_speedup_and_per_ms_times(bench):
    out, r = bench
    doc = json.loads((out / "metrics.json").read_text())["bench"]
    assert [s["scenario"] for s in doc["scenarios"]] == ["weave"] and "speedup" in doc["units"]
    for s in r["scenarios"]:
        assert math.isfinite(s["speedup"]) and s["speedup"] > 0 and math.isfinite(s["speedup_p99"])
        for who in ("reference", "gsbm", "gsbm_core"):
            t = s[who]
            assert t["per_ms_median_us"] == pytest.approx(t["median_us"] / (t["dt"] / 1e-3))
            assert t["real_time"] == (t["p99_us"] < 1000.0)
        assert s["speedup"] == pytest.approx(s["reference"]["per_ms_median_us"] / s["gsbm"]["per_ms_median_us"])
    assert r["speedup"] == min(s["speedup"] for s in r["scenarios"])
    assert r["batch"]["instances"] == 2 and r["batch"]["speedup"] > 0


def test_the_coarsened_reference_loses_accuracy_as_its_step_grows(bench):
    s = bench[1]["scenarios"][0]
    by = {(c["dt"], c["rtol"]): c for c in s["coarse"]}
    assert set(by) == {(1e-3, 1e-3), (2e-3, 1e-8), (2e-3, 1e-3), (1e-2, 1e-8), (1e-2, 1e-3)}
    fine, coarse = by[(2e-3, 1e-8)], by[(1e-2, 1e-8)]
    assert "failed" not in fine and "failed" not in coarse
    assert 0.0 < fine["worst_max_abs_pre"] < coarse["worst_max_abs_pre"]


def test_the_competitor_is_at_least_as_accurate_as_the_gsbm(bench):
    s = bench[1]["scenarios"][0]
    c, g = s["competitor"], s["gsbm_accuracy"]
    assert c["worst_max_abs_pre"] <= g["worst_max_abs_pre"] and c["worst_mean_abs_pre"] <= g["worst_mean_abs_pre"]
    assert s["speedup_vs_competitor"] == pytest.approx(c["per_ms_median_us"] / s["gsbm"]["per_ms_median_us"])
    assert s["beats_competitor"] == (s["speedup_vs_competitor"] > 1.0)
    assert "weave" in format_bench(bench[1])


def test_start_up_is_timed_in_whole_processes_cold_then_loaded_from_the_cache(bench):
    up = bench[1]["startup"]
    cold, warm = up["cold"], up["warm"]
    assert cold["cached"] and warm["cached"]
    assert cold["cache"]["compiled"] >= 1 and cold["cache"]["loaded"] == 0   # an empty cache folder: compiled
    assert warm["cache"] == {"loaded": 1, "compiled": 0}                      # the same folder: loaded
    for v in (cold, warm):
        assert v["first_step_s"] == pytest.approx(v["import_s"] + v["load_s"] + v["step_s"])
    assert "reaches its first step in" in format_bench(bench[1])


def test_the_timing_figure_is_a_png(bench):
    out, r = bench
    assert r["figure"] == str(out / TIMING_FIGURE)
    assert (out / TIMING_FIGURE).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_settings_are_refused(quick_study, tmp_path):
    with pytest.raises(ValidationError, match="runs"):
        bench_study(quick_study, runs=0, out_dir=tmp_path)
    for bad in ((0,), (2, -1), (1.5,)):
        with pytest.raises(ValidationError, match=r"batch_sizes = .*expected whole numbers >= 1"):
            bench_study(quick_study, batch_sizes=bad, out_dir=tmp_path)
    assert not (tmp_path / "metrics.json").exists()   # refused before anything ran or was written


def test_the_gsbm_batch_scales_over_batch_sizes_in_simulated_vehicle_time(bench):
    b = bench[1]["batch"]
    rows = b["scaling"]
    assert [r["instances"] for r in rows] == [1, 3] and b["workers"] >= 1
    for r in rows:
        assert r["instance_steps_per_second"] == pytest.approx(r["instances"] * r["steps_per_instance"] / r["seconds"])
        assert r["sim_ms_per_second"] == pytest.approx(r["instance_steps_per_second"] * r["dt"] / 1e-3)
    assert "GSBM batch over" in format_bench(bench[1]) and "3 vehicles" in format_bench(bench[1])


def test_the_reference_alone_is_timed_per_scenario_with_its_batch_throughput(tmp_path):
    sc = Scenario(name="hold", duration=1.0, time=np.array([0.0, 1.0]), throttle=np.full(2, 10.0),
                  brake_torque=np.zeros(2), steering_wheel_angle_deg=np.array([0.0, 10.0]),
                  road=RoadProfile.flat(), initial_speed=10.0)
    path = str(save_scenario(sc, tmp_path / "hold.json"))
    seen = []
    r = bench_reference([path], runs=2, samples=50, batch=2, progress=lambda done, total, label: seen.append((done, total, label)))
    assert r["model"] == "reference"
    [row] = r["scenarios"]
    assert row["scenario"] == path and row["steps"] == 50 and row["runs"] == 2
    assert row["budget_us"] == BUDGET_US == 1000.0 and row["real_time"] == (row["p99_us"] < BUDGET_US)
    assert row["mean_iterations"] >= 1.0                       # the reference's loops take a pass at least
    steps = load_scenario(path).driver_inputs(1e-3).shape[0]
    assert r["batch"]["instances"] == 2 and r["batch"]["steps_per_instance"] == steps
    assert seen == [(0, 2, f"reference on {path}"), (1, 2, "batch of 2"), (2, 2, "done")]
    assert "batch" not in bench_reference([path], runs=1, samples=10, batch=0)
