"""Vehicle parameter file → validated NamedTuples, one per section, checked by field name.

The file (``params.json`` beside this module, or a user's copy) holds, per section, entries
``{"value": ..., "unit": "...", "source": "..."}``; a value without a source must say
``"estimate: ..."``. Each subsystem module defines the NamedTuple of its section; loading
refuses missing, unknown or non-finite fields with the section and field named.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from .._checks import did_you_mean, is_number, is_version
from .._jsonio import parse_json, read_text
from ..errors import ValidationError

__all__ = ["load_param_file", "section", "check_signs", "DEFAULT_PARAMS"]

DEFAULT_PARAMS = "params.json"
FORMAT = "surrosim-vehicle-params"


def load_param_file(path: str | Path | None = None) -> dict[str, dict[str, Any]]:
    """Read and check a parameter file; return ``{section: {field: value}}``.

    Parameters
    ----------
    path : path-like or None, default=None
        A user's parameter file; ``None`` reads the bundled Taurus-class values.
    """
    if path is None:
        text = resources.files(__package__).joinpath(DEFAULT_PARAMS).read_text("utf-8")
        where = "bundled params.json"
    else:
        text = read_text(path, "vehicle parameter file")
        where = str(path)
    doc = parse_json(text, f"vehicle parameters ({where})")
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or not is_version(doc.get("version"), 1):
        doc = doc if isinstance(doc, dict) else {}
        raise ValidationError(f"vehicle parameters ({where}): expected format {FORMAT!r} version 1, got {doc.get('format')!r} {doc.get('version')!r}.")
    out: dict[str, dict[str, Any]] = {}
    problems = []
    for sec, entries in doc.get("sections", {}).items():
        out[sec] = {}
        for name, e in entries.items():
            if not isinstance(e, dict) or "value" not in e or "unit" not in e or "source" not in e:
                problems.append(f"{sec}.{name}: expected {{'value', 'unit', 'source'}}")
                continue
            v = e["value"]
            if not _numbers(v):
                problems.append(f"{sec}.{name} = {v!r} is not a number or a list of numbers")
                continue
            arr = np.asarray(v, dtype=float)
            if not np.all(np.isfinite(arr)):
                problems.append(f"{sec}.{name} = {v!r} is not finite")
            if not str(e["source"]).strip():
                problems.append(f"{sec}.{name}: source is empty (give a reference or 'estimate: why')")
            out[sec][name] = float(v) if arr.ndim == 0 else tuple(float(a) for a in arr.ravel())
    if problems:
        raise ValidationError(f"vehicle parameters ({where}): " + "; ".join(problems) + ".")
    return out


def _numbers(v: Any) -> bool:
    """A number, or a non-empty (nested) list of numbers."""
    if isinstance(v, list):
        return bool(v) and all(_numbers(x) for x in v)
    return is_number(v)


def section(raw: dict[str, dict[str, Any]], name: str, cls: type) -> Any:
    """Build the NamedTuple ``cls`` from section ``name``; every field must be given once."""
    if name not in raw:
        raise ValidationError(f"vehicle parameters: section {name!r} is missing{did_you_mean(name, list(raw))}.")
    sec = raw[name]
    fields = cls._fields
    missing = [f for f in fields if f not in sec]
    unknown = [k for k in sec if k not in fields]
    if missing or unknown:
        hints = "".join(did_you_mean(u, fields) for u in unknown[:1])
        raise ValidationError(f"vehicle parameters: section {name!r} misses {missing} and has unknown fields {unknown}{hints}.")
    vals = []
    for f in fields:
        v = sec[f]
        vals.append(np.asarray(v, dtype=np.float64) if isinstance(v, tuple) else float(v))
    return cls(*vals)


_RULES = {"> 0": lambda v: v > 0, ">= 0": lambda v: v >= 0, "< 0": lambda v: v < 0}


def check_signs(params: Any, fields: tuple[str, ...], rule: str, problems: list[str], *,
                prefix: str = "", unit: str = "", note: str = "") -> None:
    """Append ``"<prefix><field> = <value><unit> must be <rule><note>"`` for each field breaking ``rule``.

    ``rule`` is one of ``"> 0"``, ``">= 0"``, ``"< 0"``; NaN breaks every rule.
    """
    ok = _RULES[rule]
    for f in fields:
        v = getattr(params, f)
        if not ok(v):
            problems.append(f"{prefix}{f} = {v!r}{unit} must be {rule}{note}")
