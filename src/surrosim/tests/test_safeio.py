"""Safe model files: bit-identical round trip, refusal of corrupt, truncated and foreign files."""

import io
import json
import zipfile

import numpy as np
import pytest

from surrosim._safeio import atomic_write_json, digest, load_arrays, save_arrays
from surrosim.errors import ModelFileError


def _arrays():
    rng = np.random.default_rng(0)
    return {"w": rng.normal(size=(7, 3)), "idx": np.arange(5, dtype=np.int64), "mask": np.array([True, False])}


def test_round_trip_is_bit_identical(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "surrogate/Test", {"degree": 3, "names": ["a", "b"]}, _arrays())
    meta, arrays = load_arrays(p, kind="surrogate/Test")
    assert meta == {"degree": 3, "names": ["a", "b"]}
    for k, a in _arrays().items():
        assert arrays[k].dtype == a.dtype and np.array_equal(arrays[k], a)
        assert arrays[k].tobytes() == a.tobytes()


def test_wrong_kind_foreign_and_missing_files_are_refused(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "surrogate/Test", {}, _arrays())
    with pytest.raises(ModelFileError, match="holds 'surrogate/Test', expected 'gsbm'"):
        load_arrays(p, kind="gsbm")
    np.savez(tmp_path / "plain.npz", a=np.ones(3))
    with pytest.raises(ModelFileError, match="no __header__.json"):
        load_arrays(tmp_path / "plain.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(ModelFileError, match="not a zip archive"):
        load_arrays(tmp_path / "text.npz")
    with pytest.raises(ModelFileError, match="no such file"):
        load_arrays(tmp_path / "absent.npz")


def test_truncated_and_corrupted_files_are_refused(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "k", {"a": 1}, _arrays())
    data = p.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError):
        load_arrays(tmp_path / "trunc.npz")
    # flip one byte inside an array's payload: the hash catches it
    with zipfile.ZipFile(p) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    w = bytearray(members["w.npy"])
    w[-1] ^= 0xFF
    members["w.npy"] = bytes(w)
    with zipfile.ZipFile(tmp_path / "flip.npz", "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    with pytest.raises(ModelFileError, match="array 'w' does not match"):
        load_arrays(tmp_path / "flip.npz")
    # edited metadata is refused too
    head = json.loads(members["__header__.json"])
    head["meta"]["a"] = 2
    members["__header__.json"] = json.dumps(head).encode()
    members["w.npy"] = bytes(w)
    with zipfile.ZipFile(tmp_path / "edit.npz", "w") as zf:
        for n, b in members.items():
            zf.writestr(n, b)
    with pytest.raises(ModelFileError, match="metadata does not match its hash"):
        load_arrays(tmp_path / "edit.npz")


def test_object_arrays_are_never_written(tmp_path):
    with pytest.raises(ModelFileError, match="dtype object"):
        save_arrays(tmp_path / "o.npz", "k", {}, {"o": np.array([{"a": 1}], dtype=object)})


def test_atomic_write_leaves_old_file_on_failure(tmp_path):
    p = tmp_path / "m.json"
    atomic_write_json(p, {"a": 1})
    with pytest.raises(ValueError):
        atomic_write_json(p, {"a": float("nan")})
    assert json.loads(p.read_text()) == {"a": 1}
    assert [f.name for f in tmp_path.iterdir()] == ["m.json"]


# ------------------------------------------------------------- sizes bounded before reading
def _members(path):
    with zipfile.ZipFile(path) as zf:
        return {n: zf.read(n) for n in zf.namelist()}


def _write_zip(path, members, compress=()):
    with zipfile.ZipFile(path, "w") as zf:
        for n, b in members:
            zf.writestr(n, b, compress_type=zipfile.ZIP_DEFLATED if n in compress else zipfile.ZIP_STORED)
    return path


def test_a_compressed_member_is_refused_before_it_is_inflated(tmp_path):
    # a small file whose member inflates to 16 MiB (a bomb at scale: 2 MB on disk, 1 GiB in memory)
    big = {"w": np.zeros(2**21)}
    p = save_arrays(tmp_path / "m.npz", "k", {}, big)
    bomb = _write_zip(tmp_path / "bomb.npz", _members(p).items(), compress={"w.npy"})
    assert bomb.stat().st_size < 2**20
    with pytest.raises(ModelFileError, match=r"member 'w.npy' declares 16777344 bytes, stored compressed"):
        load_arrays(bomb)


def test_declared_array_bytes_over_the_limit_are_refused_before_reading(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "k", {}, _arrays())
    assert load_arrays(p, max_bytes=7 * 3 * 8 + 5 * 8 + 2)[1]["w"].shape == (7, 3)
    with pytest.raises(ModelFileError, match=r"declares 210 bytes of arrays, more than the limit of 100 bytes"):
        load_arrays(p, max_bytes=100)
    members = _members(p)
    head = json.loads(members["__header__.json"])
    head["arrays"]["w"]["shape"] = [2**40, 2**20]
    members["__header__.json"] = json.dumps(head).encode()
    with pytest.raises(ModelFileError, match="more than the limit"):
        load_arrays(_write_zip(tmp_path / "huge.npz", members.items()))
    head["arrays"]["w"]["shape"] = [-1, 3]
    members["__header__.json"] = json.dumps(head).encode()
    with pytest.raises(ModelFileError, match=r"array 'w' declares shape \[-1, 3\], expected a list of sizes"):
        load_arrays(_write_zip(tmp_path / "negative.npz", members.items()))


def test_a_member_larger_than_its_declared_array_is_refused(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "k", {}, _arrays())
    members = _members(p)
    members["w.npy"] += b"\0" * 4096          # same array, same hash, 4 kB of trailing payload
    with pytest.raises(ModelFileError, match=r"member 'w.npy' is 4392 bytes, expected 296"):
        load_arrays(_write_zip(tmp_path / "padded.npz", members.items()))


def test_undeclared_and_repeated_members_are_refused(tmp_path):
    p = save_arrays(tmp_path / "m.npz", "k", {}, _arrays())
    members = _members(p)
    with pytest.raises(ModelFileError, match=r"members \['payload.bin'\] are not declared in the header"):
        load_arrays(_write_zip(tmp_path / "extra.npz", [*members.items(), ("payload.bin", b"x" * 10)]))
    with pytest.warns(UserWarning, match="Duplicate name"):
        twice = _write_zip(tmp_path / "twice.npz", [*members.items(), ("w.npy", members["w.npy"])])
    with pytest.raises(ModelFileError, match="a member name appears twice"):
        load_arrays(twice)


# ------------------------------------------------------------------------------ signing
def test_with_a_key_files_are_signed_and_only_files_signed_with_it_load(tmp_path, monkeypatch):
    monkeypatch.delenv("SURROSIM_MODEL_KEY", raising=False)
    unsigned = save_arrays(tmp_path / "unsigned.npz", "k", {"a": 1}, _arrays())
    monkeypatch.setenv("SURROSIM_MODEL_KEY", "team secret")
    signed = save_arrays(tmp_path / "signed.npz", "k", {"a": 1}, _arrays())
    meta, arrays = load_arrays(signed)
    assert meta == {"a": 1} and np.array_equal(arrays["w"], _arrays()["w"])
    with pytest.raises(ModelFileError, match="unsigned.npz.*not signed, and SURROSIM_MODEL_KEY is set"):
        load_arrays(unsigned)
    # an edit re-hashed by someone without the key: the hashes pass, the signature does not
    members = _members(signed)
    head = json.loads(members["__header__.json"])
    w = np.load(io.BytesIO(members["w.npy"]))
    w[0, 0] = np.nan
    buf = io.BytesIO()
    np.save(buf, w)
    members["w.npy"] = buf.getvalue()
    head["arrays"]["w"]["sha256"] = digest(w)
    members["__header__.json"] = json.dumps(head).encode()
    edited = _write_zip(tmp_path / "edited.npz", members.items())
    with pytest.raises(ModelFileError, match="signature does not match the key in SURROSIM_MODEL_KEY"):
        load_arrays(edited)
    monkeypatch.setenv("SURROSIM_MODEL_KEY", "another key")
    with pytest.raises(ModelFileError, match="signature does not match"):
        load_arrays(signed)
    monkeypatch.delenv("SURROSIM_MODEL_KEY")
    assert load_arrays(signed)[0] == load_arrays(unsigned)[0] == {"a": 1}   # no key: as without signing
    assert np.isnan(load_arrays(edited)[1]["w"][0, 0])   # ... and the content checks are the loaders' job
