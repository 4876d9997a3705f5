"""The surrosim command as a user meets it: help, checks, simulate output columns."""

import json
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from surrosim.cli import app
from surrosim.testing import make_fifo

runner = CliRunner()


@pytest.mark.parametrize("cmd", ["scenarios", "simulate", "analyze", "sample", "fit", "bench", "realtime", "version"])
def test_every_command_has_help(cmd):
    r = runner.invoke(app, [cmd, "--help"])
    assert r.exit_code == 0 and "Usage" in r.output


def test_scenarios_lists_the_bundled_ones():
    r = runner.invoke(app, ["scenarios"])
    assert r.exit_code == 0
    for name in ("accel-brake", "slope-up", "slope-down", "sine-steer", "bump", "random-38s"):
        assert name in r.output


def test_scenarios_check_reports_the_bad_field(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "surrosim-scenario", "version": 1, "name": "x", "duration": 2.0,
                               "driver": {"time": [0.0, 1.0, 0.5], "throttle": [0.0, 150.0, 0.0]}}))
    r = runner.invoke(app, ["scenarios", "--check", str(bad)])
    assert r.exit_code == 2
    out = " ".join(r.output.split())
    assert "throttle" in out and "time" in out


def test_simulate_writes_the_documented_columns(tmp_path):
    scen = tmp_path / "s.json"
    scen.write_text(json.dumps({"format": "surrosim-scenario", "version": 1, "name": "ramp", "duration": 1.0,
                                "driver": {"time": [0.0, 1.0], "throttle": [50.0, 50.0]}}))
    out = tmp_path / "out.csv"
    r = runner.invoke(app, ["simulate", str(scen), "--out", str(out)])
    assert r.exit_code == 0, r.output
    df = pd.read_csv(out)
    for c in ("time", "longitudinal_velocity", "lateral_velocity", "longitudinal_acceleration",
              "lateral_acceleration", "vertical_acceleration", "yaw_rate", "bounce", "roll", "pitch",
              "x", "y", "heading", "engine_speed", "gear", "wheel_speed_fl", "longitudinal_force_fl"):
        assert c in df.columns
    assert len(df) == 1000 and df["longitudinal_velocity"].iloc[-1] > 0.5


def test_simulate_refuses_an_unknown_output_format(tmp_path):
    r = runner.invoke(app, ["simulate", "bump", "--out", str(tmp_path / "x.txt")])
    assert r.exit_code == 2 and "expected a .csv or .parquet" in " ".join(r.output.split())


