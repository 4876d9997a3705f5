"""Parquet parts: atomic writes, metadata, deterministic concatenation, config-hashed manifests."""

import os

import numpy as np
import pandas as pd
import pytest

from surrosim.sampling import (
    DatasetError,
    StudyDataset,
    config_hash,
    finished_parts,
    read_dataset,
    read_part,
    write_part,
)


def _data(k, n=5):
    return {"scenario": np.full(n, f"s{k}", dtype=object), "time": np.arange(n) * 1e-3,
            "value": np.arange(n, dtype=float) + 10 * k}


def test_part_round_trip_with_metadata(tmp_path):
    write_part(tmp_path / "a.parquet", _data(1), {"seed": 3, "dt": 1e-3, "names": ("x", "y")})
    table, meta = read_part(tmp_path / "a.parquet")
    assert meta == {"seed": 3, "dt": 1e-3, "names": ["x", "y"]}
    np.testing.assert_array_equal(table.column("value").to_numpy(), _data(1)["value"])
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


def test_unfinished_part_is_never_read(tmp_path):
    write_part(tmp_path / "s2.parquet", _data(2))
    write_part(tmp_path / "s1.parquet", _data(1))
    # what a writer killed mid-write leaves: a temporary name, possibly valid Parquet bytes
    (tmp_path / ".s0.parquet.x1y2.part").write_bytes((tmp_path / "s1.parquet").read_bytes())
    (tmp_path / ".s3.parquet.abcd.part").write_bytes(b"PAR1 truncated")
    assert [p.name for p in finished_parts(tmp_path)] == ["s1.parquet", "s2.parquet"]
    df = read_dataset(tmp_path)
    assert list(df["scenario"].unique()) == ["s1", "s2"]          # file-name order
    pd.testing.assert_frame_equal(df, read_dataset(tmp_path))


def test_failed_write_leaves_nothing(tmp_path):
    with pytest.raises(DatasetError, match="rows"):
        write_part(tmp_path / "bad.parquet", {"a": np.zeros(3), "b": np.zeros(4)})
    with pytest.raises(DatasetError, match=r"\.parquet"):
        write_part(tmp_path / "bad.csv", _data(0))
    assert list(tmp_path.iterdir()) == []


def test_read_dataset_refuses_empty_or_mismatched(tmp_path):
    with pytest.raises(DatasetError, match="no finished"):
        read_dataset(tmp_path)
    write_part(tmp_path / "a.parquet", _data(0))
    write_part(tmp_path / "b.parquet", {"other": np.zeros(2)})
    with pytest.raises(DatasetError, match="'b.parquet' has columns"):
        read_dataset(tmp_path)
    with pytest.raises(DatasetError, match="'b.parquet' has no columns"):
        read_dataset(tmp_path, columns=["value"])
    (tmp_path / "b.parquet").unlink()
    assert read_dataset(tmp_path, columns=["value"], as_table=True).column_names == ["value"]


def test_config_hash_is_canonical():
    a = {"seed": 1, "steps": (0.1, 0.01), "model": {"b": 2.0, "a": np.arange(3.0)}}
    b = {"model": {"a": np.arange(3.0), "b": 2.0}, "steps": [0.1, 0.01], "seed": 1}
    assert config_hash(a) == config_hash(b)
    assert config_hash(a) != config_hash({**a, "seed": 2})
    assert config_hash(a) != config_hash({**a, "model": {"a": np.arange(4.0), "b": 2.0}})
    with pytest.raises(DatasetError, match="not finite"):
        config_hash({"x": float("nan")})
    with pytest.raises(DatasetError, match="set"):
        config_hash({"x": {1, 2}})


def test_study_dataset_reuses_same_config_and_refuses_another(tmp_path):
    cfg = {"seed": 0, "model": "plant", "dt": 1e-3}
    ds = StudyDataset(tmp_path / "study", cfg)
    ds.write_part("s000", _data(0))
    again = StudyDataset(tmp_path / "study", dict(cfg))
    assert again.has_part("s000") and again.part_ids() == ["s000"]
    assert read_part(again.part_path("s000"))[1]["config_sha256"] == config_hash(cfg)
    with pytest.raises(DatasetError, match=r"differing keys: \['seed'\]"):
        StudyDataset(tmp_path / "study", {**cfg, "seed": 1})
    other = StudyDataset(tmp_path / "study", {**cfg, "seed": 1}, on_mismatch="subfolder")
    assert other.path.parent == tmp_path / "study" and other.part_ids() == []
    assert StudyDataset(tmp_path / "study", {**cfg, "seed": 1}, on_mismatch="subfolder").path == other.path


def test_study_dataset_refuses_foreign_folders_and_bad_ids(tmp_path):
    write_part(tmp_path / "loose" / "x.parquet", _data(0))
    with pytest.raises(DatasetError, match="no manifest.json"):
        StudyDataset(tmp_path / "loose", {"a": 1})
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "manifest.json").write_text('{"format": "something-else"}')
    with pytest.raises(DatasetError, match="not a surrosim dataset"):
        StudyDataset(tmp_path / "foreign", {"a": 1})
    ds = StudyDataset(tmp_path / "ok", {"a": 1})
    for bad in ("../escape", ".hidden", "a/b", "x.part", ""):
        with pytest.raises(DatasetError, match="part id"):
            ds.part_path(bad)


def test_remove_stale(tmp_path):
    ds = StudyDataset(tmp_path, {"a": 1})
    ds.write_part("s1", _data(1))
    (tmp_path / ".s2.parquet.zz.part").write_bytes(b"half")
    assert ds.remove_stale() == 1
    assert sorted(os.listdir(tmp_path)) == ["manifest.json", "s1.parquet"]


@pytest.mark.parametrize("text, needle", [
    ('{"format": "surrosim-dataset", "version": true}', "version True is not supported"),
    ('{"format": "a", "format": "b"}', "duplicate key 'format'"),
    ("[" * 100_000, "nested deeper"),
], ids=["version-true", "duplicate-key", "deep"])
def test_study_dataset_refuses_a_hostile_manifest(tmp_path, text, needle):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "manifest.json").write_text(text)
    with pytest.raises(DatasetError, match="StudyDataset") as e:
        StudyDataset(tmp_path / "d", {"a": 1})
    assert needle in str(e.value)
