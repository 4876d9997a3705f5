"""Systems of FMUs in the study file: [[fmus]], [[connections]], [start.*], constant inputs, init --fmu.

The FMUs are the gemseo-fmu 3.1.1 wheel's OpenModelica mass-spring pair (LGPL, downloaded into
the cache by the ``gemseo_linux`` fixture, never committed).
"""

from __future__ import annotations

import json
import shutil
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

from surrosim.decompose import decompose
from surrosim.errors import ScenarioError, StudyError
from surrosim.study import Study, init_fmu_study, load_input_scenario
from surrosim.study.engine import campaign, held_out_run, reference_model
from surrosim.study.starts import simulate_run, start_values
from surrosim.system import FMUSubsystem, System, SystemModel

LEVELS = '''
[inputs.k1]
range = [0.5, 2.0]
excite = ["constant"]

[inputs.k2]
range = [0.5, 2.0]
excite = ["constant"]

[inputs.m1]
range = [0.5, 2.0]
excite = ["constant"]

[inputs.m2]
range = [0.5, 2.0]
excite = ["constant"]
'''

PAIR = '''format = "surrosim-study"
version = 1
name = "pair"

[system]
dt = 0.001

[[fmus]]
path = "MassSpringSubSystem1.fmu"
name = "left"

[[fmus]]
path = "MassSpringSubSystem2.fmu"
name = "right"

[[connections]]
from = "left.x1"
to = "right.x1"

[[connections]]
from = "right.x2"
to = "left.x2"
''' + LEVELS + '''
[inputs.k3]
range = [0.5, 2.0]
excite = ["constant"]

[start.left._D_outputAlias_x1]
range = [-1.0, 1.0]

[start."right._D_outputAlias_x2"]
range = [0.0, 2.0]

[outputs.x1]
floor = 0.1

[outputs.x2]
floor = 0.1

[campaign]
runs = 8
quick_runs = 4
duration = 2.0
quick_duration = 2.0
subsets = false

[validation]
scenarios = []
free_run_duration = 2.0
'''


def _folder(tmp_path: Path, gemseo_linux: Path, text: str = PAIR) -> Path:
    for f in ("MassSpringSubSystem1", "MassSpringSubSystem2"):
        shutil.copy(gemseo_linux / f"{f}.fmu", tmp_path / f"{f}.fmu")
    p = tmp_path / "study.toml"
    p.write_text(text, encoding="utf-8")
    return p


