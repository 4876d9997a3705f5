"""``surrosim init``: a commented study file for a system, its inputs taken from the ports.

``init_study(factory, out)`` writes one for a system factory; ``init_fmu_study(fmus, out)`` one
for co-simulation FMUs (``surrosim init --fmu a.fmu --fmu b.fmu``): every input, output, unit,
range, parameter and state listed, outputs connected to inputs of the same name across FMUs
(each connection listed), the rest external, and held-out validation scenarios drawn apart from
training (docs/study-format.md, "surrosim init --fmu").
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._safeio import atomic_write_text
from ..errors import StudyError, SurrosimError
from ..sampling import design
from ..sampling.signals import GENERATOR_KINDS
from ..surrogates.registry import DEFAULT_FAMILIES
from .fmus import ConnectionSpec, FMUSpec, wire_fmus
from .spec import _FACTORY, FORMAT, VERSION, SystemSpec

__all__ = ["init_study", "study_text", "init_fmu_study", "fmu_study_text", "HELD_OUT_SEED"]


def _toml_str(s: str) -> str:
    return json.dumps(s)   # a JSON string is a valid TOML basic string


def study_text(factory: str, *, name: str | None = None, folder: Path | None = None, rel: str = ".") -> str:
    """The text of a study file for ``factory``: every external input with its unit and range,
    every output listed with a floor, the campaign and checks at defaults; ``rel`` is the factory's
    folder relative to the study file."""
    if not isinstance(factory, str) or not _FACTORY.match(factory):
        raise StudyError("(init)", [f"--system {factory!r}: expected 'package.module:function'"])
    folder = (folder or Path.cwd()).resolve()
    spec = SystemSpec(factory=factory, path=(folder,))
    try:
        system = spec.build()
    except (ImportError, AttributeError, TypeError) as exc:
        raise StudyError("(init)", [f"--system {factory!r} cannot be imported and called: {exc}"]) from None
    except SurrosimError as exc:
        raise StudyError("(init)", [f"--system {factory!r} raised {type(exc).__name__}: {exc}"]) from None
    name = name or re.sub(r"[^A-Za-z0-9_.-]", "-", factory.partition(":")[0].rsplit(".", 1)[-1])
    lines = [
        "# surrosim study file (docs/study-format.md), written by `surrosim init`.",
        "# Build it with: surrosim build <this file>",
        f'format = "{FORMAT}"',
        f"version = {VERSION}",
        f"name = {_toml_str(name)}",
        'description = ""',
        "",
        "[system]",
        f"factory = {_toml_str(factory)}",
        "# folders put on sys.path while the factory is imported, relative to this file",
        f"path = [{_toml_str(rel)}]",
        "# params = \"params.json\"   # a parameter file passed as factory(params=...)",
        f"dt = {system.dt!r}   # macro step, s",
        "",
        "[decomposition]",
        'tear = "measured"   # tear state-carried loop couplings whose lag error (max |PRE| %) <= threshold',
        "threshold = 1.0",
        "",
        "# External inputs: unit and range from the ports; rate_limit (unit/s) and rest are yours to set.",
        f"# excite: which generators the training campaign uses, of {', '.join(GENERATOR_KINDS)}.",
    ]
    for p in system.external_inputs:
        lo, hi = p.range if p.range is not None else (None, None)
        for c in p.columns:
            lines += ["", f"[inputs.{c}]", f"unit = {_toml_str(p.unit)}" + (f"   # {p.doc}" if p.doc else "")]
            if lo is None:
                lines.append("range = [0.0, 1.0]   # the port declares no range: set the range the GSBM must cover")
            else:
                lines.append(f"range = [{float(lo)!r}, {float(hi)!r}]")
            lines.append('excite = ["aprbs", "chirp", "smooth"]')
    lines += ["", "# Judged outputs, each with its PRE floor (output units; PRE divides by max(max|y|, floor)).",
              "# Every output is listed, floor 5 % of its port range: delete those you do not judge."]
    for s in system.subsystems:
        for p in s.outputs:
            floor = 0.05 * max(abs(float(p.range[0])), abs(float(p.range[1]))) if p.range is not None else 1.0
            floor = floor if floor > 0 else 1.0
            for c in p.columns:
                lines += ["", f"[outputs.{c}]   # {p.unit}, from {s.name}" + (f": {p.doc}" if p.doc else ""),
                          f"floor = {floor:.6g}"]
    lines += ["", "[campaign]", "seed = 0", "runs = 32", "duration = 30.0   # s", 'design = "lhs"', "quick_runs = 6",
              "quick_duration = 10.0", "", "[fit]", "families = " + json.dumps(list(DEFAULT_FAMILIES)),
              "trials = 1", "cv = 2", "", "[validation]",
              "# held-out scenario files (surrosim-scenario version 2), written before the first fit",
              'scenarios = []', "max_abs_pre = 20.0", "mean_abs_pre = 10.0", "free_run_seed = 1000003", "",
              "[realtime]", f"dt = {system.dt!r}", "budget_us = 100.0", ""]
    return "\n".join(lines)


def init_study(factory: str, out: str | Path, *, name: str | None = None) -> Path:
    """Write :func:`study_text` to ``out`` (never over an existing file)."""
    out = Path(out)
    if out.exists():
        raise StudyError(str(out), ["exists already; `surrosim init` does not overwrite a study file"])
    rel = os.path.relpath(Path.cwd().resolve(), out.resolve().parent)
    text = study_text(factory, name=name, rel=rel)
    return atomic_write_text(out, text)


#: Seed of the held-out scenarios ``init --fmu`` writes: apart from training (``campaign.seed`` 0
#: to 2) and from the long free run (``validation.free_run_seed`` 1000003).
HELD_OUT_SEED = 2_000_003
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(name: str) -> str:
    """A TOML key: bare where it can be, else quoted."""
    return name if _BARE.match(name) else _toml_str(name)


def _num(x: float) -> str:
    return repr(float(x))


def _guess_range(v: Any) -> tuple[float, float, str]:
    """A variable's declared ``[min, max]``, or one around its start value (said in the comment)."""
    if v.min is not None and v.max is not None and v.min < v.max:
        return float(v.min), float(v.max), ""
    if v.type == "Boolean":
        return 0.0, 1.0, "Boolean: false or true"
    s = v.start
    if s is not None and s != 0 and math.isfinite(s):
        lo, hi = sorted((0.5 * s, 2.0 * s))
        return lo, hi, f"the FMU declares no min/max: half to twice its start value {s:g}; set the range to cover"
    return -1.0, 1.0, "the FMU declares no min/max (and no nonzero start): set the range to cover"


