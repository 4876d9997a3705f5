"""Output paths of the wrong kind are refused before any work, and nothing is created by a typo."""

import pytest
from typer.testing import CliRunner

from surrosim._lock import study_lock
from surrosim._safeio import atomic_write_text
from surrosim.cli import app
from surrosim.errors import NotWritableError, ValidationError

runner = CliRunner()


def _one_error(r, *words):
    out = " ".join(r.output.split())
    assert r.exit_code == 2 and "Traceback" not in out and out.count("error:") == 1, r.output
    assert all(w in out for w in words), out


def test_export_fmu_refuses_a_folder_as_out_before_exporting(tmp_path):
    # the study does not exist: the --out check comes first, so the export never starts
    r = runner.invoke(app, ["export-fmu", str(tmp_path / "no-study"), "--out", str(tmp_path)])
    _one_error(r, "--out", "directory")


def test_realtime_refuses_a_file_as_out_before_running(tmp_path):
    f = tmp_path / "taken"
    f.write_text("keep me")
    r = runner.invoke(app, ["realtime", "--scenario", "bump", "--duration", "0.01", "--out", str(f)])
    _one_error(r, "--out", "non-folder")
    assert f.read_text() == "keep me"


def test_atomic_write_over_a_folder_is_refused_and_leaves_it(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(NotWritableError, match="not a regular file"):
        atomic_write_text(tmp_path / "d", "x")
    assert (tmp_path / "d").is_dir() and not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_a_stage_on_a_mistyped_study_creates_nothing(tmp_path):
    typo = tmp_path / "typo" / "deep"
    with pytest.raises(ValidationError, match="is not a directory"), study_lock(typo, "validate", create=False):
        pass
    assert not (tmp_path / "typo").exists()
    with study_lock(typo, "sample"):          # the stage that starts a study makes it
        assert typo.is_dir()


def test_a_finished_run_with_non_finite_values_is_refused():
    import numpy as np
    import pandas as pd

    from surrosim.cli import _check_finished
    from surrosim.errors import SurrosimError

    good = pd.DataFrame({"time": [0.0, 0.001], "bounce": [0.0, 0.01], "gear": ["1", "1"]})
    _check_finished(good, "the reference")
    bad = good.assign(bounce=[0.0, np.inf])
    with pytest.raises(SurrosimError, match=r"'bounce' = inf at row 1; nothing was written"):
        _check_finished(bad, "the reference")
