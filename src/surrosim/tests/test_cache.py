"""One cache folder: SURROSIM_CACHE, else ~/.cache/surrosim, with a subfolder per kind of data."""

from pathlib import Path

from surrosim._cache import CACHE_VARIABLE, cache_dir
from surrosim.system._solve import cache_dir as systems_cache_dir


def test_the_variable_names_the_folder(monkeypatch, tmp_path):
    monkeypatch.setenv(CACHE_VARIABLE, str(tmp_path / "c"))
    assert CACHE_VARIABLE == "SURROSIM_CACHE"
    assert cache_dir("analyze") == tmp_path / "c" / "analyze"
    assert systems_cache_dir() == tmp_path / "c" / "systems"
    assert not (tmp_path / "c").exists()   # asking creates nothing


def test_without_the_variable_the_folder_is_under_home(monkeypatch, tmp_path):
    monkeypatch.delenv(CACHE_VARIABLE, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert cache_dir("analyze") == Path(tmp_path) / ".cache" / "surrosim" / "analyze"
    assert systems_cache_dir() == Path(tmp_path) / ".cache" / "surrosim" / "systems"
