"""Cost per macro step of the coupled mass-spring FMU pair (gemseo-fmu 3.1.1) through FMPy.

Run: ``PYTHONPATH=src python benchmarks/fmu_pair.py``. Needs the gemseo-fmu 3.1.1 wheel
(LGPL, not committed): taken from ``surrosim._cache.cache_dir("fmu-wheels")``, downloaded there
with ``pip download --no-deps gemseo-fmu==3.1.1`` if missing.

Prints the median over repeats of (wall time of one run of T steps) / T for:

``pair simulate``
    ``MassSpringSubSystem1`` + ``MassSpringSubSystem2`` as two FMUSubsystems in one System,
    ``SystemModel.simulate`` (the interpreted step; per FMU and step: ``fmi2GetReal``,
    ``fmi2SetReal``, ``fmi2DoStep``).
``pair step()``
    the same, one ``SystemModel.step`` call per step.
``pair, FMI calls only``
    the same FMI calls on two FMPy instances in a bare Python loop (the library functions
    called through ctypes with preallocated buffers, as FMUSubsystem calls them): the floor set
    by ctypes and the FMUs' own work, which is mostly in ``fmi2DoStep``.
``monolithic simulate``
    ``MassSpringSystem.fmu`` alone as one FMUSubsystem.

The kinds are timed in turns so that load on the machine affects them alike.
"""

from __future__ import annotations

import ctypes
import platform
import statistics
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import fmpy
import numpy as np
from fmpy import fmi2

from surrosim._cache import cache_dir
from surrosim.system import FMUSubsystem, System, SystemModel

WHEEL = "gemseo_fmu-3.1.1-py3-none-any.whl"
STEPS = 2000
REPEATS = 9
DT = 1e-3


def cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def fmus(folder: Path) -> Path:
    wheel = cache_dir("fmu-wheels") / WHEEL
    if not wheel.is_file():
        wheel.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "gemseo-fmu==3.1.1", "-d",
                        str(wheel.parent)], check=True)
    with zipfile.ZipFile(wheel) as z:
        for name in ("MassSpringSubSystem1", "MassSpringSubSystem2", "MassSpringSystem"):
            (folder / f"{name}.fmu").write_bytes(z.read(f"gemseo_fmu/problems/fmu_files/linux/{name}.fmu"))
    return folder


class Bare:
    """Two FMPy instances stepped with the calls FMUSubsystem makes, nothing else."""

    def __init__(self, folder: Path):
        self.units = []
        for name, ins, outs in (("MassSpringSubSystem1", ["k1", "k2", "m1", "x2"], ["v1", "x1"]),
                                ("MassSpringSubSystem2", ["k2", "k3", "m2", "x1"], ["v2", "x2"])):
            path = str(folder / f"{name}.fmu")
            md = fmpy.read_model_description(path)
            vr = {v.name: v.valueReference for v in md.modelVariables}
            fmu = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(path), modelIdentifier=name,
                                 instanceName=name)
            fmu.instantiate()
            ivr = (fmi2.fmi2ValueReference * 4)(*[vr[n] for n in ins])
            ovr = (fmi2.fmi2ValueReference * 2)(*[vr[n] for n in outs])
            self.units.append((fmu, ivr, ovr, (ctypes.c_double * 4)(), (ctypes.c_double * 2)()))
        self.reset()

    def reset(self) -> None:
        for fmu, *_ in self.units:
            if getattr(fmu, "_started", False):
                fmu.reset()
            fmu._started = True
            fmu.setupExperiment(tolerance=1e-6, startTime=0.0)
            fmu.enterInitializationMode()
            fmu.exitInitializationMode()

    def run(self, steps: int) -> None:
        (f1, i1, o1, u1, y1), (f2, i2, o2, u2, y2) = self.units
        c1, c2 = f1.component, f2.component
        get1, set1, step1 = f1.dll.fmi2GetReal, f1.dll.fmi2SetReal, f1.dll.fmi2DoStep
        get2, set2, step2 = f2.dll.fmi2GetReal, f2.dll.fmi2SetReal, f2.dll.fmi2DoStep
        for k in range(steps):
            t = k * DT
            get1(c1, o1, 2, y1)
            get2(c2, o2, 2, y2)
            u1[:] = (1.0, 1.0, 1.0, y2[1])
            u2[:] = (1.0, 1.0, 1.0, y1[1])
            set1(c1, i1, 4, u1)
            step1(c1, t, DT, 1)
            set2(c2, i2, 4, u2)
            step2(c2, t, DT, 1)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = fmus(Path(tmp))
        pair = SystemModel(System([FMUSubsystem(folder / "MassSpringSubSystem1.fmu"),
                                   FMUSubsystem(folder / "MassSpringSubSystem2.fmu")], dt=DT))
        mono = SystemModel(System([FMUSubsystem(folder / "MassSpringSystem.fmu")], dt=DT), inputs=pair.input_names)
        bare = Bare(folder)
        E = np.ones((STEPS, len(pair.input_names)))
        u = E[0]
        times: dict[str, list[float]] = {k: [] for k in ("pair simulate", "pair step()", "pair, FMI calls only",
                                                         "monolithic simulate")}
        for _ in range(REPEATS):
            pair.reset()
            t0 = time.perf_counter()
            pair.simulate(E, record=True)
            times["pair simulate"].append((time.perf_counter() - t0) / STEPS)
            pair.reset()
            t0 = time.perf_counter()
            for _ in range(STEPS):
                pair.step(u)
            times["pair step()"].append((time.perf_counter() - t0) / STEPS)
            bare.reset()
            t0 = time.perf_counter()
            bare.run(STEPS)
            times["pair, FMI calls only"].append((time.perf_counter() - t0) / STEPS)
            mono.reset()
            t0 = time.perf_counter()
            mono.simulate(E, record=True)
            times["monolithic simulate"].append((time.perf_counter() - t0) / STEPS)
        print(f"{cpu()}, Python {platform.python_version()}, "
              f"FMPy {fmpy.__version__}; {STEPS} steps of {DT:g} s, median of {REPEATS}")
        for k, v in times.items():
            print(f"{k:22s} {statistics.median(v) * 1e6:8.1f} us/step  (min {min(v) * 1e6:.1f})")


if __name__ == "__main__":
    main()
