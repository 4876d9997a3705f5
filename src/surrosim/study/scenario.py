"""Generic scenario files (``surrosim-scenario`` version 2): a study's external inputs against time.

```json
{"format": "surrosim-scenario", "version": 2, "name": "hill-climb", "description": "...",
 "duration": 40.0,
 "inputs": {"time": [0, 5, 5, 40], "accelerator": [0.3, 0.3, 0.6, 0.6], "grade": [0, 0, 0.05, 0.05]}}
```

Columns are named after the study's external inputs; an omitted input holds its ``rest``
value. Values are linearly interpolated in time, a repeated time stamp is a step (as in
version 1, docs/scenario-format.md), and every value must lie within the input's range.
An optional ``"start": {"<instance>.<variable>": value}`` gives the run's start values of the
study's ``[start.*]`` variables (an FMU's states), each within its range; one left out keeps
the FMU's own start value.
The vehicle's version-1 files are read by :mod:`surrosim.vehicle.scenario`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean, is_finite_number, is_version
from .._jsonio import MAX_BYTES, read_json
from .._safeio import atomic_write_text
from .._tables import interp_steps
from ..errors import ScenarioError
from .spec import MAX_DURATION, InputSpec, StartSpec

__all__ = ["InputScenario", "load_input_scenario", "save_input_scenario", "scenario_from_doc", "FORMAT", "VERSION"]

FORMAT = "surrosim-scenario"
VERSION = 2
_TOP = ("format", "version", "name", "description", "duration", "inputs", "start")
MAX_POINTS = 100_000


@dataclass(frozen=True, eq=False)
class InputScenario:
    """A scenario of a study: ``time`` stamps and one value column per external input."""

    name: str
    duration: float
    time: np.ndarray
    values: dict[str, np.ndarray]
    description: str = ""
    #: start values of the study's ``[start.*]`` variables for this run (``"instance.variable"`` -> value)
    start: dict[str, float] = field(default_factory=dict)

    def n_steps(self, dt: float) -> int:
        """``T = round(duration / dt)`` steps (at least one)."""
        return max(int(round(self.duration / dt)), 1)

    def inputs(self, inputs: Sequence[InputSpec], dt: float, names: Sequence[str] | None = None) -> np.ndarray:
        """``(T, n)`` values at ``t = k dt``, columns in ``names`` order (default the study's inputs)."""
        by = {i.name: i for i in inputs}
        names = list(names) if names is not None else list(by)
        t = np.arange(self.n_steps(dt)) * dt
        cols = [interp_steps(t, self.time, self.values[n]) if n in self.values else np.full(t.size, by[n].rest)
                for n in names]
        return np.column_stack(cols)

    def to_doc(self) -> dict[str, Any]:
        doc = {"format": FORMAT, "version": VERSION, "name": self.name, "description": self.description,
               "duration": self.duration,
               "inputs": {"time": self.time.tolist(), **{k: v.tolist() for k, v in self.values.items()}}}
        if self.start:
            doc["start"] = dict(self.start)
        return doc


def scenario_from_doc(doc: Any, inputs: Sequence[InputSpec], source: str,
                      starts: Sequence[StartSpec] = ()) -> InputScenario:
    """Check a parsed version-2 document against a study's inputs (and start values, ``starts``);
    every problem in one ScenarioError."""
    p: list[str] = []
    if not isinstance(doc, dict):
        raise ScenarioError(f"scenario {source}: must be a JSON object with keys {', '.join(_TOP)}.")
    for k in doc:
        if k not in _TOP:
            p.append(f"unknown key {k!r}{did_you_mean(k, _TOP)}")
    if doc.get("format") != FORMAT:
        p.append(f"format = {doc.get('format')!r} must be {FORMAT!r}")
    if not is_version(doc.get("version"), VERSION):
        p.append(f"version = {doc.get('version')!r} must be {VERSION} (a study scenario; version 1 is the vehicle's)")
    name = doc.get("name", Path(source).stem)
    if not isinstance(name, str) or not name:
        p.append(f"name = {name!r} must be a non-empty string")
    desc = doc.get("description", "")
    if not isinstance(desc, str):
        p.append(f"description = {desc!r} must be a string")
    d = doc.get("duration")
    if not is_finite_number(d) or not 0 < float(d) <= MAX_DURATION:
        p.append(f"duration = {d!r} must be a number of seconds in (0, {MAX_DURATION:g}]")
    table = doc.get("inputs")
    by = {i.name: i for i in inputs}
    cols: dict[str, np.ndarray] = {}
    if not isinstance(table, dict):
        p.append("inputs must be a table {\"time\": [...], \"<input>\": [...]} of columns")
        table = {}
    elif "time" not in table:
        p.append("inputs.time is missing (the time stamps, s)")
    n = None
    for k, v in table.items():
        if k != "time" and k not in by:
            p.append(f"inputs.{k} is not an input of the study{did_you_mean(k, by)} (inputs: {', '.join(by)})")
            continue
        if not isinstance(v, list) or not v or len(v) > MAX_POINTS or not all(is_finite_number(x) for x in v):
            p.append(f"inputs.{k} must be a non-empty list of at most {MAX_POINTS} finite numbers")
            continue
        a = np.asarray(v, dtype=float)
        if n is None:
            n = a.size
        elif a.size != n:
            p.append(f"inputs.{k} has {a.size} values, but the columns before it have {n}")
            continue
        if k == "time":
            if a[0] < 0 or np.any(np.diff(a) < 0):
                p.append("inputs.time must start at >= 0 s and never decrease (repeat a stamp for a step)")
        else:
            spec = by[k]
            bad = np.flatnonzero((a < spec.low) | (a > spec.high))
            if bad.size:
                p.append(f"inputs.{k}[{int(bad[0])}] = {a[bad[0]]:g} {spec.unit} is outside the input's range "
                         f"[{spec.low:g}, {spec.high:g}]")
        cols[k] = a
    start = _start(doc.get("start", {}), starts, p)
    if p:
        raise ScenarioError(f"scenario {source}: {len(p)} problem{'s' if len(p) != 1 else ''}:\n"
                            + "\n".join(f"  - {x}" for x in p))
    time = cols.pop("time")
    return InputScenario(name=str(name), duration=float(d), time=time, values=cols, description=str(desc),
                         start=start)


def _start(table: Any, starts: Sequence[StartSpec], p: list[str]) -> dict[str, float]:
    by = {s.name: s for s in starts}
    if not isinstance(table, dict):
        p.append('start must be a table {"<instance>.<variable>": value} of the study\'s [start.*] variables')
        return {}
    out = {}
    for k, v in table.items():
        spec = by.get(k)
        if spec is None:
            known = ", ".join(by) or "none: the study declares no [start.*]"
            p.append(f"start.{k} is not a start value of the study{did_you_mean(k, by)} (its start values: {known})")
        elif not is_finite_number(v):
            p.append(f"start.{k} = {v!r} must be a finite number")
        elif not spec.low <= float(v) <= spec.high:
            p.append(f"start.{k} = {float(v):g} is outside its range [{spec.low:g}, {spec.high:g}]")
        else:
            out[k] = float(v)
    return out


def load_input_scenario(path: str | Path, inputs: Sequence[InputSpec], *,
                        starts: Sequence[StartSpec] = ()) -> InputScenario:
    """Read a version-2 scenario file and check it against the study's ``inputs`` (and ``starts``)."""
    doc = read_json(path, "scenario file", error=ScenarioError, max_bytes=MAX_BYTES)
    return scenario_from_doc(doc, inputs, repr(str(path)), starts)


def save_input_scenario(scenario: InputScenario, path: str | Path, inputs: Sequence[InputSpec], *,
                        starts: Sequence[StartSpec] = ()) -> Path:
    """Write a scenario atomically after checking it reads back."""
    doc = scenario.to_doc()
    scenario_from_doc(json.loads(json.dumps(doc)), inputs, repr(str(path)), starts)
    return atomic_write_text(path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
