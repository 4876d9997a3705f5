"""Median time per macro step of the two-mass system, compiled vs plain Python kernels.

Run: ``PYTHONPATH=src python benchmarks/plain_kernels.py``. Prints, for each kernel kind
(``numba``: both compiled; ``mixed``: mass one plain Python; ``python``: both plain), the
median over repeats of (wall time of one ``simulate`` of T steps) / T, and the median wall
time of one ``SystemModel.step`` call. Compilation is excluded (warm-up runs first); the
kinds are timed in turns so that load on the machine affects them alike.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from surrosim.system import SystemModel
from surrosim.testing import two_mass_system

KINDS = {"numba": 20000, "mixed": 2000, "python": 2000}  # steps per simulate
REPEATS = 9
CALLS = 200  # step() calls per repeat


def main() -> None:
    models = {k: SystemModel(two_mass_system(kernels=k)) for k in KINDS}
    sim: dict[str, list[float]] = {k: [] for k in KINDS}
    call: dict[str, list[float]] = {k: [] for k in KINDS}
    u = np.zeros(0)
    for m in models.values():  # warm-up: compiles the compiled path
        m.simulate(np.zeros((10, 0)))
        m.step(u)
    for _ in range(REPEATS):
        for k, steps in KINDS.items():
            m = models[k]
            m.reset()
            t0 = time.perf_counter()
            m.simulate(np.zeros((steps, 0)))
            sim[k].append((time.perf_counter() - t0) / steps)
            m.reset()
            for _ in range(CALLS):
                t0 = time.perf_counter()
                m.step(u)
                call[k].append(time.perf_counter() - t0)
    passes = {k: float(np.mean(models[k].simulate(np.zeros((200, 0))).iterations)) for k in KINDS}
    s0, c0 = statistics.median(sim["numba"]), statistics.median(call["numba"])
    print(f"{'kernels':8s} {'simulate/step':>14s} {'ratio':>6s} {'step() call':>12s} {'ratio':>6s} {'passes/step':>12s}")
    for k in KINDS:
        s, c = statistics.median(sim[k]), statistics.median(call[k])
        print(f"{k:8s} {s * 1e6:11.2f} us {s / s0:6.0f} {c * 1e6:9.2f} us {c / c0:6.1f} {passes[k]:12.1f}")


if __name__ == "__main__":
    main()
