"""`--scheduler` and `--optuna-storage` as a user meets them on the command line."""

import pytest
from typer.testing import CliRunner

from surrosim.cli import app

runner = CliRunner()


@pytest.mark.parametrize("cmd", ["build", "fit"])
def test_both_options_are_offered(cmd):
    r = runner.invoke(app, [cmd, "--help"], terminal_width=200)
    assert r.exit_code == 0 and "--scheduler" in r.output and "--optuna-storage" in r.output


@pytest.mark.parametrize("args", [["fit", "STUDY"], ["build", "--out", "OUT"]])
def test_a_storage_of_no_known_form_is_refused_naming_the_option(tmp_path, args):
    args = [str(tmp_path / a) if a.isupper() else a for a in args]
    r = runner.invoke(app, [*args, "--optuna-storage", "redis://host:6379"])
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "--optuna-storage" in out and "redis" in out and "journal" in out
    assert not (tmp_path / "OUT").exists()


def test_a_journal_in_a_missing_folder_is_refused(tmp_path):
    r = runner.invoke(app, ["fit", str(tmp_path), "--optuna-storage", str(tmp_path / "no" / "t.log")])
    assert r.exit_code == 2 and "does not exist" in " ".join(r.output.split())


@pytest.mark.parametrize("cmd", [["fit", "STUDY"], ["build", "--out", "OUT"], ["sample", "--out", "OUT"]])
def test_a_scheduler_address_of_no_known_form_is_refused_before_any_work(tmp_path, cmd):
    args = [str(tmp_path / a) if a.isupper() else a for a in cmd]
    r = runner.invoke(app, [*args, "--scheduler", "tcp://host-without-port"])
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "--scheduler" in out and "missing port" in out and "tcp://host:8786" in out
    assert not (tmp_path / "OUT").exists()
