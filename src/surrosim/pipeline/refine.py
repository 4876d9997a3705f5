"""Refinement of the vehicle's GSBM (paper section 4, Table 3): refit where the free run deviates most.

:func:`refine_vehicle` starts from the fitted default decomposition, evaluates the GSBM in free
run on a *refinement set* (seeded scenarios kept apart from training and from the bundled
validation scenarios, which stay the final test), and while an output fails acceptance,
refines the map that produces it:

1. a static map that produces several outputs: the failing output (with its mirror partner)
   moves to a dedicated static map whose family is chosen by cross-validation among all five;
2. a map not yet escalated: its candidates widen (more families, twice the trials);
3. otherwise the output is marked exhausted and the next failing one is taken.

After each change only the changed submodel is refitted (``fit_vehicle`` skips the others by
their configuration hash) and the GSBM reassembled and re-evaluated.  It stops when every
output passes, no action is left, or a budget (rounds, surrogates, step time, seconds) is
reached.  Every round is a row of our Table 3: surrogates, step time, mean and max |PRE| of
the six paper outputs.  The state is saved in ``refine.json`` after every round, so an
interrupted refinement resumes.
"""

from __future__ import annotations

import copy
import json
import logging
import shutil
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._jsonio import read_json
from .._lock import writes_study
from .._safeio import atomic_write_text
from ..errors import ModelFileError, ValidationError
from ..evaluate import pre_summary
from ..gsbm import load_gsbm
from ..surrogates.selection import measure_latency
from ..vehicle import VehicleModel, build_reference
from ..vehicle.campaign import launch_scenario
from ..vehicle.model import PAPER_OUTPUTS
from ..vehicle.road import ROAD_COLUMNS
from ..vehicle.scenario import Scenario
from ..vehicle.scenarios import VALIDATION_SEEDS, random_scenario
from .assemble import GSBM_FILE, VehicleGSBM, assemble_vehicle, simulate_gsbm
from .fit import STEP_CONFIGS, fit_vehicle
from .mirror import mirror_groups

__all__ = ["refine_vehicle", "refinement_scenarios", "evaluate_free_run", "gsbm_step_us", "REFINE_FILE"]

log = logging.getLogger(__name__)
REFINE_FILE = "refine.json"
_FORMAT = 1
#: Families a widened map chooses among (MARS is left out: its pruning pass on the
#: vehicle's 30-feature regressors costs minutes per fold).
WIDE_FAMILIES = ("Polynomial", "ANN", {"family": "Kriging", "max_points": 300})
Progress = Callable[[int, int, str], None]


def refinement_scenarios(seed: int = 7, *, n: int = 3, duration: float = 15.0, launch: bool = True) -> list[Scenario]:
    """Seeded random runs (and a launch) for refinement: never a validation seed nor a training scenario.

    The training campaign derives its seeds from its own ``seed`` (``SeedSequence``); these use
    ``10_000 + seed * 100 + k``, a range the campaign's 32-bit draws would hit by chance only.
    The launch (standstill to 22 m/s on a +7 deg grade, braking from 8 s) is no campaign recipe.
    """
    out = [launch_scenario("refine-launch", 22.0, 7.0, 8.0, duration=duration)] if launch else []
    for k in range(n):
        s = 10_000 + int(seed) * 100 + k
        if s in VALIDATION_SEEDS:
            raise ValidationError(f"refinement_scenarios: seed {s} is a validation seed; choose another seed.")
        out.append(random_scenario(s, model_factory=lambda: VehicleModel(False), duration=duration, name=f"refine-{k}"))
    return out


