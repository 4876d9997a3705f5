"""Writing a study: options checked before anything is written, one writer at a time, stale parts cleared,
unwritable studies refused up front (also as root), a missing GSBM assembled only where it can be."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from surrosim._lock import STUDY_LOCK
from surrosim.cli import app
from surrosim.errors import LockError, NotWritableError, ValidationError
from surrosim.pipeline.build import BUILD_FILE, STAGES, _options_sha, build_vehicle
from surrosim.testing import hold_lock

runner = CliRunner()


def _fake_study(root: Path, *, quick: bool, seed: int = 0, stages=STAGES) -> Path:
    """A study as a finished (or partly finished) build leaves it, with placeholder artefacts."""
    opts = {"quick": quick, "seed": seed}
    done = {s: {"wall_s": 1.0, "budget_s": 10, "over_budget": False} for s in stages}
    files = {BUILD_FILE: json.dumps({"format": 1, "options": opts, "options_sha256": _options_sha(opts),
                                     "stages": done}),
             "analysis.json": "{}", "metrics.json": json.dumps({"analysis": {}}), "figures/dsm.png": "png",
             "training/submodel_1.parquet": "parquet", "models/gsbm.npz": "npz"}
    for name, text in files.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(text)
    return root


def _snapshot(root: Path) -> dict[str, tuple[bytes | None, int, int]]:
    """Every entry's bytes, mtime and mode (folders too: a file created and deleted again changes theirs)."""
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None, p.stat().st_mtime_ns, p.stat().st_mode)
            for p in sorted([root, *root.rglob("*")])}


@pytest.mark.parametrize("quick, seed", [(True, 0), (False, 3)])
def test_build_with_other_options_changes_nothing_and_says_how_to_proceed(tmp_path, quick, seed):
    study = _fake_study(tmp_path / "study", quick=False, stages=STAGES[:2])
    before = _snapshot(study)
    with pytest.raises(ValidationError, match=r"built with options \{\"quick\": false, \"seed\": 0\}.*nothing was "
                                              r"changed\. Give another --out, or delete the study"):
        build_vehicle(study, quick=quick, seed=seed)
    assert _snapshot(study) == before
    r = runner.invoke(app, ["build", "--quick", "--out", str(study)])
    assert r.exit_code == 2 and "error:" in r.output and "another --out" in " ".join(r.output.split())
    assert _snapshot(study) == before


