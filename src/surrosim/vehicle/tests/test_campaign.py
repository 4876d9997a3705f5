"""Training campaign (paper 5.3): reproducible from its seed, covers the recipes, kept apart from validation."""

import dataclasses

import numpy as np
import pytest

from surrosim.errors import ScenarioError
from surrosim.vehicle import VALIDATION_SEEDS, VehicleModel, build_scenario, save_scenario
from surrosim.vehicle.campaign import (
    BRAKE_LEVELS,
    SINE_SPEEDS_KMH,
    STEP_SPEEDS_KMH,
    TABLE2_RANGES,
    VALIDATION_DURATIONS,
    check_separation,
    scenario_seed,
    training_campaign,
)
from surrosim.vehicle.scenario import load_scenario


def factory():
    return VehicleModel(False)


@pytest.fixture(scope="module")
def short():
    return training_campaign(n_random=2, n_design=6, duration=2.0, seed=7, model_factory=factory)


def test_campaign_is_reproducible_from_its_seed(short):
    again = training_campaign(n_random=2, n_design=6, duration=2.0, seed=7, model_factory=factory)
    assert [s.name for s in again] == [s.name for s in short]
    assert all(a == b for a, b in zip(again, short, strict=True))
    other = training_campaign(n_random=2, n_design=6, duration=2.0, seed=8, model_factory=factory)
    assert any(a != b for a, b in zip(other, short, strict=True))


def test_campaign_covers_the_paper_recipes(short):
    by = {s.name: s for s in short}
    for kmh in SINE_SPEEDS_KMH:
        sc = by[f"sine-{kmh:g}kmh"]
        assert sc.initial_speed == pytest.approx(kmh / 3.6)
        assert np.ptp(sc.steering_wheel_angle_deg) > 0
    for kmh, amp in STEP_SPEEDS_KMH.items():
        sc = by[f"step-steer-{kmh:g}kmh"]
        assert sc.initial_speed == pytest.approx(kmh / 3.6)
        assert sc.steering_wheel_angle_deg[-1] == pytest.approx(amp) and sc.steering_wheel_angle_deg[0] == 0
    for level, torque in BRAKE_LEVELS.items():
        assert by[f"brake-{level}"].brake_torque.max() == torque
    bumps = [s for s in short if s.name.startswith("bump-")]
    assert len(bumps) == 3 and all(0 <= s.initial_speed <= 40 / 3.6 and s.road.height_left.max() + s.road.height_right.max() > 0
                                   for s in bumps)
    assert any(s.road.grade.max() > 0 for s in short) and any(s.road.grade.min() < 0 for s in short)
    design = [s for s in short if s.name.startswith("design-")]
    speeds = np.array([s.initial_speed * 3.6 for s in design])
    lo, hi, _ = TABLE2_RANGES["speed"]
    assert len(design) == 6 and speeds.min() >= lo and speeds.max() <= hi
    strata = np.floor((speeds - lo) / (hi - lo) * 6).astype(int)    # Latin hypercube: one point per stratum
    assert sorted(strata) == list(range(6))


def test_scenarios_are_replayable_scenario_files(short, tmp_path):
    for sc in short[:3]:
        assert load_scenario(save_scenario(sc, tmp_path / f"{sc.name}.json")).name == sc.name


def test_seeds_are_disjoint_from_validation(short):
    seeds = [scenario_seed(s) for s in short if scenario_seed(s) is not None]
    assert seeds and not set(seeds) & VALIDATION_SEEDS
    with pytest.raises(ScenarioError, match="reserved for validation"):
        training_campaign(seed=next(iter(VALIDATION_SEEDS)), quick=True, model_factory=factory)


def test_separation_refuses_a_validation_seed(short):
    bad = dataclasses.replace(short[0], description=f"random run (seed {next(iter(VALIDATION_SEEDS))})")
    with pytest.raises(ScenarioError, match="validation seed"):
        check_separation([bad], validation=[])
    with pytest.raises(ScenarioError, match="validation seed"):
        check_separation(short, seeds=list(VALIDATION_SEEDS), validation=[])


def test_separation_refuses_a_copied_validation_scenario(short):
    ref = build_scenario("bump", factory)
    copy = dataclasses.replace(ref, name="my-training-bump", description="")
    with pytest.raises(ScenarioError, match="'my-training-bump' has the driver inputs of validation scenario 'bump'"):
        check_separation([*short, copy], model_factory=factory)
    check_separation(short, validation=[ref])     # the campaign itself passes


@pytest.mark.slow
def test_validation_durations_match_the_bundled_scenarios():
    for name, duration in VALIDATION_DURATIONS.items():
        assert build_scenario(name, factory).duration == duration


def test_campaign_starts_from_standstill_on_steep_grades_and_reaches_34_m_s(short):
    """The validation runs start from rest on +-10 deg and reach 34 m/s: the campaign covers that."""
    by_name = {s.name: s for s in short}
    for name in ("launch-15", "launch-up-10deg", "launch-down-10deg", "launch-stop"):
        assert by_name[name].initial_speed == 0.0
    assert np.degrees(by_name["launch-up-10deg"].road.grade.max()) == pytest.approx(10.0)
    assert np.degrees(by_name["launch-down-10deg"].road.grade.min()) == pytest.approx(-10.0)
    assert by_name["cruise-34"].initial_speed == 34.0
    assert any(s.name == "grade-down-10deg" for s in short)
    # the hill starts stand on their grade at t0 (under both axles) and open the throttle
    from surrosim.vehicle.campaign import HILL_STARTS
    for name, (deg, peak) in HILL_STARTS.items():
        sc = by_name[name]
        assert sc.initial_speed == 0.0
        np.testing.assert_allclose(np.degrees(np.interp([-3.0, -1.3, 0.0, 50.0], sc.road.distance, sc.road.grade)), deg)
        assert sc.throttle[0] == 0.0 and max(sc.throttle) == peak
