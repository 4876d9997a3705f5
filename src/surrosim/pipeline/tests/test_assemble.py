"""Tests of the assembled vehicle GSBM on a quick fitted study: file, protocol, road modes, accuracy."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from surrosim.errors import ModelFileError, ValidationError
from surrosim.gsbm import GSBM, load_gsbm
from surrosim.pipeline.assemble import (
    GSBM_FILE,
    ROAD_MODES,
    VehicleGSBM,
    assemble_vehicle,
    compare_to_reference,
    format_comparison,
    simulate_gsbm,
)
from surrosim.pipeline.fit import load_training
from surrosim.system import Model
from surrosim.vehicle import get_scenario
from surrosim.vehicle.model import OUTPUT_COLUMNS, PAPER_OUTPUTS
from surrosim.vehicle.road import ROAD_COLUMNS, RoadProfile
from surrosim.vehicle.scenario import DRIVER_COLUMNS

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def study(quick_study):
    return quick_study, quick_study / "models" / GSBM_FILE


@pytest.fixture(scope="module")
def accel_brake():
    return get_scenario("accel-brake")


def test_the_saved_cascade_follows_the_decomposition_and_reloads_exactly(study):
    root, path = study
    assert path == root / "models" / GSBM_FILE and path.is_file()
    g = load_gsbm(path)
    order = [s["name"] for s in load_training(root / "training" / "submodel_1.parquet").meta["decomposition"]["submodels"]]
    # each submodel's dynamic map, then its static maps (the handling block's accelerations, wheel speeds)
    names = [st.name for st in g.stages]
    assert names == ["submodel_1", "submodel_1+1", "submodel_1+2", "submodel_1+3",
                     "submodel_2", "submodel_2+1", "submodel_2+2", "submodel_3"]
    assert order == ["submodel_1", "submodel_2", "submodel_3"]
    # a submodel's later maps read its earlier maps' outputs of the same step
    assert set(g.stages[4].outputs) <= set(g.stages[5].inputs) and set(g.stages[5].outputs) <= set(g.stages[6].inputs)
    assert g.input_names == DRIVER_COLUMNS + ROAD_COLUMNS and g.envelope is not None
    assert g.dt == pytest.approx(1e-3)   # the data step: strided maps run interleaved
    assert {"longitudinal_velocity", "yaw_rate", "bounce", "roll", "pitch"} <= set(g.output_names)
    # torn columns are read from the previous step, coupled ones within it
    first = g.stages[0]
    assert "longitudinal_velocity" in first.torn and "powertrain.gear" in g.stages[1].outputs
    # a training scenario's external inputs, run through the file twice and step by step
    run = next(iter(load_training(root / "training" / "submodel_2.parquet").runs.values()))
    ext = {**next(iter(load_training(root / "training" / "submodel_1.parquet").runs.values())),
           **run, **next(iter(load_training(root / "training" / "submodel_3.parquet").runs.values()))}
    U = np.column_stack([ext[c] for c in g.input_names])
    initial = {c: 0.1 * k for k, c in enumerate(g.state_names)}
    a = g.simulate(U, initial=initial)
    b = load_gsbm(path).simulate(U, initial=initial)
    np.testing.assert_array_equal(a, b)
    g.reset(initial=initial)
    np.testing.assert_array_equal(np.vstack([g.step(u) for u in U]), a)
    assert np.all(np.isfinite(a))
    # submodels are staggered: after t0 no step runs the maps of two submodels (it bounds the slowest step)
    runs_at = {k: {st.name.split("+")[0] for st in g.stages
                   if st.step_map.stride > 1 and (k - st.phase) % st.step_map.stride == 0} for k in range(1, 60)}
    assert max(len(v) for v in runs_at.values()) == 1, runs_at
    assert len({st.phase for st in g.stages if st.step_map.stride > 1}) == 3


def test_reassigning_the_road_moves_the_compiled_lookup_too(study):
    root, _ = study
    sc = get_scenario("bump")
    m = VehicleGSBM(root, initial_speed=sc.initial_speed)   # built on the flat road
    flat = simulate_gsbm(m, "accel-brake")
    m.road = sc.road
    bumped = simulate_gsbm(m, sc)
    fresh = simulate_gsbm(VehicleGSBM(root, road=sc.road, initial_speed=sc.initial_speed), sc)
    np.testing.assert_array_equal(bumped["bounce"].to_numpy(), fresh["bounce"].to_numpy())
    assert np.abs(bumped["bounce"]).max() > 0.01 and np.abs(flat["bounce"]).max() < 0.01
    with pytest.raises(ValidationError, match="expected a RoadProfile"):
        m.road = "bumpy"


def test_vehicle_gsbm_meets_the_model_protocol_and_runs_a_bundled_scenario(study):
    root, _ = study
    m = VehicleGSBM(root, initial_speed=10.0)
    assert isinstance(m, Model)
    assert m.input_names == DRIVER_COLUMNS
    assert m.output_names[0] == "longitudinal_velocity" and m.output_names[-1] == "travelled_distance"
    assert [c for c in m.output_names if c in OUTPUT_COLUMNS] == [c for c in OUTPUT_COLUMNS if c in m.output_names]
    # reset starts from the reference cruising at that speed
    y0 = m.step(np.zeros(3))
    assert y0.shape == (1, len(m.output_names))
    assert y0[0, 0] == pytest.approx(10.0)
    # get_state / set_state continue exactly
    state = m.get_state()
    u = np.array([30.0, 0.0, 0.05])
    ahead = np.vstack([m.step(u) for _ in range(20)])
    m.set_state(state)
    np.testing.assert_array_equal(np.vstack([m.step(u) for _ in range(20)]), ahead)
    df = simulate_gsbm(root, "sine-steer")
    assert list(df.columns) == ["time", *m.output_names]
    assert len(df) == 10000 and np.all(np.isfinite(df.to_numpy()))
    assert df["travelled_distance"].iloc[-1] > 100.0  # ~60 km/h for 10 s


def test_fed_and_coupled_road_agree_on_a_flat_road(study, accel_brake):
    root, _ = study
    assert accel_brake.road.is_flat
    coupled = simulate_gsbm(root, accel_brake, road_mode="coupled")
    flat = RoadProfile.flat().lookup(np.zeros(len(coupled)))
    fed = simulate_gsbm(root, accel_brake, road_mode="fed", road_inputs=flat)
    np.testing.assert_array_equal(coupled.to_numpy(), fed.to_numpy())
    with pytest.raises(ValidationError, match="road_inputs"):
        simulate_gsbm(root, accel_brake, road_mode="fed")
    with pytest.raises(ValidationError, match="road_mode"):
        VehicleGSBM(root, road_mode="open")


def test_a_missing_model_tells_the_user_to_run_fit(study, tmp_path):
    root, _ = study
    shutil.copytree(root / "training", tmp_path / "training")
    (tmp_path / "models").mkdir()
    for name in ("submodel_1", "submodel_3"):
        shutil.copy(root / "models" / f"{name}.npz", tmp_path / "models")
    with pytest.raises(ModelFileError, match=r"submodel_2.*surrosim fit"):
        assemble_vehicle(tmp_path)
    with pytest.raises(ValidationError, match="surrosim sample"):
        assemble_vehicle(tmp_path / "empty")


def test_gsbm_beats_holding_the_last_value_on_an_unseen_scenario(study):
    root, path = study
    res = compare_to_reference(load_gsbm(path), ["bump"], outputs=PAPER_OUTPUTS)
    entry = res["bump"]

    def mean(mode: str, out: str) -> float:
        return next(p["mean_abs_pre"] for p in entry[mode] if p["output"] == out)

    for mode in ("coupled", "fed"):
        for out in ("bounce", "pitch"):
            assert mean(mode, out) < 0.6 * mean("hold", out), (mode, out)
        assert mean(mode, "yaw_rate") == 0.0          # a straight run stays straight
    assert "bump" in format_comparison(res)
    assert isinstance(load_gsbm(path), GSBM)


def test_a_straight_run_stays_exactly_straight(study):
    """The left-right symmetric maps: no steering, a symmetric road -> no yaw, roll or lateral acceleration."""
    root, _ = study
    df = simulate_gsbm(root, "accel-brake")
    for c in ("yaw_rate", "lateral_acceleration", "roll"):
        assert np.all(df[c].to_numpy() == 0.0), c
    assert df["longitudinal_velocity"].max() > 5.0


def test_a_run_outside_the_training_friction_is_reported_not_passed_off(study, accel_brake):
    """No map reads the road friction, so the GSBM's outputs cannot show it: the run must say so."""
    import dataclasses

    root, _ = study
    base = get_scenario("sine-steer")
    assert simulate_gsbm(root, base).attrs["outside_envelope"] == []   # the quick campaign covers it
    # the quick campaign brakes at most 200 N*m: accel-brake's 300 N*m stop is reported, from 14 s
    (brake,) = simulate_gsbm(root, accel_brake).attrs["outside_envelope"]
    assert brake.name == "brake_torque" and brake.high == 300.0 and brake.first == 14_000
    icy = RoadProfile(np.array([0.0, 1e4]), friction=np.array([0.5, 0.5]))
    sc = dataclasses.replace(base, road=icy)
    for mode in ROAD_MODES:
        m = VehicleGSBM(root, road_mode=mode)
        road = np.tile(icy.lookup(0.0), (sc.driver_inputs(m.dt).shape[0], 1)) if mode == "fed" else None
        found = simulate_gsbm(m, sc, road_mode=mode, road_inputs=road).attrs["outside_envelope"]
        assert [e.name for e in found] == ["road_friction"], (mode, found)
        assert found[0].low == found[0].high == 0.5 and found[0].first == 0