def _start_range(v: Any) -> tuple[float, float, str]:
    if v.min is not None and v.max is not None and v.min < v.max:
        return float(v.min), float(v.max), ""
    s = float(v.start or 0.0)
    w = max(abs(s), 1.0)
    return s - w, s + w, f"the FMU declares no min/max: its start value {s:g} +/- {w:g}; set the range to cover"


def fmu_study_text(fmus: Sequence[str | Path], *, folder: Path, name: str | None = None,
                   scenarios: int = 4) -> tuple[str, dict[str, dict[str, Any]]]:
    """The study file for the FMUs ``fmus`` (its paths relative to ``folder``) and its held-out scenarios.

    Returns ``(text, {file name: scenario document})``; the scenario files go to
    ``folder/validation/``. Every problem with the FMUs is raised in one StudyError.
    """
    from ..system import FMUSubsystem

    folder = folder.resolve()
    paths = [Path(f).resolve() for f in fmus]
    problems, probes = [], []
    for k, f in enumerate(paths):
        try:
            probes.append(FMUSubsystem(f))
        except SurrosimError as exc:
            problems.append(f"--fmu {str(fmus[k])!r}: {exc}")
    if problems:
        raise StudyError("(init)", problems)
    if not probes:
        raise StudyError("(init)", ["give at least one --fmu file"])
    names: list[str] = []
    for sub in probes:   # one FMU twice: its instances numbered
        n, k = sub.name, 2
        while n in names:
            n, k = f"{sub.name}_{k}", k + 1
        names.append(n)
    # outputs to inputs of the same (FMU variable) name across instances
    outs: dict[str, list[tuple[str, Any]]] = {}
    for inst, sub in zip(names, probes, strict=True):
        for p in sub.outputs:
            outs.setdefault(sub.fmu_variables[p.name], []).append((inst, p))
    conns, notes = [], []
    for inst, sub in zip(names, probes, strict=True):
        for p in sub.inputs:
            var = sub.fmu_variables[p.name]
            cands = [(a, q) for a, q in outs.get(var, []) if a != inst]
            if len(cands) > 1:
                notes.append(f"{inst}.{var}: outputs {', '.join(f'{a}.{var}' for a, _ in cands)} share its name; "
                             f"connect one by hand")
            elif cands and cands[0][1].unit != p.unit:
                notes.append(f"{inst}.{var}: {cands[0][0]}.{var} has its name but unit {cands[0][1].unit!r}, not "
                             f"{p.unit!r}; not connected")
            elif cands:
                conns.append(ConnectionSpec(f"{cands[0][0]}.{var}", f"{inst}.{var}"))
    dts = [s.default_step for s in probes if s.default_step]
    dt = min(dts) if dts else 1e-3
    specs = [FMUSpec(path=f, name=n) for f, n in zip(paths, names, strict=True)]
    wiring, problems = wire_fmus(specs, conns, dt)
    if wiring is None:
        raise StudyError("(init)", problems)
    subs = {s.name: s for s in wiring.system.subsystems}
    ports = {c: p for p in wiring.system.external_inputs for c in p.columns}
    default_name = re.sub(r"[^A-Za-z0-9_.-]", "-", folder.name)[:64].strip(".-") or "fmus"
    name = name or default_name
    # runs of 10 s, or of the FMUs' own DefaultExperiment where longer (at most 60 s)
    durations = [d for d in (_experiment_length(f) for f in paths) if d is not None]
    duration = float(min(max([10.0, *durations]), 60.0))

    lines = [
        "# surrosim study file (docs/study-format.md), written by `surrosim init --fmu`.",
        "# Build it with: surrosim build <this file> [--quick]",
        f'format = "{FORMAT}"',
        f"version = {VERSION}",
        f"name = {_toml_str(name)}",
        f"description = {_toml_str('FMUs ' + ', '.join(p.name for p in paths))}",
        "",
        "[system]",
        f"dt = {_num(dt)}   # communication step, s" + ("" if dts else " (no FMU declares a DefaultExperiment stepSize)"),
    ]
    for f, inst, sub in zip(paths, names, probes, strict=True):
        rel = os.path.relpath(f, folder)
        lines += ["", "[[fmus]]", f"path = {_toml_str(rel)}   # FMI {sub.fmi_version} co-simulation, model "
                  f"{sub.model_name}", f"name = {_toml_str(inst)}"]
        settable = [v for v in sub.parameter_info.values() if v.variability in ("fixed", "tunable")]
        lines.append(f"# parameters, by the FMU's names (uncomment to set; listed at their start values): "
                     f"{len(settable) or 'none'}")
        if settable:
            lines.append("[fmus.parameters]")
        for v in settable:
            rng = f", range [{_fmt(v.min)}, {_fmt(v.max)}]" if v.min is not None or v.max is not None else ""
            unit = f" {v.unit}" if v.unit else ""
            val = _num(v.start) if v.start is not None else "0.0"
            lines.append(f"# {_key(v.name)} = {val}   # {v.type}{unit}{rng}" + (f": {v.description}" if v.description else ""))
    lines += ["", "# Connections made by init: each output to the inputs of the same name on the other FMUs."]
    if not wiring.connected:
        lines.append("# (none: no output shares its name with an input of another FMU)")
    for src, dst, sig in wiring.connected:
        lines += ["", "[[connections]]", f"from = {_toml_str(src)}", f"to = {_toml_str(dst)}   # signal {sig!r}",
                  '# tearable = "why it may be taken from the previous step"   # then decomposition.tear = "declared"']
    for n in notes:
        lines.append(f"# not connected: {n}")
    lines += ["", "[decomposition]",
              'tear = "measured"   # tear state-carried loop couplings whose lag error (max |PRE| %) <= threshold',
              "threshold = 1.0", "",
              "# External inputs: every input no connection feeds (FMI cannot say how an input moves, so each is",
              "# held constant over a run at a level the campaign's design draws: parameters exported as inputs).",
              f"# For an input that moves during a run, excite it with some of {', '.join(GENERATOR_KINDS[:-1])}.",
              "# Same-named inputs of several FMUs are one input."]
    inputs_doc: dict[str, tuple[float, float]] = {}
    for c, p in ports.items():
        refs = wiring.external[c]
        inst, _, var = refs[0].partition(".")
        v = next(x for x in subs[inst]._in_vars if x.name == var)
        lo, hi, why = _guess_range(v)
        if p.range is not None:
            lo, hi, why = float(p.range[0]), float(p.range[1]), ""
        rest = min(max(v.start if v.start is not None else lo, lo), hi)
        inputs_doc[c] = (lo, hi)
        lines += ["", f"[inputs.{c}]   # feeds {', '.join(refs)}" + (f": {p.doc}" if p.doc else ""),
                  f"unit = {_toml_str(p.unit)}", f"range = [{_num(lo)}, {_num(hi)}]" + (f"   # {why}" if why else ""),
                  f"rest = {_num(rest)}   # the FMU's start value", 'excite = ["constant"]']
    lines += ["", "# Start values drawn per run (the FMUs' continuous states whose start value can be set)."]
    starts: dict[str, tuple[float, float]] = {}
    for inst, sub in subs.items():
        for var in sub.state_variables:
            v = sub.start_info.get(var)
            if v is None:
                lines.append(f"# {inst}.{var}: its start value cannot be set (initial {sub._variables[var].initial!r})")
                continue
            lo, hi, why = _start_range(v)
            starts[f"{inst}.{var}"] = (lo, hi)
            lines += ["", f"[start.{_key(inst)}.{_key(var)}]" + (f"   # {v.description}" if v.description else ""),
                      f"range = [{_num(lo)}, {_num(hi)}]" + (f"   # {why}" if why else "")]
    if not starts:
        lines.append("# (none: no FMU declares a state whose start value can be set)")
    lines += ["", "# Judged outputs, each with its PRE floor (output units; PRE divides by max(max|y|, floor)).",
              "# Every output is listed, floor 5 % of its declared range (else 1): delete those you do not judge."]
    for inst, sub in subs.items():
        for p in sub.outputs:
            floor = 0.05 * max(abs(float(p.range[0])), abs(float(p.range[1]))) if p.range is not None else 1.0
            floor = floor if floor > 0 else 1.0
            for c in p.columns:   # an FMI 3.0 array output: one judged column per value
                lines += ["", f"[outputs.{c}]   # {p.unit}, from {inst}" + (f": {p.doc}" if p.doc else ""),
                          f"floor = {floor:.6g}"]
    dims = len(ports) + len(starts)
    runs, quick = min(max(32, 32 * dims), 2000), min(max(6, 16 * dims), 1000)
    lines += ["", f"# {dims} campaign dimensions (levels and start values): {runs} runs, {quick} with --quick.",
              "[campaign]", "seed = 0", f"runs = {runs}", f"duration = {_num(duration)}   # s", 'design = "lhs"',
              f"quick_runs = {quick}", f"quick_duration = {_num(duration)}"]
    lines.append("subsets = false   # every run draws every level (no input is left at rest)")
    lines += ["", "[fit]", "families = " + json.dumps(list(DEFAULT_FAMILIES)), "trials = 1", "cv = 2", "",
              "[validation]",
              f"# held-out scenarios written by init (levels and start values drawn with seed {HELD_OUT_SEED}, apart",
              "# from training): written before any fit; do not tune on them",
              'scenarios = ["validation/*.json"]', "max_abs_pre = 20.0", "mean_abs_pre = 10.0",
              f"free_run_duration = {_num(duration)}   # a long free run of new levels and start values",
              "free_run_seed = 1000003", "",
              "[realtime]", f"dt = {_num(dt)}", "budget_us = 100.0", ""]
    docs = _held_out(inputs_doc, starts, duration, scenarios)
    return "\n".join(lines), docs


