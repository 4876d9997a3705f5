"""Generated modules: written by hash into the cache, imported only when the file is what was generated."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from surrosim._codegen import generated_module, importable
from surrosim.surrogates._fast import eval_polynomial

_BODY = """
@njit(cache=CACHE)
def twice(x):
    return 2.0 * helper(x)
"""


@njit(cache=True)
def helper(x):
    return x + 1.0


def test_a_module_is_written_once_by_hash_and_reused(monkeypatch, tmp_path):
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path))
    ns = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    path = Path(ns["__file__"])
    assert path.parent == tmp_path / "gsbm" and path.name.startswith("gsbm_") and path.suffix == ".py"
    assert ns["twice"](1.5) == 5.0
    assert path.read_text() == ns["__source__"] and "# surrosim.tests.test_codegen: " in ns["__source__"]
    again = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    assert again["twice"] is ns["twice"] and len(list(path.parent.glob("gsbm_*.py"))) == 1


def test_an_edited_file_is_replaced_before_anything_in_it_runs(monkeypatch, tmp_path):
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path))
    ns = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    path = Path(ns["__file__"])
    modname = ns["__name__"]
    del sys.modules[modname]
    path.write_text("import os\nos.environ['SURROSIM_PWNED'] = '1'\n" + ns["__source__"])
    monkeypatch.delenv("SURROSIM_PWNED", raising=False)
    fresh = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    import os

    assert "SURROSIM_PWNED" not in os.environ
    assert path.read_text() == fresh["__source__"] and fresh["twice"](0.0) == 2.0


def test_a_closure_or_an_unwritable_folder_compiles_in_memory(monkeypatch, tmp_path, caplog):
    def make():
        @njit
        def inner(x):
            return x + 1.0
        return inner

    closure = make()
    assert importable(closure) is None and importable(eval_polynomial) == ("surrosim.surrogates._fast",
                                                                          "eval_polynomial")
    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path))
    ns = generated_module("gsbm", "a test", _BODY, {"helper": closure})
    assert "__file__" not in ns and ns["twice"](1.0) == 4.0 and not (tmp_path / "gsbm").exists()
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("SURROSIM_CACHE", str(blocker))   # a file where the folder should be
    ns = generated_module("gsbm", "another test", _BODY.replace("2.0", "3.0"), {"helper": helper})
    assert "__file__" not in ns and ns["twice"](1.0) == 6.0
    assert "cannot use the step cache" in caplog.text


@pytest.mark.parametrize("bad", [np.zeros(3)])
def test_importable_refuses_what_is_not_a_dispatcher(bad):
    assert importable(bad) is None and importable(len) is None


def test_a_planted_bytecode_file_beside_the_source_never_runs(monkeypatch, tmp_path):
    import importlib.util
    import os
    from importlib import _bootstrap_external

    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path))
    monkeypatch.delenv("SURROSIM_PWNED", raising=False)
    ns = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    path = Path(ns["__file__"])
    del sys.modules[ns["__name__"]]
    st = path.stat()   # a .pyc that matches the file's time and size is what an import would run
    evil = compile("import os\nos.environ['SURROSIM_PWNED'] = '1'\n", str(path), "exec")
    pyc = Path(importlib.util.cache_from_source(str(path)))
    pyc.parent.mkdir(exist_ok=True)
    pyc.write_bytes(_bootstrap_external._code_to_timestamp_pyc(evil, st.st_mtime, st.st_size))
    fresh = generated_module("gsbm", "a test", _BODY, {"helper": helper})
    assert "SURROSIM_PWNED" not in os.environ and fresh["twice"](1.0) == 4.0
