"""Driver models (speed holding, path following) and ``drive``: a closed-loop run that records the inputs.

A driver is a small object with ``columns`` (the external inputs it sets, SI units),
``reset()`` and ``__call__(t, outputs) -> ndarray | None``: ``outputs`` maps the model's
output names to their values at the previous step; None means "not active now, use the
scenario's own value". :func:`drive` runs any :class:`~surrosim.system.Model` closed loop
over a scenario and returns the inputs actually applied as a new, open-loop Scenario.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import ScenarioError
from .road import ROAD_COLUMNS, RoadEnvironment, RoadProfile, _road_kernel, default_wheelbase
from .scenario import DRIVER_COLUMNS, DRIVER_LIMITS, Scenario

__all__ = ["SpeedDriver", "PathDriver", "DriveResult", "drive", "run_scenario", "start_model"]


def _active(window: tuple[float, float] | None, t: float) -> bool:
    return window is None or window[0] <= t < window[1]


def _rate(prev: float | None, want: float, rate: float, dt: float) -> float:
    if prev is None or dt <= 0:
        return want
    step = rate * dt
    return min(max(want, prev - step), prev + step)


class SpeedDriver:
    """Holds a target speed with throttle and brake: PI on the speed error plus feed-forward.

    Parameters
    ----------
    target : float or callable
        Target speed (m/s), constant or a function of time ``target(t)``.
    kp : float, default=20.0
        Proportional gain (% pedal per m/s of error).
    ki : float, default=4.0
        Integral gain (% pedal per m/s per s).
    feedforward : (float, float), default=(4.0, 0.02)
        Cruise throttle ``c0 + c2 v^2`` (%, v = target in m/s), an estimate for a mid-size
        sedan against rolling resistance and drag; the integral corrects the rest.
    accel_gain : float, default=10.0
        Feed-forward of the target's rate of change (% pedal per m/s^2).
    deadband : float, default=2.0
        Pedal demands in (-deadband, 0) coast: neither throttle nor brake (%).
    brake_gain : float, default=6.0
        Brake torque per % of negative pedal demand beyond the deadband (N*m per %).
    throttle_rate : float, default=200.0
        Throttle rate limit (%/s).
    brake_rate : float, default=1500.0
        Brake-torque rate limit (N*m/s).
    max_brake : float, default=300.0
        Brake-torque cap (N*m).
    integral_band : float, default=1.0
        The error is integrated only while ``|e|`` is below this (m/s), so a long full-
        throttle run-up to the target does not wind the integral up.
    active : (float, float) or None, default=None
        Time window ``[start, stop)`` (s) in which the driver acts; outside it returns None.

    Notes
    -----
    Pedal demand ``u = ff(v*) + accel_gain dv*/dt + kp e + ki int e``, ``e = v* - v``; the
    integral is frozen while the output saturates in the direction of the error or the error
    is outside ``integral_band`` (anti-windup). Throttle and brake are never applied
    together: a switch first ramps the active pedal to zero under its rate limit.
    """

    columns = ("throttle", "brake_torque")
    requires = ("longitudinal_velocity",)

    def __init__(self, target: float | Callable[[float], float], *, kp: float = 20.0, ki: float = 4.0,
                 feedforward: tuple[float, float] = (4.0, 0.02), accel_gain: float = 10.0,
                 deadband: float = 2.0, brake_gain: float = 6.0, throttle_rate: float = 200.0,
                 brake_rate: float = 1500.0, max_brake: float = 300.0, integral_band: float = 1.0,
                 active: tuple[float, float] | None = None):
        for name, v in (("kp", kp), ("ki", ki), ("accel_gain", accel_gain), ("deadband", deadband),
                        ("integral_band", integral_band),
                        ("brake_gain", brake_gain), ("throttle_rate", throttle_rate),
                        ("brake_rate", brake_rate), ("max_brake", max_brake)):
            if not (math.isfinite(v) and v >= 0):
                raise ScenarioError(f"SpeedDriver: {name} = {v!r} must be a finite number >= 0.")
        self.target = target if callable(target) else float(target)
        self.kp, self.ki, self.accel_gain = float(kp), float(ki), float(accel_gain)
        self.feedforward = tuple(float(c) for c in feedforward)
        self.deadband, self.brake_gain = float(deadband), float(brake_gain)
        self.throttle_rate, self.brake_rate, self.max_brake = float(throttle_rate), float(brake_rate), float(max_brake)
        self.integral_band = float(integral_band)
        self.active = active
        self.reset()

    def reset(self) -> None:
        """Forget the integral and the previous outputs."""
        self._integral = 0.0
        self._t: float | None = None
        self._thr: float | None = None
        self._brk: float | None = None

    def speed(self, t: float) -> float:
        """Target speed at ``t`` (m/s)."""
        return float(self.target(t)) if callable(self.target) else self.target

    def __call__(self, t: float, outputs: Mapping[str, float]) -> np.ndarray | None:
        """Throttle (%) and brake torque (N*m) at ``t`` given the previous outputs."""
        if not _active(self.active, t):
            self._t = self._thr = self._brk = None
            return None
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        vt = self.speed(t)
        h = 0.05
        dvt = (self.speed(t + h) - self.speed(max(t - h, 0.0))) / (t + h - max(t - h, 0.0))
        e = vt - float(outputs["longitudinal_velocity"])
        c0, c2 = self.feedforward
        u = c0 + c2 * vt * vt + self.accel_gain * dvt + self.kp * e + self.ki * self._integral
        saturated = (u >= 100.0 and e > 0) or (u <= -(self.deadband + self.max_brake / max(self.brake_gain, 1e-12)) and e < 0)
        if not saturated and abs(e) < self.integral_band:
            self._integral += e * dt
        thr_want = min(max(u, 0.0), 100.0)
        brk_want = min(self.brake_gain * max(-u - self.deadband, 0.0), self.max_brake)
        thr_prev = self._thr or 0.0
        brk_prev = self._brk or 0.0
        if brk_want > 0 and thr_prev > 0:
            brk_want = 0.0  # release the throttle first
        if thr_want > 0 and brk_prev > 0:
            thr_want = 0.0  # release the brake first
        thr = _rate(self._thr, thr_want, self.throttle_rate, dt)
        brk = _rate(self._brk, brk_want, self.brake_rate, dt)
        if thr > 0 and brk > 0:  # only on the very first call: keep the larger demand
            thr, brk = (thr, 0.0) if u >= 0 else (0.0, brk)
        self._thr, self._brk = thr, brk
        return np.array([thr, brk])


class PathDriver:
    """Follows a path (x, y polyline) by pure pursuit; outputs the steering-wheel angle.

    Parameters
    ----------
    path_x, path_y : array-like of shape (P,)
        Path points in the ground frame (m), P >= 2, consecutive points distinct.
    steering_ratio : float, default=16.0
        Steering-wheel angle over road-wheel angle (estimate for a mid-size sedan).
    wheelbase : float or None, default=None
        m; None reads the bundled vehicle's.
    lookahead_min : float, default=4.0
        Minimum look-ahead distance (m).
    lookahead_time : float, default=0.8
        Look-ahead distance grows as ``lookahead_time * speed`` (s).
    max_angle : float, default=pi/2
        Steering-wheel angle limit (rad).
    rate : float, default=10.0
        Steering-wheel rate limit (rad/s).
    active : (float, float) or None, default=None
        Time window ``[start, stop)`` (s) in which the driver acts.

    Notes
    -----
    Pure pursuit (Coulter 1992) about the reported position ``x, y`` (the vehicle's reference
    point) and ``heading`` (rad, counter-clockwise from the x axis): the look-ahead point at
    arc length ``s_c + L_d`` along the path from the closest point gives the angle ``a`` in
    the vehicle frame and the road-wheel angle ``delta = atan(2 wheelbase sin a / L_d)``;
    positive steering turns left. Beyond the path's end the last segment is extended.
    """

    columns = ("steering_wheel_angle",)
    requires = ("x", "y", "heading", "longitudinal_velocity")

    def __init__(self, path_x: Any, path_y: Any, *, steering_ratio: float = 16.0,
                 wheelbase: float | None = None, lookahead_min: float = 4.0, lookahead_time: float = 0.8,
                 max_angle: float = math.pi / 2, rate: float = 10.0,
                 active: tuple[float, float] | None = None):
        px, py = np.asarray(path_x, dtype=np.float64).ravel(), np.asarray(path_y, dtype=np.float64).ravel()
        if px.size != py.size or px.size < 2 or not (np.all(np.isfinite(px)) and np.all(np.isfinite(py))):
            raise ScenarioError(f"PathDriver: path_x and path_y must be finite, of equal length >= 2 (got {px.size} and {py.size}).")
        seg = np.hypot(np.diff(px), np.diff(py))
        if np.any(seg <= 0):
            raise ScenarioError(f"PathDriver: path points {int(np.argmin(seg))} and {int(np.argmin(seg)) + 1} coincide.")
        for name, v in (("steering_ratio", steering_ratio), ("lookahead_min", lookahead_min), ("max_angle", max_angle), ("rate", rate)):
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"PathDriver: {name} = {v!r} must be a finite number > 0.")
        self.path_x, self.path_y = px, py
        self._arc = np.concatenate([[0.0], np.cumsum(seg)])
        self.steering_ratio = float(steering_ratio)
        self.wheelbase = default_wheelbase() if wheelbase is None else float(wheelbase)
        self.lookahead_min, self.lookahead_time = float(lookahead_min), float(lookahead_time)
        self.max_angle, self.rate, self.active = float(max_angle), float(rate), active
        self.reset()

    def reset(self) -> None:
        """Forget the previous output and time."""
        self._t: float | None = None
        self._sw: float | None = None
        self._k: int | None = None

    def _point(self, s: float) -> tuple[float, float]:
        a, px, py = self._arc, self.path_x, self.path_y
        if s >= a[-1]:  # extend the last segment
            d = (s - a[-1]) / (a[-1] - a[-2])
            return px[-1] + d * (px[-1] - px[-2]), py[-1] + d * (py[-1] - py[-2])
        return float(np.interp(s, a, px)), float(np.interp(s, a, py))

    def closest(self, x: float, y: float) -> float:
        """Arc length (m) of the path point closest to ``(x, y)``, searched near the last one."""
        lo, hi = 0, self.path_x.size - 1
        if self._k is not None:  # search near the last closest segment (paths may cross themselves)
            lo, hi = max(self._k - 20, 0), min(self._k + 200, hi)
        px, py = self.path_x[lo:hi + 1], self.path_y[lo:hi + 1]
        dx, dy = np.diff(px), np.diff(py)
        w = np.clip(((x - px[:-1]) * dx + (y - py[:-1]) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
        d2 = (px[:-1] + w * dx - x) ** 2 + (py[:-1] + w * dy - y) ** 2
        j = int(np.argmin(d2))
        k = lo + j
        self._k = k
        return float(self._arc[k] + w[j] * (self._arc[k + 1] - self._arc[k]))

    def __call__(self, t: float, outputs: Mapping[str, float]) -> np.ndarray | None:
        """Steering-wheel angle (rad) at ``t`` given the previous outputs."""
        if not _active(self.active, t):
            self.reset()
            return None
        dt = 0.0 if self._t is None else t - self._t
        self._t = t
        x, y, psi = float(outputs["x"]), float(outputs["y"]), float(outputs["heading"])
        ld = max(self.lookahead_min, self.lookahead_time * abs(float(outputs["longitudinal_velocity"])))
        tx, ty = self._point(self.closest(x, y) + ld)
        lx, ly = tx - x, ty - y
        alpha = math.atan2(-math.sin(psi) * lx + math.cos(psi) * ly, math.cos(psi) * lx + math.sin(psi) * ly)
        delta = math.atan2(2.0 * self.wheelbase * math.sin(alpha), max(math.hypot(lx, ly), 1e-9))
        want = min(max(self.steering_ratio * delta, -self.max_angle), self.max_angle)
        self._sw = _rate(self._sw, want, self.rate, dt)
        return np.array([self._sw])


@dataclass(frozen=True)
class DriveResult:
    """What :func:`drive` / :func:`run_scenario` produced.

    Attributes
    ----------
    scenario : Scenario
        The applied driver inputs as an open-loop scenario (same road, duration, start).
    time : ndarray of shape (T,)
        ``k dt`` (s).
    inputs : ndarray of shape (T, 3)
        Applied throttle (%), brake torque (N*m), steering-wheel angle (rad).
    output_names : tuple of str
    outputs : ndarray of shape (T, n_out)
        The model's outputs at each step.
    """

    scenario: Scenario
    time: np.ndarray
    inputs: np.ndarray
    output_names: tuple[str, ...]
    outputs: np.ndarray

    def output(self, name: str) -> np.ndarray:
        """One output column, shape (T,)."""
        return self.outputs[:, self.output_names.index(name)]


def start_model(model: Any, scenario: Scenario) -> None:
    """Reset ``model`` for ``scenario``: ``model.reset(initial_speed=v0)`` if it takes that keyword.

    A model whose ``reset`` has no ``initial_speed`` keyword is reset plainly, which is only
    allowed for scenarios that start at rest.
    """
    v0 = scenario.initial_speed
    try:
        takes = "initial_speed" in inspect.signature(model.reset).parameters
    except (TypeError, ValueError):
        takes = False
    if takes:
        model.reset(initial_speed=v0)
    elif v0 == 0.0:
        model.reset()
    else:
        raise ScenarioError(f"Scenario {scenario.name!r} starts at {v0:g} m/s, but {type(model).__name__}.reset "
                            f"takes no 'initial_speed' keyword; give drive(..., start=callable) to set it up.")


#: Per driver column: its scenario-file column, whether the file holds it in degrees, its limits (low, high, unit).
_FILE_LIMITS = tuple((f, f != c, *DRIVER_LIMITS[f])
                     for c, f in ((c, c if c in DRIVER_LIMITS else f"{c}_deg") for c in DRIVER_COLUMNS))


def _check_road(model: Any, scenario: Scenario, has_road_inputs: bool) -> None:
    """Refuse a run on which the scenario's road would not reach the model."""
    if has_road_inputs:
        return
    who = type(model).__name__
    own = getattr(model, "road", None)
    if own is None:
        if not scenario.road.is_flat:
            raise ScenarioError(f"run_scenario: scenario {scenario.name!r} has a road, but {who} takes no road input "
                                f"{ROAD_COLUMNS} and has no road of its own (a 'road' attribute). The run would "
                                f"ignore the scenario's road. Run it on a model that takes the road inputs, e.g. "
                                f"VehicleModel(False).")
        return
    if not isinstance(own, RoadProfile):
        raise ScenarioError(f"run_scenario: {who}.road is a {type(own).__name__}, expected a RoadProfile (the road "
                            f"the model drives on) or None.")
    if own != scenario.road:
        mine = "a flat, dry road" if own.is_flat else "a road of its own"
        theirs = "is flat and dry" if scenario.road.is_flat else "has another road"
        raise ScenarioError(f"run_scenario: {who} drives on {mine}, but scenario {scenario.name!r} {theirs}. "
                            f"The run would ignore the scenario's road. Build the model on it, e.g. "
                            f"VehicleModel(scenario.road), or take the road as inputs with VehicleModel(False).")


