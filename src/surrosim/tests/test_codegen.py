"""Generated modules: written by hash into the cache, imported only when the file is what was generated."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from surrosim._codegen import generated_module, importable, inline_kernels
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


def test_composites_inline_into_a_generated_module_and_give_the_same_numbers(monkeypatch, tmp_path):
    from surrosim.surrogates import Polynomial
    from surrosim.surrogates.residual import Residual
    from surrosim.surrogates.symmetric import Symmetric
    from surrosim.surrogates.tree import Tree

    monkeypatch.setenv("SURROSIM_CACHE", str(tmp_path))
    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, (300, 2))
    Y = np.c_[X[:, 0] ** 3 + 0.2 * X[:, 1], np.abs(X[:, 1])]   # odd in x0 / even in x1 under the mirror below
    sym = Symmetric(Polynomial(degree=3), [0, 1], [-1.0, 1.0], [0, 1], [-1.0, 1.0])
    model = Residual(sym, Tree(max_leaf_nodes=8), random_state=0).fit(X, Y)
    fn, arrays = model.fast_spec()
    assert importable(fn) is None and all(isinstance(a, np.ndarray) for a in arrays)
    inlined = inline_kernels({"_k": fn})
    assert inlined is not None
    composites, leaves = inlined
    assert "def _k(" in composites and "def _k_0(" in composites   # the Symmetric member, by its own name
    assert all(importable(f) is not None for f in leaves.values())
    body = composites + "@njit(cache=CACHE)\ndef apply(A, x, out):\n    _k(" + \
        "".join(f"A[{i}], " for i in range(len(arrays))) + "x, out)\n"
    ns = generated_module("gsbm", "a composite test", "import numpy as np\n\n\n" + body, leaves)
    assert Path(ns["__file__"]).is_file()
    want = model.predict(X)
    got, mem = np.empty_like(want), np.empty_like(want)
    for i, x in enumerate(X):
        ns["apply"](arrays, x, got[i])
        fn(*arrays, x, mem[i])
    np.testing.assert_array_equal(got, mem)                 # the file's composite is the in-memory one
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)   # and the estimator's own prediction


def test_a_composite_over_a_closure_is_not_inlined():
    from surrosim._codegen import composite_kernel

    @njit
    def own(x, out):
        out[0] = x[0]

    fn = composite_kernel("@njit(cache=CACHE, nogil=True)\ndef {name}({a0}x, out):\n    {m0}({a0}x, out)\n", (own,), (0,))
    out = np.zeros(1)
    fn(np.array([2.5]), out)
    assert out[0] == 2.5
    assert inline_kernels({"_k": fn}) is None and inline_kernels({"_k": own}) is None
    assert inline_kernels({"_k": eval_polynomial}) == ("", {"_k": eval_polynomial})
