"""`surrosim validate`: the assembled GSBM against the reference (paper 5.6), closed loop and a long free run.

Assumes a study assembled by :func:`~surrosim.pipeline.assemble.assemble_vehicle` and the bundled
reference vehicle.  The GSBM gets only each scenario's external inputs (free run, never
teacher-forced); the road reaches it fed from the reference record (``"fed"``, the paper's
Z_r) or located from its own travelled distance (``"coupled"``).  The reference runs at its own
step and is sampled on the GSBM's grid by the ratio of the two ``dt``; nothing assumes either.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._lock import writes_study
from .._safeio import atomic_write
from ..errors import DivergenceError, SurrosimError, ValidationError
from ..evaluate import (
    DEFAULT_FLOORS,
    REST_TOLERANCE,
    format_resting,
    pre_series,
    pre_summary,
    resting_check,
)
from ..gsbm import Excursion
from ..system import System
from ..vehicle import (
    PathDriver,
    RoadProfile,
    Scenario,
    SpeedDriver,
    VehicleModel,
    build_reference,
    get_scenario,
)
from ..vehicle.drivers import run_scenario
from ..vehicle.model import PAPER_OUTPUTS, simulate_scenario
from ..vehicle.plot import MAIN_PLOTS
from ..vehicle.road import ROAD_COLUMNS
from ..vehicle.scenarios import VALIDATION_SCENARIOS, VALIDATION_SEEDS, random_scenario
from .assemble import ROAD_MODES, VehicleGSBM, gsbm_initial, simulate_gsbm
from .report import write_metrics_section

__all__ = ["validate_study", "format_validation", "compare_frames", "grid_stride", "lane_change_path",
           "vehicle_rest", "FREE_RUN_SEED", "LANE_CHANGE_SPEED", "REST_SPEED", "REST_TOLERANCE", "REST_OUTPUTS"]

log = logging.getLogger(__name__)
#: Seed of the 10-minute free run: not a validation seed, not one of the training campaign's.
FREE_RUN_SEED = 600_613
#: Speed of the closed-loop lane change (m/s, 60 km/h).
LANE_CHANGE_SPEED = 60.0 / 3.6
#: Speed of the resting state (m/s, 25 km/h): cruising straight on a flat road, throttle held.
REST_SPEED = 25.0 / 3.6
#: REST_TOLERANCE (surrosim.evaluate): a judged output has returned to rest when it ends within
#: this fraction of its PRE floor of the reference's resting value (bounce 0.5 mm, pitch and roll
#: 0.5 mrad, speed 0.25 m/s).
#: Outputs the resting check judges: the paper's but the speed, which at held throttle returns
#: over tens of seconds in the reference too (from 2 m/s above rest it upshifts and is still
#: 1.9 m/s above after 10 s), so its end says nothing about a spurious resting state.
REST_OUTPUTS = ("lateral_acceleration", "yaw_rate", "bounce", "roll", "pitch")
_REST_SETTLE = 20.0   # s: the speed driver finds the cruise throttle, then the reference settles with it held
_WHEEL = ("_fl", "_fr", "_rl", "_rr")
Progress = Callable[[int, int, str], None]


# ------------------------------------------------------------------------------ helpers
def grid_stride(dt_model: float, dt_reference: float) -> int:
    """Reference rows per model step, ``round(dt_model / dt_reference)``; the grids must align.

    Raises
    ------
    ValidationError
        If the model's step is not a whole multiple of the reference's (within 1e-6 relative).
    """
    k = int(round(float(dt_model) / float(dt_reference)))
    if k < 1 or abs(k * dt_reference - dt_model) > 1e-6 * dt_model:
        raise ValidationError(f"grid_stride: the model's dt = {dt_model:g} s is not a whole multiple of the "
                              f"reference's dt = {dt_reference:g} s; their time grids do not align.")
    return k


def _check_acceptance(acceptance: Sequence[float]) -> tuple[float, float]:
    a = tuple(float(v) for v in acceptance)
    if len(a) != 2 or not all(math.isfinite(v) and v >= 0 for v in a):
        raise ValidationError(f"validate_study: acceptance = {acceptance!r}, expected (max_abs_pre, mean_abs_pre) "
                              f"in %, two finite numbers >= 0 (paper: (20, 10)).")
    return a  # type: ignore[return-value]


def compare_frames(reference: Any, model: Any, outputs: Sequence[str], *, acceptance: Sequence[float] = (20.0, 10.0),
                   floors: Mapping[str, float] | None = None) -> dict[str, Any]:
    """|PRE| (eq. 1) of ``model`` against ``reference``, two frames on one time grid, first rows aligned.

    Parameters
    ----------
    reference, model : DataFrame
        Columns ``outputs``; the shorter length is compared.
    outputs : sequence of str
    acceptance : (float, float), default=(20.0, 10.0)
        Largest max |PRE| and mean |PRE| (%) an accepted output may have (paper 5.6).
    floors : mapping or None, default=None
        Denominator floors on top of :data:`~surrosim.evaluate.DEFAULT_FLOORS`.

    Returns
    -------
    dict
        ``outputs`` (PreSummary dicts), ``accepted`` (every output), ``worst_max_abs_pre``,
        ``worst_mean_abs_pre``, ``steps``; and, not JSON, ``series``: PRE (%) of shape (steps, n_outputs).
    """
    mx, mean = _check_acceptance(acceptance)
    n = min(len(reference), len(model))
    y = reference[list(outputs)].to_numpy(dtype=float)[:n]
    yh = model[list(outputs)].to_numpy(dtype=float)[:n]
    rows = [p.to_dict() for p in pre_summary(y, yh, outputs, floors=floors, max_bound=mx, mean_bound=mean)]
    fl = np.array([r["floor"] for r in rows])
    with np.errstate(invalid="ignore"):
        series = pre_series(y, yh, fl)
    return {"outputs": rows, "accepted": all(r["accepted"] for r in rows),
            "worst_max_abs_pre": max(r["max_abs_pre"] for r in rows),
            "worst_mean_abs_pre": max(r["mean_abs_pre"] for r in rows), "steps": n, "series": series}


def _public(d: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in d.items() if k != "series"}


def _port_ranges(system: System) -> dict[str, tuple[float, float]]:
    return {p.name: p.range for s in system.subsystems for p in s.outputs if p.range is not None}


def _bound(column: str, ranges: Mapping[str, tuple[float, float]], duration: float) -> tuple[float, float] | None:
    if column in ranges:
        return ranges[column]
    for w in _WHEEL:
        if column.endswith(w) and column[: -len(w)] in ranges:
            return ranges[column[: -len(w)]]
    if column == "travelled_distance":  # documented bound: the speed range held for the whole run
        lo, hi = ranges["longitudinal_velocity"]
        return (min(lo, 0.0) * duration, hi * duration)
    return None


# ------------------------------------------------------------------------------- figures
def _plot(path: Path, title: str, ref: Any, runs: Mapping[str, Any], cmp: Mapping[str, dict[str, Any]],
          outputs: Sequence[str]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {c: (lab, sc) for c, lab, sc in MAIN_PLOTS}
    fig, axes = plt.subplots(len(outputs), 2, figsize=(12, 2.1 * len(outputs) + 0.8), sharex=True, squeeze=False)
    for i, c in enumerate(outputs):
        lab, scale = labels.get(c, (c, 1.0))
        ax, ex = axes[i]
        ax.plot(ref["time"], ref[c] * scale, lw=1.4, color="k", label="reference")
        for (mode, df), ls in zip(runs.items(), ("--", ":"), strict=False):
            p = cmp[mode]
            n = p["steps"]
            ax.plot(df["time"][:n], df[c][:n] * scale, lw=1.1, ls=ls, label=f"GSBM ({mode})")
            s = cmp[mode]["outputs"][i]
            ex.plot(df["time"][:n], p["series"][:, i], lw=1.0, ls=ls,
                    label=f"{mode}: mean {s['mean_abs_pre']:.3g} %, max {s['max_abs_pre']:.3g} %")
        ax.set_ylabel(lab, fontsize=8)
        ex.set_ylabel(f"PRE {c} (%)", fontsize=8)
        ex.legend(fontsize=7, loc="upper right")
        for a in (ax, ex):
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    for a in axes[-1]:
        a.set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    out = atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=90))
    plt.close(fig)
    return out


def _plot_lane(path: Path, px: np.ndarray, py: np.ndarray, runs: Mapping[str, Any]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6))
    a.plot(px, py, color="0.6", lw=4, alpha=0.5, label="path")
    for name, r in runs.items():
        a.plot(r.output("x"), r.output("y"), lw=1.2, label=name)
        b.plot(r.time, np.degrees(r.inputs[:, 2]), lw=1.2, label=name)
    xmax = max(float(np.nanmax(r.output("x"))) for r in runs.values())
    a.set_xlim(0.0, xmax if math.isfinite(xmax) else px[-1])
    a.set(xlabel="x (m)", ylabel="y (m)", title="lane change, path-following driver")
    b.set(xlabel="time (s)", ylabel="steering-wheel angle (deg)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=90))
    plt.close(fig)
    return out


# ------------------------------------------------------------------------- lane change
def lane_change_path(*, offset: float = 3.5, start: float = 40.0, length: float = 50.0,
                     total: float = 400.0) -> tuple[np.ndarray, np.ndarray]:
    """A single lane change: straight, a cosine-blended lateral shift of ``offset`` m over ``length`` m, straight."""
    x = np.arange(0.0, total + 0.25, 0.5)
    w = np.clip((x - start) / length, 0.0, 1.0)
    return x, offset * 0.5 * (1.0 - np.cos(np.pi * w))


def _path_offset(px: np.ndarray, py: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Signed distance (m, positive left) of each point from the polyline."""
    out = np.full(x.shape, np.nan)
    dx, dy = np.diff(px), np.diff(py)
    l2 = dx * dx + dy * dy
    for s in range(0, x.size, 2000):
        X, Y = x[s:s + 2000, None], y[s:s + 2000, None]
        w = np.clip(((X - px[:-1]) * dx + (Y - py[:-1]) * dy) / l2, 0.0, 1.0)
        ex, ey = X - (px[:-1] + w * dx), Y - (py[:-1] + w * dy)
        d2 = np.where(np.isfinite(ex * ey), ex * ex + ey * ey, np.inf)
        j = np.argmin(d2, axis=1)
        r = np.arange(j.size)
        side = np.sign(dx[j] * ey[r, j] - dy[j] * ex[r, j])
        out[s:s + 2000] = np.where(np.isfinite(d2[r, j]), side * np.sqrt(d2[r, j]), np.nan)
    return out


