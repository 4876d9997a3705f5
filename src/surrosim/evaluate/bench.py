"""Timing of any Model: per-step compute time (median, p99) and batch throughput.

Speed is measured here, never in tests. Each step is timed around one ``model.step`` call
by the one timer of every benchmark (:func:`time_calls`, median and p99 from the same run);
the first ``warmup`` steps (compilation, caches) are not counted. Compare models only within
one run on one machine, as ratios.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from .._timing import Latency, latency, time_calls
from ..errors import ValidationError

__all__ = ["StepTiming", "bench_steps", "bench_batch", "batch_scaling", "BATCH_SIZES", "sample_steps", "startup", "startups", "time_calls", "Latency",
           "latency"]


@dataclass(frozen=True)
class StepTiming:
    """Per-step compute time of one model on one input series."""

    label: str
    steps: int
    runs: int
    median_us: float
    p99_us: float
    max_us: float
    mean_iterations: float | None

    def to_dict(self) -> dict:
        """JSON-able form."""
        return asdict(self)


def sample_steps(T: int, samples: int | None, seed: int = 0) -> np.ndarray:
    """Boolean mask (T,) of the steps :func:`bench_steps` keeps: ``samples`` of them, a seeded random choice.

    Not evenly spaced: a multi-rate cascade runs its maps on a 10-step cycle, and every 5th
    step of a 5,000-step run lands on two of its ten phases only (the timing then depends on
    which two).  None or ``samples >= T``: every step.
    """
    pick = np.ones(int(T), dtype=bool)
    if samples is not None and samples < T:
        pick[:] = False
        pick[np.random.default_rng(seed).choice(int(T), int(samples), replace=False)] = True
    return pick


def bench_steps(model: Any, inputs: np.ndarray, *, label: str = "", runs: int = 4, samples: int | None = None,
                warmup: int = 200, seed: int = 0) -> StepTiming:
    """Time ``model.step`` over ``inputs`` (T, n_in), ``runs`` times from a reset.

    Parameters
    ----------
    model : Model
        Single-instance model (reference or surrogate).
    inputs : ndarray of shape (T, n_in)
        External inputs per step.
    runs : int, default=4
        Repetitions (paper 5.7: 4 runs).
    samples : int or None, default=None
        Steps kept per run (paper 5.7: 1,000), a seeded random choice over the series
        (:func:`sample_steps`); None keeps all. Every step is run and timed either way.
    seed : int, default=0
        Seed of that choice.
    warmup : int, default=200
        Untimed steps before the first run (compilation, caches).
    """
    U = np.ascontiguousarray(np.asarray(inputs, dtype=np.float64))
    T = U.shape[0] if U.ndim else 0
    if T == 0:
        raise ValidationError(f"bench_steps: inputs of shape {U.shape} hold no step; expected (T, n_in) with T >= 1.")
    pick = sample_steps(T, samples, seed)
    model.reset(U[0])
    for k in range(min(warmup, T)):
        model.step(U[k])
    times: list[np.ndarray] = []
    iters: list[float] = []
    has_iters = hasattr(model, "iterations")
    for _ in range(runs):
        model.reset(U[0])
        it = np.zeros(T)

        def count(k: int, it: np.ndarray = it) -> None:
            it[k] = float(np.mean(model.iterations))

        times.append(time_calls(model.step, U, after=count if has_iters else None)[pick])
        iters.append(float(it.mean()))
    t = latency(np.concatenate(times))
    return StepTiming(label=label, steps=int(pick.sum()), runs=runs, median_us=t.median_us, p99_us=t.p99_us,
                      max_us=t.max_us, mean_iterations=float(np.mean(iters)) if has_iters else None)


def bench_batch(make_batch_model: Callable[[int], Any], inputs: np.ndarray, n: int = 64, repeat: int = 3) -> dict:
    """Batch throughput in instance-steps per second of ``make_batch_model(n).simulate(inputs)``.

    The first call (compilation) is not timed; the best of ``repeat`` is reported.
    """
    model = make_batch_model(n)
    U = np.asarray(inputs, dtype=np.float64)
    model.reset(U[0]) if U.ndim == 2 else model.reset()
    model.simulate(U[: min(50, len(U))], record=False)
    best = np.inf
    for _ in range(repeat):
        model.reset(U[0]) if U.ndim == 2 else model.reset()
        t0 = time.perf_counter()
        model.simulate(U, record=False)
        best = min(best, time.perf_counter() - t0)
    steps = n * U.shape[0]
    return {"instances": n, "steps_per_instance": int(U.shape[0]), "seconds": best,
            "instance_steps_per_second": steps / best}


#: Instances per batch in :func:`batch_scaling` (a desk Monte-Carlo to a fleet).
BATCH_SIZES = (1, 32, 256, 1024)


def batch_scaling(simulate: Callable[[np.ndarray], Any], inputs: np.ndarray, sizes: Sequence[int] = BATCH_SIZES, *,
                  steps: int = 1_000_000, repeat: int = 3) -> list[dict]:
    """Throughput of a batch path over batch sizes: ``simulate(U)`` on ``U`` of shape (n, T, n_in).

    Every instance runs ``inputs`` (T, n_in) cut to ``max(200, steps // n)`` steps, so each size
    times about ``steps`` instance-steps (never more than ``inputs`` holds). A short call compiles
    first; the best of ``repeat`` is reported.

    Returns
    -------
    list of dict
        Per size: ``instances``, ``steps_per_instance``, ``seconds``, ``instance_steps_per_second``.
    """
    E = np.asarray(inputs, dtype=np.float64)
    if E.ndim != 2 or E.shape[0] < 1:
        raise ValidationError(f"batch_scaling: inputs have shape {E.shape}, expected (T, n_in) with T >= 1.")
    sizes = tuple(sizes)

    def whole(n: Any) -> bool:
        return not isinstance(n, bool) and isinstance(n, (int, np.integer)) and n >= 1

    if not sizes or not all(whole(n) for n in sizes):
        raise ValidationError(f"batch_scaling: sizes = {list(sizes)!r}, expected whole numbers >= 1.")
    for name, v in (("steps", steps), ("repeat", repeat)):
        if not whole(v):
            raise ValidationError(f"batch_scaling: {name} = {v!r}, expected a whole number >= 1.")
    out = []
    for n in sizes:
        T = min(E.shape[0], max(200, int(steps) // int(n)))
        U = np.ascontiguousarray(np.broadcast_to(E[:T], (int(n), T, E.shape[1])))
        simulate(U[:, : min(T, 20)])
        best = np.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            simulate(U)
            best = min(best, time.perf_counter() - t0)
        out.append({"instances": int(n), "steps_per_instance": T, "seconds": best,
                    "instance_steps_per_second": n * T / best})
    return out


_FIRST_STEP = """
import importlib, json, sys, time
mod, _, name = sys.argv[2].partition(":")
opener = getattr(importlib.import_module(mod), name)
t_import = time.time()
g = opener(sys.argv[1])
t_load = time.time()
import numpy as np
g.step(np.zeros(len(g.input_names)))
t_step = time.time()
print(json.dumps({"import": t_import, "load": t_load, "step": t_step, "cache": g.compiled_step.cache_use(),
                  "cached": bool(g.compiled_step.cached)}))
"""


def startup(model: str | os.PathLike, *, cache: str | os.PathLike | None = None, timeout: float = 600.0,
            opener: str = "surrosim.gsbm:load_gsbm") -> dict:
    """Seconds from launching a fresh Python process to the end of its first step of a saved GSBM.

    The process imports ``opener``'s module, opens ``model`` with it and takes one step from
    rest: what every command that runs a saved GSBM pays before its first step.

    Parameters
    ----------
    model : path
        A ``gsbm.npz`` file (or what ``opener`` takes).
    cache : path or None, default=None
        ``$SURROSIM_CACHE`` of the process (an empty folder measures a cold start: the step is
        compiled; the family kernels' own Numba caches, beside surrosim's modules, stay as they
        are); None: this process's (a warm start once the step has run once with it).
    timeout : float, default=600.0
        Seconds before the process is stopped and a ValidationError raised.
    opener : str, default="surrosim.gsbm:load_gsbm"
        ``"module:function"`` that takes ``model`` and returns a model with ``step``,
        ``input_names`` and ``compiled_step`` (``cached``, ``cache_use()``), such as
        ``surrosim.pipeline.assemble:VehicleGSBM`` for a vehicle study directory.

    Returns
    -------
    dict
        ``first_step_s`` (launch to first step, the sum of the three below), ``import_s``
        (interpreter and imports), ``load_s`` (reading the file and building the cascade),
        ``step_s`` (the first step: compiling or loading the compiled step), ``cache``
        (``compiled_step.cache_use()``) and ``cached`` (the step is the cacheable one).
    """
    env = dict(os.environ)
    if cache is not None:
        env["SURROSIM_CACHE"] = str(cache)
    t0 = time.time()
    try:
        out = subprocess.run([sys.executable, "-c", _FIRST_STEP, str(model), opener], env=env, capture_output=True, text=True,
                             timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise ValidationError(f"startup: the process did not reach its first step of {str(model)!r} within "
                              f"{timeout:g} s.") from exc
    if out.returncode != 0:
        raise ValidationError(f"startup: the process running {str(model)!r} exited with status {out.returncode}: "
                              f"{out.stderr.strip()[-2000:]}")
    lines = out.stdout.strip().splitlines()
    try:
        t = json.loads(lines[-1]) if lines else None
    except ValueError:
        t = None
    if not isinstance(t, dict):
        raise ValidationError(f"startup: the process running {str(model)!r} printed no timing: {out.stdout[-500:]!r}.")
    return {"first_step_s": t["step"] - t0, "import_s": t["import"] - t0, "load_s": t["load"] - t["import"],
            "step_s": t["step"] - t["load"], "cache": t["cache"], "cached": t["cached"]}


def startups(model: str | os.PathLike, *, opener: str = "surrosim.gsbm:load_gsbm", timeout: float = 600.0) -> dict:
    """:func:`startup` cold (a fresh cache folder: the step is compiled) then warm (the same folder: it is loaded).

    Returns ``{"cold": ..., "warm": ...}``, each :func:`startup`'s dict or ``{"failed": reason}``
    (a measurement that cannot run is a result, not a crash). The family kernels' own Numba
    caches, beside surrosim's modules, stay as they are in both.
    """
    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="surrosim-startup-") as cache:
        for kind in ("cold", "warm"):
            try:
                out[kind] = startup(model, cache=cache, opener=opener, timeout=timeout)
            except ValidationError as exc:
                out[kind] = {"failed": str(exc)}
    return out
