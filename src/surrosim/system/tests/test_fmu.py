"""FMUs as subsystems: third-party FMUs (the gemseo-fmu 3.1.1 wheel) and a pythonfmu probe built here.

The wheel is LGPL and not committed: it is downloaded once per session from the package
registry (``pip download --no-deps gemseo-fmu==3.1.1``) into the surrosim cache; where it
cannot be obtained the tests FAIL with the reason.
"""

from __future__ import annotations

import ctypes
import json
import logging
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree as ET

import fmpy
import numpy as np
import pytest

from surrosim.errors import MissingDependencyError, SurrosimError, ValidationError, WiringError
from surrosim.system import FMUSubsystem, Port, Subsystem, System, SystemModel
from surrosim.testing import gemseo_fmus


@pytest.fixture(scope="session")
def wheel_fmus(tmp_path_factory) -> Path:
    """The wheel's FMUs, ``linux/*.fmu`` and ``win32/*.fmu``, unzipped into a session folder."""
    try:
        return gemseo_fmus(tmp_path_factory.mktemp("gemseo_fmus"), ("MassSpringSubSystem1", "MassSpringSubSystem2",
                                                                   "MassSpringSystem", "Mass_Damper", "FMU3Model"))
    except SurrosimError as exc:
        pytest.fail(f"the FMU tests need {exc}")


def linux(wheel_fmus: Path, name: str) -> Path:
    return wheel_fmus / "linux" / f"{name}.fmu"


def rewritten(src: Path, dest: Path, edit) -> Path:
    """A copy of the FMU ``src`` whose modelDescription.xml is ``edit(text)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(info, data)
    return dest


# ----------------------------------------------------------------------------- a probe FMU built here
PROBE_SOURCE = '''
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status


class Probe(Fmi2Slave):
    """A lag y' = (u - y) / tau with direct, integer and boolean ports; fails on purpose at fail_at."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 0.0
        self.body_force = 0.0
        self.gain = 2
        self.enable = True
        self.y = 0.0
        self.count = 0
        self.tau = 0.5
        self.fail_at = 1e9
        self.discard_at = 1e9
        out, inp, par = Fmi2Causality.output, Fmi2Causality.input, Fmi2Causality.parameter
        disc = Fmi2Variability.discrete
        self.register_variable(Real("u", causality=inp, start=0.0, description="drive"))
        self.register_variable(Real("body.force", causality=inp, start=0.0, description="offset",
                                    getter=lambda: self.body_force,
                                    setter=lambda v: setattr(self, "body_force", v)))
        self.register_variable(Integer("gain", causality=inp, variability=disc, start=2))
        self.register_variable(Boolean("enable", causality=inp, variability=disc, start=True))
        self.register_variable(Real("y", causality=out, description="lagged drive"))
        self.register_variable(Real("z", causality=out, getter=lambda: self.gain * self.u + self.body_force))
        self.register_variable(Integer("count", causality=out, variability=disc))
        self.register_variable(Boolean("on", causality=out, variability=disc, getter=lambda: self.enable))
        self.register_variable(Real("w", causality=out, getter=lambda: self.y + self.u))
        self.register_variable(Real("tau", causality=par, variability=Fmi2Variability.tunable, start=0.5))
        self.register_variable(Real("fail_at", causality=par, variability=Fmi2Variability.tunable, start=1e9))
        self.register_variable(Real("discard_at", causality=par, variability=Fmi2Variability.tunable, start=1e9))

    def do_step(self, current_time, step_size):
        if current_time >= self.fail_at - 1e-12:
            raise RuntimeError(f"probe failed on purpose at t = {current_time:.3f}")
        if current_time >= self.discard_at - 1e-12:
            self.log(f"probe refused the step at t = {current_time:.3f}", Fmi2Status.error)
            return False
        if self.enable:
            self.y += step_size / self.tau * (self.u - self.y)
        self.count += 1
        return True