class _Positioned:
    """A coupled-road VehicleGSBM with ground-frame ``x``, ``y``, ``heading`` integrated from its outputs.

    PathDriver needs the pose, which the GSBM does not produce: ``heading' = yaw_rate``,
    ``x' = v_x cos psi - v_y sin psi``, ``y' = v_x sin psi + v_y cos psi`` (explicit Euler at
    the GSBM's dt; the pose returned with a step is the one at the step's start, like every output).
    """

    def __init__(self, model: VehicleGSBM):
        need = [c for c in ("longitudinal_velocity", "lateral_velocity", "yaw_rate") if c not in model.output_names]
        if need:
            raise ValidationError(f"validate_study: the lane change needs GSBM outputs {need} to locate the vehicle.")
        self.model, self.dt, self.input_names = model, model.dt, model.input_names
        self.output_names = tuple(model.output_names) + ("x", "y", "heading")
        self._i = [model.output_names.index(c) for c in ("longitudinal_velocity", "lateral_velocity", "yaw_rate")]
        self._pose = np.zeros(3)

    def reset(self, u0: Any = None, *, initial_speed: float | None = None) -> None:
        self.model.reset(u0, initial_speed=initial_speed)
        self._pose[:] = 0.0

    def step(self, u: Any) -> np.ndarray:
        y = self.model.step(u)[0]
        out = np.concatenate([y, self._pose])
        vx, vy, r = (float(y[i]) for i in self._i)
        x, yy, psi = self._pose
        c, s = math.cos(psi), math.sin(psi)
        self._pose[:] = (x + self.dt * (vx * c - vy * s), yy + self.dt * (vx * s + vy * c), psi + self.dt * r)
        return out[None, :]


