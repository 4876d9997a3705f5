"""Write the bundled vehicle's six subsystems as FMUs, and the study's held-out scenarios, next to this file.

    python examples/vehicle_fmus/make_fmus.py

Each FMU is :func:`surrosim.realtime.subsystem_fmu.export_subsystem_fmu` of one subsystem of
``surrosim.vehicle:build_reference`` (pythonfmu: it runs in the importer's Python, which needs
surrosim). Generated, not committed (``.gitignore``).

The held-out scenarios (``validation/<name>.json``, surrosim-scenario version 2) are the bundled
scenarios that start at rest (``accel-brake``, ``slope-up``, ``slope-down``) as time series of
every input of the study: the driver inputs the bundled scenario holds (built closed loop on
the native reference) and the road under the native car along its own run (grade, the four
wheel heights, friction), at the knots that reproduce them. They are written from the bundled
scenarios by this code, before any fit, and never used to choose a setting.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FACTORY = "surrosim.vehicle:build_reference"
SUBSYSTEMS = ("engine", "powertrain", "vertical_load", "tire", "handling", "suspension")
#: the bundled scenarios that start at rest (the FMUs start from the subsystems' initial states)
HELD_OUT = ("accel-brake", "slope-up", "slope-down")


def export(dest: Path = HERE) -> list[Path]:
    """The six FMUs, ``dest/<subsystem>.fmu``."""
    from surrosim.realtime.subsystem_fmu import export_subsystem_fmu

    return [export_subsystem_fmu(FACTORY, name, dest / f"{name}.fmu") for name in SUBSYSTEMS]


def held_out(dest: Path = HERE / "validation") -> list[Path]:
    """The held-out scenarios, ``dest/<name>.json``."""
    from surrosim._safeio import atomic_write_text
    from surrosim.study.engine import _knots
    from surrosim.vehicle import VehicleModel, get_scenario
    from surrosim.vehicle.model import DRIVER_COLUMNS, ROAD_COLUMNS

    dest.mkdir(parents=True, exist_ok=True)
    out = []
    for name in HELD_OUT:
        sc = get_scenario(name)
        if sc.initial_speed != 0.0:
            raise ValueError(f"{name}: starts at {sc.initial_speed} m/s; the FMU study starts at rest")
        vm = VehicleModel(sc.road)
        rec = vm.simulate(sc.driver_inputs(vm.dt))
        cols = DRIVER_COLUMNS + ROAD_COLUMNS
        U = np.column_stack([rec.column(c)[:, 0] for c in cols])
        t = np.arange(U.shape[0]) * vm.dt
        keep = _knots(t, U)
        doc = {"format": "surrosim-scenario", "version": 2, "name": name,
               "description": f"held-out: the bundled scenario {name!r} (driver inputs and the road under the native "
                              f"car), converted by make_fmus.py before any fit",
               "duration": float(sc.duration),
               "inputs": {"time": [float(x) for x in t[keep]],
                          **{c: [float(x) for x in U[keep, j]] for j, c in enumerate(cols)}}}
        out.append(atomic_write_text(dest / f"{name}.json", json.dumps(doc, indent=1, allow_nan=False) + "\n"))
    return out


if __name__ == "__main__":
    for p in export() + held_out():
        print(f"wrote {p}")
    sys.exit(0)
