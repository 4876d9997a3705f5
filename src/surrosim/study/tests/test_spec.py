"""study.toml: the valid file loads into frozen specs; every mistake is named, all at once."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from surrosim.errors import StudyError
from surrosim.study import Study

TOY = Path(__file__).parent / "toy"


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "study.toml"
    p.write_text(text, encoding="utf-8")
    for f in ("toy_model.py", "ramps.json"):
        (tmp_path / f).write_text((TOY / f).read_text(encoding="utf-8"), encoding="utf-8")
    return p


def _toy_text() -> str:
    return (TOY / "study.toml").read_text(encoding="utf-8")


def test_the_toy_study_loads_into_frozen_specs(toy_file):
    s = Study.from_toml(toy_file)
    assert s.name == "toy"
    assert s.input_names == ("force",)
    assert s.inputs[0].low == -40.0 and s.inputs[0].high == 40.0 and s.inputs[0].rate_limit == 400.0
    assert s.output_names == ("position", "measured", "spring_force")
    assert s.floors["spring_force"] == 5.0
    assert s.campaign.runs == 12 and s.campaign.quick_runs == 6
    assert [p.name for p in s.validation.scenarios] == ["ramps.json"]
    assert s.system.dt == 1e-3
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "other"   # type: ignore[misc]
    system = s.build_system()
    assert [p.name for p in system.external_inputs] == ["force"]
    assert {x.name for x in system.subsystems} == {"cart", "spring", "sensor"}


def test_fit_families_take_every_registered_family_and_default_to_the_five_cheap_first(tmp_path):
    text = _toy_text()
    assert 'families = ["Polynomial", "ANN"]\n' in text
    every = Study.from_toml(_write(tmp_path, text.replace(
        'families = ["Polynomial", "ANN"]', 'families = ["Tree", "Polynomial", "Kriging", "RBF", "MARS", "ANN"]')))
    assert every.fit.families == ("Tree", "Polynomial", "Kriging", "RBF", "MARS", "ANN")
    default = Study.from_toml(_write(tmp_path, text.replace('families = ["Polynomial", "ANN"]\n', "")))
    assert default.fit.families == ("Polynomial", "MARS", "ANN", "RBF", "Kriging")


def test_five_mistakes_make_one_error_listing_all_five(tmp_path):
    text = _toy_text()
    text = text.replace("[campaign]\n", "[campaign]\nsed = 3\n")                    # 1 unknown key
    text = text.replace("range = [-40.0, 40.0]", "range = [40.0, -40.0]")            # 2 reversed range
    text = text.replace("free_run_seed = 99", "free_run_seed = 0")                   # 3 a training seed
    text = text.replace("[outputs.spring_force]", "[outputs.spring_forse]")          # 4 no such output
    text = text.replace("[fit]\n", "[fit]\nfamilies = [\"Polynomial\", \"Krigin\"]\n").replace(
        'families = ["Polynomial", "ANN"]\n', "")                                        # 5 unknown family
    p = _write(tmp_path, text)
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    assert len(e.value.problems) == 5, msg
    assert str(p) in msg and "5 problems" in msg
    assert "campaign.sed: unknown key; did you mean 'seed'?" in msg
    assert "inputs.force.range: [40, -40] is reversed" in msg
    assert "validation.free_run_seed: 0 is a training seed (campaign.seed = 0 and its coverage rounds up to 2)" in msg
    assert "outputs.spring_forse: is not a signal of the system; did you mean 'spring_force'?" in msg
    assert "fit.families: 'Krigin' is not one of" in msg and "did you mean 'Kriging'?" in msg


def test_system_checks_unconnected_input_unit_and_range(tmp_path):
    text = _toy_text().replace('[inputs.force]\nunit = "N"\nrange = [-40.0, 40.0]',
                               '[inputs.forc]\nunit = "kN"\nrange = [-400.0, 40.0]')
    with pytest.raises(StudyError) as e:
        Study.from_toml(_write(tmp_path, text))
    msg = str(e.value)
    assert "external input 'force' (N) of the system is not declared: add [inputs.force]" in msg
    assert "inputs.forc: is not an external input of the system; did you mean 'force'?" in msg


def test_unit_and_port_range_mismatch(tmp_path):
    text = _toy_text().replace('unit = "N"\nrange = [-40.0, 40.0]', 'unit = "kN"\nrange = [-400.0, 40.0]')
    with pytest.raises(StudyError) as e:
        Study.from_toml(_write(tmp_path, text))
    msg = str(e.value)
    assert "inputs.force.unit: 'kN' does not match the port's unit 'N'" in msg
    assert "inputs.force.range: [-400, 40] reaches outside the port's range [-50, 50] N" in msg


@pytest.mark.parametrize("factory, expected", [
    ("no_such_module:make_system", "cannot be imported"),
    ("toy_model:no_such_function", "has no function 'no_such_function'"),
    ("toy_model:not_a_system", "returned ndarray, expected a surrosim.system.System"),
    ("toy model", "must be 'package.module:function'"),
])
def test_a_bad_factory_is_named(tmp_path, factory, expected):
    text = _toy_text().replace('factory = "toy_model:make_system"', f'factory = "{factory}"')
    with pytest.raises(StudyError) as e:
        Study.from_toml(_write(tmp_path, text))
    assert "system.factory" in str(e.value) and expected in str(e.value)


def test_files_and_structure_are_checked(tmp_path):
    p = tmp_path / "study.toml"
    p.write_text("format = 'surrosim-study'\nversion = 1\nname = 'x'\n[system\n", encoding="utf-8")
    with pytest.raises(StudyError, match="is not valid TOML"):
        Study.from_toml(p)
    with pytest.raises(StudyError, match="cannot read the study file"):
        Study.from_toml(tmp_path / "missing.toml")
    p.write_text("format = 'surrosim-study'\nversion = 2\nname = 'a b'\n", encoding="utf-8")
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    for needle in ("version: 2 must be 1", "name: 'a b' must be", "system: missing table", "inputs: missing",
                   "outputs: missing"):
        assert needle in msg


def test_overrides_need_a_reason_and_known_members(tmp_path):
    text = _toy_text() + '\n[[overrides]]\nsubmodel = ["cart", "sprung"]\nstride = 5\n'
    with pytest.raises(StudyError) as e:
        Study.from_toml(_write(tmp_path, text))
    msg = str(e.value)
    assert "overrides[0].reason: missing" in msg
    assert "overrides[0].submodel: 'sprung' is not a subsystem; did you mean 'spring'?" in msg
    ok = _toy_text() + '\n[[overrides]]\nsubmodel = ["spring", "cart"]\nstride = 5\nreason = "tuned by hand"\n'
    s = Study.from_toml(_write(tmp_path, ok))
    o = s.override_for(("cart", "spring"))
    assert o is not None and o.stride == 5 and o.reason == "tuned by hand"


def test_params_file_reaches_the_factory(tmp_path):
    text = _toy_text().replace('dt = 0.001\n\n[decomposition]', 'dt = 0.001\nparams = "p.json"\n\n[decomposition]')
    p = _write(tmp_path, text)
    with pytest.raises(StudyError, match="system.params: 'p.json' is not a file"):
        Study.from_toml(p)
    (tmp_path / "p.json").write_text('{"mass": 7.5}', encoding="utf-8")
    s = Study.from_toml(p)
    assert s.system.params == (tmp_path / "p.json").resolve()
    cart = next(x for x in s.build_system().subsystems if x.name == "cart")
    assert cart.params.mass == 7.5


def test_params_argument_replaces_the_files_params(tmp_path):
    p = _write(tmp_path, _toy_text())
    (tmp_path / "heavy.json").write_text('{"mass": 9.0}', encoding="utf-8")
    s = Study.from_toml(p, params=tmp_path / "heavy.json")
    assert next(x for x in s.build_system().subsystems if x.name == "cart").params.mass == 9.0
    from surrosim.study.engine import reference_model

    assert reference_model(s).system.subsystem("cart").params.mass == 9.0   # what sampling workers build too
    with pytest.raises(StudyError, match="--params 'nope.json' is not a file"):
        Study.from_toml(p, params="nope.json")


def test_the_toy_reference_mixes_compiled_and_plain_python_subsystems(toy_file):
    from surrosim.study.engine import reference_model

    m = reference_model(Study.from_toml(toy_file))
    assert not m.compiled                                   # the plain-Python sensor: interpreted step
    assert {s.name: s.compiled for s in m.system.subsystems} == {"cart": True, "spring": True, "sensor": False}


def test_an_external_input_is_not_a_judged_output_and_coverage_seeds_are_training_seeds(tmp_path):
    text = _toy_text().replace("[outputs.position]", "[outputs.force]\nfloor = 1.0\n\n[outputs.position]")
    text = text.replace("free_run_seed = 99", "free_run_seed = 2")
    with pytest.raises(StudyError) as e:
        Study.from_toml(_write(tmp_path, text))
    msg = str(e.value)
    assert "outputs.force: is an external input of the system, not an output a GSBM computes" in msg
    assert "validation.free_run_seed: 2 is a training seed" in msg


def test_a_factory_may_import_its_siblings_when_called(tmp_path):
    p = _write(tmp_path, _toy_text().replace('factory = "toy_model:make_system"', 'factory = "lazy_model:make"'))
    (tmp_path / "lazy_model.py").write_text("def make(params=None):\n    import toy_model\n    return toy_model.make_system()\n",
                                            encoding="utf-8")
    s = Study.from_toml(p)
    assert {x.name for x in s.build_system().subsystems} == {"cart", "spring", "sensor"}