def _lane_change(study: Path, ref_sys: System, out_dir: Path | None) -> dict[str, Any]:
    px, py = lane_change_path()
    v = LANE_CHANGE_SPEED
    sc = Scenario(name="lane-change", duration=8.0, time=np.array([0.0]), throttle=np.array([0.0]),
                  brake_torque=np.array([0.0]), steering_wheel_angle_deg=np.array([0.0]), road=RoadProfile.flat(),
                  initial_speed=v, description="3.5 m single lane change over 50 m at 60 km/h, pure-pursuit driver")
    models = {"reference": VehicleModel(sc.road, system=ref_sys, initial_speed=v),
              "GSBM": _Positioned(VehicleGSBM(study, road=sc.road, initial_speed=v))}
    runs, out = {}, {"scenario": sc.description, "speed": v, "models": {}}
    for name, m in models.items():
        try:
            r = run_scenario(m, sc, [SpeedDriver(v), PathDriver(px, py)])
        except (SurrosimError, ArithmeticError) as exc:  # a diverging model can leave the scenario's ranges
            out["models"][name] = {"failed": str(exc)}
            continue
        runs[name] = r
        d = _path_offset(px, py, r.output("x"), r.output("y"))
        ok = np.isfinite(d)
        out["models"][name] = {"dt": float(m.dt), "max_abs_deviation": float(np.max(np.abs(d))) if ok.all() else None,
                               "rms_deviation": float(np.sqrt(np.mean(d * d))) if ok.all() else None,
                               "max_abs_steering_deg": float(np.degrees(np.max(np.abs(r.inputs[:, 2])))),
                               "finite": bool(ok.all())}
    if len(runs) == 2:  # the two paths against each other, at equal x
        rx, ry = runs["reference"].output("x"), runs["reference"].output("y")
        gx, gy = runs["GSBM"].output("x"), runs["GSBM"].output("y")
        if np.all(np.isfinite(gx)) and np.all(np.isfinite(gy)) and np.all(np.diff(rx) > 0):
            lo, hi = max(rx[0], gx.min()), min(rx[-1], gx.max())
            sel = (gx >= lo) & (gx <= hi)
            dy = gy[sel] - np.interp(gx[sel], rx, ry)
            out["path_difference"] = {"max_abs": float(np.max(np.abs(dy))), "rms": float(np.sqrt(np.mean(dy * dy)))}
    if out_dir is not None and runs:
        out["figure"] = str(_plot_lane(out_dir / "validation" / "lane-change.png", px, py, runs))
    return out