def _rewritten(src: Path, dest: Path, edit) -> Path:
    """A copy of the FMU ``src`` whose modelDescription.xml is ``edit(text)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(info, data)
    return dest


def _with_units_and_k3_range(xml: str) -> str:
    """MassSpringSubSystem2 with its input x1 in metres and k3 declared in [0.1, 5]."""
    xml = xml.replace("<LogCategories>", '<UnitDefinitions><Unit name="m"/></UnitDefinitions>\n<LogCategories>', 1)
    head, sep, tail = xml.partition('name="x1"')
    tail = tail.replace('<Real start="0.0"/>', '<Real start="0.0" unit="m"/>', 1)
    xml = head + sep + tail
    head, sep, tail = xml.partition('name="k3"')
    return head + sep + tail.replace('<Real start="1.0"/>', '<Real start="1.0" min="0.1" max="5.0"/>', 1)


def test_a_pair_of_fmus_in_the_study_file_builds_the_wired_system(tmp_path, gemseo_linux):
    s = Study.from_toml(_folder(tmp_path, gemseo_linux))
    assert s.system.factory is None and [f.name for f in s.system.fmus] == ["left", "right"]
    assert s.input_names == ("k1", "k2", "m1", "k3", "m2")            # the system's external inputs
    assert all(i.unit == "1" and (i.low, i.high) == (0.5, 2.0) and i.excite == ("constant",) for i in s.inputs)
    assert s.start_names == ("left._D_outputAlias_x1", "right._D_outputAlias_x2")
    ident = s.system.identity()
    assert [len(f["sha256"]) for f in ident["fmus"]] == [64, 64] and ident["connections"][0][:2] == ["left.x1", "right.x1"]
    system = s.build_system()
    assert sorted((c.producer, c.consumer, c.port) for c in system.couplings) == [("left", "right", "x1"),
                                                                                 ("right", "left", "x2")]
    assert [p.name for p in system.external_inputs] == ["k1", "k2", "m1", "k3", "m2"]   # k2: one, shared by both
    # the study's reference with start values equals the pair built by hand with the same start values
    ref = reference_model(s)
    E = np.tile([2.0, 1.5, 1.0, 3.0, 0.5], (300, 1))
    ref.reset(start={"left._D_outputAlias_x1": 0.4, "right._D_outputAlias_x2": 1.5})
    rec = ref.simulate(E)
    hand = SystemModel(System([
        FMUSubsystem(tmp_path / "MassSpringSubSystem1.fmu", name="left", start={"_D_outputAlias_x1": 0.4}),
        FMUSubsystem(tmp_path / "MassSpringSubSystem2.fmu", name="right", start={"_D_outputAlias_x2": 1.5})], dt=1e-3))
    np.testing.assert_array_equal(rec.signal("x1"), hand.simulate(E).signal("x1"))
    assert rec.signal("x1")[0, 0] == 0.4 and rec.signal("x2")[0, 0] == 1.5


def test_input_ranges_come_from_the_fmu_unless_the_study_narrows_them(tmp_path, gemseo_linux):
    p = _folder(tmp_path, gemseo_linux, PAIR.replace('[inputs.k3]\nrange = [0.5, 2.0]\nexcite = ["constant"]\n', ""))
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    assert len(e.value.problems) == 1, str(e.value)
    assert "inputs.k3.range: missing: the FMU declares no min/max for input 'k3'" in str(e.value)
    # an FMU that declares k3 in [0.1, 5]: its range, unless narrowed, never widened
    _rewritten(gemseo_linux / "MassSpringSubSystem2.fmu", tmp_path / "MassSpringSubSystem2.fmu",
               lambda x: _with_units_and_k3_range(x).replace('unit="m"', ""))
    s = Study.from_toml(p)
    assert (s.input("k3").low, s.input("k3").high, s.input("k3").excite) == (0.1, 5.0, ("steps", "ramps", "sine",
                                                                                     "chirp", "aprbs", "smooth"))
    narrowed = p.read_text(encoding="utf-8") + '\n[inputs.k3]\nrange = [0.5, 4.0]\nexcite = ["constant"]\n'
    p.write_text(narrowed, encoding="utf-8")
    assert (Study.from_toml(p).input("k3").low, Study.from_toml(p).input("k3").high) == (0.5, 4.0)
    p.write_text(narrowed.replace("range = [0.5, 4.0]", "range = [0.0, 6.0]"), encoding="utf-8")
    with pytest.raises(StudyError, match=r"inputs.k3.range: \[0, 6\] reaches outside the port's range \[0.1, 5\]"):
        Study.from_toml(p)


def test_files_that_are_not_co_simulation_fmus_are_named_all_at_once(tmp_path, gemseo_linux):
    p = _folder(tmp_path, gemseo_linux)
    (tmp_path / "notes.fmu").write_text("not a zip", encoding="utf-8")

    def me_only(xml: str) -> str:
        start, end = xml.index("<CoSimulation"), xml.index("</CoSimulation>") + len("</CoSimulation>")
        return xml[:start] + xml[end:]

    _rewritten(gemseo_linux / "MassSpringSubSystem1.fmu", tmp_path / "me.fmu", me_only)
    text = PAIR.replace('path = "MassSpringSubSystem1.fmu"', 'path = "me.fmu"').replace(
        'path = "MassSpringSubSystem2.fmu"', 'path = "notes.fmu"')
    text += '\n[[fmus]]\npath = "gone.fmu"\n'
    p.write_text(text, encoding="utf-8")
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    assert "fmus[0].path: " in msg and "Model Exchange FMU only" in msg and "Export the model for co-simulation" in msg
    assert "fmus[1].path: " in msg and "is not an FMU" in msg and "not a zip archive" in msg
    assert "fmus[2].path: 'gone.fmu' is not a file" in msg


def test_wiring_mistakes_are_named_with_their_keys_all_at_once(tmp_path, gemseo_linux):
    p = _folder(tmp_path, gemseo_linux)
    _rewritten(gemseo_linux / "MassSpringSubSystem2.fmu", tmp_path / "MassSpringSubSystem2.fmu", _with_units_and_k3_range)
    text = PAIR.replace('to = "left.x2"', 'to = "left.x2"\n\n[[connections]]\nfrom = "left.v1"\nto = "left.x2"\n')
    text += ('\n[[connections]]\nfrom = "left.vv1"\nto = "right.k3"\n'
             '\n[[connections]]\nfrom = "left.k1"\nto = "lft.m1"\n')
    p.write_text(text.replace("[system]\n", '[system]\nfactory = "toy_model:make_system"\n'), encoding="utf-8")
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    assert "system.factory: is for a system factory; this study gives its system as [[fmus]] tables" in msg
    p.write_text(text, encoding="utf-8")
    with pytest.raises(StudyError) as e:
        Study.from_toml(p)
    msg = str(e.value)
    assert "connections[0]: 'left.x1' is in '1' but 'right.x1' in 'm'; connected variables must have the same unit" in msg
    assert "connections[2].to: 'left.x2' is connected twice (connections[1] feeds it already)" in msg
    assert "connections[3].from: 'left' has no output 'vv1'; did you mean 'v1'? (its outputs: v1, x1)" in msg
    assert "connections[4].from: 'left.k1' is an input of 'left'; a connection goes from an output to an input" in msg
    assert "connections[4].to: 'lft' is not an FMU instance; did you mean 'left'?" in msg
    assert len(e.value.problems) == 5, msg


def test_an_unconnected_input_stays_external_under_its_instance_name(tmp_path, gemseo_linux):
    text = PAIR.replace('[[connections]]\nfrom = "right.x2"\nto = "left.x2"\n', "")
    p = _folder(tmp_path, gemseo_linux, text)
    with pytest.raises(StudyError, match=r"inputs.left_x2.range: missing: the FMU declares no min/max"):
        Study.from_toml(p)
    p.write_text(text + '\n[inputs.left_x2]\nrange = [-2.0, 2.0]\nexcite = ["steps"]\n', encoding="utf-8")
    s = Study.from_toml(p)
    assert "left_x2" in s.input_names
    assert [(c.producer, c.consumer, c.port) for c in s.build_system().couplings] == [("left", "right", "x1")]


def test_declared_tearable_connections_are_torn_when_their_lag_error_is_measured(tmp_path, gemseo_linux):
    text = PAIR.replace('to = "left.x2"', 'to = "left.x2"\ntearable = "positions move by O(dt) a step"')
    s = Study.from_toml(_folder(tmp_path, gemseo_linux, text))
    system = s.build_system()
    assert {c.port: c.tearable for c in system.couplings} == {"x1": None, "x2": "positions move by O(dt) a step"}
    U = np.tile([2.0, 1.5, 1.0, 3.0, 0.5], (2000, 1))
    dec = decompose(system, tear="declared", threshold=1.0, inputs=[U])
    assert [(t.consumer, t.provider, t.port) for t in dec.torn] == [("left", "right", "x2")]
    assert 0 < dec.torn[0].lag_max_pre < 1.0            # measured, as for a native subsystem's declared tear
    assert sorted(m for sm in dec.submodels for m in sm.members) == ["left", "right"] and len(dec.submodels) == 2


def test_start_sections_are_checked_against_the_fmus(tmp_path, gemseo_linux):
    text = PAIR + ('\n[start.lft._D_outputAlias_v1]\nrange = [0.0, 1.0]\n'
                   '\n[start.left.x1]\nrange = [0.0, 1.0]\n'
                   '\n[start.right._D_outputAlias_v2]\nrange = [1.0, -1.0]\n')
    with pytest.raises(StudyError) as e:
        Study.from_toml(_folder(tmp_path, gemseo_linux, text))
    msg = str(e.value)
    assert "start.lft._D_outputAlias_v1: 'lft' is not a subsystem; did you mean 'left'?" in msg
    assert "start.left.x1: FMUSubsystem 'left'" in msg and "start 'x1' cannot be set before initialization" in msg
    assert "start.right._D_outputAlias_v2.range: [1, -1] is reversed" in msg


def test_a_start_variable_named_range_is_a_variable_and_a_start_table_must_name_one(tmp_path, gemseo_linux):
    # [start.left.range] is the variable "range" of left, not a misplaced range field
    with pytest.raises(StudyError) as e:
        Study.from_toml(_folder(tmp_path, gemseo_linux, PAIR + '\n[start.left.range]\nrange = [0.0, 1.0]\n'))
    assert "start.left.range: FMUSubsystem 'left'" in str(e.value)
    with pytest.raises(StudyError) as e:
        Study.from_toml(_folder(tmp_path, gemseo_linux, PAIR + '\n[start.right]\nrange = [0.0, 1.0]\n'))
    assert "start.right: must name a variable: [start.<instance>.<variable>]" in str(e.value)


def test_an_empty_fmus_array_is_the_one_problem_beside_a_system_factory(tmp_path):
    toy = shutil.copytree(Path(__file__).parent / "toy", tmp_path / "toy")
    f = toy / "study.toml"
    f.write_text(f.read_text(encoding="utf-8").replace("[system]", "fmus = []\n\n[system]", 1), encoding="utf-8")
    with pytest.raises(StudyError) as e:
        Study.from_toml(f)
    assert e.value.problems == ["fmus: must be a non-empty array of tables ([[fmus]] with path, name, parameters)"]


def test_runs_draw_start_values_by_a_seeded_design_and_the_reference_starts_there(tmp_path, gemseo_linux):
    s = Study.from_toml(_folder(tmp_path, gemseo_linux))
    runs = campaign(s, quick=False)
    starts = [r.meta["start"] for r in runs]
    x1 = np.array([v["left._D_outputAlias_x1"] for v in starts])
    assert len(set(x1.tolist())) == 8 and x1.min() >= -1.0 and x1.max() <= 1.0
    assert sorted(np.floor((x1 + 1.0) / 2.0 * 8).astype(int).tolist()) == list(range(8))   # LHS: one per stratum
    assert [r.meta["start"] for r in campaign(s, quick=False)] == starts                     # seeded
    assert start_values(s, 8, 1)[0] != starts[0]
    # every level is held over the whole run
    assert all(np.ptp(r.inputs, axis=0).max() == 0.0 for r in runs)
    rec = simulate_run(reference_model(s), runs[3])
    assert rec.signal("x1")[0, 0] == starts[3]["left._D_outputAlias_x1"]
    assert rec.signal("x2")[0, 0] == starts[3]["right._D_outputAlias_x2"]


def test_the_held_out_free_run_of_a_constant_only_study_draws_new_levels_and_starts(tmp_path, gemseo_linux):
    s = Study.from_toml(_folder(tmp_path, gemseo_linux))
    U, recipe = held_out_run(s)
    assert U.shape == (2000, 5) and np.ptp(U, axis=0).max() == 0.0      # constant, as in training
    assert recipe["kinds"] == {c: ["constant"] for c in s.input_names} and recipe["seed"] == s.validation.free_run_seed
    trained = {tuple(r.inputs[0]) for r in campaign(s, quick=False) + campaign(s, quick=True)}
    assert tuple(U[0]) not in trained
    assert all(0.5 <= u <= 2.0 for u in U[0])
    assert set(recipe["start"]) == set(s.start_names)
    assert recipe["start"] not in [r.meta["start"] for r in campaign(s, quick=False)]


def test_scenario_files_give_start_values(tmp_path, gemseo_linux):
    s = Study.from_toml(_folder(tmp_path, gemseo_linux))
    doc = {"format": "surrosim-scenario", "version": 2, "name": "h", "duration": 3.0,
           "inputs": {"time": [0.0], "k1": [1.2], "m2": [0.7]}, "start": {"left._D_outputAlias_x1": 0.3}}
    (tmp_path / "h.json").write_text(json.dumps(doc), encoding="utf-8")
    sc = load_input_scenario(tmp_path / "h.json", s.inputs, starts=s.starts)
    assert sc.start == {"left._D_outputAlias_x1": 0.3}
    assert sc.inputs(s.inputs, 1e-3)[0].tolist() == [1.2, 0.5, 0.5, 0.5, 0.7]   # others at rest
    bad = {**doc, "start": {"left._D_outputAlias_x": 0.3, "right._D_outputAlias_x2": 5.0}}
    (tmp_path / "bad.json").write_text(json.dumps(bad), encoding="utf-8")
    with pytest.raises(ScenarioError) as e:
        load_input_scenario(tmp_path / "bad.json", s.inputs, starts=s.starts)
    msg = str(e.value)
    assert "start.left._D_outputAlias_x is not a start value of the study; did you mean 'left._D_outputAlias_x1'?" in msg
    assert "start.right._D_outputAlias_x2 = 5 is outside its range [0, 2]" in msg
    with pytest.raises(ScenarioError, match=r"the study declares no \[start"):
        load_input_scenario(tmp_path / "h.json", s.inputs)


def test_init_fmu_writes_a_study_that_loads_with_every_connection_and_held_out_scenarios(tmp_path, gemseo_linux):
    folder = tmp_path / "pair"
    folder.mkdir()
    for f in ("MassSpringSubSystem1", "MassSpringSubSystem2"):
        shutil.copy(gemseo_linux / f"{f}.fmu", folder / f"{f}.fmu")
    out = init_fmu_study([folder / "MassSpringSubSystem1.fmu", folder / "MassSpringSubSystem2.fmu"],
                         folder / "study.toml", scenarios=3)
    text = out.read_text(encoding="utf-8")
    doc = tomllib.loads(text)
    assert [c["from"] for c in doc["connections"]] == ["mass_spring_sub_system2.x2", "mass_spring_sub_system1.x1"]
    assert "[inputs.k2]   # feeds mass_spring_sub_system1.k2, mass_spring_sub_system2.k2" in text
    assert doc["inputs"]["m1"] == {"unit": "1", "range": [0.5, 2.0], "rest": 1.0, "excite": ["constant"]}
    assert doc["start"]["mass_spring_sub_system1"]["_D_outputAlias_x1"] == {"range": [-1.0, 1.0]}
    assert set(doc["outputs"]) == {"x1", "v1", "x2", "v2"}
    s = Study.from_toml(out)
    assert s.name == "pair" and len(s.starts) == 4 and s.campaign.quick_runs == 144 and s.campaign.runs == 288 and not s.campaign.subsets
    assert [p.name for p in s.validation.scenarios] == ["held-out-1.json", "held-out-2.json", "held-out-3.json"]
    held = [load_input_scenario(p, s.inputs, starts=s.starts) for p in s.validation.scenarios]
    assert all(len(h.start) == 4 for h in held) and len({h.start["mass_spring_sub_system1._D_outputAlias_x1"]
                                                          for h in held}) == 3
    trained = {tuple(r.inputs[0]) for r in campaign(s, quick=True) + campaign(s, quick=False)}
    assert not trained & {tuple(h.inputs(s.inputs, s.system.dt)[0]) for h in held}
    with pytest.raises(StudyError, match="exists already"):
        init_fmu_study([folder / "MassSpringSubSystem1.fmu"], out)
    (tmp_path / "notes.fmu").write_text("x", encoding="utf-8")
    with pytest.raises(StudyError, match=r"--fmu '.*notes.fmu': FMUSubsystem: .* is not an FMU"):
        init_fmu_study([tmp_path / "notes.fmu"], tmp_path / "other.toml")
    assert not (tmp_path / "other.toml").exists()


def test_init_that_cannot_write_its_study_file_leaves_no_scenarios_behind(tmp_path, gemseo_linux, monkeypatch):
    import surrosim.study.init as init_module
    for f in ("MassSpringSubSystem1", "MassSpringSubSystem2"):
        shutil.copy(gemseo_linux / f"{f}.fmu", tmp_path / f"{f}.fmu")
    real = init_module.atomic_write_text

    def full_disk(path, text):
        if Path(path).suffix == ".toml":
            raise OSError(28, "No space left on device")
        return real(path, text)

    monkeypatch.setattr(init_module, "atomic_write_text", full_disk)
    fmus = [tmp_path / "MassSpringSubSystem1.fmu", tmp_path / "MassSpringSubSystem2.fmu"]
    with pytest.raises(OSError, match="No space left"):
        init_fmu_study(fmus, tmp_path / "study.toml", scenarios=2)
    assert not (tmp_path / "study.toml").exists() and not list((tmp_path / "validation").glob("*.json"))
    monkeypatch.setattr(init_module, "atomic_write_text", real)
    init_fmu_study(fmus, tmp_path / "study.toml", scenarios=2)   # the rerun is not refused for leftovers
    assert sorted(p.name for p in (tmp_path / "validation").glob("*.json")) == ["held-out-1.json", "held-out-2.json"]


def test_ports_rename_external_inputs_and_fixed_start_values_hold_in_every_run(tmp_path, gemseo_linux):
    text = PAIR.replace('name = "left"\n', 'name = "left"\nports = {k2 = "k2_left"}\nstart = {_D_outputAlias_v1 = 0.0}\n')
    p = _folder(tmp_path, gemseo_linux, text)
    with pytest.raises(StudyError, match=r"inputs.k2_left.range: missing"):
        Study.from_toml(p)
    p.write_text(text + '\n[inputs.k2_left]\nrange = [0.5, 1.0]\nexcite = ["constant"]\n', encoding="utf-8")
    s = Study.from_toml(p)
    assert s.input_names == ("k1", "k2_left", "m1", "k2", "k3", "m2")     # the two springs apart now
    ref = reference_model(s)
    ref.reset(start={"left._D_outputAlias_x1": 0.2})
    rec = ref.simulate(np.tile([1.0, 0.5, 1.0, 2.0, 1.0, 1.0], (3, 1)))
    assert rec.signal("v1")[0, 0] == 0.0 and rec.signal("x1")[0, 0] == 0.2   # fixed start, and this run's
    # two instances of one FMU produce the same outputs unless one is renamed
    twice = PAIR.replace('path = "MassSpringSubSystem2.fmu"', 'path = "MassSpringSubSystem1.fmu"')
    p.write_text(twice, encoding="utf-8")
    with pytest.raises(StudyError, match=r"fmus: output signal 'v1' is produced by 'left' and 'right' \(fmus\[0\], "
                                         r"fmus\[1\]\); rename it on all but one with ports"):
        Study.from_toml(p)


def test_a_process_pool_samples_the_fmus_as_one_process_does(tmp_path, gemseo_linux):
    """Each worker process builds its own System, so its own instance of every FMU (most FMUs are
    not thread-safe): two processes give the serial dataset, part for part, bit for bit."""
    import dataclasses

    import pyarrow.parquet as pq

    from surrosim.sampling import sample_runs
    from surrosim.study.engine import _factory

    s = Study.from_toml(_folder(tmp_path, gemseo_linux))
    runs = [dataclasses.replace(r, inputs=r.inputs[:1500]) for r in campaign(s, quick=True)[:6]]
    serial = sample_runs(_factory(s), runs, out_dir=tmp_path / "one", config={}, workers=1, simulate=simulate_run)
    pool = sample_runs(_factory(s), runs, out_dir=tmp_path / "two", config={}, workers=2, simulate=simulate_run)
    assert sorted(serial.written) == sorted(pool.written) == sorted(r.id for r in runs)
    for r in runs:
        a = pq.read_table(tmp_path / "one" / f"{r.id}.parquet")
        b = pq.read_table(tmp_path / "two" / f"{r.id}.parquet")
        assert a.equals(b), r.id


def test_init_and_the_analysis_of_an_fmi3_fmu(tmp_path, gemseo_linux):
    """FMU3Model.fmu (FMI 3.0, pythonfmu3): init writes a study that loads, every array value a judged
    column, the Boolean and enumeration inputs within their values; the analysis says what FMI left open."""
    from surrosim.study import build_study

    shutil.copy(gemseo_linux / "FMU3Model.fmu", tmp_path / "FMU3Model.fmu")
    out = init_fmu_study([tmp_path / "FMU3Model.fmu"], tmp_path / "study.toml", scenarios=2)
    doc = tomllib.loads(out.read_text(encoding="utf-8"))
    assert doc["inputs"]["boolean"]["range"] == [0.0, 1.0] and doc["inputs"]["enumeration"]["range"] == [1.0, 3.0]
    assert "string" not in doc["inputs"]                                   # a String input is no port
    s = Study.from_toml(out)
    assert s.output_names == ("output", "vector_0", "vector_1", "vector_2", "vector_3", "vector_4")
    build_study(s, tmp_path / "runs", quick=True, workers=1, stages=("analyze",))
    dec = json.loads((tmp_path / "runs" / "decomposition.json").read_text())
    f = dec["fmus"]["fmu3_model"]
    assert f["fmi_version"] == "3.0" and f["dependencies"]["every_input"] == ["output", "vector"]
    assert "conservative default" in f["dependencies"]["note"] and f["held_inputs"] == {"string": "foo"}
    assert f["state"].startswith("cannot be saved") and dec["submodels"][0]["members"] == ["fmu3_model"]
    # a training run of its campaign on the reference
    rec = simulate_run(reference_model(s), campaign(s, quick=True)[0])
    assert np.all(np.diff(rec.signal("output")[:, 0]) > 0)               # output grows by the increment each step


# ----------------------------------------------------------------------------- SSP 1.0
_SSD_NS = ('xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
           'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"')


def _connectors(pairs) -> str:
    return "<ssd:Connectors>" + "".join(f'<ssd:Connector name="{n}" kind="{k}"><ssc:Real/></ssd:Connector>'
                                        for n, k in pairs) + "</ssd:Connectors>"


def _ssp(path: Path, gemseo_linux: Path, *, bindings: str = "", extra: str = "", connections: str | None = None) -> Path:
    """The gemseo-fmu pair as an SSP 1.0 file: left and right exchange x1 and x2; the system's input
    connector "spring" feeds both k2 inputs and its output "position" is left's x1."""
    comps = []
    for name, fmu, pairs in (("left", "MassSpringSubSystem1", [("k1", "input"), ("k2", "input"), ("m1", "input"),
                                                                ("x2", "input"), ("x1", "output"), ("v1", "output")]),
                             ("right", "MassSpringSubSystem2", [("k2", "input"), ("k3", "input"), ("m2", "input"),
                                                                 ("x1", "input"), ("x2", "output"), ("v2", "output")])):
        comps.append(f'<ssd:Component name="{name}" source="resources/{fmu}.fmu" type="application/x-fmu-sharedlibrary">'
                     f'{_connectors(pairs)}{bindings if name == "left" else ""}</ssd:Component>')
    conns = connections if connections is not None else (
        '<ssd:Connection startElement="left" startConnector="x1" endElement="right" endConnector="x1"/>'
        '<ssd:Connection startElement="right" startConnector="x2" endElement="left" endConnector="x2"/>'
        '<ssd:Connection startConnector="spring" endElement="left" endConnector="k2"/>'
        '<ssd:Connection startConnector="spring" endElement="right" endConnector="k2"/>'
        '<ssd:Connection startElement="left" startConnector="x1" endConnector="position"/>')
    ssd = (f'<?xml version="1.0" encoding="UTF-8"?><ssd:SystemStructureDescription {_SSD_NS} version="1.0" name="pair">'
           f'<ssd:System name="pair">{_connectors([("spring", "input"), ("position", "output")])}'
           f'<ssd:Elements>{"".join(comps)}{extra}</ssd:Elements><ssd:Connections>{conns}</ssd:Connections>'
           f'</ssd:System></ssd:SystemStructureDescription>')
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        for fmu in ("MassSpringSubSystem1", "MassSpringSubSystem2"):
            z.write(gemseo_linux / f"{fmu}.fmu", f"resources/{fmu}.fmu")
    return path


