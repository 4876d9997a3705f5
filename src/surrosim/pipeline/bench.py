"""The vehicle's benchmarks behind `surrosim bench`: the reference alone, and the timing study of a built GSBM.

:func:`bench_reference` (`surrosim bench --model reference`) times the reference on the
bundled scenarios.  :func:`bench_study` (`surrosim bench STUDY`) is the timing study (paper
5.7, Figure 21) of the reference and the GSBM in one run.  Both time through
:func:`surrosim.evaluate.bench_steps` and :func:`surrosim.evaluate.bench_batch`.

Each model is timed single-vehicle, one ``step`` call per step after an untimed warm-up
(:func:`surrosim.evaluate.bench_steps`), on every scenario.  Steps of different length are
compared per simulated millisecond.  The honest competitor is the reference itself run at
coarser steps and looser loop tolerances, with its own PRE against the 1 ms reference: the
GSBM must beat the fastest reference configuration that is at least as accurate.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._cpus import default_workers
from .._lock import writes_study
from .._safeio import atomic_write
from ..errors import SurrosimError, ValidationError
from ..evaluate import BATCH_SIZES, StepTiming, batch_scaling, bench_batch, bench_steps, startups
from ..gsbm import GSBM
from ..system import System
from ..vehicle import VehicleModel, build_reference, get_scenario, list_scenarios
from ..vehicle.model import DEFAULT_SOLVER, PAPER_OUTPUTS, simulate_scenario
from ..vehicle.road import ROAD_COLUMNS
from ..vehicle.scenarios import VALIDATION_SCENARIOS
from .assemble import VehicleGSBM, simulate_gsbm
from .report import write_metrics_section
from .validate import compare_frames, grid_stride

__all__ = ["bench_reference", "bench_study", "format_bench", "plot_timing", "BUDGET_US", "LOOSE_TOLERANCES",
           "TIMING_FIGURE"]

log = logging.getLogger(__name__)
#: Real-time budget of one step in a 1 kHz loop (µs).
BUDGET_US = 1000.0
#: Looser fixed-point (rtol, atol) pairs tried on the reference (default rtol 1e-8, atol 1e-6).
LOOSE_TOLERANCES = ((1e-5, 1e-4), (1e-3, 1e-2))
#: The timing figure, inside the output folder.
TIMING_FIGURE = Path("figures") / "timing.png"
_UNITS = {
    "median_us, p99_us, max_us": "compute time of one step() call of that model, at its own dt",
    "per_ms_median_us, per_ms_p99_us": "per-step time / (dt / 1 ms): compute per simulated millisecond",
    "speedup": "reference per_ms_median_us / GSBM per_ms_median_us (speedup_p99: the p99 values)",
    "speedup_per_step": "reference median_us / GSBM median_us, step against step",
    "top-level speedup": "the smallest per-scenario speedup (worst case); beats_competitor: on every scenario",
    "gsbm": "the drop-in VehicleGSBM.step (coupled road: locates itself, integrates its distance)",
    "gsbm_core": "the bare cascade GSBM.step with the road fed: its one compiled call plus the protocol's checks",
    "note": ("Times are µs of one step() call; per simulated ms divides by dt in ms, so models with different "
             "steps compare honestly. The competitor is the fastest reference configuration (step, tolerance) "
             "whose worst max and mean |PRE| over the six outputs are no larger than the GSBM's."),
}
Progress = Callable[[int, int, str], None]


def _time_reference(sc: Any, system: System, *, label: str, runs: int, samples: int | None) -> StepTiming:
    """``bench_steps`` of the single-vehicle reference ``system`` on scenario ``sc``, at the system's step."""
    m = VehicleModel(sc.road, system=system, initial_speed=sc.initial_speed)
    return bench_steps(m, sc.driver_inputs(float(system.dt)), label=label, runs=runs, samples=samples)


def _reference_batch(sc: Any, system: System, n: int) -> dict[str, Any]:
    """``bench_batch`` of ``n`` reference vehicles on scenario ``sc``."""
    return bench_batch(lambda k: VehicleModel(sc.road, n=k, system=system, initial_speed=sc.initial_speed),
                       sc.driver_inputs(float(system.dt)), n=n)