def test_simulate_several_scenarios_on_one_loaded_gsbm_equals_each_run_alone(quick_study, tmp_path):
    import pandas as pd
    from typer.testing import CliRunner

    from surrosim.cli import app
    from surrosim.vehicle import RoadProfile, Scenario, save_scenario

    runner = CliRunner()
    weave = save_scenario(Scenario(name="weave", duration=1.0, time=np.array([0.0, 0.5, 1.0]), throttle=np.full(3, 20.0),
                                   brake_torque=np.zeros(3), steering_wheel_angle_deg=np.array([0.0, 20.0, 0.0]),
                                   road=RoadProfile.flat(), initial_speed=12.0), tmp_path / "weave.json")
    runs = {}
    for order in (["bump", str(weave)], [str(weave), "bump"]):   # the second reuses the first's model: no carry-over
        out = tmp_path / f"runs-{len(runs)}"
        r = runner.invoke(app, ["simulate", *order, "--model", str(quick_study), "--out", str(out)])
        assert r.exit_code == 0, r.output
        runs[tuple(order)] = {p.stem: pd.read_csv(p) for p in out.iterdir()}
    for name, arg in (("bump", "bump"), ("weave", str(weave))):
        r = runner.invoke(app, ["simulate", arg, "--model", str(quick_study), "--out", str(tmp_path / f"{name}.csv")])
        assert r.exit_code == 0, r.output
        alone = pd.read_csv(tmp_path / f"{name}.csv")
        for got in runs.values():
            pd.testing.assert_frame_equal(got[name], alone)