# ------------------------------------------------------------------------------ free run
def _free_run(study: Path, ref_sys: System, seconds: float, seed: int, outputs: Sequence[str],
              acceptance: tuple[float, float], floors: Mapping[str, float] | None) -> dict[str, Any]:
    if seed in VALIDATION_SEEDS:
        raise ValidationError(f"validate_study: free_run_seed = {seed} is a validation seed; choose another.")
    sc = random_scenario(seed, model_factory=lambda: VehicleModel(False, system=ref_sys), duration=seconds,
                         name=f"free-run-{seed}")
    ranges = _port_ranges(ref_sys)
    entry: dict[str, Any] = {"scenario": sc.name, "duration": seconds, "seed": seed, "modes": {}}
    ref, coarse, runs = _run_pair(study, sc, ref_sys, outputs, check_finite=False)
    for mode, df in runs.items():
        cols = [c for c in df.columns if c != "time"]
        per = {}
        for c in cols:
            a = df[c].to_numpy(dtype=float)
            fin = bool(np.all(np.isfinite(a)))
            b = _bound(c, ranges, seconds)
            lo, hi = (float(np.nanmin(a)), float(np.nanmax(a))) if np.any(np.isfinite(a)) else (math.nan, math.nan)
            within = fin and (b is None or (b[0] <= lo and hi <= b[1]))
            per[c] = {"min": lo if fin else None, "max": hi if fin else None,
                      "max_abs": float(np.nanmax(np.abs(a))) if fin else None,
                      "bound": list(b) if b is not None else None, "finite": fin, "within": bool(within)}
        cmp = compare_frames(coarse, df, outputs, acceptance=acceptance, floors=floors)
        entry["modes"][mode] = {"bounded": all(p["within"] for p in per.values()), "outputs": per, "pre": _public(cmp)}
    entry["bounded"] = all(m["bounded"] for m in entry["modes"].values())
    return entry


