"""Files written atomically honour the umask like ``open()`` does, keep a replaced file's mode, and leave no stale parts."""

import os
import stat

import pytest

from surrosim._safeio import atomic_write_text, current_umask, remove_stale_parts, save_arrays


@pytest.fixture
def umask():
    """Set the process umask for one test, restore it afterwards."""
    old = os.umask(0o022)
    os.umask(old)
    yield lambda m: os.umask(m)
    os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_new_files_get_0666_less_the_umask(tmp_path, umask, mask):
    umask(mask)
    assert current_umask() == mask
    text = atomic_write_text(tmp_path / "a.txt", "x")
    model = save_arrays(tmp_path / "m.npz", "test", {}, {})
    with open(tmp_path / "plain.txt", "w") as fh:     # what the tools surrosim replaces would give
        fh.write("x")
    assert _mode(text) == _mode(model) == _mode(tmp_path / "plain.txt") == 0o666 & ~mask


def test_rewriting_keeps_the_mode_the_user_set(tmp_path, umask):
    umask(0o077)
    p = atomic_write_text(tmp_path / "a.txt", "one")
    os.chmod(p, 0o644)
    atomic_write_text(p, "two")
    assert _mode(p) == 0o644 and p.read_text() == "two"
    os.chmod(p, 0o600)
    umask(0o022)
    atomic_write_text(p, "three")
    assert _mode(p) == 0o600


def test_stale_parts_are_removed_and_finished_files_kept(tmp_path):
    (tmp_path / "training").mkdir()
    stale = tmp_path / "training" / ".submodel_1.parquet.abc12_9z.part"
    stale.write_bytes(b"")
    also = tmp_path / ".metrics.json.k3j4h5g6.part"
    also.write_bytes(b"{")
    (tmp_path / "dataset" / "config-abc").mkdir(parents=True)
    deep = tmp_path / "dataset" / "config-abc" / ".r0001.parquet.qwertyui.part"
    deep.write_bytes(b"")
    keep = [tmp_path / "training" / "submodel_1.parquet", tmp_path / "notes.part", tmp_path / ".draft.part",
            tmp_path / ".hidden"]
    for k in keep:
        k.write_bytes(b"data")
    assert sorted(remove_stale_parts(tmp_path)) == sorted([stale, also, deep])
    assert not stale.exists() and not also.exists() and not deep.exists() and all(k.read_bytes() == b"data" for k in keep)
