"""The state handover between the vehicle GSBM and the reference vehicle, and the guarded vehicle.

:class:`VehicleHandover` moves a run from a :class:`~surrosim.pipeline.assemble.VehicleGSBM`
to the reference :class:`~surrosim.vehicle.VehicleModel` and back (the
:class:`~surrosim.realtime.guard.Handover` protocol); :func:`guarded_vehicle` builds the
:class:`~surrosim.realtime.guard.GuardedModel` of a study's GSBM with the reference as its
fallback.  Assumes one vehicle (``n = 1``) and the bundled reference's state layout.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ValidationError
from ..gsbm import GSBMState
from ..realtime.guard import DEFAULT_HOLD_STEPS, GuardedModel
from ..vehicle import VehicleModel
from ..vehicle.road import ROAD_COLUMNS, RoadEnvironment, RoadProfile, _road_kernel
from ..vehicle.scenario import DRIVER_COLUMNS
from .assemble import VehicleGSBM, VehicleGSBMState, _reference_system

__all__ = ["VehicleHandover", "CoupledRoadEnvelope", "guarded_vehicle", "SIGNAL_STATES", "HISTORIES"]

_W = ("fl", "fr", "rl", "rr")
#: Reference signals that equal one of its states (the subsystem's output reads the state).
SIGNAL_STATES: dict[str, str] = {
    "longitudinal_velocity": "handling.vx", "lateral_velocity": "handling.vy", "yaw_rate": "handling.r",
    "x": "handling.x_pos", "y": "handling.y_pos", "heading": "handling.psi",
    "travelled_distance": "handling.distance", "engine_speed": "engine.crank_speed", "gear": "powertrain.gear",
    "bounce": "suspension.zs", "pitch": "suspension.theta", "roll": "suspension.phi",
    **{f"wheel_speed_{w}": f"tire.wheel_spin_{w}" for w in _W},
    **{f"wheel_brake_torque_{w}": f"powertrain.brake_actuator_{w}" for w in _W},
}
#: How the GSBM's output histories are filled at a handover to it: the current trend, or held.
HISTORIES = ("trend", "hold")
#: Wheel speed (m/s) under which the tire's steady-state slips are taken at this speed.
SLIP_SPEED_FLOOR = 1.0


def _distance(model: Any) -> float:
    """Travelled distance (m) of the model about to step: the GSBM's own, or the reference's state."""
    if isinstance(model, VehicleGSBM):
        return float(model.distance)
    st = model.get_state()
    return float(st.x[0, model.model.state_columns.index("handling.distance")])


class CoupledRoadEnvelope:
    """The envelope vector of a coupled-road vehicle: driver inputs, then the road under the active model.

    ``envelope_inputs`` of a :class:`GuardedModel` whose models take the driver columns only and
    look the road up themselves: the road columns (:data:`ROAD_COLUMNS`) are looked up at the
    active model's travelled distance, as :class:`VehicleGSBM` does (front wheels at ``s``,
    rear at ``s - wheelbase``).

    Parameters
    ----------
    road : RoadProfile
    wheelbase : float
        m.
    """

    def __init__(self, road: RoadProfile, wheelbase: float):
        self._wheelbase = wheelbase
        self._nd = len(DRIVER_COLUMNS)
        self._e = np.zeros(self._nd + len(ROAD_COLUMNS))
        self._s = np.zeros(1)
        self._road = np.zeros(len(ROAD_COLUMNS))
        self._use(road)

    def _use(self, road: RoadProfile) -> None:
        self._profile = road
        self._tables = RoadEnvironment(road, wheelbase=self._wheelbase).params
        # a flat road is the same everywhere: looked up once
        self._flat = road.is_flat
        self._s[0] = 0.0
        _road_kernel(self._tables, 0, 0.0, self._s, self._road)
        self._e[self._nd:] = self._road

    def _follow(self, model: Any) -> None:
        """Take the model's road if it was given another one (``VehicleGSBM.road = ...``)."""
        road = getattr(model, "road", None)
        if isinstance(road, RoadProfile) and road is not self._profile:
            self._use(road)

    def fixed(self, model: Any = None) -> tuple[np.ndarray, np.ndarray] | None:
        """On a flat road the vector is the driver inputs and a constant road (for the compiled guard:
        ``GuardedModel._fixed_envelope``); None on a profiled road, whose columns follow the distance."""
        self._follow(model)
        if not self._flat:
            return None
        cols = np.full(self._e.shape[0], -1, dtype=np.int64)
        cols[:self._nd] = np.arange(self._nd)
        return cols, self._e.copy()

    def __call__(self, u: np.ndarray, active: Any) -> np.ndarray:
        """Driver inputs ``u`` (3,) and the road at ``active``'s distance, as one (9,) vector (reused buffer)."""
        self._follow(active)
        self._e[:self._nd] = u[:self._nd]
        if self._flat:
            return self._e
        self._s[0] = _distance(active)
        _road_kernel(self._tables, 0, 0.0, self._s, self._road)
        self._e[self._nd:] = self._road
        return self._e


