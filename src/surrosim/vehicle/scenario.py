"""The versioned scenario file (``surrosim-scenario`` v1): read, validate, write, turn into input series.

A scenario is driver inputs against time (throttle %, brake torque N*m, steering-wheel angle
in degrees) and a road against distance (:class:`~surrosim.vehicle.road.RoadProfile`), plus a
duration and an initial speed. The format is documented in ``docs/scenario-format.md``.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean, is_finite_number, is_number, is_version
from .._jsonio import MAX_BYTES, read_json, read_text
from .._safeio import atomic_write
from .._tables import interp_steps
from ..errors import ScenarioError
from .road import RoadProfile

__all__ = ["Scenario", "load_scenario", "save_scenario", "check_scenario", "scenario_from_dict",
           "scenario_to_dict", "load_driver_csv", "FORMAT", "VERSION", "DRIVER_COLUMNS",
           "DRIVER_LIMITS", "ROAD_LIMITS", "MAX_DURATION", "MAX_FILE_BYTES"]

FORMAT = "surrosim-scenario"
VERSION = 1
#: External-input columns ``Scenario.driver_inputs`` returns, in order (SI: %, N*m, rad).
DRIVER_COLUMNS = ("throttle", "brake_torque", "steering_wheel_angle")
#: File columns of the driver table with (low, high, unit); ``time`` is required.
DRIVER_LIMITS = {"throttle": (0.0, 100.0, "%"), "brake_torque": (0.0, 300.0, "N*m"),
                 "steering_wheel_angle_deg": (-90.0, 90.0, "deg")}
#: File columns of the road table with (low, high, unit); ``distance`` is required.
ROAD_LIMITS = {"grade_deg": (-20.0, 20.0, "deg"), "height_left": (-0.2, 0.2, "m"),
               "height_right": (-0.2, 0.2, "m"), "friction": (0.1, 1.2, "")}
_TOP = ("format", "version", "name", "description", "duration", "initial", "driver", "road")
#: Longest scenario (s). A run of the reference records every port at every 1 ms step, about
#: 1.2 MiB per simulated second at peak, so an hour takes about 4.5 GiB; see
#: docs/scenario-format.md. Split longer drives into several scenarios.
MAX_DURATION = 3600.0
#: Largest scenario file (bytes) :func:`load_scenario` reads and :func:`save_scenario` writes.
MAX_FILE_BYTES = MAX_BYTES
_MAX_SPEED = 100.0


def _ro(a: Any) -> np.ndarray:
    a = np.array(a, dtype=np.float64).ravel()
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Scenario:
    """A driving scenario: driver table against time, road against distance (frozen).

    Parameters
    ----------
    name : str
        Short name (used in messages and file names).
    duration : float
        Length of the run (s), > 0.
    time : ndarray of shape (M,)
        Driver-table time stamps (s), non-decreasing, from 0 or later; two equal
        consecutive stamps make a step (the later value holds from that time on).
    throttle : ndarray of shape (M,)
        Throttle pedal (%), 0–100.
    brake_torque : ndarray of shape (M,)
        Brake torque at each wheel (N*m), 0–300.
    steering_wheel_angle_deg : ndarray of shape (M,)
        Steering-wheel angle (degrees, positive left), ±90.
    road : RoadProfile, default=flat, dry
    initial_speed : float, default=0.0
        Forward speed at t = 0 (m/s).
    description : str, default=""

    Notes
    -----
    Values are kept in the file's units, so save and load round-trip bit for bit;
    :meth:`driver_inputs` converts to SI (rad). Construct through :func:`check_scenario`
    or :func:`load_scenario` to have it validated.
    """

    name: str
    duration: float
    time: np.ndarray
    throttle: np.ndarray
    brake_torque: np.ndarray
    steering_wheel_angle_deg: np.ndarray
    road: RoadProfile = field(default_factory=RoadProfile.flat)
    initial_speed: float = 0.0
    description: str = ""

    def __post_init__(self) -> None:
        for f in ("time", "throttle", "brake_torque", "steering_wheel_angle_deg"):
            object.__setattr__(self, f, _ro(getattr(self, f)))
        check_scenario(self)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return scenario_to_dict(self) == scenario_to_dict(other) and self.road == other.road

    __hash__ = None  # type: ignore[assignment]

    @property
    def column_names(self) -> tuple[str, ...]:
        """Columns of :meth:`driver_inputs`: throttle (%), brake_torque (N*m), steering_wheel_angle (rad)."""
        return DRIVER_COLUMNS

    def n_steps(self, dt: float) -> int:
        """Number of steps ``T = round(duration / dt)`` of a run at step ``dt`` (s)."""
        if not (np.isfinite(dt) and dt > 0):
            raise ScenarioError(f"Scenario {self.name!r}: dt = {dt!r} s must be a finite number > 0.")
        return max(int(round(self.duration / dt)), 1)

    def driver_inputs(self, dt: float) -> np.ndarray:
        """Driver inputs at ``t = k dt``, ``k = 0 .. T-1``, by linear interpolation.

        Parameters
        ----------
        dt : float
            Step (s).

        Returns
        -------
        ndarray of shape (T, 3), float64
            Columns :attr:`column_names`; steering in radians. Before the first and after the
            last time stamp the end values hold; at a step (two equal stamps) the later value
            applies from the stamp on.
        """
        t = np.arange(self.n_steps(dt)) * dt
        cols = (self.throttle, self.brake_torque, np.radians(self.steering_wheel_angle_deg))
        return np.column_stack([interp_steps(t, self.time, c) for c in cols])


def _where(src: str | None) -> str:
    return f" (scenario file {src!r})" if src else ""


def _table_problems(table: str, cols: dict[str, np.ndarray], key: str, limits: dict, strict: bool,
                    problems: list[str]) -> None:
    k = cols[key]
    n = k.size
    for f, a in cols.items():
        if a.size != n:
            problems.append(f"{table}.{f} has {a.size} rows, but {table}.{key} has {n} (columns must have equal lengths)")
            continue
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            problems.append(f"{table}.{f}[{bad[0]}] = {float(a[bad[0]])!r} is not finite")
            continue
        if f in limits:
            lo, hi, unit = limits[f]
            out = np.flatnonzero((a < lo) | (a > hi))
            if out.size:
                u = f" {unit}" if unit else ""
                problems.append(f"{table}.{f}[{out[0]}] = {a[out[0]]:g}{u} is outside [{lo:g}, {hi:g}]{u}")
    if n == 0:
        problems.append(f"{table}.{key} is empty (give at least one row)")
        return
    if not np.all(np.isfinite(k)):
        return
    dk = np.diff(k)
    back = np.flatnonzero(dk < 0 if not strict else dk <= 0)
    if back.size:
        j = back[0] + 1
        rule, rel = ("increase strictly", "not above") if strict else ("not decrease", "below")
        problems.append(f"{table}.{key}[{j}] = {k[j]:g} is {rel} {table}.{key}[{j - 1}] = {k[j - 1]:g} "
                        f"({table}.{key} must {rule})")
    elif not strict:
        triple = np.flatnonzero((dk[:-1] == 0) & (dk[1:] == 0))
        if triple.size:
            j = triple[0]
            problems.append(f"{table}.{key}[{j}:{j + 3}] repeats the stamp {k[j]:g} three times (a step takes exactly two equal stamps)")
    if k[0] < 0:
        problems.append(f"{table}.{key}[0] = {k[0]:g} is negative (expected >= 0)")


def check_scenario(scenario: Scenario, source: str | None = None) -> Scenario:
    """Validate a Scenario; raise one ScenarioError listing every problem, else return it.

    Checks: name is a non-empty string; duration in (0, MAX_DURATION] s; initial speed in [0, 100]
    m/s; driver columns of equal length, finite, within :data:`DRIVER_LIMITS`; time
    non-decreasing from >= 0 with at most two equal stamps in a row.
    """
    p: list[str] = []
    if not isinstance(scenario.name, str) or not scenario.name.strip():
        p.append(f"name = {scenario.name!r} must be a non-empty string")
    if not isinstance(scenario.description, str):
        p.append(f"description = {scenario.description!r} must be a string")
    _duration_problem(scenario.duration, p)
    v0 = scenario.initial_speed
    if not (is_finite_number(v0) and 0 <= v0 <= _MAX_SPEED):
        p.append(f"initial.speed = {v0!r} m/s is outside [0, {_MAX_SPEED:g}] m/s")
    if not isinstance(scenario.road, RoadProfile):
        p.append(f"road must be a RoadProfile, got {type(scenario.road).__name__}")
    cols = {"time": scenario.time, "throttle": scenario.throttle, "brake_torque": scenario.brake_torque,
            "steering_wheel_angle_deg": scenario.steering_wheel_angle_deg}
    _table_problems("driver", cols, "time", DRIVER_LIMITS, False, p)
    if p:
        raise ScenarioError(f"Scenario {scenario.name!r}{_where(source)}: " + "; ".join(p) + ".")
    return scenario


def _duration_problem(d: Any, p: list[str]) -> None:
    if not (is_finite_number(d) and d > 0):
        p.append(f"duration = {d!r} s must be a finite number > 0")
    elif d > MAX_DURATION:
        p.append(f"duration = {d:g} s is above the limit of {MAX_DURATION:g} s (a run records every step, "
                 f"about 1.2 MiB per simulated second; split it into shorter scenarios)")


def _columns(doc: Any, table: str, required: str, allowed: tuple[str, ...], p: list[str]) -> dict[str, np.ndarray] | None:
    if not isinstance(doc, dict):
        p.append(f"{table} must be an object of columns, got {type(doc).__name__}")
        return None
    for k in doc:
        if k not in allowed:
            p.append(f"unknown key {table}.{k!r} (allowed: {', '.join(allowed)}){did_you_mean(k, allowed)}")
    if required not in doc:
        p.append(f"{table}.{required} is missing (required column)")
        return None
    out = {}
    for k in allowed:
        if k not in doc:
            continue
        v = doc[k]
        if not isinstance(v, list) or not all(is_number(x) for x in v):
            p.append(f"{table}.{k} must be a list of numbers")
            continue
        if not all(is_finite_number(x) for x in v if isinstance(x, int)):
            p.append(f"{table}.{k} holds an integer beyond the float range")
            continue
        out[k] = np.array(v, dtype=np.float64)
    return out if required in out else None


def scenario_from_dict(doc: Any, source: str | None = None) -> Scenario:
    """Build and validate a Scenario from the parsed JSON of a scenario file.

    Raises
    ------
    ScenarioError
        Listing every problem: unknown format or version, unknown keys (with a did-you-mean),
        a missing required column, unequal lengths, non-monotonic time or distance, a
        non-finite or out-of-range value (field, row and allowed range named).
    """
    who = f"scenario{_where(source)}"
    if not isinstance(doc, dict):
        raise ScenarioError(f"{who}: expected a JSON object, got {type(doc).__name__}.")
    if doc.get("format") != FORMAT:
        raise ScenarioError(f"{who}: format = {doc.get('format')!r}, expected {FORMAT!r}.")
    v = doc.get("version")
    if not is_version(v, VERSION):
        raise ScenarioError(f"{who}: version = {doc.get('version')!r} is not supported (expected {VERSION}).")
    p: list[str] = []
    for k in doc:
        if k not in _TOP:
            p.append(f"unknown key {k!r}{did_you_mean(k, _TOP)}")
    name = doc.get("name", Path(source).stem if source else None)
    if "duration" not in doc:
        p.append("duration is missing (s)")
    else:
        _duration_problem(doc["duration"], p)
    init = doc.get("initial", {})
    speed = 0.0
    if not isinstance(init, dict):
        p.append("initial must be an object like {\"speed\": 0.0}")
    else:
        for k in init:
            if k != "speed":
                p.append(f"unknown key initial.{k!r} (allowed: speed){did_you_mean(k, ('speed',))}")
        speed = init.get("speed", 0.0)
        if not (is_finite_number(speed) and 0 <= speed <= _MAX_SPEED):
            p.append(f"initial.speed = {speed!r} m/s is outside [0, {_MAX_SPEED:g}] m/s")
    if "driver" not in doc:
        p.append("driver is missing (an object with at least a 'time' column)")
        drv = None
    else:
        drv = _columns(doc["driver"], "driver", "time", ("time", *DRIVER_LIMITS), p)
    road = RoadProfile.flat()
    if doc.get("road") is not None:
        rc = _columns(doc["road"], "road", "distance", ("distance", *ROAD_LIMITS), p)
        if rc is not None:
            rp: list[str] = []
            _table_problems("road", rc, "distance", ROAD_LIMITS, True, rp)
            p += rp
            if not rp:
                road = RoadProfile(rc["distance"], np.radians(rc["grade_deg"]) if "grade_deg" in rc else None,
                                   rc.get("height_left"), rc.get("height_right"), rc.get("friction"))
    if drv is not None:
        n = drv["time"].size
        full = {k: drv.get(k, np.zeros(n)) for k in ("time", *DRIVER_LIMITS)}
        _table_problems("driver", full, "time", DRIVER_LIMITS, False, p)
    if p:
        raise ScenarioError(f"{who}: " + "; ".join(p) + ".")
    return Scenario(name=name, duration=float(doc["duration"]), time=full["time"], throttle=full["throttle"],
                    brake_torque=full["brake_torque"], steering_wheel_angle_deg=full["steering_wheel_angle_deg"],
                    road=road, initial_speed=float(speed), description=doc.get("description", ""))


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """The JSON document of a scenario file (road left out when flat and dry)."""
    doc: dict[str, Any] = {"format": FORMAT, "version": VERSION, "name": scenario.name,
                           "description": scenario.description, "duration": float(scenario.duration),
                           "initial": {"speed": float(scenario.initial_speed)},
                           "driver": {"time": scenario.time.tolist(), "throttle": scenario.throttle.tolist(),
                                      "brake_torque": scenario.brake_torque.tolist(),
                                      "steering_wheel_angle_deg": scenario.steering_wheel_angle_deg.tolist()}}
    r = scenario.road
    if not r.is_flat:
        doc["road"] = {"distance": r.distance.tolist(), "grade_deg": np.degrees(r.grade).tolist(),
                       "height_left": r.height_left.tolist(), "height_right": r.height_right.tolist(),
                       "friction": r.friction.tolist()}
    return doc


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (JSON, ``surrosim-scenario`` version 1).

    Raises
    ------
    ScenarioError
        If the file is missing, not a regular file, too large, not UTF-8, not strict JSON
        (duplicate keys, huge integers, deep nesting; see :mod:`surrosim._jsonio`), or
        invalid (see :func:`scenario_from_dict`).
    """
    doc = read_json(path, "scenario file", error=ScenarioError, max_bytes=MAX_FILE_BYTES)
    return scenario_from_dict(doc, str(path))


