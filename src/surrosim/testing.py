"""Reusable test systems and contract suites (like SMT's problems and sklearn's checks).

``TwoMass``: two masses joined by a spring and damper, mass 1 also tied to a wall, split into
two subsystems that exchange the coupling force and the end-of-step motion of mass 1. Each
subsystem integrates its own mass by implicit Euler given the other's signal, so the
converged fixed point of the loop is the monolithic implicit-Euler step of the whole
system, and the exact solution is a matrix exponential. ``PlainMassOne``/``PlainMassTwo`` are
the same subsystems with plain Python kernels (the interpreted path of ``surrosim.system``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numba
import numpy as np
import scipy.linalg

from ._safeio import load_arrays, save_arrays
from .errors import SurrosimError, ValidationError
from .system import Port, State, Subsystem, System, layout

__all__ = ["TwoMassParams", "MassOne", "MassTwo", "PlainMassOne", "PlainMassTwo", "two_mass_system", "two_mass_exact",
           "two_mass_implicit_euler", "check_subsystem", "make_fifo", "rehash_model_file", "hold_lock",
           "GEMSEO_FMU_WHEEL", "gemseo_fmus"]


class TwoMassParams(NamedTuple):
    """Parameters of the two-mass oscillator (SI)."""

    m1: float = 1.0
    m2: float = 0.5
    k1: float = 40.0
    c1: float = 0.4
    k: float = 25.0
    c: float = 0.8


# ------------------------------------------------------------------------ mass one
_M1_IN = (Port("coupling_force", unit="N", doc="force of the spring-damper on mass 1"),)
_M1_OUT = (Port("x1_next", unit="m", doc="position of mass 1 at the end of the step"),
           Port("v1_next", unit="m/s", doc="velocity of mass 1 at the end of the step"))
_M1_X = (State("x1", unit="m", initial=0.1), State("v1", unit="m/s"))
_U1, _Y1, _X1 = layout(_M1_IN), layout(_M1_OUT), layout(_M1_X)


@numba.njit(cache=True)
def _m1_solve(p, dt, x, v, f):
    # implicit Euler: m1 vn = m1 v + dt (f - k1 xn - c1 vn), xn = x + dt vn
    vn = (p.m1 * v + dt * (f - p.k1 * x)) / (p.m1 + dt * p.c1 + dt * dt * p.k1)
    return x + dt * vn, vn


@numba.njit(cache=True)
def _m1_out(p, i, t, dt, u, x, y):
    xn, vn = _m1_solve(p, dt, x[_X1.x1], x[_X1.v1], u[_U1.coupling_force])
    y[_Y1.x1_next] = xn
    y[_Y1.v1_next] = vn


@numba.njit(cache=True)
def _m1_upd(p, i, t, dt, u, x, y, xn):
    a, b = _m1_solve(p, dt, x[_X1.x1], x[_X1.v1], u[_U1.coupling_force])
    xn[_X1.x1] = a
    xn[_X1.v1] = b


class MassOne(Subsystem):
    """Mass 1 on a wall spring-damper; outputs its implicit-Euler end-of-step motion."""

    inputs = _M1_IN
    outputs = _M1_OUT
    states = _M1_X
    Params = TwoMassParams
    output_kernel = _m1_out
    update_kernel = _m1_upd


# ------------------------------------------------------------------------ mass two
_M2_IN = (Port("x1_next", unit="m"), Port("v1_next", unit="m/s"))
_M2_OUT = (Port("coupling_force", unit="N"), Port("x2_next", unit="m"))
_M2_X = (State("x2", unit="m"), State("v2", unit="m/s"))
_U2, _Y2, _X2 = layout(_M2_IN), layout(_M2_OUT), layout(_M2_X)


@numba.njit(cache=True)
def _m2_solve(p, dt, x2, v2, x1n, v1n):
    # implicit Euler of mass 2 against the end-of-step motion of mass 1
    vn = (p.m2 * v2 - dt * (p.k * (x2 - x1n) - p.c * v1n)) / (p.m2 + dt * p.c + dt * dt * p.k)
    xn = x2 + dt * vn
    return xn, vn, p.k * (xn - x1n) + p.c * (vn - v1n)


@numba.njit(cache=True)
def _m2_out(p, i, t, dt, u, x, y):
    x2n, _, f = _m2_solve(p, dt, x[_X2.x2], x[_X2.v2], u[_U2.x1_next], u[_U2.v1_next])
    y[_Y2.coupling_force] = f
    y[_Y2.x2_next] = x2n


@numba.njit(cache=True)
def _m2_upd(p, i, t, dt, u, x, y, xn):
    a, b, _ = _m2_solve(p, dt, x[_X2.x2], x[_X2.v2], u[_U2.x1_next], u[_U2.v1_next])
    xn[_X2.x2] = a
    xn[_X2.v2] = b


class MassTwo(Subsystem):
    """Mass 2 joined to mass 1 by the coupling spring-damper; outputs the coupling force."""

    inputs = _M2_IN
    outputs = _M2_OUT
    states = _M2_X
    feedthrough = {"coupling_force": ("x1_next", "v1_next"), "x2_next": ("x1_next", "v1_next")}
    Params = TwoMassParams
    output_kernel = _m2_out
    update_kernel = _m2_upd


# ------------------------------------------------- the same, as plain Python kernels
def _plain_m1_solve(p, dt, x, v, f):
    vn = (p.m1 * v + dt * (f - p.k1 * x)) / (p.m1 + dt * p.c1 + dt * dt * p.k1)
    return x + dt * vn, vn


def _plain_m1_out(p, i, t, dt, u, x, y):
    xn, vn = _plain_m1_solve(p, dt, x[_X1.x1], x[_X1.v1], u[_U1.coupling_force])
    y[_Y1.x1_next] = xn
    y[_Y1.v1_next] = vn


def _plain_m1_upd(p, i, t, dt, u, x, y, xn):
    a, b = _plain_m1_solve(p, dt, x[_X1.x1], x[_X1.v1], u[_U1.coupling_force])
    xn[_X1.x1] = a
    xn[_X1.v1] = b


def _plain_m2_solve(p, dt, x2, v2, x1n, v1n):
    vn = (p.m2 * v2 - dt * (p.k * (x2 - x1n) - p.c * v1n)) / (p.m2 + dt * p.c + dt * dt * p.k)
    xn = x2 + dt * vn
    return xn, vn, p.k * (xn - x1n) + p.c * (vn - v1n)


def _plain_m2_out(p, i, t, dt, u, x, y):
    x2n, _, f = _plain_m2_solve(p, dt, x[_X2.x2], x[_X2.v2], u[_U2.x1_next], u[_U2.v1_next])
    y[_Y2.coupling_force] = f
    y[_Y2.x2_next] = x2n


def _plain_m2_upd(p, i, t, dt, u, x, y, xn):
    a, b, _ = _plain_m2_solve(p, dt, x[_X2.x2], x[_X2.v2], u[_U2.x1_next], u[_U2.v1_next])
    xn[_X2.x2] = a
    xn[_X2.v2] = b


class PlainMassOne(MassOne):
    """:class:`MassOne` with plain Python kernels (same equations)."""

    output_kernel = staticmethod(_plain_m1_out)
    update_kernel = staticmethod(_plain_m1_upd)


class PlainMassTwo(MassTwo):
    """:class:`MassTwo` with plain Python kernels (same equations)."""

    output_kernel = staticmethod(_plain_m2_out)
    update_kernel = staticmethod(_plain_m2_upd)


_KERNELS = {"numba": (MassOne, MassTwo), "python": (PlainMassOne, PlainMassTwo), "mixed": (PlainMassOne, MassTwo)}


def two_mass_system(p: TwoMassParams | None = None, *, dt: float = 1e-3, kernels: str = "numba",
                    **system_kw) -> System:
    """The two-mass oscillator as a two-subsystem System with an algebraic loop.

    ``kernels``: ``"numba"`` (compiled), ``"python"`` (both subsystems plain Python) or
    ``"mixed"`` (mass one plain Python, mass two compiled).
    """
    if kernels not in _KERNELS:
        raise ValidationError(f"two_mass_system: kernels = {kernels!r}, expected one of {list(_KERNELS)}.")
    p = p if p is not None else TwoMassParams()
    one, two = _KERNELS[kernels]
    return System([one(p, name="mass_one"), two(p, name="mass_two")], dt=dt,
                  name="two_mass", **system_kw)


def _matrix(p: TwoMassParams) -> np.ndarray:
    # z = (x1, v1, x2, v2)
    return np.array([
        [0, 1, 0, 0],
        [-(p.k1 + p.k) / p.m1, -(p.c1 + p.c) / p.m1, p.k / p.m1, p.c / p.m1],
        [0, 0, 0, 1],
        [p.k / p.m2, p.c / p.m2, -p.k / p.m2, -p.c / p.m2],
    ], dtype=float)


def two_mass_exact(p: TwoMassParams, z0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Exact states ``(len(t), 4)`` = (x1, v1, x2, v2) by matrix exponential."""
    A = _matrix(p)
    return np.array([scipy.linalg.expm(A * tk) @ z0 for tk in t])


