"""surrosim build STUDY.toml as a user meets it: the summary, the exit status, a bad file."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from surrosim.study import Study, build_study

TOY = Path(__file__).resolve().parents[1] / "study" / "tests" / "toy" / "study.toml"


@pytest.fixture(scope="module")
def toy_build(tmp_path_factory):
    return build_study(Study.from_toml(TOY), tmp_path_factory.mktemp("toy-cli"), quick=True, workers=1)


@pytest.mark.slow
def test_cli_build_of_a_study_file_reports_and_exits_by_the_acceptance(toy_build):
    from typer.testing import CliRunner

    from surrosim.cli import app

    root = toy_build.root
    r = CliRunner().invoke(app, ["build", str(TOY), "--out", str(root), "--quick"])
    metrics = json.loads((root / "metrics.json").read_text())
    assert r.exit_code == (0 if metrics["accepted"] else 2), r.output
    assert "ramps: worst" in r.output and "already done: analyze" in r.output
    bad = CliRunner().invoke(app, ["build", str(TOY.parent / "missing.toml"), "--out", str(root)])
    assert bad.exit_code == 2 and "cannot read the study file" in bad.output


@pytest.mark.slow
def test_cli_validate_of_a_study_build_uses_the_studys_scenarios(toy_build):
    from typer.testing import CliRunner

    from surrosim.cli import app

    root = toy_build.root
    r = CliRunner().invoke(app, ["validate", str(root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert set(doc["scenarios"]) == {"ramps"} and isinstance(doc["accepted"], bool) and "resting" in doc
    assert doc == json.loads((root / "validation.json").read_text())
    text = CliRunner().invoke(app, ["validate", str(root)])
    assert text.exit_code == 0 and "ramps:" in text.output and f"accepted: {doc['accepted']}" in text.output
    bad = CliRunner().invoke(app, ["validate", str(root), str(root / "x.json")])
    assert bad.exit_code == 2 and "validates on the study's own scenarios" in " ".join(bad.output.split())


@pytest.mark.slow
def test_cli_bench_of_a_study_build_times_gsbm_and_references_in_one_run(toy_build):
    from typer.testing import CliRunner

    from surrosim.cli import app

    r = CliRunner().invoke(app, ["bench", str(toy_build.root), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.output)
    assert doc["scenario"] == "ramps" and doc["gsbm"]["median_us"] > 0 and doc["reference"]["median_us"] > 0
    assert doc["speedup"] == pytest.approx(doc["reference"]["median_us"] / doc["gsbm"]["median_us"])
    assert {c["dt"] for c in doc["coarse"]} == {0.002, 0.005, 0.01}
    assert json.loads((toy_build.root / "bench.json").read_text()) == doc
    assert doc["loop"]["paced"][0]["loop"] == "compiled"
    text = CliRunner().invoke(app, ["bench", str(toy_build.root), "--loop-seconds", "0.5", "--loop-runs", "2"])
    assert text.exit_code == 0 and "ramps (" in text.output and "x" in text.output
    out = " ".join(text.output.split())
    assert "a new process reaches its first step in" in out and "real-time loop (compiled): start to next start" in out
    loop = json.loads((toy_build.root / "bench.json").read_text())["loop"]
    assert [r["steps"] for r in loop["paced"]] == [500, 500]
    bad = CliRunner().invoke(app, ["bench", str(toy_build.root), "--loop-seconds", "0"])
    assert bad.exit_code == 2 and "--loop-seconds 0.0: expected seconds in (0, 3600]" in " ".join(bad.output.split())


def test_cli_writes_fresh_held_out_scenarios_that_the_study_then_validates_on(tmp_path):
    import shutil

    from typer.testing import CliRunner

    from surrosim.cli import app

    folder = shutil.copytree(TOY.parent, tmp_path / "toy")
    study = folder / "study.toml"
    study.write_text(study.read_text().replace('scenarios = ["ramps.json"]', 'scenarios = ["validation/*.json"]'))
    cmd = ["scenarios", "--held-out", str(study), "--out", str(folder / "validation"), "--count", "2", "--duration", "3"]
    r = CliRunner().invoke(app, [*cmd, "--seed", "41"])
    assert r.exit_code == 0, r.output
    assert "wrote 2 held-out scenarios" in r.output and "list them in validation.scenarios" in r.output
    s = Study.from_toml(study)
    assert [p.name for p in s.validation.scenarios] == ["held-out-s41-1.json", "held-out-s41-2.json"]
    again = CliRunner().invoke(app, [*cmd, "--seed", "41"])
    assert again.exit_code == 2 and "exists already" in again.output
    train = CliRunner().invoke(app, [*cmd, "--seed", "1"])
    assert train.exit_code == 2 and "seed 1 is a training seed" in train.output
    noseed = CliRunner().invoke(app, cmd)
    assert noseed.exit_code == 2 and "--held-out needs --seed" in noseed.output
