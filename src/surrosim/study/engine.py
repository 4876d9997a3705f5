"""The study engine: the whole pipeline for any study, as named steps over a study directory.

``build(study, root)`` runs, resuming from the last finished step:

1. **analyze** (:func:`analyze`): the System's DSM, lag errors of its state-carried loop
   couplings measured on training runs, tears, submodels (``decomposition.json``);
2. **sample** (:func:`sample`): the generated training campaign (signal generators over a
   design, :func:`surrosim.sampling.campaign_signals`) run on the reference in parallel
   (``dataset/``);
3. **fit** (:func:`fit`): per submodel an automatic map configuration chosen from the
   training data (:func:`configure_submodel`), then the family by free-run scores on
   held-out *training* runs (``models/``, ``fit.json``);
4. **assemble** (:func:`assemble`): the GSBM (``gsbm.npz``);
5. **validate** (:func:`validate`): free runs against the reference over the study's
   validation scenarios, PRE and acceptance (``validation.json``);
6. **bench** (:func:`bench`): per-step time of the GSBM, the reference and the reference at
   coarser steps, in one run (``bench.json``);
7. **report**: ``metrics.json`` and the self-contained ``report.html`` (:mod:`surrosim.study.report`).

The engine knows no particular model; the study file says everything (docs/study-format.md).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean, is_finite_number
from .._cpus import default_workers
from .._jsonio import read_json, to_json_data, write_json
from .._lock import study_lock
from .._safeio import atomic_write_text, load_arrays, save_arrays
from ..decompose import decompose, tear_candidates
from ..decompose.dsm import DSM
from ..errors import ModelFileError, StudyError, ValidationError
from ..evaluate import (
    BATCH_SIZES,
    REST_TOLERANCE,
    batch_scaling,
    bench_steps,
    pre_summary,
    startups,
)
from ..gsbm import GSBM, Envelope, Stage, load_gsbm, save_gsbm
from ..sampling import Scenario, sample_runs
from ..sampling.signals import bursts, campaign_signals, rate_limited
from ..surrogates import Kriging, Polynomial
from ..surrogates.registry import FAMILIES, QUICK_FAMILIES, REGISTRY
from ..surrogates.step_map import StepMap, load_step_map
from ..system import System, SystemModel
from .report import FIGURES, _file_name, plot_run, write_report
from .scenario import load_input_scenario
from .spec import MAX_DURATION, TRAINING_SEED_SPAN, Study
from .starts import simulate_run, start_values, with_starts

__all__ = ["STAGES", "build_study", "format_metrics", "validate_built", "bench_built", "format_validation", "analyze", "sample", "fit", "assemble", "validate", "bench", "MapSpec",
           "SubmodelPlan", "configure_submodel", "choose_stride", "stride_candidates", "time_scale", "peak_time_scale", "training_runs", "StudyModelFactory",
           "default_out", "load_built_study", "BuildResult"]

log = logging.getLogger(__name__)
STAGES = ("analyze", "sample", "fit", "assemble", "validate", "bench", "report")
_MAP_KIND = "surrogate/StepMap"
#: Strides a dynamic map may take (data rows per map step).
STRIDES = (1, 2, 5, 10, 20, 50)
#: A map step may be at most this fraction of the fastest fed-back signal's time scale
#: (:func:`time_scale`; 1 / (2 pi f) for a sine of frequency f: about 12 map steps a period).
STRIDE_FRACTION = 0.5
#: Every this-many-th training run excites every input (the others a random subset).
ALL_EVERY = 3
#: In a run that excites several inputs each time-varying one acts in bursts (:func:`surrosim.sampling.signals.bursts`;
#: a ``constant`` input, a parameter of the run, stays constant):
#: a segment is a burst with a probability drawn from BURST_DUTY per input and run; segments
#: last between BURST_HOLD times the run's duration (1.5 to 7.5 s of a 60 s run).
BURST_DUTY = (0.3, 0.8)
BURST_HOLD = (1 / 40, 1 / 8)
#: Most strides a dynamic map's fit compares (:func:`stride_candidates`), by the study's own
#: acceptance on the training folds.
STRIDE_CANDIDATES = 3
#: Most states a dynamic map feeds back; above, the state-carried outputs stand for them.
MAX_FED_STATES = 16
#: Lag-error runs of the analysis: the first runs of the campaign, at most this many seconds each.
ANALYZE_RUNS, ANALYZE_SECONDS = 4, 20.0
#: Coarser steps the bench runs the reference at, as multiples of its step.
COARSE_FACTORS = (2, 5, 10)


def default_out(study: Study) -> Path:
    """``runs/<study name>``."""
    return Path("runs") / study.name


def _sha(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


# ------------------------------------------------------------------------ the reference
@dataclass(frozen=True)
class StudyModelFactory:
    """Picklable model factory for sampling workers: the study's System as a SystemModel."""

    study_file: str
    params: str | None = None

    def __call__(self, dt: float | None = None) -> SystemModel:
        study = Study.from_toml(self.study_file, check_system=False, params=self.params)
        system = study.build_system()
        if dt is not None and dt != system.dt:
            system = System(list(system.subsystems), torn=sorted(system.torn), solver=system.solver, dt=dt,
                            name=system.name)
        return SystemModel(system, inputs=study.input_names)


def reference_model(study: Study, dt: float | None = None) -> SystemModel:
    """The study's reference at its step (or ``dt``), inputs in the study's order."""
    return _factory(study)(dt)


def _factory(study: Study) -> StudyModelFactory:
    p = study.system.params
    return StudyModelFactory(str(study.path), str(p) if p is not None else None)