# ------------------------------------------------------------------------ resting state
def vehicle_rest(ref_sys: System, speed: float = REST_SPEED, seconds: float = 10.0) -> dict[str, Any]:
    """The reference vehicle's resting state: cruising straight on a flat road with its inputs held.

    :class:`~surrosim.vehicle.SpeedDriver` holds ``speed`` for 20 s (the cruise throttle),
    then the reference runs 20 s with those inputs held (settled) and ``seconds`` more.

    Returns
    -------
    dict
        ``inputs`` (external column -> value, driver and road columns), ``row`` (the settled
        reference frame row: signals and ``state.*``), ``end`` (the row ``seconds`` later: the
        resting values) and ``speed``.
    """
    sc = Scenario(name="rest", duration=_REST_SETTLE, time=np.array([0.0]), throttle=np.array([0.0]),
                  brake_torque=np.array([0.0]), steering_wheel_angle_deg=np.array([0.0]), road=RoadProfile.flat(),
                  initial_speed=speed, description=f"cruise at {speed:g} m/s on a flat straight road")
    driven = run_scenario(VehicleModel(sc.road, system=ref_sys, initial_speed=speed), sc, [SpeedDriver(speed)])
    m = VehicleModel(sc.road, system=ref_sys, initial_speed=speed)
    settle = int(round(_REST_SETTLE / m.dt))
    frame = m.simulate(np.tile(driven.inputs[-1], (settle + int(round(seconds / m.dt)), 1))).to_frame(states=True)
    row = frame.iloc[settle]
    inputs = {c: float(row[c]) for c in tuple(m.input_names) + ROAD_COLUMNS}
    return {"inputs": inputs, "row": row, "end": frame.iloc[-1], "speed": float(speed)}


def _resting(study: Path, ref_sys: System, outputs: Sequence[str], floors: Mapping[str, float] | None,
             seconds: float, seed: int) -> dict[str, Any]:
    """:func:`~surrosim.evaluate.resting_check` of the study's GSBM at the vehicle's resting state."""
    g = VehicleGSBM(study, road_mode="fed").gsbm
    rest = vehicle_rest(ref_sys, seconds=seconds)
    fl = {**DEFAULT_FLOORS, **(floors or {})}
    missing = [c for c in outputs if not fl.get(c)]
    if missing:
        raise ValidationError(f"validate_study: outputs {missing} have no PRE floor, which sets their resting "
                              f"tolerance; give floors for them.")
    u = np.array([rest["inputs"][c] for c in g.input_names])
    res = resting_check(g, u, gsbm_initial(g, rest["row"]), {c: float(rest["end"][c]) for c in outputs},
                        tolerance={c: REST_TOLERANCE * float(fl[c]) for c in outputs}, seconds=seconds, seed=seed)
    out = res.to_dict()
    out.update({"speed": rest["speed"], "inputs": rest["inputs"],
                "reference_drift": {c: float(rest["end"][c] - rest["row"][c]) for c in outputs}})
    return out