def test_analyze_dsm_json_prints_order_blocks_and_feedback(tmp_path):
    f = tmp_path / "dsm.json"
    f.write_text(json.dumps({"elements": ["A", "B", "C"], "edges": [["A", "B"], ["B", "A", 0.4], ["B", "C"]]}))
    r = runner.invoke(app, ["analyze", "--dsm", str(f), "--json"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["blocks"] == [["A", "B"], ["C"]] and res["feedback_marks"] == 1
    assert set(res["order"]) == {"A", "B", "C"}


def test_analyze_refuses_a_bad_dsm_file(tmp_path):
    f = tmp_path / "dsm.json"
    f.write_text(json.dumps({"elements": ["A", "A"], "edges": [["A", "Z"]]}))
    r = runner.invoke(app, ["analyze", "--dsm", str(f)])
    assert r.exit_code == 2 and "error" in r.output


def test_simulate_refuses_a_model_that_is_neither_reference_nor_a_study(tmp_path):
    r = runner.invoke(app, ["simulate", "bump", "--out", str(tmp_path / "x.csv"), "--model", str(tmp_path / "none")])
    assert r.exit_code == 2 and "expected 'reference' or a study directory" in " ".join(r.output.split())


# ------------------------------------------------------------ hostile input (issue 16)
SCEN = {"format": "surrosim-scenario", "version": 1, "name": "ramp", "duration": 0.05,
        "driver": {"time": [0.0, 0.05], "throttle": [10.0, 10.0]}}


def _one_error(r, *needles: str) -> str:
    """The single `error:` line of a run that failed with exit status 2 and no traceback."""
    assert r.exit_code == 2, r.output
    assert "Traceback" not in r.output and (r.exception is None or isinstance(r.exception, SystemExit)), r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, r.output
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("doc, road", [
    (SCEN, "flat"),
    ({**SCEN, "road": {"distance": [0.0, 10.0], "grade_deg": [0.0, 5.0]}}, "profiled"),
])
def test_scenarios_check_accepts_a_valid_file(tmp_path, doc, road):
    f = tmp_path / "ok.json"
    f.write_text(json.dumps(doc))
    r = runner.invoke(app, ["scenarios", "--check", str(f)])
    assert r.exit_code == 0, r.output
    assert f"ok {f}: scenario 'ramp', 0.05 s, 2 driver points, road {road}" in " ".join(r.output.split())


def test_scenarios_check_accepts_a_file_written_by_export(tmp_path):
    from surrosim.vehicle.road import bump
    from surrosim.vehicle.scenario import Scenario, save_scenario

    f = save_scenario(Scenario("b", 1.0, [0.0, 1.0], [5.0, 5.0], [0.0, 0.0], [0.0, 3.0], road=bump(2.0, 0.5, 0.05)),
                      tmp_path / "b.json")
    r = runner.invoke(app, ["scenarios", "--check", str(f)])
    assert r.exit_code == 0 and "road profiled" in r.output, r.output


def test_markup_in_an_unknown_key_is_printed_as_written(tmp_path):
    f = tmp_path / "k.json"
    f.write_text(json.dumps({**SCEN, "[/x]": 1, "[bold]b": 2}))
    _one_error(runner.invoke(app, ["scenarios", "--check", str(f)]), "unknown key '[/x]'", "'[bold]b'", "k.json")


def test_a_scenario_named_like_markup_runs_and_reports_its_name(tmp_path):
    f = tmp_path / "m.json"
    f.write_text(json.dumps({**SCEN, "name": "[/x]"}))
    r = runner.invoke(app, ["scenarios", "--check", str(f)])
    assert r.exit_code == 0 and "scenario '[/x]'" in r.output, r.output
    out = tmp_path / "o.csv"
    r = runner.invoke(app, ["simulate", str(f), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "MarkupError" not in r.output and out.is_file()


def test_progress_shows_markup_like_names_as_written(capsys):
    from surrosim.cli import _progress

    with _progress("simulate") as progress:
        progress(1, 2, "running [/x]")            # the bar's last render shows this description
    assert "simulate: running [/x]" in capsys.readouterr().err


def test_bracketed_text_of_messages_is_kept(tmp_path, capsys):
    f = tmp_path / "dsm.json"
    f.write_text(json.dumps({"elements": ["A", "B"], "edges": [["A", 3]]}))
    _one_error(runner.invoke(app, ["analyze", "--dsm", str(f)]),
               "must be [provider, receiver] or [provider, receiver, strength] with names as strings")
    from surrosim.cli import _fail
    from surrosim.errors import SurrosimError

    with pytest.raises(Exception, match="2"):
        _fail(SurrosimError("install it with `pip install 'surrosim[fmu]'`."))
    assert "pip install 'surrosim[fmu]'" in capsys.readouterr().err


@pytest.mark.parametrize("args, needle", [
    (["--runs", "0"], "--runs 0: expected a whole number >= 1"),
    (["--samples", "-5"], "--samples -5: expected a whole number >= 0"),
    (["--batch", "-1"], "--batch -1: expected a whole number >= 0"),
    (["--loop-runs", "2"], "--loop-runs applies to a build of a study file"),
])
def test_bench_refuses_counts_out_of_range(args, needle):
    _one_error(runner.invoke(app, ["bench", *args]), needle)


def test_simulate_checks_out_before_running(tmp_path):
    scen = tmp_path / "s.json"
    scen.write_text(json.dumps(SCEN))
    (tmp_path / "dir.csv").mkdir()
    r = runner.invoke(app, ["simulate", str(scen), "--out", str(tmp_path / "dir.csv")])
    _one_error(r, "--out", "dir.csv", "is a directory")
    assert "running" not in r.output                       # refused before the simulation
    (tmp_path / "file").write_text("")
    _one_error(runner.invoke(app, ["simulate", str(scen), "--out", str(tmp_path / "file" / "o.csv")]),
               "--out", "cannot write into")
    _one_error(runner.invoke(app, ["scenarios", "--export", "bump", "--out", str(tmp_path / "dir.csv")]),
               "is a directory")


def test_build_refuses_a_corrupt_build_json_by_name(tmp_path):
    (tmp_path / "build.json").write_text('{"format": 1, "stages": {')
    _one_error(runner.invoke(app, ["build", "--quick", "--out", str(tmp_path)]),
               "build state file", "build.json", "not valid JSON", "Delete it")
    (tmp_path / "build.json").write_text('{"format": 1, "stages": {"analyze": 3}}')
    _one_error(runner.invoke(app, ["build", "--quick", "--out", str(tmp_path)]), "'wall_s'")


@pytest.mark.parametrize("content, needle", [
    (b"\xff\xfe{\x00}\x00", "UTF-16"),
    (b"\x00\x01\x02binary", "NUL byte"),
    (b'{"a": 1, "a": 2}', "duplicate key 'a'"),
    (b'{"version": ' + b"1" * 400 + b"}", "400 digits"),
    (b"[" * 100_000, "nested deeper"),
], ids=["utf16", "binary", "duplicate-key", "big-int", "deep"])
def test_hostile_scenario_files_end_in_one_error_line(tmp_path, content, needle):
    f = tmp_path / "h.json"
    f.write_bytes(content)
    _one_error(runner.invoke(app, ["scenarios", "--check", str(f)]), needle, "h.json")
    _one_error(runner.invoke(app, ["simulate", str(f), "--out", str(tmp_path / "o.csv")]), needle, "h.json")


def test_a_fifo_as_the_scenario_file_is_refused_at_once(tmp_path):
    f = tmp_path / "pipe.json"
    make_fifo(f)
    _one_error(runner.invoke(app, ["scenarios", "--check", str(f)]), "pipe.json", "is a FIFO")
    _one_error(runner.invoke(app, ["analyze", "--dsm", str(tmp_path)]), "is a directory")


def test_simulate_takes_a_vehicle_parameter_file(tmp_path):
    from importlib import resources

    scen = tmp_path / "s.json"
    scen.write_text(json.dumps({"format": "surrosim-scenario", "version": 1, "name": "ramp", "duration": 1.0,
                                "driver": {"time": [0.0, 1.0], "throttle": [50.0, 50.0]}}))
    doc = json.loads(resources.files("surrosim.vehicle").joinpath("params.json").read_text("utf-8"))
    doc["sections"]["chassis"]["mass"]["value"] = 3000.0
    heavy = tmp_path / "heavy.json"
    heavy.write_text(json.dumps(doc))
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert runner.invoke(app, ["simulate", str(scen), "--out", str(a)]).exit_code == 0
    r = runner.invoke(app, ["simulate", str(scen), "--out", str(b), "--params", str(heavy)])
    assert r.exit_code == 0, r.output
    va, vb = pd.read_csv(a)["longitudinal_velocity"].iloc[-1], pd.read_csv(b)["longitudinal_velocity"].iloc[-1]
    assert 0.3 < vb < 0.8 * va                       # twice the mass: clearly slower after 1 s
    doc["sections"]["chassis"]["mass"]["value"] = float("nan")
    heavy.write_text(json.dumps(doc).replace("NaN", '"x"'))
    bad = runner.invoke(app, ["simulate", str(scen), "--out", str(tmp_path / "c.csv"), "--params", str(heavy)])
    assert bad.exit_code == 2 and "chassis.mass" in " ".join(bad.output.split())
    assert not (tmp_path / "c.csv").exists()
    study = runner.invoke(app, ["simulate", str(scen), "--out", str(tmp_path / "d.csv"), "--params", str(heavy),
                                "--model", str(tmp_path)])
    assert study.exit_code == 2 and "--params applies to --model reference" in " ".join(study.output.split())


def _ramp(tmp_path, name: str, throttle: float) -> Path:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({**SCEN, "name": name, "driver": {"time": [0.0, 0.05], "throttle": [throttle, throttle]}}))
    return path


def test_simulate_runs_several_scenarios_into_a_folder_each_as_it_runs_alone(tmp_path):
    a, b = _ramp(tmp_path, "gentle", 10.0), _ramp(tmp_path, "hard", 60.0)
    r = runner.invoke(app, ["simulate", str(a), str(b), "--out", str(tmp_path / "runs")])
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["gentle.csv", "hard.csv"]
    for f in (a, b):
        alone = tmp_path / f"{f.stem}-alone.csv"
        assert runner.invoke(app, ["simulate", str(f), "--out", str(alone)]).exit_code == 0
        pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "runs" / f"{f.stem}.csv"), pd.read_csv(alone))
    assert not pd.read_csv(tmp_path / "runs" / "gentle.csv").equals(pd.read_csv(tmp_path / "runs" / "hard.csv"))
    r = runner.invoke(app, ["simulate", str(a), str(b), "--out", str(tmp_path / "pq"), "--format", "parquet"])
    assert r.exit_code == 0, r.output
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "pq" / "hard.parquet"),
                                  pd.read_csv(tmp_path / "runs" / "hard.csv"), check_dtype=False)


