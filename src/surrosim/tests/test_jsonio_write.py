"""The one JSON writer: plain data (non-finite floats as null), strict text, atomic files."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from surrosim._jsonio import read_json, to_json_data, to_json_text, write_json
from surrosim.errors import NotWritableError
from surrosim.pipeline.report import jsonable


def test_non_finite_floats_become_none_at_any_depth():
    doc = {"a": math.inf, "b": [np.float64("nan"), {"c": -np.inf, "d": 1.5}], "e": (np.float32(2.0), None)}
    assert to_json_data(doc) == {"a": None, "b": [None, {"c": None, "d": 1.5}], "e": [2.0, None]}


def test_numpy_paths_and_keys_become_plain_python():
    got = to_json_data({1: np.arange(3), "n": np.int64(7), "ok": np.bool_(True), "m": np.array([[1.0, np.inf]]),
                        "p": Path("runs") / "x.json", "z": np.array(4.0)})
    assert got == {"1": [0, 1, 2], "n": 7, "ok": True, "m": [[1.0, None]], "p": "runs/x.json", "z": 4.0}
    assert type(got["n"]) is int and type(got["ok"]) is bool and type(got["z"]) is float


def test_finite_data_passes_unchanged_and_the_report_name_is_the_same_function():
    doc = {"x": [1, 2.5, "s", None, True], "y": {"z": -0.0}}
    assert to_json_data(doc) == doc
    assert jsonable is to_json_data


def test_text_is_strict_json_with_null_for_infinity():
    text = to_json_text({"speedup": math.inf, "t": 1e-3})
    assert "Infinity" not in text and "NaN" not in text
    assert json.loads(text) == {"speedup": None, "t": 1e-3}
    assert to_json_text([1, 2], indent=None) == "[1, 2]"


def test_write_json_writes_indent_one_with_a_final_newline_and_reads_back(tmp_path):
    p = write_json(tmp_path / "sub" / "doc.json", {"a": np.float64(np.nan), "b": (1, 2)})
    assert p == tmp_path / "sub" / "doc.json"
    assert p.read_text(encoding="utf-8") == '{\n "a": null,\n "b": [\n  1,\n  2\n ]\n}\n'
    assert read_json(p) == {"a": None, "b": [1, 2]}
    assert [q.name for q in p.parent.iterdir()] == ["doc.json"]   # no temporary left behind


def test_write_json_replaces_a_file_and_refuses_a_directory(tmp_path):
    p = tmp_path / "doc.json"
    write_json(p, {"v": 1})
    write_json(p, {"v": 2})
    assert read_json(p) == {"v": 2}
    (tmp_path / "d").mkdir()
    with pytest.raises(NotWritableError, match="not a regular file"):
        write_json(tmp_path / "d", {"v": 3})