# --------------------------------------------------------------------------- scenarios
def _run_pair(study: Path, sc: Scenario, ref_sys: System, outputs: Sequence[str], *,
              check_finite: bool = True) -> tuple[Any, Any, dict[str, Any]]:
    """Reference at its dt, the reference on the GSBM's grid, and the GSBM in both road modes.

    ``check_finite`` as :func:`simulate_gsbm`: a validation scenario whose GSBM run goes
    non-finite stops the validation (DivergenceError); the long free run, whose purpose is to
    report whether the GSBM stays finite and bounded, passes False and records it.
    """
    ref = simulate_scenario(sc, system=ref_sys, columns=tuple(outputs) + ROAD_COLUMNS)
    runs: dict[str, Any] = {}
    for mode in ROAD_MODES:
        m = VehicleGSBM(study, road=sc.road if mode == "coupled" else None, road_mode=mode,
                        initial_speed=sc.initial_speed)
        bad = [c for c in outputs if c not in m.output_names]
        if bad:
            raise ValidationError(f"validate_study: outputs {bad} are not produced by the GSBM of {str(study)!r} "
                                  f"(it gives {list(m.output_names)}).")
        k = grid_stride(m.dt, float(ref_sys.dt))
        coarse = ref.iloc[::k].reset_index(drop=True)
        T = sc.driver_inputs(m.dt).shape[0]
        road = None
        if mode == "fed":
            road = coarse[list(ROAD_COLUMNS)].to_numpy()[:T]
            if road.shape[0] < T:
                road = np.vstack([road, np.repeat(road[-1:], T - road.shape[0], axis=0)])
        runs[mode] = simulate_gsbm(m, sc, road_mode=mode, road_inputs=road, check_finite=check_finite)
    return ref, coarse, runs


