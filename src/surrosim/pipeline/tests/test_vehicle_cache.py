"""The vehicle GSBM's step (road, cascade, pose) is generated and loaded from the disk cache by a later process."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from surrosim.pipeline.assemble import VehicleGSBM

_SCRIPT = """
import json, sys
import numpy as np
from surrosim.pipeline.assemble import VehicleGSBM
v = VehicleGSBM(sys.argv[1])
U = np.load(sys.argv[2])
Y = v.simulate(U)
v.reset(U[0])
y0 = v.step(U[0])
print(json.dumps({"use": v._vs.cache_use(), "cached": v._vs.cached, "Y": Y.tolist(), "y0": y0.tolist()}))
"""


def _inputs(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    U = np.zeros((n, 3))   # throttle %, brake torque N*m, steering-wheel angle rad
    U[:, 0] = 30.0
    U[:, 2] = 0.3 * np.sin(2 * np.pi * 0.5 * t)
    return U


@pytest.mark.slow
def test_a_second_process_loads_the_vehicle_step_and_gives_the_same_numbers(quick_study, tmp_path):
    v = VehicleGSBM(quick_study)
    assert v._vs.cached
    U = _inputs(600)
    np.save(tmp_path / "U.npy", U)
    env = {**os.environ, "SURROSIM_CACHE": str(tmp_path / "cache")}

    def run() -> dict:
        out = subprocess.run([sys.executable, "-c", _SCRIPT, str(quick_study), str(tmp_path / "U.npy")], env=env,
                             capture_output=True, text=True, timeout=900, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first, second = run(), run()
    assert first["cached"] and second["cached"]
    assert first["use"]["loaded"] == 0 and first["use"]["compiled"] == 2      # run and call
    assert second["use"] == {"loaded": 2, "compiled": 0}
    assert second["Y"] == first["Y"] and second["y0"] == first["y0"]
    want = v.simulate(U)
    np.testing.assert_array_equal(np.array(first["Y"]), want)
    assert np.all(np.isfinite(want)) and want[-1, v.output_names.index("travelled_distance")] > 0
    assert len(list((tmp_path / "cache" / "vehicles").glob("vehicle_*.py"))) == 1


def test_the_compiled_run_equals_step_by_step_and_a_later_road_is_used(quick_study):
    from surrosim.vehicle import bump

    v = VehicleGSBM(quick_study, initial_speed=10.0)
    U = _inputs(800)
    flat = v.simulate(U)
    v.reset(U[0])
    np.testing.assert_array_equal(np.vstack([v.step(u) for u in U]), flat)
    v.road = bump(1.0, 0.5, 0.05)   # reached within the run: the ride differs from the flat road's
    bumped = v.simulate(U)
    ride = [v.output_names.index(c) for c in ("bounce", "pitch")]
    assert ride and not np.array_equal(bumped[:, ride], flat[:, ride])


def test_a_reset_with_the_same_start_reuses_the_reference_step(quick_study, monkeypatch):
    import surrosim.pipeline.assemble as assemble

    v = VehicleGSBM(quick_study, initial_speed=10.0)
    U = _inputs(50)
    first = v.reference_initial(U[0])
    built = []
    real = assemble.VehicleModel
    monkeypatch.setattr(assemble, "VehicleModel", lambda *a, **k: built.append(1) or real(*a, **k))
    again = v.reference_initial(U[0])
    assert again == first and not built                      # the same start: no reference step
    again[next(iter(again))] = 99.0
    assert v.reference_initial(U[0]) == first                # a copy each time
    faster = v.reference_initial(U[0], initial_speed=12.0)
    assert len(built) == 1 and faster != first               # another speed: stepped
    v.reset(U[0])
    Y1 = v.simulate(U)
    v.reset(U[0])
    np.testing.assert_array_equal(v.simulate(U), Y1)