def _check_limits(driver: Any, slot: np.ndarray, v: np.ndarray, t: float, scenario: Scenario) -> None:
    """Refuse a driver value the scenario file cannot hold: the recorded run could not be replayed."""
    if v.size != slot.size:
        raise ScenarioError(f"run_scenario: {type(driver).__name__} returned {v.size} values at t = {t:g} s, "
                            f"expected {slot.size} (one per column of {tuple(driver.columns)}).")
    for c, x in zip(slot.tolist(), v.tolist(), strict=True):
        f, deg, lo, hi, unit = _FILE_LIMITS[c]
        x = float(np.degrees(x)) if deg else x  # as the file column is computed
        if not lo <= x <= hi:  # NaN fails too
            where = "not finite, expected a value in" if math.isnan(x) else "outside"
            raise ScenarioError(f"run_scenario: {type(driver).__name__} set {f} = {x:g} {unit} at t = {t:g} s of "
                                f"scenario {scenario.name!r}, {where} the scenario file's [{lo:g}, {hi:g}] {unit}. "
                                f"The recorded scenario could not reproduce the run, and nothing is clipped. Keep "
                                f"the driver within the limits (e.g. SpeedDriver(max_brake=...), "
                                f"PathDriver(max_angle=...)).")


def _simplify(t: np.ndarray, V: np.ndarray, tol: np.ndarray) -> np.ndarray:
    # indices of a subset whose linear interpolation reproduces every row within tol
    n = t.size
    if n <= 2:
        return np.arange(n)

    def ok(a: int, b: int) -> bool:
        w = ((t[a + 1:b] - t[a]) / (t[b] - t[a]))[:, None]
        return bool(np.all(np.abs(V[a] + w * (V[b] - V[a]) - V[a + 1:b]) <= tol))

    keep, a = [0], 0
    while a < n - 1:
        step, good = 1, a + 1
        while a + 2 * step < n and ok(a, a + 2 * step):
            good, step = a + 2 * step, 2 * step
        lo, hi = good, min(a + 2 * step, n - 1)
        while hi - lo > 1:  # largest b in (lo, hi) that still fits
            mid = (lo + hi) // 2
            lo, hi = (mid, hi) if ok(a, mid) else (lo, mid)
        b = hi if hi > good and ok(a, hi) else lo
        keep.append(b)
        a = b
    return np.array(keep)