def bench_reference(scenarios: Sequence[str] | None = None, *, runs: int = 4, samples: int | None = 1000,
                    batch: int = 64, progress: Progress | None = None) -> dict[str, Any]:
    """Time the single-vehicle reference step on each scenario, and its batch throughput.

    Parameters
    ----------
    scenarios : sequence of str or None, default=None
        Bundled names or scenario files (default: every bundled scenario).
    runs : int, default=4
        Runs per scenario (paper 5.7).
    samples : int or None, default=1000
        Steps timed per run, spread over the scenario (paper 5.7: 1,000); None: every step.
    batch : int, default=64
        Vehicles in the batch-throughput run (0 skips it).

    Returns
    -------
    dict
        ``{"scenarios": [StepTiming.to_dict() + {"scenario", "budget_us": 1000, "real_time": bool}],
        "batch": {...}}``; each step is one ``VehicleModel.step`` call (one compiled macro step
        plus the protocol's copy of its outputs), after an untimed warm-up.
    """
    names = list(scenarios) if scenarios is not None else list(list_scenarios())
    system = build_reference()
    rows = []
    total = len(names) + (1 if batch else 0)
    for k, name in enumerate(names):
        if progress:
            progress(k, total, f"reference on {name}")
        t = _time_reference(get_scenario(name, system=system), system, label=str(name), runs=runs, samples=samples)
        rows.append({"scenario": str(name), **t.to_dict(), "budget_us": BUDGET_US, "real_time": t.p99_us < BUDGET_US})
    out: dict[str, Any] = {"model": "reference", "scenarios": rows}
    if batch:
        if progress:
            progress(len(names), total, f"batch of {batch}")
        out["batch"] = _reference_batch(get_scenario(names[0], system=system), system, batch)
    if progress:
        progress(total, total, "done")
    return out


def _timing(t: Any, dt: float) -> dict[str, Any]:
    d = t.to_dict()
    scale = dt / 1e-3
    d.update(dt=dt, per_ms_median_us=d["median_us"] / scale, per_ms_p99_us=d["p99_us"] / scale,
             real_time=bool(d["p99_us"] < BUDGET_US))
    return d


def _configs(dt_ref: float, coarse_dts: Sequence[float], loose: Sequence[tuple[float, float]]) -> list[dict[str, Any]]:
    out = []
    for dt in (dt_ref, *coarse_dts):
        for tol in (None, *loose):
            if dt == dt_ref and tol is None:
                continue  # the baseline itself
            rtol, atol = (DEFAULT_SOLVER.rtol, DEFAULT_SOLVER.atol) if tol is None else (float(tol[0]), float(tol[1]))
            solver = dataclasses.replace(DEFAULT_SOLVER, rtol=rtol, atol=atol,
                                         on_non_convergence="raise" if tol is None else "record")
            out.append({"dt": float(dt), "rtol": rtol, "atol": atol, "solver": solver,
                        "label": f"reference dt {dt * 1e3:g} ms, rtol {rtol:g}, atol {atol:g}"})
    return out


def _fed_inputs(U: np.ndarray, road: np.ndarray) -> np.ndarray:
    """Driver inputs and the reference's road columns on the GSBM's grid (last row held to length)."""
    R = road[: U.shape[0]]
    if R.shape[0] < U.shape[0]:
        R = np.vstack([R, np.repeat(R[-1:], U.shape[0] - R.shape[0], axis=0)])
    return np.hstack([U, R])


class _Core:
    """The bare cascade (``GSBM.step``, road fed) behind ``bench_steps``: one compiled call per step."""

    def __init__(self, gsbm: GSBM, initial: dict[str, float]):
        self.gsbm, self.initial = gsbm, initial

    def reset(self, u0: Any = None) -> None:
        self.gsbm.reset(initial=self.initial)

    def step(self, u: np.ndarray) -> np.ndarray:
        return self.gsbm.step(u)


