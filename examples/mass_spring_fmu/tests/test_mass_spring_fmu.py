"""The gemseo-fmu mass-spring pair as a study: init writes the committed study, the pair converges to the
monolithic FMU as the step shrinks, and a --quick build meets the acceptance on the held-out scenarios.

The FMUs are LGPL and not committed: the tests fetch the gemseo-fmu 3.1.1 wheel from the package
registry into the surrosim cache (``fetch_fmus.py``) and FAIL, with the reason, where it cannot
be obtained.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from surrosim.cli import app
from surrosim.errors import SurrosimError
from surrosim.study import Study, load_input_scenario
from surrosim.study.engine import reference_model
from surrosim.system import FMUSubsystem, System, SystemModel

HERE = Path(__file__).resolve().parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import fetch_fmus  # noqa: E402  (the example's own script)

PAIR = ("MassSpringSubSystem1.fmu", "MassSpringSubSystem2.fmu")
#: Held-out scenarios written 2026-12-22 with `surrosim scenarios --held-out study.toml --seed 3000001`,
#: before any fit that used them: init's four (held-out-1..4) had been looked at by two builds (README).
FRESH = [f"held-out-s3000001-{k}" for k in range(1, 5)]
INIT = ["init", "--fmu", PAIR[0], "--fmu", PAIR[1], "--name", "mass_spring_fmu", "--out", "study.toml"]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> Path:
    """A folder holding the three mass-spring FMUs, fetched from the wheel."""
    folder = tmp_path_factory.mktemp("mass_spring_fmus")
    try:
        fetch_fmus.fetch(folder)
    except SurrosimError as exc:
        pytest.fail(f"the mass-spring FMU example needs {exc}")
    return folder


@pytest.fixture(scope="module")
def initialised(fmus, tmp_path_factory, request) -> Path:
    """``surrosim init --fmu ... --out study.toml`` run in a fresh folder holding only the pair."""
    folder = tmp_path_factory.mktemp("mass_spring_fmu")
    for f in PAIR:
        shutil.copy(fmus / f, folder / f)
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(folder)
        r = CliRunner().invoke(app, INIT)
    assert r.exit_code == 0, r.output
    assert "4 held-out scenarios" in r.output
    return folder / "study.toml"


def test_init_writes_the_committed_study_and_held_out_scenarios(initialised):
    assert initialised.read_text(encoding="utf-8") == (HERE / "study.toml").read_text(encoding="utf-8")
    written = sorted(p.name for p in (initialised.parent / "validation").glob("*.json"))
    assert written == sorted(p.name for p in (HERE / "validation").glob("held-out-?.json")) == [
        "held-out-1.json", "held-out-2.json", "held-out-3.json", "held-out-4.json"]
    for name in written:
        assert json.loads((initialised.parent / "validation" / name).read_text(encoding="utf-8")) == \
            json.loads((HERE / "validation" / name).read_text(encoding="utf-8"))
    s = Study.from_toml(initialised)
    assert s.input_names == ("k1", "k2", "m1", "k3", "m2") and len(s.starts) == 4
    assert sorted((c.producer, c.consumer, c.port) for c in s.build_system().couplings) == [
        ("mass_spring_sub_system1", "mass_spring_sub_system2", "x1"),
        ("mass_spring_sub_system2", "mass_spring_sub_system1", "x2")]


def test_the_coupled_pair_converges_to_the_monolithic_fmu_as_the_step_shrinks(initialised, fmus):
    """Same constant inputs and start state (held-out-1) on the study's pair and on MassSpringSystem.fmu."""
    s = Study.from_toml(initialised)
    sc = load_input_scenario(initialised.parent / "validation" / "held-out-1.json", s.inputs, starts=s.starts)
    levels = dict(zip(s.input_names, sc.inputs(s.inputs, s.system.dt)[0].tolist(), strict=True))
    start = dict(sc.start)
    assert len(start) == 4
    mono_start = {f"mono.{k.partition('.')[2]}": v for k, v in start.items()}   # same variable names
    T_end, outs = 2.0, ("x1", "x2", "v1", "v2")

    def pair(dt):
        m = reference_model(s, dt)
        m.reset(start=start)
        rec = m.simulate(np.tile([levels[c] for c in m.input_names], (int(round(T_end / dt)) + 1, 1)))
        return np.column_stack([rec.signal(c)[:, 0] for c in outs])

    def mono(dt):
        m = SystemModel(System([FMUSubsystem(fmus / "MassSpringSystem.fmu", name="mono")], dt=dt))
        m.reset(start=mono_start)
        rec = m.simulate(np.tile([levels[c] for c in m.input_names], (int(round(T_end / dt)) + 1, 1)))
        return np.column_stack([rec.signal(c)[:, 0] for c in outs])

    fine = mono(1e-4)
    first = dict(zip(outs, fine[0].tolist(), strict=True))           # both start from the scenario's state
    assert first["x1"] == start["mass_spring_sub_system1._D_outputAlias_x1"]
    assert first["v2"] == start["mass_spring_sub_system2._D_outputAlias_v2"]
    assert np.abs(fine).max() > 0.5
    errors = {}
    for dt in (1e-2, 1e-3):
        y = pair(dt)
        # OpenModelica's co-simulation FMUs step by forward Euler at dt: with state-carried couplings the
        # pair takes the monolithic model's very steps at the same dt
        np.testing.assert_allclose(y, mono(dt), rtol=0, atol=1e-12)
        errors[dt] = float(np.abs(y - fine[::int(round(dt / 1e-4))]).max())
    assert errors[1e-3] < 0.2 * errors[1e-2], errors     # first order: about ten times smaller
    assert errors[1e-3] < 0.05, errors


