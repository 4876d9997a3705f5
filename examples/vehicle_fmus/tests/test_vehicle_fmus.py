"""The bundled vehicle as six FMUs: exported by surrosim, imported back as a study of FMUs, the same
couplings, the same three submodels and the same run as the native vehicle.

The FMUs are generated (``make_fmus.py``) into a temporary folder beside a copy of the study file;
nothing generated is committed.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pythonfmu", reason="the FMU export needs the fmu extra: pip install 'surrosim[fmu]'")

from surrosim.decompose import DSM, decompose  # noqa: E402
from surrosim.study import Study, load_input_scenario  # noqa: E402
from surrosim.study.engine import reference_model  # noqa: E402
from surrosim.vehicle import VehicleModel, build_reference  # noqa: E402
from surrosim.vehicle.model import DRIVER_COLUMNS, ROAD_COLUMNS  # noqa: E402

HERE = Path(__file__).resolve().parents[1]
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import make_fmus  # noqa: E402  (the example's own script)


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    """The committed study file beside freshly made FMUs and held-out scenarios."""
    folder = tmp_path_factory.mktemp("vehicle_fmus")
    shutil.copy(HERE / "study.toml", folder / "study.toml")
    make_fmus.export(folder)
    make_fmus.held_out(folder / "validation")
    return folder / "study.toml"


def _marks(dsm: DSM) -> dict[tuple[str, str], set[str]]:
    """(receiver, provider) -> the signals, a sized port's columns named as the FMUs name them."""
    out: dict[tuple[str, str], set[str]] = {}
    for m in dsm.marks:
        out.setdefault((m.receiver, m.provider), set()).update(lk.port for lk in m.links)
    return out


def test_the_fmus_give_the_native_dsm_and_its_three_submodels(study):
    from fmpy.validation import validate_fmu

    for name in make_fmus.SUBSYSTEMS:
        assert validate_fmu(str(study.parent / f"{name}.fmu")) == []
    s = Study.from_toml(study)
    for p in s.validation.scenarios:                                   # the held-out inputs are in range
        load_input_scenario(p, s.inputs)
    fmus = s.build_system()
    native = build_reference()
    cols = {p.name: p.columns for sub in native.subsystems for p in sub.inputs + sub.outputs}
    want = {k: {c for port in v for c in cols[port]} for k, v in _marks(DSM.from_system(native)).items()}
    assert _marks(DSM.from_system(fmus)) == want                     # every coupling, every signal
    for sub in fmus.subsystems:                                        # feedthrough from ModelStructure
        twin = native.subsystem(sub.name)
        for p in twin.outputs:
            direct = {c for d in twin.direct_inputs(p.name) for c in twin.port(d).columns}
            assert all(set(sub.direct_inputs(c)) == direct for c in p.columns), (sub.name, p.name)
    members = [list(m.members) for m in decompose(fmus, tear="declared", verify=False).submodels]
    assert members == [list(m.members) for m in decompose(native, tear="declared", verify=False).submodels] == [
        ["engine", "powertrain"], ["handling", "vertical_load", "tire"], ["suspension"]]
    torn = {(t.consumer, t.port) for t in decompose(fmus, tear="declared", verify=False).torn}
    assert torn == {(t.consumer, c) for t in decompose(native, tear="declared", verify=False).torn
                    for c in cols[t.port]} == {("powertrain", "longitudinal_velocity")} | {
        ("powertrain", f"wheel_speed_{w}") for w in ("fl", "fr", "rl", "rr")}


def test_the_six_fmus_run_as_the_native_vehicle_within_the_loop_tolerance(study):
    """A held-out scenario's first 4 s (pull-away at full throttle, a shift): the same kernels at the
    same step, the loops solved by the same fixed point over the FMI calls, in the same order. The
    study's System solves its loops to FixedPoint's default tolerance (rtol = atol = 1e-9), the native
    reference to its own (rtol 1e-8, atol 1e-6): the runs agree to that, not bit for bit."""
    s = Study.from_toml(study)
    sc = load_input_scenario(study.parent / "validation" / "accel-brake.json", s.inputs)
    U = sc.inputs(s.inputs, s.system.dt)[:4000]
    ref = reference_model(s)
    ref.reset(u0=U[0])
    got = ref.simulate(U)
    native = VehicleModel(False)
    cols = DRIVER_COLUMNS + ROAD_COLUMNS
    Un = U[:, [s.input_names.index(c) for c in cols]]
    native.reset(Un[0])                       # both solve their first signals at the first inputs
    want = native.simulate(Un)
    for c in ("longitudinal_velocity", "engine_speed", "gear", "normal_load_fl", "bounce", "pitch", "wheel_speed_rl",
              "lateral_acceleration"):
        a, b = got.column(c)[:, 0], want.column(c)[:, 0]
        scale = max(float(np.max(np.abs(b))), 1e-9)
        assert float(np.max(np.abs(a - b))) <= 1e-6 * scale, c
    np.testing.assert_array_equal(got.column("gear"), want.column("gear"))   # the same shifts, at the same steps
    assert want.column("gear")[-1, 0] >= 2 and got.column("longitudinal_velocity")[-1, 0] > 5.0