def two_mass_implicit_euler(p: TwoMassParams, z0: np.ndarray, dt: float, n_steps: int) -> np.ndarray:
    """Monolithic implicit-Euler states ``(n_steps + 1, 4)``."""
    M = np.linalg.inv(np.eye(4) - dt * _matrix(p))
    out = [np.asarray(z0, dtype=float)]
    for _ in range(n_steps):
        out.append(M @ out[-1])
    return np.array(out)


# -------------------------------------------------------------------- contract suite
def check_subsystem(sub: Subsystem, u: dict, x: np.ndarray, *, t: float = 0.0, dt: float = 1e-3,
                    rel: float = 1e-6, rtol: float = 1e-12) -> None:
    """Verify a subsystem's declarations against its behaviour; raise SurrosimError if not.

    Checks: perturbing an input no output depends on directly leaves the outputs unchanged;
    a batch equals one call per instance; ``step`` does not modify its inputs.

    Parameters
    ----------
    sub : Subsystem
    u : dict of str to ndarray of shape (N,) or (N, size)
        A batch of inputs at which to check.
    x : ndarray of shape (N, n_states)
    """
    U0 = {k: np.array(v, dtype=float, copy=True) for k, v in u.items()}
    X0 = np.array(x, dtype=float, copy=True)
    y, xn = sub.step(t, dt, u, x)
    for k in u:
        if not np.array_equal(np.asarray(u[k], dtype=float), U0[k]):
            raise SurrosimError(f"check_subsystem({sub.name}): step modified input {k!r}.")
    if not np.array_equal(np.asarray(x, dtype=float), X0):
        raise SurrosimError(f"check_subsystem({sub.name}): step modified the state array.")
    n = X0.shape[0]
    for i in range(n):
        ui = {k: np.asarray(v)[i:i + 1] for k, v in U0.items()}
        yi, xi = sub.step(t, dt, ui, X0[i:i + 1])
        for name in y:
            if not np.allclose(yi[name], y[name][i:i + 1], rtol=rtol, atol=0):
                raise SurrosimError(f"check_subsystem({sub.name}): batch output {name!r} of instance {i} differs from a single call.")
        if not np.allclose(xi, xn[i:i + 1], rtol=rtol, atol=0):
            raise SurrosimError(f"check_subsystem({sub.name}): batch state of instance {i} differs from a single call.")
    for p in sub.inputs:
        indirect = [o.name for o in sub.outputs if p.name not in sub.direct_inputs(o.name)]
        if not indirect:
            continue
        up = {k: v.copy() for k, v in U0.items()}
        scale = np.maximum(np.abs(up[p.name]), 1.0)
        up[p.name] = up[p.name] + rel * 1e3 * scale
        yp, _ = sub.step(t, dt, up, X0)
        for o in indirect:
            if not np.array_equal(yp[o], y[o]):
                raise SurrosimError(
                    f"check_subsystem({sub.name}): output {o!r} changed when input {p.name!r} was perturbed, "
                    f"but its feedthrough declares no direct dependence; add {p.name!r} to feedthrough[{o!r}].")