def save_scenario(scenario: Scenario, path: str | Path) -> Path:
    """Write a scenario file atomically (temporary name, then rename); returns the path.

    Refuses (ScenarioError, nothing written) a scenario :func:`load_scenario` could not read
    back: invalid, or above :data:`MAX_FILE_BYTES` once encoded.
    """
    check_scenario(scenario)
    data = (json.dumps(scenario_to_dict(scenario), indent=1, allow_nan=False) + "\n").encode("utf-8")
    if len(data) > MAX_FILE_BYTES:
        raise ScenarioError(f"save_scenario({str(path)!r}): scenario {scenario.name!r} would take {len(data)} bytes, "
                            f"above the {MAX_FILE_BYTES} bytes load_scenario reads; nothing was written. Give the "
                            "road fewer points (RoadProfile.resample) or split the drive.")
    return atomic_write(path, lambda fh: fh.write(data))


def load_driver_csv(path: str | Path, *, name: str | None = None, duration: float | None = None,
                    road: RoadProfile | None = None, initial_speed: float = 0.0,
                    description: str = "") -> Scenario:
    """A Scenario from a CSV driver table with a header row.

    Columns: ``time`` (required) and any of ``throttle``, ``brake_torque``,
    ``steering_wheel_angle_deg`` (missing ones are 0); same rules as the JSON table.
    ``duration`` defaults to the last time stamp; ``road`` to flat and dry.
    """
    path = Path(path)
    text = read_text(path, "driver CSV", error=ScenarioError)
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise ScenarioError(f"driver CSV {str(path)!r}: not valid CSV ({exc}).") from None
    if not rows:
        raise ScenarioError(f"driver CSV {str(path)!r}: empty file (expected a header row with 'time').")
    head = [h.strip() for h in rows[0]]
    cols: dict[str, list] = {h: [] for h in head}
    for r, row in enumerate(rows[1:], start=2):
        if len(row) != len(head):
            raise ScenarioError(f"driver CSV {str(path)!r}: line {r} has {len(row)} fields, expected {len(head)}.")
        for h, v in zip(head, row, strict=True):
            try:
                cols[h].append(float(v))
            except ValueError as exc:
                raise ScenarioError(f"driver CSV {str(path)!r}: line {r}, column {h!r}: {v!r} is not a number.") from exc
    t = cols.get("time")
    doc = {"format": FORMAT, "version": VERSION, "name": name or path.stem, "description": description,
           "duration": duration if duration is not None else (t[-1] if t else None),
           "initial": {"speed": initial_speed}, "driver": cols}
    sc = scenario_from_dict(doc, str(path))
    if road is not None:
        sc = Scenario(sc.name, sc.duration, sc.time, sc.throttle, sc.brake_torque, sc.steering_wheel_angle_deg,
                      road, sc.initial_speed, sc.description)
    return sc
