"""`surrosim build --quick` end to end: every artefact, a GSBM better than holding the last value, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

from surrosim.errors import ValidationError
from surrosim.gsbm import load_gsbm
from surrosim.pipeline.assemble import GSBM_FILE, VehicleGSBM, compare_to_reference
from surrosim.pipeline.build import BUILD_FILE, STAGES, build_vehicle

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("build") / "study"
    seen = []
    res = build_vehicle(root, quick=True, progress=lambda stage, d, t, label: seen.append(stage))
    return root, res, seen


def test_every_stage_ran_and_left_its_artefacts(built):
    root, res, seen = built
    assert list(res.stages) == list(STAGES) and list(dict.fromkeys(seen)) == list(STAGES)
    for path in ("training/submodel_1.parquet", f"models/{GSBM_FILE}", "fit.json", "refine.json", "metrics.json",
                 "report.html", "figures/coverage.png", BUILD_FILE):
        assert (root / path).is_file(), path
    metrics = json.loads((root / "metrics.json").read_text())
    assert {"analysis", "refinement", "validation", "bench"} <= set(metrics)
    rows = metrics["refinement"]["rows"]
    assert rows[0]["round"] == 0 and rows[0]["n_surrogates"] >= 3 and rows[0]["step_us"] > 0
    assert set(rows[0]["pre"]) == {"longitudinal_velocity", "lateral_acceleration", "yaw_rate", "bounce", "roll",
                                   "pitch"}
    html = (root / "report.html").read_text()
    assert "Table 3" in html and "data:image/png;base64," in html


def test_gsbm_beats_holding_the_last_value_on_an_unseen_scenario(built):
    """On what moves in two bundled scenarios never sampled: the body's response to the bump, the yaw of the sine."""
    root, _, _ = built
    res = compare_to_reference(root, ["bump", "sine-steer"], outputs=("bounce", "pitch", "yaw_rate"))
    checks = [("bump", "bounce"), ("bump", "pitch"), ("sine-steer", "yaw_rate")]
    for name, out in checks:
        j = ("bounce", "pitch", "yaw_rate").index(out)
        for mode in ("fed", "coupled"):
            gsbm, hold = res[name][mode][j]["mean_abs_pre"], res[name]["hold"][j]["mean_abs_pre"]
            assert gsbm < 0.6 * hold, (name, out, mode, gsbm, hold)


def test_saved_gsbm_reloads_and_reproduces_its_own_outputs(built):
    root, _, _ = built
    a = VehicleGSBM(root, road_mode="fed")
    b = VehicleGSBM(load_gsbm(root / "models" / GSBM_FILE), road_mode="fed")
    U = np.zeros((300, len(a.input_names)))
    U[:, 0] = 40.0
    np.testing.assert_array_equal(a.simulate(U), b.simulate(U))


def test_a_rerun_resumes_and_unknown_stages_are_refused(built):
    root, res, _ = built
    again = build_vehicle(root, quick=True)
    assert again.stages == res.stages        # every stage finished: nothing re-ran
    with pytest.raises(ValidationError, match="unknown"):
        build_vehicle(root, quick=True, stages=("nope",))