def excited_subsets(names: Sequence[str], n_runs: int, seed: int) -> list[tuple[str, ...]]:
    """Which inputs each training run excites; the others are held at rest.

    Every :data:`ALL_EVERY`-th run excites every input; the others a seeded random subset
    (each input with probability 1/2, never none). Inputs whose effects oppose each other (an
    accelerator and a brake pedal, excited together, mostly cancel: the car stands still) then
    also act alone, so the campaign reaches the states each one drives the system to.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E7]))
    out: list[tuple[str, ...]] = []
    for r in range(n_runs):
        if len(names) == 1 or r % ALL_EVERY == 0:
            out.append(tuple(names))
            continue
        pick = rng.random(len(names)) < 0.5
        if not pick.any():
            pick[rng.integers(len(names))] = True
        out.append(tuple(n for n, p in zip(names, pick, strict=True) if p))
    return out


def campaign(study: Study, quick: bool) -> list[Scenario]:
    """The training runs: generated signals per input, a design over their parameters, seeded;
    each run excites the subset of inputs :func:`excited_subsets` gives it."""
    c = study.campaign
    n, duration = (c.quick_runs, c.quick_duration) if quick else (c.runs, c.duration)
    subsets = excited_subsets(study.input_names, n, c.seed) if c.subsets else [study.input_names] * n
    return generate_runs(study, subsets, duration, c.seed)


def generate_runs(study: Study, subsets: Sequence[Sequence[str]], duration: float, seed: int,
                  prefix: str = "run") -> list[Scenario]:
    """One generated run per entry of ``subsets``: those inputs excited, the others at rest."""
    channels = [i.channel() for i in study.inputs]
    dt = study.system.dt
    runs = campaign_signals(channels, len(subsets), duration, dt, seed=seed, design_method=study.campaign.design)
    T = max(int(round(duration / dt)), 1)
    hold = (max(duration * BURST_HOLD[0], dt), max(duration * BURST_HOLD[1], dt))
    out = []
    for k, (r, sub) in enumerate(zip(runs, subsets, strict=True)):
        U = np.array(r.inputs[:T], dtype=np.float64)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), k, 0xB0E5]))
        duty: dict[str, float] = {}
        for j, i in enumerate(study.inputs):
            if i.name not in sub:
                U[:, j] = i.rest
            elif len(sub) > 1 and r.kinds[i.name] != "constant":   # time-varying inputs excited together act in bursts
                duty[i.name] = float(rng.uniform(*BURST_DUTY))
                U[:, j] = bursts(U[:, j], channels[j], dt, rng, duty=duty[i.name], hold_min=hold[0], hold_max=hold[1])
        out.append(Scenario(f"{prefix}-{k:03d}", np.ascontiguousarray(U), seed=r.seed,
                            meta={"kinds": r.kinds, "params": r.params, "excited": list(sub), "burst_duty": duty}))
    return with_starts(study, out, seed)   # start values (study.starts) drawn per run, in meta["start"]


# --------------------------------------------------------------------------- 1. analyze
def analyze(study: Study, root: Path, quick: bool = False) -> dict[str, Any]:
    """Decompose the System: tears by measured lag error on training runs; ``decomposition.json``."""
    system = study.build_system()
    dsm = DSM.from_system(system)
    runs = campaign(study, quick)[:ANALYZE_RUNS]
    T = min(int(round(ANALYZE_SECONDS / system.dt)), runs[0].inputs.shape[0])
    model = SystemModel(system, inputs=study.input_names)
    order = [model.input_names.index(c) for c in SystemModel(system).input_names]
    inputs = [r.inputs[:T, order] for r in runs]
    mode = study.decomposition.tear
    # lag errors pooled over the runs: an output one run leaves at zero (a subset of the inputs at
    # rest) is judged on the scale the runs together give it, not on its rounding in that run
    if mode == "none":
        dec = decompose(system, tear="declared", untearable=tear_candidates(dsm, "measured"), verify=False)
    elif mode == "declared":
        dec = decompose(system, tear="declared", threshold=study.decomposition.threshold, inputs=inputs, pooled=True)
    else:
        dec = decompose(system, tear=study.decomposition.threshold, inputs=inputs, pooled=True)
    doc = {"format": 1, "study": study.name, "tear": mode, "threshold": study.decomposition.threshold,
           "lag_error_runs": [r.id for r in runs], "lag_error_seconds": T * system.dt, **dec.to_dict()}
    fmus = {s.name: s.analysis() for s in system.subsystems if hasattr(s, "analysis")}
    if fmus:   # what FMI could not say, and how each FMU's state is handled
        doc["fmus"] = fmus
    write_json(root / "decomposition.json", doc)
    return doc


def _columns(system: System) -> dict[str, tuple[str, ...]]:
    return {p.name: tuple(p.columns) for p in system.signals}


def submodel_roles(decomposition: dict[str, Any], system: System) -> dict[str, dict[str, list[str]]]:
    """Recorded columns of every submodel by role: external, coupled, torn, outputs, states, members,
    ``carried`` (the outputs its members compute from their states alone) and ``n_states``.

    A submodel with more than :data:`MAX_FED_STATES` states lists none: they are not stored in
    the dataset, and its maps feed back its state-carried outputs instead."""
    cols = _columns(system)

    def flat(ports: Sequence[str]) -> list[str]:
        return list(dict.fromkeys(c for p in ports for c in cols[p]))

    out = {}
    for s in decomposition["submodels"]:
        states = [f"{m}.{x}" for m in s["members"] for x in system.subsystem(m).state_names()]
        carried = [c for m in s["members"] for p in system.subsystem(m).outputs
                   if not system.subsystem(m).direct_inputs(p.name) for c in cols[p.name]]
        # members whose state lives inside them (FMUs): no state column; their state-carried outputs stand for it
        held = [c for m in s["members"] if getattr(system.subsystem(m), "keeps_own_state", False)
                for p in system.subsystem(m).outputs if not system.subsystem(m).direct_inputs(p.name)
                for c in cols[p.name]]
        n_states = len(states)
        if n_states > MAX_FED_STATES:   # a detailed model: its states are neither stored nor fed back
            states = []
        out[s["name"]] = {"members": list(s["members"]), "external": flat(s["external_inputs"]), "carried": carried,
                          "n_states": n_states,
                          "coupled": flat([p for _, p in s["coupled_inputs"] if p is not None]),
                          "torn": flat([t["port"] for t in s["torn_inputs"]]), "outputs": flat(s["outputs"]),
                          "states": states, "held": held}
    return out


# ---------------------------------------------------------------------------- 2. sample
#: Coverage rounds: at most this many, each adding half the campaign's runs.
COVERAGE_ROUNDS = TRAINING_SEED_SPAN   # each round draws with campaign.seed + its number


def sample(study: Study, root: Path, quick: bool = False, workers: int | None = None,
           progress: Callable[[int, int], None] | None = None, scheduler: Any = None) -> dict[str, Any]:
    """Run the training campaign on the reference into ``dataset/`` (resumable parts), then
    coverage rounds (:func:`coverage_round`) into ``dataset+1/``, ``dataset+2/`` while a judged
    output is sampled in one bin for most of the rows. ``scheduler`` (a Dask address or Client)
    runs the scenarios on a cluster instead of ``workers`` local processes (same dataset)."""
    scenarios = campaign(study, quick)
    dec = read_json(root / "decomposition.json", "decomposition", error=ModelFileError)
    keep = sorted(c for r in submodel_roles(dec, study.build_system()).values() for c in r["states"])
    config = {"study": study.name, "system": study.system.identity(), "params": _file_sha(study.system.params),
              "dt": study.system.dt, "inputs": [i.__dict__ for i in study.inputs], "quick": quick}
    if study.starts:
        config["starts"] = [s.__dict__ for s in study.starts]
    t0 = time.perf_counter()
    written, skipped, sim_s = 0, 0, 0.0
    rounds = []
    duration = study.campaign.quick_duration if quick else study.campaign.duration
    failed: dict[str, str] = {}
    for k in range(COVERAGE_ROUNDS + 1):
        folder = root / ("dataset" if k == 0 else f"dataset+{k}")
        run = sample_runs(_factory(study), scenarios, out_dir=folder, config={**config, "round": k},
                          workers=workers, scheduler=scheduler, progress=progress, states=keep, simulate=simulate_run,
                          max_failed=study.campaign.max_failed)
        written, skipped, sim_s = written + len(run.written), skipped + len(run.skipped), sim_s + run.simulate_s
        failed.update({(p if k == 0 else f"{folder.name}/{p}"): e for p, e in run.failed.items()})
        cov = coverage(root, study.output_names, upto=k)
        rounds.append({"round": k, "runs": [s.id for s in scenarios],
                       "excited": {s.id: s.meta["excited"] for s in scenarios}, "coverage": cov})
        if k == COVERAGE_ROUNDS or not any(v["warn"] for v in cov.values()):
            for stale in range(k + 1, COVERAGE_ROUNDS + 1):   # a round an earlier, interrupted run began
                if (root / f"dataset+{stale}").is_dir():
                    shutil.rmtree(root / f"dataset+{stale}")
            break
        scenarios = coverage_round(study, root, cov, k + 1, max(2, len(campaign(study, quick)) // 2), duration)
    doc = {"format": 1, "runs": [r for x in rounds for r in x["runs"]],
           "excited": {k: v for x in rounds for k, v in x["excited"].items()}, "coverage": rounds[-1]["coverage"],
           "rounds": rounds, "seconds": sum(len(x["runs"]) for x in rounds) * duration,
           "parts_written": written, "parts_skipped": skipped, "wall_s": time.perf_counter() - t0, "simulate_s": sim_s,
           # runs the reference failed in (within campaign.max_failed of each round): left out of training
           "failed": failed, "max_failed": study.campaign.max_failed}
    if failed:
        log.warning("%s: the reference failed in %d of %d runs, left out of training (campaign.max_failed = %g)",
                    study.name, len(failed), len(doc["runs"]), study.campaign.max_failed)
    write_json(root / "sample.json", doc)
    return doc


#: A coverage round branches at a row between these fractions of a run (time left to act).
BRANCH_SPAN = (0.1, 0.75)


def coverage_round(study: Study, root: Path, cov: dict[str, Any], k: int, n: int, duration: float) -> list[Scenario]:
    """``n`` more runs branched from states the runs so far reach away from the crowded one.

    A row of a run so far scores the share of the warning judged outputs that it holds outside
    their fullest bin; ``n`` branch rows (between :data:`BRANCH_SPAN` of a run) are drawn with
    probability in proportion to that score (seed ``campaign.seed + k``). A branch replays its
    parent's inputs up to that row, so the reference is in the parent's state there, and goes
    on with the first rows of a fresh run's inputs (new generator parameters and an input subset
    of its own unless ``campaign.subsets`` is off, from rest, in bursts as in
    :func:`generate_runs`; a chirp there does not reach its last frequencies): a car braking alone from speed, which a
    campaign from standstill rarely reaches. The replayed rows are the parent's: training
    leaves them out (``prefix_rows`` in the run's metadata; :func:`training_runs`).
    """
    seed = study.campaign.seed + k
    warned = [c for c, v in cov.items() if v["warn"]] or list(cov)
    runs = training_runs(root, columns=[*study.input_names, *warned], upto=k - 1, whole=True)
    own = {name: r[warned[0]].size for name, r in training_runs(root, columns=warned[:1], upto=k - 1).items()}
    parents = _run_meta(root, upto=k - 1)
    names = sorted(runs)
    dt = study.system.dt
    T = max(int(round(duration / dt)), 1)
    lo_b, hi_b = int(BRANCH_SPAN[0] * T), max(int(BRANCH_SPAN[1] * T), int(BRANCH_SPAN[0] * T) + 1)
    cand, weight = [], []
    for j, name in enumerate(names):
        r = runs[name]
        size = r[warned[0]].size
        first = max(lo_b, size - own[name])   # an earlier branch's replayed rows are its parent's states
        m = min(hi_b, size)
        if m <= first:
            continue
        out = np.zeros(m - first)
        for c in warned:
            lo, hi, full = cov[c]["min"], cov[c]["max"], cov[c]["fullest_bin"]
            edges = np.linspace(lo, hi if hi > lo else lo + 1.0, COVERAGE_BINS + 1)
            bins = np.clip(np.searchsorted(edges, r[c][first:m], side="right") - 1, 0, COVERAGE_BINS - 1)
            out += bins != full
        cand.append(np.column_stack([np.full(m - first, j), np.arange(first, m)]))
        weight.append(out / len(warned))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xB4A2C4]))
    C, W = np.concatenate(cand), np.concatenate(weight)
    if not np.any(W > 0):
        W = np.ones_like(W)
    keys = np.where(W > 0, -np.log(rng.random(W.size)) / np.where(W > 0, W, 1.0), np.inf)
    picks = C[np.argsort(keys, kind="stable")[:n]]
    subsets = excited_subsets(study.input_names, n, seed) if study.campaign.subsets else [study.input_names] * n
    fresh = generate_runs(study, subsets, duration, seed, prefix=f"more{k}")
    channels = [i.channel() for i in study.inputs]
    out_runs = []
    for f, (j, row) in zip(fresh, picks, strict=False):
        parent = runs[names[int(j)]]
        row = int(row)
        U = np.vstack([np.column_stack([parent[c][:row] for c in study.input_names]), f.inputs[:T - row]])
        for c, ch in enumerate(channels):
            if ch.kinds == ("constant",):   # a parameter of the run keeps its parent's value
                U[row:, c] = U[row - 1, c]
            U[:, c] = rate_limited(U[:, c], ch, dt)
        meta = {**f.meta, "branch": {"from": names[int(j)], "row": row}, "prefix_rows": row}
        if "start" in parents.get(names[int(j)], {}):   # the replay starts where its parent started
            meta["start"] = parents[names[int(j)]]["start"]
        else:
            meta.pop("start", None)
        out_runs.append(Scenario(f.id, np.ascontiguousarray(U), seed=f.seed, meta=meta))
    return out_runs


def _run_meta(root: Path, upto: int | None = None) -> dict[str, dict[str, Any]]:
    """Each stored run's scenario metadata (the parts' ``scenario_meta``)."""
    import pyarrow.parquet as pq

    out = {}
    for f in _parts(root, upto):
        md = json.loads((pq.read_schema(f).metadata or {}).get(b"surrosim", b"{}"))
        out[md.get("scenario", f.stem)] = dict(md.get("scenario_meta", {}))
    return out


def _parts(root: Path, upto: int | None = None) -> list[Path]:
    """Every finished part of the campaign and its coverage rounds (only rounds <= ``upto``, if given)."""
    n = _rounds_recorded(root) if upto is None else upto
    folders = [root / "dataset"] + [root / f"dataset+{k}" for k in range(1, n + 1)]
    return [f for d in folders if d.is_dir() for f in sorted(d.glob("*.parquet")) if not f.name.startswith(".")]


def _rounds_recorded(root: Path) -> int:
    """The coverage rounds the finished sample stage recorded (sample.json), else those on disk."""
    p = root / "sample.json"
    if p.is_file():
        doc = read_json(p, "sample report", error=ModelFileError)
        if isinstance(doc, dict) and isinstance(doc.get("rounds"), list):
            return max(len(doc["rounds"]) - 1, 0)
    return len(list(root.glob("dataset+*")))


#: Bins of the coverage diagnostic, and the share of rows in one bin above which it warns.
COVERAGE_BINS, COVERAGE_WARN = 20, 0.5


def coverage(root: Path, columns: Sequence[str], upto: int | None = None) -> dict[str, Any]:
    """Per column of the dataset: its range and the share of rows in its fullest of 20 bins.

    A judged output that sits in one bin for most of the campaign (a car that stands still
    while both pedals are pressed) is sampled where it matters least; ``warn`` says so.
    """
    out = {}
    runs = training_runs(root, columns=columns, upto=upto)
    values = {c: np.concatenate([r[c] for r in runs.values()]) for c in columns}
    for c, v in values.items():
        lo, hi = float(v.min()), float(v.max())
        counts = np.histogram(v, bins=COVERAGE_BINS, range=(lo, hi if hi > lo else lo + 1.0))[0]
        share = float(counts.max() / max(v.size, 1))
        out[c] = {"min": lo, "max": hi, "fullest_bin": int(np.argmax(counts)), "fullest_bin_share": share,
                  "warn": share > COVERAGE_WARN}
    return out


def _file_sha(path: Path | None) -> str | None:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path is not None else None


def training_runs(root: Path, columns: Sequence[str] | None = None,
                  upto: int | None = None, whole: bool = False) -> dict[str, dict[str, np.ndarray]]:
    """Every training run of the campaign and its coverage rounds: scenario -> column -> values at every step.

    A branched run (:func:`coverage_round`) starts where it leaves its parent, unless ``whole``
    (its replayed rows are its parent's)."""
    import pyarrow.parquet as pq

    runs = {}
    for f in _parts(root, upto):
        table = pq.read_table(f, columns=None if columns is None else ["scenario", "time", *dict.fromkeys(columns)])
        md = json.loads((table.schema.metadata or {}).get(b"surrosim", b"{}"))
        skip = 0 if whole else int(md.get("scenario_meta", {}).get("prefix_rows", 0))
        t = table.to_pandas().sort_values("time")
        runs[str(t["scenario"].iloc[0])] = {c: t[c].to_numpy(dtype=float)[skip:] for c in t.columns
                                           if c not in ("scenario", "dt")}
    return dict(sorted(runs.items()))


# ------------------------------------------------------------------------------- 3. fit
@dataclass(frozen=True)
class MapSpec:
    """One step map of a submodel: ``dynamic`` (fed back its outputs) or ``static`` (algebraic)."""

    kind: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    torn: tuple[str, ...]
    stride: int
    families: tuple[str, ...]
    discrete: tuple[str, ...] = ()
    #: Further strides the fit compares with ``stride`` by free-run score on training folds.
    other_strides: tuple[int, ...] = ()


@dataclass(frozen=True)
class SubmodelPlan:
    """The configuration chosen for one submodel, with the evidence and any override."""

    name: str
    members: tuple[str, ...]
    maps: tuple[MapSpec, ...]
    evidence: dict[str, Any] = field(default_factory=dict)
    override: str | None = None


def _varies(runs: dict[str, dict[str, np.ndarray]], c: str) -> bool:
    v = np.concatenate([r[c] for r in runs.values()])
    return bool(np.ptp(v) > 1e-12 * max(1.0, float(np.max(np.abs(v)))))


def _twin(runs: dict[str, dict[str, np.ndarray]], c: str, columns: Sequence[str]) -> str | None:
    for o in columns:
        if all(np.array_equal(r[c], r[o]) for r in runs.values()):
            return o
    return None


def _integer_valued(runs: dict[str, dict[str, np.ndarray]], c: str) -> bool:
    v = np.concatenate([r[c] for r in runs.values()])
    return bool(np.all(v == np.round(v)) and np.unique(v).size >= 2)


def _monotone(runs: dict[str, dict[str, np.ndarray]], c: str) -> bool:
    return all(np.all(np.diff(r[c]) >= 0) for r in runs.values()) or all(np.all(np.diff(r[c]) <= 0) for r in runs.values())


def time_scale(runs: dict[str, dict[str, np.ndarray]], c: str, dt: float) -> float:
    """``std(x) / std(dx/dt)`` over every run (s): 1 / (2 pi f) for a sine of frequency f.

    The signal's typical time scale: a fast response to sparse input steps (a torque lag of a
    few ms behind a pedal held for seconds) hardly moves it; :func:`peak_time_scale` sees that.
    """
    x = np.concatenate([r[c] - r[c].mean() for r in runs.values()])
    d = np.concatenate([np.diff(r[c]) / dt for r in runs.values()])
    sd = float(np.std(d))
    return float(np.std(x)) / sd if sd > 0 else math.inf


def peak_time_scale(runs: dict[str, dict[str, np.ndarray]], c: str, dt: float) -> float:
    """``max|x - mean| / max|dx/dt|`` over every run (s): the fastest the signal moves in training.

    1 / (2 pi f) for a sine of frequency f, as :func:`time_scale`; for a first-order lag of
    time constant tau driven by steps across its range, about tau. A map whose step is long
    against it misses the start of such a response by up to a step: at the fastest rate, an
    error of ``step / peak_time_scale`` of the signal's largest magnitude (the max |PRE| of
    acceptance), which a mean time scale does not show.
    """
    amp = max(float(np.max(np.abs(r[c] - r[c].mean()))) for r in runs.values())
    rate = max(float(np.max(np.abs(np.diff(r[c])))) / dt if len(r[c]) > 1 else 0.0 for r in runs.values())
    return amp / rate if rate > 0 else math.inf


def choose_stride(scales: Sequence[float], dt: float, realtime_dt: float) -> int:
    """The largest of :data:`STRIDES` whose map step is at most ``STRIDE_FRACTION`` of the fastest scale.

    A stride must be a whole number of real-time steps as well (the map steps on the loop's grid).
    """
    fastest = min(scales) if scales else math.inf
    k_rt = max(int(round(realtime_dt / dt)), 1)
    ok = [s for s in STRIDES if s * dt <= STRIDE_FRACTION * fastest and s % k_rt == 0]
    return max(ok) if ok else k_rt


def stride_candidates(typical: Sequence[float], peak: Sequence[float], dt: float, realtime_dt: float) -> tuple[int, ...]:
    """The strides a dynamic map's fit compares, longest first (at most :data:`STRIDE_CANDIDATES`).

    :func:`choose_stride` of the typical time scales (:func:`time_scale`) and of the peak ones
    (:func:`peak_time_scale`) bound the range. Where they differ, the candidates are both ends
    and the stride between them nearest their geometric mean; where they agree, that stride
    and the next shorter ones on the real-time grid.
    """
    k_rt = max(int(round(realtime_dt / dt)), 1)
    hi = choose_stride(typical, dt, realtime_dt)
    lo = min(hi, choose_stride(peak, dt, realtime_dt))
    grid = [x for x in STRIDES if x % k_rt == 0] or [k_rt]
    if lo == hi:
        return (hi, *[x for x in sorted(grid, reverse=True) if x < hi][:STRIDE_CANDIDATES - 1])
    between = [x for x in grid if lo < x < hi]
    if not between or STRIDE_CANDIDATES < 3:
        return (hi, lo)[:max(STRIDE_CANDIDATES, 1)]
    mid = min(between, key=lambda x: abs(math.log(x) - 0.5 * math.log(lo * hi)))
    return (hi, mid, lo)


def configure_submodel(name: str, roles: dict[str, list[str]], runs: dict[str, dict[str, np.ndarray]], *,
                       needed: set[str], dt: float, realtime_dt: float, families: Sequence[str],
                       override: Any = None) -> SubmodelPlan:
    """Choose a submodel's maps from its training data alone.

    - **Inputs**: its external, coupled and torn columns that vary in training.
    - **Fed back** (the dynamic map's outputs): its members' states that vary, each replaced by
      an output equal to it on every row (fed back once, never twice: docs/step-maps.md,
      "Resting states"), less states no one reads that only ever grow or only ever fall (an
      integrated position: feeding it back makes the map extrapolate in it).
    - **Reduced order**: more than :data:`MAX_FED_STATES` such states (a detailed reference:
      a pack of 96 cells), the outputs its members compute from their states alone are fed
      back instead, a NARX map of the signals the rest of the system sees.
    - **Stride**: :func:`stride_candidates` of the fed-back signals' typical and peak time
      scales (integer-valued signals switch: their jumps are not counted); the fit compares
      them (:func:`fit`).
    - **Static map**: the outputs others read or the study judges that are not fed back, as a
      function of the inputs and the fed-back signals of the same step.
    - **Discrete**: fed-back columns that take only integer values in training.
    """
    inputs = [c for c in roles["external"] + roles["coupled"] + roles["torn"] if _varies(runs, c)]
    outputs = [c for c in roles["outputs"] if _varies(runs, c)]
    evidence: dict[str, Any] = {"left_out": {}}
    fed: list[str] = []
    for c in roles["states"]:
        if not _varies(runs, c):
            evidence["left_out"][c] = "constant in training"
            continue
        twin = _twin(runs, c, outputs)
        if twin is not None:
            if twin not in fed:
                fed.append(twin)
            evidence["left_out"][c] = f"equal to output {twin!r} on every training row (fed back once, as {twin!r})"
            continue
        if _monotone(runs, c):
            evidence["left_out"][c] = ("only ever grows or only ever falls in training (an integrator); no output "
                                       "equals it")
            continue
        fed.append(c)
    for c in roles.get("held", ()):   # an FMU's state is inside it: the outputs it computes from it alone
        if c in outputs and c not in fed:
            fed.append(c)
            evidence.setdefault("held_state", []).append(c)
    if evidence.get("held_state"):
        evidence["held_state_reason"] = ("members keep their state inside (an FMU): the outputs they compute from "
                                         "their state alone are fed back for it")
    n_states = int(roles.get("n_states", len(roles["states"])))
    if len(fed) > MAX_FED_STATES or n_states > MAX_FED_STATES:
        carried = [c for c in roles.get("carried", ()) if c in outputs]
        if carried:
            evidence["reduced"] = (f"{max(len(fed), n_states)} states, more than {MAX_FED_STATES}: the outputs "
                                   f"computed from states alone are fed back instead (a reduced-order NARX map): "
                                   f"{carried}")
            for c in fed:
                evidence["left_out"].setdefault(c, "reduced order: the state-carried outputs stand for the states")
            fed = carried
        else:   # no output is computed from states alone: a NARX map of every output that varies
            evidence["reduced"] = (f"{max(len(fed), n_states)} states, more than {MAX_FED_STATES}, and no state-carried "
                                   f"output: every varying output is fed back (a NARX map): {outputs}")
            fed = list(outputs)
    override_text = None
    if override is not None and override.feed_back is not None:
        fed = list(override.feed_back)
        override_text = override.reason
    want = [c for c in outputs if c in needed and c not in fed]
    if not fed:   # no dynamics: a static map of the inputs
        maps = (MapSpec("static", tuple(inputs), tuple(want), tuple(c for c in inputs if c in roles["torn"]), 1,
                        tuple(families)),)
        return SubmodelPlan(name, tuple(roles["members"]), maps, evidence, override_text)
    discrete = tuple(c for c in fed if _integer_valued(runs, c))
    # a switching (integer) signal jumps: its jumps are events, not a time scale of the dynamics
    scales = {c: time_scale(runs, c, dt) for c in fed if c not in discrete}
    peaks = {c: peak_time_scale(runs, c, dt) for c in fed if c not in discrete}
    stride, *rest = stride_candidates(list(scales.values()), list(peaks.values()), dt, realtime_dt)
    others = tuple(rest)
    evidence["time_scales_s"] = scales
    evidence["peak_time_scales_s"] = peaks
    evidence["stride_rule"] = (f"candidates between the largest of {STRIDES} with stride * dt <= {STRIDE_FRACTION} * "
                               f"min time scale and the same of the peak time scales: {[stride, *others]}")
    fams = tuple(families)
    if override is not None:
        if override.stride is not None:
            stride = override.stride
            override_text = override.reason
        if override.families is not None:
            fams = override.families
            override_text = override.reason
    torn = tuple(c for c in inputs if c in roles["torn"])
    if override is not None and override.stride is not None:
        others = ()
    maps = [MapSpec("dynamic", tuple(inputs), tuple(fed), torn, stride, fams, discrete, others)]
    if want:
        maps.append(MapSpec("static", tuple(inputs + fed), tuple(want), torn, stride, fams))
    return SubmodelPlan(name, tuple(roles["members"]), tuple(maps), evidence, override_text)


def _needed(roles: dict[str, dict[str, list[str]]], judged: Sequence[str]) -> set[str]:
    read = {c for r in roles.values() for c in r["coupled"] + r["torn"]}
    return read | set(judged)


def _family(name: str, quick: bool) -> Any:
    if quick:
        return REGISTRY[name].make_quick()
    if name == "Kriging":
        return Kriging(max_points=200)
    return FAMILIES[name]()


def trajectories(runs: dict[str, dict[str, np.ndarray]], inputs: Sequence[str], outputs: Sequence[str],
                 torn: Sequence[str] = (), decimate: int = 1) -> list[tuple[np.ndarray, np.ndarray]]:
    """``(U, Y)`` per run, every ``decimate``-th row; torn columns taken from the previous step."""
    out = []
    for r in runs.values():
        cols = [np.concatenate([r[c][:1], r[c][:-1]]) if c in torn else r[c] for c in inputs]
        out.append((np.column_stack(cols)[::decimate], np.column_stack([r[c] for c in outputs])[::decimate]))
    return out


#: Most training rows one map's selection fits on (per candidate stride); longer campaigns are
#: cut into windows and a seeded subset of them is used.
MAX_ROWS = 60_000
#: Rows of a window (map steps): long enough for a free run to show drift.
WINDOW_ROWS = 400


#: Bins per column of the joint histogram that weighs windows by how rare their rows are.
RARITY_BINS = 6


def rarity(trajs: Sequence[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Per run, each row's rarity ``1 / n``: ``n`` rows of all runs share its cell of a joint
    histogram over every input and output column (:data:`RARITY_BINS` bins per column over the
    column's range in ``trajs``), so every occupied cell weighs the same in total."""
    Z = [np.column_stack([u, y]) for u, y in trajs]
    allz = np.concatenate(Z)
    lo, hi = allz.min(axis=0), allz.max(axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)

    b = np.clip(((allz - lo) / span * RARITY_BINS).astype(np.int8), 0, RARITY_BINS - 1)
    _, cell, counts = np.unique(b, axis=0, return_inverse=True, return_counts=True)
    w = 1.0 / counts[cell.reshape(-1)]
    return np.split(w, np.cumsum([z.shape[0] for z in Z])[:-1])


def row_budget(trajs: list[tuple[np.ndarray, np.ndarray]], groups: Sequence[str], max_rows: int, *,
               seed: int) -> tuple[list[tuple[np.ndarray, np.ndarray]], list[str]]:
    """At most ``max_rows`` rows: every run cut into windows of :data:`WINDOW_ROWS` map steps, a
    seeded subset of the windows kept (each keeps its run as its group, so folds never split a run).

    Windows are drawn without replacement with probability in proportion to their rows' mean
    :func:`rarity`: a campaign that spends most of its time in a few states (a car at rest) gives
    the fit all of its rare windows (braking from speed) and fewer of the common ones.
    Returned unchanged when the runs fit the budget.
    """
    if sum(u.shape[0] for u, _ in trajs) <= max_rows:
        return trajs, list(groups)
    rare = rarity(trajs)
    wins = [(u[a:a + WINDOW_ROWS], y[a:a + WINDOW_ROWS], g, float(w[a:a + WINDOW_ROWS].mean()))
            for (u, y), g, w in zip(trajs, groups, rare, strict=True)
            for a in range(0, max(u.shape[0] - WINDOW_ROWS // 2, 1), WINDOW_ROWS)]
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xB0D6E7]))
    weight = np.array([w[3] for w in wins])
    order = np.argsort(-np.log(rng.random(len(wins))) / weight, kind="stable")   # Efraimidis-Spirakis keys
    kept, rows = [], 0
    for j in order:
        if rows + wins[j][0].shape[0] > max_rows and kept:
            break
        kept.append(int(j))
        rows += wins[j][0].shape[0]
    kept.sort()
    return [(wins[j][0], wins[j][1]) for j in kept], [wins[j][2] for j in kept]


def _restride(model: StepMap, stride: int) -> StepMap:
    meta, arrays = model.to_arrays()
    meta["params"]["stride"] = int(stride)
    return StepMap.from_arrays(meta, arrays)


def fit(study: Study, root: Path, quick: bool = False, progress: Callable[[int, int, str], None] | None = None,
        scheduler: Any = None, optuna_storage: str | None = None) -> dict[str, Any]:
    """Configure and fit every submodel's maps (``models/<submodel>+<k>.npz``, ``fit.json``).

    ``scheduler`` (a Dask address or Client) fits the cross-validation folds there;
    ``optuna_storage`` (a journal file or database URL) holds the trials, shared by every
    process fitting the same study (:func:`surrosim.surrogates.select_step_map`)."""
    system = study.build_system()
    dec = read_json(root / "decomposition.json", "decomposition", error=ModelFileError)
    roles = submodel_roles(dec, system)
    runs = training_runs(root)
    needed = _needed(roles, study.output_names)
    fams = QUICK_FAMILIES if quick else study.fit.families
    n_maps_guess = 2 * len(roles)
    budget = study.realtime.budget_us / max(n_maps_guess, 1)
    names = sorted(runs)
    report: dict[str, Any] = {"format": 1, "quick": quick, "training_runs": names, "latency_budget_us_per_map": budget,
                              "submodels": {}}
    _check_fit_inputs(study, roles, runs)
    for i, (name, r) in enumerate(roles.items()):
        plan = configure_submodel(name, r, runs, needed=needed, dt=study.system.dt, realtime_dt=study.realtime.dt,
                                  families=fams, override=study.override_for(r["members"]))
        entries: list[dict[str, Any]] = []
        for k, m in enumerate(plan.maps):
            if k > 0:   # a static map runs at its submodel's chosen rate
                m = dataclasses.replace(m, stride=entries[0]["stride"])
            entries.append(_fit_map(root, name, k, m, runs, study, quick, budget, scheduler=scheduler,
                                    optuna_storage=optuna_storage))
        report["submodels"][name] = {"members": list(plan.members), "evidence": plan.evidence,
                                     "override": plan.override, "maps": entries}
        write_json(root / "fit.json", report)
        if progress is not None:
            progress(i + 1, len(roles), name)
    return report


def _check_fit_inputs(study: Study, roles: dict[str, dict[str, list[str]]], runs: dict[str, dict[str, np.ndarray]]) -> None:
    """Refuse, before any fit, what the study asks that the decomposition or the data cannot give."""
    problems = []
    members = {tuple(sorted(r["members"])): name for name, r in roles.items()}
    k_rt = max(int(round(study.realtime.dt / study.system.dt)), 1)
    for k, o in enumerate(study.overrides):
        key = tuple(sorted(o.members))
        if key not in members:
            problems.append(f"overrides[{k}].submodel {list(o.members)} is not a submodel of the decomposition; its "
                            f"submodels are {[sorted(r['members']) for r in roles.values()]}")
            continue
        r = roles[members[key]]
        if o.stride is not None and o.stride % k_rt:
            problems.append(f"overrides[{k}].stride {o.stride} is not a whole number of real-time steps ({k_rt})")
        for c in o.feed_back or ():
            if c not in r["outputs"] and c not in r["states"]:
                problems.append(f"overrides[{k}].feed_back {c!r} is not an output or stored state of submodel "
                                f"{members[key]!r}{did_you_mean(c, r['outputs'] + r['states'])}")
    first = next(iter(runs.values()))
    for c in study.output_names:
        if c not in first:
            problems.append(f"outputs.{c}: not in the training data")
        elif not _varies(runs, c):
            problems.append(f"outputs.{c}: constant in every training run ({float(first[c][0]):g}); the campaign "
                            f"never moves it, so nothing can be learnt or judged")
    if problems:
        raise StudyError(str(study.path), problems)


def _fit_map(root: Path, name: str, k: int, m: MapSpec, runs: dict[str, dict[str, np.ndarray]], study: Study,
             quick: bool, budget: float, *, scheduler: Any = None, optuna_storage: str | None = None) -> dict[str, Any]:
    static = m.kind == "static"
    template = StepMap(Polynomial(), input_lags=[0] if static else 1, output_lags=0 if static else 1,
                       target="next" if static else "increment", discrete=[m.outputs.index(c) for c in m.discrete],
                       bounded="all", random_state=study.campaign.seed)
    t0 = time.perf_counter()
    # the folds' PRE divides by the output's largest magnitude over every training run (or its
    # floor): a validation scenario is judged against its own largest magnitude, about the
    # training range's, not against that of a fold's window (a window of a torque near 0 made a
    # 35 N*m error 352 % on the EV's folds)
    floors = study.floors
    floor = [max(floors.get(c, 1e-9), max(float(np.max(np.abs(r[c]))) for r in runs.values())) for c in m.outputs]
    # fitting only: loading a build never needs Optuna
    from ..surrogates.selection import select_step_map

    tried: dict[int, Any] = {}
    for stride in (m.stride, *(() if static else m.other_strides)):
        cands = [_family(f, quick) for f in m.families]
        decimate = max(stride, 10) if static else stride
        trajs, groups = row_budget(trajectories(runs, m.inputs, m.outputs, m.torn, decimate=decimate), list(runs),
                                   MAX_ROWS, seed=study.campaign.seed)
        where = {"scheduler": scheduler, "storage": optuna_storage, "study_name": f"{study.name}/{name}+{k}/stride{stride}"}
        try:
            tried[stride] = select_step_map(trajs, groups, step_map=template, families=cands, cv=study.fit.cv,
                                            n_trials=study.fit.trials, latency_budget_us=budget,
                                            seed=study.campaign.seed, pre_floor=floor, **where)
        except ValidationError:   # nothing under the per-map budget: the best candidate, reported as such
            tried[stride] = select_step_map(trajs, groups, step_map=template, families=cands, cv=study.fit.cv,
                                            n_trials=study.fit.trials, seed=study.campaign.seed, pre_floor=floor,
                                            **where)
    scores = {st: stride_score(r.chosen[0], m.outputs, study) for st, r in tried.items()}
    # strides that meet the bounds on the folds tie on acceptance; then the lower error, then the longer
    best = min(scores, key=lambda st: (max(scores[st][0], 1.0), scores[st][1], -st))
    rep = tried[best]
    m = dataclasses.replace(m, stride=best)
    model = _restride(rep.models[0], m.stride)
    # the selection may have fitted on a subset of windows (row_budget): the bounds that hold the
    # outputs in their training range come from every training row
    ys = np.concatenate([y for _, y in trajectories(runs, m.inputs, m.outputs, m.torn)])
    model.y_lo_, model.y_hi_ = ys.min(axis=0), ys.max(axis=0)
    meta, arrays = model.to_arrays()
    meta["fit"] = {"submodel": name, "map": k, "kind": m.kind, "inputs": list(m.inputs), "outputs": list(m.outputs),
                   "torn": list(m.torn), "stride": m.stride}
    path = root / "models" / f"{name}+{k}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    save_arrays(path, _MAP_KIND, meta, arrays)
    sel = rep.to_dict()
    return {"kind": m.kind, "inputs": list(m.inputs), "outputs": list(m.outputs), "torn": list(m.torn),
            "stride": m.stride, "discrete": list(m.discrete), "families": list(m.families), "model": path.name,
            "chosen": to_json_data(sel["chosen"][0]), "candidates": to_json_data(sel["candidates"]),
            "stride_scores": to_json_data({str(k): {"acceptance": v[0], "score": v[1]} for k, v in scores.items()}),
            "wall_s": time.perf_counter() - t0}


def stride_score(cand: Any, outputs: Sequence[str], study: Study) -> tuple[float, float]:
    """How a map's chosen candidate at one stride meets the study's own acceptance on the training folds.

    ``(acceptance, score)``: ``acceptance`` is the largest, over the map's judged outputs, of
    their free-run max |PRE| over ``validation.max_abs_pre`` and mean |PRE| over
    ``validation.mean_abs_pre`` (PRE of the output's largest magnitude in training, or its
    ``[outputs]`` floor if larger; 1 or less meets the bounds);
    ``score`` the free-run normalised RMSE of all its outputs. Strides compare by acceptance
    (every one at 1 or less counting as 1: they all meet the bounds), then score, then the
    longer stride; a map that judges no output (an internal signal) by score alone (acceptance
    0), a diverging free run is inf in both.
    """
    score = float(cand.score) if math.isfinite(cand.score) else math.inf
    if not math.isfinite(score):
        return math.inf, math.inf
    judged = [i for i, c in enumerate(outputs) if c in study.floors]
    acc = max((max(cand.max_abs_pre[i] / study.validation.max_abs_pre,
                   cand.mean_abs_pre[i] / study.validation.mean_abs_pre) for i in judged), default=0.0)
    return (float(acc) if math.isfinite(acc) else math.inf), score


# -------------------------------------------------------------------------- 4. assemble
def assemble(study: Study, root: Path) -> GSBM:
    """Chain the fitted maps in submodel order into the GSBM (``gsbm.npz``); record its start state at
    rest (``initial.json``, :func:`surrosim.study.built.write_initial`)."""
    rep = read_json(root / "fit.json", "fit report", error=ModelFileError)
    stages = []
    for name, sub in rep["submodels"].items():
        for k, m in enumerate(sub["maps"]):
            path = root / "models" / m["model"]
            meta, _ = load_arrays(path, kind=_MAP_KIND)
            stages.append(Stage(f"{name}+{k}", load_step_map(path), inputs=tuple(meta["fit"]["inputs"]),
                                outputs=tuple(meta["fit"]["outputs"]), torn=tuple(meta["fit"]["torn"])))
    runs = training_runs(root)
    U = np.concatenate([np.column_stack([r[c] for c in study.input_names]) for r in runs.values()])
    gsbm = GSBM(stages, dt=study.system.dt, input_names=study.input_names, output_names=study.output_names,
                envelope=Envelope.from_data(study.input_names, U))
    h = save_gsbm(gsbm, root / "gsbm.npz")
    # the start state of runs without the reference beside the GSBM (built imports this module)
    from .built import write_initial

    write_initial(study, root, gsbm, h)
    return gsbm


def _initial(gsbm: GSBM, frame: dict[str, np.ndarray]) -> dict[str, float]:
    return {c: float(frame[c][0]) for s in gsbm.stages for c in s.outputs if c in frame}


def _record_frame(record: Any) -> dict[str, np.ndarray]:
    """One instance's signal and state columns of a Record, column -> (T,)."""
    out = {c: np.ascontiguousarray(record.signals[:, 0, j]) for j, c in enumerate(record.signal_columns)}
    out.update({c: np.ascontiguousarray(record.states[:, 0, j]) for j, c in enumerate(record.state_columns)})
    return out


def run_pair(study: Study, gsbm: GSBM, inputs: np.ndarray, ref: SystemModel,
             start: dict[str, float] | None = None) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The reference record and the GSBM's free run from the reference's start, same inputs.

    ``start``: the run's start values (``study.starts``), set on the reference before it is
    initialized; the GSBM starts from the reference's first frame.
    """
    ref.reset(u0=inputs[0], start=start or None)
    frame = _record_frame(ref.simulate(inputs))
    y = gsbm.simulate(inputs, initial=_initial(gsbm, frame))
    return frame, y


# -------------------------------------------------------------------------- 5. validate
#: The resting check: the reference settles this long with its inputs at rest, then both run this long.
REST_SETTLE_S, REST_SECONDS = 10.0, 10.0


def _judge(study: Study, frame: dict[str, np.ndarray], y: np.ndarray, gsbm: GSBM) -> dict[str, Any]:
    outs = list(study.output_names)
    Y = np.column_stack([frame[c] for c in outs])
    Yg = y[:, [gsbm.output_names.index(c) for c in outs]]
    acc = study.validation
    rows = pre_summary(Y, Yg, outs, floors=study.floors, max_bound=acc.max_abs_pre, mean_bound=acc.mean_abs_pre)
    return {"outputs": {r.output: r.to_dict() for r in rows}, "accepted": all(r.accepted for r in rows)}


def _figure(root: Path, name: str, study: Study, frame: dict[str, np.ndarray], y: np.ndarray, gsbm: GSBM,
            judged: dict[str, Any]) -> None:
    outs = list(study.output_names)
    t = np.arange(y.shape[0]) * study.system.dt
    plot_run(root / FIGURES / f"{_file_name(name)}.png", f"{study.name}: {name}", t, frame,
             y[:, [gsbm.output_names.index(c) for c in outs]], outs, judged["outputs"])


def _held_out_channels(study: Study) -> tuple[list[Any], dict[str, list[str]]]:
    """Every input's held-out recipe: the time-varying generator kinds its training campaign does
    not use (steps and ramps if it uses all six); an input trained only ``constant`` is held at a
    new level (its held-out recipe is another level, not a motion it never saw)."""
    from ..sampling.signals import VARYING_KINDS, InputChannel

    channels, recipe = [], {}
    for i in study.inputs:
        if i.excite == ("constant",):
            kinds: tuple[str, ...] = ("constant",)
        else:
            kinds = tuple(k for k in VARYING_KINDS if k not in i.excite) or ("steps", "ramps")
        channels.append(InputChannel(i.name, i.low, i.high, rate_limit=i.rate_limit, rest=i.rest, kinds=kinds))
        recipe[i.name] = list(kinds)
    return channels, recipe


def _check_held_out_seed(study: Study, seed: int, what: str) -> None:
    c = study.campaign.seed
    if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**63:
        raise ValidationError(f"{what}: the seed must be an integer in [0, 2**63), got {seed!r}.")
    if c <= seed <= c + TRAINING_SEED_SPAN:
        raise ValidationError(f"{what}: seed {seed} is a training seed (campaign.seed = {c} and its coverage rounds "
                              f"up to {c + TRAINING_SEED_SPAN}); a held-out scenario must use a seed training does "
                              f"not.")


def held_out_run(study: Study) -> tuple[np.ndarray, dict[str, Any]]:
    """The long free run's inputs: a generated run of another recipe and seed than training.

    The recipe is :func:`held_out_scenarios`'; seeded by ``validation.free_run_seed``, which also
    draws the run's start values (``study.starts``, ``recipe["start"]``).
    """
    channels, recipe = _held_out_channels(study)
    d = study.validation.free_run_duration
    run = campaign_signals(channels, 1, d, study.system.dt, seed=study.validation.free_run_seed)[0]
    T = max(int(round(d / study.system.dt)), 1)
    out = {"kinds": recipe, "seed": study.validation.free_run_seed, "duration_s": d, "drawn": run.kinds,
           "params": run.params}
    if study.starts:
        out["start"] = start_values(study, 1, study.validation.free_run_seed)[0]
    return np.ascontiguousarray(run.inputs[:T]), out


def _knots(t: np.ndarray, U: np.ndarray) -> np.ndarray:
    """Indices of the samples a piecewise-linear ``(t, U)`` needs: the ends and every sample that
    its neighbours' line does not give (to 1e-12 of the column's scale)."""
    if len(t) <= 2:
        return np.arange(len(t))
    scale = np.maximum(np.abs(U).max(axis=0), 1.0)
    mid = U[:-2] + (U[2:] - U[:-2]) * ((t[1:-1] - t[:-2]) / (t[2:] - t[:-2]))[:, None]
    bent = (np.abs(U[1:-1] - mid) > 1e-12 * scale).any(axis=1)
    return np.concatenate([[0], 1 + np.flatnonzero(bent), [len(t) - 1]])


def held_out_scenarios(study: Study, n: int, seed: int, *, duration: float | None = None,
                       prefix: str | None = None) -> list[dict[str, Any]]:
    """``n`` held-out scenario documents (version 2) of a generated recipe training does not use.

    Every input is excited by the generator kinds its campaign does not use (an input trained
    only ``constant`` by new levels), drawn by ``seed``, which also draws the start values of
    the study's ``[start.*]`` variables. For a fresh validation set written before the next
    fit (``surrosim scenarios --held-out STUDY.toml --seed S``): the seed is refused if training
    uses it. Each document's time points are the knots of the generated signals (a constant run
    is its two ends; a smooth one a point per step), so it reads back to the generated inputs.

    Parameters
    ----------
    study : Study
    n : int
        Scenarios, >= 1.
    seed : int
        Not a training seed (``campaign.seed`` to ``campaign.seed`` + its coverage rounds).
    duration : float or None, default=None
        Seconds; default ``campaign.duration`` (a training run's length).
    prefix : str or None, default=None
        Names ``f"{prefix}-{k}"`` (k from 1); default ``f"held-out-s{seed}"``.
    """
    what = "held-out scenarios"
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise ValidationError(f"{what}: the count must be an integer >= 1, got {n!r}.")
    _check_held_out_seed(study, seed, what)
    d = duration if duration is not None else study.campaign.duration
    if not (is_finite_number(d) and 0 < d <= MAX_DURATION):
        raise ValidationError(f"{what}: the duration must be in (0, {MAX_DURATION:g}] s, got {d!r}.")
    channels, recipe = _held_out_channels(study)
    dt = study.system.dt
    runs = campaign_signals(channels, n, d, dt, seed=seed, design_method=study.campaign.design)
    starts = start_values(study, n, seed)
    T = max(int(round(d / dt)), 1)
    prefix = prefix or f"held-out-s{seed}"
    docs = []
    for k, run in enumerate(runs):
        U = run.inputs[:T + 1]
        t = np.arange(len(U)) * dt
        keep = _knots(t, U)
        lo = np.array([i.low for i in study.inputs])
        hi = np.array([i.high for i in study.inputs])
        U = np.clip(U[keep], lo, hi)
        drawn = ", ".join(f"{c} {'at a new level' if kind == 'constant' else kind}" for c, kind in run.kinds.items())
        doc: dict[str, Any] = {
            "format": "surrosim-scenario", "version": 2, "name": f"{prefix}-{k + 1}",
            "description": f"held-out: inputs of kinds training does not use, or at new levels ({drawn}), drawn "
                           f"with seed {seed} "
                           f"(training draws with campaign.seed {study.campaign.seed}); written before any fit "
                           f"that uses it",
            "duration": float(d),
            "inputs": {"time": [float(x) for x in t[keep]],
                       **{i.name: [float(x) for x in U[:, j]] for j, i in enumerate(study.inputs)}}}
        if starts[k]:
            doc["start"] = starts[k]
        docs.append(doc)
    return docs


def write_held_out(study: Study, folder: str | Path, n: int, seed: int, *, duration: float | None = None,
                   prefix: str | None = None) -> list[Path]:
    """Write :func:`held_out_scenarios` into ``folder`` (``<name>.json`` each, atomically), after
    checking that each reads back as a scenario of the study and that none of the files exists
    (nothing is written then)."""
    from .scenario import scenario_from_doc

    folder = Path(folder)
    docs = held_out_scenarios(study, n, seed, duration=duration, prefix=prefix)
    paths = [folder / f"{_file_name(d['name'])}.json" for d in docs]
    there = [p for p in paths if p.exists()]
    if there:
        raise ValidationError(f"held-out scenarios: {str(there[0])!r} exists already; a held-out scenario is never "
                              f"overwritten (choose another --seed or folder).")
    for p, d in zip(paths, docs, strict=True):
        scenario_from_doc(json.loads(json.dumps(d)), study.inputs, repr(str(p)), study.starts)
    folder.mkdir(parents=True, exist_ok=True)
    return [atomic_write_text(p, json.dumps(d, indent=1, allow_nan=False) + "\n") for p, d in zip(paths, docs, strict=True)]


#: The resting check's disturbances: this many starts (the first undisturbed), each a pulse of
#: this many seconds of every input at a seeded level within its range, then the inputs at rest.
REST_STARTS, REST_PULSE_S = 8, 1.0


def resting(study: Study, gsbm: GSBM, ref: SystemModel) -> dict[str, Any]:
    """Does the GSBM settle where the reference settles, with every input at its ``rest``?

    The reference settles for :data:`REST_SETTLE_S` from its reset state; if its judged outputs
    still move by more than their tolerance over the next :data:`REST_SECONDS`, those inputs
    have no resting state to judge and the check is skipped, with the reason. Otherwise both
    models run :data:`REST_STARTS` times from the reference's reset state: undisturbed, and
    after a pulse of :data:`REST_PULSE_S` s of every input at a seeded level (seed
    ``validation.free_run_seed``), then :data:`REST_SETTLE_S` + :data:`REST_SECONDS` s at rest.
    An output has returned when the GSBM's last value is within :data:`REST_TOLERANCE` times
    its floor of the reference's on every start: a surrogate's spurious fixed point or limit
    cycle near rest (which the training campaign never holds long) shows here. The
    disturbance goes through the inputs, the only way into a reference whose state cannot be
    set from the GSBM's (a reference that returns slowly, like a coasting car, is compared with
    its own slow return, not with its rest).
    """
    from ..sampling.signals import rate_limited

    dt = study.system.dt
    u = np.array([i.rest for i in study.inputs])
    settle = int(round(REST_SETTLE_S / dt))
    n = settle + int(round(REST_SECONDS / dt))
    ref.reset(u0=u)
    frame = _record_frame(ref.simulate(np.tile(u, (n, 1))))
    outs = list(study.output_names)
    tol = {c: REST_TOLERANCE * study.floors[c] for c in outs}
    drift = {c: float(frame[c][-1] - frame[c][settle]) for c in outs}
    if any(abs(drift[c]) > tol[c] for c in outs):
        return {"skipped": "the reference itself is not at rest with every input at its rest value",
                "reference_drift": drift}
    rng = np.random.default_rng(np.random.SeedSequence([int(study.validation.free_run_seed), 0x4E57]))
    pulse = int(round(REST_PULSE_S / dt))
    channels = [i.channel() for i in study.inputs]
    ends_ref, ends_gsbm, levels = [], [], []
    for k in range(REST_STARTS):
        U = np.tile(u, (pulse + n, 1))
        lv = u.copy() if k == 0 else np.array([rng.uniform(i.low, i.high) for i in study.inputs])
        U[1:pulse + 1] = lv
        for j, ch in enumerate(channels):
            U[:, j] = rate_limited(U[:, j], ch, dt)
        f, y = run_pair(study, gsbm, np.ascontiguousarray(U), ref)
        ends_ref.append([float(f[c][-1]) for c in outs])
        ends_gsbm.append([float(y[-1, gsbm.output_names.index(c)]) for c in outs])
        levels.append(dict(zip(study.input_names, lv.tolist(), strict=True)))
    R, G = np.array(ends_ref), np.array(ends_gsbm)
    dev = np.where(np.isfinite(G), np.abs(G - R), np.inf)
    rows = []
    for j, c in enumerate(outs):
        w = int(np.argmax(dev[:, j]))
        rows.append({"output": c, "reference": float(R[w, j]), "tolerance": tol[c], "worst_end": float(G[w, j]),
                     "worst_deviation": float(dev[w, j]), "worst_start": w, "returned": bool(dev[w, j] <= tol[c])})
    return to_json_data({"passed": all(r["returned"] for r in rows), "starts": REST_STARTS,
                         "seconds": (pulse + n) * dt, "pulse_s": pulse * dt, "seed": study.validation.free_run_seed,
                         "pulses": levels, "outputs": rows,
                         "inputs": dict(zip(study.input_names, u.tolist(), strict=True)), "reference_drift": drift})


def validate(study: Study, root: Path) -> dict[str, Any]:
    """Free runs of the GSBM against the reference on every validation scenario, the held-out
    long free run and the resting check; ``validation.json``."""
    gsbm = load_gsbm(root / "gsbm.npz")
    ref = reference_model(study)
    acc = study.validation
    if not acc.scenarios:
        raise StudyError(str(study.path), ["validation.scenarios: no validation scenario; write held-out scenario "
                                           "files (surrosim-scenario version 2) before the first fit and list them"])
    result: dict[str, Any] = {"format": 1, "acceptance": {"max_abs_pre": acc.max_abs_pre, "mean_abs_pre": acc.mean_abs_pre},
                              "scenarios": {}}
    loaded = [load_input_scenario(path, study.inputs, starts=study.starts) for path in acc.scenarios]
    names = [sc.name for sc in loaded]
    clash = sorted({n for n in names if names.count(n) > 1} | ({"long free run"} & set(names)))
    if clash:
        raise StudyError(str(study.path), [f"validation.scenarios: scenario names {clash} are used twice (or are "
                                           f"reserved): each scenario needs its own name"])
    for path, sc in zip(acc.scenarios, loaded, strict=True):
        U = sc.inputs(study.inputs, study.system.dt)
        frame, y = run_pair(study, gsbm, U, ref, start=sc.start)
        exc = gsbm.envelope.excursions(U) if gsbm.envelope is not None else []
        judged = _judge(study, frame, y, gsbm)
        result["scenarios"][sc.name] = {"file": str(path), "duration_s": U.shape[0] * study.system.dt, **judged,
                                        "outside_envelope": [dataclasses.asdict(e) for e in exc]}
        _figure(root, sc.name, study, frame, y, gsbm, judged)
    parts = [s["accepted"] for s in result["scenarios"].values()]
    if acc.free_run_duration > 0:
        U, recipe = held_out_run(study)
        frame, y = run_pair(study, gsbm, U, ref, start=recipe.get("start"))
        result["free_run"] = {"recipe": recipe, **_judge(study, frame, y, gsbm)}
        _figure(root, "long free run", study, frame, y, gsbm, result["free_run"])
        parts.append(result["free_run"]["accepted"])
    result["resting"] = resting(study, gsbm, ref)
    if "passed" in result["resting"]:
        parts.append(result["resting"]["passed"])
    result["accepted"] = bool(parts) and all(parts)
    write_json(root / "validation.json", result)
    return result


# ----------------------------------------------------------------------------- 6. bench
#: The paced runs of the real-time loop in a build's bench: (seconds, runs), full and quick.
LOOP_BENCH = {False: (20.0, 3), True: (1.0, 1)}
#: A quick build's batch scaling: (instances per batch, instance-steps per size).
BATCH_QUICK = ((1, 32), 100_000)


def bench(study: Study, root: Path, quick: bool = False, *, loop_seconds: float | None = None,
          loop_runs: int | None = None) -> dict[str, Any]:
    """Per-step time of the GSBM, the reference and the coarsened reference, on one validation input, one run;
    the real-time loop as ``surrosim realtime`` runs it (:func:`surrosim.realtime.bench_loop`); start-up."""
    gsbm = load_gsbm(root / "gsbm.npz")
    if not study.validation.scenarios:
        raise StudyError(str(study.path), ["validation.scenarios: the bench needs at least one validation scenario"])
    sc = load_input_scenario(study.validation.scenarios[0], study.inputs, starts=study.starts)
    U = sc.inputs(study.inputs, study.system.dt)
    if quick:
        U = U[: min(U.shape[0], 3000)]
    runs = 2 if quick else 4
    ref = reference_model(study)
    t_ref = bench_steps(ref, U, label="reference", runs=runs)
    t_gs = bench_steps(gsbm, U, label="gsbm", runs=runs)
    coarse = []
    for f in COARSE_FACTORS:
        dt = study.system.dt * f
        try:
            model = reference_model(study, dt)
            Uc = U[::f]
            t = bench_steps(model, Uc, label=f"reference dt={dt:g}", runs=runs)
            model.reset(u0=Uc[0])
            frame = _record_frame(model.simulate(Uc))
            ref.reset(u0=U[0])
            full = _record_frame(ref.simulate(U))
            outs = list(study.output_names)
            rows = pre_summary(np.column_stack([full[c][::f][: Uc.shape[0]] for c in outs]),
                               np.column_stack([frame[c] for c in outs]), outs, floors=study.floors,
                               max_bound=study.validation.max_abs_pre, mean_bound=study.validation.mean_abs_pre)
            coarse.append({"dt": dt, "median_us_per_ms": t.median_us / (f * study.system.dt / 1e-3),
                           "median_us": t.median_us, "p99_us": t.p99_us,
                           "worst_max_abs_pre": max(r.max_abs for r in rows), "accepted": all(r.accepted for r in rows)})
        except Exception as exc:   # a coarse step the reference cannot take is a result, not a crash
            coarse.append({"dt": dt, "failed": f"{type(exc).__name__}: {exc}"})
    per_ms = 1e-3 / study.system.dt
    doc = {"format": 1, "scenario": sc.name, "steps": int(U.shape[0]), "reference": t_ref.to_dict(),
           "gsbm": t_gs.to_dict(), "speedup": t_ref.median_us / t_gs.median_us,
           "speedup_p99": t_ref.p99_us / t_gs.p99_us, "coarse": coarse,
           "gsbm_median_us_per_ms": t_gs.median_us * per_ms, "budget_us": study.realtime.budget_us,
           "within_budget": t_gs.p99_us <= study.realtime.budget_us}
    # the real-time loop as `surrosim realtime --model BUILD --scenario` runs it, on the same scenario
    from ..realtime import bench_loop
    from .built import realtime_setup

    seconds, n = LOOP_BENCH[quick]
    setup = realtime_setup(root, study.validation.scenarios[0])
    loop = bench_loop(setup.model, setup.inputs, seconds=loop_seconds or seconds, runs=loop_runs or n,
                      free_steps=5000 if quick else 20_000)
    best = loop["paced"][loop["best"]]
    # one real-time step holds its input over realtime.dt / system.dt GSBM steps
    loop["compute_over_bench"] = best["compute_us"]["p50"] / (round(study.realtime.dt / study.system.dt) * t_gs.median_us)
    doc["loop"] = loop
    # many instances at once: the GSBM's batch path (threads over the CPUs) against batch size
    sizes, steps = BATCH_QUICK if quick else (BATCH_SIZES, 1_000_000)
    doc["batch"] = {"workers": default_workers() if gsbm.compiled_step.cached else 1, "scaling": batch_scaling(gsbm.simulate, U, sizes, steps=steps),
                    "reference_steps_per_second": 1e6 / t_ref.median_us,
                    "note": "GSBM.simulate over (n, T, n_in), one compiled run per instance over `workers` threads; "
                            "the reference: one instance stepping (its bench median)"}
    # whole processes, launch to first step: with an empty cache folder (the step compiles),
    # then again with it (the step is loaded)
    doc["startup"] = startups(root / "gsbm.npz")
    ok = [c for c in coarse if "failed" not in c and c["accepted"]]
    fastest = min(ok, key=lambda c: c["median_us_per_ms"]) if ok else None
    doc["fastest_accurate_coarse"] = fastest
    doc["speedup_vs_coarse"] = (fastest["median_us_per_ms"] / doc["gsbm_median_us_per_ms"]) if fastest else None
    write_json(root / "bench.json", doc)
    return doc


# ----------------------------------------------------------------------------- build
@dataclass(frozen=True)
class BuildResult:
    root: Path
    ran: tuple[str, ...]
    skipped: tuple[str, ...]
    metrics: dict[str, Any]


def _record_study(root: Path, study: Study, quick: bool) -> dict[str, Any]:
    text = study.path.read_text(encoding="utf-8")
    doc = {"format": 1, "study_file": str(study.path), "study_sha256": hashlib.sha256(text.encode()).hexdigest(),
           "params": str(study.system.params) if study.system.params is not None else None,
           "params_sha256": _file_sha(study.system.params), "quick": quick, "name": study.name}
    path = root / "study.json"
    if path.is_file():
        old = read_json(path, "study record", error=ModelFileError)
        if not isinstance(old, dict) or {k: old.get(k) for k in ("study_sha256", "params_sha256", "quick")} != \
                {k: doc[k] for k in ("study_sha256", "params_sha256", "quick")}:
            raise StudyError(str(study.path), [f"the folder {str(root)!r} holds a build of another study file, "
                                               "parameter file or budget; give another --out or remove it"])
        return old
    atomic_write_text(root / "study.toml", text)
    write_json(path, doc)
    return doc


def load_built_study(root: str | Path) -> Study:
    """The study a build folder was made from: the study file ``study.json`` records, refused if it
    has changed since (its SHA-256 differs from the recorded one)."""
    root = Path(root)
    rec = read_json(root / "study.json", "study record", error=ModelFileError)
    if not isinstance(rec, dict) or not isinstance(rec.get("study_file"), str):
        raise ModelFileError(f"{str(root / 'study.json')!r} is not a study record written by surrosim build.")
    path = Path(rec["study_file"])
    sha = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None
    if sha != rec.get("study_sha256"):
        raise StudyError(str(path), [f"{'is missing' if sha is None else 'has changed'} since {str(root)!r} was built "
                                     f"from it (its copy is {str(root / 'study.toml')!r}); rebuild into another folder"])
    return Study.from_toml(path, check_system=False, params=rec.get("params"))


def build_study(study: Study, root: str | Path | None = None, *, quick: bool = False, workers: int | None = None,
          stages: Sequence[str] | None = None, log_stage: Callable[[str, str], None] | None = None,
          scheduler: Any = None, optuna_storage: str | None = None) -> BuildResult:
    """Run the pipeline into ``root`` (default ``runs/<name>``), resuming from the last finished stage.

    ``scheduler`` (a Dask address such as ``"tcp://host:8786"``, or a Client) runs the sampling
    and the fit's folds on that cluster; ``optuna_storage`` (a journal file or database URL)
    holds the fit's Optuna trials (see :func:`sample` and :func:`fit`)."""
    root = Path(root) if root is not None else default_out(study)
    wanted = tuple(stages) if stages else STAGES
    for s in wanted:
        if s not in STAGES:
            raise ValidationError(f"build: stage {s!r} is not one of {', '.join(STAGES)}.")
    from ..surrogates.studies import check_storage_url

    check_storage_url(optuna_storage, "build: optuna_storage")
    if not study.validation.scenarios and any(st in wanted for st in ("validate", "bench", "report")):
        raise StudyError(str(study.path), ["validation.scenarios: no validation scenario; write held-out scenario files "
                                           "(surrosim-scenario version 2) before the first fit and list them"])
    ran, skipped = [], []
    with study_lock(root, "surrosim build", clean=True):
        _record_study(root, study, quick)
        state_path = root / "build.json"
        state = read_json(state_path, "build state", error=ModelFileError) if state_path.is_file() else {"done": {}}
        done = state.get("done", {}) if isinstance(state, dict) else {}
        metrics: dict[str, Any] = {}
        for s in STAGES:
            if s not in wanted:
                continue
            if s in done and not stages:
                skipped.append(s)
                continue
            if log_stage:
                log_stage(s, "start")
            t0 = time.perf_counter()
            if s == "analyze":
                analyze(study, root, quick)
            elif s == "sample":
                sample(study, root, quick, workers, scheduler=scheduler)
            elif s == "fit":
                fit(study, root, quick, scheduler=scheduler, optuna_storage=optuna_storage)
            elif s == "assemble":
                assemble(study, root)
            elif s == "validate":
                validate(study, root)
            elif s == "bench":
                bench(study, root, quick)
            else:
                metrics = _metrics(study, root)
                write_report(root)
            for later in STAGES[STAGES.index(s) + 1:]:   # their results were made from the old ones
                done.pop(later, None)
            done[s] = {"wall_s": time.perf_counter() - t0}
            write_json(state_path, {"format": 1, "done": done})
            ran.append(s)
            if log_stage:
                log_stage(s, "done")
        if not metrics and (root / "metrics.json").is_file():
            metrics = read_json(root / "metrics.json", "metrics", error=ModelFileError)
    return BuildResult(root, tuple(ran), tuple(skipped), metrics)


def validate_built(root: str | Path) -> dict[str, Any]:
    """:func:`validate` of a finished build folder, from the study file it records (under its lock)."""
    root = Path(root)
    study = load_built_study(root)
    if not (root / "gsbm.npz").is_file():
        raise StudyError(str(study.path), [f"{str(root)!r} holds no assembled GSBM (gsbm.npz); run `surrosim build "
                                           f"{study.path} --out {root}` first"])
    with study_lock(root, "surrosim validate", clean=True):
        return validate(study, root)


def bench_built(root: str | Path, *, loop_seconds: float | None = None, loop_runs: int | None = None) -> dict[str, Any]:
    """:func:`bench` of a finished build folder (full budget unless it was a quick build), under its lock."""
    root = Path(root)
    study = load_built_study(root)
    quick = bool(read_json(root / "study.json", "study record", error=ModelFileError).get("quick"))
    if not (root / "gsbm.npz").is_file():
        raise StudyError(str(study.path), [f"{str(root)!r} holds no assembled GSBM (gsbm.npz); run `surrosim build "
                                           f"{study.path} --out {root}` first"])
    with study_lock(root, "surrosim bench", clean=True):
        return bench(study, root, quick, loop_seconds=loop_seconds, loop_runs=loop_runs)


def format_validation(res: dict[str, Any]) -> str:
    """One line per scenario (its worst output) and the acceptance, as plain text."""
    lines = []
    runs = dict(res.get("scenarios", {}))
    if "free_run" in res:
        runs["long free run"] = res["free_run"]
    for name, sc in runs.items():
        o, r = max(sc["outputs"].items(), key=lambda kv: math.inf if kv[1]["max_abs_pre"] is None else kv[1]["max_abs_pre"])
        lines.append(f"{name}: {'ok' if sc['accepted'] else 'FAILS'}; worst {o} max |PRE| {_pct(r['max_abs_pre'])}, "
                     f"mean {_pct(r['mean_abs_pre'])}")
    rest = res.get("resting", {})
    lines.append("resting check: " + (f"skipped ({rest['skipped']})" if "skipped" in rest else
                                      ("passed" if rest.get("passed") else "FAILS")))
    lines.append(f"accepted: {res.get('accepted')}")
    return "\n".join(lines)


def loop_metrics(loop: dict[str, Any] | None) -> dict[str, Any] | None:
    """The real-time loop's figures of the bench: its own cost per step, the best paced run."""
    if not loop:
        return None
    best = loop["paced"][loop["best"]]
    return {"own_us": {k: v["own_us"]["p50"] for k, v in loop["free"].items()},
            "interval_us": {k: v["interval_us"]["p50"] for k, v in loop["free"].items()}, "loop": best["loop"],
            "compute_p50_us": best["compute_us"]["p50"], "compute_p99_us": best["compute_us"]["p99"],
            "misses": best["misses"], "compute_misses": best["compute_misses"], "miss_fraction": best["miss_fraction"],
            "max_lateness_us": best["lateness_us"]["max"], "compute_over_bench": loop["compute_over_bench"]}


def _metrics(study: Study, root: Path) -> dict[str, Any]:
    val = read_json(root / "validation.json", "validation", error=ModelFileError)
    ben = read_json(root / "bench.json", "bench", error=ModelFileError)
    fitr = read_json(root / "fit.json", "fit", error=ModelFileError)
    doc = {"format": 1, "study": study.name, "accepted": val.get("accepted"),
           "scenarios": {k: {o: {"max_abs_pre": v["max_abs_pre"], "mean_abs_pre": v["mean_abs_pre"]}
                             for o, v in s["outputs"].items()} for k, s in val["scenarios"].items()},
           "speedup": ben.get("speedup"), "speedup_vs_coarse": ben.get("speedup_vs_coarse"),
           "gsbm_median_us": ben["gsbm"]["median_us"], "gsbm_p99_us": ben["gsbm"]["p99_us"],
           "startup_s": {k: v["first_step_s"] for k, v in (ben.get("startup") or {}).items() if "first_step_s" in v},
           "loop": loop_metrics(ben.get("loop")),
           "batch_steps_per_second": {str(r["instances"]): r["instance_steps_per_second"]
                                      for r in (ben.get("batch") or {}).get("scaling", [])},
           "reference_median_us": ben["reference"]["median_us"],
           "overrides": {k: s["override"] for k, s in fitr["submodels"].items() if s.get("override")},
           "maps": {f"{k}+{i}": {"kind": m["kind"], "family": m["chosen"].get("family"), "stride": m["stride"],
                                 "outputs": m["outputs"]} for k, s in fitr["submodels"].items()
                    for i, m in enumerate(s["maps"])}}
    write_json(root / "metrics.json", doc)
    return doc


def format_loop(lp: dict[str, Any]) -> str:
    """One line on the real-time loop (what :func:`loop_metrics` keeps)."""
    own = ", ".join(f"{v:.2f} us {k}" for k, v in lp["own_us"].items())
    step = ", ".join(f"{v:.2f} us {k}" for k, v in lp["interval_us"].items())
    return (f"real-time loop ({lp['loop']}): start to next start {step}, the loop's own part {own}; GSBM compute p50 {lp['compute_p50_us']:.1f} us "
            f"({lp['compute_over_bench']:.2f}x the bench median), p99 {lp['compute_p99_us']:.1f} us; misses "
            f"{lp['misses']} ({lp['miss_fraction']:.2%}; {lp['compute_misses']} by the step itself), "
            f"max lateness {lp['max_lateness_us']:.0f} us")


def format_batch(rates: dict[str, float]) -> str:
    """One line on the batch path: instance-steps per second per batch size."""
    return "batch: " + ", ".join(f"{n} at once {v / 1e6:.3g} M" for n, v in rates.items()) + " instance-steps/s"


def format_metrics(res: BuildResult) -> str:
    """A plain-text summary of a build: stages, acceptance per scenario, speed."""
    m = res.metrics or {}
    lines = [f"built {res.root} (ran: {', '.join(res.ran) or 'nothing'}; already done: {', '.join(res.skipped) or 'none'})"]
    for name, outs in (m.get("scenarios") or {}).items():
        worst = max(outs.items(), key=lambda kv: kv[1]["max_abs_pre"] if kv[1]["max_abs_pre"] is not None else math.inf)
        lines.append(f"  {name}: worst {worst[0]} max |PRE| {_pct(worst[1]['max_abs_pre'])}, "
                     f"mean {_pct(worst[1]['mean_abs_pre'])}")
    if m:
        lines.append(f"accepted: {m.get('accepted')}; GSBM {m.get('gsbm_median_us', float('nan')):.1f} us median per step, "
                     f"{m.get('speedup') or float('nan'):.1f}x the reference"
                     + (f", {m['speedup_vs_coarse']:.1f}x the fastest accurate coarsened reference"
                        if m.get("speedup_vs_coarse") else ", no coarsened reference met the acceptance"))
        if m.get("startup_s"):
            lines.append("a new process reaches its first step in " +
                         ", ".join(f"{v:.1f} s {k}" for k, v in m["startup_s"].items()) +
                         " (cold: the step compiles; warm: loaded from the cache)")
        if m.get("loop"):
            lines.append(format_loop(m["loop"]))
        if m.get("batch_steps_per_second"):
            lines.append(format_batch(m["batch_steps_per_second"]))
        if m.get("overrides"):
            lines.append(f"overrides: {m['overrides']}")
    samp = res.root / "sample.json"
    if samp.is_file():
        sdoc = read_json(samp, "sample report", error=ModelFileError) or {}
        if sdoc.get("failed"):
            first = next(iter(sdoc["failed"].items()))
            lines.append(f"warning: the reference failed in {len(sdoc['failed'])} of {len(sdoc.get('runs', []))} "
                         f"training runs, left out (campaign.max_failed = {sdoc.get('max_failed')}); first: "
                         f"{first[0]}: {first[1][:200]}")
        cov = sdoc.get("coverage", {})
        for c, v in cov.items():
            if v.get("warn"):
                lines.append(f"warning: {v['fullest_bin_share']:.0%} of the training rows put {c} in one of "
                             f"{COVERAGE_BINS} bins of [{v['min']:.4g}, {v['max']:.4g}]: the campaign samples "
                             f"one state most of its time")
    return "\n".join(lines)


def _pct(v: Any) -> str:
    return "inf" if v is None else f"{v:.2f} %"