class VehicleHandover:
    """Hands a run over between a :class:`VehicleGSBM` and the reference :class:`VehicleModel`.

    Parameters
    ----------
    gsbm : VehicleGSBM
    reference : VehicleModel
        One vehicle (``n=1``), with the same inputs as ``gsbm`` (driver columns with a road,
        or driver then road columns for ``road_mode="fed"`` / ``roads=False``).
    history : {"trend", "hold"}, default="trend"
        How the GSBM's output histories are filled at a handover to it (see Notes).

    Notes
    -----
    *Reference -> GSBM* (:meth:`to_primary`, at the step with inputs ``u``): the reference's
    signals and states at the current time are taken by stepping it with ``u`` and restoring
    its state: what ``VehicleGSBM.reference_initial`` does at t0, at the current time and
    distance.  The GSBM is restarted from them as ``GSBM.reset(u0, initial=...)`` does (every
    stage output and every lag of its output history set to the current value, the input
    history filled with the next step's inputs), its time and travelled distance set to the
    reference's.  Its next step returns these values, i.e. the
    reference's outputs at that step, and predicts from there on.  ``history="hold"`` leaves
    every lag of the output histories at the current value.  ``"trend"`` (default) continues
    the current trend backwards instead: row ``j`` (``j`` cascade steps back) holds
    ``y - j * dy``, ``dy`` the change of each column over one GSBM step as the reference
    gives it for held inputs (a second peeked step).  A map that predicts the change over
    ``stride`` steps from the output ``stride`` steps back (the 1 ms GSBM of strided maps)
    otherwise adds a whole ``stride`` steps' change at its first prediction: on the quick
    study at 1 ms (test_handover's run), the longitudinal velocity moved by 0.017 m/s there
    with ``"hold"`` and 0.0023 m/s with ``"trend"`` (0.0019 m/s a step in the reference).

    *GSBM -> reference* (:meth:`to_fallback`): the columns the GSBM tracks
    (``gsbm.gsbm.state_names``) are written into the reference's state: a column that is a
    reference state (``suspension.zs``, ``engine.crank_speed``, ...) directly, a signal that
    equals a state through :data:`SIGNAL_STATES` (``longitudinal_velocity`` -> ``handling.vx``,
    ``yaw_rate`` -> ``handling.r``, ``wheel_speed_fl`` -> ``tire.wheel_spin_fl``, ...); a state
    column wins over a signal mapped to the same state.  Other signals (torques, accelerations)
    are algebraic and recomputed by the reference.  Values are made admissible: the gear is
    rounded to a whole gear in range, the shift timer clipped to ``[0, min_time_in_gear]``,
    the brake actuators to ``>= 0``.  The travelled distance is the GSBM's, the time the GSBM's.
    States the GSBM does not track keep the reference's last values (from its last run, or its
    reset), except the tire's relaxed slips, which are set to their steady state for the new
    wheel speeds and velocities (``kappa' = (R omega - V_x) / |V_x|``, ``alpha' = V_y / |V_x|``,
    ``|V_x|`` floored at :data:`SLIP_SPEED_FLOOR`; carcass damping terms 0), so the tire forces
    match the motion (the reference's own relaxed slips lag these by ``sigma / |V_x|``: after a
    handover from the reference's own state in a turn at 15 m/s, one replayed step ended
    2e-5 m/s and 1.6e-5 rad/s off its own step, which moved vx and r by 6e-4 and 6e-5).  The position and heading (``handling.x_pos``, ``y_pos``, ``psi``) keep
    the reference's last values unless the GSBM gives ``x``, ``y``, ``heading``.  Timing: the
    GSBM's signals after a step ``k - 1`` are its estimate at ``t_{k-1}``, so the reference is
    set to ``t_{k-1}`` and replays that step's inputs (``u_last``, over
    ``gsbm.dt / reference.dt`` reference steps) to reach ``t_k``; right after a reset or a
    handover to the GSBM (no step taken) the GSBM's signals are those at the current time and
    no step is replayed.
    """

    def __init__(self, gsbm: VehicleGSBM, reference: VehicleModel, *, history: str = "trend"):
        if history not in HISTORIES:
            raise ValidationError(f"VehicleHandover: history = {history!r}, expected one of {list(HISTORIES)}.")
        self.history = history
        if not isinstance(gsbm, VehicleGSBM) or not isinstance(reference, VehicleModel):
            raise ValidationError(f"VehicleHandover: got {type(gsbm).__name__} and {type(reference).__name__}, "
                                  f"expected a VehicleGSBM and a VehicleModel.")
        if reference.n != 1:
            raise ValidationError(f"VehicleHandover: the reference runs n = {reference.n} vehicles; expected 1.")
        if tuple(reference.input_names) != tuple(gsbm.input_names):
            raise ValidationError(f"VehicleHandover: the reference takes {list(reference.input_names)}, the GSBM "
                                  f"{list(gsbm.input_names)}; build both with the same road mode.")
        g = gsbm.gsbm
        sm = reference.model
        self._x_col = {c: j for j, c in enumerate(sm.state_columns)}
        self._v_col = {c: j for j, c in enumerate(sm.signal_columns)}
        # GSBM signal index -> reference state index (a state named directly wins)
        direct = {c: c for c in g.state_names if c in self._x_col}
        mapped = {c: SIGNAL_STATES[c] for c in g.state_names
                  if c not in direct and c in SIGNAL_STATES and SIGNAL_STATES[c] not in direct.values()}
        pairs = {**direct, **mapped}
        self._g2x = np.array([[g.signal_names.index(c), self._x_col[x]] for c, x in pairs.items()],
                             dtype=np.int64).reshape(-1, 2)
        self.tracked_states = tuple(pairs.values())
        # reference column of each GSBM stage output: a signal, else a state
        self._from_ref: list[tuple[str, bool, int]] = []
        for c in g.state_names:
            if c in self._v_col:
                self._from_ref.append((c, True, self._v_col[c]))
            elif c in self._x_col:
                self._from_ref.append((c, False, self._x_col[c]))
            else:
                raise ValidationError(f"VehicleHandover: GSBM column {c!r} is neither a signal nor a state of the reference.")
        self._names = tuple(g.state_names)
        self._is_signal = np.array([is_signal for _, is_signal, _ in self._from_ref])
        self._sig_cols = np.array([j if is_signal else 0 for _, is_signal, j in self._from_ref], dtype=np.int64)
        self._state_cols = np.array([0 if is_signal else j for _, is_signal, j in self._from_ref], dtype=np.int64)
        if g.signal_names != tuple(g.input_names) + self._names:
            raise ValidationError("VehicleHandover: the GSBM's signals are not its inputs then its stage outputs.")
        pos = {c: i for i, c in enumerate(self._names)}
        self._stage_cols = tuple(np.array([pos[c] for c in st.outputs], dtype=np.int64) for st in g.stages)
        self._ext_cols = np.array([self._v_col[c] for c in g.input_names], dtype=np.int64)
        self._vx = g.signal_names.index("longitudinal_velocity")
        self._dist = self._x_col["handling.distance"]
        self._pose = tuple(self._x_col[c] for c in ("handling.x_pos", "handling.y_pos", "handling.psi"))
        self._vy = g.signal_names.index("lateral_velocity") if "lateral_velocity" in g.signal_names else -1
        self._r = g.signal_names.index("yaw_rate") if "yaw_rate" in g.signal_names else -1
        pt = reference.system.subsystem("powertrain").params
        self._n_gears = len(pt.gear_ratios)
        self._min_time = float(pt.min_time_in_gear)
        self._radius = float(reference.wheel_radius)
        self._warm(reference)

    @staticmethod
    def _warm(reference: VehicleModel) -> None:
        # the first peek, replay and solve compile (~50 ms): now, not at a paced run's first handover
        saved = reference.get_state()
        u = np.zeros(len(reference.input_names))
        reference.simulate(np.repeat(u[None, :], 2, axis=0))
        reference.simulate(u[None, :], record=False)
        reference.model.reset(u, x0=saved.x, t0=saved.t)
        reference.step(u)
        reference.set_state(saved)

    # -------------------------------------------------------------- GSBM -> ref
    def _admissible(self, x: np.ndarray) -> None:
        col = self._x_col
        x[col["powertrain.gear"]] = float(np.clip(np.rint(x[col["powertrain.gear"]]), 1, self._n_gears))
        x[col["powertrain.shift_timer"]] = float(np.clip(x[col["powertrain.shift_timer"]], 0.0, self._min_time))
        for w in _W:
            j = col[f"powertrain.brake_actuator_{w}"]
            x[j] = max(x[j], 0.0)

    def _relax_tires(self, reference: VehicleModel, u: np.ndarray, x: np.ndarray, t: float) -> None:
        sm = reference.model
        sm.reset(u, x0=x[None, :], t0=t)
        v = sm.get_state().v[0]
        col = self._x_col
        for w in _W:
            vx = v[self._v_col[f"wheel_longitudinal_velocity_{w}"]]
            vy = v[self._v_col[f"wheel_lateral_velocity_{w}"]]
            speed = max(abs(vx), SLIP_SPEED_FLOOR)
            omega = x[col[f"tire.wheel_spin_{w}"]]
            x[col[f"tire.relaxed_slip_ratio_{w}"]] = float(np.clip((self._radius * omega - vx) / speed, -1.0, 1.0))
            x[col[f"tire.relaxed_slip_angle_{w}"]] = vy / speed
            x[col[f"tire.damping_slip_ratio_{w}"]] = 0.0
            x[col[f"tire.damping_slip_angle_{w}"]] = 0.0
        sm.reset(u, x0=x[None, :], t0=t)

    def to_fallback(self, primary: VehicleGSBM, fallback: VehicleModel, u_last: np.ndarray | None,
                    u: np.ndarray) -> None:
        """Set the reference to the GSBM's state at the current time (see the class notes)."""
        gs = primary.get_state()
        v = gs.gsbm.v
        replay = gs.gsbm.k > 0 and u_last is not None
        if replay:
            t = gs.t - primary.dt
            s = gs.distance - primary.dt * float(v[self._vx])
        else:
            t, s = gs.t, gs.distance
        x = fallback.get_state().x[0].copy()
        x[self._g2x[:, 1]] = v[self._g2x[:, 0]]
        x[self._dist] = s
        if gs.pose:   # the GSBM's pose, one step back when the reference replays that step
            px, py, psi = gs.pose
            if replay:
                vx = float(v[self._vx])
                vy = float(v[self._vy]) if self._vy >= 0 else 0.0
                psi_prev = psi - primary.dt * (float(v[self._r]) if self._r >= 0 else 0.0)
                px -= primary.dt * (vx * math.cos(psi) - vy * math.sin(psi))
                py -= primary.dt * (vx * math.sin(psi) + vy * math.cos(psi))
                psi = psi_prev
            x[list(self._pose)] = (px, py, psi)
        self._admissible(x)
        u_ref = np.asarray(u_last if replay else u, dtype=np.float64).reshape(-1)
        self._relax_tires(fallback, u_ref, x, t)
        if replay:
            n = max(1, round(primary.dt / fallback.dt))
            fallback.simulate(np.repeat(u_ref[None, :], n, axis=0), record=False)
        fallback.set_state(replace(fallback.get_state(), t=gs.t))

    # -------------------------------------------------------------- ref -> GSBM
    def to_primary(self, fallback: VehicleModel, primary: VehicleGSBM, u_last: np.ndarray | None,
                   u: np.ndarray) -> None:
        """Restart the GSBM from the reference's signals and states at the current time."""
        saved = fallback.get_state()
        steps = 2 if self.history == "trend" else 1
        rec = fallback.simulate(np.repeat(np.asarray(u, dtype=np.float64).reshape(1, -1), steps, axis=0))
        fallback.set_state(saved)
        sig, xk = rec.signals[:, 0], rec.states[:, 0]
        rows = np.where(self._is_signal[None, :], sig[:, self._sig_cols], xk[:, self._state_cols])
        if not np.all(np.isfinite(rows)):
            raise ValidationError(f"VehicleHandover.to_primary: the reference's state at t = {saved.t:.6g} s is not "
                                  f"finite; the GSBM cannot continue from it.")
        # what GSBM.reset(u0, initial=...) does, without its per-column checks: outputs and every
        # lag of their histories at the current values, input histories filled by the next step
        v = np.concatenate([sig[0, self._ext_cols], rows[0]])
        current = primary.gsbm.get_state()
        slope = (rows[1] - rows[0]) * (primary.dt / fallback.dt) if self.history == "trend" else 0.0 * rows[0]
        hist_y = tuple(rows[0, cols][None, :] - np.arange(h.shape[0])[:, None] * slope[cols][None, :]
                       for h, cols in zip(current.hist_y, self._stage_cols, strict=True))
        state = GSBMState(0, v, v.copy(), tuple(np.zeros_like(h) for h in current.hist_u), hist_y)
        primary.set_state(VehicleGSBMState(state, float(xk[0, self._dist]), float(saved.t),
                                           tuple(float(xk[0, j]) for j in self._pose)))