def make_fifo(path: str | os.PathLike, *, release_after: float = 10.0) -> Path:
    """Create a FIFO for tests of loaders that must refuse it without opening it.

    A loader that wrongly opens it would block until a writer comes; a daemon thread opens
    it for writing after ``release_after`` seconds, so such a loader reads an empty file and
    its test fails instead of hanging.
    """
    path = Path(path)
    os.mkfifo(path)

    def release() -> None:
        time.sleep(release_after)
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:  # no reader any more (the loader refused it) or the file is gone
            return

    threading.Thread(target=release, daemon=True).start()
    return path


def rehash_model_file(path: str | os.PathLike, edit: Callable[[dict, dict], None]) -> Path:
    """Edit a safe model file in place and write it back with fresh hashes (the fuzz tests' editor).

    ``edit(meta, arrays)`` changes the loaded metadata and arrays in place; the file is saved
    again with its kind, so its integrity hashes pass and only the loader's content checks
    stand between the edit and the compiled code.  (A GSBM file's own model hash is the
    caller's to recompute, see ``surrosim.gsbm.files``.)
    """
    with zipfile.ZipFile(path) as zf:
        kind = json.loads(zf.read("__header__.json"))["kind"]
    meta, arrays = load_arrays(path)
    edit(meta, arrays)
    return save_arrays(path, kind, meta, arrays)


_HOLDER = """
import sys
from surrosim._lock import file_lock, study_lock
with (study_lock if sys.argv[1] == "study" else file_lock)(sys.argv[2], "holder"):
    print("held", flush=True)
    sys.stdin.read()
"""