class _GSBMBatch:
    """``bench_batch``'s model protocol over the GSBM's batch path (``GSBM.simulate`` on (n, T, n_in), compiled)."""

    def __init__(self, gsbm: GSBM, n: int, initial: dict[str, float]):
        self.gsbm, self.n, self.initial = gsbm, n, initial

    def reset(self, u0: Any = None) -> None:
        """Each simulate starts fresh; nothing to reset."""

    def simulate(self, inputs: np.ndarray, *, record: bool = False) -> np.ndarray:
        U = np.asarray(inputs, dtype=np.float64)
        return self.gsbm.simulate(np.broadcast_to(U, (self.n, *U.shape)), initial=self.initial)


@writes_study("bench", out="out_dir")
def bench_study(study_dir: str | Path, *, scenarios: Sequence[str] = VALIDATION_SCENARIOS, samples: int | None = 1000,
                runs: int = 4, coarse_dts: Sequence[float] = (2e-3, 5e-3, 1e-2),
                loose_tolerances: Sequence[tuple[float, float]] = LOOSE_TOLERANCES, batch: int = 32,
                batch_sizes: Sequence[int] = BATCH_SIZES,
                out_dir: str | Path | None = None, figure: bool = True, startup: bool = True,
                progress: Progress | None = None) -> dict[str, Any]:
    """Time the reference and the study's GSBM per scenario, against the 1 ms budget and a coarsened reference.

    Parameters
    ----------
    study_dir : path-like
        An assembled study (``models/gsbm.npz``).
    scenarios : sequence of str, default=VALIDATION_SCENARIOS
        Bundled names or scenario files.
    samples : int or None, default=1000
        Steps timed per run, spread over the scenario (paper 5.7: 1,000); None times every step.
    runs : int, default=4
        Runs per scenario and model (paper 5.7: 4).
    coarse_dts : sequence of float, default=(2e-3, 5e-3, 1e-2)
        Coarser reference steps (s) of the competitor.
    loose_tolerances : sequence of (float, float), default=LOOSE_TOLERANCES
        Looser fixed-point (rtol, atol) of the competitor, at every step (1 ms included).
    batch : int, default=32
        Vehicles in the batch-throughput run of both models (0 skips it).
    out_dir : path-like or None, default=None
        Where ``figures/timing.png`` and the ``bench`` section of ``metrics.json`` go (default: the study).
    figure : bool, default=True
    batch_sizes : sequence of int, default=(1, 32, 256, 1024)
        Vehicles per batch of the GSBM's batch-throughput scaling (:func:`surrosim.evaluate.batch_scaling`;
        empty: skip); with ``batch``: 0 skips it too.
    startup : bool, default=True
        Time whole processes from launch to the first step of the study's vehicle GSBM, with
        an empty cache folder (``cold``: the step compiles) then with it (``warm``: it loads).

    Returns
    -------
    dict
        JSON-able; ``units`` says which number is which.  ``speedup``: the smallest
        per-scenario speed-up; ``beats_competitor``: on every scenario.  ``scenarios``: per scenario
        ``reference`` and ``gsbm`` (StepTiming dict plus ``dt``, ``per_ms_*_us``,
        ``real_time``: p99 of one step under 1 ms), ``gsbm_core`` (the bare cascade), ``gsbm_accuracy`` (worst max/mean |PRE|,
        coupled road), ``speedup``, ``speedup_p99``, ``speedup_per_step``, ``coarse`` (each
        reference configuration: timing, PRE against the 1 ms reference or ``failed``),
        ``competitor`` and ``speedup_vs_competitor``, ``beats_competitor``; ``batch``;
        ``startup`` (:func:`surrosim.evaluate.startups`).

    Notes
    -----
    The GSBM runs in coupled road mode (it locates itself on the road, as the reference's
    road Environment does), so both models take only the driver inputs.  A coarse reference
    configuration that does not converge or diverges is reported ``failed`` (never competes).
    """
    study = Path(study_dir)
    folder = Path(out_dir) if out_dir is not None else study
    if runs < 1 or (samples is not None and samples < 1) or batch < 0:
        raise ValidationError(f"bench_study: runs = {runs}, samples = {samples}, batch = {batch}; expected runs >= 1, "
                              f"samples >= 1 or None, batch >= 0.")
    batch_sizes = tuple(batch_sizes)
    if any(isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1 for k in batch_sizes):
        raise ValidationError(f"bench_study: batch_sizes = {list(batch_sizes)!r}, expected whole numbers >= 1 "
                              f"(vehicles per batch; empty: no scaling run).")
    names = list(scenarios)
    if not names:
        raise ValidationError("bench_study: scenarios is empty; give at least one bundled name or scenario file.")
    ref_sys = build_reference()
    dt_ref = float(ref_sys.dt)
    configs = _configs(dt_ref, coarse_dts, loose_tolerances)
    systems = [build_reference(dt=c["dt"], solver=c["solver"]) for c in configs]
    total = len(names) + int(batch > 0)
    rows = []
    for i, name in enumerate(names):
        if progress:
            progress(i, total, f"bench {name}")
        sc = get_scenario(name, system=ref_sys)
        ref = _timing(_time_reference(sc, ref_sys, label="reference", runs=runs, samples=samples), dt_ref)
        g = VehicleGSBM(study, road=sc.road, initial_speed=sc.initial_speed)
        gs = _timing(bench_steps(g, sc.driver_inputs(g.dt), label="gsbm", runs=runs, samples=samples), g.dt)
        y_ref = simulate_scenario(sc, system=ref_sys, columns=PAPER_OUTPUTS + ROAD_COLUMNS)
        E = _fed_inputs(sc.driver_inputs(g.dt), y_ref[list(ROAD_COLUMNS)].to_numpy()[::grid_stride(g.dt, dt_ref)])
        core = _timing(bench_steps(_Core(g.gsbm, g.reference_initial()), E, label="gsbm core", runs=runs,
                                   samples=samples), g.dt)
        acc = compare_frames(y_ref.iloc[::grid_stride(g.dt, dt_ref)].reset_index(drop=True),
                             simulate_gsbm(g, sc, road_mode="coupled"), PAPER_OUTPUTS)
        gacc = {"worst_max_abs_pre": acc["worst_max_abs_pre"], "worst_mean_abs_pre": acc["worst_mean_abs_pre"]}
        coarse = []
        for c, s in zip(configs, systems, strict=True):
            entry = {k: c[k] for k in ("label", "dt", "rtol", "atol")}
            try:
                y = simulate_scenario(sc, system=s, columns=PAPER_OUTPUTS)
                p = compare_frames(y_ref.iloc[::grid_stride(c["dt"], dt_ref)].reset_index(drop=True), y, PAPER_OUTPUTS)
                if not all(np.isfinite([p["worst_max_abs_pre"], p["worst_mean_abs_pre"]])):
                    raise ArithmeticError("non-finite outputs")
                entry.update(_timing(_time_reference(sc, s, label=c["label"], runs=runs, samples=samples), c["dt"]),
                             pre=[{k: v for k, v in o.items() if k != "accepted"} for o in p["outputs"]],
                             worst_max_abs_pre=p["worst_max_abs_pre"], worst_mean_abs_pre=p["worst_mean_abs_pre"])
            except (SurrosimError, ArithmeticError) as exc:
                entry["failed"] = f"{type(exc).__name__}: {str(exc)[:200]}"
            coarse.append(entry)
        pool = [{"label": f"reference dt {dt_ref * 1e3:g} ms (baseline)", "per_ms_median_us": ref["per_ms_median_us"],
                 "worst_max_abs_pre": 0.0, "worst_mean_abs_pre": 0.0}] + [e for e in coarse if "failed" not in e]
        fair = [e for e in pool if e["worst_max_abs_pre"] <= gacc["worst_max_abs_pre"]
                and e["worst_mean_abs_pre"] <= gacc["worst_mean_abs_pre"]]
        comp = min(fair, key=lambda e: e["per_ms_median_us"])
        row = {"scenario": sc.name, "source": str(name), "reference": ref, "gsbm": gs, "gsbm_core": core, "gsbm_accuracy": gacc,
               "speedup": ref["per_ms_median_us"] / gs["per_ms_median_us"],
               "speedup_p99": ref["per_ms_p99_us"] / gs["per_ms_p99_us"],
               "speedup_per_step": ref["median_us"] / gs["median_us"], "coarse": coarse,
               "competitor": {k: comp[k] for k in ("label", "per_ms_median_us", "worst_max_abs_pre", "worst_mean_abs_pre")},
               "speedup_vs_competitor": comp["per_ms_median_us"] / gs["per_ms_median_us"]}
        row["beats_competitor"] = bool(row["speedup_vs_competitor"] > 1.0)
        rows.append(row)
        log.info("bench %s: reference %.1f µs/ms, GSBM %.1f µs/ms, speed-up %.3g", name, ref["per_ms_median_us"],
                 gs["per_ms_median_us"], row["speedup"])
    out: dict[str, Any] = {"study": str(study), "budget_us": BUDGET_US, "samples": samples, "runs": runs,
                           "dt": {"reference": dt_ref, "gsbm": rows[0]["gsbm"]["dt"]}, "units": _UNITS,
                           "speedup": min(r["speedup"] for r in rows),
                           "beats_competitor": all(r["beats_competitor"] for r in rows), "scenarios": rows}
    if batch:
        if progress:
            progress(len(names), total, f"batch of {batch}")
        out["batch"] = _batch(study, names[0], ref_sys, batch, batch_sizes)
    if startup:
        if progress:
            progress(total, total + 1, "start-up, whole processes")
        out["startup"] = startups(study, opener="surrosim.pipeline.assemble:VehicleGSBM")
    if figure:
        out["figure"] = str(plot_timing(out, folder / TIMING_FIGURE))
    write_metrics_section(folder, "bench", out)
    if progress:
        progress(total, total, "done")
    return out


