"""The pythonfmu slave of a surrosim FMU: one saved GSBM behind the FMI 2.0 co-simulation calls.

This file is copied into every FMU that :func:`surrosim.realtime.fmu.export_fmu` writes (as
``resources/surrosim_fmu_slave.py``) and runs inside the importing tool's Python, which must have
``numpy`` and surrosim of the exporting version installed.  It reads ``resources/surrosim_fmu.json``
(plain JSON) and loads the GSBM with :func:`surrosim.gsbm.load_gsbm` (JSON + ``.npy``, hash
checked, never pickle).  Assumes a master that calls ``doStep`` with the GSBM's ``dt``.

Semantics (docs/fmu.md): the outputs at communication point ``t_k = t0 + k dt`` are the GSBM's
row ``k`` for the inputs set at ``t_k`` (direct feedthrough, computed when first read or at
``doStep``); ``doStep(t_k, dt)`` holds those inputs over the step and commits row ``k``.
At ``k = 0`` the GSBM is reset to the stored stage outputs at t0 (``GSBM.reset``); an input the
master has not set holds its start value (``surrosim_fmu.json``'s ``variables``, as the model
description's ``start``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from surrosim.gsbm import load_gsbm, model_hash
from surrosim.realtime._slave_config import read_slave_config, version_note

#: The FMU's own description of what it holds, in ``resources``.
CONFIG_FILE = "surrosim_fmu.json"
CONFIG_KIND = "surrosim-fmu"
CONFIG_VERSION = 2


class SurrosimGSBMSlave(Fmi2Slave):
    """A saved GSBM as an FMI 2.0 co-simulation slave (fixed step ``dt``, inputs held)."""

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        res = Path(self.resources)
        who = f"surrosim FMU ({str(res)!r})"
        cfg = read_slave_config(res, CONFIG_FILE, CONFIG_KIND, CONFIG_VERSION, who)
        g = load_gsbm(res / cfg["gsbm_file"])
        if model_hash(g) != cfg["model_hash"]:
            raise RuntimeError(f"{who}: the GSBM in resources has model hash {model_hash(g)[:12]}, the FMU was "
                               f"exported for {cfg['model_hash'][:12]}; re-export the FMU.")
        self._g = g
        self._version_note = version_note(cfg, "; results may differ from `surrosim simulate`")
        self.modelName = cfg["model_name"]
        self.description = cfg["description"]
        self.version = cfg["surrosim_version"]
        self.dt = float(g.dt)
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self.dt)
        info = cfg["variables"]
        # an input holds its start (the model description's) until the importer sets it: row 0 reads it
        self._u = np.array([float(info[name]["start"]) for name in g.input_names])
        self._y = np.zeros(len(g.output_names))
        table = cfg["initial_table"]
        self._pname = table["parameter"]
        self._pvalues = [float(v) for v in table["values"]]
        self._prows = [dict(zip(table["columns"], map(float, row), strict=True)) for row in table["rows"]]
        self._p = float(table["start"])
        self._t0 = 0.0
        self._k = 0
        self._fresh = False     # outputs hold row k for the current inputs
        self._stepped = False   # the GSBM has advanced past row k (self._pre is row k's start)
        self._pre = None
        for j, name in enumerate(g.input_names):
            self.register_variable(Real(name, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        start=float(self._u[j]), description=info[name]["description"],
                                        getter=lambda j=j: float(self._u[j]),
                                        setter=lambda v, j=j: self._set_input(j, v)))
        for j, name in enumerate(g.output_names):
            self.register_variable(Real(name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.calculated, description=info[name]["description"],
                                        getter=lambda j=j: self._output(j)))
        if self._pname:
            self.register_variable(Real(self._pname, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.fixed, initial=Fmi2Initial.exact,
                                        start=self._p, description=table["description"],
                                        getter=lambda: self._p, setter=self._set_parameter))

    # ------------------------------------------------------------------ values
    def _set_input(self, j: int, v: float) -> None:
        v = float(v)
        if v != self._u[j]:
            self._u[j] = v
            self._fresh = False

    def _set_parameter(self, v: float) -> None:
        if self._k > 0:
            self.log(f"{self._pname} is fixed once the run has started; the value {v!r} is ignored.",
                     Fmi2Status.warning)
            return
        self._p = float(v)
        self._fresh = False

    def _initial(self) -> dict[str, float] | None:
        for value, row in zip(self._pvalues, self._prows, strict=True):
            if math.isclose(value, self._p, rel_tol=1e-9, abs_tol=1e-12):
                return row
        return None

    def _problem(self) -> str | None:
        """Why row ``k`` cannot be computed now (an unknown parameter value, non-finite inputs), or None."""
        if self._initial() is None:
            return (f"{self._pname} = {self._p!r} has no stored initial state; this FMU was exported for "
                    f"{self._pname} in {self._pvalues} (re-export it with the value you need).")
        if not np.all(np.isfinite(self._u)):
            bad = [n for n, v in zip(self._g.input_names, self._u, strict=True) if not np.isfinite(v)]
            return f"inputs {bad} are not finite at t = {self._t0 + self._k * self.dt:.6g} s."
        return None

    def _compute(self) -> bool:
        """Row ``k`` of the GSBM's free run for the inputs now set (recomputed if they changed)."""
        if self._problem() is not None:
            self._y[:] = np.nan
            return False
        if self._k == 0:
            self._g.reset(self._u, self._initial())
        elif self._stepped:
            self._g.set_state(self._pre)
        else:
            self._pre = self._g.get_state()
        self._y[:] = self._g.step(self._u)[0]
        self._stepped = True
        self._fresh = True
        return True

    def _output(self, j: int) -> float:
        if not self._fresh:
            self._compute()
        return float(self._y[j])

    # ------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self._t0 = float(start_time)

    def exit_initialization_mode(self) -> None:
        problem = self._problem()
        if problem is not None:  # an exception here would be fmi2Fatal; doStep refuses instead
            self.log(f"exitInitializationMode: {problem}", Fmi2Status.error)
        elif not self._fresh:  # row 0 now: the cascade's first call compiles it (seconds), not in doStep
            self._compute()
        if self._version_note is not None:
            self.log(self._version_note, Fmi2Status.warning)

    def do_step(self, current_time: float, step_size: float) -> bool:
        dt = self.dt
        expected = self._t0 + self._k * dt
        if not math.isclose(step_size, dt, rel_tol=1e-9, abs_tol=0.0):
            self.log(f"doStep: communication step {step_size!r} s, this FMU steps only dt = {dt!r} s.",
                     Fmi2Status.error)
            return False
        if not math.isclose(current_time, expected, rel_tol=1e-9, abs_tol=1e-6 * dt):
            self.log(f"doStep: communication point {current_time!r} s, expected {expected!r} s "
                     f"(step {self._k} from t0 = {self._t0!r} s); steps cannot be skipped or repeated.",
                     Fmi2Status.error)
            return False
        if not self._fresh and not self._compute():
            self.log(f"doStep: {self._problem()}", Fmi2Status.error)
            return False
        self._k += 1
        self._fresh = False
        self._stepped = False
        self._pre = None
        return True