def _fmt(x: float | None) -> str:
    return "unbounded" if x is None else f"{x:g}"


def _experiment_length(path: Path) -> float | None:
    from ..system.fmu import _fmpy

    fmpy, _, _ = _fmpy()
    exp = fmpy.read_model_description(str(path)).defaultExperiment
    if exp is None or exp.stopTime is None:
        return None
    try:
        return float(exp.stopTime) - float(exp.startTime or 0.0)
    except (TypeError, ValueError):
        return None


def _held_out(inputs: dict[str, tuple[float, float]], starts: dict[str, tuple[float, float]], duration: float,
              n: int) -> dict[str, dict[str, Any]]:
    """``n`` held-out scenarios: constant levels and start values, one LHS seeded by :data:`HELD_OUT_SEED`."""
    if n <= 0:
        return {}
    boxes = list(inputs.values()) + list(starts.values())
    pts = design(boxes, n, method="lhs", seed=HELD_OUT_SEED).points
    docs = {}
    for k in range(n):
        row = pts[k]
        levels = {c: float(np.clip(row[j], *inputs[c])) for j, c in enumerate(inputs)}
        start = {c: float(np.clip(row[len(inputs) + j], *starts[c])) for j, c in enumerate(starts)}
        doc: dict[str, Any] = {"format": "surrosim-scenario", "version": 2, "name": f"held-out-{k + 1}",
                               "description": f"held-out: constant levels and start values drawn by surrosim init "
                                              f"(LHS, seed {HELD_OUT_SEED}; training draws with campaign.seed)",
                               "duration": duration,
                               "inputs": {"time": [0.0], **{c: [v] for c, v in levels.items()}}}
        if start:
            doc["start"] = start
        docs[f"held-out-{k + 1}.json"] = doc
    return docs