def test_build_into_a_folder_that_is_not_a_study_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValidationError, match=r"holds \['notes.txt'\] but no build.json"):
        build_vehicle(tmp_path, quick=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_resume_clears_parts_a_killed_writer_left_and_reruns_nothing(tmp_path):
    study = _fake_study(tmp_path / "study", quick=True)
    stale = study / "training" / ".submodel_1.parquet.k9x_2mzq.part"
    stale.write_bytes(b"")                                   # what kill -9 during a write leaves
    res = build_vehicle(study, quick=True)                   # every stage finished: only the resume's checks run
    assert not stale.exists() and list(res.stages) == list(STAGES)
    assert (study / "training" / "submodel_1.parquet").read_text() == "parquet"




@pytest.mark.parametrize("args", [["simulate", "accel-brake", "--out", "{out}.csv"],
                                  ["scenarios", "--export", "bump", "--out", "{out}.csv"],
                                  ["export-fmu", "{study}", "--out", "{out}.csv"]])
def test_out_file_writers_refuse_a_file_another_process_writes(tmp_path, args):
    target = tmp_path / "out.csv"
    target.write_text("first result")
    p = hold_lock("file", target)
    try:
        r = runner.invoke(app, [a.format(out=tmp_path / "out", study=tmp_path) for a in args])
    finally:
        p.communicate("")
    msg = " ".join(r.output.split())
    assert r.exit_code == 2 and f"is being written by process {p.pid}" in msg and "wrote" not in msg, msg
    assert target.read_text() == "first result"


def test_a_second_build_on_the_same_study_is_refused_naming_the_first(tmp_path):
    study = _fake_study(tmp_path / "study", quick=True)
    stale = study / ".metrics.json.abcdefgh.part"
    stale.write_bytes(b"")
    p = hold_lock("study", study)
    try:
        with pytest.raises(LockError, match=f"study .* is being written by process {p.pid} on .*since"):
            build_vehicle(study, quick=True)
        assert stale.exists()                                # the holder's files are left alone
        r = runner.invoke(app, ["sample", "--quick", "--out", str(study)])
        assert r.exit_code == 2 and f"process {p.pid}" in r.output
    finally:
        p.communicate("")
    build_vehicle(study, quick=True)
    assert not stale.exists() and not (study / STUDY_LOCK).exists()


def _as_other_user(fn) -> str:
    """``fn()`` (a str), or ``"TypeName: message"`` of what it raised, from a forked child that runs as an
    unprivileged user when we are root.

    Root ignores file modes, so a read-only study is only read-only to someone else; the child is
    forked (what it needs is imported already) because the interpreter may not be readable by that user.
    """
    rfd, wfd = os.pipe()
    pid = os.fork()
    if pid == 0:                                   # child: report through the pipe, never return into pytest
        try:
            os.close(rfd)
            if os.geteuid() == 0:
                os.setegid(65534)
                os.seteuid(65534)                  # drops CAP_DAC_OVERRIDE: modes apply
            try:
                text = fn()
            except Exception as exc:
                text = f"{type(exc).__name__}: {exc}"
            os.write(wfd, text.encode())
        finally:
            os._exit(0)
    os.close(wfd)
    with os.fdopen(rfd, "rb") as fh:
        data = fh.read()
    os.waitpid(pid, 0)
    return " ".join(data.decode().split())


def _cli(args: list[str]) -> str:
    r = runner.invoke(app, args)
    return f"exit {r.exit_code}: {r.output} {r.exception!r}"


@pytest.fixture
def read_only_study():
    """A study folder that its user cannot write (modes 0555/0444), readable by an unprivileged user."""
    base = Path(tempfile.mkdtemp(prefix="surrosim-ro-"))
    base.chmod(0o755)
    study = _fake_study(base / "study", quick=True)
    (study / "models" / "gsbm.npz").unlink()
    for p in [*study.rglob("*"), study]:
        p.chmod(0o555 if p.is_dir() else 0o444)
    yield study
    for p in [study, *study.rglob("*")]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    shutil.rmtree(base)


def test_validate_on_a_read_only_study_fails_at_once_suggesting_out(read_only_study):
    before = _snapshot(read_only_study)
    msg = _as_other_user(lambda: _cli(["validate", str(read_only_study), "--free-run", "0"]))
    assert msg.startswith("exit 2:") and "error: validate: cannot write study" in msg, msg
    assert "--out DIR" in msg and STUDY_LOCK in msg and "Traceback" not in msg
    assert _snapshot(read_only_study) == before


def test_a_read_only_study_without_its_gsbm_is_a_clear_error(read_only_study, caplog):
    from surrosim.pipeline.assemble import VehicleGSBM

    msg = _as_other_user(lambda: repr(VehicleGSBM(read_only_study)))
    assert msg.startswith("NotWritableError: VehicleGSBM: study"), msg
    assert "has no assembled GSBM (models/gsbm.npz) and cannot get one there" in msg and "writable" in msg


@pytest.mark.slow
def test_a_missing_gsbm_is_assembled_and_said_so(quick_study, tmp_path, caplog):
    from surrosim.pipeline.assemble import GSBM_FILE, VehicleGSBM

    study = tmp_path / "study"
    shutil.copytree(quick_study, study)
    (study / "models" / GSBM_FILE).unlink()
    with caplog.at_level("WARNING"):
        m = VehicleGSBM(study)
    assert (study / "models" / GSBM_FILE).is_file() and m.dt > 0
    assert any("has no models/gsbm.npz; assembling it there" in r.getMessage() for r in caplog.records)


def test_validate_refuses_a_study_another_process_writes(tmp_path):
    from surrosim.pipeline.validate import validate_study

    study = _fake_study(tmp_path / "study", quick=True)
    p = hold_lock("study", study)
    try:
        with pytest.raises(LockError, match=f"validate: study .* is being written by process {p.pid}"):
            validate_study(study)
    finally:
        p.communicate("")


def test_an_unwritable_out_folder_is_refused_before_any_work(tmp_path):
    (tmp_path / "file").write_text("x")
    study = _fake_study(tmp_path / "study", quick=True)
    from surrosim.pipeline.validate import validate_study

    with pytest.raises(NotWritableError, match="validate: cannot create output folder .*file/out.*Not a directory"):
        validate_study(study, out_dir=tmp_path / "file" / "out")