def _batch(study: Path, name: str, ref_sys: System, n: int, sizes: Sequence[int]) -> dict[str, Any]:
    sc = get_scenario(name, system=ref_sys)
    dt_ref = float(ref_sys.dt)
    r = _reference_batch(sc, ref_sys, n)
    g = VehicleGSBM(study, road_mode="fed", initial_speed=sc.initial_speed)
    road = simulate_scenario(sc, system=ref_sys, columns=ROAD_COLUMNS)[list(ROAD_COLUMNS)].to_numpy()
    E = _fed_inputs(sc.driver_inputs(g.dt), road[::grid_stride(g.dt, dt_ref)])
    init = g.reference_initial(E[0])
    gb = bench_batch(lambda k: _GSBMBatch(g.gsbm, k, init), E, n=n)
    scaling = batch_scaling(lambda U: g.gsbm.simulate(U, initial=init), E, sizes) if sizes else []
    for d, dt in ((r, dt_ref), (gb, g.dt), *((row, g.dt) for row in scaling)):
        d["dt"] = dt
        d["sim_ms_per_second"] = d["instance_steps_per_second"] * dt / 1e-3
    return {"scenario": sc.name, "instances": n, "reference": r, "gsbm": gb,
            "speedup": gb["sim_ms_per_second"] / r["sim_ms_per_second"], "scaling": scaling,
            "workers": default_workers() if g.gsbm.compiled_step.cached else 1,
            "note": "simulated vehicle-milliseconds per wall second; GSBM through its compiled batch path (one "
                    "compiled run per vehicle, the vehicles shared over `workers` threads), road fed; scaling: the "
                    "GSBM alone over batch sizes, each run cut to about 1e6 vehicle-steps per size"}


