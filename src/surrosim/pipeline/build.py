"""``surrosim build``: the whole pipeline on the bundled vehicle, into one study directory, resumable.

Stages, in order (:data:`STAGES`): analyze -> sample -> fit -> assemble -> refine -> validate ->
bench -> report.  Each stage records itself in ``build.json`` when it finishes (with its wall
time and the build options' hash); a rerun with the same options skips finished stages, so an
interrupted build resumes from the last finished one (and inside a stage, sampling resumes its
finished runs and fitting its fitted submodels).  Each stage has a time budget (seconds, in
:data:`BUDGETS` / :data:`QUICK_BUDGETS`): the refinement stops starting rounds past it, the
others are sized to fit it on a 2-core machine, and a stage that overran is reported.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .._checks import is_number, is_version
from .._jsonio import read_json, write_json
from .._lock import STUDY_LOCK, study_lock
from .._safeio import PART_PATTERN, remove_stale_parts
from ..errors import ModelFileError, ValidationError
from .report import write_metrics_section, write_report

__all__ = ["build_vehicle", "BuildResult", "STAGES", "BUDGETS", "QUICK_BUDGETS", "BUILD_FILE"]

log = logging.getLogger(__name__)
BUILD_FILE = "build.json"
_FORMAT = 1
STAGES = ("analyze", "sample", "fit", "assemble", "refine", "validate", "bench", "report")
#: Time budget per stage (s) of the default build on a 2-core machine (19.5 minutes in all):
#: from the measured default builds (docs/build.md), validate's 600 s free run and bench's grid
#: of coarsened references given what sample and fit do not use.  Only refine acts on its budget.
BUDGETS = {"analyze": 40, "sample": 120, "fit": 380, "assemble": 20, "refine": 240, "validate": 150, "bench": 200,
           "report": 20}
#: Budgets of ``--quick`` (3 minutes in all, a cold Numba compile included).
QUICK_BUDGETS = {"analyze": 30, "sample": 30, "fit": 60, "assemble": 10, "refine": 20, "validate": 15, "bench": 10,
                 "report": 5}
Progress = Callable[[str, int, int, str], None]


@dataclass(frozen=True)
class BuildResult:
    """What a build left: the study folder, the stage records, the report and the metrics file."""

    root: Path
    stages: dict[str, Any]
    report: Path
    metrics: Path


def _options_sha(opts: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(opts, sort_keys=True).encode()).hexdigest()


def _run_stage(name: str, root: Path, quick: bool, seed: int, workers: int | None, budget: float,
               progress: Callable[[int, int, str], None] | None, scheduler: Any = None,
               optuna_storage: str | None = None) -> dict[str, Any]:
    """Run one stage; returns what ``build.json`` records about it (besides timing).

    ``scheduler`` reaches the sample and fit stages, ``optuna_storage`` the fit stage (the
    refine stage's refits run here: its fit options are part of its resumable state)."""
    if name == "analyze":
        from .analyze import analyze_vehicle

        res = analyze_vehicle(sensitivity=not quick, seconds=3.0 if quick else None, progress=progress)
        figures = res.write_figures(root / "figures")
        doc = res.to_dict()
        write_metrics_section(root, "analysis", doc)
        write_json(root / "analysis.json", doc)
        return {"submodels": [s.get("members", s) if isinstance(s, dict) else s for s in doc.get("submodels", [])],
                "figures": sorted(str(p) for p in figures.values())}
    if name == "sample":
        from .analyze import analyze_vehicle
        from .sample import sample_vehicle

        dec = analyze_vehicle(sensitivity=False, seconds=3.0 if quick else None).decomposition
        res = sample_vehicle(root, decomposition=dec, workers=workers, scheduler=scheduler, seed=seed + 1, quick=quick,
                             progress=None if progress is None else (lambda d, t: progress(d, t, "scenario tasks")))
        res.write_summary_figure(root / "figures" / "coverage.png")
        return {"scenarios": len(res.scenario_files), "rows": res.summary.get("rows_per_submodel", {})}
    if name == "fit":
        from .fit import fit_vehicle

        res = fit_vehicle(root, quick=quick, seed=seed, progress=progress, scheduler=scheduler,
                          optuna_storage=optuna_storage)
        return {"chosen": {k: v.get("chosen", {}).get("family") for k, v in res.report["submodels"].items()},
                "excluded_scenarios": res.report.get("excluded_scenarios", [])}
    if name == "assemble":
        from .assemble import assemble_vehicle

        return {"gsbm": str(assemble_vehicle(root))}
    if name == "refine":
        from .refine import refine_vehicle

        opts = {"quick": True} if quick else {}
        res = refine_vehicle(root, max_rounds=1 if quick else 3, time_budget_s=budget, fit_options=opts, seed=seed,
                             scenarios=_quick_refinement() if quick else None, progress=progress)
        rows = [{k: v for k, v in r.items() if k != "per_scenario"} for r in res["rows"]]
        write_metrics_section(root, "refinement", {"rows": rows, "stopped": res["stopped"], "accepted": res["accepted"],
                                                   "scenarios": res["scenarios"]})
        return {"rounds": len(rows), "stopped": res["stopped"], "accepted": res["accepted"]}
    if name == "validate":
        from .validate import validate_study

        res = validate_study(root, lane_change=not quick, free_run_seconds=20.0 if quick else 600.0,
                             figures=True, progress=progress,
                             scenarios=("accel-brake", "bump") if quick else _all_validation())
        return {"accepted": res["accepted"], "scenarios_accepted": res["scenarios_accepted"],
                "resting_passed": res["resting"]["passed"]}
    if name == "bench":
        from .bench import bench_study

        res = bench_study(root, samples=200 if quick else 1000, runs=2 if quick else 4,
                          scenarios=("accel-brake",) if quick else _all_validation(), progress=progress)
        return {"speedup": res.get("speedup")}
    if name == "report":
        return {"report": str(write_report(root))}
    raise ValidationError(f"build: unknown stage {name!r}, expected one of {list(STAGES)}.")


def _all_validation() -> tuple[str, ...]:
    from ..vehicle.scenarios import VALIDATION_SCENARIOS

    return tuple(VALIDATION_SCENARIOS)


def _quick_refinement():
    from .refine import refinement_scenarios

    return refinement_scenarios(n=1, duration=3.0, launch=False)


def _read_state(path: Path) -> dict[str, Any]:
    """The build state file's document ({} when there is none); a corrupt one is refused by name."""
    if not os.path.lexists(path):
        return {}
    hint = " Delete it to run every stage again."
    try:
        state = read_json(path, "build state file", error=ModelFileError)
    except ModelFileError as exc:
        raise ModelFileError(f"{exc}{hint}") from None
    if isinstance(state, dict) and not is_version(state.get("format"), _FORMAT):
        log.info("build: %s is of another format; running every stage again.", path)
        return {}
    stages = state.get("stages") if isinstance(state, dict) else None
    if not isinstance(stages, dict) or not all(isinstance(v, dict) and is_number(v.get("wall_s"))
                                               for v in stages.values()):
        raise ModelFileError(f"build state file {str(path)!r}: expected an object with 'stages' holding "
                             f"one object with 'wall_s' per finished stage.{hint}")
    return state



def build_vehicle(out: str | Path = "runs/vehicle", *, quick: bool = False, seed: int = 0, workers: int | None = None,
                  stages: tuple[str, ...] | None = None, progress: Progress | None = None, scheduler: Any = None,
                  optuna_storage: str | None = None) -> BuildResult:
    """Run the pipeline on the bundled vehicle into ``out``; resume a build interrupted there.

    Parameters
    ----------
    out : path-like, default="runs/vehicle"
        Study directory (created).
    quick : bool, default=False
        The CI budget: short campaign, linear maps, short validation (about 3 minutes).
    seed : int, default=0
        Seed of every random choice (the campaign uses ``seed + 1``, never a validation seed).
    workers : int or None, default=None
        Local processes for sampling (default: the CPU count).
    stages : tuple of str or None, default=None
        Run only these stages (each needs the ones before it to have finished once).
    progress : callable or None, default=None
        ``progress(stage, done, total, label)``.
    scheduler : str or distributed.Client or None, default=None
        A Dask scheduler address (``"tcp://host:8786"``) or Client: sampling and the fit's
        cross-validation folds run there (the same dataset and scores as locally).
    optuna_storage : str or None, default=None
        A journal file or database URL holding the fit's Optuna trials, shared by every process
        fitting the same data. Neither option is part of the build's options: a build resumed
        with or without them goes on.

    Returns
    -------
    BuildResult
    """
    from ..surrogates.studies import check_storage_url

    check_storage_url(optuna_storage, "build: optuna_storage")
    root = Path(out)
    opts = {"quick": bool(quick), "seed": int(seed)}
    wanted = STAGES if stages is None else tuple(stages)
    bad = [s for s in wanted if s not in STAGES]
    if bad:
        raise ValidationError(f"build: stages {bad} unknown, expected some of {list(STAGES)}.")
    if root.is_dir():
        _check_study(root, opts, write=False)   # refuse before even the lock file touches the folder
    with study_lock(root, "build", hint="give another --out"):
        state = _check_study(root, opts)
        for p in remove_stale_parts(root):
            log.info("build: removed %s, left by an interrupted writer.", p)
        return _build(root, state, wanted, stages is not None, bool(quick), int(seed), workers, progress,
                      scheduler=scheduler, optuna_storage=optuna_storage)


def _check_study(root: Path, opts: dict[str, Any], *, write: bool = True) -> dict[str, Any]:
    """The build state to resume in ``root``; refuses, before anything is written, a study built otherwise.

    A new study gets its ``build.json`` (no stage finished) here, unless ``write`` is False.
    """
    sha = _options_sha(opts)
    state_path = root / BUILD_FILE
    state = _read_state(state_path)   # a corrupt one is refused by name
    if os.path.lexists(state_path):
        if not state:
            raise ValidationError(f"build: study {str(root)!r} was built by a surrosim of another {BUILD_FILE} format; "
                                  f"nothing was changed. Give another --out, or delete the study to rebuild it.")
        if state.get("options_sha256") != sha:
            was = state.get("options") if isinstance(state, dict) else None
            raise ValidationError(
                f"build: study {str(root)!r} was built with options {json.dumps(was, sort_keys=True)}, not "
                f"{json.dumps(opts, sort_keys=True)}; nothing was changed. Give another --out, or delete the study "
                f"to rebuild it with these options.")
        return state
    others = sorted(p.name for p in root.iterdir() if p.name != STUDY_LOCK and not PART_PATTERN.match(p.name))
    if others:
        raise ValidationError(f"build: {str(root)!r} holds {others[:5]}{' ...' if len(others) > 5 else ''} but no "
                              f"{BUILD_FILE}, so it is not a build study; nothing was changed. Give an empty or new "
                              f"--out.")
    state = {"format": _FORMAT, "options": opts, "options_sha256": sha, "stages": {}}
    if write:
        write_json(state_path, state)   # from now on: resumable
    return state


def _build(root: Path, state: dict[str, Any], wanted: tuple[str, ...], explicit: bool, quick: bool, seed: int,
           workers: int | None, progress: Progress | None, *, scheduler: Any = None,
           optuna_storage: str | None = None) -> BuildResult:
    state_path = root / BUILD_FILE
    stages = wanted if explicit else None
    budgets = QUICK_BUDGETS if quick else BUDGETS
    for name in STAGES:
        if name not in wanted:
            continue
        before = STAGES[:STAGES.index(name)]
        missing = [s for s in before if s not in state["stages"]]
        if missing and stages is not None:
            raise ValidationError(f"build: stage {name!r} needs {missing} finished first; run `surrosim build` "
                                  f"without --stage.")
        if name in state["stages"]:
            log.info("build: %s finished earlier (%.0f s); skipped.", name, state["stages"][name]["wall_s"])
            continue
        t0 = time.perf_counter()

        def stage_progress(done: int, total: int, label: str = "", name: str = name) -> None:
            if progress is not None:
                progress(name, done, total, label)

        stage_progress(0, 1, "starting")
        info = _run_stage(name, root, bool(quick), int(seed), workers, float(budgets[name]), stage_progress,
                          scheduler=scheduler, optuna_storage=optuna_storage)
        wall = time.perf_counter() - t0
        info.update({"wall_s": wall, "budget_s": budgets[name], "over_budget": wall > budgets[name]})
        if wall > budgets[name]:
            log.warning("build: stage %s took %.0f s, over its %d s budget.", name, wall, budgets[name])
        state["stages"][name] = info
        write_json(state_path, state)
        stage_progress(1, 1, f"done in {wall:.0f} s")
    return BuildResult(root, state["stages"], root / "report.html", root / "metrics.json")