def hold_lock(kind: str, target: str | os.PathLike) -> subprocess.Popen:
    """Another process holding the study lock (``kind="study"``) or file lock of ``target``.

    Returns once the lock is held; closing the process's stdin releases it (then ``wait()``),
    killing it shows that a dead holder does not block.
    """
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen([sys.executable, "-c", _HOLDER, kind, str(target)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=env)
    if p.stdout is None or p.stdout.readline().strip() != "held":
        p.kill()
        raise SurrosimError(f"hold_lock: the holder process of {str(target)!r} did not take the lock.")
    return p


#: Candidate fields of a selection that do not depend on timing: equal wherever the folds run.
CANDIDATE_SCORES = ("family", "trial", "params", "outputs", "score", "rmse", "r2", "mean_abs_pre", "max_abs_pre",
                    "one_step_score", "error")


def assert_same_candidates(got: list, expected: list, *, rtol: float = 1e-12, unscored: tuple[str, ...] = ()) -> None:
    """Assert two selections' candidates (``Candidate`` objects or their ``to_dict`` rows) agree.

    Families, trials, parameters, output groups and errors must be equal; the scores equal to
    ``rtol``. Where the fits converge, BLAS rounds the same least squares differently by about
    1e-16 on a worker (another thread count, another memory alignment of the scattered data);
    a fit that stops at its iteration limit (an ANN's lbfgs) follows that rounding to another
    end point, and a free-run score compounds it over thousands of steps: give such selections
    a wider ``rtol``, and name such families in ``unscored``: their scores must then only be
    finite where the expected ones are.
    """
    def rows(cands: list) -> list[dict]:
        return [{f: (c.get(f) if isinstance(c, dict) else getattr(c, f, None)) for f in CANDIDATE_SCORES}
                for c in cands]

    a, b = rows(got), rows(expected)
    assert len(a) == len(b), f"{len(a)} candidates, expected {len(b)}"
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        for f in CANDIDATE_SCORES:
            u, v = x[f], y[f]
            if f in ("family", "trial", "params", "outputs", "error"):
                assert json.dumps(u, sort_keys=True, default=repr) == json.dumps(v, sort_keys=True, default=repr), \
                    f"candidate {i}: {f} = {u!r}, expected {v!r}"
            elif v is None or u is None:
                assert u is None and v is None, f"candidate {i}: {f} = {u!r}, expected {v!r}"
            elif y["family"] in unscored:
                assert np.isfinite(np.asarray(u, dtype=float)).all() == np.isfinite(np.asarray(v, dtype=float)).all(), \
                    f"candidate {i}: {f} = {u!r}, expected {v!r}"
            else:
                np.testing.assert_allclose(np.asarray(u, dtype=float), np.asarray(v, dtype=float), rtol=rtol,
                                           atol=0.0, err_msg=f"candidate {i} ({y['family']}, trial {y['trial']}): {f}")


#: The wheel whose OpenModelica FMUs the FMU tests and examples use (LGPL: never committed here).
GEMSEO_FMU_WHEEL = "gemseo_fmu-3.1.1-py3-none-any.whl"
_GEMSEO_FMU_DIR = "gemseo_fmu/problems/fmu_files/"


def gemseo_fmus(dest: str | os.PathLike, names: tuple[str, ...] | None = None) -> Path:
    """The gemseo-fmu 3.1.1 wheel's FMUs, unzipped into ``dest`` (``dest/linux/*.fmu``, ``dest/win32/*.fmu``).

    The wheel is taken from the surrosim cache (``$SURROSIM_CACHE/fmu-wheels``), downloaded there
    first from the package registry (``pip download --no-deps gemseo-fmu==3.1.1``) when absent.
    ``names``: FMUs (without ``.fmu``) that must be under ``linux/``.

    Raises
    ------
    SurrosimError
        When the wheel cannot be obtained (the pip command and its output quoted, with how to put
        the wheel there by hand) or lacks one of ``names``.
    """
    from ._cache import cache_dir

    folder = cache_dir("fmu-wheels")
    wheel = folder / GEMSEO_FMU_WHEEL
    if not wheel.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "gemseo-fmu==3.1.1", "-d", str(folder)]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
            why = (r.stdout + r.stderr)[-1500:]
        except (OSError, subprocess.TimeoutExpired) as exc:
            why = str(exc)
        if not wheel.is_file():
            raise SurrosimError(f"the gemseo-fmu 3.1.1 wheel (third-party LGPL FMUs, not committed) could not be "
                                f"downloaded with `{' '.join(cmd)}` (no network or registry?): {why}\n"
                                f"Put {GEMSEO_FMU_WHEEL} into {folder} by hand to work offline.")
    out = Path(dest)
    with zipfile.ZipFile(wheel) as z:
        for name in z.namelist():
            if name.startswith(_GEMSEO_FMU_DIR) and name.endswith(".fmu"):
                target = out / name[len(_GEMSEO_FMU_DIR):]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(z.read(name))
    missing = [f for f in names or () if not (out / "linux" / f"{f}.fmu").is_file()]
    if missing:
        raise SurrosimError(f"{wheel} lacks {missing} under {_GEMSEO_FMU_DIR}linux/; delete it to download it again.")
    return out