def plot_timing(result: dict[str, Any], path: str | Path) -> Path:
    """Figure 21: per-step compute time of reference and GSBM per scenario (median bars, p99 marks), log scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = result["scenarios"]
    x = np.arange(len(rows))
    series = [("reference (1 ms step)", [r["reference"]["median_us"] for r in rows], [r["reference"]["p99_us"] for r in rows]),
              (f"GSBM per step ({rows[0]['gsbm']['dt'] * 1e3:g} ms)", [r["gsbm"]["median_us"] for r in rows],
               [r["gsbm"]["p99_us"] for r in rows]),
              ("GSBM per simulated ms", [r["gsbm"]["per_ms_median_us"] for r in rows],
               [r["gsbm"]["per_ms_p99_us"] for r in rows]),
              ("as-accurate reference per simulated ms", [r["competitor"]["per_ms_median_us"] for r in rows], None)]
    w = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(rows) + 2), 4.5))
    for k, (label, med, p99) in enumerate(series):
        xs = x - 0.4 + w * (k + 0.5)
        ax.bar(xs, med, w, label=label)
        if p99 is not None:
            ax.plot(xs, p99, "k_", ms=10)
    ax.axhline(BUDGET_US, color="r", ls="--", lw=1.2, label="1 ms real-time budget")
    ax.set_yscale("log")
    ax.set_xticks(x, [r["scenario"] for r in rows], rotation=20)
    ax.set_ylabel("compute time (µs); bars median, marks p99")
    ax.set_title(f"{result['samples']} samples × {result['runs']} runs per scenario")
    ax.grid(alpha=0.3, axis="y", which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    plt.close(fig)
    return out


def format_bench(result: dict[str, Any]) -> str:
    """The timing study as a text table (µs), with the competitor and the batch throughput."""
    lines = [f"{'scenario':<14} {'ref med':>8} {'ref p99':>8} {'GSBM med':>9} {'GSBM p99':>9} {'core med':>9} "
             f"{'GSBM/ms':>8} {'speed-up':>8} {'p99 x':>6} {'<1ms':>5}  competitor (as accurate)"
             f"                      vs it",
             f"{'':<14} {'µs/step':>8} {'µs/step':>8} {'µs/step':>9} {'µs/step':>9} {'µs/step':>9} {'µs':>8}"]
    for r in result["scenarios"]:
        ref, g, c = r["reference"], r["gsbm"], r["competitor"]
        lines.append(f"{r['scenario']:<14} {ref['median_us']:>8.1f} {ref['p99_us']:>8.1f} {g['median_us']:>9.1f} "
                     f"{g['p99_us']:>9.1f} {r['gsbm_core']['median_us']:>9.1f} {g['per_ms_median_us']:>8.2f} "
                     f"{r['speedup']:>8.3g} {r['speedup_p99']:>6.3g} "
                     f"{'yes' if g['real_time'] else 'no':>5}  {c['label']:<44} {r['speedup_vs_competitor']:.3g}"
                     f"{'' if r['beats_competitor'] else ' (NOT faster)'}")
        for e in r["coarse"]:
            tail = (e["failed"] if "failed" in e else f"{e['per_ms_median_us']:.2f} µs/ms, worst max |PRE| "
                    f"{e['worst_max_abs_pre']:.3g} %, mean {e['worst_mean_abs_pre']:.3g} %")
            lines.append(f"    {e['label']:<44} {tail}")
        a = r["gsbm_accuracy"]
        lines.append(f"    GSBM worst max |PRE| {a['worst_max_abs_pre']:.3g} %, mean {a['worst_mean_abs_pre']:.3g} %")
    b = result.get("batch")
    if b:
        lines.append(f"batch of {b['instances']} on {b['scenario']}: reference {b['reference']['sim_ms_per_second']:.3g}, "
                     f"GSBM {b['gsbm']['sim_ms_per_second']:.3g} simulated vehicle-ms/s (x{b['speedup']:.3g})")
        if b.get("scaling"):
            lines.append(f"GSBM batch over {b.get('workers', '?')} CPU(s): " + ", ".join(
                f"{row['instances']} vehicles {row['instance_steps_per_second'] / 1e6:.3g} M" for row in b["scaling"])
                + " vehicle-steps/s")
    up = result.get("startup") or {}
    if up:
        lines.append("a new process reaches its first step in " + ", ".join(
            f"{v['first_step_s']:.1f} s {k} (import {v['import_s']:.1f}, load {v['load_s']:.1f}, first step "
            f"{v['step_s']:.1f})" if "first_step_s" in v else f"{k}: {v['failed']}" for k, v in up.items()))
    if any(not math.isfinite(r["speedup"]) for r in result["scenarios"]):
        lines.append("warning: a speed-up is not finite (a zero timing).")
    return "\n".join(lines)
