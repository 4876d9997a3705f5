"""The training-scenario campaign of paper section 5.3, and the check that keeps it apart from validation.

:func:`training_campaign` builds seeded, replayable scenarios (every one a
:class:`~surrosim.vehicle.scenario.Scenario`, savable as a scenario file): sinusoidal steering
at 10/30/70/100 km/h, step steer at 100/85/55/5 km/h, easy/moderate/hard braking
(100/200/300 N*m), bumps at random speeds in 0-40 km/h, grades, uneven roads, a space-filling
Latin hypercube over the Table 2 input ranges and random smooth runs. :func:`check_separation`
refuses validation seeds and copies of the bundled validation scenarios. A client of the
vehicle package only (the design uses ``scipy.stats.qmc`` directly).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import qmc

from ..errors import ScenarioError
from .drivers import SpeedDriver, drive
from .road import RoadProfile, bump, grade_segments, iso8608_profile
from .scenario import Scenario
from .scenarios import VALIDATION_SEEDS, build_scenario, list_scenarios, random_scenario

__all__ = ["training_campaign", "check_separation", "scenario_seed", "TABLE2_RANGES", "LAUNCHES", "HILL_STARTS", "launch_scenario",
           "SINE_SPEEDS_KMH", "STEP_SPEEDS_KMH", "BRAKE_LEVELS", "VALIDATION_DURATIONS"]

_KMH = 1.0 / 3.6
#: Input ranges of paper Table 2 the space-filling design covers (name: (low, high, unit)).
TABLE2_RANGES = {"speed": (0.0, 100.0, "km/h"), "brake_torque": (0.0, 300.0, "N*m"),
                 "steering_wheel_angle_deg": (-90.0, 90.0, "deg"), "road_input": (-0.1, 0.1, "m"),
                 "throttle": (0.0, 100.0, "%")}
#: Speeds of the sinusoidal-steering recipes with their steering-wheel amplitude (km/h: deg).
SINE_SPEEDS_KMH = {10.0: 90.0, 30.0: 90.0, 70.0: 45.0, 100.0: 30.0}
#: Speeds of the step-steer recipes with their step (km/h: deg).
STEP_SPEEDS_KMH = {100.0: 20.0, 85.0: 30.0, 55.0: 60.0, 5.0: 90.0}
#: Easy, moderate and hard braking (N*m at each wheel).
BRAKE_LEVELS = {"easy": 100.0, "moderate": 200.0, "hard": 300.0}
#: Durations (s) of the bundled validation scenarios: a copy must have the same one, so only
#: those are built (closed loop, seconds each) when a candidate matches. Checked by a test.
VALIDATION_DURATIONS = {"accel-brake": 20.0, "slope-up": 10.0, "slope-down": 10.0, "sine-steer": 10.0,
                        "bump": 5.0, "random-38s": 38.0}
_SEED_RE = re.compile(r"\(seed (\d+)\)")
ModelFactory = Callable[[], Any]


def _default_factory() -> Any:
    from .model import VehicleModel

    return VehicleModel(False)


def _scenario(name: str, duration: float, time: Any, steer_deg: Any = None, *, throttle: Any = None,
              brake: Any = None, road: RoadProfile | None = None, speed: float = 0.0,
              description: str = "") -> Scenario:
    t = np.asarray(time, dtype=np.float64)
    z = np.zeros_like(t)
    return Scenario(name=name, duration=float(duration), time=t, throttle=z if throttle is None else throttle,
                    brake_torque=z if brake is None else brake,
                    steering_wheel_angle_deg=z if steer_deg is None else steer_deg,
                    road=road or RoadProfile.flat(), initial_speed=float(speed), description=description)


def _held(factory: ModelFactory, base: Scenario, speed: float) -> Scenario:
    """Close the speed loop on a fresh model and keep the applied inputs (replays open loop)."""
    return drive(factory(), base, [SpeedDriver(speed)])


def _sine(factory: ModelFactory, kmh: float, amp: float, duration: float) -> Scenario:
    t = np.round(np.arange(0.0, duration + 1e-9, 0.01), 10)
    base = _scenario(f"sine-{kmh:g}kmh", duration, t, amp * np.sin(2 * np.pi * 0.5 * t), speed=kmh * _KMH,
                     description=f"{amp:g} deg steering-wheel sine at 0.5 Hz, speed held at {kmh:g} km/h")
    return _held(factory, base, kmh * _KMH)


def _step(factory: ModelFactory, kmh: float, amp: float, duration: float) -> Scenario:
    t0 = min(1.0, 0.2 * duration)
    base = _scenario(f"step-steer-{kmh:g}kmh", duration, [0.0, t0, t0, duration], [0.0, 0.0, amp, amp],
                     speed=kmh * _KMH, description=f"{amp:g} deg step steer at {t0:g} s, speed held at {kmh:g} km/h")
    return _held(factory, base, kmh * _KMH)


def _brake(level: str, torque: float, duration: float) -> Scenario:
    t0 = min(1.0, 0.2 * duration)
    return _scenario(f"brake-{level}", duration, [0.0, t0, t0, duration], brake=[0.0, 0.0, torque, torque],
                     speed=100.0 * _KMH,
                     description=f"{level} braking: coast from 100 km/h, {torque:g} N*m at each wheel from {t0:g} s")


def _bump(factory: ModelFactory, k: int, seed: int, duration: float) -> Scenario:
    rng = np.random.default_rng(seed)
    kmh, height, length = rng.uniform(0.0, 40.0), rng.uniform(0.03, 0.1), rng.uniform(0.5, 2.0)
    v = kmh * _KMH
    start = float(np.clip(v * duration / 4.0, 0.5, 5.0))
    side = ("both", "left", "right")[k % 3]
    base = _scenario(f"bump-{k}", duration, [0.0], road=bump(start, length, height, side=side), speed=v,
                     description=f"{height:.3f} m high, {length:.2f} m long bump ({side}) {start:.1f} m ahead, "
                                 f"speed held at {kmh:.1f} km/h (seed {seed})")
    return _held(factory, base, v)


def _grade(factory: ModelFactory, deg: float, duration: float) -> Scenario:
    kmh = 50.0
    road = grade_segments([(5.0, 5.0 + kmh * _KMH * duration + 50.0, deg)], ramp=10.0)
    base = _scenario(f"grade-{'up' if deg > 0 else 'down'}-{abs(deg):g}deg", duration, [0.0], road=road,
                     speed=kmh * _KMH, description=f"{deg:+g} deg grade from 5 m (10 m ramp), speed held at {kmh:g} km/h")
    return _held(factory, base, kmh * _KMH)


#: Standstill launches (name: target speed m/s, grade deg, brake to a stop from s or None):
#: the validation runs start from rest on +-10 deg and reach 34 m/s downhill (free-run study).
LAUNCHES = {"launch-15": (15.0, 0.0, None), "launch-28": (28.0, 0.0, None), "launch-up-10deg": (12.0, 10.0, None),
            "launch-up-5deg": (20.0, 5.0, None), "launch-down-10deg": (34.0, -10.0, None),
            "launch-stop": (18.0, 0.0, 3.5)}


def launch_scenario(name: str, target: float, grade_deg: float = 0.0, brake_from: float | None = None, *,
                    duration: float = 10.0, model_factory: ModelFactory | None = None) -> Scenario:
    """From standstill, a speed driver to ``target`` (m/s) on a constant grade; 300 N*m brake from ``brake_from`` s.

    The inputs the driver applied are kept, so the scenario replays open loop.
    """
    return _launch(model_factory or _default_factory, name, (float(target), float(grade_deg), brake_from),
                   float(duration))


def _launch(factory: ModelFactory, name: str, kmh_or_ms: tuple[float, float, float | None], duration: float) -> Scenario:
    target, deg, stop = kmh_or_ms
    if stop is not None:   # short campaigns (CI) brake proportionally earlier
        stop = min(float(stop), 0.6 * duration)
    road = grade_segments([(0.0, 400.0, deg)], ramp=1.0) if deg else RoadProfile.flat()
    t = [0.0, stop, stop, duration] if stop is not None else [0.0]
    brake = [0.0, 0.0, 300.0, 300.0] if stop is not None else None
    base = _scenario(name, duration, t, road=road, brake=brake, speed=0.0,
                     description=f"from standstill, speed driver to {target:g} m/s on a {deg:+g} deg grade"
                                 + (f", 300 N*m brake from {stop:g} s" if stop is not None else ""))
    active = (0.0, stop) if stop is not None else None
    return drive(factory(), base, [SpeedDriver(target, active=active)])


#: Open-loop hill starts (name: grade deg, peak throttle %): standing on the grade at t0, the
#: throttle opened to its peak, held, then eased to a third; the launches above ramp into
#: their grade ahead of the car, so they never start on it (docs/build.md, hill starts).
HILL_STARTS = {"hill-start-up-7deg": (7.0, 100.0), "hill-start-up-12deg": (12.0, 85.0),
               "hill-start-down-7deg": (-7.0, 70.0)}


def _hill_start(name: str, deg: float, peak: float, duration: float) -> Scenario:
    t = [0.0, 0.3, 0.45 * duration, 0.7 * duration, duration]
    thr = [0.0, peak, peak, peak / 3.0, peak / 3.0]
    return _scenario(name, duration, t, throttle=thr, road=RoadProfile([0.0], grade=[np.radians(deg)]), speed=0.0,
                     description=f"from standstill on a {deg:+g} deg grade: throttle to {peak:g} % in 0.3 s, "
                                 f"held to {0.45 * duration:g} s, eased to {peak / 3:.3g} % by {0.7 * duration:g} s")


def _cruise_fast(factory: ModelFactory, duration: float) -> Scenario:
    v = 34.0
    t = np.round(np.arange(0.0, duration + 1e-9, 0.01), 10)
    base = _scenario("cruise-34", duration, t, 15.0 * np.sin(2 * np.pi * 0.3 * t), speed=v,
                     description="15 deg steering-wheel sine at 0.3 Hz, speed held at 34 m/s")
    return _held(factory, base, v)


def _uneven(factory: ModelFactory, road_class: str, kmh: float, seed: int, duration: float) -> Scenario:
    length = kmh * _KMH * duration + 20.0
    base = _scenario(f"uneven-{road_class}-{kmh:g}kmh", duration, [0.0],
                     road=iso8608_profile(length, road_class, seed, 0.05), speed=kmh * _KMH,
                     description=f"ISO 8608 class {road_class} road, speed held at {kmh:g} km/h (seed {seed})")
    return _held(factory, base, kmh * _KMH)


def _design_scenario(k: int, point: np.ndarray, duration: float, seed: int) -> Scenario:
    """One Latin-hypercube point as an open-loop run: start speed, throttle then brake, steering, road input."""
    kmh, brake, steer, road_in, throttle = (float(v) for v in point)
    v = kmh * _KMH
    half, ramp = 0.5 * duration, min(0.5, 0.1 * duration)
    t = [0.0, ramp, half, half, duration]
    start = float(np.clip(v * duration / 3.0, 0.5, 30.0))
    road = bump(start, 2.0, road_in)
    return _scenario(f"design-{k}", duration, t, [0.0, steer, steer, steer, steer],
                     throttle=[throttle, throttle, throttle, 0.0, 0.0], brake=[0.0, 0.0, 0.0, brake, brake],
                     road=road, speed=v,
                     description=f"space-filling point {k}: {kmh:.1f} km/h start, {throttle:.1f} % throttle "
                                 f"then {brake:.0f} N*m brake at {half:g} s, {steer:+.1f} deg steering, "
                                 f"{road_in:+.3f} m road input (seed {seed})")


def table2_design(n: int, seed: int) -> np.ndarray:
    """Latin hypercube (random-CD optimised) of ``n`` points over :data:`TABLE2_RANGES`, shape (n, 5)."""
    lo = np.array([r[0] for r in TABLE2_RANGES.values()])
    hi = np.array([r[1] for r in TABLE2_RANGES.values()])
    unit = qmc.LatinHypercube(d=lo.size, optimization="random-cd", rng=np.random.default_rng(seed)).random(n)
    return qmc.scale(unit, lo, hi)


def _child_seeds(seed: int, n: int) -> list[int]:
    """``n`` distinct seeds derived from ``seed``, none of them a validation seed."""
    out: list[int] = []
    ss = np.random.SeedSequence(seed)
    while len(out) < n:
        for s in ss.generate_state(n + 4).tolist():
            if s not in VALIDATION_SEEDS and s not in out and len(out) < n:
                out.append(int(s))
        ss = ss.spawn(1)[0]
    return out


def training_campaign(*, n_random: int = 20, seed: int = 1, model_factory: ModelFactory | None = None,
                      duration: float = 10.0, n_design: int = 16, n_bumps: int = 3,
                      quick: bool = False) -> list[Scenario]:
    """The training scenarios of paper section 5.3, reproducible from ``seed``.

    Parameters
    ----------
    n_random : int, default=20
        Random smooth runs (:func:`~surrosim.vehicle.scenarios.random_scenario`: steering,
        20-80 km/h, grade, ISO 8608 class B road) of ``duration`` each.
    seed : int, default=1
        Seed of every random choice; the derived seeds avoid :data:`VALIDATION_SEEDS`.
    model_factory : callable or None, default=None
        Zero-argument callable returning the single-vehicle Model the speed-holding recipes
        close the loop on (default ``VehicleModel(False)``, the road fed by the driver loop).
    duration : float, default=10.0
        Length of every scenario (s).
    n_design : int, default=16
        Points of the space-filling design over :data:`TABLE2_RANGES` (one open-loop run each).
    n_bumps : int, default=3
        Bump runs at random speeds in 0-40 km/h.
    quick : bool, default=False
        A handful of 2 s scenarios for CI (one of each kind); ``n_random``, ``n_design``,
        ``n_bumps`` and ``duration`` are then ignored.

    Returns
    -------
    list of Scenario
        In a fixed order: sine steer, step steer, braking, bumps, grades, uneven roads,
        standstill launches (flat, +-10 deg, to 34 m/s, to a stop; one with ``quick``), open-loop
        hill starts and a 34 m/s cruise (not with ``quick``), design points, random runs. Seeded ones carry ``(seed N)`` in their description
        (:func:`scenario_seed`). The list has passed :func:`check_separation`.

    Notes
    -----
    Recipes that hold a speed are closed loop (a :class:`SpeedDriver`) and return the inputs
    applied, so each replays open loop with ``surrosim simulate``. Building costs about
    150 us per simulated step in Python: the default (56 scenarios x 10 s) about a minute.
    """
    if int(seed) in VALIDATION_SEEDS:
        raise ScenarioError(f"training_campaign: seed = {seed} is reserved for validation (VALIDATION_SEEDS); choose another.")
    factory = model_factory or _default_factory
    if quick:
        duration, n_random, n_design, n_bumps = 2.0, 1, 2, 1
        sines, steps, brakes = {30.0: 90.0}, {55.0: 60.0}, {"moderate": 200.0}
        grades, uneven = [6.0], [("C", 40.0)]
    else:
        sines, steps, brakes = SINE_SPEEDS_KMH, STEP_SPEEDS_KMH, BRAKE_LEVELS
        grades, uneven = [6.0, -6.0, 10.0, -10.0], [("B", 70.0), ("C", 40.0)]
    for field, v in (("n_random", n_random), ("n_design", n_design), ("n_bumps", n_bumps)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ScenarioError(f"training_campaign: {field} = {v!r} must be an integer >= 0.")
    seeds = _child_seeds(int(seed), n_random + n_bumps + len(uneven) + 1)
    s_random, s_bump = seeds[:n_random], seeds[n_random:n_random + n_bumps]
    s_uneven, s_design = seeds[n_random + n_bumps:-1], seeds[-1]
    out = [_sine(factory, v, a, duration) for v, a in sines.items()]
    out += [_step(factory, v, a, duration) for v, a in steps.items()]
    out += [_brake(lv, tq, duration) for lv, tq in brakes.items()]
    out += [_bump(factory, k, s, duration) for k, s in enumerate(s_bump)]
    out += [_grade(factory, g, duration) for g in grades]
    out += [_uneven(factory, c, v, s, duration) for (c, v), s in zip(uneven, s_uneven, strict=True)]
    if quick:
        out += [_launch(factory, "launch-15", LAUNCHES["launch-15"], duration)]
    else:
        out += [_launch(factory, name, spec, duration) for name, spec in LAUNCHES.items()]
        out += [_hill_start(name, deg, peak, duration) for name, (deg, peak) in HILL_STARTS.items()]
        out += [_cruise_fast(factory, duration)]
    if n_design:
        pts = table2_design(n_design, s_design)
        out += [_design_scenario(k, p, duration, s_design) for k, p in enumerate(pts)]
    out += [random_scenario(s, model_factory=factory, duration=duration, name=f"random-{k}")
            for k, s in enumerate(s_random)]
    check_separation(out, model_factory=factory)
    return out


def scenario_seed(scenario: Scenario) -> int | None:
    """The seed a campaign scenario was generated from (its ``(seed N)`` note), or None."""
    m = _SEED_RE.search(scenario.description)
    return int(m.group(1)) if m else None


_VALIDATION_CACHE: dict[tuple[str, int], Scenario] = {}


def _validation(name: str, factory: ModelFactory) -> Scenario:
    key = (name, id(factory))
    if key not in _VALIDATION_CACHE:
        _VALIDATION_CACHE[key] = build_scenario(name, factory)
    return _VALIDATION_CACHE[key]


def _same_driver(a: Scenario, b: Scenario) -> bool:
    if a.duration != b.duration:
        return False
    dt = 1e-3
    return bool(np.allclose(a.driver_inputs(dt), b.driver_inputs(dt), rtol=0.0, atol=1e-9))


def check_separation(scenarios: Iterable[Scenario], *, seeds: Iterable[int] = (),
                     validation: Sequence[Scenario] | Mapping[str, Scenario] | None = None,
                     model_factory: ModelFactory | None = None) -> None:
    """Refuse training scenarios that touch validation: its seeds or its driver inputs.

    Parameters
    ----------
    scenarios : iterable of Scenario
        Training scenarios; the seed in each description (:func:`scenario_seed`) is checked.
    seeds : iterable of int, default=()
        Further seeds the training data was generated from.
    validation : sequence or mapping of Scenario, or None, default=None
        Validation scenarios to compare against; None builds the bundled ones whose duration
        equals a candidate's (:data:`VALIDATION_DURATIONS`), closed loop on ``model_factory``.
    model_factory : callable or None, default=None
        For building the bundled ones (default ``VehicleModel(False)``).

    Raises
    ------
    ScenarioError
        Listing every scenario that uses a validation seed, or whose driver inputs (throttle,
        brake, steering at 1 ms, within 1e-9) equal a validation scenario's.
    """
    scenarios = list(scenarios)
    problems = [f"seed {s} is a validation seed" for s in seeds if int(s) in VALIDATION_SEEDS]
    for sc in scenarios:
        s = scenario_seed(sc)
        if s is not None and s in VALIDATION_SEEDS:
            problems.append(f"scenario {sc.name!r} was generated from validation seed {s}")
    if validation is None:
        factory = model_factory or _default_factory
        durations = {float(sc.duration) for sc in scenarios}
        names = [n for n in list_scenarios() if VALIDATION_DURATIONS.get(n) in durations]
        refs = {n: _validation(n, factory) for n in names}
    elif isinstance(validation, Mapping):
        refs = dict(validation)
    else:
        refs = {v.name: v for v in validation}
    for sc in scenarios:
        for name, ref in refs.items():
            if _same_driver(sc, ref):
                problems.append(f"scenario {sc.name!r} has the driver inputs of validation scenario {name!r}")
    if problems:
        raise ScenarioError("check_separation: training must not use validation data: " + "; ".join(problems)
                            + ". Use other seeds and scenarios for training.")
