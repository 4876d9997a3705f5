"""Sampling the reference vehicle (paper 5.3): the campaign's runs, one training set per submodel, a summary.

:func:`sample_vehicle` saves the training campaign as scenario files, runs the reference over
them with every signal and state recorded (``surrosim.sampling.sample_runs``: process pool or
Dask, resumable Parquet parts), cuts each submodel's training rows out of the same runs and
writes them as Parquet with their metadata, plus a JSON summary and a coverage figure. The
columns are documented in ``docs/sampling-vehicle.md``.
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._jsonio import read_json, write_json
from .._lock import writes_study
from ..decompose import Decomposition, decompose
from ..errors import ModelFileError, ValidationError
from ..sampling import SampleRun, config_hash, read_dataset, sample_runs, training_set, write_part
from ..sampling import Scenario as RunScenario
from ..system import System
from ..vehicle import VehicleModel, build_reference, load_scenario, save_scenario
from ..vehicle._params import load_param_file
from ..vehicle.campaign import TABLE2_RANGES, check_separation, scenario_seed, training_campaign
from ..vehicle.scenario import Scenario

__all__ = ["sample_vehicle", "SampleResult", "VehicleSampler", "make_vehicle_sampler", "simulate_vehicle",
           "submodel_columns", "COVERAGE_COLUMNS"]

log = logging.getLogger(__name__)
_DT_IN = 1e-3  # interval of the scenario inputs handed to sample_runs (s)
#: Recorded columns that show the coverage of each Table 2 range: (columns, scale to the range's unit).
COVERAGE_COLUMNS = {"speed": (("longitudinal_velocity",), 3.6), "brake_torque": (("brake_torque",), 1.0),
                    "steering_wheel_angle_deg": (("steering_wheel_angle",), 180.0 / np.pi),
                    "road_input": (("road_height_fl", "road_height_fr", "road_height_rl", "road_height_rr"), 1.0),
                    "throttle": (("throttle",), 1.0)}


# ------------------------------------------------------------------------- the sampled model
class VehicleSampler:
    """The reference System at one step, built once per worker process; :func:`simulate_vehicle` runs it.

    A VehicleModel is made per scenario around the shared System (its road differs), which
    reuses the compiled step.
    """

    def __init__(self, dt: float = _DT_IN):
        self.system = build_reference(dt=float(dt))
        self.dt = self.system.dt


def make_vehicle_sampler(dt: float = _DT_IN) -> VehicleSampler:
    """Module-level factory for ``sample_runs`` (``make_model(dt=...)``)."""
    return VehicleSampler(dt)


_FILES: dict[str, Scenario] = {}


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def simulate_vehicle(sampler: VehicleSampler, scenario: RunScenario) -> Any:
    """Run one campaign scenario on the reference: its road from the scenario file, its start speed.

    ``scenario.meta`` names the file (``scenario_file``) and its SHA-256 (``scenario_sha256``).
    """
    path = str(scenario.meta["scenario_file"])
    key = f"{path}#{scenario.meta['scenario_sha256']}"
    if key not in _FILES:
        if _file_sha(Path(path)) != scenario.meta["scenario_sha256"]:
            raise ValidationError(f"simulate_vehicle: scenario file {path!r} changed since the campaign was saved.")
        _FILES[key] = load_scenario(path)
    sc = _FILES[key]
    model = VehicleModel(sc.road, system=sampler.system)
    model.reset(scenario.inputs[0], initial_speed=sc.initial_speed)
    return model.simulate(scenario.inputs)


# ------------------------------------------------------------------------- training columns
def _port_columns(system: System) -> dict[str, tuple[str, ...]]:
    return {p.name: tuple(p.columns) for p in system.signals}


def submodel_columns(decomposition: Decomposition, system: System) -> dict[str, dict[str, list[str]]]:
    """Recorded columns of every submodel, by role.

    Returns
    -------
    dict
        ``{submodel name: {"members", "external", "coupled", "torn", "outputs", "states"}}``:
        member names, then flat signal columns of its external inputs, coupled inputs (read
        within the step from earlier submodels), torn inputs (from the previous step), its
        outputs, and its members' state columns ``<subsystem>.<state>``.
    """
    cols = _port_columns(system)

    def flat(ports: Sequence[str]) -> list[str]:
        return list(dict.fromkeys(c for p in ports for c in cols[p]))

    out = {}
    for s in decomposition.submodels:
        states = [f"{m}.{x}" for m in s.members for x in system.subsystem(m).state_names()]
        out[s.name] = {"members": list(s.members), "external": flat(s.external_inputs),
                       "coupled": flat([p for _, p in s.coupled_inputs if p is not None]),
                       "torn": flat([t.port for t in s.torn_inputs]), "outputs": flat(s.outputs), "states": states}
    return out


def _training_frame(df: Any, roles: dict[str, list[str]]) -> tuple[Any, dict[str, Any]]:
    lead = roles["external"] + roles["coupled"]
    now = list(dict.fromkeys(roles["external"] + roles["coupled"] + roles["torn"] + roles["outputs"] + roles["states"]))
    targets = roles["outputs"] + roles["states"]
    ts = training_set(df, inputs=now, outputs=targets + lead, output_lags=0)
    nt = len(targets)
    frame = ts.to_frame()
    features = list(ts.feature_names) + list(ts.target_names[nt:])
    layout = {"features": features, "targets": list(ts.target_names[:nt]),
              "feature_roles": {"external": roles["external"], "coupled": roles["coupled"], "torn": roles["torn"],
                                "outputs": roles["outputs"], "states": roles["states"],
                                "lead": list(ts.target_names[nt:])},
              "members": roles["members"], "rows": int(ts.X.shape[0])}
    return frame[["scenario", "dt", "time", *features, *layout["targets"]]], layout


def _stored_meta(path: Path) -> dict[str, Any] | None:
    import pyarrow.parquet as pq

    try:
        md = pq.read_schema(path).metadata or {}
        return json.loads(md[b"surrosim"])
    except (OSError, KeyError, ValueError):
        return None


# ------------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class SampleResult:
    """What :func:`sample_vehicle` wrote.

    Attributes
    ----------
    root : Path
        The output folder.
    dataset : Path
        Dataset folder (Parquet part per scenario and step, ``manifest.json``).
    scenario_files : tuple of Path
        One scenario file per campaign scenario (replay with ``surrosim simulate``).
    training : dict of str to Path
        ``training/<submodel>.parquet`` per submodel.
    summary : dict
        Also in ``summary.json``: scenarios, rows per submodel, coverage of each Table 2 range.
    run : SampleRun
        The sampling run (parts written and skipped, timings).
    """

    root: Path
    dataset: Path
    scenario_files: tuple[Path, ...]
    training: dict[str, Path]
    summary: dict[str, Any]
    run: SampleRun
    histograms: dict[str, Any] = field(default_factory=dict, repr=False)

    def write_summary_figure(self, path: str | Path) -> Path:
        """Histogram of each Table 2 input over every sampled step, against its range; returns the path."""
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        names = list(TABLE2_RANGES)
        fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.0), constrained_layout=True)
        for ax, name in zip(axes, names, strict=True):
            lo, hi, unit = TABLE2_RANGES[name]
            h = self.histograms[name]
            edges = np.asarray(h["edges"])
            ax.stairs(h["counts"], edges, fill=True)
            ax.axvline(lo, color="k", ls="--")
            ax.axvline(hi, color="k", ls="--")
            cov = self.summary["coverage"][name]["bins_hit"]
            ax.set_title(f"{name}\n{100 * cov:.0f} % of range bins hit", fontsize=9)
            ax.set_xlabel(unit)
            ax.set_yscale("log")
        fig.suptitle("Sampled inputs against the Table 2 ranges (dashed)", fontsize=10)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
        fig.savefig(tmp, dpi=120)
        plt.close(fig)
        tmp.replace(path)
        return path


def _coverage(df: Any, bins: int = 20) -> tuple[dict[str, Any], dict[str, Any]]:
    cov, hist = {}, {}
    for name, (cols, scale) in COVERAGE_COLUMNS.items():
        lo, hi, unit = TABLE2_RANGES[name]
        v = np.concatenate([df[c].to_numpy(dtype=np.float64) for c in cols]) * scale
        counts, edges = np.histogram(np.clip(v, lo, hi), bins=bins, range=(lo, hi))
        cov[name] = {"unit": unit, "range": [lo, hi], "min": float(v.min()), "max": float(v.max()),
                     "bins_hit": float(np.mean(counts > 0)), "outside": int(np.sum((v < lo) | (v > hi))),
                     "columns": list(cols)}
        hist[name] = {"edges": edges.tolist(), "counts": counts.tolist()}
    return cov, hist


# ------------------------------------------------------------------------------- the stage
def _campaign(root: Path, seed: int, quick: bool, campaign: Sequence[Scenario] | None,
              params_sha: str) -> tuple[list[Scenario], list[Path]]:
    folder = root / "scenarios"
    index = folder / "campaign.json"
    key = {"seed": seed, "quick": quick, "params_sha256": params_sha}
    if campaign is None and index.is_file():
        doc = read_json(index, "campaign index", error=ModelFileError)
        if isinstance(doc, dict) and doc.get("key") == key and isinstance(doc.get("files"), list) \
                and all(isinstance(f, str) for f in doc["files"]):
            files = [folder / f for f in doc["files"]]
            if all(f.is_file() for f in files):
                log.info("sample_vehicle: reusing the saved campaign (%d scenario files).", len(files))
                return [load_scenario(f) for f in files], files
    scenarios = list(campaign) if campaign is not None else training_campaign(seed=seed, quick=quick)
    if campaign is not None:
        check_separation(scenarios)
    names = [s.name for s in scenarios]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValidationError(f"sample_vehicle: scenario names {dup} are used more than once (each becomes a file).")
    files = [save_scenario(s, folder / f"{s.name}.json") for s in scenarios]
    if campaign is None:
        write_json(index, {"key": key, "files": [f.name for f in files]})
    return scenarios, files


@writes_study("sample", create=True)
def sample_vehicle(out_dir: str | Path, *, decomposition: Decomposition | None = None,
                   campaign: Sequence[Scenario] | None = None, dt_list: Sequence[float] = (0.001,),
                   workers: int | None = None, scheduler: Any = None, seed: int = 1, quick: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> SampleResult:
    """Sample the reference vehicle over the training campaign and cut one training set per submodel.

    Parameters
    ----------
    out_dir : path-like
        Output folder: ``scenarios/`` (scenario files), ``dataset/`` (Parquet parts and
        manifest), ``training/<submodel>.parquet``, ``summary.json``.
    decomposition : Decomposition or None, default=None
        Submodels to cut training sets for; None: ``decompose(build_reference(),
        verify=False)`` (declared tears, lag errors not measured; pass the analysed one).
    campaign : sequence of Scenario or None, default=None
        Training scenarios (checked by ``check_separation``); None: ``training_campaign(seed=seed,
        quick=quick)``, saved and reused on a rerun.
    dt_list : sequence of float, default=(0.001,)
        Macro steps (s) to run every scenario at (the paper used 0.1, 0.01 and 0.001 s).
    workers, scheduler, progress
        As :func:`surrosim.sampling.sample_runs`: a local process pool by default, a Dask
        cluster with ``scheduler="tcp://host:8786"``; ``progress(done, total)`` counts tasks.
    seed : int, default=1
        Campaign seed (never a validation seed).
    quick : bool, default=False
        The CI campaign (a handful of 2 s scenarios).

    Returns
    -------
    SampleResult

    Notes
    -----
    The same configuration reuses the finished parts and training sets; a killed run
    resumes; a different configuration in the same folder is refused (``DatasetError``).
    """
    root = Path(out_dir)
    params_sha = config_hash(load_param_file())
    scenarios, files = _campaign(root, int(seed), bool(quick), campaign, params_sha)
    runs = [RunScenario(id=s.name, inputs=s.driver_inputs(_DT_IN), seed=scenario_seed(s), dt=_DT_IN,
                        meta={"scenario_file": str(f.resolve()), "scenario_sha256": _file_sha(f),
                              "initial_speed": float(s.initial_speed), "description": s.description})
            for s, f in zip(scenarios, files, strict=True)]
    config = {"model": "surrosim.vehicle.build_reference", "params_sha256": params_sha, "seed": int(seed),
              "quick": bool(quick), "roads": [r.meta["scenario_sha256"] for r in runs]}
    run = sample_runs(make_vehicle_sampler, runs, out_dir=root / "dataset", config=config, workers=workers,
                      scheduler=scheduler, dt_list=list(dt_list), simulate=simulate_vehicle, progress=progress)
    system = build_reference()
    if decomposition is None:
        log.warning("sample_vehicle: no decomposition given; using decompose(build_reference(), verify=False) "
                    "(declared tears, lag errors not measured).")
        decomposition = decompose(system, verify=False)
    roles = submodel_columns(decomposition, system)
    dec = decomposition.to_dict()
    dec_meta = {"submodels": dec["submodels"], "order": dec["order"], "torn": dec["torn"]}
    sha = run.dataset.config_sha256
    wanted = sorted({c for r in roles.values() for k in ("external", "coupled", "torn", "outputs", "states")
                     for c in r[k]} | {c for cols, _ in COVERAGE_COLUMNS.values() for c in cols})
    df = read_dataset(run.dataset.path, columns=["scenario", "dt", "time", *wanted])
    training, rows = {}, {}
    for name, r in roles.items():
        path = root / "training" / f"{name}.parquet"
        meta = {"dataset_config_sha256": sha, "decomposition_sha256": config_hash(dec_meta), "submodel": name}
        old = _stored_meta(path) if path.is_file() else None
        if old is not None and all(old.get(k) == v for k, v in meta.items()):
            rows[name] = int(old["layout"]["rows"])
        else:
            frame, layout = _training_frame(df, r)
            write_part(path, {c: frame[c].to_numpy() for c in frame.columns},
                       {**meta, "layout": layout, "seed": int(seed), "model": config["model"],
                        "params_sha256": params_sha, "dt_list": list(dt_list), "decomposition": dec_meta,
                        "config": config})
            rows[name] = layout["rows"]
        training[name] = path
    coverage, hist = _coverage(df)
    summary = {"scenarios": len(runs), "scenario_names": [r.id for r in runs],
               "scenario_seconds": float(sum(s.duration for s in scenarios)) * len(dt_list),
               "dt_list": list(dt_list), "parts_written": len(run.written), "parts_skipped": len(run.skipped),
               "wall_s": run.wall_s, "rows_per_submodel": rows, "coverage": coverage,
               "dataset_config_sha256": sha, "seed": int(seed)}
    write_json(root / "summary.json", summary)
    return SampleResult(root, run.dataset.path, tuple(files), training, summary, run, hist)
