"""surrosim init: a study file from the ports that loads and names every input with its unit and range."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from surrosim.errors import StudyError
from surrosim.study import Study, init_study

TOY = Path(__file__).parent / "toy"


def test_init_writes_a_loadable_study_from_the_ports(tmp_path, monkeypatch):
    (tmp_path / "toy_model.py").write_text((TOY / "toy_model.py").read_text(encoding="utf-8"), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    out = init_study("toy_model:make_system", tmp_path / "study.toml")
    doc = tomllib.loads(out.read_text(encoding="utf-8"))
    assert doc["inputs"] == {"force": {"unit": "N", "range": [-50.0, 50.0], "excite": ["aprbs", "chirp", "smooth"]}}
    assert set(doc["outputs"]) == {"position", "velocity", "spring_force", "measured"}
    assert doc["outputs"]["spring_force"]["floor"] == pytest.approx(3.0)   # 5 % of the port's 60 N
    assert doc["fit"]["families"] == ["Polynomial", "MARS", "ANN", "RBF", "Kriging"]   # the registry's defaults
    s = Study.from_toml(out)                                               # checked against the system too
    assert s.name == "toy_model" and s.input_names == ("force",)
    with pytest.raises(StudyError, match="exists already"):
        init_study("toy_model:make_system", out)


def test_init_names_a_factory_it_cannot_use(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(StudyError, match="cannot be imported"):
        init_study("nowhere_to_be_found:make", tmp_path / "s.toml")
    with pytest.raises(StudyError, match="expected 'package.module:function'"):
        init_study("no colon here", tmp_path / "s.toml")
    assert not (tmp_path / "s.toml").exists()


def test_init_into_another_folder_points_the_path_back_at_the_factory(tmp_path, monkeypatch):
    (tmp_path / "toy_model.py").write_text((TOY / "toy_model.py").read_text(encoding="utf-8"), encoding="utf-8")
    monkeypatch.chdir(tmp_path)
    out = init_study("toy_model:make_system", tmp_path / "studies" / "toy.toml") if (tmp_path / "studies").mkdir() is None else None
    assert tomllib.loads(out.read_text(encoding="utf-8"))["system"]["path"] == [".."]
    assert Study.from_toml(out).input_names == ("force",)