def init_fmu_study(fmus: Sequence[str | Path], out: str | Path, *, name: str | None = None,
                   scenarios: int = 4) -> Path:
    """Write :func:`fmu_study_text` to ``out`` and its held-out scenarios to ``validation/`` beside it
    (never over an existing file)."""
    out = Path(out)
    if out.exists():
        raise StudyError(str(out), ["exists already; `surrosim init` does not overwrite a study file"])
    folder = out.resolve().parent
    text, docs = fmu_study_text(fmus, folder=folder, name=name, scenarios=scenarios)
    there = [folder / "validation" / f for f in docs if (folder / "validation" / f).exists()]
    if there:
        raise StudyError(str(out), [f"{str(there[0])!r} exists already; `surrosim init` does not overwrite "
                                    f"scenario files (remove them or give --scenarios 0)"])
    if not docs:
        text = text.replace('scenarios = ["validation/*.json"]', "scenarios = []   # write held-out scenario files")
    written: list[Path] = []
    try:   # the study file last; a failed write leaves neither it nor this call's scenarios behind
        for f, doc in docs.items():
            (folder / "validation").mkdir(parents=True, exist_ok=True)
            written.append(atomic_write_text(folder / "validation" / f,
                                             json.dumps(doc, indent=1, allow_nan=False) + "\n"))
        return atomic_write_text(out, text)
    except BaseException:
        for w in written:
            w.unlink(missing_ok=True)
        raise
