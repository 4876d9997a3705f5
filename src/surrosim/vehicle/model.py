"""The reference vehicle dynamics model (the paper's UTMVDM) and its output columns.

``build_reference`` wires the six subsystems of paper Table 1 (see docs/vehicle-ports.md)
into a System; ``VehicleModel`` runs it over one or many vehicles with the road as an
Environment, implementing the step protocol every surrosim model shares.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean
from ..errors import ValidationError
from ..system import FixedPoint, Record, System, SystemModel
from ._params import load_param_file
from .engine import Engine
from .handling import build_handling
from .powertrain import Powertrain
from .road import ROAD_COLUMNS, RoadEnvironment, RoadProfile
from .scenario import DRIVER_COLUMNS, Scenario
from .suspension import build_suspension
from .tire import Tire
from .vertical_load import VerticalLoad

__all__ = ["build_reference", "VehicleModel", "OUTPUT_COLUMNS", "EXTRA_COLUMNS", "PAPER_OUTPUTS",
           "REFERENCE_ORDER", "simulate_scenario", "DEFAULT_SOLVER", "get_scenario"]

log = logging.getLogger(__name__)

#: Main output columns, SI, radians (``time`` is added by the runners).
OUTPUT_COLUMNS = ("longitudinal_velocity", "lateral_velocity", "longitudinal_acceleration",
                  "lateral_acceleration", "vertical_acceleration", "yaw_rate", "bounce", "roll",
                  "pitch", "x", "y", "heading")
#: The six outputs the paper evaluates (Table 3).
PAPER_OUTPUTS = ("longitudinal_velocity", "lateral_acceleration", "yaw_rate", "bounce", "roll", "pitch")
_W = ("fl", "fr", "rl", "rr")
#: Further signals exposed in simulation output.
EXTRA_COLUMNS = (("engine_speed", "gear", "travelled_distance")
                 + tuple(f"wheel_speed_{w}" for w in _W)
                 + tuple(f"longitudinal_force_{w}" for w in _W)
                 + tuple(f"lateral_force_{w}" for w in _W)
                 + tuple(f"normal_load_{w}" for w in _W))

#: Schedule of the reference model: state-carried producers first, so that the only loop
#: iterated within a step is the algebraic one, tire -> handling -> vertical load -> tire.
REFERENCE_ORDER = ("engine", "tire", "handling", "vertical_load", "powertrain", "suspension")
#: Fixed-point settings of the reference (docs/vehicle.md, "Numerics").
DEFAULT_SOLVER = FixedPoint(rtol=1e-8, atol=1e-6, max_iter=50, relaxation=1.0, on_non_convergence="raise")


def build_reference(params: str | Path | dict | None = None, *, order: Sequence[str] | None = REFERENCE_ORDER,
                    torn: Sequence[tuple[str, str]] = (), solver: FixedPoint | None = None,
                    dt: float = 1e-3) -> System:
    """The reference vehicle as a System of six subsystems wired by port name.

    Parameters
    ----------
    params : path, dict or None, default=None
        Parameter file (or its loaded dict); None uses the bundled Taurus-class values.
    order : sequence of str or None, default=REFERENCE_ORDER
        Schedule; None keeps Table 1's order (engine, powertrain, vertical load, tire,
        handling, suspension).
    torn : sequence of (str, str), default=()
        Couplings taken from the previous step. The reference solves every coupling within
        the step; tearing is for the decomposition's lag-error measurement.
    solver : FixedPoint or None, default=None
        Loop settings (default :data:`DEFAULT_SOLVER`).
    dt : float, default=1e-3
        Macro step (s).
    """
    raw = params if isinstance(params, dict) else load_param_file(params)
    subs = [Engine.from_params(raw), Powertrain.from_params(raw), VerticalLoad.from_params(raw),
            Tire.from_params(raw), build_handling(raw), build_suspension(raw)]
    return System(subs, order=order, torn=torn, solver=solver or DEFAULT_SOLVER, dt=dt, name="vehicle")


class VehicleModel:
    """The reference vehicle over ``n`` instances, with the road as an Environment.

    Implements the step protocol (``reset``, ``step``, ``get_state``, ``set_state``,
    ``input_names``, ``output_names``, ``dt``). Inputs are the driver's
    (``throttle`` %, ``brake_torque`` N*m, ``steering_wheel_angle`` rad); with
    ``road=False`` the road columns (``road_grade``, ``road_height_*``, ``road_friction``)
    are inputs too, fed by the caller.

    Parameters
    ----------
    roads : RoadProfile, sequence of RoadProfile, None or False, default=None
        The road of every instance (None: flat and dry; False: road signals are inputs).
    n : int, default=1
        Instances (a batch of independent vehicles).
    system : System or None, default=None
        A reference System (default ``build_reference()``).
    outputs : sequence of str or None, default=None
        Columns ``step`` returns (default OUTPUT_COLUMNS + EXTRA_COLUMNS).
    initial_speed : float or array of shape (n,), default=0.0
        Speed (m/s) ``reset`` starts from unless told otherwise.

    Attributes
    ----------
    road : RoadProfile or None
        The road every instance drives on (flat and dry for ``roads=None``); None when the
        road columns are inputs (``roads=False``) or each instance has its own road.
        :func:`~surrosim.vehicle.drivers.run_scenario` checks it against the scenario's.
    """

    def __init__(self, roads: Any = None, *, n: int = 1, system: System | None = None,
                 outputs: Sequence[str] | None = None, initial_speed: Any = 0.0):
        self.initial_speed = initial_speed
        self.system = system if system is not None else build_reference()
        # geometry from the System's own parameters, so a user's parameter file is used throughout
        self.wheelbase = float(self.system.subsystem("handling").params.wheelbase)
        self.wheel_radius = float(self.system.subsystem("tire").params.wheel_radius)
        env = None if roads is False else RoadEnvironment(roads, wheelbase=self.wheelbase)
        if roads is None or isinstance(roads, RoadProfile):
            own: list[RoadProfile] = [roads if roads is not None else RoadProfile.flat()]
        else:
            own = [] if roads is False else list(roads)
        self.road: RoadProfile | None = own[0] if len(own) == 1 else None
        expected = DRIVER_COLUMNS + (ROAD_COLUMNS if roads is False else ())
        self.model = SystemModel(self.system, n=n, environment=env, inputs=expected,
                                 outputs=tuple(outputs) if outputs is not None else OUTPUT_COLUMNS + EXTRA_COLUMNS)
        self.n = n
        self.dt = self.system.dt
        self.input_names = self.model.input_names
        self.output_names = self.model.output_names
        self.reset()

    # ----------------------------------------------------------------- protocol
    def initial_state(self, initial_speed: Any = 0.0) -> np.ndarray:
        """States of a vehicle cruising straight at ``initial_speed`` (m/s), per instance.

        Wheels roll freely (omega = v / R), the gear is the one the shift schedule holds at
        light throttle, the engine turns at the turbine speed (at least idle), the ride
        model sits in static equilibrium. Rest if the speed is 0.
        """
        v0 = np.broadcast_to(np.asarray(initial_speed, dtype=float), (self.n,)).copy()
        if np.any(~np.isfinite(v0)) or np.any(v0 < 0) or np.any(v0 > 60):
            raise ValidationError(f"VehicleModel: initial_speed = {initial_speed!r} must be in [0, 60] m/s.")
        sm = self.model
        x0 = np.hstack([s.initial_state(self.n) for s in self.system.subsystems])
        col = {c: j for j, c in enumerate(sm.state_columns)}
        R = self.wheel_radius
        pt = self.system.subsystem("powertrain").params
        eng = self.system.subsystem("engine").params
        x0[:, col["handling.vx"]] = v0
        for w in _W:
            x0[:, col[f"tire.wheel_spin_{w}"]] = v0 / R
        nt = len(pt.shift_throttle)
        for i, v in enumerate(v0):
            g = 1
            while g < 4 and v > np.interp(15.0, pt.shift_throttle, pt.upshift_speed[(g - 1) * nt:g * nt]):
                g += 1
            x0[i, col["powertrain.gear"]] = float(g)
            turbine = v / R * pt.gear_ratios[g - 1] * pt.final_drive
            x0[i, col["engine.crank_speed"]] = max(turbine, x0[i, col["engine.crank_speed"]], float(eng.idle_speed))
        return x0

    def reset(self, u0: Any = None, *, initial_speed: Any = None) -> None:
        """Back to ``t = 0`` at ``initial_speed`` (m/s, scalar or per instance; default: the constructor's)."""
        v0 = self.initial_speed if initial_speed is None else initial_speed
        self.model.reset(u0, x0=self.initial_state(v0))

    def step(self, u: Any) -> np.ndarray:
        """Inputs at ``t`` → outputs at ``t`` ``(n, n_out)``; advance by ``dt``."""
        return self.model.step(u)

    @property
    def iterations(self) -> np.ndarray:
        """Fixed-point passes of the last step, per instance."""
        return self.model.iterations

    @property
    def t(self) -> float:
        """Current time (s)."""
        return self.model.t

    def get_state(self) -> Any:
        """Copy of the full state (see SystemModel.get_state)."""
        return self.model.get_state()

    def set_state(self, state: Any) -> None:
        """Continue from ``get_state``'s copy."""
        self.model.set_state(state)

    def simulate(self, inputs: np.ndarray, *, record: bool = True) -> Record:
        """Run ``(T, n_in)`` or ``(T, n, n_in)`` inputs from the current state; see SystemModel.simulate."""
        return self.model.simulate(inputs, record=record)


def get_scenario(name_or_path: str | Path, *, system: System | None = None) -> Scenario:
    """A bundled scenario by name (built on the reference, closed loop where needed) or a file.

    The rule: a string without a path separator that is a bundled name (``"bump"``) means the
    bundled scenario, even when a file of that name is in the working directory (a warning is
    logged; write ``./bump`` for the file). Anything else, and every ``Path`` object, is a
    scenario file.
    """
    from .scenario import load_scenario
    from .scenarios import build_scenario, list_scenarios

    s = os.fspath(name_or_path)
    names = list(list_scenarios())
    bare = isinstance(name_or_path, str) and "/" not in s and os.sep not in s
    if bare and s in names:
        if os.path.lexists(s):
            log.warning("scenario %r: using the bundled scenario, not the file of that name in the working "
                        "directory; write ./%s for the file.", s, s)
        ref = system if system is not None else build_reference()
        return _bundled(s, ref, lambda: build_scenario(s, lambda: VehicleModel(False, system=ref)))
    if bare and Path(s).suffix != ".json" and not os.path.lexists(s):
        raise ValidationError(f"scenario {s!r} is neither a file nor a bundled scenario "
                              f"{names}{did_you_mean(s, names)}.")
    return load_scenario(s)


#: Version of the bundled-scenario cache entries (part of their key).
_SCENARIO_CACHE_VERSION = 1


def _system_digest(system: System) -> str | None:
    """SHA-256 of what a run of ``system`` depends on besides the code: every subsystem's class,
    name and parameters in schedule order, the step, the loop settings and the torn couplings;
    None when a parameter set is not plain data (:func:`surrosim._cache.value_digest`) (such a system's scenarios are not cached)."""
    from .._cache import value_digest

    if not all(type(sub).__module__.rpartition(".")[0] == __package__ for sub in system.subsystems):
        return None   # a class outside the vehicle's own modules (whose sources are in the key): a user's, an FMU
    try:
        return value_digest([[f"{type(sub).__module__}.{type(sub).__qualname__}", sub.name,
                              [(p.name, p.unit, p.size) for p in (*sub.inputs, *sub.outputs)],
                              getattr(sub, "params", None)] for sub in system.subsystems]
                            + [float(system.dt), system.solver, sorted(system.torn)])
    except TypeError:   # parameters that are not plain data: not cached
        return None


def _bundled(name: str, system: System, build: Any) -> Scenario:
    """A bundled scenario built on ``system``, from the cache folder when it was built before.

    Building runs the reference closed loop (a speed driver: seconds for a 20 s recipe); the
    result is a scenario file (``$SURROSIM_CACHE/scenarios/<name>-<key>.json``, written
    atomically) keyed by the recipe name, the code of the vehicle and the co-simulation core
    (:func:`surrosim._cache.source_digest`), the reference's parameters (:func:`_system_digest`)
    and NumPy's, SciPy's and Numba's versions. It is read back through :func:`load_scenario`, which
    validates it and executes nothing, and equals the built scenario bit for bit (the file
    format round-trips exactly). An unreadable entry is built again and replaced; a cache folder
    that cannot be written only costs the time.
    """
    import numba
    import scipy

    from .._cache import cache_dir, source_digest
    from ..errors import SurrosimError
    from .scenario import load_scenario, save_scenario

    sysd = _system_digest(system)
    if sysd is None:
        return build()
    key = hashlib.sha256(json.dumps([_SCENARIO_CACHE_VERSION, name, source_digest(".", "system", "vehicle"), sysd,
                                     np.__version__, scipy.__version__, numba.__version__]).encode()).hexdigest()
    path = cache_dir("scenarios") / f"{name}-{key[:24]}.json"
    if path.is_file():
        try:
            sc = load_scenario(path)
            if sc.name == name:
                return sc
            log.warning("scenario cache %s holds %r, not %r: building it again", path, sc.name, name)
        except (SurrosimError, OSError) as exc:
            log.warning("scenario cache %s is unreadable (%s): building it again", path, exc)
    sc = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_scenario(sc, path)
    except (OSError, SurrosimError) as exc:
        log.info("scenario %r not cached (%s)", name, exc)
    return sc


def simulate_scenario(scenario: Scenario, *, system: System | None = None, columns: Sequence[str] | None = None,
                      record: Record | None = None) -> Any:
    """Run the reference over a scenario; return a DataFrame with ``time`` and the output columns.

    Parameters
    ----------
    scenario : Scenario
    system : System or None, default=None
        Reference System (default ``build_reference()``).
    columns : sequence of str or None, default=None
        Columns to return (default OUTPUT_COLUMNS + EXTRA_COLUMNS); any recorded signal
        column is allowed.
    """
    import pandas as pd

    m = VehicleModel(scenario.road, system=system, initial_speed=scenario.initial_speed)
    rec = m.simulate(scenario.driver_inputs(m.dt))  # columns in DRIVER_COLUMNS order
    cols = tuple(columns) if columns is not None else OUTPUT_COLUMNS + EXTRA_COLUMNS
    bad = [c for c in cols if c not in rec.signal_columns]
    if bad:
        raise ValidationError(f"simulate_scenario: unknown columns {bad}{did_you_mean(bad[0], rec.signal_columns)}.")
    data = {"time": rec.time}
    for c in cols:
        data[c] = rec.column(c)[:, 0]
    return pd.DataFrame(data)
