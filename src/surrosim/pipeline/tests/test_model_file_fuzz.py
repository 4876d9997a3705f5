"""An edited, re-hashed study GSBM: the CLI ends in one error line, a diverging run in a DivergenceError."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from surrosim.errors import DivergenceError
from surrosim.gsbm.files import _hash
from surrosim.pipeline.assemble import simulate_gsbm
from surrosim.pipeline.validate import validate_study
from surrosim.testing import rehash_model_file

pytestmark = pytest.mark.slow


def _edited_study(quick_study: Path, tmp_path: Path, edit) -> Path:
    """A study folder holding a copy of the quick study's GSBM, edited by ``edit(arrays)`` and re-hashed."""
    study = tmp_path / "study"
    (study / "models").mkdir(parents=True)
    path = study / "models" / "gsbm.npz"
    shutil.copy(quick_study / "models" / "gsbm.npz", path)

    def both(meta, arrays):
        edit(meta["wiring"], arrays)
        meta["model_hash"] = _hash(meta["wiring"], arrays)
    rehash_model_file(path, both)
    return study


def _stage(wiring, output: str) -> int:
    return next(k for k, s in enumerate(wiring["stages"]) if output in s["outputs"])


def test_the_cli_refuses_nan_coefficients_with_one_error_line_and_writes_nothing(quick_study, tmp_path):
    def nan_coef(wiring, arrays):
        name = next(n for n in sorted(arrays) if n.startswith(f"stage{_stage(wiring, 'yaw_rate')}.") and n.endswith("coef"))
        arrays[name] = arrays[name] * np.nan
    study = _edited_study(quick_study, tmp_path, nan_coef)
    out = tmp_path / "x.csv"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).parents[3]), os.environ.get("PYTHONPATH", "")])}
    res = subprocess.run([sys.executable, "-m", "surrosim.cli", "simulate", "bump", "--model", str(study), "--out", str(out)],
                         capture_output=True, text=True, env=env, timeout=600, check=False)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and not out.exists()
    error = " ".join(res.stderr[res.stderr.index("error:"):].split())   # one message (Rich wraps it at 80 columns)
    assert res.stderr.count("error:") == 1 and "gsbm.npz" in error and "'coef' holds nan" in error, res.stderr


def _inf_mean(wiring, arrays):
    """Finite, in range of every load check, but the run overflows: an unbounded output's mean at 1e308."""
    k = _stage(wiring, "longitudinal_acceleration")
    name = next(n for n in sorted(arrays) if n.startswith(f"stage{k}.") and n.endswith("y_mean"))
    arrays[name] = np.full_like(arrays[name], 1e308)


def test_a_run_that_goes_non_finite_is_refused_naming_the_column_and_time(quick_study, tmp_path):
    study = _edited_study(quick_study, tmp_path, _inf_mean)
    with pytest.raises(DivergenceError, match=r"went non-finite on scenario 'bump': 'longitudinal_acceleration' = inf "
                                              r"at t = [0-9.e-]+ s \(step [0-9]+ of 5000\)"):
        simulate_gsbm(study, "bump")
    df = simulate_gsbm(study, "bump", check_finite=False)   # a candidate that diverges can still be scored
    assert not np.all(np.isfinite(df["longitudinal_acceleration"]))
    res = validate_study(study, scenarios=("bump", "sine-steer"), figures=False, lane_change=False,
                         free_run_seconds=0.0, out_dir=tmp_path / "out")
    assert res["accepted"] is False and res["diverged"] == ["bump", "sine-steer"]   # recorded, every scenario run
    assert "went non-finite on scenario 'bump'" in res["scenarios"]["bump"]["diverged"]