def run_scenario(model: Any, scenario: Scenario, drivers: Sequence[Any] = (), *,
                 wheelbase: float | None = None, start: Callable[[Any, Scenario], None] | None = None,
                 tolerance: tuple[float, float, float] = (1e-6, 1e-6, 1e-6), name: str | None = None,
                 description: str | None = None) -> DriveResult:
    """Run ``model`` over ``scenario`` with ``drivers`` closing the loop; keep everything.

    Parameters
    ----------
    model : Model
        Any single-instance model meeting the step protocol. Inputs among the driver columns
        come from the drivers or the scenario; inputs among the road columns
        (``road_grade``, ``road_height_*``, ``road_friction``) come from the scenario's road
        at the previous step's ``travelled_distance`` output. Any other input is an error.
        A model that takes no road input drives on its own ``road`` attribute (a
        RoadProfile, as :class:`~surrosim.vehicle.model.VehicleModel` has), which must equal
        the scenario's; without one the scenario's road must be flat.
    scenario : Scenario
        Duration, start speed, road and the open-loop driver inputs for every column (or
        time window) no driver sets.
    drivers : sequence of driver objects, default=()
        Each with ``columns``, ``reset()`` and ``__call__(t, outputs)``; later drivers win
        for a shared column. They see the outputs of the previous step (at t = 0: zeros,
        with ``longitudinal_velocity`` = the start speed).
    wheelbase : float or None, default=None
        For the road lookup (m); None reads the bundled vehicle's.
    start : callable or None, default=None
        ``start(model, scenario)`` resets the model; default :func:`start_model`.
    tolerance : (float, float, float), default=(1e-6, 1e-6, 1e-6)
        Largest error (%, N*m, deg) allowed when dropping recorded points that linear
        interpolation reproduces, to keep files small.
    name, description : str or None
        Of the returned scenario (default: the input scenario's).

    Raises
    ------
    ScenarioError
        If the model takes inputs other than the driver and road columns, lacks an output
        the drivers or the road need, cannot start at the scenario's speed, or would not
        receive the scenario's road (see ``model``); or if a driver sets a value outside
        the scenario file's limits (:data:`~surrosim.vehicle.scenario.DRIVER_LIMITS`): the
        returned scenario must replay the run, so nothing is clipped.
    """
    names_in, names_out = tuple(model.input_names), tuple(model.output_names)
    where: list[tuple[str, int]] = []
    for c in names_in:
        if c in DRIVER_COLUMNS:
            where.append(("driver", DRIVER_COLUMNS.index(c)))
        elif c in ROAD_COLUMNS:
            where.append(("road", ROAD_COLUMNS.index(c)))
        else:
            raise ScenarioError(f"run_scenario: input {c!r} of {type(model).__name__} is neither a driver input "
                                f"{DRIVER_COLUMNS} nor a road input {ROAD_COLUMNS}.")
    has_road = any(w == "road" for w, _ in where)
    _check_road(model, scenario, has_road)
    needs = {r for d in drivers for r in getattr(d, "requires", ())}
    if has_road:
        needs.add("travelled_distance")
    missing = sorted(needs - set(names_out))
    if missing:
        raise ScenarioError(f"run_scenario: the drivers or the road need outputs {missing}, which {type(model).__name__} does not provide.")
    slots = []
    for d in drivers:
        bad = [c for c in d.columns if c not in DRIVER_COLUMNS]
        if bad:
            raise ScenarioError(f"run_scenario: {type(d).__name__} sets {bad}, expected columns among {DRIVER_COLUMNS}.")
        slots.append(np.array([DRIVER_COLUMNS.index(c) for c in d.columns]))
        d.reset()
    dt = float(model.dt)
    U = scenario.driver_inputs(dt).copy()
    T = U.shape[0]
    L = default_wheelbase() if wheelbase is None else float(wheelbase)
    (start or start_model)(model, scenario)
    last = dict.fromkeys(names_out, 0.0)
    last["longitudinal_velocity"] = float(scenario.initial_speed)
    Y = np.empty((T, len(names_out)))
    u = np.empty(len(names_in))
    road = scenario.road
    tables = RoadEnvironment(road, wheelbase=L).params  # the same lookup the road Environment does
    ue, r = np.zeros(1), np.zeros(len(ROAD_COLUMNS))
    for k in range(T):
        t = k * dt
        for d, sl in zip(drivers, slots, strict=True):
            v = d(t, last)
            if v is not None:
                _check_limits(d, sl, np.asarray(v, dtype=np.float64).reshape(-1), t, scenario)
                U[k, sl] = v
        if has_road:
            ue[0] = last["travelled_distance"]
            _road_kernel(tables, 0, t, ue, r)
        for j, (kind, c) in enumerate(where):
            u[j] = U[k, c] if kind == "driver" else r[c]
        y = np.asarray(model.step(u), dtype=np.float64).reshape(-1)
        if y.size != len(names_out):
            raise ScenarioError(f"run_scenario: {type(model).__name__}.step returned {y.size} values for "
                                f"{len(names_out)} outputs (one instance expected).")
        Y[k] = y
        last = dict(zip(names_out, y.tolist(), strict=True))
    time = np.arange(T) * dt
    file_cols = np.column_stack([U[:, 0], U[:, 1], np.degrees(U[:, 2])])
    keep = _simplify(time, file_cols, np.asarray(tolerance, dtype=np.float64))
    sc = Scenario(name=name or scenario.name, duration=scenario.duration, time=time[keep],
                  throttle=file_cols[keep, 0], brake_torque=file_cols[keep, 1],
                  steering_wheel_angle_deg=file_cols[keep, 2], road=road,
                  initial_speed=scenario.initial_speed,
                  description=scenario.description if description is None else description)
    return DriveResult(sc, time, U, names_out, Y)


def drive(model: Any, scenario: Scenario, drivers: Sequence[Any] = (), **kwargs: Any) -> Scenario:
    """Run ``model`` closed loop and return the driver inputs it applied as an open-loop Scenario.

    Replaying the result open loop (no drivers) on the same model reproduces the run, also
    after :func:`~surrosim.vehicle.scenario.save_scenario` and ``load_scenario``: a driver
    value beyond the file's limits raises instead of being clipped. Keywords and errors as
    for :func:`run_scenario`.
    """
    return run_scenario(model, scenario, drivers, **kwargs).scenario