def evaluate_free_run(study_dir: str | Path, scenarios: Sequence[Scenario], *,
                      outputs: Sequence[str] = PAPER_OUTPUTS) -> dict[str, Any]:
    """|PRE| of the GSBM's free run (road fed from the reference run) over ``scenarios``.

    Returns ``{"per_scenario": {name: [PreSummary dicts]}, "pre": {output: {"mean_abs_pre",
    "max_abs_pre"}}}``: per output the mean over scenarios of the mean |PRE| and the largest max.
    """
    ref_sys = build_reference()
    model = VehicleGSBM(study_dir, road_mode="fed")
    per: dict[str, list[dict[str, Any]]] = {}
    for sc in scenarios:
        ref = VehicleModel(sc.road, system=ref_sys, initial_speed=sc.initial_speed)
        frame = ref.simulate(sc.driver_inputs(ref.dt)).to_frame()
        df = simulate_gsbm(model, sc, road_mode="fed", road_inputs=frame[list(ROAD_COLUMNS)].to_numpy(),
                           check_finite=False)   # a diverging candidate is scored, not refused
        n = min(len(df), len(frame))
        y = frame[list(outputs)].to_numpy()[:n]
        y_hat = np.nan_to_num(df[list(outputs)].to_numpy()[:n], nan=1e30)
        per[sc.name] = [p.to_dict() for p in pre_summary(y, y_hat, outputs)]
    pre = {}
    for j, o in enumerate(outputs):
        pre[o] = {"mean_abs_pre": float(np.mean([per[s][j]["mean_abs_pre"] for s in per])),
                  "max_abs_pre": float(np.max([per[s][j]["max_abs_pre"] for s in per]))}
    return {"per_scenario": per, "pre": pre}


def gsbm_step_us(study_dir: str | Path, repeats: int = 2000) -> tuple[float, float]:
    """Median and p99 (µs) of one compiled GSBM step (the cascade alone, after warm-up)."""
    g = load_gsbm(Path(study_dir) / "models" / GSBM_FILE)
    g.reset()
    c = g._c
    return measure_latency(c.step, n=repeats)


def _fit_doc(root: Path) -> dict[str, Any]:
    doc = read_json(root / "fit.json", "fit report", error=ModelFileError)
    if not isinstance(doc, dict):
        raise ModelFileError(f"fit report {str(root / 'fit.json')!r}: holds a {type(doc).__name__}, expected an object.")
    return doc


def _producer(fit_doc: dict[str, Any], output: str) -> tuple[str, int] | None:
    for name, entry in fit_doc.get("submodels", {}).items():
        for k, m in enumerate(entry.get("maps", [])):
            if output in m.get("outputs", []):
                return name, k
    return None


def _members_of(fit_doc: dict[str, Any], name: str) -> tuple[str, ...]:
    return tuple(sorted(fit_doc["submodels"][name]["members"]))


def _action(configs: dict[str, Any], fit_doc: dict[str, Any], output: str) -> str | None:
    """Change ``configs`` (members key -> config) to refine ``output``; the action's description or None."""
    where = _producer(fit_doc, output)
    if where is None:
        return None
    name, k = where
    key = "|".join(_members_of(fit_doc, name))
    cfg = configs[key]
    spec = cfg["maps"][k]
    produced = fit_doc["submodels"][name]["maps"][k]["outputs"]
    group = next(g for g in mirror_groups(produced) if output in g)
    if spec.get("kind") == "static" and len(group) < len(produced):
        spec["outputs"] = [c for c in produced if c not in group]
        cfg["maps"].append({"kind": "static", "outputs": group, "symmetric": True, "families": list(WIDE_FAMILIES)})
        return f"{name}: {', '.join(group)} split into a dedicated static map (family by CV)"
    if spec.get("widen") is False or (int(spec.get("stride", 1)) == 1 and spec.get("kind", "dynamic") == "dynamic"):
        # a map at every step trains on every data row (~10^6), a fine-strided one on 10^5: a wider
        # search is out of any budget (the configuration says so with "widen": False)
        return None
    if not spec.get("widened"):
        spec["families"] = list(WIDE_FAMILIES)
        spec["n_trials"] = 2 * int(spec.get("n_trials") or 1)
        spec["widened"] = True
        return f"{name} map {k}: candidates widened to Polynomial, ANN, Kriging (300 centres), {spec['n_trials']} trials"
    return None


def _configs_from(raw: dict[str, Any]) -> dict[tuple[str, ...], dict[str, Any]]:
    return {tuple(k.split("|")): v for k, v in raw.items()}


