"""One writer per study or output file: a second process is refused by name, a killed holder never blocks."""

import os
import signal

import pytest

from surrosim._lock import STUDY_LOCK, file_lock, lock_holder, study_lock
from surrosim.errors import LockError, NotWritableError
from surrosim.testing import hold_lock


def test_a_second_writer_is_refused_naming_the_first_then_goes_ahead(tmp_path):
    study = tmp_path / "study"
    p = hold_lock("study", study)
    try:
        with pytest.raises(LockError) as info, study_lock(study, "build"):
            pass
        msg = str(info.value)
        assert f"process {p.pid} on" in msg and f"-c study {study}" in msg and "since" in msg, msg
        assert lock_holder(study / STUDY_LOCK)["pid"] == p.pid
    finally:
        p.communicate("")               # the holder finishes normally: releases and removes its lock file
    assert not (study / STUDY_LOCK).exists()
    with study_lock(study, "build") as first:
        assert first and lock_holder(study / STUDY_LOCK)["pid"] == os.getpid()
    assert not (study / STUDY_LOCK).exists()


def test_a_holder_killed_with_sigkill_leaves_a_file_that_does_not_block(tmp_path):
    out = tmp_path / "run.csv"
    p = hold_lock("file", out)
    with pytest.raises(LockError, match=f"process {p.pid} on"), file_lock(out, "simulate"):
        pass
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    leftover = tmp_path / ".run.csv.lock"
    assert leftover.is_file() and lock_holder(leftover)["pid"] == p.pid
    with file_lock(out, "simulate"):
        assert lock_holder(leftover)["pid"] == os.getpid()


def test_nested_locks_in_one_process_and_an_unwritable_place(tmp_path):
    with study_lock(tmp_path, "build") as outer, study_lock(tmp_path, "fit") as inner:
        assert outer and not inner
    assert not (tmp_path / STUDY_LOCK).exists()
    (tmp_path / "file").write_text("x")       # a folder that cannot exist: works as root too
    with pytest.raises(NotWritableError, match="cannot create study .*; give --out"):
        with study_lock(tmp_path / "file" / "study", "validate", hint="give --out DIR"):
            pass