def guarded_vehicle(study_dir: str | Path, road: RoadProfile | None = None, *, fallback: bool,
                    hold_steps: int = DEFAULT_HOLD_STEPS, road_mode: str = "coupled",
                    initial_speed: float = 0.0, history: str = "trend") -> GuardedModel:
    """A study's vehicle GSBM behind its envelope guard, with the reference as fallback if asked.

    Parameters
    ----------
    study_dir : path-like
        A study folder (``models/gsbm.npz``, assembled if absent) or a GSBM file.
    road : RoadProfile or None, default=None
        The road (None: flat and dry); not allowed with ``road_mode="fed"``.
    fallback : bool
        Run the reference :class:`VehicleModel` while the inputs are outside the envelope,
        handing the state over both ways (:class:`VehicleHandover`); False only counts.
    hold_steps : int, default=DEFAULT_HOLD_STEPS (100)
        Consecutive GSBM steps inside before the GSBM takes over again.
    road_mode : {"coupled", "fed"}, default="coupled"
        As :class:`VehicleGSBM`; coupled: the envelope's road columns are looked up at the
        active model's travelled distance (:class:`CoupledRoadEnvelope`).
    initial_speed : float, default=0.0
        Speed (m/s) ``reset`` starts both models from.
    history : {"trend", "hold"}, default="trend"
        :class:`VehicleHandover`'s filling of the GSBM's histories at a handover to it.

    Returns
    -------
    GuardedModel
        Inputs and outputs of the :class:`VehicleGSBM`; ``guard_report()`` after a run.

    Raises
    ------
    ValidationError
        If the GSBM carries no envelope.
    """
    gsbm = VehicleGSBM(study_dir, road=road, road_mode=road_mode, initial_speed=initial_speed)
    envelope = gsbm.gsbm.envelope
    if envelope is None:
        raise ValidationError(f"guarded_vehicle: the GSBM of {str(study_dir)!r} carries no envelope; "
                              f"reassemble it with `assemble_vehicle`.")
    coupled = road_mode == "coupled"
    env_inputs = CoupledRoadEnvelope(gsbm.road, gsbm.wheelbase) if coupled else None
    ref = None
    handover = None
    if fallback:
        ref = VehicleModel(gsbm.road if coupled else False, system=_reference_system(), initial_speed=initial_speed)
        handover = VehicleHandover(gsbm, ref, history=history)
    return GuardedModel(gsbm, envelope, fallback=ref, handover=handover, hold_steps=hold_steps,
                        envelope_inputs=env_inputs)
