"""``surrosim init``: a commented study file for a system, its inputs taken from the ports."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from .._safeio import atomic_write_text
from ..errors import StudyError, SurrosimError
from ..sampling.signals import GENERATOR_KINDS
from ..surrogates.registry import DEFAULT_FAMILIES
from .spec import _FACTORY, FORMAT, VERSION, SystemSpec

__all__ = ["init_study", "study_text"]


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