def test_simulate_refuses_several_scenarios_it_cannot_write_apart_before_running(tmp_path):
    a, b = _ramp(tmp_path, "gentle", 10.0), _ramp(tmp_path, "hard", 60.0)
    (tmp_path / "again").mkdir()
    twin = _ramp(tmp_path / "again", "gentle", 30.0)
    cases = [
        ([str(a), str(twin), "--out", str(tmp_path / "o")], ("'gentle.csv'", "give each scenario once")),
        ([str(a), str(b), "--out", str(tmp_path / "o.csv")], ("with 2 scenarios --out is a folder",)),
        ([str(a), str(b), "--out", str(tmp_path / "o"), "--format", "xlsx"], ("--format 'xlsx'", "'csv' or 'parquet'")),
        ([str(a), "--out", str(tmp_path / "o.csv"), "--format", "csv"], ("--format 'csv' applies to several",)),
        ([str(a), str(b), "--out", str(tmp_path / "o"), "--plot", str(tmp_path / "p.png")], ("draws one scenario",)),
    ]
    for args, needles in cases:
        r = runner.invoke(app, ["simulate", *args])
        _one_error(r, *needles)
        assert "running" not in r.output
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.csv").exists()
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "hard.csv").mkdir()           # a folder where a scenario's file goes
    _one_error(runner.invoke(app, ["simulate", str(a), str(b), "--out", str(tmp_path / "taken")]), "hard.csv",
               "is a directory")
    assert not (tmp_path / "taken" / "gentle.csv").exists()   # refused before the first ran