@pytest.mark.slow
def test_a_quick_build_meets_the_acceptance_on_the_held_out_scenarios(initialised):
    """The bar: the study as init wrote it, ``surrosim build --quick``, then ``surrosim validate --json``,
    on init's four held-out scenarios and the four fresh ones (FRESH) written before the next fit."""
    for p in (HERE / "validation").glob("held-out-s*.json"):
        shutil.copy(p, initialised.parent / "validation" / p.name)
    root = initialised.parent / "runs" / "quick"
    r = CliRunner().invoke(app, ["build", str(initialised), "--quick", "--out", str(root), "--workers", "2"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["validate", str(root), "--json"])
    assert r.exit_code == 0, r.output
    val = json.loads(r.output)
    assert sorted(val["scenarios"]) == ["held-out-1", "held-out-2", "held-out-3", "held-out-4", *FRESH]
    for name, sc in val["scenarios"].items():
        for o, res in sc["outputs"].items():
            assert res["max_abs_pre"] <= 20.0 and res["mean_abs_pre"] <= 10.0, (name, o, res)
    assert val["free_run"]["accepted"] and val["free_run"]["recipe"]["kinds"]["k1"] == ["constant"]
    assert "skipped" in val["resting"]            # an undamped oscillator is never at rest
    assert val["accepted"] is True
    fit = json.loads((root / "fit.json").read_text(encoding="utf-8"))
    fed = sorted(c for s in fit["submodels"].values() for c in s["maps"][0]["outputs"])
    assert fed == ["v1", "v2", "x1", "x2"]        # each FMU's state, through the outputs it computes from it
    # the build on its own: a held-out scenario's start values reach the GSBM and the reference
    held = initialised.parent / "validation" / "held-out-1.json"
    for model, out in (("--model", root), ("--study", root)):
        r = CliRunner().invoke(app, ["simulate", str(held), model, str(out), "--out", str(root / f"{model[2:]}.csv")])
        assert r.exit_code == 0, r.output
    import pandas as pd

    g, ref = pd.read_csv(root / "model.csv"), pd.read_csv(root / "study.csv")
    start = json.loads(held.read_text(encoding="utf-8"))["start"]
    assert list(g.columns) == list(ref.columns)
    np.testing.assert_allclose(g.iloc[0][["x1", "v1", "x2", "v2"]], ref.iloc[0][["x1", "v1", "x2", "v2"]], atol=1e-12)
    assert abs(ref["x1"].iloc[0] - start["mass_spring_sub_system1._D_outputAlias_x1"]) < 1e-9
    # and out again as an FMU FMPy validates
    r = CliRunner().invoke(app, ["export-fmu", str(root), "--out", str(root / "gsbm.fmu")])
    assert r.exit_code == 0, r.output
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(root / "gsbm.fmu")) == []
