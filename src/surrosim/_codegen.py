"""Generated Numba modules cached on disk: the one place surrosim compiles source it wrote itself.

A System's macro step (``surrosim.system``) and a GSBM's cascade step (``surrosim.gsbm``) are
generated from their wiring. Numba's disk cache keeps compiled code across processes only for
functions of an importable module, not for closures or ``exec``'d source; so the source is
written to a file in the cache folder (``$SURROSIM_CACHE/<kind>``, see :mod:`surrosim._cache`)
named by its SHA-256. The module is always executed from the source just generated (compiled
with the file's path), never from the file or a bytecode file beside it; the file is rewritten
when its bytes differ. The folder is still trusted as Numba's own cache is: Numba unpickles
its index files there, so whoever can write to it can run code as the user (the default,
``~/.cache/surrosim``, is the user's own).
"""

from __future__ import annotations

import functools
import hashlib
import logging
import sys
import types
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numba

from ._cache import cache_dir
from ._safeio import atomic_write_text

__all__ = ["importable", "generated_module", "composite_kernel", "inline_kernels"]

log = logging.getLogger(__name__)


def importable(fn: Any) -> tuple[str, str] | None:
    """``(module, name)`` of a module-level Numba dispatcher, or None (a closure, a plain function)."""
    py = getattr(fn, "py_func", None)
    if py is None:
        return None
    modname, qual = py.__module__, py.__qualname__
    mod = sys.modules.get(modname)
    if mod is None or "." in qual or "<" in qual or getattr(mod, qual, None) is not fn:
        return None
    return modname, qual


#: Composite kernels by ``id``: ``(kernel, template, members, arity)`` (the kernel kept alive).
_COMPOSITES: dict[int, tuple[Any, str, tuple[Any, ...], tuple[int, ...]]] = {}


def _composite_source(template: str, name: str, members: Sequence[str], arity: Sequence[int]) -> str:
    fields: dict[str, str] = {"name": name}
    for i, (m, n) in enumerate(zip(members, arity, strict=True)):
        fields[f"m{i}"] = m
        fields[f"a{i}"] = "".join(f"m{i}_{j}, " for j in range(n))
    return template.format(**fields)


@functools.cache
def composite_kernel(template: str, members: tuple[Any, ...], arity: tuple[int, ...]) -> Any:
    """A kernel written as source over member kernels, compiled in memory (memoised).

    Parameters
    ----------
    template : str
        One ``@njit(cache=CACHE, nogil=True)`` function ``{name}({a0}{a1}..., own arrays, x, out)``
        that calls member ``i`` as ``{mi}({ai}..., x, out)``: ``{ai}`` expands to the member's
        arrays (``"m0_0, m0_1, "``), so the composite takes its members' arrays flat, in
        order, then its own.
    members : tuple of Numba dispatchers
        Module-level kernels or composites themselves.
    arity : tuple of int
        Arrays each member takes before ``x`` and ``out``.

    Returns
    -------
    Numba dispatcher
        The composite, compiled in this process; :func:`inline_kernels` writes the same
        source into a generated module instead, where it is cached on disk like the rest.
    """
    ns: dict[str, Any] = {"njit": numba.njit, "CACHE": False, **{f"_m{i}": m for i, m in enumerate(members)}}
    src = _composite_source(template, "kernel", [f"_m{i}" for i in range(len(members))], arity)
    exec(compile(src, "<surrosim composite kernel>", "exec"), ns)   # our own template, never from a file
    fn = ns["kernel"]
    _COMPOSITES[id(fn)] = (fn, template, tuple(members), tuple(arity))
    return fn