@writes_study("refine")
def refine_vehicle(study_dir: str | Path, *, acceptance: Sequence[float] = (20.0, 10.0), max_rounds: int = 3,
                   max_surrogates: int = 12, max_step_us: float = 50.0, time_budget_s: float | None = None,
                   scenarios: Sequence[Scenario] | None = None, fit_options: dict[str, Any] | None = None,
                   seed: int = 0, revert_worse: bool = True, progress: Progress | None = None) -> dict[str, Any]:
    """Refine the study's GSBM until the six paper outputs pass on the refinement set, or a budget stops it.

    Parameters
    ----------
    study_dir : path-like
        A sampled study (``training/``); fitted and assembled here if needed.
    acceptance : (float, float), default=(20.0, 10.0)
        Largest max |PRE| and mean |PRE| (%) an output may have (paper).
    max_rounds : int, default=3
        Refinement rounds after round 0 (the default fit).
    max_surrogates : int, default=12
        Largest number of maps in the GSBM.
    max_step_us : float, default=50.0
        Largest median GSBM step (µs); a round above it is kept in the table but ends the loop.
    time_budget_s : float or None, default=None
        Stop starting new rounds after this many seconds.
    scenarios : sequence of Scenario or None, default=None
        The refinement set (default :func:`refinement_scenarios`).
    fit_options : dict or None, default=None
        Keyword arguments of :func:`~surrosim.pipeline.fit.fit_vehicle` (``n_trials``, ``cv``,
        ``timeout``, ``quick``, ...).
    seed : int, default=0
    revert_worse : bool, default=True
        Undo a round that does not lower the total excess over acceptance (see Notes).
    progress : callable or None, default=None

    Returns
    -------
    dict
        ``rows`` (Table 3: ``round``, ``action``, ``n_surrogates``, ``step_us``, ``step_p99_us``,
        ``pre`` {output: mean/max}; a refinement round also ``target``, the output it was for,
        and ``reverted`` when undone), ``accepted``, ``stopped`` (why), ``configs``, ``scenarios``.

    Notes
    -----
    With ``revert_worse``, a round is kept only if it lowers the total excess over acceptance,
    the sum over the six outputs of ``max(0, max|PRE| / 20 % - 1) + max(0, mean|PRE| / 10 % - 1)``
    on the refinement set; otherwise its maps, ``fit.json`` and configuration go back to the
    previous round's and its output gets no further action.  On by default: a default build kept
    a widened vx/vy/r map whose free run fell apart on the refinement set (yaw rate max 12.7 ->
    145 %), and the validation set fell apart with it.  The set is small, so it can also veto a
    change the validation set would have liked (an earlier build: vx max 44.6 -> 95 % on its
    hill launch while random-38s roll went 20.6 -> 13.6 %); docs/build.md has both.
    """
    root = Path(study_dir)
    amax, amean = (float(a) for a in acceptance)
    t_start = time.perf_counter()
    opts = dict(fit_options or {})
    state_path = root / REFINE_FILE
    state = read_json(state_path, "refinement state", error=ModelFileError) if state_path.is_file() else {}
    state = state if isinstance(state, dict) else {}
    if state.get("format") != _FORMAT or state.get("acceptance") != [amax, amean] or state.get("fit_options") != opts:
        state = {"format": _FORMAT, "acceptance": [amax, amean], "fit_options": opts, "rows": [], "exhausted": [],
                 "configs": {"|".join(k): copy.deepcopy(v) for k, v in STEP_CONFIGS.items()}, "stopped": None}
    sc = list(scenarios) if scenarios is not None else refinement_scenarios(seed)
    state["scenarios"] = [s.name for s in sc]

    def save() -> None:
        atomic_write_text(state_path, json.dumps(state, indent=1) + "\n")

    def round_row(r: int, action: str) -> dict[str, Any]:
        kw = dict(opts)
        if r > 0 and time_budget_s is not None and "timeout" not in kw:
            # Optuna stops starting trials past this (per family); the refit itself is not cut
            kw["timeout"] = max(10.0, (time_budget_s - (time.perf_counter() - t_start)) / len(WIDE_FAMILIES))
        fit_vehicle(root, configs=_configs_from(state["configs"]), seed=seed, **kw)
        assemble_vehicle(root)
        ev = evaluate_free_run(root, sc)
        med, p99 = gsbm_step_us(root)
        n_maps = len(load_gsbm(root / "models" / GSBM_FILE).stages)
        return {"round": r, "action": action, "n_surrogates": n_maps, "step_us": med, "step_p99_us": p99,
                "pre": ev["pre"], "per_scenario": ev["per_scenario"]}

    def excess(row: dict[str, Any]) -> float:
        """Total excess over acceptance of the six outputs (0 when all pass): what a round must lower."""
        return float(sum(max(0.0, p["max_abs_pre"] / amax - 1.0) + max(0.0, p["mean_abs_pre"] / amean - 1.0)
                         for p in row["pre"].values()))

    def kept() -> dict[str, Any]:
        return next(row for row in reversed(state["rows"]) if not row.get("reverted"))

    backup = root / ".refine-backup"

    def snapshot() -> None:   # the fitted maps and fit.json a reverted round goes back to
        if backup.exists():
            shutil.rmtree(backup)
        shutil.copytree(root / "models", backup / "models")
        shutil.copy2(root / "fit.json", backup / "fit.json")

    def restore() -> None:
        for f in (root / "models").glob("*.npz"):
            if not (backup / "models" / f.name).exists():
                f.unlink()
        for f in (backup / "models").iterdir():
            shutil.copy2(f, root / "models" / f.name)
        shutil.copy2(backup / "fit.json", root / "fit.json")

    def failing(row: dict[str, Any]) -> list[str]:
        bad = [(max(p["max_abs_pre"] / amax, p["mean_abs_pre"] / amean), o) for o, p in row["pre"].items()
               if p["max_abs_pre"] > amax or p["mean_abs_pre"] > amean]
        return [o for _, o in sorted(bad, reverse=True)]

    total = max_rounds + 1
    if not state["rows"]:
        if progress:
            progress(0, total, "round 0: default decomposition")
        state["rows"].append(round_row(0, "default decomposition and maps"))
        save()
    while state["stopped"] is None:
        last = kept()
        r = state["rows"][-1]["round"] + 1
        bad = [o for o in failing(last) if o not in state["exhausted"]]
        if not failing(last):
            state["stopped"] = "every output passes"
        elif r > max_rounds:
            state["stopped"] = f"round budget ({max_rounds}) reached"
        elif last["n_surrogates"] >= max_surrogates:
            state["stopped"] = f"surrogate budget ({max_surrogates}) reached"
        elif last["step_us"] > max_step_us:
            state["stopped"] = f"step time {last['step_us']:.1f} us above the {max_step_us:g} us budget"
        elif time_budget_s is not None and time.perf_counter() - t_start > time_budget_s:
            state["stopped"] = f"time budget ({time_budget_s:g} s) reached"
        else:
            action = None
            fit_doc = _fit_doc(root)
            before = copy.deepcopy(state["configs"])
            for o in bad:
                action = _action(state["configs"], fit_doc, o)
                if action is not None:
                    break
                state["exhausted"].append(o)
            if action is None:
                state["stopped"] = "no refinement action left for the failing outputs " + ", ".join(failing(last))
            else:
                if progress:
                    progress(r, total, f"round {r}: {action}")
                log.info("refine: round %d: %s", r, action)
                if revert_worse:   # only a round that may be undone needs the copy
                    snapshot()
                row = round_row(r, action)
                row["target"] = o
                if revert_worse and excess(row) >= excess(last):
                    # a change that does not lower the total excess over acceptance is undone: the
                    # maps, fit.json and configuration go back, and this output has no action left
                    restore()
                    assemble_vehicle(root)
                    state["configs"] = before
                    state["exhausted"].append(o)
                    row["reverted"] = True
                    row["action"] += (f" (reverted: total excess over acceptance {excess(last):.2f} -> "
                                      f"{excess(row):.2f})")
                    log.info("refine: round %d reverted (excess %.2f -> %.2f)", r, excess(last), excess(row))
                state["rows"].append(row)
        save()
    if backup.exists():
        shutil.rmtree(backup)
    if progress:
        progress(total, total, state["stopped"])
    state["accepted"] = not failing(kept())
    save()
    return state