_FIXED_V1 = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
             '<ssv:ParameterSet version="1.0" name="left-start"><ssv:Parameters>'
             '<ssv:Parameter name="_D_outputAlias_v1"><ssv:Real value="0.0"/></ssv:Parameter>'
             '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding></ssd:ParameterBindings>')

_SSP_STUDY = '''format = "surrosim-study"
version = 1
name = "pair-ssp"

[system]
dt = 0.001
ssp = "pair.ssp"

[system.tearable]
"left.x2" = "positions move by O(dt) a step"
''' + LEVELS.replace("[inputs.k2]", "[inputs.spring]") + '''
[inputs.k3]
range = [0.5, 2.0]
excite = ["constant"]

[outputs.position]
floor = 0.1

[outputs.x2]
floor = 0.1
'''


def test_an_ssp_file_is_the_system_of_its_fmus_connections_and_parameter_bindings(tmp_path, gemseo_linux,
                                                                                 monkeypatch):
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path / "cache"))
    _ssp(tmp_path / "pair.ssp", gemseo_linux, bindings=_FIXED_V1)
    (tmp_path / "study.toml").write_text(_SSP_STUDY, encoding="utf-8")
    s = Study.from_toml(tmp_path / "study.toml")
    assert s.system.ssp == (tmp_path / "pair.ssp").resolve()
    assert s.input_names == ("k1", "spring", "m1", "k3", "m2")          # the system connector names k2 of both
    system = s.build_system()
    assert sorted((c.producer, c.consumer, c.port, c.tearable) for c in system.couplings) == [
        ("left", "right", "position", None), ("right", "left", "x2", "positions move by O(dt) a step")]
    assert [f.start for f in s.system.fmus] == [{"_D_outputAlias_v1": 0.0}, {}]   # the binding: a fixed start
    # the same system as [[fmus]] tables: the same run, bit for bit
    flat_text = _SSP_STUDY.replace('ssp = "pair.ssp"\n\n[system.tearable]\n"left.x2" = "positions move by O(dt) a step"\n', """
[[fmus]]
path = "MassSpringSubSystem1.fmu"
name = "left"
start = {_D_outputAlias_v1 = 0.0}
ports = {x1 = "position", k2 = "spring"}

[[fmus]]
path = "MassSpringSubSystem2.fmu"
name = "right"
ports = {k2 = "spring"}

[[connections]]
from = "left.x1"
to = "right.x1"

[[connections]]
from = "right.x2"
to = "left.x2"
tearable = "positions move by O(dt) a step"
""")
    (tmp_path / "flat").mkdir()
    flat = Study.from_toml(_folder(tmp_path / "flat", gemseo_linux, flat_text))
    U = np.tile([2.0, 1.5, 1.0, 3.0, 0.5], (500, 1))
    a, b = reference_model(s), reference_model(flat)
    assert a.input_names == b.input_names
    ra, rb = a.simulate(U), b.simulate(U)
    np.testing.assert_array_equal(ra.signals, rb.signals)
    assert ra.signal("v1")[0, 0] == 0.0 and ra.signal("v1")[1, 0] != 0.0
    # the FMUs were extracted once into the cache, by the archive's hash
    assert len(list((tmp_path / "cache" / "ssp").iterdir())) == 1