@writes_study("validate", out="out_dir")
def validate_study(study_dir: str | Path, scenario_files: Sequence[str | Path] = (), *, out_dir: str | Path | None = None,
                   acceptance: Sequence[float] = (20.0, 10.0), figures: bool = True,
                   scenarios: Sequence[str] = VALIDATION_SCENARIOS, outputs: Sequence[str] = PAPER_OUTPUTS,
                   floors: Mapping[str, float] | None = None, lane_change: bool = True,
                   free_run_seconds: float = 600.0, free_run_seed: int = FREE_RUN_SEED,
                   resting_seconds: float = 10.0, resting_outputs: Sequence[str] = REST_OUTPUTS,
                   progress: Progress | None = None) -> dict[str, Any]:
    """Validate the study's GSBM against the reference: PRE per scenario and road mode, closed loop, free run.

    Parameters
    ----------
    study_dir : path-like
        An assembled study (``models/gsbm.npz``; assembled here if absent).
    scenario_files : sequence of path-like, default=()
        Scenario files validated after the bundled ``scenarios``.
    out_dir : path-like or None, default=None
        Where ``validation/<scenario>.png`` and the ``validation`` section of ``metrics.json``
        go (default: the study).
    acceptance : (float, float), default=(20.0, 10.0)
        Largest max |PRE| and mean |PRE| (%) per output (paper 5.6).
    figures : bool, default=True
        Write the figures (GSBM against reference and the PRE series, paper Figures 9-20).
    scenarios : sequence of str, default=VALIDATION_SCENARIOS
        Bundled scenarios (paper 5.6 and the held-out ``random-38s``).
    outputs : sequence of str, default=PAPER_OUTPUTS
        Compared columns (the paper's six).
    floors : mapping or None, default=None
        PRE denominator floors on top of :data:`~surrosim.evaluate.DEFAULT_FLOORS`.
    lane_change : bool, default=True
        Run the closed-loop lane change (PathDriver and SpeedDriver on each model).
    free_run_seconds : float, default=600.0
        Length of the free run on a random scenario (``random_scenario(free_run_seed)``); 0 skips it.
    free_run_seed : int, default=FREE_RUN_SEED
        Never a validation seed.
    resting_seconds : float, default=10.0
        Length of each run of the resting-state check (0 skips it): the GSBM from 8 seeded
        states around the reference's resting state (cruising at :data:`REST_SPEED` on a flat
        straight road; carried states moved by up to 5 % of their training range), inputs
        held; each judged output must end within :data:`REST_TOLERANCE` of its PRE floor of
        the reference's resting value.
    resting_outputs : sequence of str, default=REST_OUTPUTS
        Outputs the resting check judges (not the speed: see :data:`REST_OUTPUTS`).

    Returns
    -------
    dict
        JSON-able: ``dt`` (GSBM and reference), ``acceptance``, ``floors``, ``outputs``,
        ``scenarios`` ``{name: {"description", "duration", "modes": {"coupled"|"fed":
        {"outputs": [PreSummary dicts], "accepted", "worst_max_abs_pre", "worst_mean_abs_pre",
        "steps", "outside_envelope"}}, "figure"}}`` (a scenario whose GSBM run went non-finite has no
        modes and ``"diverged"``: the message), ``diverged`` (those scenarios' names),
        ``accepted`` (every scenario in both modes, none diverged), ``lane_change``
        (per model max/RMS lateral path deviation in m, the paths' difference at equal x) and
        ``free_run`` (per mode: per output min, max, max |value|, bound, finite, within; PRE)
        and ``resting`` (:meth:`~surrosim.evaluate.RestingCheck.to_dict` with the resting
        ``speed``, ``inputs`` and the reference's own ``reference_drift`` over the run).
        ``accepted`` also needs ``resting["passed"]`` (``scenarios_accepted`` is the PRE part alone).

    Notes
    -----
    PRE is eq. 1 with the floors of :mod:`surrosim.evaluate` on the GSBM's time grid: the
    reference (its own dt) is sampled every ``round(dt_gsbm / dt_ref)`` rows.  Output bounds
    of the free run are the reference's port ranges (per-wheel columns: their port's);
    ``travelled_distance`` is bounded by the speed range times the duration.
    """
    study = Path(study_dir)
    acc = _check_acceptance(acceptance)
    out = Path(out_dir) if out_dir is not None else study
    ref_sys = build_reference()
    g = VehicleGSBM(study, road_mode="fed")
    names: list[tuple[str, Any]] = [(s, s) for s in scenarios] + [(str(f), f) for f in scenario_files]
    total = len(names) + int(lane_change) + int(free_run_seconds > 0) + int(resting_seconds > 0)
    result: dict[str, Any] = {"study": str(study), "dt": {"gsbm": g.dt, "reference": float(ref_sys.dt)},
                              "acceptance": {"max_abs_pre": acc[0], "mean_abs_pre": acc[1]},
                              "floors": {c: float({**DEFAULT_FLOORS, **(floors or {})}.get(c, 0.0)) for c in outputs},
                              "outputs": list(outputs), "scenarios": {}}
    for i, (label, src) in enumerate(names):
        if progress:
            progress(i, total, f"validate {label}")
        sc = get_scenario(src, system=ref_sys)
        key = sc.name if sc.name not in result["scenarios"] else f"{sc.name} ({Path(str(src)).name})"
        try:
            ref, coarse, runs = _run_pair(study, sc, ref_sys, outputs)
        except DivergenceError as exc:   # recorded, not accepted; the other scenarios still run
            log.warning("validate %s: %s", key, exc)
            result["scenarios"][key] = {"description": sc.description, "duration": float(sc.duration), "modes": {},
                                        "figure": None, "diverged": str(exc)}
            continue
        cmp = {mode: compare_frames(coarse, df, outputs, acceptance=acc, floors=floors) for mode, df in runs.items()}
        entry = {"description": sc.description, "duration": float(sc.duration),
                 "modes": {mode: {**_public(c), "outside_envelope": [e.to_dict() for e in runs[mode].attrs.get("outside_envelope", [])]}
                           for mode, c in cmp.items()}, "figure": None}
        if figures:
            entry["figure"] = str(_plot(out / "validation" / f"{_file_name(key)}.png",
                                        f"{key}: GSBM (dt = {g.dt * 1e3:g} ms) against the reference", ref, runs, cmp,
                                        outputs))
        result["scenarios"][key] = entry
        log.info("validate %s: worst max |PRE| coupled %.3g %%, fed %.3g %%.", key,
                 cmp["coupled"]["worst_max_abs_pre"], cmp["fed"]["worst_max_abs_pre"])
    result["diverged"] = [k for k, e in result["scenarios"].items() if e.get("diverged")]
    result["accepted"] = not result["diverged"] and all(m["accepted"] for e in result["scenarios"].values()
                                                        for m in e["modes"].values())
    result["scenarios_accepted"] = result["accepted"]
    done = len(names)
    if resting_seconds > 0:
        if progress:
            progress(done, total, "resting state")
        result["resting"] = _resting(study, ref_sys, resting_outputs, floors, float(resting_seconds), seed=0)
        result["accepted"] = result["accepted"] and result["resting"]["passed"]
        done += 1
    if lane_change:
        if progress:
            progress(done, total, "closed-loop lane change")
        result["lane_change"] = _lane_change(study, ref_sys, out if figures else None)
        done += 1
    if free_run_seconds > 0:
        if progress:
            progress(done, total, f"free run of {free_run_seconds:g} s")
        result["free_run"] = _free_run(study, ref_sys, float(free_run_seconds), int(free_run_seed), outputs, acc, floors)
    write_metrics_section(out, "validation", result)
    if progress:
        progress(total, total, "done")
    return result