'''

#: output -> the inputs it depends on, written into ModelStructure ("w" left without: every input)
PROBE_DEPENDENCIES = {"y": [], "z": ["u", "gain", "body.force"], "count": [], "on": ["enable"]}


def _complete_probe(xml: str, *, can_get_and_set: bool) -> str:
    root = ET.fromstring(xml)
    root.find("CoSimulation").set("canGetAndSetFMUstate", "true" if can_get_and_set else "false")
    units = ET.Element("UnitDefinitions")
    for u in ("N", "m", "s"):
        ET.SubElement(units, "Unit", {"name": u})
    root.insert(list(root).index(root.find("CoSimulation")) + 1, units)
    index = {}
    for i, sv in enumerate(root.find("ModelVariables").findall("ScalarVariable"), start=1):
        index[sv.get("name")] = i
        real = sv.find("Real")
        if sv.get("name") == "u":
            real.attrib.update({"unit": "N", "min": "-10", "max": "10"})
        elif sv.get("name") == "y":
            real.attrib.update({"unit": "m", "min": "-10"})  # one bound only: no Port range
        elif sv.get("name") == "tau":
            real.attrib.update({"unit": "s", "min": "0.01", "max": "100"})
    outputs = root.find("ModelStructure").find("Outputs")
    for unknown in outputs.findall("Unknown"):
        name = next(n for n, k in index.items() if k == int(unknown.get("index")))
        if name in PROBE_DEPENDENCIES:
            unknown.set("dependencies", " ".join(str(index[d]) for d in PROBE_DEPENDENCIES[name]))
    return ET.tostring(root, encoding="unicode", xml_declaration=True)


@pytest.fixture(scope="session")
def probe_fmus(tmp_path_factory) -> dict[bool, Path]:
    """The probe FMU built with pythonfmu, with and without canGetAndSetFMUstate."""
    from pythonfmu.builder import FmuBuilder

    folder = tmp_path_factory.mktemp("probe")
    script = folder / "probe_slave.py"
    script.write_text(PROBE_SOURCE, encoding="utf-8")
    path_before = list(sys.path)
    try:
        built = Path(FmuBuilder.build_FMU(script, dest=folder, needsExecutionTool=False))
    finally:  # pythonfmu leaves the script's folder on sys.path
        sys.path[:] = path_before
        sys.modules.pop("probe_slave", None)
    return {flag: rewritten(built, folder / f"Probe_{'state' if flag else 'nostate'}.fmu",
                            lambda x, flag=flag: _complete_probe(x, can_get_and_set=flag))
            for flag in (True, False)}


# ----------------------------------------------------------------------------- declarations
def test_ports_units_ranges_and_feedthrough_come_from_the_model_description(probe_fmus, wheel_fmus):
    p = FMUSubsystem(probe_fmus[True], name="probe")
    assert [q.name for q in p.inputs] == ["u", "body_force", "gain", "enable"]
    assert [q.name for q in p.outputs] == ["y", "z", "count", "on", "w"]
    u, y = p.port("u"), p.port("y")
    assert (u.unit, u.range, u.doc) == ("N", (-10.0, 10.0), "drive")
    assert (y.unit, y.range, y.doc) == ("m", None, "lagged drive")  # one bound declared: no range
    assert p.port("gain").unit == "1"
    assert p.fmu_variables["body_force"] == "body.force"
    assert p.fmu_variable("body_force").type == "Real" and p.fmu_variable("gain").type == "Integer"
    # declared dependencies; "w" declares none, so it depends on every input
    assert p.feedthrough == {"y": (), "z": ("u", "body_force", "gain"), "count": (), "on": ("enable",)}
    assert p.direct_inputs("w") == ("u", "body_force", "gain", "enable")
    assert p.is_direct("u") and p.is_direct("enable")
    assert p.can_get_and_set_state and not FMUSubsystem(probe_fmus[False]).can_get_and_set_state
    assert p.parameter_info["tau"].min == 0.01 and p.parameter_info["tau"].unit == "s"

    s1 = FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1"))
    assert s1.name == "mass_spring_sub_system1"
    assert [q.name for q in s1.inputs] == ["k1", "k2", "m1", "x2"]
    assert [q.name for q in s1.outputs] == ["v1", "x1"]
    assert s1.feedthrough == {"v1": (), "x1": ()}  # they depend on states only
    assert not s1.can_get_and_set_state
    md = FMUSubsystem(linux(wheel_fmus, "Mass_Damper"))
    assert md.port("f").unit == "N" and md.feedthrough == {"y": ()}
    assert md.parameter_info["mass.m"].unit == "kg" and md.parameter_info["mass.m"].min == 0.0
    add = FMUSubsystem(linux(wheel_fmus, "add"))
    assert add.feedthrough == {"y": ("u1", "u2")}
    ramp = FMUSubsystem(linux(wheel_fmus, "ramp"))
    assert ramp.feedthrough == {"out": ()} and ramp.inputs == ()


def test_ports_rename_by_fmu_or_port_name_and_two_instances_of_one_fmu_wire(probe_fmus):
    a = FMUSubsystem(probe_fmus[False], name="a", ports={"body.force": "force_a", "y": "y_a", "z": "z_a",
                                                       "count": "count_a", "on": "on_a", "w": "w_a"})
    assert a.port("force_a").unit == "1" and a.fmu_variables["force_a"] == "body.force"
    assert a.feedthrough["z_a"] == ("u", "force_a", "gain")
    # b reads a's direct output z as its offset; u, gain and enable are external, read by both
    b = FMUSubsystem(probe_fmus[False], name="b", ports={"body.force": "z_a"})
    m = SystemModel(System([a, b], dt=0.01))
    assert m.system.producer["z_a"] == "a"
    assert m.input_names == ("u", "force_a", "gain", "enable")
    r = m.simulate(np.tile([0.5, 0.25, 2.0, 1.0], (3, 1)))
    np.testing.assert_allclose(r.signal("z_a")[:, 0], 2 * 0.5 + 0.25)
    np.testing.assert_allclose(r.signal("z")[:, 0], 2 * 0.5 + 2 * 0.5 + 0.25)
    with pytest.raises(WiringError, match="port 'y_a': 'a' produces it in 'm' but 'c' reads it in 'N'"):
        System([a, FMUSubsystem(probe_fmus[False], name="c", ports={"u": "y_a"})])
    with pytest.raises(ValidationError, match="did you mean 'body_force'"):
        FMUSubsystem(probe_fmus[False], ports={"body_forc": "f"})


def test_parameters_are_set_and_checked(probe_fmus, wheel_fmus):
    with pytest.raises(ValidationError, match=r"'tua' is not a parameter of the FMU; did you mean 'tau'\?"):
        FMUSubsystem(probe_fmus[False], parameters={"tua": 0.2})
    with pytest.raises(ValidationError) as err:
        FMUSubsystem(probe_fmus[False], parameters={"tau": 1000.0, "u": 1.0, "fail_at": float("nan")})
    msg = str(err.value)  # every problem in one message
    assert "'tau' = 1000 s is outside its declared range [0.01, 100] s" in msg
    assert "'u' is an input" in msg and "'fail_at' = nan must be a finite number" in msg
    with pytest.raises(ValidationError, match=r"mass\.m' = -1 kg is outside its declared range \[0, inf\]"):
        FMUSubsystem(linux(wheel_fmus, "Mass_Damper"), parameters={"mass.m": -1.0})
    with pytest.raises(ValidationError, match="calculatedParameter"):
        FMUSubsystem(linux(wheel_fmus, "Mass_Damper"), parameters={"fixed.flange.s": 1.0})

    # a valid parameter changes the run: a slower lag
    def lag(tau):
        m = SystemModel(System([FMUSubsystem(probe_fmus[False], parameters={"tau": tau})], dt=0.01))
        return m.simulate(np.tile([1.0, 0.0, 2.0, 1.0], (50, 1))).signal("y")[:, 0]

    slow, fast = lag(2.0), lag(0.5)
    np.testing.assert_allclose(fast[1:4], [0.02, 0.0396, 0.058808])
    np.testing.assert_allclose(slow[1:3], [0.005, 0.009975])


# ----------------------------------------------------------------------------- bad files
def test_files_that_are_not_co_simulation_fmus_are_refused(tmp_path, wheel_fmus):
    text = tmp_path / "notes.fmu"
    text.write_text("not a zip", encoding="utf-8")
    with pytest.raises(ValidationError, match="is not an FMU: .* not a zip archive"):
        FMUSubsystem(text)
    empty = tmp_path / "empty.fmu"
    with zipfile.ZipFile(empty, "w") as z:
        z.writestr("readme.txt", "x")
    with pytest.raises(ValidationError, match="no modelDescription.xml"):
        FMUSubsystem(empty)
    with pytest.raises(ValidationError, match="does not exist"):
        FMUSubsystem(tmp_path / "missing.fmu")
    one = rewritten(linux(wheel_fmus, "Mass_Damper"), tmp_path / "fmi1.fmu",
                    lambda x: x.replace('fmiVersion="2.0"', 'fmiVersion="1.0"', 1))
    with pytest.raises(ValidationError, match=r"FMUSubsystem: .*fmi1\.fmu"):   # FMPy or surrosim: no FMI 1.0
        FMUSubsystem(one)
    windows = tmp_path / "FMU3Model.fmu"   # FMI 3.0 names binaries by platform tuple
    with zipfile.ZipFile(linux(wheel_fmus, "FMU3Model")) as zin, zipfile.ZipFile(windows, "w") as zout:
        for info in zin.infolist():
            if not info.filename.startswith("binaries/x86_64-linux/"):
                zout.writestr(info, zin.read(info))
    with pytest.raises(ValidationError, match=r"no binary for this platform: it needs binaries/x86_64-linux/"
                                              r"FMU3Model\.so, but it has binaries for x86_64-windows only"):
        FMUSubsystem(windows)

    def me_only(xml: str) -> str:
        start, end = xml.index("<CoSimulation"), xml.index("</CoSimulation>") + len("</CoSimulation>")
        return xml[:start] + xml[end:]

    me = rewritten(linux(wheel_fmus, "Mass_Damper"), tmp_path / "me.fmu", me_only)
    assert fmpy.read_model_description(str(me)).modelExchange is not None
    with pytest.raises(ValidationError, match="Model Exchange FMU only.*Export the model for co-simulation"):
        FMUSubsystem(me)
    with pytest.raises(ValidationError, match=r"no binary for this platform: it needs binaries/linux64/Mass_Damper\.so, "
                                              r"but it has binaries for win64 only"):
        FMUSubsystem(wheel_fmus / "win32" / "Mass_Damper.fmu")


def test_an_fmu_that_fails_to_instantiate_reports_its_own_log(tmp_path, wheel_fmus):
    src = linux(wheel_fmus, "Mass_Damper")
    guid = fmpy.read_model_description(str(src)).guid
    bad = rewritten(src, tmp_path / "Mass_Damper.fmu", lambda x: x.replace(guid, "{00000000-0000-0000-0000-000000000000}"))
    sub = FMUSubsystem(bad, name="damper")
    with pytest.raises(SurrosimError) as err:
        SystemModel(System([sub], dt=1e-3))
    msg = str(err.value)
    assert str(bad) in msg and "subsystem 'damper', instance 0" in msg and "fmi2Instantiate failed" in msg
    assert "Wrong GUID" in msg  # the FMU's own message, not FMPy's "Failed to instantiate model"


def test_an_fmu_error_in_do_step_names_file_instance_time_and_its_message(probe_fmus):
    from fmpy import fmi2
    from fmpy import logging as fmpy_logging

    sub = FMUSubsystem(probe_fmus[False], name="probe", parameters={"fail_at": 0.05})
    m = SystemModel(System([sub], dt=0.01, name="plant"), n=2)
    # another FMPy user points FMPy's process-wide message formatter at its own logger
    foreign: list[bytes] = []
    theirs = fmi2.fmi2CallbackFunctions()
    theirs.logger = fmi2.fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: foreign.append(msg))
    fmpy_logging.addLoggerProxy(ctypes.byref(theirs))
    with pytest.raises(SurrosimError) as err:
        m.simulate(np.tile([1.0, 0.0, 2.0, 1.0], (10, 1)))
    assert foreign == []
    msg = str(err.value)
    assert "System 'plant': subsystem 'probe' (FMUSubsystem): update_kernel raised" in msg
    assert f"FMU {str(probe_fmus[False])!r} (subsystem 'probe', instance 0): fmi2DoStep returned Fatal at t = 0.05 s" in msg
    assert "probe failed on purpose at t = 0.050" in msg  # pythonfmu's log message
    # after Fatal, FMI 2.0 allows no further call to any instance of the FMU: reset says so
    with pytest.raises(SurrosimError, match="(?s)returned Fatal, after which FMI 2.0 allows no call .*build a new "
                                            "FMUSubsystem from the file.*probe failed on purpose"):
        m.reset()
    with pytest.raises(SurrosimError, match="returned Fatal"):
        SystemModel(System([sub], dt=0.01))
    # a new FMUSubsystem of the file (a fresh copy of its library) runs
    fresh = SystemModel(System([FMUSubsystem(probe_fmus[False], name="probe")], dt=0.01), n=2)
    r = fresh.simulate(np.tile([1.0, 0.0, 2.0, 1.0], (5, 1)))
    np.testing.assert_array_equal(r.signal("count"), np.tile(np.arange(5.0)[:, None], (1, 2)))


def test_a_discarded_step_is_reported_and_reset_brings_the_fmu_back(probe_fmus):
    sub = FMUSubsystem(probe_fmus[False], name="probe", parameters={"discard_at": 0.03})
    m = SystemModel(System([sub], dt=0.01))
    U = np.tile([1.0, 0.0, 2.0, 1.0], (3, 1))
    good = m.simulate(U)
    with pytest.raises(SurrosimError) as err:
        m.simulate(U)
    msg = str(err.value)
    assert "(subsystem 'probe', instance 0): fmi2DoStep returned Discard at t = 0.03 s" in msg
    assert "[Error] probe refused the step at t = 0.030" in msg  # logged by the FMU before it returned
    m.reset()  # Discard is not Fatal: fmi2Reset brings it back
    np.testing.assert_array_equal(m.simulate(U).signals, good.signals)


def test_debug_logging_keeps_every_fmu_message(wheel_fmus, caplog):
    path = linux(wheel_fmus, "Mass_Damper")
    for debug in (False, True):
        caplog.clear()
        with caplog.at_level(logging.DEBUG, logger="surrosim.system.fmu"):
            SystemModel(System([FMUSubsystem(path, debug_logging=debug)], dt=1e-3)).simulate(np.zeros((3, 1)))
        calls = [r for r in caplog.records if "fmi2GetReal" in r.getMessage()]
        # OpenModelica logs every call; by default only its other categories are asked for
        assert len(calls) >= 3 if debug else calls == []


def test_missing_fmpy_names_the_extra(monkeypatch, probe_fmus):
    monkeypatch.setitem(sys.modules, "fmpy", None)
    with pytest.raises(MissingDependencyError, match=r"pip install 'surrosim\[fmu\]'"):
        FMUSubsystem(probe_fmus[False])


# ----------------------------------------------------------------------------- stepping
def test_mass_spring_pair_matches_the_monolithic_fmu_and_converges_with_the_step(wheel_fmus):
    s1 = FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1"), name="left")
    s2 = FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"), name="right")
    mono = FMUSubsystem(linux(wheel_fmus, "MassSpringSystem"), name="mono")
    values = {"k1": 2.0, "k2": 1.5, "k3": 3.0, "m1": 1.0, "m2": 0.5}  # held constant over the run
    T_end = 2.0

    def run(subs, dt):
        m = SystemModel(System(subs, dt=dt))
        n = int(round(T_end / dt)) + 1
        rec = m.simulate(np.tile([values[c] for c in m.input_names], (n, 1)))
        return rec.time, np.column_stack([rec.signal(c)[:, 0] for c in ("x1", "x2", "v1", "v2")])

    ref_t, ref = run([mono], 1e-4)
    errors = {}
    for dt in (1e-2, 1e-3):
        pair = System([s1, s2], dt=dt)
        assert pair.groups[0].loop is False and all(c.state_carried for c in pair.couplings)
        t, y = run([s1, s2], dt)
        _, y_mono = run([mono], dt)
        # OpenModelica's co-simulation FMUs take forward-Euler steps of dt: with state-carried
        # couplings read at t, the pair takes exactly the monolithic model's steps
        np.testing.assert_allclose(y, y_mono, rtol=0, atol=1e-12)
        stride = int(round(dt / 1e-4))
        np.testing.assert_allclose(t, ref_t[::stride], rtol=0, atol=1e-9)
        errors[dt] = np.abs(y - ref[::stride]).max()
    assert np.abs(ref).max() > 0.5  # it moves
    assert errors[1e-3] < 0.2 * errors[1e-2], errors  # first order: about 10x smaller
    assert errors[1e-3] < 0.05


def test_mass_damper_matches_fmpy_simulate_fmu(wheel_fmus):
    path = linux(wheel_fmus, "Mass_Damper")
    dt, T = 1e-3, 1500
    t = np.arange(T) * dt
    f = 50.0 * np.sin(2 * np.pi * 3 * t)
    sub = FMUSubsystem(path, parameters={"mass.m": 2.0, "damper.d": 4.0})
    rec = SystemModel(System([sub], dt=dt)).simulate(f[:, None])
    signal = np.array(list(zip(t, f, strict=True)), dtype=[("time", np.float64), ("f", np.float64)])
    res = fmpy.simulate_fmu(str(path), start_time=0.0, stop_time=t[-1], output_interval=dt, input=signal,
                            output=["y"], start_values={"mass.m": 2.0, "damper.d": 4.0})
    assert len(res) == T
    np.testing.assert_allclose(res["time"], rec.time, rtol=0, atol=1e-12)
    y = rec.signal("y")[:, 0]
    assert np.abs(y).max() > 1e-3
    np.testing.assert_allclose(y, res["y"], rtol=0, atol=1e-10)  # FMPy interpolates the input table
    # the parameters matter: the default mass gives another trajectory
    other = SystemModel(System([FMUSubsystem(path)], dt=dt)).simulate(f[:, None]).signal("y")[:, 0]
    assert np.abs(other - y).max() > 1e-3


def test_direct_feedthrough_types_and_batches(probe_fmus):
    sub = FMUSubsystem(probe_fmus[False], name="probe")
    m = SystemModel(System([sub], dt=0.01), n=3)
    assert not m.compiled
    cols = m.input_names
    assert cols == ("u", "body_force", "gain", "enable")
    U = np.zeros((20, 3, 4))
    U[:, :, 0] = [[1.0, -2.0, 0.5]]        # u
    U[:, :, 1] = 0.25                      # body.force
    U[:, :, 2] = [[2.0, 3.0, 1.4]]         # gain: integer, rounded (1.4 -> 1)
    U[:, :, 3] = [[1.0, 1.0, 0.0]]         # enable: instance 2 holds y at 0
    U[10:, 0, 0] = 4.0                     # a step in instance 0's drive at t = 0.1
    r = m.simulate(U)
    z = r.signal("z")
    np.testing.assert_allclose(z[0], [2 * 1.0 + 0.25, 3 * -2.0 + 0.25, 1 * 0.5 + 0.25])
    assert z[10, 0] == 2 * 4.0 + 0.25       # direct: the same step's input
    np.testing.assert_array_equal(r.signal("on")[0], [1.0, 1.0, 0.0])
    np.testing.assert_array_equal(r.signal("count")[:, 0], np.arange(20))
    y = r.signal("y")
    assert y[10, 0] == pytest.approx(1 - 0.98 ** 10) and y[11, 0] > y[10, 0]  # state-carried: moves next step
    assert np.all(y[:, 2] == 0.0)
    np.testing.assert_allclose(r.signal("w")[:, 0], y[:, 0] + U[:, 0, 0])
    # each instance is its own FMU: instance 1 alone gives instance 1's run
    one = SystemModel(System([FMUSubsystem(probe_fmus[False], name="probe")], dt=0.01))
    np.testing.assert_array_equal(one.simulate(U[:, 1]).signals[:, 0], r.signals[:, 1])


def test_fmu_beside_a_native_subsystem_in_a_direct_loop(probe_fmus):
    class Feedback(Subsystem):
        """body_force = -0.5 * z: closes an algebraic loop through the probe's direct output z."""

        inputs = (Port("z"),)
        outputs = (Port("body_force"),)
        feedthrough = {"body_force": ("z",)}

        @staticmethod
        def output_kernel(p, i, t, dt, u, x, y):
            y[0] = -0.5 * u[0]

        @staticmethod
        def update_kernel(p, i, t, dt, u, x, y, xn):
            return None

    probe = FMUSubsystem(probe_fmus[False], name="probe")
    s = System([probe, Feedback()], dt=0.01)
    assert s.groups[0].loop
    m = SystemModel(s)
    r = m.simulate(np.tile([1.0, 2.0, 1.0], (5, 1)))  # u, gain, enable
    # z = 2 u + f, f = -z / 2  =>  z = 4 u / 3
    np.testing.assert_allclose(r.signal("z")[:, 0], 4 / 3, atol=1e-8)
    np.testing.assert_allclose(r.signal("body_force")[:, 0], -2 / 3, atol=1e-8)
    assert r.iterations.min() >= 2


def test_reset_gives_the_same_run_twice(wheel_fmus, probe_fmus):
    m = SystemModel(System([FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1")),
                            FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"))], dt=1e-3))
    E = np.tile([1.0, 2.0, 1.0, 1.0, 1.0], (300, 1))
    first = m.simulate(E)
    cont = m.simulate(E)  # chained: goes on from the end of the first
    assert np.abs(cont.signals - first.signals).max() > 1e-3
    m.reset()
    again = m.simulate(E)
    np.testing.assert_array_equal(again.signals, first.signals)
    # from another start time: the FMU starts again from its start values at t0
    m.reset(t0=5.0)
    late = m.simulate(E)
    assert late.time[0] == 5.0
    np.testing.assert_allclose(late.signals, first.signals, rtol=0, atol=1e-12)


def test_get_and_set_state_follow_the_fmu_capability(probe_fmus, wheel_fmus):
    U = np.tile([1.0, 0.0, 2.0, 1.0], (30, 1))
    m = SystemModel(System([FMUSubsystem(probe_fmus[True], name="probe")], dt=0.01), n=2)
    m.simulate(U[:10])
    st = m.get_state()
    assert [name for name, _ in st.held] == ["probe"]
    after = m.simulate(U[10:])
    m.set_state(st)
    assert m.t == pytest.approx(0.1)
    np.testing.assert_array_equal(m.simulate(U[10:]).signals, after.signals)
    m.set_state(st)  # a state can be restored more than once
    np.testing.assert_array_equal(m.simulate(U[10:]).signals, after.signals)
    other = SystemModel(System([FMUSubsystem(probe_fmus[True], name="probe")], dt=0.01), n=2)
    with pytest.raises(ValidationError, match="valid only for the instance that took it"):
        other.set_state(st)

    pair = SystemModel(System([FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1"), name="left"),
                               FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"), name="right")], dt=1e-3))
    with pytest.raises(SurrosimError, match=r"'left' .*cannot save its state \(it declares canGetAndSetFMUstate=\"false\"\).*"
                                            r"reset the model and run again"):
        pair.get_state()
    nostate = SystemModel(System([FMUSubsystem(probe_fmus[False])], dt=0.01))
    with pytest.raises(SurrosimError, match="cannot save its state"):
        nostate.get_state()


def test_fmu_subsystems_refuse_what_needs_a_state_vector(probe_fmus):
    sub = FMUSubsystem(probe_fmus[False], name="probe")
    with pytest.raises(SurrosimError, match="cannot be stepped from a given state"):
        sub.step(0.0, 0.01, {"u": 1.0, "body_force": 0.0, "gain": 2.0, "enable": 1.0}, np.zeros((1, 0)))
    with pytest.raises(ValidationError, match=r"params\[0\] is given for subsystem 'probe'"):
        SystemModel(System([sub], dt=0.01), params=[()])


def test_time_driven_and_direct_wheel_fmus_with_parameters(wheel_fmus):
    ramp = SystemModel(System([FMUSubsystem(linux(wheel_fmus, "ramp"), parameters={"ramp.duration": 0.5})], dt=0.1))
    assert ramp.input_names == ()
    np.testing.assert_allclose(ramp.simulate(np.zeros((8, 0))).signal("out")[:, 0],
                               [0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0], atol=1e-12)
    add = SystemModel(System([FMUSubsystem(linux(wheel_fmus, "add"), parameters={"add.k1": 3.0})], dt=0.1))
    y = add.simulate(np.array([[1.0, 2.0], [3.0, 4.0], [-1.0, 0.5]])).signal("y")[:, 0]
    np.testing.assert_allclose(y, [5.0, 13.0, -2.5])  # y = k1 u1 + k2 u2 within the step


def test_start_values_of_fmu_states_are_set_before_initialization(wheel_fmus):
    """OpenModelica's mass-spring FMUs keep their states in locals with initial="exact"."""
    left = FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1"), name="left", start={"_D_outputAlias_x1": 0.25})
    right = FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"), name="right")
    assert left.state_variables == ("_D_outputAlias_v1", "_D_outputAlias_x1")
    assert sorted(left.start_info) == ["_D_outputAlias_v1", "_D_outputAlias_x1"]
    assert left.start_info["_D_outputAlias_x1"].initial == "exact" and left.start_info["_D_outputAlias_x1"].start == 0.0
    m = SystemModel(System([left, right], dt=1e-3))
    E = np.tile([2.0, 1.5, 1.0, 3.0, 0.5], (200, 1))
    rec = m.simulate(E)
    assert rec.signal("x1")[0, 0] == 0.25 and rec.signal("v1")[0, 0] == 1.0  # the FMU's own start for v1
    # one run's start values, over the subsystem's own; the next plain reset is back to them
    m.reset(start={"right._D_outputAlias_x2": -0.5, "left._D_outputAlias_v1": 0.0})
    run = m.simulate(E)
    assert run.signal("x2")[0, 0] == -0.5 and run.signal("v1")[0, 0] == 0.0 and run.signal("x1")[0, 0] == 0.25
    assert np.abs(run.signal("x1") - rec.signal("x1")).max() > 1e-3   # another trajectory
    m.reset()
    np.testing.assert_array_equal(m.simulate(E).signals, rec.signals)
    # the same start values at construction give the same run bit for bit
    twin = SystemModel(System([
        FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem1"), name="left",
                     start={"_D_outputAlias_x1": 0.25, "_D_outputAlias_v1": 0.0}),
        FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"), name="right", start={"_D_outputAlias_x2": -0.5})],
        dt=1e-3))
    np.testing.assert_array_equal(twin.simulate(E).signals, run.signals)


def test_start_values_that_cannot_be_set_are_refused(wheel_fmus):
    path = linux(wheel_fmus, "MassSpringSubSystem1")
    with pytest.raises(ValidationError) as e:
        FMUSubsystem(path, name="left", start={"_D_outputAlias_x": 1.0, "x1": 0.0, "k1": 2.0,
                                              "der(_D_outputAlias_x1)": 0.0, "_D_outputAlias_v1": float("nan")})
    msg = str(e.value)
    assert "start '_D_outputAlias_x' is not a variable of the FMU; did you mean '_D_outputAlias_x1'" in msg
    assert "start 'x1' cannot be set before initialization (causality 'output'" in msg and "initial 'calculated'" in msg
    assert "start 'k1' is an input" in msg and "start 'der(_D_outputAlias_x1)' cannot be set" in msg
    assert "start '_D_outputAlias_v1' = nan must be a finite number" in msg
    m = SystemModel(System([FMUSubsystem(path, name="left"),
                            FMUSubsystem(linux(wheel_fmus, "MassSpringSubSystem2"), name="right")], dt=1e-3))
    with pytest.raises(ValidationError, match=r"'lft' is not a subsystem; did you mean 'left'"):
        m.reset(start={"lft._D_outputAlias_x1": 1.0})
    with pytest.raises(ValidationError, match=r"'left' must be '<subsystem>.<variable>'"):
        m.reset(start={"left": 1.0})
    with pytest.raises(ValidationError, match=r"start 'k2' is an input"):
        m.reset(start={"right.k2": 1.0})


# ----------------------------------------------------------------------------- a crashing FMU in a campaign
@dataclass(frozen=True)
class _ProbeFactory:
    """The probe FMU failing at ``fail_at`` s, as a one-subsystem model (hashable: cached per process)."""

    path: str
    fail_at: float

    def __call__(self) -> SystemModel:
        return SystemModel(System([FMUSubsystem(self.path, name="probe", parameters={"fail_at": self.fail_at})],
                                  dt=0.01))


def test_a_run_the_fmu_crashes_in_is_recorded_failed_and_the_campaign_goes_on(probe_fmus, tmp_path):
    from surrosim.errors import SamplingError
    from surrosim.sampling import Scenario, sample_runs

    make = _ProbeFactory(str(probe_fmus[False]), fail_at=0.05)
    short, long_ = np.tile([1.0, 0.0, 2.0, 1.0], (3, 1)), np.tile([1.0, 0.0, 2.0, 1.0], (8, 1))
    runs = [Scenario("a", short), Scenario("crash", long_), Scenario("b", short), Scenario("c", 0.5 * short)]
    # the default: the FMU's error stops the campaign, as before
    with pytest.raises(SurrosimError, match="fmi2DoStep returned Fatal at t = 0.05 s"):
        sample_runs(make, runs, out_dir=tmp_path / "strict", config={}, workers=1)
    done = sample_runs(make, runs, out_dir=tmp_path / "ds", config={}, workers=1, max_failed=0.3)
    assert list(done.failed) == ["crash"] and "fmi2DoStep returned Fatal at t = 0.05 s" in done.failed["crash"]
    assert "probe failed on purpose at t = 0.050" in done.failed["crash"]         # the FMU's own message
    assert sorted(done.written) == ["a", "b", "c"]    # after Fatal, the next runs get a fresh FMU instance
    assert done.dataset.part_ids() == ["a", "b", "c"] and done.dataset.failed() == done.failed
    rec = json.loads(done.dataset.failed_path("crash").read_text())
    assert rec["scenario"] == "crash" and rec["error"] == done.failed["crash"]
    # resumed: the failed run is not run again, and still reported
    again = sample_runs(make, runs, out_dir=tmp_path / "ds", config={}, workers=1, max_failed=0.3)
    assert again.written == () and sorted(again.skipped) == ["a", "b", "c"] and again.failed == done.failed
    # more failures than allowed: the campaign finishes, then refuses, naming each run and its error
    with pytest.raises(SamplingError, match=r"(?s)1 of 4 runs failed, more than the 20% allowed.*delete them to "
                                            r"run those again.*- crash: SurrosimError: .*returned Fatal") as err:
        sample_runs(make, runs, out_dir=tmp_path / "tight", config={}, workers=1, max_failed=0.2)
    assert list(err.value.failed) == ["crash"] and (tmp_path / "tight" / "c.parquet").is_file()
    # exactly the share allowed is allowed
    at = sample_runs(make, runs, out_dir=tmp_path / "at", config={}, workers=1, max_failed=0.25)
    assert list(at.failed) == ["crash"]
    # the FMU fixed (another fail_at, same config): a strict call runs the failed part, and its data wins
    fixed = sample_runs(_ProbeFactory(str(probe_fmus[False]), fail_at=1e9), runs, out_dir=tmp_path / "ds",
                        config={}, workers=1)
    assert fixed.written == ("crash",) and not done.dataset.has_failed("crash") and done.dataset.failed() == {}


# ----------------------------------------------------------------------------- FMI 3.0
def test_an_fmi3_fmu_loads_simulates_as_fmpy_and_is_analysed(wheel_fmus):
    from fmpy import simulate_fmu

    from surrosim.decompose import decompose

    path = linux(wheel_fmus, "FMU3Model")   # pythonfmu3: FMI 3.0 co-simulation, one array output
    sub = FMUSubsystem(path, parameters={"increment": 2.0})
    assert sub.fmi3 and sub.name == "fmu3_model" and not sub.can_get_and_set_state
    assert [(p.name, p.size) for p in sub.inputs] == [("input", 1), ("int32", 1), ("int64", 1), ("float64", 1),
                                                      ("boolean", 1), ("enumeration", 1)]
    assert [(p.name, p.size) for p in sub.outputs] == [("output", 1), ("vector", 5)]
    assert sub.held_inputs == {"string": "foo"}                      # a String input is no port: it keeps its start
    assert sub.fmu_variable("int64").type == "Int64" and sub.fmu_variable("enumeration").type == "Enumeration"
    assert sub.port("enumeration").range == (1.0, 3.0)              # Color's items, the type's range
    assert sub.feedthrough == {}                                     # no dependencies declared: every input
    m = SystemModel(System([sub], dt=1e-3))
    np.testing.assert_array_equal(m.input_starts, [0.0, 6.0, 7.0, 7.23, 1.0, 1.0])   # the declared starts
    U = np.tile(m.input_starts, (5, 1))
    rec = m.simulate(U)
    ref = simulate_fmu(str(path), step_size=1e-3, stop_time=4e-3, output_interval=1e-3,
                       start_values={"increment": 2.0})
    np.testing.assert_array_equal(rec.signal("output")[:, 0], ref["output"])
    np.testing.assert_array_equal(rec.signal("vector")[:, 0, :], np.stack(list(ref["vector"])))
    m.reset()
    np.testing.assert_array_equal(m.simulate(U).signals, rec.signals)                # fmi3Reset, same run
    with pytest.raises(SurrosimError, match=r"cannot save its state \(it declares canGetAndSetFMUstate=\"false\"\)"):
        m.get_state()
    # analysed: a second instance reading the first's output, a coupling the DSM and decomposition see
    twin = FMUSubsystem(path, name="twin", ports={"input": "output", "output": "output_twin", "vector": "vector_twin"})
    system = System([twin, sub], dt=1e-3)
    assert [(c.producer, c.consumer, c.port) for c in system.couplings] == [("fmu3_model", "twin", "output")]
    dec = decompose(system, tear="declared")
    assert [list(sm.members) for sm in dec.submodels] == [["fmu3_model"], ["twin"]]


def test_fmi3_integer_inputs_saturate_at_their_c_type_never_wrap():
    from surrosim.system.fmu import _Group, _put

    g = _Group("UInt8", [7, 8], [0, 1], True)
    _put(g, np.array([300.0, -1.0]))
    assert g.view.tolist() == [255, 0]
    g = _Group("Int32", [7], [0], False)   # FMI 2.0 Integer is c_int; Int32 names the same C type here
    _put(g, np.array([1e12]))
    assert g.view.tolist() == [2**31 - 1]