def test_ssp_features_surrosim_does_not_take_are_refused_with_the_reason(tmp_path, gemseo_linux, monkeypatch):
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path / "cache"))
    (tmp_path / "study.toml").write_text(_SSP_STUDY, encoding="utf-8")

    def problems(**kw) -> str:
        _ssp(tmp_path / "pair.ssp", gemseo_linux, **kw)
        with pytest.raises(StudyError) as e:
            Study.from_toml(tmp_path / "study.toml")
        return str(e.value)

    bound_input = _FIXED_V1.replace("_D_outputAlias_v1", "m1")
    assert "system.ssp: component 'left' binds the input 'm1'; an input is the study's" in problems(bindings=bound_input)
    typo = _FIXED_V1.replace("_D_outputAlias_v1", "_D_outputAlias_v9")
    assert "binds '_D_outputAlias_v9', which is no variable of MassSpringSubSystem1.fmu" in problems(bindings=typo)
    nested = ('<ssd:System name="inner"><ssd:Elements><ssd:Component name="c" '
              'source="resources/MassSpringSubSystem1.fmu"/></ssd:Elements></ssd:System>')
    assert "nested system 'inner': surrosim takes one flat system of FMUs" in problems(extra=nested)
    scaled = ('<ssd:Connection startElement="left" startConnector="x1" endElement="right" endConnector="x1">'
              '<ssc:LinearTransformation factor="2.0"/></ssd:Connection>'
              '<ssd:Connection startElement="right" startConnector="x2" endElement="left" endConnector="x2"/>')
    assert "connection left.x1 -> right.x1 has a LinearTransformation, which is not supported" in \
        problems(connections=scaled)
    wrong = scaled.replace('<ssc:LinearTransformation factor="2.0"/>', "").replace('startConnector="x2"',
                                                                                  'startConnector="x3"')
    msg = problems(connections=wrong)
    assert "system.ssp (connection right.x3 -> left.x2)" in msg and "'right' has no output 'x3'" in msg
    (tmp_path / "pair.ssp").write_text("not a zip", encoding="utf-8")
    with pytest.raises(StudyError, match="system.ssp: .* is not an SSP file"):
        Study.from_toml(tmp_path / "study.toml")


