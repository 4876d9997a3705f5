"""Fixed-point (Gauss–Seidel) settings and the generated, compiled macro step of a System.

The step of a System is one Numba function generated from its wiring: gathers and scatters
are unrolled with literal column indices, loops are iterated per instance until every output
of the group changes by less than ``atol + rtol * |y|``, and nothing is allocated per call.
When any kernel is plain Python, the very same generated source is executed by the
interpreter instead (no ``njit``), so both paths share one definition of the step.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._cache import cache_dir as _cache_dir
from .._codegen import generated_module
from ..errors import ValidationError
from ._subsystem import guarded, is_compiled

if TYPE_CHECKING:
    from ._system import System

__all__ = ["FixedPoint", "Environment", "compile_system", "cache_dir"]

log = logging.getLogger(__name__)

_POLICIES = ("raise", "warn", "record")


@dataclass(frozen=True)
class FixedPoint:
    """Gauss–Seidel loop settings (OpenMDAO's NonlinearBlockGS, per instance).

    Parameters
    ----------
    rtol : float, default=1e-9
        Relative tolerance on the change of every loop output between two passes.
    atol : float, default=1e-9
        Absolute tolerance (in the output's SI unit).
    max_iter : int, default=50
        Iteration cap per step and instance.
    relaxation : float, default=1.0
        Under-relaxation factor in (0, 1]: ``y <- y + relaxation * (y_new - y)``.
    on_non_convergence : {"raise", "warn", "record"}, default="raise"
        What a step that hits the cap does: raise ConvergenceError, log a warning, or only
        count it in the run statistics.
    """

    rtol: float = 1e-9
    atol: float = 1e-9
    max_iter: int = 50
    relaxation: float = 1.0
    on_non_convergence: str = "raise"

    def __post_init__(self) -> None:
        if not (self.rtol >= 0 and self.atol >= 0 and self.rtol + self.atol > 0):
            raise ValidationError(f"FixedPoint: rtol = {self.rtol}, atol = {self.atol} must be >= 0 and not both 0.")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValidationError(f"FixedPoint: max_iter = {self.max_iter!r} must be an integer >= 1.")
        if not 0 < self.relaxation <= 1:
            raise ValidationError(f"FixedPoint: relaxation = {self.relaxation} must be in (0, 1].")
        if self.on_non_convergence not in _POLICIES:
            raise ValidationError(f"FixedPoint: on_non_convergence = {self.on_non_convergence!r}, expected one of {_POLICIES}.")


class Environment:
    """Supplies external inputs of a System from its own signals, before every step.

    The vehicle's road is one: it reads the distance travelled and writes the grade and the
    surface height under each wheel. It is kept out of the System (and so out of its DSM)
    because it is part of the scenario, shared by the reference and every surrogate.

    Class attributes: ``inputs`` (signals read, previous step's values), ``outputs``
    (external inputs written), ``kernel(p, i, t, u, y)`` (Numba, or plain Python, which makes
    the step run interpreted), ``Params``.
    """

    inputs: tuple = ()
    outputs: tuple = ()
    kernel: Any = None
    Params: Any = None

    def __init__(self, params: Any = None):
        self.params = params if params is not None else (type(self).Params() if type(self).Params else ())

    def kernel_params(self) -> Any:
        """The object handed to the kernel as ``p``."""
        return self.params


def _layout(system: System) -> dict[str, Any]:
    col: dict[str, int] = {}
    k = 0
    for p in system.signals:
        col[p.name] = k
        k += p.size
    xoff, j = {}, 0
    for s in system.subsystems:
        xoff[s.name] = j
        j += s.n_states
    return {"col": col, "nv": k, "xoff": xoff, "nx": j}


def compile_system(system: System, environment: Any = None) -> dict[str, Any]:
    """Generate and compile the System's macro-step functions.

    ``environment`` (an :class:`Environment` or None) supplies some external inputs from the
    previous step's signals, first thing in every step (e.g. the road under each wheel at the
    distance travelled); its kernel parameters are the last entry of ``P``.

    When every kernel (the environment's included) is Numba-jitted, the functions are
    compiled; when any is plain Python, the same source runs interpreted, every kernel call
    wrapped so that an exception names its subsystem, the time and the instance.

    Returns a dict with the layout (``col``: first signal column of each port, ``nv``,
    ``xoff``, ``nx``, ``work``: work-buffer length), ``compiled`` (bool), ``plain`` (names of
    the subsystems, and ``environment``, with plain Python kernels) and the functions:

    ``outputs(P, t, dt, V, VP, X, W, ITER, FAIL, RES, rtol, atol, relax, maxit)``
        solve every output at ``t`` for every instance (externals already in ``V``).
    ``step(P, t, dt, V, VP, X, XN, W, ITER, FAIL, RES, rtol, atol, relax, maxit)``
        outputs, then every state update into ``XN``.
    ``run(P, t0, dt, EXT, ext_cols, V, VP, X, XN, W, RV, RX, RITER, RFAIL, rtol, atol, relax, maxit, stop)``
        ``EXT.shape[0]`` steps, recording signals and states when ``RV``/``RX`` have rows;
        returns the number of steps done (fewer if ``stop`` and a loop failed).
    """
    lay = _layout(system)
    col, xoff = lay["col"], lay["xoff"]
    plain = [s.name for s in system.subsystems if not s.compiled]
    if environment is not None and not is_compiled(type(environment).kernel):
        plain.append("environment")
    compiled = not plain
    g: dict[str, Any] = {}
    woff, w = {}, 0
    for k, s in enumerate(system.subsystems):
        g[f"_out{k}"] = type(s).output_kernel  # class attribute: instance access would bind it
        g[f"_upd{k}"] = type(s).update_kernel
        if not compiled:
            who = f"System {system.name!r}: subsystem {s.name!r} ({type(s).__name__})"
            g[f"_out{k}"] = guarded(g[f"_out{k}"], who, "output_kernel")
            g[f"_upd{k}"] = guarded(g[f"_upd{k}"], who, "update_kernel")
        woff[s.name] = (w, w + s.n_inputs, w + s.n_inputs + s.n_outputs)
        w += s.n_inputs + s.n_outputs
    env_lines: list[str] = []
    if environment is not None:
        ke = len(system.subsystems)
        g["_env"] = type(environment).kernel
        if not compiled:
            g["_env"] = guarded(g["_env"], f"System {system.name!r}: environment {type(environment).__name__}", "kernel")
        ni = sum(p.size for p in environment.inputs)
        no = sum(p.size for p in environment.outputs)
        env_lines = [f"ue = W[n, {w}:{w + ni}]", f"ye = W[n, {w + ni}:{w + ni + no}]"]
        j = 0
        for p in environment.inputs:
            for e in range(p.size):
                env_lines.append(f"ue[{j}] = vp[{col[p.name] + e}]")
                j += 1
        env_lines.append(f"_env(P[{ke}], n, t, ue, ye)")
        j = 0
        for p in environment.outputs:
            for e in range(p.size):
                env_lines.append(f"v[{col[p.name] + e}] = ye[{j}]")
                j += 1
        w += ni + no
    lay["work"] = max(w, 1)
    idx = {s.name: k for k, s in enumerate(system.subsystems)}

    def gather(s, ind: str) -> list[str]:
        k = idx[s.name]
        a, b, c = woff[s.name]
        lines = [f"u{k} = W[n, {a}:{b}]", f"y{k} = W[n, {b}:{c}]"]
        j = 0
        for p in s.inputs:
            src = "vp" if (s.name, p.name) in system.torn else "v"
            for e in range(p.size):
                lines.append(f"u{k}[{j}] = {src}[{col[p.name] + e}]")
                j += 1
        return [ind + ln for ln in lines]

    def xs(s) -> str:
        return f"x[{xoff[s.name]}:{xoff[s.name] + s.n_states}]"

    def xns(s) -> str:
        return f"xn[{xoff[s.name]}:{xoff[s.name] + s.n_states}]"

    def out_lines(ind: str) -> list[str]:
        L: list[str] = []
        for gi, grp in enumerate(system.groups):
            members = [system.subsystem(m) for m in grp.members]
            if not grp.loop:
                s = members[0]
                k = idx[s.name]
                L += gather(s, ind)
                L.append(f"{ind}_out{k}(P[{k}], n, t, dt, u{k}, {xs(s)}, y{k})")
                j = 0
                for p in s.outputs:
                    for e in range(p.size):
                        L.append(f"{ind}v[{col[p.name] + e}] = y{k}[{j}]")
                        j += 1
                continue
            L.append(f"{ind}it = 0")
            L.append(f"{ind}while True:")
            i2 = ind + "    "
            L.append(f"{i2}it += 1")
            L.append(f"{i2}res = 0.0")
            for s in members:
                k = idx[s.name]
                L += gather(s, i2)
                L.append(f"{i2}_out{k}(P[{k}], n, t, dt, u{k}, {xs(s)}, y{k})")
                j = 0
                for p in s.outputs:
                    for e in range(p.size):
                        c = col[p.name] + e
                        L.append(f"{i2}old = v[{c}]")
                        L.append(f"{i2}new = old + relax * (y{k}[{j}] - old)")
                        L.append(f"{i2}err = abs(new - old) / (atol + rtol * abs(new))")
                        L.append(f"{i2}if not (err <= res):")
                        L.append(f"{i2}    res = err")
                        L.append(f"{i2}v[{c}] = new")
                        j += 1
            L.append(f"{i2}if res <= 1.0:")
            L.append(f"{i2}    break")
            L.append(f"{i2}if it >= maxit:")
            L.append(f"{i2}    if FAIL[n] == 0:")
            L.append(f"{i2}        FAIL[n] = {gi + 1}")
            L.append(f"{i2}        RES[n] = res")
            L.append(f"{i2}    break")
            L.append(f"{ind}ITER[n] += it")
        return L

    def upd_lines(ind: str) -> list[str]:
        L: list[str] = []
        for s in system.subsystems:
            k = idx[s.name]
            L += gather(s, ind)
            j = 0
            for p in s.outputs:  # the converged outputs, relaxation included
                for e in range(p.size):
                    L.append(f"{ind}y{k}[{j}] = v[{col[p.name] + e}]")
                    j += 1
            L.append(f"{ind}_upd{k}(P[{k}], n, t, dt, u{k}, {xs(s)}, y{k}, {xns(s)})")
        return L

    src = ["@njit(cache=CACHE)",
           "def _outputs(P, t, dt, V, VP, X, W, ITER, FAIL, RES, rtol, atol, relax, maxit):",
           "    for n in range(V.shape[0]):",
           "        v = V[n]", "        vp = VP[n]", "        x = X[n]",
           "        ITER[n] = 0", "        FAIL[n] = 0", "        RES[n] = 0.0"]
    src += ["        " + ln for ln in env_lines]
    src += out_lines("        ")
    src += ["", "", "@njit(cache=CACHE)", "def _updates(P, t, dt, V, VP, X, XN, W):",
            "    for n in range(V.shape[0]):",
            "        v = V[n]", "        vp = VP[n]", "        x = X[n]", "        xn = XN[n]"]
    src += upd_lines("        ") or ["        pass"]
    body = "\n".join(src) + "\n" + _DRIVERS
    kernels = {name: g[name] for name in g}
    mod = generated_module("systems", f"System {system.name!r}", body, kernels) if compiled else _interpreted_module(system.name, body, kernels)
    return {**lay, "compiled": compiled, "plain": tuple(plain), "outputs": mod["_outputs"], "updates": mod["_updates"], "step": mod["step"],
            "run": mod["run"], "source": mod["__source__"]}


_DRIVERS = """

@njit(cache=CACHE)
def step(P, t, dt, V, VP, X, XN, W, ITER, FAIL, RES, rtol, atol, relax, maxit):
    _outputs(P, t, dt, V, VP, X, W, ITER, FAIL, RES, rtol, atol, relax, maxit)
    _updates(P, t, dt, V, VP, X, XN, W)


@njit(cache=CACHE)
def run(P, t0, dt, EXT, ext_cols, V, VP, X, XN, W, ITER, FAIL, RES, RV, RX, RITER, RFAIL,
        rtol, atol, relax, maxit, stop):
    n_steps = EXT.shape[0]
    N = V.shape[0]
    rec = RV.shape[0] > 0
    for k in range(n_steps):
        t = t0 + k * dt
        for n in range(N):
            for c in range(ext_cols.shape[0]):
                V[n, ext_cols[c]] = EXT[k, n, c]
        _outputs(P, t, dt, V, VP, X, W, ITER, FAIL, RES, rtol, atol, relax, maxit)
        _updates(P, t, dt, V, VP, X, XN, W)
        failed = False
        for n in range(N):
            RITER[k, n] = ITER[n]
            RFAIL[k, n] = FAIL[n]
            if FAIL[n] != 0:
                failed = True
        if rec:
            RV[k] = V
            RX[k] = X
        VP[:, :] = V
        X[:, :] = XN
        if failed and stop:
            return k + 1
    return n_steps
"""


def cache_dir() -> Path:
    """Folder of generated step modules and their Numba caches (``SURROSIM_CACHE`` overrides).

    It is ``surrosim._cache.cache_dir("systems")``.
    """
    return _cache_dir("systems")


def _no_jit(**_options: Any) -> Any:
    """Stands in for ``njit(...)`` in the generated source when it runs interpreted."""
    return lambda fn: fn


def _interpreted_module(name: str, body: str, kernels: dict[str, Any]) -> dict[str, Any]:
    """Execute the generated step source as plain Python, ``kernels`` as its globals."""
    ns: dict[str, Any] = {"njit": _no_jit, "CACHE": False, **kernels}
    exec(compile(body, f"<surrosim System {name!r}, interpreted>", "exec"), ns)  # generated above, never from a file
    ns["__source__"] = body
    return ns