def inline_kernels(kernels: dict[str, Any]) -> tuple[str, dict[str, Any]] | None:
    """Source defining the composites among ``kernels`` under their names, and the importable leaves.

    Returns ``(source, leaves)`` where ``source`` defines each composite (and its composite
    members, named ``<name>_<i>``) and ``leaves`` maps the remaining names to module-level
    dispatchers, for :func:`generated_module`; None if some kernel is neither (a closure).
    """
    parts: list[str] = []
    leaves: dict[str, Any] = {}

    def put(name: str, fn: Any) -> bool:
        if importable(fn) is not None:
            leaves[name] = fn
            return True
        spec = _COMPOSITES.get(id(fn))
        if spec is None or spec[0] is not fn:
            return False
        _, template, members, arity = spec
        names = [f"{name}_{i}" for i in range(len(members))]
        if not all(put(nm, m) for nm, m in zip(names, members, strict=True)):
            return False
        parts.append(_composite_source(template, name, names, arity))
        return True

    if not all(put(k, f) for k, f in kernels.items()):
        return None
    return "\n\n".join(parts) + ("\n\n" if parts else ""), leaves


def generated_module(kind: str, what: str, body: str, kernels: dict[str, Any]) -> dict[str, Any]:
    """Compile ``body`` with ``kernels`` as globals, through a cached file when possible.

    Parameters
    ----------
    kind : str
        Cache subfolder and file prefix (``"systems"``: ``system_<hash>.py``; ``"gsbm"``).
    what : str
        What the source is, for its header and for messages.
    body : str
        The source; its decorators read ``njit`` and the flag ``CACHE``.
    kernels : dict
        Global name -> Numba dispatcher the body calls.

    Returns
    -------
    dict
        The module's namespace, with ``__source__`` the full source.

    Notes
    -----
    The file imports every kernel from its module and records the SHA-256 of those modules'
    sources, so a changed kernel gives a new file (Numba's cache does not track callees).
    Where a kernel is not importable (a closure), or the cache folder cannot be written, the
    body is compiled in memory, uncached.
    """
    refs = {k: importable(f) for k, f in kernels.items()}
    if all(r is not None for r in refs.values()):
        modname = None
        try:
            stamps, imports = [], ["from numba import njit", "", "CACHE = True"]
            for k, (mod, qual) in sorted(refs.items()):
                imports.append(f"from {mod} import {qual} as {k}")
                src_file = getattr(sys.modules[mod], "__file__", None)
                digest = hashlib.sha256(Path(src_file).read_bytes()).hexdigest() if src_file else "none"
                stamps.append(f"# {mod}: {digest}")
            source = f"# generated by surrosim for {what}\n" + "\n".join(stamps) + "\n" + "\n".join(imports) + \
                "\n\n\n" + body
            h = hashlib.sha256(source.encode()).hexdigest()[:20]
            prefix = kind.rstrip("s")
            path = cache_dir(kind) / f"{prefix}_{h}.py"
            modname = f"_surrosim_{prefix}_{h}"
            module = sys.modules.get(modname)
            if module is None or getattr(module, "__file__", None) != str(path):   # new, or from another cache folder
                if not path.is_file() or path.read_bytes() != source.encode():
                    atomic_write_text(path, source)
                # run the source checked here, not what the file (or a bytecode file beside it) holds
                # now: Numba's cache needs the file only to key its entries by path and time
                module = types.ModuleType(modname)
                module.__file__ = str(path)
                sys.modules[modname] = module   # Numba's cache finds its globals by module name
                exec(compile(source, str(path), "exec"), module.__dict__)
            ns = vars(module)
            ns["__source__"] = source
            return ns
        except (OSError, RuntimeError, ValueError) as exc:   # read-only or unusable folder: compile in memory
            if modname is not None:
                sys.modules.pop(modname, None)
            log.warning("surrosim: cannot use the step cache in %s (%s); compiling in memory",
                        cache_dir(kind), exc)
    ns: dict[str, Any] = {"njit": numba.njit, "CACHE": False, **kernels}
    exec(compile(body, f"<surrosim {what}>", "exec"), ns)  # generated by the caller, never from a file
    ns["__source__"] = body
    return ns