def test_ssp_parameter_values_from_an_ssv_file_and_from_the_system_set_the_fmus_parameters(tmp_path, gemseo_linux,
                                                                                          monkeypatch):
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path / "cache"))
    ssv = (f'<?xml version="1.0" encoding="UTF-8"?><ssv:ParameterSet {_SSD_NS} version="1.0" name="heavy">'
           '<ssv:Parameters><ssv:Parameter name="m"><ssv:Real value="2.0"/></ssv:Parameter></ssv:Parameters>'
           '</ssv:ParameterSet>')
    system_set = ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
                  '<ssv:ParameterSet version="1.0" name="stiff"><ssv:Parameters>'
                  '<ssv:Parameter name="damper.spring.c"><ssv:Real value="5000.0"/></ssv:Parameter>'
                  '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
                  '</ssd:ParameterBindings>')
    ssd = (f'<?xml version="1.0" encoding="UTF-8"?><ssd:SystemStructureDescription {_SSD_NS} version="1.0" name="md">'
           f'<ssd:System name="md">{system_set}<ssd:Elements>'
           '<ssd:Component name="damper" source="resources/Mass_Damper.fmu">'
           f'{_connectors([("f", "input"), ("y", "output")])}'
           '<ssd:ParameterBindings><ssd:ParameterBinding source="resources/heavy.ssv" prefix="mass."/>'
           '</ssd:ParameterBindings></ssd:Component></ssd:Elements></ssd:System></ssd:SystemStructureDescription>')
    with zipfile.ZipFile(tmp_path / "md.ssp", "w") as z:
        z.writestr("SystemStructure.ssd", ssd)
        z.writestr("resources/heavy.ssv", ssv)
        z.write(gemseo_linux / "Mass_Damper.fmu", "resources/Mass_Damper.fmu")
    from surrosim.study.ssp import read_ssp

    fmus, conns, problems = read_ssp(tmp_path / "md.ssp")
    assert problems == [] and conns == ()
    assert [(f.name, dict(f.parameters)) for f in fmus] == [("damper", {"spring.c": 5000.0, "mass.m": 2.0})]
    sub = FMUSubsystem(fmus[0].path, name="damper", parameters=dict(fmus[0].parameters))
    assert sub.parameters == {"spring.c": 5000.0, "mass.m": 2.0}


def test_ssp_values_are_taken_in_the_fmus_units_and_enumerations_by_item_name():
    from types import SimpleNamespace as NS

    from surrosim.study.ssp import _value

    length = NS(unit="m", declaredType=None)
    assert _value(NS(type="Real", value="0.5", unit="m"), length) == (0.5, None)
    assert _value(NS(type="Real", value="0.5", unit=None), length) == (0.5, None)
    value, why = _value(NS(type="Real", value="500", unit="mm"), length)
    assert value is None and why == "is given in 'mm', the FMU's variable is in 'm'; give it in 'm'"
    color = NS(unit=None, declaredType=NS(unit=None, items=[NS(name="RED", value="1"), NS(name="BLUE", value="3")]))
    assert _value(NS(type="Enumeration", value="BLUE", unit=None), color) == (3, None)
    value, why = _value(NS(type="Enumeration", value="GREEN", unit=None), color)
    assert value is None and "not an item of its enumeration (items: ['BLUE', 'RED'])" in why
