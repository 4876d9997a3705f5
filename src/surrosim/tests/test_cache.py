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


def test_value_digest_tells_plain_values_apart_exactly_and_refuses_what_is_not_data():
    import dataclasses
    from typing import NamedTuple

    import numpy as np
    import pytest

    from surrosim._cache import value_digest

    @dataclasses.dataclass(frozen=True)
    class D:
        a: float
        b: np.ndarray

    class N(NamedTuple):
        a: float
        b: tuple

    x = np.arange(6.0).reshape(2, 3)
    base = [D(0.1, x), N(1.0, (1, "s")), {"k": 2, "j": None}]
    assert value_digest(base) == value_digest([D(0.1, x.copy()), N(1.0, (1, "s")), {"j": None, "k": 2}])
    assert value_digest(np.asfortranarray(x)) == value_digest(x)            # the values, not the layout
    for other in ([D(float(np.nextafter(0.1, 1.0)), x), *base[1:]],   # one ulp
                  [D(0.1, x.reshape(3, 2)), *base[1:]], [D(0.1, x.astype(np.float32)), *base[1:]],
                  [base[0], N(1.0, (1, "t")), base[2]], [base[0], (1.0, (1, "s")), base[2]],
                  [*base[:2], {"k": 2.0, "j": None}]):
        assert value_digest(other) != value_digest(base)
    for bad in (object(), [lambda: 0], np.array([None, 1], dtype=object)):
        with pytest.raises(TypeError, match="value_digest"):
            value_digest(bad)


def test_source_digest_changes_with_a_file_of_the_package(tmp_path, monkeypatch):
    import surrosim._cache as cache

    pkg = tmp_path / "surrosim"
    (pkg / "vehicle").mkdir(parents=True)
    (pkg / "vehicle" / "a.py").write_text("x = 1\n")
    monkeypatch.setattr(cache, "__file__", str(pkg / "_cache.py"))
    first = cache.source_digest("vehicle")
    assert cache.source_digest("vehicle") == first
    (pkg / "vehicle" / "a.py").write_text("x = 2\n")
    assert cache.source_digest("vehicle") != first
