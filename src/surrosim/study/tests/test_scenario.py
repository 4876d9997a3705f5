"""Scenario files of version 2: a study's inputs against time, checked against the study."""

from __future__ import annotations

import json

import numpy as np
import pytest

from surrosim.errors import ScenarioError
from surrosim.study import InputScenario, Study, load_input_scenario, save_input_scenario


@pytest.fixture(scope="module")
def study(toy_file):
    return Study.from_toml(toy_file)


def test_the_toy_validation_file_reads_with_steps_and_holds(study):
    sc = load_input_scenario(study.validation.scenarios[0], study.inputs)
    assert sc.name == "ramps" and sc.duration == 8.0
    U = sc.inputs(study.inputs, 1e-3)
    assert U.shape == (8000, 1)
    t = np.arange(8000) * 1e-3
    f = U[:, 0]
    assert f[t < 1.0].max() == 0.0                                     # held at 0
    assert f[np.searchsorted(t, 1.75)] == pytest.approx(12.5)            # half-way up the ramp
    assert f[np.searchsorted(t, 3.999)] == pytest.approx(25.0)
    assert f[np.searchsorted(t, 4.0)] == pytest.approx(-15.0)           # the step applies from its stamp on


def test_an_omitted_input_holds_its_rest_value(study, tmp_path):
    p = tmp_path / "s.json"
    p.write_text(json.dumps({"format": "surrosim-scenario", "version": 2, "duration": 1.0,
                             "inputs": {"time": [0.0]}}), encoding="utf-8")
    sc = load_input_scenario(p, study.inputs)
    assert sc.name == "s"
    assert np.all(sc.inputs(study.inputs, 1e-3) == study.inputs[0].rest)


def test_every_problem_is_listed(study, tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"format": "surrosim-scenario", "version": 1, "duration": -1, "extra": 1,
                             "inputs": {"time": [0, 2, 1], "force": [0, 99, 0], "forse": [1, 2, 3]}}),
                 encoding="utf-8")
    with pytest.raises(ScenarioError) as e:
        load_input_scenario(p, study.inputs)
    msg = str(e.value)
    for needle in ("unknown key 'extra'", "version = 1 must be 2", "duration = -1 must be",
                   "inputs.time must start at >= 0 s and never decrease",
                   "inputs.force[1] = 99 N is outside the input's range [-40, 40]",
                   "inputs.forse is not an input of the study; did you mean 'force'?"):
        assert needle in msg, msg


def test_save_writes_a_file_that_reads_back_and_refuses_a_bad_one(study, tmp_path):
    sc = InputScenario("hold", 2.0, np.array([0.0, 1.0, 1.0]), {"force": np.array([5.0, 5.0, -5.0])})
    p = save_input_scenario(sc, tmp_path / "hold.json", study.inputs)
    back = load_input_scenario(p, study.inputs)
    assert np.array_equal(back.inputs(study.inputs, 1e-3), sc.inputs(study.inputs, 1e-3))
    bad = InputScenario("hot", 2.0, np.array([0.0]), {"force": np.array([400.0])})
    with pytest.raises(ScenarioError, match="outside the input's range"):
        save_input_scenario(bad, tmp_path / "hot.json", study.inputs)
    assert not (tmp_path / "hot.json").exists()
