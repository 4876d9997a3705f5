"""The pythonfmu slave of a native subsystem exported as an FMU: its kernels behind the FMI 2.0 calls.

This file is copied into every FMU that :func:`surrosim.realtime.subsystem_fmu.export_subsystem_fmu`
writes and runs inside the importing tool's Python, which must have surrosim (and the package
the subsystem comes from) installed. It reads ``resources/surrosim_subsystem.json`` (plain
JSON): the factory (``"package.module:function"``, returning a System), the
subsystem's name, its step and its columns. The factory is imported by name from the
installed package, as a study's factory is; nothing in the FMU is executed but this file.

Semantics (docs/fmu.md, "A native subsystem as an FMU"): the outputs at ``t`` are the
subsystem's output kernel at ``t`` for the inputs set then and the state at ``t`` (direct
feedthrough as the subsystem declares it, recomputed when an input changes, so a master's
fixed-point passes see each pass's inputs); ``doStep(t, dt)`` runs the update kernel with the
inputs set at ``t``. Each state is a local variable ``state.<name>`` with ``initial="exact"``,
its start the subsystem's initial state: setting it before initialization starts the run
there.
"""

from __future__ import annotations

import importlib
import math
from pathlib import Path
from typing import Any

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Real
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status

from surrosim.realtime._slave_config import read_slave_config, version_note

CONFIG_FILE = "surrosim_subsystem.json"
CONFIG_KIND = "surrosim-subsystem-fmu"
CONFIG_VERSION = 1


def _subsystem(factory: str, name: str) -> Any:
    module, _, func = factory.partition(":")
    made = getattr(importlib.import_module(module), func)()
    if hasattr(made, "subsystem"):   # a System: its subsystem of that name
        return made.subsystem(name)
    return made


class SurrosimSubsystemSlave(Fmi2Slave):
    """One native subsystem as an FMI 2.0 co-simulation slave (fixed step ``dt``)."""

    def __init__(self, **kwargs: Any):
        super().__init__(**kwargs)
        res = Path(self.resources)
        who = f"surrosim subsystem FMU ({str(res)!r})"
        cfg = read_slave_config(res, CONFIG_FILE, CONFIG_KIND, CONFIG_VERSION, who)
        sub = _subsystem(cfg["factory"], cfg["subsystem"])
        ins = [c for p in sub.inputs for c in p.columns]
        outs = [c for p in sub.outputs for c in p.columns]
        states = list(sub.state_names())
        if [ins, outs, states] != [cfg["inputs"], cfg["outputs"], cfg["states"]]:
            raise RuntimeError(f"{who}: {cfg['factory']} builds subsystem {cfg['subsystem']!r} with other columns than "
                               f"it had at export; re-export the FMU.")
        self._version_note = version_note(cfg)
        self.modelName = cfg["model_name"]
        self.description = cfg["description"]
        self.dt = float(cfg["dt"])
        self.default_experiment = DefaultExperiment(start_time=0.0, step_size=self.dt)
        self._p = sub.kernel_params()
        self._out_k = type(sub).output_kernel
        self._upd_k = type(sub).update_kernel
        self._u = np.zeros(len(ins))
        self._x0 = np.ascontiguousarray(sub.initial_state(1)[0], dtype=np.float64)
        self._x = self._x0.copy()
        self._xn = np.zeros_like(self._x)
        self._y = np.zeros(len(outs))
        self._t = 0.0
        self._fresh = False
        for j, c in enumerate(ins):
            self.register_variable(Real(c, causality=Fmi2Causality.input, variability=Fmi2Variability.continuous,
                                        start=0.0, getter=lambda j=j: float(self._u[j]),
                                        setter=lambda v, j=j: self._set_input(j, v)))
        for j, c in enumerate(outs):
            self.register_variable(Real(c, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                                        initial=Fmi2Initial.calculated, getter=lambda j=j: self._output(j)))
        for j, c in enumerate(states):
            self.register_variable(Real(f"state.{c}", causality=Fmi2Causality.local,
                                        variability=Fmi2Variability.continuous, initial=Fmi2Initial.exact,
                                        start=float(self._x0[j]), getter=lambda j=j: float(self._x[j]),
                                        setter=lambda v, j=j: self._set_state(j, v)))

    def _set_input(self, j: int, v: float) -> None:
        v = float(v)
        if v != self._u[j]:
            self._u[j] = v
            self._fresh = False

    def _set_state(self, j: int, v: float) -> None:
        self._x[j] = float(v)
        self._fresh = False

    def _compute(self) -> None:
        self._out_k(self._p, 0, self._t, self.dt, self._u, self._x, self._y)
        self._fresh = True

    def _output(self, j: int) -> float:
        if not self._fresh:
            self._compute()
        return float(self._y[j])

    def setup_experiment(self, start_time: float, stop_time: float | None, tolerance: float | None) -> None:
        self._t = float(start_time)

    def exit_initialization_mode(self) -> None:
        if self._version_note is not None:
            self.log(self._version_note, Fmi2Status.warning)
        self._compute()   # compiles the kernels now, not in the first doStep

    def do_step(self, current_time: float, step_size: float) -> bool:
        if not math.isclose(step_size, self.dt, rel_tol=1e-9, abs_tol=0.0):
            self.log(f"doStep: communication step {step_size!r} s, this FMU steps only dt = {self.dt!r} s.",
                     Fmi2Status.error)
            return False
        self._t = float(current_time)
        if not self._fresh:
            self._compute()
        self._upd_k(self._p, 0, self._t, self.dt, self._u, self._x, self._y, self._xn)
        self._x, self._xn = self._xn, self._x
        if not np.all(np.isfinite(self._x)):
            self.log(f"doStep: the state is not finite after t = {self._t + self.dt:.6g} s.", Fmi2Status.error)
            return False
        self._t += self.dt
        self._fresh = False
        return True
