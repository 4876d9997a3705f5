"""The EV study file through the engine: it loads against the model, and a --quick build runs end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from surrosim.study import Study, build_study

STUDY = Path(__file__).resolve().parents[1] / "study.toml"


def test_the_study_file_loads_against_the_model():
    s = Study.from_toml(STUDY)
    assert s.name == "ev-drivetrain" and s.overrides == ()          # automatic configuration only
    assert set(s.input_names) == {"accelerator", "brake", "grade"}
    assert [p.name for p in s.validation.scenarios] == ["creep-and-overtake.json", "hill-climb.json", "kick-and-stop.json",
                                                        "merge-and-exit.json",
                                                        "motorway-lift-off.json", "ramp-accelerate-hold.json",
                                                        "regen-descent.json", "step-and-climb.json", "stop-and-go.json",
                                                        "suburb-commute.json", "town-errands.json"]
    assert s.validation.free_run_seed != s.campaign.seed
    # the validation shapes are not the training generators
    assert not {"steps", "ramps"} & {k for i in s.inputs for k in i.excite}


@pytest.mark.slow
def test_a_quick_build_runs_every_stage(tmp_path):
    res = build_study(Study.from_toml(STUDY), tmp_path / "ev", quick=True, workers=2)
    root = res.root
    val = json.loads((root / "validation.json").read_text())
    assert set(val["scenarios"]) == {"creep-and-overtake", "hill-climb", "kick-and-stop", "merge-and-exit", "motorway-lift-off", "ramp-accelerate-hold",
                                     "regen-descent", "step-and-climb", "stop-and-go", "suburb-commute",
                                     "town-errands"}
    for sc in val["scenarios"].values():
        assert set(sc["outputs"]) == {"vehicle_speed", "motor_speed", "motor_torque", "dc_current",
                                      "battery_voltage", "battery_soc", "battery_temperature"}
    assert "free_run" in val and val["free_run"]["recipe"]["seed"] == 7001
    bench = json.loads((root / "bench.json").read_text())
    assert bench["gsbm"]["median_us"] > 0 and bench["reference"]["median_us"] > 0
    metrics = json.loads((root / "metrics.json").read_text())
    assert metrics["accepted"] == val["accepted"]
    assert all(math.isfinite(v["max_abs_pre"]) for sc in metrics["scenarios"].values() for v in sc.values()
               if v["max_abs_pre"] is not None)