def _file_name(key: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in key)


def format_validation(result: Mapping[str, Any]) -> str:
    """The validation as text: one line per scenario, road mode and output; closed loop; free run."""
    a = result["acceptance"]
    lines = [f"GSBM dt = {result['dt']['gsbm'] * 1e3:g} ms, reference dt = {result['dt']['reference'] * 1e3:g} ms; "
             f"accepted if max |PRE| <= {a['max_abs_pre']:g} % and mean |PRE| <= {a['mean_abs_pre']:g} %",
             f"{'scenario':<18} {'mode':<8} {'output':<22} {'mean|PRE|%':>11} {'max|PRE|%':>10}  ok"]
    for name, e in result["scenarios"].items():
        for mode, m in e["modes"].items():
            for p in m["outputs"]:
                lines.append(f"{name:<18} {mode:<8} {p['output']:<22} {p['mean_abs_pre']:>11.3g} "
                             f"{p['max_abs_pre']:>10.3g}  {'yes' if p['accepted'] else 'no'}")
    for name, e in result["scenarios"].items():
        if e.get("diverged"):
            lines.append(f"{name:<18} DIVERGED: {e['diverged']}")
        for mode, m in e["modes"].items():
            for x in m.get("outside_envelope", []):
                lines.append(f"warning: {name} {mode}: {Excursion(**x).describe(result['dt']['gsbm'])}")
    rest = result.get("resting")
    if rest:
        lines.append(format_resting(rest) + f" at {rest['speed']:.3g} m/s")
    lines.append(f"all accepted: {'yes' if result['accepted'] else 'no'}")
    lc = result.get("lane_change")
    if lc:
        lines.append("lane change (closed loop): " + "; ".join(
            f"{k}: failed ({v['failed']})" if "failed" in v else
            f"{k}: max |deviation| {_fmt(v['max_abs_deviation'])} m, RMS {_fmt(v['rms_deviation'])} m"
            for k, v in lc["models"].items()))
        if "path_difference" in lc:
            d = lc["path_difference"]
            lines.append(f"  GSBM path - reference path at equal x: max {d['max_abs']:.3g} m, RMS {d['rms']:.3g} m")
    fr = result.get("free_run")
    if fr:
        for mode, m in fr["modes"].items():
            c, u = max(((c, _usage(p)) for c, p in m["outputs"].items()), key=lambda cu: cu[1])
            bad = [c for c, p in m["outputs"].items() if not p["within"]]
            lines.append(f"free run {fr['duration']:g} s ({mode}): {'bounded' if m['bounded'] else 'NOT bounded'}"
                         f"{' (out of range: ' + ', '.join(bad) + ')' if bad else ''}; worst max |PRE| "
                         f"{m['pre']['worst_max_abs_pre']:.3g} %; furthest towards its bound: {c}, {u:.3g} x the bound "
                         f"(max |value| {_fmt(m['outputs'][c]['max_abs'])})")
    return "\n".join(lines)


def _usage(p: Mapping[str, Any]) -> float:
    """How far an output went towards its bound: max(max / high, min / low) over the bound's signed ends."""
    if not p["finite"]:
        return math.inf
    b = p["bound"]
    if b is None:
        return 0.0
    return max(p["max"] / b[1] if b[1] > 0 else 0.0, p["min"] / b[0] if b[0] < 0 else 0.0)


def _fmt(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3g}"
